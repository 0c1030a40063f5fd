// silodyn run SCENE.json: runs a DEM-only scene (the tank follows a prescribed motion).
// This is the interim runner until the study layer (issue 4) exists: one scene, a JSON
// summary on stdout and an optional CSV time series.
#include <tbb/global_control.h>
#include <tbb/task_arena.h>

#include <chrono>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <set>

#include "commands.hpp"
#include "dem/dem.hpp"

namespace silodyn::cli {

namespace {

using nlohmann::json;

// Reads a number at `ptr` with a default, checking type and range; records problems.
struct Reader {
  const json& doc;
  std::vector<std::string> problems;

  void keys(const std::string& ptr, const std::set<std::string>& allowed) {
    const json& obj = at(ptr);
    if (!obj.is_object()) return;
    for (auto it = obj.begin(); it != obj.end(); ++it)
      if (!allowed.count(it.key())) {
        std::string list;
        for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
        problems.push_back(ptr + "/" + it.key() + ": unknown key (allowed: " + list + ")");
      }
  }
  const json& at(const std::string& ptr) const {
    static const json null_value;
    const json::json_pointer p(ptr);
    return doc.contains(p) ? doc.at(p) : null_value;
  }
  double number(const std::string& ptr, double def, double lo, double hi) {
    const json& v = at(ptr);
    if (v.is_null()) return def;
    if (!v.is_number()) {
      problems.push_back(ptr + ": found " + v.dump() + " (allowed: a number)");
      return def;
    }
    const double x = v.get<double>();
    if (!(x >= lo && x <= hi)) {
      problems.push_back(ptr + ": found " + v.dump() + " (allowed: " + std::to_string(lo) +
                         " to " + std::to_string(hi) + ")");
      return def;
    }
    return x;
  }
  std::string text(const std::string& ptr, const std::string& def, const std::set<std::string>& allowed) {
    const json& v = at(ptr);
    if (v.is_null()) return def;
    std::string list;
    for (const auto& a : allowed) list += (list.empty() ? "" : " | ") + a;
    if (!v.is_string() || !allowed.count(v.get<std::string>())) {
      problems.push_back(ptr + ": found " + v.dump() + " (allowed: " + list + ")");
      return def;
    }
    return v.get<std::string>();
  }
};

struct RunOptions {
  std::string scene_path;
  std::string csv_path;
  int threads = 0;
};

int run_scene(const RunOptions& o) {
  std::ifstream in(o.scene_path);
  if (!in) {
    std::cerr << "silodyn run: cannot open " << o.scene_path << "\n";
    return 2;
  }
  json doc;
  try {
    doc = json::parse(in);
  } catch (const json::parse_error& e) {
    std::cerr << "silodyn run: " << o.scene_path << ": not valid JSON: " << e.what() << "\n";
    return 2;
  }
  Reader r{doc, {}};
  if (!doc.is_object()) {
    std::cerr << "silodyn run: " << o.scene_path << ": the top level must be an object\n";
    return 2;
  }
  r.keys("", {"name", "description", "tank", "cargo", "contact", "dt_s", "maneuver",
              "output_interval_s"});
  r.keys("/cargo", {"count", "mass_kg", "radius_m", "radius_spread", "density_kg_m3", "seed"});
  r.keys("/contact", {"model", "k_n_N_m", "c_n_Ns_m", "k_t_N_m", "c_t_Ns_m", "mu", "mu_wall",
                      "rolling_mu", "youngs_modulus_Pa", "poisson_ratio", "restitution"});
  r.keys("/maneuver", {"type", "deceleration_g", "duration_s"});
  const std::string tank_name = r.text("/tank", "box-1", {"box-1", "box-2", "cylinder-3"});
  dem::FillSpec fill;
  fill.count = static_cast<uint32_t>(r.number("/cargo/count", 0, 0, 1e8));
  fill.target_mass_kg = r.number("/cargo/mass_kg", 4700.0, 0, 1e7);
  fill.radius_m = r.number("/cargo/radius_m", 0.0448, 1e-4, 1.0);
  fill.radius_spread = r.number("/cargo/radius_spread", 0.0, 0.0, 0.5);
  fill.density = r.number("/cargo/density_kg_m3", 2500.0, 1.0, 1e5);
  fill.seed = static_cast<uint64_t>(r.number("/cargo/seed", 1, 0, 9e15));
  dem::ContactLaw law;
  law.model = r.text("/contact/model", "linear", {"linear", "hertz"}) == "hertz"
                  ? dem::NormalModel::Hertz
                  : dem::NormalModel::Linear;
  law.k_n = r.number("/contact/k_n_N_m", law.k_n, 1e-9, 1e15);
  law.c_n = r.number("/contact/c_n_Ns_m", law.c_n, 0, 1e9);
  law.k_t = r.number("/contact/k_t_N_m", law.k_n, 1e-9, 1e15);
  law.c_t = r.number("/contact/c_t_Ns_m", law.c_n, 0, 1e9);
  law.mu = r.number("/contact/mu", law.mu, 0, 10);
  law.mu_wall = r.number("/contact/mu_wall", law.mu, 0, 10);
  law.rolling_mu = r.number("/contact/rolling_mu", 0.0, 0, 10);
  law.youngs_modulus = r.number("/contact/youngs_modulus_Pa", law.youngs_modulus, 1, 1e13);
  law.poisson_ratio = r.number("/contact/poisson_ratio", law.poisson_ratio, -0.99, 0.49);
  law.restitution = r.number("/contact/restitution", law.restitution, 1e-6, 1.0);
  dem::DemSettings settings;
  settings.dt = r.number("/dt_s", 1e-4, 1e-9, 1.0);
  r.text("/maneuver/type", "constant_deceleration", {"constant_deceleration"});
  const double decel_g = r.number("/maneuver/deceleration_g", 0.45, -10, 10);
  const double duration = r.number("/maneuver/duration_s", 2.0, 0, 1e4);
  const double out_dt = r.number("/output_interval_s", 0.01, 1e-6, 1e4);
  if (!r.problems.empty()) {
    std::cerr << "silodyn run: " << o.scene_path << ": " << r.problems.size()
              << " problem(s):\n";
    for (const auto& p : r.problems) std::cerr << "  " << p << "\n";
    return 2;
  }
  const int threads = o.threads > 0 ? o.threads : tbb::this_task_arena::max_concurrency();
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, threads);
  tbb::task_arena arena(threads);
  int rc = 0;
  arena.execute([&] {
    try {
      const dem::Tank tank = dem::make_paper_tank(tank_name);
      dem::Bed bed = dem::fill_tank(tank, fill);
      std::cerr << "silodyn run: filled " << bed.size() << " particles into " << tank_name
                << "; settling\n";
      dem::DemSystem sys(tank, law, settings, bed);
      const auto t0 = std::chrono::steady_clock::now();
      const dem::SettleReport sr = dem::settle(sys, dem::SettleSpec{});
      std::cerr << "silodyn run: settled in " << sr.time_s << " s simulated; running "
                << duration << " s at " << decel_g << " g\n";
      FrameKinematics frame;
      frame.accel_origin = Vec3(-decel_g * kStandardGravity, 0.0, 0.0);
      const Vec3 cog0 = sys.mass_properties().cog;
      std::ofstream csv;
      if (!o.csv_path.empty()) {
        csv.open(o.csv_path);
        csv << "time_s,cog_x_m,cog_y_m,cog_z_m,force_x_N,force_y_N,force_z_N,torque_x_Nm,"
               "torque_y_Nm,torque_z_Nm,kinetic_energy_J,contacts\n";
      }
      const uint64_t steps = static_cast<uint64_t>(std::llround(duration / settings.dt));
      const uint64_t every = std::max<uint64_t>(1, std::llround(out_dt / settings.dt));
      const auto t1 = std::chrono::steady_clock::now();
      dem::StepOutput last;
      for (uint64_t s = 0; s < steps; ++s) {
        last = sys.step(frame);
        if (csv.is_open() && s % every == 0) {
          const auto& w = last.wall_wrench;
          csv << last.time - sr.time_s << "," << last.cog.x() << "," << last.cog.y() << ","
              << last.cog.z() << "," << w.force.x() << "," << w.force.y() << "," << w.force.z()
              << "," << w.torque.x() << "," << w.torque.y() << "," << w.torque.z() << ","
              << last.kinetic_energy << "," << last.pair_contacts + last.wall_contacts << "\n";
        }
      }
      const auto t2 = std::chrono::steady_clock::now();
      const Vec3 cog1 = sys.mass_properties().cog;
      const double run_s = std::chrono::duration<double>(t2 - t1).count();
      json summary = {{"scene", doc.value("name", o.scene_path)},
                      {"status", "ok"},
                      {"tank", tank_name},
                      {"particles", sys.size()},
                      {"cargo_mass_kg", sys.total_mass()},
                      {"settle_time_s", sr.time_s},
                      {"steps", steps},
                      {"threads", threads},
                      {"wall_time_s", std::chrono::duration<double>(t2 - t0).count()},
                      {"particle_steps_per_s", run_s > 0 ? double(sys.size()) * steps / run_s : 0.0},
                      {"cog_x_shift_m", cog1.x() - cog0.x()},
                      {"final_wall_force_N", {last.wall_wrench.force.x(), last.wall_wrench.force.y(),
                                              last.wall_wrench.force.z()}},
                      {"max_overlap_fraction", last.max_overlap_fraction}};
      std::cout << summary.dump() << std::endl;
    } catch (const dem::SimulationStopped& e) {
      std::cerr << "silodyn run: stopped: " << e.what() << "\n";
      rc = 1;
    } catch (const Error& e) {
      std::cerr << "silodyn run: " << o.scene_path << ": " << e.what() << "\n";
      rc = 2;
    }
  });
  return rc;
}

}  // namespace

void register_run(CLI::App& app) {
  auto opts = std::make_shared<RunOptions>();
  auto* cmd = app.add_subcommand("run", "Run a scene file (DEM cargo under a prescribed tank motion)");
  cmd->add_option("scene", opts->scene_path, "scene JSON file")->required()->check(CLI::ExistingFile);
  cmd->add_option("--csv", opts->csv_path, "write the time series (cog, wrench, energy) as CSV");
  cmd->add_option("--threads", opts->threads, "worker threads (default: all cores)")
      ->check(CLI::Range(1, 1024));
  cmd->callback([opts] { exit_code = run_scene(*opts); });
}

}  // namespace silodyn::cli
