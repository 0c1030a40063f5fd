// The silodyn executable: CLI subcommands.
#include <CLI/CLI.hpp>
#include <iostream>

int main(int argc, char** argv) {
  CLI::App app{"silodyn: silo and tank trucks with granular cargo"};
  app.require_subcommand(1);
  app.set_version_flag("--version", SILODYN_VERSION);
  CLI11_PARSE(app, argc, argv);
  return 0;
}
