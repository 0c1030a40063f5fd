// Convergence plans (engine/convergence): expansion into cases, problems located in the plan,
// and the analysis checked on records with known errors (exact values), then one small plan
// run end to end.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>

#include "convergence/convergence.hpp"

namespace {

using nlohmann::json;
using namespace silodyn;

json tiny_base() {
  // Stiff enough that every seed's fill stays within the overlap guard.
  return json::parse(R"({
    "tank": {"preset": "box-1"},
    "cargo": {"model": "granular", "particles": 60,
              "material": {"radius_m": 0.12, "k_n_N_m": 1.12e6, "k_t_N_m": 1.12e6, "c_n_Ns_m": 7, "c_t_Ns_m": 7}},
    "maneuver": {"type": "braking", "speed_m_s": 4},
    "outputs": {"interval_s": 0.01}
  })");
}

json plan_json() {
  return {{"name", "p"},
          {"base", tiny_base()},
          {"ladders", json::parse(R"([
            {"name": "dem_dt", "path": "/solver/dem_dt_s", "values": [2.5e-5, 5e-5, 1e-4]},
            {"name": "scheme", "path": "/solver/coupling/scheme", "values": ["gauss_seidel", "jacobi"]}])")},
          {"seeds", {2, 3}}};
}

std::vector<std::string> case_names(const convergence::Plan& p) {
  std::vector<std::string> n;
  for (const auto& c : p.study.cases) n.push_back(c.name);
  return n;
}

io::CaseRecord record(const std::string& name, int index, std::vector<std::pair<std::string, double>> metrics,
                      std::vector<double> speed) {
  io::CaseRecord c;
  c.name = name;
  c.index = index;
  c.status = "ok";
  for (size_t i = 0; i < speed.size(); ++i) c.time.push_back(0.1 * double(i));
  c.series.push_back({"vehicle", "speed", "m/s", "", 1, {}, speed});
  for (auto& [m, v] : metrics) c.metrics.push_back({m, v, "m", ""});
  return c;
}

// The problems read_plan refuses j with (a failure if it reads it).
std::vector<scene::Problem> plan_problems(const json& j) {
  try {
    convergence::read_plan(j, scene::ReadContext{});
  } catch (const scene::InvalidInput& e) {
    return e.problems();
  }
  ADD_FAILURE() << "the plan was read: " << j.dump().substr(0, 200);
  return {};
}

std::vector<std::string> pointers(const std::vector<scene::Problem>& ps) {
  std::vector<std::string> out;
  for (const auto& p : ps) out.push_back(p.pointer);
  return out;
}

}  // namespace

TEST(ConvergencePlan, ReferenceSeedsAndOneRungPerFurtherValue) {
  const auto plan = convergence::read_plan(plan_json(), scene::ReadContext{});
  EXPECT_EQ(case_names(plan), (std::vector<std::string>{"reference", "seed-2", "seed-3", "dem_dt-5e-05", "dem_dt-0.0001",
                                                        "scheme-jacobi"}));
  ASSERT_EQ(plan.rungs.size(), plan.study.cases.size());
  // The reference takes the first value of every ladder; a rung changes only its own ladder.
  const auto& ref = plan.study.cases[0].scene;
  EXPECT_DOUBLE_EQ(ref.solver.dem_dt_s, 2.5e-5);
  EXPECT_EQ(ref.solver.coupling.scheme, cosim::Scheme::GaussSeidel);
  const auto& dt = plan.study.cases[4].scene;
  EXPECT_DOUBLE_EQ(dt.solver.dem_dt_s, 1e-4);
  EXPECT_EQ(dt.solver.coupling.scheme, cosim::Scheme::GaussSeidel);
  const auto& jac = plan.study.cases[5].scene;
  EXPECT_DOUBLE_EQ(jac.solver.dem_dt_s, 2.5e-5);
  EXPECT_EQ(jac.solver.coupling.scheme, cosim::Scheme::Jacobi);
  EXPECT_EQ(plan.study.cases[1].scene.cargo.seed, 2u);
  EXPECT_EQ(plan.study.cases[1].scene.solver.dem_dt_s, 2.5e-5);
  EXPECT_DOUBLE_EQ(plan.rungs[4].numeric, 1e-4);
  EXPECT_EQ(plan.rungs[4].ladder, "dem_dt");
  // Braking defaults: the metrics and series a braking user reads first.
  EXPECT_EQ(plan.metrics.front(), "stopping_distance");
  EXPECT_EQ(plan.series.front().label, "vehicle/speed");
}

// base_rung adds the base as written: the error at a study's own settings, which differ from
// the reference in several ladders at once (here the DEM step and the contact precision).
TEST(ConvergencePlan, TheBaseRungIsTheBaseAsWrittenNotTheReference) {
  json j = plan_json();
  j["base"]["solver"] = {{"dem_dt_s", 1e-4}};
  j["ladders"].push_back(json::parse(R"({"name": "precision", "path": "/solver/contact_precision",
                                         "values": ["double", "float32"]})"));
  j["base_rung"] = true;
  const auto plan = convergence::read_plan(j, scene::ReadContext{});
  EXPECT_EQ(case_names(plan), (std::vector<std::string>{"reference", "seed-2", "seed-3", "base", "dem_dt-5e-05",
                                                        "dem_dt-0.0001", "scheme-jacobi", "precision-float32"}));
  ASSERT_EQ(plan.rungs.size(), plan.study.cases.size());
  EXPECT_EQ(plan.rungs[3].ladder, "base");
  const auto& base = plan.study.cases[3].scene;
  EXPECT_DOUBLE_EQ(base.solver.dem_dt_s, 1e-4);  // the base's, not the reference's 2.5e-5
  EXPECT_EQ(base.solver.contact_precision, dem::ContactPrecision::Float32);  // "auto" for the linear law
  EXPECT_EQ(base.cargo.seed, plan.study.cases[0].scene.cargo.seed);
  const auto& ref = plan.study.cases[0].scene;
  EXPECT_DOUBLE_EQ(ref.solver.dem_dt_s, 2.5e-5);
  EXPECT_EQ(ref.solver.contact_precision, dem::ContactPrecision::Double);
  // The analysis: the base's error against the reference, outside the seeds' spread and the
  // ladders' orders (records with known values; seeds 30.1 and 29.9 around 30.0).
  {
    json k = j;
    k["metrics"] = {"stopping_distance"};
    k["series"] = {"vehicle/speed"};
    const auto p2 = convergence::read_plan(k, scene::ReadContext{});
    const std::vector<double> speed = {10, 8, 6, 4, 2, 0};
    io::StudyRecord rec;
    rec.name = "p";
    const std::vector<std::pair<std::string, double>> values = {
        {"reference", 30.0}, {"seed-2", 30.1}, {"seed-3", 29.9}, {"base", 30.5}, {"dem_dt-5e-05", 30.2},
        {"dem_dt-0.0001", 30.4}, {"scheme-jacobi", 30.0}, {"precision-float32", 30.05}};
    for (size_t i = 0; i < values.size(); ++i)
      rec.cases.push_back(record(values[i].first, int(i), {{"stopping_distance", values[i].second}}, speed));
    rec.case_count = int(rec.cases.size());
    const auto rep = convergence::analyse(p2, rec);
    ASSERT_EQ(rep.rungs.size(), values.size());
    EXPECT_EQ(rep.rungs[3].rung.ladder, "base");
    EXPECT_NEAR(rep.rungs[3].error.at("stopping_distance"), 0.5, 1e-12);
    EXPECT_TRUE(std::isnan(rep.rungs[3].order.at("stopping_distance")));  // no ladder to take an order in
    EXPECT_EQ(rep.seeds, 2);                                               // the base is not a seed
    EXPECT_NEAR(rep.seed_std.at("stopping_distance"), 0.1, 1e-12);
    EXPECT_NE(convergence::markdown(rep).find("| base | base | the base as written |"), std::string::npos);
  }
  // Off by default; a ladder cannot take the rung's name; base_rung must be a boolean.
  j.erase("base_rung");
  EXPECT_EQ(convergence::read_plan(j, scene::ReadContext{}).study.cases.size(), 7u);
  for (const json& bad : {json::parse(R"({"base_rung": "yes"})"),
                          json::parse(R"({"ladders": [{"name": "base", "path": "/solver/macro_steps", "values": [1, 2]}]})")}) {
    json b = plan_json();
    b.update(bad);
    try {
      convergence::read_plan(b, scene::ReadContext{});
      FAIL() << "accepted " << bad.dump();
    } catch (const scene::InvalidInput& e) {
      std::set<std::string> ptrs;
      for (const auto& p : e.problems()) ptrs.insert(p.pointer);
      EXPECT_TRUE(ptrs.count(bad.contains("base_rung") ? "/base_rung" : "/ladders/0/name")) << e.what();
    }
  }
}

TEST(ConvergencePlan, ProblemsPointAtTheLadderValueThatCausedThem) {
  json j = plan_json();
  j["ladders"][0]["values"] = {2.5e-5, 5e-5, 0.5};  // 0.5 s: far above the stability limit
  j["ladders"][1]["name"] = "dem_dt";               // a second ladder with the same name
  j["colour"] = "red";
  try {
    convergence::read_plan(j, scene::ReadContext{});
    FAIL() << "an invalid plan was accepted";
  } catch (const scene::InvalidInput& e) {
    std::set<std::string> ptrs;
    for (const auto& p : e.problems()) ptrs.insert(p.pointer);
    EXPECT_TRUE(ptrs.count("/colour")) << e.what();
    EXPECT_TRUE(ptrs.count("/ladders/1/name")) << e.what();
  }
  j = plan_json();
  j["ladders"][0]["values"] = {2.5e-5, 5e-5, 0.5};
  try {
    convergence::read_plan(j, scene::ReadContext{});
    FAIL() << "a rung above the stability limit was accepted";
  } catch (const scene::InvalidInput& e) {
    bool found = false;
    for (const auto& p : e.problems())
      found = found || (p.pointer.rfind("/ladders/0/values/2", 0) == 0 && p.found.find("dem_dt-0.5") != std::string::npos);
    EXPECT_TRUE(found) << e.what();
  }
}

TEST(ConvergenceAnalysis, ErrorsOrdersAndSeedSpreadAreExactOnKnownRecords) {
  json j = plan_json();
  j["ladders"][0]["values"] = {1e-5, 2e-5, 4e-5, 8e-5};
  j["metrics"] = {"stopping_distance"};
  j["series"] = {"vehicle/speed"};
  const auto plan = convergence::read_plan(j, scene::ReadContext{});
  // Cases: reference, seed-2, seed-3, dem_dt-2e-05, dem_dt-4e-05, dem_dt-8e-05, scheme-jacobi.
  // A second-order ladder: error = C h^2 with C = 1e8 m/s^2 -> 0.04 m, 0.16 m, 0.64 m (the
  // reference's own error C h0^2 is part of its value).
  const std::vector<double> base_speed = {10, 8, 6, 4, 2, 0};
  std::vector<double> seed_speed = base_speed;
  seed_speed[2] = 6.3;
  io::StudyRecord r;
  r.name = "p";
  r.case_count = 7;
  r.cases.push_back(record("reference", 0, {{"stopping_distance", 30.0}}, base_speed));
  r.cases.push_back(record("seed-2", 1, {{"stopping_distance", 30.01}}, seed_speed));
  r.cases.push_back(record("seed-3", 2, {{"stopping_distance", 29.99}}, base_speed));
  const double C = 1e8, h0 = 1e-5;
  for (int k = 1; k <= 3; ++k) {
    const double h = h0 * std::pow(2.0, k);
    std::vector<double> speed = base_speed;
    for (auto& v : speed) v *= 1.0 + 0.01 * k;  // relative RMS error 0.01 k
    r.cases.push_back(record("dem_dt-" + std::string(k == 1 ? "2e-05" : k == 2 ? "4e-05" : "8e-05"), 2 + k,
                             {{"stopping_distance", 30.0 + C * (h * h - h0 * h0)}}, speed));
  }
  r.cases.push_back(record("scheme-jacobi", 6, {}, base_speed));  // metric missing: NaN, not 0
  const auto rep = convergence::analyse(plan, r);
  ASSERT_EQ(rep.rungs.size(), 7u);
  const auto& d2 = rep.rungs[3];
  const auto& d4 = rep.rungs[4];
  const auto& d8 = rep.rungs[5];
  EXPECT_NEAR(d2.error.at("stopping_distance"), C * (4e-10 - 1e-10), 1e-9);
  EXPECT_NEAR(d4.rel_error.at("stopping_distance"), C * (16e-10 - 1e-10) / 30.0, 1e-9);
  EXPECT_TRUE(std::isnan(d2.order.at("stopping_distance")));  // needs a previous rung
  // Errors against the reference are C (h^2 - h0^2): the observed order tends to 2 from above.
  const double p4 = std::log((16.0 - 1) / (4.0 - 1)) / std::log(2.0);
  const double p8 = std::log((64.0 - 1) / (16.0 - 1)) / std::log(2.0);
  EXPECT_NEAR(d4.order.at("stopping_distance"), p4, 1e-9);
  EXPECT_NEAR(d8.order.at("stopping_distance"), p8, 1e-9);
  EXPECT_NEAR(d2.rel_rms.at("vehicle/speed"), 0.01, 1e-12);
  EXPECT_NEAR(d8.rel_rms.at("vehicle/speed"), 0.03, 1e-12);
  EXPECT_NEAR(d8.order_rms.at("vehicle/speed"), std::log(3.0 / 2.0) / std::log(2.0), 1e-9);
  EXPECT_TRUE(std::isnan(rep.rungs[6].error.at("stopping_distance")));
  {  // a metric the reference did not record: the table says why its column is empty
    io::StudyRecord no_ref_metric = r;
    no_ref_metric.cases[0].metrics.clear();
    const std::string m = convergence::markdown(convergence::analyse(plan, no_ref_metric));
    EXPECT_NE(m.find("`stopping_distance`: the reference did not record it"), std::string::npos) << m;
    EXPECT_EQ(convergence::markdown(rep).find("did not record"), std::string::npos);
  }
  // Seeds: std of {30, 30.01, 29.99} = 0.01 (two passes: exact to rounding); the seed's speed
  // differs in one sample.
  EXPECT_EQ(rep.seeds, 2);
  EXPECT_NEAR(rep.seed_std.at("stopping_distance"), 0.01, 1e-12);
  double sr = 0;
  for (double v : base_speed) sr += v * v;
  EXPECT_NEAR(rep.seed_rel_rms.at("vehicle/speed"), 0.3 / std::sqrt(sr), 1e-12);
  const std::string md = convergence::markdown(rep);
  EXPECT_NE(md.find("| dem_dt-8e-05 |"), std::string::npos) << md;
  EXPECT_NE(md.find("p=" + format_number(p8, 2)), std::string::npos) << md;
  EXPECT_NE(md.find("seed spread (std of 3 runs)"), std::string::npos) << md;
  // the ladder's errors, 0.03 m and more, against a band of 0.028 m (the seed reruns are within it)
  EXPECT_EQ(md.find("| ~", md.find("| dem_dt-2e-05 |")), std::string::npos) << md;
  EXPECT_NE(md.find("| seed-2 | seed | 2 | ok | 0 | 0 | ~0.01"), std::string::npos) << md;
  // Ten times the spread (std 0.1, band 2 sqrt(2) 0.1 = 0.28 m): the 0.03 m and 0.15 m errors are
  // chaos (~), and an order from either is noise, so none is printed; 0.63 m stands out.
  r.cases[1].metrics[0].value = 30.1;
  r.cases[2].metrics[0].value = 29.9;
  const std::string md_wide = convergence::markdown(convergence::analyse(plan, r));
  EXPECT_NE(md_wide.find("| ~0.03 (0.1 %) |"), std::string::npos) << md_wide;
  EXPECT_NE(md_wide.find("| ~0.15 (0.5 %) |"), std::string::npos) << md_wide;
  EXPECT_NE(md_wide.find("| 0.63 (2.1 %) |"), std::string::npos) << md_wide;  // (no p= after it)
  EXPECT_EQ(d8.series_span, 1.0);
  EXPECT_FALSE(d8.identical);
  {  // a rung that is the reference bit for bit (a setting without effect on the scene)
    io::StudyRecord same = r;
    same.cases[6] = same.cases[0];
    same.cases[6].name = "scheme-jacobi";
    same.cases[6].index = 6;
    const auto rs = convergence::analyse(plan, same);
    EXPECT_TRUE(rs.rungs[6].identical);
    EXPECT_FALSE(rs.rungs[1].identical);  // seed-2 differs
    const std::string m = convergence::markdown(rs);
    EXPECT_NE(m.find("`scheme-jacobi`: every metric and series bit for bit the reference's"), std::string::npos) << m;
    EXPECT_EQ(convergence::markdown(rep).find("bit for bit"), std::string::npos);
  }
  // A rung whose series end early (here at 0.2 of the reference's 0.5 s) is not compared: over
  // the little it shares with the reference it would read as close.
  {
    io::StudyRecord shorter = r;
    auto& c8 = shorter.cases[5];
    c8.time.resize(3);
    c8.series[0].values.resize(3);
    const auto rs = convergence::analyse(plan, shorter);
    EXPECT_NEAR(rs.rungs[5].series_span, 0.4, 1e-12);
    EXPECT_TRUE(std::isnan(rs.rungs[5].rel_rms.at("vehicle/speed")));
    const std::string m = convergence::markdown(rs);
    EXPECT_NE(m.find("| dem_dt-8e-05 | 0 | 40 % (not compared) |"), std::string::npos) << m;
  }
  // Identical runs have no spread at all (the one-pass formula left 2^-12 of 12469 N).
  for (int k : {1, 2}) r.cases[size_t(k)].metrics[0].value = 12469.099203644273;
  r.cases[0].metrics[0].value = 12469.099203644273;
  EXPECT_EQ(convergence::analyse(plan, r).seed_std.at("stopping_distance"), 0.0);
  r.cases[0].metrics[0].value = 30.0;
  // a rerun that failed is not one of the runs the spread is over (the label counted it)
  r.cases[2].status = "failed";
  r.cases[2].metrics.clear();
  r.cases[2].error = "maneuver: t = 0.2 s, particle 3: overlap too large";
  const std::string md_failed = convergence::markdown(convergence::analyse(plan, r));
  EXPECT_NE(md_failed.find("seed spread (std of 2 runs, of 3 started)"), std::string::npos) << md_failed;
  // and the table says why the rerun has no values
  EXPECT_NE(md_failed.find("- `seed-3`: failed: maneuver: t = 0.2 s, particle 3: overlap too large"), std::string::npos)
      << md_failed;
}

TEST(ConvergenceRun, ASmallPlanRunsAndWritesOneGroupPerRung) {
  json j = plan_json();
  j["ladders"] = json::parse(R"([{"name": "macro_steps", "path": "/solver/macro_steps", "values": [1, 4, 16]}])");
  j["base"]["solver"] = {{"dem_dt_s", 5e-5}};
  j.erase("seeds");
  const auto plan = convergence::read_plan(j, scene::ReadContext{});
  study::RunOptions o;
  o.threads = 2;
  const io::StudyRecord rec = study::run_study(plan.study, o);
  const auto rep = convergence::analyse(plan, rec);
  ASSERT_EQ(rep.rungs.size(), 3u);
  for (const auto& r : rep.rungs) ASSERT_EQ(r.status, "ok") << r.rung.case_name << ": " << r.message;
  // The coupling is first order in the macro step: the truck's peak pitch moves with it (by
  // 3.4e-6 and 1.2e-5 rad in either contact precision). The stopping distance is not used: on 60
  // particles its error is chaos, of either sign at macro steps 2, 4, 8, 16 in both precisions.
  const double e4 = std::abs(rep.rungs[1].error.at("peak_pitch_angle"));
  const double e16 = std::abs(rep.rungs[2].error.at("peak_pitch_angle"));
  EXPECT_GT(e4, 0.0);
  EXPECT_GT(e16, 2 * e4);
  EXPECT_GT(rep.rungs[1].rel_rms.at("wheels/Fz:RL"), 0.0);
  const auto path = std::filesystem::temp_directory_path() / ("silodyn-conv-" + std::to_string(getpid()) + ".h5");
  convergence::write_report(path.string(), rec, rep);
  const io::StudyRecord back = io::read_results(path.string());
  EXPECT_EQ(back.cases.size(), 3u);
  std::filesystem::remove(path);
}

TEST(ConvergencePlan, EveryDefaultMetricOfALaneChangeIsOneItsResultsHold) {
  // max_path_deviation_m was a default that no lane change recorded (its rungs showed "-")
  json j = plan_json();
  j["base"] = json::parse(R"({"cargo": {"model": "rigid", "rigid_mass_properties": "uniform_fill"},
                               "maneuver": {"type": "lane_change"}})");
  j["ladders"] = json::parse(R"([{"name": "truck_dt", "path": "/solver/truck_dt_s", "values": [5e-4, 1e-3]}])");
  j.erase("seeds");
  const auto plan = convergence::read_plan(j, scene::ReadContext{});
  ASSERT_FALSE(plan.metrics.empty());
  study::Study one = plan.study;
  one.cases.resize(1);
  const io::StudyRecord rec = study::run_study(one, study::RunOptions{});
  ASSERT_EQ(rec.cases.at(0).status, "ok") << rec.cases[0].error;
  for (const std::string& m : plan.metrics) {
    if (m.rfind("cargo_", 0) == 0) continue;  // granular cargo's (this case is rigid)
    bool found = false;
    for (const auto& cm : rec.cases[0].metrics) found = found || cm.name == m;
    EXPECT_TRUE(found) << m;
  }
}

TEST(ConvergencePlan, MetricsNoCaseRecordsAndUnknownSeedKeysAreRefusedWithTheirPointer) {
  json j = plan_json();
  j["metrics"] = {"stopping_distance", "nonexistent_metric", "peak_roll_angle"};  // the last: a lane change's
  j["seeds"] = json::parse(R"({"path": "/cargo/seed", "values": [2], "x": 1})");
  // checked with the plan's own keys, before the metrics
  EXPECT_EQ(pointers(plan_problems(j)), (std::vector<std::string>{"/seeds/x"}));
  j["seeds"] = {2};
  const auto ps = plan_problems(j);
  ASSERT_EQ(pointers(ps), (std::vector<std::string>{"/metrics/1", "/metrics/2"}));
  EXPECT_NE(ps[0].allowed.find("mfdd"), std::string::npos) << ps[0].message();
  // the defaults keep what applies: a rigid plan has no cargo metrics
  j.erase("metrics");
  j["base"]["cargo"] = json::parse(R"({"model": "rigid", "rigid_mass_properties": "uniform_fill"})");
  const auto plan = convergence::read_plan(j, scene::ReadContext{});
  EXPECT_EQ(std::count(plan.metrics.begin(), plan.metrics.end(), "cargo_cog_x_shift"), 0);
  EXPECT_EQ(std::count(plan.metrics.begin(), plan.metrics.end(), "stopping_distance"), 1);
}

TEST(ConvergencePlan, SeriesNoCaseRecordsAreRefusedWithTheirPointer) {
  // each of these was accepted, and its column printed "-"
  json j = plan_json();
  j["series"] = {"vehicle/speed", "vehicle/nonexistent", "wheels/Fz:ZZ", "wheels/Fz", "vehicle/speed:x", "cargo/cog:y"};
  const auto ps = plan_problems(j);
  ASSERT_EQ(pointers(ps), (std::vector<std::string>{"/series/1", "/series/2", "/series/3", "/series/4"}));
  EXPECT_NE(ps[0].found.find("no case of this plan records vehicle/nonexistent"), std::string::npos) << ps[0].message();
  EXPECT_NE(ps[1].found.find("no column ZZ"), std::string::npos) << ps[1].message();
  EXPECT_NE(ps[2].found.find("needs one"), std::string::npos) << ps[2].message();
  EXPECT_NE(ps[0].allowed.find("wheels/Fz:FL|FR|RL|RR"), std::string::npos) << ps[0].message();
  // a rigid plan has no granular cargo series: cargo/kinetic_energy is refused there
  j["series"] = {"cargo/kinetic_energy"};
  j["base"]["cargo"] = json::parse(R"({"model": "rigid", "rigid_mass_properties": "uniform_fill"})");
  EXPECT_EQ(pointers(plan_problems(j)), (std::vector<std::string>{"/series/0"}));
}

TEST(ConvergencePlan, AScenePathNoSceneHasIsReportedAtEachLadderValueWithTheKey) {
  json j = plan_json();
  j["ladders"] = json::parse(R"([{"name": "a", "path": "/solver/nonexistent", "values": [1, 2]}])");
  j.erase("seeds");
  const auto ps = plan_problems(j);
  // the reference's problem at the ladder's first value (it was "/ladders"), each naming the key once
  ASSERT_EQ(pointers(ps), (std::vector<std::string>{"/ladders/0/values/0", "/ladders/0/values/1"}));
  EXPECT_EQ(ps[0].found, "case reference, /solver/nonexistent: unknown key");
  EXPECT_EQ(ps[1].found, "case a-2, /solver/nonexistent: unknown key");
}

// A bad first value of a ladder is in every case but its own ladder's later rungs (the seeds',
// the other ladders'): it is reported once, at that value, not at each case it spoils.
TEST(ConvergencePlan, ABadFirstValueIsReportedOnceAtItsLadder) {
  json j = plan_json();
  j["ladders"][0]["values"][0] = -2.5e-5;
  const auto ps = plan_problems(j);
  ASSERT_EQ(pointers(ps), (std::vector<std::string>{"/ladders/0/values/0"})) << ps.size();
  EXPECT_NE(ps[0].found.find("case reference"), std::string::npos) << ps[0].found;
  // a later value of the same ladder is its own rung's problem
  j = plan_json();
  j["ladders"][0]["values"][1] = -5e-5;
  EXPECT_EQ(pointers(plan_problems(j)), (std::vector<std::string>{"/ladders/0/values/1"}));
}

// A rung that reruns another (a value the ladder has already, the reference's first of all) or
// a seed rerun with the reference's own seed would read as converged, or shrink the spread:
// refused at the value. Values beyond %g's six digits still make distinct cases.
TEST(ConvergencePlan, RungsThatWouldRerunTheReferenceAreRefusedAndCloseValuesKeptApart) {
  json j = plan_json();
  j["ladders"][0]["values"] = {5e-5, 5e-5, 1e-4};
  auto ps = plan_problems(j);
  ASSERT_EQ(pointers(ps), std::vector<std::string>{"/ladders/0/values/1"});
  EXPECT_NE(ps[0].found.find("the reference's"), std::string::npos) << ps[0].message();
  j = plan_json();
  j["ladders"][1]["values"] = {"gauss_seidel", "jacobi", "jacobi"};
  EXPECT_EQ(pointers(plan_problems(j)), std::vector<std::string>{"/ladders/1/values/2"});
  j = plan_json();
  j["seeds"] = {1, 2};  // 1: the scene's default seed, the reference's
  ps = plan_problems(j);
  ASSERT_EQ(pointers(ps), std::vector<std::string>{"/seeds/0"});
  EXPECT_NE(ps[0].found.find("the reference's own seed"), std::string::npos) << ps[0].message();
  j = plan_json();
  j["base"]["cargo"]["seed"] = 7;
  j["seeds"] = {2, 7};
  EXPECT_EQ(pointers(plan_problems(j)), std::vector<std::string>{"/seeds/1"});
  j = plan_json();
  j["seeds"] = {12345678, 12345679};
  const auto plan = convergence::read_plan(j, scene::ReadContext{});
  EXPECT_EQ(case_names(plan)[1], "seed-12345678");
  EXPECT_EQ(case_names(plan)[2], "seed-12345679");
}

// A granular cargo's default series follow the maneuver's direction: along x for braking, along
// y for the lateral maneuvers (a lane change's longitudinal cargo force is noise).
TEST(ConvergencePlan, TheCargosDefaultSeriesFollowTheManeuversDirection) {
  const auto labels = [](const json& maneuver) {
    json j = plan_json();
    j["base"]["maneuver"] = maneuver;
    j["metrics"] = {"cargo_cog_x_shift"};
    std::vector<std::string> out;
    for (const auto& s : convergence::read_plan(j, scene::ReadContext{}).series) out.push_back(s.label);
    return out;
  };
  const auto braking = labels(json::parse(R"({"type": "braking", "speed_m_s": 4})"));
  EXPECT_NE(std::find(braking.begin(), braking.end(), "cargo/wrench:Fx"), braking.end());
  EXPECT_NE(std::find(braking.begin(), braking.end(), "cargo/cog:x"), braking.end());
  const auto lane = labels(json::parse(R"({"type": "lane_change", "speed_m_s": 10})"));
  EXPECT_NE(std::find(lane.begin(), lane.end(), "cargo/wrench:Fy"), lane.end());
  EXPECT_NE(std::find(lane.begin(), lane.end(), "cargo/cog:y"), lane.end());
  EXPECT_EQ(std::find(lane.begin(), lane.end(), "cargo/wrench:Fx"), lane.end());
}
