// Full braking with the paper truck (studies/vehicles/paper_truck.json): steady deceleration and
// load transfer against the quasi-static balance, the rear-lock threshold, locking at 1e6 N m,
// rigid cargo of zero mass against the empty truck, the cargo-wrench path, step convergence.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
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
// lock) matches mu_x(Fz) Fz R of one rear wheel, with Fz = (rear static load - m a h / L) / 2 at
// the deceleration of that moment and R its loaded radius: within 5 %.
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
  const double T_pred = peak_friction_x(p.rear.tyre, Fz) * Fz * R_at_peak;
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

// Braking metrics of a run: MFDD follows its ECE R13 definition from the recorded speeds, and
// the paper's load cases order as expected (more torque: shorter stop, larger deceleration).
TEST(Braking, MetricsOfThePaperLoadCasesAreConsistent) {
  const Scenario s = paper_scenario();
  double prev_dist = 1e9, prev_mfdd = 0;
  for (auto [Tf, Tr] : {std::pair{10000.0, 5000.0}, {13000.0, 6500.0}}) {
    BrakingManeuver m;
    m.front_brake_torque_Nm = Tf;
    m.rear_brake_torque_Nm = Tr;
    const RunResult r = run(s, m);
    ASSERT_TRUE(r.braking.stopped);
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
