#include "cargo/cargo.hpp"

#include <Eigen/Eigenvalues>

namespace silodyn::cargo {

RigidCargo::RigidCargo(const MassProperties& props) : props_(props) {
  if (!(props.mass_kg >= 0.0) || !std::isfinite(props.mass_kg))
    throw Error("rigid cargo", "mass " + std::to_string(props.mass_kg) + " kg", ">= 0");
  const Mat3& I = props.inertia_com_kg_m2;
  if (!I.allFinite() || (I - I.transpose()).norm() > 1e-9 * (1.0 + I.norm()))
    throw Error("rigid cargo", "inertia tensor is not symmetric", "a symmetric 3x3 tensor");
  Eigen::SelfAdjointEigenSolver<Mat3> es(I);
  if (es.eigenvalues().minCoeff() < -1e-9 * (1.0 + I.norm()))
    throw Error("rigid cargo", "inertia tensor is not positive semi-definite",
                "principal moments >= 0");
}

Wrench RigidCargo::inertial_wrench(const MassProperties& p, const FrameKinematics& k) {
  const Vec3& c = p.com_m;
  const Vec3 a_com = k.accel_origin + k.alpha.cross(c) + k.omega.cross(k.omega.cross(c));
  Wrench w;
  w.force = p.mass_kg * (k.gravity - a_com);
  const Vec3 hdot = p.inertia_com_kg_m2 * k.alpha + k.omega.cross(p.inertia_com_kg_m2 * k.omega);
  w.torque = c.cross(w.force) - hdot;
  return w;
}

Wrench RigidCargo::step(const FrameKinematics& kin, double) {
  last_ = inertial_wrench(props_, kin);
  return {};  // the whole effect is in lumped()
}

MassProperties settled_box_load(double mass_kg, double bulk_density_kg_m3, double length_m,
                                double width_m, const Vec3& floor_centre_m) {
  if (!(bulk_density_kg_m3 > 0 && length_m > 0 && width_m > 0 && mass_kg >= 0))
    throw Error("settled_box_load", "non-positive density or footprint, or negative mass",
                "mass >= 0, density, length and width > 0");
  const double h = mass_kg / (bulk_density_kg_m3 * length_m * width_m);
  MassProperties p;
  p.mass_kg = mass_kg;
  p.com_m = floor_centre_m + Vec3(0, 0, 0.5 * h);
  const double m12 = mass_kg / 12.0;
  p.inertia_com_kg_m2 = Vec3(m12 * (width_m * width_m + h * h), m12 * (length_m * length_m + h * h),
                             m12 * (length_m * length_m + width_m * width_m))
                            .asDiagonal();
  return p;
}

}  // namespace silodyn::cargo
