// silodyn bench truck: throughput of the truck model with rigid cargo on the paper's maneuvers.
// One JSON line per maneuver: simulated_s, wall_s (median of --repeat runs), realtime_factor,
// the same from process CPU time (robust on a shared machine), microseconds per step and the
// maneuver's key metrics. The goal is realtime_factor >= 200 at
// the truck's own step; the line at dt = 1e-4 s shows the truck's cost per DEM step.
#include <algorithm>
#include <chrono>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "commands.hpp"
#include "scene/scene.hpp"
#include "vehicle/vehicle.hpp"

namespace silodyn::cli {
namespace {

// A name as a study gives it ("paper_truck", the default) or a path, found as a study finds it.
std::string find_vehicle_file(const std::string& given) {
  try {
    return scene::vehicle_file(given.empty() ? "paper_truck" : given, scene::ReadContext{});
  } catch (const Error& e) {
    throw Error("--vehicle", e.problem(), e.allowed() + ", or a vehicle file's path");
  }
}

struct Case {
  std::string name;
  double dt;
  std::function<vehicle::RunResult(const vehicle::Scenario&)> run;
};

}  // namespace

void register_bench_truck(CLI::App& bench) {
  auto* cmd = bench.add_subcommand("truck", "Truck model throughput with rigid cargo (JSON lines)");
  auto vehicle_path = std::make_shared<std::string>();
  auto repeat = std::make_shared<int>(3);
  auto dt = std::make_shared<double>(1e-3);
  cmd->add_option("--vehicle", *vehicle_path,
                  "Vehicle: a name as a study gives it (default paper_truck, from studies/vehicles) or a file path");
  cmd->add_option("--repeat", *repeat, "Runs per maneuver; the median wall time is reported")
      ->check(CLI::Range(1, 100));
  cmd->add_option("--dt", *dt, "The truck's own step, s")->check(finite_in(1e-5, 5e-3, false));
  cmd->callback([vehicle_path, repeat, dt] {
    const std::string path = find_vehicle_file(*vehicle_path);
    vehicle::Scenario base;
    const nlohmann::json j = vehicle::read_vehicle_file(path);  // (one read for both)
    base.truck = vehicle::truck_from_json(j);
    base.rigid_cargo = vehicle::rigid_payload_from_json(j);
    base.cargo = vehicle::CargoKind::Rigid;
    auto braking = [](double Tf, double Tr) {
      return [Tf, Tr](const vehicle::Scenario& s) {
        vehicle::BrakingManeuver m;
        m.front_brake_torque_Nm = Tf;
        m.rear_brake_torque_Nm = Tr;
        return vehicle::run(s, m);
      };
    };
    std::vector<Case> cases = {
        {"braking_load_case_1", *dt, braking(10000, 5000)},
        {"braking_load_case_2", *dt, braking(13000, 6500)},
        {"braking_load_case_3", *dt, braking(16000, 8000)},
        {"lane_change_iso3888_1_20m_s", *dt,
         [](const vehicle::Scenario& s) {
           vehicle::LaneChangeManeuver m;
           m.speed_m_s = 20.0;
           return vehicle::run(s, m);
         }},
        {"braking_load_case_3_at_dem_step", 1e-4, braking(16000, 8000)},
    };
    for (const Case& c : cases) {
      vehicle::Scenario s = base;
      s.dt_s = c.dt;
      std::vector<double> walls, cpus;
      vehicle::RunResult r;
      for (int k = 0; k < *repeat; ++k) {
        const std::clock_t c0 = std::clock();
        const auto t0 = std::chrono::steady_clock::now();
        r = c.run(s);
        walls.push_back(
            std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
        cpus.push_back(static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC);
      }
      std::sort(walls.begin(), walls.end());
      std::sort(cpus.begin(), cpus.end());
      const double wall = walls[walls.size() / 2], cpu = cpus[cpus.size() / 2];
      nlohmann::json line;
      line["bench"] = "truck";
      line["maneuver"] = c.name;
      line["cargo"] = "rigid";
      line["vehicle"] = base.truck.name.substr(0, base.truck.name.find(':'));
      line["dt_s"] = c.dt;
      line["steps"] = r.steps;
      line["simulated_s"] = r.simulated_s;
      line["wall_s"] = wall;
      line["realtime_factor"] = r.simulated_s / wall;
      // process CPU time (one thread): the figure that does not depend on other jobs' load
      line["cpu_s"] = cpu;
      line["realtime_factor_cpu"] = r.simulated_s / std::max(cpu, 1e-9);
      line["us_per_step"] = 1e6 * wall / std::max<long>(1, r.steps);
      line["repeat"] = *repeat;
      line["metrics"] = r.metrics_json();
      std::cout << line.dump() << std::endl;
    }
  });
}

}  // namespace silodyn::cli
