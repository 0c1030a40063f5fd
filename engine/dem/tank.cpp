// Tanks: the paper's box and cylinder tanks, mesh tanks from STL, and the interior test used
// by the fill (see walls.hpp).

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>
#include <vector>

#include "dem/walls.hpp"

namespace silodyn::dem {
namespace {

// Fixed, deliberately irregular unit directions for the ray-parity inside test: a ray that
// grazes an edge or vertex of one would need a coincidence, and three rays vote.
const std::array<Vec3, 3> kParityRayDirections = {
    Vec3(0.5377, 0.8244, 0.1765).normalized(),
    Vec3(-0.3171, 0.2268, 0.9208).normalized(),
    Vec3(0.6311, -0.6125, -0.4759).normalized(),
};

// A triangle whose |u x v| is below this fraction of |u| |v| has no usable normal and is left
// out of the wall elements (its edges belong to its neighbours in a closed mesh).
constexpr double kDegenerateTriangleSine = 1e-12;

std::string format_number(double value) { return silodyn::format_number(value, 9); }

std::string format_point(const Vec3& p) {
  // Built with append rather than operator+ chains: GCC 12 reports a false -Wrestrict on
  // the latter at -O3.
  std::string out = "(";
  out.append(format_number(p.x())).append(", ").append(format_number(p.y()));
  out.append(", ").append(format_number(p.z())).append(")");
  return out;
}

void require_positive_length(const char* where, const char* name, double value) {
  if (!(std::isfinite(value) && value > 0.0)) {
    throw Error(where, std::string(name) + " = " + format_number(value) + " is not a length",
                "a finite number > 0 (m)");
  }
}

void require_compartments(const char* where, int compartments) {
  if (compartments < 1) {
    throw Error(where, "compartments = " + std::to_string(compartments), "an integer >= 1");
  }
}

void require_height_fraction(const char* where, double fraction) {
  if (!(fraction > 0.0 && fraction <= 1.0)) {
    throw Error(where, "baffle_height_fraction = " + format_number(fraction), "a number in (0, 1]");
  }
}

WallElement make_plane(uint32_t wall, const Vec3& point, const Vec3& inward_normal) {
  WallElement element;
  element.kind = WallKind::Plane;
  element.wall = wall;
  element.origin = point;
  element.n = inward_normal;
  element.u = inward_normal.unitOrthogonal();
  element.v = inward_normal.cross(element.u);
  return element;
}

// A disc normal to x at axial position x, radius `radius`, keeping the part with z <= chord_z.
WallElement make_x_disc(uint32_t wall, double x, double radius, double chord_z) {
  WallElement element;
  element.kind = WallKind::Disc;
  element.wall = wall;
  element.origin = Vec3(x, 0.0, 0.0);
  element.n = Vec3::UnitX();
  element.u = Vec3::UnitZ();
  element.v = element.n.cross(element.u);  // the chord direction
  element.a = radius;
  element.b = chord_z;
  return element;
}

// Moller-Trumbore: does the ray origin + t dir, t > 0, cross the Triangle element?
bool ray_crosses_triangle(const Vec3& origin, const Vec3& dir, const WallElement& triangle) {
  const Vec3 p = dir.cross(triangle.v);
  const double det = triangle.u.dot(p);
  if (det == 0.0) return false;  // ray parallel to the triangle's plane
  const double inv_det = 1.0 / det;
  const Vec3 s = origin - triangle.origin;
  const double bary_u = s.dot(p) * inv_det;
  if (bary_u < 0.0 || bary_u > 1.0) return false;
  const Vec3 q = s.cross(triangle.u);
  const double bary_v = dir.dot(q) * inv_det;
  if (bary_v < 0.0 || bary_u + bary_v > 1.0) return false;
  return triangle.v.dot(q) * inv_det > 0.0;
}

// Inside a closed triangle mesh by the parity of ray crossings, majority of three rays.
bool inside_mesh(const std::vector<WallElement>& elements, const Vec3& point) {
  int inside_votes = 0;
  for (const Vec3& dir : kParityRayDirections) {
    int crossings = 0;
    for (const WallElement& element : elements) {
      if (element.kind == WallKind::Triangle && ray_crosses_triangle(point, dir, element)) {
        ++crossings;
      }
    }
    inside_votes += crossings % 2;
  }
  return inside_votes >= 2;
}

// Refuses a mesh that is not watertight or not consistently oriented: every edge must be used
// by triangles that traverse it as often in one direction as in the other (exactly-matching
// vertices, as STL exporters write them). Cost: one sort of 3 n edges.
void check_closed_and_oriented(const std::string& path, const std::vector<StlTriangle>& mesh) {
  struct EdgeUse {
    std::array<double, 6> key;  // lexicographically smaller endpoint first
    int direction;              // +1 when the triangle runs from the smaller endpoint
    size_t triangle;
  };
  std::vector<EdgeUse> uses;
  uses.reserve(3 * mesh.size());
  const auto as_array = [](const Vec3& p) { return std::array<double, 3>{p.x(), p.y(), p.z()}; };
  for (size_t i = 0; i < mesh.size(); ++i) {
    const Vec3* corners[3] = {&mesh[i].a, &mesh[i].b, &mesh[i].c};
    for (int k = 0; k < 3; ++k) {
      const auto from = as_array(*corners[k]);
      const auto to = as_array(*corners[(k + 1) % 3]);
      if (from == to) continue;  // a collapsed edge of a degenerate triangle
      const bool forward = from < to;
      const auto& first = forward ? from : to;
      const auto& second = forward ? to : from;
      uses.push_back(
          {{first[0], first[1], first[2], second[0], second[1], second[2]}, forward ? 1 : -1, i});
    }
  }
  std::sort(uses.begin(), uses.end(), [](const EdgeUse& x, const EdgeUse& y) {
    return x.key < y.key || (x.key == y.key && x.triangle < y.triangle);
  });
  for (size_t begin = 0; begin < uses.size();) {
    size_t end = begin;
    int balance = 0;
    while (end < uses.size() && uses[end].key == uses[begin].key) balance += uses[end++].direction;
    if (balance != 0) {
      const auto& key = uses[begin].key;
      const std::string edge = format_point(Vec3(key[0], key[1], key[2])) + "-" +
                               format_point(Vec3(key[3], key[4], key[5]));
      const std::string triangle = "triangle " + std::to_string(uses[begin].triangle + 1);
      if (end - begin == 1) {
        throw Error(path,
                    "mesh is not closed: edge " + edge + " of " + triangle +
                        " belongs to no other triangle",
                    "a watertight mesh whose triangles share vertices exactly");
      }
      throw Error(path,
                  "mesh is not consistently oriented: edge " + edge + " of " + triangle +
                      " is traversed in the same direction by two triangles",
                  "a closed mesh with all normals pointing outward");
    }
    begin = end;
  }
}

}  // namespace

bool Tank::contains(const Vec3& c, double r) const {
  if (!(r >= 0.0) || !c.allFinite()) return false;
  switch (interior) {
    case InteriorKind::Box:
    case InteriorKind::Mesh:
      for (int axis = 0; axis < 3; ++axis) {
        if (!(c[axis] - r >= lo[axis] && c[axis] + r <= hi[axis])) return false;
      }
      break;
    case InteriorKind::Cylinder: {
      const double radial_room = cylinder_radius - r;
      if (!(std::abs(c.x()) + r <= cylinder_half_length && radial_room >= 0.0 &&
            c.y() * c.y() + c.z() * c.z() <= radial_room * radial_room)) {
        return false;
      }
      break;
    }
  }
  WallHit hit;
  for (const WallElement& element : elements) {
    if (wall_hit(element, c, r, hit)) return false;
  }
  return interior != InteriorKind::Mesh || inside_mesh(elements, c);
}

Tank make_box_tank(double length_m, double width_m, double height_m, int compartments,
                   double baffle_height_fraction) {
  constexpr const char* kWhere = "make_box_tank";
  require_positive_length(kWhere, "length_m", length_m);
  require_positive_length(kWhere, "width_m", width_m);
  require_positive_length(kWhere, "height_m", height_m);
  require_compartments(kWhere, compartments);
  require_height_fraction(kWhere, baffle_height_fraction);

  const Vec3 half(length_m / 2, width_m / 2, height_m / 2);
  Tank tank;
  tank.name = "box " + format_number(length_m) + " x " + format_number(width_m) + " x " +
              format_number(height_m) + " m, " + std::to_string(compartments) +
              (compartments == 1 ? " compartment" : " compartments");
  tank.lo = -half;
  tank.hi = half;
  tank.interior_volume = length_m * width_m * height_m;
  tank.interior = InteriorKind::Box;

  // x forward, y left, z up; normals point into the tank.
  tank.wall_names = {"floor", "roof", "front", "rear", "left", "right"};
  tank.elements.push_back(make_plane(0, Vec3(0, 0, -half.z()), Vec3::UnitZ()));
  tank.elements.push_back(make_plane(1, Vec3(0, 0, half.z()), -Vec3::UnitZ()));
  tank.elements.push_back(make_plane(2, Vec3(half.x(), 0, 0), -Vec3::UnitX()));
  tank.elements.push_back(make_plane(3, Vec3(-half.x(), 0, 0), Vec3::UnitX()));
  tank.elements.push_back(make_plane(4, Vec3(0, half.y(), 0), -Vec3::UnitY()));
  tank.elements.push_back(make_plane(5, Vec3(0, -half.y(), 0), Vec3::UnitY()));

  const double baffle_half_height = baffle_height_fraction * half.z();
  for (int k = 1; k < compartments; ++k) {
    WallElement baffle;
    baffle.kind = WallKind::Rectangle;
    baffle.wall = static_cast<uint32_t>(tank.wall_names.size());
    baffle.origin =
        Vec3(-half.x() + k * length_m / compartments, 0.0, -half.z() + baffle_half_height);
    baffle.n = Vec3::UnitX();
    baffle.u = Vec3::UnitY();
    baffle.v = Vec3::UnitZ();
    baffle.a = half.y();
    baffle.b = baffle_half_height;
    tank.elements.push_back(baffle);
    tank.wall_names.push_back("baffle-" + std::to_string(k));
  }
  return tank;
}

Tank make_cylinder_tank(double length_m, double radius_m, int compartments,
                        double baffle_height_fraction) {
  constexpr const char* kWhere = "make_cylinder_tank";
  require_positive_length(kWhere, "length_m", length_m);
  require_positive_length(kWhere, "radius_m", radius_m);
  require_compartments(kWhere, compartments);
  require_height_fraction(kWhere, baffle_height_fraction);

  const double half_length = length_m / 2;
  Tank tank;
  tank.name = "cylinder " + format_number(length_m) + " m x radius " + format_number(radius_m) +
              " m, " + std::to_string(compartments) +
              (compartments == 1 ? " compartment" : " compartments");
  tank.lo = Vec3(-half_length, -radius_m, -radius_m);
  tank.hi = Vec3(half_length, radius_m, radius_m);
  tank.interior_volume = kPi * radius_m * radius_m * length_m;
  tank.interior = InteriorKind::Cylinder;
  tank.cylinder_radius = radius_m;
  tank.cylinder_half_length = half_length;

  tank.wall_names = {"shell", "rear", "front"};
  WallElement shell;
  shell.kind = WallKind::Cylinder;
  shell.wall = 0;
  shell.origin = Vec3(-half_length, 0.0, 0.0);
  shell.n = Vec3::UnitX();
  shell.u = Vec3::UnitY();
  shell.v = Vec3::UnitZ();
  shell.a = radius_m;
  shell.b = length_m;
  tank.elements.push_back(shell);
  tank.elements.push_back(make_x_disc(1, -half_length, radius_m, radius_m));
  tank.elements.push_back(make_x_disc(2, half_length, radius_m, radius_m));

  // Chord at z = -R + fraction * 2R; fraction 1 puts it at z = R = a: the full disc.
  const double chord_z = -radius_m + baffle_height_fraction * 2.0 * radius_m;
  for (int k = 1; k < compartments; ++k) {
    const uint32_t wall = static_cast<uint32_t>(tank.wall_names.size());
    tank.elements.push_back(
        make_x_disc(wall, -half_length + k * length_m / compartments, radius_m, chord_z));
    tank.wall_names.push_back("baffle-" + std::to_string(k));
  }
  return tank;
}

Tank make_mesh_tank(const std::string& stl_path, double scale) {
  if (!(std::isfinite(scale) && scale > 0.0)) {
    throw Error(stl_path, "mesh scale = " + format_number(scale), "a finite number > 0");
  }
  const std::vector<StlTriangle> mesh = read_stl(stl_path);
  check_closed_and_oriented(stl_path, mesh);

  Vec3 lo = Vec3::Constant(std::numeric_limits<double>::infinity());
  Vec3 hi = -lo;
  for (const StlTriangle& t : mesh) {
    lo = lo.cwiseMin(t.a).cwiseMin(t.b).cwiseMin(t.c);
    hi = hi.cwiseMax(t.a).cwiseMax(t.b).cwiseMax(t.c);
  }
  const Vec3 centre = 0.5 * (lo + hi);

  Tank tank;
  tank.name = "mesh:" + stl_path;
  tank.wall_names = {"mesh"};
  tank.interior = InteriorKind::Mesh;
  tank.lo = scale * (lo - centre);
  tank.hi = scale * (hi - centre);

  double volume = 0.0;  // m^3, divergence theorem: sum of signed tetrahedra (O, a, b, c)
  for (const StlTriangle& t : mesh) {
    const Vec3 a = scale * (t.a - centre);
    const Vec3 b = scale * (t.b - centre);
    const Vec3 c = scale * (t.c - centre);
    volume += a.dot(b.cross(c)) / 6.0;
    WallElement element;
    element.kind = WallKind::Triangle;
    element.wall = 0;
    element.origin = a;
    element.u = b - a;
    element.v = c - a;
    const Vec3 cross = element.u.cross(element.v);
    const double cross_norm = cross.norm();
    if (!(cross_norm > kDegenerateTriangleSine * element.u.norm() * element.v.norm())) continue;
    element.n = cross / cross_norm;
    tank.elements.push_back(element);
  }
  const Vec3 extent = tank.hi - tank.lo;
  const double box_volume = extent.x() * extent.y() * extent.z();
  if (!(volume > 1e-12 * box_volume)) {
    throw Error(stl_path,
                "mesh encloses a volume of " + format_number(volume) +
                    " m^3: it is flat or degenerate" +
                    (volume < 0.0 ? ", or inside out (normals pointing inward)" : ""),
                "a closed mesh with outward normals enclosing a positive volume");
  }
  tank.interior_volume = volume;
  return tank;
}

Tank make_paper_tank(const std::string& name) {
  Tank tank;
  if (name == "box-1") {
    tank = make_box_tank(3.0, 2.0, 1.5, 1);
  } else if (name == "box-2") {
    tank = make_box_tank(3.0, 2.0, 1.5, 2, 1.0);
  } else if (name == "cylinder-3") {
    tank = make_cylinder_tank(3.0, std::sqrt(9.0 / (3.0 * kPi)), 3, 1.0);
  } else {
    throw Error("tank '" + name + "'", "unknown paper tank", "box-1, box-2, cylinder-3");
  }
  tank.name = name;
  return tank;
}

}  // namespace silodyn::dem
