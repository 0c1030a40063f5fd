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

  size_t size() const { return x.size(); }
};

}  // namespace silodyn::dem
