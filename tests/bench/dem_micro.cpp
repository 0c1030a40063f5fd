// dem_micro: Google Benchmark cases for the parts of a DEM step on the paper's bed (issue 2's
// scene: 5000 spheres r = 0.0448 m in the 3 x 2 x 1.5 m box, the paper's contact law,
// dt = 1e-4 s, 0.45 g deceleration along +x). `silodyn bench dem` times a whole maneuver;
// these time one step and one neighbour rebuild, so a change to either is measured alone.
//
//   build/bin/dem_micro                                   # all cases
//   build/bin/dem_micro --benchmark_filter=Rebuild --benchmark_repetitions=5
//
// The settled bed comes from the study layer's bed cache (BedCache::default_dir(), e.g.
// ~/.cache/silodyn/beds): the first run settles it (about 5 s), later runs load it.
// Counters: particle_steps_per_s (DemStep), particles_per_s (Rebuild); the times are
// medians only with --benchmark_repetitions.
#include <benchmark/benchmark.h>
#include <tbb/global_control.h>
#include <tbb/task_arena.h>

#include <memory>

#include "dem/dem.hpp"
#include "study/study.hpp"

namespace {

using namespace silodyn;

struct PaperScene {
  dem::Tank tank = dem::make_paper_tank("box-1");
  dem::ContactLaw law;  // the paper's
  dem::DemSettings settings;
  dem::Bed bed;
  FrameKinematics frame;
  PaperScene() {
    settings.dt = 1e-4;
    dem::FillSpec fill;
    fill.count = 5000;
    fill.radius_m = 0.0448;
    study::BedCache cache(study::BedCache::default_dir());
    std::string source;
    bed = cache.get(tank, fill, law, dem::SettleSpec{}, settings, source);
    frame.accel_origin = Vec3(-0.45 * kStandardGravity, 0.0, 0.0);
  }
};

const PaperScene& scene() {
  static const PaperScene s;
  return s;
}

// The paper bed's system, `warm_up` steps into the maneuver, on state.range(0) threads: `body`
// times what it does to it; `counter` is the rate of particles times iterations.
template <class Body>
void on_paper_bed(benchmark::State& state, int warm_up, const char* counter, Body&& body) {
  const int threads = static_cast<int>(state.range(0));
  tbb::global_control limit(tbb::global_control::max_allowed_parallelism, threads);
  tbb::task_arena arena(threads);
  const PaperScene& s = scene();
  arena.execute([&] {
    dem::DemSystem sys(s.tank, s.law, s.settings, s.bed);
    for (int k = 0; k < warm_up; ++k) sys.step(s.frame);
    body(sys, s);
    state.counters[counter] = benchmark::Counter(double(sys.size()) * double(state.iterations()),
                                                 benchmark::Counter::kIsRate);
  });
}

// One step of the maneuver (rebuilds included, at their own rate), after the first rebuild
// and re-cut.
void DemStep(benchmark::State& state) {
  on_paper_bed(state, 200, "particle_steps_per_s", [&](dem::DemSystem& sys, const PaperScene& s) {
    for (auto _ : state) benchmark::DoNotOptimize(sys.step(s.frame));
  });
}
BENCHMARK(DemStep)->Arg(1)->Arg(2)->UseRealTime()->Unit(benchmark::kMicrosecond);

// One neighbour rebuild (sort by cell, pair and wall lists, history carried over) of the bed
// 0.05 s into the maneuver.
void Rebuild(benchmark::State& state) {
  on_paper_bed(state, 500, "particles_per_s", [&](dem::DemSystem& sys, const PaperScene&) {
    for (auto _ : state) sys.rebuild_neighbors();
  });
}
BENCHMARK(Rebuild)->Arg(1)->Arg(2)->UseRealTime()->Unit(benchmark::kMicrosecond);

}  // namespace

BENCHMARK_MAIN();
