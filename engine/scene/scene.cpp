// Scene JSON <-> structs (schemas/study.md), semantic checks and builder pieces.
#include "scene/scene.hpp"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <optional>

#include "scene/json_reader.hpp"

namespace silodyn::scene {

using nlohmann::json;
using detail::closed;
using detail::JsonReader;
using detail::left_open;
using detail::Range;
namespace fs = std::filesystem;

std::string Problem::message() const {
  return (pointer.empty() ? "/" : pointer) + ": found " + found + " (allowed: " + allowed + ")";
}

namespace {
std::string problems_text(const std::string& source, const std::vector<Problem>& problems) {
  std::string s = source + ": " + std::to_string(problems.size()) + " problem(s)";
  for (const auto& p : problems) s += "\n  " + p.message();
  return s;
}
}  // namespace

InvalidInput::InvalidInput(const std::string& source, std::vector<Problem> problems)
    : Error(problems_text(source, problems)), problems_(std::move(problems)) {}

namespace {

constexpr double kMaxSpeed = 60.0, kMaxTorque = 1e6, kMaxTime = 3600.0;
const double kPaperCylinderRadius = std::sqrt(9.0 / (3.0 * kPi));  // 0.977 m: the box's 9 m^3

std::string resolve(const std::string& base_dir, const std::string& path) {
  if (path.empty() || fs::path(path).is_absolute() || base_dir.empty()) return path;
  return (fs::path(base_dir) / path).lexically_normal().string();
}

std::vector<std::string> vehicle_search_dirs(const ReadContext& ctx) {
  std::vector<std::string> dirs;
  if (ctx.files_allowed) {
    if (!ctx.base_dir.empty()) dirs.push_back((fs::path(ctx.base_dir) / "vehicles").string());
    dirs.push_back(ctx.base_dir.empty() ? "." : ctx.base_dir);
  }
  dirs.insert(dirs.end(), ctx.vehicle_dirs.begin(), ctx.vehicle_dirs.end());
#ifdef SILODYN_SOURCE_DIR
  dirs.push_back(std::string(SILODYN_SOURCE_DIR) + "/studies/vehicles");
#endif
  // An installed silodyn: <prefix>/bin/silodyn finds <prefix>/share/silodyn/vehicles.
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    const fs::path installed = exe.parent_path().parent_path() / "share/silodyn/vehicles";
    if (installed != "/usr/share/silodyn/vehicles") dirs.push_back(installed.string());
  }
  dirs.push_back("/usr/share/silodyn/vehicles");
  return dirs;
}

}  // namespace

std::string vehicle_file(const std::string& name, const ReadContext& ctx) {
  if (name.find('/') != std::string::npos || name.ends_with(".json")) return resolve(ctx.base_dir, name);
  for (const auto& d : vehicle_search_dirs(ctx)) {
    const fs::path candidate = fs::path(d) / (name + ".json");
    if (fs::is_regular_file(candidate)) return candidate.string();
  }
  throw Error(name, "\"" + name + "\" (no " + name + ".json in " + detail::join(vehicle_search_dirs(ctx), ", ") + ")",
              "the name of a vehicle file in studies/vehicles, e.g. \"paper_truck\"");
}

namespace {

void read_vehicle(const json& v, const std::string& ptr, const ReadContext& ctx, Scene& s,
                  JsonReader& r) {
  s.vehicle_ref = v;
  std::string path;
  try {
    if (v.is_object()) {
      s.truck = vehicle::truck_from_json(v);
      return;
    }
    if (!v.is_string() || v.get<std::string>().empty()) {
      r.problem(ptr, detail::found_text(v),
                "a vehicle name from studies/vehicles, a vehicle file path or a vehicle object");
      return;
    }
    const std::string name = v.get<std::string>();
    const bool is_path = name.find('/') != std::string::npos || name.ends_with(".json");
    if (is_path && !ctx.files_allowed) {
      r.problem(ptr, "the file path \"" + name + "\" (a submitted study cannot name files on the server)",
                "a vehicle name from studies/vehicles, e.g. \"paper_truck\", or a vehicle object");
      return;
    }
    try {
      path = vehicle_file(name, ctx);
    } catch (const Error& e) {  // a name in none of the vehicle directories
      r.problem(ptr, e.problem(), e.allowed());
      return;
    }
    // The scene records the file's content, not its name: which truck ran stays in the
    // results (a file of the same name elsewhere, or an edited one, is another truck).
    const json file = vehicle::read_vehicle_file(path);
    s.truck = vehicle::truck_from_json(file);
    s.vehicle_ref = file;
  } catch (const Error& e) {
    const bool parts = !e.problem().empty();
    if (v.is_object())
      r.problem(ptr + e.where(), parts ? e.problem() : e.what(),
                parts ? e.allowed() : "a valid vehicle (studies/vehicles/README.md)");
    else if (parts) {
      // "FILE /pointer: problem", with the reader's own allowed values (one "allowed" only)
      const std::string& w = e.where();
      const std::string place = w.rfind(path, 0) == 0 ? w : path + (w.empty() ? "" : " " + w);
      r.problem(ptr, place + ": " + e.problem(),
                e.allowed().empty() ? "a valid vehicle file (studies/vehicles/README.md)" : e.allowed());
    } else {
      r.problem(ptr, path + ": " + e.what(), "a valid vehicle file (studies/vehicles/README.md)");
    }
  }
}

void read_tank(const json& t, const std::string& ptr, const ReadContext& ctx, TankSpec& k,
               JsonReader& r) {
  if (!r.object(t, ptr, {"preset", "shape", "length_m", "width_m", "height_m", "radius_m",
                         "compartments", "baffle_height_fraction", "stl_file", "stl_scale"}))
    return;
  k.baffle_height_fraction = r.number(t, ptr, "baffle_height_fraction", 1.0, left_open(0, 1));
  if (r.has(t, "preset") && r.has(t, "shape")) {
    r.problem(ptr + "/shape", "both \"preset\" and \"shape\"", "either a preset or a shape");
    return;
  }
  if (!r.has(t, "shape")) {
    k.preset = r.choice(t, ptr, "preset", "box-1", {"box-1", "box-2", "cylinder-3"});
    for (const char* key : {"length_m", "width_m", "height_m", "radius_m", "compartments",
                            "stl_file", "stl_scale"})
      if (r.has(t, key))
        r.problem(ptr + "/" + key, "a shape key with a preset",
                  "only \"baffle_height_fraction\" besides \"preset\" (or use \"shape\")");
    return;
  }
  k.preset = "";
  k.shape = r.choice(t, ptr, "shape", "box", {"box", "cylinder", "mesh"});
  std::vector<std::string> allowed = {"shape"};
  if (k.shape == "box") allowed = {"shape", "length_m", "width_m", "height_m", "compartments", "baffle_height_fraction"};
  if (k.shape == "cylinder") allowed = {"shape", "length_m", "radius_m", "compartments", "baffle_height_fraction"};
  if (k.shape == "mesh") allowed = {"shape", "stl_file", "stl_scale"};
  for (auto it = t.begin(); it != t.end(); ++it) {
    bool ok = false;
    for (const auto& a : allowed) ok = ok || a == it.key();
    if (!ok && it.key() != "preset")
      r.problem(ptr + "/" + detail::escape_token(it.key()), "not a key of shape \"" + k.shape + "\"", detail::join(allowed, ", "));
  }
  const Range positive{0, 100, true, false};
  k.length_m = r.number(t, ptr, "length_m", 3.0, positive);
  k.width_m = r.number(t, ptr, "width_m", 2.0, positive);
  k.height_m = r.number(t, ptr, "height_m", 1.5, positive);
  k.radius_m = r.number(t, ptr, "radius_m", kPaperCylinderRadius, positive);
  k.compartments = int(r.integer(t, ptr, "compartments", 1, 1, 50));
  k.stl_scale = r.number(t, ptr, "stl_scale", 1.0, {0, 1e6, true, false});
  if (k.shape == "mesh") {
    if (!ctx.files_allowed)
      r.problem(ptr + (r.has(t, "stl_file") ? "/stl_file" : "/shape"),
                "a mesh tank (a submitted study cannot name files on the server)",
                "shape \"box\" or \"cylinder\", or a preset");
    else if (!r.has(t, "stl_file"))
      r.problem(ptr + "/stl_file", "missing", "the path of a closed STL surface");
    else
      k.stl_file = resolve(ctx.base_dir, r.text(t, ptr, "stl_file", ""));
  }
}

void read_material(const json& m, const std::string& ptr, MaterialSpec& mat, JsonReader& r) {
  if (!r.object(m, ptr, {"radius_m", "radius_spread", "density_kg_m3", "contact_model", "k_n_N_m",
                         "c_n_Ns_m", "k_t_N_m", "c_t_Ns_m", "mu", "mu_wall", "rolling_mu",
                         "youngs_modulus_Pa", "poisson_ratio", "restitution"}))
    return;
  mat.radius_m = r.number(m, ptr, "radius_m", 0.0448, closed(1e-4, 1));
  mat.radius_spread = r.number(m, ptr, "radius_spread", 0.0, closed(0, 0.5));
  mat.density_kg_m3 = r.number(m, ptr, "density_kg_m3", 2500.0, closed(1, 1e5));
  dem::ContactLaw& law = mat.law;
  law.model = r.choice(m, ptr, "contact_model", "linear", {"linear", "hertz"}) == "hertz"
                  ? dem::NormalModel::Hertz
                  : dem::NormalModel::Linear;
  law.k_n = r.number(m, ptr, "k_n_N_m", 1.12e5, closed(1, 1e12));
  law.c_n = r.number(m, ptr, "c_n_Ns_m", 0.7, closed(0, 1e9));
  law.k_t = r.number(m, ptr, "k_t_N_m", law.k_n, closed(0, 1e12));
  law.c_t = r.number(m, ptr, "c_t_Ns_m", law.c_n, closed(0, 1e9));
  law.mu = r.number(m, ptr, "mu", 0.5, closed(0, 10));
  law.mu_wall = r.number(m, ptr, "mu_wall", law.mu, closed(0, 10));
  law.rolling_mu = r.number(m, ptr, "rolling_mu", 0.0, closed(0, 10));
  law.youngs_modulus = r.number(m, ptr, "youngs_modulus_Pa", 5e6, closed(1e3, 1e13));
  law.poisson_ratio = r.number(m, ptr, "poisson_ratio", 0.3, closed(0, 0.49));
  law.restitution = r.number(m, ptr, "restitution", 0.9, left_open(0, 1));
}

void read_cargo(const json& c, const std::string& ptr, CargoSpec& k, JsonReader& r) {
  if (!r.object(c, ptr, {"model", "mass_kg", "particles", "seed", "rigid_mass_properties", "material"}))
    return;
  const std::string model = r.choice(c, ptr, "model", "granular", {"granular", "rigid", "none"});
  k.model = model == "rigid" ? CargoModelKind::Rigid
            : model == "none" ? CargoModelKind::None
                              : CargoModelKind::Granular;
  if (r.has(c, "mass_kg") && r.has(c, "particles"))
    r.problem(ptr + "/particles", "both \"mass_kg\" and \"particles\"", "one of them");
  k.mass_kg = r.number(c, ptr, "mass_kg", 4700.0, closed(0, 1e6));
  k.particles = uint32_t(r.integer(c, ptr, "particles", 0, 1, static_cast<long long>(kMaxParticles)));
  if (k.particles > 0) k.mass_kg = 0.0;
  k.seed = uint64_t(r.integer(c, ptr, "seed", 1, 0, (1LL << 53)));
  k.rigid_from_settled_bed =
      r.choice(c, ptr, "rigid_mass_properties", "settled_bed", {"settled_bed", "uniform_fill"}) ==
      "settled_bed";
  if (r.has(c, "material")) read_material(c.at("material"), ptr + "/material", k.material, r);
}

void read_maneuver(const json& m, const std::string& ptr, ManeuverSpec& k, JsonReader& r) {
  if (!m.is_object()) {
    r.problem(ptr, detail::found_text(m), "an object");
    return;
  }
  const std::string type = r.choice(m, ptr, "type", "braking",
                                    {"braking", "lane_change", "steady_circle", "step_steer",
                                     "tank_deceleration"});
  const Range speed = closed(0, kMaxSpeed), moving = left_open(0, kMaxSpeed), time{0, kMaxTime, true, false};
  if (type == "braking") {
    k.kind = ManeuverKind::Braking;
    r.object(m, ptr, {"type", "speed_m_s", "brake_torque_Nm", "max_time_s"});
    k.braking.v0_m_s = r.number(m, ptr, "speed_m_s", 20.0, speed);
    k.braking.t_max_s = r.number(m, ptr, "max_time_s", 15.0, time);
    if (r.has(m, "brake_torque_Nm")) {
      const json& b = m.at("brake_torque_Nm");
      const std::string bp = ptr + "/brake_torque_Nm";
      if (r.object(b, bp, {"front", "rear"})) {
        for (const char* key : {"front", "rear"})
          if (!b.contains(key)) r.problem(bp + "/" + key, "missing", "brake torque per wheel, N m");
        k.braking.front_brake_torque_Nm = r.number(b, bp, "front", 10000.0, closed(0, kMaxTorque));
        k.braking.rear_brake_torque_Nm = r.number(b, bp, "rear", 5000.0, closed(0, kMaxTorque));
      }
    }
  } else if (type == "lane_change") {
    k.kind = ManeuverKind::LaneChange;
    r.object(m, ptr, {"type", "standard", "speed_m_s", "iso1_offset_m"});
    k.lane_change.standard = r.choice(m, ptr, "standard", "iso3888-1", {"iso3888-1", "iso3888-2"}) == "iso3888-2"
                                 ? vehicle::LaneChangeStandard::Iso3888_2
                                 : vehicle::LaneChangeStandard::Iso3888_1;
    // the course is driven at a speed: below 1 m/s the driver never gets through it
    k.lane_change.speed_m_s = r.number(m, ptr, "speed_m_s", 20.0, closed(1, kMaxSpeed));
    k.lane_change.iso1_offset_m = r.number(m, ptr, "iso1_offset_m", 3.5, closed(0, 20));
  } else if (type == "steady_circle") {
    k.kind = ManeuverKind::SteadyCircle;
    r.object(m, ptr, {"type", "radius_m", "speed_m_s", "max_time_s"});
    k.circle.radius_m = r.number(m, ptr, "radius_m", 50.0, {1, 1e4, false, false});
    k.circle.speed_m_s = r.number(m, ptr, "speed_m_s", 8.0, moving);
    // the metrics are means over the last 5 s (vehicle::CircleMetrics): the run is longer
    k.circle.t_max_s = r.number(m, ptr, "max_time_s", 40.0, {5, kMaxTime, true, false});
  } else if (type == "step_steer") {
    k.kind = ManeuverKind::StepSteer;
    r.object(m, ptr, {"type", "speed_m_s", "steer_rad", "step_time_s", "max_time_s"});
    k.step_steer.speed_m_s = r.number(m, ptr, "speed_m_s", 15.0, moving);
    k.step_steer.steer_rad = r.number(m, ptr, "steer_rad", 0.03, closed(-0.6, 0.6));
    k.step_steer.t_step_s = r.number(m, ptr, "step_time_s", 0.5, closed(0, kMaxTime));
    k.step_steer.t_max_s = r.number(m, ptr, "max_time_s", 6.0, time);
    if (k.step_steer.t_step_s >= k.step_steer.t_max_s)
      r.problem(ptr + "/step_time_s",
                std::to_string(k.step_steer.t_step_s) + " s, not before the run's end (max_time_s " +
                    std::to_string(k.step_steer.t_max_s) + " s)",
                "a step time before max_time_s");
  } else {
    k.kind = ManeuverKind::TankDeceleration;
    r.object(m, ptr, {"type", "deceleration_g", "ramp_s", "duration_s"});
    k.tank_deceleration.deceleration_g = r.number(m, ptr, "deceleration_g", 0.45, closed(-10, 10));
    k.tank_deceleration.ramp_s = r.number(m, ptr, "ramp_s", 0.0, closed(0, kMaxTime));
    k.tank_deceleration.duration_s = r.number(m, ptr, "duration_s", 2.0, time);
  }
}

void read_solver(const json& s, const std::string& ptr, SolverSpec& k, JsonReader& r) {
  if (!r.object(s, ptr, {"dem_dt_s", "truck_dt_s", "macro_steps", "coupling", "skin_fraction",
                         "contact_precision", "settle"}))
    return;
  if (r.has(s, "dem_dt_s") && s.at("dem_dt_s").is_string()) {
    if (s.at("dem_dt_s") == "auto")
      k.dem_dt_auto = true;
    else
      r.problem(ptr + "/dem_dt_s", detail::found_text(s.at("dem_dt_s")),
                "a number in [1e-07, 0.01] or \"auto\"");
  } else {
    k.dem_dt_s = r.number(s, ptr, "dem_dt_s", 1e-4, closed(1e-7, 1e-2));
  }
  k.truck_dt_s = r.number(s, ptr, "truck_dt_s", 1e-3, closed(1e-5, 1e-2));
  k.macro_steps = int(r.integer(s, ptr, "macro_steps", 1, 1, 1000));
  k.skin_fraction = r.number(s, ptr, "skin_fraction", 0.25, closed(0.01, 2));
  const std::string precision = r.choice(s, ptr, "contact_precision", "auto", {"auto", "double", "float32"});
  k.contact_precision = precision == "float32" ? dem::ContactPrecision::Float32 : dem::ContactPrecision::Double;
  k.contact_precision_auto = precision == "auto";  // read_scene resolves it with the cargo's law
  if (r.has(s, "coupling")) {
    const json& c = s.at("coupling");
    const std::string cp = ptr + "/coupling";
    if (r.object(c, cp, {"scheme", "input", "wrench", "inertia_split"})) {
      cosim::CouplingSettings& cs = k.coupling;
      cs.scheme = r.choice(c, cp, "scheme", "gauss_seidel", {"gauss_seidel", "jacobi"}) == "jacobi"
                      ? cosim::Scheme::Jacobi
                      : cosim::Scheme::GaussSeidel;
      cs.input = r.choice(c, cp, "input", "hold", {"hold", "extrapolate"}) == "extrapolate"
                     ? cosim::InputMode::Extrapolate
                     : cosim::InputMode::Hold;
      cs.wrench = r.choice(c, cp, "wrench", "average", {"average", "last"}) == "last"
                      ? cosim::WrenchSample::Last
                      : cosim::WrenchSample::Average;
      if (r.has(c, "inertia_split")) {
        if (c.at("inertia_split").is_boolean())
          cs.inertia_split = c.at("inertia_split").get<bool>();
        else
          r.problem(cp + "/inertia_split", detail::found_text(c.at("inertia_split")), "true or false");
      }
    }
  }
  if (r.has(s, "settle")) {
    const json& st = s.at("settle");
    const std::string sp = ptr + "/settle";
    if (r.object(st, sp, {"drag_rate_1_s", "min_time_s", "max_time_s", "ke_per_weight"})) {
      k.settle.drag_rate = r.number(st, sp, "drag_rate_1_s", 5.0, closed(0, 1000));
      k.settle.min_time_s = r.number(st, sp, "min_time_s", 0.3, closed(0, 60));
      k.settle.max_time_s = r.number(st, sp, "max_time_s", 10.0, left_open(0, 600));
      k.settle.ke_per_weight = r.number(st, sp, "ke_per_weight", 1e-5, left_open(0, 1));
      if (k.settle.min_time_s > k.settle.max_time_s)
        r.problem(sp + "/min_time_s",
                  format_number(k.settle.min_time_s) + " s, longer than max_time_s " + format_number(k.settle.max_time_s) + " s",
                  "min_time_s <= max_time_s");
    }
  }
}

void read_outputs(const json& o, const std::string& ptr, OutputSpec& k, JsonReader& r) {
  if (!r.object(o, ptr, {"interval_s", "snapshots_interval_s"})) return;
  k.interval_s = r.number(o, ptr, "interval_s", 1e-3, closed(1e-5, 10));
  k.snapshots_interval_s = r.number(o, ptr, "snapshots_interval_s", 0.0, closed(0, kMaxTime));
}

}  // namespace

Scene read_scene(const json& j, const std::string& prefix, const ReadContext& ctx,
                 std::vector<Problem>& problems) {
  Scene s;
  JsonReader r(problems);
  if (!r.object(j, prefix, {"vehicle", "tank", "cargo", "maneuver", "solver", "outputs"})) return s;
  read_vehicle(j.contains("vehicle") ? j.at("vehicle") : json("paper_truck"), prefix + "/vehicle",
               ctx, s, r);
  if (j.contains("tank")) read_tank(j.at("tank"), prefix + "/tank", ctx, s.tank, r);
  if (j.contains("cargo")) read_cargo(j.at("cargo"), prefix + "/cargo", s.cargo, r);
  // the linear law's tangential spring carries the friction: none with friction on is no law
  // (for a cargo that builds particles; rigid cargo from a uniform fill and none take no law)
  if (const dem::ContactLaw& law = s.cargo.material.law;
      s.needs_dem() && law.model == dem::NormalModel::Linear && law.tangential() && law.k_t == 0.0)
    r.problem(prefix + "/cargo/material/k_t_N_m", "0 with friction on (mu " + detail::found_text(law.mu) +
                  ", mu_wall " + detail::found_text(law.mu_wall) + ")",
              "above 0 when mu or mu_wall is above 0 (the linear law's tangential spring)");
  if (j.contains("maneuver")) read_maneuver(j.at("maneuver"), prefix + "/maneuver", s.maneuver, r);
  read_solver(j.contains("solver") ? j.at("solver") : json::object(), prefix + "/solver", s.solver, r);
  if (j.contains("outputs")) read_outputs(j.at("outputs"), prefix + "/outputs", s.outputs, r);
  // "auto": the scene then says what runs (and write_scene writes it, not "auto")
  if (s.solver.contact_precision_auto) {
    const MaterialSpec& m = s.cargo.material;
    s.solver.contact_precision = dem::auto_precision(m.law, m.radius_m, m.radius_spread, m.density_kg_m3);
  }
  if (const char* why = dem::float32_refusal(s.cargo.material.law);
      why && s.solver.contact_precision == dem::ContactPrecision::Float32 && s.needs_dem())
    r.problem(prefix + "/solver/contact_precision", std::string("\"float32\" with ") + why,
              "\"auto\" (or no contact_precision: double for this law), \"double\", or \"float32\" "
              "with contact_model \"linear\" and rolling_mu 0 (the Hertz and rolling kernels are "
              "double only)");
  if (s.maneuver.kind == ManeuverKind::TankDeceleration && s.cargo.model != CargoModelKind::Granular)
    r.problem(prefix + "/cargo/model", "\"" + std::string(s.cargo.model == CargoModelKind::Rigid ? "rigid" : "none") +
                                           "\" with maneuver \"tank_deceleration\"",
              "\"granular\" (the tank-only maneuver moves particles, nothing else)");
  return s;
}

json scene_to_json(const Scene& s) {
  json j;
  j["vehicle"] = s.vehicle_ref;
  const TankSpec& t = s.tank;
  if (!t.preset.empty()) {
    j["tank"] = {{"preset", t.preset}, {"baffle_height_fraction", t.baffle_height_fraction}};
  } else if (t.shape == "box") {
    j["tank"] = {{"shape", "box"},          {"length_m", t.length_m},
                 {"width_m", t.width_m},    {"height_m", t.height_m},
                 {"compartments", t.compartments}, {"baffle_height_fraction", t.baffle_height_fraction}};
  } else if (t.shape == "cylinder") {
    j["tank"] = {{"shape", "cylinder"},      {"length_m", t.length_m},
                 {"radius_m", t.radius_m},   {"compartments", t.compartments},
                 {"baffle_height_fraction", t.baffle_height_fraction}};
  } else {
    j["tank"] = {{"shape", "mesh"}, {"stl_file", t.stl_file}, {"stl_scale", t.stl_scale}};
  }
  const CargoSpec& c = s.cargo;
  const MaterialSpec& m = c.material;
  json cargo = {{"model", c.model == CargoModelKind::Granular ? "granular"
                          : c.model == CargoModelKind::Rigid  ? "rigid"
                                                              : "none"},
                {"seed", c.seed},
                {"rigid_mass_properties", c.rigid_from_settled_bed ? "settled_bed" : "uniform_fill"}};
  if (c.particles > 0)
    cargo["particles"] = c.particles;
  else
    cargo["mass_kg"] = c.mass_kg;
  cargo["material"] = {{"radius_m", m.radius_m},
                       {"radius_spread", m.radius_spread},
                       {"density_kg_m3", m.density_kg_m3},
                       {"contact_model", m.law.model == dem::NormalModel::Hertz ? "hertz" : "linear"},
                       {"k_n_N_m", m.law.k_n},
                       {"c_n_Ns_m", m.law.c_n},
                       {"k_t_N_m", m.law.k_t},
                       {"c_t_Ns_m", m.law.c_t},
                       {"mu", m.law.mu},
                       {"mu_wall", m.law.mu_wall},
                       {"rolling_mu", m.law.rolling_mu},
                       {"youngs_modulus_Pa", m.law.youngs_modulus},
                       {"poisson_ratio", m.law.poisson_ratio},
                       {"restitution", m.law.restitution}};
  j["cargo"] = cargo;
  const ManeuverSpec& mv = s.maneuver;
  switch (mv.kind) {
    case ManeuverKind::Braking:
      j["maneuver"] = {{"type", "braking"},
                       {"speed_m_s", mv.braking.v0_m_s},
                       {"brake_torque_Nm", {{"front", mv.braking.front_brake_torque_Nm},
                                            {"rear", mv.braking.rear_brake_torque_Nm}}},
                       {"max_time_s", mv.braking.t_max_s}};
      break;
    case ManeuverKind::LaneChange:
      j["maneuver"] = {{"type", "lane_change"},
                       {"standard", mv.lane_change.standard == vehicle::LaneChangeStandard::Iso3888_2
                                        ? "iso3888-2"
                                        : "iso3888-1"},
                       {"speed_m_s", mv.lane_change.speed_m_s},
                       {"iso1_offset_m", mv.lane_change.iso1_offset_m}};
      break;
    case ManeuverKind::SteadyCircle:
      j["maneuver"] = {{"type", "steady_circle"},
                       {"radius_m", mv.circle.radius_m},
                       {"speed_m_s", mv.circle.speed_m_s},
                       {"max_time_s", mv.circle.t_max_s}};
      break;
    case ManeuverKind::StepSteer:
      j["maneuver"] = {{"type", "step_steer"},
                       {"speed_m_s", mv.step_steer.speed_m_s},
                       {"steer_rad", mv.step_steer.steer_rad},
                       {"step_time_s", mv.step_steer.t_step_s},
                       {"max_time_s", mv.step_steer.t_max_s}};
      break;
    case ManeuverKind::TankDeceleration:
      j["maneuver"] = {{"type", "tank_deceleration"},
                       {"deceleration_g", mv.tank_deceleration.deceleration_g},
                       {"ramp_s", mv.tank_deceleration.ramp_s},
                       {"duration_s", mv.tank_deceleration.duration_s}};
      break;
  }
  const SolverSpec& sv = s.solver;
  j["solver"] = {{"dem_dt_s", sv.dem_dt_auto ? json("auto") : json(sv.dem_dt_s)},
                 {"truck_dt_s", sv.truck_dt_s},
                 {"macro_steps", sv.macro_steps},
                 {"coupling", {{"scheme", cosim::scheme_name(sv.coupling.scheme)},
                               {"input", cosim::input_name(sv.coupling.input)},
                               {"wrench", cosim::wrench_name(sv.coupling.wrench)},
                               {"inertia_split", sv.coupling.inertia_split}}},
                 {"skin_fraction", sv.skin_fraction},
                 {"contact_precision", dem::precision_name(sv.contact_precision)},
                 {"settle", {{"drag_rate_1_s", sv.settle.drag_rate},
                             {"min_time_s", sv.settle.min_time_s},
                             {"max_time_s", sv.settle.max_time_s},
                             {"ke_per_weight", sv.settle.ke_per_weight}}}};
  j["outputs"] = {{"interval_s", s.outputs.interval_s},
                  {"snapshots_interval_s", s.outputs.snapshots_interval_s}};
  return j;
}

vehicle::Maneuver ManeuverSpec::vehicle_maneuver() const {
  switch (kind) {
    case ManeuverKind::LaneChange: return lane_change;
    case ManeuverKind::SteadyCircle: return circle;
    case ManeuverKind::StepSteer: return step_steer;
    default: return braking;
  }
}

double ManeuverSpec::max_time_s() const {
  switch (kind) {
    case ManeuverKind::Braking: return braking.t_max_s;
    case ManeuverKind::SteadyCircle: return circle.t_max_s;
    case ManeuverKind::StepSteer: return step_steer.t_max_s;
    case ManeuverKind::TankDeceleration: return tank_deceleration.duration_s;
    case ManeuverKind::LaneChange: {
      // The course length over the speed plus a run-out: an upper bound for progress bars.
      const auto c = vehicle::iso3888_course(lane_change.standard, 2.5, lane_change.iso1_offset_m);
      return (c.x_end + 60.0) / std::max(1.0, lane_change.speed_m_s);
    }
  }
  return 0.0;
}

double ManeuverSpec::initial_speed_m_s() const {
  switch (kind) {
    case ManeuverKind::Braking: return braking.v0_m_s;
    case ManeuverKind::LaneChange: return lane_change.speed_m_s;
    case ManeuverKind::SteadyCircle: return circle.speed_m_s;
    case ManeuverKind::StepSteer: return step_steer.speed_m_s;
    case ManeuverKind::TankDeceleration: return 0.0;
  }
  return 0.0;
}

namespace {
double mean_sphere_volume(const MaterialSpec& m) {
  // <r^3> of a uniform radius distribution r (1 +- spread): r^3 (1 + spread^2) to first order.
  return 4.0 / 3.0 * kPi * m.radius_m * m.radius_m * m.radius_m * (1.0 + m.radius_spread * m.radius_spread);
}
}  // namespace

double CargoSpec::particle_volume_m3() const {
  return particles > 0 ? particles * mean_sphere_volume(material) : mass_kg / material.density_kg_m3;
}
int TankSpec::compartment_count() const {
  if (!preset.empty()) return preset == "box-2" ? 2 : preset == "cylinder-3" ? 3 : 1;
  return shape == "mesh" ? 1 : compartments;
}
double CargoSpec::load_mass_kg() const {
  return particles > 0 ? particle_volume_m3() * material.density_kg_m3 : mass_kg;
}
double CargoSpec::particle_count_estimate() const {
  return particles > 0 ? double(particles) : particle_volume_m3() / mean_sphere_volume(material);
}

double estimated_particle_steps(const Scene& s) {
  if (!s.needs_dem()) return 0.0;
  const double t = s.solver.settle.max_time_s + (s.granular() ? s.maneuver.max_time_s() : 0.0);
  return s.cargo.particle_count_estimate() * t / dem_dt(s);
}

double estimated_output_bytes(const Scene& s) {
  // the step the series are sampled on: the truck's (rigid or no cargo), the macro step (granular
  // cargo with a truck), the DEM step (the tank deceleration, which has no truck: macro_steps
  // does not apply to it); a row every round(interval / step) steps, at least every step
  const double step = !s.maneuver.has_truck() ? dem_dt(s)
                      : s.granular()          ? s.solver.macro_steps * dem_dt(s)
                                              : s.solver.truck_dt_s;
  const auto every = [&](double interval) { return step * std::max(1.0, std::round(interval / step)); };
  const double t = s.maneuver.max_time_s();
  double bytes = (t / every(s.outputs.interval_s) + 2.0) * kSeriesBytesPerRow;
  if (s.granular() && s.outputs.snapshots_interval_s > 0)
    bytes += (t / every(s.outputs.snapshots_interval_s) + 2.0) *
             (s.cargo.particle_count_estimate() * 28.0 + kSnapshotOverheadBytes);
  return bytes;
}

bool Scene::needs_dem() const {
  return cargo.model == CargoModelKind::Granular ||
         (cargo.model == CargoModelKind::Rigid && cargo.rigid_from_settled_bed);
}

dem::Tank build_tank(const TankSpec& t) {
  if (t.preset == "box-1") return t.baffle_height_fraction == 1.0 ? dem::make_paper_tank("box-1") : dem::make_box_tank(3.0, 2.0, 1.5, 1, t.baffle_height_fraction);
  if (t.preset == "box-2" || t.preset == "cylinder-3") {
    if (t.baffle_height_fraction == 1.0) return dem::make_paper_tank(t.preset);
    dem::Tank k = t.preset == "box-2"
                      ? dem::make_box_tank(3.0, 2.0, 1.5, 2, t.baffle_height_fraction)
                      : dem::make_cylinder_tank(3.0, kPaperCylinderRadius, 3, t.baffle_height_fraction);
    k.name = t.preset + "-baffle" + format_number(t.baffle_height_fraction, 3);
    return k;
  }
  if (t.shape == "box") return dem::make_box_tank(t.length_m, t.width_m, t.height_m, t.compartments, t.baffle_height_fraction);
  if (t.shape == "cylinder") return dem::make_cylinder_tank(t.length_m, t.radius_m, t.compartments, t.baffle_height_fraction);
  return dem::make_mesh_tank(t.stl_file, t.stl_scale);
}

dem::FillSpec fill_spec(const CargoSpec& c) {
  dem::FillSpec f;
  f.count = c.particles;
  f.target_mass_kg = c.particles > 0 ? 0.0 : c.mass_kg;
  f.radius_m = c.material.radius_m;
  f.radius_spread = c.material.radius_spread;
  f.density = c.material.density_kg_m3;
  f.seed = c.seed;
  return f;
}

namespace {
dem::StabilityLimit scene_limit(const Scene& s) {
  const MaterialSpec& m = s.cargo.material;
  const double r_min = m.radius_m * (1.0 - m.radius_spread);
  const double m_min = m.density_kg_m3 * 4.0 / 3.0 * kPi * r_min * r_min * r_min;
  return dem::stability_limit(m.law, m_min, r_min);
}
}  // namespace

double dem_dt(const Scene& s) {
  return s.solver.dem_dt_auto ? dem::auto_dt(scene_limit(s)) : s.solver.dem_dt_s;
}

Vec3 tank_origin_in_dem(const dem::Tank& tank) {
  return Vec3(0.5 * (tank.lo.x() + tank.hi.x()), 0.5 * (tank.lo.y() + tank.hi.y()), tank.lo.z());
}

std::vector<Problem> unused_settings(const json& j, const Scene& s, const std::string& prefix) {
  std::vector<Problem> out;
  const auto given = [&](const std::string& ptr) {
    const json::json_pointer p(ptr);
    return j.contains(p) && !j.at(p).is_null();
  };
  const auto note = [&](const std::string& ptr, const std::string& why) {
    if (given(ptr)) out.push_back({prefix + ptr, "a setting that has no effect", why});
  };
  if (s.cargo.model == CargoModelKind::None) {
    for (const char* k : {"mass_kg", "particles", "material", "rigid_mass_properties", "seed"})
      note(std::string("/cargo/") + k, "cargo \"none\" carries nothing");
  } else {
    const bool hertz = s.cargo.material.law.model == dem::NormalModel::Hertz;
    const bool dem_cargo = s.needs_dem();
    for (const char* k : {"k_n_N_m", "k_t_N_m", "c_n_Ns_m", "c_t_Ns_m"})
      if (hertz) note(std::string("/cargo/material/") + k, "the Hertz law takes youngs_modulus_Pa, poisson_ratio and restitution");
    for (const char* k : {"youngs_modulus_Pa", "poisson_ratio", "restitution"})
      if (!hertz) note(std::string("/cargo/material/") + k, "the linear law takes k_n_N_m, k_t_N_m, c_n_Ns_m and c_t_Ns_m");
    if (!dem_cargo)
      for (const char* k : {"material/radius_m", "material/radius_spread", "seed"})
        note(std::string("/cargo/") + k, "rigid cargo from a uniform fill has no particles");
  }
  if (s.maneuver.kind == ManeuverKind::LaneChange && s.maneuver.lane_change.standard == vehicle::LaneChangeStandard::Iso3888_2)
    note("/maneuver/iso1_offset_m", "it is ISO 3888-1's lane offset; this is ISO 3888-2");
  if (s.tank.compartment_count() == 1) note("/tank/baffle_height_fraction", "one compartment has no baffle");
  if (s.outputs.snapshots_interval_s > 0 && s.cargo.model != CargoModelKind::Granular)
    note("/outputs/snapshots_interval_s", "snapshots are of the granular bed; this cargo has none");
  return out;
}

void check_scene(const Scene& s, const std::string& prefix, std::vector<Problem>& problems) {
  JsonReader r(problems);
  const bool uniform_fill = s.cargo.model == CargoModelKind::Rigid && !s.cargo.rigid_from_settled_bed;
  const bool mesh = s.tank.preset.empty() && s.tank.shape == "mesh";
  // The tank, built once for the checks that need it (a mesh's is read from its file).
  std::optional<dem::Tank> tank;
  if (s.needs_dem() || uniform_fill || mesh) {
    try {
      tank = build_tank(s.tank);
    } catch (const Error& e) {
      // the error's own what and allowed (a mesh file's names the file), at the mesh's key
      if (s.needs_dem() || uniform_fill)
        r.problem(prefix + (mesh ? "/tank/stl_file" : "/tank"), e.where().empty() ? e.problem() : e.where() + ": " + e.problem(),
                  e.allowed().empty() ? "a tank that can be built" : e.allowed());
    }
  }
  const Vec3 size = tank ? Vec3(tank->hi - tank->lo) : Vec3::Zero();
  // The box and cylinder sizes are read up to 100 m; a mesh's comes from its file, where a
  // drawing in millimetres without stl_scale makes a tank a thousand times too large.
  if (tank && mesh && size.maxCoeff() > 100.0)
    r.problem(prefix + "/tank/stl_scale",
              format_number(s.tank.stl_scale) + ": the mesh is " + format_number(size.maxCoeff()) +
                  " m across (an STL drawn in millimetres needs stl_scale 0.001)",
              "a tank at most 100 m across, as for a box or cylinder");
  if (tank && uniform_fill) {
    const double volume = s.cargo.load_mass_kg() / s.cargo.bulk_density_kg_m3();
    if (volume > tank->interior_volume)
      r.problem(prefix + (s.cargo.particles > 0 ? "/cargo/particles" : "/cargo/mass_kg"),
                format_number(s.cargo.load_mass_kg()) + " kg at the bulk density " +
                    format_number(s.cargo.bulk_density_kg_m3()) + " kg/m^3 (0.6 x the material's) is " +
                    format_number(volume) + " m^3, more than the tank's " + format_number(tank->interior_volume) + " m^3",
                "a uniform fill that fits the tank: at most " +
                    format_number(tank->interior_volume * s.cargo.bulk_density_kg_m3()) + " kg");
  }
  if (s.needs_dem()) {
    // Random sequential insertion of equal spheres jams near a solid fraction of 0.38; the
    // fill itself is the exact test, this catches the hopeless cases before anything runs.
    constexpr double kInsertionLimit = 0.38;
    const MaterialSpec& m = s.cargo.material;
    const double r_max = m.radius_m * (1.0 + m.radius_spread);
    const double volume = s.cargo.particle_volume_m3();
    const int compartments = s.tank.compartment_count();
    if (!tank) {
      // (refused above)
    } else if (const double count = s.cargo.particle_count_estimate(); count > kMaxParticles)
      r.problem(prefix + "/cargo/mass_kg",
                format_number(s.cargo.mass_kg) + " kg of " + format_number(m.radius_m) + " m particles: about " +
                    format_number(count, 3) + " particles",
                "at most " + format_number(kMaxParticles, 3) + " particles (as for cargo.particles): larger particles or less mass");
    else if (2.0 * r_max >= size.minCoeff())
      r.problem(prefix + "/cargo/material/radius_m",
                format_number(m.radius_m) + " m (largest particle " + format_number(2 * r_max) +
                    " m across, tank " + format_number(size.minCoeff()) + " m in its smallest dimension)",
                "particles smaller than the tank");
    else if (compartments > 1 && 2.0 * r_max >= size.x() / compartments)
      r.problem(prefix + "/cargo/material/radius_m",
                format_number(m.radius_m) + " m (largest particle " + format_number(2 * r_max) + " m across, each of the " +
                    std::to_string(compartments) + " compartments " + format_number(size.x() / compartments) + " m long)",
                "particles smaller than a compartment: fewer compartments or smaller particles");
    else if (volume > kInsertionLimit * tank->interior_volume)
      r.problem(prefix + (s.cargo.particles > 0 ? "/cargo/particles" : "/cargo/mass_kg"),
                format_number(volume) + " m^3 of particles for a " +
                    format_number(tank->interior_volume) + " m^3 tank (solid fraction " +
                    format_number(volume / tank->interior_volume, 3) + ")",
                "a solid fraction up to " + format_number(kInsertionLimit) +
                    " (random insertion cannot place more): less cargo, a bigger tank or other particles");
    const dem::StabilityLimit lim = scene_limit(s);
    const dem::ContactLaw& law = s.cargo.material.law;
    std::string defaulted;  // the tangential values the user may not have written
    if (lim.reason.rfind("tangential spring", 0) == 0 && law.k_t == law.k_n)
      defaulted = "; k_t_N_m is k_n_N_m unless given";
    else if (lim.reason.rfind("tangential dashpot", 0) == 0 && law.c_t == law.c_n)
      defaulted = "; c_t_Ns_m is c_n_Ns_m unless given";
    if (s.solver.dem_dt_auto && dem::auto_dt(lim) < 1e-7)
      r.problem(prefix + "/solver/dem_dt_s",
                "\"auto\", which picks " + format_number(dem::auto_dt(lim)) + " s for these particles (" + lim.reason +
                    defaulted + ")",
                "a contact whose step is at least 1e-7 s, as for a number: softer contacts or larger particles");
    if (!s.solver.dem_dt_auto && s.solver.dem_dt_s > lim.dt_max)
      r.problem(prefix + "/solver/dem_dt_s",
                format_number(s.solver.dem_dt_s) + " s, above the stability limit " +
                    format_number(lim.dt_max) + " s (" + lim.reason + defaulted + ")",
                "dem_dt_s <= " + format_number(lim.dt_max) + ", or \"auto\"");
  }
  if (s.maneuver.has_truck()) {
    const double h = s.granular() ? s.solver.macro_steps * dem_dt(s) : s.solver.truck_dt_s;
    // a steering maneuver needs a steered axle: without one the truck drove straight past the
    // lane change's second lane, its cones untouched, and reported it completed
    const ManeuverKind k = s.maneuver.kind;
    if ((k == ManeuverKind::LaneChange || k == ManeuverKind::SteadyCircle || k == ManeuverKind::StepSteer) &&
        !s.truck.front.steered && !s.truck.rear.steered)
      r.problem(prefix + "/vehicle", "a vehicle with no steered axle (front_axle.steered and rear_axle.steered false)",
                "a steered axle for a steering maneuver (lane change, steady circle, step steer)");
    try {
      const vehicle::Truck truck(s.truck, {}, 0.0);
      // What the tyres carry at rest with the load (a point mass at the tank frame's origin, on
      // its floor: close enough for a bound): far beyond its data a tyre model extrapolates, and
      // a 100 t load on the paper truck braked with its speed rising and reported "ok".
      // times nominal_load_N: the tyre data are at 1 and 2 times; the stiff and extreme study
      // runs a load of 3 times the truck's mass (3.7 times on a front tyre), and 100 t (9 times)
      // braked with the speed rising
      constexpr double kMaxStaticTyreLoad = 4.0;
      if (s.cargo.model != CargoModelKind::None && s.cargo.load_mass_kg() > 0) {
        cargo::MassProperties load;
        load.mass_kg = s.cargo.load_mass_kg();
        const vehicle::Truck loaded(s.truck, load, 0.0);
        static const char* kWheel[] = {"front left", "front right", "rear left", "rear right"};
        for (int i = 0; i < vehicle::kWheels; ++i) {
          const vehicle::AxleParams& ax = i < 2 ? s.truck.front : s.truck.rear;
          const double per_tyre = loaded.static_wheel_loads()[size_t(i)] / ax.tyre.tyres_per_wheel;
          if (per_tyre > kMaxStaticTyreLoad * ax.tyre.nominal_load_N) {
            r.problem(prefix + (s.cargo.particles > 0 ? "/cargo/particles" : "/cargo/mass_kg"),
                      format_number(load.mass_kg) + " kg of cargo: the " + kWheel[i] + " tyre carries " +
                          format_number(per_tyre, 3) + " N at rest, " + format_number(per_tyre / ax.tyre.nominal_load_N, 3) +
                          " times its nominal load",
                      "at most " + format_number(kMaxStaticTyreLoad) +
                          " times each tyre's nominal_load_N at rest (its data are at 1 and 2 times): less cargo, "
                          "or a vehicle that carries it");
            break;
          }
        }
      }
      const double limit = truck.step_limit_s();
      if (h > limit)
        r.problem(prefix + (s.granular() ? "/solver/macro_steps" : "/solver/truck_dt_s"),
                  "truck step " + format_number(h) + " s, above the truck's step limit " +
                      format_number(limit) + " s",
                  !s.granular() ? "truck_dt_s <= " + format_number(limit) + " s"
                  : limit < dem_dt(s)
                      ? "macro_steps x dem_dt_s <= " + format_number(limit) + " s: no macro_steps fits at dem_dt_s " +
                            format_number(dem_dt(s)) + " s; a DEM step of at most " + format_number(limit) + " s"
                      : "macro_steps x dem_dt_s <= " + format_number(limit) + " s, i.e. macro_steps <= " +
                            std::to_string(long(std::floor(limit / dem_dt(s)))) + " at dem_dt_s " +
                            format_number(dem_dt(s)) + " s");
    } catch (const Error& e) {
      r.problem(prefix + "/vehicle", e.what(), "a vehicle that can be built");
    }
  }
}

JsonFile load_json_file(const std::string& path, const std::string& what) {
  std::ifstream in(path);
  if (!in) throw InvalidInput(path, {{"", "cannot open " + path, "a readable " + what}});
  JsonFile f;
  try {
    f.json = parse_json_text(in);
  } catch (const Error& e) {  // not JSON, too deep, a key twice, beyond a double, not readable (a directory)
    throw InvalidInput(path, {{e.where(), e.problem(), e.allowed() + ", in a " + what}});
  }
  f.ctx.base_dir = fs::path(path).parent_path().string();
  return f;
}

}  // namespace silodyn::scene
