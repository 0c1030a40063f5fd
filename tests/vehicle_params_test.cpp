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
  j = paper_json();
  j["rear_axle"]["x_m"] = -3.0;
  EXPECT_NE(error_of(j).find("wheelbase"), std::string::npos);
  j = paper_json();
  j["sprung"]["com_m"] = {1, 2};
  EXPECT_NE(error_of(j).find("/sprung/com_m"), std::string::npos);
  EXPECT_THROW(load_truck("/nonexistent/truck.json"), Error);
}
