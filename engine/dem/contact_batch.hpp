// Batched pair contacts for the linear spring-dashpot law (private to engine/dem): the
// compaction of a block's touching pairs, the kernel, and the loops that add its results up.
//
// The scalar kernel in system.cpp walks each particle's Verlet list and branches on whether a
// pair touches. Here the touching pairs of a block are first gathered into a compact list
// (i, j, pair index); this loop then computes them all without a branch that depends on the
// data, so the compiler vectorises it (AVX2 / AVX-512 on a native build; the second particle's
// values by scalar loads, not gathers, unless the build sets SILODYN_GATHER=ON); the results
// go to contiguous arrays (forces in fixed-point units) that the caller adds to the particles. Same equations as
// contact.hpp: normal F = max(0, k d - c v_n); tangential spring with history rotated into
// the tangent plane (length kept) and a Coulomb cap.
#pragma once

#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <type_traits>
#include <vector>

#include "core/core.hpp"

#if defined(__AVX512F__) && defined(__AVX512VL__) && defined(__AVX512BW__) && defined(__AVX512DQ__)
#include <immintrin.h>
#define SILODYN_COMPACT_AVX512 1
#endif

namespace silodyn::dem::detail {

#ifdef SILODYN_COMPACT_AVX512
// a[j[0]], ..., a[j[7]] as one vector. With SILODYN_NO_GATHER (the default native build:
// CMakeLists.txt, option SILODYN_GATHER) from eight scalar loads, which on AMD Zen 5 are
// faster than one vgatherdpd (engine/dem/README.md, "Session 12"); the same values either way.
inline __m512d load8(const double* a, const uint32_t* j) {
#ifdef SILODYN_NO_GATHER
  return _mm512_set_pd(a[j[7]], a[j[6]], a[j[5]], a[j[4]], a[j[3]], a[j[2]], a[j[1]], a[j[0]]);
#else
  return _mm512_i32gather_pd(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(j)), a, 8);
#endif
}
// The lanes of v where t is set, in order, to out[0 ..): eight entries written (slack).
inline void put_compressed(double* out, __mmask8 t, __m512d v) {
  _mm512_storeu_pd(out, _mm512_maskz_compress_pd(t, v));
}
inline void put_compressed(float* out, __mmask8 t, __m512d v) {
  _mm256_storeu_ps(out, _mm256_maskz_compress_ps(t, _mm512_cvtpd_ps(v)));
}
#endif

struct PairBatchIn {
  // per contact k, contiguous (from compact_touching): x_i - x_j, the two radii
  const double* __restrict dx;
  const double* __restrict dy;
  const double* __restrict dz;
  const double* __restrict ri;
  const double* __restrict rj;
  // per contact k, contiguous: the first particle's velocity and spin (compact_touching reads
  // them with its position: one load and a permute for eight contacts, not a gather each)
  const double* __restrict vix;
  const double* __restrict viy;
  const double* __restrict viz;
  const double* __restrict wix;
  const double* __restrict wiy;
  const double* __restrict wiz;
  // per contact k, contiguous: the old tangential history (compact_touching's HistoryOut)
  const double* __restrict h0;
  const double* __restrict h1;
  const double* __restrict h2;
  const uint32_t* __restrict ci;  // per contact: its particles
  const uint32_t* __restrict cj;
  // per particle: the velocity and spin (the second particle's are read by index: in the
  // kernel's loop these loads fill the time it waits on its square roots, where a pass of their
  // own took longer than the kernel saved), its material, each material's density (settling)
  const double* __restrict vx;
  const double* __restrict vy;
  const double* __restrict vz;
  const double* __restrict wx;
  const double* __restrict wy;
  const double* __restrict wz;
  const uint32_t* __restrict material;
  const double* __restrict density;
};

struct PairBatchOut {
  // per contact k, contiguous, in the fixed-point units of the force sums (to_units, below):
  int64_t* __restrict f0;  // force on i (on j: its negative)
  int64_t* __restrict f1;
  int64_t* __restrict f2;
  int64_t* __restrict ti0;  // torque on i
  int64_t* __restrict ti1;
  int64_t* __restrict ti2;
  int64_t* __restrict tj0;  // torque on j
  int64_t* __restrict tj1;
  int64_t* __restrict tj2;
  double* __restrict fn;  // the normal force (N), for the range guard (kReactionLimit)
  double* __restrict h0;  // new history
  double* __restrict h1;
  double* __restrict h2;
  double* __restrict energy;
  double* __restrict frac;  // overlap / smaller radius
  double* __restrict overlap;
  double* __restrict damping;   // J taken by the dashpots this step (contact.hpp)
  double* __restrict friction;  // J taken by sliding this step (written only with friction)
};

// The touching pairs among listed pairs [p0, p1) (owner base + owner[p], partner pair_j), in
// list order, to ci, cj, cp, with the geometry the test computed (x_i - x_j to gdx, gdy, gdz,
// the radii to gri, grj: the kernel reads them in order instead of gathering them again) and
// the first particle's velocity and spin (gvx .. gwz);
// returns their count. touch[p] becomes 1 for a touching pair and 0 otherwise; pairs that
// touched before and no longer do go to separated (n_sep of them), for the caller to clear
// their history. No branch on the data; kept out of line so that the caller's
// live values do not crowd its registers. The outputs need room for 8 more entries than
// there are listed pairs.
// With kHistory (the kernels' compaction with friction), also the pair's tangential history
// (3 per pair at 3 p in history.hist, of type G: DemSystem keeps it in float while the float32
// kernel runs) goes to history.h0, h1, h2, so that the kernel reads it in order.
// G: the type of the packed values (double, or float for that kernel: x_i - x_j is taken in
// double, then rounded).
template <typename G>
struct HistoryOut {
  const G* hist;
  G* h0;
  G* h1;
  G* h2;
};
// kFirstVelocity false (the float32 kernel's, which reads them from the particles' records in
// its gather pass): the first particle's velocity and spin are not read, gvx .. gwz not written.
template <typename G = double, bool kHistory = false, bool kFirstVelocity = true>
[[gnu::noinline]] inline uint32_t compact_touching(
    uint32_t p0, uint32_t p1, uint32_t base, const uint8_t* __restrict owner,
    const uint32_t* __restrict pair_j,
    const double* __restrict px, const double* __restrict py, const double* __restrict pz,
    const double* __restrict rad, const double* __restrict vx, const double* __restrict vy,
    const double* __restrict vz, const double* __restrict wx, const double* __restrict wy,
    const double* __restrict wz, uint8_t* __restrict touch, uint32_t* __restrict ci,
    uint32_t* __restrict cj, uint32_t* __restrict cp, G* __restrict gdx, G* __restrict gdy,
    G* __restrict gdz, G* __restrict gri, G* __restrict grj,
    G* __restrict gvx, G* __restrict gvy, G* __restrict gvz,
    G* __restrict gwx, G* __restrict gwy, G* __restrict gwz,
    uint32_t* __restrict separated, uint32_t& n_sep, const HistoryOut<G>& history = {}) {
  G* __restrict gh0 = history.h0;
  G* __restrict gh1 = history.h1;
  G* __restrict gh2 = history.h2;
  const G* __restrict hist = history.hist;
  uint32_t n = 0, ns = 0;
  uint32_t p = p0;
#ifdef SILODYN_COMPACT_AVX512
  // Eight pairs at a time: the same arithmetic as the loop below (the same fused multiply-adds
  // in the same order, so the same pairs touch), results packed with compress. Each store
  // writes eight lanes at the current end: the outputs need 8 entries of slack.
  const __m256i vbase = _mm256_set1_epi32(static_cast<int>(base));
  const __m256i lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  for (; p + 8 <= p1; p += 8) {
    const __m256i vi = _mm256_add_epi32(
        vbase, _mm256_cvtepu8_epi32(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(owner + p))));
    const __m256i vj = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(pair_j + p));
    // The eight owners are non-decreasing (a block's pairs in list order) and nearly always
    // span fewer than eight particles: then their data is one load from the first of them,
    // permuted, instead of a gather (a quarter fewer cycles in this loop); the same values.
    __m512d xi, yi, zi, ri, uxi, uyi, uzi, oxi, oyi, ozi;
    const uint32_t o0 = owner[p], span = uint32_t(owner[p + 7]) - o0;
    if (span < 8) [[likely]] {
      const __m512i rel = _mm512_sub_epi64(
          _mm512_cvtepu8_epi64(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(owner + p))),
          _mm512_set1_epi64(o0));
      const __mmask8 need = static_cast<__mmask8>((2u << span) - 1u);  // not past the array
      const size_t f = size_t(base) + o0;
      xi = _mm512_permutexvar_pd(rel, _mm512_maskz_loadu_pd(need, px + f));
      yi = _mm512_permutexvar_pd(rel, _mm512_maskz_loadu_pd(need, py + f));
      zi = _mm512_permutexvar_pd(rel, _mm512_maskz_loadu_pd(need, pz + f));
      ri = _mm512_permutexvar_pd(rel, _mm512_maskz_loadu_pd(need, rad + f));
      if constexpr (kFirstVelocity) {
        uxi = _mm512_permutexvar_pd(rel, _mm512_maskz_loadu_pd(need, vx + f));
        uyi = _mm512_permutexvar_pd(rel, _mm512_maskz_loadu_pd(need, vy + f));
        uzi = _mm512_permutexvar_pd(rel, _mm512_maskz_loadu_pd(need, vz + f));
        oxi = _mm512_permutexvar_pd(rel, _mm512_maskz_loadu_pd(need, wx + f));
        oyi = _mm512_permutexvar_pd(rel, _mm512_maskz_loadu_pd(need, wy + f));
        ozi = _mm512_permutexvar_pd(rel, _mm512_maskz_loadu_pd(need, wz + f));
      }
    } else {
      uint32_t oi[8];
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(oi), vi);
      xi = load8(px, oi), yi = load8(py, oi), zi = load8(pz, oi), ri = load8(rad, oi);
      if constexpr (kFirstVelocity) {
        uxi = load8(vx, oi), uyi = load8(vy, oi), uzi = load8(vz, oi);
        oxi = load8(wx, oi), oyi = load8(wy, oi), ozi = load8(wz, oi);
      }
    }
    const __m512d dx = _mm512_sub_pd(xi, load8(px, pair_j + p));
    const __m512d dy = _mm512_sub_pd(yi, load8(py, pair_j + p));
    const __m512d dz = _mm512_sub_pd(zi, load8(pz, pair_j + p));
    const __m512d rj = load8(rad, pair_j + p);
    const __m512d rs = _mm512_add_pd(ri, rj);
    __m512d d2 = _mm512_mul_pd(dy, dy);
    d2 = _mm512_fmadd_pd(dx, dx, d2);
    d2 = _mm512_fmadd_pd(dz, dz, d2);
    const __mmask8 t = _mm512_cmp_pd_mask(d2, _mm512_mul_pd(rs, rs), _CMP_LT_OQ);
    const __m128i old_touch = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(touch + p));
    const __mmask8 was = static_cast<__mmask8>(_mm_test_epi8_mask(old_touch, old_touch));
    const __mmask8 sep = static_cast<__mmask8>(~t & was);
    const __m256i vp = _mm256_add_epi32(_mm256_set1_epi32(static_cast<int>(p)), lanes);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(ci + n), _mm256_maskz_compress_epi32(t, vi));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(cj + n), _mm256_maskz_compress_epi32(t, vj));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(cp + n), _mm256_maskz_compress_epi32(t, vp));
    put_compressed(gdx + n, t, dx);
    put_compressed(gdy + n, t, dy);
    put_compressed(gdz + n, t, dz);
    put_compressed(gri + n, t, ri);
    put_compressed(grj + n, t, rj);
    if constexpr (kFirstVelocity) {
      put_compressed(gvx + n, t, uxi);
      put_compressed(gvy + n, t, uyi);
      put_compressed(gvz + n, t, uzi);
      put_compressed(gwx + n, t, oxi);
      put_compressed(gwy + n, t, oyi);
      put_compressed(gwz + n, t, ozi);
    }
    if constexpr (kHistory && std::is_same_v<G, double>) {
      // the eight pairs' histories are 24 consecutive doubles (h0 h1 h2 of pair p, of p + 1,
      // ...): three loads, each component picked out of the first two with one permute and of
      // the third with another
      const double* h = hist + 3 * size_t(p);
      const __m512d a = _mm512_loadu_pd(h), b = _mm512_loadu_pd(h + 8), c = _mm512_loadu_pd(h + 16);
      const auto pick = [&](__m512i ab, __mmask8 from_c, __m512i cidx) {
        return _mm512_mask_permutexvar_pd(_mm512_permutex2var_pd(a, ab, b), from_c, cidx, c);
      };
      const __m512d x0 = pick(_mm512_setr_epi64(0, 3, 6, 9, 12, 15, 0, 0), 0xc0,
                              _mm512_setr_epi64(0, 0, 0, 0, 0, 0, 2, 5));
      const __m512d x1 = pick(_mm512_setr_epi64(1, 4, 7, 10, 13, 0, 0, 0), 0xe0,
                              _mm512_setr_epi64(0, 0, 0, 0, 0, 0, 3, 6));
      const __m512d x2 = pick(_mm512_setr_epi64(2, 5, 8, 11, 14, 0, 0, 0), 0xe0,
                              _mm512_setr_epi64(0, 0, 0, 0, 0, 1, 4, 7));
      put_compressed(gh0 + n, t, x0);
      put_compressed(gh1 + n, t, x1);
      put_compressed(gh2 + n, t, x2);
    }
    if constexpr (kHistory && std::is_same_v<G, float>) {
      // the eight pairs' histories are 24 consecutive floats (h0 h1 h2 of pair p, of p + 1,
      // ...): two loads, each component picked out with one permute
      const float* h = hist + 3 * size_t(p);
      const __m512 a = _mm512_loadu_ps(h);
      const __m512 b = _mm512_castps256_ps512(_mm256_loadu_ps(h + 16));
      const auto pick = [&](int c) {
        const __m512i idx = _mm512_setr_epi32(c, c + 3, c + 6, c + 9, c + 12, c + 15, c + 18, c + 21,
                                              0, 0, 0, 0, 0, 0, 0, 0);
        return _mm512_castps512_ps256(_mm512_permutex2var_ps(a, idx, b));
      };
      _mm256_storeu_ps(gh0 + n, _mm256_maskz_compress_ps(t, pick(0)));
      _mm256_storeu_ps(gh1 + n, _mm256_maskz_compress_ps(t, pick(1)));
      _mm256_storeu_ps(gh2 + n, _mm256_maskz_compress_ps(t, pick(2)));
    }
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(separated + ns), _mm256_maskz_compress_epi32(sep, vp));
    _mm_storel_epi64(reinterpret_cast<__m128i*>(touch + p), _mm_maskz_set1_epi8(t, 1));
    n += static_cast<uint32_t>(__builtin_popcount(t));
    ns += static_cast<uint32_t>(__builtin_popcount(sep));
  }
#endif
  for (; p < p1; ++p) {
    const uint32_t i = base + owner[p], j = pair_j[p];
    const double dx = px[i] - px[j], dy = py[i] - py[j], dz = pz[i] - pz[j];
    const double ri = rad[i], rj = rad[j];
    const double rs = ri + rj;
    const uint32_t touching = dx * dx + dy * dy + dz * dz < rs * rs;
    ci[n] = i, cj[n] = j, cp[n] = p;
    gdx[n] = G(dx), gdy[n] = G(dy), gdz[n] = G(dz), gri[n] = G(ri), grj[n] = G(rj);
    if constexpr (kFirstVelocity) {
      gvx[n] = G(vx[i]), gvy[n] = G(vy[i]), gvz[n] = G(vz[i]);
      gwx[n] = G(wx[i]), gwy[n] = G(wy[i]), gwz[n] = G(wz[i]);
    }
    if constexpr (kHistory)
      gh0[n] = G(hist[3 * size_t(p)]), gh1[n] = G(hist[3 * size_t(p) + 1]), gh2[n] = G(hist[3 * size_t(p) + 2]);
    n += touching;
    separated[ns] = p;
    ns += (touching ^ 1u) & touch[p];
    touch[p] = static_cast<uint8_t>(touching);
  }
  n_sep = ns;
  return n;
}

// Force sums in fixed point. A contact's force and torques are added to its particles' integer
// sums: 6 per particle, the force in units of 1 / scale_f N and the torque in units of
// 1 / scale_t N m (powers of two). Integer sums do not depend on the order of the additions,
// so any block on any thread may add to any particle, and the sums, and so the results, are
// the same for every thread count; a pair's force and reaction cancel exactly. Each value is
// rounded to the nearest unit (to_units).
inline constexpr double kReactionLimit = 2251799813685248.0;  // 2^51 units, where to_units is
// exact; 2^12 such values on one particle still fit in 63 bits
// x rounded to the nearest integer (ties to even, so -x gives exactly -q(x)) for |x| < 2^51:
// x + 1.5 2^52 lies in [2^52, 2^53), whose doubles are the integers, and its bits less those of
// 1.5 2^52 are that integer. Two operations, vectorised, and no undefined behaviour out of range
// (a wrong value, which the range guard stops).
inline int64_t to_units(double x) {
  constexpr double kMagic = 6755399441055744.0;  // 1.5 2^52
  return std::bit_cast<int64_t>(x + kMagic) - std::bit_cast<int64_t>(kMagic);
}

// The force sums of `count` particles (6 per particle, as the integer sums: force in units of
// unit_f N, torque in units of unit_t N m) in N and N m, to six arrays: out[d][p] = q[6 p + d]
// times its unit. On AVX-512, eight particles at a time: six vector conversions, then the 8 x 6
// transposed with permutes (the compiler does not vectorise the strided reads, and a scalar
// conversion is one value at a time); the same products as the scalar loop.
inline void units_to_sums(const int64_t* __restrict q, size_t count, double unit_f, double unit_t,
                          double* const out[6]) {
  double* __restrict o0 = out[0];
  double* __restrict o1 = out[1];
  double* __restrict o2 = out[2];
  double* __restrict o3 = out[3];
  double* __restrict o4 = out[4];
  double* __restrict o5 = out[5];
  size_t p = 0;
#ifdef SILODYN_COMPACT_AVX512
  // value d of the eight particles: those of particles 0-3 lie in vectors 0-2 (values 0 .. 23),
  // those of 4-7 at the same places in vectors 3-5; vector r's share picked from (r, r + 3)
  struct Transpose {
    int64_t idx[6][3][8];
    __mmask8 mask[6][3];
  };
  static constexpr Transpose tr = [] {
    Transpose t{};
    for (int d = 0; d < 6; ++d)
      for (int l = 0; l < 8; ++l) {
        const int g = 6 * (l & 3) + d, r = g / 8;
        t.idx[d][r][l] = (l < 4 ? 0 : 8) + g - 8 * r;
        t.mask[d][r] = static_cast<__mmask8>(t.mask[d][r] | (1u << l));
      }
    return t;
  }();
  const double uf = unit_f, ut = unit_t;
  const __m512d unit[3] = {_mm512_setr_pd(uf, uf, uf, ut, ut, ut, uf, uf),
                           _mm512_setr_pd(uf, ut, ut, ut, uf, uf, uf, ut),
                           _mm512_setr_pd(ut, ut, uf, uf, uf, ut, ut, ut)};
  for (; p + 8 <= count; p += 8) {
    __m512d a[6];
    for (int r = 0; r < 6; ++r)
      a[r] = _mm512_mul_pd(_mm512_cvtepi64_pd(_mm512_loadu_si512(q + 6 * p + 8 * r)), unit[r % 3]);
    for (int d = 0; d < 6; ++d) {
      const auto pick = [&](int r) {
        return _mm512_permutex2var_pd(a[r], _mm512_loadu_si512(tr.idx[d][r]), a[r + 3]);
      };
      __m512d v = pick(0);
      v = _mm512_mask_blend_pd(tr.mask[d][1], v, pick(1));
      v = _mm512_mask_blend_pd(tr.mask[d][2], v, pick(2));
      _mm512_storeu_pd(out[d] + p, v);
    }
  }
#endif
  for (; p < count; ++p) {
    const int64_t* r = &q[6 * p];
    o0[p] = double(r[0]) * unit_f, o1[p] = double(r[1]) * unit_f, o2[p] = double(r[2]) * unit_f;
    o3[p] = double(r[3]) * unit_t, o4[p] = double(r[4]) * unit_t, o5[p] = double(r[5]) * unit_t;
  }
}

// The tangential spring-dashpot with Coulomb cap of contact.hpp (tangential_force), branch-free
// for the batched kernels (pairs and walls): the history x rotated into the plane normal to n
// (keeping its length) and stepped by vt dt, the force g = -k_t p - c_t vt capped at mu fn
// (sliding, the spring then holds what the cap allows). Adds the dashpot's loss (sticking) to
// `damping` and the spring's energy to `energy`; `friction` is the sliding loss (0 sticking).
// R: double, or float for the float32 kernel.
template <typename R>
struct TangentialSpring {
  R g0, g1, g2;  // force
  R p0, p1, p2;  // new history
  R friction;
};
template <typename R>
inline TangentialSpring<R> tangential_spring(R x0, R x1, R x2, R n0, R n1, R n2, R vt0, R vt1,
                                             R vt2, R k_t, R c_t, R inv_kt, R mu, R fn, R dt,
                                             R& damping, R& energy) {
  const R xn = x0 * n0 + x1 * n1 + x2 * n2;
  const R old2 = x0 * x0 + x1 * x1 + x2 * x2;
  R p0 = x0 - xn * n0, p1 = x1 - xn * n1, p2 = x2 - xn * n2;
  const R new2 = p0 * p0 + p1 * p1 + p2 * p2;
  const R scale = new2 > R(0) ? std::sqrt(old2 / (new2 > R(0) ? new2 : R(1))) : R(1);
  p0 = p0 * scale + vt0 * dt;
  p1 = p1 * scale + vt1 * dt;
  p2 = p2 * scale + vt2 * dt;
  R g0 = -k_t * p0 - c_t * vt0, g1 = -k_t * p1 - c_t * vt1, g2 = -k_t * p2 - c_t * vt2;
  const R ft2 = g0 * g0 + g1 * g1 + g2 * g2;
  const R cap = mu * fn;
  const bool slide = ft2 > cap * cap;
  const R s = slide ? cap / std::sqrt(slide ? ft2 : R(1)) : R(1);
  g0 *= s, g1 *= s, g2 *= s;
  p0 = slide ? -(g0 + c_t * vt0) * inv_kt : p0;
  p1 = slide ? -(g1 + c_t * vt1) * inv_kt : p1;
  p2 = slide ? -(g2 + c_t * vt2) * inv_kt : p2;
  // the losses as in contact.hpp: sticking the dashpot's, sliding the capped force's
  const R lost_slide = -(g0 * vt0 + g1 * vt1 + g2 * vt2) * dt -
                            R(0.5) * k_t * (p0 * p0 + p1 * p1 + p2 * p2 - old2);
  damping += slide ? R(0) : c_t * (vt0 * vt0 + vt1 * vt1 + vt2 * vt2) * dt;
  energy += R(0.5) * k_t * (p0 * p0 + p1 * p1 + p2 * p2);
  return {g0, g1, g2, p0, p1, p2, slide ? lost_slide : R(0)};
}

// The float32 kernel's arrays (ContactPrecision::Float32): its inputs all contiguous
// (compact_touching<float, kTangential, false> packs the geometry and the history;
// gather_records, once for each particle, their velocities and spins); its
// results in N and N m, which add_pair_results turns into fixed-point units as the double
// kernel does.
struct PairBatchInF {
  const float* __restrict dx;  // x_i - x_j
  const float* __restrict dy;
  const float* __restrict dz;
  const float* __restrict ri;
  const float* __restrict rj;
  const float* __restrict vix;  // first particle's velocity and spin
  const float* __restrict viy;
  const float* __restrict viz;
  const float* __restrict wix;
  const float* __restrict wiy;
  const float* __restrict wiz;
  const float* __restrict vjx;  // second particle's
  const float* __restrict vjy;
  const float* __restrict vjz;
  const float* __restrict wjx;
  const float* __restrict wjy;
  const float* __restrict wjz;
  const float* __restrict h0;  // old history (kTangential)
  const float* __restrict h1;
  const float* __restrict h2;
};
struct PairBatchOutF {  // per contact: as PairBatchOut, the force and torques in N and N m
  float* __restrict fn;
  float* __restrict f0;
  float* __restrict f1;
  float* __restrict f2;
  float* __restrict ti0;
  float* __restrict ti1;
  float* __restrict ti2;
  float* __restrict tj0;
  float* __restrict tj1;
  float* __restrict tj2;
  float* __restrict h0;
  float* __restrict h1;
  float* __restrict h2;
  float* __restrict energy;
  float* __restrict damping;
  float* __restrict friction;
  float* __restrict overlap;
  float* __restrict frac;
};
// The linear law's pair contacts, in double (PairBatchIn / PairBatchOut: the second particle's
// velocity and spin read by index, the force and torques stored in units) or in float (R =
// float, the float32 kernel: PairBatchInF / PairBatchOutF, below: contiguous arrays only). One
// text for both, the operations in the same order.
// k_n, c_n, k_t, c_t, mu: the law; while settling (kSettle, settle_zeta >= 0) c_n, c_t are
// 2 zeta sqrt(k m*) instead. A template case: the masses, the division for m* and two square
// roots are not computed in the maneuver (the float kernel is the maneuver's only).
// A contact is one long chain of dependent square roots and divisions (the normal, the
// history's rescaling, the Coulomb cap): with one vector of contacts at a time the core waits
// on that chain. On AVX-512 the loop takes sixteen contacts at a time (simdlen): for doubles
// two vectors, each value in two registers, whose chains interleave; the compiler emits each
// operation twice, the same way. (Two copies of the loop body written out, one for each vector,
// gave other bits in each. For floats sixteen are one vector; two, simdlen 32, were no faster.)
// Every contact goes through the vector loop: it runs to count rounded up to a multiple of
// kPairKernelStep, on whatever the arrays hold past count (initialised values: DemSystem's
// scratch is zeroed when allocated, and holds earlier contacts; ci and cj there must be
// particles: the double kernel reads the second particle's velocity and spin by cj, and while
// settling both particles' materials), and writes results there too. So every array of In and
// Out needs room for kPairKernelStep - 1 entries past count. The loop's remainder code (the
// compiler's: scalar here) never runs, so a contact's bits depend neither on its place in the
// batch nor on the batch's size (DemKernel.ContactResultsDoNotDependOnTheirPlaceInTheVectorLoop).
inline constexpr uint32_t kPairKernelStep = 16;
template <typename R, bool kTangential, bool kSettle, class In, class Out>
void linear_pair_kernel(uint32_t count, const In& in, const Out& out, double k_n_, double c_n_law_,
                        double k_t_, double c_t_law_, double mu_, double dt_, double settle_zeta,
                        double scale_f, double scale_t) {
  constexpr bool kFloat = std::is_same_v<R, float>;
  static_assert(!(kFloat && kSettle), "the float kernel is the maneuver's only");
  constexpr bool settling = kSettle;
  const R k_n = R(k_n_), c_n_law = R(c_n_law_), k_t = R(k_t_), c_t_law = R(c_t_law_);
  const R mu = R(mu_), dt = R(dt_);
  const R zeta2 = R(2.0 * (settling ? settle_zeta : 0.0));
  const R inv_kt = kTangential ? R(1.0 / k_t_) : R(0);
  // every contact in the vector loop: count rounded up (the arrays' slack)
  const uint32_t padded = (count + kPairKernelStep - 1) / kPairKernelStep * kPairKernelStep;
#ifdef __AVX512F__
#pragma omp simd simdlen(kPairKernelStep)
#else
#pragma omp simd
#endif
  for (uint32_t k = 0; k < padded; ++k) {
    R vjx, vjy, vjz;
    if constexpr (kFloat) {
      vjx = in.vjx[k], vjy = in.vjy[k], vjz = in.vjz[k];
    } else {
      const uint32_t j = in.cj[k];
      vjx = in.vx[j], vjy = in.vy[j], vjz = in.vz[j];
    }
    const R dx = in.dx[k], dy = in.dy[k], dz = in.dz[k];
    const R ri = in.ri[k], rj = in.rj[k];
    const R d2 = dx * dx + dy * dy + dz * dz;
    const R d = std::sqrt(d2);
    const bool apart = d > R(0);
    const R inv_d = R(1) / (apart ? d : R(1));
    const R n0 = apart ? dx * inv_d : R(0), n1 = apart ? dy * inv_d : R(0),
            n2 = apart ? dz * inv_d : R(1);
    const R ov = ri + rj - d;
    const R vrx = in.vix[k] - vjx, vry = in.viy[k] - vjy, vrz = in.viz[k] - vjz;
    const R v_n = vrx * n0 + vry * n1 + vrz * n2;
    R m_eff = R(0), c_n = c_n_law;
    if constexpr (settling) {
      // the masses as DemSystem computes them (sphere_mass)
      const uint32_t i = in.ci[k], j = in.cj[k];
      const R mi = in.density[in.material[i]] * 4.0 / 3.0 * kPi * ri * ri * ri;
      const R mj = in.density[in.material[j]] * 4.0 / 3.0 * kPi * rj * rj * rj;
      m_eff = mi * mj / (mi + mj);
      c_n = zeta2 * std::sqrt(k_n * m_eff);
    }
    R fn = k_n * ov - c_n * v_n;
    fn = fn > R(0) ? fn : R(0);
    R damping = (k_n * ov - fn) * v_n * dt;
    R energy = R(0.5) * k_n * ov * ov;
    out.frac[k] = ov / (ri < rj ? ri : rj);  // a division, not two more gathers
    out.overlap[k] = ov;
    R f0 = fn * n0, f1 = fn * n1, f2 = fn * n2;
    R tix = 0, tiy = 0, tiz = 0, tjx = 0, tjy = 0, tjz = 0;
    if constexpr (kTangential) {
      R c_t = c_t_law;
      if constexpr (settling) c_t = zeta2 * std::sqrt(k_t * m_eff);
      const R ai = ri - R(0.5) * ov, aj = rj - R(0.5) * ov;
      R wjx, wjy, wjz;
      if constexpr (kFloat) {
        wjx = in.wjx[k], wjy = in.wjy[k], wjz = in.wjz[k];
      } else {
        const uint32_t j = in.cj[k];
        wjx = in.wx[j], wjy = in.wy[j], wjz = in.wz[j];
      }
      const R x0 = in.h0[k], x1 = in.h1[k], x2 = in.h2[k];
      const R sx = ai * in.wix[k] + aj * wjx, sy = ai * in.wiy[k] + aj * wjy,
              sz = ai * in.wiz[k] + aj * wjz;
      const R vt0 = vrx - v_n * n0 - (sy * n2 - sz * n1);
      const R vt1 = vry - v_n * n1 - (sz * n0 - sx * n2);
      const R vt2 = vrz - v_n * n2 - (sx * n1 - sy * n0);
      const TangentialSpring<R> t = tangential_spring<R>(x0, x1, x2, n0, n1, n2, vt0, vt1, vt2,
                                                         k_t, c_t, inv_kt, mu, fn, dt, damping,
                                                         energy);
      out.friction[k] = t.friction;
      out.h0[k] = t.p0, out.h1[k] = t.p1, out.h2[k] = t.p2;
      const R g0 = t.g0, g1 = t.g1, g2 = t.g2;
      f0 += g0, f1 += g1, f2 += g2;
      const R c0 = n1 * g2 - n2 * g1, c1 = n2 * g0 - n0 * g2, c2 = n0 * g1 - n1 * g0;
      tix = -ai * c0, tiy = -ai * c1, tiz = -ai * c2;
      tjx = -aj * c0, tjy = -aj * c1, tjz = -aj * c2;
    }
    out.fn[k] = fn;  // |force| <= (1 + mu) fn, |torque| <= r mu fn: the caller's range guard
    if constexpr (kFloat) {
      out.f0[k] = f0, out.f1[k] = f1, out.f2[k] = f2;
      out.ti0[k] = tix, out.ti1[k] = tiy, out.ti2[k] = tiz;
      out.tj0[k] = tjx, out.tj1[k] = tjy, out.tj2[k] = tjz;
    } else {
      const double q0 = f0 * scale_f, q1 = f1 * scale_f, q2 = f2 * scale_f;
      const double q3 = tix * scale_t, q4 = tiy * scale_t, q5 = tiz * scale_t;
      const double q6 = tjx * scale_t, q7 = tjy * scale_t, q8 = tjz * scale_t;
      out.f0[k] = to_units(q0), out.f1[k] = to_units(q1), out.f2[k] = to_units(q2);
      out.ti0[k] = to_units(q3), out.ti1[k] = to_units(q4), out.ti2[k] = to_units(q5);
      out.tj0[k] = to_units(q6), out.tj1[k] = to_units(q7), out.tj2[k] = to_units(q8);
    }
    out.energy[k] = energy;
    out.damping[k] = damping;
  }
}

template <bool kTangential, bool kSettle>
void linear_pair_batch(uint32_t count, const PairBatchIn& in, const PairBatchOut& out, double k_n,
                       double c_n_law, double k_t, double c_t_law, double mu, double dt,
                       double settle_zeta, double scale_f, double scale_t) {
  linear_pair_kernel<double, kTangential, kSettle>(count, in, out, k_n, c_n_law, k_t, c_t_law, mu,
                                                   dt, settle_zeta, scale_f, scale_t);
}

template <bool kTangential>
void linear_pair_batch_f32(uint32_t count, const PairBatchInF& in, const PairBatchOutF& out,
                           double k_n, double c_n, double k_t, double c_t, double mu, double dt) {
  linear_pair_kernel<float, kTangential, false>(count, in, out, k_n, c_n, k_t, c_t, mu, dt, -1.0,
                                                1.0, 1.0);
}

// The float32 kernel's copy of the velocities and spins: one record of eight floats per
// particle (vx vy vz wx wy wz 0 0, rounded to float), 32 bytes, so that gathering a second
// particle's six values is one load. DemSystem writes a block's records as it moves the block.
constexpr int kRecord = 8;
#ifdef SILODYN_COMPACT_AVX512
// r[p][q] to r[q][p] for eight vectors of eight floats (unpack, shuffle, then swap halves)
inline void transpose8(__m256 (&r)[8]) {
  __m256 t[8], u[8];
  for (int q = 0; q < 8; q += 2)
    t[q] = _mm256_unpacklo_ps(r[q], r[q + 1]), t[q + 1] = _mm256_unpackhi_ps(r[q], r[q + 1]);
  for (int q = 0; q < 8; q += 4) {
    u[q] = _mm256_shuffle_ps(t[q], t[q + 2], 0x44), u[q + 1] = _mm256_shuffle_ps(t[q], t[q + 2], 0xee);
    u[q + 2] = _mm256_shuffle_ps(t[q + 1], t[q + 3], 0x44);
    u[q + 3] = _mm256_shuffle_ps(t[q + 1], t[q + 3], 0xee);
  }
  for (int q = 0; q < 4; ++q)
    r[q] = _mm256_permute2f128_ps(u[q], u[q + 4], 0x20), r[q + 4] = _mm256_permute2f128_ps(u[q], u[q + 4], 0x31);
}
#endif
// The records of `count` particles from their velocities and spins (six arrays from the first).
inline void pack_records(size_t count, const double* __restrict vx, const double* __restrict vy,
                         const double* __restrict vz, const double* __restrict wx,
                         const double* __restrict wy, const double* __restrict wz,
                         float* __restrict rec) {
  size_t p = 0;
#ifdef SILODYN_COMPACT_AVX512
  for (; p + 8 <= count; p += 8) {
    __m256 r[8] = {_mm512_cvtpd_ps(_mm512_loadu_pd(vx + p)), _mm512_cvtpd_ps(_mm512_loadu_pd(vy + p)),
                   _mm512_cvtpd_ps(_mm512_loadu_pd(vz + p)), _mm512_cvtpd_ps(_mm512_loadu_pd(wx + p)),
                   _mm512_cvtpd_ps(_mm512_loadu_pd(wy + p)), _mm512_cvtpd_ps(_mm512_loadu_pd(wz + p)),
                   _mm256_setzero_ps(),                      _mm256_setzero_ps()};
    transpose8(r);
    for (int q = 0; q < 8; ++q) _mm256_storeu_ps(rec + kRecord * (p + q), r[q]);
  }
#endif
  for (; p < count; ++p) {
    float* o = rec + kRecord * p;
    o[0] = float(vx[p]), o[1] = float(vy[p]), o[2] = float(vz[p]);
    o[3] = float(wx[p]), o[4] = float(wy[p]), o[5] = float(wz[p]);
    o[6] = o[7] = 0.0f;
  }
}

// For the float32 kernel, one of each contact's particles' velocity and spin (contacts
// [k0, k1), particle cj[k]: the kernel's first or second particles) from their records: read
// for the touching pairs only (in the compaction they would be read for every listed pair;
// the history is read there, in order). Eight contacts at a time: eight record loads,
// transposed.
inline void gather_records(uint32_t k0, uint32_t k1, const uint32_t* __restrict cj,
                               const float* __restrict rec, float* __restrict ovx,
                               float* __restrict ovy, float* __restrict ovz,
                               float* __restrict owx, float* __restrict owy,
                               float* __restrict owz) {
  uint32_t k = k0;
#ifdef SILODYN_COMPACT_AVX512
  for (; k + 8 <= k1; k += 8) {
    __m256 r[8];
    for (int q = 0; q < 8; ++q) r[q] = _mm256_loadu_ps(rec + kRecord * size_t(cj[k + q]));
    transpose8(r);
    _mm256_storeu_ps(ovx + k, r[0]), _mm256_storeu_ps(ovy + k, r[1]), _mm256_storeu_ps(ovz + k, r[2]);
    _mm256_storeu_ps(owx + k, r[3]), _mm256_storeu_ps(owy + k, r[4]), _mm256_storeu_ps(owz + k, r[5]);
  }
#endif
  for (; k < k1; ++k) {
    const float* o = rec + kRecord * size_t(cj[k]);
    ovx[k] = o[0], ovy[k] = o[1], ovz[k] = o[2];
    owx[k] = o[3], owy[k] = o[4], owz[k] = o[5];
  }
}

// The wall contacts of a block (linear law), batched as the pair contacts: per contact k, the
// particle, its wall candidate slot (history at 3 ck[k]) and where it touches (the unit normal
// along which the wall pushes, the overlap), found by wall_hit.
struct WallBatchIn {
  const uint32_t* __restrict ci;  // particle
  const uint32_t* __restrict ck;  // wall candidate slot
  const double* __restrict n0;    // unit normal
  const double* __restrict n1;
  const double* __restrict n2;
  const double* __restrict ov;  // overlap
  // per particle (gathered)
  const double* __restrict vx;
  const double* __restrict vy;
  const double* __restrict vz;
  const double* __restrict wx;
  const double* __restrict wy;
  const double* __restrict wz;
  const double* __restrict rad;
  const uint32_t* __restrict material;  // into density
  const double* __restrict density;
  const double* __restrict hist;  // 3 per wall candidate, read
};

struct WallBatchOut {
  double* __restrict f0;  // force on the particle (the wall takes its negative)
  double* __restrict f1;
  double* __restrict f2;
  double* __restrict t0;  // torque on the particle
  double* __restrict t1;
  double* __restrict t2;
  double* __restrict h0;  // new history
  double* __restrict h1;
  double* __restrict h2;
  double* __restrict fn;      // normal force (N), for the range guard
  double* __restrict energy;  // elastic energy of the normal and tangential springs (J)
  double* __restrict damping;   // J taken by the dashpots this step
  double* __restrict friction;  // J taken by sliding this step (written only with friction)
};

// The linear law's wall contacts: normal_force and tangential_force of contact.hpp (the scalar
// kernel's), with the wall's lever arm r - overlap, written branch-free so that the compiler
// vectorises the loop over contacts (the scalar loop was bound by the latency of its square
// roots and divisions, one contact after the other). settle_zeta >= 0 (kSettle): c_n, c_t are
// 2 zeta sqrt(k m) with the particle's mass.
template <bool kTangential, bool kSettle>
void linear_wall_batch(uint32_t count, const WallBatchIn& in, const WallBatchOut& out, double k_n,
                       double c_n_law, double k_t, double c_t_law, double mu, double dt,
                       double settle_zeta) {
  const double zeta2 = 2.0 * (kSettle ? settle_zeta : 0.0);
  const double inv_kt = kTangential ? 1.0 / k_t : 0.0;
#pragma GCC ivdep
  for (uint32_t k = 0; k < count; ++k) {
    const uint32_t i = in.ci[k];
    const double n0 = in.n0[k], n1 = in.n1[k], n2 = in.n2[k], ov = in.ov[k];
    const double vx = in.vx[i], vy = in.vy[i], vz = in.vz[i];
    const double v_n = vx * n0 + vy * n1 + vz * n2;
    double c_n = c_n_law, c_t = c_t_law;
    if constexpr (kSettle) {
      const double ri = in.rad[i];
      const double m = in.density[in.material[i]] * 4.0 / 3.0 * kPi * ri * ri * ri;
      c_n = zeta2 * std::sqrt(k_n * m);
      c_t = zeta2 * std::sqrt(k_t * m);
    }
    const double elastic_n = k_n * ov;
    double fn = elastic_n - c_n * v_n;
    fn = fn > 0.0 ? fn : 0.0;
    double damping = (elastic_n - fn) * v_n * dt;
    double energy = 0.5 * k_n * ov * ov;
    double f0 = fn * n0, f1 = fn * n1, f2 = fn * n2;
    double t0 = 0.0, t1 = 0.0, t2 = 0.0;
    if constexpr (kTangential) {
      const double a = in.rad[i] - ov;
      const double wx = in.wx[i], wy = in.wy[i], wz = in.wz[i];
      const double vt0 = vx - v_n * n0 - a * (wy * n2 - wz * n1);
      const double vt1 = vy - v_n * n1 - a * (wz * n0 - wx * n2);
      const double vt2 = vz - v_n * n2 - a * (wx * n1 - wy * n0);
      const uint32_t q = in.ck[k];
      const TangentialSpring<double> t = tangential_spring<double>(
          in.hist[3 * q], in.hist[3 * q + 1], in.hist[3 * q + 2], n0, n1, n2, vt0, vt1, vt2, k_t,
          c_t, inv_kt, mu, fn, dt, damping, energy);
      out.friction[k] = t.friction;
      out.h0[k] = t.p0, out.h1[k] = t.p1, out.h2[k] = t.p2;
      const double g0 = t.g0, g1 = t.g1, g2 = t.g2;
      f0 += g0, f1 += g1, f2 += g2;
      // torque on the particle: -a n x F_t
      t0 = -a * (n1 * g2 - n2 * g1);
      t1 = -a * (n2 * g0 - n0 * g2);
      t2 = -a * (n0 * g1 - n1 * g0);
    }
    out.f0[k] = f0, out.f1[k] = f1, out.f2[k] = f2;
    out.t0[k] = t0, out.t1[k] = t1, out.t2[k] = t2;
    out.fn[k] = fn;
    out.energy[k] = energy;
    out.damping[k] = damping;
  }
}

// A reaction for a particle of another thread's chunk, added by that thread.
struct CrossReaction {
  uint32_t j;
  int64_t q[6];
};
// The float32 kernel's reaction as it came out of the kernel (f: the force on i, t: the torque
// on j, in N and N m): 28 bytes instead of 56. These lists are what one core writes and the
// other reads every step, so half the bytes is half the cache lines that cross between them
// (measured: the face 0.2-0.4 us a step shorter, the two-thread speed-up up by under 1 %;
// engine/dem/README.md, "Session 23"); the receiving chunk turns them into units as
// add_pair_results does (to_units of the value times the scale, the force negated in units),
// so the sums have the same bits.
struct CrossReactionF {
  uint32_t j;
  float f[3];
  float t[3];
};
// One chunk's reactions for particles of later chunks: in units (the double and the scalar
// kernels) or as floats (the float32 kernel).
struct CrossList {
  std::vector<CrossReaction> q;
  std::vector<CrossReactionF> f;
  void clear() {
    q.clear();
    f.clear();
  }
  // op(address, bytes) for share k of nl of each list's memory (k = 0, nl = 1: all of it)
  template <class Op>
  void share(size_t k, size_t nl, Op&& op) const {
    const auto part = [&](const char* at, size_t bytes) {
      const size_t o0 = bytes * k / nl, o1 = bytes * (k + 1) / nl;
      if (o1 > o0) op(at + o0, o1 - o0);
    };
    part(reinterpret_cast<const char*>(q.data()), q.size() * sizeof(CrossReaction));
    part(reinterpret_cast<const char*>(f.data()), f.size() * sizeof(CrossReactionF));
  }
  // the reactions for particles [lo, hi) added to their sums (force_q, 6 per particle)
  void add_to(int64_t* __restrict force_q, uint32_t lo, uint32_t hi, double scale_f,
              double scale_t) const {
    for (const CrossReaction& e : q)
      if (e.j >= lo && e.j < hi)
        for (int d = 0; d < 6; ++d) force_q[6 * size_t(e.j) + d] += e.q[d];
    for (const CrossReactionF& e : f)
      if (e.j >= lo && e.j < hi) {
        int64_t* r = &force_q[6 * size_t(e.j)];
        for (int d = 0; d < 3; ++d) r[d] -= to_units(double(e.f[d]) * scale_f);
        for (int d = 0; d < 3; ++d) r[3 + d] += to_units(double(e.t[d]) * scale_t);
      }
  }
};

// One contact in units (q: force on i, torque on i, torque on j) to its particles' sums: the
// force to i and its negative to j, each one's torque; j's share to `far` when j is at or
// beyond `split` (another chunk's). Used by the batched loop below and the scalar kernel.
inline void add_contact_units(int64_t* __restrict force_q, uint32_t i, uint32_t j,
                              const int64_t (&q)[9], uint32_t split, CrossList& far) {
  int64_t* a = &force_q[6 * size_t(i)];
  a[0] += q[0], a[1] += q[1], a[2] += q[2], a[3] += q[3], a[4] += q[4], a[5] += q[5];
  if (j < split) [[likely]] {
    int64_t* r = &force_q[6 * size_t(j)];
    r[0] -= q[0], r[1] -= q[1], r[2] -= q[2], r[3] += q[6], r[4] += q[7], r[5] += q[8];
  } else {
    far.q.push_back({j, {-q[0], -q[1], -q[2], q[6], q[7], q[8]}});
  }
}

// Adds each contact's force and torque (in units, from the kernel) to its two particles'
// fixed-point sums (force_q, 6 per particle: force on i, its negative on j, each one's torque);
// when j is at or beyond `split` (another chunk's) its part goes to `far` instead. With
// friction, stores the new tangential history (3 at 3 p). Out of line: alone, its array
// pointers stay in registers.
// Out: PairBatchOut (the double kernel's: units), or PairBatchOutF (the float32 kernel's: N and
// N m, to units here as the double kernel does, to_units of the value times scale_f or
// scale_t). Hist: the type of the stored history (float with PairBatchOutF: DemSystem's
// pair_hist_f, which holds the kernel's floats as they are).
template <bool kTangential, class Out = PairBatchOut, class Hist = double>
[[gnu::noinline]] void add_pair_results(uint32_t count, const uint32_t* __restrict ci,
                                        const uint32_t* __restrict cj, const uint32_t* __restrict cp,
                                        const Out& bo, int64_t* __restrict force_q,
                                        uint32_t split, CrossList& far,
                                        Hist* __restrict pair_hist, double scale_f = 1.0,
                                        double scale_t = 1.0) {
  using V = std::remove_cvref_t<decltype(*bo.f0)>;  // int64_t (units) or float
  using H = std::remove_cvref_t<decltype(*bo.h0)>;
  constexpr bool kUnits = std::is_same_v<V, int64_t>;
  const V* __restrict f0 = bo.f0;
  const V* __restrict f1 = bo.f1;
  const V* __restrict f2 = bo.f2;
  const V* __restrict ti0 = bo.ti0;
  const V* __restrict ti1 = bo.ti1;
  const V* __restrict ti2 = bo.ti2;
  const V* __restrict tj0 = bo.tj0;
  const V* __restrict tj1 = bo.tj1;
  const V* __restrict tj2 = bo.tj2;
  const H* __restrict h0 = bo.h0;
  const H* __restrict h1 = bo.h1;
  const H* __restrict h2 = bo.h2;
  // a value in units
  const auto units = [&](const V* a, uint32_t k, double scale) -> int64_t {
    if constexpr (kUnits) return a[k];
    else return to_units(double(a[k]) * scale);
  };
  uint32_t k = 0;
#ifdef SILODYN_COMPACT_AVX512
  // Eight contacts at a time: their values (f, ti, two of tj: eight arrays) transposed into one
  // row per contact (24 shuffles), so each particle's six sums take one masked load, add and
  // store instead of six scalar ones built from nine arrays. The same integer additions as the
  // loop below, so the same sums.
  const __m512i zero = _mm512_setzero_si512();
  // lanes 0-5 of v to a[0..5]: a 256-bit and a 128-bit load, add and store (masked 512-bit
  // ones were 9 % slower: a masked store does not forward to the next contact's load)
  const auto add_row = [](int64_t* a, __m512i v) {
    __m256i* lo = reinterpret_cast<__m256i*>(a);
    __m128i* hi = reinterpret_cast<__m128i*>(a + 4);
    _mm256_storeu_si256(lo, _mm256_add_epi64(_mm256_loadu_si256(lo), _mm512_castsi512_si256(v)));
    _mm_storeu_si128(hi, _mm_add_epi64(_mm_loadu_si128(hi), _mm512_extracti64x2_epi64(v, 2)));
  };
  // eight values in units: loaded, or (float) widened, scaled and rounded as to_units does
  const __m512d magic = _mm512_set1_pd(6755399441055744.0);
  const auto load_units = [&](const V* a, double scale) -> __m512i {
    if constexpr (kUnits) {
      return _mm512_loadu_si512(a);
    } else {
      const __m512d x = _mm512_mul_pd(_mm512_cvtps_pd(_mm256_loadu_ps(a)), _mm512_set1_pd(scale));
      return _mm512_sub_epi64(_mm512_castpd_si512(_mm512_add_pd(x, magic)), _mm512_castpd_si512(magic));
    }
  };
  for (; k + 8 <= count; k += 8) {
    const __m512i a0 = load_units(f0 + k, scale_f), a1 = load_units(f1 + k, scale_f);
    const __m512i a2 = load_units(f2 + k, scale_f), a3 = load_units(ti0 + k, scale_t);
    const __m512i a4 = load_units(ti1 + k, scale_t), a5 = load_units(ti2 + k, scale_t);
    const __m512i a6 = load_units(tj0 + k, scale_t), a7 = load_units(tj1 + k, scale_t);
    const __m512i last = load_units(tj2 + k, scale_t);
    // 8 x 8 transpose: row[c] = (f0 f1 f2 ti0 ti1 ti2 tj0 tj1) of contact k + c
    const __m512i t0 = _mm512_unpacklo_epi64(a0, a1), t1 = _mm512_unpackhi_epi64(a0, a1);
    const __m512i t2 = _mm512_unpacklo_epi64(a2, a3), t3 = _mm512_unpackhi_epi64(a2, a3);
    const __m512i t4 = _mm512_unpacklo_epi64(a4, a5), t5 = _mm512_unpackhi_epi64(a4, a5);
    const __m512i t6 = _mm512_unpacklo_epi64(a6, a7), t7 = _mm512_unpackhi_epi64(a6, a7);
    const __m512i u0 = _mm512_shuffle_i64x2(t0, t2, 0x88), u1 = _mm512_shuffle_i64x2(t0, t2, 0xdd);
    const __m512i u2 = _mm512_shuffle_i64x2(t1, t3, 0x88), u3 = _mm512_shuffle_i64x2(t1, t3, 0xdd);
    const __m512i u4 = _mm512_shuffle_i64x2(t4, t6, 0x88), u5 = _mm512_shuffle_i64x2(t4, t6, 0xdd);
    const __m512i u6 = _mm512_shuffle_i64x2(t5, t7, 0x88), u7 = _mm512_shuffle_i64x2(t5, t7, 0xdd);
    const __m512i row[8] = {_mm512_shuffle_i64x2(u0, u4, 0x88), _mm512_shuffle_i64x2(u2, u6, 0x88),
                            _mm512_shuffle_i64x2(u1, u5, 0x88), _mm512_shuffle_i64x2(u3, u7, 0x88),
                            _mm512_shuffle_i64x2(u0, u4, 0xdd), _mm512_shuffle_i64x2(u2, u6, 0xdd),
                            _mm512_shuffle_i64x2(u1, u5, 0xdd), _mm512_shuffle_i64x2(u3, u7, 0xdd)};
    // the history, as rows of four lanes (h0 h1 h2 and one unused), each stored with a
    // three-lane masked store instead of three scalar ones: float (the float32 kernel's, into
    // pair_hist_f), the eight contacts in two vectors; double, two contacts to a vector
    [[maybe_unused]] __m512 hrow[2];
    [[maybe_unused]] __m512d drow[4];
    constexpr bool kRows = kTangential && std::is_same_v<H, float> && std::is_same_v<Hist, float>;
    constexpr bool kRowsD = kTangential && std::is_same_v<H, double> && std::is_same_v<Hist, double>;
    if constexpr (kRowsD) {
      const __m512d x0 = _mm512_loadu_pd(h0 + k), x1 = _mm512_loadu_pd(h1 + k);
      const __m512d x2 = _mm512_loadu_pd(h2 + k);
#pragma GCC unroll 4
      for (int q = 0; q < 4; ++q) {
        const int e = 2 * q, o = 2 * q + 1;  // the two contacts
        const __m512d r01 = _mm512_permutex2var_pd(x0, _mm512_setr_epi64(e, 8 + e, 0, 0, o, 8 + o, 0, 0), x1);
        drow[q] = _mm512_mask_permutexvar_pd(r01, 0x44, _mm512_setr_epi64(0, 0, e, 0, 0, 0, o, 0), x2);
      }
    }
    if constexpr (kRows) {
      const __m512 x01 = _mm512_insertf32x8(_mm512_castps256_ps512(_mm256_loadu_ps(h0 + k)),
                                            _mm256_loadu_ps(h1 + k), 1);
      const __m512 x2 = _mm512_castps256_ps512(_mm256_loadu_ps(h2 + k));
      hrow[0] = _mm512_permutex2var_ps(
          x01, _mm512_setr_epi32(0, 8, 16, 0, 1, 9, 17, 0, 2, 10, 18, 0, 3, 11, 19, 0), x2);
      hrow[1] = _mm512_permutex2var_ps(
          x01, _mm512_setr_epi32(4, 12, 20, 0, 5, 13, 21, 0, 6, 14, 22, 0, 7, 15, 23, 0), x2);
    }
#pragma GCC unroll 8
    for (int c = 0; c < 8; ++c) {
      const uint32_t i = ci[k + c], j = cj[k + c];
      add_row(force_q + 6 * size_t(i), row[c]);
      // j's row (-f0 -f1 -f2 tj0 tj1 tj2): lanes 0-2 and 6-7 of the row, lane c of `last`
      const __m512i pick = _mm512_setr_epi64(0, 1, 2, 6, 7, 8 + c, 0, 0);
      __m512i jr = _mm512_permutex2var_epi64(row[c], pick, last);
      jr = _mm512_mask_sub_epi64(jr, 0x07, zero, jr);
      if (j < split) [[likely]] {
        add_row(force_q + 6 * size_t(j), jr);
      } else if constexpr (kUnits) {
        CrossReaction e;
        e.j = j;
        _mm512_mask_storeu_epi64(e.q, 0x3f, jr);
        far.q.push_back(e);
      } else {
        const uint32_t at = k + c;
        far.f.push_back({j, {f0[at], f1[at], f2[at]}, {tj0[at], tj1[at], tj2[at]}});
      }
      if constexpr (kRows) {
        const __m128 hc = c % 4 == 0   ? _mm512_castps512_ps128(hrow[c / 4])
                          : c % 4 == 1 ? _mm512_extractf32x4_ps(hrow[c / 4], 1)
                          : c % 4 == 2 ? _mm512_extractf32x4_ps(hrow[c / 4], 2)
                                       : _mm512_extractf32x4_ps(hrow[c / 4], 3);
        _mm_mask_storeu_ps(&pair_hist[3 * size_t(cp[k + c])], 0x7, hc);
      } else if constexpr (kRowsD) {
        const __m256d hc = c % 2 == 0 ? _mm512_castpd512_pd256(drow[c / 2])
                                      : _mm512_extractf64x4_pd(drow[c / 2], 1);
        _mm256_mask_storeu_pd(&pair_hist[3 * size_t(cp[k + c])], 0x7, hc);
      } else if constexpr (kTangential) {
        Hist* h = &pair_hist[3 * size_t(cp[k + c])];
        h[0] = h0[k + c], h[1] = h1[k + c], h[2] = h2[k + c];
      }
    }
  }
#endif
  for (; k < count; ++k) {
    const int64_t q[9] = {units(f0, k, scale_f),  units(f1, k, scale_f),  units(f2, k, scale_f),
                          units(ti0, k, scale_t), units(ti1, k, scale_t), units(ti2, k, scale_t),
                          units(tj0, k, scale_t), units(tj1, k, scale_t), units(tj2, k, scale_t)};
    if constexpr (kUnits) {
      add_contact_units(force_q, ci[k], cj[k], q, split, far);
    } else if (cj[k] < split) [[likely]] {
      add_contact_units(force_q, ci[k], cj[k], q, split, far);
    } else {  // j's share as the kernel's floats (CrossReactionF); i's in units
      int64_t* a = &force_q[6 * size_t(ci[k])];
      for (int d = 0; d < 6; ++d) a[d] += q[d];
      far.f.push_back({cj[k], {f0[k], f1[k], f2[k]}, {tj0[k], tj1[k], tj2[k]}});
    }
    if constexpr (kTangential) {
      Hist* h = &pair_hist[3 * size_t(cp[k])];
      h[0] = h0[k], h[1] = h1[k], h[2] = h2[k];
    }
  }
}

// A sum in 8 lanes (the k-th value added goes to lane k % 8), the lanes added in order at the
// end: a fixed order, so deterministic, and a loop the compiler vectorises. Values may come in
// several calls of add(): the lanes carry over, so the sum has the same bits as one call over
// all of them (a block's contacts are handled in sub-batches).
// v[0..8) as eight doubles in one vector (GCC's vector extension), converted exactly from
// float: one vcvtps2pd on AVX-512 (GCC's own conversion took two halves and an insert)
typedef double Lanes8 __attribute__((vector_size(64)));
// (an out parameter: a 64-byte vector returned by value changes the ABI on builds without
// AVX-512, which GCC warns about)
template <typename T>
inline void load_lanes8(const T* v, Lanes8& out) {
#ifdef SILODYN_COMPACT_AVX512
  if constexpr (std::is_same_v<T, float>) {
    out = Lanes8(_mm512_cvtps_pd(_mm256_loadu_ps(v)));
    return;
  }
#endif
  typedef T In __attribute__((vector_size(8 * sizeof(T))));
  In x;
  std::memcpy(&x, v, sizeof x);
  out = __builtin_convertvector(x, Lanes8);
}

class LaneSum {
  template <typename T, int K, int M>
  friend void lane_totals(uint32_t, LaneSum* const (&)[K], const T* const (&)[K], double (&)[M],
                          const T* const (&)[M]);

 public:
  // T: double, or float (the float32 kernel's values, each rounded to double first)
  template <typename T>
  void add(const T* __restrict v, uint32_t n) {
    uint32_t k = 0;
    for (; k < n && next_ != 0; ++k) lane_[next_] += double(v[k]), next_ = (next_ + 1) % 8;
    if (k + 8 <= n) {
      // the lanes in one vector (GCC's vector extension: eight lane-wise adds, the same bits as
      // eight scalar ones), so that they stay in a register through the loop
      Lanes8 acc;
      std::memcpy(&acc, lane_, sizeof acc);
      Lanes8 x;
      for (; k + 8 <= n; k += 8) load_lanes8(v + k, x), acc += x;
      std::memcpy(lane_, &acc, sizeof acc);
    }
    for (; k < n; ++k) lane_[next_++] += double(v[k]);
  }
  double total() const {
    double s = 0.0;
    for (double x : lane_) s += x;
    return s;
  }

 private:
  double lane_[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  uint32_t next_ = 0;  // the lane of the next value
};

// Several LaneSums and largest values over the same n entries in one pass: sums[q] takes
// sv[q][0..n) as its add() would (the same bits; the sums must have had the same counts
// added so far, as a kernel's do), and max[m] becomes the largest of itself and mv[m][0..n)
// (which order gives does not matter). One pass, each chain in its own register, instead of
// K + M passes each waiting on its one chain. T: double, or float for the float32 kernel.
template <typename T, int K, int M>
void lane_totals(uint32_t n, LaneSum* const (&sums)[K], const T* const (&sv)[K], double (&max)[M],
                 const T* const (&mv)[M]) {
  const uint32_t lead = sums[0]->next_ == 0 ? 0 : std::min<uint32_t>(n, 8 - sums[0]->next_);
  for (int q = 0; q < K; ++q) sums[q]->add(sv[q], lead);  // to lane 0
  for (int m = 0; m < M; ++m)
    for (uint32_t k = 0; k < lead; ++k) max[m] = double(mv[m][k]) > max[m] ? double(mv[m][k]) : max[m];
  Lanes8 acc[K], top[M];
  for (int q = 0; q < K; ++q) std::memcpy(&acc[q], sums[q]->lane_, sizeof(Lanes8));
  for (int m = 0; m < M; ++m)
    for (int l = 0; l < 8; ++l) top[m][l] = max[m];
  uint32_t k = lead;
  for (; k + 8 <= n; k += 8) {
    Lanes8 v;
    for (int q = 0; q < K; ++q) load_lanes8(sv[q] + k, v), acc[q] += v;
    for (int m = 0; m < M; ++m) load_lanes8(mv[m] + k, v), top[m] = v > top[m] ? v : top[m];
  }
  for (int q = 0; q < K; ++q) std::memcpy(sums[q]->lane_, &acc[q], sizeof(Lanes8));
  for (int m = 0; m < M; ++m)
    for (int l = 0; l < 8; ++l) max[m] = top[m][l] > max[m] ? top[m][l] : max[m];
  for (int q = 0; q < K; ++q) sums[q]->add(sv[q] + k, n - k);  // the rest, from lane 0
  for (int m = 0; m < M; ++m)
    for (uint32_t r = k; r < n; ++r) max[m] = double(mv[m][r]) > max[m] ? double(mv[m][r]) : max[m];
}

// Largest of v[0..n) and 0, in 8 lanes as LaneSum (T: double, or float for the float32 kernel).
template <typename T>
inline double lane_max(const T* __restrict v, uint32_t n) {
  T lane[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  uint32_t k = 0;
  for (; k + 8 <= n; k += 8)
    for (int l = 0; l < 8; ++l) lane[l] = v[k + l] > lane[l] ? v[k + l] : lane[l];
  for (int l = 0; k < n; ++k, ++l) lane[l] = v[k] > lane[l] ? v[k] : lane[l];
  T m = 0;
  for (T x : lane) m = x > m ? x : m;
  return double(m);
}

}  // namespace silodyn::dem::detail
