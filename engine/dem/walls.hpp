// Walls fixed in the tank frame: the primitives the DEM contacts against, and the tanks
// (sets of primitives plus an interior test for filling) built from them.
//
// Units: metres. All coordinates are in the tank's body frame B (x forward, y left, z up,
// ISO 8855). The frame origin O is the centre of the tank's interior bounding box; the
// cargo wrench on the tank is reported about O.
#pragma once

#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "core/core.hpp"

namespace silodyn::dem {

enum class WallKind : uint8_t {
  Plane,      // infinite, one-sided: sphere is on the +n side; origin = a point on it
  Rectangle,  // finite thin plate, two-sided: origin = centre, n = normal, u/v = in-plane unit
              // axes, a/b = half extents along u/v
  Cylinder,   // inside of a circular cylinder surface (no caps): origin = axis start point,
              // n = unit axis, a = radius, b = length along n (the surface spans [0, b])
  Disc,       // thin disc, two-sided: origin = centre, n = normal, a = radius; u = unit
              // in-plane "up" direction and b = chord cut: only points p with
              // (p - origin).u <= b belong to the disc (b >= a means a full disc)
  Triangle,   // thin triangle, two-sided: origin = vertex A, u = B - A, v = C - A (not unit),
              // n = unit normal (u x v normalised)
};

// One wall primitive. Plain data so that the contact kernels can switch on `kind` without a
// virtual call.
struct WallElement {
  WallKind kind = WallKind::Plane;
  uint32_t wall = 0;  // index into Tank::wall_names (one STL mesh or one baffle = one wall)
  Vec3 origin = Vec3::Zero();
  Vec3 n = Vec3::UnitZ();
  Vec3 u = Vec3::UnitX();
  Vec3 v = Vec3::UnitY();
  double a = 0.0;
  double b = 0.0;
};

// Where a sphere touches an element.
struct WallHit {
  Vec3 point;      // closest point of the element's surface to the sphere centre
  Vec3 normal;     // unit vector from `point` toward the sphere centre: the wall pushes the
                   // sphere along +normal
  double overlap;  // radius minus distance from centre to `point` (> 0 when touching)
  bool face;       // true when `point` is inside the element's face, false on an edge or vertex
                   // (triangle and rectangle edges, disc rim or chord); always true for Plane
                   // and Cylinder
};

// Distance from the sphere centre c to the element's surface, signed where the element is
// one-sided (Plane: negative behind the plane; Cylinder: negative outside the radius) and
// +infinity where the element cannot be touched (Cylinder: axial coordinate outside [0, b]).
// The neighbour list keeps an element as a candidate for a sphere of radius r while
// wall_distance < r + skin.
double wall_distance(const WallElement& w, const Vec3& c);

// Fills `hit` and returns true when a sphere of radius r centred at c overlaps the element
// (overlap > 0). Must be cheap: it runs for every candidate element of every particle each
// step.
bool wall_hit(const WallElement& w, const Vec3& c, double r, WallHit& hit);

// Axis-aligned bounding box of an element (Plane: infinite extents are clamped to +-1e30).
void wall_bounds(const WallElement& w, Vec3& lo, Vec3& hi);

// How a tank answers "is this sphere fully inside the cargo space" for filling.
enum class InteriorKind : uint8_t { Box, Cylinder, Mesh };

// A tank: its wall primitives in the tank frame and its interior.
struct Tank {
  std::string name;                     // e.g. "box-1", "box-2", "cylinder-3", "mesh:<file>"
  std::vector<WallElement> elements;    // everything a particle can touch
  std::vector<std::string> wall_names;  // one per user-level wall ("floor", "baffle-1", "mesh")
  Vec3 lo = Vec3::Zero();               // interior bounding box in the tank frame, m
  Vec3 hi = Vec3::Zero();
  double interior_volume = 0.0;         // m^3 (mesh: from the divergence theorem)
  InteriorKind interior = InteriorKind::Box;
  // Cylinder interior: axis along x through (0, 0, 0), radius, half-length (copies of the
  // builder's parameters).
  double cylinder_radius = 0.0;
  double cylinder_half_length = 0.0;

  // True when a sphere of radius r at c lies inside the cargo space and touches no wall
  // element (baffles included). Used by the seeded fill; need not be fast.
  bool contains(const Vec3& c, double r) const;
};

// The paper's box tank: length L (x), width W (y), height H (z), centred at the origin, with
// `compartments` equal compartments separated by transverse baffles (Rectangle elements
// normal to x). A baffle spans the full width and rises from the floor to
// `baffle_height_fraction` * H (1 = full height; < 1 leaves a gap under the roof).
Tank make_box_tank(double length_m, double width_m, double height_m, int compartments,
                   double baffle_height_fraction = 1.0);

// Horizontal cylinder along x, centred at the origin, with end caps (Disc) and
// `compartments` equal compartments separated by disc baffles. A partial baffle
// (baffle_height_fraction < 1) is a disc cut by a horizontal chord at height
// z = -R + fraction * 2R.
Tank make_cylinder_tank(double length_m, double radius_m, int compartments,
                        double baffle_height_fraction = 1.0);

// A closed triangle mesh from an STL file (ASCII or binary, detected from the content), in
// metres times `scale`, translated so that its bounding-box centre is the origin. Throws
// silodyn::Error naming the file, and the line (ASCII) or triangle index (binary), for a
// file that cannot be read, is truncated or malformed, has no triangles, or has a
// non-finite coordinate.
Tank make_mesh_tank(const std::string& stl_path, double scale = 1.0);

// STL reading on its own (used by make_mesh_tank; exposed for tests and tools).
struct StlTriangle {
  Vec3 a, b, c;
};
std::vector<StlTriangle> read_stl(const std::string& path);
void write_stl_binary(const std::string& path, const std::vector<StlTriangle>& triangles);

// The paper's three tanks (Fig. 3): "box-1" (3 x 2 x 1.5 m, one compartment), "box-2" (the
// same box, two equal compartments, full-height baffle), "cylinder-3" (length 3 m,
// radius sqrt(9 / (3 pi)) = 0.977 m, i.e. the box's 9 m^3, three equal compartments).
Tank make_paper_tank(const std::string& name);

}  // namespace silodyn::dem
