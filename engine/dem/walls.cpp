// Wall primitives: closest points, overlaps and bounding boxes (see walls.hpp).
//
// wall_hit runs for every candidate element of every particle each step, so each kind first
// rejects with squared or signed distances and only takes a square root once the sphere is
// known to be close enough to need the exact distance. Nothing here allocates.

#include "dem/walls.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace silodyn::dem {
namespace {

constexpr double kInfinity = std::numeric_limits<double>::infinity();
constexpr double kBoundsClamp = 1e30;  // m: stands in for an infinite extent in wall_bounds

// Which part of a thin element the closest point lies on.
struct ClosestPoint {
  Vec3 point;    // closest point of the element to the query point, m
  bool on_face;  // true inside the face, false on an edge, vertex, rim or chord
  bool exists;   // false when the element is empty (a disc cut away entirely)
};

// Hit on the open face of a thin element: the closest point is the projection of c, at signed
// height `height` (m) above the plane with unit normal n. No square root needed.
inline bool face_hit(const Vec3& c, double height, double r, const Vec3& n, WallHit& hit) {
  const double distance = std::abs(height);
  if (!(distance < r)) return false;
  hit.point = c - height * n;
  // Centre exactly on the plane: push along +n (any choice is as good; this one is stable).
  hit.normal = height < 0.0 ? Vec3(-n) : n;
  hit.overlap = r - distance;
  hit.face = true;
  return true;
}

// Hit on an edge, vertex, rim or chord of a thin element with unit normal n, given the closest
// point. The square root is taken only when the sphere reaches the point.
inline bool boundary_hit(const Vec3& c, const Vec3& point, double r, const Vec3& n, WallHit& hit) {
  const Vec3 diff = c - point;
  const double distance_sq = diff.squaredNorm();
  if (!(distance_sq < r * r)) return false;
  const double distance = std::sqrt(distance_sq);
  hit.point = point;
  hit.normal = distance > 0.0 ? Vec3(diff / distance) : n;
  hit.overlap = r - distance;
  hit.face = false;
  return true;
}

// Closest point of a Rectangle to c (any c).
inline ClosestPoint rectangle_closest(const WallElement& w, const Vec3& c) {
  const Vec3 p = c - w.origin;
  const double s = p.dot(w.u);
  const double t = p.dot(w.v);
  const double s_clamped = std::clamp(s, -w.a, w.a);
  const double t_clamped = std::clamp(t, -w.b, w.b);
  const bool on_face = s_clamped == s && t_clamped == t;
  if (on_face) return {c - p.dot(w.n) * w.n, true, true};
  return {w.origin + s_clamped * w.u + t_clamped * w.v, false, true};
}

// Closest point of a Disc (the disc of radius a intersected with the half-plane
// (p - origin).u <= b) to c. The region is convex, so: project onto the full disc; if that
// point satisfies the chord condition it is the answer, otherwise the answer lies on the
// chord segment.
inline ClosestPoint disc_closest(const WallElement& w, const Vec3& c) {
  if (w.b <= -w.a) return {Vec3::Zero(), false, false};
  const Vec3 p = c - w.origin;
  const Vec3 in_plane = p - p.dot(w.n) * w.n;
  const double radius_sq = in_plane.squaredNorm();
  const double s = in_plane.dot(w.u);
  const bool full_disc = w.b >= w.a;
  if (radius_sq <= w.a * w.a) {
    if (full_disc || s <= w.b) return {c - p.dot(w.n) * w.n, true, true};
  } else {
    const double scale = w.a / std::sqrt(radius_sq);
    if (full_disc || s * scale <= w.b) return {w.origin + scale * in_plane, false, true};
  }
  // On the chord: the segment at u-coordinate b with half-length sqrt(a^2 - b^2) along n x u.
  const Vec3 chord_axis = w.n.cross(w.u);
  const double half_chord = std::sqrt(w.a * w.a - w.b * w.b);
  const double t = std::clamp(in_plane.dot(chord_axis), -half_chord, half_chord);
  return {w.origin + w.b * w.u + t * chord_axis, false, true};
}

// Closest point of a Triangle (A = origin, B = A + u, C = A + v) to c: Ericson, Real-Time
// Collision Detection, 5.1.5, with the face case replaced by the exact projection.
inline ClosestPoint triangle_closest(const WallElement& w, const Vec3& c) {
  const Vec3& ab = w.u;
  const Vec3& ac = w.v;
  const Vec3 ap = c - w.origin;
  const double d1 = ab.dot(ap);
  const double d2 = ac.dot(ap);
  if (d1 <= 0.0 && d2 <= 0.0) return {w.origin, false, true};  // vertex A
  const double ab_ab = ab.squaredNorm();
  const double ab_ac = ab.dot(ac);
  const double ac_ac = ac.squaredNorm();
  // d3, d4 = ab . (c - B), ac . (c - B); d5, d6 = ab . (c - C), ac . (c - C).
  const double d3 = d1 - ab_ab;
  const double d4 = d2 - ab_ac;
  if (d3 >= 0.0 && d4 <= d3) return {w.origin + ab, false, true};  // vertex B
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) {  // edge AB
    return {w.origin + (d1 / (d1 - d3)) * ab, false, true};
  }
  const double d5 = d1 - ab_ac;
  const double d6 = d2 - ac_ac;
  if (d6 >= 0.0 && d5 <= d6) return {w.origin + ac, false, true};  // vertex C
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) {  // edge AC
    return {w.origin + (d2 / (d2 - d6)) * ac, false, true};
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0) {  // edge BC
    const double t = (d4 - d3) / ((d4 - d3) + (d5 - d6));
    return {w.origin + ab + t * (ac - ab), false, true};
  }
  return {c - ap.dot(w.n) * w.n, true, true};  // face
}

// Radial part of c relative to a Cylinder: axial coordinate (m) and the offset from the axis.
inline void cylinder_split(const WallElement& w, const Vec3& c, double& axial, Vec3& radial) {
  const Vec3 p = c - w.origin;
  axial = p.dot(w.n);
  radial = p - axial * w.n;
}

// Half extents of a disc of radius `radius` with unit normal n along each world axis, m.
inline Vec3 disc_half_extents(const Vec3& n, double radius) {
  return Vec3(radius * std::sqrt(std::max(0.0, 1.0 - n.x() * n.x())),
              radius * std::sqrt(std::max(0.0, 1.0 - n.y() * n.y())),
              radius * std::sqrt(std::max(0.0, 1.0 - n.z() * n.z())));
}

}  // namespace

double wall_distance(const WallElement& w, const Vec3& c) {
  switch (w.kind) {
    case WallKind::Plane:
      return (c - w.origin).dot(w.n);
    case WallKind::Cylinder: {
      double axial;
      Vec3 radial;
      cylinder_split(w, c, axial, radial);
      if (!(axial >= 0.0 && axial <= w.b)) return kInfinity;
      return w.a - radial.norm();
    }
    case WallKind::Rectangle:
      return (c - rectangle_closest(w, c).point).norm();
    case WallKind::Disc: {
      const ClosestPoint closest = disc_closest(w, c);
      return closest.exists ? (c - closest.point).norm() : kInfinity;
    }
    case WallKind::Triangle:
      return (c - triangle_closest(w, c).point).norm();
  }
  return kInfinity;
}

bool wall_hit(const WallElement& w, const Vec3& c, double r, WallHit& hit) {
  switch (w.kind) {
    case WallKind::Plane: {
      const double height = (c - w.origin).dot(w.n);
      if (!(height < r)) return false;
      hit.point = c - height * w.n;
      hit.normal = w.n;
      hit.overlap = r - height;
      hit.face = true;
      return true;
    }
    case WallKind::Cylinder: {
      double axial;
      Vec3 radial;
      cylinder_split(w, c, axial, radial);
      if (!(axial >= 0.0 && axial <= w.b)) return false;
      // overlap = r - (a - rho) > 0  <=>  rho > a - r.
      const double inner = w.a - r;
      const double radius_sq = radial.squaredNorm();
      if (!(r > 0.0) || (inner > 0.0 && radius_sq <= inner * inner)) return false;
      const double rho = std::sqrt(radius_sq);
      const Vec3 outward = rho > 0.0 ? Vec3(radial / rho) : Vec3(w.n.unitOrthogonal());
      hit.point = w.origin + axial * w.n + w.a * outward;
      hit.normal = -outward;
      hit.overlap = r - (w.a - rho);
      hit.face = true;
      return true;
    }
    case WallKind::Rectangle: {
      const Vec3 p = c - w.origin;
      const double height = p.dot(w.n);
      if (!(std::abs(height) < r)) return false;
      const double s = p.dot(w.u);
      const double t = p.dot(w.v);
      if (std::abs(s) >= w.a + r || std::abs(t) >= w.b + r) return false;
      if (std::abs(s) <= w.a && std::abs(t) <= w.b) return face_hit(c, height, r, w.n, hit);
      const Vec3 edge_point =
          w.origin + std::clamp(s, -w.a, w.a) * w.u + std::clamp(t, -w.b, w.b) * w.v;
      return boundary_hit(c, edge_point, r, w.n, hit);
    }
    case WallKind::Disc: {
      const Vec3 p = c - w.origin;
      const double height = p.dot(w.n);
      if (!(std::abs(height) < r)) return false;
      const double radius_sq = p.squaredNorm() - height * height;
      const double reach = w.a + r;
      if (radius_sq >= reach * reach) return false;
      if (w.b < w.a && p.dot(w.u) >= w.b + r) return false;
      const ClosestPoint closest = disc_closest(w, c);
      if (!closest.exists) return false;
      if (closest.on_face) return face_hit(c, height, r, w.n, hit);
      return boundary_hit(c, closest.point, r, w.n, hit);
    }
    case WallKind::Triangle: {
      const double height = (c - w.origin).dot(w.n);
      if (!(std::abs(height) < r)) return false;
      const ClosestPoint closest = triangle_closest(w, c);
      if (closest.on_face) return face_hit(c, height, r, w.n, hit);
      return boundary_hit(c, closest.point, r, w.n, hit);
    }
  }
  return false;
}

void wall_bounds(const WallElement& w, Vec3& lo, Vec3& hi) {
  switch (w.kind) {
    case WallKind::Plane: {
      // Infinite in every direction, except that an axis-aligned plane has zero thickness
      // along its normal axis.
      lo = Vec3::Constant(-kBoundsClamp);
      hi = Vec3::Constant(kBoundsClamp);
      for (int axis = 0; axis < 3; ++axis) {
        const bool axis_aligned = w.n[(axis + 1) % 3] == 0.0 && w.n[(axis + 2) % 3] == 0.0;
        if (axis_aligned) lo[axis] = hi[axis] = w.origin[axis];
      }
      return;
    }
    case WallKind::Rectangle: {
      const Vec3 half = w.a * w.u.cwiseAbs() + w.b * w.v.cwiseAbs();
      lo = w.origin - half;
      hi = w.origin + half;
      return;
    }
    case WallKind::Cylinder: {
      const Vec3 end = w.origin + w.b * w.n;
      const Vec3 half = disc_half_extents(w.n, w.a);
      lo = w.origin.cwiseMin(end) - half;
      hi = w.origin.cwiseMax(end) + half;
      return;
    }
    case WallKind::Disc: {
      // The full disc's box: conservative when a chord cuts part of it away.
      const Vec3 half = disc_half_extents(w.n, w.a);
      lo = w.origin - half;
      hi = w.origin + half;
      return;
    }
    case WallKind::Triangle: {
      const Vec3 b = w.origin + w.u;
      const Vec3 c = w.origin + w.v;
      lo = w.origin.cwiseMin(b).cwiseMin(c);
      hi = w.origin.cwiseMax(b).cwiseMax(c);
      return;
    }
  }
  lo = Vec3::Constant(-kBoundsClamp);
  hi = Vec3::Constant(kBoundsClamp);
}

}  // namespace silodyn::dem
