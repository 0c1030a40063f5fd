// Cargo models: the rigid load's wrench on the tank under given tank kinematics, the settled-box
// stand-in for a bed at rest, input checks.
#include <gtest/gtest.h>

#include <cmath>

#include "cargo/cargo.hpp"
#include "dem/walls.hpp"

using namespace silodyn;
using namespace silodyn::cargo;

// A load at rest in a level tank pushes m g down; its torque about O is c x (m g) (exact).
TEST(RigidCargo, AtRestPushesWeightDownWithItsLever) {
  MassProperties p = settled_box_load(4700, 1500, 3, 2, Vec3(0.1, 0, 0));
  RigidCargo c(p);
  FrameKinematics k;
  EXPECT_TRUE(c.step(k, 1e-4).force.isZero());  // lumped: nothing extra for the truck
  const Wrench w = c.last_total_wrench();
  EXPECT_NEAR(w.force.z(), -4700 * kStandardGravity, 1e-9 * 4700 * kStandardGravity);
  EXPECT_NEAR(w.force.x(), 0.0, 1e-12);
  const Vec3 expected = p.com_m.cross(Vec3(0, 0, -4700 * kStandardGravity));
  EXPECT_NEAR((w.torque - expected).norm(), 0.0, 1e-9 * expected.norm());
  EXPECT_EQ(c.lumped().mass_kg, 4700);
}

// Braking at a (a_O = -a x): the load pushes forward with m a and its weight; the torque about O
// includes the forward push at the centre-of-mass height (pitching the tank nose down, -y x ...).
TEST(RigidCargo, UnderDecelerationPushesForwardWithMassTimesDeceleration) {
  const MassProperties p = settled_box_load(4700, 1500, 3, 2, Vec3::Zero());
  FrameKinematics k;
  k.accel_origin = Vec3(-6.0, 0, 0);
  const Wrench w = RigidCargo::inertial_wrench(p, k);
  EXPECT_NEAR(w.force.x(), 4700 * 6.0, 1e-9);
  const double h = p.com_m.z();
  EXPECT_NEAR(h, 0.5 * 4700 / (1500 * 6.0), 1e-12);
  // torque about y: r x F with r = (0, 0, h), F = (m a, 0, -m g): r_z F_x = h m a (+y, nose down)
  EXPECT_NEAR(w.torque.y(), h * 4700 * 6.0, 1e-6);
}

// Spinning tank (omega about z): the load pulls outward with m omega^2 r (centripetal reaction),
// and a yaw acceleration alpha needs I_zz alpha + m r^2 alpha of torque about O.
TEST(RigidCargo, RotatingFrameGivesCentrifugalPullAndYawInertia) {
  MassProperties p;
  p.mass_kg = 100;
  p.com_m = Vec3(2, 0, 0);
  p.inertia_com_kg_m2 = Vec3(1, 2, 3).asDiagonal();
  FrameKinematics k;
  k.gravity = Vec3::Zero();
  k.omega = Vec3(0, 0, 0.5);
  const Wrench w = RigidCargo::inertial_wrench(p, k);
  EXPECT_NEAR(w.force.x(), 100 * 0.25 * 2, 1e-12);
  k.omega.setZero();
  k.alpha = Vec3(0, 0, 1.0);
  const Wrench w2 = RigidCargo::inertial_wrench(p, k);
  EXPECT_NEAR(w2.torque.z(), -(3.0 + 100 * 4.0), 1e-12);
}

TEST(RigidCargo, RejectsNegativeMassAndNonPhysicalInertia) {
  MassProperties p;
  p.mass_kg = -1;
  EXPECT_THROW(RigidCargo{p}, Error);
  p.mass_kg = 1;
  p.inertia_com_kg_m2 = Vec3(-1, 1, 1).asDiagonal();
  EXPECT_THROW(RigidCargo{p}, Error);
  p.inertia_com_kg_m2 = Mat3::Identity();
  p.inertia_com_kg_m2(0, 1) = 0.5;
  EXPECT_THROW(RigidCargo{p}, Error);
}

TEST(NoCargo, ExertsNothing) {
  NoCargo c;
  FrameKinematics k;
  k.accel_origin = Vec3(-5, 1, 0);
  EXPECT_TRUE(c.step(k, 1e-3).force.isZero());
  EXPECT_TRUE(c.last_total_wrench().torque.isZero());
  EXPECT_EQ(c.lumped().mass_kg, 0.0);
}

// The settled box: fill height m / (rho L W), inertia of a uniform box of that height.
TEST(SettledBoxLoad, GeometryAndInertiaOfAUniformBox) {
  const MassProperties p = settled_box_load(4700, 1500, 3, 2, Vec3(0, 0, 0));
  const double h = 4700.0 / (1500 * 6);
  EXPECT_NEAR(p.com_m.z(), h / 2, 1e-12);
  EXPECT_NEAR(p.inertia_com_kg_m2(2, 2), 4700.0 / 12 * (9 + 4), 1e-9);
  EXPECT_NEAR(p.inertia_com_kg_m2(0, 0), 4700.0 / 12 * (4 + h * h), 1e-9);
  EXPECT_THROW(settled_box_load(1, 0, 1, 1, Vec3::Zero()), Error);
}

// The uniform fill of a tank's real interior: in the paper's box it is the uniform box
// (exact: the grid's top layer is cut at the fill level); in the paper's cylinder its centre of
// mass is the circular segment's (analytic centroid of a segment of height h, whose area times
// the length is the load's volume) to 0.5 %, and a load that does not fit is refused.
TEST(UniformFillLoad, FillsTheTanksInteriorFromTheBottom) {
  const dem::Tank box = dem::make_paper_tank("box-1");
  const Vec3 floor(0.5 * (box.lo.x() + box.hi.x()), 0.5 * (box.lo.y() + box.hi.y()), box.lo.z());
  const MassProperties u = uniform_fill_load(box, 4700, 1500, floor);
  const MassProperties b = settled_box_load(4700, 1500, 3.0, 2.0, Vec3::Zero());
  EXPECT_DOUBLE_EQ(u.mass_kg, 4700);
  EXPECT_NEAR(u.com_m.z(), b.com_m.z(), 1e-9);
  EXPECT_NEAR((u.com_m - b.com_m).norm(), 0.0, 1e-9);
  EXPECT_LT((u.inertia_com_kg_m2 - b.inertia_com_kg_m2).norm(), 1e-6 * b.inertia_com_kg_m2.norm());

  const dem::Tank cyl = dem::make_paper_tank("cylinder-3");
  const double R = cyl.cylinder_radius, L = 2 * cyl.cylinder_half_length;
  const MassProperties c = uniform_fill_load(cyl, 4700, 1500, Vec3(0, 0, cyl.lo.z()));
  const double area = 4700.0 / 1500.0 / L;
  const auto segment = [R](double h) { return R * R * std::acos((R - h) / R) - (R - h) * std::sqrt(2 * R * h - h * h); };
  double lo = 0, hi = 2 * R;
  for (int k = 0; k < 100; ++k) ((segment(0.5 * (lo + hi)) < area) ? lo : hi) = 0.5 * (lo + hi);
  const double h = 0.5 * (lo + hi);
  const double half_chord = std::sqrt(2 * R * h - h * h);
  const double centroid_below_axis = 2.0 * half_chord * half_chord * half_chord / (3.0 * area);  // of a segment
  const double z_from_bottom = R - centroid_below_axis;
  EXPECT_NEAR(c.com_m.z(), z_from_bottom, 0.005 * z_from_bottom) << "fill height " << h;
  EXPECT_NEAR(c.com_m.x(), 0.0, 1e-9);
  EXPECT_NEAR(c.com_m.y(), 0.0, 1e-9);
  EXPECT_GT(c.com_m.z(), b.com_m.z());  // the narrow bottom puts it higher than the box's
  EXPECT_THROW(uniform_fill_load(box, 1500.0 * 9.1, 1500, floor), Error);  // 9.1 m^3 in 9 m^3
}
