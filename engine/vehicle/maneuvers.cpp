// Maneuvers, driver, metrics and time series.
#include <algorithm>
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <type_traits>

#include "vehicle/vehicle.hpp"

namespace silodyn::vehicle {
namespace {

struct Vec2 {
  double x, y;
};

// ---- recording ----
class Recorder {
 public:
  Recorder(TimeSeries& ts, bool on, int every) : ts_(ts), on_(on), every_(std::max(1, every)) {
    if (!on_) return;
    std::vector<std::string> n = {"t_s",
                                  "x_m",
                                  "y_m",
                                  "z_m",
                                  "vx_m_s",
                                  "vy_m_s",
                                  "vz_m_s",
                                  "ax_m_s2",
                                  "ay_m_s2",
                                  "roll_rad",
                                  "pitch_rad",
                                  "yaw_rad",
                                  "roll_rate_rad_s",
                                  "pitch_rate_rad_s",
                                  "yaw_rate_rad_s",
                                  "steer_rad"};
    for (int i = 0; i < kWheels; ++i)
      for (const char* q :
           {"Fz_N", "Fx_N", "Fy_N", "slip_x", "slip_y", "omega_rad_s", "brake_torque_Nm"})
        n.push_back("wheel" + std::to_string(i) + "_" + q);
    for (const char* q :
         {"cargo_Fx_N", "cargo_Fy_N", "cargo_Fz_N", "cargo_Mx_Nm", "cargo_My_Nm", "cargo_Mz_Nm"})
      n.push_back(q);
    n.push_back("speed_m_s");  // forward speed in the road plane (Truck::forward_speed)
    ts_.names = n;
    ts_.columns.assign(n.size(), {});
  }
  void maybe(long step, const Truck& tr, const Wrench& cw) {
    if (!on_ || step % every_ != 0) return;
    const Vec3 att = tr.attitude(), w = tr.omega_B(), v = tr.velocity_B(), r = tr.position_W();
    std::vector<double> row = {
        tr.time(),          r.x(),   r.y(),   r.z(),   v.x(), v.y(), v.z(), tr.longitudinal_accel(),
        tr.lateral_accel(), att.x(), att.y(), att.z(), w.x(), w.y(), w.z(), tr.steer()};
    for (const auto& wo : tr.wheels())
      for (double q : {wo.Fz, wo.Fx, wo.Fy, wo.slip_x, wo.slip_y, wo.omega, wo.brake_torque})
        row.push_back(q);
    for (double q :
         {cw.force.x(), cw.force.y(), cw.force.z(), cw.torque.x(), cw.torque.y(), cw.torque.z()})
      row.push_back(q);
    row.push_back(tr.forward_speed());
    for (size_t k = 0; k < row.size(); ++k) ts_.columns[k].push_back(row[k]);
  }

 private:
  TimeSeries& ts_;
  bool on_;
  int every_;
};

// ---- driver and checks ----
// The driver's internal model of the loaded truck: a linear single-track (bicycle) model with
// the whole vehicle's mass and yaw inertia (truck, rigid cargo, resting granular cargo) and each
// axle's cornering stiffness at its static load (linear tyres, twin tyres counted). `x_cg_m`: the
// whole CoM in B; `x_ref_m`: the point the driver steers along the path, the centre of the body
// outline (the cones care about the outline; its ends are ~3 m either side).
struct DriverModel {
  double m = 1, Iz = 1, a = 1, b = 1, Cf = 1, Cr = 1;
  double x_cg_m = 0, x_ref_m = 0;
};

DriverModel driver_model(const TruckParams& p, const Truck& tr, const cargo::MassProperties& lumped,
                         const cargo::MassProperties& extra) {
  struct Part {
    double m;
    Vec3 c;
    double izz;
  };
  const std::array<Part, 5> parts{
      Part{p.sprung_mass_kg, p.sprung_com_m, p.sprung_inertia_kg_m2.z()},
      Part{lumped.mass_kg, p.tank_origin_m + lumped.com_m, lumped.inertia_com_kg_m2(2, 2)},
      Part{extra.mass_kg, p.tank_origin_m + extra.com_m, extra.inertia_com_kg_m2(2, 2)},
      Part{p.front.mass_kg, Vec3(p.front.x_m, 0, 0), p.front.yaw_inertia_kg_m2},
      Part{p.rear.mass_kg, Vec3(p.rear.x_m, 0, 0), p.rear.yaw_inertia_kg_m2}};
  DriverModel d;
  d.m = 0;
  Vec3 mc = Vec3::Zero();
  for (const Part& q : parts) d.m += q.m, mc += q.m * q.c;
  const Vec3 g = mc / d.m;
  d.Iz = 0;
  for (const Part& q : parts)
    d.Iz += q.izz + q.m * (std::pow(q.c.x() - g.x(), 2) + std::pow(q.c.y() - g.y(), 2));
  d.x_cg_m = g.x();
  d.a = p.front.x_m - g.x();
  d.b = g.x() - p.rear.x_m;
  const auto& Fz = tr.static_wheel_loads();
  auto axle_C = [](const AxleParams& ax, double Fz_station) {
    const int n = ax.tyre.tyres_per_wheel;
    return 2.0 * n * cornering_stiffness(ax.tyre, Fz_station / n);
  };
  d.Cf = axle_C(p.front, Fz[0]);
  d.Cr = axle_C(p.rear, Fz[2]);
  d.x_ref_m = 0.5 * (p.front_overhang_m + p.rear.x_m - p.rear_overhang_m);
  return d;
}

// Lateral driver: optimal preview control after MacAdam (1980, 1981). At each step the driver
// predicts with its internal model (bicycle model plus its own first-order steering lag) where
// the reference point will be over the preview window (0, T] (kPreview samples) for a planned
// steer command delta_c(eta) = c0 + c1 eta / T: by linearity
//   y(eta_i) = y_free(eta_i) + G_i0 c0 + G_i1 c1,
// y_free the response to delta_c = 0 from the current state (lateral velocity, yaw rate, road-
// wheel angle). It picks (c0, c1) that minimise the squared lateral offsets of the path from
// the predicted positions over the window (least squares; the offsets e_i are measured along
// the current lateral axis) and applies c0, the command for now:
//   delta_c = k . e,  k = first row of (G^T G)^-1 G^T, recomputed when the speed changes.
// MacAdam's classic form plans a constant steer (c1 = 0); that averages the path over the window
// and cuts the corners of a lane change whose curvature reverses within T (the truck hit 6 of
// 44 cones at 20 m/s that way); the ramp lets the plan follow a curvature that changes within the
// window. Then the road-wheel angle follows delta_c through the steering lag with the rate and
// angle limits. T = max(preview_time_s, preview_min_m / v). Speed: PI on the speed error to a
// drive torque on the driven wheels, with anti-windup.
struct Driver {
  static constexpr int kPreview = 20;  // prediction samples over the window
  using Mat5 = Eigen::Matrix<double, 5, 5>;
  using Vec5 = Eigen::Matrix<double, 5, 1>;
  double steer = 0.0, speed_integral = 0.0;
  DriverModel mdl;
  // prediction model discretised for the speed and window it was last built for
  double v_model = -1, T_model = -1;
  Mat5 Phi = Mat5::Identity();
  std::array<double, kPreview> gain{};

  Vec2 ref_point(const Truck& tr) const {
    const Vec3 p = tr.position_W() + tr.rotation() * Vec3(mdl.x_ref_m, 0, 0);
    return {p.x(), p.y()};
  }
  // States (y of the reference point, yaw psi, v_y at the CoM, yaw rate r, road-wheel angle
  // delta) in the frame of the current heading, input delta_c; exact discretisation over
  // h = T / kPreview by the matrix exponential of the augmented 6 x 6 system (scaling and
  // squaring of its Taylor series).
  void discretise(double v, double T, double tau) {
    const DriverModel& d = mdl;
    const double p = d.x_ref_m - d.x_cg_m;
    using Mat6 = Eigen::Matrix<double, 6, 6>;
    Mat6 M = Mat6::Zero();
    M(0, 1) = v, M(0, 2) = 1, M(0, 3) = p;
    M(1, 3) = 1;
    M(2, 2) = -(d.Cf + d.Cr) / (d.m * v);
    M(2, 3) = (d.b * d.Cr - d.a * d.Cf) / (d.m * v) - v;
    M(2, 4) = d.Cf / d.m;
    M(3, 2) = (d.b * d.Cr - d.a * d.Cf) / (d.Iz * v);
    M(3, 3) = -(d.a * d.a * d.Cf + d.b * d.b * d.Cr) / (d.Iz * v);
    M(3, 4) = d.a * d.Cf / d.Iz;
    M(4, 4) = -1.0 / tau;
    M(4, 5) = 1.0 / tau;
    M *= T / kPreview;
    int sq = 0;
    for (double nrm = M.cwiseAbs().rowwise().sum().maxCoeff(); nrm > 0.25; nrm *= 0.5) ++sq;
    M /= std::pow(2.0, sq);
    Mat6 E = Mat6::Identity(), term = Mat6::Identity();
    for (int k = 1; k <= 12; ++k) {
      term = (term * M / k).eval();
      E += term;
    }
    for (int k = 0; k < sq; ++k) E = (E * E).eval();
    Phi = E.topLeftCorner<5, 5>();
    const Vec5 Gam = E.topRightCorner<5, 1>();
    // responses to the two plan terms, the command held piecewise constant over each sample
    Eigen::Matrix<double, kPreview, 2> G;
    Vec5 x0 = Vec5::Zero(), x1 = Vec5::Zero();
    for (int i = 0; i < kPreview; ++i) {
      x0 = Phi * x0 + Gam;
      x1 = Phi * x1 + Gam * ((i + 0.5) / kPreview);
      G(i, 0) = x0(0);
      G(i, 1) = x1(0);
    }
    const Eigen::Matrix2d GtG = G.transpose() * G;
    const Eigen::Matrix<double, kPreview, 1> k = G * GtG.ldlt().solve(Eigen::Vector2d(1, 0));
    for (int i = 0; i < kPreview; ++i) gain[i] = k(i);
    v_model = v;
    T_model = T;
  }

  // `offset(P, n)`: signed distance t along the unit vector n from the point P (world) to the
  // path (P + t n on the path).
  template <class Offset>
  void steer_step(double dt, const Truck& tr, const Offset& offset) {
    const TruckParams& p = tr.params();
    const double v = std::max(1.0, tr.forward_speed());
    const double T = std::max(p.preview_time_s, p.preview_min_m / v);
    if (std::abs(v - v_model) > 0.02 || std::abs(T - T_model) > 1e-3 * T)
      discretise(v, T, p.steer_lag_s);
    const double yaw = tr.attitude().z(), c = std::cos(yaw), s = std::sin(yaw);
    const Vec3 vB = tr.velocity_B(), wB = tr.omega_B();
    Vec5 x;
    x << 0.0, 0.0, vB.y() + wB.z() * mdl.x_cg_m, wB.z(), steer;
    const Vec2 C = ref_point(tr), n{-s, c};
    double cmd = 0;
    for (int i = 0; i < kPreview; ++i) {
      x = Phi * x;  // free response (command 0)
      const double fwd = v * T * (i + 1) / kPreview;
      cmd += gain[i] * offset(Vec2{C.x + fwd * c + x(0) * n.x, C.y + fwd * s + x(0) * n.y}, n);
    }
    cmd = std::clamp(cmd, -p.steer_max_rad, p.steer_max_rad);
    const double rate =
        std::clamp((cmd - steer) / p.steer_lag_s, -p.steer_rate_max_rad_s, p.steer_rate_max_rad_s);
    steer += dt * rate;
  }
  // Drive torque per driven wheel.
  double speed_step(double dt, const Truck& tr, double v_set) {
    const TruckParams& p = tr.params();
    const double e = v_set - tr.forward_speed();
    const double n_driven = (p.front.driven ? 2 : 0) + (p.rear.driven ? 2 : 0);
    double T = p.speed_kp_Nm_per_m_s * e + p.speed_ki_Nm_per_m * speed_integral;
    const double Tmax = p.drive_torque_max_Nm * n_driven;
    if (std::abs(T) < Tmax || T * e < 0) speed_integral += dt * e;  // anti-windup
    T = std::clamp(T, -Tmax, Tmax);
    return n_driven > 0 ? T / n_driven : 0.0;
  }
};

void apply_drive(Controls& c, const TruckParams& p, double per_wheel) {
  for (int i = 0; i < kWheels; ++i) {
    const bool driven = i < 2 ? p.front.driven : p.rear.driven;
    c.wheel[i].drive_torque_Nm = driven ? per_wheel : 0.0;
  }
}

// Pitch beyond which a run is stopped as diverged: half the roll angle a rollover is called at;
// the paper truck's full braking pitches about 0.02 rad.
constexpr double kMaxPitchRad = 0.3;

bool rolled_over(const Truck& tr);

bool diverged(const Truck& tr, RunResult& res, bool rollover_is_outcome) {
  if (!tr.finite()) {
    res.status = "diverged: non-finite state at t = " + std::to_string(tr.time()) + " s";
    return true;
  }
  // Pitched over its axle: no maneuver of a road truck gets there, so the model has left the
  // range it describes (a load far beyond what the suspension carries, say); the run is no
  // result (a 300 t load gave a pitch of -1.57 rad and an "ok" stopping distance).
  // (a truck rolling over in a lateral maneuver is its outcome, whatever its pitch then)
  const double pitch = tr.attitude().y();
  if (std::abs(pitch) > kMaxPitchRad && !(rollover_is_outcome && rolled_over(tr))) {
    res.status = "diverged: the truck pitched " + format_number(pitch, 3) + " rad (beyond " +
                 format_number(kMaxPitchRad) + ") at t = " + format_number(tr.time(), 4) +
                 " s: the load or the maneuver is beyond what the truck model describes";
    return true;
  }
  return false;
}

// Rollover: the whole CoM has passed outside the line of contact points of one side (in the
// road plane, across the heading) - the truck tips beyond its support - or roll > 0.6 rad.
bool rolled_over(const Truck& tr) {
  const Vec3 att = tr.attitude();
  if (std::abs(att.x()) > 0.6) return true;
  const Vec3 c = tr.whole_com_W();
  const double yaw = att.z();
  const Vec2 lat{-std::sin(yaw), std::cos(yaw)};
  const auto& w = tr.wheels();
  const double yc = c.x() * lat.x + c.y() * lat.y;
  const double y_left = 0.5 * ((w[0].centre_W.x() + w[2].centre_W.x()) * lat.x +
                               (w[0].centre_W.y() + w[2].centre_W.y()) * lat.y);
  const double y_right = 0.5 * ((w[1].centre_W.x() + w[3].centre_W.x()) * lat.x +
                                (w[1].centre_W.y() + w[3].centre_W.y()) * lat.y);
  return yc > y_left || yc < y_right;
}

double smoothstep5(double u) {
  u = std::clamp(u, 0.0, 1.0);
  return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
}

}  // namespace

const std::vector<double>& TimeSeries::column(const std::string& name) const {
  for (size_t i = 0; i < names.size(); ++i)
    if (names[i] == name) return columns[i];
  throw Error("time series", "no column '" + name + "'", "one of the recorded names");
}

// ---- ISO 3888 course ----
Course iso3888_course(LaneChangeStandard st, double w, double iso1_offset) {
  Course c;
  if (st == LaneChangeStandard::Iso3888_1) {
    const double W1 = 1.1 * w + 0.25, W2 = 1.2 * w + 0.25, W3 = 1.3 * w + 0.25;
    const double r1 = -0.5 * W1;
    c.lanes.push_back({0.0, 15.0, r1, r1 + W1});
    c.lanes.push_back({45.0, 70.0, r1 + iso1_offset, r1 + iso1_offset + W2});
    c.lanes.push_back({95.0, 110.0, r1, r1 + W3});
    c.x_end = 110.0;
  } else {
    const double W1 = 1.1 * w + 0.25, W2 = w + 1.0, W3 = 3.0;
    const double r1 = -0.5 * W1;
    c.lanes.push_back({0.0, 12.0, r1, r1 + W1});
    c.lanes.push_back({25.5, 36.5, r1 + W1 + 1.0, r1 + W1 + 1.0 + W2});
    c.lanes.push_back({49.0, 61.0, r1, r1 + W3});
    c.x_end = 61.0;
  }
  for (const auto& L : c.lanes) {
    const int n = std::max(3, static_cast<int>(std::ceil((L.x_end - L.x_start) / 3.0)) + 1);
    for (int k = 0; k < n; ++k) {
      const double x = L.x_start + (L.x_end - L.x_start) * k / (n - 1);
      c.cones.push_back({x, L.y_right});
      c.cones.push_back({x, L.y_left});
    }
  }
  return c;
}

namespace {
// The driver's reference path for the body (every point of the body outline follows it closely;
// the driver steers the outline's centre along it): lane 1's centre line, then per gap one
// quintic step (C2: continuous curvature) to the next lane's centre line, superposed,
//   y(x) = y_1 + sum_k h_k s5((x - a_k) / L_k),   s5(u) = 10 u^3 - 15 u^4 + 6 u^5.
// Like a driver, the path uses the lanes' spare width to spread each lane change beyond the gap:
// each step starts inside the lane it leaves and ends inside the lane it enters, as far as keeps
// the body (half-width w/2) at least kPathMargin inside the cone lines where the lanes end and
// begin: at the last cone of the lane left, |y - y_k| = (W_k - w)/2 - margin, at the first cone of
// the lane entered |y - y_k+1| = (W_k+1 - w)/2 - margin. The margin covers the body ends'
// off-tracking about the steered point (the ends are ~3 m from it) and the tracking error;
// chosen once for the paper truck (0.05 m hits cones at 20 m/s, 0.15 m and more asks for more
// lateral acceleration than the truck follows there; engine/vehicle/README.md). Peak curvature
// of a step: 5.77 |h| / L^2 (ISO 3888-1, paper truck: 0.0084 1/m).
constexpr double kPathMargin = 0.10;  // m

// Inverse of s5 on [0, 0.5] (monotone; bisection).
double smoothstep5_inverse(double s) {
  double lo = 0.0, hi = 0.5;
  for (int k = 0; k < 60; ++k) {
    const double mid = 0.5 * (lo + hi);
    (smoothstep5(mid) < s ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

struct LanePath {
  struct Step {
    double a, L, h;  // start, length, lateral step
  };
  double y0 = 0;
  std::vector<Step> steps;
  double y(double x) const {
    double r = y0;
    for (const Step& st : steps) r += st.h * smoothstep5((x - st.a) / st.L);
    return r;
  }
  // Distance t along the unit vector n from P to the path (P + t n on it): fixed-point iteration
  // of P.y + t n.y = y(P.x + t n.x); converges since |y'| |n.x / n.y| << 1 on this course.
  double offset(Vec2 P, Vec2 n) const {
    double t = (y(P.x) - P.y) / n.y;
    for (int k = 0; k < 3; ++k) t = (y(P.x + t * n.x) - P.y) / n.y;
    return t;
  }
};
LanePath lane_path(const Course& c, const TruckParams& p) {
  LanePath path;
  auto centre = [](const LaneSection& L) { return 0.5 * (L.y_left + L.y_right); };
  auto spare = [&](const LaneSection& L) {
    return std::max(0.0, 0.5 * (L.y_left - L.y_right - p.width_m) - kPathMargin);
  };
  path.y0 = centre(c.lanes.front());
  for (size_t k = 0; k + 1 < c.lanes.size(); ++k) {
    const LaneSection& A = c.lanes[k];
    const LaneSection& B = c.lanes[k + 1];
    const double h = centre(B) - centre(A);
    if (std::abs(h) < 1e-9) continue;
    const double u1 = smoothstep5_inverse(std::min(0.45, spare(A) / std::abs(h)));
    const double u2 = 1.0 - smoothstep5_inverse(std::min(0.45, spare(B) / std::abs(h)));
    const double L = std::max(1.0, B.x_start - A.x_end) / (u2 - u1);
    path.steps.push_back({A.x_end - u1 * L, L, h});
  }
  return path;
}
}  // namespace

// ---- the maneuver session ----
struct ManeuverSession::Impl {
  Scenario s;
  Maneuver m;
  bool rigid = false;
  Truck truck;
  RunResult res;
  Recorder rec;
  Driver drv;
  Controls c;
  long step = 0;
  bool done = false;
  // braking
  std::array<double, kWheels> run_len{};
  double s_b = -1, s_e = -1, x0 = 0, v_prev = 0, dist_prev = 0;
  // lane change
  Course course;
  LanePath path;
  std::vector<char> hit;
  std::vector<char> in_lane;  // per lane: the outline's centre was inside it somewhere along it
  double x_off = 0, t_max = 0;
  // circle: an entry clothoid (polyline), then the circle tangent to its end
  double n_avg = 0, sum_v = 0, sum_r = 0, sum_d = 0;
  std::vector<Vec2> entry;  // the clothoid's points, from the start
  Vec2 centre{0, 0};
  double entry_len = 0, theta_end = 0, travelled = 0;
  // step steer
  std::vector<double> ts, rs;

  static double v0_of(const Maneuver& m) {
    return std::visit(
        [](const auto& x) {
          using T = std::decay_t<decltype(x)>;
          if constexpr (std::is_same_v<T, BrakingManeuver>)
            return x.v0_m_s;
          else
            return x.speed_m_s;
        },
        m);
  }
  Impl(const Scenario& sc, const Maneuver& mv, const cargo::MassProperties& extra)
      : s(sc),
        m(mv),
        rigid(sc.cargo == CargoKind::Rigid),
        truck(sc.truck, rigid ? sc.rigid_cargo : cargo::MassProperties{}, v0_of(mv), extra),
        rec(res.series, sc.record, sc.sample_every) {
    const double limit = truck.step_limit_s();
    if (!(s.dt_s > 0.0) || s.dt_s > limit)
      throw Error("/dt_s",
                  "time step " + format_number(s.dt_s) +
                      " s is above the truck's stability limit " + format_number(limit) +
                      " s (stiffest mode: axle hop, axle roll or wheel spin on the tyre)",
                  "0 < dt_s <= " + format_number(limit));
    drv.mdl = driver_model(s.truck, truck, rigid ? s.rigid_cargo : cargo::MassProperties{}, extra);
    std::visit([this](const auto& x) { init(x); }, m);
    rec.maybe(step, truck, Wrench{});
  }

  // ---- per-maneuver set-up, controls and observation ----
  void init(const BrakingManeuver&) {
    res.maneuver = "braking";
    res.braking.min_Fz_N.fill(1e300);
    x0 = truck.position_W().x();
    v_prev = truck.forward_speed();
  }
  void init(const LaneChangeManeuver& lc) {
    res.maneuver = lc.standard == LaneChangeStandard::Iso3888_1 ? "lane_change_iso3888_1"
                                                                : "lane_change_iso3888_2";
    course = iso3888_course(lc.standard, s.truck.width_m, lc.iso1_offset_m);
    path = lane_path(course, s.truck);
    res.lane_change.min_Fz_N.fill(1e300);
    res.lane_change.cones_total = static_cast<int>(course.cones.size());
    hit.assign(course.cones.size(), 0);
    in_lane.assign(course.lanes.size(), 0);
    x_off = -30.0 -
            s.truck.front_overhang_m;  // front bumper 30 m before lane 1; world x = x_off + truck x
    t_max = (course.x_end - x_off + 40.0) / std::max(lc.speed_m_s, 1.0) + 5.0;
  }
  // The circle is entered on a clothoid (curvature rising linearly from 0 to 1/R) of 3 s at the
  // speed, at most a quarter circle's length, as a driver enters a steady-state circle (ISO
  // 4138): with the circle itself from the start, its curvature stepped from 0 to 1/R, and the
  // driver's overshoot tipped the paper truck over at R = 30 m, 10 m/s (3.3 m/s^2, under
  // half its rollover threshold).
  void init(const CircleManeuver& cm) {
    res.maneuver = "steady_state_circle";
    const double R = cm.radius_m;
    entry_len = std::min(3.0 * cm.speed_m_s, 0.5 * kPi * R);
    constexpr int kPoints = 400;
    entry.reserve(kPoints + 1);
    Vec2 q{drv.mdl.x_ref_m, 0.0};
    entry.push_back(q);
    const double ds = entry_len / kPoints;
    for (int k = 0; k < kPoints; ++k) {
      const double sm = (k + 0.5) * ds, th = sm * sm / (2.0 * R * entry_len);  // heading at the midpoint
      q.x += ds * std::cos(th);
      q.y += ds * std::sin(th);
      entry.push_back(q);
    }
    theta_end = entry_len / (2.0 * R);
    centre = {q.x - R * std::sin(theta_end), q.y + R * std::cos(theta_end)};
  }
  void init(const StepSteerManeuver&) { res.maneuver = "step_steer"; }

  void control(const BrakingManeuver& b) {
    const double bu = s.truck.brake_build_up_s;
    const double ramp = bu > 0 ? std::min(1.0, truck.time() / bu) : 1.0;
    for (int i = 0; i < kWheels; ++i)
      c.wheel[i].brake_torque_Nm =
          ramp * (i < 2 ? b.front_brake_torque_Nm : b.rear_brake_torque_Nm);
  }
  void control(const LaneChangeManeuver& lc) {
    // the path is in course coordinates: world x = course x - x_off
    drv.steer_step(s.dt_s, truck, [&](Vec2 P, Vec2 n) {
      return path.offset({P.x + x_off, P.y}, n);
    });
    c.steer_rad = drv.steer;
    apply_drive(c, s.truck, drv.speed_step(s.dt_s, truck, lc.speed_m_s));
  }
  void control(const CircleManeuver& cm) {
    // the path's offset along n from P: the root of |P + t n - centre| = R nearest to P and,
    // until the truck has driven past the entry, the nearest crossing of the entry's polyline
    // (on the entry, only the circle's part beyond its end counts: the arc before it lies inside)
    const double R = cm.radius_m;
    const bool entering = travelled < 1.2 * entry_len;
    travelled += s.dt_s * std::abs(truck.forward_speed());
    drv.steer_step(s.dt_s, truck, [&](Vec2 P, Vec2 n) {
      double best = std::numeric_limits<double>::infinity();
      const double dx = P.x - centre.x, dy = P.y - centre.y;
      const double dn = dx * n.x + dy * n.y, disc = dn * dn - (dx * dx + dy * dy) + R * R;
      if (disc >= 0) {
        for (const double t : {-dn + std::sqrt(disc), -dn - std::sqrt(disc)}) {
          // the point's angle on the circle, from the entry's end, counter-clockwise
          const double ang = std::atan2(P.y + t * n.y - centre.y, P.x + t * n.x - centre.x) -
                             (theta_end - 0.5 * kPi);
          const double a = std::remainder(ang, 2.0 * kPi);
          if ((!entering || a >= 0.0) && std::abs(t) < std::abs(best)) best = t;
        }
      } else if (!entering) {
        best = -dn;  // (the circle's nearest point along n when the line misses it)
      }
      if (entering)
        for (size_t k = 0; k + 1 < entry.size(); ++k) {
          // P + t n = A + u (B - A)
          const Vec2 A = entry[k], B = entry[k + 1];
          const double ex = B.x - A.x, ey = B.y - A.y, det = n.x * (-ey) - n.y * (-ex);
          if (det == 0.0) continue;
          const double rx = A.x - P.x, ry = A.y - P.y;
          const double t = (rx * (-ey) - ry * (-ex)) / det, u = (n.x * ry - n.y * rx) / det;
          if (u >= 0.0 && u <= 1.0 && std::abs(t) < std::abs(best)) best = t;
        }
      return std::isfinite(best) ? best : -dn;
    });
    c.steer_rad = drv.steer;
    apply_drive(c, s.truck, drv.speed_step(s.dt_s, truck, cm.speed_m_s));
  }
  void control(const StepSteerManeuver& st) {
    const TruckParams& p = s.truck;
    const double cmd = truck.time() >= st.t_step_s ? st.steer_rad : 0.0;
    drv.steer += s.dt_s * std::clamp((cmd - drv.steer) / p.steer_lag_s, -p.steer_rate_max_rad_s,
                                     p.steer_rate_max_rad_s);
    c.steer_rad = drv.steer;
    apply_drive(c, p, drv.speed_step(s.dt_s, truck, st.speed_m_s));
  }

  void observe(const BrakingManeuver& b, double dt) {
    BrakingMetrics& bm = res.braking;
    const double v = truck.forward_speed();
    const double dist = truck.position_W().x() - x0;
    bm.peak_decel_m_s2 = std::max(bm.peak_decel_m_s2, -truck.longitudinal_accel());
    bm.peak_pitch_rad = std::max(bm.peak_pitch_rad, std::abs(truck.attitude().y()));
    for (int i = 0; i < kWheels; ++i) {
      const auto& wo = truck.wheels()[i];
      bm.min_Fz_N[i] = std::min(bm.min_Fz_N[i], wo.Fz);
      const bool locked =
          v > 0.5 && std::abs(wo.omega) * wo.loaded_radius < 0.05 * std::abs(wo.rolling_speed);
      WheelLock& L = bm.lock[i];
      if (locked) {
        run_len[i] += dt;
        if (run_len[i] >= 0.1 - 1e-12 && !L.locked) {
          L.locked = true;
          L.onset_s = truck.time() - run_len[i];
        }
      } else {
        if (run_len[i] >= 0.1 - 1e-12) L.locked_s += run_len[i];
        run_len[i] = 0;
      }
    }
    // ECE R13 distances s_b (at v_b = 0.8 v0) and s_e (at v_e = 0.1 v0): linear interpolation
    // between the two steps that bracket the speed.
    auto crossing = [&](double v_target) {
      const double dv = v_prev - v;
      const double u = dv > 0 ? std::clamp((v_prev - v_target) / dv, 0.0, 1.0) : 1.0;
      return dist_prev + u * (dist - dist_prev);
    };
    if (s_b < 0 && v <= 0.8 * b.v0_m_s) s_b = crossing(0.8 * b.v0_m_s);
    if (s_e < 0 && v <= 0.1 * b.v0_m_s) s_e = crossing(0.1 * b.v0_m_s);
    v_prev = v;
    dist_prev = dist;
    if (v <= 0.01) {
      bm.stopped = true;
      done = true;
    }
    if (reached(b.t_max_s, dt)) done = true;
  }
  void observe(const LaneChangeManeuver&, double dt) {
    LaneChangeMetrics& lm = res.lane_change;
    const TruckParams& p = s.truck;
    const Vec3 att = truck.attitude();
    lm.peak_roll_rad = std::max(lm.peak_roll_rad, std::abs(att.x()));
    lm.peak_lateral_accel_m_s2 =
        std::max(lm.peak_lateral_accel_m_s2, std::abs(truck.lateral_accel()));
    lm.peak_yaw_rate_rad_s = std::max(lm.peak_yaw_rate_rad_s, std::abs(truck.omega_B().z()));
    const auto& w = truck.wheels();
    for (int i = 0; i < kWheels; ++i) {
      lm.min_Fz_N[i] = std::min(lm.min_Fz_N[i], w[i].Fz);
      if (w[i].Fz <= 0.0) {
        lm.lift_off_s[i] += dt;
        lm.wheel_lift_off = true;
      }
    }
    const double sf = w[0].Fz + w[1].Fz, sr = w[2].Fz + w[3].Fz;
    if (sf > 0) lm.peak_ltr_front = std::max(lm.peak_ltr_front, std::abs(w[0].Fz - w[1].Fz) / sf);
    if (sr > 0) lm.peak_ltr_rear = std::max(lm.peak_ltr_rear, std::abs(w[2].Fz - w[3].Fz) / sr);
    Vec2 ra = drv.ref_point(truck);
    ra.x += x_off;
    if (ra.x > course.lanes.front().x_start && ra.x < course.x_end)
      lm.max_path_deviation_m = std::max(lm.max_path_deviation_m, std::abs(ra.y - path.y(ra.x)));
    // cones: inside the body outline (road plane)
    const Vec2 P{truck.position_W().x() + x_off, truck.position_W().y()};
    const double cy = std::cos(att.z()), sy = std::sin(att.z());
    for (size_t k = 0; k < course.cones.size(); ++k) {
      if (hit[k]) continue;
      const double dx = course.cones[k][0] - P.x, dy = course.cones[k][1] - P.y;
      const double lx = cy * dx + sy * dy, ly = -sy * dx + cy * dy;
      if (lx <= p.front_overhang_m && lx >= p.rear.x_m - p.rear_overhang_m &&
          std::abs(ly) <= 0.5 * p.width_m)
        hit[k] = 1;
    }
    lm.cones_hit = static_cast<int>(std::count(hit.begin(), hit.end(), 1));
    // the outline's centre, for the lanes: a truck that drove past a lane (no steered axle, a
    // lost path) hit none of its cones but did not drive the course
    const double mid = 0.5 * (p.front_overhang_m + p.rear.x_m - p.rear_overhang_m);
    const Vec2 M{P.x + cy * mid, P.y + sy * mid};
    for (size_t k = 0; k < course.lanes.size(); ++k) {
      const LaneSection& L = course.lanes[k];
      if (M.x >= L.x_start && M.x <= L.x_end && M.y >= L.y_right && M.y <= L.y_left) in_lane[k] = 1;
    }
    if (rolled_over(truck)) {
      lm.rollover = true;
      lm.rollover_time_s = truck.time();
      res.status = "rollover";
      done = true;
    } else if (P.x + p.rear.x_m - p.rear_overhang_m > course.x_end + 5.0) {
      lm.completed = std::all_of(in_lane.begin(), in_lane.end(), [](char c) { return c != 0; });
      done = true;
    }
    if (reached(t_max, dt)) done = true;
  }
  void observe(const CircleManeuver& cm, double dt) {
    if (rolled_over(truck)) {
      res.circle.rollover = true;
      res.status = "rollover";
      done = true;
    }
    if (truck.time() > cm.t_max_s - 5.0) {
      n_avg += 1;
      sum_v += truck.forward_speed();
      sum_r += (truck.rotation() * truck.omega_B()).z();
      sum_d += truck.steer();
    }
    if (reached(cm.t_max_s, dt)) done = true;
  }
  void observe(const StepSteerManeuver& st, double dt) {
    ts.push_back(truck.time());
    rs.push_back(truck.omega_B().z());
    res.step_steer.peak_roll_rad =
        std::max(res.step_steer.peak_roll_rad, std::abs(truck.attitude().x()));
    if (rolled_over(truck)) {
      res.step_steer.rollover = true;
      res.status = "rollover";
      done = true;
    }
    if (reached(st.t_max_s, dt)) done = true;
  }
  // The run's end: the clock is a sum of steps, so it may fall a rounding short of t_max on the
  // step that reaches it (1e5 steps of 1e-5 s sum to 0.99999999...).
  bool reached(double t_max, double dt) const { return truck.time() >= t_max - 0.5 * dt; }

  // ---- final metrics (on a copy, so result() can be asked at any time) ----
  void finish(const BrakingManeuver& b, RunResult& r) const {
    BrakingMetrics& bm = r.braking;
    for (int i = 0; i < kWheels; ++i)
      if (run_len[i] >= 0.1 - 1e-12) bm.lock[i].locked_s += run_len[i];
    if (s_b >= 0 && s_e > s_b) {
      const double vb = 0.8 * b.v0_m_s * 3.6, ve = 0.1 * b.v0_m_s * 3.6;  // km/h
      bm.mfdd_m_s2 = (vb * vb - ve * ve) / (25.92 * (s_e - s_b));
    }
    bm.time_s = truck.time();
    bm.distance_m = truck.position_W().x() - x0;
    bm.stopping_time_s = bm.stopped ? bm.time_s : -1.0;
    bm.stopping_distance_m = bm.stopped ? bm.distance_m : -1.0;
  }
  void finish(const LaneChangeManeuver&, RunResult&) const {}
  void finish(const CircleManeuver& m, RunResult& r) const {
    CircleMetrics& cm = r.circle;
    if (n_avg > 0) {
      cm.averaged = true;
      cm.speed_m_s = sum_v / n_avg;
      cm.yaw_rate_rad_s = sum_r / n_avg;
      cm.steer_rad = sum_d / n_avg;
      cm.lateral_accel_m_s2 = cm.speed_m_s * cm.yaw_rate_rad_s;
      cm.radius_m = cm.speed_m_s / cm.yaw_rate_rad_s;
      cm.ackermann_rad = s.truck.wheelbase_m / cm.radius_m;
      const double tol = CircleMetrics::kSteadyTolerance;
      cm.steady = !cm.rollover && std::abs(cm.radius_m - m.radius_m) <= tol * m.radius_m &&
                  std::abs(cm.speed_m_s - m.speed_m_s) <= tol * m.speed_m_s;
    }
  }
  void finish(const StepSteerManeuver& st, RunResult& r) const {
    StepSteerMetrics& sm = r.step_steer;
    for (double y : rs)
      if (std::abs(y) > std::abs(sm.peak_yaw_rate_rad_s)) sm.peak_yaw_rate_rad_s = y;
    double n = 0, sr = 0, lo = 1e300, hi = -1e300;
    for (size_t k = 0; k < ts.size(); ++k)
      if (ts[k] > st.t_max_s - 1.0 && ts[k] > st.t_step_s) {
        sr += rs[k], n += 1;
        lo = std::min(lo, rs[k]), hi = std::max(hi, rs[k]);
      }
    if (n == 0) return;
    sm.steady_yaw_rate_rad_s = sr / n;
    sm.steady_lateral_accel_m_s2 = sm.steady_yaw_rate_rad_s * truck.forward_speed();
    sm.steady = !sm.rollover && sm.steady_yaw_rate_rad_s != 0.0 &&
                hi - lo <= StepSteerMetrics::kSteadyTolerance * std::abs(sm.steady_yaw_rate_rad_s);
    for (size_t k = 0; k < ts.size(); ++k)
      if (sm.yaw_rate_rise_time_s == 0 && ts[k] > st.t_step_s &&
          std::abs(rs[k]) >= 0.9 * std::abs(sm.steady_yaw_rate_rad_s)) {
        sm.yaw_rate_rise_time_s = ts[k] - st.t_step_s;
        break;
      }
    sm.overshoot = sm.peak_yaw_rate_rad_s / sm.steady_yaw_rate_rad_s - 1.0;
  }

  bool advance(double dt, const Wrench& w) {
    if (done) return false;
    std::visit([this](const auto& x) { control(x); }, m);
    truck.set_controls(c);
    truck.step(dt, w);
    ++step;
    if (diverged(truck, res, !std::holds_alternative<BrakingManeuver>(m))) {
      done = true;
      return false;
    }
    Wrench reported = w;
    if (rigid) {
      const Wrench wr = cargo::RigidCargo::inertial_wrench(s.rigid_cargo, truck.tank_kinematics());
      reported.force += wr.force;
      reported.torque += wr.torque;
    }
    std::visit([this, dt](const auto& x) { observe(x, dt); }, m);
    rec.maybe(step, truck, reported);
    return !done;
  }
};

ManeuverSession::ManeuverSession(const Scenario& s, const Maneuver& m,
                                 const cargo::MassProperties& extra)
    : impl_(std::make_unique<Impl>(s, m, extra)) {}
ManeuverSession::~ManeuverSession() = default;
bool ManeuverSession::step(double dt, const Wrench& w) {
  return impl_->advance(dt, w);
}
void ManeuverSession::set_cargo_com(const Vec3& com_T) {
  impl_->truck.set_cargo_com(com_T);
}
bool ManeuverSession::done() const {
  return impl_->done;
}
const Truck& ManeuverSession::truck() const {
  return impl_->truck;
}
RunResult ManeuverSession::result() const {
  RunResult r = impl_->res;
  std::visit([&](const auto& x) { impl_->finish(x, r); }, impl_->m);
  r.simulated_s = impl_->truck.time();
  r.steps = impl_->step;
  return r;
}

RunResult run(const Scenario& s, const Maneuver& m) {
  ManeuverSession session(s, m);
  while (session.step(s.dt_s)) {
  }
  return session.result();
}

// ---- prescribed tank motion ----
FrameKinematics PrescribedTankMotion::at(double t) const {
  FrameKinematics k;
  if (t_s.empty()) return k;
  if (t <= t_s.front()) {
    k.accel_origin = accel_m_s2.front();
  } else if (t >= t_s.back()) {
    k.accel_origin = accel_m_s2.back();
  } else {
    const size_t j = std::upper_bound(t_s.begin(), t_s.end(), t) - t_s.begin();
    const double u = (t - t_s[j - 1]) / (t_s[j] - t_s[j - 1]);
    k.accel_origin = (1 - u) * accel_m_s2[j - 1] + u * accel_m_s2[j];
  }
  return k;
}

PrescribedTankMotion PrescribedTankMotion::braking(double decel, double ramp, double t_end) {
  PrescribedTankMotion m;
  m.t_s = {0.0, ramp, t_end};
  m.accel_m_s2 = {Vec3::Zero(), Vec3(-decel, 0, 0), Vec3(-decel, 0, 0)};
  return m;
}

PrescribedRunResult run_prescribed_tank_motion(const PrescribedTankMotion& motion,
                                               cargo::CargoModel& cargo, double dt, double t_end,
                                               int every) {
  PrescribedRunResult res;
  res.series.names = {"t_s",        "ax_m_s2",    "ay_m_s2",     "az_m_s2",     "cargo_Fx_N",
                      "cargo_Fy_N", "cargo_Fz_N", "cargo_Mx_Nm", "cargo_My_Nm", "cargo_Mz_Nm"};
  res.series.columns.assign(res.series.names.size(), {});
  long step = 0;
  double t = 0;
  while (t < t_end - 1e-12) {
    const FrameKinematics k = motion.at(t);
    cargo.step(k, dt);
    t += dt;
    ++step;
    if (step % std::max(1, every) == 0) {
      const Wrench w = cargo.last_total_wrench();
      const double row[] = {
          t,           k.accel_origin.x(), k.accel_origin.y(), k.accel_origin.z(), w.force.x(),
          w.force.y(), w.force.z(),        w.torque.x(),       w.torque.y(),       w.torque.z()};
      for (size_t c = 0; c < 10; ++c) res.series.columns[c].push_back(row[c]);
    }
  }
  res.simulated_s = t;
  return res;
}

// ---- metrics as JSON ----
nlohmann::json RunResult::metrics_json() const {
  using nlohmann::json;
  json j;
  j["maneuver"] = maneuver;
  j["status"] = status;
  j["simulated_s"] = simulated_s;
  auto arr = [](const std::array<double, kWheels>& a) {
    return json::array({a[0], a[1], a[2], a[3]});
  };
  if (maneuver == "braking") {
    const auto& b = braking;
    j["stopped"] = b.stopped;
    j["stopping_distance_m"] = b.stopping_distance_m;
    j["stopping_time_s"] = b.stopping_time_s;
    j["distance_m"] = b.distance_m;
    j["time_s"] = b.time_s;
    j["mfdd_m_s2"] = b.mfdd_m_s2;
    j["peak_decel_m_s2"] = b.peak_decel_m_s2;
    j["peak_pitch_rad"] = b.peak_pitch_rad;
    j["min_Fz_N"] = arr(b.min_Fz_N);
    json locks = json::array();
    for (const auto& L : b.lock)
      locks.push_back({{"locked", L.locked}, {"onset_s", L.onset_s}, {"locked_s", L.locked_s}});
    j["wheel_lock"] = locks;
  } else if (maneuver.rfind("lane_change", 0) == 0) {
    const auto& l = lane_change;
    j["completed"] = l.completed;
    j["peak_roll_rad"] = l.peak_roll_rad;
    j["peak_lateral_accel_m_s2"] = l.peak_lateral_accel_m_s2;
    j["peak_ltr_front"] = l.peak_ltr_front;
    j["peak_ltr_rear"] = l.peak_ltr_rear;
    j["min_Fz_N"] = arr(l.min_Fz_N);
    j["peak_yaw_rate_rad_s"] = l.peak_yaw_rate_rad_s;
    j["max_path_deviation_m"] = l.max_path_deviation_m;
    j["cones_hit"] = l.cones_hit;
    j["cones_total"] = l.cones_total;
    j["wheel_lift_off"] = l.wheel_lift_off;
    j["lift_off_s"] = arr(l.lift_off_s);
    j["rollover"] = l.rollover;
    j["rollover_time_s"] = l.rollover_time_s;
  } else if (maneuver == "steady_state_circle") {
    j["speed_m_s"] = circle.speed_m_s;
    j["lateral_accel_m_s2"] = circle.lateral_accel_m_s2;
    j["yaw_rate_rad_s"] = circle.yaw_rate_rad_s;
    j["radius_m"] = circle.radius_m;
    j["steer_rad"] = circle.steer_rad;
    j["ackermann_rad"] = circle.ackermann_rad;
    j["steady"] = circle.steady;
    j["rollover"] = circle.rollover;
  } else if (maneuver == "step_steer") {
    j["steady_yaw_rate_rad_s"] = step_steer.steady_yaw_rate_rad_s;
    j["peak_yaw_rate_rad_s"] = step_steer.peak_yaw_rate_rad_s;
    j["yaw_rate_rise_time_s"] = step_steer.yaw_rate_rise_time_s;
    j["overshoot"] = step_steer.overshoot;
    j["steady_lateral_accel_m_s2"] = step_steer.steady_lateral_accel_m_s2;
    j["peak_roll_rad"] = step_steer.peak_roll_rad;
    j["steady"] = step_steer.steady;
    j["rollover"] = step_steer.rollover;
  }
  return j;
}

}  // namespace silodyn::vehicle
