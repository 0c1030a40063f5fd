// StepTimers (private to engine/dem): where a DEM step's time goes, per block, per chunk and
// between steps. Compiled in only with the CMake option SILODYN_STEP_TIMERS (two clock reads
// per block part; never in a normal build); the system prints the summary on stderr when it is
// destroyed:
//
//   cmake -S . -B build-timers -DSILODYN_STEP_TIMERS=ON && cmake --build build-timers -j2 --target silodyn
//   build-timers/bin/silodyn bench dem --threads 2 --time 1.0 --bed B.h5
//
// The summary also gives each block part's spread (median, p90, p99 over the first 20,000
// sweeps) and the rebuild's time by phase (DemSystem::rebuild marks them). With
// SILODYN_HOLD_CUT=B (this build only), two chunks always meet at block B (held_cut): the
// per-block costs at the chunks' face can then be compared for any B. With
// SILODYN_PAGE_SHIFT=K (this build only), each rebuild makes K more page-sized allocations
// after the permutation (page_shift), which moves every later array's offset in its page (the
// allocator gives each its own, in turn): a change to the rebuild is then measured over
// several K, since the rebuild's phases depend on those offsets (engine/dem/README.md,
// "Session 19").
//
// With SILODYN_STEP_TIMERS_CSV=FILE set, every sweep's figures are also written to FILE, one
// row per sweep (sweep, gap before it, then each chunk's start and work in microseconds and
// the CPU it ended on). With SILODYN_PIN_CALLER=C and SILODYN_PIN_HELPERS=C (this build only)
// the caller's thread and the crew's helpers are pinned to CPU C (crew.hpp): two runs with
// the two swapped tell a thread's cost from its core's speed (tests/bench/block_timers.py).
//
// Figures of engine/dem/README.md ("Session 8": the chunks' start, their work, the time
// between sweeps, each block's force and move parts) come from it.
#pragma once

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <sched.h>
#include <vector>

namespace silodyn::dem::detail {

// The rebuild's phases, in order (DemSystem::rebuild ends each with StepTimers::rebuild_phase).
enum class RebuildPhase { Sort, Permute, PairScan, PairLists, Walls, Sums, Chunks, Count };

// The environment variable `var` as a count; 0 when unset.
inline uint32_t env_count(const char* var) {
  const char* v = std::getenv(var);
  return v ? uint32_t(std::strtoul(v, nullptr, 10)) : 0u;
}
// SILODYN_HOLD_CUT=B: the block at which two chunks meet, whatever the cost model says; 0 when
// unset (Chunks::split, in the step-timers build only).
inline uint32_t held_cut() {
  static const uint32_t b = env_count("SILODYN_HOLD_CUT");
  return b;
}
// SILODYN_PAGE_SHIFT=K: page-sized allocations each rebuild makes after the permutation.
inline uint32_t page_shift() {
  static const uint32_t k = env_count("SILODYN_PAGE_SHIFT");
  return k;
}

class StepTimers {
 public:
  using clock = std::chrono::steady_clock;

  StepTimers() = default;
  StepTimers(const StepTimers&) = delete;
  StepTimers& operator=(const StepTimers&) = delete;
  ~StepTimers() { report(); }

  // A sweep over nb blocks in nc chunks begins (the block means restart when nb changes).
  // (first: the chunks' first blocks and the end, as Chunks::first)
  void begin_sweep(uint32_t nb, int nc, const std::vector<uint32_t>& first) {
    t0_ = clock::now();
    first_ = first;
    if (!sweep_us_.empty()) gap_us_.push_back(us(last_end_, t0_));
    if (block_us_.size() != nb) block_us_.assign(nb, BlockTimes{}), block_sweeps_ = 0;
    ++block_sweeps_;
    if (chunk_start_us_.size() < size_t(nc))
      chunk_start_us_.resize(nc), chunk_us_.resize(nc), chunk_cpu_.resize(nc);
  }
  void end_sweep() {
    last_end_ = clock::now();
    sweep_us_.push_back(us(t0_, last_end_));
  }
  // f() timed as block b's force (part 0) or move part (1); each block is run by one thread
  // at a time
  template <class F>
  void block(uint32_t b, int part, F&& f) {
    const auto t = clock::now();
    f();
    const float d = us(t, clock::now());
    BlockTimes& bt = block_us_[b];
    bt.us[part] += d;
    if (bt.samples[part].size() < kMaxSamples) bt.samples[part].push_back(d);
  }
  // A rebuild begins; each rebuild_phase(k) then ends phase k (in order), the last one the
  // rebuild.
  void begin_rebuild() { phase_start_ = clock::now(); }
  void rebuild_phase(RebuildPhase k) {
    const auto t = clock::now();
    rebuild_us_[int(k)] += us(phase_start_, t);
    phase_start_ = t;
    if (int(k) == kRebuildPhases - 1) ++rebuilds_;
  }
  static constexpr int kRebuildPhases = int(RebuildPhase::Count);
  // chunk c of this sweep ran from start to end (each chunk by one thread per sweep)
  void chunk(int c, clock::time_point start, clock::time_point end) {
    chunk_start_us_[size_t(c)].push_back(us(t0_, start));
    chunk_us_[size_t(c)].push_back(us(start, end));
    chunk_cpu_[size_t(c)].push_back(static_cast<int16_t>(sched_getcpu()));
  }

 private:
  static float us(clock::time_point a, clock::time_point b) {
    return std::chrono::duration<float, std::micro>(b - a).count();
  }
  static void stats(const char* what, std::vector<float> v) {
    if (v.empty()) return;
    double sum = 0.0;
    for (float x : v) sum += x;
    std::sort(v.begin(), v.end());
    std::fprintf(stderr, "  %s: mean %.1f us, median %.1f, p90 %.1f, p99 %.1f, max %.1f (%zu)\n",
                 what, sum / double(v.size()), v[v.size() / 2], v[v.size() * 9 / 10],
                 v[v.size() * 99 / 100], v.back(), v.size());
  }
  void report() const {
    if (sweep_us_.empty()) return;
    std::fprintf(stderr, "step timers (SILODYN_STEP_TIMERS):\n");
    stats("sweep", sweep_us_);
    stats("between sweeps", gap_us_);
    for (size_t c = 0; c < chunk_us_.size(); ++c) {
      char name[64];
      std::snprintf(name, sizeof name, "chunk %zu start", c);
      stats(name, chunk_start_us_[c]);
      std::snprintf(name, sizeof name, "chunk %zu work", c);
      stats(name, chunk_us_[c]);
    }
    std::fprintf(stderr, "  chunks of the last sweep, their first blocks and the end:");
    for (uint32_t f : first_) std::fprintf(stderr, " %u", f);
    std::fprintf(stderr, "\n");
    const char* what[3] = {"force and move parts", "force part", "move part"};
    for (int k = 0; k < 3; ++k) {
      std::fprintf(stderr, "  per block, %s, mean us over the last %ld sweeps:", what[k], block_sweeps_);
      for (size_t b = 0; b < block_us_.size(); ++b) {
        const BlockTimes& t = block_us_[b];
        const double v = k == 0 ? t.us[0] + t.us[1] : t.us[k - 1];
        std::fprintf(stderr, " %zu:%.2f", b, v / double(block_sweeps_));
      }
      std::fprintf(stderr, "\n");
    }
    // the spread of each block's parts: a cost in every sweep or a few long ones
    for (size_t b = 0; b < block_us_.size(); ++b)
      for (int part = 0; part < 2; ++part) {
        char name[64];
        std::snprintf(name, sizeof name, "block %zu %s", b, part == 0 ? "force" : "move");
        stats(name, block_us_[b].samples[part]);
      }
    if (rebuilds_ > 0) {
      static const char* phase[kRebuildPhases] = {"sort", "permute", "pair scan", "pair lists",
                                                  "walls", "sums", "chunks"};
      std::fprintf(stderr, "  rebuild, mean us per rebuild over %ld:", rebuilds_);
      for (int k = 0; k < kRebuildPhases; ++k)
        std::fprintf(stderr, " %s %.1f", phase[k], rebuild_us_[k] / double(rebuilds_));
      std::fprintf(stderr, "\n");
    }
    write_csv();
  }
  void write_csv() const {
    const char* path = std::getenv("SILODYN_STEP_TIMERS_CSV");
    if (path == nullptr || *path == 0) return;
    std::FILE* f = std::fopen(path, "w");
    if (f == nullptr) {
      std::fprintf(stderr, "step timers: cannot write %s\n", path);
      return;
    }
    std::fprintf(f, "sweep_us,gap_us");
    for (size_t c = 0; c < chunk_us_.size(); ++c) std::fprintf(f, ",start%zu_us,work%zu_us,cpu%zu", c, c, c);
    std::fprintf(f, "\n");
    for (size_t k = 0; k < sweep_us_.size(); ++k) {
      std::fprintf(f, "%.2f,%.2f", sweep_us_[k], k == 0 ? 0.0f : gap_us_[k - 1]);
      for (size_t c = 0; c < chunk_us_.size(); ++c)
        if (k < chunk_us_[c].size()) std::fprintf(f, ",%.2f,%.2f,%d", chunk_start_us_[c][k], chunk_us_[c][k], chunk_cpu_[c][k]);
        else std::fprintf(f, ",,,");
      std::fprintf(f, "\n");
    }
    std::fclose(f);
  }

  clock::time_point t0_, last_end_;
  std::vector<uint32_t> first_;
  std::vector<float> sweep_us_, gap_us_;
  std::vector<std::vector<float>> chunk_start_us_, chunk_us_;
  std::vector<std::vector<int16_t>> chunk_cpu_;  // the CPU each chunk ended on
  // each block's in a cache line of its own: as one array of doubles, the blocks at the
  // chunks' common face shared lines written by both threads, which slowed those blocks by a
  // cross-core round trip per timing (the samples' vectors too: their heads are in the line)
  static constexpr size_t kMaxSamples = 20000;  // per block part (the first sweeps')
  struct alignas(64) BlockTimes {
    double us[2] = {0.0, 0.0};
    std::vector<float> samples[2];
  };
  clock::time_point phase_start_;
  double rebuild_us_[kRebuildPhases] = {};
  long rebuilds_ = 0;
  std::vector<BlockTimes> block_us_;
  long block_sweeps_ = 0;
};

}  // namespace silodyn::dem::detail
