// Maneuvers, driver, metrics and time series.
#include <algorithm>
#include <cmath>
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
// Driver: pure-pursuit preview steering with a first-order steering lag (state: steer angle),
// PI speed control (state: integral of the speed error). Reference point: rear-axle centre.
struct Driver {
  double steer = 0.0, speed_integral = 0.0;
  Vec2 rear_axle(const Truck& tr) const {
    const Vec3 p = tr.position_W() + tr.rotation() * Vec3(tr.params().rear.x_m, 0, 0);
    return {p.x(), p.y()};
  }
  template <class Target>
  void steer_step(double dt, const Truck& tr, const Target& target) {
    const TruckParams& p = tr.params();
    const double v = std::max(0.0, tr.forward_speed());
    const double Ld = std::max(p.preview_min_m, v * p.preview_time_s);
    const double yaw = tr.attitude().z();
    // Reference point: the rear-axle centre where it will be after the steering lag (the
    // driver anticipates its own delay), then the target at the preview distance from it.
    Vec2 ra = rear_axle(tr);
    ra.x += std::cos(yaw) * v * p.steer_lag_s;
    ra.y += std::sin(yaw) * v * p.steer_lag_s;
    const Vec2 T = target(ra, Ld);
    const double dx = std::cos(yaw) * (T.x - ra.x) + std::sin(yaw) * (T.y - ra.y);
    const double dy = -std::sin(yaw) * (T.x - ra.x) + std::cos(yaw) * (T.y - ra.y);
    const double la = std::hypot(dx, dy);
    const double eta = std::atan2(dy, dx);
    double cmd = std::atan(2.0 * p.wheelbase_m * std::sin(eta) / std::max(la, 1e-3));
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

bool diverged(const Truck& tr, RunResult& res) {
  if (tr.finite()) return false;
  res.status = "diverged: non-finite state at t = " + std::to_string(tr.time()) + " s";
  return true;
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
// The driver's reference path for the rear-axle centre: the centre of lane k while any part of
// the body is inside it, quintic transitions in between.
struct LanePath {
  std::vector<std::array<double, 3>> holds;  // x_from, x_to, y
  double y(double x) const {
    if (x <= holds.front()[1]) return holds.front()[2];
    for (size_t k = 0; k + 1 < holds.size(); ++k) {
      const auto& a = holds[k];
      const auto& b = holds[k + 1];
      if (x <= b[0]) return a[2] + (b[2] - a[2]) * smoothstep5((x - a[1]) / (b[0] - a[1]));
      if (x <= b[1]) return b[2];
    }
    return holds.back()[2];
  }
};
LanePath lane_path(const Course& c, const TruckParams& p) {
  LanePath path;
  const double ahead = p.wheelbase_m + p.front_overhang_m, behind = p.rear_overhang_m;
  for (const auto& L : c.lanes)
    path.holds.push_back({L.x_start - ahead, L.x_end + behind, 0.5 * (L.y_left + L.y_right)});
  // Transitions of at least 4 m: where the lanes are too close for the body, split the overlap.
  for (size_t k = 0; k + 1 < path.holds.size(); ++k) {
    auto& a = path.holds[k];
    auto& b = path.holds[k + 1];
    if (b[0] - a[1] < 4.0) {
      const double mid = 0.5 * (a[1] + b[0]);
      a[1] = mid - 2.0;
      b[0] = mid + 2.0;
    }
  }
  path.holds.front()[0] = -1e9;
  path.holds.back()[1] = 1e9;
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
  double x_off = 0, t_max = 0;
  // circle
  double n_avg = 0, sum_v = 0, sum_r = 0, sum_d = 0;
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
                  "time step " + std::to_string(s.dt_s) +
                      " s is above the truck's stability limit " + std::to_string(limit) +
                      " s (stiffest mode: axle hop, axle roll or wheel spin on the tyre)",
                  "0 < dt_s <= " + std::to_string(limit));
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
    x_off = -30.0 -
            s.truck.front_overhang_m;  // front bumper 30 m before lane 1; world x = x_off + truck x
    t_max = (course.x_end - x_off + 40.0) / std::max(lc.speed_m_s, 1.0) + 5.0;
  }
  void init(const CircleManeuver&) { res.maneuver = "steady_state_circle"; }
  void init(const StepSteerManeuver&) { res.maneuver = "step_steer"; }

  void control(const BrakingManeuver& b) {
    const double bu = s.truck.brake_build_up_s;
    const double ramp = bu > 0 ? std::min(1.0, truck.time() / bu) : 1.0;
    for (int i = 0; i < kWheels; ++i)
      c.wheel[i].brake_torque_Nm =
          ramp * (i < 2 ? b.front_brake_torque_Nm : b.rear_brake_torque_Nm);
  }
  void control(const LaneChangeManeuver& lc) {
    drv.steer_step(s.dt_s, truck, [&](Vec2 r, double Ld) {
      const double xw = r.x + x_off + Ld;
      return Vec2{xw - x_off, path.y(xw)};
    });
    c.steer_rad = drv.steer;
    apply_drive(c, s.truck, drv.speed_step(s.dt_s, truck, lc.speed_m_s));
  }
  void control(const CircleManeuver& cm) {
    const double R = cm.radius_m;
    const Vec2 centre{s.truck.rear.x_m, R};  // circle through the rear axle's start, tangent to +x
    drv.steer_step(s.dt_s, truck, [&](Vec2 ra, double Ld) {
      const double th = std::atan2(ra.y - centre.y, ra.x - centre.x) + Ld / R;
      return Vec2{centre.x + R * std::cos(th), centre.y + R * std::sin(th)};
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
    if (truck.time() >= b.t_max_s) done = true;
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
    Vec2 ra = drv.rear_axle(truck);
    ra.x += x_off;
    if (ra.x > course.lanes.front().x_start - p.wheelbase_m && ra.x < course.x_end)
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
    if (rolled_over(truck)) {
      lm.rollover = true;
      lm.rollover_time_s = truck.time();
      res.status = "rollover";
      done = true;
    } else if (P.x + p.rear.x_m - p.rear_overhang_m > course.x_end + 5.0) {
      lm.completed = true;
      done = true;
    }
    if (truck.time() >= t_max) done = true;
  }
  void observe(const CircleManeuver& cm, double) {
    if (rolled_over(truck)) {
      res.status = "rollover";
      done = true;
    }
    if (truck.time() > cm.t_max_s - 5.0) {
      n_avg += 1;
      sum_v += truck.forward_speed();
      sum_r += (truck.rotation() * truck.omega_B()).z();
      sum_d += truck.steer();
    }
    if (truck.time() >= cm.t_max_s) done = true;
  }
  void observe(const StepSteerManeuver& st, double) {
    ts.push_back(truck.time());
    rs.push_back(truck.omega_B().z());
    res.step_steer.peak_roll_rad =
        std::max(res.step_steer.peak_roll_rad, std::abs(truck.attitude().x()));
    if (rolled_over(truck)) {
      res.status = "rollover";
      done = true;
    }
    if (truck.time() >= st.t_max_s) done = true;
  }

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
  void finish(const CircleManeuver&, RunResult& r) const {
    CircleMetrics& cm = r.circle;
    if (n_avg > 0) {
      cm.speed_m_s = sum_v / n_avg;
      cm.yaw_rate_rad_s = sum_r / n_avg;
      cm.steer_rad = sum_d / n_avg;
      cm.lateral_accel_m_s2 = cm.speed_m_s * cm.yaw_rate_rad_s;
      cm.radius_m = cm.speed_m_s / cm.yaw_rate_rad_s;
      cm.ackermann_rad = s.truck.wheelbase_m / cm.radius_m;
    }
  }
  void finish(const StepSteerManeuver& st, RunResult& r) const {
    StepSteerMetrics& sm = r.step_steer;
    double n = 0, sr = 0;
    for (size_t k = 0; k < ts.size(); ++k)
      if (ts[k] > st.t_max_s - 1.0) sr += rs[k], n += 1;
    if (n == 0) return;
    sm.steady_yaw_rate_rad_s = sr / n;
    sm.steady_lateral_accel_m_s2 = sm.steady_yaw_rate_rad_s * truck.forward_speed();
    for (size_t k = 0; k < ts.size(); ++k) {
      if (std::abs(rs[k]) > std::abs(sm.peak_yaw_rate_rad_s)) sm.peak_yaw_rate_rad_s = rs[k];
      if (sm.yaw_rate_rise_time_s == 0 && ts[k] > st.t_step_s &&
          std::abs(rs[k]) >= 0.9 * std::abs(sm.steady_yaw_rate_rad_s))
        sm.yaw_rate_rise_time_s = ts[k] - st.t_step_s;
    }
    sm.overshoot = sm.peak_yaw_rate_rad_s / sm.steady_yaw_rate_rad_s - 1.0;
  }

  bool advance(double dt, const Wrench& w) {
    if (done) return false;
    std::visit([this](const auto& x) { control(x); }, m);
    truck.set_controls(c);
    truck.step(dt, w);
    ++step;
    if (diverged(truck, res)) {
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
  } else if (maneuver == "step_steer") {
    j["steady_yaw_rate_rad_s"] = step_steer.steady_yaw_rate_rad_s;
    j["peak_yaw_rate_rad_s"] = step_steer.peak_yaw_rate_rad_s;
    j["yaw_rate_rise_time_s"] = step_steer.yaw_rate_rise_time_s;
    j["overshoot"] = step_steer.overshoot;
    j["steady_lateral_accel_m_s2"] = step_steer.steady_lateral_accel_m_s2;
    j["peak_roll_rad"] = step_steer.peak_roll_rad;
  }
  return j;
}

}  // namespace silodyn::vehicle
