// silodyn cargo: what a truck carries in its tank, behind one small interface.
//
// The truck hands the cargo the tank frame's kinematics every step (FrameKinematics, all
// vectors in the tank frame T) and receives the wrench the cargo puts on the tank (force and
// torque about T's origin O, components in T). Three models:
//   - NoCargo:     empty tank, zero wrench.
//   - RigidCargo:  a rigid mass (mass, centre of mass, inertia tensor) fixed to the tank. Its
//                  mass properties are *lumped into the truck's tank body* (lumped()), so its
//                  effect enters the truck's equations of motion exactly, not as a lagged
//                  wrench; step() then returns zero and only records, for output, the inertial
//                  wrench the load exerts on the tank under the given kinematics.
//   - GranularCargo: the DEM model (engine/dem). lumped() is empty; step(kin, H) runs the
//                  DEM sub-steps of the macro step H under kin and returns the wall reaction
//                  wrench averaged over them. The DEM works about the tank's bounding-box
//                  centre; this adapter moves kinematics and wrench to the truck's tank
//                  origin O (the centre of the tank floor).
#pragma once

#include <memory>
#include <string>

#include "core/core.hpp"

namespace silodyn::dem {
class DemSystem;
struct Tank;
struct StepOutput;
}  // namespace silodyn::dem

namespace silodyn::cargo {

// Mass properties of a rigid body in the tank frame T. kg, m, kg m^2.
struct MassProperties {
  double mass_kg = 0.0;
  Vec3 com_m = Vec3::Zero();              // centre of mass in T
  Mat3 inertia_com_kg_m2 = Mat3::Zero();  // inertia tensor about the centre of mass, axes of T
};

class CargoModel {
 public:
  virtual ~CargoModel() = default;
  virtual std::string name() const = 0;
  // Mass properties the truck adds to its tank body exactly (zero mass: nothing lumped).
  virtual MassProperties lumped() const { return {}; }
  // Mass and centre of mass of the load at rest, so the truck can start in static equilibrium.
  virtual MassProperties at_rest() const { return lumped(); }
  // Advance the cargo by dt (s) under the tank kinematics `kin`. Returns the wrench on the tank
  // that is NOT already part of lumped() (N, N m about O, in T): the truck applies it.
  virtual Wrench step(const FrameKinematics& kin, double dt) = 0;
  // The whole wrench the cargo exerted on the tank in the last step, lumped part included
  // (output only).
  virtual Wrench last_total_wrench() const = 0;
};

class NoCargo final : public CargoModel {
 public:
  std::string name() const override { return "none"; }
  Wrench step(const FrameKinematics&, double) override { return {}; }
  Wrench last_total_wrench() const override { return {}; }
};

class RigidCargo final : public CargoModel {
 public:
  // Throws silodyn::Error if the mass is negative or the inertia is not symmetric positive
  // semi-definite.
  explicit RigidCargo(const MassProperties& props);
  std::string name() const override { return "rigid"; }
  MassProperties lumped() const override { return props_; }
  Wrench step(const FrameKinematics& kin, double dt) override;
  Wrench last_total_wrench() const override { return last_; }
  // The wrench on the tank (about O, in T) of a rigid load under kinematics kin: the reaction
  // of m (a_com - g) and of the rate of change of its angular momentum.
  static Wrench inertial_wrench(const MassProperties& p, const FrameKinematics& kin);

 private:
  MassProperties props_;
  Wrench last_;
};

class GranularCargo final : public CargoModel {
 public:
  // Takes the DEM system (its particles in DEM coordinates, origin at the tank's bounding-box
  // centre) and the position of the truck's tank origin O in DEM coordinates (the centre of
  // the tank floor: ((lo.x + hi.x) / 2, (lo.y + hi.y) / 2, lo.z)). With `lump_reference`,
  // lumped() is the bed's rigid equivalent as it is now (mass, centre of mass, inertia) and
  // step() returns only the difference between the granular wrench and that rigid
  // equivalent's under the same kinematics (engine/cosim: the inertia split); without it,
  // lumped() is empty and step() returns the whole wrench.
  GranularCargo(std::unique_ptr<dem::DemSystem> system, const Vec3& origin_in_dem_m,
                bool lump_reference = false);
  ~GranularCargo() override;
  std::string name() const override { return "granular"; }
  MassProperties lumped() const override { return lump_ ? reference_ : MassProperties{}; }
  bool lumps_reference() const { return lump_; }
  MassProperties at_rest() const override { return reference_; }
  MassProperties now() const;  // of the particles now, in T
  // Runs round(dt / dt_dem) DEM steps under kin (dt must be a whole multiple of the DEM step:
  // Error otherwise) and returns their average wrench about O, in T, minus the lumped part.
  // Throws dem::SimulationStopped.
  Wrench step(const FrameKinematics& kin, double dt) override;
  Wrench last_total_wrench() const override { return last_.total; }

  struct MacroStep {
    Wrench total;      // the cargo's whole wrench on the tank (about O, in T)
    Wrench interface;  // total minus the lumped rigid equivalent's wrench (= total without lumping)
    double max_overlap = 0;  // m, largest contact overlap over the sub-steps
  };
  // The co-simulation's entry: DEM sub-steps over the macro step dt with the kinematics varying
  // linearly from k_start (first sub-step) towards k_end (at the end of the macro step); the
  // wrenches are averaged over the sub-steps (`average`) or taken from the last one.
  MacroStep advance(const FrameKinematics& k_start, const FrameKinematics& k_end, double dt,
                    bool average);
  Vec3 cog() const;                            // m, in T, at the start of the last sub-step
  const dem::StepOutput& last_output() const;  // raw, DEM coordinates
  dem::DemSystem& system() { return *system_; }
  const dem::DemSystem& system() const { return *system_; }
  uint64_t particle_steps() const { return particle_steps_; }

 private:
  FrameKinematics to_dem(const FrameKinematics& kin) const;
  std::unique_ptr<dem::DemSystem> system_;
  Vec3 origin_;  // O in DEM coordinates
  bool lump_;
  MassProperties reference_;
  MacroStep last_;
  std::unique_ptr<dem::StepOutput> out_;
  uint64_t particle_steps_ = 0;
};

// A uniform load of bulk material filling the tank's interior (any tank: boxes with baffles,
// cylinders, meshes; dem::Tank::contains) from its lowest point up to a level surface, mass
// m at bulk density rho: mass, centre of mass and inertia, in the tank's coordinates less
// `origin_m` (pass the tank frame origin O in DEM coordinates to get T). Integrated on a grid
// of 96 cells along the tank's longest side, the top layer cut at the exact fill level (exact
// for a box; a cylinder's circle in steps of 1/96 of the length). Throws silodyn::Error when
// the load's volume m / rho does not fit the interior, or the tank has none.
MassProperties uniform_fill_load(const dem::Tank& tank, double mass_kg, double bulk_density_kg_m3,
                                 const Vec3& origin_m);

// A uniform solid box of bulk material resting on the tank floor: mass m, floor footprint
// length x width, fill height m / (bulk density * length * width); the centre of mass is at
// half the fill height above `floor_centre`. A convenient rigid stand-in for a bed at rest.
MassProperties settled_box_load(double mass_kg, double bulk_density_kg_m3, double length_m,
                                double width_m, const Vec3& floor_centre_m);

}  // namespace silodyn::cargo
