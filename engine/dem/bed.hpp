// A granular bed: the particles of a cargo in the tank frame, as filled and settled. This is
// what a study computes once per distinct (tank, cargo, material, seed) and reuses.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace silodyn::dem {

struct Bed {
  // Per particle, in the tank frame (m, m/s, rad/s); all vectors have the same length.
  std::vector<double> x, y, z;
  std::vector<double> vx, vy, vz;
  std::vector<double> wx, wy, wz;  // angular velocity relative to the tank frame
  std::vector<double> radius;      // m
  std::vector<uint32_t> material;  // index into `densities`
  std::vector<double> densities;   // kg/m^3, one per material
  std::string tank_name;           // the tank it was settled in
  uint64_t seed = 0;               // fill seed
  std::string key;                 // content key (hash of everything that made the bed)

  // Contact history (empty for a fill that has not been stepped): the springs that hold a
  // settled bed at rest by friction. Without them a maneuver would start with no tangential
  // forces, and the bed would slip and settle again in its first half second.
  // Pairs: particle indices (into the vectors above, first < second) and the tangential
  // spring as the first particle holds it (m, 3 per pair); the rolling-resistance spring
  // likewise (3 per pair, or empty without rolling resistance).
  std::vector<uint32_t> pair_first, pair_second;
  std::vector<double> pair_spring, pair_rolling;
  // Wall contacts: particle index, element index of the tank's walls (dem::Tank::elements),
  // tangential and rolling springs as for pairs.
  std::vector<uint32_t> wall_particle, wall_element;
  std::vector<double> wall_spring, wall_rolling;

  size_t size() const { return x.size(); }
};

}  // namespace silodyn::dem
