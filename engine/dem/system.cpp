// DemSystem: particle state (structure of arrays, sorted by cell), the Verlet neighbour lists
// for pairs and walls with contact history that survives rebuilds, the two-pass
// deterministic force loop, the integrator and the runtime guards.
#include <tbb/enumerable_thread_specific.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <memory>
#include <thread>
#include <cmath>
#include <cstring>
#include <limits>
#include <numeric>

#include "dem/contact.hpp"
#include "dem/contact_batch.hpp"
#include "dem/crew.hpp"
#include "dem/dem.hpp"
#include "dem/step_timers.hpp"  // (its timers exist only with SILODYN_STEP_TIMERS)

namespace silodyn::dem {

namespace {

constexpr uint32_t kBlockSize = 256;  // particles per task; fixed so reductions are deterministic
// Blocks a chunk runs before its face's force parts (DemSystem::sweep): while they run, the
// face's lines come over a share at a time (measured, two threads at a 460 ns round trip:
// the order alone +2.2 %, with the prefetches +3 to 4 %; 2, 4, 6, 8 blocks: +2.8, 2.6, 4.1,
// 3.1 %; all before the face: +1.4 %, the next chunk then waits for the face forces).
constexpr uint32_t kLeadBlocks = 6;
// The sweep drops the face's lines from the caches after use (evict_lines) while the threads'
// hand-over (ChunkCrew::handoff_ns) takes at least this long: measured with the two vCPUs far
// apart (a cache line's round trip 330-460 ns, hand-overs 290-340 ns), two threads +1.2 to
// 2.3 %. With them close (87-130 ns, hand-overs 60 ns) a line comes faster from the other core
// than from memory, so the lines stay (the drops forced on there: not measured, session 20).
constexpr int64_t kDropFromHandoffNs = 200;
// prefetch_ahead: from this many particles on (about 6 MB of arrays, six times a core's L2
// here), the particle state this many blocks ahead. One thread, pinned pairs against none:
// 1,000,000 spheres +23 % (two threads +16 %), 50,000 +1 % and +12 % (two runs an hour
// apart), 20,000 +1 %, 10,000 0.995, the paper's 5000 0.985; kAheadBlocks 2 to 6 within 3 %.
constexpr uint32_t kPrefetchFromParticles = 20000;
constexpr uint32_t kAheadBlocks = 3;
static_assert(kBlockSize <= 256, "pair_owner holds a particle's place in its block in one byte");
constexpr uint32_t kNone = std::numeric_limits<uint32_t>::max();
constexpr int kMaxHits = 32;  // wall contacts of one particle at most (more are not computed)

std::string fmt(double v) { return format_number(v, 4); }

// An allocator whose value-initialisation (vector(n), resize(n)) leaves the elements
// uninitialised: the rebuild's new arrays are filled in full by the parallel loops, by the
// thread that will use them, instead of being zeroed first by one thread (measured on the
// paper's bed: a fifth of a two-thread rebuild went to zeroing new arrays).
template <class T>
struct UninitAllocator : std::allocator<T> {
  using value_type = T;
  template <class U>
  struct rebind {
    using other = UninitAllocator<U>;
  };
  UninitAllocator() = default;
  template <class U>
  UninitAllocator(const UninitAllocator<U>&) noexcept {}
  template <class U>
  void construct(U* p) noexcept {
    ::new (static_cast<void*>(p)) U;
  }
  template <class U, class... A>
  void construct(U* p, A&&... a) {
    ::new (static_cast<void*>(p)) U(std::forward<A>(a)...);
  }
  // On cache-line boundaries: a block's run of an array (256 elements) then starts a line,
  // and the arrays' offsets from each other do not change with the allocator's mood. From a
  // page on, also on pages of their own: a core's hardware prefetchers, streaming to an
  // array's end, stop at the page's end instead of taking the first lines of whatever the
  // allocator put next (another array's first block, which the other thread writes: on two
  // threads at a far vCPU placement, the first block's force and move parts took 2 us more
  // for it). Within its first page each array starts at its own offset, a multiple of 64 B
  // (allocations in turn, 320 B apart): with every array at offset 0, a load and an earlier
  // store 4 KiB apart wait for each other (one thread 0.98).
  T* allocate(size_t count) {
    const size_t b = count * sizeof(T);
    if (b < kPage) return static_cast<T*>(::operator new(b, std::align_val_t(64)));
    static std::atomic<uint32_t> turn{0};
    const size_t offset = (turn.fetch_add(1, std::memory_order_relaxed) * 320u) % kPage;
    char* page = static_cast<char*>(::operator new(pages(offset + b), std::align_val_t(kPage)));
    return reinterpret_cast<T*>(page + offset);
  }
  void deallocate(T* p, size_t count) noexcept {
    const size_t b = count * sizeof(T);
    if (b < kPage) return ::operator delete(p, std::align_val_t(64));
    const size_t offset = reinterpret_cast<uintptr_t>(p) % kPage;
    ::operator delete(reinterpret_cast<char*>(p) - offset, pages(offset + b), std::align_val_t(kPage));
  }
  static constexpr size_t kPage = 4096;
  static size_t pages(size_t bytes) { return (bytes + kPage - 1) / kPage * kPage; }
};
template <class T>
using Buffer = std::vector<T, UninitAllocator<T>>;

// Blocks are handed to threads in contiguous runs ("chunks": blocks first[c] to first[c + 1]),
// one per thread of the arena, and a thread takes the chunk with its own index when it is
// free: the same particles go to the same core step after step. On this kind of machine a
// cache line last written by the other core costs 3-5 times a local one (measured: a round
// trip of one line between the two cores 0.5 us, tests/bench/core_lines.cpp), and with blocks handed out dynamically
// about half of every step's data changed cores. Which thread runs a block never changes a
// result: each block writes only its own sums, added up in block order.
struct Chunks {
  std::vector<uint32_t> first;       // n_chunks + 1 block numbers
  std::vector<uint32_t> moved_late;   // per chunk: its blocks first[c] .. moved_late[c] - 1 have
                                      // pairs from earlier chunks' blocks (see DemSystem::sweep)
  std::vector<uint32_t> face_end;      // per chunk: 1 + the highest particle its pairs reach
  std::vector<uint32_t> forced_early;  // per chunk: its blocks forced_early[c] .. first[c + 1] - 1
                                      // may have pairs into later chunks' blocks
  std::vector<uint32_t> of_block;     // the chunk of each block
  std::vector<double> seconds;       // time of each chunk's work since the last split
  std::vector<double> model;         // the cost model of each block at the last split

  int count() const { return static_cast<int>(first.size()) - 1; }

  // New chunks of about equal cost, one per thread of the current arena (at most 64, at most
  // one per block), from a cost model of each block, corrected chunk by chunk by the time the
  // blocks took since the last split (the model cannot see, say, how many listed pairs touch).
  void split(std::vector<double> block_model) {
    const uint32_t nb = static_cast<uint32_t>(block_model.size());
    std::vector<double> cost = block_model;
    const size_t old = seconds.size();
    if (old >= 2 && model.size() == nb && first.size() == old + 1) {
      std::vector<double> per_unit(old, 0.0);  // seconds per unit of model cost
      double sum = 0.0;
      int known = 0;
      for (size_t c = 0; c < old; ++c) {
        double m = 0.0;
        for (uint32_t k = first[c]; k < first[c + 1]; ++k) m += model[k];
        if (m > 0.0 && seconds[c] > 0.0) per_unit[c] = seconds[c] / m, sum += per_unit[c], ++known;
      }
      for (size_t c = 0; c < old && known > 0; ++c) {
        const double u = per_unit[c] > 0.0 ? per_unit[c] : sum / known;
        for (uint32_t k = first[c]; k < first[c + 1]; ++k) cost[k] = block_model[k] * u;
      }
    }
    const int threads = detail::usable_threads();
    const uint32_t n_chunks = std::min<uint32_t>({uint32_t(threads), 64u, std::max(nb, 1u)});
    first.assign(n_chunks + 1, nb);
    first[0] = 0;
    const double total = std::accumulate(cost.begin(), cost.end(), 0.0);
    double sum = 0.0;
    uint32_t c = 1;
    for (uint32_t k = 0; k < nb && c < n_chunks; ++k) {
      // chunk c - 1 ends before block k if that leaves it nearer its share than taking k
      const double target = total * c / n_chunks;
      if (sum + cost[k] - target > target - sum && k > first[c - 1]) first[c++] = k;
      sum += cost[k];
    }
#ifdef SILODYN_STEP_TIMERS
    if (n_chunks == 2 && detail::held_cut() > 0 && detail::held_cut() < nb) first[1] = detail::held_cut();
#endif
    model.swap(block_model);
    seconds.assign(n_chunks, 0.0);
    moved_late.assign(first.begin(), first.end() - 1);
    forced_early.assign(first.begin() + 1, first.end());
    face_end.assign(n_chunks, 0);
    of_block.resize(nb);
    for (uint32_t k = 0; k < n_chunks; ++k)
      for (uint32_t b = first[k]; b < first[k + 1]; ++b) of_block[b] = k;
  }
};

// Which chunks the threads of one parallel run have taken: a thread takes the chunk with its
// own index if it is still free, else the first free one.
class ChunkClaims {
 public:
  explicit ChunkClaims(int n) : n_(n) {}
  bool take(int c) {
    const uint64_t bit = uint64_t(1) << c;
    return (taken_.fetch_or(bit, std::memory_order_relaxed) & bit) == 0;
  }
  int take_own_or_any() {  // -1 when every chunk is taken
    const int own = tbb::this_task_arena::current_thread_index();
    if (own >= 0 && own < n_ && take(own)) return own;
    for (int c = 0; c < n_; ++c)
      if (take(c)) return c;
    return -1;
  }

 private:
  std::atomic<uint64_t> taken_{0};
  int n_;
};

// run(c) for every chunk c, on the crew: each thread takes chunks (its own first) until none
// is left.
template <class F>
void run_chunk_tasks(detail::ChunkCrew& crew, int n_chunks, ChunkClaims& claims, F&& run) {
  crew.run(n_chunks, [&] {
    for (int c; (c = claims.take_own_or_any()) >= 0;) run(c);
  });
}

// f(b) for every block b of independent work, chunk by chunk.
template <class F>
void for_chunks(detail::ChunkCrew& crew, const Chunks& chunks, F&& f) {
  const int n_chunks = chunks.count();
  if (n_chunks <= 1) {
    for (uint32_t b = 0; n_chunks == 1 && b < chunks.first[1]; ++b) f(b);
    return;
  }
  ChunkClaims claims(n_chunks);
  run_chunk_tasks(crew, n_chunks, claims, [&](int c) {
    for (uint32_t b = chunks.first[c]; b < chunks.first[c + 1]; ++b) f(b);
  });
}

using detail::cpu_relax;

// Asks for the cache lines of [p, p + bytes), to read (into L2) or to write, each line once
// (the range need not start on a line). Volatile asm, which the compiler keeps where it is
// written: GCC may treat __builtin_prefetch as free of side effects and delete what holds only
// prefetches (prefetch_ahead, written with it, vanished from the object code, call and all).
inline void prefetch_lines(const void* p, size_t bytes, bool write) {
  const uintptr_t begin = reinterpret_cast<uintptr_t>(p), end = begin + bytes;
  for (uintptr_t a = begin & ~uintptr_t(63); a < end; a += 64) {
    const char* line = reinterpret_cast<const char*>(a);
#if defined(__x86_64__)
    if (write)
      asm volatile("prefetchw %0" : : "m"(*line));
    else
      asm volatile("prefetcht1 %0" : : "m"(*line));
#else
    if (write) __builtin_prefetch(line, 1, 2);
    else __builtin_prefetch(line, 0, 2);
#endif
  }
}

// Drops the cache lines of [p, p + bytes) from every cache (written back first where changed):
// for lines this thread has read and the other core will write next. A line the other core
// wrote and this one read sits in both cores' caches, and the other core's next store to it
// waits for this copy to be taken away, a round trip between the cores (0.3 to 0.9 us at the
// far vCPU placement, build/bin/core_lines) for each; after the drop it fetches the line from
// memory (about 0.17 us) and nothing waits here (clflushopt is not ordered with the later
// stores; no fence: the lines' values do not depend on it, only where they are). Builds for a
// CPU without CLFLUSHOPT (the portable build) skip it.
inline void evict_lines([[maybe_unused]] const void* p, [[maybe_unused]] size_t bytes) {
#if defined(__x86_64__) && defined(__CLFLUSHOPT__)
  if (bytes == 0) return;
  const uintptr_t begin = reinterpret_cast<uintptr_t>(p), end = begin + bytes;
  for (uintptr_t a = begin & ~uintptr_t(63); a < end; a += 64)
    asm volatile("clflushopt %0" : : "m"(*reinterpret_cast<const char*>(a)));
#endif
}

// Triangle meshes: an edge or vertex hit duplicates a face hit of the same wall (or another
// edge hit at the same point). True when hit h of a particle's nh hits (on candidate slots
// `slot`) is such a duplicate: only the face hit (or the first at that point) is kept.
bool duplicate_triangle_hit(const WallElement* elements, const uint32_t* wall_elem,
                            const uint32_t* slot, const WallHit* hits, int nh, int h, double ri) {
  const WallElement& w = elements[wall_elem[slot[h]]];
  if (w.kind != WallKind::Triangle || hits[h].face) return false;
  for (int o = 0; o < nh; ++o) {
    if (o == h) continue;
    const WallElement& wo = elements[wall_elem[slot[o]]];
    if (wo.wall != w.wall || wo.kind != WallKind::Triangle) continue;
    if (hits[o].face) return true;
    if (o < h && (hits[o].point - hits[h].point).squaredNorm() < 1e-18 * ri * ri) return true;
  }
  return false;
}

// A sphere's mass: one expression for every place that needs it (the state holds no masses).
inline double sphere_mass(double density, double r) { return density * 4.0 / 3.0 * kPi * r * r * r; }

// Per-block partial results of the force pass, in cache lines of their own (asked for when
// the block starts: force_block).
struct alignas(64) ForceSums {
  double wf[3] = {0, 0, 0};  // wall force on tank
  double wt[3] = {0, 0, 0};  // wall torque on tank about O
  double elastic = 0.0;
  double damping = 0.0, friction = 0.0;  // J taken out of the relative motion this step
  double max_ov = 0.0, max_ov_frac = 0.0;
  double max_units = 0.0;  // largest |force or torque component| in fixed-point units (bound)
  uint32_t max_ov_id = kNone;
  uint32_t pair_contacts = 0, wall_contacts = 0;
};

// Buffers of the batched linear kernel (contact_batch.hpp), one per worker thread: a block
// fills them and reads them back before it ends, so which thread's buffer it uses does not
// change any result.
struct BatchScratch {
  // One array of the scratch: a view into the arena.
  template <class T>
  struct Lane {
    T* p = nullptr;
    size_t n = 0;
    T* data() const { return p; }
    size_t size() const { return n; }
    T& operator[](size_t k) const { return p[k]; }
  };
  Lane<uint32_t> ci, cj, cp, sep;
  Lane<double> g[14];  // of each contact: x_i - x_j, r_i, r_j, v_i, w_i, the history
  Lane<double> f[9];
  Lane<double> wfrac;  // the walls': each hit's overlap fraction (its particle's last hit)
  Lane<int64_t> r[9];  // each contact's force and torques in fixed-point units
  // The float32 kernel's (ContactPrecision::Float32): its inputs (PairBatchInF's order: g's
  // first eleven in float, then v_j, w_j and the history) over g's memory and its results
  // (PairBatchOutF's order) over r's. A block
  // takes one kernel or the other, and the walls (which use g) come after its pairs.
  Lane<float> gf[20];
  Lane<float> rf[18];
  size_t bytes = 0;    // of the arena
  // Room for n contacts (and 1/8 more, so that a block a little larger than the last does
  // not grow them again). The arrays lie in one page-aligned arena, each an odd number of
  // cache lines after the last, so no two of a kind start at the same offset in a page (a
  // load and an earlier store whose addresses differ by a multiple of 4 KiB wait for each
  // other: with one allocation per array, where they fell was up to the allocator).
  void reserve(size_t n) {
    if (ci.n >= n) return;
    n += n / 8;
    const auto odd_lines = [](size_t b) {
      size_t stride = (b + 63) / 64 * 64;
      return (stride / 64) % 2 == 0 ? stride + 64 : stride;
    };
    const size_t stride = odd_lines(n * 8), stride_f = odd_lines(n * 4);
    const size_t g_bytes = std::max(14 * stride, 20 * stride_f);
    const size_t r_bytes = std::max(9 * stride, 18 * stride_f);
    bytes = 14 * stride + g_bytes + r_bytes;
    arena.reset(static_cast<std::byte*>(::operator new(bytes, std::align_val_t(4096))));
    std::memset(arena.get(), 0, bytes);  // (the pair kernel reads past its count: contact_batch.hpp)
    std::byte* at = arena.get();
    const auto place = [&](auto& lane, std::byte*& where, size_t step) {
      lane.p = reinterpret_cast<decltype(lane.p)>(where);
      lane.n = n;
      where += step;
    };
    place(ci, at, stride), place(cj, at, stride), place(cp, at, stride), place(sep, at, stride);
    std::byte* g_at = at;
    for (auto& v : g) place(v, g_at, stride);
    g_at = at;
    for (auto& v : gf) place(v, g_at, stride_f);
    at += g_bytes;
    for (auto& v : f) place(v, at, stride);
    place(wfrac, at, stride);
    std::byte* r_at = at;
    for (auto& v : r) place(v, r_at, stride);
    r_at = at;
    for (auto& v : rf) place(v, r_at, stride_f);
  }

 private:
  struct Free {
    void operator()(std::byte* p) const { ::operator delete(p, std::align_val_t(4096)); }
  };
  std::unique_ptr<std::byte[], Free> arena;
};

// Scratch of the integration pass (per thread): each particle's terms of a block's sums.
// Page-aligned, its arrays 2240 bytes apart (not 2048: every other one would share its offset
// in the page), so each thread's copy lies the same way against the particle arrays. Where the
// allocator happened to put it had made the force sums' conversion loop 1.5 times slower on
// one of two threads (stores to scratch, loads of force_q a multiple of 4 KiB apart, which
// the core takes for a dependency).
constexpr size_t kMoveLane = kBlockSize + 24;
struct alignas(4096) MoveScratch {
  double fx[kMoveLane], fy[kMoveLane], fz[kMoveLane], tx[kMoveLane], ty[kMoveLane], tz[kMoveLane];
  double ke[kMoveLane], work[kMoveLane], work_abs[kMoveLane], work_gravity[kMoveLane],
      work_drag[kMoveLane], mx[kMoveLane], my[kMoveLane], mz[kMoveLane], disp2[kMoveLane],
      bad[kMoveLane];
};
// One thread's MoveScratch: allocated with its alignment (a thread-specific container
// aligns only to cache lines).
struct MoveScratchSlot {
  std::unique_ptr<MoveScratch> p = std::make_unique<MoveScratch>();
};

// Per-block partial results of the integration pass, as ForceSums.
struct alignas(64) MoveSums {
  double ke = 0.0;
  double work = 0.0;  // of every body force (gravity, frame, drag)
  double work_abs = 0.0;
  double work_gravity = 0.0, work_drag = 0.0;
  double mx[3] = {0, 0, 0};
  double max_disp2 = 0.0;
  uint32_t bad_index = kNone;  // first particle with a non-finite value
};

}  // namespace

// The explicit dashpots: one contact alone is stable (and does not overshoot) for
// c dt / m* <= 1, but a particle in a bed sums the dashpots of all its contacts. Measured on a
// 400-sphere bed three layers deep and on the paper's 5000-sphere bed: at c dt / m* = 0.74
// (tangential, 3.5 c_t) or 0.85 (normal) the bed never comes to rest (particles jitter at up to
// 0.6 m/s, spinning); at 0.5 both settle to rest. Hence half the one-contact limit.
constexpr double kDashpotMargin = 0.5;

StabilityLimit stability_limit(const ContactLaw& law, double min_mass, double min_radius) {
  const double m_star = 0.5 * min_mass;
  StabilityLimit out{std::numeric_limits<double>::infinity(), ""};
  auto consider = [&](double dt_max, const std::string& why) {
    if (dt_max < out.dt_max) out = {dt_max, why};
  };
  if (law.model == NormalModel::Linear) {
    const double w_n = std::sqrt(law.k_n / m_star);
    consider(0.1 * kPi / w_n, "normal spring: dt <= 0.1 pi / omega_n, omega_n = sqrt(k_n / m*) = " +
                                  fmt(w_n) + " rad/s (k_n = " + fmt(law.k_n) +
                                  " N/m, m* = " + fmt(m_star) + " kg, lightest pair)");
    if (law.tangential()) {
      const double w_t = std::sqrt(3.5 * law.k_t / m_star);
      consider(0.1 * kPi / w_t,
               "tangential spring: dt <= 0.1 pi / omega_t, omega_t = sqrt(3.5 k_t / m*) = " +
                   fmt(w_t) + " rad/s (k_t = " + fmt(law.k_t) + " N/m, m* = " + fmt(m_star) +
                   " kg)");
      if (law.c_t > 0.0)
        consider(kDashpotMargin * m_star / (3.5 * law.c_t),
                 "tangential dashpot: dt <= 0.5 m* / (3.5 c_t) (c_t = " + fmt(law.c_t) + " N s/m, m* = " +
                     fmt(m_star) + " kg)");
    }
    if (law.c_n > 0.0)
      consider(kDashpotMargin * m_star / law.c_n,
               "normal dashpot: dt <= 0.5 m* / c_n (c_n = " + fmt(law.c_n) + " N s/m, m* = " + fmt(m_star) + " kg)");
  } else {
    const double nu = law.poisson_ratio;
    const double e_star = law.youngs_modulus / (2.0 * (1.0 - nu * nu));
    const double r_star = 0.5 * min_radius;
    const double v_ref = 2.0;
    const double t_c = 2.87 * std::pow(m_star * m_star / (r_star * e_star * e_star * v_ref), 0.2);
    consider(0.1 * t_c, "Hertz contact time t_c = 2.87 (m*^2/(R* E*^2 v))^(1/5) = " + fmt(t_c) +
                            " s at v = 2 m/s (E = " + fmt(law.youngs_modulus) +
                            " Pa, m* = " + fmt(m_star) + " kg): dt <= t_c / 10");
  }
  return out;
}

struct DemSystem::Impl {
  // ---- description (immutable after construction) ----
  Tank tank;
  ContactLaw law;
  DemSettings settings;
  StabilityLimit limit;
  std::vector<double> densities;
  bool has_tangential = false, has_rolling = false;
  double skin = 0.0, r_max = 0.0, r_mean = 0.0, total_mass = 0.0;

  // ---- particle state, SoA, in cell order ----
  uint32_t n = 0;
  Buffer<double> px, py, pz, vx, vy, vz, wx, wy, wz;
  // m (sphere_mass of the material's density and r), 1 / m, I = 0.4 m r^2 and 1 / I: computed
  // where used, from the same expression, so always the same bits
  Buffer<double> rad;
  Buffer<uint32_t> id, material, index_of_id;
  // positions at the last neighbour build, rounded to float (relative error <= 2^-24: the
  // rebuild test allows for it, `disp_margin`)
  std::vector<float> bx, by, bz;
  double disp_margin = 0.0;  // bound on |x - x_build| - |x - (float) x_build|

  // ---- neighbour lists (CSR) and histories ----
  Buffer<uint32_t> pair_begin, pair_j;
  // owner of each pair less its block's first particle (a block has 256: one byte); for flat
  // loops over a block's pairs
  Buffer<uint8_t> pair_owner;
  Buffer<double> pair_hist, pair_roll;  // 3 per pair each
  // The tangential history in float instead of pair_hist while the float32 kernel runs
  // (float_history(): it reads and writes floats, so storing them rounds nothing; half the
  // bytes). set_settle_damping and clear_settle_damping move it from one to the other.
  Buffer<float> pair_hist_f;
  // The float32 kernel's records of the velocities and spins (detail::kRecord floats per
  // particle, contact_batch.hpp), while it runs (float_kernel()): written with the velocities,
  // by move_block; records_fresh false when something else changed the velocities or the
  // order (the next step writes them all first).
  Buffer<float> records;
  bool records_fresh = false;
  bool drop_face_lines = false;  // sweep: the face's lines dropped after use (kDropFromHandoffNs)
  // Each particle's sums of its contact forces and torques (6 per particle), in fixed point
  // (contact_batch.hpp, to_units): the force in units of fq_unit_f N, the torque in
  // fq_unit_t N m. Integer sums do not depend on the order of the additions, so a block adds
  // each pair's force to both particles wherever they lie (no per-pair reaction storage, no
  // reverse lists) and the results stay the same for any thread count. Zero between steps:
  // the move part reads and clears them.
  Buffer<int64_t> force_q;
  double fq_scale_f = 1.0, fq_scale_t = 1.0, fq_unit_f = 1.0, fq_unit_t = 1.0;
  // per chunk: reactions for particles of later chunks (another thread's), from its last
  // blocks; added by the receiving chunk before it moves its first blocks
  std::vector<detail::CrossList> cross;
  uint32_t max_listed = 0;  // longest pair list of one particle
  // 0: apart, and the history is zero. One byte: the loops that store it take restrict
  // pointers (a char store may alias anything, and made the compiler reload every array pointer
  // of the inlined force loop).
  Buffer<uint8_t> pair_touch;
  Buffer<uint32_t> wall_begin, wall_elem;
  Buffer<double> wall_hist, wall_roll;  // 3 per wall candidate each
  // per wall candidate: its particle's place in its block (as pair_owner); per block: 1 when
  // all its particles' candidates are planes (and at most kMaxHits each), so that wall_batch
  // tests them in one flat loop
  Buffer<uint8_t> wall_owner;
  std::vector<uint8_t> planes_only;
  // The contact history a bed came with (Bed::pair_*, Bed::wall_*; particle ids, sorted), for
  // the first rebuild to take over; emptied by it.
  struct BedContact {
    uint32_t a, b;  // pair: ids, a < b; wall: id, element
    double h[3], r[3];
    bool operator<(const BedContact& o) const { return a != o.a ? a < o.a : b < o.b; }
  };
  std::vector<BedContact> bed_pairs, bed_walls;
  static const BedContact* find(const std::vector<BedContact>& v, uint32_t a, uint32_t b) {
    const BedContact key{a, b, {}, {}};
    const auto it = std::lower_bound(v.begin(), v.end(), key);
    return it != v.end() && it->a == a && it->b == b ? &*it : nullptr;
  }

  // ---- grid fixed to the tank ----
  double cell = 0.0;
  Vec3 grid_lo = Vec3::Zero();
  int nc[3] = {1, 1, 1};
  // Cell order: the axis with the most cells varies slowest, the one with the fewest fastest.
  // A block's neighbours then lie within one slab of cells across the tank's short section,
  // so blocks far apart share no pairs, and the threads' chunks (runs of blocks) meet across
  // the smallest face (on the paper's box: 2 x 0.5 m instead of the bed's 3 x 2 m top).
  int ax[3] = {2, 1, 0};
  double inv_edge[3] = {1, 1, 1};
  std::vector<uint32_t> global_elems;             // Plane elements: checked for everyone
  std::vector<uint32_t> elem_cell_begin, elem_cell_list;  // finite elements binned in cells

  // ---- time, guards, energy ----
  double t = 0.0;
  uint64_t step_count = 0, rebuilds = 0;
  bool need_rebuild = true;
  bool primed = false;  // v holds v_{n-1/2} (true) or v_0 (false)
  double body_work = 0.0, body_work_abs = 0.0;
  double energy0 = -1.0;
  EnergyLedger ledger;  // since the start or the end of settling (increments up to t_n+1)
  double ledger_e0 = 0.0;
  bool ledger_started = false;
  double settle_zeta = -1.0, drag_rate = 0.0;
  bool settling = false;  // between set_settle_damping and clear_settle_damping

  std::vector<ForceSums> fsums;
  Chunks chunks;  // the threads' runs of blocks, set at each rebuild
  tbb::enumerable_thread_specific<BatchScratch> batch;
  std::vector<MoveSums> msums;
  tbb::enumerable_thread_specific<MoveScratchSlot> move_scratch;  // per thread, as `batch`
#ifdef SILODYN_STEP_TIMERS
  detail::StepTimers timers;  // step_timers.hpp: a diagnostic build only
#endif
  // the threads of the parallel loops (last: its helpers stop before anything else goes)
  detail::ChunkCrew crew;

  uint32_t n_blocks() const { return (n + kBlockSize - 1) / kBlockSize; }
  double mass_of(uint32_t i) const { return sphere_mass(densities[material[i]], rad[i]); }
  // the float32 kernel runs (outside settling: a settled bed is the same in either precision,
  // and so is its cache key, bed_key)
  bool float_kernel() const { return settings.contact_precision == ContactPrecision::Float32 && !settling; }
  // the pairs' tangential history is in pair_hist_f
  bool float_history() const { return has_tangential && float_kernel(); }
  // moves the history to the buffer float_history() asks for, after `settling` changed: the
  // float kernel rounds the double history to float as it reads it, so the bits are those of
  // a step that read pair_hist
  void place_history() {
    records_fresh = false;  // (not written while settling)
    if (float_history() && !pair_hist.empty()) {
      Buffer<float> f(pair_hist.size());
      for (size_t k = 0; k < f.size(); ++k) f[k] = float(pair_hist[k]);
      pair_hist_f.swap(f);
      Buffer<double>().swap(pair_hist);
    } else if (!float_history() && !pair_hist_f.empty()) {
      Buffer<double> d(pair_hist_f.size());
      for (size_t k = 0; k < d.size(); ++k) d[k] = double(pair_hist_f[k]);
      pair_hist.swap(d);
      Buffer<float>().swap(pair_hist_f);
    }
  }

  // Bytes held by the state, the lists, the grid and the scratch (capacities, not sizes), by
  // part (DemSystem::MemoryParts).
  DemSystem::MemoryParts memory_parts() const {
    DemSystem::MemoryParts m;
    const auto bytes = [](const auto& v) { return v.capacity() * sizeof(v[0]); };
    const auto add = [&](size_t& to, const auto&... v) { ((to += bytes(v)), ...); };
    add(m.particles, px, py, pz, vx, vy, vz, wx, wy, wz, rad, id, material, index_of_id, bx, by,
        bz, records, densities);
    add(m.force_sums, force_q);
    add(m.pair_lists, pair_begin, pair_j, pair_touch, pair_owner);
    add(m.pair_history, pair_hist, pair_hist_f, pair_roll);
    add(m.wall_lists, wall_begin, wall_elem, wall_owner, planes_only);
    add(m.wall_history, wall_hist, wall_roll);
    add(m.grid, global_elems, elem_cell_begin, elem_cell_list);
    for (const auto& c : cross) add(m.scratch, c.q, c.f);
    add(m.scratch, fsums, msums);
    for (const BatchScratch& sc : batch) m.scratch += sc.bytes;
    m.scratch += move_scratch.size() * sizeof(MoveScratch);
    return m;
  }

  // ---------------------------------------------------------------------------------------
  void init_grid() {
    cell = 2.0 * r_max + skin;
    const Vec3 lo = tank.lo - Vec3::Constant(cell);
    const Vec3 hi = tank.hi + Vec3::Constant(cell);
    grid_lo = lo;
    for (int d = 0; d < 3; ++d) {
      const double extent = hi[d] - lo[d];
      nc[d] = std::max(1, static_cast<int>(std::floor(extent / cell)));
      // Cap the grid size; beyond this cells just get larger than needed.
      while (static_cast<double>(nc[0]) * nc[1] * nc[2] > 4.0e7 && nc[d] > 1) nc[d] /= 2;
    }
    for (int d = 0; d < 3; ++d) inv_edge[d] = nc[d] / (hi[d] - lo[d]);  // edge >= cell
    ax[0] = 0, ax[1] = 1, ax[2] = 2;
    std::stable_sort(ax, ax + 3, [this](int a, int b) { return nc[a] > nc[b]; });
    // Bin finite wall elements into every cell their box (grown by r_max + skin) touches. A
    // tank of planes only (a box without baffles) keeps no bins: their offsets, one per cell of
    // the whole tank, were 8 B per particle at 50,000 spheres in a 30 m box, all zero.
    for (uint32_t e = 0; e < tank.elements.size(); ++e)
      if (tank.elements[e].kind == WallKind::Plane) global_elems.push_back(e);
    std::vector<uint32_t>().swap(elem_cell_begin), std::vector<uint32_t>().swap(elem_cell_list);
    if (global_elems.size() == tank.elements.size()) return;
    const size_t ncells = static_cast<size_t>(nc[0]) * nc[1] * nc[2];
    std::vector<std::vector<uint32_t>> bins(ncells);
    for (uint32_t e = 0; e < tank.elements.size(); ++e) {
      const WallElement& w = tank.elements[e];
      if (w.kind == WallKind::Plane) continue;
      Vec3 blo, bhi;
      wall_bounds(w, blo, bhi);
      int c0[3], c1[3];
      for (int d = 0; d < 3; ++d) {
        c0[d] = cell_coord(blo[d] - r_max - skin, d);
        c1[d] = cell_coord(bhi[d] + r_max + skin, d);
      }
      for (int k = c0[2]; k <= c1[2]; ++k)
        for (int j = c0[1]; j <= c1[1]; ++j)
          for (int i = c0[0]; i <= c1[0]; ++i) bins[cell_index(i, j, k)].push_back(e);
    }
    elem_cell_begin.assign(ncells + 1, 0);
    for (size_t c = 0; c < ncells; ++c)
      elem_cell_begin[c + 1] = elem_cell_begin[c] + static_cast<uint32_t>(bins[c].size());
    elem_cell_list.resize(elem_cell_begin[ncells]);
    for (size_t c = 0; c < ncells; ++c)
      std::copy(bins[c].begin(), bins[c].end(), elem_cell_list.begin() + elem_cell_begin[c]);
  }

  int cell_coord(double x, int d) const {
    const double f = (x - grid_lo[d]) * inv_edge[d];
    if (!(f >= 0.0)) return 0;  // also NaN
    if (f >= nc[d]) return nc[d] - 1;
    return static_cast<int>(f);
  }
  size_t cell_index(int i, int j, int k) const {
    const int c[3] = {i, j, k};
    return (static_cast<size_t>(c[ax[0]]) * nc[ax[1]] + c[ax[1]]) * nc[ax[2]] + c[ax[2]];
  }
  size_t cell_of(uint32_t p) const {
    return cell_index(cell_coord(px[p], 0), cell_coord(py[p], 1), cell_coord(pz[p], 2));
  }

  // ---------------------------------------------------------------------------------------
  // f(i) for every particle, block by block in the threads' chunks (for_chunks): each
  // particle's data written by the core that will use it.
  template <class F>
  void for_particles(F&& f) {
    for_chunks(crew, chunks, [&](uint32_t b) {
      for (uint32_t i = b * kBlockSize, end = std::min(n, (b + 1) * kBlockSize); i < end; ++i) f(i);
    });
  }

  // blocks with wall candidates (planes: only those whose candidates are all planes)
  uint32_t wall_blocks(bool planes) const {
    uint32_t c = 0;
    for (uint32_t b = 0; b < planes_only.size(); ++b) {
      const uint32_t i0 = b * kBlockSize, i1 = std::min(n, (b + 1) * kBlockSize);
      c += wall_begin[i1] > wall_begin[i0] && (!planes || planes_only[b]);
    }
    return c;
  }

  // block b's records from its velocities and spins
  void pack_block_records(uint32_t b) {
    const uint32_t begin = b * kBlockSize, end = std::min(n, (b + 1) * kBlockSize);
    detail::pack_records(end - begin, vx.data() + begin, vy.data() + begin, vz.data() + begin,
                         wx.data() + begin, wy.data() + begin, wz.data() + begin,
                         records.data() + size_t(detail::kRecord) * begin);
  }

  // Sort particles by cell, rebuild pair and wall lists, carry contact history over.
  void rebuild() {
    const size_t ncells = static_cast<size_t>(nc[0]) * nc[1] * nc[2];
    if (chunks.first.empty() || chunks.first.back() != n_blocks()) {  // first rebuild
      chunks.split(std::vector<double>(n_blocks(), 1.0));
      cross.resize(chunks.count());
    }
    using Phase = detail::RebuildPhase;
#ifdef SILODYN_STEP_TIMERS
    timers.begin_rebuild();
    const auto phase = [&](Phase k) { timers.rebuild_phase(k); };  // phase k ends
#else
    const auto phase = [](Phase) {};
#endif
    // 1. counting sort by cell (stable, so the order is a pure function of the state)
    std::vector<uint32_t> cell_of_old(n);
    for_particles([&](uint32_t p) { cell_of_old[p] = static_cast<uint32_t>(cell_of(p)); });
    std::vector<uint32_t> cell_start(ncells + 1, 0);  // particles sorted by cell
    for (uint32_t p = 0; p < n; ++p) ++cell_start[cell_of_old[p] + 1];
    for (size_t c = 0; c < ncells; ++c) cell_start[c + 1] += cell_start[c];
    std::vector<uint32_t> old_of_new(n), fill(cell_start.begin(), cell_start.end() - 1);
    for (uint32_t p = 0; p < n; ++p) old_of_new[fill[cell_of_old[p]]++] = p;
    phase(Phase::Sort);
    permute_particles(old_of_new);
#ifdef SILODYN_STEP_TIMERS
    for (uint32_t k = 0; k < detail::page_shift(); ++k) Buffer<char>(UninitAllocator<char>::kPage);
#endif
    phase(Phase::Permute);

    // 2. pair list: for each i, neighbours j > i within r_i + r_j + skin
    std::vector<uint32_t> count(n + 1, 0);
    Buffer<uint32_t> new_begin(n + 1);
    new_begin[0] = 0;
    // Particles are sorted by cell, so a cell before i's own (in index order) holds only
    // particles before i: the scan visits i's own cell and the 13 after it (half shell).
    // The cells of a row along the fastest axis are adjacent in cell order, so their particles
    // are one run: the half shell is five runs (the rest of i's row, the next row, and the
    // three rows of the next slab).
    // The runs of i's half shell (up to five: [lo, hi) of particle indices, lo > i) and the
    // number of candidates in them.
    struct Runs {
      uint32_t lo[5], hi[5];
      int count = 0;
      uint32_t candidates = 0;
    };
    const auto half_shell = [&](uint32_t i) {
      Runs r;
      const int cc[3] = {cell_coord(px[i], 0), cell_coord(py[i], 1), cell_coord(pz[i], 2)};
      // cell coordinates along the slowest (a), middle (m) and fastest (f) axis of cell order;
      // plain integers, not an array indexed by axis (its stores and wider reloads stalled)
      const int ca = cc[ax[0]], cm = cc[ax[1]], cf = cc[ax[2]];
      const int na = nc[ax[0]], nm = nc[ax[1]], nf = nc[ax[2]];
      const int f_hi = std::min(nf - 1, cf + 1);
      for (int ga = ca; ga <= std::min(na - 1, ca + 1); ++ga)
        for (int gm = ga == ca ? cm : std::max(0, cm - 1); gm <= std::min(nm - 1, cm + 1); ++gm) {
          const int f_lo = (ga == ca && gm == cm) ? cf : std::max(0, cf - 1);
          const size_t row = (static_cast<size_t>(ga) * nm + gm) * nf;
          const uint32_t lo = std::max(cell_start[row + f_lo], i + 1), hi = cell_start[row + f_hi + 1];
          if (lo >= hi) continue;
          r.lo[r.count] = lo, r.hi[r.count] = hi, ++r.count;
          r.candidates += hi - lo;
        }
      return r;
    };
    // one scan: each block's neighbours to its own buffer, copied into place after the counts.
    // Each candidate is written and the end moved on only if it is near (no branch on the
    // distance: about one candidate in six is a neighbour).
    const uint32_t nb = n_blocks();
    std::vector<std::vector<uint32_t>> block_j(nb);
    const double* __restrict sx = px.data();
    const double* __restrict sy = py.data();
    const double* __restrict sz = pz.data();
    const double* __restrict sr = rad.data();
    const double skin_now = skin;
    for_chunks(crew, chunks, [&](uint32_t b) {
      const uint32_t end = std::min(n, (b + 1) * kBlockSize);
      std::vector<uint32_t>& found = block_j[b];
      size_t m = 0;
      for (uint32_t i = b * kBlockSize; i < end; ++i) {
        const Runs r = half_shell(i);
        if (found.size() < m + r.candidates + 8)  // 8: the vector loop's stores
          found.resize(std::max(2 * found.size(), m + r.candidates + 256));
        uint32_t* __restrict out = found.data();
        const size_t before = m;
        const double xi = sx[i], yi = sy[i], zi = sz[i], ri = sr[i];
#ifdef SILODYN_COMPACT_AVX512
        // eight candidates at a time (the lanes past the run's end masked off), the same
        // arithmetic as the loop below; the near ones packed with compress
        const __m512d vxi = _mm512_set1_pd(xi), vyi = _mm512_set1_pd(yi), vzi = _mm512_set1_pd(zi);
        const __m512d vri = _mm512_set1_pd(ri), vskin = _mm512_set1_pd(skin_now);
        const __m256i lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        for (int k = 0; k < r.count; ++k)
          for (uint32_t q0 = r.lo[k]; q0 < r.hi[k]; q0 += 8) {
            const uint32_t left = r.hi[k] - q0;
            const __mmask8 in = left >= 8 ? __mmask8(0xff) : __mmask8((1u << left) - 1u);
            const __m512d dx = _mm512_sub_pd(vxi, _mm512_maskz_loadu_pd(in, sx + q0));
            const __m512d dy = _mm512_sub_pd(vyi, _mm512_maskz_loadu_pd(in, sy + q0));
            const __m512d dz = _mm512_sub_pd(vzi, _mm512_maskz_loadu_pd(in, sz + q0));
            const __m512d cut = _mm512_add_pd(_mm512_add_pd(vri, _mm512_maskz_loadu_pd(in, sr + q0)), vskin);
            __m512d d2 = _mm512_mul_pd(dy, dy);
            d2 = _mm512_fmadd_pd(dx, dx, d2);
            d2 = _mm512_fmadd_pd(dz, dz, d2);
            const __mmask8 near = _mm512_mask_cmp_pd_mask(in, d2, _mm512_mul_pd(cut, cut), _CMP_LT_OQ);
            const __m256i vq = _mm256_add_epi32(_mm256_set1_epi32(static_cast<int>(q0)), lanes);
            _mm256_storeu_si256(reinterpret_cast<__m256i*>(out + m), _mm256_maskz_compress_epi32(near, vq));
            m += static_cast<uint32_t>(__builtin_popcount(near));
          }
#else
        for (int k = 0; k < r.count; ++k)
          for (uint32_t q = r.lo[k]; q < r.hi[k]; ++q) {
            const double dx = xi - sx[q], dy = yi - sy[q], dz = zi - sz[q];
            const double cut = ri + sr[q] + skin_now;
            out[m] = q;
            m += dx * dx + dy * dy + dz * dz < cut * cut;
          }
#endif
        count[i] = static_cast<uint32_t>(m - before);
      }
      found.resize(m);
    });
    max_listed = 0;
    for (uint32_t i = 0; i < n; ++i) {
      new_begin[i + 1] = new_begin[i] + count[i];
      max_listed = std::max(max_listed, count[i]);
    }
    const uint32_t npairs = new_begin[n];
    // (all filled in full by the loop below, in parallel)
    Buffer<uint32_t> new_j(npairs);
    const bool hist_f = float_history();
    Buffer<double> new_hist(has_tangential && !hist_f ? 3 * size_t(npairs) : 0);
    Buffer<float> new_hist_f(hist_f ? 3 * size_t(npairs) : 0);
    Buffer<double> new_roll(has_rolling ? 3 * size_t(npairs) : 0);
    Buffer<uint8_t> new_touch(npairs);
    phase(Phase::PairScan);
    pair_owner.resize(npairs);
    const bool had_pairs = pair_begin.size() == size_t(n) + 1;
    for_chunks(crew, chunks, [&](uint32_t b) {
      const uint32_t begin = b * kBlockSize, end = std::min(n, (b + 1) * kBlockSize);
      std::copy(block_j[b].begin(), block_j[b].end(), new_j.begin() + new_begin[begin]);
      block_j[b].clear();  // (its capacity serves the wall scan below)
      // "may hold history": cleared on the first step apart
      std::fill(new_touch.begin() + new_begin[begin], new_touch.begin() + new_begin[end], uint8_t(1));
      for (uint32_t i = begin; i < end; ++i) {
        std::fill(pair_owner.begin() + new_begin[i], pair_owner.begin() + new_begin[i + 1],
                  static_cast<uint8_t>(i % kBlockSize));
        // (the scan visits the half shell's runs in index order: already sorted)
        if (!has_tangential && !has_rolling) continue;
        // carry history over from the old list (old indices); none: zero
        for (uint32_t p = new_begin[i]; p < new_begin[i + 1]; ++p) {
          double h[3] = {0, 0, 0}, hr[3] = {0, 0, 0};
          if (had_pairs) {
            const uint32_t oi = old_of_new[i], oj = old_of_new[new_j[p]];
            const uint32_t owner = std::min(oi, oj), other = std::max(oi, oj);
            const double sign = oi < oj ? 1.0 : -1.0;
            for (uint32_t op = pair_begin[owner]; op < pair_begin[owner + 1]; ++op) {
              if (pair_j[op] != other) continue;
              for (int d = 0; d < 3; ++d) {
                if (has_tangential)
                  h[d] = sign * (hist_f ? double(pair_hist_f[3 * size_t(op) + d]) : pair_hist[3 * size_t(op) + d]);
                if (has_rolling) hr[d] = sign * pair_roll[3 * size_t(op) + d];
              }
              break;
            }
          } else if (!bed_pairs.empty()) {  // the bed's, held by the lower id
            const uint32_t a = id[i], b2 = id[new_j[p]];
            if (const BedContact* c = find(bed_pairs, std::min(a, b2), std::max(a, b2))) {
              const double sign = a < b2 ? 1.0 : -1.0;
              for (int d = 0; d < 3; ++d) h[d] = sign * c->h[d], hr[d] = sign * c->r[d];
            }
          }
          for (int d = 0; d < 3; ++d) {
            if (has_tangential) {
              if (hist_f) new_hist_f[3 * size_t(p) + d] = float(h[d]);
              else new_hist[3 * size_t(p) + d] = h[d];
            }
            if (has_rolling) new_roll[3 * size_t(p) + d] = hr[d];
          }
        }
      }
    });
    phase(Phase::PairLists);
    // 3. wall candidates: one scan into each block's buffer (as the pairs), then in place
    const auto scan_walls = [&](uint32_t i, std::vector<uint32_t>& found) {
      const Vec3 c(px[i], py[i], pz[i]);
      const double lim = rad[i] + skin;
      for (uint32_t e : global_elems) {  // planes (wall_distance's formula, without the call)
        const WallElement& w = tank.elements[e];
        if ((c - w.origin).dot(w.n) < lim) found.push_back(e);
      }
      if (elem_cell_begin.empty()) return;  // (planes only)
      const size_t cc = cell_of(i);
      for (uint32_t k = elem_cell_begin[cc]; k < elem_cell_begin[cc + 1]; ++k) {
        const uint32_t e = elem_cell_list[k];
        if (wall_distance(tank.elements[e], c) < lim) found.push_back(e);
      }
    };
    std::vector<uint32_t> wcount(n, 0);
    Buffer<uint32_t> new_wbegin(n + 1);
    new_wbegin[0] = 0;
    for_chunks(crew, chunks, [&](uint32_t b) {
      const uint32_t end = std::min(n, (b + 1) * kBlockSize);
      std::vector<uint32_t>& found = block_j[b];  // emptied by the pair copy above
      for (uint32_t i = b * kBlockSize; i < end; ++i) {
        const size_t before = found.size();
        scan_walls(i, found);
        wcount[i] = static_cast<uint32_t>(found.size() - before);
      }
    });
    for (uint32_t i = 0; i < n; ++i) new_wbegin[i + 1] = new_wbegin[i] + wcount[i];
    const uint32_t nw = new_wbegin[n];
    // (all filled in full by the loop below, in parallel)
    Buffer<uint32_t> new_welem(nw);
    Buffer<uint8_t> new_wowner(nw);
    Buffer<double> new_whist(has_tangential ? 3 * size_t(nw) : 0);
    Buffer<double> new_wroll(has_rolling ? 3 * size_t(nw) : 0);
    const bool had_walls = wall_begin.size() == size_t(n) + 1;
    planes_only.assign(nb, 0);
    for_chunks(crew, chunks, [&](uint32_t b) {
      const uint32_t begin = b * kBlockSize, end = std::min(n, (b + 1) * kBlockSize);
      std::copy(block_j[b].begin(), block_j[b].end(), new_welem.begin() + new_wbegin[begin]);
      std::vector<uint32_t>().swap(block_j[b]);
      bool planes = true;
      for (uint32_t i = begin; i < end; ++i) {
        std::sort(new_welem.begin() + new_wbegin[i], new_welem.begin() + new_wbegin[i + 1]);
        planes = planes && new_wbegin[i + 1] - new_wbegin[i] <= uint32_t(kMaxHits);
        for (uint32_t p = new_wbegin[i]; p < new_wbegin[i + 1]; ++p) {
          new_wowner[p] = static_cast<uint8_t>(i - begin);
          planes = planes && tank.elements[new_welem[p]].kind == WallKind::Plane;
        }
        if (!has_tangential && !has_rolling) continue;
        const uint32_t oi = old_of_new[i];
        for (uint32_t p = new_wbegin[i]; p < new_wbegin[i + 1]; ++p) {
          double h[3] = {0, 0, 0}, hr[3] = {0, 0, 0};  // none carried over: zero
          const uint32_t ob = had_walls ? wall_begin[oi] : 0, oe = had_walls ? wall_begin[oi + 1] : 0;
          for (uint32_t op = ob; op < oe; ++op) {
            if (wall_elem[op] != new_welem[p]) continue;
            for (int d = 0; d < 3; ++d) {
              if (has_tangential) h[d] = wall_hist[3 * size_t(op) + d];
              if (has_rolling) hr[d] = wall_roll[3 * size_t(op) + d];
            }
            break;
          }
          if (!had_walls && !bed_walls.empty())  // the bed's
            if (const BedContact* c = find(bed_walls, id[i], new_welem[p]))
              for (int d = 0; d < 3; ++d) h[d] = c->h[d], hr[d] = c->r[d];
          for (int d = 0; d < 3; ++d) {
            if (has_tangential) new_whist[3 * size_t(p) + d] = h[d];
            if (has_rolling) new_wroll[3 * size_t(p) + d] = hr[d];
          }
        }
      }
      planes_only[b] = planes;
    });
    std::vector<BedContact>().swap(bed_pairs);  // taken over
    std::vector<BedContact>().swap(bed_walls);
    pair_begin.swap(new_begin);
    pair_j.swap(new_j);
    pair_hist.swap(new_hist);
    pair_hist_f.swap(new_hist_f);
    pair_roll.swap(new_roll);
    pair_touch.swap(new_touch);
    wall_begin.swap(new_wbegin);
    wall_elem.swap(new_welem);
    wall_owner.swap(new_wowner);
    wall_hist.swap(new_whist);
    wall_roll.swap(new_wroll);
    phase(Phase::Walls);
    // 4. force sums (zero between steps; the scale may change with r_max)
    force_q.resize(6 * size_t(n));
    set_force_units();
    // 5. remember where particles were (and the force sums zeroed, by the thread that will use
    // them)
    bx.resize(n), by.resize(n), bz.resize(n);
    std::vector<double> far_of_block(nb, 0.0);  // largest |coordinate|
    for_chunks(crew, chunks, [&](uint32_t b) {
      const uint32_t begin = b * kBlockSize, end = std::min(n, (b + 1) * kBlockSize);
      double far = 0.0;
      for (uint32_t i = begin; i < end; ++i) {
        far = std::max({far, std::abs(px[i]), std::abs(py[i]), std::abs(pz[i])});
        bx[i] = static_cast<float>(px[i]), by[i] = static_cast<float>(py[i]), bz[i] = static_cast<float>(pz[i]);
      }
      std::fill(force_q.begin() + 6 * size_t(begin), force_q.begin() + 6 * size_t(end), int64_t(0));
      far_of_block[b] = far;
    });
    const double far =  // (no blocks: an empty cargo)
        far_of_block.empty() ? 0.0 : *std::max_element(far_of_block.begin(), far_of_block.end());
    disp_margin = std::sqrt(3.0) * far * 0x1p-24;
    phase(Phase::Sums);
    // 6. the threads' chunks for the steps to the next rebuild
    rechunk();
    phase(Phase::Chunks);
    ++rebuilds;
    need_rebuild = false;
  }

  // Chunks of equal cost from a model of each block's cost in TSC ticks (from profiles of the
  // two passes: about 40 per particle, 33 per listed pair, 17 more for a particle with wall
  // candidates); each chunk's first blocks that may have pairs from an earlier chunk's
  // blocks (those up to the highest block an earlier block's pairs reach) and its last blocks
  // that may have pairs into a later chunk (from the first block whose pairs reach past it).
  void rechunk() {
    const uint32_t nb = n_blocks();
    std::vector<double> model(nb, 0.0);
    std::vector<uint32_t> reach_j(nb, 0);  // 1 + the highest particle a pair of each block reaches
    for_chunks(crew, chunks, [&](uint32_t b) {
      double m = 0.0;
      uint32_t rj = 0;
      for (uint32_t i = b * kBlockSize, end = std::min(n, (b + 1) * kBlockSize); i < end; ++i) {
        const uint32_t listed = pair_begin[i + 1] - pair_begin[i];
        m += 40.0 + 33.0 * listed + (wall_begin[i + 1] != wall_begin[i] ? 17.0 : 0.0);
        // a particle's pairs are sorted by j: its last one reaches farthest
        if (listed) rj = std::max(rj, pair_j[pair_begin[i + 1] - 1] + 1);
      }
      model[b] = m, reach_j[b] = rj;
    });
    // the highest block a pair of block b reaches (b itself without pairs: j > i)
    const auto reach = [&](uint32_t b) { return reach_j[b] > 0 ? (reach_j[b] - 1) / kBlockSize : b; };
    chunks.split(std::move(model));
    cross.resize(chunks.count());
    uint32_t reached = 0;  // 1 + the highest block reached from the chunks before c
    for (int c = 0; c < chunks.count(); ++c) {
      const uint32_t b0 = chunks.first[c], b1 = chunks.first[c + 1];
      chunks.moved_late[c] = std::clamp(reached, b0, b1);
      uint32_t early = b1;
      for (uint32_t b = b1; b-- > b0;)
        if (reach(b) >= b1) early = b;
      chunks.forced_early[c] = early;
      for (uint32_t b = early; b < b1; ++b) chunks.face_end[c] = std::max(chunks.face_end[c], reach_j[b]);
      for (uint32_t b = b0; b < b1; ++b) reached = std::max(reached, reach(b) + 1);
    }
  }

  // The fixed-point units of the force sums (powers of two): the elastic force of a contact
  // overlapping by a whole r_max (the overlap guard stops runs at a fraction of that) is 2^44
  // units, so a value leaves the exact range 2^51 only at 128 times that force; resolution on
  // the paper's bed 2^-31 N = 4.7e-10 N (a sphere weighs 9 N).
  void set_force_units() {
    const detail::LawParams lp = params();
    double f_ref = 0.0;
    if (law.model == NormalModel::Linear) {
      f_ref = std::max(lp.k_n, lp.k_t) * r_max;
    } else {  // Hertz at overlap r_max: 4/3 E* sqrt(R* d) d, wall (R* = r) the larger
      f_ref = 4.0 / 3.0 * std::max(lp.e_star_pair, lp.e_star_wall) * r_max * r_max;
    }
    f_ref = std::max(f_ref, 1e-300);
    const double t_ref = std::max(f_ref * r_max, 1e-300);
    const int ef = std::ilogb(f_ref) + 1, et = std::ilogb(t_ref) + 1;  // 2^e > ref
    fq_scale_f = std::ldexp(1.0, 44 - ef), fq_unit_f = std::ldexp(1.0, ef - 44);
    fq_scale_t = std::ldexp(1.0, 44 - et), fq_unit_t = std::ldexp(1.0, et - 44);
  }

  void permute_particles(const std::vector<uint32_t>& old_of_new) {
    // One array at a time (measured: faster than one pass over all of them into thirteen new
    // buffers), into a spare of its type, which then takes the array's old buffer: each gather
    // after the first of a type writes lines that the same core wrote last, still in its
    // cache. (Until session 19 each array went into a buffer of its own from the allocator,
    // which seldom handed back the one just freed: most gathers wrote cold lines, on two
    // threads at the far vCPU placement as slowly as one thread wrote them all.)
    Buffer<double> spare_d(n);  // (not zeroed first)
    Buffer<uint32_t> spare_u(n);
    auto apply = [&](auto& v, auto& spare) {
      for_particles([&](uint32_t i) { spare[i] = v[old_of_new[i]]; });  // by the thread that will run i
      v.swap(spare);
    };
    for (Buffer<double>* v : {&px, &py, &pz, &vx, &vy, &vz, &wx, &wy, &wz, &rad}) apply(*v, spare_d);
    apply(id, spare_u), apply(material, spare_u);
    // by one thread: the ids' order is not the particles', so with each thread taking its own
    // particles both would write nearly every line of index_of_id (measured: two threads at
    // the far vCPU placement took 60 us for what one does in a few)
    for (uint32_t i = 0; i < n; ++i) index_of_id[id[i]] = i;  // ids are distinct
    records_fresh = false;
  }

  // The bed's contact history (Bed::pair_*, Bed::wall_*), checked, for the first rebuild.
  // Springs of a law without them are dropped (a bed settled with friction, run without).
  void take_bed_contacts(const Bed& bed) {
    const size_t np = bed.pair_first.size(), nw = bed.wall_particle.size();
    const auto fail = [](const std::string& what) {
      throw Error("bed contacts", what, "the contact history a settled bed was saved with");
    };
    if (bed.pair_second.size() != np || bed.pair_spring.size() != 3 * np ||
        (bed.pair_rolling.size() != 3 * np && !bed.pair_rolling.empty()))
      fail("pair lists of different lengths");
    if (bed.wall_element.size() != nw || bed.wall_spring.size() != 3 * nw ||
        (bed.wall_rolling.size() != 3 * nw && !bed.wall_rolling.empty()))
      fail("wall contact lists of different lengths");
    const auto take = [&](std::vector<BedContact>& out, size_t count, const std::vector<uint32_t>& a,
                          const std::vector<uint32_t>& b, const std::vector<double>& h,
                          const std::vector<double>& r, bool pairs) {
      out.clear();
      if (!has_tangential && !has_rolling) return;
      out.reserve(count);
      for (size_t k = 0; k < count; ++k) {
        const std::string where = (pairs ? "pair " : "wall contact ") + std::to_string(k);
        if (a[k] >= n || (pairs ? b[k] >= n || a[k] >= b[k] : b[k] >= tank.elements.size()))
          fail(where + ": index out of range" + (pairs ? " or not first < second" : ""));
        BedContact c{a[k], b[k], {0, 0, 0}, {0, 0, 0}};
        for (int d = 0; d < 3; ++d) {
          if (has_tangential) c.h[d] = h[3 * k + d];
          if (has_rolling && !r.empty()) c.r[d] = r[3 * k + d];
          if (!std::isfinite(c.h[d]) || !std::isfinite(c.r[d])) fail(where + ": a non-finite spring");
        }
        out.push_back(c);
      }
      std::sort(out.begin(), out.end());
    };
    take(bed_pairs, np, bed.pair_first, bed.pair_second, bed.pair_spring, bed.pair_rolling, true);
    take(bed_walls, nw, bed.wall_particle, bed.wall_element, bed.wall_spring, bed.wall_rolling, false);
  }

  // The contact history now, by particle id (Bed::pair_*, Bed::wall_*): the springs of the
  // contacts that hold one, the pairs' as the lower id holds them; before the first step,
  // what the bed came with.
  void give_bed_contacts(Bed& b) const {
    if (!has_tangential && !has_rolling) return;
    std::vector<BedContact> pairs, walls;
    if (pair_begin.size() != size_t(n) + 1) {
      pairs = bed_pairs, walls = bed_walls;
    } else {
      const auto nonzero = [](const BedContact& c) {
        for (int d = 0; d < 3; ++d)
          if (c.h[d] != 0.0 || c.r[d] != 0.0) return true;
        return false;
      };
      const bool hist_f = float_history();
      for (uint32_t i = 0; i < n; ++i) {
        for (uint32_t p = pair_begin[i]; p < pair_begin[i + 1]; ++p) {
          if (!pair_touch[p]) continue;
          const uint32_t a = id[i], o = id[pair_j[p]];
          const double sign = a < o ? 1.0 : -1.0;
          BedContact c{std::min(a, o), std::max(a, o), {0, 0, 0}, {0, 0, 0}};
          for (int d = 0; d < 3; ++d) {
            if (has_tangential)
              c.h[d] = sign * (hist_f ? double(pair_hist_f[3 * size_t(p) + d]) : pair_hist[3 * size_t(p) + d]);
            if (has_rolling) c.r[d] = sign * pair_roll[3 * size_t(p) + d];
          }
          if (nonzero(c)) pairs.push_back(c);
        }
        for (uint32_t p = wall_begin[i]; p < wall_begin[i + 1]; ++p) {
          BedContact c{id[i], wall_elem[p], {0, 0, 0}, {0, 0, 0}};
          for (int d = 0; d < 3; ++d) {
            if (has_tangential) c.h[d] = wall_hist[3 * size_t(p) + d];
            if (has_rolling) c.r[d] = wall_roll[3 * size_t(p) + d];
          }
          if (nonzero(c)) walls.push_back(c);
        }
      }
      std::sort(pairs.begin(), pairs.end());
      std::sort(walls.begin(), walls.end());
    }
    const auto put = [&](const std::vector<BedContact>& v, std::vector<uint32_t>& a, std::vector<uint32_t>& o,
                         std::vector<double>& h, std::vector<double>& r) {
      for (const BedContact& c : v) {
        a.push_back(c.a), o.push_back(c.b);
        for (int d = 0; d < 3; ++d) {
          h.push_back(c.h[d]);
          if (has_rolling) r.push_back(c.r[d]);
        }
      }
    };
    put(pairs, b.pair_first, b.pair_second, b.pair_spring, b.pair_rolling);
    put(walls, b.wall_particle, b.wall_element, b.wall_spring, b.wall_rolling);
  }

  detail::LawParams params() const {
    detail::LawParams p{};
    p.k_n = law.k_n;
    p.c_n = law.c_n;
    p.k_t = law.k_t;
    p.c_t = law.c_t;
    const double nu = law.poisson_ratio, e = law.youngs_modulus;
    p.e_star_pair = e / (2.0 * (1.0 - nu * nu));
    p.g_star_pair = e / (4.0 * (2.0 - nu) * (1.0 + nu));
    p.e_star_wall = p.e_star_pair;
    p.g_star_wall = p.g_star_pair;
    const double ln_e = std::log(std::max(law.restitution, 1e-12));
    const double beta = ln_e / std::sqrt(ln_e * ln_e + kPi * kPi);
    p.beta_damp = -2.0 * std::sqrt(5.0 / 6.0) * beta;
    p.mu = law.mu;
    p.mu_wall = law.mu_wall;
    p.rolling_mu = law.rolling_mu;
    p.dt = settings.dt;
    p.settle_zeta = settle_zeta;
    return p;
  }

  // ---------------------------------------------------------------------------------------
  // The wall contacts of particles begin .. end - 1 for the batched (linear) force part: (1)
  // each particle's candidates tested (wall_hit, as the scalar kernel: a triangle's edge or
  // vertex hit that duplicates a face hit of the same wall dropped) and the hits listed in
  // the scratch, the others' history cleared; (2) their forces at once (linear_wall_batch);
  // (3) added up in particle and wall order: each particle's to its fixed-point sums, their
  // reactions to the block's wrench on the tank, and the energy terms. A particle's hits stay
  // in one batch.
  template <bool kTangential>
  void wall_batch(uint32_t begin, uint32_t end, const detail::LawParams& lp, ForceSums& s,
                  BatchScratch& sc) {
    const WallElement* __restrict elements = tank.elements.data();
    const uint32_t* __restrict wall_begin = this->wall_begin.data();
    const uint32_t* __restrict wall_elem = this->wall_elem.data();
    double* __restrict wall_hist = this->wall_hist.data();
    // a block whose candidates are all planes: all of them at once (below)
    // (and at most kernel_batch_pairs candidates, which bounds the scratch)
    const uint32_t s0 = wall_begin[begin], s1 = wall_begin[end];
    const bool flat = settings.flat_plane_walls && planes_only[begin / kBlockSize] != 0 &&
                      s1 - s0 <= settings.kernel_batch_pairs;
    if (sc.ci.size() < kMaxHits + 8) sc.reserve(kMaxHits + 8);
    if (flat && sc.ci.size() < size_t(s1 - s0) + 8) sc.reserve(size_t(s1 - s0) + 8);
    const uint32_t room = static_cast<uint32_t>(sc.ci.size()) - 8;
    uint32_t* __restrict hi = sc.ci.data();
    uint32_t* __restrict hk = sc.cp.data();
    double* __restrict hn[3] = {sc.g[0].data(), sc.g[1].data(), sc.g[2].data()};
    double* __restrict hov = sc.g[3].data();
    double* __restrict hpt[3] = {sc.g[4].data(), sc.g[5].data(), sc.g[6].data()};
    const detail::WallBatchIn in{hi,        hk,        hn[0],    hn[1],    hn[2],
                                 hov,       vx.data(), vy.data(), vz.data(), wx.data(),
                                 wy.data(), wz.data(), rad.data(), material.data(), densities.data(),
                                 wall_hist};
    const detail::WallBatchOut out{sc.f[0].data(), sc.f[1].data(), sc.f[2].data(), sc.f[3].data(),
                                   sc.f[4].data(), sc.f[5].data(), sc.g[7].data(), sc.g[8].data(),
                                   sc.g[9].data(), sc.g[10].data(), sc.f[6].data(), sc.f[7].data(),
                                   sc.f[8].data()};
    const double sf = fq_scale_f, st = fq_scale_t;
    int64_t* __restrict force_q = this->force_q.data();
    // (3) for the batch's m hits
    const auto add_up = [&](uint32_t m) {
      if (lp.settle_zeta >= 0.0)
        detail::linear_wall_batch<kTangential, true>(m, in, out, lp.k_n, lp.c_n, lp.k_t, lp.c_t,
                                                     lp.mu_wall, lp.dt, lp.settle_zeta);
      else
        detail::linear_wall_batch<kTangential, false>(m, in, out, lp.k_n, lp.c_n, lp.k_t, lp.c_t,
                                                      lp.mu_wall, lp.dt, lp.settle_zeta);
      // the block's sums in registers through the loop (the same additions in the same order).
      // One flat loop over the hits, without a branch on how many a particle has: each hit's
      // force and torque go to its particle's running sum, which the particle's last hit (the
      // next is another's, or none) puts into its fixed-point sums (every other hit adds
      // zero) and clears.
      double wf[3] = {s.wf[0], s.wf[1], s.wf[2]}, wt[3] = {s.wt[0], s.wt[1], s.wt[2]};
      double elastic = s.elastic, damping = s.damping, friction = s.friction, max_units = s.max_units;
      double max_ov_all = s.max_ov;
      double* __restrict frac = sc.wfrac.data();
      double f[6] = {0, 0, 0, 0, 0, 0}, max_ov = 0.0;
      for (uint32_t h = 0; h < m; ++h) {
        const uint32_t i = hi[h];
        const bool last = h + 1 == m || hi[h + 1] != i;
        const double ff[3] = {out.f0[h], out.f1[h], out.f2[h]};
        f[0] += ff[0], f[1] += ff[1], f[2] += ff[2];
        f[3] += out.t0[h], f[4] += out.t1[h], f[5] += out.t2[h];
        // reaction on the tank: -F at the contact point, torque about O
        const double cp[3] = {hpt[0][h], hpt[1][h], hpt[2][h]};
        wf[0] -= ff[0], wf[1] -= ff[1], wf[2] -= ff[2];
        wt[0] -= cp[1] * ff[2] - cp[2] * ff[1];
        wt[1] -= cp[2] * ff[0] - cp[0] * ff[2];
        wt[2] -= cp[0] * ff[1] - cp[1] * ff[0];
        elastic += out.energy[h];
        damping += out.damping[h];
        if constexpr (kTangential) {
          friction += out.friction[h];
          double* x = &wall_hist[3 * size_t(hk[h])];
          x[0] = out.h0[h], x[1] = out.h1[h], x[2] = out.h2[h];
        }
        max_ov = std::max(max_ov, hov[h]);
        const double v[6] = {f[0] * sf, f[1] * sf, f[2] * sf, f[3] * st, f[4] * st, f[5] * st};
        int64_t* a = &force_q[6 * size_t(i)];
        for (int d = 0; d < 6; ++d) {
          a[d] += last ? detail::to_units(v[d]) : int64_t(0);
          f[d] = last ? 0.0 : f[d];
        }
        // (the largest of the six first, so the running maximum waits on one comparison a hit)
        const double top = std::max(std::max(std::max(std::abs(v[0]), std::abs(v[1])), std::abs(v[2])),
                                    std::max(std::max(std::abs(v[3]), std::abs(v[4])), std::abs(v[5])));
        max_units = std::max(max_units, last ? top : 0.0);
        // the largest overlap over the radius (one division: r > 0, so the largest overlap
        // gives it), stored: the division then holds up nothing after it
        frac[h] = last ? max_ov / rad[i] : 0.0;
        max_ov_all = std::max(max_ov_all, max_ov);
        max_ov = last ? 0.0 : max_ov;
      }
      s.wall_contacts += m;
      s.max_ov = max_ov_all;
      // the first particle with the largest fraction, if larger than the block's so far
      const double frac_top = detail::lane_max(frac, m);
      if (frac_top > s.max_ov_frac)
        for (uint32_t h = 0; h < m; ++h)
          if (frac[h] == frac_top) {
            s.max_ov_frac = frac_top, s.max_ov_id = id[hi[h]];
            break;
          }
      for (int d = 0; d < 3; ++d) s.wf[d] = wf[d], s.wt[d] = wt[d];
      s.elastic = elastic, s.damping = damping, s.friction = friction, s.max_units = max_units;
    };
    uint32_t m = 0;  // hits listed
    if (flat) {
      // the planes' test below, for every candidate of the block in one loop without a branch
      // on the data: each is written and the end moved on only if it touches (the loop over
      // particles, most of them without a candidate, and the test mispredicted); the others'
      // history cleared after. The same hits, in the same order.
      const double* __restrict px = this->px.data();
      const double* __restrict py = this->py.data();
      const double* __restrict pz = this->pz.data();
      const double* __restrict rad = this->rad.data();
      const uint8_t* __restrict owner = wall_owner.data();
      uint32_t* __restrict apart = sc.sep.data();
      uint32_t n_apart = 0;
      for (uint32_t k = s0; k < s1; ++k) {
        const uint32_t i = begin + owner[k];
        const WallElement& w = elements[wall_elem[k]];
        const Vec3 c(px[i], py[i], pz[i]);
        const double ri = rad[i];
        const double height = (c - w.origin).dot(w.n);
        const uint32_t touching = height < ri;
        hi[m] = i, hk[m] = k;
        for (int d = 0; d < 3; ++d) hn[d][m] = w.n[d], hpt[d][m] = c[d] - height * w.n[d];
        hov[m] = ri - height;
        m += touching;
        apart[n_apart] = k;
        n_apart += touching ^ 1u;
      }
      if constexpr (kTangential)
        for (uint32_t q = 0; q < n_apart; ++q) {
          double* h = &wall_hist[3 * size_t(apart[q])];
          h[0] = h[1] = h[2] = 0.0;
        }
      if (m > 0) add_up(m);
      return;
    }
    for (uint32_t i = begin; i < end; ++i) {
      const uint32_t wb = wall_begin[i], we = wall_begin[i + 1];
      if (wb == we) continue;
      const Vec3 c(px[i], py[i], pz[i]);
      const double ri = rad[i];
      if (m + std::min<uint32_t>(we - wb, kMaxHits) > room) add_up(m), m = 0;
      // planes (the box tanks' walls) tested here, as wall_hit does, straight into the list;
      // the other kinds through wall_hit, with the triangles' duplicates dropped below
      WallHit hits[kMaxHits];
      uint32_t slot[kMaxHits];
      int nh = 0, listed = 0;
      for (uint32_t k = wb; k < we && listed + nh < kMaxHits; ++k) {
        const WallElement& w = elements[wall_elem[k]];
        if (w.kind == WallKind::Plane) {
          const double height = (c - w.origin).dot(w.n);
          if (height < ri) {
            hi[m] = i, hk[m] = k;
            for (int d = 0; d < 3; ++d) hn[d][m] = w.n[d], hpt[d][m] = c[d] - height * w.n[d];
            hov[m] = ri - height;
            ++m, ++listed;
            continue;
          }
        } else if (wall_hit(w, c, ri, hits[nh])) {
          slot[nh++] = k;
          continue;
        }
        if constexpr (kTangential) {
          double* h = &wall_hist[3 * size_t(k)];
          h[0] = h[1] = h[2] = 0.0;
        }
      }
      for (int h = 0; h < nh; ++h) {
        if (duplicate_triangle_hit(elements, wall_elem, slot, hits, nh, h, ri)) {
          if constexpr (kTangential) {
            double* x = &wall_hist[3 * size_t(slot[h])];
            x[0] = x[1] = x[2] = 0.0;
          }
          continue;
        }
        hi[m] = i, hk[m] = slot[h];
        for (int d = 0; d < 3; ++d) hn[d][m] = hits[h].normal[d], hpt[d][m] = hits[h].point[d];
        hov[m] = hits[h].overlap;
        ++m;
      }
    }
    if (m > 0) add_up(m);
  }

  // Asks for what the sweep reads a little later, on beds whose arrays do not fit in the
  // caches (at 1,000,000 spheres nearly every line comes from memory, and a gather waits for
  // the slowest of its lanes): the particle state and force sums of the block kAheadBlocks on,
  // which this chunk's pairs reach one or two blocks from now, and the next block's pair
  // lists. Only within the chunk, whose blocks end at b_end (the next chunk's lines are the
  // face's: `sweep`). On the
  // paper's bed, all in the caches, the prefetches only cost (0.985 on one thread, 8 pairs).
  void prefetch_ahead(uint32_t b, uint32_t b_end) {
    if (n < kPrefetchFromParticles) return;
    const auto lines = [](const auto* p, size_t count, bool write) { prefetch_lines(p, count * sizeof(*p), write); };
    if (b + kAheadBlocks < b_end) {
      const uint32_t i0 = (b + kAheadBlocks) * kBlockSize, m = std::min(n, i0 + kBlockSize) - i0;
      for (const Buffer<double>* a : {&px, &py, &pz, &rad, &vx, &vy, &vz, &wx, &wy, &wz})
        lines(a->data() + i0, m, false);
      lines(force_q.data() + 6 * size_t(i0), 6 * size_t(m), true);
    }
    if (b + 1 < b_end) {
      const uint32_t i0 = (b + 1) * kBlockSize, i1 = std::min(n, i0 + kBlockSize);
      const uint32_t q0 = pair_begin[i0], q1 = pair_begin[i1];
      lines(pair_j.data() + q0, q1 - q0, false);
      lines(pair_owner.data() + q0, q1 - q0, false);
      lines(pair_touch.data() + q0, q1 - q0, true);
      if (has_tangential) {
        if (float_history()) lines(pair_hist_f.data() + 3 * size_t(q0), 3 * size_t(q1 - q0), true);
        else lines(pair_hist.data() + 3 * size_t(q0), 3 * size_t(q1 - q0), true);
      }
    }
  }

  // ---------------------------------------------------------------------------------------
  // Force part of block b: contact forces at x_n (velocities v_{n-1/2}), each pair once, by
  // its owner (the pair's first particle), added to both particles' fixed-point sums
  // (force_q; the other particle's share, when it is in a later chunk, to this chunk's cross
  // list); the wall contacts of its particles.
  template <NormalModel kModel, bool kTangential, bool kRolling>
  void force_block(uint32_t b, const detail::LawParams& lp) {
    // The block's sums, for writing: after each sweep the caller's thread reads every block's
    // sums, so another thread's lines sit in that core's cache, and a store to them waits for
    // the line to come back (0.1 to 0.9 us on this kind of VM: build/bin/core_lines), the
    // stores after it queuing behind. Asked for now, they are here by the time they are stored.
    prefetch_lines(&fsums[b], sizeof(ForceSums), true);
    prefetch_lines(&msums[b], sizeof(MoveSums), true);
    // Raw restrict pointers, shadowing the members: with the vectors the compiler reloads
    // every array's base pointer after each store (measured: ~20 % of the loop's
    // instructions).
    const double* __restrict px = this->px.data();
    const double* __restrict py = this->py.data();
    const double* __restrict pz = this->pz.data();
    const double* __restrict vx = this->vx.data();
    const double* __restrict vy = this->vy.data();
    const double* __restrict vz = this->vz.data();
    const double* __restrict wx = this->wx.data();
    const double* __restrict wy = this->wy.data();
    const double* __restrict wz = this->wz.data();
    const double* __restrict rad = this->rad.data();
    const uint32_t* __restrict material = this->material.data();
    const double* __restrict density = this->densities.data();
    const auto mass = [&](uint32_t i) { return sphere_mass(density[material[i]], rad[i]); };
    const uint32_t* __restrict pair_begin = this->pair_begin.data();
    const uint32_t* __restrict pair_j = this->pair_j.data();
    const uint32_t* __restrict wall_begin = this->wall_begin.data();
    const uint32_t* __restrict wall_elem = this->wall_elem.data();
    const uint32_t* __restrict id = this->id.data();
    uint8_t* __restrict pair_touch = this->pair_touch.data();
    int64_t* __restrict force_q = this->force_q.data();
    double* __restrict pair_hist = this->pair_hist.data();
    float* __restrict pair_hist_f = this->pair_hist_f.data();
    double* __restrict pair_roll = this->pair_roll.data();
    double* __restrict wall_hist = this->wall_hist.data();
    double* __restrict wall_roll = this->wall_roll.data();
    const WallElement* __restrict elements = tank.elements.data();
    ForceSums s;
    const uint32_t begin = b * kBlockSize, end = std::min(n, (b + 1) * kBlockSize);
    // particles at or beyond `split` belong to later chunks: their reactions go to `far`
    const uint32_t chunk = chunks.of_block[b];
    const uint32_t split = std::min(n, chunks.first[chunk + 1] * kBlockSize);
    prefetch_ahead(b, chunks.first[chunk + 1]);
    detail::CrossList& far = cross[chunk];
    const double sf = fq_scale_f, st = fq_scale_t;
    constexpr bool kBatch = kModel == NormalModel::Linear && !kRolling;
    uint32_t n_batch = 0;
    BatchScratch& sc = batch.local();
    if constexpr (kBatch) {
      // The block's listed pairs in sub-batches of at most kernel_batch_pairs (the scratch then has a
      // fixed size, whatever the block's pair count), with the bits of one batch: the kernel
      // puts every contact through its vector loop, where a contact's place does not change its
      // result (contact_batch.hpp, kPairKernelStep), the integer force sums do not depend on the
      // order, and the energy sums carry over from one sub-batch to the next (LaneSum). (Until
      // session 15 the kernel's remainder was other code, and the last few contacts of each
      // sub-batch waited for the next.)
      detail::LaneSum elastic, damping, friction;
      double max_fn = 0.0;
      const uint32_t pb = pair_begin[begin], pe = pair_begin[end];
      const uint32_t sub = settings.kernel_batch_pairs;
      const bool f32 = float_kernel();
      // with the slack of compact_touching (8) and of the kernel
      sc.reserve(std::min(pe - pb, sub) + std::max(8u, detail::kPairKernelStep - 1));
      for (uint32_t p0 = pb; p0 < pe; p0 += sub) {
        const uint32_t p1 = pe - p0 > sub ? p0 + sub : pe;
        // 1. compact list of the touching pairs; separating pairs lose their history. One flat
        // loop over the pairs: no per-particle loop exit to mispredict.
        uint32_t n_sep = 0, nb = 0;
        if (f32) {
          const auto at = [&](int q) { return sc.gf[q].data(); };
          nb = detail::compact_touching<float, kTangential, false>(
              p0, p1, begin, this->pair_owner.data(), pair_j, px, py, pz, rad, vx, vy, vz, wx, wy,
              wz, pair_touch, sc.ci.data(), sc.cj.data(), sc.cp.data(), at(0), at(1), at(2), at(3),
              at(4), at(5), at(6), at(7), at(8), at(9), at(10), sc.sep.data(), n_sep,
              detail::HistoryOut<float>{pair_hist_f, at(17), at(18), at(19)});
        } else {
          const auto at = [&](int q) { return sc.g[q].data(); };
          nb = detail::compact_touching<double, kTangential, true>(
              p0, p1, begin, this->pair_owner.data(), pair_j, px, py, pz, rad, vx, vy, vz, wx, wy,
              wz, pair_touch, sc.ci.data(), sc.cj.data(), sc.cp.data(), at(0), at(1), at(2), at(3),
              at(4), at(5), at(6), at(7), at(8), at(9), at(10), sc.sep.data(), n_sep,
              detail::HistoryOut<double>{pair_hist, at(11), at(12), at(13)});
        }
        if constexpr (kTangential)
          for (uint32_t q = 0; q < n_sep; ++q) {
            const size_t at3 = 3 * size_t(sc.sep[q]);
            if (f32) pair_hist_f[at3] = pair_hist_f[at3 + 1] = pair_hist_f[at3 + 2] = 0.0f;
            else pair_hist[at3] = pair_hist[at3 + 1] = pair_hist[at3 + 2] = 0.0;
          }
        // 3. each contact's force to its two particles' sums (one flat loop), the history stored;
        // 4. the energy terms and largest overlaps: loops without a carried dependency through
        // memory (lanes of fixed partial sums, added in lane order at the end). `out`: the
        // kernel's results, PairBatchOut or (float32) PairBatchOutF.
        const auto take_results = [&](const auto& out, auto* hist) {
          detail::add_pair_results<kTangential>(nb, sc.ci.data(), sc.cj.data(), sc.cp.data(), out,
                                                force_q, split, far, hist, sf, st);
          // (in one pass: lane_totals)
          double top[3] = {s.max_ov, max_fn, 0.0};
          if constexpr (kTangential)
            detail::lane_totals(nb, {&elastic, &damping, &friction}, {out.energy, out.damping, out.friction},
                                top, {out.overlap, out.fn, out.frac});
          else
            detail::lane_totals(nb, {&elastic, &damping}, {out.energy, out.damping}, top,
                                {out.overlap, out.fn, out.frac});
          s.max_ov = top[0], max_fn = top[1];
          // the first contact of the block with the largest overlap fraction: looked up only
          // when the guard will name it
          const double frac = top[2];
          if (frac > s.max_ov_frac) {
            s.max_ov_frac = frac;
            if (frac > settings.guards.max_overlap_fraction)
              for (uint32_t k = 0; k < nb; ++k)
                if (double(out.frac[k]) == frac) {
                  s.max_ov_id = id[sc.ci[k]];
                  break;
                }
          }
        };
        // 2. all of them at once, branch-free (vectorised)
        if (f32) {
          const auto g = [&](int q) { return sc.gf[q].data(); };
          const detail::PairBatchInF bf{g(0),  g(1),  g(2),  g(3),  g(4),  g(5),  g(6),
                                        g(7),  g(8),  g(9),  g(10), g(11), g(12), g(13),
                                        g(14), g(15), g(16), g(17), g(18), g(19)};
          // both particles' velocities and spins, from their records
          detail::gather_records(0, nb, sc.ci.data(), records.data(), g(5), g(6), g(7), g(8),
                                 g(9), g(10));
          detail::gather_records(0, nb, sc.cj.data(), records.data(), g(11), g(12), g(13), g(14),
                                 g(15), g(16));
          const auto r = [&](int q) { return sc.rf[q].data(); };
          const detail::PairBatchOutF of{r(0),  r(1),  r(2),  r(3),  r(4),  r(5),
                                         r(6),  r(7),  r(8),  r(9),  r(10), r(11),
                                         r(12), r(13), r(14), r(15), r(16), r(17)};
          detail::linear_pair_batch_f32<kTangential>(nb, bf, of, lp.k_n, lp.c_n, lp.k_t, lp.c_t,
                                                     lp.mu, lp.dt);
          take_results(of, pair_hist_f);
        } else {
          const auto g = [&](int q) { return sc.g[q].data(); };
          const detail::PairBatchIn bi{g(0),  g(1),  g(2),  g(3),  g(4),  g(5),  g(6),
                                       g(7),  g(8),  g(9),  g(10), g(11), g(12), g(13),
                                       sc.ci.data(), sc.cj.data(), vx, vy, vz, wx, wy, wz,
                                       material, density};
          const detail::PairBatchOut bo{sc.r[0].data(), sc.r[1].data(), sc.r[2].data(), sc.r[3].data(),
                                        sc.r[4].data(), sc.r[5].data(), sc.r[6].data(), sc.r[7].data(),
                                        sc.r[8].data(), sc.f[0].data(), sc.f[1].data(), sc.f[2].data(),
                                        sc.f[3].data(), sc.f[4].data(), sc.f[5].data(), sc.f[6].data(),
                                        sc.f[7].data(), sc.f[8].data()};
          if (lp.settle_zeta >= 0.0)
            detail::linear_pair_batch<kTangential, true>(nb, bi, bo, lp.k_n, lp.c_n, lp.k_t, lp.c_t,
                                                         lp.mu, lp.dt, lp.settle_zeta, sf, st);
          else
            detail::linear_pair_batch<kTangential, false>(nb, bi, bo, lp.k_n, lp.c_n, lp.k_t,
                                                          lp.c_t, lp.mu, lp.dt, lp.settle_zeta, sf, st);
          take_results(bo, pair_hist);
        }
        n_batch += nb;
      }
      s.elastic += elastic.total();
      s.damping += damping.total();
      if constexpr (kTangential) s.friction += friction.total();
      // the largest value in units is at most the largest normal force times this
      s.max_units = max_fn * std::max((1.0 + lp.mu) * sf, lp.mu * r_max * st);
      // 5. the wall contacts, batched too
      wall_batch<kTangential>(begin, end, lp, s, sc);
    }
    // the scalar kernel: each particle's pairs, then its walls
    if constexpr (!kBatch)
    for (uint32_t i = begin; i < end; ++i) {
      double fxi = 0, fyi = 0, fzi = 0, txi = 0, tyi = 0, tzi = 0;
      const double xi = px[i], yi = py[i], zi = pz[i], ri = rad[i];
      double max_frac = 0.0, max_ov = 0.0;
      for (uint32_t p = pair_begin[i]; p < pair_begin[i + 1]; ++p) {
        const uint32_t j = pair_j[p];
        const double dx = xi - px[j], dy = yi - py[j], dz = zi - pz[j];
        const double rs = ri + rad[j];
        const double d2 = dx * dx + dy * dy + dz * dz;
        if (d2 >= rs * rs) {
          if (pair_touch[p]) {  // just separated: no history
            pair_touch[p] = 0;
            if constexpr (kTangential) {
              double* h = &pair_hist[3 * size_t(p)];
              h[0] = h[1] = h[2] = 0.0;
            }
            if constexpr (kRolling) {
              double* h = &pair_roll[3 * size_t(p)];
              h[0] = h[1] = h[2] = 0.0;
            }
          }
          continue;
        }
        pair_touch[p] = 1;
        const double d = std::sqrt(d2);
        const double inv_d = d > 0.0 ? 1.0 / d : 0.0;
        const double nrm[3] = {d > 0.0 ? dx * inv_d : 0.0, d > 0.0 ? dy * inv_d : 0.0,
                               d > 0.0 ? dz * inv_d : 1.0};
        const double overlap = rs - d;
        // R* and m* cost a division each: only when the law needs them
        detail::ContactGeometry g{overlap, 0.0, 0.0};
        if constexpr (kModel == NormalModel::Hertz || kRolling) g.r_eff = ri * rad[j] / rs;
        if (kModel == NormalModel::Hertz || lp.settle_zeta >= 0.0)
          g.m_eff = mass(i) * mass(j) / (mass(i) + mass(j));
        const double vrx = vx[i] - vx[j], vry = vy[i] - vy[j], vrz = vz[i] - vz[j];
        const double v_n = vrx * nrm[0] + vry * nrm[1] + vrz * nrm[2];
        const detail::NormalResult nr = detail::normal_force<kModel>(lp, g, v_n, false);
        s.elastic += nr.energy;
        s.damping += nr.damping_power * lp.dt;
        ++s.pair_contacts;
        max_frac = std::max(max_frac, overlap / std::min(ri, rad[j]));
        max_ov = std::max(max_ov, overlap);
        double ffx = nr.fn * nrm[0], ffy = nr.fn * nrm[1], ffz = nr.fn * nrm[2];
        double tjx = 0, tjy = 0, tjz = 0, tix = 0, tiy = 0, tiz = 0;  // torques on j, i
        if constexpr (kTangential) {
          const double ai = ri - 0.5 * overlap, aj = rad[j] - 0.5 * overlap;
          // relative surface velocity: v_r - (a_i w_i + a_j w_j) x n
          const double sx = ai * wx[i] + aj * wx[j], sy = ai * wy[i] + aj * wy[j],
                       sz = ai * wz[i] + aj * wz[j];
          const double cx = sy * nrm[2] - sz * nrm[1], cy = sz * nrm[0] - sx * nrm[2],
                       cz = sx * nrm[1] - sy * nrm[0];
          const double vt[3] = {vrx - v_n * nrm[0] - cx, vry - v_n * nrm[1] - cy,
                                vrz - v_n * nrm[2] - cz};
          double ft[3];
          detail::tangential_force(&pair_hist[3 * size_t(p)], nrm, vt, nr.k_t, nr.c_t, lp.mu,
                                   nr.fn, lp.dt, ft, s.elastic, s.damping, s.friction);
          ffx += ft[0], ffy += ft[1], ffz += ft[2];
          // torque on i: -a_i n x F_t ; on j: -a_j n x F_t
          const double nx_ft[3] = {nrm[1] * ft[2] - nrm[2] * ft[1], nrm[2] * ft[0] - nrm[0] * ft[2],
                                   nrm[0] * ft[1] - nrm[1] * ft[0]};
          tix = -ai * nx_ft[0], tiy = -ai * nx_ft[1], tiz = -ai * nx_ft[2];
          tjx = -aj * nx_ft[0], tjy = -aj * nx_ft[1], tjz = -aj * nx_ft[2];
        }
        if constexpr (kRolling) {
          const double w_r[3] = {wx[i] - wx[j], wy[i] - wy[j], wz[i] - wz[j]};
          double tr[3];
          detail::rolling_torque(&pair_roll[3 * size_t(p)], w_r, nr.k_n_now, g.r_eff,
                                 lp.rolling_mu, nr.fn, lp.dt, tr, s.elastic, s.friction);
          tix += tr[0], tiy += tr[1], tiz += tr[2];
          tjx -= tr[0], tjy -= tr[1], tjz -= tr[2];
        }
        // to the sums in units, as the batched kernel: the pair's force and reaction cancel
        const double v[9] = {ffx * sf, ffy * sf, ffz * sf, tix * st, tiy * st,
                             tiz * st, tjx * st, tjy * st, tjz * st};
        int64_t q[9];
        for (int d9 = 0; d9 < 9; ++d9)
          s.max_units = std::max(s.max_units, std::abs(v[d9])), q[d9] = detail::to_units(v[d9]);
        detail::add_contact_units(force_q, i, j, q, split, far);
      }
      // walls
      const uint32_t wb = wall_begin[i], we = wall_begin[i + 1];
      if (wb != we) {
        const Vec3 c(xi, yi, zi);
        WallHit hits[kMaxHits];
        uint32_t slot[kMaxHits];
        int nh = 0;
        for (uint32_t k = wb; k < we && nh < kMaxHits; ++k) {
          const WallElement& w = elements[wall_elem[k]];
          if (wall_hit(w, c, ri, hits[nh])) {
            slot[nh++] = k;
          } else {
            if constexpr (kTangential) {
              double* h = &wall_hist[3 * size_t(k)];
              h[0] = h[1] = h[2] = 0.0;
            }
            if constexpr (kRolling) {
              double* h = &wall_roll[3 * size_t(k)];
              h[0] = h[1] = h[2] = 0.0;
            }
          }
        }
        // (a triangle's duplicate edge or vertex hits dropped)
        for (int h = 0; h < nh; ++h) {
          const uint32_t k = slot[h];
          if (duplicate_triangle_hit(elements, wall_elem, slot, hits, nh, h, ri)) {
            if constexpr (kTangential) {
              double* hh = &wall_hist[3 * size_t(k)];
              hh[0] = hh[1] = hh[2] = 0.0;
            }
            continue;
          }
          const WallHit& hit = hits[h];
          const double nrm[3] = {hit.normal[0], hit.normal[1], hit.normal[2]};
          const double overlap = hit.overlap;
          const detail::ContactGeometry g{overlap, ri, mass(i)};
          const double v_n = vx[i] * nrm[0] + vy[i] * nrm[1] + vz[i] * nrm[2];
          const detail::NormalResult nr = detail::normal_force<kModel>(lp, g, v_n, true);
          s.elastic += nr.energy;
          s.damping += nr.damping_power * lp.dt;
          ++s.wall_contacts;
          max_frac = std::max(max_frac, overlap / ri);
          max_ov = std::max(max_ov, overlap);
          double ffx = nr.fn * nrm[0], ffy = nr.fn * nrm[1], ffz = nr.fn * nrm[2];
          if constexpr (kTangential) {
            const double a = ri - overlap;
            const double cx = a * (wy[i] * nrm[2] - wz[i] * nrm[1]);
            const double cy = a * (wz[i] * nrm[0] - wx[i] * nrm[2]);
            const double cz = a * (wx[i] * nrm[1] - wy[i] * nrm[0]);
            const double vt[3] = {vx[i] - v_n * nrm[0] - cx, vy[i] - v_n * nrm[1] - cy,
                                  vz[i] - v_n * nrm[2] - cz};
            double ft[3];
            detail::tangential_force(&wall_hist[3 * size_t(k)], nrm, vt, nr.k_t, nr.c_t,
                                     lp.mu_wall, nr.fn, lp.dt, ft, s.elastic, s.damping, s.friction);
            ffx += ft[0], ffy += ft[1], ffz += ft[2];
            txi -= a * (nrm[1] * ft[2] - nrm[2] * ft[1]);
            tyi -= a * (nrm[2] * ft[0] - nrm[0] * ft[2]);
            tzi -= a * (nrm[0] * ft[1] - nrm[1] * ft[0]);
          }
          if constexpr (kRolling) {
            const double w_r[3] = {wx[i], wy[i], wz[i]};
            double tr[3];
            detail::rolling_torque(&wall_roll[3 * size_t(k)], w_r, nr.k_n_now, ri,
                                   lp.rolling_mu, nr.fn, lp.dt, tr, s.elastic, s.friction);
            txi += tr[0], tyi += tr[1], tzi += tr[2];
            // the wall takes the opposite torque
            s.wt[0] -= tr[0], s.wt[1] -= tr[1], s.wt[2] -= tr[2];
          }
          fxi += ffx, fyi += ffy, fzi += ffz;
          // reaction on the tank: -F at the contact point, torque about O
          const Vec3& cp = hit.point;
          s.wf[0] -= ffx, s.wf[1] -= ffy, s.wf[2] -= ffz;
          s.wt[0] -= cp[1] * ffz - cp[2] * ffy;
          s.wt[1] -= cp[2] * ffx - cp[0] * ffz;
          s.wt[2] -= cp[0] * ffy - cp[1] * ffx;
        }
      }
      // the wall forces (summed in wall order) to the sums
      if (wb != we) {
        const double v[6] = {fxi * sf, fyi * sf, fzi * sf, txi * st, tyi * st, tzi * st};
        int64_t* a = &force_q[6 * size_t(i)];
        for (int d6 = 0; d6 < 6; ++d6)
          s.max_units = std::max(s.max_units, std::abs(v[d6])), a[d6] += detail::to_units(v[d6]);
      }
      if (max_frac > s.max_ov_frac) s.max_ov_frac = max_frac, s.max_ov_id = id[i];
      s.max_ov = std::max(s.max_ov, max_ov);
    }
    if constexpr (kBatch) s.pair_contacts += n_batch;
    fsums[b] = s;
  }

  // The step's constants of the move part.
  struct MoveConsts {
    double dt, h, drag;
    Vec3 g_eff, grav, om, al;
    bool primed;
  };

  // Move part of block b: its particles' force sums (fixed point) to N and N m and cleared, body
  // forces added, v_n finished, kicked to v_{n+1/2}, drifted to x_{n+1}: (1) the sums read, (2)
  // the integration, branch-free and vectorised, each particle's contributions to the sums
  // written to scratch, (3) the sums added up in particle order.
  template <bool kRotating, bool kDrag, bool kOneMaterial>
  void move_block(uint32_t b, const MoveConsts& mc) {
    const double dt = mc.dt, h = mc.h, drag = mc.drag;
    const Vec3 g_eff = mc.g_eff, grav = mc.grav, om = mc.om, al = mc.al;
    const bool primed_now = mc.primed;
    // the block's particles from index 0: loops over a size_t index from 0 load and store whole
    // vectors (a uint32_t index from `begin`, which may wrap as far as the compiler knows, made
    // them gathers and scatters)
    const uint32_t begin = b * kBlockSize, end = std::min(n, (b + 1) * kBlockSize);
    const size_t count = end - begin;
    double* __restrict px = this->px.data() + begin;
    double* __restrict py = this->py.data() + begin;
    double* __restrict pz = this->pz.data() + begin;
    double* __restrict vx = this->vx.data() + begin;
    double* __restrict vy = this->vy.data() + begin;
    double* __restrict vz = this->vz.data() + begin;
    double* __restrict wx = this->wx.data() + begin;
    double* __restrict wy = this->wy.data() + begin;
    double* __restrict wz = this->wz.data() + begin;
    const float* __restrict bx = this->bx.data() + begin;
    const float* __restrict by = this->by.data() + begin;
    const float* __restrict bz = this->bz.data() + begin;
    const double* __restrict rad = this->rad.data() + begin;
    const uint32_t* __restrict material = this->material.data() + begin;
    const double* __restrict density = this->densities.data();
    int64_t* __restrict force_q = this->force_q.data() + 6 * size_t(begin);
    const double uf = fq_unit_f, ut = fq_unit_t;
    MoveScratch& ms = *move_scratch.local().p;
    // (1) the force sums in N and N m, cleared for the next step
    double* __restrict fx = ms.fx;
    double* __restrict fy = ms.fy;
    double* __restrict fz = ms.fz;
    double* __restrict tx = ms.tx;
    double* __restrict ty = ms.ty;
    double* __restrict tz = ms.tz;
    double* const sums[6] = {fx, fy, fz, tx, ty, tz};
    detail::units_to_sums(force_q, count, uf, ut, sums);
    std::fill(force_q, force_q + 6 * count, int64_t(0));
    // (2) integration; per-particle terms of the sums to scratch (their order stays fixed)
    double* __restrict s_ke = ms.ke;
    double* __restrict s_work = ms.work;
    double* __restrict s_abs = ms.work_abs;
    double* __restrict s_grav = ms.work_gravity;
    double* __restrict s_drag = ms.work_drag;
    double* __restrict s_mx = ms.mx;
    double* __restrict s_my = ms.my;
    double* __restrict s_mz = ms.mz;
    double* __restrict s_d2 = ms.disp2;
    double* __restrict s_bad = ms.bad;
#pragma GCC ivdep
    for (size_t q = 0; q < count; ++q) {
      const size_t j = q;
      const double Fx = fx[q], Fy = fy[q], Fz = fz[q], Tx = tx[q], Ty = ty[q], Tz = tz[q];
      const double r_j = rad[j], m = sphere_mass(density[kOneMaterial ? 0 : material[j]], r_j);
      const double im = 1.0 / m, I = 0.4 * m * r_j * r_j, iI = 1.0 / I;
      // acceleration without velocity-dependent frame terms
      double ax = Fx * im + g_eff[0], ay = Fy * im + g_eff[1], az = Fz * im + g_eff[2];
      const double ux = vx[j], uy = vy[j], uz = vz[j];  // v_{n-1/2} (or v_0)
      double aWx = Tx * iI, aWy = Ty * iI, aWz = Tz * iI;
      const double w0x = wx[j], w0y = wy[j], w0z = wz[j];
      if constexpr (kRotating) {
        const double r[3] = {px[j], py[j], pz[j]};
        // -alpha x r - omega x (omega x r)
        const double axr[3] = {al[1] * r[2] - al[2] * r[1], al[2] * r[0] - al[0] * r[2],
                               al[0] * r[1] - al[1] * r[0]};
        const double oxr[3] = {om[1] * r[2] - om[2] * r[1], om[2] * r[0] - om[0] * r[2],
                               om[0] * r[1] - om[1] * r[0]};
        const double ooxr[3] = {om[1] * oxr[2] - om[2] * oxr[1], om[2] * oxr[0] - om[0] * oxr[2],
                                om[0] * oxr[1] - om[1] * oxr[0]};
        ax -= axr[0] + ooxr[0], ay -= axr[1] + ooxr[1], az -= axr[2] + ooxr[2];
        // Coriolis with v_n from the implicit half kick v_n + h 2 omega x v_n = b, solved
        // exactly: v = (b + (c.b) c - c x b) / (1 + c.c), c = 2 h omega. A plain predictor
        // would make the scheme first order in the Coriolis term.
        double pvx = ux, pvy = uy, pvz = uz;
        if (primed_now) {
          const double b0 = ux + h * ax, b1 = uy + h * ay, b2 = uz + h * az;
          const double c0 = 2 * h * om[0], c1 = 2 * h * om[1], c2 = 2 * h * om[2];
          const double cb = c0 * b0 + c1 * b1 + c2 * b2;
          const double inv = 1.0 / (1.0 + c0 * c0 + c1 * c1 + c2 * c2);
          pvx = (b0 + cb * c0 - (c1 * b2 - c2 * b1)) * inv;
          pvy = (b1 + cb * c1 - (c2 * b0 - c0 * b2)) * inv;
          pvz = (b2 + cb * c2 - (c0 * b1 - c1 * b0)) * inv;
        }
        ax -= 2.0 * (om[1] * pvz - om[2] * pvy);
        ay -= 2.0 * (om[2] * pvx - om[0] * pvz);
        az -= 2.0 * (om[0] * pvy - om[1] * pvx);
        // spin: -alpha - omega x w
        aWx -= al[0] + (om[1] * w0z - om[2] * w0y);
        aWy -= al[1] + (om[2] * w0x - om[0] * w0z);
        aWz -= al[2] + (om[0] * w0y - om[1] * w0x);
      }
      if constexpr (kDrag) {
        ax -= drag * ux, ay -= drag * uy, az -= drag * uz;
        aWx -= drag * w0x, aWy -= drag * w0y, aWz -= drag * w0z;
      }
      // v_n
      double vnx = ux, vny = uy, vnz = uz, wnx = w0x, wny = w0y, wnz = w0z;
      if (primed_now) {
        vnx += h * ax, vny += h * ay, vnz += h * az;
        wnx += h * aWx, wny += h * aWy, wnz += h * aWz;
      }
      s_ke[q] = 0.5 * m * (vnx * vnx + vny * vny + vnz * vnz) + 0.5 * I * (wnx * wnx + wny * wny + wnz * wnz);
      // power of body forces = m (a - F/m) . v_n  (+ spin drag)
      const double bfx = ax - Fx * im, bfy = ay - Fy * im, bfz = az - Fz * im;
      double pw = m * (bfx * vnx + bfy * vny + bfz * vnz);
      pw += I * ((aWx - Tx * iI) * wnx + (aWy - Ty * iI) * wny + (aWz - Tz * iI) * wnz);
      s_work[q] = pw * dt;
      s_abs[q] = std::abs(pw) * dt;
      s_grav[q] = m * (grav[0] * vnx + grav[1] * vny + grav[2] * vnz) * dt;
      if constexpr (kDrag)
        s_drag[q] = -drag * (m * (ux * vnx + uy * vny + uz * vnz) + I * (w0x * wnx + w0y * wny + w0z * wnz)) * dt;
      s_mx[q] = m * px[j], s_my[q] = m * py[j], s_mz[q] = m * pz[j];
      // v_{n+1/2}, x_{n+1}
      vnx += h * ax, vny += h * ay, vnz += h * az;
      wnx += h * aWx, wny += h * aWy, wnz += h * aWz;
      vx[j] = vnx, vy[j] = vny, vz[j] = vnz;
      wx[j] = wnx, wy[j] = wny, wz[j] = wnz;
      px[j] += dt * vnx, py[j] += dt * vny, pz[j] += dt * vnz;
      const double ddx = px[j] - bx[j], ddy = py[j] - by[j], ddz = pz[j] - bz[j];
      const double d2 = ddx * ddx + ddy * ddy + ddz * ddz;
      s_d2[q] = d2;
      s_bad[q] = d2 + vnx + vny + vnz + wnx + wny + wnz;  // non-finite if anything is
    }
    // the float32 kernel's records of the new velocities and spins
    if (float_kernel())
      detail::pack_records(count, vx, vy, vz, wx, wy, wz,
                           records.data() + size_t(detail::kRecord) * begin);
    // (3) the sums: each in 8 lanes (LaneSum, vectorised; a fixed order, so the same bits on
    // any thread count), the first non-finite particle looked for only when the sum of their
    // values says there is one (a non-finite term makes the sum non-finite)
    MoveSums s;
    detail::LaneSum ke, work, work_abs, work_gravity, work_drag, mx, my, mz, bad;
    double top[1] = {0.0};
    const uint32_t c32 = static_cast<uint32_t>(count);
    if constexpr (kDrag)
      detail::lane_totals(c32, {&ke, &work, &work_abs, &work_gravity, &work_drag, &mx, &my, &mz, &bad},
                          {s_ke, s_work, s_abs, s_grav, s_drag, s_mx, s_my, s_mz, s_bad}, top, {s_d2});
    else
      detail::lane_totals(c32, {&ke, &work, &work_abs, &work_gravity, &mx, &my, &mz, &bad},
                          {s_ke, s_work, s_abs, s_grav, s_mx, s_my, s_mz, s_bad}, top, {s_d2});
    s.ke = ke.total(), s.work = work.total(), s.work_abs = work_abs.total();
    s.work_gravity = work_gravity.total();
    if constexpr (kDrag) s.work_drag = work_drag.total();
    s.mx[0] = mx.total(), s.mx[1] = my.total(), s.mx[2] = mz.total();
    s.max_disp2 = top[0];
    if (!std::isfinite(bad.total()))
      for (size_t q = 0; q < count; ++q)
        if (!std::isfinite(s_bad[q])) {
          s.bad_index = begin + static_cast<uint32_t>(q);
          break;
        }
    msums[b] = s;
  }

  // One step's force and move parts, chunk by chunk, one sweep over each chunk's blocks: a
  // block is moved right after its force part, since a block's force part reads only its own
  // and later particles and its particles' reactions come from their own and earlier blocks.
  // Across chunks (their common face): a chunk first runs its first kLeadBlocks blocks,
  // prefetching a share of the face's lines with each (the next chunk's state its face forces
  // read, its own reaction list for writing), then the force parts of its last blocks whose
  // pairs reach into later chunks and says so (early_done), then its other blocks in order,
  // then moves those last blocks (a face block's pairs touch only its own and later particles,
  // so the lead blocks may move before it). Its own first blocks with pairs from earlier chunks
  // (the late blocks) are moved among its first blocks if the earlier chunks' early forces are
  // in by then, else after its last block, when they nearly always are: no thread waits for
  // another in the middle of a step. (With a single late block, the usual case, that is always
  // after the last block. Moving it as soon as the forces are in instead, checked after every
  // block: two threads 0.987 and 0.993 at the far vCPU placement, 10 A/B pairs each, session
  // 19.) A thread waiting for an earlier chunk that no thread has taken runs it itself, so the
  // sweep finishes with any number of threads. The bits are those of force part then move
  // part, block by block.
  template <class Force, class Move>
  void sweep(Force&& force_part, Move&& move_part) {
    const int nc = chunks.count();
#ifdef SILODYN_STEP_TIMERS
    timers.begin_sweep(n_blocks(), nc, chunks.first);
    const struct End {
      detail::StepTimers& t;
      ~End() { t.end_sweep(); }
    } end_sweep{timers};
    const auto force = [&](uint32_t b) { timers.block(b, 0, [&] { force_part(b); }); };
    const auto move = [&](uint32_t b) { timers.block(b, 1, [&] { move_part(b); }); };
#else
    Force& force = force_part;
    Move& move = move_part;
#endif
    if (nc <= 1) {
      for (uint32_t b = 0; b < n_blocks(); ++b) force(b), move(b);
      return;
    }
    const bool f32 = float_kernel();  // which of the next chunk's arrays the face forces read
    // the face's lines dropped after use: decided every 64 steps (reading the hand-overs costs
    // a line from the other core)
    if (step_count % 64 == 0) drop_face_lines = crew.handoff_ns() >= kDropFromHandoffNs;
    const bool drop = drop_face_lines;
    ChunkClaims claims(nc);
    const std::unique_ptr<std::atomic<bool>[]> early_done(new std::atomic<bool>[nc]);
    for (int c = 0; c < nc; ++c) early_done[c].store(false, std::memory_order_relaxed);
    std::atomic<bool> failed{false};  // a chunk threw: nobody waits for forces that never come
    const auto run = [&](auto& self, int c) -> void {
      using clock = std::chrono::steady_clock;
      const uint32_t b0 = chunks.first[c], b1 = chunks.first[c + 1];
      const uint32_t late = chunks.moved_late[c], early = chunks.forced_early[c];
      const auto t0 = clock::now();
      // with a face (blocks from `early` on), the first kLeadBlocks blocks go before it
      const uint32_t lead_end = early < b1 && c + 1 < nc ? std::min(early, b0 + kLeadBlocks) : b0;
      const uint32_t f_lo = b1 * kBlockSize, f_hi = std::max(f_lo, std::min(n, chunks.face_end[c]));
      uint32_t next_late = b0;  // the next of the blocks b0 .. late - 1 to move
      int ready = 0;            // early_done seen for the chunks before this one
      const auto earlier_ready = [&] {
        while (ready < c && early_done[ready].load(std::memory_order_acquire)) ++ready;
        return ready == c;
      };
      // op(address, bytes) for each range of the next chunk's state that the face forces read,
      // particles [p0, p1): positions, and the partners' velocities and spins (the float
      // kernel reads those from their records)
      const auto face_state = [&](uint32_t p0, uint32_t p1, auto&& op) {
        if (p1 <= p0) return;
        for (const Buffer<double>* a : {&px, &py, &pz}) op(a->data() + p0, (p1 - p0) * sizeof(double));
        if (f32)
          op(records.data() + size_t(detail::kRecord) * p0, size_t(p1 - p0) * detail::kRecord * sizeof(float));
        else
          for (const Buffer<double>* a : {&vx, &vy, &vz, &wx, &wy, &wz})
            op(a->data() + p0, (p1 - p0) * sizeof(double));
      };
      const auto absorb = [&] {
        const uint32_t lo = b0 * kBlockSize, hi = std::min(n, b1 * kBlockSize);
        for (int k = 0; k < c; ++k) cross[k].add_to(force_q.data(), lo, hi, fq_scale_f, fq_scale_t);
        // the reactions just read, out of this core's caches: the earlier chunk's thread
        // writes its list again in the next step (session 20: its face block 7.9 -> 7.0 us)
        if (drop && c > 0) cross[c - 1].share(0, 1, evict_lines);
      };
      const auto body = [&](uint32_t b) {
        force(b);
        if (b >= late) move(b);
        else if (next_late < late && earlier_ready()) {
          if (next_late == b0) absorb();
          for (; next_late <= b; ++next_late) move(next_late);
        }
      };
      for (uint32_t b = b0; b < lead_end; ++b) {
        // a share of the face's lines: the other core's state for the face forces, the reaction
        // list (last read by the next chunk's thread) for writing
        const uint32_t k = b - b0, nl = lead_end - b0;
        const uint32_t p0 = f_lo + (f_hi - f_lo) * k / nl, p1 = f_lo + (f_hi - f_lo) * (k + 1) / nl;
        face_state(p0, p1, [](const void* at, size_t bytes) { prefetch_lines(at, bytes, false); });
        cross[c].share(k, nl, [](const char* at, size_t bytes) { prefetch_lines(at, bytes, true); });
        body(b);
      }
      cross[c].clear();
      for (uint32_t b = early; b < b1; ++b) force(b);  // the only blocks that add to cross[c]
      early_done[c].store(true, std::memory_order_release);
      // the next chunk's state the face forces read, out of this core's caches: that chunk's
      // thread rewrites it when it moves its first blocks (session 20: two threads at the far
      // vCPU placement, that move 4.5 -> 3.9 us)
      if (drop) face_state(f_lo, f_hi, evict_lines);
      for (uint32_t b = lead_end; b < early; ++b) body(b);
      // late blocks not yet moved, among them any early ones: wait for the earlier chunks
      double waited = 0.0;
      if (next_late < late && !earlier_ready()) {
        const auto w0 = clock::now();
        for (int k = ready; k < c; ++k)
          while (!early_done[k].load(std::memory_order_acquire)) {
            if (failed.load(std::memory_order_relaxed)) return;
            if (claims.take(k)) self(self, k);
            else cpu_relax();
          }
        waited = std::chrono::duration<double>(clock::now() - w0).count();
      }
      if (next_late == b0 && late > b0) absorb();
      for (; next_late < late; ++next_late) move(next_late);
      for (uint32_t b = std::max(early, late); b < b1; ++b) move(b);
      // the cut balances each chunk's work, without the time spent waiting (or running a
      // chunk no thread had taken)
      chunks.seconds[c] += std::chrono::duration<double>(clock::now() - t0).count() - waited;
    };
    run_chunk_tasks(crew, nc, claims, [&](int c) {
      try {
#ifdef SILODYN_STEP_TIMERS
        const auto start = detail::StepTimers::clock::now();
        run(run, c);
        timers.chunk(c, start, detail::StepTimers::clock::now());
#else
        run(run, c);
#endif
      } catch (...) {
        failed.store(true, std::memory_order_relaxed);
        throw;
      }
    });
  }

  template <NormalModel kModel, bool kTangential, bool kRolling, bool kRotating, bool kDrag>
  void step_blocks(const detail::LawParams& lp, const MoveConsts& mc) {
    sweep([&](uint32_t b) { force_block<kModel, kTangential, kRolling>(b, lp); },
          [&](uint32_t b) {
            // (one material, the usual bed: its density without a gather per particle)
            if (densities.size() == 1) move_block<kRotating, kDrag, true>(b, mc);
            else move_block<kRotating, kDrag, false>(b, mc);
          });
  }
  template <NormalModel kModel, bool kTangential, bool kRolling>
  void step_blocks(const detail::LawParams& lp, const MoveConsts& mc) {
    const bool rotating = mc.om.squaredNorm() > 0.0 || mc.al.squaredNorm() > 0.0;
    if (rotating) {
      if (mc.drag > 0.0) step_blocks<kModel, kTangential, kRolling, true, true>(lp, mc);
      else step_blocks<kModel, kTangential, kRolling, true, false>(lp, mc);
    } else {
      if (mc.drag > 0.0) step_blocks<kModel, kTangential, kRolling, false, true>(lp, mc);
      else step_blocks<kModel, kTangential, kRolling, false, false>(lp, mc);
    }
  }
  template <NormalModel kModel>
  void step_blocks(const detail::LawParams& lp, const MoveConsts& mc) {
    if (has_tangential) {
      if (has_rolling) step_blocks<kModel, true, true>(lp, mc);
      else step_blocks<kModel, true, false>(lp, mc);
    } else {
      if (has_rolling) step_blocks<kModel, false, true>(lp, mc);
      else step_blocks<kModel, false, false>(lp, mc);
    }
  }

  StepOutput step(const FrameKinematics& fk) {
    if (need_rebuild) rebuild();
    if (float_kernel() && !records_fresh) {
      records.resize(size_t(detail::kRecord) * n);
      for_chunks(crew, chunks, [&](uint32_t b) { pack_block_records(b); });
      records_fresh = true;
    }
    const detail::LawParams lp = params();
    const MoveConsts mc{settings.dt,  0.5 * settings.dt, drag_rate,  fk.gravity - fk.accel_origin,
                        fk.gravity,   fk.omega,          fk.alpha,   primed};
    if (law.model == NormalModel::Linear) step_blocks<NormalModel::Linear>(lp, mc);
    else step_blocks<NormalModel::Hertz>(lp, mc);
    // fixed-order reductions
    StepOutput out;
    out.time = t;
    double wf[3] = {0, 0, 0}, wt[3] = {0, 0, 0};
    uint32_t ov_id = kNone;
    double damping = 0.0, friction = 0.0, max_units = 0.0;
    for (const ForceSums& s : fsums) {
      max_units = std::max(max_units, s.max_units);
      for (int d = 0; d < 3; ++d) wf[d] += s.wf[d], wt[d] += s.wt[d];
      out.elastic_energy += s.elastic;
      damping += s.damping, friction += s.friction;
      out.pair_contacts += s.pair_contacts;
      out.wall_contacts += s.wall_contacts;
      out.max_overlap = std::max(out.max_overlap, s.max_ov);
      if (s.max_ov_frac > out.max_overlap_fraction) out.max_overlap_fraction = s.max_ov_frac, ov_id = s.max_ov_id;
    }
    out.wall_wrench.force = Vec3(wf[0], wf[1], wf[2]);
    out.wall_wrench.torque = Vec3(wt[0], wt[1], wt[2]);
    double mx[3] = {0, 0, 0}, max_disp2 = 0.0;
    uint32_t bad = kNone;
    double work = 0.0, work_gravity = 0.0, work_drag = 0.0;
    for (const MoveSums& s : msums) {
      out.kinetic_energy += s.ke;
      work += s.work, work_gravity += s.work_gravity, work_drag += s.work_drag;
      body_work_abs += s.work_abs;
      for (int d = 0; d < 3; ++d) mx[d] += s.mx[d];
      max_disp2 = std::max(max_disp2, s.max_disp2);
      if (bad == kNone && s.bad_index != kNone) bad = s.bad_index;
    }
    body_work += work;
    out.body_work = body_work;
    // The ledger at t_n. The force pass's losses are those of the contacts' motion from t_n-1
    // to t_n (velocities v_n-1/2): in before the snapshot, except at the start, whose springs
    // (loaded by this step) are part of the starting energy. The body forces' work uses v_n
    // (the rectangle rule from t_n): in after it.
    EnergyLedger& e = ledger;
    if (!ledger_started) {
      ledger_e0 = out.kinetic_energy + out.elastic_energy;
      ledger_started = true;
    } else {
      e.damping += damping;
      e.friction += friction;
    }
    e.kinetic = out.kinetic_energy;
    e.elastic = out.elastic_energy;
    e.residual = e.kinetic + e.elastic - ledger_e0 - e.gravity_work - e.frame_work + e.damping + e.friction;
    out.energy = e;
    e.gravity_work += work_gravity;
    e.frame_work += work - work_gravity - work_drag;
    e.damping -= work_drag;
    if (total_mass > 0.0) out.cog = Vec3(mx[0], mx[1], mx[2]) / total_mass;
    primed = true;
    const double t_now = t;
    t += settings.dt;
    ++step_count;
    // rebuild once a particle may have moved half the skin (the float build positions' error
    // counted against it)
    const double half_skin = 0.5 * skin - disp_margin;
    if (half_skin <= 0.0 || max_disp2 > half_skin * half_skin) need_rebuild = true;
    check_guards(out, bad, ov_id, max_units, t_now);
    return out;
  }

  void check_guards(const StepOutput& out, uint32_t bad, uint32_t ov_id, double max_units,
                    double t_now) {
    const Guards& g = settings.guards;
    if (bad != kNone) {
      const uint32_t i = bad;
      std::string what = !std::isfinite(px[i] + py[i] + pz[i]) ? "position"
                         : !std::isfinite(vx[i] + vy[i] + vz[i]) ? "velocity"
                                                                 : "angular velocity";
      throw SimulationStopped(SimulationStopped::Guard::NonFinite,
                              "t = " + fmt(t_now) + " s, particle " + std::to_string(id[i]),
                              "non-finite " + what + " (NaN or infinity) after the step",
                              "finite values; check the input state, dt and the contact law");
    }
    if (!(max_units <= detail::kReactionLimit)) {
      throw SimulationStopped(
          SimulationStopped::Guard::Force, "t = " + fmt(t_now) + " s, whole bed",
          "a contact force or torque beyond the range of the fixed-point force sums (" +
              fmt(detail::kReactionLimit * fq_unit_f) + " N, " +
              fmt(detail::kReactionLimit * fq_unit_t) + " N m)",
          "contact forces below that (128 times the elastic force of an overlap of a whole "
          "radius): such forces come only from a run that has gone unstable; lower dt or check "
          "the input state");
    }
    if (out.max_overlap_fraction > g.max_overlap_fraction) {
      throw SimulationStopped(
          SimulationStopped::Guard::Overlap, "t = " + fmt(t_now) + " s, particle " + std::to_string(ov_id),
          "overlap " + fmt(out.max_overlap) + " m = " + fmt(out.max_overlap_fraction) +
              " of the radius exceeds the limit " + fmt(g.max_overlap_fraction),
          "overlap below the limit; the contact is too soft for the load or dt too large: raise "
          "k_n, lower dt, or raise guards.max_overlap_fraction");
    }
    if (g.check_energy && step_count % static_cast<uint64_t>(g.energy_check_interval) == 0) {
      const double e_sys = out.kinetic_energy + out.elastic_energy;
      if (energy0 < 0.0) {
        energy0 = e_sys;
      } else {
        const double scale = energy0 + body_work_abs + total_mass * kStandardGravity * r_mean;
        const double growth = e_sys - energy0 - body_work;
        if (growth > g.energy_tolerance * scale) {
          throw SimulationStopped(
              SimulationStopped::Guard::Energy, "t = " + fmt(t_now) + " s, whole bed",
              "energy grew by " + fmt(growth) + " J more than the work put in (kinetic " +
                  fmt(out.kinetic_energy) + " J, elastic " + fmt(out.elastic_energy) +
                  " J, body work " + fmt(body_work) + " J): the integration is unstable",
              "growth below " + fmt(g.energy_tolerance) + " x " + fmt(scale) +
                  " J; lower dt (stability limit " + fmt(limit.dt_max) + " s)");
        }
      }
    }
  }
};

// -------------------------------------------------------------------------------------------

DemSystem::DemSystem(const Tank& tank, const ContactLaw& law, const DemSettings& settings,
                     const Bed& bed)
    : impl_(std::make_unique<Impl>()) {
  Impl& s = *impl_;
  s.tank = tank;
  s.law = law;
  s.settings = settings;
  auto positive = [](double v) { return std::isfinite(v) && v > 0.0; };
  auto nonneg = [](double v) { return std::isfinite(v) && v >= 0.0; };
  if (!positive(settings.dt)) throw Error("dem.dt", "found " + fmt(settings.dt) + " s", "a positive time step");
  if (!nonneg(settings.skin_fraction))
    throw Error("dem.skin_fraction", "found " + fmt(settings.skin_fraction), ">= 0");
  if (settings.kernel_batch_pairs == 0)
    throw Error("dem.kernel_batch_pairs", "found 0", "at least 1 listed pair per kernel batch");
  if (const char* why = float32_refusal(law); why && settings.contact_precision == ContactPrecision::Float32)
    throw Error("dem.contact_precision", std::string("found float32 with ") + why,
                "double, or float32 with the linear law and no rolling resistance (their kernel "
                "is double only)");
  if (law.model == NormalModel::Linear) {
    if (!positive(law.k_n)) throw Error("contact.k_n", "found " + fmt(law.k_n) + " N/m", "> 0");
    if (!nonneg(law.c_n)) throw Error("contact.c_n", "found " + fmt(law.c_n) + " N s/m", ">= 0");
    if (law.tangential() && !positive(law.k_t))
      throw Error("contact.k_t", "found " + fmt(law.k_t) + " N/m", "> 0 when friction is on");
    if (!nonneg(law.c_t)) throw Error("contact.c_t", "found " + fmt(law.c_t) + " N s/m", ">= 0");
  } else {
    if (!positive(law.youngs_modulus))
      throw Error("contact.youngs_modulus", "found " + fmt(law.youngs_modulus) + " Pa", "> 0");
    if (!(law.poisson_ratio > -1.0 && law.poisson_ratio < 0.5))
      throw Error("contact.poisson_ratio", "found " + fmt(law.poisson_ratio), "-1 < nu < 0.5");
    if (!(law.restitution > 0.0 && law.restitution <= 1.0))
      throw Error("contact.restitution", "found " + fmt(law.restitution), "0 < e <= 1");
  }
  if (!nonneg(law.mu) || !nonneg(law.mu_wall) || !nonneg(law.rolling_mu))
    throw Error("contact.mu", "found mu = " + fmt(law.mu) + ", mu_wall = " + fmt(law.mu_wall) +
                                  ", rolling_mu = " + fmt(law.rolling_mu),
                "friction coefficients >= 0");
  s.has_tangential = law.tangential();
  s.has_rolling = law.rolling();
  // particles
  const size_t n = bed.size();
  auto check_len = [&](size_t len, const char* name) {
    if (len != n)
      throw Error(std::string("bed.") + name,
                  "has " + std::to_string(len) + " entries, positions have " + std::to_string(n),
                  "the same length for every particle array");
  };
  check_len(bed.y.size(), "y"), check_len(bed.z.size(), "z"), check_len(bed.radius.size(), "radius");
  check_len(bed.material.size(), "material");
  const bool has_v = !bed.vx.empty();
  if (has_v) check_len(bed.vx.size(), "vx"), check_len(bed.vy.size(), "vy"), check_len(bed.vz.size(), "vz");
  const bool has_w = !bed.wx.empty();
  if (has_w) check_len(bed.wx.size(), "wx"), check_len(bed.wy.size(), "wy"), check_len(bed.wz.size(), "wz");
  if (n >= std::numeric_limits<uint32_t>::max() / 8) throw Error("bed", "too many particles", "< 5e8");
  s.n = static_cast<uint32_t>(n);
  s.densities = bed.densities;
  auto zeros = [&](Buffer<double>& v) { v.assign(n, 0.0); };
  auto copy = [](auto& dst, const auto& src) { dst.assign(src.begin(), src.end()); };
  copy(s.px, bed.x), copy(s.py, bed.y), copy(s.pz, bed.z);
  if (has_v) copy(s.vx, bed.vx), copy(s.vy, bed.vy), copy(s.vz, bed.vz);
  else zeros(s.vx), zeros(s.vy), zeros(s.vz);
  if (has_w) copy(s.wx, bed.wx), copy(s.wy, bed.wy), copy(s.wz, bed.wz);
  else zeros(s.wx), zeros(s.wy), zeros(s.wz);
  copy(s.rad, bed.radius);
  copy(s.material, bed.material);
  s.id.resize(n), s.index_of_id.resize(n);
  double min_mass = std::numeric_limits<double>::infinity(), min_r = min_mass, sum_r = 0.0;
  for (size_t i = 0; i < n; ++i) {
    const std::string where = "bed particle " + std::to_string(i);
    if (!(std::isfinite(s.px[i]) && std::isfinite(s.py[i]) && std::isfinite(s.pz[i]) &&
          std::isfinite(s.vx[i]) && std::isfinite(s.vy[i]) && std::isfinite(s.vz[i]) &&
          std::isfinite(s.wx[i]) && std::isfinite(s.wy[i]) && std::isfinite(s.wz[i])))
      throw Error(where, "non-finite position or velocity", "finite values");
    if (!positive(s.rad[i])) throw Error(where, "radius " + fmt(s.rad[i]) + " m", "> 0");
    if (s.material[i] >= s.densities.size())
      throw Error(where, "material " + std::to_string(s.material[i]),
                  "an index below the number of materials (" + std::to_string(s.densities.size()) + ")");
    const double rho = s.densities[s.material[i]];
    if (!positive(rho)) throw Error(where, "density " + fmt(rho) + " kg/m^3", "> 0");
    const double r = s.rad[i];
    const double mass_i = sphere_mass(rho, r);
    s.id[i] = static_cast<uint32_t>(i);
    s.index_of_id[i] = static_cast<uint32_t>(i);
    min_mass = std::min(min_mass, mass_i);
    min_r = std::min(min_r, r);
    s.r_max = std::max(s.r_max, r);
    sum_r += r;
    s.total_mass += mass_i;
  }
  s.r_mean = n ? sum_r / n : 0.0;
  if (n == 0) min_mass = 1.0, min_r = 1.0, s.r_max = 0.01;
  s.limit = stability_limit(law, min_mass, min_r);
  if (settings.guards.check_dt && settings.dt > s.limit.dt_max) {
    throw Error("dem.dt",
                "time step dt = " + fmt(settings.dt) + " s exceeds the contact stability limit " +
                    fmt(s.limit.dt_max) + " s, set by the " + s.limit.reason,
                "dt <= " + fmt(s.limit.dt_max) + " s; fix: lower dt (or use dt \"auto\", which picks " +
                    fmt(auto_dt(s.limit)) + " s), or soften the contact");
  }
  s.take_bed_contacts(bed);
  s.skin = settings.skin_fraction * s.r_max;
  s.init_grid();
  s.fsums.resize(s.n_blocks());
  s.msums.resize(s.n_blocks());
}

DemSystem::~DemSystem() = default;
DemSystem::DemSystem(DemSystem&&) noexcept = default;
DemSystem& DemSystem::operator=(DemSystem&&) noexcept = default;

StepOutput DemSystem::step(const FrameKinematics& frame) { return impl_->step(frame); }

void DemSystem::set_settle_damping(double zeta, double drag_rate) {
  impl_->settle_zeta = zeta;
  impl_->drag_rate = drag_rate;
  impl_->settling = true;
  impl_->place_history();
}
void DemSystem::clear_settle_damping() {
  impl_->settle_zeta = -1.0;
  impl_->drag_rate = 0.0;
  impl_->settling = false;
  impl_->place_history();
  impl_->energy0 = -1.0;  // energy bookkeeping restarts with the scene's own damping
  impl_->body_work = 0.0;
  impl_->body_work_abs = 0.0;
  impl_->ledger = EnergyLedger{};
  impl_->ledger_started = false;
}

void DemSystem::rebuild_neighbors() { impl_->rebuild(); }
double DemSystem::time() const { return impl_->t; }
double DemSystem::dt() const { return impl_->settings.dt; }
size_t DemSystem::size() const { return impl_->n; }
uint64_t DemSystem::steps() const { return impl_->step_count; }
uint64_t DemSystem::neighbor_rebuilds() const { return impl_->rebuilds; }
int64_t DemSystem::thread_handoff_ns() const { return impl_->crew.handoff_ns(); }
uint64_t DemSystem::listed_pairs() const { return impl_->pair_j.size(); }
uint32_t DemSystem::wall_blocks() const { return impl_->wall_blocks(false); }
uint32_t DemSystem::plane_wall_blocks() const { return impl_->wall_blocks(true); }
size_t DemSystem::memory_bytes() const { return impl_->memory_parts().total(); }
DemSystem::MemoryParts DemSystem::memory_parts() const { return impl_->memory_parts(); }
const StabilityLimit& DemSystem::limit() const { return impl_->limit; }
double DemSystem::contact_force(double delta) const {
  const Impl& s = *impl_;
  if (!(delta > 0)) return 0.0;
  if (s.law.model == NormalModel::Linear) return s.law.k_n * delta;
  const double nu = s.law.poisson_ratio;
  const double e_star = s.law.youngs_modulus / (2.0 * (1.0 - nu * nu));  // as params(): wall = pair
  return 4.0 / 3.0 * e_star * std::sqrt(s.r_max) * delta * std::sqrt(delta);
}
double DemSystem::total_mass() const { return impl_->total_mass; }

uint64_t DemSystem::state_hash() const {
  const Impl& s = *impl_;
  StateHasher h;
  for (uint32_t k = 0; k < s.n; ++k) {
    const uint32_t i = s.index_of_id[k];
    const double v[9] = {s.px[i], s.py[i], s.pz[i], s.vx[i], s.vy[i], s.vz[i], s.wx[i], s.wy[i], s.wz[i]};
    h.add_bytes(v, sizeof v);
  }
  h.add(s.t);
  return h.value();
}

Bed DemSystem::bed() const {
  const Impl& s = *impl_;
  Bed b;
  s.give_bed_contacts(b);
  b.densities = s.densities;
  b.tank_name = s.tank.name;
  auto out = [&](std::vector<double>& dst, const Buffer<double>& src) {
    dst.resize(s.n);
    for (uint32_t k = 0; k < s.n; ++k) dst[k] = src[s.index_of_id[k]];
  };
  out(b.x, s.px), out(b.y, s.py), out(b.z, s.pz), out(b.vx, s.vx), out(b.vy, s.vy), out(b.vz, s.vz);
  out(b.wx, s.wx), out(b.wy, s.wy), out(b.wz, s.wz), out(b.radius, s.rad);
  b.material.resize(s.n);
  for (uint32_t k = 0; k < s.n; ++k) b.material[k] = s.material[s.index_of_id[k]];
  return b;
}

MassProperties DemSystem::mass_properties() const {
  const Impl& s = *impl_;
  MassProperties mp;
  Vec3 mx = Vec3::Zero();
  for (uint32_t k = 0; k < s.n; ++k) {
    const uint32_t i = s.index_of_id[k];
    const double m = s.mass_of(i);
    mp.mass += m;
    mx += m * Vec3(s.px[i], s.py[i], s.pz[i]);
  }
  if (mp.mass <= 0.0) return mp;
  mp.cog = mx / mp.mass;
  for (uint32_t k = 0; k < s.n; ++k) {
    const uint32_t i = s.index_of_id[k];
    const Vec3 r = Vec3(s.px[i], s.py[i], s.pz[i]) - mp.cog;
    const double m = s.mass_of(i);
    const double own = 0.4 * m * s.rad[i] * s.rad[i];
    mp.inertia_cog += m * (r.squaredNorm() * Mat3::Identity() - r * r.transpose()) +
                      own * Mat3::Identity();
  }
  return mp;
}

Vec3 DemSystem::position(uint32_t id) const {
  const uint32_t i = impl_->index_of_id.at(id);
  return {impl_->px[i], impl_->py[i], impl_->pz[i]};
}
Vec3 DemSystem::velocity(uint32_t id) const {
  const uint32_t i = impl_->index_of_id.at(id);
  return {impl_->vx[i], impl_->vy[i], impl_->vz[i]};
}
Vec3 DemSystem::spin(uint32_t id) const {
  const uint32_t i = impl_->index_of_id.at(id);
  return {impl_->wx[i], impl_->wy[i], impl_->wz[i]};
}
void DemSystem::set_velocity(uint32_t id, const Vec3& v) {
  const uint32_t i = impl_->index_of_id.at(id);
  impl_->vx[i] = v[0], impl_->vy[i] = v[1], impl_->vz[i] = v[2];
  impl_->records_fresh = false;
}
void DemSystem::set_spin(uint32_t id, const Vec3& w) {
  const uint32_t i = impl_->index_of_id.at(id);
  impl_->wx[i] = w[0], impl_->wy[i] = w[1], impl_->wz[i] = w[2];
  impl_->records_fresh = false;
}

}  // namespace silodyn::dem
