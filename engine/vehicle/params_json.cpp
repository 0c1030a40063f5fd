// Vehicle files (studies/vehicles/*.json) -> TruckParams. Every number is required, so a file
// states every parameter; errors name the JSON pointer and the allowed range.
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>

#include "vehicle/vehicle.hpp"

namespace silodyn::vehicle {
namespace {
using nlohmann::json;
constexpr double kInf = std::numeric_limits<double>::infinity();

const json& at(const json& j, const std::string& ptr) {
  const json::json_pointer jp(ptr);
  if (!j.contains(jp)) throw Error(ptr, "missing", "see studies/vehicles/README.md");
  return j.at(jp);
}
double num(const json& j, const std::string& ptr, double lo, double hi) {
  const json& v = at(j, ptr);
  if (!v.is_number())
    throw Error(ptr, "not a number",
                "a number in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  const double x = v.get<double>();
  if (!(x >= lo && x <= hi))
    throw Error(ptr, "value " + std::to_string(x) + " out of range",
                "[" + std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return x;
}
Vec3 vec(const json& j, const std::string& ptr, double lo, double hi) {
  const json& v = at(j, ptr);
  if (!v.is_array() || v.size() != 3) throw Error(ptr, "not a 3-vector", "[x, y, z]");
  Vec3 r;
  for (int k = 0; k < 3; ++k) r[k] = num(j, ptr + "/" + std::to_string(k), lo, hi);
  return r;
}
bool flag(const json& j, const std::string& ptr) {
  const json& v = at(j, ptr);
  if (!v.is_boolean()) throw Error(ptr, "not a boolean", "true or false");
  return v.get<bool>();
}

TyreParams tyre(const json& j, const std::string& b) {
  TyreParams t;
  t.unloaded_radius_m = num(j, b + "/unloaded_radius_m", 0.2, 1.5);
  t.vertical_stiffness_N_per_m = num(j, b + "/vertical_stiffness_N_per_m", 1e4, 1e8);
  t.vertical_damping_Ns_per_m = num(j, b + "/vertical_damping_Ns_per_m", 0, 1e6);
  t.spin_inertia_kg_m2 = num(j, b + "/spin_inertia_kg_m2", 0.1, 1000);
  t.nominal_load_N = num(j, b + "/nominal_load_N", 100, 1e6);
  t.mu_x0 = num(j, b + "/mu_x0", 0.05, 3);
  t.mu_x_load = num(j, b + "/mu_x_load", -1, 1);
  t.kx0 = num(j, b + "/kx0", 0.5, 100);
  t.kx_load = num(j, b + "/kx_load", -50, 50);
  t.shape_x = num(j, b + "/shape_x", 1.0, 1.99);
  t.curvature_x = num(j, b + "/curvature_x", -10, 0.99);
  t.mu_y0 = num(j, b + "/mu_y0", 0.05, 3);
  t.mu_y_load = num(j, b + "/mu_y_load", -1, 1);
  t.ky0 = num(j, b + "/ky0", 0.5, 100);
  t.ky_load = num(j, b + "/ky_load", -50, 50);
  t.shape_y = num(j, b + "/shape_y", 1.0, 1.99);
  t.curvature_y = num(j, b + "/curvature_y", -10, 0.99);
  t.relaxation_length_x_m = num(j, b + "/relaxation_length_x_m", 0.01, 5);
  t.relaxation_length_y_m = num(j, b + "/relaxation_length_y_m", 0.01, 5);
  t.contact_damping_x_Ns_per_m = num(j, b + "/contact_damping_x_Ns_per_m", 1, 1e6);
  t.contact_damping_y_Ns_per_m = num(j, b + "/contact_damping_y_Ns_per_m", 1, 1e6);
  t.rolling_resistance = num(j, b + "/rolling_resistance", 0, 0.1);
  t.slip_speed_floor_m_per_s = num(j, b + "/slip_speed_floor_m_per_s", 1e-4, 1);
  const std::string m = j.contains(json::json_pointer(b + "/model"))
                            ? at(j, b + "/model").get<std::string>()
                            : "similarity";
  if (m == "similarity") {
    t.model = TyreModel::Similarity;
  } else if (m == "tmeasy") {
    t.model = TyreModel::TMeasy;
  } else {
    throw Error(b + "/model", "unknown tyre model '" + m + "'", "\"similarity\" or \"tmeasy\"");
  }
  if (t.model == TyreModel::TMeasy || j.contains(json::json_pointer(b + "/tmeasy"))) {
    auto curve = [&](const std::string& c) {
      const std::string q = b + "/tmeasy/" + c;
      return TMeasyCurve{num(j, q + "/dF0_pn", 0.1, 100), num(j, q + "/Fm_pn", 0.05, 3),
                         num(j, q + "/sm_pn", 1e-3, 2),   num(j, q + "/Fs_pn", 0.05, 3),
                         num(j, q + "/ss_pn", 1e-3, 5),   num(j, q + "/dF0_2pn", 0.1, 100),
                         num(j, q + "/Fm_2pn", 0.05, 3),  num(j, q + "/sm_2pn", 1e-3, 2),
                         num(j, q + "/Fs_2pn", 0.05, 3),  num(j, q + "/ss_2pn", 1e-3, 5)};
    };
    t.tm_x = curve("x");
    t.tm_y = curve("y");
  }
  return t;
}

AxleParams axle(const json& j, const std::string& b, const TyreParams& t) {
  AxleParams a;
  a.x_m = num(j, b + "/x_m", -30, 30);
  a.mass_kg = num(j, b + "/mass_kg", 1, 1e5);
  a.roll_inertia_kg_m2 = num(j, b + "/roll_inertia_kg_m2", 0.1, 1e5);
  a.pitch_inertia_kg_m2 = num(j, b + "/pitch_inertia_kg_m2", 0.1, 1e5);
  a.yaw_inertia_kg_m2 = num(j, b + "/yaw_inertia_kg_m2", 0.1, 1e5);
  a.track_m = num(j, b + "/track_m", 0.5, 4);
  a.roll_centre_height_m = num(j, b + "/roll_centre_height_m", 0, 3);
  a.spring_track_m = num(j, b + "/spring_track_m", 0.2, 4);
  a.spring_stiffness_N_per_m = num(j, b + "/spring_stiffness_N_per_m", 1e3, 1e8);
  a.damping_Ns_per_m = num(j, b + "/damping_Ns_per_m", 0, 1e7);
  a.anti_roll_Nm_per_rad = num(j, b + "/anti_roll_Nm_per_rad", 0, 1e8);
  a.steered = flag(j, b + "/steered");
  a.driven = flag(j, b + "/driven");
  a.tyre = t;
  return a;
}
// The keys a vehicle file may have (studies/vehicles/README.md), as a tree: an object lists
// its keys, a leaf is null. Anything else is refused, as in study files: a misspelt key would
// otherwise leave its parameter at the file's other value or default without a word.
const json& vehicle_keys() {
  static const json keys = [] {
    const auto leaves = [](std::initializer_list<const char*> names) {
      json o = json::object();
      for (const char* n : names) o[n] = nullptr;
      return o;
    };
    const json axle = leaves({"x_m", "mass_kg", "roll_inertia_kg_m2", "pitch_inertia_kg_m2", "yaw_inertia_kg_m2",
                              "track_m", "roll_centre_height_m", "spring_track_m", "spring_stiffness_N_per_m",
                              "damping_Ns_per_m", "anti_roll_Nm_per_rad", "steered", "driven"});
    const json curve = leaves({"dF0_pn", "Fm_pn", "sm_pn", "Fs_pn", "ss_pn", "dF0_2pn", "Fm_2pn", "sm_2pn", "Fs_2pn",
                               "ss_2pn"});
    json tyre = leaves({"unloaded_radius_m", "vertical_stiffness_N_per_m", "vertical_damping_Ns_per_m",
                        "spin_inertia_kg_m2", "nominal_load_N", "mu_x0", "mu_x_load", "kx0", "kx_load", "shape_x",
                        "curvature_x", "mu_y0", "mu_y_load", "ky0", "ky_load", "shape_y", "curvature_y",
                        "relaxation_length_x_m", "relaxation_length_y_m", "contact_damping_x_Ns_per_m",
                        "contact_damping_y_Ns_per_m", "rolling_resistance", "slip_speed_floor_m_per_s", "model"});
    tyre["tmeasy"] = {{"x", curve}, {"y", curve}};
    json k = leaves({"name", "wheelbase_m", "rear_twin_tyres", "road_friction_scale", "tank_origin_m"});
    k["sprung"] = leaves({"mass_kg", "com_m", "inertia_kg_m2"});
    k["front_axle"] = axle;
    k["rear_axle"] = axle;
    k["tyre"] = tyre;
    k["outline"] = leaves({"width_m", "front_overhang_m", "rear_overhang_m"});
    k["aero"] = leaves({"drag_area_m2", "air_density_kg_m3", "drag_height_m"});
    k["brakes"] = leaves({"build_up_s"});
    k["driver"] = leaves({"preview_time_s", "preview_min_m", "steer_lag_s", "steer_max_rad", "steer_rate_max_rad_s",
                          "speed_kp_Nm_per_m_s", "speed_ki_Nm_per_m", "drive_torque_max_Nm"});
    k["payload"] = leaves({"mass_kg", "bulk_density_kg_m3", "tank_length_m", "tank_width_m", "floor_centre_in_tank_m"});
    return k;
  }();
  return keys;
}

void check_keys(const json& j, const json& allowed, const std::string& ptr) {
  if (!j.is_object()) throw Error(ptr.empty() ? "/" : ptr, "not an object", "a JSON object");
  for (const auto& [key, value] : j.items()) {
    const std::string at_key = (json::json_pointer(ptr) / key).to_string();  // (RFC 6901)
    if (!allowed.contains(key)) {
      std::string names;
      for (const auto& [name, sub] : allowed.items()) names += (names.empty() ? "" : ", ") + name;
      throw Error(at_key, "unknown key \"" + key + "\"", "one of " + names + " (studies/vehicles/README.md)");
    }
    if (allowed[key].is_object()) check_keys(value, allowed[key], at_key);
  }
}
}  // namespace

TruckParams truck_from_json(const json& j) {
  check_keys(j, vehicle_keys(), "");
  TruckParams p;
  if (j.contains("name") && j["name"].is_string()) p.name = j["name"].get<std::string>();
  p.wheelbase_m = num(j, "/wheelbase_m", 0.5, 20);
  p.sprung_mass_kg = num(j, "/sprung/mass_kg", 1, 1e6);
  p.sprung_com_m = vec(j, "/sprung/com_m", -30, 30);
  p.sprung_inertia_kg_m2 = vec(j, "/sprung/inertia_kg_m2", 1, 1e8);
  const TyreParams t = tyre(j, "/tyre");
  p.front = axle(j, "/front_axle", t);
  p.rear = axle(j, "/rear_axle", t);
  // Twin rear tyres: each rear wheel station carries two identical tyres of the /tyre data that
  // share the station's spin and slip (truck.cpp: load Fz/2 per tyre, twice the force, vertical
  // stiffness, damping and spin inertia). The front (steer) axle always has single tyres.
  p.rear.tyre.tyres_per_wheel = flag(j, "/rear_twin_tyres") ? 2 : 1;
  if (std::abs(p.front.x_m - p.rear.x_m - p.wheelbase_m) > 1e-9)
    throw Error("/rear_axle/x_m", "front_axle.x_m - rear_axle.x_m differs from wheelbase_m",
                "x_front - x_rear = wheelbase");
  p.tank_origin_m = vec(j, "/tank_origin_m", -30, 30);
  p.width_m = num(j, "/outline/width_m", 0.5, 5);
  p.front_overhang_m = num(j, "/outline/front_overhang_m", 0, 10);
  p.rear_overhang_m = num(j, "/outline/rear_overhang_m", 0, 10);
  p.drag_area_m2 = num(j, "/aero/drag_area_m2", 0, 50);
  p.air_density_kg_m3 = num(j, "/aero/air_density_kg_m3", 0, 2);
  p.drag_height_m = num(j, "/aero/drag_height_m", 0, 5);
  p.brake_build_up_s = num(j, "/brakes/build_up_s", 0, 5);
  p.road_friction_scale =
      j.contains("road_friction_scale") ? num(j, "/road_friction_scale", 0.05, 2.0) : 1.0;
  p.preview_time_s = num(j, "/driver/preview_time_s", 0.05, 5);
  p.preview_min_m = num(j, "/driver/preview_min_m", 0.5, 100);
  p.steer_lag_s = num(j, "/driver/steer_lag_s", 1e-3, 2);
  p.steer_max_rad = num(j, "/driver/steer_max_rad", 0.01, 1.2);
  p.steer_rate_max_rad_s = num(j, "/driver/steer_rate_max_rad_s", 0.01, 20);
  p.speed_kp_Nm_per_m_s = num(j, "/driver/speed_kp_Nm_per_m_s", 0, 1e6);
  p.speed_ki_Nm_per_m = num(j, "/driver/speed_ki_Nm_per_m", 0, 1e6);
  p.drive_torque_max_Nm = num(j, "/driver/drive_torque_max_Nm", 0, 1e6);
  return p;
}

json read_vehicle_file(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw Error(path, "cannot open vehicle file", "a readable JSON file");
  try {
    return parse_json_text(f);
  } catch (const Error& e) {
    throw Error(e.where().empty() ? path : path + " " + e.where(), e.problem(), e.allowed());
  }
}

TruckParams load_truck(const std::string& path) { return truck_from_json(read_vehicle_file(path)); }

cargo::MassProperties rigid_payload_from_json(const nlohmann::json& j) {
  return cargo::settled_box_load(
      num(j, "/payload/mass_kg", 0, 1e6), num(j, "/payload/bulk_density_kg_m3", 100, 1e5),
      num(j, "/payload/tank_length_m", 0.1, 30), num(j, "/payload/tank_width_m", 0.1, 10),
      vec(j, "/payload/floor_centre_in_tank_m", -30, 30));
}

}  // namespace silodyn::vehicle
