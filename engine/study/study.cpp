// Study files: parse, expand the sweep into cases, validate every case (schemas/study.md).
#include <filesystem>
#include <fstream>
#include <regex>
#include <map>
#include <set>
#include <sstream>

#include "scene/json_reader.hpp"
#include "study/study.hpp"

namespace silodyn::study {

using nlohmann::json;
using scene::Problem;
namespace fs = std::filesystem;

namespace {

const std::regex kNamePattern("[A-Za-z0-9._-]{1,64}");
const std::regex kCaseNamePattern("[A-Za-z0-9._-]{1,128}");
const std::regex kLabelPattern("[A-Za-z0-9._-]+");
// "." and ".." match the patterns but name no HDF5 group (and no file): the results writer
// refuses them, so they are refused here, before anything runs.
bool name_ok(const std::string& s, const std::regex& pattern) {
  return s != "." && s != ".." && std::regex_match(s, pattern);
}

struct Axis {
  std::string pointer;  // of the axis in the study ("/sweep/grid/0")
  std::string path;
  std::vector<json> values;
  std::vector<std::string> labels;
};

std::string sanitize_label(std::string s) {
  std::string out;
  for (char ch : s)
    if (std::isalnum(static_cast<unsigned char>(ch)) || ch == '.' || ch == '_' || ch == '-') out += ch;
    else if (ch != '+') out += '_';
  return out.empty() ? "_" : out;
}

std::string last_token(const std::string& path) {
  const auto pos = path.rfind('/');
  return pos == std::string::npos ? path : path.substr(pos + 1);
}

using scene::detail::escape_token;

bool valid_pointer(const std::string& path) {
  if (path.empty() || path[0] != '/') return false;
  try {
    json::json_pointer p(path);
    return true;
  } catch (const json::exception&) {
    return false;
  }
}

Axis read_axis(const json& a, const std::string& ptr, scene::detail::JsonReader& r) {
  Axis axis;
  axis.pointer = ptr;
  if (!r.object(a, ptr, {"path", "values", "labels", "name"})) return axis;
  axis.path = r.text(a, ptr, "path", "");
  if (!valid_pointer(axis.path))
    r.problem(ptr + "/path", scene::detail::found_text(a.value("path", json())),
              "a JSON pointer into the scene, e.g. \"/maneuver/speed_m_s\"");
  if (!a.contains("values") || !a.at("values").is_array() || a.at("values").empty()) {
    r.problem(ptr + "/values", a.contains("values") ? scene::detail::found_text(a.at("values")) : "missing",
              "a non-empty list of values");
    return axis;
  }
  axis.values = a.at("values").get<std::vector<json>>();
  const std::string name = a.contains("name") ? r.text(a, ptr, "name", "") : last_token(axis.path);
  if (a.contains("labels")) {
    const json& l = a.at("labels");
    if (!l.is_array() || l.size() != axis.values.size()) {
      r.problem(ptr + "/labels", scene::detail::found_text(l),
                "a list of " + std::to_string(axis.values.size()) + " labels, one per value");
    } else {
      for (size_t k = 0; k < l.size(); ++k) {
        if (!l[k].is_string() || !std::regex_match(l[k].get<std::string>(), kLabelPattern))
          r.problem(ptr + "/labels/" + std::to_string(k), scene::detail::found_text(l[k]),
                    "a string of letters, digits, '.', '_' and '-'");
        axis.labels.push_back(l[k].is_string() ? l[k].get<std::string>() : "x");
      }
      return axis;
    }
  }
  for (size_t k = 0; k < axis.values.size(); ++k) {
    const json& v = axis.values[k];
    if (v.is_string())
      axis.labels.push_back(sanitize_label(v.get<std::string>()));
    else if (v.is_number())
      axis.labels.push_back(sanitize_label(name + format_number(v.get<double>(), 6)));
    else
      axis.labels.push_back(sanitize_label(name + std::to_string(k + 1)));
  }
  return axis;
}

struct CaseDraft {
  std::string name;
  std::vector<std::pair<std::string, json>> set;  // path -> value
  std::vector<std::string> origin;                // study pointer each value came from
};

std::vector<CaseDraft> expand(const json& sweep, scene::detail::JsonReader& r) {
  std::vector<CaseDraft> cases;
  if (!r.object(sweep, "/sweep", {"grid", "zip", "cases"})) return cases;
  const int kinds = int(sweep.contains("grid")) + int(sweep.contains("zip")) + int(sweep.contains("cases"));
  if (kinds != 1) {
    r.problem("/sweep", kinds == 0 ? "no sweep kind" : "more than one sweep kind",
              "exactly one of \"grid\", \"zip\", \"cases\"");
    return cases;
  }
  if (sweep.contains("cases")) {
    const json& list = sweep.at("cases");
    if (!list.is_array() || list.empty()) {
      r.problem("/sweep/cases", scene::detail::found_text(list), "a non-empty list of cases");
      return cases;
    }
    for (size_t i = 0; i < list.size(); ++i) {
      const std::string p = "/sweep/cases/" + std::to_string(i);
      CaseDraft d;
      if (!r.object(list[i], p, {"name", "set"})) continue;
      if (!list[i].contains("name")) r.problem(p + "/name", "missing", "the case's name");
      d.name = r.text(list[i], p, "name", "case" + std::to_string(i + 1));
      if (list[i].contains("set")) {
        const json& set = list[i].at("set");
        if (!set.is_object()) {
          r.problem(p + "/set", scene::detail::found_text(set), "an object of JSON pointer -> value");
        } else {
          for (auto it = set.begin(); it != set.end(); ++it) {
            if (!valid_pointer(it.key())) {
              r.problem(p + "/set/" + escape_token(it.key()), "not a JSON pointer", "keys like \"/maneuver/speed_m_s\"");
              continue;
            }
            // a key inside another's value: the JSON object's keys come sorted, not in the order
            // written, so which one wins would not be the file's order
            for (auto jt = set.begin(); jt != it; ++jt) {
              const std::string& a = jt.key();
              const std::string& b = it.key();
              const bool nested = a.size() < b.size() ? b.compare(0, a.size(), a) == 0 && b[a.size()] == '/'
                                                      : a.compare(0, b.size(), b) == 0 && a[b.size()] == '/';
              if (nested)
                r.problem(p + "/set/" + escape_token(b), "\"" + b + "\" and \"" + a + "\", one inside the other",
                          "keys that set different parts of the scene (put the value into the outer one's)");
            }
            d.set.emplace_back(it.key(), it.value());
            d.origin.push_back(p + "/set/" + escape_token(it.key()));
          }
        }
      }
      cases.push_back(std::move(d));
    }
    return cases;
  }
  const bool grid = sweep.contains("grid");
  const std::string kind = grid ? "grid" : "zip";
  const json& list = sweep.at(kind);
  if (!list.is_array() || list.empty()) {
    r.problem("/sweep/" + kind, scene::detail::found_text(list), "a non-empty list of axes");
    return cases;
  }
  std::vector<Axis> axes;
  for (size_t i = 0; i < list.size(); ++i)
    axes.push_back(read_axis(list[i], "/sweep/" + kind + "/" + std::to_string(i), r));
  for (const auto& a : axes)
    if (a.values.empty()) return cases;
  // An axis that writes where an earlier one wrote (the same path, or a path that contains the
  // earlier one's) would make cases of different names with the same scene.
  for (size_t j = 1; j < axes.size(); ++j)
    for (size_t i = 0; i < j; ++i) {
      const std::string& a = axes[i].path;
      const std::string& b = axes[j].path;
      if (a == b || (a.size() > b.size() && a.compare(0, b.size(), b) == 0 && a[b.size()] == '/')) {
        r.problem(axes[j].pointer + "/path", "\"" + b + "\", which overwrites axis " + std::to_string(i) + "'s \"" + a + "\"",
                  "axes that set different parts of the scene");
        return cases;
      }
    }
  if (!grid) {
    for (size_t i = 1; i < axes.size(); ++i)
      if (axes[i].values.size() != axes[0].values.size()) {
        r.problem(axes[i].pointer + "/values", std::to_string(axes[i].values.size()) + " values",
                  std::to_string(axes[0].values.size()) + " values, as many as the first zip axis");
        return cases;
      }
    for (size_t k = 0; k < axes[0].values.size(); ++k) {
      CaseDraft d;
      for (const auto& a : axes) {
        d.name += (d.name.empty() ? "" : "-") + a.labels[k];
        d.set.emplace_back(a.path, a.values[k]);
        d.origin.push_back(a.pointer + "/values/" + std::to_string(k));
      }
      cases.push_back(std::move(d));
    }
    return cases;
  }
  double total = 1;
  for (const auto& a : axes) total *= double(a.values.size());
  if (total > kMaxCases) {
    r.problem("/sweep/grid", format_number(total, 8) + " cases", "at most " + std::to_string(kMaxCases) + " cases");
    return cases;
  }
  std::vector<size_t> idx(axes.size(), 0);
  for (size_t n = 0; n < size_t(total); ++n) {
    CaseDraft d;
    for (size_t i = 0; i < axes.size(); ++i) {
      d.name += (d.name.empty() ? "" : "-") + axes[i].labels[idx[i]];
      d.set.emplace_back(axes[i].path, axes[i].values[idx[i]]);
      d.origin.push_back(axes[i].pointer + "/values/" + std::to_string(idx[i]));
    }
    cases.push_back(std::move(d));
    for (size_t i = axes.size(); i-- > 0;) {  // last axis fastest
      if (++idx[i] < axes[i].values.size()) break;
      idx[i] = 0;
    }
  }
  return cases;
}

// A problem found in a case's scene, moved to where the user can fix it: the sweep value that
// put it there, or the base.
Problem locate(const Problem& p, const CaseDraft& d) {
  Problem q = p;
  const std::string rel = p.pointer.substr(std::string("/base").size());
  for (size_t i = d.set.size(); i-- > 0;) {
    const std::string& path = d.set[i].first;
    if (rel == path || rel.rfind(path + "/", 0) == 0 || path.rfind(rel + "/", 0) == 0) {
      q.pointer = d.origin[i] + (rel.size() > path.size() ? rel.substr(path.size()) : "");
      q.found = "case " + d.name + ", " + rel + ": " + p.found;  // (the scene's place: the key that is wrong)
      return q;
    }
  }
  q.found = "case " + d.name + ": " + p.found;
  return q;
}

}  // namespace

size_t case_count(const json& j) {
  if (!j.is_object() || !j.contains("sweep")) return 1;
  std::vector<Problem> problems;
  scene::detail::JsonReader r(problems);
  // (whatever problems the sweep has: read_study would still read every case it makes)
  return expand(j.at("sweep"), r).size();
}

Study read_study(const json& j, const scene::ReadContext& ctx, const std::string& source) {
  std::vector<Problem> problems;
  scene::detail::JsonReader r(problems);
  Study st;
  if (j.is_object() && j.contains("ladders")) {  // schemas/convergence.md
    r.problem("/ladders", "a convergence plan (it has ladders)",
              "a study; a convergence plan runs with `silodyn convergence PLAN.json` (not over HTTP)");
    throw scene::InvalidInput(source, problems);
  }
  if (!r.object(j, "", {"name", "description", "base", "sweep", "invalid_cases"}))
    throw scene::InvalidInput(source, problems);
  if (!j.contains("name")) r.problem("/name", "missing", "the study's name, [A-Za-z0-9._-]{1,64}");
  st.name = r.text(j, "", "name", "");
  if (j.contains("name") && j.at("name").is_string() && !name_ok(st.name, kNamePattern))
    r.problem("/name", scene::detail::found_text(j.at("name")), "1 to 64 of A-Z a-z 0-9 . _ -, not . or ..");
  st.description = r.text(j, "", "description", "");
  const std::string invalid_cases = r.text(j, "", "invalid_cases", "refuse");
  if (invalid_cases == "record")
    st.invalid_cases = InvalidCases::Record;
  else if (invalid_cases != "refuse")
    r.problem("/invalid_cases", scene::detail::found_text(j.at("invalid_cases")), "\"refuse\" or \"record\"");
  const bool record = st.invalid_cases == InvalidCases::Record;
  const json base = j.contains("base") ? j.at("base") : json::object();
  // The base's own problems (keys, types, ranges: what the JSON Schema checks too) refuse the
  // study. The checks that need built objects (fit, time-step limits) are listed once under
  // /base with "refuse"; with "record" they are the problems of each case that keeps the base's
  // values (a case may change the values that cause them).
  const scene::Scene base_scene = scene::read_scene(base, "/base", ctx, problems);
  if (problems.empty()) {
    std::vector<Problem> checks;
    scene::check_scene(base_scene, "/base", checks);
    if (!record) problems.insert(problems.end(), checks.begin(), checks.end());
  }

  std::vector<CaseDraft> drafts;
  if (j.contains("sweep"))
    drafts = expand(j.at("sweep"), r);
  else
    drafts.push_back({"base", {}, {}});
  if (drafts.size() > size_t(kMaxCases))
    r.problem("/sweep", std::to_string(drafts.size()) + " cases", "at most " + std::to_string(kMaxCases));

  std::set<std::string> names, seen_messages, seen_notes;
  // sweep values that name a vehicle file -> the file's content, for the recorded definition
  std::map<std::string, json> vehicle_contents;
  std::vector<Problem> notes;
  std::map<std::string, int> note_count;
  int note_cases = 0;
  for (const auto& p : problems) seen_messages.insert(p.message());
  for (size_t i = 0; i < drafts.size() && i < size_t(kMaxCases); ++i) {
    const CaseDraft& d = drafts[i];
    if (!name_ok(d.name, kCaseNamePattern))
      r.problem(d.origin.empty() ? "/sweep" : d.origin[0], "case name \"" + d.name + "\"",
                "1 to 128 of A-Z a-z 0-9 . _ -, not . or ..");
    if (!names.insert(d.name).second)
      r.problem(d.origin.empty() ? "/sweep" : d.origin[0], "duplicate case name \"" + d.name + "\"",
                "unique case names (give labels)");
    Case c;
    c.name = d.name;
    c.index = int(i);
    json scene_j = base;
    bool ok = true;
    for (size_t k = 0; k < d.set.size(); ++k) {
      // a vehicle parameter of a vehicle given by name (or the default, "paper_truck"): the name
      // is no object to set it in, and creating one made an inline vehicle of that key alone
      const std::string& path = d.set[k].first;
      if (path.rfind("/vehicle/", 0) == 0 && !(scene_j.contains("vehicle") && scene_j.at("vehicle").is_object())) {
        const std::string name = scene_j.contains("vehicle") && scene_j.at("vehicle").is_string()
                                     ? scene_j.at("vehicle").get<std::string>()
                                     : std::string("paper_truck");
        r.problem(d.origin[k], path + ", a parameter of the vehicle \"" + name + "\", which is given by name",
                  "to sweep a vehicle's parameters, the vehicle inline (the content of its file as "
                  "base.vehicle); or a sweep of /vehicle over vehicle names");
        ok = false;
        continue;
      }
      try {
        const json::json_pointer p(d.set[k].first);
        if (!p.empty() && !scene_j.contains(p.parent_pointer()) && p.parent_pointer() != json::json_pointer())
          scene_j[p.parent_pointer()] = json::object();
        scene_j[p] = d.set[k].second;
        c.parameters[d.set[k].first] = d.set[k].second;
      } catch (const json::exception& e) {
        r.problem(d.origin[k], "cannot set " + d.set[k].first + " (" + e.what() + ")",
                  "a path whose parent is an object");
        ok = false;
      }
    }
    if (!ok) continue;
    std::vector<Problem> case_problems;
    c.scene = scene::read_scene(scene_j, "/base", ctx, case_problems);
    if (case_problems.empty()) scene::check_scene(c.scene, "/base", case_problems);
    if (record) {
      for (const auto& p : case_problems) c.problems.push_back({locate(p, d).pointer, p.found, p.allowed});
    } else {
      for (const auto& p : case_problems) {
        const Problem q = locate(p, d);
        // The base's own problems are reported once, not once per case.
        if (seen_messages.count(p.message()) && q.pointer.rfind("/base", 0) == 0) continue;
        if (seen_messages.insert(q.message()).second) problems.push_back(q);
      }
    }
    if (!c.refused()) {
      ++note_cases;
      for (const auto& p : scene::unused_settings(scene_j, c.scene, "/base")) {
        const Problem q = locate(p, d);
        const std::string key = q.pointer + "\n" + q.allowed;
        if (seen_notes.insert(key).second) notes.push_back(q);
        ++note_count[key];
      }
    }
    if (!c.refused())
      for (size_t k = 0; k < d.set.size(); ++k)
        if (d.set[k].first == "/vehicle" && d.set[k].second.is_string()) vehicle_contents[d.origin[k]] = c.scene.vehicle_ref;
    // A refused scene has defaults where its values were bad: keep it as written instead.
    c.scene_json = c.refused() ? scene_j : scene::scene_to_json(c.scene);
    st.cases.push_back(std::move(c));
  }
  if (!problems.empty()) throw scene::InvalidInput(source, problems);
  // A key of the base that has no effect in some cases only (a sweep switching cargo "none" on
  // a base with particles) is used by the others: a note only when no case uses it. A key a
  // case's sweep value set is noted where it was set.
  for (const auto& q : notes)
    if (q.pointer.rfind("/base", 0) != 0 || note_count[q.pointer + "\n" + q.allowed] == note_cases) st.notes.push_back(q);
  json definition_base = scene::scene_to_json(base_scene);
  if (base_scene.solver.contact_precision_auto) definition_base["solver"]["contact_precision"] = "auto";
  st.definition = {{"name", st.name}, {"description", st.description},
                   {"invalid_cases", record ? "record" : "refuse"},
                   {"base", definition_base}};
  if (j.contains("sweep")) {
    // as the base's, a sweep's vehicle is recorded as the file's content, not its name: the
    // definition reruns the same trucks anywhere, and an edited file is another truck
    json sweep = j.at("sweep");
    for (const auto& [origin, content] : vehicle_contents) {
      sweep[json::json_pointer(origin.substr(6))] = content;
      // a grid or zip axis labels a name by the name and an object by its position: keep the
      // names' labels, so that the definition reruns the same case names
      static const std::regex axis_value(R"(/sweep/(grid|zip)/[0-9]+)");
      const std::string axis = origin.substr(0, origin.rfind("/values/"));
      if (std::regex_match(axis, axis_value) && !sweep[json::json_pointer(axis.substr(6))].contains("labels")) {
        std::vector<Problem> ignored;
        scene::detail::JsonReader quiet(ignored);
        sweep[json::json_pointer(axis.substr(6))]["labels"] = read_axis(j.at(json::json_pointer(axis)), axis, quiet).labels;
      }
    }
    st.definition["sweep"] = sweep;
  }
  return st;
}

Study::Estimate Study::estimate() const {
  Estimate e;
  for (const auto& c : cases)
    if (!c.refused()) {  // a refused case never runs
      e.particle_steps += scene::estimated_particle_steps(c.scene);
      e.output_bytes += scene::estimated_output_bytes(c.scene);
    }
  return e;
}

std::string Case::refusal() const {
  std::string out;
  for (const auto& p : problems) out += (out.empty() ? "" : "; ") + p.message();
  return out;
}

int Study::refused_count() const {
  int n = 0;
  for (const auto& c : cases) n += c.refused();
  return n;
}

Study load_study(const std::string& path) {
  const scene::JsonFile f = scene::load_json_file(path, "study file (schemas/study.md)");
  return read_study(f.json, f.ctx, path);
}

}  // namespace silodyn::study
