// DEM physics validation against analytic results and conservation laws, plus determinism and
// guards. Each tolerance is stated with its reason.
#include <gtest/gtest.h>
#include <tbb/global_control.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <chrono>
#include <thread>
#include <stdexcept>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <future>
#include <limits>
#include <memory>
#include <random>
#include <utility>
#include <vector>

#include "dem/contact.hpp"
#include "dem/contact_batch.hpp"
#include "dem/crew.hpp"
#include "dem/dem.hpp"

using namespace silodyn;
using namespace silodyn::dem;

namespace {

// A tank that is only the floor z = 0 (and a grid box for the neighbour search).
Tank floor_tank(const Vec3& down_normal_up = Vec3::UnitZ()) {
  Tank t;
  t.name = "floor";
  WallElement floor;
  floor.kind = WallKind::Plane;
  floor.origin = Vec3::Zero();
  floor.n = down_normal_up.normalized();
  t.elements.push_back(floor);
  t.wall_names = {"floor"};
  t.lo = Vec3(-2, -2, 0);
  t.hi = Vec3(2, 2, 2);
  return t;
}

Tank empty_space() {
  Tank t;
  t.name = "space";
  t.lo = Vec3(-3, -3, -3);
  t.hi = Vec3(3, 3, 3);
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

FrameKinematics no_gravity() {
  FrameKinematics f;
  f.gravity = Vec3::Zero();
  return f;
}

// Steps a sphere flying at the floor until it leaves again; returns when the floor started and
// stopped pushing (-1 when it never did within max_steps).
std::pair<double, double> impact_times(DemSystem& sys, int max_steps) {
  double t_start = -1;
  for (int s = 0; s < max_steps; ++s) {
    const StepOutput out = sys.step(no_gravity());
    const bool pushing = out.wall_wrench.force.z() < 0.0;
    if (pushing && t_start < 0) t_start = out.time;
    if (!pushing && t_start >= 0) return {t_start, out.time};
  }
  return {t_start, -1.0};
}

}  // namespace

// --- single contacts -------------------------------------------------------------------

// Linear spring-dashpot without tension: the contact ends when k delta + c delta' = 0, i.e. at
// tan(w_d t) = -2 z sqrt(1 - z^2) / (1 - 2 z^2); e = |delta'(t_end)| / v0. (The classic
// e = exp(-pi z / sqrt(1 - z^2)) assumes the contact lasts until delta = 0 with tension.)
TEST(DemContact, SphereOnPlaneRestitutionAndDurationMatchAnalytic) {
  const double r = 0.05, rho = 2500, m = sphere_mass(r, rho), v0 = 1.0;
  for (double zeta : {0.0015, 0.05, 0.2}) {
    ContactLaw law;
    law.k_n = 1.12e5;
    law.c_n = 2.0 * zeta * std::sqrt(law.k_n * m);
    law.mu = law.mu_wall = 0.0;
    DemSettings st;
    st.dt = 1e-6;
    DemSystem sys(floor_tank(), law, st, one_sphere(Vec3(0, 0, r + 1e-3), r, rho));
    sys.set_velocity(0, Vec3(0, 0, -v0));
    const auto [t_start, t_end] = impact_times(sys, 200000);
    ASSERT_GT(t_end, 0.0) << "sphere never left the plane";
    for (int s = 0; s < 10; ++s) sys.step(no_gravity());  // free flight: velocity constant
    const double e = sys.velocity(0).z() / v0;
    const double w0 = std::sqrt(law.k_n / m), wd = w0 * std::sqrt(1 - zeta * zeta);
    const double tc = (kPi - std::atan(2 * zeta * std::sqrt(1 - zeta * zeta) / (1 - 2 * zeta * zeta))) / wd;
    const double e_exact = std::exp(-zeta * w0 * tc) *
                           std::abs(std::cos(wd * tc) - zeta * w0 / wd * std::sin(wd * tc));
    // 1 % as the issue asks; dt = t_c / 10^4 makes the discretisation error ~1e-4.
    EXPECT_NEAR(e, e_exact, 0.01 * e_exact) << "zeta " << zeta;
    EXPECT_NEAR(t_end - t_start, tc, 0.01 * tc) << "zeta " << zeta;
  }
}

// Hertz: contact time t_c = 2.87 (m*^2 / (R* E*^2 v))^(1/5) for an elastic impact; with
// LIGGGHTS' damping the restitution comes out near the requested value.
TEST(DemContact, HertzImpactDurationMatchesHertzTheory) {
  const double r = 0.01, rho = 2500, m = sphere_mass(r, rho), v0 = 0.5;
  ContactLaw law;
  law.model = NormalModel::Hertz;
  law.youngs_modulus = 1e7;
  law.poisson_ratio = 0.3;
  law.restitution = 0.999;
  law.mu = law.mu_wall = 0.0;
  DemSettings st;
  st.dt = 1e-7;
  DemSystem sys(floor_tank(), law, st, one_sphere(Vec3(0, 0, r + 1e-5), r, rho));
  sys.set_velocity(0, Vec3(0, 0, -v0));
  const auto [t_start, t_end] = impact_times(sys, 2000000);
  ASSERT_GT(t_end, 0.0);
  const double e_star = law.youngs_modulus / (2 * (1 - 0.09));
  const double tc = 2.87 * std::pow(m * m / (r * e_star * e_star * v0), 0.2);
  // 2.87 is itself a rounded constant (2.868...): 1 %.
  EXPECT_NEAR(t_end - t_start, tc, 0.01 * tc);
  const double e = sys.velocity(0).z() / v0;
  EXPECT_NEAR(e, 0.999, 0.005);
}

// Sphere on an incline (gravity tilted by theta in the frame): rolls without slipping with
// a = 5/7 g sin(theta) when tan(theta) < 7/2 mu; slides with a = g (sin - mu cos) above.
TEST(DemContact, SphereOnInclineRollsBelowAndSlidesAboveFrictionLimit) {
  const double r = 0.05, rho = 2500, m = sphere_mass(r, rho), mu = 0.5;
  for (double theta_deg : {20.0, 70.0}) {
    const double th = theta_deg * kPi / 180.0;
    ContactLaw law;
    law.k_n = law.k_t = 1.12e5;
    law.c_n = law.c_t = 2 * 0.3 * std::sqrt(law.k_n * m);  // damp the contact's own ringing
    law.mu = law.mu_wall = mu;
    DemSettings st;
    st.dt = 2e-5;
    const double delta_static = m * kStandardGravity * std::cos(th) / law.k_n;
    DemSystem sys(floor_tank(), law, st, one_sphere(Vec3(-1.5, 0, r - delta_static), r, rho));
    FrameKinematics f;
    f.gravity = kStandardGravity * Vec3(std::sin(th), 0, -std::cos(th));
    double v1 = 0, t1 = 0.1, t2 = 0.4;
    for (int s = 0; s < int(t2 / st.dt); ++s) {
      sys.step(f);
      if (s == int(t1 / st.dt) - 1) v1 = sys.velocity(0).x();
    }
    const double a = (sys.velocity(0).x() - v1) / (t2 - t1);
    const bool rolls = std::tan(th) < 3.5 * mu;
    const double expected = rolls ? 5.0 / 7.0 * kStandardGravity * std::sin(th)
                                  : kStandardGravity * (std::sin(th) - mu * std::cos(th));
    // 1 %: the lever arm r - delta (delta/r ~ 2e-3) and the spring's ripple are well below.
    EXPECT_NEAR(a, expected, 0.01 * expected) << theta_deg << " deg";
    // slip at the contact point; the lever arm is r - delta
    const double slip = sys.velocity(0).x() - sys.spin(0).y() * (r - delta_static);
    if (rolls) EXPECT_LT(std::abs(slip), 1e-3 * std::abs(sys.velocity(0).x()));
    else EXPECT_GT(slip, 0.1 * sys.velocity(0).x());
  }
}

// Contact history (tangential spring and rolling spring) must survive neighbour-list
// rebuilds: a sphere held on a 20 deg incline by static friction and rolling resistance stays
// put even when the lists are rebuilt every step (skin 0).
TEST(DemContact, HistorySurvivesNeighbourRebuilds) {
  const double r = 0.05, rho = 2500, m = sphere_mass(r, rho), th = 20 * kPi / 180;
  ContactLaw law;
  law.c_n = law.c_t = 2 * 0.3 * std::sqrt(law.k_n * m);
  law.mu = law.mu_wall = 0.5;
  law.rolling_mu = 0.6;  // > tan(20 deg) = 0.36: no rolling
  DemSettings st;
  st.skin_fraction = 0.0;
  const double delta_static = m * kStandardGravity * std::cos(th) / law.k_n;
  DemSystem sys(floor_tank(), law, st, one_sphere(Vec3(0, 0, r - delta_static), r, rho));
  FrameKinematics f;
  f.gravity = kStandardGravity * Vec3(std::sin(th), 0, -std::cos(th));
  for (int s = 0; s < 10000; ++s) sys.step(f);
  EXPECT_GT(sys.neighbor_rebuilds(), 9000u);
  // Static tangential spring deflection f / k_t = m g sin / k_t ~ 4e-5 m; without history the
  // sphere slides ~ 0.5 g sin t^2 = 1.7 m in 1 s.
  EXPECT_LT(std::abs(sys.position(0).x()), 5e-4);
}

// --- conservation ----------------------------------------------------------------------

namespace {
Tank closed_box(double half) {
  Tank t;
  t.name = "cube";
  const Vec3 normals[6] = {Vec3::UnitX(), -Vec3::UnitX(), Vec3::UnitY(), -Vec3::UnitY(),
                           Vec3::UnitZ(), -Vec3::UnitZ()};
  for (const Vec3& n : normals) {
    WallElement w;
    w.kind = WallKind::Plane;
    w.n = n;
    w.origin = -half * n;
    t.elements.push_back(w);
    t.wall_names.push_back("side");
  }
  t.lo = Vec3::Constant(-half);
  t.hi = Vec3::Constant(half);
  t.interior_volume = std::pow(2 * half, 3);
  return t;
}

// Largest |E(t) - E(0)| / E(0) with E = KE + elastic + M g (cog_z - floor), over `steps` steps.
// Spheres bounce vertically on the floor (and, in one column, on each other) without lateral
// motion: regular, not chaotic, so runs at different dt stay comparable. `shift` lifts the
// spheres of row i by (i + 1) shift.
double energy_drift(double dt, int steps, double shift,
                    ContactPrecision precision = ContactPrecision::Double) {
  const Tank tank = closed_box(0.3);
  Bed bed;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      bed.x.push_back(-0.2 + 0.2 * i);
      bed.y.push_back(-0.2 + 0.2 * j);
      bed.z.push_back(-0.2 + 0.05 * (3 * i + j) / 8.0 + shift * (i + 1));
      bed.radius.push_back(0.05);
      bed.material.push_back(0);
    }
  // a second sphere above the centre one
  bed.x.push_back(0.0), bed.y.push_back(0.0), bed.z.push_back(0.05);
  bed.radius.push_back(0.05), bed.material.push_back(0);
  bed.densities = {2500};
  ContactLaw law;
  law.k_n = 1e6;  // stiff enough that overlaps stay small at these speeds
  law.c_n = law.c_t = 0.0;
  law.mu = law.mu_wall = 0.0;
  DemSettings st;
  st.dt = dt;
  st.contact_precision = precision;
  DemSystem sys(tank, law, st, bed);
  const FrameKinematics f;
  const double M = sys.total_mass();
  double e0 = 0, worst = 0;
  for (int s = 0; s < steps; ++s) {
    const StepOutput o = sys.step(f);
    // potential energy measured from the floor (z = -0.3)
    const double e = o.kinetic_energy + o.elastic_energy - M * f.gravity.dot(o.cog + Vec3(0, 0, 0.3));
    if (s == 0) e0 = e;
    worst = std::max(worst, std::abs(e - e0));
  }
  return worst / std::abs(e0);
}
}  // namespace

// Velocity Verlet is second order: without damping and friction the energy error stays
// bounded (no drift) and shrinks as dt^2. The error at one dt also depends on where the steps
// fall relative to contact onsets (measured ratios per halving: 3.2, 4.7, 4.3), so the order
// is taken over an 8x refinement: dt = 1e-4 s vs 1.25e-5 s. Even so one start gives an order
// anywhere between 1.7 and 2.4 (measured for six starts 1 mm apart, with double and with
// fixed-point force sums alike; a change in the last bits moves it as much), so the order is
// the mean over six starts (row i lifted by (i + 1) x 0, 1, .. 5 mm): 2.04 (double sums 2.10).
TEST(DemConservation, EnergyIsConservedToSecondOrderWithoutDissipation) {
  double log_ratio = 0.0, worst = 0.0;
  const double shifts[] = {0.0, 1e-3, 2e-3, 3e-3, 4e-3, 5e-3};
  for (double shift : shifts) {
    const double drift = energy_drift(1e-4, 100000, shift);          // 10 s
    const double drift_fine = energy_drift(1.25e-5, 800000, shift);  // the same 10 s
    log_ratio += std::log2(drift / drift_fine);
    // each start's own order, the spread the comment above quotes
    std::fprintf(stderr, "[start +%g m: drift %.3g -> %.3g, order %.2f]\n", shift, drift, drift_fine,
                 std::log2(drift / drift_fine) / 3.0);
    worst = std::max(worst, drift);
  }
  // Bound: (omega dt)^2 ~ (1240 * 1e-4)^2 = 1.5e-2 of the contact energy, itself a part of E.
  EXPECT_LT(worst, 5e-3);
  const double order = log_ratio / std::size(shifts) / 3.0;
  EXPECT_GT(order, 1.8);
  EXPECT_LT(order, 2.2);
}

// The float32 contacts (ContactPrecision::Float32, frictionless here: the kernel without the
// tangential spring) keep the energy as double does: the same bound and the same second order.
// A start's drift moves with the last bits of its forces (the test above), so starts are not
// compared one by one, and the mean is over twelve starts (0 to 11 mm), the same bound as
// double's: 1.95 in Release, 1.89 in a RelWithDebInfo build with the sanitizers (where one
// start gives 1.24; double's six there give 2.00).
TEST(DemConservation, Float32ContactsConserveEnergyToSecondOrderAsDoubleDoes) {
  double log_ratio = 0.0, worst = 0.0;
  const double shifts[] = {0.0, 1e-3, 2e-3, 3e-3, 4e-3, 5e-3, 6e-3, 7e-3, 8e-3, 9e-3, 10e-3, 11e-3};
  for (double shift : shifts) {
    const double drift = energy_drift(1e-4, 100000, shift, ContactPrecision::Float32);
    const double drift_fine = energy_drift(1.25e-5, 800000, shift, ContactPrecision::Float32);
    log_ratio += std::log2(drift / drift_fine);
    std::fprintf(stderr, "[float32, start +%g m: drift %.3g -> %.3g, order %.2f]\n", shift, drift,
                 drift_fine, std::log2(drift / drift_fine) / 3.0);
    worst = std::max(worst, drift);
  }
  EXPECT_LT(worst, 5e-3);
  const double order = log_ratio / std::size(shifts) / 3.0;
  EXPECT_GT(order, 1.8);
  EXPECT_LT(order, 2.2);
}

namespace {
Bed settled_box_bed(const Tank& tank, uint32_t count, double radius, const ContactLaw& law,
                    uint64_t seed = 1) {
  FillSpec fill;
  fill.count = count;
  fill.radius_m = radius;
  fill.radius_spread = 0.05;
  fill.seed = seed;
  fill.max_fill_height_fraction = 0.6;
  Bed bed = fill_tank(tank, fill);
  DemSystem sys(tank, law, DemSettings{}, bed);
  settle(sys, SettleSpec{});
  return sys.bed();
}
}  // namespace

// Momentum balance: a bed at rest pushes m g on the tank; under a constant frame deceleration
// a the steady wrench is m (g - a_O). Tolerance 0.5 % (the issue's); residual motion of the
// bed is far smaller.
TEST(DemConservation, SettledBedPushesWeightAndDecelerationOnTank) {
  const Tank tank = make_paper_tank("box-1");
  ContactLaw law;  // the paper's
  const Bed bed = settled_box_bed(tank, 800, 0.0448 * 1.5, law);
  DemSystem sys(tank, law, DemSettings{}, bed);
  const double m = sys.total_mass();
  FrameKinematics f;
  Vec3 mean = Vec3::Zero();
  const int n_avg = 2000;
  for (int s = 0; s < n_avg; ++s) mean += sys.step(f).wall_wrench.force / n_avg;
  EXPECT_NEAR(mean.z(), -m * kStandardGravity, 0.005 * m * kStandardGravity);
  EXPECT_NEAR(mean.x(), 0.0, 0.005 * m * kStandardGravity);

  // Constant deceleration 0.3 g (below the bed's friction limit), with damped contacts so the
  // slosh dies out; average over the last 0.5 s of 2 s.
  ContactLaw damped = law;
  damped.c_n = damped.c_t = 2 * 0.3 * std::sqrt(law.k_n * 0.5 * m / sys.size());
  DemSystem braking(tank, damped, DemSettings{}, bed);
  FrameKinematics fb;
  const double a = 0.3 * kStandardGravity;
  fb.accel_origin = Vec3(-a, 0, 0);
  Vec3 steady = Vec3::Zero();
  for (int s = 0; s < 20000; ++s) {
    const StepOutput o = braking.step(fb);
    if (s >= 15000) steady += o.wall_wrench.force / 5000.0;
  }
  EXPECT_NEAR(steady.x(), m * a, 0.005 * m * kStandardGravity);
  EXPECT_NEAR(steady.z(), -m * kStandardGravity, 0.005 * m * kStandardGravity);
}

// A settled bed keeps its contact history (Bed::pair_spring, wall_spring): a system built
// from it starts with the friction forces that held it at rest, so it stays at rest. Without
// them the bed slips at once and settles again over about half a second (the paper's light
// damping), its kinetic energy tens of times the settle's threshold and the floor carrying
// 1 to 3 % less than the weight while it sinks. Checked at every step, not on average, for
// 0.3 s, in both contact precisions.
TEST(DemConservation, ASettledBedStaysAtRestWhenAManeuverStarts) {
  const Tank tank = make_paper_tank("box-1");
  ContactLaw law;  // the paper's, mu = 0.5
  const Bed bed = settled_box_bed(tank, 800, 0.0448 * 1.5, law);
  ASSERT_GT(bed.pair_first.size(), bed.size());  // a dense bed: more contacts than spheres
  ASSERT_GT(bed.wall_particle.size(), 0u);
  for (const ContactPrecision precision : {ContactPrecision::Double, ContactPrecision::Float32}) {
    SCOPED_TRACE(precision == ContactPrecision::Double ? "double" : "float32");
    DemSettings settings;
    settings.contact_precision = precision;
    DemSystem sys(tank, law, settings, bed);
    const double mg = sys.total_mass() * kStandardGravity;
    const double threshold = SettleSpec{}.ke_per_weight * mg * 0.0448 * 1.5;  // settle's, per bed
    double ke_max = 0, load_off = 0;
    for (int s = 0; s < 3000; ++s) {
      const StepOutput o = sys.step(FrameKinematics{});
      ke_max = std::max(ke_max, o.kinetic_energy);
      load_off = std::max(load_off, std::abs(o.wall_wrench.force.z() + mg) / mg);
    }
    EXPECT_LT(ke_max, 2.0 * threshold);
    EXPECT_LT(load_off, 0.005);
    // The history round-trips through the system: what a new system holds before its first
    // step is what it was given.
    const Bed again = DemSystem(tank, law, settings, bed).bed();
    EXPECT_EQ(again.pair_first, bed.pair_first);
    EXPECT_EQ(again.pair_spring, bed.pair_spring);
    EXPECT_EQ(again.wall_element, bed.wall_element);
  }
}

// Fictitious forces: a free particle seen from a frame spinning up about z
// (omega(t) = w0 + alpha t) moves on a straight line in the inertial frame:
// r_B(t) = Rz(-theta(t)) (r0 + v_I0 t), theta = w0 t + alpha t^2 / 2, v_I0 = v_rel0 + w0 x r0.
TEST(DemFrame, FreeParticleInRotatingFrameFollowsAnalyticPath) {
  const Vec3 r0(0.3, 0.0, 0.1), v_rel0(0.0, 0.1, 0.05);
  const double w0 = 2.0, alpha = 1.5;
  DemSettings st;
  DemSystem sys(empty_space(), ContactLaw{}, st, one_sphere(r0, 0.05, 2500));
  sys.set_velocity(0, v_rel0);
  const Vec3 v_i0 = v_rel0 + Vec3(0, 0, w0).cross(r0);
  FrameKinematics f = no_gravity();
  const int steps = 10000;  // 1 s
  for (int s = 0; s < steps; ++s) {
    const double t = s * st.dt;
    f.omega = Vec3(0, 0, w0 + alpha * t);
    f.alpha = Vec3(0, 0, alpha);
    sys.step(f);
  }
  const double t = steps * st.dt;
  const double theta = w0 * t + 0.5 * alpha * t * t;
  const Vec3 r_i = r0 + v_i0 * t;
  const Vec3 expected = Eigen::AngleAxisd(-theta, Vec3::UnitZ()) * r_i;
  // Second-order scheme (Coriolis from an exact implicit half kick), dt = 1e-4 over a 0.5 m
  // path: measured error 5e-8 m; a first-order scheme gives 5e-4 m. Allow 1e-6 m.
  EXPECT_LT((sys.position(0) - expected).norm(), 1e-6)
      << sys.position(0).transpose() << " vs " << expected.transpose();
}

// Baffles and cylinders hold the cargo: no particle leaves a tank or changes compartment in a
// 2 s slosh with 0.6 g longitudinal and lateral accelerations and roll/pitch/yaw rates.
TEST(DemTanks, NoParticleLeavesAnyPaperTankInASlosh) {
  for (const std::string name : {"box-1", "box-2", "cylinder-3"}) {
    const Tank tank = make_paper_tank(name);
    FillSpec fill;
    fill.count = 400;
    fill.radius_m = 0.0448;  // the paper's particles and contact
    fill.seed = 5;
    const Bed bed = fill_tank(tank, fill);
    ContactLaw law;
    DemSystem sys(tank, law, DemSettings{}, bed);
    settle(sys, SettleSpec{});
    const int compartments = name == "box-1" ? 1 : name == "box-2" ? 2 : 3;
    auto compartment = [&](double x) {
      return std::clamp(int(std::floor((x - tank.lo.x()) / (tank.hi.x() - tank.lo.x()) * compartments)),
                        0, compartments - 1);
    };
    std::vector<int> start(sys.size());
    for (uint32_t i = 0; i < sys.size(); ++i) start[i] = compartment(sys.position(i).x());
    FrameKinematics f;
    for (int s = 0; s < 20000; ++s) {
      const double t = s * 1e-4;
      f.accel_origin = 0.6 * kStandardGravity * Vec3(std::sin(2 * kPi * 0.7 * t), std::cos(2 * kPi * 1.1 * t), 0);
      f.omega = Vec3(0.3 * std::sin(3 * t), 0.2 * std::sin(2 * t), 0.25);
      f.alpha = Vec3(0.9 * std::cos(3 * t), 0.4 * std::cos(2 * t), 0);
      sys.step(f);
    }
    int outside = 0, moved = 0;
    for (uint32_t i = 0; i < sys.size(); ++i) {
      const Vec3 p = sys.position(i);
      const double r = bed.radius[i];
      bool in = (p.array() >= (tank.lo.array() + 0.5 * r)).all() &&
                (p.array() <= (tank.hi.array() - 0.5 * r)).all();
      if (tank.interior == InteriorKind::Cylinder)
        in = in && std::hypot(p.y(), p.z()) < tank.cylinder_radius - 0.5 * r;
      outside += !in;
      moved += compartment(p.x()) != start[i];
    }
    EXPECT_EQ(outside, 0) << name;
    EXPECT_EQ(moved, 0) << name;
  }
}

// --- determinism -----------------------------------------------------------------------

namespace {
// The determinism scene: 1500 spheres of mixed size in the two-compartment box, 3000 steps of a
// frame that brakes, sways and turns. run_steps(step) calls step(s, frame) for each step s.
std::unique_ptr<DemSystem> determinism_system(const ContactLaw& law = ContactLaw{},
                                              const DemSettings& settings = DemSettings{}) {
  const Tank tank = make_paper_tank("box-2");
  FillSpec fill;
  fill.count = 1500;
  fill.radius_m = 0.05;
  fill.radius_spread = 0.1;
  fill.seed = 11;
  return std::make_unique<DemSystem>(tank, law, settings, fill_tank(tank, fill));
}
template <class Step>
void run_steps(Step&& step) {
  FrameKinematics f;
  for (int s = 0; s < 3000; ++s) {
    f.accel_origin = Vec3(-4.0, 1.0 * std::sin(s * 1e-3), 0);
    f.omega = Vec3(0.1, 0.05, 0.2);
    step(s, f);
  }
}

uint64_t hash_after_run(int threads, const ContactLaw& law = ContactLaw{},
                        const DemSettings& settings = DemSettings{}) {
  tbb::task_arena arena(threads);
  uint64_t h = 0;
  arena.execute([&] {
    const std::unique_ptr<DemSystem> sys = determinism_system(law, settings);
    run_steps([&](int, const FrameKinematics& f) { sys->step(f); });
    h = sys->state_hash();
  });
  return h;
}
}  // namespace

TEST(DemDeterminism, StateHashIsIdenticalOnOneAndTwoThreads) {
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 2);
  const uint64_t h1 = hash_after_run(1);
  const uint64_t h2 = hash_after_run(2);
  EXPECT_EQ(h1, h2);
  EXPECT_EQ(h1, hash_after_run(1));  // and run to run
}

// While the threads' hand-over is slow (the two cores far apart), the sweep drops the chunks'
// common face's lines from the caches after use (evict_lines, kDropFromHandoffNs in system.cpp).
// Where a line sits cannot change a value: with the drops forced on (the crew's
// handoff_override), both kernels (the float32 one drops the partners' records, the double one
// their velocities and spins) give the bits of one thread, which never drops.
TEST(DemDeterminism, DroppingTheFacesLinesLeavesTheBitsOfOneThread) {
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 2);
  struct Override {
    Override() { dem::detail::ChunkCrew::handoff_override.store(1'000'000); }
    ~Override() { dem::detail::ChunkCrew::handoff_override.store(-1); }
  };
  for (ContactPrecision precision : {ContactPrecision::Double, ContactPrecision::Float32}) {
    DemSettings st;
    st.contact_precision = precision;
    const uint64_t h1 = hash_after_run(1, ContactLaw{}, st);
    const Override on;
    tbb::task_arena arena(2);
    arena.execute([&] {
      const std::unique_ptr<DemSystem> sys = determinism_system(ContactLaw{}, st);
      EXPECT_EQ(sys->thread_handoff_ns(), 1'000'000) << "the gate does not see the override";
      run_steps([&](int, const FrameKinematics& f) { sys->step(f); });
      EXPECT_EQ(sys->state_hash(), h1) << precision_name(precision);
    });
  }
  EXPECT_EQ(dem::detail::ChunkCrew::handoff_override.load(), -1);
}

// From 20,000 spheres the sweep asks for the state and pair lists ahead (prefetch_ahead,
// system.cpp). A prefetch cannot change a result, and whether it helps is the benchmark's
// business (engine/dem/README.md, "Session 11"); this holds determinism at a size where that
// path runs (the other tests' beds are smaller), and under the sanitizers it checks the
// path's index reads: a bed of 20,000 spheres, thrown about so that they collide from the
// first step, gives the same bits on one and two threads.
TEST(DemDeterminism, ABedLargeEnoughToPrefetchIsIdenticalOnOneAndTwoThreads) {
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 2);
  const Tank tank = make_box_tank(10.0, 2.0, 1.5, 1);
  FillSpec fill;
  fill.count = 20000;
  fill.seed = 5;
  Bed bed = fill_tank(tank, fill);
  ASSERT_EQ(bed.size(), 20000u);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (size_t i = 0; i < bed.size(); ++i) bed.vx[i] = u(rng), bed.vy[i] = u(rng), bed.vz[i] = u(rng);
  const auto run = [&](int threads, uint32_t& contacts) {
    tbb::task_arena arena(threads);
    uint64_t h = 0;
    arena.execute([&] {
      DemSystem sys(tank, ContactLaw{}, DemSettings{}, bed);
      FrameKinematics f;
      f.accel_origin = Vec3(-4.0, 0.5, 0.0);
      StepOutput out;
      for (int s = 0; s < 200; ++s) out = sys.step(f);
      contacts = out.pair_contacts;
      h = sys.state_hash();
    });
    return h;
  };
  uint32_t c1 = 0, c2 = 0;
  const uint64_t h1 = run(1, c1);
  EXPECT_EQ(h1, run(2, c2));
  EXPECT_EQ(c1, c2);
  EXPECT_GT(c1, 1000u);  // the spheres do collide
}

// memory_bytes by part (DemSystem::memory_parts, printed per particle by `bench dem`; their
// total is memory_bytes): each part holds at least what its arrays need: 10 doubles and 6 32-bit
// values a particle (x, v, w, r; id, material, index; the float build positions), 6 int64 force sums,
// a partner and three history doubles per listed pair; lists, histories, grid and scratch for
// the walls and the threads (the determinism scene, 200 steps in).
// With float32 the history is in float, and each particle has a record of eight floats.
TEST(DemMemory, EachPartHoldsWhatItsArraysNeed) {
  for (const ContactPrecision precision : {ContactPrecision::Double, ContactPrecision::Float32}) {
    DemSettings st;
    st.contact_precision = precision;
    const std::unique_ptr<DemSystem> sys = determinism_system(ContactLaw{}, st);
    FrameKinematics f;
    for (int s = 0; s < 200; ++s) sys->step(f);
    const DemSystem::MemoryParts m = sys->memory_parts();
    const size_t n = sys->size(), listed = sys->listed_pairs();
    const bool f32 = precision == ContactPrecision::Float32;
    EXPECT_GE(m.particles, n * (10 * sizeof(double) + 6 * 4 + (f32 ? 32 : 0)));
    EXPECT_GE(m.force_sums, n * 6 * sizeof(int64_t));
    EXPECT_GE(m.pair_lists, listed * (sizeof(uint32_t) + 2));
    EXPECT_GE(m.pair_history, listed * 3 * (f32 ? sizeof(float) : sizeof(double)));
    EXPECT_GT(listed, 100u);  // (the determinism scene's fill, 200 steps in)
    EXPECT_GT(m.wall_lists, 0u);
    EXPECT_GT(m.wall_history, 0u);
    EXPECT_GT(m.grid, 0u);
    EXPECT_GT(m.scratch, 0u);
  }
  // A tank of planes only (box-1) keeps no cell bins for wall elements, only its list of
  // planes; its walls are found all the same. (The bins' offsets, one per cell, were 8 B per
  // particle at 50,000 spheres in a 30 m box.)
  const Tank box = make_paper_tank("box-1");
  FillSpec fill;
  fill.count = 400;
  fill.radius_m = 0.05;
  fill.max_fill_height_fraction = 0.1;  // (a short fall: the paper's soft contacts)
  DemSystem sys(box, ContactLaw{}, DemSettings{}, fill_tank(box, fill));
  uint32_t wall_contacts = 0;
  for (int s = 0; s < 2000; ++s) wall_contacts = sys.step(FrameKinematics{}).wall_contacts;
  EXPECT_LT(sys.memory_parts().grid, 64u);  // the list of its six planes
  EXPECT_GT(wall_contacts, 20u);  // (0.2 s: spheres on the floor and against the sides)
}

// A block's pairs go through the contact kernel in batches of at most kernel_batch_pairs
// listed pairs (to bound the scratch): the state and the energy sums must be the same bits
// whatever the batch (one batch per block, the default, and batches of 29 and 8 pairs, which
// leave a rest of fewer than eight contacts to carry over nearly every time), with the double
// and the float32 kernels.
TEST(DemDeterminism, ResultsDoNotDependOnTheKernelBatch) {
  struct Run {
    uint64_t hash;
    double elastic, kinetic, damping, friction;
  };
  for (const ContactPrecision precision : {ContactPrecision::Double, ContactPrecision::Float32}) {
    const auto run = [precision](uint32_t batch) {
      DemSettings st;
      st.kernel_batch_pairs = batch;
      st.contact_precision = precision;
      const std::unique_ptr<DemSystem> sys = determinism_system(ContactLaw{}, st);
      StepOutput out;
      run_steps([&](int, const FrameKinematics& f) { out = sys->step(f); });
      return Run{sys->state_hash(), out.elastic_energy, out.kinetic_energy, out.energy.damping,
                 out.energy.friction};
    };
    const Run one = run(1u << 30);
    EXPECT_GT(one.elastic, 0.0);
    EXPECT_GT(one.friction, 0.0);
    for (const uint32_t batch : {512u, 29u, 8u}) {
      const Run r = run(batch);
      EXPECT_EQ(r.hash, one.hash) << "batch " << batch;
      EXPECT_EQ(std::memcmp(&r.elastic, &one.elastic, sizeof(double)), 0) << "batch " << batch;
      EXPECT_EQ(std::memcmp(&r.kinetic, &one.kinetic, sizeof(double)), 0) << "batch " << batch;
      EXPECT_EQ(std::memcmp(&r.damping, &one.damping, sizeof(double)), 0) << "batch " << batch;
      EXPECT_EQ(std::memcmp(&r.friction, &one.friction, sizeof(double)), 0) << "batch " << batch;
    }
  }
  DemSettings bad;
  bad.kernel_batch_pairs = 0;
  EXPECT_THROW(determinism_system(ContactLaw{}, bad), Error);
}

// Blocks whose wall candidates are all planes test them in one flat loop (wall_batch); the
// others, here those near box-2's baffle, loop over their particles. Either way the same hits
// in the same order: the same state, wrench on the tank, energies and largest overlap, to
// the bit, in both precisions.
TEST(DemDeterminism, FlatPlaneWallTestsGiveTheSameBitsAsTheLoopOverParticles) {
  struct Run {
    uint64_t hash;
    StepOutput out;
  };
  for (const ContactPrecision precision : {ContactPrecision::Double, ContactPrecision::Float32}) {
    const auto run = [precision](bool flat) {
      DemSettings st;
      st.flat_plane_walls = flat;
      st.contact_precision = precision;
      const std::unique_ptr<DemSystem> sys = determinism_system(ContactLaw{}, st);
      Run r{};
      run_steps([&](int, const FrameKinematics& f) { r.out = sys->step(f); });
      r.hash = sys->state_hash();
      // both kinds of block with wall candidates: some with only planes near, some near the
      // baffle
      EXPECT_GT(sys->plane_wall_blocks(), 0u);
      EXPECT_LT(sys->plane_wall_blocks(), sys->wall_blocks());
      return r;
    };
    const Run flat = run(true), loop = run(false);
    EXPECT_GT(flat.out.wall_contacts, 50u);
    EXPECT_EQ(flat.hash, loop.hash);
    EXPECT_EQ(flat.out.wall_contacts, loop.out.wall_contacts);
    const auto same = [](double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; };
    for (int d = 0; d < 3; ++d) {
      EXPECT_TRUE(same(flat.out.wall_wrench.force[d], loop.out.wall_wrench.force[d])) << d;
      EXPECT_TRUE(same(flat.out.wall_wrench.torque[d], loop.out.wall_wrench.torque[d])) << d;
    }
    EXPECT_TRUE(same(flat.out.elastic_energy, loop.out.elastic_energy));
    EXPECT_TRUE(same(flat.out.energy.damping, loop.out.energy.damping));
    EXPECT_TRUE(same(flat.out.energy.friction, loop.out.energy.friction));
    EXPECT_TRUE(same(flat.out.max_overlap_fraction, loop.out.max_overlap_fraction));
  }
}

// The scalar kernel (Hertz, rolling resistance) adds its pairs' forces to the fixed-point sums
// and the other chunk's list itself: the same bits on one and two threads too.
TEST(DemDeterminism, HertzWithRollingResistanceIsIdenticalOnOneAndTwoThreads) {
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 2);
  ContactLaw law;
  law.model = NormalModel::Hertz;
  law.youngs_modulus = 5e7;  // stiff enough for the fill's drop under this frame
  law.rolling_mu = 0.05;
  const uint64_t h1 = hash_after_run(1, law);
  EXPECT_EQ(h1, hash_after_run(2, law));
  EXPECT_NE(h1, hash_after_run(1));  // the law changed the run
}

// The float32 contact kernel: the same bits on one and two threads (and run to run), and not
// those of double. It is for the linear law without rolling resistance only: the others are
// refused, naming the setting.
TEST(DemDeterminism, Float32ContactsAreIdenticalOnOneAndTwoThreads) {
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 2);
  DemSettings st;
  st.contact_precision = ContactPrecision::Float32;
  const uint64_t h1 = hash_after_run(1, ContactLaw{}, st);
  EXPECT_EQ(h1, hash_after_run(2, ContactLaw{}, st));
  EXPECT_EQ(h1, hash_after_run(1, ContactLaw{}, st));
  EXPECT_NE(h1, hash_after_run(1));
  ContactLaw hertz;
  hertz.model = NormalModel::Hertz;
  ContactLaw rolling;
  rolling.rolling_mu = 0.05;
  for (const ContactLaw& law : {hertz, rolling}) {
    try {
      determinism_system(law, st);
      ADD_FAILURE() << "float32 with a law whose kernel is double only was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("contact_precision"), std::string::npos) << e.what();
    }
  }
}

namespace {
// A small bed for comparing two systems: 250 spheres (r 0.06 m, 10 % spread) in a 1 x 0.8 x
// 1.2 m box, filled, not settled.
struct SmallBed {
  Tank tank = make_box_tank(1.0, 0.8, 1.2, 1);
  Bed bed;
  SmallBed() {
    FillSpec fill;
    fill.count = 250;
    fill.radius_m = 0.06;
    fill.radius_spread = 0.1;
    fill.seed = 21;
    bed = fill_tank(tank, fill);
  }
};
}  // namespace

// Settling runs the double kernel whatever contact_precision says (set_settle_damping to
// clear_settle_damping), so a settled bed, which the bed cache keys without the precision, is
// the same bits in either; after settling the float32 kernel runs (the states part).
TEST(DemDeterminism, SettlingGivesTheSameBedInFloat32AsInDouble) {
  const SmallBed small;
  const Tank& tank = small.tank;
  const Bed& start = small.bed;
  DemSettings f32;
  f32.contact_precision = ContactPrecision::Float32;
  DemSystem a(tank, ContactLaw{}, DemSettings{}, start), b(tank, ContactLaw{}, f32, start);
  settle(a, SettleSpec{});
  settle(b, SettleSpec{});
  const Bed ba = a.bed(), bb = b.bed();
  ASSERT_EQ(ba.size(), bb.size());
  EXPECT_EQ(ba.x, bb.x);
  EXPECT_EQ(ba.y, bb.y);
  EXPECT_EQ(ba.z, bb.z);
  EXPECT_EQ(ba.vx, bb.vx);
  EXPECT_EQ(a.state_hash(), b.state_hash());
  FrameKinematics f;
  f.accel_origin = Vec3(-3.0, 1.0, 0.0);
  for (int s = 0; s < 50; ++s) a.step(f), b.step(f);
  EXPECT_NE(a.state_hash(), b.state_hash());
}

// The float32 kernel keeps the tangential history in float; set_settle_damping moves it to
// double for the double kernel and clear_settle_damping back (as `settle` does). A switch with
// no step between loses nothing: the same bits as a run without it (in double, where nothing
// moves, the switch alone). This checks the two moves, not the double kernel's steps on a
// moved history in between.
TEST(DemDeterminism, TangentialHistoryKeepsItsBitsThroughTheSettlingSwitch) {
  const SmallBed small;
  for (const ContactPrecision precision : {ContactPrecision::Double, ContactPrecision::Float32}) {
    DemSettings st;
    st.contact_precision = precision;
    DemSystem a(small.tank, ContactLaw{}, st, small.bed), b(small.tank, ContactLaw{}, st, small.bed);
    settle(a, SettleSpec{});
    settle(b, SettleSpec{});
    ASSERT_EQ(a.state_hash(), b.state_hash());
    FrameKinematics f;
    f.accel_origin = Vec3(-4.0, 1.5, 0.0);
    StepOutput out;
    for (int s = 0; s < 200; ++s) a.step(f), b.step(f);
    b.set_settle_damping(0.2, 1.0);
    b.clear_settle_damping();
    for (int s = 0; s < 200; ++s) out = a.step(f), b.step(f);
    EXPECT_GT(out.energy.friction, 0.0) << "the contacts slide: their history matters";
    EXPECT_EQ(a.state_hash(), b.state_hash()) << precision_name(precision);
  }
}

// The float32 kernel reads both particles' velocities and spins from their records (a float
// copy written as particles move); set_velocity and set_spin between steps must reach them.
// After every particle gets a new velocity (then, a step later, a new spin), one step in
// float32 and in double give the same velocities and spins to float rounding (measured
// 1.0e-7 m/s; bounds 1e-6 m/s and 1e-4 rad/s); a stale copy leaves the contacts working on the
// old relative velocities (measured with the copy left stale: 1.3e-3 m/s and 0.063 rad/s off
// after the velocities, 9.8e-4 m/s and 0.085 rad/s after the spins).
TEST(DemDeterminism, Float32ContactsSeeVelocitiesSetBetweenSteps) {
  const SmallBed small;
  DemSettings f32;
  f32.contact_precision = ContactPrecision::Float32;
  DemSystem a(small.tank, ContactLaw{}, DemSettings{}, small.bed), b(small.tank, ContactLaw{}, f32, small.bed);
  settle(a, SettleSpec{});
  settle(b, SettleSpec{});
  FrameKinematics f;
  for (int s = 0; s < 20; ++s) a.step(f), b.step(f);  // (b's records written by its steps)
  for (const bool spins : {false, true}) {
    for (uint32_t id = 0; id < a.size(); ++id) {
      if (spins) {
        const Vec3 w(0.0, 3.0 * double(id % 7) - 9.0, 0.0);
        a.set_spin(id, w), b.set_spin(id, w);
      } else {
        const Vec3 v(0.4 * double(id % 3) - 0.4, 0.2 * double(id % 5) - 0.4, 0.0);
        a.set_velocity(id, v), b.set_velocity(id, v);
      }
    }
    std::vector<Vec3> before(a.size());
    for (uint32_t id = 0; id < a.size(); ++id) before[id] = a.velocity(id);
    a.step(f), b.step(f);
    double dv = 0.0, dw = 0.0, moved = 0.0;
    for (uint32_t id = 0; id < a.size(); ++id) {
      dv = std::max(dv, (a.velocity(id) - b.velocity(id)).norm());
      dw = std::max(dw, (a.spin(id) - b.spin(id)).norm());
      moved = std::max(moved, (a.velocity(id) - before[id]).norm());
    }
    EXPECT_GT(moved, 1e-4) << "the contacts act in the step (spins " << spins << ")";
    EXPECT_LT(dv, 1e-6) << "spins " << spins;
    EXPECT_LT(dw, 1e-4) << "spins " << spins;
  }
}

// A bed of one material takes its density without a lookup per particle; with several, each
// particle's material picks it. Two materials (2500 and 5000 kg/m^3, every other particle),
// listed in either order with the indices to match, are the same bed: the same bits, settling
// and moving, in either precision; and not those of the one-material bed.
TEST(DemDeterminism, EachParticlesMaterialPicksItsDensity) {
  const SmallBed small;
  Bed a_bed = small.bed, b_bed = small.bed;
  a_bed.densities = {2500.0, 5000.0};
  b_bed.densities = {5000.0, 2500.0};
  for (size_t k = 0; k < a_bed.material.size(); ++k) {
    a_bed.material[k] = uint32_t(k % 2);
    b_bed.material[k] = uint32_t(1 - k % 2);
  }
  for (const ContactPrecision precision : {ContactPrecision::Double, ContactPrecision::Float32}) {
    DemSettings st;
    st.contact_precision = precision;
    DemSystem a(small.tank, ContactLaw{}, st, a_bed), b(small.tank, ContactLaw{}, st, b_bed);
    DemSystem one(small.tank, ContactLaw{}, st, small.bed);
    EXPECT_NEAR(a.total_mass(), 1.5 * one.total_mass(), 0.05 * one.total_mass());
    settle(a, SettleSpec{});
    settle(b, SettleSpec{});
    settle(one, SettleSpec{});
    FrameKinematics f;
    f.accel_origin = Vec3(-3.0, 1.0, 0.0);
    for (int s = 0; s < 100; ++s) a.step(f), b.step(f), one.step(f);
    EXPECT_EQ(a.state_hash(), b.state_hash()) << precision_name(precision);
    EXPECT_NE(a.state_hash(), one.state_hash()) << precision_name(precision);
  }
}

// The threads' chunks are cut at each rebuild for the arena the rebuild runs in; steps may then
// run in an arena with fewer (or more) threads than chunks, and a thread may take a later chunk
// first and have to run an earlier one that nobody took. Every step here runs in the next of
// four arenas (1, 4, 3 and 2 threads, at most 3 running at once): same bits as one thread, and
// no hang.
TEST(DemDeterminism, StateHashIsTheSameWhenStepsRunInArenasOfOtherSizes) {
  const uint64_t h1 = [] {
    tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 2);
    return hash_after_run(1);
  }();
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 3);
  tbb::task_arena arenas[] = {tbb::task_arena(1), tbb::task_arena(4), tbb::task_arena(3),
                              tbb::task_arena(2)};
  std::unique_ptr<DemSystem> sys;
  arenas[0].execute([&] { sys = determinism_system(); });
  run_steps([&](int s, const FrameKinematics& f) { arenas[s % 4].execute([&] { sys->step(f); }); });
  EXPECT_EQ(sys->state_hash(), h1);
}

// The crew that runs the sweeps (crew.hpp): a job's body runs on the caller and on at most
// width - 1 helpers, and every call has returned when run() returns (the bodies here count
// their calls in and out); a helper's exception reaches the caller. The main thread's body
// waits (up to 50 ms) for a second call, so the helper, spinning since the job before, joins
// nearly every job; the test asks for at least one of 200.
TEST(DemCrew, EveryCallReturnsBeforeRunDoesAndAHelpersExceptionReachesTheCaller) {
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 2);
  tbb::task_arena arena(2);
  arena.execute([] {
    dem::detail::ChunkCrew crew;
    const std::thread::id caller = std::this_thread::get_id();
    int joined = 0;
    for (int job = 0; job < 200; ++job) {
      std::atomic<int> in{0}, out{0};
      crew.run(2, [&] {
        const int k = in.fetch_add(1);
        if (std::this_thread::get_id() == caller) {
          const auto t0 = std::chrono::steady_clock::now();
          while (in.load() < 2 && std::chrono::steady_clock::now() - t0 < std::chrono::milliseconds(50))
            dem::detail::cpu_relax();
        }
        EXPECT_LT(k, 2);
        out.fetch_add(1);
      });
      EXPECT_EQ(in.load(), out.load());
      joined += in.load() == 2;
    }
    EXPECT_GT(joined, 0);
    bool caught = false;
    for (int job = 0; job < 200 && !caught; ++job) {
      std::atomic<int> in{0};
      try {
        crew.run(2, [&] {
          in.fetch_add(1);
          if (std::this_thread::get_id() != caller) throw std::runtime_error("helper failed");
          const auto t0 = std::chrono::steady_clock::now();
          while (in.load() < 2 && std::chrono::steady_clock::now() - t0 < std::chrono::milliseconds(50))
            dem::detail::cpu_relax();
        });
      } catch (const std::runtime_error& e) {
        caught = std::string(e.what()) == "helper failed";
      }
    }
    EXPECT_TRUE(caught);
  });
}

// The crew times each job's hand-over to a helper that was waiting for it (handoff_ns, the
// smallest of the last 16): none before a helper has joined a job or when every job runs on the
// caller alone (-1); after jobs the helper joined, a time from publishing to its seeing the job,
// well under the 50 ms the bodies wait here (a hand-over is one cache line between two cores,
// 0.05 to 1 us on this kind of VM; a wrong clock or a start time never set gives 1e15 ns).
TEST(DemCrew, AJobsHandOverToAWaitingHelperIsTimed) {
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 2);
  tbb::task_arena arena(2);
  arena.execute([] {
    dem::detail::ChunkCrew crew;
    EXPECT_EQ(crew.handoff_ns(), -1);
    for (int job = 0; job < 10; ++job) crew.run(1, [] {});
    EXPECT_EQ(crew.handoff_ns(), -1) << "jobs of width 1 have no helper";
    int joined = 0;
    // 200 jobs, and more (up to 5000, 3 s) until one hand-over was timed: on a loaded machine the
    // helper can lose its core for longer than its linger, and a job it then joins as a newly
    // started task is not timed (a ctest -j2 run beside a compile failed here once)
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(3);  // (for the extra jobs)
    for (int job = 0; job < 5000 && (job < 200 || (crew.handoff_ns() < 0 && std::chrono::steady_clock::now() < until));
         ++job) {
      std::atomic<int> in{0};
      crew.run(2, [&] {
        in.fetch_add(1);
        const auto t0 = std::chrono::steady_clock::now();
        while (in.load() < 2 && std::chrono::steady_clock::now() - t0 < std::chrono::milliseconds(50))
          dem::detail::cpu_relax();
      });
      joined += in.load() == 2;
    }
    ASSERT_GT(joined, 1) << "the helper never joined: nothing to time";
    const int64_t h = crew.handoff_ns();
    EXPECT_GE(h, 0);
    EXPECT_LT(h, 50'000'000);
  });
}

// An arena of two threads with no worker to give it (the process limited to one thread): the
// caller does the whole job, and the crew's destructor returns, inside the arena and outside
// it. (The crew now starts no helper under a limit of one; before, the helper task that never
// started was run by the destructor's wait, and in the implicit arena that wait hung: the next
// test.)
TEST(DemCrew, NoWorkerForTheHelperNeitherBlocksAJobNorTheDestructor) {
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 1);
  tbb::task_arena arena(2);
  int calls = 0;
  arena.execute([&] {
    dem::detail::ChunkCrew crew;
    for (int job = 0; job < 10; ++job) crew.run(2, [&] { ++calls; });
  });
  EXPECT_EQ(calls, 10);
  auto outside = std::make_unique<dem::detail::ChunkCrew>();
  arena.execute([&] { outside->run(2, [&] { ++calls; }); });
  outside.reset();  // destroyed outside the arena
  EXPECT_EQ(calls, 11);
}

// The process limited to one thread before its first use of TBB: the implicit arena then made
// reports two threads but no worker will ever come. The crew starts no helper (a helper task
// that never starts made its destructor wait forever: dem_micro on a machine without a cached
// bed). Run in a thread with a deadline, so a hang fails the test instead of stalling it. ctest
// runs each test in a process of its own, so this is the process's first use of TBB there.
TEST(DemCrew, AOneThreadLimitBeforeTheFirstArenaGivesNoHelperAndTheDestructorReturns) {
  auto job = std::async(std::launch::async, [] {
    tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 1);
    int calls = 0;
    {
      dem::detail::ChunkCrew crew;
      for (int k = 0; k < 10; ++k) crew.run(2, [&] { ++calls; });
    }
    return calls;
  });
  if (job.wait_for(std::chrono::seconds(30)) != std::future_status::ready) {
    ADD_FAILURE() << "the crew's destructor did not return within 30 s";
    std::fflush(stdout);
    std::_Exit(1);
  }
  EXPECT_EQ(job.get(), 10);
}

// Pair forces alone keep the total momentum: each pair's force is rounded to the fixed-point
// unit of the force sums (DemSystem::Impl::force_q) and added to one particle and subtracted
// from the other, so they cancel exactly; the bound allows half a unit per contact and step
// (more than the integration's double rounding needs). A cloud of 1500 spheres
// (six blocks, so two threads split them into two chunks and the reactions between the chunks
// go through the cross lists) thrown together in empty space without gravity: the momentum
// after 600 steps stays within that bound on one thread and on two, with the same bits. The
// unit: 2^-44 of the next power of two above k_n r_max (engine/dem/README.md).
TEST(DemConservation, PairForcesKeepTheMomentumToTheFixedPointUnitOnOneAndTwoThreads) {
  const Tank box = make_box_tank(1.2, 1.2, 1.2, 1);
  FillSpec fill;
  fill.count = 1500;
  fill.radius_m = 0.045;
  fill.radius_spread = 0.2;
  fill.seed = 5;
  const Bed bed = fill_tank(box, fill);
  const ContactLaw law;
  const double r_max = *std::max_element(bed.radius.begin(), bed.radius.end());
  const double unit = std::ldexp(1.0, std::ilogb(law.k_n * r_max) + 1 - 44);
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, 2);
  const auto run = [&](int threads, Vec3& p0, Vec3& p1, uint64_t& contacts, uint64_t& hash) {
    tbb::task_arena arena(threads);
    arena.execute([&] {
      DemSystem sys(empty_space(), law, DemSettings{}, bed);
      std::mt19937_64 rng(3);
      std::uniform_real_distribution<double> u(-0.5, 0.5);
      p0 = Vec3::Zero();
      const Vec3 c = 0.5 * (box.lo + box.hi);
      for (uint32_t i = 0; i < sys.size(); ++i) {  // inwards at up to 2 m/s, plus a random part
        const Vec3 v = -3.0 * (sys.position(i) - c) + Vec3(u(rng), u(rng), u(rng));
        sys.set_velocity(i, v);
        p0 += sphere_mass(bed.radius[i], 2500) * v;
      }
      contacts = 0;
      for (int s = 0; s < 600; ++s) contacts += sys.step(no_gravity()).pair_contacts;
      p1 = Vec3::Zero();
      for (uint32_t i = 0; i < sys.size(); ++i) p1 += sphere_mass(bed.radius[i], 2500) * sys.velocity(i);
      hash = sys.state_hash();
    });
  };
  Vec3 p0, p1, q0, q1;
  uint64_t c1 = 0, c2 = 0, h1 = 0, h2 = 0;
  run(1, p0, p1, c1, h1);
  run(2, q0, q1, c2, h2);
  ASSERT_GT(c1, 600u * 300u);  // in contact throughout: about 580 contacts a step
  const double bound = 0.5 * unit * 1e-4 * double(c1) * std::sqrt(3.0);  // |dp| per contact-step
  EXPECT_LT((p1 - p0).norm(), bound) << "unit " << unit << " N";
  EXPECT_LT((q1 - q0).norm(), bound);
  EXPECT_EQ(h1, h2);
}

// A contact's reaction beyond the range where the fixed-point sums are exact (2^51 units, 128
// times the elastic force of an overlap of a whole radius) stops the run with the guard's
// message rather than wrapping around: two spheres meeting at 10^7 m/s.
TEST(DemGuards, AReactionBeyondTheFixedPointRangeStopsTheRun) {
  Bed bed;
  const double r = 0.0448;
  bed.x = {0.0, 2 * r - 0.01 * r}, bed.y = {0.0, 0.0}, bed.z = {0.0, 0.0};
  bed.radius = {r, r};
  bed.material = {0, 0};
  bed.densities = {2500};
  DemSystem sys(empty_space(), ContactLaw{}, DemSettings{}, bed);
  sys.set_velocity(0, Vec3(1e7, 0, 0));
  sys.set_velocity(1, Vec3(-1e7, 0, 0));
  try {
    sys.step(no_gravity());
    FAIL() << "a reaction of 1.4e7 N not caught";
  } catch (const SimulationStopped& e) {
    EXPECT_EQ(e.guard(), SimulationStopped::Guard::Force);
    const std::string msg = e.what();
    EXPECT_NE(msg.find("fixed-point"), std::string::npos) << msg;
    EXPECT_NE(msg.find("t = 0 s"), std::string::npos) << msg;
  }
}

// --- compaction of touching pairs (contact_batch.hpp) -----------------------------------

// compact_touching against a plain loop written here: which pairs touch (in list order), their
// indices and geometry, the touch flags and the separated pairs. 203 listed pairs, so a native
// build runs both its eight-at-a-time loop and the scalar tail; no pair lies within 1e-6 of
// touching, so how a build contracts the distance test cannot decide a pair.
TEST(DemCompaction, TouchingPairsIndicesGeometryAndSeparatedMatchAPlainLoop) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const uint32_t n = 64, base = 100, listed = 203;
  std::vector<double> px(base + n + 64), py(px.size()), pz(px.size()), rad(px.size());
  for (size_t k = 0; k < px.size(); ++k) px[k] = u(rng), py[k] = u(rng), pz[k] = u(rng), rad[k] = 0.2 + 0.2 * u(rng);
  std::vector<double> vel[6];  // v and w, the first particle's copied with each contact
  for (auto& v : vel) {
    v.resize(px.size());
    for (double& x : v) x = u(rng) - 0.5;
  }
  std::vector<uint8_t> owner(listed), touch(listed);
  std::vector<uint32_t> pair_j(listed);
  for (uint32_t p = 0; p < listed; ++p) {
    // sorted by owner, as a block's list; eight pairs of most groups have owners within eight
    // particles (one load and a permute on AVX-512), those from 100 to 109 do not (eight
    // scalar loads per value, or a gather with SILODYN_GATHER=ON)
    owner[p] = static_cast<uint8_t>(p < 100 ? p * 30 / 100 : p < 110 ? 30 + (p - 100) * 3 : 60 + (p - 110) * 3 / 93);
    for (;;) {
      pair_j[p] = base + owner[p] + 1 + static_cast<uint32_t>(u(rng) * 63);
      const uint32_t i = base + owner[p], j = pair_j[p];
      const double d = std::sqrt(std::pow(px[i] - px[j], 2) + std::pow(py[i] - py[j], 2) + std::pow(pz[i] - pz[j], 2));
      if (std::abs(d - (rad[i] + rad[j])) > 1e-6) break;
      px[j] += 1e-3;  // too near the contact distance: move the partner
    }
    touch[p] = static_cast<uint8_t>(u(rng) < 0.5);
  }
  std::vector<uint32_t> ci(listed + 8), cj(listed + 8), cp(listed + 8), sep(listed + 8);
  std::vector<double> gdx(listed + 8), gdy(listed + 8), gdz(listed + 8), gri(listed + 8), grj(listed + 8);
  std::vector<double> gvel[6];
  for (auto& v : gvel) v.resize(listed + 8);
  std::vector<uint8_t> touch_after = touch;
  uint32_t n_sep = 0;
  const uint32_t count = detail::compact_touching(
      0, listed, base, owner.data(), pair_j.data(), px.data(), py.data(), pz.data(), rad.data(),
      vel[0].data(), vel[1].data(), vel[2].data(), vel[3].data(), vel[4].data(), vel[5].data(),
      touch_after.data(), ci.data(), cj.data(), cp.data(), gdx.data(), gdy.data(), gdz.data(),
      gri.data(), grj.data(), gvel[0].data(), gvel[1].data(), gvel[2].data(), gvel[3].data(),
      gvel[4].data(), gvel[5].data(), sep.data(), n_sep);
  uint32_t want = 0, want_sep = 0, touching_any = 0, separated_any = 0;
  for (uint32_t p = 0; p < listed; ++p) {
    const uint32_t i = base + owner[p], j = pair_j[p];
    const double dx = px[i] - px[j], dy = py[i] - py[j], dz = pz[i] - pz[j];
    const bool touching = std::sqrt(dx * dx + dy * dy + dz * dz) < rad[i] + rad[j];
    EXPECT_EQ(touch_after[p], touching ? 1 : 0) << "pair " << p;
    if (touching) {
      ++touching_any;
      ASSERT_LT(want, count) << "pair " << p;
      EXPECT_EQ(ci[want], i) << "pair " << p;
      EXPECT_EQ(cj[want], j) << "pair " << p;
      EXPECT_EQ(cp[want], p);
      EXPECT_EQ(gdx[want], dx);
      EXPECT_EQ(gdy[want], dy);
      EXPECT_EQ(gdz[want], dz);
      EXPECT_EQ(gri[want], rad[i]);
      EXPECT_EQ(grj[want], rad[j]);
      for (int d = 0; d < 6; ++d) EXPECT_EQ(gvel[d][want], vel[d][i]) << "pair " << p << ", component " << d;
      ++want;
    } else if (touch[p]) {
      ++separated_any;
      ASSERT_LT(want_sep, n_sep) << "pair " << p;
      EXPECT_EQ(sep[want_sep], p);
      ++want_sep;
    }
  }
  EXPECT_EQ(count, want);
  EXPECT_EQ(n_sep, want_sep);
  EXPECT_GT(touching_any, 20u);  // the scene has both kinds in numbers
  EXPECT_GT(separated_any, 10u);
  // With the history (kHistory) in both kernels' types: the same pairs, each value the double
  // one converted to G (float: rounded), each contact's three history components of pair cp[k]
  // as they are (double: on AVX-512 picked out of three vectors; float: of two). With
  // kFirstVelocity false (the float32 kernel reads the first particle's velocity and spin from
  // the records), those six arrays are untouched.
  std::vector<float> hist_f(3 * listed);
  for (float& h : hist_f) h = float(u(rng) - 0.5);
  std::vector<double> hist_d(3 * listed);
  for (double& h : hist_d) h = u(rng) - 0.5;
  const double* want_g[11] = {gdx.data(),     gdy.data(),     gdz.data(),     gri.data(),
                              grj.data(),     gvel[0].data(), gvel[1].data(), gvel[2].data(),
                              gvel[3].data(), gvel[4].data(), gvel[5].data()};
  const double kUntouched = -7.0;
  // first_velocity: std::true_type or std::false_type; hist: of G, the packed arrays' type
  const auto check = [&](auto first_velocity, const auto& hist) {
    using G = std::remove_cvref_t<decltype(hist[0])>;
    constexpr bool kFirst = decltype(first_velocity)::value;
    const std::string what = std::string(std::is_same_v<G, float> ? "float" : "double") +
                             (kFirst ? "" : ", no first velocity");
    std::vector<G> g[14];
    for (auto& v : g) v.assign(listed + 8, G(kUntouched));
    std::vector<uint32_t> pci(listed + 8), pcj(listed + 8), pcp(listed + 8), psep(listed + 8);
    std::vector<uint8_t> ptouch = touch;
    uint32_t pn_sep = 0;
    const uint32_t pcount = detail::compact_touching<G, true, kFirst>(
        0, listed, base, owner.data(), pair_j.data(), px.data(), py.data(), pz.data(), rad.data(),
        vel[0].data(), vel[1].data(), vel[2].data(), vel[3].data(), vel[4].data(), vel[5].data(),
        ptouch.data(), pci.data(), pcj.data(), pcp.data(), g[0].data(), g[1].data(), g[2].data(),
        g[3].data(), g[4].data(), g[5].data(), g[6].data(), g[7].data(), g[8].data(), g[9].data(),
        g[10].data(), psep.data(), pn_sep,
        detail::HistoryOut<G>{hist.data(), g[11].data(), g[12].data(), g[13].data()});
    ASSERT_EQ(pcount, count) << what;
    ASSERT_EQ(pn_sep, n_sep) << what;
    for (uint32_t q = 0; q < n_sep; ++q) EXPECT_EQ(psep[q], sep[q]) << what << ", separated pair " << q;
    EXPECT_EQ(ptouch, touch_after) << what;
    for (uint32_t k = 0; k < count; ++k) {
      EXPECT_EQ(pci[k], ci[k]) << what;
      EXPECT_EQ(pcj[k], cj[k]) << what;
      EXPECT_EQ(pcp[k], cp[k]) << what;
      for (int q = 0; q < 11; ++q) {
        const G expect = q >= 5 && !kFirst ? G(kUntouched) : G(want_g[q][k]);
        EXPECT_EQ(g[q][k], expect) << what << ", contact " << k << ", value " << q;
      }
      for (int c = 0; c < 3; ++c)
        EXPECT_EQ(g[11 + c][k], hist[3 * cp[k] + c]) << what << ", contact " << k << ", history " << c;
    }
  };
  check(std::true_type{}, hist_f);
  check(std::false_type{}, hist_f);
  check(std::true_type{}, hist_d);
}

namespace {
// The kernel tests' contacts: 61 contacts among 40 particles, directions all round, overlaps up
// to 5 % of the radii (a few with the Coulomb cap hit: histories of 1e-2 m on every third); in
// holds each contact's x_i - x_j, r_i, r_j and the first particle's velocity and spin.
struct KernelContacts {
  static constexpr uint32_t n = 61, parts = 40;  // contacts; particles
  // the kernel's arrays need room past the count (contact_batch.hpp, kPairKernelStep)
  static constexpr uint32_t room = n + 32;
  std::vector<uint32_t> ci, cj, cp, material;
  std::vector<double> in[14], vel[6], hist, density{2500.0};
  KernelContacts() : ci(room), cj(room), cp(room), material(parts, 0), hist(3 * n) {
    std::mt19937 rng(11);
    std::uniform_real_distribution<double> u(0.0, 1.0);
    for (auto& v : in) v.resize(room);
    for (auto& v : vel) {
      v.resize(parts);
      for (double& x : v) x = u(rng) - 0.5;
    }
    for (uint32_t k = 0; k < n; ++k) {
      ci[k] = k % parts, cj[k] = (k * 7 + 3) % parts, cp[k] = k;
      const double ri = 0.04 + 0.01 * u(rng), rj = 0.04 + 0.01 * u(rng);
      const double th = 3.14159 * u(rng), ph = 6.28318 * u(rng), d = (ri + rj) * (0.95 + 0.05 * u(rng));
      in[0][k] = d * std::sin(th) * std::cos(ph), in[1][k] = d * std::sin(th) * std::sin(ph);
      in[2][k] = d * std::cos(th), in[3][k] = ri, in[4][k] = rj;
      for (int c = 0; c < 6; ++c) in[5 + c][k] = vel[c][ci[k]];
      for (int c = 0; c < 3; ++c) hist[3 * k + c] = (u(rng) - 0.5) * (k % 3 == 0 ? 1e-2 : 1e-5);
    }
    // the history in contact order, as the compaction packs it for the kernel
    for (uint32_t k = 0; k < n; ++k)
      for (int c = 0; c < 3; ++c) in[11 + c][k] = hist[3 * cp[k] + c];
  }
  // the double kernel's inputs from contact k0 on
  detail::PairBatchIn batch_in(uint32_t k0) const {
    const auto a = [&](int q) { return in[q].data() + k0; };
    return {a(0),  a(1),  a(2),  a(3),  a(4),  a(5),  a(6),  a(7),  a(8),  a(9),  a(10),
            a(11), a(12), a(13), ci.data() + k0, cj.data() + k0, vel[0].data(), vel[1].data(),
            vel[2].data(), vel[3].data(), vel[4].data(), vel[5].data(), material.data(),
            density.data()};
  }
};
}  // namespace

// A block's contacts go through the kernel in sub-batches (force_block), and the bits must be
// those of one batch: a contact's result must not depend on where in the vector loop it stands,
// nor on how many come after it. The kernel puts every contact through its vector loop (the
// count padded: contact_batch.hpp, kPairKernelStep), so the batches may be cut anywhere; the
// compiler's remainder loop, which this forbids, gave other bits (a contact alone in a batch of
// three had another damping; with the loop's count unpadded, a cut at 1 fails here).
// With and without friction, in the maneuver and while settling.
TEST(DemKernel, ContactResultsDoNotDependOnTheirPlaceInTheVectorLoop) {
  const KernelContacts kc;
  const uint32_t n = kc.n;
  struct Out {
    std::vector<int64_t> r[9];
    std::vector<double> f[9];
    explicit Out(uint32_t m) {
      for (auto& v : r) v.assign(m, 0);
      for (auto& v : f) v.assign(m, 0.0);
    }
  };
  // contacts [k0, k1) through the kernel, into out at the same places
  const auto run = [&](Out& o, uint32_t k0, uint32_t k1, bool settle, bool friction) {
    const detail::PairBatchIn bi = kc.batch_in(k0);
    const detail::PairBatchOut bo{o.r[0].data() + k0, o.r[1].data() + k0, o.r[2].data() + k0,
                                  o.r[3].data() + k0, o.r[4].data() + k0, o.r[5].data() + k0,
                                  o.r[6].data() + k0, o.r[7].data() + k0, o.r[8].data() + k0,
                                  o.f[0].data() + k0, o.f[1].data() + k0, o.f[2].data() + k0,
                                  o.f[3].data() + k0, o.f[4].data() + k0, o.f[5].data() + k0,
                                  o.f[6].data() + k0, o.f[7].data() + k0, o.f[8].data() + k0};
    const double k_n = 1.12e5, c_n = 0.7, mu = 0.5, dt = 1e-4, sf = 0x1p31, st = 0x1p33;
    const uint32_t m = k1 - k0;
    if (settle && friction) detail::linear_pair_batch<true, true>(m, bi, bo, k_n, c_n, k_n, c_n, mu, dt, 0.3, sf, st);
    if (!settle && friction) detail::linear_pair_batch<true, false>(m, bi, bo, k_n, c_n, k_n, c_n, mu, dt, -1.0, sf, st);
    if (settle && !friction) detail::linear_pair_batch<false, true>(m, bi, bo, k_n, c_n, k_n, c_n, mu, dt, 0.3, sf, st);
    if (!settle && !friction) detail::linear_pair_batch<false, false>(m, bi, bo, k_n, c_n, k_n, c_n, mu, dt, -1.0, sf, st);
  };
  for (const bool friction : {true, false})
  for (const bool settle : {false, true}) {
    Out whole(kc.room);
    run(whole, 0, n, settle, friction);
    // the same contacts in two pieces
    for (const uint32_t cut : {1u, 3u, 8u, 13u, 16u, 24u, 40u, 47u, 56u, 60u}) {
      Out pieces(kc.room);
      run(pieces, 0, cut, settle, friction);
      run(pieces, cut, n, settle, friction);
      for (uint32_t k = 0; k < n; ++k) {
        for (int c = 0; c < 9; ++c)
          ASSERT_EQ(pieces.r[c][k], whole.r[c][k]) << "contact " << k << ", units " << c << ", cut " << cut;
        for (int c = 0; c < 9; ++c)
          ASSERT_EQ(std::memcmp(&pieces.f[c][k], &whole.f[c][k], sizeof(double)), 0)
              << "contact " << k << ", output " << c << ": " << pieces.f[c][k] << " against "
              << whole.f[c][k] << ", cut " << cut << (settle ? ", settling" : "")
              << (friction ? "" : ", no friction");
      }
    }
  }
}

// The float32 kernel (ContactPrecision::Float32: linear_pair_batch_f32 on arrays rounded to
// float, gather_records for the second particle's values) against the double
// kernel, contact by contact, on the place test's contacts (overlaps up to 5 % of the radii,
// some at the Coulomb cap). Its largest rounding is that of the overlap, r_i + r_j - d, in
// float: a few ulp of r_i + r_j, so the bound on each force component is 64 eps_f k_n (r_i +
// r_j) plus 64 eps_f of the force (3e-4 N against forces of tens of N here), the torques the
// same times the radius, the history 64 eps_f of |h| plus mu / k_t times the normal force's
// bound (at the cap the spring holds mu f_n / k_t). And, as the double kernel's, a contact's
// result does not depend on its place in a batch (the sub-batches of force_block).
TEST(DemKernel, Float32KernelAgreesWithTheDoubleKernelToSinglePrecision) {
  const KernelContacts kc;
  const uint32_t n = kc.n;
  const auto& [ci, cj, cp, material, in, vel, hist, density] = kc;
  const double k_n = 1.12e5, c_n = 0.7, mu = 0.5, dt = 1e-4, sf = 0x1p31, st = 0x1p33;
  // double
  std::vector<int64_t> r[9];
  std::vector<double> f[9];
  for (auto& v : r) v.assign(kc.room, 0);
  for (auto& v : f) v.assign(kc.room, 0.0);
  const detail::PairBatchIn bi = kc.batch_in(0);
  const detail::PairBatchOut bo{r[0].data(), r[1].data(), r[2].data(), r[3].data(), r[4].data(),
                                r[5].data(), r[6].data(), r[7].data(), r[8].data(), f[0].data(),
                                f[1].data(), f[2].data(), f[3].data(), f[4].data(), f[5].data(),
                                f[6].data(), f[7].data(), f[8].data()};
  detail::linear_pair_batch<true, false>(n, bi, bo, k_n, c_n, k_n, c_n, mu, dt, -1.0, sf, st);
  // float: inputs 0-10 rounded, 11-19 gathered
  std::vector<float> g[20], o[18];
  for (int q = 0; q < 20; ++q) g[q].assign(kc.room, 0.0f);
  for (int q = 0; q < 11; ++q)
    for (uint32_t k = 0; k < n; ++k) g[q][k] = float(in[q][k]);
  const auto fin = [&](uint32_t k0) {
    const auto a = [&](int q) { return g[q].data() + k0; };
    return detail::PairBatchInF{a(0),  a(1),  a(2),  a(3),  a(4),  a(5),  a(6),  a(7),  a(8),  a(9),
                                a(10), a(11), a(12), a(13), a(14), a(15), a(16), a(17), a(18), a(19)};
  };
  std::vector<float> records(detail::kRecord * vel[0].size());
  detail::pack_records(vel[0].size(), vel[0].data(), vel[1].data(), vel[2].data(), vel[3].data(),
                       vel[4].data(), vel[5].data(), records.data());
  detail::gather_records(0, n, cj.data(), records.data(), g[11].data(), g[12].data(),
                             g[13].data(), g[14].data(), g[15].data(), g[16].data());
  for (uint32_t k = 0; k < n; ++k)  // (the compaction packs the history: DemCompaction below)
    for (int c = 0; c < 3; ++c) g[17 + c][k] = float(hist[3 * cp[k] + c]);
  const auto run = [&](std::vector<float>* out, uint32_t k0, uint32_t k1) {
    const auto a = [&](int q) { return out[q].data() + k0; };
    const detail::PairBatchOutF of{a(0),  a(1),  a(2),  a(3),  a(4),  a(5),  a(6),  a(7),  a(8),
                                   a(9),  a(10), a(11), a(12), a(13), a(14), a(15), a(16), a(17)};
    detail::linear_pair_batch_f32<true>(k1 - k0, fin(k0), of, k_n, c_n, k_n, c_n, mu, dt);
  };
  for (auto& v : o) v.assign(kc.room, 0.0f);
  run(o, 0, n);
  const double eps = std::numeric_limits<float>::epsilon();
  double worst_f = 0, worst_t = 0, worst_h = 0;  // the largest error over its bound
  uint32_t sliding = 0;
  for (uint32_t k = 0; k < n; ++k) {
    const double ri = in[3][k], rj = in[4][k], fn = f[0][k];
    sliding += f[8][k] > 0.0;
    const double f_abs = k_n * (ri + rj);
    for (int c = 0; c < 3; ++c) {
      const double f64 = double(r[c][k]) / sf, f32 = o[1 + c][k];
      const double bound = 64 * eps * (f_abs + std::abs(f64)) + 1.0 / sf;
      worst_f = std::max(worst_f, std::abs(f32 - f64) / bound);
      for (const int side : {0, 1}) {
        const double t64 = double(r[3 + 3 * side + c][k]) / st, t32 = o[4 + 3 * side + c][k];
        const double tb = 64 * eps * (f_abs + std::abs(f64)) * std::max(ri, rj) + 1.0 / st;
        worst_t = std::max(worst_t, std::abs(t32 - t64) / tb);
      }
      const double h64 = f[1 + c][k], h32 = o[10 + c][k];
      const double hb = 64 * eps * (std::abs(h64) + mu * (fn + f_abs) / k_n);
      worst_h = std::max(worst_h, std::abs(h32 - h64) / hb);
    }
    EXPECT_NEAR(o[0][k], fn, 64 * eps * (f_abs + fn)) << "normal force, contact " << k;
    EXPECT_NEAR(o[16][k], f[6][k], 64 * eps * (ri + rj)) << "overlap, contact " << k;
    EXPECT_NEAR(o[13][k], f[4][k], 1e-4 * f[4][k] + 64 * eps * f_abs * (ri + rj)) << "energy, contact " << k;
  }
  std::fprintf(stderr, "[largest error over its bound: force %.3g, torque %.3g, history %.3g; %u sliding]\n",
               worst_f, worst_t, worst_h, sliding);
  EXPECT_LT(worst_f, 1.0);
  EXPECT_LT(worst_t, 1.0);
  EXPECT_LT(worst_h, 1.0);
  EXPECT_GT(sliding, 3u);  // both sides of the Coulomb cap are exercised
  for (const uint32_t cut : {1u, 3u, 8u, 13u, 16u, 24u, 40u, 47u, 56u, 60u}) {
    std::vector<float> pieces[18];
    for (auto& v : pieces) v.assign(kc.room, 0.0f);
    run(pieces, 0, cut);
    run(pieces, cut, n);
    for (uint32_t k = 0; k < n; ++k)
      for (int q = 0; q < 18; ++q)
        ASSERT_EQ(std::memcmp(&pieces[q][k], &o[q][k], sizeof(float)), 0)
            << "contact " << k << ", output " << q << ", cut " << cut;
  }
}

// add_pair_results against a plain loop, with the double kernel's results (units, the history
// into double storage) and the float32 kernel's (N and N m in float, the history into float
// storage); on AVX-512 eight contacts at a time, the history as rows with masked stores: each
// particle's six sums to the unit, the reactions of particles at or beyond `split` in the cross
// list in contact order (the float32 kernel's as floats) and, added in by CrossList::add_to, to the
// same units, every touched pair's history as the kernel left it and no other pair's
// history changed; counts that leave every remainder.
template <bool kFloat>
void check_add_pair_results() {
  using H = std::conditional_t<kFloat, float, double>;  // the history's type
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const uint32_t parts = 40, pairs = 200, split = 30;
  const double sf = 0x1p31, st = 0x1p33;
  for (uint32_t count : {0u, 1u, 7u, 8u, 9u, 23u, 64u, 77u}) {
    std::vector<uint32_t> ci(count), cj(count), cp(count);
    // float: PairBatchOutF's 18 arrays. double: the 9 in units, then PairBatchOut's 9 doubles.
    std::vector<float> r[18];
    std::vector<int64_t> ru[9];
    std::vector<double> rd[9];
    for (auto& v : r) {
      v.resize(count);
      for (float& x : v) x = float(u(rng) * 50.0);
    }
    for (auto& v : ru) {
      v.resize(count);
      for (int64_t& x : v) x = int64_t(u(rng) * 0x1p40);
    }
    for (auto& v : rd) {
      v.resize(count);
      for (double& x : v) x = u(rng) * 1e-3;
    }
    // distinct pair slots in increasing order (as the compaction lists them), some next to each other
    uint32_t slot = 0;
    for (uint32_t k = 0; k < count; ++k) {
      ci[k] = uint32_t(u(rng) * 10 + 10), cj[k] = uint32_t((u(rng) + 1.0) * 0.5 * (parts - 1));
      slot += 1 + (k % 3 == 0 ? 1 : 0), cp[k] = slot;
    }
    std::vector<int64_t> q(6 * parts, 7), want_q = q;
    std::vector<H> hist(3 * (pairs + 2), H(-9)), want_hist = hist;
    detail::CrossList far;
    std::vector<detail::CrossReaction> want_far;
    if constexpr (kFloat) {
      const auto a = [&](int c) { return r[c].data(); };
      const detail::PairBatchOutF of{a(0),  a(1),  a(2),  a(3),  a(4),  a(5),  a(6),  a(7),  a(8),
                                     a(9),  a(10), a(11), a(12), a(13), a(14), a(15), a(16), a(17)};
      detail::add_pair_results<true>(count, ci.data(), cj.data(), cp.data(), of, q.data(), split,
                                     far, hist.data(), sf, st);
    } else {
      const auto a = [&](int c) { return ru[c].data(); };
      const auto b = [&](int c) { return rd[c].data(); };
      const detail::PairBatchOut bo{a(0), a(1), a(2), a(3), a(4), a(5), a(6), a(7), a(8),
                                    b(0), b(1), b(2), b(3), b(4), b(5), b(6), b(7), b(8)};
      detail::add_pair_results<true>(count, ci.data(), cj.data(), cp.data(), bo, q.data(), split,
                                     far, hist.data());
    }
    for (uint32_t k = 0; k < count; ++k) {
      const auto units = [&](int c) {
        if constexpr (kFloat) return detail::to_units(double(r[1 + c][k]) * (c < 3 ? sf : st));
        else return ru[c][k];
      };
      const int64_t v[9] = {units(0), units(1), units(2), units(3), units(4),
                            units(5), units(6), units(7), units(8)};
      for (int d = 0; d < 6; ++d) want_q[6 * ci[k] + d] += v[d];
      const int64_t vj[6] = {-v[0], -v[1], -v[2], v[6], v[7], v[8]};
      if (cj[k] < split) {
        for (int d = 0; d < 6; ++d) want_q[6 * cj[k] + d] += vj[d];
      } else {
        detail::CrossReaction e{cj[k], {}};
        std::copy(vj, vj + 6, e.q);
        want_far.push_back(e);
      }
      for (int c = 0; c < 3; ++c) want_hist[3 * cp[k] + c] = kFloat ? H(r[10 + c][k]) : H(rd[1 + c][k]);
    }
    const char* what = kFloat ? "float32" : "double";
    EXPECT_EQ(q, want_q) << what << ", count " << count;
    EXPECT_EQ(hist, want_hist) << what << ", count " << count;
    // the cross list: the float32 kernel's as its floats (CrossReactionF), the double kernel's
    // in units; either way the same particles in contact order, and added to the sums the
    // same units as the plain loop's
    ASSERT_EQ(far.q.size() + far.f.size(), want_far.size()) << what << ", count " << count;
    EXPECT_EQ(kFloat ? far.q.size() : far.f.size(), 0u) << what << ", count " << count;
    for (size_t e = 0; e < want_far.size(); ++e)
      EXPECT_EQ(kFloat ? far.f[e].j : far.q[e].j, want_far[e].j) << what << ", count " << count << ", cross " << e;
    for (const detail::CrossReaction& e : want_far)
      for (int d = 0; d < 6; ++d) want_q[6 * e.j + d] += e.q[d];
    // in two ranges of particles, as two later chunks would: each entry added once, by the
    // range that holds its particle
    const uint32_t mid = (split + parts) / 2;
    far.add_to(q.data(), split, mid, sf, st);
    far.add_to(q.data(), mid, parts, sf, st);
    EXPECT_EQ(q, want_q) << what << ", count " << count << ", the cross list added in";
  }
}
TEST(DemKernel, ResultsReachTheSumsTheCrossListAndTheHistoryAsAPlainLoopSaysForEveryCount) {
  check_add_pair_results<false>();
  check_add_pair_results<true>();
}

// lane_totals (several sums and maxima in one pass) against LaneSum::add and lane_max called
// one array at a time, over runs of calls whose counts leave every lane to start from: the
// same sums to the bit, the same maxima; for the float32 kernel's floats and for doubles.
template <typename T>
void check_lane_totals() {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  detail::LaneSum a[3], b[3];
  double top[2] = {0.0, 0.0}, want[2] = {0.0, 0.0};
  for (uint32_t n : {3u, 0u, 13u, 8u, 1u, 29u, 64u, 5u, 7u, 100u}) {
    std::vector<T> v[5];
    for (auto& x : v) {
      x.resize(n);
      for (T& e : x) e = T(u(rng) * 1e3);
    }
    for (int q = 0; q < 3; ++q) b[q].add(v[q].data(), n);
    for (int m = 0; m < 2; ++m) want[m] = std::max(want[m], detail::lane_max(v[3 + m].data(), n));
    detail::lane_totals(n, {&a[0], &a[1], &a[2]}, {v[0].data(), v[1].data(), v[2].data()}, top,
                        {v[3].data(), v[4].data()});
    for (int q = 0; q < 3; ++q) {
      const double x = a[q].total(), y = b[q].total();
      ASSERT_EQ(std::memcmp(&x, &y, sizeof x), 0) << "sum " << q << " after " << n;
    }
    for (int m = 0; m < 2; ++m) ASSERT_EQ(top[m], want[m]) << "maximum " << m << " after " << n;
  }
  EXPECT_GT(top[0], 900.0);
}
TEST(DemKernel, LaneTotalsGiveTheBitsOfOneSumAndOneMaximumAtATime) {
  check_lane_totals<float>();
  check_lane_totals<double>();
}

// The integration pass's conversion of the fixed-point force sums (units_to_sums: on AVX-512,
// eight particles at a time through a transpose) against a plain loop, for counts that leave
// every remainder of eight and for the extremes of the exact range: the same bits, each
// value in its own array, nothing written past the count.
TEST(DemKernel, FixedPointSumsConvertToTheSameBitsAsAPlainLoopForEveryCount) {
  std::mt19937_64 rng(7);
  std::uniform_int_distribution<int64_t> units(-(int64_t(1) << 51), int64_t(1) << 51);
  const double unit_f = std::ldexp(1.0, -31), unit_t = std::ldexp(1.0, -40);
  for (size_t count : {size_t(0), size_t(1), size_t(7), size_t(8), size_t(9), size_t(15),
                       size_t(16), size_t(23), size_t(64), size_t(257)}) {
    std::vector<int64_t> q(6 * count);
    for (int64_t& v : q) v = units(rng);
    if (count > 0) q[0] = int64_t(1) << 51, q[6 * count - 1] = -(int64_t(1) << 51);
    const double sentinel = -12345.0;
    std::vector<std::vector<double>> out(6, std::vector<double>(count + 1, sentinel));
    double* const arrays[6] = {out[0].data(), out[1].data(), out[2].data(),
                               out[3].data(), out[4].data(), out[5].data()};
    detail::units_to_sums(q.data(), count, unit_f, unit_t, arrays);
    for (size_t p = 0; p < count; ++p)
      for (int d = 0; d < 6; ++d) {
        const double expect = double(q[6 * p + d]) * (d < 3 ? unit_f : unit_t);
        ASSERT_EQ(std::memcmp(&out[d][p], &expect, sizeof expect), 0)
            << "count " << count << ", particle " << p << ", value " << d;
      }
    for (int d = 0; d < 6; ++d) EXPECT_EQ(out[d][count], sentinel) << "count " << count << ", array " << d;
  }
}

// The batched wall contacts (linear law, linear_wall_batch) against the scalar kernel's
// functions (contact.hpp: normal_force, tangential_force), contact by contact: the same force,
// torque, history and energy terms to 1e-12 relative (the batch is written branch-free and
// the compiler may fuse its multiply-adds differently), sticking and sliding contacts both,
// with and without the settling damping.
TEST(DemKernel, BatchedWallContactsMatchTheScalarContactLaw) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const uint32_t n = 53, parts = 20;
  std::vector<uint32_t> ci(n), ck(n), material(parts, 0);
  std::vector<double> nrm[3], ov(n), vel[6], rad(parts), hist(3 * n), density{2500.0};
  for (auto& v : nrm) v.resize(n);
  for (auto& v : vel) {
    v.resize(parts);
    for (double& x : v) x = 2.0 * (u(rng) - 0.5);
  }
  for (double& r : rad) r = 0.04 + 0.01 * u(rng);
  for (uint32_t k = 0; k < n; ++k) {
    ci[k] = (k * 3) % parts, ck[k] = k;
    const double th = 3.14159 * u(rng), ph = 6.28318 * u(rng);
    nrm[0][k] = std::sin(th) * std::cos(ph), nrm[1][k] = std::sin(th) * std::sin(ph), nrm[2][k] = std::cos(th);
    ov[k] = 0.004 * u(rng);
    // a tangential history in the plane (or not quite: it is rotated into it), some near the cap
    for (int c = 0; c < 3; ++c) hist[3 * k + c] = (u(rng) - 0.5) * (k % 4 == 0 ? 2e-3 : 1e-5);
  }
  detail::LawParams lp{};
  lp.k_n = 1.12e5, lp.c_n = 0.7, lp.k_t = 1.12e5, lp.c_t = 0.7, lp.mu = lp.mu_wall = 0.5, lp.dt = 1e-4;
  for (const double zeta : {-1.0, 0.3}) {
    lp.settle_zeta = zeta;
    std::vector<double> o[13];
    for (auto& v : o) v.assign(n, 0.0);
    const detail::WallBatchIn in{ci.data(),     ck.data(),     nrm[0].data(),   nrm[1].data(),
                                 nrm[2].data(), ov.data(),     vel[0].data(),   vel[1].data(),
                                 vel[2].data(), vel[3].data(), vel[4].data(),   vel[5].data(),
                                 rad.data(),    material.data(), density.data(), hist.data()};
    const detail::WallBatchOut out{o[0].data(), o[1].data(), o[2].data(),  o[3].data(),  o[4].data(),
                                   o[5].data(), o[6].data(), o[7].data(),  o[8].data(),  o[9].data(),
                                   o[10].data(), o[11].data(), o[12].data()};
    if (zeta >= 0.0)
      detail::linear_wall_batch<true, true>(n, in, out, lp.k_n, lp.c_n, lp.k_t, lp.c_t, lp.mu_wall, lp.dt, zeta);
    else
      detail::linear_wall_batch<true, false>(n, in, out, lp.k_n, lp.c_n, lp.k_t, lp.c_t, lp.mu_wall, lp.dt, zeta);
    int slid = 0, stuck = 0;
    for (uint32_t k = 0; k < n; ++k) {
      const uint32_t i = ci[k];
      const double r = rad[i], m = 2500.0 * 4.0 / 3.0 * 3.141592653589793 * r * r * r;
      const double nk[3] = {nrm[0][k], nrm[1][k], nrm[2][k]};
      const double v[3] = {vel[0][i], vel[1][i], vel[2][i]}, w[3] = {vel[3][i], vel[4][i], vel[5][i]};
      const double v_n = v[0] * nk[0] + v[1] * nk[1] + v[2] * nk[2];
      const detail::NormalResult nr =
          detail::normal_force<NormalModel::Linear>(lp, detail::ContactGeometry{ov[k], r, m}, v_n, true);
      const double a = r - ov[k];
      const double vt[3] = {v[0] - v_n * nk[0] - a * (w[1] * nk[2] - w[2] * nk[1]),
                            v[1] - v_n * nk[1] - a * (w[2] * nk[0] - w[0] * nk[2]),
                            v[2] - v_n * nk[2] - a * (w[0] * nk[1] - w[1] * nk[0])};
      double xi[3] = {hist[3 * k], hist[3 * k + 1], hist[3 * k + 2]}, ft[3];
      double energy = nr.energy, damping = nr.damping_power * lp.dt, friction = 0.0;
      detail::tangential_force(xi, nk, vt, nr.k_t, nr.c_t, lp.mu_wall, nr.fn, lp.dt, ft, energy,
                               damping, friction);
      (friction != 0.0 ? slid : stuck) += 1;
      const double f[3] = {nr.fn * nk[0] + ft[0], nr.fn * nk[1] + ft[1], nr.fn * nk[2] + ft[2]};
      const double t[3] = {-a * (nk[1] * ft[2] - nk[2] * ft[1]), -a * (nk[2] * ft[0] - nk[0] * ft[2]),
                           -a * (nk[0] * ft[1] - nk[1] * ft[0])};
      const auto near = [](double got, double want, double scale) {
        return std::abs(got - want) <= 1e-12 * scale;
      };
      const double fs = std::abs(nr.fn) + 1e-30, ts = r * fs, hs = std::sqrt(xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2]) + 1e-30;
      for (int c = 0; c < 3; ++c) {
        EXPECT_TRUE(near(o[c][k], f[c], fs)) << "contact " << k << " force " << c << ": " << o[c][k] << " against " << f[c];
        EXPECT_TRUE(near(o[3 + c][k], t[c], ts)) << "contact " << k << " torque " << c;
        EXPECT_TRUE(near(o[6 + c][k], xi[c], hs)) << "contact " << k << " history " << c;
      }
      EXPECT_TRUE(near(o[9][k], nr.fn, fs)) << "contact " << k << " normal force";
      EXPECT_TRUE(near(o[10][k], energy, energy + 1e-30)) << "contact " << k << " energy";
      EXPECT_TRUE(near(o[11][k], damping, std::abs(damping) + 1e-30)) << "contact " << k << " damping";
      EXPECT_TRUE(near(o[12][k], friction, std::abs(friction) + 1e-30)) << "contact " << k << " friction";
    }
    EXPECT_GT(slid, 5) << "zeta " << zeta;  // both regimes in numbers
    EXPECT_GT(stuck, 5) << "zeta " << zeta;
  }
}

// --- guards ----------------------------------------------------------------------------

TEST(DemGuards, StiffContactAtLargeStepIsRefusedWithLimitAndFix) {
  ContactLaw law;
  law.k_n = law.k_t = 1e9;
  DemSettings st;
  st.dt = 1e-4;
  try {
    DemSystem sys(floor_tank(), law, st, one_sphere(Vec3(0, 0, 0.1), 0.0448, 2500));
    FAIL() << "not refused";
  } catch (const Error& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("dt = 0.0001 s"), std::string::npos) << msg;
    EXPECT_NE(msg.find("stability limit"), std::string::npos) << msg;
    EXPECT_NE(msg.find("fix:"), std::string::npos) << msg;
  }
  // The paper's contact at the paper's step is accepted, and the limit is what the docs say.
  DemSystem ok(floor_tank(), ContactLaw{}, st, one_sphere(Vec3(0, 0, 0.1), 0.0448, 2500));
  const double m_star = 0.5 * sphere_mass(0.0448, 2500);
  EXPECT_NEAR(ok.limit().dt_max, 0.1 * kPi / std::sqrt(3.5 * 1.12e5 / m_star), 1e-12);
}

TEST(DemGuards, InjectedNaNStopsTheRunWithDiagnostic) {
  const Tank tank = make_paper_tank("box-1");
  FillSpec fill;
  fill.count = 100;
  DemSystem sys(tank, ContactLaw{}, DemSettings{}, fill_tank(tank, fill));
  for (int s = 0; s < 10; ++s) sys.step(FrameKinematics{});
  sys.set_velocity(42, Vec3(std::nan(""), 0, 0));
  try {
    sys.step(FrameKinematics{});
    FAIL() << "NaN not caught";
  } catch (const SimulationStopped& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("particle 42"), std::string::npos) << msg;
    EXPECT_NE(msg.find("t = "), std::string::npos) << msg;
    EXPECT_NE(msg.find("non-finite"), std::string::npos) << msg;
  }
}

TEST(DemGuards, EnergyGrowthFromAnUnstableStepStopsTheRun) {
  // dt above Verlet's limit (omega dt > 2) with the pre-run check off: the energy guard must
  // stop it (overlap guard disabled so that the energy guard is the one tested).
  const Tank tank = closed_box(0.3);
  FillSpec fill;
  fill.count = 30;
  fill.radius_m = 0.04;
  ContactLaw law;
  law.c_n = law.c_t = 0;
  law.mu = law.mu_wall = 0;
  DemSettings st;
  st.guards.check_dt = false;
  st.guards.max_overlap_fraction = 1e9;
  const double m = sphere_mass(0.04, 2500);
  st.dt = 2.2 / std::sqrt(law.k_n / (0.5 * m));
  DemSystem sys(tank, law, st, fill_tank(tank, fill));
  bool stopped = false;
  try {
    for (int s = 0; s < 200000; ++s) sys.step(FrameKinematics{});
  } catch (const SimulationStopped& e) {
    stopped = true;
    EXPECT_NE(std::string(e.what()).find("energy grew"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(stopped);
}

TEST(DemGuards, ExcessiveOverlapStopsTheRun) {
  // A contact far too soft for its load: the sphere sinks past 25 % of its radius.
  ContactLaw law;
  law.k_n = law.k_t = 50.0;
  law.c_n = law.c_t = 5.0;
  DemSettings st;
  try {
    DemSystem sys(floor_tank(), law, st, one_sphere(Vec3(0, 0, 0.0448), 0.0448, 2500));
    for (int s = 0; s < 100000; ++s) sys.step(FrameKinematics{});
    FAIL() << "overlap not caught";
  } catch (const SimulationStopped& e) {
    EXPECT_NE(std::string(e.what()).find("overlap"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("particle 0"), std::string::npos) << e.what();
  }
}

// --- fill and settle -------------------------------------------------------------------

TEST(DemFill, SeededFillIsReproducibleOverlapFreeAndHitsTargetMass) {
  const Tank tank = make_paper_tank("cylinder-3");
  FillSpec fill;
  fill.target_mass_kg = 1000;
  fill.radius_m = 0.06;
  fill.radius_spread = 0.1;
  fill.seed = 9;
  const Bed a = fill_tank(tank, fill), b = fill_tank(tank, fill);
  ASSERT_EQ(a.x, b.x);
  double mass = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    mass += sphere_mass(a.radius[i], 2500);
    EXPECT_TRUE(tank.contains(Vec3(a.x[i], a.y[i], a.z[i]), a.radius[i]));
    for (size_t j = 0; j < i; ++j) {
      const double d = std::hypot(a.x[i] - a.x[j], a.y[i] - a.y[j], a.z[i] - a.z[j]);
      ASSERT_GE(d, a.radius[i] + a.radius[j]);
    }
  }
  // within half of the largest particle's mass
  EXPECT_NEAR(mass, 1000, 0.5 * sphere_mass(0.066, 2500));
  fill.target_mass_kg = 30000;  // 12 m^3 of solid in a 9 m^3 tank
  EXPECT_THROW(fill_tank(tank, fill), Error);
}

TEST(DemFill, SettleBringsBedToRest) {
  const Tank tank = make_paper_tank("box-1");
  FillSpec fill;
  fill.count = 1200;
  fill.radius_m = 0.06;
  DemSystem sys(tank, ContactLaw{}, DemSettings{}, fill_tank(tank, fill));
  const SettleReport rep = settle(sys, SettleSpec{});
  EXPECT_LT(rep.time_s, 5.0);
  // At rest: everything in the lower half of the tank, tiny kinetic energy, and it stays at
  // rest with the paper's light damping.
  StepOutput o;
  for (int s = 0; s < 2000; ++s) o = sys.step(FrameKinematics{});
  EXPECT_LT(o.kinetic_energy, 1e-5 * sys.total_mass() * kStandardGravity * 0.06);
  EXPECT_LT(o.cog.z(), tank.lo.z() + 0.5 * (tank.hi.z() - tank.lo.z()));
}

// Regression (issue 7, one particle): a single sphere bounces as a whole, so its kinetic
// energy passes through zero at the top of each flight and at each deepest compression. The
// settle used to stop there (at a compression of 1000 N on a 97 N sphere) and hand the truck a
// bed that then bounced 0.17 m high. At rest now also means the floor carries its weight.
TEST(DemFill, ASingleBouncingSphereIsNotCalledAtRest) {
  const Tank tank = make_paper_tank("box-1");
  FillSpec fill;
  fill.count = 1;
  fill.radius_m = 0.098;
  DemSystem sys(tank, ContactLaw{}, DemSettings{}, fill_tank(tank, fill));
  settle(sys, SettleSpec{});
  const double weight = sys.total_mass() * kStandardGravity;
  double z_max = -1e9, fz_max = 0;
  for (int s = 0; s < 3000; ++s) {  // 0.3 s: longer than a bounce from 1 cm
    const StepOutput o = sys.step(FrameKinematics{});
    z_max = std::max(z_max, o.cog.z() - tank.lo.z());
    fz_max = std::max(fz_max, std::abs(o.wall_wrench.force.z()));
  }
  EXPECT_LT(z_max, 0.098 + 1e-3) << "the settled sphere still bounces";
  EXPECT_LT(fz_max, 1.2 * weight) << "the settled sphere still knocks on the floor";
}

// Regression (issue 7, overdamped contacts): the dashpots' step limit. c_n = c_t = 1000 N s/m
// on the paper's spheres: at dt = 1e-4 s (3.5 c_t dt / m* = 0.74, inside the old one-contact
// limit of 1) the bed jittered and never came to rest; that step is now refused, and the step
// "auto" picks settles it.
TEST(DemGuards, OverdampedContactsAboveTheDashpotLimitAreRefusedAndSettleBelowIt) {
  const Tank tank = make_box_tank(1.2, 0.8, 0.8, 1, 1.0);
  FillSpec fill;
  fill.count = 400;
  ContactLaw law;
  law.c_n = law.c_t = 1000;
  const double m_star = 0.5 * sphere_mass(0.0448, 2500);
  const StabilityLimit lim = stability_limit(law, 2 * m_star, 0.0448);
  EXPECT_NEAR(lim.dt_max, 0.5 * m_star / (3.5 * 1000), 1e-12);
  EXPECT_NE(lim.reason.find("tangential dashpot"), std::string::npos) << lim.reason;
  DemSettings st;
  st.dt = 1e-4;
  EXPECT_THROW(DemSystem(tank, law, st, fill_tank(tank, fill)), Error);
  st.dt = auto_dt(lim);
  DemSystem sys(tank, law, st, fill_tank(tank, fill));
  SettleSpec spec;
  spec.max_time_s = 4;
  const SettleReport rep = settle(sys, spec);
  EXPECT_LT(rep.time_s, 4.0);
  // The jitter kept spheres at 0.1-0.6 m/s for good; a bed at rest (after what rolls off once
  // the settling drag is gone has stopped) creeps at millimetres per second at most.
  for (int s = 0; s < int(1.0 / st.dt); ++s) sys.step(FrameKinematics{});
  double v_max = 0;
  for (uint32_t i = 0; i < sys.size(); ++i)
    v_max = std::max(v_max, sys.velocity(i).norm() + 0.0448 * sys.spin(i).norm());
  EXPECT_LT(v_max, 0.02) << "it jitters";
}

// A freeform (STL) tank holds and carries the cargo like the analytic one: a 12-triangle box
// mesh, settled bed, momentum balance to 0.5 % and nobody escapes.
TEST(DemTanks, MeshTankFromStlHoldsBedAndCarriesItsWeight) {
  const double L = 1.5, W = 1.0, H = 1.0;
  const Vec3 c[8] = {{0, 0, 0}, {L, 0, 0}, {L, W, 0}, {0, W, 0},
                     {0, 0, H}, {L, 0, H}, {L, W, H}, {0, W, H}};
  // outward-facing triangles (counter-clockwise seen from outside)
  const int f[12][3] = {{0, 2, 1}, {0, 3, 2}, {4, 5, 6}, {4, 6, 7}, {0, 1, 5}, {0, 5, 4},
                        {1, 2, 6}, {1, 6, 5}, {2, 3, 7}, {2, 7, 6}, {3, 0, 4}, {3, 4, 7}};
  std::vector<StlTriangle> tris;
  for (const auto& t : f) tris.push_back({c[t[0]], c[t[1]], c[t[2]]});
  const std::string path = (std::filesystem::temp_directory_path() / "silodyn-mesh-box.stl").string();
  write_stl_binary(path, tris);
  const Tank tank = make_mesh_tank(path);
  std::filesystem::remove(path);
  FillSpec fill;
  fill.count = 300;
  fill.radius_m = 0.05;
  fill.seed = 8;
  DemSystem sys(tank, ContactLaw{}, DemSettings{}, fill_tank(tank, fill));
  settle(sys, SettleSpec{});
  const double m = sys.total_mass();
  Vec3 mean = Vec3::Zero();
  for (int s = 0; s < 1000; ++s) mean += sys.step(FrameKinematics{}).wall_wrench.force / 1000.0;
  EXPECT_NEAR(mean.z(), -m * kStandardGravity, 0.005 * m * kStandardGravity);
  for (uint32_t i = 0; i < sys.size(); ++i) {
    const Vec3 p = sys.position(i);
    EXPECT_TRUE((p.array() > tank.lo.array()).all() && (p.array() < tank.hi.array()).all()) << i;
  }
}

// The linear law has two implementations: the batched, vectorised kernel (used when there is
// no rolling resistance) and the scalar template (used with rolling resistance, and for
// Hertz). With a vanishing rolling coefficient (torque cap ~1e-14 x R F_n) the scalar path
// must give the batched path's motion. Granular flow amplifies round-off about 100x per
// 0.05 s (measured), so the comparison runs 0.05 s from a settled bed.
namespace {
// Two systems from one settled bed (SmallBed, settled in double), 500 steps under a
// braking, swaying, turning frame: their last outputs, the largest distance between a
// particle's two positions (worst), how far the first moved a particle (moved), their hashes.
struct TwinRun {
  StepOutput a, b;
  double worst = 0, moved = 0;
  uint64_t hash_a = 0, hash_b = 0;
};
TwinRun twin_run(const ContactLaw& law_a, const DemSettings& st_a, const ContactLaw& law_b,
                 const DemSettings& st_b) {
  const SmallBed small;
  const Tank& tank = small.tank;
  DemSystem settling(tank, ContactLaw{}, DemSettings{}, small.bed);
  settle(settling, SettleSpec{});
  const Bed bed = settling.bed();
  DemSystem a(tank, law_a, st_a, bed), b(tank, law_b, st_b, bed);
  FrameKinematics f;
  f.accel_origin = Vec3(-3.0, 1.0, 0.0);
  f.omega = Vec3(0.1, 0.0, 0.2);
  TwinRun t;
  for (int s = 0; s < 500; ++s) t.a = a.step(f), t.b = b.step(f);
  for (uint32_t i = 0; i < a.size(); ++i) {
    t.worst = std::max(t.worst, (a.position(i) - b.position(i)).norm());
    t.moved = std::max(t.moved, (a.position(i) - Vec3(bed.x[i], bed.y[i], bed.z[i])).norm());
  }
  t.hash_a = a.state_hash(), t.hash_b = b.state_hash();
  return t;
}
}  // namespace

TEST(DemContact, BatchedAndScalarLinearKernelsAgree) {
  ContactLaw scalar;
  scalar.rolling_mu = 1e-14;
  const TwinRun t = twin_run(ContactLaw{}, DemSettings{}, scalar, DemSettings{});
  const StepOutput &oa = t.a, &ob = t.b;
  ASSERT_GT(oa.pair_contacts, 200u);
  EXPECT_EQ(oa.pair_contacts, ob.pair_contacts);
  EXPECT_GT(t.moved, 1e-3);    // the bed did move under the load
  EXPECT_LT(t.worst, 1e-9);    // round-off only
  EXPECT_NEAR(oa.wall_wrench.force.z(), ob.wall_wrench.force.z(),
              1e-6 * std::abs(oa.wall_wrench.force.z()));
  // They book the same losses (the energy ledger, DemEnergy tests below).
  ASSERT_GT(oa.energy.friction, 0.0);
  ASSERT_GT(oa.energy.damping, 0.0);
  EXPECT_NEAR(oa.energy.damping, ob.energy.damping, 1e-6 * oa.energy.damping);
  EXPECT_NEAR(oa.energy.friction, ob.energy.friction, 1e-6 * oa.energy.friction);
  EXPECT_NEAR(oa.energy.frame_work, ob.energy.frame_work, 1e-6 * std::abs(oa.energy.frame_work));
}

// The float32 contacts against double on a settled bed under a braking, swaying, turning frame
// (500 steps): the same contacts, positions within 1e-6 m (the bed's own chaos grows the
// rounding differences of 1e-7 of each force), the wall force and the energy ledger's losses
// within 1e-4 of double's.
TEST(DemContact, Float32AndDoubleContactsAgreeOnASettledBed) {
  DemSettings f32;
  f32.contact_precision = ContactPrecision::Float32;
  const TwinRun t = twin_run(ContactLaw{}, DemSettings{}, ContactLaw{}, f32);
  const StepOutput &oa = t.a, &ob = t.b;
  ASSERT_GT(oa.pair_contacts, 200u);
  EXPECT_EQ(oa.pair_contacts, ob.pair_contacts);
  std::fprintf(stderr, "[float32 against double: largest position difference %.3g m, bed moved %.3g m]\n",
               t.worst, t.moved);
  EXPECT_GT(t.moved, 1e-3);
  EXPECT_LT(t.worst, 1e-6);
  EXPECT_NE(t.hash_a, t.hash_b);  // the float kernel did run
  EXPECT_NEAR(oa.wall_wrench.force.z(), ob.wall_wrench.force.z(), 1e-4 * std::abs(oa.wall_wrench.force.z()));
  ASSERT_GT(oa.energy.friction, 0.0);
  EXPECT_NEAR(oa.energy.damping, ob.energy.damping, 1e-4 * oa.energy.damping);
  EXPECT_NEAR(oa.energy.friction, ob.energy.friction, 1e-4 * oa.energy.friction);
  EXPECT_NEAR(oa.elastic_energy, ob.elastic_energy, 1e-4 * oa.elastic_energy);
}

// --- the energy ledger (dem.hpp EnergyLedger) against analytic losses and the balance:
//   kinetic + elastic - (at the start) = gravity_work + frame_work - damping - friction + residual.

namespace {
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
  DemSystem sys(floor_tank(), law, st, one_sphere(Vec3(-1.5, 0, r - delta), r, rho));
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
