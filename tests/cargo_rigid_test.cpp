// Cargo models: the rigid load's wrench on the tank under given tank kinematics, the settled-box
// stand-in for a bed at rest, input checks.
#include <gtest/gtest.h>

#include "cargo/cargo.hpp"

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
