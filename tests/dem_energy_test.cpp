// The DEM's energy ledger (dem.hpp EnergyLedger) against analytic losses and the balance:
//   kinetic + elastic - (at the start) = gravity_work + frame_work - damping - friction + residual.
// Each tolerance is stated with its reason.
#include <gtest/gtest.h>

#include <cmath>

#include "dem/dem.hpp"

using namespace silodyn;
using namespace silodyn::dem;

namespace {

Tank floor_tank() {
  Tank t;
  t.name = "floor";
  WallElement floor;
  floor.kind = WallKind::Plane;
  floor.origin = Vec3::Zero();
  floor.n = Vec3::UnitZ();
  t.elements.push_back(floor);
  t.wall_names = {"floor"};
  t.lo = Vec3(-3, -2, 0);
  t.hi = Vec3(3, 2, 2);
  return t;
}

Bed one_sphere(const Vec3& c, double r, double density) {
  Bed b;
  b.x = {c.x()}, b.y = {c.y()}, b.z = {c.z()};
  b.radius = {r};
  b.material = {0};
  b.densities = {density};
  return b;
}

double sphere_mass(double r, double rho) { return rho * 4.0 / 3.0 * kPi * r * r * r; }

// The balance's left side minus its right side, recomputed from the ledger's terms: must equal
// the ledger's own residual (it is the definition), checked so a renamed term cannot drift.
double balance(const EnergyLedger& e, double e0) {
  return e.kinetic + e.elastic - e0 - e.gravity_work - e.frame_work + e.damping + e.friction;
}

}  // namespace

// A sphere put down sliding (v0, no spin) on a floor with friction mu slides until it rolls at
// 5/7 v0: friction takes m v0^2 / 7 exactly (translation 1/2 m v0^2 -> 1/2 m (5/7 v0)^2 plus
// spin 1/5 m (5/7 v0)^2). Resting on the floor, the normal dashpot takes next to nothing. No
// tangential dashpot: sliding, the model's spring holds -(F_t + c_t v_t) / k_t, and with
// c_t v_t far above the cap that stored "elastic" energy would come back as friction later.
TEST(DemEnergy, FrictionTakesOneSeventhOfMV0SquaredFromASlidingSphere) {
  const double r = 0.05, rho = 2500, m = sphere_mass(r, rho), v0 = 2.0;
  ContactLaw law;
  law.k_n = law.k_t = 1e6;
  law.c_n = 2 * 0.3 * std::sqrt(law.k_n * m);
  law.c_t = 0.0;
  law.mu = law.mu_wall = 0.3;
  DemSettings st;
  st.dt = 1e-5;
  const double delta = m * kStandardGravity / law.k_n;
  DemSystem sys(floor_tank(), law, st, one_sphere(Vec3(-2.5, 0, r - delta), r, rho));
  sys.set_velocity(0, Vec3(v0, 0, 0));
  const FrameKinematics f;
  // Sliding ends at t = 2 v0 / (7 mu g) = 0.19 s; run 0.4 s.
  StepOutput o = sys.step(f);
  // The start: the sphere's kinetic energy and the springs after the first step.
  const double e0 = o.energy.kinetic + o.energy.elastic;
  EXPECT_NEAR(o.energy.kinetic, 0.5 * m * v0 * v0, 1e-3 * m * v0 * v0);
  for (int s = 1; s < 40000; ++s) o = sys.step(f);
  const double v_end = sys.velocity(0).x();
  EXPECT_NEAR(v_end, 5.0 / 7.0 * v0, 5e-3 * v0);  // it does roll (lever arm r - delta)
  const EnergyLedger& e = o.energy;
  const double expected = m * v0 * v0 / 7.0;
  // 1 %: the lever arm r - delta (delta / r = 1e-4) and the first-order integration of the loss.
  EXPECT_NEAR(e.friction, expected, 0.01 * expected);
  EXPECT_LT(e.damping, 1e-3 * expected);  // the normal dashpot of a resting contact
  EXPECT_NEAR(e.gravity_work, 0.0, 1e-3 * expected);  // no vertical motion
  EXPECT_EQ(e.frame_work, 0.0);                       // the frame does not move
  EXPECT_NEAR(e.residual, balance(e, e0), 1e-12);
  EXPECT_LT(std::abs(e.residual), 0.01 * expected);
}

// A sphere dropped from h bounces and comes to rest: the dashpots took the potential energy
// m g h (the floor's spring keeps m g delta / 2 of it, the spring's static energy).
TEST(DemEnergy, DampingTakesThePotentialEnergyOfABouncingSphere) {
  const double r = 0.05, rho = 2500, m = sphere_mass(r, rho), h = 0.2;
  ContactLaw law;
  law.k_n = law.k_t = 1e5;
  law.c_n = law.c_t = 2 * 0.2 * std::sqrt(law.k_n * m);  // restitution about 0.5
  law.mu = law.mu_wall = 0.0;
  DemSettings st;
  st.dt = 2e-5;
  DemSystem sys(floor_tank(), law, st, one_sphere(Vec3(0, 0, r + h), r, rho));
  StepOutput o;
  for (int s = 0; s < 100000; ++s) o = sys.step(FrameKinematics{});  // 2 s
  const EnergyLedger& e = o.energy;
  const double mgh = m * kStandardGravity * h;
  ASSERT_LT(e.kinetic, 1e-6 * mgh);  // at rest
  const double delta = m * kStandardGravity / law.k_n;
  EXPECT_NEAR(e.gravity_work, m * kStandardGravity * (h + delta), 1e-4 * mgh);
  // 1 %: the dashpot works on the half-step velocity (first order in dt: omega dt = 0.014).
  EXPECT_NEAR(e.damping, mgh + 0.5 * m * kStandardGravity * delta, 0.01 * mgh);
  EXPECT_EQ(e.friction, 0.0);  // frictionless
  EXPECT_LT(std::abs(e.residual), 0.01 * mgh);
}

namespace {
// A bed of 150 spheres in a box under a frame that brakes at 0.5 g and rolls at 0.5 rad/s^2
// (gravity, frame work, damping and friction all at work); returns the largest |residual|
// relative to the dissipated energy over 0.4 s.
struct SloshRun {
  double worst_relative_residual = 0;
  EnergyLedger end;
};
SloshRun slosh(double dt, const Bed& bed, const Tank& tank, const ContactLaw& law) {
  DemSettings st;
  st.dt = dt;
  DemSystem sys(tank, law, st, bed);
  FrameKinematics f;
  f.accel_origin = Vec3(-0.5 * kStandardGravity, 0, 0);
  SloshRun out;
  const long steps = std::lround(0.4 / dt);
  for (long s = 0; s < steps; ++s) {
    f.alpha = Vec3(0.5, 0, 0);
    f.omega = Vec3(0.5 * s * dt, 0, 0);
    const StepOutput o = sys.step(f);
    out.end = o.energy;
    const double lost = o.energy.damping + o.energy.friction;
    if (s > steps / 4) out.worst_relative_residual = std::max(out.worst_relative_residual, std::abs(o.energy.residual) / lost);
  }
  return out;
}
}  // namespace

// The balance holds for a sloshing bed to a residual that is a small part of what was
// dissipated, and the residual shrinks when dt is halved (first order: the dashpots and the
// friction act on the half-step velocity).
TEST(DemEnergy, ASloshingBedBalancesItsEnergyAndTheResidualShrinksWithDt) {
  const Tank tank = make_box_tank(0.8, 0.5, 0.6, 1);
  ContactLaw law;  // the paper's spring, more damping so the run dissipates clearly
  law.c_n = law.c_t = 5.0;
  FillSpec fill;
  fill.count = 150;
  fill.radius_m = 0.04;
  fill.radius_spread = 0.1;
  fill.seed = 5;
  DemSystem settling(tank, law, DemSettings{}, fill_tank(tank, fill));
  settle(settling, SettleSpec{});
  const Bed bed = settling.bed();
  const SloshRun coarse = slosh(1e-4, bed, tank, law), fine = slosh(5e-5, bed, tank, law);
  const double lost = coarse.end.damping + coarse.end.friction;
  ASSERT_GT(coarse.end.frame_work, 1.0);  // the frame drove the bed (J)
  ASSERT_GT(coarse.end.friction, 0.1 * lost);
  ASSERT_GT(coarse.end.damping, 0.02 * lost);
  // 5 % at dt = 1e-4 s (measured 0.89 %, 0.43 % at 5e-5 s); halving dt at least 1.5x smaller (first order: 2x,
  // chaos between the two runs blurs it).
  EXPECT_LT(coarse.worst_relative_residual, 0.05);
  EXPECT_LT(fine.worst_relative_residual, coarse.worst_relative_residual / 1.5)
      << coarse.worst_relative_residual << " -> " << fine.worst_relative_residual;
}
