// The coupled truck and granular cargo (engine/cosim through the study runner): momentum
// conservation, stability over cargo-to-truck mass ratios, convergence in the macro step,
// and granular against rigid cargo where physics says how they must compare.
#include <gtest/gtest.h>

#include <fstream>

#include "cosim/cosim.hpp"
#include "study/study.hpp"

using namespace silodyn;
using nlohmann::json;

namespace {

json paper_truck() {
  std::ifstream in(std::string(SILODYN_SOURCE_DIR) + "/studies/vehicles/paper_truck.json");
  return json::parse(in);
}

// A small granular braking scene: `particles` coarse spheres carrying `mass_kg` in the
// 1-compartment box (density chosen so the bed has the given mass).
json make_scene(int particles, double mass_kg, double speed, double front_Nm, double rear_Nm) {
  const double r = 0.11;
  const double density = mass_kg / (particles * 4.0 / 3.0 * kPi * r * r * r);
  json s = {{"tank", {{"preset", "box-1"}}},
            {"cargo", {{"model", "granular"}, {"particles", particles},
                       {"material", {{"radius_m", r}, {"density_kg_m3", density}, {"radius_spread", 0.05}}}}},
            {"maneuver", {{"type", "braking"}, {"speed_m_s", speed},
                          {"brake_torque_Nm", {{"front", front_Nm}, {"rear", rear_Nm}}}, {"max_time_s", 8}}},
            {"outputs", {{"interval_s", 0.01}}}};
  // Coarse particles: stiffness and damping scaled with the particle mass against the paper's
  // (0.94 kg) keep the paper's contact frequency and damping ratio (the same dt = 1e-4 s
  // resolves a contact) and its static overlap relative to the radius or smaller.
  const double scale = std::max(1.0, density * 4.0 / 3.0 * kPi * r * r * r / 0.94);
  s["cargo"]["material"]["k_n_N_m"] = 1.12e5 * scale;
  s["cargo"]["material"]["k_t_N_m"] = 1.12e5 * scale;
  s["cargo"]["material"]["c_n_Ns_m"] = 0.7 * scale;
  s["cargo"]["material"]["c_t_Ns_m"] = 0.7 * scale;
  return s;
}

io::CaseRecord run(const json& sc, study::BedCache& beds) {
  const study::Study st = study::read_study({{"name", "t"}, {"base", sc}}, scene::ReadContext{});
  return study::run_case(st.cases[0], {&beds, nullptr, {}, {}});
}

double metric(const io::CaseRecord& c, const std::string& name) {
  for (const auto& m : c.metrics)
    if (m.name == name) return m.value;
  ADD_FAILURE() << c.name << ": no metric " << name;
  return NAN;
}

const std::vector<double>& series(const io::CaseRecord& c, const std::string& g, const std::string& n) {
  for (const auto& s : c.series)
    if (s.group == g && s.name == n) return s.values;
  throw std::runtime_error("no series " + g + "/" + n);
}

}  // namespace

// A granular braking case built by hand (truck without drag and rolling resistance), so that
// a test can step the coupling itself and look at the truck between steps. `vx` is given to
// every particle relative to the tank at the start.
struct HandCoupled {
  vehicle::TruckParams tp;
  dem::Tank tank;
  std::unique_ptr<cargo::GranularCargo> cargo;
  std::unique_ptr<vehicle::ManeuverSession> session;
  std::unique_ptr<cosim::Coupler> coupler;
  HandCoupled(double front_Nm, double rear_Nm, double vx, bool inertia_split, study::BedCache& beds) {
    json truck = paper_truck();
    truck["aero"]["drag_area_m2"] = 0.0;
    truck["tyre"]["rolling_resistance"] = 0.0;
    tp = vehicle::truck_from_json(truck);
    json sc = make_scene(150, 4700, 10, front_Nm, rear_Nm);
    sc["vehicle"] = truck;
    const study::Study st = study::read_study({{"name", "m"}, {"base", sc}}, scene::ReadContext{});
    const scene::Scene& s = st.cases[0].scene;
    tank = scene::build_tank(s.tank);
    std::string source;
    dem::DemSettings settings;
    dem::Bed bed = beds.get(tank, scene::fill_spec(s.cargo), s.cargo.material.law, s.solver.settle, settings, source);
    for (auto& v : bed.vx) v = vx;
    cosim::CouplingSettings cs;
    cs.inertia_split = inertia_split;
    cargo = std::make_unique<cargo::GranularCargo>(std::make_unique<dem::DemSystem>(tank, s.cargo.material.law, settings, bed),
                                                   scene::tank_origin_in_dem(tank), cs.inertia_split);
    vehicle::Scenario scn;
    scn.truck = tp;
    scn.record = false;
    scn.dt_s = settings.dt;
    const cosim::SessionCargo sc_cargo = cosim::session_cargo(*cargo);
    scn.cargo = sc_cargo.kind;
    scn.rigid_cargo = sc_cargo.lumped;
    session = std::make_unique<vehicle::ManeuverSession>(scn, vehicle::BrakingManeuver{10.0, front_Nm, rear_Nm, 1.5},
                                                         sc_cargo.static_extra);
    coupler = std::make_unique<cosim::Coupler>(*session, *cargo, cs, 1e6);
  }
  const vehicle::Truck& truck() const { return session->truck(); }
};

// Brakes off, no drag, no rolling resistance, level road: the only horizontal forces on the
// truck-plus-cargo system are the tyres', which carry only what the wheels' spin changes
// need. So the whole vehicle's momentum (from its centre of mass, the cargo where it is now)
// plus the wheels' spin momentum (J omega / r) stays constant while the cargo, thrown forward
// at 1 m/s relative to the tank, sloshes: with the cargo left where it was at rest, the
// centre of mass would miss its 4700 kg m/s.
TEST(Coupled, MomentumOfTruckPlusCargoIsConservedWhileTheCargoSloshes) {
  study::BedCache beds;
  HandCoupled c(0.0, 0.0, 1.0, false, beds);
  const vehicle::Truck& t = c.truck();
  const double m_c = c.cargo->at_rest().mass_kg;
  ASSERT_NEAR(t.vehicle_mass() - t.total_mass(), m_c, 1e-9 * m_c);
  const auto spin = [&] {
    double p = 0;
    for (int k = 0; k < vehicle::kWheels; ++k) {
      const auto& tyre = k < 2 ? c.tp.front.tyre : c.tp.rear.tyre;
      p += tyre.spin_inertia_kg_m2 * tyre.tyres_per_wheel * t.wheels()[k].omega / t.wheels()[k].loaded_radius;
    }
    return p;
  };
  // The whole vehicle's momentum by central differences of its centre of mass over two macro
  // steps.
  const double h = c.coupler->macro_step();
  for (int k = 0; k < 200; ++k) c.coupler->step();  // let the tyres' transient pass (20 ms)
  double x_prev = t.whole_com_W().x();
  c.coupler->step();
  double x_mid = t.whole_com_W().x(), spin_mid = spin();
  double p0 = NAN, worst = 0;
  while (c.coupler->step()) {
    const double x_next = t.whole_com_W().x();
    const double p = t.vehicle_mass() * (x_next - x_prev) / (2 * h) + spin_mid;
    if (std::isnan(p0)) p0 = p;
    worst = std::max(worst, std::abs(p - p0));
    x_prev = x_mid;
    x_mid = x_next;
    spin_mid = spin();
  }
  // The cargo's momentum relative to the tank is m_c x 1 m/s = 4700 kg m/s at the start and
  // goes into the truck when the bed hits the front wall; conservation to 3 % of it.
  EXPECT_LT(worst, 0.03 * m_c * 1.0) << "p0 = " << p0;
  EXPECT_GT(t.time(), 1.4);
}

// Full braking with the cargo sloshing forward: Newton's law for the whole vehicle. With no
// drag and no rolling resistance on a level road, the tyres' longitudinal forces (horizontal,
// along the heading, which stays 0) are the only horizontal forces, so the reported
// longitudinal acceleration (the whole vehicle's, cargo included) times the whole mass equals
// their sum. Without the cargo's own momentum in it, the figure is the truck's alone, about
// 30 % off while the bed is held by the front wall. With and without the inertia split.
TEST(Coupled, ReportedDecelerationIsTheWholeVehiclesWithTheCargo) {
  study::BedCache beds;
  for (const bool split : {false, true}) {
    HandCoupled c(16000.0, 8000.0, 0.0, split, beds);
    const vehicle::Truck& t = c.truck();
    double worst = 0, peak = 0;
    int steps = 0;
    while (c.coupler->step() && t.time() < 1.5) {
      double fx = 0;
      for (const auto& w : t.wheels()) fx += w.Fx;
      const double ma = t.vehicle_mass() * t.longitudinal_accel();
      worst = std::max(worst, std::abs(ma - fx));
      peak = std::max(peak, std::abs(fx));
      ++steps;
    }
    EXPECT_GT(steps, 10000) << "split " << split;
    EXPECT_GT(peak, 0.4 * t.vehicle_mass() * kStandardGravity) << "split " << split;  // it braked
    // 0.5 % of the peak braking force: what the truck's own approximation of its axles'
    // accelerations (bounce and roll relative to the body left out) leaves.
    EXPECT_LT(worst, 0.005 * peak) << "split " << split;
  }
}

// Default coupling (Gauss-Seidel, hold, average, macro step = DEM step) for cargo-to-truck
// mass ratios 0 to 3: every case brakes to a stop without the coupling guard tripping. At
// ratio 3, Jacobi with a 10-step macro step is unstable, and the guard stops it with a message
// naming the fix instead of producing garbage; so is the inertia split.
TEST(Coupled, StableForMassRatiosUpToThreeAndUnstableSettingsAreStopped) {
  study::BedCache beds;
  const double truck_mass = 10310.0;
  for (double ratio : {0.0, 0.5, 1.0, 3.0}) {
    json sc = make_scene(100, std::max(1.0, ratio * truck_mass), 8, 13000, 6500);
    if (ratio == 0.0) sc["cargo"] = {{"model", "none"}};
    const io::CaseRecord c = run(sc, beds);
    EXPECT_EQ(c.status, "ok") << "mass ratio " << ratio << ": " << c.error;
    if (c.status == "ok") {
      EXPECT_GT(metric(c, "stopping_distance"), 0.0);
    }
  }
  json sc = make_scene(100, 3.0 * truck_mass, 8, 13000, 6500);
  sc["solver"] = {{"coupling", {{"scheme", "jacobi"}}}, {"macro_steps", 10}};
  io::CaseRecord c = run(sc, beds);
  EXPECT_EQ(c.status, "failed");
  EXPECT_NE(c.error.find("unstable"), std::string::npos) << c.error;
  EXPECT_NE(c.error.find("gauss_seidel"), std::string::npos) << c.error;
  sc["solver"] = {{"coupling", {{"inertia_split", true}}}};
  c = run(sc, beds);
  EXPECT_EQ(c.status, "failed");
  EXPECT_NE(c.error.find("inertia_split false"), std::string::npos) << c.error;
}

// Macro steps of 1, 2, 5, 10 DEM steps: the stopping distance and the cargo's forward shift
// approach the n = 1 result as H shrinks (errors shrink monotonically, and n = 2 is within
// 1 % of n = 1 for the distance). Brake torques below the wheels' lock: at 16 / 8 kN m the
// front wheels sat at the lock threshold, and whether the second front wheel locked (stopping
// distance 6.9 or 7.5 m) depended on the bed's chaotic response, not on H (measured on 4
// seeds: n = 1 and n = 2 differed by 7.6 % on one of them). At 10 / 5 kN m no wheel locks.
TEST(Coupled, MacroStepConvergesTowardTheSingleStepResult) {
  study::BedCache beds;
  std::vector<double> dist, shift;
  for (int n : {1, 2, 5, 10}) {
    json sc = make_scene(120, 4700, 8, 10000, 5000);
    sc["solver"] = {{"macro_steps", n}};
    const io::CaseRecord c = run(sc, beds);
    ASSERT_EQ(c.status, "ok") << c.error;
    EXPECT_EQ(metric(c, "front_axle_locked"), 0.0) << "n = " << n << ": away from the lock threshold";
    dist.push_back(metric(c, "stopping_distance"));
    shift.push_back(metric(c, "cargo_cog_x_shift"));
  }
  EXPECT_LT(std::abs(dist[1] - dist[0]), 0.01 * dist[0]);
  EXPECT_LE(std::abs(dist[2] - dist[0]), std::abs(dist[3] - dist[0]) + 1e-3 * dist[0]);
  EXPECT_LT(std::abs(shift[3] - shift[0]), 0.25 * std::abs(shift[0]) + 0.01);
}

// Gentle braking (0.2 g, below the bed's friction limit): granular and rigid agree closely.
// Load case 3 with one compartment (above it): the granular cargo moves forward and the rear
// normal load in steady braking drops more than with the rigid cargo. A baffle reduces the
// forward shift in the same case.
TEST(Coupled, GranularMatchesRigidBelowTheFrictionLimitAndSurgesAboveIt) {
  study::BedCache beds;
  const auto pair = [&](json sc) {
    const io::CaseRecord g = run(sc, beds);
    sc["cargo"]["model"] = "rigid";
    const io::CaseRecord r = run(sc, beds);
    EXPECT_EQ(g.status, "ok") << g.error;
    EXPECT_EQ(r.status, "ok") << r.error;
    return std::make_pair(g, r);
  };
  // ~0.2 g: half of LC1's torques.
  auto [g1, r1] = pair(make_scene(200, 4700, 8, 5000, 2500));
  EXPECT_NEAR(metric(g1, "stopping_distance"), metric(r1, "stopping_distance"), 0.01 * metric(r1, "stopping_distance"));
  EXPECT_LT(std::abs(metric(g1, "cargo_cog_x_shift")), 0.03);
  // LC3, one compartment.
  auto [g3, r3] = pair(make_scene(200, 4700, 12, 16000, 8000));
  EXPECT_GT(metric(g3, "cargo_cog_x_shift"), 0.1);
  // The default coupling conserves energy through the interface: the residual stays below
  // 0.1 % of the cargo's energy scale m_c (v0^2 / 2 + g h_tank) even while the cargo surges.
  EXPECT_LT(std::abs(metric(g3, "coupling_energy_residual")), 1e-3 * 4700 * (0.5 * 12 * 12 + kStandardGravity * 1.5));
  // Steady rear load: mean over the last second before the stop, rear wheels (columns 2, 3).
  const auto steady_rear = [](const io::CaseRecord& c) {
    const auto& fz = series(c, "wheels", "Fz");
    const size_t rows = fz.size() / 4, from = rows > 150 ? rows - 150 : 0, to = rows > 50 ? rows - 50 : rows;
    double sum = 0;
    for (size_t i = from; i < to; ++i) sum += fz[4 * i + 2] + fz[4 * i + 3];
    return sum / double(to - from);
  };
  EXPECT_LT(steady_rear(g3), steady_rear(r3) - 500.0);
  json baffled = make_scene(200, 4700, 12, 16000, 8000);
  baffled["tank"] = {{"preset", "box-2"}};
  const io::CaseRecord b3 = run(baffled, beds);
  ASSERT_EQ(b3.status, "ok") << b3.error;
  EXPECT_LT(metric(b3, "cargo_cog_x_shift"), 0.5 * metric(g3, "cargo_cog_x_shift"));
}

// A jammed bed (friction 10 between particles and on the walls) in gentle braking behaves
// like the rigid cargo: same stopping distance within 0.5 %, same rear load within 2 %.
TEST(Coupled, JammedGranularCargoGivesTheRigidResult) {
  study::BedCache beds;
  json sc = make_scene(200, 4700, 8, 5000, 2500);
  sc["cargo"]["material"]["mu"] = 10.0;
  sc["cargo"]["material"]["mu_wall"] = 10.0;
  const io::CaseRecord g = run(sc, beds);
  sc["cargo"]["model"] = "rigid";
  const io::CaseRecord r = run(sc, beds);
  ASSERT_EQ(g.status, "ok") << g.error;
  ASSERT_EQ(r.status, "ok") << r.error;
  EXPECT_NEAR(metric(g, "stopping_distance"), metric(r, "stopping_distance"), 0.005 * metric(r, "stopping_distance"));
  EXPECT_NEAR(metric(g, "min_rear_normal_load"), metric(r, "min_rear_normal_load"), 0.02 * metric(r, "min_rear_normal_load"));
}

// The cargo's energy balance in a coupled braking run (schemas/results.md, cargo/energy): the
// recorded rows satisfy kinetic + elastic + potential - frame_work + damping + friction =
// start + residual, the braking does work on the bed that the contacts dissipate, and the
// residual stays a small part of what was dissipated (5 %; first order in dt).
TEST(Coupled, TheCargosEnergyBalanceIsRecordedAndCloses) {
  study::BedCache beds;
  const io::CaseRecord c = run(make_scene(120, 4700, 8, 10000, 5000), beds);
  ASSERT_EQ(c.status, "ok") << c.error;
  const std::vector<double>& e = series(c, "cargo", "energy");
  ASSERT_EQ(e.size() % 7, 0u);
  const size_t rows = e.size() / 7;
  ASSERT_GT(rows, 100u);
  // The start's energy, from the first row (the ledger starts one DEM step before it).
  const auto total = [&](size_t r) {
    const double* x = &e[7 * r];
    return x[0] + x[1] + x[2] - x[3] + x[4] + x[5] - x[6];
  };
  const double start = total(0), scale = e[7 * (rows - 1) + 4] + e[7 * (rows - 1) + 5];
  ASSERT_GT(scale, 1.0);  // J dissipated
  for (size_t r = 0; r < rows; ++r) EXPECT_NEAR(total(r), start, 1e-9 * scale) << "row " << r;
  const double* last = &e[7 * (rows - 1)];
  EXPECT_GT(last[3], 0.0);  // braking pushes the bed forward: positive work in the tank frame
  for (size_t r = 1; r < rows; ++r) {
    EXPECT_GE(e[7 * r + 4], e[7 * (r - 1) + 4] - 1e-9 * scale) << "damping only grows, row " << r;
    EXPECT_GE(e[7 * r + 5], e[7 * (r - 1) + 5] - 1e-9 * scale) << "friction only grows, row " << r;
  }
  EXPECT_LT(metric(c, "cargo_energy_residual_relative"), 0.05);
  EXPECT_NEAR(metric(c, "cargo_energy_damping"), last[4], 1e-9 * scale);
  EXPECT_NEAR(metric(c, "cargo_energy_friction"), last[5], 1e-9 * scale);
}
