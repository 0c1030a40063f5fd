// silodyn core: the small things every module uses.
//  - Vec3 / Mat3 (Eigen, double precision, SI units throughout)
//  - silodyn::Error: the one exception type at module boundaries (what, where, what is allowed)
//  - Rng: a seeded, platform-independent random generator (xoshiro256**)
//  - StateHasher: FNV-1a over raw bytes, for determinism checks across thread counts
//  - parse_json_text: JSON text as every input file and request body is read (limits below)
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>
#include <iosfwd>
#include <nlohmann/json_fwd.hpp>
#include <cstdint>
#include <cstring>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

namespace silodyn {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

inline constexpr double kPi = 3.14159265358979323846;
inline constexpr double kStandardGravity = 9.80665;  // m/s^2

// A user-facing error. `where` is a location in the input (a JSON pointer, a file and line,
// or a simulation time and particle), `allowed` says what would have been accepted.
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message) : std::runtime_error(message) {}
  Error(const std::string& where, const std::string& what, const std::string& allowed)
      : std::runtime_error(where + ": " + what + (allowed.empty() ? "" : " (allowed: " + allowed + ")")),
        where_(where), problem_(what), allowed_(allowed) {}
  Error(const std::string& where, const std::string& what) : Error(where, what, "") {}
  const std::string& where() const { return where_; }
  // The parts of a three-part error ("" for a plain message).
  const std::string& problem() const { return problem_; }
  const std::string& allowed() const { return allowed_; }

 private:
  std::string where_, problem_, allowed_;
};

// xoshiro256** seeded by splitmix64. Same sequence on every platform and compiler,
// unlike std::uniform_real_distribution.
class Rng {
 public:
  explicit Rng(uint64_t seed) {
    uint64_t z = seed;
    for (auto& s : s_) s = splitmix(z);
  }
  uint64_t next_u64() {
    const uint64_t result = rotl(s_[1] * 5, 7) * 9;
    const uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return result;
  }
  // Uniform in [0, 1) with 53 random bits.
  double uniform() { return static_cast<double>(next_u64() >> 11) * 0x1.0p-53; }
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  // Standard normal by Box-Muller (uses only + - * / log sqrt cos: reproducible with IEEE libm).
  double normal() {
    double u1 = uniform();
    while (u1 <= 0.0) u1 = uniform();
    const double u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * kPi * u2);
  }

 private:
  static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  static uint64_t splitmix(uint64_t& z) {
    uint64_t r = (z += 0x9e3779b97f4a7c15ULL);
    r = (r ^ (r >> 30)) * 0xbf58476d1ce4e5b9ULL;
    r = (r ^ (r >> 27)) * 0x94d049bb133111ebULL;
    return r ^ (r >> 31);
  }
  uint64_t s_[4];
};

// FNV-1a 64-bit over the exact bytes of the values fed to it.
class StateHasher {
 public:
  void add_bytes(const void* data, size_t n) {
    const auto* p = static_cast<const unsigned char*>(data);
    for (size_t i = 0; i < n; ++i) {
      h_ ^= p[i];
      h_ *= 0x100000001b3ULL;
    }
  }
  template <class T>
  void add(std::span<const T> values) {
    add_bytes(values.data(), values.size_bytes());
  }
  template <class T>
  void add(const std::vector<T>& values) {
    add_bytes(values.data(), values.size() * sizeof(T));
  }
  void add(double v) { add_bytes(&v, sizeof v); }
  uint64_t value() const { return h_; }

 private:
  uint64_t h_ = 0xcbf29ce484222325ULL;
};

std::string hex64(uint64_t v);
// A number for a message: `significant` digits, %g style ("1e+09", "0.0001").
std::string format_number(double v, int significant = 4);
// A Unix time (s) in UTC, ISO 8601 to the second: "2026-12-13T14:05:00Z"; utc_now() for now.
std::string utc_iso(double unix_s);
std::string utc_now();
// The running executable's GNU build id (hex; the linker's hash of the binary, so any rebuild
// that changes the code changes it), "" if it has none. What tells results of two builds of the
// same version apart (checkpoints of an interrupted study).
std::string build_id();

// JSON text -> value, with the limits that every study, plan, vehicle file and request body
// shares: nesting at most kMaxJsonDepth arrays and objects deep (a document nested 100,000 deep,
// 200 KB of brackets, overflowed the stack when its value was printed in an error), no key
// twice in one object (which of the two a reader would take is not defined by JSON), and
// numbers that fit a double. Throws Error(where, what, allowed): `where` the JSON pointer of
// the place, or "byte N" for text that is not JSON.
inline constexpr int kMaxJsonDepth = 64;
nlohmann::json parse_json_text(std::istream& in);
nlohmann::json parse_json_text(const std::string& text);

// The motion of a body frame B (the tank's) as seen by what it carries. All vectors are in B.
// This is what the truck hands to the cargo each step.
struct FrameKinematics {
  Vec3 accel_origin = Vec3::Zero();  // acceleration of B's origin O, m/s^2 (braking: -a x)
  Vec3 omega = Vec3::Zero();         // angular velocity of B, rad/s
  Vec3 alpha = Vec3::Zero();         // angular acceleration of B, rad/s^2
  Vec3 gravity{0.0, 0.0, -kStandardGravity};  // gravity vector in B, m/s^2
};

// A force and a torque about a stated reference point (the cargo's wrench on the tank is
// about the tank frame origin O, components in B). N and N m.
struct Wrench {
  Vec3 force = Vec3::Zero();
  Vec3 torque = Vec3::Zero();
};

}  // namespace silodyn
