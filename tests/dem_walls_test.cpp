// Tests for engine/dem/walls.hpp: wall primitives (closest points, overlaps, normals, bounds),
// STL reading and writing, and the tanks built from them.

#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <limits>
#include <string>
#include <vector>

#include "core/core.hpp"
#include "dem/walls.hpp"

namespace silodyn::dem {
namespace {

namespace fs = std::filesystem;

constexpr double kTol = 1e-12;
constexpr double kInfinity = std::numeric_limits<double>::infinity();

// ---- helpers ------------------------------------------------------------------------------

void expect_vec_near(const Vec3& actual, const Vec3& expected, double tol = kTol) {
  for (int axis = 0; axis < 3; ++axis) {
    EXPECT_NEAR(actual[axis], expected[axis], tol)
        << "axis " << axis << ": actual (" << actual.transpose() << "), expected ("
        << expected.transpose() << ")";
  }
}

WallElement make_plane(const Vec3& origin, const Vec3& n) {
  WallElement w;
  w.kind = WallKind::Plane;
  w.origin = origin;
  w.n = n;
  return w;
}

WallElement make_rectangle(const Vec3& centre, const Vec3& n, const Vec3& u, const Vec3& v,
                           double half_u, double half_v) {
  WallElement w;
  w.kind = WallKind::Rectangle;
  w.origin = centre;
  w.n = n;
  w.u = u;
  w.v = v;
  w.a = half_u;
  w.b = half_v;
  return w;
}

WallElement make_cylinder(const Vec3& start, const Vec3& axis, double radius, double length) {
  WallElement w;
  w.kind = WallKind::Cylinder;
  w.origin = start;
  w.n = axis;
  w.a = radius;
  w.b = length;
  return w;
}

WallElement make_disc(const Vec3& centre, const Vec3& n, const Vec3& up, double radius,
                      double chord) {
  WallElement w;
  w.kind = WallKind::Disc;
  w.origin = centre;
  w.n = n;
  w.u = up;
  w.v = n.cross(up);
  w.a = radius;
  w.b = chord;
  return w;
}

WallElement make_triangle(const Vec3& a, const Vec3& b, const Vec3& c) {
  WallElement w;
  w.kind = WallKind::Triangle;
  w.origin = a;
  w.u = b - a;
  w.v = c - a;
  w.n = w.u.cross(w.v).normalized();
  return w;
}

struct ExpectedHit {
  Vec3 point;
  Vec3 normal;
  double overlap;
  bool face;
};

void expect_hit(const WallElement& w, const Vec3& c, double r, const ExpectedHit& expected) {
  WallHit hit;
  ASSERT_TRUE(wall_hit(w, c, r, hit)) << "centre (" << c.transpose() << "), r " << r;
  expect_vec_near(hit.point, expected.point);
  expect_vec_near(hit.normal, expected.normal);
  EXPECT_NEAR(hit.overlap, expected.overlap, kTol);
  EXPECT_EQ(hit.face, expected.face);
  EXPECT_NEAR(hit.normal.norm(), 1.0, kTol);
}

void expect_miss(const WallElement& w, const Vec3& c, double r) {
  WallHit hit;
  EXPECT_FALSE(wall_hit(w, c, r, hit))
      << "centre (" << c.transpose() << "), r " << r << ": overlap " << hit.overlap;
}

// The what() of the silodyn::Error that `action` throws ("" and a failure if it throws none).
std::string error_message(const std::function<void()>& action) {
  try {
    action();
  } catch (const Error& e) {
    return e.what();
  }
  ADD_FAILURE() << "expected a silodyn::Error";
  return "";
}

bool contains_text(const std::string& haystack, const std::string& needle) {
  return haystack.find(needle) != std::string::npos;
}

// The 12 outward-facing triangles of the box [lo, hi].
std::vector<StlTriangle> box_triangles(const Vec3& lo, const Vec3& hi) {
  std::vector<StlTriangle> triangles;
  for (int axis = 0; axis < 3; ++axis) {
    const int j = (axis + 1) % 3;
    const int k = (axis + 2) % 3;
    for (int side = 0; side < 2; ++side) {
      auto corner = [&](int in_j, int in_k) {
        Vec3 p;
        p[axis] = side == 1 ? hi[axis] : lo[axis];
        p[j] = in_j == 1 ? hi[j] : lo[j];
        p[k] = in_k == 1 ? hi[k] : lo[k];
        return p;
      };
      // Counter-clockwise in (j, k) has normal +e_axis: right for the hi side, reversed for lo.
      const Vec3 p00 = corner(0, 0), p10 = corner(1, 0), p11 = corner(1, 1), p01 = corner(0, 1);
      if (side == 1) {
        triangles.push_back({p00, p10, p11});
        triangles.push_back({p00, p11, p01});
      } else {
        triangles.push_back({p00, p11, p10});
        triangles.push_back({p00, p01, p11});
      }
    }
  }
  return triangles;
}

std::string ascii_stl(const std::vector<StlTriangle>& triangles) {
  std::string text = "solid test mesh\n";
  char line[160];
  for (const StlTriangle& t : triangles) {
    const Vec3 n = (t.b - t.a).cross(t.c - t.a).normalized();
    std::snprintf(line, sizeof line, "  facet normal %.17g %.17g %.17g\n    outer loop\n", n.x(),
                  n.y(), n.z());
    text += line;
    for (const Vec3* v : {&t.a, &t.b, &t.c}) {
      std::snprintf(line, sizeof line, "      vertex %.17g %.17g %.17g\n", v->x(), v->y(), v->z());
      text += line;
    }
    text += "    endloop\n  endfacet\n";
  }
  return text + "endsolid test mesh\n";
}

// A fresh directory per test, removed afterwards.
class TempDirTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() / ("silodyn_dem_walls_test_" + std::to_string(getpid()) + "_" +
                                        info->test_suite_name() + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string path(const std::string& name) const { return (dir_ / name).string(); }

  std::string write_file(const std::string& name, const std::string& bytes) const {
    const std::string file = path(name);
    std::ofstream out(file, std::ios::binary | std::ios::trunc);
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    return file;
  }

  static std::string read_file(const std::string& file) {
    std::ifstream in(file, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  }

  fs::path dir_;
};

// ---- Plane --------------------------------------------------------------------------------

TEST(WallPlane, HitInFrontGivesProjectionAndPlaneNormal) {
  const WallElement w = make_plane(Vec3(1, 2, 3), Vec3::UnitZ());
  expect_hit(w, Vec3(5, -1, 3.25), 0.5, {Vec3(5, -1, 3), Vec3::UnitZ(), 0.25, true});
  EXPECT_NEAR(wall_distance(w, Vec3(5, -1, 3.25)), 0.25, kTol);
}

TEST(WallPlane, MissWhenFartherThanRadius) {
  const WallElement w = make_plane(Vec3(1, 2, 3), Vec3::UnitZ());
  expect_miss(w, Vec3(5, -1, 3.6), 0.5);
  expect_miss(w, Vec3(5, -1, 3.5), 0.5);  // touching: overlap 0 is no hit
}

TEST(WallPlane, BehindIsNegativeDistanceAndStillPushedToFront) {
  const WallElement w = make_plane(Vec3(1, 2, 3), Vec3::UnitZ());
  EXPECT_NEAR(wall_distance(w, Vec3(5, -1, 2.9)), -0.1, kTol);
  expect_hit(w, Vec3(5, -1, 2.9), 0.5, {Vec3(5, -1, 3), Vec3::UnitZ(), 0.6, true});
}

TEST(WallPlane, TiltedPlane) {
  const Vec3 n(0.6, 0.8, 0.0);
  const WallElement w = make_plane(Vec3(0, 0, 1), n);
  // c = origin + 0.3 n + (0.8, -0.6, 2) (in-plane offset).
  const Vec3 c = Vec3(0, 0, 1) + 0.3 * n + Vec3(0.8, -0.6, 2.0);
  expect_hit(w, c, 0.4, {Vec3(0.8, -0.6, 3.0), n, 0.1, true});
}

TEST(WallPlane, BoundsAreInfiniteExceptAlongAnAxisAlignedNormal) {
  Vec3 lo, hi;
  wall_bounds(make_plane(Vec3(1, 2, 3), Vec3::UnitZ()), lo, hi);
  expect_vec_near(lo, Vec3(-1e30, -1e30, 3));
  expect_vec_near(hi, Vec3(1e30, 1e30, 3));
  wall_bounds(make_plane(Vec3(1, 2, 3), Vec3(0.6, 0.8, 0)), lo, hi);
  expect_vec_near(lo, Vec3::Constant(-1e30));
  expect_vec_near(hi, Vec3::Constant(1e30));
}

// ---- Rectangle ----------------------------------------------------------------------------

// 4 x 2 plate in z = 0 centred at the origin.
WallElement unit_rectangle() {
  return make_rectangle(Vec3::Zero(), Vec3::UnitZ(), Vec3::UnitX(), Vec3::UnitY(), 2.0, 1.0);
}

TEST(WallRectangle, FaceHitOnBothSides) {
  const WallElement w = unit_rectangle();
  expect_hit(w, Vec3(1, 0.5, 0.3), 0.5, {Vec3(1, 0.5, 0), Vec3::UnitZ(), 0.2, true});
  expect_hit(w, Vec3(1, 0.5, -0.3), 0.5, {Vec3(1, 0.5, 0), -Vec3::UnitZ(), 0.2, true});
  EXPECT_NEAR(wall_distance(w, Vec3(1, 0.5, -0.3)), 0.3, kTol);  // two-sided: unsigned
}

TEST(WallRectangle, EdgeHitIsNotFace) {
  const WallElement w = unit_rectangle();
  expect_hit(w, Vec3(2.3, 0.5, 0.4), 0.6, {Vec3(2, 0.5, 0), Vec3(0.6, 0, 0.8), 0.1, false});
  expect_hit(w, Vec3(-1.5, -1.3, -0.4), 0.6, {Vec3(-1.5, -1, 0), Vec3(0, -0.6, -0.8), 0.1, false});
}

TEST(WallRectangle, VertexHitIsNotFace) {
  const WallElement w = unit_rectangle();
  expect_hit(w, Vec3(2.3, 1.4, 0), 0.6, {Vec3(2, 1, 0), Vec3(0.6, 0.8, 0), 0.1, false});
  expect_hit(w, Vec3(-2.3, -1.4, 0), 0.6, {Vec3(-2, -1, 0), Vec3(-0.6, -0.8, 0), 0.1, false});
  EXPECT_NEAR(wall_distance(w, Vec3(2.3, 1.4, 0)), 0.5, kTol);
}

TEST(WallRectangle, Misses) {
  const WallElement w = unit_rectangle();
  expect_miss(w, Vec3(2.3, 1.4, 0), 0.49);   // vertex 0.5 away
  expect_miss(w, Vec3(1, 0.5, 0.5), 0.5);    // face just touched
  expect_miss(w, Vec3(3.0, 0.0, 0.0), 0.9);  // beyond the edge in the plane
}

TEST(WallRectangle, CentreOnThePlaneUsesTheElementNormal) {
  const WallElement w = unit_rectangle();
  expect_hit(w, Vec3(1, 0.5, 0), 0.1, {Vec3(1, 0.5, 0), Vec3::UnitZ(), 0.1, true});
}

TEST(WallRectangle, RotatedPlateAndItsBounds) {
  // Plate in x = 1 centred at (1, 1, 1): u = y (half 0.5), v = z (half 0.25).
  const WallElement w =
      make_rectangle(Vec3(1, 1, 1), Vec3::UnitX(), Vec3::UnitY(), Vec3::UnitZ(), 0.5, 0.25);
  expect_hit(w, Vec3(0.8, 1.2, 0.9), 0.3, {Vec3(1, 1.2, 0.9), -Vec3::UnitX(), 0.1, true});
  expect_hit(w, Vec3(1.3, 1.2, 1.65), 0.6, {Vec3(1, 1.2, 1.25), Vec3(0.6, 0, 0.8), 0.1, false});
  Vec3 lo, hi;
  wall_bounds(w, lo, hi);
  expect_vec_near(lo, Vec3(1, 0.5, 0.75));
  expect_vec_near(hi, Vec3(1, 1.5, 1.25));
  // 45 degree plate: u = (1, 1, 0)/sqrt2, v = z; half extents 1 and 2.
  const double s = std::sqrt(0.5);
  const WallElement tilted =
      make_rectangle(Vec3::Zero(), Vec3(s, -s, 0), Vec3(s, s, 0), Vec3::UnitZ(), 1.0, 2.0);
  wall_bounds(tilted, lo, hi);
  expect_vec_near(lo, Vec3(-s, -s, -2));
  expect_vec_near(hi, Vec3(s, s, 2));
}

// ---- Cylinder -----------------------------------------------------------------------------

// Radius 1 along +x from the origin, length 3.
WallElement unit_cylinder() {
  return make_cylinder(Vec3::Zero(), Vec3::UnitX(), 1.0, 3.0);
}

TEST(WallCylinder, InsideHitPushesTowardTheAxis) {
  const WallElement w = unit_cylinder();
  expect_hit(w, Vec3(1, 0, 0.7), 0.5, {Vec3(1, 0, 1), -Vec3::UnitZ(), 0.2, true});
  expect_hit(w, Vec3(2, 0.48, 0.64), 0.3, {Vec3(2, 0.6, 0.8), Vec3(0, -0.6, -0.8), 0.1, true});
  EXPECT_NEAR(wall_distance(w, Vec3(2, 0.48, 0.64)), 0.2, kTol);
}

TEST(WallCylinder, MissWhenNotReachingTheSurface) {
  const WallElement w = unit_cylinder();
  expect_miss(w, Vec3(2, 0.48, 0.64), 0.19);  // surface 0.2 away
  expect_miss(w, Vec3(1, 0, 0), 0.9);
}

TEST(WallCylinder, OutsideTheAxialRangeIsUntouchable) {
  const WallElement w = unit_cylinder();
  expect_miss(w, Vec3(-0.1, 0, 0.9), 0.5);
  expect_miss(w, Vec3(3.1, 0, 0.9), 0.5);
  EXPECT_EQ(wall_distance(w, Vec3(-0.1, 0, 0.9)), kInfinity);
  EXPECT_EQ(wall_distance(w, Vec3(3.1, 0, 0.9)), kInfinity);
  // The ends themselves still belong to the surface.
  expect_hit(w, Vec3(0, 0, 0.9), 0.5, {Vec3(0, 0, 1), -Vec3::UnitZ(), 0.4, true});
  expect_hit(w, Vec3(3, 0, 0.9), 0.5, {Vec3(3, 0, 1), -Vec3::UnitZ(), 0.4, true});
}

TEST(WallCylinder, OutsideTheRadiusIsNegativeDistanceAndPushedInward) {
  const WallElement w = unit_cylinder();
  EXPECT_NEAR(wall_distance(w, Vec3(1, 0, 1.2)), -0.2, kTol);
  expect_hit(w, Vec3(1, 0, 1.2), 0.1, {Vec3(1, 0, 1), -Vec3::UnitZ(), 0.3, true});
}

TEST(WallCylinder, CentreOnTheAxisPicksSomeRadialDirection) {
  const WallElement w = unit_cylinder();
  WallHit hit;
  ASSERT_TRUE(wall_hit(w, Vec3(1, 0, 0), 1.5, hit));
  EXPECT_NEAR(hit.overlap, 0.5, kTol);
  EXPECT_NEAR(hit.normal.norm(), 1.0, kTol);
  EXPECT_NEAR(hit.normal.x(), 0.0, kTol);
  EXPECT_NEAR((hit.point - Vec3(1, 0, 0)).norm(), 1.0, kTol);
  expect_vec_near(hit.point, Vec3(1, 0, 0) - hit.normal);
}

TEST(WallCylinder, Bounds) {
  Vec3 lo, hi;
  wall_bounds(make_cylinder(Vec3(-1.5, 0, 0), Vec3::UnitX(), 0.5, 3.0), lo, hi);
  expect_vec_near(lo, Vec3(-1.5, -0.5, -0.5));
  expect_vec_near(hi, Vec3(1.5, 0.5, 0.5));
  // Pointing down -z from (0, 0, 2).
  wall_bounds(make_cylinder(Vec3(0, 0, 2), -Vec3::UnitZ(), 1.0, 2.0), lo, hi);
  expect_vec_near(lo, Vec3(-1, -1, 0));
  expect_vec_near(hi, Vec3(1, 1, 2));
}

// ---- Disc ---------------------------------------------------------------------------------

// Radius 1 in z = 0, up = +x, cut at x = 0.5 (chord from (0.5, -sqrt(0.75)) to
// (0.5, sqrt(0.75)) along y = n x u).
WallElement cut_disc() {
  return make_disc(Vec3::Zero(), Vec3::UnitZ(), Vec3::UnitX(), 1.0, 0.5);
}

TEST(WallDisc, FaceHitOnBothSides) {
  const WallElement w = cut_disc();
  expect_hit(w, Vec3(0.2, 0.3, 0.1), 0.2, {Vec3(0.2, 0.3, 0), Vec3::UnitZ(), 0.1, true});
  expect_hit(w, Vec3(0.2, 0.3, -0.1), 0.2, {Vec3(0.2, 0.3, 0), -Vec3::UnitZ(), 0.1, true});
  EXPECT_NEAR(wall_distance(w, Vec3(0.2, 0.3, -0.1)), 0.1, kTol);
}

TEST(WallDisc, RimHitIsNotFace) {
  const WallElement w = cut_disc();
  expect_hit(w, Vec3(-1.3, 0, 0.4), 0.6, {Vec3(-1, 0, 0), Vec3(-0.6, 0, 0.8), 0.1, false});
  expect_hit(w, Vec3(0, -1.3, -0.4), 0.6, {Vec3(0, -1, 0), Vec3(0, -0.6, -0.8), 0.1, false});
}

TEST(WallDisc, ChordHitIsNotFace) {
  const WallElement w = cut_disc();
  // Above the cut-away segment: the closest point is on the chord.
  expect_hit(w, Vec3(0.7, 0.2, 0.15), 0.3, {Vec3(0.5, 0.2, 0), Vec3(0.8, 0, 0.6), 0.05, false});
  // In the plane, inside the radius but past the chord.
  expect_hit(w, Vec3(0.7, 0.2, 0), 0.3, {Vec3(0.5, 0.2, 0), Vec3::UnitX(), 0.1, false});
  EXPECT_NEAR(wall_distance(w, Vec3(0.7, 0.2, 0)), 0.2, kTol);
}

TEST(WallDisc, ChordEndIsTheClosestPointInItsCorner) {
  const WallElement w = cut_disc();
  const Vec3 corner(0.5, std::sqrt(0.75), 0);
  // (0.6, 0.8) lies between the chord normal (1, 0) and the rim normal at the corner
  // (0.5, 0.866), so the corner is closest.
  expect_hit(w, corner + Vec3(0.3, 0.4, 0), 0.6, {corner, Vec3(0.6, 0.8, 0), 0.1, false});
  expect_hit(w, Vec3(0.5, -std::sqrt(0.75), 0) + Vec3(0.3, -0.4, 0), 0.6,
             {Vec3(0.5, -std::sqrt(0.75), 0), Vec3(0.6, -0.8, 0), 0.1, false});
}

TEST(WallDisc, PastTheChordLineTheArcCanStillBeClosest) {
  const WallElement w = cut_disc();
  // c = 2.5 (0.28, 0.96) has x = 0.7 > 0.5, but its projection on the circle (0.28, 0.96)
  // is on the kept arc and 1.5 away, closer than the chord end (1.547 away).
  expect_hit(w, Vec3(0.7, 2.4, 0), 1.6, {Vec3(0.28, 0.96, 0), Vec3(0.28, 0.96, 0), 0.1, false});
}

TEST(WallDisc, Misses) {
  const WallElement w = cut_disc();
  expect_miss(w, Vec3(0.2, 0.3, 0.25), 0.2);
  expect_miss(w, Vec3(0.75, 0.0, 0.0), 0.25);  // past the chord, exactly touching
  expect_miss(w, Vec3(-1.3, 0, 0.4), 0.49);    // rim 0.5 away
  expect_miss(w, Vec3(3, 0, 0), 1.0);
}

TEST(WallDisc, FullDiscWhenChordIsAtLeastTheRadius) {
  const WallElement w = make_disc(Vec3::Zero(), Vec3::UnitZ(), Vec3::UnitX(), 1.0, 1.0);
  expect_hit(w, Vec3(0.7, 0.2, 0.15), 0.3, {Vec3(0.7, 0.2, 0), Vec3::UnitZ(), 0.15, true});
  expect_hit(w, Vec3(1.3, 0, 0.4), 0.6, {Vec3(1, 0, 0), Vec3(0.6, 0, 0.8), 0.1, false});
}

TEST(WallDisc, CentreOnThePlaneUsesTheElementNormal) {
  const WallElement w = cut_disc();
  expect_hit(w, Vec3(-0.2, 0.4, 0), 0.1, {Vec3(-0.2, 0.4, 0), Vec3::UnitZ(), 0.1, true});
}

TEST(WallDisc, BaffleOrientationAndBounds) {
  // A tank baffle: normal x at x = 2, up = z, radius 1, chord at z = 0 (lower half kept).
  const WallElement w = make_disc(Vec3(2, 0, 0), Vec3::UnitX(), Vec3::UnitZ(), 1.0, 0.0);
  expect_hit(w, Vec3(2.1, 0.2, -0.5), 0.2, {Vec3(2, 0.2, -0.5), Vec3::UnitX(), 0.1, true});
  expect_hit(w, Vec3(1.92, 0.3, 0.06), 0.2, {Vec3(2, 0.3, 0), Vec3(-0.8, 0, 0.6), 0.1, false});
  expect_miss(w, Vec3(2.0, 0.3, 0.5), 0.4);
  Vec3 lo, hi;
  wall_bounds(w, lo, hi);
  expect_vec_near(lo, Vec3(2, -1, -1));
  expect_vec_near(hi, Vec3(2, 1, 1));
}

TEST(WallDisc, ChordAtOrBelowMinusRadiusLeavesNothing) {
  const WallElement w = make_disc(Vec3::Zero(), Vec3::UnitZ(), Vec3::UnitX(), 1.0, -1.0);
  expect_miss(w, Vec3(0, 0, 0.1), 0.5);
  EXPECT_EQ(wall_distance(w, Vec3(0, 0, 0.1)), kInfinity);
}

// ---- Triangle -----------------------------------------------------------------------------

// A = 0, B = (2, 0, 0), C = (0, 2, 0): normal +z.
WallElement unit_triangle() {
  return make_triangle(Vec3::Zero(), Vec3(2, 0, 0), Vec3(0, 2, 0));
}

TEST(WallTriangle, FaceHitOnBothSides) {
  const WallElement w = unit_triangle();
  expect_hit(w, Vec3(0.5, 0.5, 0.3), 0.5, {Vec3(0.5, 0.5, 0), Vec3::UnitZ(), 0.2, true});
  expect_hit(w, Vec3(0.5, 0.5, -0.3), 0.5, {Vec3(0.5, 0.5, 0), -Vec3::UnitZ(), 0.2, true});
  EXPECT_NEAR(wall_distance(w, Vec3(0.5, 0.5, -0.3)), 0.3, kTol);
}

TEST(WallTriangle, EdgeHitsAreNotFace) {
  const WallElement w = unit_triangle();
  expect_hit(w, Vec3(1, -0.3, 0.4), 0.6, {Vec3(1, 0, 0), Vec3(0, -0.6, 0.8), 0.1, false});
  expect_hit(w, Vec3(-0.3, 1, -0.4), 0.6, {Vec3(0, 1, 0), Vec3(-0.6, 0, -0.8), 0.1, false});
  const double s = std::sqrt(0.5);
  // Edge BC (x + y = 2): from (1.3, 1.3, 0) the closest point is (1, 1, 0), 0.3 sqrt2 away.
  expect_hit(w, Vec3(1.3, 1.3, 0), 0.5,
             {Vec3(1, 1, 0), Vec3(s, s, 0), 0.5 - 0.3 * std::sqrt(2.0), false});
  expect_hit(
      w, Vec3(1.5, 0.9, 0.3), 0.5,
      {Vec3(1.3, 0.7, 0), Vec3(0.2, 0.2, 0.3) / std::sqrt(0.17), 0.5 - std::sqrt(0.17), false});
}

TEST(WallTriangle, VertexHitsAreNotFace) {
  const WallElement w = unit_triangle();
  expect_hit(w, Vec3(-0.3, -0.4, 0), 0.6, {Vec3(0, 0, 0), Vec3(-0.6, -0.8, 0), 0.1, false});
  expect_hit(w, Vec3(2.3, -0.4, 0), 0.6, {Vec3(2, 0, 0), Vec3(0.6, -0.8, 0), 0.1, false});
  expect_hit(w, Vec3(-0.3, 2.4, 0), 0.6, {Vec3(0, 2, 0), Vec3(-0.6, 0.8, 0), 0.1, false});
  expect_hit(w, Vec3(2.3, 0, 0.4), 0.6, {Vec3(2, 0, 0), Vec3(0.6, 0, 0.8), 0.1, false});
}

TEST(WallTriangle, Misses) {
  const WallElement w = unit_triangle();
  expect_miss(w, Vec3(0.5, 0.5, 0.5), 0.5);
  expect_miss(w, Vec3(-0.3, -0.4, 0), 0.49);
  expect_miss(w, Vec3(1.5, 1.5, 0), 0.5);  // past BC by 0.707
}

TEST(WallTriangle, CentreOnThePlane) {
  const WallElement w = unit_triangle();
  expect_hit(w, Vec3(0.5, 0.5, 0), 0.1, {Vec3(0.5, 0.5, 0), Vec3::UnitZ(), 0.1, true});
  // In the plane but outside: the normal lies in the plane.
  expect_hit(w, Vec3(1, -0.05, 0), 0.1, {Vec3(1, 0, 0), -Vec3::UnitY(), 0.05, false});
}

TEST(WallTriangle, Bounds) {
  Vec3 lo, hi;
  wall_bounds(make_triangle(Vec3(1, -1, 0), Vec3(0, 2, 3), Vec3(-2, 0, 1)), lo, hi);
  expect_vec_near(lo, Vec3(-2, -1, 0));
  expect_vec_near(hi, Vec3(1, 2, 3));
}

// ---- properties on random configurations ---------------------------------------------------

// Projection onto a convex polygon is characterised by (c - p) . (x - p) <= 0 for every vertex
// x, with p in the polygon.
TEST(WallProperties, TriangleClosestPointIsTheProjection) {
  Rng rng(20240611);
  for (int trial = 0; trial < 2000; ++trial) {
    Vec3 a, b, c;
    for (int axis = 0; axis < 3; ++axis) {
      a[axis] = rng.uniform(-1, 1);
      b[axis] = rng.uniform(-1, 1);
      c[axis] = rng.uniform(-1, 1);
    }
    if ((b - a).cross(c - a).norm() < 1e-3) continue;
    const WallElement w = make_triangle(a, b, c);
    const Vec3 centre(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-2, 2));
    WallHit hit;
    ASSERT_TRUE(wall_hit(w, centre, 10.0, hit));
    for (const Vec3* vertex : {&a, &b, &c}) {
      EXPECT_LE((centre - hit.point).dot(*vertex - hit.point), 1e-12);
    }
    EXPECT_NEAR((hit.point - a).dot(w.n), 0.0, 1e-12);  // in the plane
    EXPECT_NEAR(10.0 - hit.overlap, wall_distance(w, centre), 1e-12);
    EXPECT_NEAR(10.0 - hit.overlap, (centre - hit.point).norm(), 1e-12);
    // Barycentric coordinates of the point: all in [0, 1]; strictly inside iff face.
    const Mat3 basis = (Mat3() << w.u, w.v, w.n).finished();
    const Vec3 local = basis.inverse() * (hit.point - a);
    const double smallest = std::min({local.x(), local.y(), 1.0 - local.x() - local.y()});
    EXPECT_GE(smallest, -1e-9);
    if (!hit.face) {
      EXPECT_LE(smallest, 1e-9);
    }
  }
}

TEST(WallProperties, RectangleClosestPointIsTheProjection) {
  Rng rng(7);
  for (int trial = 0; trial < 2000; ++trial) {
    const Vec3 n = Vec3(rng.normal(), rng.normal(), rng.normal()).normalized();
    const Vec3 u = n.unitOrthogonal();
    const Vec3 v = n.cross(u);
    const WallElement w = make_rectangle(Vec3(rng.uniform(-1, 1), 0, 0), n, u, v,
                                         rng.uniform(0.1, 1), rng.uniform(0.1, 1));
    const Vec3 centre(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-2, 2));
    WallHit hit;
    ASSERT_TRUE(wall_hit(w, centre, 10.0, hit));
    for (int su = -1; su <= 1; su += 2) {
      for (int sv = -1; sv <= 1; sv += 2) {
        const Vec3 corner = w.origin + su * w.a * u + sv * w.b * v;
        EXPECT_LE((centre - hit.point).dot(corner - hit.point), 1e-12);
      }
    }
    const Vec3 local = hit.point - w.origin;
    EXPECT_LE(std::abs(local.dot(u)), w.a + 1e-12);
    EXPECT_LE(std::abs(local.dot(v)), w.b + 1e-12);
    EXPECT_NEAR(local.dot(n), 0.0, 1e-12);
    EXPECT_NEAR(10.0 - hit.overlap, wall_distance(w, centre), 1e-12);
  }
}

// Against brute force: no sampled point of the cut disc is closer than the reported point,
// and the reported point belongs to the cut disc.
TEST(WallProperties, DiscClosestPointBeatsEverySample) {
  Rng rng(99);
  for (int trial = 0; trial < 300; ++trial) {
    const double radius = rng.uniform(0.2, 1.0);
    const double chord = rng.uniform(-0.95, 1.2) * radius;
    const WallElement w =
        make_disc(Vec3(0.1, -0.2, 0.3), Vec3::UnitY(), Vec3::UnitZ(), radius, chord);
    const Vec3 centre(rng.uniform(-2, 2), rng.uniform(-1, 1), rng.uniform(-2, 2));
    WallHit hit;
    ASSERT_TRUE(wall_hit(w, centre, 10.0, hit));
    const double distance = 10.0 - hit.overlap;
    EXPECT_NEAR(distance, wall_distance(w, centre), 1e-12);
    const Vec3 local = hit.point - w.origin;
    EXPECT_NEAR(local.dot(w.n), 0.0, 1e-12);
    EXPECT_LE(local.norm(), radius + 1e-12);
    EXPECT_LE(local.dot(w.u), chord + 1e-12);
    double best = kInfinity;
    const int samples = 400;
    for (int i = 0; i <= samples; ++i) {
      for (int j = 0; j <= samples; ++j) {
        const double up = -radius + 2.0 * radius * i / samples;
        const double side = -radius + 2.0 * radius * j / samples;
        if (up * up + side * side > radius * radius || up > chord) continue;
        best = std::min(best, (centre - (w.origin + up * w.u + side * w.v)).norm());
      }
    }
    EXPECT_LE(distance, best + 1e-12);
    EXPECT_GE(distance, best - 2.0 * 2.0 * radius / samples);
  }
}

// ---- STL ----------------------------------------------------------------------------------

using StlTest = TempDirTest;

TEST_F(StlTest, BinaryRoundTrip) {
  const std::vector<StlTriangle> cube = box_triangles(Vec3(-1, 0, 0.5), Vec3(1, 2, 3.25));
  const std::string file = path("cube.stl");
  write_stl_binary(file, cube);
  EXPECT_EQ(fs::file_size(file), 84u + 50u * 12u);
  const std::vector<StlTriangle> back = read_stl(file);
  ASSERT_EQ(back.size(), 12u);
  for (size_t i = 0; i < back.size(); ++i) {
    EXPECT_EQ(back[i].a, cube[i].a) << i;
    EXPECT_EQ(back[i].b, cube[i].b) << i;
    EXPECT_EQ(back[i].c, cube[i].c) << i;
  }
}

TEST_F(StlTest, BinaryStoresTheUnitNormal) {
  const std::string file = path("one.stl");
  write_stl_binary(file, {{Vec3(0, 0, 0), Vec3(0, 2, 0), Vec3(0, 0, 2)}});
  const std::string bytes = read_file(file);
  ASSERT_EQ(bytes.size(), 134u);
  float normal[3];
  std::memcpy(normal, bytes.data() + 84, sizeof normal);  // the test host is little-endian
  EXPECT_EQ(normal[0], 1.0f);
  EXPECT_EQ(normal[1], 0.0f);
  EXPECT_EQ(normal[2], 0.0f);
}

TEST_F(StlTest, AsciiReadBack) {
  const std::string file =
      write_file("tetra.stl",
                 "solid my part, with spaces\r\n"
                 "facet normal 0 0 -1\r\n"
                 "  outer loop\r\n"
                 "    vertex 0 0 0\r\n"
                 "    vertex +1.5 0 0\r\n"
                 "    vertex 0 2.5e-1 0\r\n"
                 "  endloop\r\n"
                 "endfacet\r\n"
                 "endsolid my part, with spaces\r\n"
                 "SOLID second\n"
                 "  FACET NORMAL nan 0 0\n"  // a normal is not geometry: not checked
                 "    OUTER LOOP\n"
                 "      VERTEX -1 -2 -3\n"
                 "      VERTEX 4 5 6\n"
                 "      VERTEX 7e0 8 9\n"
                 "    ENDLOOP\n"
                 "  ENDFACET\n"
                 "ENDSOLID\n");
  const std::vector<StlTriangle> triangles = read_stl(file);
  ASSERT_EQ(triangles.size(), 2u);
  EXPECT_EQ(triangles[0].a, Vec3(0, 0, 0));
  EXPECT_EQ(triangles[0].b, Vec3(1.5, 0, 0));
  EXPECT_EQ(triangles[0].c, Vec3(0, 0.25, 0));
  EXPECT_EQ(triangles[1].a, Vec3(-1, -2, -3));
  EXPECT_EQ(triangles[1].b, Vec3(4, 5, 6));
  EXPECT_EQ(triangles[1].c, Vec3(7, 8, 9));
}

TEST_F(StlTest, AsciiCubeMatchesBinaryCube) {
  const std::vector<StlTriangle> cube = box_triangles(Vec3(0.1, 0.2, 0.3), Vec3(1.7, 2.9, 3.1));
  const std::vector<StlTriangle> back = read_stl(write_file("cube.stl", ascii_stl(cube)));
  ASSERT_EQ(back.size(), cube.size());
  for (size_t i = 0; i < back.size(); ++i) EXPECT_EQ(back[i].b, cube[i].b) << i;
}

TEST_F(StlTest, BinaryWhoseHeaderStartsWithSolid) {
  const std::string file = path("solid_header.stl");
  write_stl_binary(file, box_triangles(Vec3::Zero(), Vec3::Ones()));
  std::string bytes = read_file(file);
  const std::string header = "solid cube exported by a CAD tool that does this";
  bytes.replace(0, header.size(), header);
  write_file("solid_header.stl", bytes);
  EXPECT_EQ(read_stl(file).size(), 12u);
}

TEST_F(StlTest, TruncatedBinaryNamesFileAndTriangle) {
  const std::string file = path("cut.stl");
  write_stl_binary(file, box_triangles(Vec3::Zero(), Vec3::Ones()));
  std::string bytes = read_file(file);
  bytes.resize(bytes.size() - 7);
  write_file("cut.stl", bytes);
  const std::string message = error_message([&] { read_stl(file); });
  EXPECT_TRUE(contains_text(message, file)) << message;
  EXPECT_TRUE(contains_text(message, "triangle 12 of 12")) << message;
  EXPECT_TRUE(contains_text(message, "truncated")) << message;
  // Same with a header that starts with "solid".
  bytes.replace(0, 6, "solid ");
  write_file("cut.stl", bytes);
  const std::string solid_message = error_message([&] { read_stl(file); });
  EXPECT_TRUE(contains_text(solid_message, "triangle 12 of 12")) << solid_message;
  // Shorter than the header.
  write_file("cut.stl", bytes.substr(0, 40));
  const std::string short_message = error_message([&] { read_stl(file); });
  EXPECT_TRUE(contains_text(short_message, file)) << short_message;
  EXPECT_TRUE(contains_text(short_message, "truncated")) << short_message;
}

TEST_F(StlTest, BinaryWithTrailingBytesIsMalformed) {
  const std::string file = path("long.stl");
  write_stl_binary(file, box_triangles(Vec3::Zero(), Vec3::Ones()));
  write_file("long.stl", read_file(file) + "xyz");
  const std::string message = error_message([&] { read_stl(file); });
  EXPECT_TRUE(contains_text(message, file)) << message;
  EXPECT_TRUE(contains_text(message, "3 bytes after")) << message;
}

TEST_F(StlTest, TruncatedAsciiNamesFileAndLine) {
  const std::string text = ascii_stl(box_triangles(Vec3::Zero(), Vec3::Ones()));
  // Cut after line 5 (the second vertex of the first facet).
  size_t end = 0;
  for (int line = 0; line < 5; ++line) end = text.find('\n', end) + 1;
  const std::string file = write_file("cut.stl", text.substr(0, end));
  const std::string message = error_message([&] { read_stl(file); });
  EXPECT_TRUE(contains_text(message, file + ":6")) << message;
  EXPECT_TRUE(contains_text(message, "end of file")) << message;
  // Complete facets but no endsolid.
  const std::string no_end = text.substr(0, text.rfind("endsolid"));
  const std::string message2 = error_message([&] { read_stl(write_file("cut2.stl", no_end)); });
  EXPECT_TRUE(contains_text(message2, "endsolid")) << message2;
}

TEST_F(StlTest, MalformedAsciiNamesFileAndLine) {
  const std::string file = write_file("bad.stl",
                                      "solid bad\n"
                                      "facet normal 0 0 1\n"
                                      " outer loop\n"
                                      "  vertex 1 2 x\n");
  const std::string message = error_message([&] { read_stl(file); });
  EXPECT_TRUE(contains_text(message, file + ":4")) << message;
  EXPECT_TRUE(contains_text(message, "'x'")) << message;

  const std::string four = write_file("four.stl",
                                      "solid bad\n"
                                      "facet normal 0 0 1\n"
                                      " outer loop\n"
                                      "  vertex 0 0 0\n"
                                      "  vertex 1 0 0\n"
                                      "  vertex 0 1 0\n"
                                      "  vertex 1 1 0\n"
                                      " endloop\n"
                                      "endfacet\n"
                                      "endsolid\n");
  const std::string message4 = error_message([&] { read_stl(four); });
  EXPECT_TRUE(contains_text(message4, four + ":7")) << message4;
  EXPECT_TRUE(contains_text(message4, "endloop")) << message4;

  const std::string junk = write_file("junk.stl",
                                      "solid x\nfacet normal 0 0 1\n outer loop\n"
                                      "  vertex 0 0 0\n  vertex 1 0 0\n"
                                      "  vertex 0 1 0\n endloop\nendfacet\n"
                                      "endsolid x\ngarbage\n");
  const std::string message_junk = error_message([&] { read_stl(junk); });
  EXPECT_TRUE(contains_text(message_junk, junk + ":10")) << message_junk;

  // Not STL at all.
  const std::string text = write_file("text.stl", "hello world\n");
  EXPECT_TRUE(contains_text(error_message([&] { read_stl(text); }), text));
}

TEST_F(StlTest, EmptyFilesAreErrors) {
  const std::string empty = write_file("empty.stl", "");
  const std::string message = error_message([&] { read_stl(empty); });
  EXPECT_TRUE(contains_text(message, empty)) << message;

  const std::string ascii = write_file("empty_ascii.stl", "solid nothing\nendsolid nothing\n");
  const std::string ascii_message = error_message([&] { read_stl(ascii); });
  EXPECT_TRUE(contains_text(ascii_message, ascii)) << ascii_message;
  EXPECT_TRUE(contains_text(ascii_message, "no triangles")) << ascii_message;

  const std::string binary = path("empty_binary.stl");
  write_stl_binary(binary, {});
  EXPECT_EQ(fs::file_size(binary), 84u);
  const std::string binary_message = error_message([&] { read_stl(binary); });
  EXPECT_TRUE(contains_text(binary_message, binary)) << binary_message;
  EXPECT_TRUE(contains_text(binary_message, "no triangles")) << binary_message;
}

TEST_F(StlTest, NonFiniteCoordinatesAreErrors) {
  const std::string ascii = write_file("nan.stl",
                                       "solid n\n"
                                       "facet normal 0 0 1\n"
                                       " outer loop\n"
                                       "  vertex 0 0 0\n"
                                       "  vertex nan 0 0\n"
                                       "  vertex 0 1 0\n"
                                       " endloop\n"
                                       "endfacet\n"
                                       "endsolid n\n");
  const std::string message = error_message([&] { read_stl(ascii); });
  EXPECT_TRUE(contains_text(message, ascii + ":5")) << message;
  EXPECT_TRUE(contains_text(message, "non-finite")) << message;
  const std::string huge = write_file("huge.stl",
                                      "solid n\nfacet normal 0 0 1\n outer loop\n"
                                      "  vertex 0 0 1e999\n");
  EXPECT_TRUE(contains_text(error_message([&] { read_stl(huge); }), huge + ":4"));

  const std::string binary = path("nan_binary.stl");
  write_stl_binary(binary, box_triangles(Vec3::Zero(), Vec3::Ones()));
  std::string bytes = read_file(binary);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::memcpy(bytes.data() + 84 + 50 * 2 + 12 + 4, &nan, sizeof nan);  // triangle 3, a.y
  write_file("nan_binary.stl", bytes);
  const std::string binary_message = error_message([&] { read_stl(binary); });
  EXPECT_TRUE(contains_text(binary_message, binary)) << binary_message;
  EXPECT_TRUE(contains_text(binary_message, "triangle 3 of 12")) << binary_message;
  EXPECT_TRUE(contains_text(binary_message, "non-finite")) << binary_message;

  const std::vector<StlTriangle> bad = {{Vec3(0, 0, 0), Vec3(kInfinity, 0, 0), Vec3(0, 1, 0)}};
  EXPECT_TRUE(
      contains_text(error_message([&] { write_stl_binary(path("w.stl"), bad); }), "non-finite"));
}

TEST_F(StlTest, MissingFileAndUnwritablePath) {
  const std::string missing = path("no_such_file.stl");
  const std::string message = error_message([&] { read_stl(missing); });
  EXPECT_TRUE(contains_text(message, missing)) << message;
  const std::string message_dir = error_message([&] { read_stl(dir_.string()); });
  EXPECT_TRUE(contains_text(message_dir, dir_.string())) << message_dir;
  const std::string unwritable = path("no_such_dir/out.stl");
  const std::string write_message = error_message(
      [&] { write_stl_binary(unwritable, box_triangles(Vec3::Zero(), Vec3::Ones())); });
  EXPECT_TRUE(contains_text(write_message, unwritable)) << write_message;
}

// ---- tanks --------------------------------------------------------------------------------

TEST(PaperTanks, Box1) {
  const Tank tank = make_paper_tank("box-1");
  EXPECT_EQ(tank.name, "box-1");
  EXPECT_EQ(tank.interior, InteriorKind::Box);
  EXPECT_NEAR(tank.interior_volume, 9.0, 1e-12);
  expect_vec_near(tank.lo, Vec3(-1.5, -1.0, -0.75));
  expect_vec_near(tank.hi, Vec3(1.5, 1.0, 0.75));
  ASSERT_EQ(tank.elements.size(), 6u);
  EXPECT_EQ(tank.wall_names,
            (std::vector<std::string>{"floor", "roof", "front", "rear", "left", "right"}));
  for (const WallElement& w : tank.elements) {
    EXPECT_EQ(w.kind, WallKind::Plane);
    // Every plane faces the centre.
    EXPECT_GT(wall_distance(w, Vec3::Zero()), 0.0) << tank.wall_names[w.wall];
  }
  // The floor is wall "floor" and pushes up.
  WallHit hit;
  ASSERT_TRUE(wall_hit(tank.elements[0], Vec3(0, 0, -0.7), 0.1, hit));
  EXPECT_EQ(tank.wall_names[tank.elements[0].wall], "floor");
  expect_vec_near(hit.normal, Vec3::UnitZ());
  EXPECT_NEAR(hit.overlap, 0.05, kTol);
}

TEST(PaperTanks, Box1ContainsAgreesWithTheBox) {
  const Tank tank = make_paper_tank("box-1");
  EXPECT_TRUE(tank.contains(Vec3::Zero(), 0.5));
  EXPECT_TRUE(tank.contains(Vec3(0.05, 0, 0), 0.1));
  EXPECT_TRUE(tank.contains(Vec3(1.39, 0.89, -0.64), 0.1));
  EXPECT_FALSE(tank.contains(Vec3(1.41, 0, 0), 0.1));
  EXPECT_FALSE(tank.contains(Vec3(0, -0.95, 0), 0.1));
  EXPECT_FALSE(tank.contains(Vec3(0, 0, 0.7), 0.1));
  EXPECT_FALSE(tank.contains(Vec3(0, 0, 5), 0.1));
  EXPECT_FALSE(tank.contains(Vec3::Zero(), 0.76));
}

TEST(PaperTanks, Box2BaffleBlocksSpheresCrossingTheMiddle) {
  const Tank tank = make_paper_tank("box-2");
  EXPECT_NEAR(tank.interior_volume, 9.0, 1e-12);
  ASSERT_EQ(tank.elements.size(), 7u);
  const WallElement& baffle = tank.elements[6];
  EXPECT_EQ(baffle.kind, WallKind::Rectangle);
  EXPECT_EQ(tank.wall_names[baffle.wall], "baffle-1");
  expect_vec_near(baffle.origin, Vec3::Zero());
  EXPECT_NEAR(baffle.a, 1.0, kTol);
  EXPECT_NEAR(baffle.b, 0.75, kTol);
  for (const Vec3& c : {Vec3(0.05, 0.3, -0.2), Vec3(-0.05, -0.85, 0.6), Vec3(0, 0, 0)}) {
    EXPECT_FALSE(tank.contains(c, 0.1)) << c.transpose();
    EXPECT_TRUE(make_paper_tank("box-1").contains(c, 0.1)) << c.transpose();
  }
  EXPECT_TRUE(tank.contains(Vec3(0.15, 0.3, -0.2), 0.1));
  EXPECT_TRUE(tank.contains(Vec3(-0.15, 0.3, -0.2), 0.1));
}

TEST(BoxTank, PartialBaffleLeavesAGapUnderTheRoof) {
  const Tank tank = make_box_tank(3.0, 2.0, 1.5, 3, 0.5);  // baffles at x = -0.5, 0.5, top z = 0
  ASSERT_EQ(tank.elements.size(), 8u);
  EXPECT_EQ(tank.wall_names.back(), "baffle-2");
  expect_vec_near(tank.elements[6].origin, Vec3(-0.5, 0, -0.375));
  expect_vec_near(tank.elements[7].origin, Vec3(0.5, 0, -0.375));
  EXPECT_TRUE(tank.contains(Vec3(0.5, 0, 0.3), 0.2));
  EXPECT_FALSE(tank.contains(Vec3(0.5, 0, 0.1), 0.2));  // reaches the baffle's top edge
  EXPECT_FALSE(tank.contains(Vec3(-0.5, 0, -0.3), 0.2));
}

TEST(BoxTank, RejectsBadParameters) {
  EXPECT_TRUE(contains_text(error_message([] { make_box_tank(0, 1, 1, 1); }), "length_m"));
  EXPECT_TRUE(contains_text(error_message([] { make_box_tank(1, 1, 1, 0); }), "compartments"));
  EXPECT_TRUE(contains_text(error_message([] { make_box_tank(1, 1, 1, 2, 1.5); }),
                            "baffle_height_fraction"));
  EXPECT_TRUE(contains_text(error_message([] { make_cylinder_tank(1, -1, 1); }), "radius_m"));
}

TEST(PaperTanks, Cylinder3) {
  const Tank tank = make_paper_tank("cylinder-3");
  EXPECT_EQ(tank.interior, InteriorKind::Cylinder);
  EXPECT_NEAR(tank.interior_volume, 9.0, 9.0 * 1e-9);
  const double radius = std::sqrt(9.0 / (3.0 * kPi));
  EXPECT_NEAR(tank.cylinder_radius, radius, kTol);
  EXPECT_NEAR(tank.cylinder_half_length, 1.5, kTol);
  expect_vec_near(tank.lo, Vec3(-1.5, -radius, -radius));
  expect_vec_near(tank.hi, Vec3(1.5, radius, radius));
  ASSERT_EQ(tank.elements.size(), 5u);
  EXPECT_EQ(tank.elements[0].kind, WallKind::Cylinder);
  EXPECT_EQ(tank.wall_names,
            (std::vector<std::string>{"shell", "rear", "front", "baffle-1", "baffle-2"}));
  for (size_t i = 1; i < 5; ++i) {
    EXPECT_EQ(tank.elements[i].kind, WallKind::Disc);
    EXPECT_GE(tank.elements[i].b, tank.elements[i].a);  // full discs
  }
  EXPECT_NEAR(tank.elements[3].origin.x(), -0.5, kTol);
  EXPECT_NEAR(tank.elements[4].origin.x(), 0.5, kTol);

  EXPECT_TRUE(tank.contains(Vec3(0, 0, 0), 0.4));
  EXPECT_TRUE(tank.contains(Vec3(1.0, 0, radius - 0.11), 0.1));
  EXPECT_FALSE(tank.contains(Vec3(1.0, 0, radius - 0.09), 0.1));
  EXPECT_FALSE(tank.contains(Vec3(1.0, 0.7, 0.7), 0.1));  // outside the circle, inside the box
  EXPECT_FALSE(tank.contains(Vec3(1.45, 0, 0), 0.1));     // front cap
  EXPECT_FALSE(tank.contains(Vec3(0.45, 0, 0), 0.1));     // baffle
}

TEST(CylinderTank, PartialBaffleIsCutAtItsChord) {
  const Tank tank = make_cylinder_tank(3.0, 1.0, 2, 0.5);  // baffle at x = 0, chord z = 0
  ASSERT_EQ(tank.elements.size(), 4u);
  EXPECT_NEAR(tank.elements[3].b, 0.0, kTol);
  EXPECT_NEAR(tank.interior_volume, 3.0 * kPi, 1e-12);
  EXPECT_TRUE(tank.contains(Vec3(0, 0, 0.3), 0.2));
  EXPECT_TRUE(tank.contains(Vec3(0, 0.5, 0.25), 0.2));
  EXPECT_FALSE(tank.contains(Vec3(0, 0, -0.3), 0.2));
  EXPECT_FALSE(tank.contains(Vec3(0.1, 0.2, 0.1), 0.2));  // touches the chord
}

TEST(PaperTanks, UnknownNameListsTheAllowedNames) {
  const std::string message = error_message([] { make_paper_tank("box-3"); });
  EXPECT_TRUE(contains_text(message, "box-3")) << message;
  for (const char* name : {"box-1", "box-2", "cylinder-3"}) {
    EXPECT_TRUE(contains_text(message, name)) << message;
  }
}

using MeshTankTest = TempDirTest;

TEST_F(MeshTankTest, CubeMeshHasTheBoxVolumeAndInterior) {
  // A 2 x 1.5 x 0.75 box off the origin: the tank is recentred on its bounding box.
  const std::string file = path("box.stl");
  write_stl_binary(file, box_triangles(Vec3(1, 2, 3), Vec3(3, 3.5, 3.75)));
  const Tank tank = make_mesh_tank(file);
  EXPECT_EQ(tank.name, "mesh:" + file);
  EXPECT_EQ(tank.interior, InteriorKind::Mesh);
  EXPECT_EQ(tank.wall_names, std::vector<std::string>{"mesh"});
  ASSERT_EQ(tank.elements.size(), 12u);
  for (const WallElement& w : tank.elements) {
    EXPECT_EQ(w.kind, WallKind::Triangle);
    EXPECT_EQ(w.wall, 0u);
    EXPECT_NEAR(w.n.norm(), 1.0, kTol);
  }
  const Vec3 half(1.0, 0.75, 0.375);
  EXPECT_NEAR(tank.interior_volume, 2.25, 1e-12);
  expect_vec_near(tank.lo, -half);
  expect_vec_near(tank.hi, half);

  Rng rng(12345);
  int inside = 0;
  const int trials = 3000;
  for (int i = 0; i < trials; ++i) {
    const Vec3 c(rng.uniform(-1.2, 1.2), rng.uniform(-0.95, 0.95), rng.uniform(-0.575, 0.575));
    const double r = rng.uniform(0.0, 0.2);
    const bool analytic = (c.cwiseAbs() + Vec3::Constant(r) - half).maxCoeff() <= 0.0;
    ASSERT_EQ(tank.contains(c, r), analytic) << "c (" << c.transpose() << "), r " << r;
    inside += analytic ? 1 : 0;
  }
  EXPECT_GT(inside, trials / 10);
  EXPECT_LT(inside, trials * 9 / 10);
}

TEST_F(MeshTankTest, ScaleAppliesToLengths) {
  const std::string file = path("box.stl");
  write_stl_binary(file, box_triangles(Vec3(1, 2, 3), Vec3(3, 3.5, 3.75)));
  const Tank tank = make_mesh_tank(file, 0.5);
  EXPECT_NEAR(tank.interior_volume, 2.25 / 8, 1e-12);
  expect_vec_near(tank.hi, Vec3(0.5, 0.375, 0.1875));
  EXPECT_TRUE(tank.contains(Vec3(0.3, 0.2, 0.0), 0.1));
  EXPECT_FALSE(tank.contains(Vec3(0.3, 0.2, 0.1), 0.1));
  EXPECT_TRUE(contains_text(error_message([&] { make_mesh_tank(file, 0.0); }), "scale"));
}

TEST_F(MeshTankTest, AsciiMeshWorksToo) {
  const std::string file =
      write_file("box.stl", ascii_stl(box_triangles(Vec3(-1, -1, -1), Vec3(1, 1, 1))));
  const Tank tank = make_mesh_tank(file);
  EXPECT_NEAR(tank.interior_volume, 8.0, 1e-12);
  EXPECT_TRUE(tank.contains(Vec3(0.2, -0.3, 0.4), 0.5));
}

TEST_F(MeshTankTest, OpenInvertedAndInconsistentMeshesAreRefused) {
  std::vector<StlTriangle> cube = box_triangles(Vec3::Zero(), Vec3::Ones());

  std::vector<StlTriangle> open = cube;
  open.pop_back();
  const std::string open_file = path("open.stl");
  write_stl_binary(open_file, open);
  const std::string open_message = error_message([&] { make_mesh_tank(open_file); });
  EXPECT_TRUE(contains_text(open_message, open_file)) << open_message;
  EXPECT_TRUE(contains_text(open_message, "not closed")) << open_message;

  std::vector<StlTriangle> inverted = cube;
  for (StlTriangle& t : inverted) std::swap(t.b, t.c);
  const std::string inverted_file = path("inverted.stl");
  write_stl_binary(inverted_file, inverted);
  const std::string inverted_message = error_message([&] { make_mesh_tank(inverted_file); });
  EXPECT_TRUE(contains_text(inverted_message, inverted_file)) << inverted_message;
  EXPECT_TRUE(contains_text(inverted_message, "inside out")) << inverted_message;

  std::vector<StlTriangle> one_flipped = cube;
  std::swap(one_flipped[4].b, one_flipped[4].c);
  const std::string flipped_file = path("flipped.stl");
  write_stl_binary(flipped_file, one_flipped);
  const std::string flipped_message = error_message([&] { make_mesh_tank(flipped_file); });
  EXPECT_TRUE(contains_text(flipped_message, "not consistently oriented")) << flipped_message;

  // Two coincident triangles, front and back: closed but flat.
  const StlTriangle t{Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(0, 1, 0)};
  const std::string flat_file = path("flat.stl");
  write_stl_binary(flat_file, {t, {t.a, t.c, t.b}});
  const std::string flat_message = error_message([&] { make_mesh_tank(flat_file); });
  EXPECT_TRUE(contains_text(flat_message, "flat or degenerate")) << flat_message;

  const std::string missing = path("missing.stl");
  EXPECT_TRUE(contains_text(error_message([&] { make_mesh_tank(missing); }), missing));
}

}  // namespace
}  // namespace silodyn::dem
