// Convergence plans: reading, analysis, report (convergence.hpp).
#include "convergence/convergence.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <set>
#include <sstream>

#include "core/core.hpp"

namespace silodyn::convergence {

namespace {

using nlohmann::json;
namespace fs = std::filesystem;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kChaosBand = 2.0 * 1.4142135623730951;  // within_chaos

std::string found(const json& v) {
  std::string s = v.dump();
  return s.size() > 80 ? s.substr(0, 77) + "..." : s;
}

std::string label_of(const json& v) {
  if (v.is_number()) {
    // the shortest text that reads back as the same double (%g's six digits made 12345678 and
    // 12345679 one case name)
    char buf[40];
    for (int digits = 6; digits <= 17; ++digits) {
      std::snprintf(buf, sizeof buf, "%.*g", digits, v.get<double>());
      if (std::strtod(buf, nullptr) == v.get<double>()) break;
    }
    std::string s = buf;
    s.erase(std::remove(s.begin(), s.end(), '+'), s.end());
    return s;
  }
  std::string s = v.is_string() ? v.get<std::string>() : v.dump();
  for (auto& c : s)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-')) c = '_';
  return s.substr(0, 40);
}

// Default metrics per maneuver: what a user of each maneuver reads first.
std::vector<std::string> default_metrics(const std::string& maneuver) {
  if (maneuver == "lane_change")
    return {"peak_roll_angle", "peak_load_transfer_ratio", "min_normal_load", "peak_lateral_acceleration",
            "max_path_deviation", "cargo_cog_y_shift"};
  if (maneuver == "steady_circle") return {"lateral_acceleration", "yaw_rate", "steer_angle", "cargo_cog_y_shift"};
  if (maneuver == "step_steer")
    return {"steady_yaw_rate", "peak_yaw_rate", "yaw_rate_rise_time", "yaw_rate_overshoot", "cargo_cog_y_shift"};
  if (maneuver == "tank_deceleration") return {"cargo_cog_x_shift", "max_overlap_fraction"};
  return {"stopping_distance", "mfdd", "min_rear_normal_load", "rear_lock_onset", "peak_pitch_angle",
          "cargo_cog_x_shift"};
}

std::vector<std::string> default_series(const std::string& maneuver, bool granular) {
  std::vector<std::string> s;
  if (maneuver == "lane_change" || maneuver == "steady_circle" || maneuver == "step_steer")
    s = {"vehicle/speed", "vehicle/attitude:roll", "wheels/Fz:RL", "wheels/Fz:RR"};
  else if (maneuver != "tank_deceleration")
    s = {"vehicle/speed", "wheels/Fz:RL", "wheels/Fz:FL"};
  if (granular) {  // the cargo's motion along the maneuver's own direction
    const bool lateral = maneuver == "lane_change" || maneuver == "steady_circle" || maneuver == "step_steer";
    s.push_back(lateral ? "cargo/cog:y" : "cargo/cog:x");
    s.push_back(lateral ? "cargo/wrench:Fy" : "cargo/wrench:Fx");
  }
  return s;
}

}  // namespace

Plan read_plan(const json& j, const scene::ReadContext& ctx, const std::string& source) {
  std::vector<scene::Problem> problems;
  const auto problem = [&](const std::string& ptr, const std::string& f, const std::string& allowed) {
    problems.push_back({ptr, f, allowed});
  };
  if (!j.is_object()) throw scene::InvalidInput(source, {{"", found(j), "a convergence plan object"}});
  static const std::set<std::string> keys = {"name", "description", "base", "ladders", "seeds", "metrics", "series", "base_rung"};
  for (const auto& [k, v] : j.items())
    if (!keys.count(k)) problem("/" + k, "unknown key", "name, description, base, ladders, seeds, metrics, series, base_rung");
  bool base_rung = false;
  if (j.contains("base_rung")) {
    if (j["base_rung"].is_boolean()) base_rung = j["base_rung"].get<bool>();
    else problem("/base_rung", found(j["base_rung"]), "true or false (default false)");
  }
  static const std::regex name_re("[A-Za-z0-9._-]{1,64}");
  std::string name = "convergence";
  if (!j.contains("name") || !j["name"].is_string() || !std::regex_match(j["name"].get<std::string>(), name_re))
    problem("/name", j.contains("name") ? found(j["name"]) : "missing", "a name of 1-64 characters [A-Za-z0-9._-]");
  else
    name = j["name"].get<std::string>();
  json base = j.value("base", json::object());
  if (!base.is_object()) {
    problem("/base", found(base), "a scene object (schemas/study.md)");
    base = json::object();
  }

  struct Ladder {
    std::string name, path;
    json values;
  };
  std::vector<Ladder> ladders;
  if (!j.contains("ladders") || !j["ladders"].is_array() || j["ladders"].empty()) {
    problem("/ladders", j.contains("ladders") ? found(j["ladders"]) : "missing",
            "a non-empty list of {\"name\", \"path\", \"values\"} (finest value first)");
  } else {
    std::set<std::string> names, paths;
    for (size_t i = 0; i < j["ladders"].size(); ++i) {
      const json& l = j["ladders"][i];
      const std::string at = "/ladders/" + std::to_string(i);
      if (!l.is_object()) {
        problem(at, found(l), "{\"name\", \"path\", \"values\"}");
        continue;
      }
      for (const auto& [k, v] : l.items())
        if (k != "name" && k != "path" && k != "values") problem(at + "/" + k, "unknown key", "name, path, values");
      Ladder L;
      if (!l.contains("name") || !l["name"].is_string() || !std::regex_match(l["name"].get<std::string>(), std::regex("[A-Za-z0-9_]{1,32}")))
        problem(at + "/name", l.contains("name") ? found(l["name"]) : "missing", "1-32 characters [A-Za-z0-9_]");
      else if (!names.insert(L.name = l["name"].get<std::string>()).second || L.name == "seed" || L.name == "reference" ||
               L.name == "base")
        problem(at + "/name", found(l["name"]), "a name no other ladder has, not \"seed\", \"reference\" or \"base\"");
      if (!l.contains("path") || !l["path"].is_string() || l["path"].get<std::string>().empty() ||
          l["path"].get<std::string>()[0] != '/')
        problem(at + "/path", l.contains("path") ? found(l["path"]) : "missing", "a JSON pointer into the scene, e.g. \"/solver/dem_dt_s\"");
      else if (!paths.insert(L.path = l["path"].get<std::string>()).second)
        problem(at + "/path", found(l["path"]), "a path no other ladder changes");
      if (!l.contains("values") || !l["values"].is_array() || l["values"].size() < 2)
        problem(at + "/values", l.contains("values") ? found(l["values"]) : "missing",
                "a list of at least 2 values, the finest (the reference's) first");
      else
        L.values = l["values"];
      // a value the ladder has already (the first is the reference's) would rerun that case
      // under another name and read as converged
      for (size_t k = 1; k < L.values.size(); ++k)
        for (size_t q = 0; q < k; ++q)
          if (L.values[k] == L.values[q]) {
            problem(at + "/values/" + std::to_string(k),
                    found(L.values[k]) + ", the same as values/" + std::to_string(q) + (q == 0 ? " (the reference's)" : ""),
                    "values that differ from each other and from the first");
            break;
          }
      ladders.push_back(L);
    }
  }
  Ladder seeds{"seed", "/cargo/seed", json::array()};
  if (j.contains("seeds")) {
    const json& s = j["seeds"];
    if (s.is_array()) {
      seeds.values = s;
    } else if (s.is_object() && s.contains("values") && s["values"].is_array()) {
      seeds.values = s["values"];
      for (auto it = s.begin(); it != s.end(); ++it)
        if (it.key() != "values" && it.key() != "path") problem("/seeds/" + it.key(), "unknown key", "path, values");
      if (s.contains("path")) {
        if (s["path"].is_string()) seeds.path = s["path"].get<std::string>();
        else problem("/seeds/path", found(s["path"]), "a JSON pointer, default \"/cargo/seed\"");
      }
    } else {
      problem("/seeds", found(s), "a list of seeds for reruns of the reference, or {\"path\", \"values\"}");
    }
  }
  // a seed rerun with the reference's own seed is the reference again: it would shrink the spread
  {
    json own = seeds.path == "/cargo/seed" ? json(1) : json();  // the scene's default seed
    try {
      if (const json::json_pointer p(seeds.path); base.contains(p)) own = base.at(p);
    } catch (const json::exception&) {  // (a bad path is the scene reader's to report)
    }
    for (const auto& L : ladders)
      if (L.path == seeds.path && !L.values.empty()) own = L.values[0];
    for (size_t k = 0; k < seeds.values.size(); ++k)
      if (!own.is_null() && seeds.values[k] == own)
        problem("/seeds/" + std::to_string(k), found(seeds.values[k]) + ", the reference's own seed",
                "seeds other than the reference's (" + found(own) + ")");
  }
  const std::string maneuver = base.contains("maneuver") && base["maneuver"].is_object()
                                   ? base["maneuver"].value("type", std::string("braking"))
                                   : "braking";
  Plan plan;
  if (j.contains("metrics")) {
    if (!j["metrics"].is_array()) problem("/metrics", found(j["metrics"]), "a list of metric names (schemas/results.md)");
    else
      for (size_t i = 0; i < j["metrics"].size(); ++i) {
        if (j["metrics"][i].is_string()) plan.metrics.push_back(j["metrics"][i].get<std::string>());
        else problem("/metrics/" + std::to_string(i), found(j["metrics"][i]), "a metric name");
      }
  } else {
    plan.metrics = default_metrics(maneuver);
  }
  std::vector<std::string> series_text;
  const bool granular = !base.contains("cargo") || !base["cargo"].is_object() ||
                        base["cargo"].value("model", std::string("granular")) == "granular";
  if (j.contains("series")) {
    if (!j["series"].is_array()) problem("/series", found(j["series"]), "a list of \"group/name\" or \"group/name:column\"");
    else
      for (size_t i = 0; i < j["series"].size(); ++i) {
        if (j["series"][i].is_string()) series_text.push_back(j["series"][i].get<std::string>());
        else problem("/series/" + std::to_string(i), found(j["series"][i]), "\"group/name\" or \"group/name:column\"");
      }
  } else {
    series_text = default_series(maneuver, granular);
  }
  static const std::regex series_re("(vehicle|wheels|cargo)/([A-Za-z0-9_]+)(:([A-Za-z0-9_]+))?");
  for (size_t i = 0; i < series_text.size(); ++i) {
    std::smatch m;
    if (!std::regex_match(series_text[i], m, series_re)) {
      problem("/series/" + std::to_string(i), "\"" + series_text[i] + "\"", "\"group/name\" or \"group/name:column\", group vehicle | wheels | cargo");
      continue;
    }
    plan.series.push_back({series_text[i], m[1], m[2], m[4]});
  }
  if (!problems.empty()) throw scene::InvalidInput(source, problems);

  // The study: the reference (every ladder at its first value), seed reruns, one rung per
  // further value of each ladder. Where a rung's scene is refused, the problem points at the
  // ladder value that made it.
  json reference_set = json::object();
  for (const auto& L : ladders) reference_set[L.path] = L.values[0];
  json cases = json::array();
  std::vector<std::string> origin;  // per case: the plan pointer of the value that makes it
  const auto add_case = [&](const std::string& case_name, const std::string& path, const json& value,
                            const std::string& from, Rung rung) {
    json set = rung.ladder == "base" ? json::object() : reference_set;  // "base": as written
    if (!path.empty()) set[path] = value;
    cases.push_back({{"name", case_name}, {"set", set}});
    origin.push_back(from);
    rung.case_name = case_name;
    plan.rungs.push_back(rung);
  };
  Rung ref;
  add_case("reference", "", nullptr, "/ladders", ref);
  for (size_t k = 0; k < seeds.values.size(); ++k) {
    Rung r;
    r.ladder = "seed";
    r.value = seeds.values[k];
    r.position = int(k) + 1;
    add_case("seed-" + label_of(seeds.values[k]), seeds.path, seeds.values[k], "/seeds/" + std::to_string(k), r);
  }
  if (base_rung) {  // the base's own settings (a study's defaults) against the reference
    Rung r;
    r.ladder = "base";
    r.value = "the base as written";
    r.position = 1;
    add_case("base", "", nullptr, "/base", r);
  }
  for (size_t i = 0; i < ladders.size(); ++i) {
    plan.ladders.push_back(ladders[i].name);
    for (size_t k = 1; k < ladders[i].values.size(); ++k) {
      Rung r;
      r.ladder = ladders[i].name;
      r.value = ladders[i].values[k];
      r.position = int(k);
      if (r.value.is_number()) r.numeric = r.value.get<double>();
      add_case(ladders[i].name + "-" + label_of(r.value), ladders[i].path, r.value,
               "/ladders/" + std::to_string(i) + "/values/" + std::to_string(k), r);
    }
  }
  json study = {{"name", name}, {"base", base}, {"sweep", {{"cases", cases}}}};
  if (j.contains("description")) study["description"] = j["description"];
  try {
    plan.study = study::read_study(study, ctx, source);
  } catch (const scene::InvalidInput& e) {
    std::vector<scene::Problem> mapped;
    std::vector<std::string> seen;  // per mapped problem: its pointer, allowed and found without the case
    static const std::regex case_ptr("/sweep/cases/([0-9]+)(.*)");
    for (scene::Problem p : e.problems()) {
      std::smatch m;
      std::string what = p.found;  // the problem without the case's name
      if (std::regex_match(p.pointer, m, case_ptr)) {
        const size_t k = std::stoul(m[1]);
        if (k < origin.size()) {
          const std::string prefix = "case " + plan.rungs[k].case_name;
          if (p.found.rfind(prefix, 0) != 0) p.found = prefix + ": " + p.found;  // (read_study may have named it)
          what = p.found.substr(prefix.size());
          const std::string rest = m[2].str();
          p.pointer = origin[k] + (rest.rfind("/set", 0) == 0 ? "" : rest);
          // every case but the base sets each ladder's first value, except its own ladder's:
          // a problem at another ladder's path is that ladder's first value, wherever it shows
          if (rest.rfind("/set/", 0) == 0) {
            json::json_pointer key(rest);  // "/set/~1solver~1x[/...]": the set's key, "/solver/x"
            while (key.parent_pointer() != json::json_pointer("/set")) key = key.parent_pointer();
            const std::string path = key.back();
            for (size_t i = 0; i < ladders.size(); ++i) {
              const std::string own = "/ladders/" + std::to_string(i) + "/";
              if ((path == ladders[i].path || path.rfind(ladders[i].path + "/", 0) == 0) && origin[k].rfind(own, 0) != 0)
                p.pointer = own + "values/0";
            }
          }
        }
      } else if (p.pointer == "/sweep") {  // the case count: reference, seeds, one per further value
        p.pointer = "/ladders";
        p.found += " (the reference, its seed reruns and one case per further ladder value)";
      }
      // the reference's bad first value shows in the seeds' and the other ladders' cases too:
      // once, at its pointer, is enough
      std::string key = p.pointer + '\n' + p.allowed + '\n' + what;
      if (std::find(seen.begin(), seen.end(), key) != seen.end()) continue;
      seen.push_back(std::move(key));
      mapped.push_back(p);
    }
    throw scene::InvalidInput(source, mapped);
  }
  // The metrics: each one the plan names must be one some case of it can record (a name that
  // none records only printed a column of "-"); the defaults keep those that apply (no cargo
  // metrics for rigid cargo).
  std::set<std::string> known;
  for (const auto& c : plan.study.cases)
    for (const std::string& m : study::metric_names(c.scene)) known.insert(m);
  if (j.contains("metrics")) {
    std::string list;
    for (const std::string& m : known) list += (list.empty() ? "" : ", ") + m;
    for (size_t i = 0; i < plan.metrics.size(); ++i)
      if (!known.count(plan.metrics[i]))
        problem("/metrics/" + std::to_string(i), "\"" + plan.metrics[i] + "\", which no case of this plan records",
                "a metric of its maneuver and cargo (schemas/results.md): " + list);
    if (!problems.empty()) throw scene::InvalidInput(source, problems);
  } else {
    std::erase_if(plan.metrics, [&](const std::string& m) { return !known.count(m); });
  }
  // The series likewise: group/name one that some case records, the column one of its columns
  // (a series of several columns needs one); the defaults keep those that apply.
  std::map<std::string, std::vector<std::string>> columns;  // "group/name" -> its column names
  for (const auto& c : plan.study.cases)
    for (const io::Series& x : study::series_layout(c.scene)) columns[x.group + "/" + x.name] = x.column_names;
  const auto series_problem = [&](const SeriesSpec& sp) -> std::string {
    const auto it = columns.find(sp.group + "/" + sp.name);
    if (it == columns.end()) return "no case of this plan records " + sp.group + "/" + sp.name;
    const auto& cols = it->second;
    if (sp.column.empty() && cols.size() > 1) return "a series of " + std::to_string(cols.size()) + " columns needs one";
    if (!sp.column.empty() && std::find(cols.begin(), cols.end(), sp.column) == cols.end())
      return cols.empty() ? "a series of one column has no column " + sp.column : "no column " + sp.column;
    return "";
  };
  if (j.contains("series")) {
    std::string list;
    for (const auto& [k, cols] : columns) {
      list += (list.empty() ? "" : ", ") + k;
      if (!cols.empty()) {
        list += ":";
        for (size_t c = 0; c < cols.size(); ++c) list += (c ? "|" : "") + cols[c];
      }
    }
    for (size_t i = 0; i < plan.series.size(); ++i)
      if (const std::string why = series_problem(plan.series[i]); !why.empty())
        problem("/series/" + std::to_string(i), "\"" + plan.series[i].label + "\" (" + why + ")",
                "a series some case records (schemas/results.md): " + list);
    if (!problems.empty()) throw scene::InvalidInput(source, problems);
  } else {
    std::erase_if(plan.series, [&](const SeriesSpec& sp) { return !series_problem(sp).empty(); });
  }
  // Remember each ladder's reference value for the report.
  for (auto& r : plan.rungs)
    if (r.ladder.empty()) r.value = reference_set;
  return plan;
}

Plan load_plan(const std::string& path) {
  const scene::JsonFile f = scene::load_json_file(path, "convergence plan file (schemas/convergence.md)");
  return read_plan(f.json, f.ctx, path);
}

// ---- analysis --------------------------------------------------------------------------------

namespace {

const io::Metric* find_metric(const io::CaseRecord& c, const std::string& name) {
  for (const auto& m : c.metrics)
    if (m.name == name) return &m;
  return nullptr;
}

// The column of a series as a vector, or empty when the case does not have it.
std::vector<double> column_of(const io::CaseRecord& c, const SeriesSpec& s, std::string* units = nullptr) {
  for (const auto& x : c.series) {
    if (x.group != s.group || x.name != s.name) continue;
    size_t col = 0;
    if (!s.column.empty()) {
      const auto it = std::find(x.column_names.begin(), x.column_names.end(), s.column);
      if (it == x.column_names.end()) return {};
      col = size_t(it - x.column_names.begin());
    } else if (x.cols != 1) {
      return {};
    }
    std::vector<double> v(x.rows());
    for (size_t r = 0; r < v.size(); ++r) v[r] = x.values[r * x.cols + col];
    if (units) *units = x.units;
    return v;
  }
  return {};
}

// RMS(b - a) / RMS(a) on a's time grid over the common span; b interpolated linearly.
double relative_rms(const std::vector<double>& ta, const std::vector<double>& a, const std::vector<double>& tb,
                    const std::vector<double>& b) {
  if (ta.size() != a.size() || tb.size() != b.size() || a.empty() || b.size() < 2) return kNaN;
  const double lo = std::max(ta.front(), tb.front()), hi = std::min(ta.back(), tb.back());
  double se = 0, sr = 0;
  size_t n = 0, k = 0;
  for (size_t i = 0; i < ta.size(); ++i) {
    const double t = ta[i];
    if (t < lo - 1e-12 || t > hi + 1e-12) continue;
    while (k + 2 < tb.size() && tb[k + 1] < t) ++k;
    const double w = tb[k + 1] > tb[k] ? std::clamp((t - tb[k]) / (tb[k + 1] - tb[k]), 0.0, 1.0) : 0.0;
    const double bi = b[k] + w * (b[k + 1] - b[k]);
    se += (bi - a[i]) * (bi - a[i]);
    sr += a[i] * a[i];
    ++n;
  }
  if (n == 0 || sr <= 0) return kNaN;
  return std::sqrt(se / sr);
}

// The observed order p from two errors at two step sizes: e ~ h^p.
double observed_order(double h1, double e1, double h2, double e2) {
  if (!(h1 > 0 && h2 > 0 && h1 != h2) || !(std::abs(e1) > 0 && std::abs(e2) > 0)) return kNaN;
  return std::log(std::abs(e2) / std::abs(e1)) / std::log(h2 / h1);
}

}  // namespace

Report analyse(const Plan& plan, const io::StudyRecord& results) {
  Report rep;
  rep.study_name = results.name;
  rep.reference = "reference";
  std::map<std::string, const io::CaseRecord*> by_name;
  for (const auto& c : results.cases) by_name[c.name] = &c;
  const io::CaseRecord* ref = by_name.count("reference") ? by_name["reference"] : nullptr;
  std::map<std::string, std::vector<double>> ref_series;
  if (ref)
    for (const auto& s : plan.series) ref_series[s.label] = column_of(*ref, s, &rep.units[s.label]);
  for (const auto& m : plan.metrics)
    if (ref)
      if (const auto* x = find_metric(*ref, m)) rep.units[m] = x->units;

  for (const Rung& r : plan.rungs) {
    RungReport rr;
    rr.rung = r;
    const auto it = by_name.find(r.case_name);
    if (it == by_name.end()) {
      rr.status = "missing";
      for (const auto& m : plan.metrics) rr.value[m] = rr.error[m] = rr.rel_error[m] = rr.order[m] = kNaN;
      for (const auto& s : plan.series) rr.rel_rms[s.label] = rr.order_rms[s.label] = kNaN;
      rep.rungs.push_back(rr);
      continue;
    }
    const io::CaseRecord& c = *it->second;
    rr.status = c.status;
    rr.message = c.error;
    rr.wall_time_s = c.wall_time_s;
    rr.run_time_s = c.maneuver_wall_time_s;
    rr.particle_steps_per_s = c.particle_steps_per_s;
    rr.particles = double(c.particles);
    // bit for bit the reference's, metric by metric and series by series (below)
    bool same = ref && &c != ref && c.status == "ok" && c.time == ref->time;
    for (const auto& m : plan.metrics) {
      const io::Metric* x = find_metric(c, m);
      const io::Metric* y = ref ? find_metric(*ref, m) : nullptr;
      same = same && (x == nullptr) == (y == nullptr) && (!x || x->value == y->value);
      rr.value[m] = x ? x->value : kNaN;
      rr.error[m] = x && y ? x->value - y->value : kNaN;
      rr.rel_error[m] = x && y && y->value != 0 ? (x->value - y->value) / std::abs(y->value) : kNaN;
      rr.order[m] = kNaN;
      if (!rep.units.count(m) && x) rep.units[m] = x->units;
    }
    if (ref && ref->time.size() >= 2 && c.time.size() >= 2 && ref->time.back() > ref->time.front())
      rr.series_span = std::max(0.0, std::min(ref->time.back(), c.time.back()) - std::max(ref->time.front(), c.time.front())) /
                       (ref->time.back() - ref->time.front());
    const bool spans = rr.series_span >= RungReport::kMinSeriesSpan;
    for (const auto& s : plan.series) {
      const std::vector<double> column = column_of(c, s);
      same = same && column == ref_series[s.label];
      rr.rel_rms[s.label] = ref && c.status == "ok" && spans ? relative_rms(ref->time, ref_series[s.label], c.time, column) : kNaN;
      rr.order_rms[s.label] = kNaN;
    }
    rr.identical = same;
    rep.rungs.push_back(std::move(rr));
  }
  // Orders between neighbouring rungs of a numeric ladder (the reference's own error is 0, so
  // the first order is from rungs 1 and 2).
  for (size_t i = 1; i < rep.rungs.size(); ++i) {
    RungReport& b = rep.rungs[i];
    const RungReport& a = rep.rungs[i - 1];
    if (b.rung.ladder.empty() || b.rung.ladder == "seed" || a.rung.ladder != b.rung.ladder) continue;
    for (const auto& m : plan.metrics) b.order[m] = observed_order(a.rung.numeric, a.error.at(m), b.rung.numeric, b.error.at(m));
    for (const auto& s : plan.series)
      b.order_rms[s.label] = observed_order(a.rung.numeric, a.rel_rms.at(s.label), b.rung.numeric, b.rel_rms.at(s.label));
  }
  // Chaos: the spread over the reference and its seed reruns.
  std::vector<const RungReport*> family;
  for (const auto& r : rep.rungs)
    if (r.rung.ladder.empty() || r.rung.ladder == "seed") family.push_back(&r);
  rep.seeds = int(family.size()) - 1;
  if (family.size() >= 2) {
    for (const auto& m : plan.metrics) {
      // two passes over the differences from the first run: identical runs give exactly 0 (the
      // one-pass sum of squares left 2^-12 N of spread over three identical 12469 N values)
      std::vector<double> d;
      for (const auto* r : family)
        if (std::isfinite(r->value.at(m))) d.push_back(r->value.at(m));
      double mean = 0, sq = 0;
      const double x0 = d.empty() ? 0.0 : d.front();
      for (double& x : d) mean += (x -= x0);
      if (!d.empty()) mean /= double(d.size());
      for (double x : d) sq += (x - mean) * (x - mean);
      rep.seed_std[m] = d.size() >= 2 ? std::sqrt(sq / double(d.size() - 1)) : kNaN;
    }
    for (const auto& s : plan.series) {
      double worst = kNaN;
      for (const auto* r : family)
        if (!r->rung.ladder.empty() && std::isfinite(r->rel_rms.at(s.label)))
          worst = std::isfinite(worst) ? std::max(worst, r->rel_rms.at(s.label)) : r->rel_rms.at(s.label);
      rep.seed_rel_rms[s.label] = worst;
    }
  }
  return rep;
}

// ---- report --------------------------------------------------------------------------------

namespace {

std::string num(double v, int digits = 3) { return std::isfinite(v) ? format_number(v, digits) : "-"; }

std::string value_text(const Rung& r) {
  if (r.ladder.empty()) return "first value of every ladder";
  return r.value.is_string() ? r.value.get<std::string>() : r.value.dump();
}

// A rung's error is the difference of two chaotic runs (the rung and the reference), so with no
// effect of its setting at all it scatters with sqrt(2) times the seeds' standard deviation: an
// error within twice that, 2 sqrt(2) sigma, cannot be told from chaos.
bool within_chaos(const Report& rep, const std::string& metric, double error) {
  const auto it = rep.seed_std.find(metric);
  return it != rep.seed_std.end() && std::isfinite(it->second) && std::isfinite(error) &&
         std::abs(error) <= kChaosBand * it->second;
}

// A series label as an attribute name: "wheels/Fz:RL" -> "wheels.Fz.RL".
std::string attr_key(std::string s) {
  for (auto& c : s)
    if (c == '/' || c == ':') c = '.';
  return s;
}

}  // namespace

std::string markdown(const Report& rep) {
  std::ostringstream os;
  std::vector<std::string> metrics, series;
  if (!rep.rungs.empty()) {
    for (const auto& [m, v] : rep.rungs[0].value) metrics.push_back(m);
    for (const auto& [s, v] : rep.rungs[0].rel_rms) series.push_back(s);
  }
  os << "Convergence of " << rep.study_name << " against `reference` (the first value of every ladder).\n";
  os << "Metric cells: error = rung - reference (relative error), order p from e ~ h^p against the\n"
        "previous rung (left out when either error is within the chaos band); `~` marks an error\n"
        "within 2 sqrt(2) times the seeds' standard deviation (a rung and the reference differ by\n"
        "two runs' chaos: not discretisation). Series: RMS(rung - reference) / RMS(reference).\n"
        "run s: wall time of the maneuver loop alone (no building, filling or settling; cases ran\n"
        "side by side unless --threads 1).\n\n";
  os << "| rung | ladder | value | status | run s | particle-steps/s |";
  for (const auto& m : metrics) os << " " << m << (rep.units.count(m) ? " [" + rep.units.at(m) + "]" : "") << " |";
  os << "\n|---|---|---|---|---:|---:|";
  for (size_t i = 0; i < metrics.size(); ++i) os << "---:|";
  os << "\n";
  for (size_t i = 0; i < rep.rungs.size(); ++i) {
    const RungReport& r = rep.rungs[i];
    // the rung before it in its ladder, whose error the order is taken against
    const RungReport* before = i > 0 && rep.rungs[i - 1].rung.ladder == r.rung.ladder ? &rep.rungs[i - 1] : nullptr;
    os << "| " << r.rung.case_name << " | " << (r.rung.ladder.empty() ? "-" : r.rung.ladder) << " | "
       << value_text(r.rung) << " | " << r.status << " | " << num(r.run_time_s) << " | "
       << num(r.particle_steps_per_s) << " |";
    for (const auto& m : metrics) {
      if (r.rung.ladder.empty()) {
        os << " " << num(r.value.at(m), 5) << " |";
        continue;
      }
      const double e = r.error.at(m), rel = r.rel_error.at(m);
      // an order between errors that chaos alone could make is noise
      const double p = within_chaos(rep, m, e) || (before && within_chaos(rep, m, before->error.at(m))) ? kNaN : r.order.at(m);
      os << " " << (within_chaos(rep, m, e) ? "~" : "") << num(e) << (std::isfinite(rel) ? " (" + num(100 * rel, 2) + " %)" : "")
         << (std::isfinite(p) ? " p=" + num(p, 2) : "") << " |";
    }
    os << "\n";
  }
  if (rep.seeds > 0) {
    int ok = 0;  // the runs the spread is over: the reference and its reruns that ran to the end
    for (const auto& r : rep.rungs) ok += (r.rung.ladder.empty() || r.rung.ladder == "seed") && r.status == "ok";
    os << "| seed spread (std of " << ok << " runs"
       << (ok < rep.seeds + 1 ? ", of " + std::to_string(rep.seeds + 1) + " started" : std::string()) << ") | | | | | |";
    for (const auto& m : metrics) os << " " << num(rep.seed_std.count(m) ? rep.seed_std.at(m) : kNaN) << " |";
    os << "\n";
  }
  // a metric the reference did not reach (a rigid reference has no cargo shift, a truck that
  // never locked no lock onset) has no errors: say so instead of a column of "-"
  for (const auto& r : rep.rungs)
    if (r.rung.ladder.empty() && r.status == "ok")
      for (const auto& m : metrics)
        if (!std::isfinite(r.value.at(m)))
          os << "\n`" << m << "`: the reference did not record it (not reached, or not of its scene), so no rung has an error for it.\n";
  std::string same;
  for (const auto& r : rep.rungs)
    if (r.identical && !r.rung.ladder.empty()) same += (same.empty() ? "`" : ", `") + r.rung.case_name + "`";
  if (!same.empty())
    os << "\n" << same << ": every metric and series bit for bit the reference's: the setting has no effect "
       << "on this scene (or the reference's value), not a converged result.\n";
  // what did not run, and why: a failed reference leaves every error "-"
  bool said = false;
  for (const auto& r : rep.rungs)
    if (r.status != "ok") {
      if (!said) os << "\nNot run to the end (their cells are \"-\"; a failed reference leaves every error undefined):\n\n";
      said = true;
      os << "- `" << r.rung.case_name << "`: " << r.status << (r.message.empty() ? "" : ": " + r.message) << "\n";
    }
  if (!series.empty()) {
    os << "\n| rung | run s | span |";
    for (const auto& s : series) os << " " << s << " |";
    os << "\n|---|---:|---:|";
    for (size_t i = 0; i < series.size(); ++i) os << "---:|";
    os << "\n";
    for (const auto& r : rep.rungs) {
      if (r.rung.ladder.empty()) continue;
      os << "| " << r.rung.case_name << " | " << num(r.run_time_s) << " | "
         << (std::isfinite(r.series_span) ? num(100 * r.series_span, 3) + " %" : "-")
         << (r.series_span < RungReport::kMinSeriesSpan ? " (not compared)" : "") << " |";
      for (const auto& s : series) {
        const double p = r.order_rms.at(s);
        os << " " << num(r.rel_rms.at(s)) << (std::isfinite(p) ? " p=" + num(p, 2) : "") << " |";
      }
      os << "\n";
    }
    if (rep.seeds > 0) {
      os << "| seed spread (largest) | | |";
      for (const auto& s : series) os << " " << num(rep.seed_rel_rms.count(s) ? rep.seed_rel_rms.at(s) : kNaN) << " |";
      os << "\n";
    }
  }
  return os.str();
}

void write_report(const std::string& path, const io::StudyRecord& results, const Report& rep) {
  io::StudyRecord rec = results;
  io::AttributeGroup top;
  top.path = "/convergence";
  top.text.push_back({"reference", rep.reference});
  top.text.push_back({"markdown", markdown(rep)});
  top.numbers.push_back({"seeds", double(rep.seeds)});
  for (const auto& [m, v] : rep.seed_std)
    if (std::isfinite(v)) top.numbers.push_back({"seed_std." + m, v});
  for (const auto& [s, v] : rep.seed_rel_rms)
    if (std::isfinite(v)) top.numbers.push_back({"seed_rel_rms." + attr_key(s), v});
  rec.extra.push_back(top);
  for (const auto& r : rep.rungs) {
    io::AttributeGroup g;
    g.path = "/convergence/" + r.rung.case_name;
    g.text.push_back({"ladder", r.rung.ladder});
    g.text.push_back({"value", r.rung.value.dump()});
    g.text.push_back({"status", r.status});
    const auto add = [&](const std::string& n, double v) {
      if (std::isfinite(v)) g.numbers.push_back({n, v});
    };
    add("wall_time_s", r.wall_time_s);
    add("run_time_s", r.run_time_s);
    add("series_span", r.series_span);
    add("identical", r.identical ? 1.0 : 0.0);
    add("particle_steps_per_s", r.particle_steps_per_s);
    add("particles", r.particles);
    add("numeric_value", r.rung.numeric);
    for (const auto& [m, v] : r.value) add("value." + m, v);
    for (const auto& [m, v] : r.error) add("error." + m, v);
    for (const auto& [m, v] : r.rel_error) add("rel_error." + m, v);
    for (const auto& [m, v] : r.order) add("order." + m, v);
    for (const auto& [s, v] : r.rel_rms) add("rel_rms." + attr_key(s), v);
    for (const auto& [s, v] : r.order_rms) add("order_rms." + attr_key(s), v);
    rec.extra.push_back(std::move(g));
  }
  io::write_results(path, rec);
}

}  // namespace silodyn::convergence
