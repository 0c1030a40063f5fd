// The silodyn subcommands. Each register_* adds one subcommand (with its own --help) to the
// app; main.cpp only wires them together.
#pragma once

#include <CLI/CLI.hpp>
#include <cmath>
#include <string>

#include "core/core.hpp"

namespace silodyn::cli {

// Set by a subcommand's callback; main() returns it. 0 ok, 1 some cases failed or were
// cancelled, 2 invalid input.
inline int exit_code = 0;

// A number in (lo, hi] (lo_open) or [lo, hi], and finite: CLI11's Range and PositiveNumber let
// NaN through (bench dem --time nan asked for 9e18 steps), and PositiveNumber's message prints
// DBL_MAX in full. The message: "found TEXT (allowed: a number in (lo, hi])".
inline CLI::Validator finite_in(double lo, double hi, bool lo_open) {
  const std::string range = std::string(lo_open ? "(" : "[") + format_number(lo) + ", " + format_number(hi) + "]";
  return CLI::Validator(
      [=](std::string& text) -> std::string {
        double v = 0;
        if (!CLI::detail::lexical_cast(text, v) || !std::isfinite(v) || (lo_open ? v <= lo : v < lo) || v > hi)
          return "found " + text + " (allowed: a number in " + range + ")";
        return "";
      },
      "NUMBER in " + range);
}

void register_bench_dem(CLI::App& bench);    // silodyn bench dem      (bench_dem.cpp)
void register_bench_truck(CLI::App& bench);  // silodyn bench truck    (bench_truck.cpp)
// silodyn run | convergence | validate | merge | inspect | schema (study_commands.cpp)
void register_study_commands(CLI::App& app);
void register_serve(CLI::App& app);  // silodyn serve (serve_command.cpp, server/)

}  // namespace silodyn::cli
