// GranularCargo: the DEM bed behind the CargoModel interface, with the change of reference
// point between the DEM's coordinates (origin at the tank's bounding-box centre) and the
// truck's tank frame T (origin O at the centre of the tank floor). Axes are the same.
#include <cmath>

#include "cargo/cargo.hpp"
#include "dem/dem.hpp"

namespace silodyn::cargo {

GranularCargo::GranularCargo(std::unique_ptr<dem::DemSystem> system, const Vec3& origin_in_dem_m)
    : system_(std::move(system)), origin_(origin_in_dem_m), out_(new dem::StepOutput) {
  if (!system_) throw Error("granular cargo", "no DEM system", "a built dem::DemSystem");
}
GranularCargo::~GranularCargo() = default;

MassProperties GranularCargo::at_rest() const {
  const dem::MassProperties m = system_->mass_properties();
  return {m.mass, m.cog - origin_, m.inertia_cog};
}

// The DEM origin D sits at d = -origin_ from O: a_D = a_O + alpha x d + omega x (omega x d).
FrameKinematics GranularCargo::to_dem(const FrameKinematics& kin) const {
  FrameKinematics k = kin;
  const Vec3 d = -origin_;
  k.accel_origin = kin.accel_origin + kin.alpha.cross(d) + kin.omega.cross(kin.omega.cross(d));
  return k;
}

Wrench GranularCargo::step(const FrameKinematics& kin, double dt) {
  const double n_real = dt / system_->dt();
  const long n = std::lround(n_real);
  if (n < 1 || std::abs(n_real - double(n)) > 1e-6 * n_real)
    throw Error("granular cargo", "macro step " + format_number(dt) +
                                      " s is not a whole multiple of the DEM step " +
                                      format_number(system_->dt()) + " s",
                "macro step = n x DEM step, n >= 1");
  const FrameKinematics k = to_dem(kin);
  Wrench sum;
  for (long s = 0; s < n; ++s) {
    *out_ = system_->step(k);
    sum.force += out_->wall_wrench.force;
    sum.torque += out_->wall_wrench.torque;
  }
  particle_steps_ += uint64_t(n) * system_->size();
  Wrench w;
  w.force = sum.force / double(n);
  // About O: M_O = M_D + (D - O) x F, D - O = -origin_.
  w.torque = sum.torque / double(n) + (-origin_).cross(w.force);
  last_ = w;
  return w;
}

Vec3 GranularCargo::cog() const { return out_->cog - origin_; }
const dem::StepOutput& GranularCargo::last_output() const { return *out_; }

}  // namespace silodyn::cargo
