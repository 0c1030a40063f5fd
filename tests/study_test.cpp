// Studies: sweep expansion and case names, defaults, problem lists, the case runner (only what
// a scene needs, failures isolated, cancellation), the bed cache and determinism of a whole
// study across thread counts and schedules.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <mutex>

#include "study/study.hpp"

using namespace silodyn;
using nlohmann::json;

namespace {

study::Study read(const json& j) { return study::read_study(j, scene::ReadContext{}); }

std::vector<std::string> names(const study::Study& s) {
  std::vector<std::string> n;
  for (const auto& c : s.cases) n.push_back(c.name);
  return n;
}

std::vector<scene::Problem> problems_of(const json& j) {
  try {
    read(j);
  } catch (const scene::InvalidInput& e) {
    return e.problems();
  }
  return {};
}

bool has_pointer(const std::vector<scene::Problem>& ps, const std::string& ptr) {
  for (const auto& p : ps)
    if (p.pointer == ptr) return true;
  return false;
}

// A tiny granular braking scene: 60 coarse particles, 3 m/s.
json tiny_base() {
  return json::parse(R"({
    "tank": {"preset": "box-1"},
    "cargo": {"model": "granular", "particles": 60, "material": {"radius_m": 0.12}},
    "maneuver": {"type": "braking", "speed_m_s": 3},
    "outputs": {"interval_s": 0.02}
  })");
}

const io::Series& series(const io::CaseRecord& c, const std::string& group, const std::string& name) {
  for (const auto& s : c.series)
    if (s.group == group && s.name == name) return s;
  throw std::runtime_error("no series " + group + "/" + name);
}

const io::Metric* metric(const io::CaseRecord& c, const std::string& name) {
  for (const auto& m : c.metrics)
    if (m.name == name) return &m;
  return nullptr;
}

}  // namespace

TEST(Sweep, GridIsTheCartesianProductWithTheLastAxisFastestAndLabelledNames) {
  const auto s = read(json::parse(R"({"name": "g", "sweep": {"grid": [
      {"path": "/maneuver/brake_torque_Nm", "values": [{"front": 10000, "rear": 5000}, {"front": 16000, "rear": 8000}], "labels": ["LC1", "LC3"]},
      {"path": "/tank/preset", "values": ["box-1", "box-2"], "labels": ["1comp", "2comp"]},
      {"path": "/cargo/model", "values": ["granular", "rigid"]}]}})"));
  EXPECT_EQ(names(s), (std::vector<std::string>{"LC1-1comp-granular", "LC1-1comp-rigid", "LC1-2comp-granular",
                                                "LC1-2comp-rigid", "LC3-1comp-granular", "LC3-1comp-rigid",
                                                "LC3-2comp-granular", "LC3-2comp-rigid"}));
  const auto& c = s.cases[6];
  EXPECT_EQ(c.index, 6);
  EXPECT_EQ(c.scene.maneuver.braking.rear_brake_torque_Nm, 8000.0);
  EXPECT_EQ(c.scene.tank.preset, "box-2");
  EXPECT_EQ(c.scene.cargo.model, scene::CargoModelKind::Granular);
  EXPECT_EQ(c.parameters.at("/tank/preset"), "box-2");
}

TEST(Sweep, ZipRunsInLockStepAndNumbersGetTheirAxisName) {
  const auto s = read(json::parse(R"({"name": "z", "sweep": {"zip": [
      {"path": "/maneuver/speed_m_s", "values": [20, 12.5], "name": "v"},
      {"path": "/cargo/seed", "values": [1, 2]}]}})"));
  EXPECT_EQ(names(s), (std::vector<std::string>{"v20-seed1", "v12.5-seed2"}));
  EXPECT_EQ(s.cases[1].scene.maneuver.braking.v0_m_s, 12.5);
  EXPECT_EQ(s.cases[1].scene.cargo.seed, 2u);
}

TEST(Sweep, ExplicitCasesAndNoSweepGiveTheNamedCasesOrOneBaseCase) {
  const auto s = read(json::parse(R"({"name": "c", "sweep": {"cases": [
      {"name": "slow", "set": {"/maneuver/speed_m_s": 5}}, {"name": "as-base"}]}})"));
  EXPECT_EQ(names(s), (std::vector<std::string>{"slow", "as-base"}));
  EXPECT_EQ(s.cases[0].scene.maneuver.braking.v0_m_s, 5.0);
  EXPECT_EQ(s.cases[1].scene.maneuver.braking.v0_m_s, 20.0);
  EXPECT_EQ(names(read(json{{"name", "one"}})), std::vector<std::string>{"base"});
}

TEST(Scene, DefaultsAreThePapersAndWritingThemOutReadsBackTheSame) {
  const auto s = read(json{{"name", "d"}});
  const scene::Scene& sc = s.cases[0].scene;
  EXPECT_EQ(sc.cargo.mass_kg, 4700.0);
  EXPECT_EQ(sc.cargo.material.law.k_n, 1.12e5);
  EXPECT_EQ(sc.cargo.material.law.c_n, 0.7);
  EXPECT_EQ(sc.cargo.material.law.mu, 0.5);
  EXPECT_EQ(sc.cargo.material.radius_m, 0.0448);
  EXPECT_EQ(sc.solver.dem_dt_s, 1e-4);
  EXPECT_EQ(sc.maneuver.braking.v0_m_s, 20.0);
  EXPECT_EQ(sc.maneuver.braking.front_brake_torque_Nm, 10000.0);
  EXPECT_EQ(sc.truck.wheelbase_m, 3.1);
  // The defaults-filled JSON is a fixed point: reading it gives the same JSON again.
  const json filled = s.cases[0].scene_json;
  std::vector<scene::Problem> problems;
  const scene::Scene again = scene::read_scene(filled, "", scene::ReadContext{}, problems);
  EXPECT_TRUE(problems.empty());
  EXPECT_EQ(scene::scene_to_json(again), filled);
  // The definition's base is the same but for the contact precision, left to "auto" as given.
  EXPECT_EQ(filled.at("solver").at("contact_precision"), "float32");
  json base = filled;
  base["solver"]["contact_precision"] = "auto";
  EXPECT_EQ(s.definition.at("base"), base);
}

// A study's stored definition reads back to the same cases, also when its sweep changes the
// contact law: the base's "auto" is kept there, since its resolved "float32" would refuse the
// Hertz case; an explicit precision is kept as written.
TEST(Scene, AStudysDefinitionReadsBackWhenItsSweepChangesTheLaw) {
  const auto s = read(json::parse(R"({"name": "law", "sweep": {"grid": [
      {"path": "/cargo/material/contact_model", "values": ["linear", "hertz"]}]}})"));
  ASSERT_EQ(s.cases.size(), 2u);
  EXPECT_EQ(s.cases[0].scene.solver.contact_precision, dem::ContactPrecision::Float32);
  EXPECT_EQ(s.cases[1].scene.solver.contact_precision, dem::ContactPrecision::Double);
  EXPECT_EQ(s.definition.at("base").at("solver").at("contact_precision"), "auto");
  const auto again = read(s.definition);
  ASSERT_EQ(again.cases.size(), 2u);
  for (size_t i = 0; i < 2; ++i) EXPECT_EQ(again.cases[i].scene_json, s.cases[i].scene_json) << i;
  const auto d = read(json::parse(R"({"name": "d", "base": {"solver": {"contact_precision": "double"}}})"));
  EXPECT_EQ(d.definition.at("base").at("solver").at("contact_precision"), "double");
}

// A scene's contact precision defaults to "auto": float32 where the law has a float32 kernel
// (the linear law without rolling resistance) and float resolves its contacts, double where only
// the double kernel runs or the contact is too stiff for float; the
// scene then says what runs, and an explicit choice is kept or refused.
TEST(Scene, ContactPrecisionAutoIsFloat32ForTheLinearLawAndDoubleWhereOnlyDoubleRuns) {
  auto precision = [](const json& base) {
    const auto s = read(json{{"name", "p"}, {"base", base}});
    return std::pair{s.cases[0].scene.solver.contact_precision,
                     s.cases[0].scene_json.at("solver").at("contact_precision").get<std::string>()};
  };
  using dem::ContactPrecision;
  EXPECT_EQ(precision(json::object()), std::pair(ContactPrecision::Float32, std::string("float32")));
  EXPECT_EQ(precision(json::parse(R"({"solver": {"contact_precision": "auto"}})")).first, ContactPrecision::Float32);
  EXPECT_EQ(precision(json::parse(R"({"solver": {"dem_dt_s": 1e-4}})")).first, ContactPrecision::Float32);
  EXPECT_EQ(precision(json::parse(R"({"solver": {"contact_precision": "double"}})")),
            std::pair(ContactPrecision::Double, std::string("double")));
  EXPECT_EQ(precision(json::parse(R"({"cargo": {"material": {"contact_model": "hertz"}}})")),
            std::pair(ContactPrecision::Double, std::string("double")));
  EXPECT_EQ(precision(json::parse(R"({"cargo": {"material": {"rolling_mu": 0.1}}})")).first, ContactPrecision::Double);
  // A contact too stiff for float to resolve its resting overlap (m g / k_n against 2^-23 of
  // 2 r): double. For the default spheres (r 0.0448 m, 2500 kg/m^3) the bound is 8.65e6 N/m;
  // smaller or lighter spheres (here a third of the radius, or a 0.5 size spread) lower it.
  const auto material = [&](const char* m) {  // "auto" steps: these laws are stiffer than 1e-4 s allows
    return precision(json{{"cargo", {{"material", json::parse(m)}}}, {"solver", {{"dem_dt_s", "auto"}}}});
  };
  EXPECT_EQ(material(R"({"k_n_N_m": 8.6e6})").first, ContactPrecision::Float32);
  EXPECT_EQ(material(R"({"k_n_N_m": 8.7e6})"), std::pair(ContactPrecision::Double, std::string("double")));
  EXPECT_EQ(material(R"({"k_n_N_m": 1e10})").first, ContactPrecision::Double);
  EXPECT_EQ(material(R"({"k_n_N_m": 1e6, "radius_m": 0.015})").first, ContactPrecision::Double);
  EXPECT_EQ(material(R"({"k_n_N_m": 1e6, "radius_spread": 0.5})").first, ContactPrecision::Double);
  EXPECT_EQ(material(R"({"k_n_N_m": 5e5, "radius_spread": 0.5})").first, ContactPrecision::Float32);
  // Explicit float32 where only double runs, and an unknown name, are refused with the choices.
  auto ps = problems_of(json::parse(R"({"name": "h", "base": {"cargo": {"material": {"contact_model": "hertz"}},
                                        "solver": {"contact_precision": "float32"}}})"));
  ASSERT_EQ(ps.size(), 1u);
  EXPECT_EQ(ps[0].pointer, "/base/solver/contact_precision");
  EXPECT_NE(ps[0].found.find("Hertz"), std::string::npos) << ps[0].message();
  ps = problems_of(json::parse(R"({"name": "q", "base": {"solver": {"contact_precision": "quad"}}})"));
  ASSERT_EQ(ps.size(), 1u);
  EXPECT_EQ(ps[0].pointer, "/base/solver/contact_precision");
  EXPECT_NE(ps[0].allowed.find("auto"), std::string::npos) << ps[0].message();
}

TEST(Scene, EveryProblemIsListedAtOnceWithItsPointer) {
  const auto ps = problems_of(json::parse(R"({"name": "bad name!", "extra": 1,
      "base": {"cargo": {"mu": 0.3, "material": {"mu": 12, "radius_m": "big"}},
               "maneuver": {"type": "braking", "speed_m_s": -1, "steer_rad": 0.1},
               "solver": {"dem_dt_s": "fast"}}})"));
  for (const char* p : {"/name", "/extra", "/base/cargo/mu", "/base/cargo/material/mu", "/base/cargo/material/radius_m",
                        "/base/maneuver/speed_m_s", "/base/maneuver/steer_rad", "/base/solver/dem_dt_s"})
    EXPECT_TRUE(has_pointer(ps, p)) << p;
  EXPECT_EQ(ps.size(), 8u);
  for (const auto& p : ps) EXPECT_FALSE(p.allowed.empty()) << p.message();
}

TEST(Scene, ImpossibleScenesAreRefusedWithTheLimitAndTheFix) {
  auto ps = problems_of(json::parse(R"({"name": "s", "base": {"cargo": {"material": {"k_n_N_m": 1e9, "k_t_N_m": 1e9}}}})"));
  ASSERT_TRUE(has_pointer(ps, "/base/solver/dem_dt_s"));
  EXPECT_NE(ps[0].found.find("stability limit"), std::string::npos) << ps[0].message();
  EXPECT_NE(ps[0].allowed.find("auto"), std::string::npos);
  // dt "auto" makes the same scene valid, at half the limit.
  const auto s = read(json::parse(R"({"name": "s", "base": {"cargo": {"material": {"k_n_N_m": 1e9, "k_t_N_m": 1e9}},
                                      "solver": {"dem_dt_s": "auto"}}})"));
  const double dt = scene::dem_dt(s.cases[0].scene);
  EXPECT_GT(dt, 0.0);
  EXPECT_LT(dt, 1e-5);
  ps = problems_of(json::parse(R"({"name": "f", "base": {"cargo": {"mass_kg": 60000}}})"));
  EXPECT_TRUE(has_pointer(ps, "/base/cargo/mass_kg"));
  // A sweep value is blamed where it was written, naming the case.
  ps = problems_of(json::parse(R"({"name": "w", "sweep": {"grid": [{"path": "/cargo/material/mu", "values": [0.5, 20]}]}})"));
  ASSERT_EQ(ps.size(), 1u);
  EXPECT_EQ(ps[0].pointer, "/sweep/grid/0/values/1");
  EXPECT_NE(ps[0].found.find("mu20"), std::string::npos);
}

TEST(Scene, TheParticleStepEstimateCountsTheSettleForEveryCaseWithParticles) {
  // what a server's --max-particle-steps budget counts: a rigid case from the settled bed
  // settles one too (it counted 0 before), and the settle runs up to its max_time_s
  const auto one = [](const char* text) { return read(json::parse(text)).cases[0].scene; };
  const scene::Scene g = one(R"({"name": "g", "base": {"cargo": {"particles": 1000},
      "maneuver": {"type": "braking", "max_time_s": 4}, "solver": {"dem_dt_s": 1e-4, "settle": {"max_time_s": 6}}}})");
  EXPECT_DOUBLE_EQ(scene::estimated_particle_steps(g), 1000.0 * (6.0 + 4.0) / 1e-4);
  const scene::Scene r = one(R"({"name": "r", "base": {"cargo": {"model": "rigid", "particles": 1000},
      "maneuver": {"type": "braking", "max_time_s": 4}, "solver": {"dem_dt_s": 1e-4, "settle": {"max_time_s": 6}}}})");
  EXPECT_DOUBLE_EQ(scene::estimated_particle_steps(r), 1000.0 * 6.0 / 1e-4);
  const scene::Scene u = one(R"({"name": "u", "base": {"cargo": {"model": "rigid", "mass_kg": 4700,
      "rigid_mass_properties": "uniform_fill"}}})");
  EXPECT_EQ(scene::estimated_particle_steps(u), 0.0);  // no DEM at all
  // a count that follows from the mass is capped as cargo.particles is
  const auto ps = problems_of(json::parse(R"({"name": "sand", "base": {"cargo": {"mass_kg": 4700,
      "material": {"radius_m": 0.001}}, "solver": {"dem_dt_s": "auto"}}})"));
  ASSERT_TRUE(has_pointer(ps, "/base/cargo/mass_kg"));
  EXPECT_NE(ps[0].allowed.find("at most 2e+07 particles"), std::string::npos) << ps[0].message();
}

TEST(CaseRunner, EveryMetricAndSeriesACaseRecordsIsOneMetricNamesAndSeriesLayoutList) {
  // metric_names is what a convergence plan's "metrics" are checked against: a metric the
  // runner records but the list lacks would be refused in a plan
  const json rigid = {{"model", "rigid"}, {"rigid_mass_properties", "uniform_fill"}};
  const json granular = json::parse(R"({"model": "granular", "particles": 60,
      "material": {"radius_m": 0.12, "k_n_N_m": 1.12e6, "k_t_N_m": 1.12e6, "c_n_Ns_m": 7, "c_t_Ns_m": 7}})");
  const std::vector<std::pair<json, json>> cases = {
      {rigid, {{"type", "braking"}, {"speed_m_s", 10}}},
      {rigid, {{"type", "lane_change"}, {"speed_m_s", 15}}},
      {rigid, {{"type", "steady_circle"}, {"max_time_s", 8}}},
      {rigid, {{"type", "step_steer"}}},
      {granular, {{"type", "braking"}, {"speed_m_s", 4}}},
      {granular, {{"type", "tank_deceleration"}, {"duration_s", 0.2}}}};
  for (const auto& [cargo, maneuver] : cases) {
    const study::Study st = read({{"name", "m"}, {"base", {{"cargo", cargo}, {"maneuver", maneuver}}}});
    const io::StudyRecord rec = study::run_study(st, study::RunOptions{});
    const io::CaseRecord& c = rec.cases.at(0);
    ASSERT_EQ(c.status, "ok") << maneuver.dump() << ": " << c.error;
    const std::vector<std::string> listed = study::metric_names(st.cases[0].scene);
    EXPECT_GE(c.metrics.size(), 3u) << maneuver.dump();
    for (const auto& m : c.metrics)
      EXPECT_NE(std::find(listed.begin(), listed.end(), m.name), listed.end()) << m.name << " in " << maneuver.dump();
    // and series_layout, what a plan's "series" are checked against: every recorded series, with its columns
    const std::vector<io::Series> layout = study::series_layout(st.cases[0].scene);
    EXPECT_GE(c.series.size(), 2u) << maneuver.dump();
    for (const auto& x : c.series) {
      const auto it = std::find_if(layout.begin(), layout.end(),
                                   [&](const io::Series& l) { return l.group == x.group && l.name == x.name; });
      ASSERT_NE(it, layout.end()) << x.group << "/" << x.name << " in " << maneuver.dump();
      EXPECT_EQ(it->column_names, x.column_names) << x.group << "/" << x.name;
    }
  }
}

TEST(CaseRunner, RigidUniformFillBuildsNoDemAndGranularRecordsWhatItRanWith) {
  json j = {{"name", "parts"}, {"base", tiny_base()}};
  j["sweep"] = json::parse(R"({"cases": [{"name": "rigid", "set": {"/cargo/model": "rigid", "/cargo/rigid_mass_properties": "uniform_fill"}},
                                         {"name": "granular"}]})");
  const auto s = read(j);
  study::BedCache beds;
  const io::CaseRecord rigid = study::run_case(s.cases[0], {&beds, nullptr, {}, {}});
  const io::CaseRecord gran = study::run_case(s.cases[1], {&beds, nullptr, {}, {}});
  ASSERT_EQ(rigid.status, "ok") << rigid.error;
  ASSERT_EQ(gran.status, "ok") << gran.error;
  const json rc = json::parse(rigid.components), gc = json::parse(gran.components);
  for (const auto& c : rc) EXPECT_EQ(c.get<std::string>().rfind("dem:", 0), std::string::npos) << c;
  for (const auto& c : rc) EXPECT_EQ(c.get<std::string>().rfind("bed:", 0), std::string::npos) << c;
  EXPECT_NE(std::find(gc.begin(), gc.end(), "dem:linear"), gc.end());
  EXPECT_NE(std::find(gc.begin(), gc.end(), "dem:tangential_history"), gc.end());
  EXPECT_NE(std::find(gc.begin(), gc.end(), "bed:settled"), gc.end());
  EXPECT_EQ(rigid.particles, 0u);
  EXPECT_EQ(gran.particles, 60u);
  EXPECT_EQ(rigid.particle_steps_per_s, 0.0);
  EXPECT_GT(gran.particle_steps_per_s, 0.0);
  ASSERT_NE(metric(gran, "stopping_distance"), nullptr);
  ASSERT_NE(metric(gran, "cargo_cog_x_shift"), nullptr);
  EXPECT_EQ(metric(rigid, "cargo_cog_x_shift"), nullptr);
  // Braking pushes the cargo forward (+x in the tank frame).
  EXPECT_GT(metric(gran, "cargo_cog_x_shift")->value, 0.0);
}

TEST(CaseRunner, RigidEquivalentHasTheSettledBedsMassAndCentreOfMass) {
  json j = {{"name", "eq"}, {"base", tiny_base()}};
  j["sweep"] = json::parse(R"({"cases": [{"name": "granular"}, {"name": "rigid", "set": {"/cargo/model": "rigid"}}]})");
  const auto s = read(j);
  study::BedCache beds;
  const io::CaseRecord gran = study::run_case(s.cases[0], {&beds, nullptr, {}, {}});
  const io::CaseRecord rigid = study::run_case(s.cases[1], {&beds, nullptr, {}, {}});
  ASSERT_EQ(rigid.status, "ok") << rigid.error;
  EXPECT_NE(rigid.components.find("cargo:rigid(settled_bed)"), std::string::npos) << rigid.components;
  // The rigid cog is the bed's at rest; the granular bed starts there (first sample: 0.02 s into
  // the brake ramp, where the bed has barely moved: 1 mm).
  const auto& rc = series(rigid, "cargo", "cog").values;
  const auto& gcog = series(gran, "cargo", "cog").values;
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(rc[k], gcog[k], 1e-3) << k;
  // Static check at the first sample: the cargo weighs on the tank with m g (within the small
  // braking ramp and bed vibration: 3 %).
  const auto& rw = series(rigid, "cargo", "wrench").values;
  const double mass = 60 * 2500.0 * 4.0 / 3.0 * kPi * 0.12 * 0.12 * 0.12;
  EXPECT_NEAR(-rw[2], mass * kStandardGravity, 0.03 * mass * kStandardGravity);
}

TEST(Study, AFailingCaseIsIsolatedAndTheOthersRun) {
  json j = {{"name", "iso"}, {"base", tiny_base()}};
  j["sweep"] = json::parse(R"({"cases": [{"name": "ok1"},
      {"name": "unsettled", "set": {"/solver/settle": {"min_time_s": 0, "max_time_s": 0.001}}},
      {"name": "ok2", "set": {"/cargo/model": "none"}}]})");
  const auto s = read(j);
  study::RunOptions o;
  o.threads = 2;
  const io::StudyRecord r = study::run_study(s, o);
  ASSERT_EQ(r.cases.size(), 3u);
  EXPECT_EQ(r.cases[0].status, "ok") << r.cases[0].error;
  EXPECT_EQ(r.cases[1].status, "failed");
  EXPECT_NE(r.cases[1].error.find("overlap"), std::string::npos) << r.cases[1].error;
  EXPECT_TRUE(r.cases[1].metrics.empty());
  EXPECT_EQ(r.cases[2].status, "ok") << r.cases[2].error;
}

TEST(Study, CancelledBeforeStartMarksEveryCaseCancelled) {
  const auto s = read({{"name", "c"}, {"base", tiny_base()}});
  std::atomic<bool> cancel{true};
  study::RunOptions o;
  o.cancel = &cancel;
  const io::StudyRecord r = study::run_study(s, o);
  ASSERT_EQ(r.cases.size(), 1u);
  EXPECT_EQ(r.cases[0].status, "cancelled");
  EXPECT_FALSE(r.cases[0].error.empty());
}

TEST(Study, ResultsAreIdenticalOnOneAndTwoThreadsAndInShards) {
  json j = {{"name", "det"}, {"base", tiny_base()}};
  j["sweep"] = json::parse(R"({"grid": [{"path": "/cargo/seed", "values": [1, 2]}, {"path": "/cargo/model", "values": ["granular", "rigid"]}]})");
  const auto s = read(j);
  study::RunOptions one, two, shard;
  one.threads = 1;
  two.threads = 2;
  shard.threads = 2;
  shard.shard_index = 2;
  shard.shard_count = 2;
  const io::StudyRecord a = study::run_study(s, one), b = study::run_study(s, two), c = study::run_study(s, shard);
  ASSERT_EQ(a.cases.size(), 4u);
  ASSERT_EQ(c.cases.size(), 2u);
  EXPECT_EQ(c.shard, "2/2");
  for (size_t i = 0; i < a.cases.size(); ++i) {
    ASSERT_EQ(a.cases[i].status, "ok") << a.cases[i].error;
    EXPECT_EQ(a.cases[i].time, b.cases[i].time);
    ASSERT_EQ(a.cases[i].series.size(), b.cases[i].series.size());
    for (size_t k = 0; k < a.cases[i].series.size(); ++k)
      EXPECT_EQ(a.cases[i].series[k].values, b.cases[i].series[k].values) << a.cases[i].name << " " << a.cases[i].series[k].name;
    EXPECT_EQ(a.cases[i].metrics, b.cases[i].metrics);
  }
  EXPECT_EQ(c.cases[0].index, 1);
  EXPECT_EQ(c.cases[0].series, a.cases[1].series);
  EXPECT_EQ(c.cases[1].series, a.cases[3].series);
}

TEST(BedCache, ADistinctBedIsSettledOnceAndComesBackFromDisk) {
  const std::string dir = (std::filesystem::temp_directory_path() / ("silodyn-beds-" + std::to_string(getpid()))).string();
  const auto s = read({{"name", "b"}, {"base", tiny_base()}});
  const scene::Scene& sc = s.cases[0].scene;
  const dem::Tank tank = scene::build_tank(sc.tank);
  dem::DemSettings settings;
  std::string source;
  dem::Bed first, second, third;
  {
    study::BedCache cache(dir);
    first = cache.get(tank, scene::fill_spec(sc.cargo), sc.cargo.material.law, sc.solver.settle, settings, source);
    EXPECT_EQ(source, "settled");
    second = cache.get(tank, scene::fill_spec(sc.cargo), sc.cargo.material.law, sc.solver.settle, settings, source);
    EXPECT_EQ(source, "memory");
  }
  study::BedCache fresh(dir);
  third = fresh.get(tank, scene::fill_spec(sc.cargo), sc.cargo.material.law, sc.solver.settle, settings, source);
  EXPECT_EQ(source, "disk");
  EXPECT_EQ(first.x, second.x);
  EXPECT_EQ(first.x, third.x);
  EXPECT_EQ(first.vz, third.vz);
  std::filesystem::remove_all(dir);
}

TEST(CaseRunner, SnapshotsHoldEveryParticleInTheTankFrameFromTimeZero) {
  json base = tiny_base();
  base["maneuver"] = {{"type", "tank_deceleration"}, {"deceleration_g", 0.4}, {"duration_s", 0.2}};
  base["outputs"]["snapshots_interval_s"] = 0.1;
  const auto s = read({{"name", "snap"}, {"base", base}});
  study::BedCache beds;
  const io::CaseRecord r = study::run_case(s.cases[0], {&beds, nullptr, {}, {}});
  ASSERT_EQ(r.status, "ok") << r.error;
  ASSERT_EQ(r.snapshots.size(), 3u);  // t = 0, 0.1, 0.2
  EXPECT_EQ(r.snapshots[0].time_s, 0.0);
  EXPECT_NEAR(r.snapshots[2].time_s, 0.2, 1e-12);
  const dem::Tank tank = scene::build_tank(s.cases[0].scene.tank);
  for (const auto& snap : r.snapshots) {
    ASSERT_EQ(snap.position.size(), 3u * 60);
    ASSERT_EQ(snap.radius.size(), 60u);
    // Tank frame: origin at the floor centre, so every particle is above the floor (z > 0) and
    // below the roof (z < height).
    for (size_t i = 0; i < 60; ++i) {
      EXPECT_GT(snap.position[3 * i + 2], 0.0f);
      EXPECT_LT(snap.position[3 * i + 2], float(tank.hi.z() - tank.lo.z()));
    }
  }
  EXPECT_NE(r.components.find("snapshots"), std::string::npos);
}

TEST(Study, SkippedCasesAreLeftOutAndEveryRunCaseIsHandedToTheRecordCallback) {
  json j = {{"name", "resume"}, {"base", tiny_base()}};
  j["sweep"] = json::parse(R"({"grid": [{"path": "/cargo/model", "values": ["granular", "rigid", "none"]}]})");
  const auto s = read(j);
  study::RunOptions o;
  o.threads = 2;
  o.skip = {1};
  std::mutex m;
  std::vector<io::CaseRecord> handed;
  std::vector<int> finished_events_after_record;
  o.on_case_record = [&](const io::CaseRecord& c) {
    std::lock_guard<std::mutex> lock(m);
    handed.push_back(c);
  };
  o.on_progress = [&](const study::ProgressEvent& e) {
    if (e.kind != study::ProgressEvent::CaseFinished) return;
    std::lock_guard<std::mutex> lock(m);
    bool seen = false;
    for (const auto& c : handed) seen = seen || c.index == e.case_index;
    finished_events_after_record.push_back(seen);
  };
  const io::StudyRecord r = study::run_study(s, o);
  ASSERT_EQ(r.cases.size(), 2u);
  EXPECT_EQ(r.cases[0].index, 0);
  EXPECT_EQ(r.cases[1].index, 2);
  EXPECT_EQ(r.case_count, 3);
  ASSERT_EQ(handed.size(), 2u);
  for (const auto& c : handed) EXPECT_EQ(c, r.cases[c.index == 0 ? 0 : 1]);
  EXPECT_EQ(finished_events_after_record, (std::vector<int>{1, 1}));

  // A callback that throws (a checkpoint that cannot be written) does not stop the other
  // cases, and run_study reports it once they are done.
  study::RunOptions bad;
  bad.threads = 1;
  int calls = 0;
  bad.on_case_record = [&](const io::CaseRecord&) {
    ++calls;
    throw Error("checkpoint", "disk full");
  };
  EXPECT_THROW(study::run_study(s, bad), Error);
  EXPECT_EQ(calls, 3);
}

TEST(Scene, ASubmittedStudyCannotNameFilesOnTheServer) {
  scene::ReadContext server;
  server.files_allowed = false;
  const auto problems = [&](const json& base) {
    try {
      study::read_study({{"name", "x"}, {"base", base}}, server);
    } catch (const scene::InvalidInput& e) {
      return e.problems();
    }
    return std::vector<scene::Problem>{};
  };
  json by_path = tiny_base();
  by_path["vehicle"] = "../../studies/vehicles/paper_truck.json";
  auto p = problems(by_path);
  ASSERT_EQ(p.size(), 1u);
  EXPECT_EQ(p[0].pointer, "/base/vehicle");
  EXPECT_NE(p[0].found.find("cannot name files"), std::string::npos) << p[0].found;
  json mesh = tiny_base();
  mesh["tank"] = {{"shape", "mesh"}, {"stl_file", "/etc/passwd"}};
  p = problems(mesh);
  ASSERT_FALSE(p.empty());
  EXPECT_TRUE(has_pointer(p, "/base/tank/stl_file"));
  json by_name = tiny_base();
  by_name["vehicle"] = "paper_truck";
  EXPECT_TRUE(problems(by_name).empty());
  // The same file path is fine from the command line (relative to the study's directory).
  by_path["vehicle"] = std::string(SILODYN_SOURCE_DIR) + "/studies/vehicles/paper_truck.json";
  EXPECT_TRUE(problems_of({{"name", "x"}, {"base", by_path}}).empty());
}

TEST(BedCache, ACancelReachesACaseWhileItsBedIsStillSettling) {
  const std::string dir = (std::filesystem::temp_directory_path() / ("silodyn-beds-cancel-" + std::to_string(getpid()))).string();
  std::filesystem::remove_all(dir);
  const auto s = read({{"name", "b"}, {"base", tiny_base()}});
  study::BedCache cache(dir);
  std::atomic<bool> cancel{true};
  study::CaseContext ctx;
  ctx.beds = &cache;
  ctx.cancel = &cancel;
  const io::CaseRecord r = study::run_case(s.cases[0], ctx);
  EXPECT_EQ(r.status, "cancelled") << r.error;
  // The settle was abandoned (at its first poll), so no bed was stored: a cancel does not wait
  // for the whole settle.
  EXPECT_FALSE(std::filesystem::exists(dir) && !std::filesystem::is_empty(dir));
  // The cache is not poisoned: the next asker settles the bed.
  cancel = false;
  const io::CaseRecord ok = study::run_case(s.cases[0], ctx);
  EXPECT_EQ(ok.status, "ok") << ok.error;
  EXPECT_FALSE(std::filesystem::is_empty(dir));
  std::filesystem::remove_all(dir);
}

TEST(Study, RecordedInvalidCasesAreKeptNotRunAndWrittenAsRefused) {
  json j = {{"name", "rec"}, {"base", tiny_base()}};
  j["sweep"] = json::parse(R"({"cases": [{"name": "ok"},
      {"name": "mu-out-of-range", "set": {"/cargo/material/mu": 20}},
      {"name": "too-stiff", "set": {"/cargo/material/k_n_N_m": 1e9}},
      {"name": "stiff-auto", "set": {"/cargo/material/k_n_N_m": 1e9, "/solver/dem_dt_s": "auto", "/maneuver/max_time_s": 0.05}}]})");
  // The default refuses the study, listing the problems of both bad cases.
  const auto refused_whole = problems_of(j);
  EXPECT_TRUE(has_pointer(refused_whole, "/sweep/cases/1/set/~1cargo~1material~1mu"));
  EXPECT_TRUE(has_pointer(refused_whole, "/base/solver/dem_dt_s"));
  j["invalid_cases"] = "record";
  const auto s = read(j);
  ASSERT_EQ(names(s), (std::vector<std::string>{"ok", "mu-out-of-range", "too-stiff", "stiff-auto"}));
  EXPECT_EQ(s.invalid_cases, study::InvalidCases::Record);
  EXPECT_EQ(s.definition.at("invalid_cases"), "record");
  EXPECT_EQ(s.refused_count(), 2);
  EXPECT_FALSE(s.cases[0].refused());
  ASSERT_EQ(s.cases[1].problems.size(), 1u);
  EXPECT_EQ(s.cases[1].problems[0].pointer, "/sweep/cases/1/set/~1cargo~1material~1mu");
  EXPECT_EQ(s.cases[1].problems[0].found, "20");
  EXPECT_EQ(s.cases[1].scene_json.at("cargo").at("material").at("mu"), 20) << "a refused scene is kept as written";
  ASSERT_EQ(s.cases[2].problems.size(), 1u);
  const std::string stiff = s.cases[2].refusal();
  for (const char* part : {"/base/solver/dem_dt_s", "stability limit", "k_t = 1e+09", "\"auto\""})
    EXPECT_NE(stiff.find(part), std::string::npos) << part << " not in " << stiff;
  EXPECT_FALSE(s.cases[3].refused());

  // Study-level problems still refuse the study.
  json dup = j;
  dup["sweep"]["cases"][1]["name"] = "ok";
  EXPECT_FALSE(problems_of(dup).empty());
  json bad_base = j;
  bad_base["base"]["cargo"]["material"]["mu"] = 20;
  EXPECT_TRUE(has_pointer(problems_of(bad_base), "/base/cargo/material/mu"));
  json bad_value = j;
  bad_value["invalid_cases"] = "skip";
  EXPECT_TRUE(has_pointer(problems_of(bad_value), "/invalid_cases"));

  std::vector<study::ProgressEvent> events;
  std::mutex m;
  study::RunOptions o;
  o.threads = 2;
  o.on_progress = [&](const study::ProgressEvent& e) {
    std::lock_guard<std::mutex> lock(m);
    events.push_back(e);
  };
  const io::StudyRecord r = study::run_study(s, o);
  ASSERT_EQ(r.cases.size(), 4u);
  EXPECT_EQ(r.cases[0].status, "ok") << r.cases[0].error;
  EXPECT_EQ(r.cases[1].status, "refused");
  EXPECT_EQ(r.cases[1].error, s.cases[1].refusal());
  EXPECT_TRUE(r.cases[1].series.empty());
  EXPECT_TRUE(r.cases[1].metrics.empty());
  EXPECT_EQ(r.cases[1].components, "[]");
  EXPECT_EQ(r.cases[2].status, "refused");
  EXPECT_EQ(r.cases[3].status, "ok") << r.cases[3].error;
  for (const auto& e : events)
    if (e.case_index == 1 || e.case_index == 2) {
      EXPECT_NE(e.kind, study::ProgressEvent::CaseStarted) << "a refused case never starts";
      if (e.kind == study::ProgressEvent::CaseFinished) {
        EXPECT_EQ(e.status, "refused");
      }
    }
  // The file holds them; shards merge into the single run's record.
  const auto dir = std::filesystem::temp_directory_path() / ("silodyn-refused-" + std::to_string(getpid()));
  std::filesystem::create_directories(dir);
  io::write_results((dir / "whole.h5").string(), r);
  const io::StudyRecord back = io::read_results((dir / "whole.h5").string());
  EXPECT_EQ(back.cases[2].status, "refused");
  EXPECT_EQ(back.cases[2].error, r.cases[2].error);
  study::RunOptions s1 = o, s2 = o;
  s1.shard_index = 1, s1.shard_count = 2, s2.shard_index = 2, s2.shard_count = 2;
  s1.on_progress = s2.on_progress = nullptr;
  const io::StudyRecord merged = io::merge_results({study::run_study(s, s2), study::run_study(s, s1)});
  ASSERT_EQ(merged.cases.size(), 4u);
  for (size_t i = 0; i < 4; ++i) {
    EXPECT_EQ(merged.cases[i].status, r.cases[i].status);
    EXPECT_EQ(merged.cases[i].error, r.cases[i].error);
    EXPECT_EQ(merged.cases[i].series, r.cases[i].series);
  }
  const json summary = study::summary_json(back);
  EXPECT_EQ(summary["cases"][1]["status"], "refused");
  std::filesystem::remove_all(dir);
}

// Regression (issue 7, one particle): a single sphere in the braking truck. Its settled bed
// used to be a sphere caught at the bottom of a bounce, and its knock on the front wall (about
// 100 x its weight) stopped the run as "the explicit coupling is unstable" with the fix
// "solver.macro_steps 1 -> 1". Now it runs, and the knock is in the results.
TEST(CaseRunner, ASingleSphereInABrakingTruckRunsThroughItsKnockOnTheWall) {
  const auto s = read(json::parse(R"({"name": "one", "base": {"tank": {"preset": "box-1"},
      "cargo": {"model": "granular", "particles": 1}, "maneuver": {"type": "braking", "speed_m_s": 20},
      "outputs": {"interval_s": 0.001}}})"));
  const io::CaseRecord r = study::run_case(s.cases[0], {});
  ASSERT_EQ(r.status, "ok") << r.error;
  const io::Series& w = series(r, "cargo", "wrench");
  double f_max = 0;
  for (size_t i = 0; i < w.rows(); ++i) f_max = std::max(f_max, std::hypot(w.values[6 * i], w.values[6 * i + 1], w.values[6 * i + 2]));
  const double weight = 2500 * 4.0 / 3.0 * kPi * std::pow(0.0448, 3) * kStandardGravity;
  EXPECT_GT(f_max, 20 * weight) << "no knock: the sphere did not reach the front wall";
  ASSERT_NE(metric(r, "cargo_cog_x_shift"), nullptr);
  EXPECT_GT(metric(r, "cargo_cog_x_shift")->value, 1.0) << "it rolls to the front wall";
}

// Stops of the DEM and failures of the fill say what to change in the study file, not in the
// engine's API (guards.max_overlap_fraction, max_fill_height_fraction, zeta).
TEST(CaseRunner, AStoppedCaseKeepsTheSnapshotsTakenBeforeItStopped) {
  // 60 soft spheres of 0.12 m braked from 4 m/s: the overlap guard stops the run at 0.85 s.
  // The snapshots until then are what shows why; they were dropped with the failure.
  const auto s = read(json::parse(R"({"name": "stop", "base": {"tank": {"preset": "box-1"},
      "cargo": {"model": "granular", "particles": 60, "seed": 2, "material": {"radius_m": 0.12}},
      "maneuver": {"type": "braking", "speed_m_s": 4},
      "outputs": {"interval_s": 0.01, "snapshots_interval_s": 0.2}}})"));
  const io::CaseRecord c = study::run_case(s.cases[0], {});
  ASSERT_EQ(c.status, "failed");
  ASSERT_NE(c.error.find("maneuver: t = "), std::string::npos) << c.error;
  ASSERT_GE(c.snapshots.size(), 2u);
  for (size_t k = 0; k < c.snapshots.size(); ++k) {
    EXPECT_NEAR(c.snapshots[k].time_s, 0.2 * double(k), 1e-9);
    EXPECT_EQ(c.snapshots[k].radius.size(), 60u);
  }
  EXPECT_LE(c.snapshots.back().time_s, c.simulated_time_s);
  EXPECT_TRUE(c.metrics.empty());  // a failed case's metrics stay out
}

TEST(CaseRunner, StopsAndFillFailuresNameTheStudyKeysToChange) {
  json j = {{"name", "msg"}, {"invalid_cases", "record"}};
  j["base"] = json::parse(R"({"tank": {"preset": "box-1"}, "cargo": {"model": "granular", "particles": 400},
      "maneuver": {"type": "braking", "speed_m_s": 5}, "outputs": {"interval_s": 0.01}})");
  j["sweep"] = json::parse(R"({"cases": [
      {"name": "soft", "set": {"/cargo/material/k_n_N_m": 1e4}},
      {"name": "too-full", "set": {"/cargo": {"model": "granular", "mass_kg": 8400, "material": {"radius_m": 0.098}}}},
      {"name": "macro-100", "set": {"/solver/macro_steps": 100}}]})");
  const auto s = read(j);
  const io::CaseRecord soft = study::run_case(s.cases[0], {});
  EXPECT_EQ(soft.status, "failed");
  for (const char* part : {"settling the bed (400 particles, tank box-1)", "overlap", "exceeds the limit 0.25",
                           "cargo.material.k_n_N_m (now 1e+04 N/m)", "solver.settle.drag_rate_1_s"})
    EXPECT_NE(soft.error.find(part), std::string::npos) << part << " not in " << soft.error;
  EXPECT_EQ(soft.error.find("guards."), std::string::npos) << soft.error;
  const io::CaseRecord full = study::run_case(s.cases[1], {});
  EXPECT_EQ(full.status, "failed");
  for (const char* part : {"filling the tank (box-1)", "only", "cargo.mass_kg", "about 35 %"})
    EXPECT_NE(full.error.find(part), std::string::npos) << part << " not in " << full.error;
  EXPECT_EQ(full.error.find("max_fill_height_fraction"), std::string::npos) << full.error;
  ASSERT_TRUE(s.cases[2].refused());
  EXPECT_NE(s.cases[2].refusal().find("macro_steps <= 89 at dem_dt_s 0.0001 s"), std::string::npos)
      << s.cases[2].refusal();
}

// Scenes that could only fail late, or never end, are refused by validate with the key to
// change: a rigid uniform fill larger than the tank (50 t in the 9 m^3 box passed and ran with
// its centre of mass far above the roof), particles wider than a compartment (the fill's
// "35 %" message pointed elsewhere), and dem_dt_s "auto" picking a step below the 1e-7 s a
// number may have (a run that would never finish).
TEST(StudyRead, ScenesThatCannotRunAreRefusedBeforeRunning) {
  json big = tiny_base();
  big["cargo"] = {{"model", "rigid"}, {"mass_kg", 50000}, {"rigid_mass_properties", "uniform_fill"}};
  auto p = problems_of({{"name", "x"}, {"base", big}});
  ASSERT_TRUE(has_pointer(p, "/base/cargo/mass_kg")) << (p.empty() ? "" : p[0].found);
  EXPECT_NE(p[0].found.find("more than the tank's"), std::string::npos) << p[0].found;
  big["cargo"]["mass_kg"] = 13000;  // 8.7 m^3 at 1500 kg/m^3: fits
  EXPECT_TRUE(problems_of({{"name", "x"}, {"base", big}}).empty());

  json narrow = tiny_base();
  narrow["tank"] = {{"shape", "box"}, {"length_m", 3.0}, {"width_m", 2.0}, {"height_m", 1.5}, {"compartments", 20}};
  narrow["cargo"]["material"]["radius_m"] = 0.1;  // 0.2 m across, compartments 0.15 m long
  p = problems_of({{"name", "x"}, {"base", narrow}});
  ASSERT_TRUE(has_pointer(p, "/base/cargo/material/radius_m"));
  EXPECT_NE(p[0].found.find("compartments"), std::string::npos) << p[0].found;

  json tiny_dt = tiny_base();
  tiny_dt["cargo"]["material"] = {{"radius_m", 1e-4}, {"k_n_N_m", 1e9}};
  tiny_dt["cargo"]["particles"] = 10;
  tiny_dt["solver"] = {{"dem_dt_s", "auto"}};
  p = problems_of({{"name", "x"}, {"base", tiny_dt}});
  ASSERT_TRUE(has_pointer(p, "/base/solver/dem_dt_s"));
}

// Settings that contradict each other are refused with the key to change: a sweep axis that
// overwrites an earlier axis's path (two case names, one scene), a settle whose minimum time
// is longer than its maximum (it failed later with "not at rest"), and a mesh tank a thousand
// times too large (an STL in millimetres without stl_scale settled for 35 s, then failed).
TEST(StudyRead, ContradictorySettingsAreRefused) {
  json st = {{"name", "x"}, {"base", tiny_base()},
             {"sweep", {{"grid", json::array({{{"path", "/maneuver/speed_m_s"}, {"values", {3, 4}}},
                                              {{"path", "/maneuver/speed_m_s"}, {"values", {5}}}})}}}};
  auto p = problems_of(st);
  ASSERT_TRUE(has_pointer(p, "/sweep/grid/1/path")) << (p.empty() ? "" : p[0].found);
  st["sweep"]["grid"][1]["path"] = "/maneuver";  // contains the first axis's path
  st["sweep"]["grid"][1]["values"] = json::array({{{"type", "braking"}}});
  EXPECT_TRUE(has_pointer(problems_of(st), "/sweep/grid/1/path"));
  st["sweep"]["grid"][1] = {{"path", "/maneuver/max_time_s"}, {"values", {5}}};  // another part: fine
  EXPECT_TRUE(problems_of(st).empty());
  // one case setting a key inside another's value: the object's keys come sorted, so the file's
  // order could not say which wins
  json nested = {{"name", "x"}, {"base", tiny_base()},
                 {"sweep", {{"cases", json::array({{{"name", "a"}, {"set", {{"/maneuver/speed_m_s", 5},
                                                                            {"/maneuver", {{"type", "braking"}}}}}}})}}}};
  EXPECT_TRUE(has_pointer(problems_of(nested), "/sweep/cases/0/set/~1maneuver~1speed_m_s"));
  // a sweep into a parameter of a vehicle given by name (the default) says to give it inline
  json named = {{"name", "x"}, {"base", tiny_base()},
                {"sweep", {{"grid", json::array({{{"path", "/vehicle/sprung/mass_kg"}, {"values", {9000}}}})}}}};
  const auto np = problems_of(named);
  ASSERT_FALSE(np.empty());
  EXPECT_NE(np[0].found.find("given by name"), std::string::npos) << np[0].found;
  EXPECT_NE(np[0].allowed.find("inline"), std::string::npos) << np[0].allowed;
  // an unknown key with a '/' in it is named by its escaped token, not as a path that exists
  json tilde = {{"name", "x"}, {"base", tiny_base()},
                {"sweep", {{"grid", json::array({{{"path", "/cargo~1model"}, {"values", {"none"}}}})}}}};
  const auto tp = problems_of(tilde);
  ASSERT_FALSE(tp.empty());
  EXPECT_NE(tp[0].found.find("/cargo~1model: unknown key"), std::string::npos) << tp[0].found;

  json settle = tiny_base();
  settle["solver"] = {{"settle", {{"min_time_s", 5}, {"max_time_s", 1}}}};
  EXPECT_TRUE(has_pointer(problems_of({{"name", "x"}, {"base", settle}}), "/base/solver/settle/min_time_s"));

  const std::string stl = (std::filesystem::temp_directory_path() / ("silodyn-mm-" + std::to_string(getpid()) + ".stl")).string();
  {
    const Vec3 lo(0, 0, 0), hi(3000, 2000, 1500);  // the paper box in millimetres
    std::vector<dem::StlTriangle> t;
    const auto quad = [&](Vec3 a, Vec3 b, Vec3 c, Vec3 d) { t.push_back({a, b, c}), t.push_back({a, c, d}); };
    const Vec3 p000 = lo, p100(hi.x(), 0, 0), p110(hi.x(), hi.y(), 0), p010(0, hi.y(), 0);
    const Vec3 p001(0, 0, hi.z()), p101(hi.x(), 0, hi.z()), p111 = hi, p011(0, hi.y(), hi.z());
    quad(p000, p010, p110, p100), quad(p001, p101, p111, p011), quad(p000, p100, p101, p001);
    quad(p010, p011, p111, p110), quad(p000, p001, p011, p010), quad(p100, p110, p111, p101);
    dem::write_stl_binary(stl, t);
  }
  json mesh = tiny_base();
  mesh["tank"] = {{"shape", "mesh"}, {"stl_file", stl}};
  p = problems_of({{"name", "x"}, {"base", mesh}});
  ASSERT_TRUE(has_pointer(p, "/base/tank/stl_scale"));
  mesh["tank"]["stl_scale"] = 0.001;
  EXPECT_FALSE(has_pointer(problems_of({{"name", "x"}, {"base", mesh}}), "/base/tank/stl_scale"));
  // a mesh that cannot be a tank (one triangle: open) is refused at its file, with the mesh's
  // own "allowed" (it was /base/tank, "allowed" given twice)
  dem::write_stl_binary(stl, {{Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(0, 1, 0)}});
  mesh["tank"].erase("stl_scale");
  p = problems_of({{"name", "x"}, {"base", mesh}});
  ASSERT_TRUE(has_pointer(p, "/base/tank/stl_file"));
  for (const auto& q : p) {
    if (q.pointer == "/base/tank/stl_file") {
      EXPECT_EQ(q.message().find("(allowed: a tank that can be built)"), std::string::npos) << q.message();
    }
  }
  std::filesystem::remove(stl);
}

// Settings that have no effect are notes, not problems: the study runs, and validate / run say
// which keys do nothing (a Hertz law's k_n_N_m, ISO 3888-1's offset on ISO 3888-2, a baffle
// height with one compartment, a mass for cargo "none"), once each, where they were written.
TEST(StudyRead, SettingsWithoutEffectAreNotedNotRefused) {
  json base = tiny_base();
  base["cargo"]["material"]["contact_model"] = "hertz";
  base["cargo"]["material"]["k_n_N_m"] = 1e6;
  base["tank"]["baffle_height_fraction"] = 0.5;  // box-1: one compartment
  const study::Study st = read({{"name", "x"}, {"base", base},
                                {"sweep", {{"grid", json::array({{{"path", "/maneuver/speed_m_s"}, {"values", {3, 4}}}})}}}});
  ASSERT_EQ(st.cases.size(), 2u);
  std::vector<std::string> where;
  for (const auto& n : st.notes) where.push_back(n.pointer);
  EXPECT_EQ(where, (std::vector<std::string>{"/base/cargo/material/k_n_N_m", "/base/tank/baffle_height_fraction"}));
  json lane = tiny_base();
  lane["maneuver"] = {{"type", "lane_change"}, {"standard", "iso3888-2"}, {"speed_m_s", 10}, {"iso1_offset_m", 3}};
  lane["cargo"] = {{"model", "none"}, {"mass_kg", 3000}};
  const study::Study st2 = read({{"name", "x"}, {"base", lane}});
  where.clear();
  for (const auto& n : st2.notes) where.push_back(n.pointer);
  EXPECT_EQ(where, (std::vector<std::string>{"/base/cargo/mass_kg", "/base/maneuver/iso1_offset_m"}));
  EXPECT_TRUE(read({{"name", "x"}, {"base", tiny_base()}}).notes.empty());
  // A base key that only some cases leave unused is used by the others: no note. (A sweep that
  // switches one case to cargo "none" on a base with particles.)
  const study::Study mixed = read({{"name", "x"}, {"base", tiny_base()},
                                   {"sweep", {{"grid", json::array({{{"path", "/cargo/model"}, {"values", {"granular", "none"}}}})}}}});
  EXPECT_TRUE(mixed.notes.empty()) << mixed.notes.size() << (mixed.notes.empty() ? "" : ": " + mixed.notes[0].pointer);
}

// A swept vehicle name is recorded in the definition as the file's content; an unlabelled grid
// axis keeps the names' labels, so the definition reruns the same case names (an object value
// would otherwise be labelled by its position: vehicle1).
TEST(StudyRead, ADefinitionWithASweptVehicleRereadsToTheSameCases) {
  const auto st = read(json::parse(R"({"name": "g", "base": {"cargo": {"model": "none"}},
      "sweep": {"grid": [{"path": "/vehicle", "values": ["paper_truck"]},
                         {"path": "/maneuver/speed_m_s", "values": [10, 20]}]}})"));
  const json& axis = st.definition.at("sweep").at("grid").at(0);
  ASSERT_TRUE(axis.at("values").at(0).is_object());
  EXPECT_EQ(axis.at("labels"), json::array({"paper_truck"}));
  const auto again = read(st.definition);
  ASSERT_EQ(again.cases.size(), st.cases.size());
  for (size_t k = 0; k < st.cases.size(); ++k) {
    EXPECT_EQ(again.cases[k].name, st.cases[k].name);
    EXPECT_EQ(again.cases[k].scene_json, st.cases[k].scene_json);
  }
}

// The output estimate counts the rows the runner records: a row every round(interval / step)
// steps, on the DEM step for the tank deceleration (which has no truck: macro_steps does not
// apply to it), so it is an upper bound.
TEST(Scene, TheOutputEstimateCountsTheRowsTheRunnerRecords) {
  const auto bytes = [](const char* base) {
    return scene::estimated_output_bytes(read(json{{"name", "o"}, {"base", json::parse(base)}}).cases[0].scene);
  };
  // a truck step of 1 ms and an interval of 1.49 ms: a row every step, 10,000 over 10 s
  const double truck = bytes(R"({"cargo": {"model": "rigid", "rigid_mass_properties": "uniform_fill"},
      "maneuver": {"type": "braking", "max_time_s": 10}, "outputs": {"interval_s": 1.49e-3}})");
  EXPECT_GE(truck, 10000 * scene::kSeriesBytesPerRow);
  EXPECT_LE(truck, 10010 * scene::kSeriesBytesPerRow);
  // the tank deceleration at 1e-5 s: 2e5 rows and snapshots whatever macro_steps says
  const char* tank = R"({"cargo": {"particles": 200, "material": {"radius_m": 0.05}}, "tank": {"preset": "box-1"},
      "maneuver": {"type": "tank_deceleration", "duration_s": 2}, "solver": {"dem_dt_s": 1e-5, "macro_steps": MS},
      "outputs": {"interval_s": 1e-5, "snapshots_interval_s": 1e-5}})";
  std::string one = tank, many = tank;
  one.replace(one.find("MS"), 2, "1");
  many.replace(many.find("MS"), 2, "1000");
  EXPECT_EQ(bytes(one.c_str()), bytes(many.c_str()));
  EXPECT_GE(bytes(one.c_str()), 2e5 * (scene::kSeriesBytesPerRow + 200 * 28.0));
}
