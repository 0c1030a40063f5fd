// Tyre steady-state characteristics: Pacejka's similarity method on a Magic-Formula reference
// curve, with combined slip after Pacejka (force components split along the slip vector, both
// pure-slip curves evaluated at the magnitude of the combined slip).
#include <algorithm>
#include <cmath>

#include "vehicle/vehicle.hpp"

namespace silodyn::vehicle {
namespace {

// Magic Formula in the reference state: force per (mu0 Fz0), slip s in reference-equivalent
// units. B from the initial slope: B C D = C0 / (mu0 Fz0).
double mf_unit(double s, double B, double C, double E) {
  const double x = B * s;
  return std::sin(C * std::atan(x - E * (x - std::atan(x))));
}

struct Axis {
  double mu, stiffness;    // at the actual load: peak friction, N per unit slip
  double mu0, stiffness0;  // at Fz0
  double C, E;
};

// Force of one axis for slip magnitude s >= 0 at load Fz (similarity method):
// F = (mu Fz)/(mu0 Fz0) F0(s_eq), s_eq = s (K / K0) (mu0 Fz0) / (mu Fz).
double similarity_force(const Axis& a, double s, double Fz, double Fz0) {
  const double D0 = a.mu0 * Fz0;
  const double B0 = a.stiffness0 / (a.C * D0);
  const double scale_force = (a.mu * Fz) / D0;
  const double s_eq = s * (a.stiffness / a.stiffness0) / scale_force;
  return scale_force * D0 * mf_unit(s_eq, B0, a.C, a.E);
}

Axis axis_x(const TyreParams& t, double Fz, double lambda) {
  const double dfz = (Fz - t.nominal_load_N) / t.nominal_load_N;
  return {lambda * peak_friction_x(t, Fz),
          Fz * (t.kx0 + t.kx_load * dfz),
          t.mu_x0,
          t.nominal_load_N * t.kx0,
          t.shape_x,
          t.curvature_x};
}
Axis axis_y(const TyreParams& t, double Fz, double lambda) {
  const double dfz = (Fz - t.nominal_load_N) / t.nominal_load_N;
  return {lambda * peak_friction_y(t, Fz),
          Fz * (t.ky0 + t.ky_load * dfz),
          t.mu_y0,
          t.nominal_load_N * t.ky0,
          t.shape_y,
          t.curvature_y};
}

// ---- TMeasy (Rill) ----
struct TmAt {
  double dF0, Fm, sm, Fs, ss;
};
TmAt tm_at(const TMeasyCurve& c, double Fz, double pn) {
  const double r = Fz / pn;
  // quadratic through (0, 0), (pn, X1), (2 pn, X2) for forces: X(Fz) = r [2 X1 - X2/2 - (X1 - X2/2)
  // r]
  auto quad = [r](double X1, double X2) { return r * (2 * X1 - 0.5 * X2 - (X1 - 0.5 * X2) * r); };
  auto lin = [r](double s1, double s2) { return s1 + (s2 - s1) * (r - 1.0); };
  TmAt a;
  a.dF0 = std::max(1e-9, quad(c.dF0_pn * pn, c.dF0_2pn * 2 * pn));
  a.Fm = std::max(1e-9, quad(c.Fm_pn * pn, c.Fm_2pn * 2 * pn));
  a.Fs = std::max(1e-9, quad(c.Fs_pn * pn, c.Fs_2pn * 2 * pn));
  a.sm = std::max(1e-4, lin(c.sm_pn, c.sm_2pn));
  a.ss = std::max(a.sm * 1.01, lin(c.ss_pn, c.ss_2pn));
  return a;
}
// Generalised characteristic: rational up to the maximum, cubic blend to sliding, constant.
double tm_curve(double s, double dF0, double sm, double Fm, double ss, double Fs) {
  if (s <= sm) {
    const double q = s / sm;
    return dF0 * s / (1.0 + q * (q + dF0 * sm / Fm - 2.0));
  }
  if (s < ss) {
    const double q = (s - sm) / (ss - sm);
    return Fm - (Fm - Fs) * q * q * (3.0 - 2.0 * q);
  }
  return Fs;
}
SteadyTyreForce tmeasy_force(const TyreParams& t, double s_x, double s_y, double Fz,
                             double lambda) {
  SteadyTyreForce out;
  TmAt x = tm_at(t.tm_x, Fz, t.nominal_load_N), y = tm_at(t.tm_y, Fz, t.nominal_load_N);
  x.Fm *= lambda, x.Fs *= lambda, y.Fm *= lambda, y.Fs *= lambda;
  // normalising slips (Rill): sum of the slip share and the slope share, each ~1/2
  const double hx = x.sm / (x.sm + y.sm) + (x.Fm / x.dF0) / (x.Fm / x.dF0 + y.Fm / y.dF0);
  const double hy = y.sm / (x.sm + y.sm) + (y.Fm / y.dF0) / (x.Fm / x.dF0 + y.Fm / y.dF0);
  const double nx = s_x / hx, ny = s_y / hy;
  const double s = std::hypot(nx, ny);
  if (s < 1e-12) {
    out.fx = x.dF0;
    out.fy = y.dF0;
    return out;
  }
  const double c = nx / s, sn = ny / s;
  const double dF0 = std::hypot(x.dF0 * hx * c, y.dF0 * hy * sn);
  const double sm = std::hypot(x.sm / hx * c, y.sm / hy * sn);
  const double Fm = std::hypot(x.Fm * c, y.Fm * sn);
  const double ss = std::hypot(x.ss / hx * c, y.ss / hy * sn);
  const double Fs = std::hypot(x.Fs * c, y.Fs * sn);
  const double F = tm_curve(s, dF0, sm, Fm, ss, Fs);
  // secant slopes in the real slips: F_x = F cos = (F / (s hx)) s_x
  out.fx = F / (s * hx);
  out.fy = F / (s * hy);
  out.Fx = out.fx * s_x;
  out.Fy = out.fy * s_y;
  return out;
}

}  // namespace

double peak_friction_x(const TyreParams& t, double Fz) {
  if (t.model == TyreModel::TMeasy) return tm_at(t.tm_x, Fz, t.nominal_load_N).Fm / Fz;
  const double dfz = (Fz - t.nominal_load_N) / t.nominal_load_N;
  return std::max(0.05, t.mu_x0 * (1.0 + t.mu_x_load * dfz));
}
double peak_friction_y(const TyreParams& t, double Fz) {
  if (t.model == TyreModel::TMeasy) return tm_at(t.tm_y, Fz, t.nominal_load_N).Fm / Fz;
  const double dfz = (Fz - t.nominal_load_N) / t.nominal_load_N;
  return std::max(0.05, t.mu_y0 * (1.0 + t.mu_y_load * dfz));
}
double cornering_stiffness(const TyreParams& t, double Fz) {
  if (t.model == TyreModel::TMeasy) return tm_at(t.tm_y, Fz, t.nominal_load_N).dF0;
  const double dfz = (Fz - t.nominal_load_N) / t.nominal_load_N;
  return Fz * (t.ky0 + t.ky_load * dfz);
}
double sliding_friction_x(const TyreParams& t, double Fz) {
  if (t.model == TyreModel::TMeasy) return tm_at(t.tm_x, Fz, t.nominal_load_N).Fs / Fz;
  return peak_friction_x(t, Fz) * std::sin(t.shape_x * kPi / 2);
}

DeflectionStep tyre_deflection_step(double u, double v_s, double f, double v_ref, double c,
                                    double d, double dt) {
  const double k = f / v_ref;
  const double udot = (-k * v_s - c * u) / (k + d + c * dt);
  DeflectionStep r;
  r.u = u + dt * udot;
  r.force = c * r.u + d * udot;
  return r;
}

SteadyTyreForce steady_tyre_force(const TyreParams& t, double s_x, double s_y, double Fz,
                                  double lambda) {
  SteadyTyreForce out;
  if (!(Fz > 0.0)) return out;
  if (t.model == TyreModel::TMeasy) return tmeasy_force(t, s_x, s_y, Fz, lambda);
  const Axis ax = axis_x(t, Fz, lambda), ay = axis_y(t, Fz, lambda);
  const double s = std::hypot(s_x, s_y);
  if (s < 1e-9) {
    out.fx = ax.stiffness;
    out.fy = ay.stiffness;
  } else {
    out.fx = similarity_force(ax, s, Fz, t.nominal_load_N) / s;
    out.fy = similarity_force(ay, s, Fz, t.nominal_load_N) / s;
  }
  out.Fx = out.fx * s_x;
  out.Fy = out.fy * s_y;
  return out;
}

}  // namespace silodyn::vehicle
