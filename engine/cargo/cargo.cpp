#include "cargo/cargo.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

#include "dem/walls.hpp"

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

MassProperties uniform_fill_load(const dem::Tank& tank, double mass_kg, double rho, const Vec3& origin_m) {
  if (!(rho > 0 && std::isfinite(rho) && mass_kg >= 0 && std::isfinite(mass_kg)))
    throw Error("uniform fill", "bulk density " + format_number(rho) + " kg/m^3, mass " + format_number(mass_kg) + " kg",
                "a positive bulk density and a mass >= 0");
  MassProperties p;
  p.mass_kg = mass_kg;
  if (mass_kg == 0) return p;
  const Vec3 size = tank.hi - tank.lo;
  const double h = std::max({size.x(), size.y(), size.z()}) / 96.0;
  int n[3];
  for (int a = 0; a < 3; ++a) n[a] = std::max(1, int(std::ceil(size[a] / h - 1e-9)));
  const Vec3 d(size.x() / n[0], size.y() / n[1], size.z() / n[2]);
  const double cell = d.x() * d.y() * d.z();
  // the interior's cells, layer by layer from the bottom
  std::vector<std::vector<Vec3>> layers(n[2]);
  for (int k = 0; k < n[2]; ++k)
    for (int j = 0; j < n[1]; ++j)
      for (int i = 0; i < n[0]; ++i) {
        const Vec3 c = tank.lo + Vec3((i + 0.5) * d.x(), (j + 0.5) * d.y(), (k + 0.5) * d.z());
        if (tank.contains(c, 0.0)) layers[k].push_back(c);
      }
  double interior = 0;
  for (const auto& l : layers) interior += cell * double(l.size());
  const double volume = mass_kg / rho;
  if (!(volume <= interior))
    throw Error("uniform fill",
                format_number(mass_kg) + " kg at a bulk density of " + format_number(rho) + " kg/m^3 is " +
                    format_number(volume) + " m^3, more than the tank's interior of " + format_number(interior) + " m^3",
                "a load that fits the tank: mass <= " + format_number(interior * rho) + " kg");
  // Fill whole layers, then the fraction f of the next one (its cells' centres at f / 2 of it),
  // summing each piece's volume, first moment and second moment about the tank's origin (its
  // own, a small box's, included); the inertia follows about the centre of mass.
  double vol = 0, left = volume;
  Vec3 first = Vec3::Zero();
  Mat3 second = Mat3::Zero();
  for (int k = 0; k < n[2] && left > 0; ++k) {
    const double v_layer = cell * double(layers[k].size());
    if (v_layer == 0) continue;
    const double f = std::min(1.0, left / v_layer), dz = f * d.z(), v = d.x() * d.y() * dz;
    const double z = tank.lo.z() + (k + 0.5 * f) * d.z();
    const Vec3 own(d.x() * d.x() / 12, d.y() * d.y() / 12, dz * dz / 12);
    for (const Vec3& c0 : layers[k]) {
      const Vec3 c(c0.x(), c0.y(), z);
      vol += v;
      first += v * c;
      second += v * (c * c.transpose() + Mat3(own.asDiagonal()));
    }
    left -= f * v_layer;
  }
  const Vec3 com = first / vol;
  const Mat3 about_com = (mass_kg / vol) * (second - vol * com * com.transpose());
  const Mat3 I = about_com.trace() * Mat3::Identity() - about_com;
  p.com_m = com - origin_m;
  p.inertia_com_kg_m2 = I;
  return p;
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
