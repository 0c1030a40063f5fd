// silodyn bench dem: the paper's bed under a constant 0.45 g deceleration (issue 2's
// benchmark scene). Only the maneuver phase is timed; filling and settling are not.
#include <tbb/global_control.h>
#include <tbb/task_arena.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "dem/dem.hpp"
#include "io/io.hpp"

namespace silodyn::cli {

namespace {

struct BenchOptions {
  int threads = 1;
  uint32_t particles = 5000;
  double radius = 0.0448;
  double sim_time = 2.0;
  double decel_g = 0.45;
  std::string tank = "box-1";
  double length = 0.0;  // > 0: a box of this length with the paper's cross-section (2 x 1.5 m)
  std::string bed_file;  // load if it exists, else settle and save
  bool replace_bed = false;  // a bed_file of another scene: settle anew and overwrite it
  uint64_t seed = 1;
  double skin_fraction = dem::DemSettings{}.skin_fraction;
  uint32_t kernel_batch_pairs = dem::DemSettings{}.kernel_batch_pairs;
  std::string contact_precision = "auto";  // auto (dem::auto_precision of the law) | double | float32
};

// DemSystem::memory_parts per particle: what of bytes_per_particle each part holds.
nlohmann::json memory_per_particle(const dem::DemSystem& sys) {
  const dem::DemSystem::MemoryParts m = sys.memory_parts();
  const double n = double(std::max<size_t>(1, sys.size()));
  return {{"particles", double(m.particles) / n},       {"force_sums", double(m.force_sums) / n},
          {"pair_lists", double(m.pair_lists) / n},     {"pair_history", double(m.pair_history) / n},
          {"wall_lists", double(m.wall_lists) / n},     {"wall_history", double(m.wall_history) / n},
          {"grid", double(m.grid) / n},                 {"scratch", double(m.scratch) / n}};
}

int run_bench_dem(const BenchOptions& o) {
  tbb::global_control limit(tbb::global_control::max_allowed_parallelism, o.threads);
  tbb::task_arena arena(o.threads);
  nlohmann::json out;
  arena.execute([&] {
    const dem::Tank tank = [&] {
      if (!(o.length > 0.0)) return dem::make_paper_tank(o.tank);
      dem::Tank box = dem::make_box_tank(o.length, 2.0, 1.5, 1);
      box.name = "box-1-length-" + format_number(o.length, 6);
      return box;
    }();
    dem::ContactLaw law;  // the paper's: k = 1.12e5, c = 0.7, mu = 0.5, k_t = k_n, c_t = c_n
    dem::DemSettings settings;
    settings.dt = 1e-4;
    dem::Bed bed;
    const double skin = o.skin_fraction;
    const auto t_setup = std::chrono::steady_clock::now();
    bool loaded = false;
    dem::FillSpec fill;
    fill.count = o.particles;
    fill.radius_m = o.radius;
    fill.seed = o.seed;
    const std::string key = dem::bed_key(tank, fill, law, dem::SettleSpec{}, settings.dt);
    if (!o.bed_file.empty() && std::filesystem::exists(o.bed_file)) {
      bed = io::load_bed(o.bed_file);
      loaded = bed.key == key;
      // another scene's bed (or an earlier settling protocol's) is kept unless asked: a large
      // one took an hour to settle, and a mistyped option would have thrown it away
      if (!loaded && !o.replace_bed)
        throw Error("--bed " + o.bed_file,
                    "holds a bed settled for another scene: " + std::to_string(bed.size()) +
                        " particles in tank '" + bed.tank_name + "', fill seed " +
                        std::to_string(bed.seed) + ", where this run asks for " +
                        std::to_string(fill.count) + " particles in tank '" + tank.name +
                        "', fill seed " + std::to_string(fill.seed) +
                        " (if those agree: another radius, contact law or settling protocol); "
                        "the file is kept",
                    "the options it was settled with, another --bed path, or --replace-bed to "
                    "settle this scene's bed and overwrite the file");
    }
    if (!loaded) {
      bed = dem::fill_tank(tank, fill);
      dem::DemSystem settling(tank, law, settings, bed);
      // a large bed takes minutes to settle: say how far it is, every 30 s, on stderr
      dem::SettleSpec spec;
      auto last_report = std::chrono::steady_clock::now();
      spec.poll = [&](double) {
        const auto now = std::chrono::steady_clock::now();
        if (now - last_report < std::chrono::seconds(30)) return;
        last_report = now;
        std::cerr << "bench dem: settling " << settling.size() << " particles: " << settling.time()
                  << " s simulated (gives up at " << spec.max_time_s << " s), "
                  << std::chrono::duration<double>(now - t_setup).count() << " s wall" << std::endl;
      };
      dem::settle(settling, spec);
      bed = settling.bed();
      bed.seed = o.seed;
      bed.key = key;
      if (!o.bed_file.empty()) io::save_bed(o.bed_file, bed);
    }
    const double setup_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t_setup).count();
    settings.skin_fraction = skin;  // (settling above used the default skin: same bed key)
    settings.kernel_batch_pairs = o.kernel_batch_pairs;
    // the maneuver's (settling is double); "auto" as a scene's default
    settings.contact_precision = o.contact_precision == "auto"
                                     ? dem::auto_precision(law, fill.radius_m, fill.radius_spread, fill.density)
                                 : o.contact_precision == "float32" ? dem::ContactPrecision::Float32
                                                                    : dem::ContactPrecision::Double;
    dem::DemSystem sys(tank, law, settings, bed);
    FrameKinematics frame;
    frame.accel_origin = Vec3(-o.decel_g * kStandardGravity, 0.0, 0.0);
    const uint64_t steps = static_cast<uint64_t>(std::llround(o.sim_time / settings.dt));
    const Vec3 cog0 = sys.mass_properties().cog;
    dem::StepOutput last;
    double max_overlap_fraction = 0.0;
    const auto t0 = std::chrono::steady_clock::now();
    for (uint64_t s = 0; s < steps; ++s) {
      last = sys.step(frame);
      max_overlap_fraction = std::max(max_overlap_fraction, last.max_overlap_fraction);
    }
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const Vec3 cog1 = sys.mass_properties().cog;
    out = {{"bench", "dem"},
           {"tank", tank.name},
           {"particles", sys.size()},
           {"steps", steps},
           {"threads", o.threads},
           {"contact_precision", dem::precision_name(settings.contact_precision)},
           {"wall_s", wall},
           {"particle_steps_per_s", wall > 0 ? double(sys.size()) * double(steps) / wall : 0.0},
           {"cog_x_shift_m", cog1.x() - cog0.x()},
           {"neighbor_rebuilds", sys.neighbor_rebuilds()},
           {"thread_handoff_ns", sys.thread_handoff_ns()},
           {"contacts", last.pair_contacts + last.wall_contacts},
           {"pair_contacts", last.pair_contacts},
           {"wall_contacts", last.wall_contacts},
           {"listed_pairs", sys.listed_pairs()},
           {"memory_bytes", sys.memory_bytes()},
           {"bytes_per_particle", double(sys.memory_bytes()) / double(std::max<size_t>(1, sys.size()))},
           {"bytes_per_particle_by_part", memory_per_particle(sys)},
           {"max_overlap_fraction", max_overlap_fraction},
           {"wall_force_x_N", last.wall_wrench.force.x()},
           {"setup_s", setup_s},
           {"bed_loaded", loaded},
           {"state_hash", hex64(sys.state_hash())}};
  });
  std::cout << out.dump() << std::endl;
  return 0;
}

}  // namespace

void register_bench_dem(CLI::App& bench) {
  auto opts = std::make_shared<BenchOptions>();
  auto* cmd = bench.add_subcommand(
      "dem", "DEM throughput: the paper's bed (5000 spheres, box 3 x 2 x 1.5 m) under 0.45 g "
             "deceleration for 2 s; prints one JSON line");
  cmd->add_option("--threads", opts->threads, "worker threads")->check(CLI::Range(1, 1024));
  cmd->add_option("--particles", opts->particles, "particle count")->check(CLI::Range(1u, 100000000u));
  cmd->add_option("--radius", opts->radius, "particle radius, m")->check(finite_in(0, 1, true));
  cmd->add_option("--time", opts->sim_time, "simulated maneuver time, s")->check(finite_in(0, 3600, true));
  cmd->add_option("--decel-g", opts->decel_g, "deceleration in g")->check(finite_in(-5, 5, false));
  cmd->add_option("--tank", opts->tank, "paper tank: box-1 | box-2 | cylinder-3");
  cmd->add_option("--length", opts->length,
                  "box length, m: a one-compartment box with the paper's 2 x 1.5 m cross-section "
                  "(with --particles: 50,000 in 30 m or 1,000,000 in 600 m fill it as the paper's "
                  "5000 fill 3 m)")
      ->check(finite_in(0, 10000, true))
      ->excludes(cmd->get_option("--tank"));
  cmd->add_option("--bed", opts->bed_file,
                  "settled bed HDF5: loaded if present (and settled for this scene: otherwise an "
                  "error, see --replace-bed), else written");
  cmd->add_flag("--replace-bed", opts->replace_bed,
                "a --bed file holding another scene's bed: settle this scene's and overwrite it");
  cmd->add_option("--seed", opts->seed, "fill seed");
  cmd->add_option("--skin", opts->skin_fraction, "Verlet skin as a fraction of the largest radius")
      ->check(finite_in(0, 10, false));
  cmd->add_option("--kernel-batch-pairs", opts->kernel_batch_pairs,
                  "listed pairs per batch of the contact kernel (bounds each thread's scratch; "
                  "results do not depend on it)")
      ->check(CLI::Range(1u, 1u << 30));
  cmd->add_option("--contact-precision", opts->contact_precision,
                  "arithmetic of the pair contacts in the timed phase: auto (the default, as a "
                  "scene's: float32 for the linear law) | double | float32 "
                  "(engine/dem/README.md, \"Contact precision\")")
      ->transform(CLI::IsMember({"auto", "double", "float32"}, CLI::ignore_case));  // to lower case
  cmd->callback([opts] { exit_code = run_bench_dem(*opts); });
}

}  // namespace silodyn::cli
