// Full braking with the paper truck (studies/vehicles/paper_truck.json): steady deceleration and
// load transfer against the quasi-static balance, the rear-lock threshold, locking at 1e6 N m,
// rigid cargo of zero mass against the empty truck, the cargo-wrench path, step convergence.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>

#include "vehicle/vehicle.hpp"

using namespace silodyn;
using namespace silodyn::vehicle;

namespace {

nlohmann::json paper_json() {
  std::ifstream f(std::string(SILODYN_SOURCE_DIR) + "/studies/vehicles/paper_truck.json");
  return nlohmann::json::parse(f);
}
Scenario paper_scenario() {
  const auto j = paper_json();
  Scenario s;
  s.truck = truck_from_json(j);
  s.rigid_cargo = rigid_payload_from_json(j);
  s.cargo = CargoKind::Rigid;
  s.dt_s = 1e-3;
  s.record = false;
  return s;
}
double wheel_inertia(const TruckParams& p, int i) {
  const TyreParams& t = i < 2 ? p.front.tyre : p.rear.tyre;
  return t.tyres_per_wheel * t.spin_inertia_kg_m2;
}
void set_brakes(Truck& tr, double Tf, double Tr) {
  Controls c;
  for (int i = 0; i < kWheels; ++i) c.wheel[i].brake_torque_Nm = i < 2 ? Tf : Tr;
  tr.set_controls(c);
}

}  // namespace

// Load case 1 (10000 / 5000 N m per wheel) does not lock. Over 1.5-3.0 s (brakes built up at
// 0.4 s, pitch transient decayed) the mean deceleration equals the brake force sum(T_i / r_i)
// plus the aerodynamic drag over the mass, the wheels' spin inertia counted as sum(J / r^2)
// (rolling resistance is part of the transmitted brake torque); and the rear axle's load loss
// equals m a h / L with h the CoM height of the loaded truck. Both within 2 %. The static share
// is taken at the current CoM position: the body pitches ~1.8 deg and its CoM moves ~4 cm
// forward, which alone moves ~1.5 kN to the front axle.
TEST(Braking, SteadyDecelerationIsBrakeForceOverMassAndLoadTransferIsMahOverL) {
  const Scenario s = paper_scenario();
  Truck tr(s.truck, s.rigid_cargo, 20.0);
  const TruckParams& p = s.truck;
  const double m = tr.total_mass(), L = p.wheelbase_m, h = tr.whole_com_height();
  double n = 0, sum_a = 0, sum_expected = 0, sum_transfer = 0;
  while (tr.time() < 3.0) {
    const double ramp = std::min(1.0, tr.time() / p.brake_build_up_s);
    set_brakes(tr, ramp * 10000.0, ramp * 5000.0);
    tr.step(s.dt_s);
    ASSERT_TRUE(tr.finite());
    if (tr.time() < 1.5) continue;
    double F = 0.5 * p.air_density_kg_m3 * p.drag_area_m2 * std::pow(tr.velocity_B().x(), 2),
           m_rot = 0;
    for (int i = 0; i < kWheels; ++i) {
      const auto& w = tr.wheels()[i];
      F += w.brake_torque / w.loaded_radius;
      m_rot += wheel_inertia(p, i) / (w.loaded_radius * w.loaded_radius);
      ASSERT_GT(w.omega, 1.0) << "wheel " << i << " locked in load case 1";
    }
    const double a = -tr.longitudinal_accel();
    sum_a += a;
    sum_expected += F / (m + m_rot);
    const auto& w = tr.wheels();
    const double x_front = 0.5 * (w[0].centre_W.x() + w[1].centre_W.x());
    const double x_rear = 0.5 * (w[2].centre_W.x() + w[3].centre_W.x());
    const double rear_static =
        m * kStandardGravity * (x_front - tr.whole_com_W().x()) / (x_front - x_rear);
    sum_transfer += rear_static - (w[2].Fz + w[3].Fz);
    n += 1;
  }
  const double a = sum_a / n, a_expected = sum_expected / n;
  EXPECT_NEAR(a, a_expected, 0.02 * a_expected);
  const double transfer = sum_transfer / n, transfer_expected = m * a * h / L;
  EXPECT_NEAR(transfer, transfer_expected, 0.02 * transfer_expected);
  EXPECT_GT(a, 3.5);  // sanity: load case 1 decelerates the loaded truck by ~4 m/s^2
}

// Front brakes at 10000 N m; the rear torque then rises slowly (2500 N m/s, quasi-static for the
// 1.3 Hz pitch mode). The rear torque at which the rear tyre force peaks (the wheel starts to
// lock) matches mu_x(Fz / n) Fz R of one rear wheel station with n tyres (twins: n = 2, the
// friction at the per-tyre load), Fz = (rear static load - m a h / L) / 2 at the deceleration of
// that moment and R its loaded radius: within 5 %.
TEST(Braking, RearLockThresholdMatchesQuasiStaticPrediction) {
  const Scenario s = paper_scenario();
  Truck tr(s.truck, s.rigid_cargo, 30.0);
  const TruckParams& p = s.truck;
  const double m = tr.total_mass(), L = p.wheelbase_m, h = tr.whole_com_height();
  const double rear_static = tr.static_wheel_loads()[2] + tr.static_wheel_loads()[3];
  double best_Fx = 0, T_at_peak = -1, a_at_peak = 0, R_at_peak = 0;
  bool locked = false;
  while (tr.time() < 8.0 && !locked) {
    const double t = tr.time();
    const double Tf = std::min(1.0, t / p.brake_build_up_s) * 10000.0;
    const double Tr = t < 1.0 ? 0.0 : 2500.0 * (t - 1.0);
    set_brakes(tr, Tf, Tr);
    tr.step(s.dt_s);
    ASSERT_TRUE(tr.finite());
    const auto& w = tr.wheels()[2];
    if (-w.Fx > best_Fx) {
      best_Fx = -w.Fx;
      T_at_peak = Tr;
      a_at_peak = -tr.longitudinal_accel();
      R_at_peak = w.loaded_radius;
    }
    locked = w.omega == 0.0;
  }
  ASSERT_TRUE(locked) << "rear wheels never locked";
  const double Fz = 0.5 * (rear_static - m * a_at_peak * h / L);
  // twin rear tyres: each carries Fz / n, the station's peak force is n mu(Fz / n) Fz / n
  const int n_tyres = p.rear.tyre.tyres_per_wheel;
  const double T_pred = peak_friction_x(p.rear.tyre, Fz / n_tyres) * Fz * R_at_peak;
  EXPECT_NEAR(T_at_peak, T_pred, 0.05 * T_pred) << "a = " << a_at_peak << " Fz = " << Fz;
}

// 1e6 N m on every wheel: all four lock within 0.1 s of the start and stay at omega == 0 exactly
// (the dry-friction brake sticks, no chatter); the state stays finite; the deceleration while
// sliding is the load-weighted sliding friction times g (within 5 %); after the stop the truck
// stays at rest (its rocking on the tyres' longitudinal compliance has decayed below 0.01 m/s
// two seconds after the stop).
TEST(Braking, HugeBrakeTorqueLocksAllWheelsWithoutChatterAndSlidesToRest) {
  const Scenario s = paper_scenario();
  Truck tr(s.truck, s.rigid_cargo, 20.0);
  const TruckParams& p = s.truck;
  std::array<double, kWheels> t_lock{-1, -1, -1, -1};
  double v_prev = 20.0, n = 0, sum_a = 0, sum_mu_g = 0, t_stop = -1, max_v_after = 0;
  while (tr.time() < 9.0) {
    set_brakes(tr, 1e6, 1e6);  // no build-up: a step
    tr.step(s.dt_s);
    ASSERT_TRUE(tr.finite());
    const double v = tr.forward_speed();
    for (int i = 0; i < kWheels; ++i) {
      const double om = tr.wheels()[i].omega;
      if (t_lock[i] < 0 && om == 0.0) t_lock[i] = tr.time();
      if (t_lock[i] >= 0) {
        ASSERT_EQ(om, 0.0) << "wheel " << i << " unlocked at t = " << tr.time();
      }
    }
    if (v < 16.0 && v > 2.0) {
      double mu_fz = 0, fz = 0;
      for (int i = 0; i < kWheels; ++i) {
        const auto& w = tr.wheels()[i];
        const TyreParams& ty = i < 2 ? p.front.tyre : p.rear.tyre;
        mu_fz += sliding_friction_x(ty, w.Fz / ty.tyres_per_wheel) * w.Fz;
        fz += w.Fz;
      }
      sum_mu_g += mu_fz / fz * kStandardGravity;
      sum_a += -tr.longitudinal_accel();
      n += 1;
    }
    if (t_stop < 0 && v < 0.01) t_stop = tr.time();
    if (t_stop >= 0 && tr.time() > t_stop + 2.0) max_v_after = std::max(max_v_after, std::abs(v));
    v_prev = v;
  }
  for (int i = 0; i < kWheels; ++i) EXPECT_GE(t_lock[i], 0.0) << "wheel " << i;
  for (int i = 0; i < kWheels; ++i) EXPECT_LT(t_lock[i], 0.1) << "wheel " << i;
  ASSERT_GT(t_stop, 0.0);
  // Drag adds ~0.5 % at these speeds; the tolerance covers it.
  EXPECT_NEAR(sum_a / n, sum_mu_g / n, 0.05 * sum_mu_g / n);
  EXPECT_LT(max_v_after, 0.01);
  (void)v_prev;
}

// Rigid cargo of zero mass (any centre of mass) gives the empty truck's run to rounding.
TEST(Braking, RigidCargoOfZeroMassEqualsTheEmptyTruck) {
  Scenario none = paper_scenario(), zero = paper_scenario();
  none.cargo = CargoKind::None;
  zero.rigid_cargo = cargo::MassProperties{};
  zero.rigid_cargo.com_m = Vec3(0.3, -0.2, 0.7);
  BrakingManeuver m;
  m.front_brake_torque_Nm = 16000;
  m.rear_brake_torque_Nm = 8000;
  const RunResult a = run(none, m), b = run(zero, m);
  ASSERT_EQ(a.status, "ok");
  EXPECT_NEAR(a.braking.stopping_distance_m, b.braking.stopping_distance_m,
              1e-9 * a.braking.stopping_distance_m);
  EXPECT_EQ(a.steps, b.steps);
  for (int i = 0; i < kWheels; ++i) {
    EXPECT_NEAR(a.braking.min_Fz_N[i], b.braking.min_Fz_N[i], 1e-6 * a.braking.min_Fz_N[i]);
    EXPECT_EQ(a.braking.lock[i].locked, b.braking.lock[i].locked);
  }
  // and the cargo does make a difference when it has mass
  const RunResult c = run(paper_scenario(), m);
  EXPECT_GT(std::abs(c.braking.stopping_distance_m - a.braking.stopping_distance_m), 0.1);
}

// The slot the granular cargo fills: the same rigid load applied as an external wrench on the
// tank each step (its inertial wrench under the truck's tank kinematics of the previous step,
// preloads set for its static weight) reproduces the lumped-rigid run: stopping distance within
// 0.5 %, rear wheel loads within 2 %.
TEST(Braking, CargoWrenchPathReproducesLumpedRigidCargo) {
  const Scenario s = paper_scenario();
  const TruckParams& p = s.truck;
  Truck lumped(p, s.rigid_cargo, 20.0);
  Truck external(p, cargo::MassProperties{}, 20.0, s.rigid_cargo);
  cargo::RigidCargo load(s.rigid_cargo);
  Wrench w = cargo::RigidCargo::inertial_wrench(s.rigid_cargo, external.tank_kinematics());
  double x_stop[2] = {-1, -1}, max_dFz = 0;
  while (lumped.time() < 8.0 && (x_stop[0] < 0 || x_stop[1] < 0)) {
    const double ramp = std::min(1.0, lumped.time() / p.brake_build_up_s);
    set_brakes(lumped, ramp * 13000, ramp * 6500);
    set_brakes(external, ramp * 13000, ramp * 6500);
    lumped.step(s.dt_s);
    external.step(s.dt_s, w);
    load.step(external.tank_kinematics(), s.dt_s);
    w = load.last_total_wrench();
    ASSERT_TRUE(external.finite());
    if (x_stop[0] < 0 && lumped.forward_speed() < 0.01) x_stop[0] = lumped.position_W().x();
    if (x_stop[1] < 0 && external.forward_speed() < 0.01) x_stop[1] = external.position_W().x();
    if (lumped.time() > 0.05 && x_stop[0] < 0)
      max_dFz = std::max(max_dFz, std::abs(lumped.wheels()[2].Fz - external.wheels()[2].Fz) /
                                      lumped.static_wheel_loads()[2]);
  }
  ASSERT_GT(x_stop[0], 0.0);
  ASSERT_GT(x_stop[1], 0.0);
  EXPECT_NEAR(x_stop[1], x_stop[0], 0.005 * x_stop[0]);
  EXPECT_LT(max_dFz, 0.02);
}

// The truck's own step (1e-3 s) against the DEM step (1e-4 s): stopping distance within 0.1 %,
// mean fully developed deceleration within 0.2 % (load case 2).
TEST(Braking, OwnStepAgreesWithTheDemStep) {
  Scenario a = paper_scenario(), b = paper_scenario();
  b.dt_s = 1e-4;
  BrakingManeuver m;
  m.front_brake_torque_Nm = 13000;
  m.rear_brake_torque_Nm = 6500;
  const RunResult ra = run(a, m), rb = run(b, m);
  EXPECT_NEAR(ra.braking.stopping_distance_m, rb.braking.stopping_distance_m,
              1e-3 * rb.braking.stopping_distance_m);
  EXPECT_NEAR(ra.braking.mfdd_m_s2, rb.braking.mfdd_m_s2, 2e-3 * rb.braking.mfdd_m_s2);
}

// At rest the loaded truck stays in its static equilibrium: no drift, wheel loads equal the
// lever-rule loads and sum to m g (0.1 %).
TEST(Braking, LoadedTruckAtRestStaysInStaticEquilibrium) {
  const Scenario s = paper_scenario();
  Truck tr(s.truck, s.rigid_cargo, 0.0);
  for (int k = 0; k < 2000; ++k) tr.step(s.dt_s);
  double sum = 0;
  for (int i = 0; i < kWheels; ++i) {
    EXPECT_NEAR(tr.wheels()[i].Fz, tr.static_wheel_loads()[i], 1e-3 * tr.static_wheel_loads()[i]);
    sum += tr.wheels()[i].Fz;
  }
  EXPECT_NEAR(sum, tr.total_mass() * kStandardGravity, 1e-3 * sum);
  EXPECT_LT(tr.velocity_B().norm(), 1e-4);
  EXPECT_LT(std::abs(tr.attitude().y()), 1e-5);
}

// A load off the centre line (a settled bed lies a few mm to one side; here 40 mm), lumped or
// as the external static load of granular cargo: the springs' preloads carry it left and right
// too, so at rest the body does not roll on its springs. What is left is the lean on the
// tyres' compliance (the tyre loads differ left to right) and its small transient. Measured
// against the roll the springs alone would give the load's moment, M / K_roll (K_roll: both
// axles' spring and anti-roll stiffness): with the preloads split evenly, as before, the body
// rolled on its springs by more than that (1.3 to 1.7 times it); now under 0.3 times it, at the
// end of 2 s and at every step after the first 0.5 s.
TEST(Braking, AnOffCentreLoadAtRestDoesNotRollOnItsSprings) {
  const Scenario s = paper_scenario();
  cargo::MassProperties off = s.rigid_cargo;
  off.com_m.y() += 0.04;
  double k_roll = 0;
  for (const AxleParams* ax : {&s.truck.front, &s.truck.rear})
    k_roll += 0.5 * ax->spring_stiffness_N_per_m * ax->spring_track_m * ax->spring_track_m + ax->anti_roll_Nm_per_rad;
  const double moment = off.mass_kg * kStandardGravity * off.com_m.y() + s.truck.sprung_mass_kg * kStandardGravity * s.truck.sprung_com_m.y();
  const double spring_roll = moment / k_roll;
  for (const bool lumped : {true, false}) {
    SCOPED_TRACE(lumped ? "lumped" : "external");
    Truck tr(s.truck, lumped ? off : cargo::MassProperties{}, 0.0, lumped ? cargo::MassProperties{} : off);
    // the external load's weight, on the tank at its centre of mass (about O, in T)
    const Vec3 w(0, 0, -off.mass_kg * kStandardGravity);
    const Wrench at_rest{w, off.com_m.cross(w)};
    double on_springs = 0;
    for (int k = 0; k < 2000; ++k) {
      tr.step(s.dt_s, lumped ? Wrench{} : at_rest);
      const auto q = tr.axle_coords();
      if (tr.time() > 0.5) on_springs = std::max({on_springs, std::abs(q[1]), std::abs(q[3])});
    }
    EXPECT_LT(on_springs, 0.3 * spring_roll) << "spring roll " << spring_roll;
    EXPECT_LT(tr.attitude().x(), 0.0);  // the loaded (left) side down, on the tyres
    EXPECT_GT(tr.static_wheel_loads()[0], tr.static_wheel_loads()[1]);
    EXPECT_NEAR(tr.wheels()[0].Fz + tr.wheels()[1].Fz + tr.wheels()[2].Fz + tr.wheels()[3].Fz,
                tr.vehicle_mass() * kStandardGravity, 2e-3 * tr.vehicle_mass() * kStandardGravity);
  }
}

// ECE R13 distance at speed v_target from a recorded (speed, distance) series: linear
// interpolation between the two samples that bracket the first crossing.
double distance_at_speed(const std::vector<double>& v, const std::vector<double>& x,
                         double v_target) {
  for (size_t k = 1; k < v.size(); ++k)
    if (v[k] <= v_target) {
      const double u = v[k - 1] > v[k] ? (v[k - 1] - v_target) / (v[k - 1] - v[k]) : 1.0;
      return x[k - 1] + u * (x[k] - x[k - 1]);
    }
  return -1;
}

// Braking metrics of a run. MFDD per ECE R13, d_m = (v_b^2 - v_e^2) / (2 (s_e - s_b)) with
// v_b = 0.8 v0, v_e = 0.1 v0 and s_b, s_e the distances travelled to them, computed here from the
// recorded speed and distance series at every step, equals the reported metric (1e-6 relative;
// both interpolate between the same steps). The paper's load cases 1 and 2 order as expected
// (more torque: shorter stop, larger deceleration); a stopped run reports its stopping time and
// distance as the run's end.
TEST(Braking, MetricsOfThePaperLoadCasesAreConsistent) {
  Scenario s = paper_scenario();
  s.record = true;
  s.sample_every = 1;
  double prev_dist = 1e9, prev_mfdd = 0;
  for (auto [Tf, Tr] : {std::pair{10000.0, 5000.0}, {13000.0, 6500.0}}) {
    BrakingManeuver m;
    m.front_brake_torque_Nm = Tf;
    m.rear_brake_torque_Nm = Tr;
    const RunResult r = run(s, m);
    ASSERT_TRUE(r.braking.stopped);
    const auto& v = r.series.column("speed_m_s");
    std::vector<double> x = r.series.column("x_m");
    const double x0 = x.front();
    for (double& q : x) q -= x0;
    ASSERT_NEAR(v.front(), m.v0_m_s, 1e-9);
    const double vb = 0.8 * m.v0_m_s, ve = 0.1 * m.v0_m_s;
    const double sb = distance_at_speed(v, x, vb), se = distance_at_speed(v, x, ve);
    ASSERT_GT(sb, 0.0);
    ASSERT_GT(se, sb);
    const double mfdd = (vb * vb - ve * ve) / (2 * (se - sb));
    EXPECT_NEAR(r.braking.mfdd_m_s2, mfdd, 1e-6 * mfdd);
    EXPECT_NEAR(r.braking.stopping_time_s, r.braking.time_s, 1e-12);
    EXPECT_NEAR(r.braking.stopping_distance_m, x.back(), 1e-9);
    EXPECT_NEAR(r.braking.stopping_distance_m, r.braking.distance_m, 1e-12);
    EXPECT_LT(r.braking.stopping_distance_m, prev_dist);
    EXPECT_GT(r.braking.mfdd_m_s2, prev_mfdd);
    EXPECT_GT(r.braking.peak_decel_m_s2, r.braking.mfdd_m_s2);
    for (const auto& L : r.braking.lock) EXPECT_FALSE(L.locked);
    // distance between v0 and standstill is bounded by v0^2 / (2 a_peak) and the build-up delay
    EXPECT_GT(r.braking.stopping_distance_m, 400.0 / (2 * r.braking.peak_decel_m_s2));
    prev_dist = r.braking.stopping_distance_m;
    prev_mfdd = r.braking.mfdd_m_s2;
  }
}

// A run that ends at t_max_s before the truck has stopped does not report a stop: stopped is
// false, stopping_time_s and stopping_distance_m are -1 (no NaN), and time_s / distance_m give
// where the run ended.
TEST(Braking, RunThatDoesNotStopReportsNoStoppingTimeOrDistance) {
  const Scenario s = paper_scenario();
  BrakingManeuver m;
  m.t_max_s = 2.0;
  const RunResult r = run(s, m);
  ASSERT_EQ(r.status, "ok");
  EXPECT_FALSE(r.braking.stopped);
  EXPECT_EQ(r.braking.stopping_time_s, -1.0);
  EXPECT_EQ(r.braking.stopping_distance_m, -1.0);
  // at max_time_s, not a step later (the clock, a sum of steps, lands a rounding short of it)
  EXPECT_NEAR(r.braking.time_s, 2.0, 1e-9);
  EXPECT_GT(r.braking.distance_m, 30.0);  // ~20 m/s for 2 s, less the deceleration
  const auto j = r.metrics_json();
  EXPECT_FALSE(j["stopped"].get<bool>());
  EXPECT_EQ(j["stopping_time_s"].get<double>(), -1.0);
  EXPECT_EQ(j.dump().find("nan"), std::string::npos);
}

// A load far beyond what the truck carries (300 t in the tank; validate refuses it, the engine
// must not report it): the body pitches over its axle, and the run stops as diverged instead of
// reporting a stopping distance with status "ok" (it did, at a pitch of -1.57 rad).
TEST(Braking, ATruckThatPitchesOverItsAxleIsNoResult) {
  Scenario s = paper_scenario();
  s.rigid_cargo.mass_kg = 3.0e5;
  s.rigid_cargo.inertia_com_kg_m2 *= 3.0e5 / 4700.0;
  BrakingManeuver m;
  m.t_max_s = 10.0;
  const RunResult r = run(s, m);
  EXPECT_EQ(r.status.rfind("diverged: the truck pitched", 0), 0u) << r.status;
  // the paper's load brakes as before, far below the limit
  const RunResult ok = run(paper_scenario(), m);
  EXPECT_EQ(ok.status, "ok");
  EXPECT_LT(ok.braking.peak_pitch_rad, 0.1);
}

// The lock metrics of the 1e6 N m run (brake build-up 0.4 s, so the torque passes any tyre's
// capacity within a few ms): every wheel's lock starts within 0.1 s of the brake command and lasts
// in one interval until the metric stops judging, at 0.5 m/s (the lock criterion needs v > 0.5
// m/s), i.e. until standstill; the truck stops.
TEST(Braking, HugeBrakeTorqueLockOnsetAndDurationMetrics) {
  Scenario s = paper_scenario();
  s.record = true;
  s.sample_every = 1;
  BrakingManeuver m;
  m.front_brake_torque_Nm = m.rear_brake_torque_Nm = 1e6;
  const RunResult r = run(s, m);
  ASSERT_EQ(r.status, "ok");
  ASSERT_TRUE(r.braking.stopped);
  const auto& t = r.series.column("t_s");
  const auto& v = r.series.column("speed_m_s");
  double t_half = -1;  // first sample at or below 0.5 m/s
  for (size_t k = 0; k < v.size() && t_half < 0; ++k)
    if (v[k] <= 0.5) t_half = t[k];
  ASSERT_GT(t_half, 0.0);
  for (int i = 0; i < kWheels; ++i) {
    const WheelLock& L = r.braking.lock[i];
    EXPECT_TRUE(L.locked) << "wheel " << i;
    EXPECT_GE(L.onset_s, 0.0) << "wheel " << i;
    EXPECT_LT(L.onset_s, 0.1) << "wheel " << i;
    // one interval from the onset to the 0.5 m/s sample (two steps of bookkeeping slack)
    EXPECT_NEAR(L.onset_s + L.locked_s, t_half, 2 * s.dt_s) << "wheel " << i;
    EXPECT_LT(r.braking.stopping_time_s - (L.onset_s + L.locked_s), 0.2) << "wheel " << i;
  }
}

// Road friction (similarity method): halving `road_friction_scale` halves the locked-wheel
// sliding deceleration. 1e6 N m on every wheel; mean deceleration while sliding between 16 and
// 2 m/s. With load-independent friction (mu_x_load = mu_y_load = 0) the ratio is 0.5 within 1 %
// (drag is ~0.4 % of the sliding deceleration at scale 1 and ~0.8 % at 0.5). With the file's
// load-dependent friction the ratio is not exactly 0.5 (the smaller load transfer at the lower
// deceleration leaves more load on the twin rear tyres, whose friction at half the per-tyre load is
// higher: ~0.53), so there the check is that the deceleration is the scale times the
// load-weighted sliding friction at the actual wheel loads, times g (1 %), at both scales.
TEST(Braking, HalvingRoadFrictionHalvesTheSlidingDeceleration) {
  struct Out {
    double a, a_pred;
  };
  auto sliding_decel = [](double scale, bool load_independent) {
    Scenario s = paper_scenario();
    s.truck.road_friction_scale = scale;
    if (load_independent)
      for (TyreParams* t : {&s.truck.front.tyre, &s.truck.rear.tyre})
        t->mu_x_load = t->mu_y_load = 0.0;
    const TruckParams& p = s.truck;
    Truck tr(p, s.rigid_cargo, 20.0);
    double n = 0, sum = 0, sum_pred = 0;
    while (tr.time() < 12.0 && tr.forward_speed() > 1.0) {
      set_brakes(tr, 1e6, 1e6);
      tr.step(s.dt_s);
      EXPECT_TRUE(tr.finite());
      const double v = tr.forward_speed();
      if (v < 16.0 && v > 2.0) {
        double mu_fz = 0, fz = 0;
        for (int i = 0; i < kWheels; ++i) {
          const auto& w = tr.wheels()[i];
          EXPECT_EQ(w.omega, 0.0);
          const TyreParams& ty = i < 2 ? p.front.tyre : p.rear.tyre;
          mu_fz += sliding_friction_x(ty, w.Fz / ty.tyres_per_wheel) * w.Fz;
          fz += w.Fz;
        }
        sum_pred += scale * mu_fz / fz * kStandardGravity;
        sum += -tr.longitudinal_accel();
        n += 1;
      }
    }
    EXPECT_GT(n, 100);
    return Out{sum / n, sum_pred / n};
  };
  const Out c1 = sliding_decel(1.0, true), c05 = sliding_decel(0.5, true);
  EXPECT_GT(c1.a, 4.0);
  EXPECT_NEAR(c05.a / c1.a, 0.5, 0.01 * 0.5) << "a(1) = " << c1.a << ", a(0.5) = " << c05.a;
  for (double scale : {1.0, 0.5}) {
    const Out o = sliding_decel(scale, false);
    EXPECT_NEAR(o.a, o.a_pred, 0.01 * o.a_pred) << "scale " << scale;
  }
}

// Twin rear tyres (tyres_per_wheel = 2) are two identical tyres sharing the station's spin and
// slip: with load-independent tyre data (zero load sensitivities) the station must behave exactly
// like one tyre of twice the nominal load, vertical stiffness and damping, contact damping and
// spin inertia. Load case 3 on both: wheel loads, forces and speeds agree to 1e-6 at every step.
// With the file's load-dependent data the twin station's static deflection is Fz / (2 c_z).
TEST(Braking, TwinRearTyresActAsOneTyreOfDoubledData) {
  Scenario s = paper_scenario();
  TyreParams& ty = s.truck.rear.tyre;
  ASSERT_EQ(ty.tyres_per_wheel, 2);
  {
    const Truck tr(s.truck, s.rigid_cargo, 0.0);
    // axle centre height = R0 - Fz / (2 c_z): the wheel centre's z at rest
    Truck rest(s.truck, s.rigid_cargo, 0.0);
    rest.step(s.dt_s);
    const double Fz = tr.static_wheel_loads()[2];
    EXPECT_NEAR(rest.wheels()[2].centre_W.z(),
                ty.unloaded_radius_m - Fz / (2 * ty.vertical_stiffness_N_per_m), 1e-5);
  }
  for (TyreParams* t : {&s.truck.front.tyre, &ty})
    t->mu_x_load = t->kx_load = t->mu_y_load = t->ky_load = 0.0;
  Scenario single = s;
  TyreParams& t1 = single.truck.rear.tyre;
  t1.tyres_per_wheel = 1;
  t1.nominal_load_N *= 2;
  t1.vertical_stiffness_N_per_m *= 2;
  t1.vertical_damping_Ns_per_m *= 2;
  t1.contact_damping_x_Ns_per_m *= 2;
  t1.contact_damping_y_Ns_per_m *= 2;
  t1.spin_inertia_kg_m2 *= 2;
  Truck a(s.truck, s.rigid_cargo, 20.0), b(single.truck, single.rigid_cargo, 20.0);
  double max_dF = 0, max_dw = 0;
  while (a.time() < 4.0) {
    const double ramp = std::min(1.0, a.time() / s.truck.brake_build_up_s);
    set_brakes(a, ramp * 16000, ramp * 8000);
    set_brakes(b, ramp * 16000, ramp * 8000);
    a.step(s.dt_s);
    b.step(s.dt_s);
    for (int i = 0; i < kWheels; ++i) {
      const auto &wa = a.wheels()[i], &wb = b.wheels()[i];
      max_dF = std::max(
          {max_dF, std::abs(wa.Fz - wb.Fz), std::abs(wa.Fx - wb.Fx), std::abs(wa.Fy - wb.Fy)});
      max_dw = std::max(max_dw, std::abs(wa.omega - wb.omega));
    }
  }
  EXPECT_LT(max_dF, 1e-6 * 20000);
  EXPECT_LT(max_dw, 1e-6 * 40);
  EXPECT_NEAR(a.forward_speed(), b.forward_speed(), 1e-6);
}

// The co-simulation's way in: a ManeuverSession for load case 2 stepped at the DEM step (1e-4 s)
// with the cargo outside the truck (CargoKind::None, resting load as static_extra) and its wrench
// fed back each step gives the standalone lumped-rigid run's metrics: stopping distance and
// MFDD within 0.5 %, the same lock verdicts; its time series records the cargo wrench it was given.
TEST(Braking, SessionSteppedWithAnExternalCargoWrenchMatchesTheStandaloneRun) {
  Scenario lumped = paper_scenario();
  BrakingManeuver m;
  m.front_brake_torque_Nm = 13000;
  m.rear_brake_torque_Nm = 6500;
  const RunResult ref = run(lumped, m);

  Scenario outside = paper_scenario();
  outside.cargo = CargoKind::None;
  outside.dt_s = 1e-4;
  outside.record = true;
  outside.sample_every = 100;
  ManeuverSession session(outside, m, lumped.rigid_cargo);
  cargo::RigidCargo load(lumped.rigid_cargo);
  Wrench w = cargo::RigidCargo::inertial_wrench(lumped.rigid_cargo, session.tank_kinematics());
  while (session.step(outside.dt_s, w)) {
    load.step(session.tank_kinematics(), outside.dt_s);
    w = load.last_total_wrench();
  }
  const RunResult r = session.result();
  ASSERT_EQ(r.status, "ok");
  EXPECT_NEAR(r.braking.stopping_distance_m, ref.braking.stopping_distance_m,
              0.005 * ref.braking.stopping_distance_m);
  EXPECT_NEAR(r.braking.mfdd_m_s2, ref.braking.mfdd_m_s2, 0.005 * ref.braking.mfdd_m_s2);
  for (int i = 0; i < kWheels; ++i) EXPECT_EQ(r.braking.lock[i].locked, ref.braking.lock[i].locked);
  // Over the steady part (1.5-3 s) the recorded wrench, turned into the road frame with the
  // pitch, pushes forward with the load's mass times the deceleration (2 %).
  const auto& t = r.series.column("t_s");
  const auto& fx = r.series.column("cargo_Fx_N");
  const auto& fz = r.series.column("cargo_Fz_N");
  const auto& pitch = r.series.column("pitch_rad");
  const auto& ax = r.series.column("ax_m_s2");
  double n = 0, push = 0, ma = 0;
  for (size_t k = 0; k < t.size(); ++k)
    if (t[k] > 1.5 && t[k] < 3.0) {
      push += std::cos(pitch[k]) * fx[k] + std::sin(pitch[k]) * fz[k];
      ma += -lumped.rigid_cargo.mass_kg * ax[k];
      n += 1;
    }
  ASSERT_GT(n, 10);
  EXPECT_NEAR(push / n, ma / n, 0.02 * ma / n);
}

// The truck runs with the TMeasy tyre as well: load case 1 brakes without lock at the same MFDD
// as with the similarity tyre (brake-torque limited: 1 %), the huge torque locks and slides.
TEST(Braking, TMeasyTyreGivesTheSameBrakeLimitedDeceleration) {
  Scenario sim = paper_scenario(), tm = paper_scenario();
  tm.truck.front.tyre.model = tm.truck.rear.tyre.model = TyreModel::TMeasy;
  BrakingManeuver m;
  const RunResult a = run(sim, m), b = run(tm, m);
  ASSERT_EQ(b.status, "ok");
  EXPECT_NEAR(b.braking.mfdd_m_s2, a.braking.mfdd_m_s2, 0.01 * a.braking.mfdd_m_s2);
  for (const auto& L : b.braking.lock) EXPECT_FALSE(L.locked);
  m.front_brake_torque_Nm = m.rear_brake_torque_Nm = 1e6;
  const RunResult c = run(tm, m);
  ASSERT_TRUE(c.braking.stopped);
  for (const auto& L : c.braking.lock) EXPECT_TRUE(L.locked);
}

// A step above the stability limit is refused with a message naming the limit; the paper
// truck's limit (~9 ms with a factor-2 margin on its ~110 rad/s stiffest mode) leaves room for
// the truck's own 1 ms step.
TEST(Braking, StepAboveTheStabilityLimitIsRefused) {
  Scenario s = paper_scenario();
  const Truck tr(s.truck, s.rigid_cargo, 20.0);
  EXPECT_GT(tr.step_limit_s(), 5e-3);
  EXPECT_LT(tr.step_limit_s(), 2e-2);
  s.dt_s = 0.05;
  try {
    run(s, BrakingManeuver{});
    FAIL() << "dt = 0.05 s accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("stability limit"), std::string::npos) << e.what();
  }
}

// Not a check: prints the rigid-cargo numbers quoted in studies/vehicles/README.md (rear- and
// front-lock thresholds by bisection on the lock metric, the load-case 1-3 table, the
// sensitivity variants). Run with --gtest_also_run_disabled_tests --gtest_filter=*Study*.
TEST(Braking, DISABLED_StudyPaperLoadCasesWithRigidCargo) {
  auto locks = [](const Scenario& s, double Tf, double Tr, bool rear) {
    BrakingManeuver m;
    m.front_brake_torque_Nm = Tf;
    m.rear_brake_torque_Nm = Tr;
    const RunResult r = run(s, m);
    return rear ? (r.braking.lock[2].locked || r.braking.lock[3].locked)
                : (r.braking.lock[0].locked || r.braking.lock[1].locked);
  };
  auto threshold = [&](const Scenario& s, double other, bool rear) {
    double lo = 1000, hi = 40000;
    if (!(rear ? locks(s, other, hi, true) : locks(s, hi, other, false))) return -1.0;
    while (hi - lo > 1.0) {
      const double mid = 0.5 * (lo + hi);
      (rear ? locks(s, other, mid, true) : locks(s, mid, other, false)) ? hi = mid : lo = mid;
    }
    return 0.5 * (lo + hi);
  };
  const Scenario base = paper_scenario();
  Scenario qs = base;
  qs.truck.brake_build_up_s = 5.0;
  std::printf(
      "rear-lock threshold (front 16000): quasi-static (build-up 5 s) %.0f N m, "
      "build-up 0.4 s %.0f N m\n",
      threshold(qs, 16000, true), threshold(base, 16000, true));
  std::printf("front-lock threshold (rear 8000): quasi-static %.0f N m, build-up 0.4 s %.0f N m\n",
              threshold(qs, 8000, false), threshold(base, 8000, false));
  const std::pair<double, double> lc[] = {{10000, 5000}, {13000, 6500}, {16000, 8000}};
  for (int k = 0; k < 3; ++k) {
    BrakingManeuver m;
    m.front_brake_torque_Nm = lc[k].first;
    m.rear_brake_torque_Nm = lc[k].second;
    const RunResult r = run(base, m);
    const auto& b = r.braking;
    std::printf(
        "LC%d: stopped %d dist %.2f m time %.2f s mfdd %.3f peak %.3f m/s2 pitch %.2f deg "
        "minFz %.1f %.1f %.1f %.1f kN lock",
        k + 1, b.stopped, b.stopping_distance_m, b.stopping_time_s, b.mfdd_m_s2, b.peak_decel_m_s2,
        b.peak_pitch_rad * 180 / kPi, b.min_Fz_N[0] / 1e3, b.min_Fz_N[1] / 1e3, b.min_Fz_N[2] / 1e3,
        b.min_Fz_N[3] / 1e3);
    for (const auto& L : b.lock) std::printf(" [%d %.2f %.2f]", L.locked, L.onset_s, L.locked_s);
    std::printf("\n");
  }
  struct Variant {
    const char* name;
    std::function<void(TruckParams&)> f;
  };
  const Variant variants[] = {
      {"as chosen (build-up 0.4 s)", [](TruckParams&) {}},
      {"build-up 0.6 s", [](TruckParams& p) { p.brake_build_up_s = 0.6; }},
      {"build-up 1.0 s", [](TruckParams& p) { p.brake_build_up_s = 1.0; }},
      {"dampers x 1.5",
       [](TruckParams& p) { p.front.damping_Ns_per_m *= 1.5, p.rear.damping_Ns_per_m *= 1.5; }},
      {"springs x 1.5",
       [](TruckParams& p) {
         p.front.spring_stiffness_N_per_m *= 1.5, p.rear.spring_stiffness_N_per_m *= 1.5;
       }},
      {"build-up 5 s (quasi-static)", [](TruckParams& p) { p.brake_build_up_s = 5.0; }},
      {"single rear tyres (previous file)",
       [](TruckParams& p) { p.rear.tyre.tyres_per_wheel = 1; }},
      {"TMeasy tyre",
       [](TruckParams& p) { p.front.tyre.model = p.rear.tyre.model = TyreModel::TMeasy; }}};
  for (const auto& v : variants) {
    Scenario s = base;
    v.f(s.truck);
    BrakingManeuver m;
    m.front_brake_torque_Nm = 16000;
    m.rear_brake_torque_Nm = 8000;
    const RunResult r = run(s, m);
    std::printf(
        "%-36s LC3 rear lock %d onset %.2f minFz_rear %.1f kN  threshold %.0f N m\n", v.name,
        r.braking.lock[2].locked || r.braking.lock[3].locked, r.braking.lock[2].onset_s,
        std::min(r.braking.min_Fz_N[2], r.braking.min_Fz_N[3]) / 1e3, threshold(s, 16000, true));
  }
}
