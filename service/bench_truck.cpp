// silodyn bench truck: placeholder until the truck model lands (issue 3).
#include <iostream>

#include "commands.hpp"

namespace silodyn::cli {
void register_bench_truck(CLI::App& bench) {
  auto* cmd = bench.add_subcommand("truck", "Truck model throughput (not built yet)");
  cmd->callback([] {
    std::cerr << "silodyn bench truck: the truck model is not built yet\n";
    exit_code = 2;
  });
}
}  // namespace silodyn::cli
