// Vehicle files: the paper truck loads with the paper's data (Table 2); a broken file is refused
// with the JSON pointer of what is wrong and what is allowed.
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>

#include "vehicle/vehicle.hpp"

using namespace silodyn;
using namespace silodyn::vehicle;

namespace {
nlohmann::json paper_json() {
  std::ifstream f(std::string(SILODYN_SOURCE_DIR) + "/studies/vehicles/paper_truck.json");
  return nlohmann::json::parse(f);
}
std::string error_of(const nlohmann::json& j) {
  try {
    truck_from_json(j);
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}
}  // namespace

// Table 2: dead weight 10,310 kg, wheelbase 3.1 m, track 1.66 m, cargo 4,700 kg.
TEST(VehicleFile, PaperTruckHasThePapersData) {
  const auto j = paper_json();
  const TruckParams p = truck_from_json(j);
  EXPECT_DOUBLE_EQ(p.total_mass_kg(), 10310.0);
  EXPECT_DOUBLE_EQ(p.wheelbase_m, 3.1);
  EXPECT_DOUBLE_EQ(p.front.track_m, 1.66);
  EXPECT_DOUBLE_EQ(p.rear.track_m, 1.66);
  EXPECT_DOUBLE_EQ(rigid_payload_from_json(j).mass_kg, 4700.0);
  // loaded axle loads within the usual limits of a two-axle rigid truck (7.5 t front, 11.5 t rear)
  const Truck tr(p, rigid_payload_from_json(j), 0.0);
  const double front_t = 2 * tr.static_wheel_loads()[0] / kStandardGravity / 1000;
  const double rear_t = 2 * tr.static_wheel_loads()[2] / kStandardGravity / 1000;
  EXPECT_NEAR(front_t + rear_t, 15.01, 1e-6);
  EXPECT_LT(front_t, 7.5);
  EXPECT_LT(rear_t, 11.5);
}

TEST(VehicleFile, BrokenFilesAreRefusedWithPointerAndAllowedRange) {
  auto j = paper_json();
  j["tyre"].erase("mu_x0");
  EXPECT_NE(error_of(j).find("/tyre/mu_x0: missing"), std::string::npos) << error_of(j);
  j = paper_json();
  j["front_axle"]["mass_kg"] = -5;
  const std::string e = error_of(j);
  EXPECT_NE(e.find("/front_axle/mass_kg"), std::string::npos) << e;
  EXPECT_NE(e.find("allowed"), std::string::npos) << e;
  // numbers as %g: 1e-300 was "value 0.000000 out of range", 1e300 three hundred digits
  j = paper_json();
  j["front_axle"]["mass_kg"] = 1e-300;
  EXPECT_NE(error_of(j).find("value 1e-300 out of range"), std::string::npos) << error_of(j);
  j["front_axle"]["mass_kg"] = 1e300;
  EXPECT_LT(error_of(j).size(), 200u) << error_of(j);
  j = paper_json();
  j["rear_axle"]["x_m"] = -3.0;
  EXPECT_NE(error_of(j).find("wheelbase"), std::string::npos);
  j = paper_json();
  j["sprung"]["com_m"] = {1, 2};
  EXPECT_NE(error_of(j).find("/sprung/com_m"), std::string::npos);
  EXPECT_THROW(load_truck("/nonexistent/truck.json"), Error);
}

// A misspelt key is refused with its pointer, at any depth, instead of leaving its parameter
// at the file's other value or the default ("road_friction" ran the dry road before).
TEST(VehicleFile, UnknownKeysAreRefusedWithTheirPointer) {
  auto j = paper_json();
  j["road_friction"] = 0.5;
  std::string e = error_of(j);
  EXPECT_NE(e.find("/road_friction: unknown key \"road_friction\""), std::string::npos) << e;
  EXPECT_NE(e.find("road_friction_scale"), std::string::npos) << e;  // the allowed keys are listed
  j = paper_json();
  j["tyre"]["tmeasy"]["x"]["Fm_pm"] = 0.8;
  e = error_of(j);
  EXPECT_NE(e.find("/tyre/tmeasy/x/Fm_pm: unknown key"), std::string::npos) << e;
  j = paper_json();
  j["rear_axle"]["anti_roll_Nm_rad"] = 1e5;
  e = error_of(j);
  EXPECT_NE(e.find("/rear_axle/anti_roll_Nm_rad: unknown key"), std::string::npos) << e;
  j = paper_json();
  j["payload"]["mass"] = 4700;  // inside a block only bench truck uses
  e = error_of(j);
  EXPECT_NE(e.find("/payload/mass: unknown key"), std::string::npos) << e;
  EXPECT_NE(e.find("mass_kg"), std::string::npos) << e;
  j = paper_json();
  j["driver"] = 3;
  EXPECT_NE(error_of(j).find("/driver: not an object"), std::string::npos) << error_of(j);
  EXPECT_EQ(error_of(paper_json()), "");  // every key of the shipped file is known
}

// Twin rear tyres (`rear_twin_tyres`): the paper truck's loaded rear tyres then stay within the
// 315/80R22.5 load index 156 rating (4000 kg per single tyre); with single rears they would not.
// The front axle has single tyres.
TEST(VehicleFile, RearTwinTyresKeepTheRearTyreLoadWithinItsRating) {
  auto j = paper_json();
  const TruckParams p = truck_from_json(j);
  EXPECT_EQ(p.rear.tyre.tyres_per_wheel, 2);
  EXPECT_EQ(p.front.tyre.tyres_per_wheel, 1);
  const Truck tr(p, rigid_payload_from_json(j), 0.0);
  const double rear_per_tyre_kg = tr.static_wheel_loads()[2] / 2 / kStandardGravity;
  const double front_per_tyre_kg = tr.static_wheel_loads()[0] / kStandardGravity;
  EXPECT_LT(rear_per_tyre_kg, 4000.0);
  EXPECT_LT(front_per_tyre_kg, 4000.0);
  EXPECT_GT(2 * rear_per_tyre_kg, 4000.0);  // a single rear tyre would be overloaded
  j["rear_twin_tyres"] = false;
  EXPECT_EQ(truck_from_json(j).rear.tyre.tyres_per_wheel, 1);
  j["rear_twin_tyres"] = 2;
  EXPECT_NE(error_of(j).find("/rear_twin_tyres: not a boolean"), std::string::npos) << error_of(j);
  j.erase("rear_twin_tyres");
  EXPECT_NE(error_of(j).find("/rear_twin_tyres: missing"), std::string::npos) << error_of(j);
}

// `road_friction_scale`: optional, default 1, range-checked ([0.05, 2]).
TEST(VehicleFile, RoadFrictionScaleDefaultsToOneAndIsRangeChecked) {
  auto j = paper_json();
  EXPECT_DOUBLE_EQ(truck_from_json(j).road_friction_scale, 1.0);
  j["road_friction_scale"] = 0.5;
  EXPECT_DOUBLE_EQ(truck_from_json(j).road_friction_scale, 0.5);
  j.erase("road_friction_scale");
  EXPECT_DOUBLE_EQ(truck_from_json(j).road_friction_scale, 1.0);
  for (double bad : {0.0, -1.0, 2.5}) {
    j["road_friction_scale"] = bad;
    const std::string e = error_of(j);
    EXPECT_NE(e.find("/road_friction_scale"), std::string::npos) << e;
    EXPECT_NE(e.find("out of range"), std::string::npos) << e;
  }
}
