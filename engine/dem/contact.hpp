// Contact kernels (private to engine/dem): the force of one contact, for the law and the
// features a scene uses. Kernels are templates on the normal model and on whether
// tangential history and rolling resistance exist, so a frictionless scene carries no
// history and a scene without rolling resistance no rolling terms.
#pragma once

#include <cmath>

#include "dem/dem.hpp"

namespace silodyn::dem::detail {

// Per-step constants of the law (damping may be overridden while settling).
struct LawParams {
  double k_n, c_n, k_t, c_t;          // linear
  double e_star_pair, g_star_pair;    // Hertz, pair: E*, G*
  double e_star_wall, g_star_wall;    // Hertz, wall (wall = same material)
  double beta_damp;                   // Hertz: -2 sqrt(5/6) beta (>= 0)
  double mu, mu_wall, rolling_mu;
  double dt;
  // settle override: damping ratio for linear (c = 2 zeta sqrt(k m*)); < 0 means off
  double settle_zeta;
};

struct ContactGeometry {
  double overlap;   // m
  double r_eff;     // R* (pair) or r (wall), m
  double m_eff;     // m* (pair) or m (wall), kg
};

// Normal force magnitude (>= 0), the tangential stiffness and damping to use, the elastic
// energy of the normal spring, and the power the dashpot takes out of the relative motion
// (-(F_n - F_elastic) v_n, >= 0 when the force is not clipped at zero; with F_n clipped the
// dashpot cancels the spring and takes F_elastic v_n).
struct NormalResult {
  double fn;
  double k_t, c_t;
  double energy;
  double k_n_now;  // current normal stiffness (for rolling stiffness)
  double damping_power;  // W
};

template <NormalModel kModel>
inline NormalResult normal_force(const LawParams& p, const ContactGeometry& g, double v_n,
                                 bool wall) {
  NormalResult r;
  if constexpr (kModel == NormalModel::Linear) {
    double c_n = p.c_n, c_t = p.c_t;
    if (p.settle_zeta >= 0.0) {
      c_n = 2.0 * p.settle_zeta * std::sqrt(p.k_n * g.m_eff);
      c_t = 2.0 * p.settle_zeta * std::sqrt(p.k_t * g.m_eff);
    }
    r.fn = p.k_n * g.overlap - c_n * v_n;
    r.damping_power = p.k_n * g.overlap;  // elastic force, until below
    r.k_t = p.k_t;
    r.c_t = c_t;
    r.energy = 0.5 * p.k_n * g.overlap * g.overlap;
    r.k_n_now = p.k_n;
  } else {
    const double e_star = wall ? p.e_star_wall : p.e_star_pair;
    const double g_star = wall ? p.g_star_wall : p.g_star_pair;
    const double sqrt_rd = std::sqrt(g.r_eff * g.overlap);
    const double s_n = 2.0 * e_star * sqrt_rd;
    const double s_t = 8.0 * g_star * sqrt_rd;
    const double k_n = (2.0 / 3.0) * s_n;
    double beta = p.beta_damp;
    if (p.settle_zeta >= 0.0) beta = 2.0 * p.settle_zeta;  // ~ zeta-scaled damping
    const double gamma_n = beta * std::sqrt(s_n * g.m_eff);
    r.fn = k_n * g.overlap - gamma_n * v_n;
    r.damping_power = k_n * g.overlap;  // elastic force, until below
    r.k_t = s_t;
    r.c_t = beta * std::sqrt(s_t * g.m_eff);
    r.energy = 0.4 * k_n * g.overlap * g.overlap;
    r.k_n_now = k_n;
  }
  if (r.fn < 0.0) r.fn = 0.0;
  r.damping_power = (r.damping_power - r.fn) * v_n;
  return r;
}

// Tangential spring-dashpot with Coulomb cap. xi is the spring history (updated), vt the
// tangential relative velocity at the contact point, n the unit normal. Returns the force and
// adds the spring energy to `energy`. Sticking, the dashpot takes c_t |vt|^2 dt (added to
// `damping`); sliding, the capped force is friction: it takes the work it does against the
// relative motion, -F_t . vt dt, less what the spring stored, 1/2 k_t (|xi_new|^2 -
// |xi_rotated|^2) (added to `friction`).
inline void tangential_force(double* xi, const double n[3], const double vt[3], double k_t,
                             double c_t, double mu, double fn, double dt, double f_t[3],
                             double& energy, double& damping, double& friction) {
  // Rotate the history into the current tangent plane, keeping its length.
  const double xn = xi[0] * n[0] + xi[1] * n[1] + xi[2] * n[2];
  const double old2 = xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2];
  double p0 = xi[0] - xn * n[0], p1 = xi[1] - xn * n[1], p2 = xi[2] - xn * n[2];
  const double new2 = p0 * p0 + p1 * p1 + p2 * p2;
  // (Always rescaled: a "skip when negligible" test mispredicts often and costs more than
  // the sqrt and division it saves.)
  if (new2 > 0.0) {
    const double s = std::sqrt(old2 / new2);
    p0 *= s;
    p1 *= s;
    p2 *= s;
  }
  p0 += vt[0] * dt;
  p1 += vt[1] * dt;
  p2 += vt[2] * dt;
  double f0 = -k_t * p0 - c_t * vt[0];
  double f1 = -k_t * p1 - c_t * vt[1];
  double f2 = -k_t * p2 - c_t * vt[2];
  const double ft2 = f0 * f0 + f1 * f1 + f2 * f2;
  const double cap = mu * fn;
  const double spring_before = old2;  // the rotation keeps the length
  if (ft2 > cap * cap) {  // sliding: ft2 > 0 here
    const double s = cap / std::sqrt(ft2);
    f0 *= s;
    f1 *= s;
    f2 *= s;
    // The spring holds exactly what the cap allows.
    const double inv_k = 1.0 / k_t;
    p0 = -(f0 + c_t * vt[0]) * inv_k;
    p1 = -(f1 + c_t * vt[1]) * inv_k;
    p2 = -(f2 + c_t * vt[2]) * inv_k;
    friction += -(f0 * vt[0] + f1 * vt[1] + f2 * vt[2]) * dt -
                0.5 * k_t * (p0 * p0 + p1 * p1 + p2 * p2 - spring_before);
  } else {
    damping += c_t * (vt[0] * vt[0] + vt[1] * vt[1] + vt[2] * vt[2]) * dt;
  }
  xi[0] = p0;
  xi[1] = p1;
  xi[2] = p2;
  f_t[0] = f0;
  f_t[1] = f1;
  f_t[2] = f2;
  energy += 0.5 * k_t * (p0 * p0 + p1 * p1 + p2 * p2);
}

// Elastic-plastic rolling resistance (epsd2): spring torque history m_r from the relative
// rolling velocity w_r, capped at rolling_mu * R* * F_n. Returns the torque on the first body.
// The rolling spring's energy |m_r|^2 / (2 k_r) is added to `energy`; the cap takes
// m_r . (m_trial - m_r) / k_r (added to `friction`).
inline void rolling_torque(double* m_r, const double w_r[3], double k_n_now, double r_eff,
                           double rolling_mu, double fn, double dt, double torque[3],
                           double& energy, double& friction) {
  const double k_r = 2.25 * k_n_now * rolling_mu * rolling_mu * r_eff * r_eff;
  double t0 = m_r[0] - k_r * w_r[0] * dt;
  double t1 = m_r[1] - k_r * w_r[1] * dt;
  double t2 = m_r[2] - k_r * w_r[2] * dt;
  const double cap = rolling_mu * r_eff * fn;
  const double t2sum = t0 * t0 + t1 * t1 + t2 * t2;
  const double inv_kr = k_r > 0.0 ? 1.0 / k_r : 0.0;
  if (t2sum > cap * cap && t2sum > 0.0) {
    const double s = cap / std::sqrt(t2sum);
    friction += (1.0 - s) * s * t2sum * inv_kr;  // m_r = s m_trial
    t0 *= s;
    t1 *= s;
    t2 *= s;
  }
  energy += 0.5 * (t0 * t0 + t1 * t1 + t2 * t2) * inv_kr;
  m_r[0] = t0;
  m_r[1] = t1;
  m_r[2] = t2;
  torque[0] = t0;
  torque[1] = t1;
  torque[2] = t2;
}

}  // namespace silodyn::dem::detail
