// The silodyn subcommands. Each register_* adds one subcommand (with its own --help) to the
// app; main.cpp only wires them together.
#pragma once

#include <CLI/CLI.hpp>

namespace silodyn::cli {

// Set by a subcommand's callback; main() returns it. 0 ok, 1 some cases failed or were
// cancelled, 2 invalid input.
inline int exit_code = 0;

void register_bench_dem(CLI::App& bench);    // silodyn bench dem      (bench_dem.cpp)
void register_bench_truck(CLI::App& bench);  // silodyn bench truck    (bench_truck.cpp)
// silodyn run | convergence | validate | merge | inspect | schema (study_commands.cpp)
void register_study_commands(CLI::App& app);
void register_serve(CLI::App& app);  // silodyn serve (serve_command.cpp, server/)

}  // namespace silodyn::cli
