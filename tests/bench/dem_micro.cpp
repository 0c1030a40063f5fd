// dem_micro: Google Benchmark cases for the parts of a DEM step on the paper's bed (issue 2's
// scene: 5000 spheres r = 0.0448 m in the 3 x 2 x 1.5 m box, the paper's contact law,
// dt = 1e-4 s, 0.45 g deceleration along +x). `silodyn bench dem` times a whole maneuver;
// these time one step and one neighbour rebuild, so a change to either is measured alone.
//
//   build/bin/dem_micro                                   # all cases
//   build/bin/dem_micro --benchmark_filter=Rebuild --benchmark_repetitions=5
//   build/bin/dem_micro --benchmark_filter=PairKernel     # the pair kernel alone, double / float32
//
// The settled bed comes from the study layer's bed cache (BedCache::default_dir(), e.g.
// ~/.cache/silodyn/beds): the first run settles it (about 5 s), later runs load it.
// Counters: particle_steps_per_s (DemStep, DemStepFloat32), particles_per_s (Rebuild),
// contacts_per_s (PairKernel); the times are medians only with --benchmark_repetitions.
#include <benchmark/benchmark.h>
#include <tbb/global_control.h>
#include <tbb/task_arena.h>

#include <cmath>
#include <memory>
#include <random>
#include <vector>

#include "dem/contact_batch.hpp"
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
void on_paper_bed(benchmark::State& state, int warm_up, const char* counter, Body&& body,
                  dem::ContactPrecision precision = dem::ContactPrecision::Double) {
  const int threads = static_cast<int>(state.range(0));
  tbb::global_control limit(tbb::global_control::max_allowed_parallelism, threads);
  tbb::task_arena arena(threads);
  const PaperScene& s = scene();
  arena.execute([&] {
    dem::DemSettings settings = s.settings;
    settings.contact_precision = precision;
    dem::DemSystem sys(s.tank, s.law, settings, s.bed);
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

// The same with the pair contacts in float32 (engine/dem/README.md, "Contact precision").
void DemStepFloat32(benchmark::State& state) {
  on_paper_bed(
      state, 200, "particle_steps_per_s",
      [&](dem::DemSystem& sys, const PaperScene& s) {
        for (auto _ : state) benchmark::DoNotOptimize(sys.step(s.frame));
      },
      dem::ContactPrecision::Float32);
}
BENCHMARK(DemStepFloat32)->Arg(1)->Arg(2)->UseRealTime()->Unit(benchmark::kMicrosecond);

// The linear law's pair kernel alone on one batch of 512 touching contacts (the engine's
// sub-batch), the paper's law and radius, overlaps up to 2 % of the contact distance,
// histories up to 1e-4 m, two contacts per particle and each partner within 30 particles of
// it, as in the cell-sorted bed (so all in the caches): state.range(0) = 0 the double
// kernel (the partner's velocity and spin read by index, the history packed in order by the
// compaction, as in the engine), 1 the float32 kernel with the passes
// that gather both particles' velocities and spins for it from their records (the compaction
// packs the rest in both; the double kernel
// also rounds its forces to fixed-point units, which for float32 add_pair_results does, not
// timed here).
void PairKernel(benchmark::State& state) {
  const bool f32 = state.range(0) == 1;
  // (n a multiple of the kernel's step, kPairKernelStep: the kernel reads and writes its
  // arrays up to the next multiple)
  const uint32_t n = 512, np = n / 2 + 32;
  static_assert(n % dem::detail::kPairKernelStep == 0);
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<double> vel[6], hist(3 * n);
  for (auto& v : vel) {
    v.resize(np);
    for (double& x : v) x = 0.1 * u(rng);
  }
  for (double& h : hist) h = 1e-4 * u(rng);
  std::vector<uint32_t> ci(n), cj(n), cp(n), material(np, 0);
  std::vector<double> g[14], density{2500.0};
  for (auto& v : g) v.resize(n);
  for (uint32_t k = 0; k < n; ++k) {
    ci[k] = k / 2, cj[k] = k / 2 + 1 + (k * 7) % 29, cp[k] = k;
    const double a = u(rng), b = u(rng), c = u(rng), l = std::sqrt(a * a + b * b + c * c);
    const double d = 0.0896 * (1.0 - 0.01 * (u(rng) + 1.0));
    g[0][k] = a / l * d, g[1][k] = b / l * d, g[2][k] = c / l * d, g[3][k] = g[4][k] = 0.0448;
    for (int q = 0; q < 6; ++q) g[5 + q][k] = vel[q][ci[k]];
    for (int q = 0; q < 3; ++q) g[11 + q][k] = hist[3 * cp[k] + q];  // (packed by the compaction)
  }
  const dem::ContactLaw law;
  const double sf = 0x1p31, st = 0x1p33;
  std::vector<int64_t> r[9];
  std::vector<double> f[9];
  std::vector<float> gf[20], rf[18];
  for (auto& v : r) v.resize(n);
  for (auto& v : f) v.resize(n);
  for (auto& v : gf) v.resize(n);
  for (auto& v : rf) v.resize(n);
  for (int q = 0; q < 11; ++q)
    for (uint32_t k = 0; k < n; ++k) gf[q][k] = float(g[q][k]);
  for (uint32_t k = 0; k < n; ++k)
    for (int c = 0; c < 3; ++c) gf[17 + c][k] = float(hist[3 * cp[k] + c]);
  std::vector<float> records(dem::detail::kRecord * size_t(np));  // the second particles' v, w
  dem::detail::pack_records(np, vel[0].data(), vel[1].data(), vel[2].data(), vel[3].data(),
                            vel[4].data(), vel[5].data(), records.data());
  const auto gd = [&](int q) { return g[q].data(); };
  const dem::detail::PairBatchIn bi{gd(0),  gd(1),  gd(2),  gd(3),  gd(4),  gd(5),
                                    gd(6),  gd(7),  gd(8),  gd(9),  gd(10), gd(11),
                                    gd(12), gd(13), ci.data(), cj.data(), vel[0].data(),
                                    vel[1].data(), vel[2].data(), vel[3].data(), vel[4].data(),
                                    vel[5].data(), material.data(), density.data()};
  const dem::detail::PairBatchOut bo{r[0].data(), r[1].data(), r[2].data(), r[3].data(),
                                     r[4].data(), r[5].data(), r[6].data(), r[7].data(),
                                     r[8].data(), f[0].data(), f[1].data(), f[2].data(),
                                     f[3].data(), f[4].data(), f[5].data(), f[6].data(),
                                     f[7].data(), f[8].data()};
  const auto gi = [&](int q) { return gf[q].data(); };
  const dem::detail::PairBatchInF bf{gi(0),  gi(1),  gi(2),  gi(3),  gi(4),  gi(5),  gi(6),
                                     gi(7),  gi(8),  gi(9),  gi(10), gi(11), gi(12), gi(13),
                                     gi(14), gi(15), gi(16), gi(17), gi(18), gi(19)};
  const auto ro = [&](int q) { return rf[q].data(); };
  const dem::detail::PairBatchOutF of{ro(0),  ro(1),  ro(2),  ro(3),  ro(4),  ro(5),
                                      ro(6),  ro(7),  ro(8),  ro(9),  ro(10), ro(11),
                                      ro(12), ro(13), ro(14), ro(15), ro(16), ro(17)};
  for (auto _ : state) {
    if (f32) {
      dem::detail::gather_records(0, n, ci.data(), records.data(), gi(5), gi(6), gi(7), gi(8),
                                  gi(9), gi(10));
      dem::detail::gather_records(0, n, cj.data(), records.data(), gi(11), gi(12), gi(13),
                                      gi(14), gi(15), gi(16));
      dem::detail::linear_pair_batch_f32<true>(n, bf, of, law.k_n, law.c_n, law.k_t, law.c_t,
                                               law.mu, 1e-4);
      benchmark::DoNotOptimize(rf[0].data());
    } else {
      dem::detail::linear_pair_batch<true, false>(n, bi, bo, law.k_n, law.c_n, law.k_t, law.c_t,
                                                  law.mu, 1e-4, -1.0, sf, st);
      benchmark::DoNotOptimize(r[0].data());
    }
    benchmark::ClobberMemory();
  }
  state.counters["contacts_per_s"] =
      benchmark::Counter(double(n) * double(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(PairKernel)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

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
