// ChunkCrew (private to engine/dem): runs one parallel job on the calling thread and on the
// task arena's workers, and keeps those workers waiting, spinning, for a short while after
// it, so that the next job (the next step's sweep, a few microseconds later) starts on them
// at once.
//
// Why: with a plain tbb::parallel_for per step, the worker often fell asleep in the gap
// between two steps (the truck's step, the reductions, a rebuild's serial parts) and then
// started its chunk 1 to 9 us late on average (per-step timers on the paper's bed on two
// threads), out of a sweep of about 150 us, and its chunk finished that much later.
//
// A job is a body called once on each of up to `width` threads; the body shares out the work
// itself (ChunkClaims in system.cpp), so the result never depends on how many threads came.
// The helpers are ordinary TBB tasks of the caller's arena: nothing runs beyond the arena's
// concurrency, and an arena of one thread never has a helper.
//
// Each job's hand-over is timed: from the caller's publishing it to a waiting helper's seeing
// it, about one cache line's trip between the two cores (handoff_ns). On a VM it tells where
// the host has put the two vCPUs (a proxy on its own scale: 290-340 ns while
// tests/bench/core_lines.cpp's round trip was 380-450 ns, 60 ns at 87-130 ns), which decides
// what pays across the threads' common face (system.cpp, `sweep`), and it changes within
// minutes.
#pragma once

#include <tbb/global_control.h>
#include <tbb/task_arena.h>
#include <tbb/task_group.h>

#include <algorithm>
#include <atomic>
#ifdef SILODYN_STEP_TIMERS
#include <cstdlib>
#include <pthread.h>
#include <sched.h>
#endif
#include <chrono>
#include <cstdint>
#include <exception>
#include <optional>
#include <thread>

namespace silodyn::dem::detail {

inline void cpu_relax() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#else
  std::this_thread::yield();
#endif
}

// The threads a parallel loop here can have: the current arena's concurrency, but no more than
// the process's limit (`tbb::global_control`). The arena's figure alone does not see the limit:
// the implicit arena made under a limit of one thread reports two, and a helper task queued
// for the second never started (the crew's destructor then waited for it forever: dem_micro
// on its first run). The chunks of a sweep are cut for this many threads, too.
inline int usable_threads() {
  const size_t limit = tbb::global_control::active_value(tbb::global_control::max_allowed_parallelism);
  return std::max(1, std::min(tbb::this_task_arena::max_concurrency(), int(std::min<size_t>(limit, 1024))));
}

class ChunkCrew {
 public:
  // How long a helper waits, spinning, for the next job before it returns to TBB.
  static constexpr std::chrono::microseconds kLinger{500};
  // Hand-overs kept for handoff_ns().
  static constexpr int kHandoffs = 16;

  ChunkCrew() {
    for (auto& h : handoffs_) h.store(-1, std::memory_order_relaxed);
  }
  ChunkCrew(const ChunkCrew&) = delete;
  ChunkCrew& operator=(const ChunkCrew&) = delete;
  // Stops the helpers and waits for them, in their arena: a helper task that no worker has
  // started yet is run there by this thread (and returns at once).
  ~ChunkCrew() {
    stop_.store(true, std::memory_order_relaxed);
    if (arena_) arena_->execute([this] { group_.wait(); });
    else group_.wait();
  }

  // The smallest recent hand-over of a job to a helper that was waiting for it, in ns: jobs go
  // to kHandoffs slots by their number, each keeping the last reading made in it (a job that had
  // to start a helper task first takes far longer and is not read); -1 before any. Read by any
  // thread; a helper writes its slot after the job. handoff_override, when 0 or more, is
  // returned instead (for tests, to put the hand-over-gated paths on or off).
  static inline std::atomic<int64_t> handoff_override{-1};
  int64_t handoff_ns() const {
    if (const int64_t o = handoff_override.load(std::memory_order_relaxed); o >= 0) return o;
    int64_t best = -1;
    for (const auto& h : handoffs_) {
      const int64_t v = h.load(std::memory_order_relaxed);
      if (v >= 0 && (best < 0 || v < best)) best = v;
    }
    return best;
  }

  // body() on this thread and on up to width - 1 helpers (at most the arena's concurrency);
  // returns when every call has returned. The first exception of any call is rethrown here.
  template <class F>
  void run(int width, F&& body) {
    width = std::min(width, usable_threads());
    if (width <= 1) {
      body();
      return;
    }
#ifdef SILODYN_STEP_TIMERS
    static thread_local const bool pinned = pin_from_env("SILODYN_PIN_CALLER");
    (void)pinned;
#endif
    Job job;
    job.call = [](void* ctx) { (*static_cast<std::remove_reference_t<F>*>(ctx))(); };
    job.ctx = &body;
    job.seats = width - 1;
    job.seq = seq_.load(std::memory_order_relaxed) + 1;
    job.published = now_ns();
    job_.store(&job, std::memory_order_seq_cst);
    seq_.store(job.seq, std::memory_order_release);
    for (int k = helpers_.load(std::memory_order_acquire); k < width - 1; ++k) {
      if (!arena_) arena_.emplace(tbb::task_arena::attach{});
      helpers_.fetch_add(1, std::memory_order_acq_rel);
      group_.run([this, s = job.seq] { helper(s); });
    }
    std::exception_ptr own;
    try {
      body();
    } catch (...) {
      own = std::current_exception();
    }
    // no helper joins after this; those that did are done once in_job_ is 0 (seq_cst: a helper
    // that raised in_job_ before this store sees the job, one that raises it later sees null)
    job_.store(nullptr, std::memory_order_seq_cst);
    while (in_job_.load(std::memory_order_seq_cst) != 0) cpu_relax();
    if (own) std::rethrow_exception(own);
    if (job.error) std::rethrow_exception(job.error);
  }

 private:
  struct Job {
    void (*call)(void*) = nullptr;
    void* ctx = nullptr;
    uint64_t seq = 0;
    int64_t published = 0;            // now_ns() as it was published
    int seats = 0;                    // helpers that may join
    std::atomic<int> joined{0};
    std::atomic<bool> has_error{false};
    std::exception_ptr error;         // the first helper's exception
  };

  // A helper: joins the job numbered `first` (if it is still on), then each later one, until
  // no job comes for kLinger or the crew stops.
  void helper(uint64_t first) {
#ifdef SILODYN_STEP_TIMERS
    pin_from_env("SILODYN_PIN_HELPERS");
#endif
    uint64_t next = first;
    auto idle_since = std::chrono::steady_clock::now();
    int polls = 0;
    while (!stop_.load(std::memory_order_relaxed)) {
      if (seq_.load(std::memory_order_acquire) >= next) {
        const int64_t seen = now_ns();
        in_job_.fetch_add(1, std::memory_order_seq_cst);
        Job* j = job_.load(std::memory_order_seq_cst);
        if (j != nullptr && j->seq >= next) {
          // (a job published before this helper started waiting for it is no hand-over)
          const bool timed = j->seq == next && next != first;
          const int64_t handoff = std::max<int64_t>(0, seen - j->published);
          const uint64_t slot = j->seq % kHandoffs;
          next = j->seq + 1;
          if (j->joined.fetch_add(1, std::memory_order_relaxed) < j->seats) {
            try {
              j->call(j->ctx);
            } catch (...) {
              if (!j->has_error.exchange(true)) j->error = std::current_exception();
            }
          }
          // after the job, not before it: the store's line is the caller's to read
          if (timed) handoffs_[slot].store(handoff, std::memory_order_relaxed);
        } else {
          next = seq_.load(std::memory_order_acquire) + 1;  // missed it: wait for the next
        }
        in_job_.fetch_sub(1, std::memory_order_seq_cst);
        idle_since = std::chrono::steady_clock::now();
        continue;
      }
      cpu_relax();
      if (++polls % 64 == 0 && std::chrono::steady_clock::now() - idle_since > kLinger) break;
    }
    helpers_.fetch_sub(1, std::memory_order_acq_rel);
  }

#ifdef SILODYN_STEP_TIMERS
  // the diagnostic build's pinning (step_timers.hpp): this thread to the CPU in `var`, if set
  static bool pin_from_env(const char* var) {
    const char* v = std::getenv(var);
    if (v == nullptr) return false;
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(std::atoi(v), &set);
    return pthread_setaffinity_np(pthread_self(), sizeof set, &set) == 0;
  }
#endif

  static int64_t now_ns() {
    return std::chrono::duration_cast<std::chrono::nanoseconds>(
               std::chrono::steady_clock::now().time_since_epoch())
        .count();
  }

  alignas(64) std::atomic<Job*> job_{nullptr};
  std::atomic<uint64_t> seq_{0};
  std::atomic<int> in_job_{0};
  std::atomic<int> helpers_{0};
  std::atomic<bool> stop_{false};
  // by job number, in ns; -1: none yet (lines of their own, apart from the fields above)
  alignas(64) std::atomic<int64_t> handoffs_[kHandoffs];
  std::optional<tbb::task_arena> arena_;  // where the helpers run (set at the first spawn)
  tbb::task_group group_;
};

}  // namespace silodyn::dem::detail
