// The truck's equations of motion (Newton-Euler equations of three bodies projected onto ten
// generalised speeds, plus four wheel spins and eight tyre deflections) and the fixed-step
// semi-implicit integrator. See engine/vehicle/README.md for the derivation and stability.
#include <algorithm>
#include <cmath>

#include "vehicle/vehicle.hpp"

namespace silodyn::vehicle {
namespace {

constexpr int kN =
    10;  // generalised speeds: v_P (3), omega (3), zdot_f, phidot_f, zdot_r, phidot_r
using Jac = Eigen::Matrix<double, 3, kN>;
using MatN = Eigen::Matrix<double, kN, kN>;
using VecN = Eigen::Matrix<double, kN, 1>;

Mat3 skew(const Vec3& a) {
  Mat3 m;
  m << 0, -a.z(), a.y(), a.z(), 0, -a.x(), -a.y(), a.x(), 0;
  return m;
}

Mat3 parallel_axis(double m, const Vec3& d) {
  return m * (d.squaredNorm() * Mat3::Identity() - d * d.transpose());
}

Mat3 rot_x(double phi) {
  const double c = std::cos(phi), s = std::sin(phi);
  Mat3 r;
  r << 1, 0, 0, 0, c, -s, 0, s, c;
  return r;
}

// M += J^T S J and h += J^T f for a 3 x kN Jacobian (plain loops over fixed sizes: the compiler
// vectorises them; faster here than skipping the zero columns).
void add_jtsj(MatN& M, const Jac& J, const Mat3& S) {
  const Eigen::Matrix<double, 3, kN> SJ = S.lazyProduct(J);
  for (int c = 0; c < kN; ++c)
    for (int r = 0; r < kN; ++r)
      M(r, c) += J(0, r) * SJ(0, c) + J(1, r) * SJ(1, c) + J(2, r) * SJ(2, c);
}
void add_jtf(VecN& h, const Jac& J, const Vec3& f) {
  for (int r = 0; r < kN; ++r) h(r) += J(0, r) * f.x() + J(1, r) * f.y() + J(2, r) * f.z();
}

// Solve M x = b for the symmetric positive definite mass matrix (Cholesky, in place).
VecN solve_spd(MatN M, VecN b) {
  for (int j = 0; j < kN; ++j) {
    double d = M(j, j);
    for (int k = 0; k < j; ++k) d -= M(j, k) * M(j, k);
    d = std::sqrt(d);
    M(j, j) = d;
    for (int i = j + 1; i < kN; ++i) {
      double s = M(i, j);
      for (int k = 0; k < j; ++k) s -= M(i, k) * M(j, k);
      M(i, j) = s / d;
    }
  }
  for (int i = 0; i < kN; ++i) {
    double s = b(i);
    for (int k = 0; k < i; ++k) s -= M(i, k) * b(k);
    b(i) = s / M(i, i);
  }
  for (int i = kN - 1; i >= 0; --i) {
    double s = b(i);
    for (int k = i + 1; k < kN; ++k) s -= M(k, i) * b(k);
    b(i) = s / M(i, i);
  }
  return b;
}

const AxleParams& axle_of(const TruckParams& p, int a) {
  return a == 0 ? p.front : p.rear;
}

double rolling_radius(double R0, double r_s) {
  return (2.0 * R0 + std::min(r_s, R0)) / 3.0;
}

}  // namespace

Truck::Truck(const TruckParams& p, const cargo::MassProperties& lumped, double v0,
             const cargo::MassProperties& extra)
    : p_(p), lumped_(lumped), extra_mass_(extra.mass_kg),
      cargo_com_T_(lumped.mass_kg > 0 ? lumped.com_m : extra.com_m),
      cargo_force_B_(Vec3(0, 0, -kStandardGravity * extra.mass_kg)) {
  // Sprung body with the rigid cargo lumped in (exact: one rigid body).
  const Vec3 c_l = p.tank_origin_m + lumped.com_m;
  m_s_ = p.sprung_mass_kg + lumped.mass_kg;
  c_s_ = (p.sprung_mass_kg * p.sprung_com_m + lumped.mass_kg * c_l) / m_s_;
  I_s_ = Mat3(p.sprung_inertia_kg_m2.asDiagonal()) +
         parallel_axis(p.sprung_mass_kg, p.sprung_com_m - c_s_) + lumped.inertia_com_kg_m2 +
         parallel_axis(lumped.mass_kg, c_l - c_s_);

  // Static equilibrium, levelled ride height: springs carry the sprung weight by the lever rule,
  // front to rear, and left to right for a load off the centre line (a settled bed lies a few
  // mm to one side): each axle's share Fs of the weight, at y_s from the centre line, is carried
  // by its two springs as 0.5 Fs +- Fs y_s / spring_track, so the body starts at rest, level.
  const double g = kStandardGravity;
  const Vec3 c_e = p.tank_origin_m + extra.com_m;
  const double W_s = (m_s_ + extra.mass_kg) * g;
  const double x_s = (m_s_ * c_s_.x() + extra.mass_kg * c_e.x()) / (m_s_ + extra.mass_kg);
  const double y_s = (m_s_ * c_s_.y() + extra.mass_kg * c_e.y()) / (m_s_ + extra.mass_kg);
  const double xf = p.front.x_m, xr = p.rear.x_m;
  const std::array<double, 2> Fs{W_s * (x_s - xr) / (xf - xr), W_s * (xf - x_s) / (xf - xr)};
  for (int a = 0; a < 2; ++a) {
    const AxleParams& ax = axle_of(p, a);
    const double spring_shift = Fs[a] * y_s / ax.spring_track_m;
    preload_[2 * a] = 0.5 * Fs[a] + spring_shift;      // left (y > 0)
    preload_[2 * a + 1] = 0.5 * Fs[a] - spring_shift;  // right
    const double Fw = 0.5 * (Fs[a] + ax.mass_kg * g);
    const double tyre_shift = Fs[a] * y_s / ax.track_m;
    fz_static_[2 * a] = Fw + tyre_shift;
    fz_static_[2 * a + 1] = Fw - tyre_shift;
    const double defl = Fw / (ax.tyre.tyres_per_wheel * ax.tyre.vertical_stiffness_N_per_m);
    const double h_axle = ax.tyre.unloaded_radius_m - defl;
    pivot_drop_[a] = ax.roll_centre_height_m - h_axle;
    const double rD = rolling_radius(ax.tyre.unloaded_radius_m, h_axle);
    spin_[2 * a] = spin_[2 * a + 1] = v0 / rD;
  }
  v_ = Vec3(v0, 0, 0);
  for (auto& w : wheel_out_) w = WheelOutput{};
}

double Truck::step_limit_s() const {
  double w_max = 0, rate_max = 0;
  for (int a = 0; a < 2; ++a) {
    const AxleParams& ax = axle_of(p_, a);
    const TyreParams& t = ax.tyre;
    const double n = t.tyres_per_wheel;
    const double kz = 2 * n * t.vertical_stiffness_N_per_m + 2 * ax.spring_stiffness_N_per_m;
    w_max = std::max(w_max, std::sqrt(kz / ax.mass_kg));
    const double k_roll =
        0.5 * n * t.vertical_stiffness_N_per_m * ax.track_m * ax.track_m +
        0.5 * ax.spring_stiffness_N_per_m * ax.spring_track_m * ax.spring_track_m +
        ax.anti_roll_Nm_per_rad;
    const double I_roll = ax.roll_inertia_kg_m2 + ax.mass_kg * pivot_drop_[a] * pivot_drop_[a];
    w_max = std::max(w_max, std::sqrt(k_roll / I_roll));
    const double cx = t.nominal_load_N * t.kx0 / t.relaxation_length_x_m;
    const double R = t.unloaded_radius_m;
    w_max = std::max(w_max, R * std::sqrt(cx / t.spin_inertia_kg_m2));
    rate_max = std::max(
        rate_max, (2 * ax.damping_Ns_per_m + 2 * n * t.vertical_damping_Ns_per_m) / ax.mass_kg);
    rate_max = std::max(rate_max, R * R * t.contact_damping_x_Ns_per_m / t.spin_inertia_kg_m2);
  }
  return std::min(1.0 / w_max, 1.0 / rate_max);
}

bool Truck::finite() const {
  if (!r_.allFinite() || !v_.allFinite() || !w_.allFinite() || !q_.coeffs().allFinite())
    return false;
  for (int i = 0; i < 4; ++i)
    if (!std::isfinite(qa_[i]) || !std::isfinite(ua_[i]) || !std::isfinite(spin_[i]) ||
        !std::isfinite(ux_[i]) || !std::isfinite(uy_[i]))
      return false;
  return true;
}

void Truck::step(double dt, const Wrench& W_tank) {
  const Mat3 R = q_.toRotationMatrix();
  const Mat3 Rt = R.transpose();
  const double g = kStandardGravity;
  const Vec3 gB = Rt * Vec3(0, 0, -g);
  const Vec3 nB = Rt * Vec3::UnitZ();

  MatN M = MatN::Zero();
  VecN h = VecN::Zero();

  // ---- sprung body (with lumped cargo) ----
  Vec3 F_c = m_s_ * gB;
  Vec3 T_c = Vec3::Zero();
  {
    // aerodynamic drag along -x of B, at drag height
    const double vx = v_.x();
    const Vec3 Fa(-0.5 * p_.air_density_kg_m3 * p_.drag_area_m2 * vx * std::abs(vx), 0, 0);
    const Vec3 pa(c_s_.x(), 0, p_.drag_height_m);
    F_c += Fa;
    T_c += (pa - c_s_).cross(Fa);
    // cargo wrench on the tank (about O, in T = B axes)
    cargo_force_B_ = W_tank.force;
    F_c += W_tank.force;
    T_c += W_tank.torque + (p_.tank_origin_m - c_s_).cross(W_tank.force);
  }
  Jac Jc = Jac::Zero(), Jwc = Jac::Zero();
  Jc.block<3, 3>(0, 0) = Mat3::Identity();
  Jc.block<3, 3>(0, 3) = -skew(c_s_);
  Jwc.block<3, 3>(0, 3) = Mat3::Identity();
  const Vec3 gam_c = w_.cross(v_) + w_.cross(w_.cross(c_s_));
  add_jtsj(M, Jc, m_s_ * Mat3::Identity());
  add_jtsj(M, Jwc, I_s_);
  add_jtf(h, Jc, F_c - m_s_ * gam_c);
  add_jtf(h, Jwc, T_c - w_.cross(I_s_ * w_));

  // ---- axles, wheels, tyres ----
  std::array<Vec3, kWheels> cw_B;
  std::array<Jac, 2> Ja, Jwa;
  std::array<Vec3, 2> gam_a;
  for (int a = 0; a < 2; ++a) {
    const AxleParams& ax = axle_of(p_, a);
    const TyreParams& ty = ax.tyre;
    const int iz = 6 + 2 * a, ip = 7 + 2 * a;
    const double z = qa_[2 * a], phi = qa_[2 * a + 1];
    const double zd = ua_[2 * a], phid = ua_[2 * a + 1];
    const double d = pivot_drop_[a];
    const double sp = std::sin(phi), cp = std::cos(phi);
    const Vec3 rd(0, d * sp, -d * cp);
    const Vec3 drd(0, d * cp, d * sp);  // e_x x r_d
    const Vec3 pa = Vec3(ax.x_m, 0, ax.roll_centre_height_m + z) + rd;
    const Mat3 Rx = rot_x(phi);
    const Vec3 w_a = w_ + Vec3(phid, 0, 0);
    const Vec3 v_rel = Vec3(0, 0, zd) + phid * drd;
    const Vec3 v_a = v_ + w_.cross(pa) + v_rel;

    Vec3 F_a = ax.mass_kg * gB;
    Vec3 T_a = Vec3::Zero();
    const int n = ty.tyres_per_wheel;
    for (int side = 0; side < 2; ++side) {
      const int i = 2 * a + side;
      const double ys = side == 0 ? 0.5 * ax.track_m : -0.5 * ax.track_m;
      const Vec3 cw = pa + Rx * Vec3(0, ys, 0);
      const double delta = ax.steered ? controls_.steer_rad : 0.0;
      const Vec3 ew = Rx * Vec3(-std::sin(delta), std::cos(delta), 0);
      Vec3 e_long = ew.cross(nB);
      e_long.normalize();
      const Vec3 e_lat = nB.cross(e_long);
      Vec3 dc = -(nB - nB.dot(ew) * ew);
      dc.normalize();
      const double cos_g = -dc.dot(nB);
      const Vec3 cwW = r_ + R * cw;
      const double r_s = cwW.z() / cos_g;
      const double pen = ty.unloaded_radius_m - r_s;
      const Vec3 v_cw = v_a + w_a.cross(cw - pa);
      const Vec3 pc = cw + r_s * dc;
      const Vec3 v_c = v_cw + w_a.cross(r_s * dc);
      double Fz = 0.0;
      if (pen > 0.0) {
        const double pen_dot = -v_cw.dot(nB) / cos_g;
        Fz = std::max(0.0, n * (ty.vertical_stiffness_N_per_m * pen +
                                ty.vertical_damping_Ns_per_m * pen_dot));
      }
      const double vx = v_c.dot(e_long), vy = v_c.dot(e_lat);
      const double rD = rolling_radius(ty.unloaded_radius_m, r_s);
      const double Om = spin_[i];
      const double v_ref = rD * std::abs(Om) + ty.slip_speed_floor_m_per_s;
      const double vsx = vx - rD * Om;
      const double sx = -vsx / v_ref, sy = -vy / v_ref;
      const SteadyTyreForce st = steady_tyre_force(ty, sx, sy, Fz / n, p_.road_friction_scale);
      // Contact deflection dynamics (tyre_deflection_step: implicit in u, coefficients frozen).
      const double cx = n * ty.nominal_load_N * ty.kx0 / ty.relaxation_length_x_m;
      const double cy = n * ty.nominal_load_N * ty.ky0 / ty.relaxation_length_y_m;
      const double dx = n * ty.contact_damping_x_Ns_per_m, dy = n * ty.contact_damping_y_Ns_per_m;
      const DeflectionStep ddx = tyre_deflection_step(ux_[i], vsx, n * st.fx, v_ref, cx, dx, dt);
      const DeflectionStep ddy = tyre_deflection_step(uy_[i], vy, n * st.fy, v_ref, cy, dy, dt);
      const bool contact = Fz > 0.0;
      ux_[i] = contact ? ddx.u : 0.0;
      uy_[i] = contact ? ddy.u : 0.0;
      const double Fx = contact ? ddx.force : 0.0;
      const double Fy = contact ? ddy.force : 0.0;

      // Wheel spin with dry-friction brake (stick at omega = 0 exactly) and rolling resistance.
      const WheelControls& wc = controls_.wheel[i];
      const double J = n * ty.spin_inertia_kg_m2;
      const double r_lever = std::min(r_s, ty.unloaded_radius_m);
      const double tau_free = -r_lever * Fx + wc.drive_torque_Nm;
      const double cap = std::max(0.0, wc.brake_torque_Nm) + ty.rolling_resistance * Fz * r_lever;
      const double Om_star = Om + dt * tau_free / J;
      double tau_fric;
      if (std::abs(Om_star) * J <= dt * cap) {
        tau_fric = -J * Om_star / dt;
        spin_[i] = 0.0;
      } else {
        tau_fric = Om_star > 0 ? -cap : cap;
        spin_[i] = Om_star + dt * tau_fric / J;
      }
      const double tau_w = wc.drive_torque_Nm + tau_fric;

      // Force on the axle: F at the contact point, minus the spin moment (carried by the wheel
      // DOF), plus the reaction of the driveline and brake torque on the wheel.
      const Vec3 F = Fx * e_long + Fy * e_lat + Fz * nB;
      Vec3 m = (r_s * dc).cross(F);
      m -= m.dot(ew) * ew;
      m -= tau_w * ew;
      F_a += F;
      T_a += (cw - pa).cross(F) + m;

      WheelOutput& wo = wheel_out_[i];
      wo.Fz = Fz;
      wo.Fx = Fx;
      wo.Fy = Fy;
      wo.slip_x = sx;
      wo.slip_y = sy;
      wo.omega = spin_[i];
      // the brake's share of the friction torque (the rest is rolling resistance)
      wo.brake_torque = cap > 0.0 ? -tau_fric * std::max(0.0, wc.brake_torque_Nm) / cap : 0.0;
      wo.rolling_speed = vx;
      wo.loaded_radius = r_lever;
      cw_B[i] = cw;
      (void)pc;
    }
    // Jacobians
    Jac J = Jac::Zero(), Jw = Jac::Zero();
    J.block<3, 3>(0, 0) = Mat3::Identity();
    J.block<3, 3>(0, 3) = -skew(pa);
    J.col(iz) = Vec3::UnitZ();
    J.col(ip) = drd;
    Jw.block<3, 3>(0, 3) = Mat3::Identity();
    Jw.col(ip) = Vec3::UnitX();
    const Vec3 gam =
        w_.cross(v_) + w_.cross(w_.cross(pa)) + 2.0 * w_.cross(v_rel) - phid * phid * rd;
    const Vec3 gam_w = phid * w_.cross(Vec3::UnitX());
    const Mat3 Ia =
        Rx *
        Vec3(ax.roll_inertia_kg_m2, ax.pitch_inertia_kg_m2, ax.yaw_inertia_kg_m2).asDiagonal() *
        Rx.transpose();
    add_jtsj(M, J, ax.mass_kg * Mat3::Identity());
    add_jtsj(M, Jw, Ia);
    add_jtf(h, J, F_a - ax.mass_kg * gam);
    add_jtf(h, Jw, T_a - Ia * gam_w - w_a.cross(Ia * w_a));
    Ja[a] = J;
    Jwa[a] = Jw;
    gam_a[a] = gam;

    // Suspension: two spring-damper stations and the anti-roll stiffness (internal forces:
    // generalised forces on the relative coordinates only).
    for (int side = 0; side < 2; ++side) {
      const double ys = side == 0 ? 0.5 * ax.spring_track_m : -0.5 * ax.spring_track_m;
      const double arm = ys * cp + d * sp;
      const double defl = z + ys * sp + d * (1.0 - cp);
      const double rate = zd + arm * phid;
      const double Fs =
          preload_[2 * a + side] + ax.spring_stiffness_N_per_m * defl + ax.damping_Ns_per_m * rate;
      h(iz) -= Fs;
      h(ip) -= Fs * arm;
    }
    h(ip) -= ax.anti_roll_Nm_per_rad * phi;
  }

  // ---- solve and integrate (symplectic Euler) ----
  const VecN ud = solve_spd(M, h);
  const Vec3 vdot = ud.segment<3>(0), wdot = ud.segment<3>(3);
  a_P_ = vdot + w_.cross(v_);
  alpha_ = wdot;
  v_ += dt * vdot;
  w_ += dt * wdot;
  for (int k = 0; k < 4; ++k) ua_[k] += dt * ud(6 + k);
  r_ += dt * (R * v_);
  const double wn = w_.norm();
  if (wn * dt > 0) {
    q_ = q_ * Eigen::Quaterniond(Eigen::AngleAxisd(wn * dt, w_ / wn));
    q_.normalize();
  }
  for (int k = 0; k < 4; ++k) qa_[k] += dt * ua_[k];
  t_ += dt;
  // wheel centres at the end of the step (same instant as the pose), for output
  const Mat3 R1 = q_.toRotationMatrix();
  for (int i = 0; i < kWheels; ++i) {
    const int a = i / 2;
    const Vec3 shift(0, 0, dt * ua_[2 * a]);
    wheel_out_[i].centre_W = r_ + R1 * (cw_B[i] + shift);
  }
  (void)Ja;
  (void)Jwa;
  (void)gam_a;
}

FrameKinematics Truck::tank_kinematics() const {
  FrameKinematics k;
  const Vec3& o = p_.tank_origin_m;
  k.accel_origin = a_P_ + alpha_.cross(o) + w_.cross(w_.cross(o));
  k.omega = w_;
  k.alpha = alpha_;
  k.gravity = rotation().transpose() * Vec3(0, 0, -kStandardGravity);
  return k;
}

Vec3 Truck::accel_com_B() const {
  // The truck's bodies, the lumped cargo with the sprung body: the sprung CoM's acceleration
  // dominates; axles move with the frame up to their bounce/roll.
  Vec3 p = m_s_ * (a_P_ + alpha_.cross(c_s_) + w_.cross(w_.cross(c_s_)));
  for (int ax = 0; ax < 2; ++ax) {
    const AxleParams& A = axle_of(p_, ax);
    const Vec3 pa(A.x_m, 0, A.roll_centre_height_m - pivot_drop_[ax]);
    p += A.mass_kg * (a_P_ + alpha_.cross(pa) + w_.cross(w_.cross(pa)));
  }
  // The cargo that is not lumped: m a = m g - F, F its force on the tank (a granular bed; with
  // the inertia split, the rest of the bed's force beyond its lumped rigid equivalent, mass 0;
  // rigid cargo applies none).
  const Vec3 gB = rotation().transpose() * Vec3(0, 0, -kStandardGravity);
  p += extra_mass_ * gB - cargo_force_B_;
  return p / vehicle_mass();
}

Vec3 Truck::whole_com_W() const {
  Vec3 c = m_s_ * c_s_;
  for (int ax = 0; ax < 2; ++ax) {
    const AxleParams& A = axle_of(p_, ax);
    const double z = qa_[2 * ax], phi = qa_[2 * ax + 1], d = pivot_drop_[ax];
    c += A.mass_kg * Vec3(A.x_m, d * std::sin(phi), A.roll_centre_height_m + z - d * std::cos(phi));
  }
  // The cargo where it is now, in place of where it was lumped.
  const Vec3& o = p_.tank_origin_m;
  c += (lumped_.mass_kg + extra_mass_) * (o + cargo_com_T_) - lumped_.mass_kg * (o + lumped_.com_m);
  return r_ + rotation() * (c / vehicle_mass());
}

Vec3 Truck::attitude() const {
  const Mat3 R = rotation();
  const double yaw = std::atan2(R(1, 0), R(0, 0));
  const double pitch = std::asin(std::clamp(-R(2, 0), -1.0, 1.0));
  const double roll = std::atan2(R(2, 1), R(2, 2));
  return {roll, pitch, yaw};
}

double Truck::forward_speed() const {
  const Vec3 vW = rotation() * v_;
  const double yaw = attitude().z();
  return vW.x() * std::cos(yaw) + vW.y() * std::sin(yaw);
}
double Truck::lateral_accel() const {
  const Vec3 aW = rotation() * accel_com_B();
  const double yaw = attitude().z();
  return -aW.x() * std::sin(yaw) + aW.y() * std::cos(yaw);
}
double Truck::longitudinal_accel() const {
  const Vec3 aW = rotation() * accel_com_B();
  const double yaw = attitude().z();
  return aW.x() * std::cos(yaw) + aW.y() * std::sin(yaw);
}

}  // namespace silodyn::vehicle
