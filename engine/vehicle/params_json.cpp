// Vehicle files (studies/vehicles/*.json) -> TruckParams. Every number is required, so a file
// states every parameter; errors name the JSON pointer and the allowed range.
#include <filesystem>
#include <fstream>
#include <set>
#include <vector>
#include <limits>
#include <nlohmann/json.hpp>

#include "vehicle/vehicle.hpp"

namespace silodyn::vehicle {
namespace {
using nlohmann::json;
constexpr double kInf = std::numeric_limits<double>::infinity();

// A vehicle file being read: its JSON and every pointer the reading asked for, present or not,
// so that afterwards a key nothing asked for is refused (check_unread) with the keys that are.
struct Doc {
  const json& file;
  std::set<std::string> asked;
  bool has(const std::string& ptr) {
    asked.insert(ptr);
    return file.contains(json::json_pointer(ptr));
  }
};

const json& at(Doc& j, const std::string& ptr) {
  if (!j.has(ptr)) {
    // name the level that is not an object ("driver": 3) rather than the key under it
    std::vector<json::json_pointer> up;
    for (json::json_pointer p = json::json_pointer(ptr).parent_pointer(); !p.empty(); p = p.parent_pointer())
      up.push_back(p);
    for (auto it = up.rbegin(); it != up.rend(); ++it)
      if (j.file.contains(*it) && !j.file.at(*it).is_object())
        throw Error(it->to_string(), "not an object", "a JSON object");
    throw Error(ptr, "missing", "see studies/vehicles/README.md");
  }
  return j.file.at(json::json_pointer(ptr));
}
double num(Doc& j, const std::string& ptr, double lo, double hi) {
  const json& v = at(j, ptr);
  if (!v.is_number())
    throw Error(ptr, "not a number",
                "a number in [" + format_number(lo) + ", " + format_number(hi) + "]");
  const double x = v.get<double>();
  if (!(x >= lo && x <= hi))
    throw Error(ptr, "value " + format_number(x) + " out of range",
                "[" + format_number(lo) + ", " + format_number(hi) + "]");
  return x;
}
Vec3 vec(Doc& j, const std::string& ptr, double lo, double hi) {
  const json& v = at(j, ptr);
  if (!v.is_array() || v.size() != 3) throw Error(ptr, "not a 3-vector", "[x, y, z]");
  Vec3 r;
  for (int k = 0; k < 3; ++k) r[k] = num(j, ptr + "/" + std::to_string(k), lo, hi);
  return r;
}
bool flag(Doc& j, const std::string& ptr) {
  const json& v = at(j, ptr);
  if (!v.is_boolean()) throw Error(ptr, "not a boolean", "true or false");
  return v.get<bool>();
}

TyreParams tyre(Doc& j, const std::string& b) {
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
  const std::string m = j.has(b + "/model")
                            ? at(j, b + "/model").get<std::string>()
                            : "similarity";
  if (m == "similarity") {
    t.model = TyreModel::Similarity;
  } else if (m == "tmeasy") {
    t.model = TyreModel::TMeasy;
  } else {
    throw Error(b + "/model", "unknown tyre model '" + m + "'", "\"similarity\" or \"tmeasy\"");
  }
  if (t.model == TyreModel::TMeasy || j.has(b + "/tmeasy")) {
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

AxleParams axle(Doc& j, const std::string& b, const TyreParams& t) {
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
// After a reading: a key of the file that the reading did not ask for is refused, with the
// keys it asks for at that level (a misspelt key would otherwise leave its parameter at the
// default, or at the value it had, without a word).
void check_unread(const json& v, const std::string& ptr, const std::set<std::string>& asked) {
  if (!v.is_object()) throw Error(ptr.empty() ? "/" : ptr, "not an object", "a JSON object");
  for (const auto& [key, value] : v.items()) {
    const std::string at_key = (json::json_pointer(ptr) / key).to_string();  // (RFC 6901)
    const auto below = asked.lower_bound(at_key + "/");
    const bool asked_below = below != asked.end() && below->rfind(at_key + "/", 0) == 0;
    // a value read whole (a number, a flag, a vector), or an object whose keys are checked in turn
    const bool known = value.is_object() ? asked_below || asked.count(at_key) : asked.count(at_key) > 0;
    if (!known) {
      std::set<std::string> names;  // the keys asked for at this level
      for (auto a = asked.lower_bound(ptr + "/"); a != asked.end() && a->rfind(ptr + "/", 0) == 0; ++a)
        names.insert(a->substr(ptr.size() + 1, a->find('/', ptr.size() + 1) - ptr.size() - 1));
      std::string list;
      for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
      throw Error(at_key, "unknown key \"" + key + "\"", "one of " + list + " (studies/vehicles/README.md)");
    }
    if (value.is_object()) check_unread(value, at_key, asked);
  }
}

cargo::MassProperties payload(Doc& j) {
  return cargo::settled_box_load(
      num(j, "/payload/mass_kg", 0, 1e6), num(j, "/payload/bulk_density_kg_m3", 100, 1e5),
      num(j, "/payload/tank_length_m", 0.1, 30), num(j, "/payload/tank_width_m", 0.1, 10),
      vec(j, "/payload/floor_centre_in_tank_m", -30, 30));
}
}  // namespace

TruckParams truck_from_json(const json& file) {
  if (!file.is_object()) throw Error("/", "not an object", "a JSON object");
  Doc j{file, {}};
  TruckParams p;
  if (j.has("/name") && file["name"].is_string()) p.name = file["name"].get<std::string>();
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
      j.has("/road_friction_scale") ? num(j, "/road_friction_scale", 0.05, 2.0) : 1.0;
  p.preview_time_s = num(j, "/driver/preview_time_s", 0.05, 5);
  p.preview_min_m = num(j, "/driver/preview_min_m", 0.5, 100);
  p.steer_lag_s = num(j, "/driver/steer_lag_s", 1e-3, 2);
  p.steer_max_rad = num(j, "/driver/steer_max_rad", 0.01, 1.2);
  p.steer_rate_max_rad_s = num(j, "/driver/steer_rate_max_rad_s", 0.01, 20);
  p.speed_kp_Nm_per_m_s = num(j, "/driver/speed_kp_Nm_per_m_s", 0, 1e6);
  p.speed_ki_Nm_per_m = num(j, "/driver/speed_ki_Nm_per_m", 0, 1e6);
  p.drive_torque_max_Nm = num(j, "/driver/drive_torque_max_Nm", 0, 1e6);
  // the payload block (the rigid load of bench truck, not used in studies) is checked as well
  if (j.has("/payload")) payload(j);
  check_unread(file, "", j.asked);
  return p;
}

json read_vehicle_file(const std::string& path) {
  // a pipe would block the reader (validate hung on a FIFO named as the vehicle), a device never end
  if (std::error_code ec; std::filesystem::exists(path, ec) && !std::filesystem::is_regular_file(path, ec))
    throw Error(path, "not a regular file (a directory, pipe, device or socket)", "a readable JSON file");
  std::ifstream f(path);
  if (!f) throw Error(path, "cannot open vehicle file", "a readable JSON file");
  try {
    return parse_json_text(f);
  } catch (const Error& e) {
    throw Error(e.where().empty() ? path : path + " " + e.where(), e.problem(), e.allowed());
  }
}

TruckParams load_truck(const std::string& path) { return truck_from_json(read_vehicle_file(path)); }

cargo::MassProperties rigid_payload_from_json(const nlohmann::json& file) {
  Doc j{file, {}};
  return payload(j);
}

}  // namespace silodyn::vehicle
