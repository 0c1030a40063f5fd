// Handling: steady-state circle (v^2/R, sign of the understeer gradient against the axle loads
// and tyre data), ISO 3888-1 double lane change (clean at low speed and at the paper's 15 and
// 20 m/s; lift-off / rollover reported at an extreme speed), course geometry, step steer, and the
// DEM-only prescribed tank motion.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "vehicle/vehicle.hpp"

using namespace silodyn;
using namespace silodyn::vehicle;

namespace {
Scenario paper_scenario() {
  std::ifstream f(std::string(SILODYN_SOURCE_DIR) + "/studies/vehicles/paper_truck.json");
  const auto j = nlohmann::json::parse(f);
  Scenario s;
  s.truck = truck_from_json(j);
  s.rigid_cargo = rigid_payload_from_json(j);
  s.record = false;
  return s;
}
// Linear bicycle model: K = m_f / C_f - m_r / C_r (rad per m/s^2), C of an axle at its static
// load per tyre, m the static axle loads in kg.
double predicted_understeer(const Truck& tr) {
  const auto& Fz = tr.static_wheel_loads();
  const TyreParams& tf = tr.params().front.tyre;
  const TyreParams& trr = tr.params().rear.tyre;
  const double Cf = 2 * tf.tyres_per_wheel * cornering_stiffness(tf, Fz[0] / tf.tyres_per_wheel);
  const double Cr = 2 * trr.tyres_per_wheel * cornering_stiffness(trr, Fz[2] / trr.tyres_per_wheel);
  return (2 * Fz[0] / kStandardGravity) / Cf - (2 * Fz[2] / kStandardGravity) / Cr;
}
double measured_understeer(const Scenario& s, double R) {
  CircleManeuver lo, hi;
  lo.radius_m = hi.radius_m = R;
  lo.speed_m_s = std::sqrt(0.5 * R);  // a_y ~ 0.5 m/s^2
  hi.speed_m_s = std::sqrt(1.5 * R);  // a_y ~ 1.5 m/s^2
  const RunResult a = run(s, lo), b = run(s, hi);
  EXPECT_EQ(a.status, "ok");
  EXPECT_EQ(b.status, "ok");
  return ((b.circle.steer_rad - b.circle.ackermann_rad) -
          (a.circle.steer_rad - a.circle.ackermann_rad)) /
         (b.circle.lateral_accel_m_s2 - a.circle.lateral_accel_m_s2);
}
}  // namespace

// On a 50 m circle at 10 m/s the driver holds the circle: lateral acceleration v r equals
// v^2 / R of the path (3 %) and the one from the accelerations (time series, 2 %).
TEST(Circle, LateralAccelerationIsVSquaredOverR) {
  Scenario s = paper_scenario();
  s.record = true;
  CircleManeuver c;
  c.radius_m = 50;
  c.speed_m_s = 10;
  const RunResult r = run(s, c);
  ASSERT_EQ(r.status, "ok");
  EXPECT_TRUE(r.circle.steady);
  EXPECT_FALSE(r.circle.rollover);
  EXPECT_NEAR(r.circle.radius_m, 50.0, 0.5);
  EXPECT_NEAR(r.circle.speed_m_s, 10.0, 0.05);
  EXPECT_NEAR(r.circle.lateral_accel_m_s2, 100.0 / 50.0, 0.03 * 2.0);
  const auto& ay = r.series.column("ay_m_s2");
  double mean = 0;
  int n = 0;
  for (size_t k = ay.size() - 200; k < ay.size(); ++k) mean += ay[k], ++n;
  EXPECT_NEAR(mean / n, r.circle.lateral_accel_m_s2, 0.02 * r.circle.lateral_accel_m_s2);
}

// The understeer gradient's sign follows the axle-load split and the tyres' degressive cornering
// stiffness: the paper truck (6.7 / 8.3 t, twin rear tyres at half the load per tyre, so more
// cornering stiffness per newton at the rear) understeers (K ~ 0.9e-3 rad s^2/m predicted);
// moving the cargo forward (tank origin 1.0 m behind the front axle) understeers more; moving it
// far behind the rear axle (4.5 m behind the front axle, a test configuration beyond the body)
// oversteers. (At 3.4 m the linear prediction is neutral within 1e-4, too close to judge: the
// measured K lies ~3.5e-4 above the linear one there and elsewhere. For the paper truck, 1.22e-3
// measured against 0.88e-3 linear: ~2.6e-4 of the excess goes away without rolling resistance
// and drag (0.96e-3), the rest with a near-rigid roll (0.88e-3), i.e. lateral load transfer on the
// degressive tyres.) Measured between a_y = 0.5 and 1.5 m/s^2 on a 50 m circle.
TEST(Circle, UndersteerGradientSignMatchesAxleLoadsAndTyreData) {
  double prev = 1e9;
  for (double x_tank : {-1.0, -2.15, -4.5}) {
    Scenario s = paper_scenario();
    s.truck.tank_origin_m.x() = x_tank;
    const Truck tr(s.truck, s.rigid_cargo, 0.0);
    const double K_pred = predicted_understeer(tr);
    const double K = measured_understeer(s, 50.0);
    EXPECT_GT(std::abs(K_pred), 1e-4) << "test case too close to neutral to judge the sign";
    EXPECT_EQ(K > 0, K_pred > 0) << "tank at " << x_tank << ": K = " << K << ", predicted "
                                 << K_pred;
    EXPECT_LT(K, prev);
    prev = K;
  }
}

// ISO 3888-1 at 8 m/s (29 km/h) with the rigid cargo: the driver keeps the truck inside the
// cones, no wheel lifts, the run completes, path deviation below 0.4 m (so it did pass through
// lane 2: a truck driving straight on would hit no cone either). The reference path spreads each
// lane change over ~50 m, so the peak lateral acceleration is small at this speed (v^2 times the
// path's peak curvature 0.0084 1/m: 0.54 m/s^2).
TEST(LaneChange, LowSpeedStaysWithinTheCones) {
  const Scenario s = paper_scenario();
  LaneChangeManeuver m;
  m.speed_m_s = 8.0;
  const RunResult r = run(s, m);
  EXPECT_EQ(r.status, "ok");
  EXPECT_TRUE(r.lane_change.completed);
  EXPECT_EQ(r.lane_change.cones_hit, 0);
  EXPECT_FALSE(r.lane_change.wheel_lift_off);
  EXPECT_FALSE(r.lane_change.rollover);
  EXPECT_LT(r.lane_change.max_path_deviation_m, 0.4);
  EXPECT_GT(r.lane_change.peak_lateral_accel_m_s2, 0.4);
  for (double fz : r.lane_change.min_Fz_N) EXPECT_GT(fz, 0.0);
}

// A truck that cannot steer drives straight past lane 2: it hits none of the cones (they stand
// beside its path) but has not driven the course, so it is not `completed` (it was).
TEST(LaneChange, ATruckThatMissesALaneHasNotCompletedTheCourse) {
  Scenario s = paper_scenario();
  s.truck.front.steered = false;
  LaneChangeManeuver m;
  m.speed_m_s = 8.0;
  const RunResult r = run(s, m);
  EXPECT_EQ(r.status, "ok");
  EXPECT_FALSE(r.lane_change.completed);
  EXPECT_GT(r.lane_change.max_path_deviation_m, 3.0);
}

// The paper's double lane change speeds, rigid cargo, ISO 3888-1: the driver (optimal preview
// control on a bicycle model, engine/vehicle/README.md) takes the course. Measured with this
// build: 15 m/s 0 cones, the body outline clears the closest cone by 8 cm, peak a_y 2.1 m/s^2,
// path deviation 0.03 m; 20 m/s 0 cones, closest cone 2 cm, peak a_y 3.9 m/s^2, deviation 0.11 m,
// no wheel lift (rear load-transfer ratio 0.79). Bounds: 0 cones at 15 m/s (8 cm is well above
// what small model changes move); at most 2 at 20 m/s, where 2 cm is within reach of small
// changes (tyre relaxation length 0.8 m instead of 0.5 m, 30 % softer anti-roll bars or 10 %
// less road friction: still 0, closest cone 1.8-2.2 cm). The pure-pursuit driver this replaced
// hit 13 of 44 at both speeds (path deviation 1.1 / 2.6 m).
TEST(LaneChange, DriverTakesIso3888_1AtThePapersSpeeds) {
  const Scenario s = paper_scenario();
  for (double v : {15.0, 20.0}) {
    LaneChangeManeuver m;
    m.speed_m_s = v;
    const RunResult r = run(s, m);
    const LaneChangeMetrics& l = r.lane_change;
    EXPECT_EQ(r.status, "ok") << v;
    EXPECT_TRUE(l.completed) << v;
    EXPECT_FALSE(l.rollover) << v;
    EXPECT_FALSE(l.wheel_lift_off) << v;
    EXPECT_LE(l.cones_hit, v < 17 ? 0 : 2) << v;
    EXPECT_LT(l.max_path_deviation_m, v < 17 ? 0.08 : 0.2) << v;
    // the path's peak curvature 0.0084 1/m asks v^2 kappa = 1.9 / 3.4 m/s^2; the truck's
    // response adds some overshoot, but the driver must not cut the lane change short
    EXPECT_GT(l.peak_lateral_accel_m_s2, 0.95 * v * v * 0.0084) << v;
    EXPECT_LT(l.peak_lateral_accel_m_s2, 1.3 * v * v * 0.0084) << v;
  }
}

// The obstacle-avoidance course (ISO 3888-2, 12 m lanes, 13.5 m gap) at the paper's 20 m/s is
// extreme for a loaded 6.1 m truck (a 4.25 m lateral step within ~20 m asks ~20 m/s^2): the
// result says so (wheel lift-off, and rollover with its time if it rolls; the driver attempts
// the course and the truck rolls over), with finite metrics, instead of failing silently or
// producing NaN. (ISO 3888-2 is clean up to ~8 m/s with this truck.)
TEST(LaneChange, ExtremeSpeedReportsLiftOffOrRollover) {
  const Scenario s = paper_scenario();
  LaneChangeManeuver m;
  m.standard = LaneChangeStandard::Iso3888_2;
  m.speed_m_s = 20.0;
  const RunResult r = run(s, m);
  EXPECT_TRUE(r.lane_change.wheel_lift_off || r.lane_change.rollover);
  if (r.lane_change.rollover) {
    EXPECT_EQ(r.status, "rollover");
    EXPECT_GT(r.lane_change.rollover_time_s, 0.0);
  }
  EXPECT_EQ(r.status.find("diverged"), std::string::npos);
  const std::string dump = r.metrics_json().dump();
  EXPECT_EQ(dump.find("nan"), std::string::npos);
  EXPECT_EQ(dump.find("null"), std::string::npos);
  // a wheel left the ground: its axle's load-transfer ratio reached 1, its minimum load is 0
  EXPECT_DOUBLE_EQ(std::max(r.lane_change.peak_ltr_front, r.lane_change.peak_ltr_rear), 1.0);
  for (int i = 0; i < kWheels; ++i)
    if (r.lane_change.lift_off_s[i] > 0) {
      EXPECT_EQ(r.lane_change.min_Fz_N[i], 0.0) << i;
    }
}

// Cone lanes from the vehicle width (ISO 3888-1: 1.1 w + 0.25, 1.2 w + 0.25, 1.3 w + 0.25; lane 3's
// right edge in line with lane 1's; ISO 3888-2: lane 2 is w + 1 wide, 1 m left of lane 1).
// ISO 3888-1's lane-2 offset (3.5 m) is taken from lane 1's right edge to lane 2's right edge
// (lane centres 3.625 m apart for w = 2.5 m). Project Chrono's DLC demo (physics notes) measures
// it from lane 1's centre line instead (5.125 m apart; iso1_offset_m = 3.5 + (1.1 w + 0.25) / 2
// gives that course). Not checked against the standard's drawing.
TEST(LaneChange, CourseGeometryFollowsTheStandardsTables) {
  const double w = 2.5;
  const Course c1 = iso3888_course(LaneChangeStandard::Iso3888_1, w, 3.5);
  ASSERT_EQ(c1.lanes.size(), 3u);
  EXPECT_NEAR(c1.lanes[0].y_left - c1.lanes[0].y_right, 1.1 * w + 0.25, 1e-12);
  EXPECT_NEAR(c1.lanes[1].y_left - c1.lanes[1].y_right, 1.2 * w + 0.25, 1e-12);
  EXPECT_NEAR(c1.lanes[2].y_left - c1.lanes[2].y_right, 1.3 * w + 0.25, 1e-12);
  EXPECT_NEAR(c1.lanes[2].y_right, c1.lanes[0].y_right, 1e-12);
  EXPECT_NEAR(c1.lanes[1].y_right - c1.lanes[0].y_right, 3.5, 1e-12);
  EXPECT_NEAR(c1.lanes[1].x_start - c1.lanes[0].x_end, 30.0, 1e-12);
  EXPECT_NEAR(c1.lanes[2].x_end, 110.0, 1e-12);
  const Course c2 = iso3888_course(LaneChangeStandard::Iso3888_2, w);
  EXPECT_NEAR(c2.lanes[1].y_left - c2.lanes[1].y_right, w + 1.0, 1e-12);
  EXPECT_NEAR(c2.lanes[1].y_right - c2.lanes[0].y_left, 1.0, 1e-12);
  EXPECT_NEAR(c2.lanes[2].y_left - c2.lanes[2].y_right, 3.0, 1e-12);
  EXPECT_NEAR(c2.x_end, 61.0, 1e-12);
}

// Step steer at 15 m/s: the yaw rate settles at the value the measured path curvature implies
// (r = v / R with R from the steer, wheelbase and understeer: within 10 %), with a finite rise
// time below 1.5 s.
TEST(StepSteer, SettlesAtTheSteadyYawRate) {
  const Scenario s = paper_scenario();
  StepSteerManeuver m;
  const RunResult r = run(s, m);
  ASSERT_EQ(r.status, "ok");
  const Truck tr(s.truck, s.rigid_cargo, 0.0);
  const double K = predicted_understeer(tr);
  const double v = m.speed_m_s;
  const double r_pred = v * m.steer_rad / (s.truck.wheelbase_m + K * v * v);
  EXPECT_TRUE(r.step_steer.steady);
  EXPECT_FALSE(r.step_steer.rollover);
  EXPECT_NEAR(r.step_steer.steady_yaw_rate_rad_s, r_pred, 0.1 * r_pred);
  EXPECT_GT(r.step_steer.yaw_rate_rise_time_s, 0.0);
  EXPECT_LT(r.step_steer.yaw_rate_rise_time_s, 1.5);
}

// A step steer the truck does not survive (0.3 rad at 25 m/s) ends at the rollover, before the
// last second the steady yaw rate is taken over: the metrics say it rolled over and are not
// steady, and the peak yaw rate is the run's (before, every metric stayed 0 and nothing said
// rollover).
TEST(StepSteer, ARolloverKeepsItsPeakAndIsNotSteady) {
  const Scenario s = paper_scenario();
  StepSteerManeuver m;
  m.speed_m_s = 25;
  m.steer_rad = 0.3;
  const RunResult r = run(s, m);
  EXPECT_EQ(r.status, "rollover");
  EXPECT_TRUE(r.step_steer.rollover);
  EXPECT_FALSE(r.step_steer.steady);
  EXPECT_LT(r.simulated_s, m.t_max_s - 1.0);
  EXPECT_GT(std::abs(r.step_steer.peak_yaw_rate_rad_s), 0.3);
  EXPECT_GT(r.step_steer.peak_roll_rad, 0.5);
  const auto j = r.metrics_json();
  EXPECT_EQ(j.at("rollover"), true);
  EXPECT_EQ(j.at("steady"), false);
}

// A circle is steady only when the truck held it: a 10 m circle at 20 m/s rolls it over before
// the averaging window; on a road of 0.05 x the dry friction a 20 m circle at 15 m/s spins it
// out (the mean forward speed over the last 5 s negative), so its means are no steady state.
TEST(Circle, ARolloverOrASpinIsNotSteady) {
  Scenario s = paper_scenario();
  CircleManeuver tight;
  tight.radius_m = 10;
  tight.speed_m_s = 20;
  const RunResult a = run(s, tight);
  EXPECT_EQ(a.status, "rollover");
  EXPECT_TRUE(a.circle.rollover);
  EXPECT_FALSE(a.circle.averaged);
  EXPECT_FALSE(a.circle.steady);

  s.truck.road_friction_scale = 0.05;
  CircleManeuver ice;
  ice.radius_m = 20;
  ice.speed_m_s = 15;
  ice.t_max_s = 20;
  const RunResult b = run(s, ice);
  EXPECT_EQ(b.status, "ok");
  EXPECT_TRUE(b.circle.averaged);
  EXPECT_FALSE(b.circle.rollover);
  EXPECT_FALSE(b.circle.steady);
  EXPECT_LT(b.circle.speed_m_s, 0.9 * ice.speed_m_s);
}

// The circle is entered on a clothoid: at R = 30 m and 10 m/s (3.3 m/s^2, about half the paper
// truck's rollover threshold) the yaw rate rises to the steady one with under 10 % overshoot and
// the truck holds the circle. With the circle from the start (its curvature stepped from 0 to
// 1/R) the driver's overshoot reached 0.82 rad/s against 0.33 and tipped the truck over.
TEST(Circle, TheEntryToTheCircleDoesNotOvershoot) {
  Scenario s = paper_scenario();
  s.record = true;
  CircleManeuver c;
  c.radius_m = 30;
  c.speed_m_s = 10;
  const RunResult r = run(s, c);
  ASSERT_EQ(r.status, "ok");
  EXPECT_FALSE(r.circle.rollover);
  EXPECT_TRUE(r.circle.steady);
  EXPECT_NEAR(r.circle.yaw_rate_rad_s, 10.0 / 30.0, 0.02 * 10.0 / 30.0);
  double peak = 0;
  for (double w : r.series.column("yaw_rate_rad_s")) peak = std::max(peak, std::abs(w));
  EXPECT_LT(peak, 1.1 * r.circle.yaw_rate_rad_s);
}

// The DEM-only scene: the tank follows a prescribed braking pulse; a rigid load's wrench follows
// m (g - a(t)) exactly at every sample.
TEST(PrescribedTankMotion, RigidLoadWrenchFollowsTheAccelerationHistory) {
  const auto motion = PrescribedTankMotion::braking(4.4, 0.4, 3.0);
  cargo::RigidCargo load(cargo::settled_box_load(4700, 1500, 3, 2, Vec3::Zero()));
  const PrescribedRunResult r = run_prescribed_tank_motion(motion, load, 1e-4, 2.0, 100);
  ASSERT_EQ(r.series.rows(), 200u);
  const auto& t = r.series.column("t_s");
  const auto& fx = r.series.column("cargo_Fx_N");
  const auto& fz = r.series.column("cargo_Fz_N");
  for (size_t k = 0; k < t.size(); ++k) {
    const double a = 4.4 * std::min(1.0, (t[k] - 1e-4) / 0.4);
    EXPECT_NEAR(fx[k], 4700 * a, 1e-6 * 4700 * 4.4 + 4700 * 4.4 * 1e-4 / 0.4);
    EXPECT_NEAR(fz[k], -4700 * kStandardGravity, 1e-6);
  }
}
