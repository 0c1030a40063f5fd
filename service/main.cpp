// The silodyn executable: CLI subcommands. Exit codes: 0 ok, 1 some cases failed or were
// cancelled, 2 invalid input, 3 (run, convergence) the results could not be written where -o
// says and are at the path printed instead.
#include <CLI/CLI.hpp>
#include <csignal>
#include <exception>
#include <iostream>

#include "commands.hpp"

int main(int argc, char** argv) {
  // A closed pipe (`silodyn run ... 2>&1 | head`, a log collector that died) makes writes fail
  // instead of killing the process with the study's results still in memory.
  std::signal(SIGPIPE, SIG_IGN);
  CLI::App app{"silodyn: silo and tank trucks with granular cargo"};
  app.require_subcommand(1);
  app.set_version_flag("--version", SILODYN_VERSION);
  auto* bench = app.add_subcommand("bench", "Benchmarks (throughput figures as JSON lines)");
  bench->require_subcommand(1);
  silodyn::cli::register_bench_dem(*bench);
  silodyn::cli::register_bench_truck(*bench);
  silodyn::cli::register_study_commands(app);
  silodyn::cli::register_serve(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  } catch (const std::exception& e) {
    std::cerr << "silodyn: error: " << e.what() << "\n";
    return 2;
  }
  return silodyn::cli::exit_code;
}
