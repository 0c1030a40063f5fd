// GranularCargo: the DEM bed behind the CargoModel interface, with the change of reference
// point between the DEM's coordinates (origin at the tank's bounding-box centre) and the
// truck's tank frame T (origin O at the centre of the tank floor). Axes are the same.
#include <cmath>

#include "cargo/cargo.hpp"
#include "dem/dem.hpp"

namespace silodyn::cargo {

namespace {
FrameKinematics lerp(const FrameKinematics& a, const FrameKinematics& b, double f) {
  FrameKinematics k;
  k.accel_origin = a.accel_origin + f * (b.accel_origin - a.accel_origin);
  k.omega = a.omega + f * (b.omega - a.omega);
  k.alpha = a.alpha + f * (b.alpha - a.alpha);
  k.gravity = a.gravity + f * (b.gravity - a.gravity);
  return k;
}
}  // namespace

GranularCargo::GranularCargo(std::unique_ptr<dem::DemSystem> system, const Vec3& origin_in_dem_m,
                             bool lump_reference)
    : system_(std::move(system)), origin_(origin_in_dem_m), lump_(lump_reference),
      out_(new dem::StepOutput) {
  if (!system_) throw Error("granular cargo", "no DEM system", "a built dem::DemSystem");
  reference_ = now();
}
GranularCargo::~GranularCargo() = default;

MassProperties GranularCargo::now() const {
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

GranularCargo::MacroStep GranularCargo::advance(const FrameKinematics& k_start,
                                                const FrameKinematics& k_end, double dt,
                                                bool average) {
  const double n_real = dt / system_->dt();
  const long n = std::lround(n_real);
  if (n < 1 || std::abs(n_real - double(n)) > 1e-6 * n_real)
    throw Error("granular cargo", "macro step " + format_number(dt) +
                                      " s is not a whole multiple of the DEM step " +
                                      format_number(system_->dt()) + " s",
                "macro step = n x DEM step, n >= 1");
  Wrench sum_total, sum_ref;
  double max_overlap = 0;
  for (long s = 0; s < n; ++s) {
    const FrameKinematics k = lerp(k_start, k_end, double(s) / double(n));
    *out_ = system_->step(to_dem(k));
    max_overlap = std::max(max_overlap, out_->max_overlap);
    // About O: M_O = M_D + (D - O) x F, D - O = -origin_.
    Wrench w = out_->wall_wrench;
    w.torque += (-origin_).cross(w.force);
    const Wrench ref = lump_ ? RigidCargo::inertial_wrench(reference_, k) : Wrench{};
    if (average || s == n - 1) {
      const double f = average ? 1.0 / double(n) : 1.0;
      sum_total.force += f * w.force;
      sum_total.torque += f * w.torque;
      sum_ref.force += f * ref.force;
      sum_ref.torque += f * ref.torque;
    }
  }
  particle_steps_ += uint64_t(n) * system_->size();
  last_.total = sum_total;
  last_.interface.force = sum_total.force - sum_ref.force;
  last_.interface.torque = sum_total.torque - sum_ref.torque;
  last_.max_overlap = max_overlap;
  return last_;
}

Wrench GranularCargo::step(const FrameKinematics& kin, double dt) {
  return advance(kin, kin, dt, true).interface;
}

Vec3 GranularCargo::cog() const { return out_->cog - origin_; }
const dem::StepOutput& GranularCargo::last_output() const { return *out_; }

}  // namespace silodyn::cargo
