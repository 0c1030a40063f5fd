// Tyre characteristics (similarity method): slope, peak and sliding follow the load-dependent
// data; friction scaling; combined slip stays within the friction limit and a sliding tyre pushes
// against its slip; no force without load. Each test runs with the header defaults and with the
// vehicle file's tyre data.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "vehicle/vehicle.hpp"

using namespace silodyn;
using namespace silodyn::vehicle;

namespace {
// Every test runs with the header defaults and with the tyre data of the vehicle file
// (studies/vehicles/paper_truck.json, /tyre: the data the truck runs with).
std::vector<std::pair<std::string, TyreParams>> tyre_sets() {
  std::ifstream f(std::string(SILODYN_SOURCE_DIR) + "/studies/vehicles/paper_truck.json");
  const TruckParams p = truck_from_json(nlohmann::json::parse(f));
  return {{"header defaults", TyreParams{}}, {"paper_truck.json /tyre", p.rear.tyre}};
}
double max_over_slip(const TyreParams& t, double Fz, bool lateral, double lambda = 1.0) {
  double best = 0;
  for (int k = 1; k <= 4000; ++k) {
    const double s = k * 1e-3;
    const SteadyTyreForce f =
        lateral ? steady_tyre_force(t, 0, s, Fz, lambda) : steady_tyre_force(t, s, 0, Fz, lambda);
    best = std::max(best, lateral ? f.Fy : f.Fx);
  }
  return best;
}
}  // namespace

// Initial slopes equal C(Fz) = Fz (k0 + k_load dfz) at three loads (finite difference, 0.1 %).
TEST(Tyre, InitialSlopesFollowTheLoadDependentStiffness) {
  for (const auto& [set_name, t] : tyre_sets()) {
    SCOPED_TRACE(set_name);
    for (double Fz : {10000.0, 19620.0, 40000.0}) {
      const double ds = 1e-6;
      const double dfz = (Fz - t.nominal_load_N) / t.nominal_load_N;
      EXPECT_NEAR(steady_tyre_force(t, ds, 0, Fz).Fx / ds, Fz * (t.kx0 + t.kx_load * dfz),
                  1e-3 * Fz * t.kx0);
      EXPECT_NEAR(steady_tyre_force(t, 0, ds, Fz).Fy / ds, cornering_stiffness(t, Fz),
                  1e-3 * Fz * t.ky0);
    }
  }
}

// Peaks equal mu(Fz) Fz (0.2 %); the similarity method keeps the reference shape, so the
// peak longitudinal slip at Fz0 is the reference curve's (~0.12, TMeasy's truck value).
TEST(Tyre, PeaksFollowLoadDependentFrictionAndScaleWithRoadFriction) {
  for (const auto& [set_name, t] : tyre_sets()) {
    SCOPED_TRACE(set_name);
    for (double Fz : {10000.0, 19620.0, 40000.0}) {
      EXPECT_NEAR(max_over_slip(t, Fz, false), peak_friction_x(t, Fz) * Fz, 2e-3 * Fz);
      EXPECT_NEAR(max_over_slip(t, Fz, true), peak_friction_y(t, Fz) * Fz, 2e-3 * Fz);
      EXPECT_NEAR(max_over_slip(t, Fz, false, 0.5), 0.5 * peak_friction_x(t, Fz) * Fz, 2e-3 * Fz);
    }
    double s_peak = 0, best = 0;
    for (int k = 1; k < 1000; ++k) {
      const double f = steady_tyre_force(t, k * 1e-3, 0, t.nominal_load_N).Fx;
      if (f > best) best = f, s_peak = k * 1e-3;
    }
    EXPECT_NEAR(s_peak, 0.12, 0.01);
    // load sensitivity: friction falls with load (TMeasy truck data: 0.885 at Fz0, 0.748 at 2 Fz0)
    EXPECT_NEAR(peak_friction_x(t, 2 * t.nominal_load_N), 0.748, 0.002);
  }
}

// Any combined slip gives a force within the friction ellipse's outer bound max(mu_x, mu_y) Fz,
// and at large slip the force points against the slip vector (the sliding direction).
TEST(Tyre, CombinedSlipStaysWithinFrictionAndSlidesAgainstTheSlip) {
  for (const auto& [set_name, t] : tyre_sets()) {
    SCOPED_TRACE(set_name);
    const double Fz = 30000;
    const double mu = std::max(peak_friction_x(t, Fz), peak_friction_y(t, Fz));
    for (double sx = -3; sx <= 3; sx += 0.05)
      for (double sy = -3; sy <= 3; sy += 0.05) {
        const SteadyTyreForce f = steady_tyre_force(t, sx, sy, Fz);
        ASSERT_LE(std::hypot(f.Fx, f.Fy), mu * Fz * (1 + 1e-9)) << sx << " " << sy;
        ASSERT_GE(f.Fx * sx, 0.0);
        ASSERT_GE(f.Fy * sy, 0.0);
      }
    // A locked wheel sliding at 20 m/s with 2 m/s sideways (slips -20/v_N, -2/v_N): both curves
    // are at their sliding levels, the force opposes the sliding velocity component-wise and its
    // longitudinal part is the sliding friction times cos(atan(0.1)) = 0.995 (1 %).
    const SteadyTyreForce f = steady_tyre_force(t, -2000, -200, Fz);
    EXPECT_LT(f.Fx, 0.0);
    EXPECT_LT(f.Fy, 0.0);
    EXPECT_NEAR(-f.Fx, sliding_friction_x(t, Fz) * Fz * 0.995, 0.01 * Fz);
    const double mu_sy = peak_friction_y(t, Fz) * std::sin(t.shape_y * kPi / 2);
    EXPECT_NEAR(-f.Fy, mu_sy * Fz * 0.0995, 0.01 * Fz);
  }
}

TEST(Tyre, NoLoadNoForceAndFiniteAtZeroSlip) {
  for (const auto& [set_name, t] : tyre_sets()) {
    SCOPED_TRACE(set_name);
    const SteadyTyreForce f0 = steady_tyre_force(t, 0.3, 0.2, 0.0);
    EXPECT_EQ(f0.Fx, 0.0);
    EXPECT_EQ(f0.Fy, 0.0);
    const SteadyTyreForce f1 = steady_tyre_force(t, 0.0, 0.0, 20000.0);
    EXPECT_EQ(f1.Fx, 0.0);
    EXPECT_TRUE(std::isfinite(f1.fx) && f1.fx > 0);
  }
}

// Transient: rolling at 20 m/s, a sudden constant slip builds the force up as the first-order
// lag of the deflection ODE: with k = f/v, tau = (k + d)/c = sigma/v + d/c (sigma = f/c the
// relaxation length) the exact response is F/F_ss = 1 - k/(k + d) exp(-t/tau); checked at tau,
// 2 tau and 5 tau (0.5 %). At standstill (v_ref = v_N) the contact is a spring: force = -c x after
// the ground moved x under the patch (1 %).
TEST(Tyre, DeflectionDynamicsHasTheRelaxationLengthAndIsASpringAtStandstill) {
  for (const auto& [set_name, t] : tyre_sets()) {
    SCOPED_TRACE(set_name);
    const double Fz = t.nominal_load_N, v = 20.0, s = 0.02;
    const SteadyTyreForce st = steady_tyre_force(t, s, 0, Fz);
    const double c = t.nominal_load_N * t.kx0 / t.relaxation_length_x_m,
                 d = t.contact_damping_x_Ns_per_m;
    const double k = st.fx / v, tau = (k + d) / c;
    EXPECT_NEAR(st.fx / c, t.relaxation_length_x_m * st.fx / (t.nominal_load_N * t.kx0), 1e-12);
    const double dt = 1e-6;
    DeflectionStep ds;
    double t_sim = 0;
    for (double n_tau : {1.0, 2.0, 5.0}) {
      while (t_sim < n_tau * tau - 1e-12) {
        ds = tyre_deflection_step(ds.u, -s * v, st.fx, v, c, d, dt);
        t_sim += dt;
      }
      EXPECT_NEAR(ds.force / st.Fx, 1 - k / (k + d) * std::exp(-n_tau), 0.005) << n_tau << " tau";
    }
    // standstill: the ground creeps 5 mm under a locked wheel in 0.5 s
    DeflectionStep rest;
    const double vN = t.slip_speed_floor_m_per_s;
    const SteadyTyreForce s0 = steady_tyre_force(t, 0, 0, Fz);
    for (int n = 0; n < 5000; ++n) rest = tyre_deflection_step(rest.u, 0.01, s0.fx, vN, c, d, 1e-4);
    EXPECT_NEAR(rest.force, -c * 0.005, 0.01 * c * 0.005);
  }
}

// The optional TMeasy model reproduces its data at pn and 2 pn: initial slope, maximum at its
// slip, sliding level beyond its sliding slip (0.5 %); combined slip stays within the larger
// maximum; and with the same data as the similarity model both give the same peak friction.
TEST(Tyre, TMeasyReproducesItsDataAtBothLoadLevels) {
  for (auto [set_name, t] : tyre_sets()) {
    SCOPED_TRACE(set_name);
    t.model = TyreModel::TMeasy;
    const double pn = t.nominal_load_N;
    for (double r : {1.0, 2.0}) {
      const double Fz = r * pn;
      const TMeasyCurve& c = t.tm_x;
      const double dF0 = (r == 1 ? c.dF0_pn : c.dF0_2pn) * Fz,
                   Fm = (r == 1 ? c.Fm_pn : c.Fm_2pn) * Fz;
      const double sm = r == 1 ? c.sm_pn : c.sm_2pn, Fs = (r == 1 ? c.Fs_pn : c.Fs_2pn) * Fz;
      const double ss = r == 1 ? c.ss_pn : c.ss_2pn;
      EXPECT_NEAR(steady_tyre_force(t, 1e-7, 0, Fz).Fx / 1e-7, dF0, 5e-3 * dF0);
      EXPECT_NEAR(steady_tyre_force(t, sm, 0, Fz).Fx, Fm, 5e-3 * Fm);
      EXPECT_NEAR(steady_tyre_force(t, ss * 1.5, 0, Fz).Fx, Fs, 5e-3 * Fs);
      EXPECT_NEAR(max_over_slip(t, Fz, false), Fm, 5e-3 * Fm);
      EXPECT_NEAR(peak_friction_x(t, Fz), Fm / Fz, 1e-9);
      TyreParams sim = t;  // this set's similarity model, fitted to the same data
      sim.model = TyreModel::Similarity;
      EXPECT_NEAR(peak_friction_x(sim, Fz), Fm / Fz, 2e-3);
      EXPECT_NEAR(peak_friction_y(sim, Fz), peak_friction_y(t, Fz), 2e-3);
    }
    const double Fz = 30000, mu = std::max(peak_friction_x(t, Fz), peak_friction_y(t, Fz));
    for (double sx = -2; sx <= 2; sx += 0.05)
      for (double sy = -2; sy <= 2; sy += 0.05) {
        const SteadyTyreForce f = steady_tyre_force(t, sx, sy, Fz);
        ASSERT_LE(std::hypot(f.Fx, f.Fy), mu * Fz * (1 + 1e-9));
        ASSERT_TRUE(std::isfinite(f.fx) && std::isfinite(f.fy));
      }
  }
}

// Road friction scale (similarity method): at lambda = 0.5 peak and sliding forces halve, the
// initial slope stays (0.2 %).
TEST(Tyre, RoadFrictionScalesPeakAndSlidingButNotTheSlope) {
  for (const auto& [set_name, t] : tyre_sets()) {
    SCOPED_TRACE(set_name);
    for (double Fz : {10000.0, 19620.0, 40000.0}) {
      const double ds = 1e-6;
      EXPECT_NEAR(steady_tyre_force(t, ds, 0, Fz, 0.5).Fx, steady_tyre_force(t, ds, 0, Fz).Fx,
                  2e-3 * steady_tyre_force(t, ds, 0, Fz).Fx);
      EXPECT_NEAR(max_over_slip(t, Fz, true, 0.5), 0.5 * peak_friction_y(t, Fz) * Fz, 2e-3 * Fz);
      EXPECT_NEAR(-steady_tyre_force(t, -2000, 0, Fz, 0.5).Fx, 0.5 * sliding_friction_x(t, Fz) * Fz,
                  2e-3 * Fz);
    }
  }
}
