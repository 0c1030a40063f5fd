// silodyn cosim: the one place where the truck and a granular cargo exchange data.
//
// Every macro step H = macro_steps x dt_dem the truck's tank kinematics go down to the cargo
// and the cargo's wrench on the tank comes back. Settings (engine/cosim/README.md has the
// orders, the stability argument and measurements):
//   scheme  gauss_seidel: the cargo advances first under the truck's current kinematics, then
//                         the truck advances with the wrench the cargo just produced;
//           jacobi:       both advance from the same instant with each other's previous
//                         outputs (the truck uses the cargo's wrench of the previous macro step).
//   input   hold:         a subsystem's input is constant over the macro step (zero order);
//           extrapolate:  linear extrapolation from the last two exchanges (first order).
//   wrench  average:      the cargo returns its wrench averaged over the DEM sub-steps;
//           last:         the wrench of the last sub-step.
//   inertia_split (default off): lump the settled bed's rigid-equivalent mass properties into
//           the truck and pass only the difference between the granular and the rigid wrench
//           under the same kinematics. It feeds the cargo's inertia back without delay (the
//           rigid reference reacts at once to the tank's acceleration, the bed only through its
//           contacts), and measured on a bed three times the truck's mass it is unstable at
//           every macro step tried; it is kept as an option for comparison only.
// Without the split the cargo's wrench is the wall contact force alone, which reacts to the
// tank's acceleration only through the particles' motion (contact dynamics, never within the
// same step): there is no instantaneous added-mass feedback, and explicit coupling is stable
// while H is small against the bed-tank contact oscillation (README.md: measured limits).
// An interface energy residual (work the truck received minus work the cargo gave, over the
// run) is tracked; when it, or the interface wrench, grows beyond physical bounds the run
// stops with CouplingUnstable saying what to change.
#pragma once

#include <string>

#include "cargo/cargo.hpp"
#include "vehicle/vehicle.hpp"

namespace silodyn::cosim {

enum class Scheme { GaussSeidel, Jacobi };
enum class InputMode { Hold, Extrapolate };
enum class WrenchSample { Average, Last };

struct CouplingSettings {
  int macro_steps = 1;
  Scheme scheme = Scheme::GaussSeidel;
  InputMode input = InputMode::Hold;
  WrenchSample wrench = WrenchSample::Average;
  bool inertia_split = false;  // read when the GranularCargo is built; the coupler follows the cargo
  // Stop when |residual| exceeds this fraction of the cargo's energy scale
  // (m_c (v0^2 / 2 + g h_tank)), or the interface force exceeds `max_force_g` x m_c g.
  // 0.5 %: every run of the convergence and stiff/extreme studies stays below 1.3e-4; Jacobi
  // with 10-step macro steps at mass ratio 3 passes 3 % (README.md).
  double residual_limit = 0.005;
  double max_force_g = 20.0;
};

std::string scheme_name(Scheme s);
std::string input_name(InputMode m);
std::string wrench_name(WrenchSample w);

class CouplingUnstable : public Error {
 public:
  using Error::Error;
};

// Couples a maneuver session (built from session_cargo(): CargoKind::None with the bed's
// weight as static_extra, or CargoKind::Rigid with the lumped bed when inertia_split is on) to
// a granular cargo. The session and the cargo must outlive the coupler.
class Coupler {
 public:
  Coupler(vehicle::ManeuverSession& session, cargo::GranularCargo& cargo,
          const CouplingSettings& settings, double cargo_energy_scale_J);
  // One macro step. Returns false once the maneuver has ended. Throws CouplingUnstable or the
  // cargo's dem::SimulationStopped.
  bool step();
  double macro_step() const { return h_; }
  double time() const;
  // The cargo's whole wrench on the tank (about O, in T) over the last macro step (average or
  // last sub-step as set), for output.
  const Wrench& cargo_wrench() const { return total_; }
  // Work the truck received minus work the cargo gave, over the run so far (J): the coupling's
  // energy error, reported with every granular case.
  double interface_energy_residual() const { return residual_; }

 private:
  std::string fix() const;  // what to change when the coupling is unstable
  bool finest() const;      // the default exchange at macro_steps 1: nothing finer to take
  vehicle::ManeuverSession& session_;
  cargo::GranularCargo& cargo_;
  CouplingSettings s_;
  double h_;
  double energy_scale_;
  long n_ = 0;
  FrameKinematics k_prev_;
  Wrench applied_, total_, produced_prev_, produced_prev2_;
  double residual_ = 0;
  double knock_share_ = 0;  // the heaviest particle's share of the bed's mass
};

// Scenario pieces for a session that a Coupler will drive: lumps the cargo's reference mass
// properties if the cargo was built to lump them (inertia split), else passes them as
// static_extra. Derived from the cargo itself, so session and cargo cannot disagree.
struct SessionCargo {
  vehicle::CargoKind kind;
  cargo::MassProperties lumped;
  cargo::MassProperties static_extra;
};
SessionCargo session_cargo(const cargo::GranularCargo& cargo);

}  // namespace silodyn::cosim
