// silodyn DEM: granular cargo as spheres, integrated in the tank's body frame.
//
// Data flow: a Tank (walls.hpp) and a Bed (bed.hpp: particles, from fill_tank + settle or a
// saved file) plus a ContactLaw and DemSettings build a DemSystem. Each step() takes the tank
// frame's kinematics (FrameKinematics: acceleration of the frame origin, angular velocity and
// acceleration, gravity, all in the tank frame) and returns a StepOutput: the wrench the cargo
// exerts on the tank about the tank frame origin, the cargo's centre of mass, its kinetic and
// elastic energy, the largest overlap and the contact counts.
//
// Equations (physics-notes.md): for a particle at r with velocity v (both relative to B)
//   m dv/dt = F_contact + m (g_B - a_O - alpha x r - omega x (omega x r) - 2 omega x v)
//   I dw/dt = T_contact - I (alpha + omega x w)      (w = spin relative to B, I = 2/5 m r^2)
// integrated with velocity Verlet (kick-drift-kick, second order, symplectic for conservative
// forces). Velocity-dependent terms (dashpots, Coriolis) use the half-step velocity, the
// Coriolis term a predicted full-step velocity.
//
// Parallelism and determinism: particles are processed in fixed blocks of kBlockSize; pair
// forces are computed once per pair (half Verlet list) by the lower-index particle, which
// stores the reaction for the other; a second pass gathers reactions in a fixed order. No
// atomics, no order-dependent float sums: results are bit-identical for any thread count.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "core/core.hpp"
#include "dem/bed.hpp"
#include "dem/walls.hpp"

namespace silodyn::dem {

enum class NormalModel : uint8_t { Linear, Hertz };

// The contact law, the same for particle-particle and particle-wall contacts (walls act as a
// particle of infinite mass and radius).
struct ContactLaw {
  NormalModel model = NormalModel::Linear;
  // Linear spring-dashpot (the paper's Table 2): F_n = max(0, k_n delta - c_n v_n).
  double k_n = 1.12e5;  // N/m
  double c_n = 0.7;     // N s/m
  double k_t = 1.12e5;  // N/m, tangential spring (LIGGGHTS' hooke/stiffness convention k_t = k_n)
  double c_t = 0.7;     // N s/m
  // Hertz-Mindlin (used when model == Hertz), with LIGGGHTS' damping from restitution.
  double youngs_modulus = 5.0e6;  // Pa
  double poisson_ratio = 0.3;
  double restitution = 0.9;
  // Coulomb friction (0 turns off the tangential force and its history entirely).
  double mu = 0.5;
  double mu_wall = 0.5;
  // Rolling resistance (elastic-plastic spring, LIGGGHTS epsd2): 0 = off.
  double rolling_mu = 0.0;

  bool tangential() const { return mu > 0.0 || mu_wall > 0.0; }
  bool rolling() const { return rolling_mu > 0.0; }
};

// Runtime guards: a run that trips one stops with silodyn::SimulationStopped.
struct Guards {
  bool check_dt = true;                // refuse dt above the stability limit at construction
  double max_overlap_fraction = 0.25;  // of the smaller radius of a contact
  bool check_energy = true;            // stop when energy grows without work put in
  double energy_tolerance = 0.1;       // allowed growth, fraction of the energy scale
  int energy_check_interval = 50;      // steps
};

// The arithmetic of the pair contacts of the linear law (the batched kernel; engine/dem/README.md,
// "Contact precision"). Float32: the contact's geometry (x_i - x_j taken in double), velocities,
// history and law in single precision, its force and torque then rounded to the fixed-point
// sums as in double; positions, velocities, the integration, the walls, the sums and the
// settling (set_settle_damping to clear_settle_damping) stay double. Not for the Hertz law or
// rolling resistance (their kernel is double).
enum class ContactPrecision { Double, Float32 };
// "double" | "float32": the name in scenes, the CLI and the results.
inline const char* precision_name(ContactPrecision p) {
  return p == ContactPrecision::Float32 ? "float32" : "double";
}
// Why `law` cannot take ContactPrecision::Float32 (the Hertz law, rolling resistance: their
// kernel is double only), or nullptr when it can. DemSystem refuses such a pair; the scene
// reader asks the same before a study runs.
inline const char* float32_refusal(const ContactLaw& law) {
  if (law.model != NormalModel::Linear) return "the Hertz law";
  if (law.rolling()) return "rolling resistance";
  return nullptr;
}
// What "auto" (a scene's and `bench dem`'s default) picks for `law` and spheres of radius
// r (1 +- spread) and this density: float32 where the law has a float32 kernel (the linear law
// without rolling resistance) and float resolves the contacts, double elsewhere. The float
// kernel rounds the overlap r_i + r_j - d to about 2^-23 of 2 r_max; the smallest sphere resting
// under its own weight overlaps m_min g / k_n. float32 only while that rounding is at most
// kFloat32OverlapRounding of that overlap: for the paper's spheres (r = 0.0448 m, 2500 kg/m^3) up
// to k_n = 8.6e6 N/m (the paper's 1.12e5 rounds 1.3e-4 of it). Measured on a 150-sphere bed at
// rest (engine/dem/README.md, "Contact precision"): float32's energy residual and wall force
// noise are double's up to k_n = 1e7 (rounding 0.012), 25 % above at 1e8 (0.12), 100 times at
// 1e9 (1.2). In both convergence plans float32's errors are of the size of the seed spread, and
// at the default settings about those of double (studies/README.md, sessions 13 and 16).
// DemSettings itself defaults to double, the reference arithmetic.
inline constexpr double kFloat32OverlapRounding = 0.01;
inline ContactPrecision auto_precision(const ContactLaw& law, double radius_m, double radius_spread,
                                       double density_kg_m3) {
  if (float32_refusal(law)) return ContactPrecision::Double;
  const double r_min = radius_m * (1.0 - radius_spread), r_max = radius_m * (1.0 + radius_spread);
  const double m_min = density_kg_m3 * 4.0 / 3.0 * kPi * r_min * r_min * r_min;
  const double resting_overlap = m_min * kStandardGravity / law.k_n;
  const double rounding = 0x1p-23 * 2.0 * r_max;
  return rounding <= kFloat32OverlapRounding * resting_overlap ? ContactPrecision::Float32 : ContactPrecision::Double;
}

struct DemSettings {
  double dt = 1e-4;             // s
  double skin_fraction = 0.25;  // Verlet skin as a fraction of the largest radius
  ContactPrecision contact_precision = ContactPrecision::Double;
  // Listed pairs per batch of the linear contact kernel (a block's pairs go through it in
  // batches of at most this many): bounds each thread's kernel scratch (about 250 bytes per
  // pair). Results do not depend on it, only memory and speed do.
  uint32_t kernel_batch_pairs = 512;
  // Blocks whose wall candidates are all planes (and at most kernel_batch_pairs of them) test
  // them in one flat loop (the linear law's batched walls); off, every block takes the loop
  // over particles that other walls need. Results do not depend on it, only speed does (for
  // tests and benchmarks).
  bool flat_plane_walls = true;
  Guards guards;
};

// A guard stopped the run. The message names the time, the particle (by id) or wall, and
// the quantity.
class SimulationStopped : public Error {
 public:
  enum class Guard { NonFinite, Overlap, Energy, Force };
  SimulationStopped(Guard guard, const std::string& where, const std::string& what, const std::string& allowed)
      : Error(where, what, allowed), guard_(guard) {}
  Guard guard() const { return guard_; }

 private:
  Guard guard_;
};

// The stability criterion for explicit integration of the contact law, stated in the docs:
//   omega_n = sqrt(k_n / m*), omega_t = sqrt(3.5 k_t / m*) (a sphere pair's tangential mode,
//   translation plus rotation), with m* = m_min / 2 for the lightest pair; Verlet is stable
//   for omega dt < 2; silodyn requires dt <= 0.1 * pi / max(omega_n, omega_t), i.e. at least
//   10 steps per (tangential or normal) half period, and c dt / m* <= 0.5 for the dashpots
//   (3.5 c_t for the tangential one; a bed of spheres jitters without end at 0.74).
//   Hertz: t_c = 2.87 (m*^2 / (R* E*^2 v_ref))^(1/5) at v_ref = 2 m/s, dt <= t_c / 10.
struct StabilityLimit {
  double dt_max;        // s
  std::string reason;   // which term set the limit, with its numbers
};
StabilityLimit stability_limit(const ContactLaw& law, double min_mass_kg, double min_radius_m);
// The step `dt: auto` picks: half the limit.
inline double auto_dt(const StabilityLimit& limit) { return 0.5 * limit.dt_max; }

// What one step reports (about the state at the start of the step, time `time`).
// The cargo's energy balance in the tank frame, since the DEM system was built or settling
// ended (clear_settle_damping), at the time of the step's output state t_n. Works and losses
// are integrated step by step (rectangle rule from each step's start):
//   kinetic + elastic - (kinetic + elastic at the start)
//     = gravity_work + frame_work - damping - friction + residual
// kinetic: translation and spin relative to the tank; elastic: normal, tangential and rolling
// springs of the contacts; gravity_work = -(change of potential energy) while gravity is fixed
// in the tank frame; frame_work: the work of the tank's motion on the cargo (the inertial
// forces of the accelerating, rotating frame); damping: taken by the normal and tangential
// dashpots (and, while settling, the global drag); friction: taken by Coulomb sliding and
// rolling resistance. The residual is the integration's error in the balance: it shrinks
// with dt (first order: dashpots and friction act on the half-step velocity).
struct EnergyLedger {
  double kinetic = 0.0, elastic = 0.0;        // J, now
  double gravity_work = 0.0, frame_work = 0.0;  // J, done on the cargo since the start
  double damping = 0.0, friction = 0.0;         // J, dissipated since the start (>= 0)
  double residual = 0.0;                        // J
};

struct StepOutput {
  double time = 0.0;         // s
  Wrench wall_wrench;        // cargo on the tank, about the tank frame origin, in B (N, N m)
  Vec3 cog = Vec3::Zero();   // cargo centre of mass in B, m
  double kinetic_energy = 0.0;  // J, relative to B (translation + spin)
  double elastic_energy = 0.0;  // J, stored in contact springs
  double body_work = 0.0;       // J, work of gravity and frame forces on the cargo since start
  double max_overlap = 0.0;           // m, largest overlap of any contact
  double max_overlap_fraction = 0.0;  // largest overlap / smaller radius (may be another contact)
  uint32_t pair_contacts = 0;
  uint32_t wall_contacts = 0;
  EnergyLedger energy;
};

struct MassProperties {
  double mass = 0.0;                    // kg
  Vec3 cog = Vec3::Zero();              // m, in B
  Mat3 inertia_cog = Mat3::Zero();      // kg m^2, about the cog, axes of B
};

class DemSystem {
 public:
  // Validates everything (dt against the stability limit unless guards.check_dt is off, the
  // bed's arrays, the law's values) and throws silodyn::Error with what/limit/fix.
  DemSystem(const Tank& tank, const ContactLaw& law, const DemSettings& settings, const Bed& bed);
  ~DemSystem();
  DemSystem(DemSystem&&) noexcept;
  DemSystem& operator=(DemSystem&&) noexcept;

  // Advances one step dt under the given frame kinematics. Throws SimulationStopped.
  StepOutput step(const FrameKinematics& frame);

  // Temporary extra damping for settling: contact damping ratio `zeta` (replaces c_n, c_t;
  // < 0 keeps the law's) and a global viscous drag `drag_rate` (1/s) on translation and spin.
  // Off by default. Until clear_settle_damping the pair contacts are double whatever
  // contact_precision says, so a settled bed does not depend on it.
  void set_settle_damping(double zeta, double drag_rate);
  void clear_settle_damping();

  // Sorts the particles by cell and rebuilds the neighbour and wall lists now, as step() does
  // on its own once a particle may have moved half the skin (for benchmarks and tests: the
  // trajectory's last bits may change, as with another skin).
  void rebuild_neighbors();

  double time() const;
  double dt() const;
  size_t size() const;
  uint64_t steps() const;
  uint64_t neighbor_rebuilds() const;
  // How long recent parallel jobs took to reach a waiting helper thread, in ns (the smallest
  // of up to 16 recent hand-overs; -1 on one thread or before any): about one cache line's trip
  // between two cores. On a VM it tells where the host has put the vCPUs (a proxy for
  // tests/bench/core_lines.cpp's round trip, on its own scale), which decides how well two
  // threads scale (engine/dem/README.md, "Session 20"); results never depend on it.
  int64_t thread_handoff_ns() const;
  uint64_t listed_pairs() const;  // pairs in the current Verlet list (touching or within the skin)
  // Blocks of particles (of 256) with wall candidates in the current lists, and how many of
  // them have only planes among them (DemSettings::flat_plane_walls; for tests and benchmarks).
  uint32_t wall_blocks() const;
  uint32_t plane_wall_blocks() const;
  // Bytes the system holds (particle state, neighbour lists and contact histories, grid,
  // per-thread scratch): the memory a run of this bed needs beyond the process itself.
  size_t memory_bytes() const;
  // memory_bytes() by part (they add up to it), for sizing a run and seeing what grows with
  // what: per particle, per listed pair, per wall candidate, per thread.
  struct MemoryParts {
    size_t particles = 0;     // x, v, w, r, id, material, the positions at the last rebuild,
                              // the float32 records
    size_t force_sums = 0;    // the fixed-point force and torque sums, 6 per particle
    size_t pair_lists = 0;    // the Verlet list: row starts, partners, owners, touch flags
    size_t pair_history = 0;  // the pairs' tangential (and rolling) history
    size_t wall_lists = 0;    // the wall candidates: row starts, elements, owners
    size_t wall_history = 0;  // their tangential (and rolling) history
    size_t grid = 0;          // the tank's elements binned in cells
    size_t scratch = 0;       // per thread and per block: kernels' arrays, sums, cross reactions
    size_t total() const {
      return particles + force_sums + pair_lists + pair_history + wall_lists + wall_history +
             grid + scratch;
    }
  };
  MemoryParts memory_parts() const;
  // Hash of positions, velocities and spins in id order (and the time): equal hashes mean
  // bit-identical states.
  uint64_t state_hash() const;
  // The current particles as a Bed (id order), e.g. to save a settled bed.
  Bed bed() const;
  MassProperties mass_properties() const;
  double total_mass() const;
  Vec3 position(uint32_t id) const;
  Vec3 velocity(uint32_t id) const;
  Vec3 spin(uint32_t id) const;
  void set_velocity(uint32_t id, const Vec3& v);  // for tests and initial conditions
  void set_spin(uint32_t id, const Vec3& w);
  const StabilityLimit& limit() const;
  // The elastic normal force of a wall contact of the largest particle at this overlap (N):
  // with StepOutput::max_overlap, the largest force one contact carries now (for the
  // coupling's force guard, which must not take one particle's knock for an instability).
  double contact_force(double overlap_m) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// ---- fill and settle --------------------------------------------------------------------

struct FillSpec {
  // Exactly one of count / target_mass_kg is used: count when > 0.
  uint32_t count = 0;
  double target_mass_kg = 0.0;
  double radius_m = 0.0448;     // mean radius
  double radius_spread = 0.0;   // relative half width of a uniform size distribution (0.05 = +-5 %)
  double density = 2500.0;      // kg/m^3
  uint64_t seed = 1;
  double max_fill_height_fraction = 1.0;  // insert only below lo.z + fraction * height
};

// Seeded random sequential insertion without overlap anywhere in the tank's interior (below
// the fill height). Throws Error naming how many particles fitted when the tank is too full.
Bed fill_tank(const Tank& tank, const FillSpec& spec);

// At rest, the force of the bed on the walls equals its weight m (g - a_O) to within this
// fraction of m g (a bouncing bed's kinetic energy passes through zero too), once the bed has
// touched anything (min_time_s 0 hands over the fill as it is, in the air, at the first step).
inline constexpr double kSettleLoadTolerance = 0.05;

struct SettleSpec {
  // Contact damping ratio while settling; < 0 keeps the law's own damping (the default).
  // Extra contact damping gives a looser bed (measured on the paper's bed: cog 11 mm higher)
  // that flows about twice as far under 0.45 g; settling with the law's damping and a global
  // drag gives the bed LIGGGHTS' protocol gives (fix viscous), and the same flow.
  double zeta = -1.0;
  double drag_rate = 5.0;         // 1/s global viscous drag while settling (terminal speed g/5)
  double min_time_s = 0.3;        // settle at least this long
  double max_time_s = 10.0;       // give up (Error) after this long
  double ke_per_weight = 1e-5;    // at rest when KE / (m g r_mean) below this, per particle,
                                  // and the walls carry the bed's weight (kSettleLoadTolerance)
  FrameKinematics frame;          // gravity only by default
  // Called every 256 steps with the settling time simulated so far (not part of the bed's
  // content key): reports progress, and may throw to abandon the settle, e.g. when the user
  // cancels the case.
  std::function<void(double settled_s)> poll;
};
struct SettleReport {
  double time_s;        // simulated settling time
  double kinetic_energy;
  uint64_t steps;
};
// Runs the system under spec.frame with extra damping until the bed is at rest, then removes
// the extra damping. Throws Error if not at rest by max_time_s.
SettleReport settle(DemSystem& system, const SettleSpec& spec);

// Content key of a settled bed: a hash of everything that determines it (the tank's walls,
// the fill, the contact law, the settle settings, dt). Beds with equal keys are the same bed,
// so a study settles each distinct bed once and caches it under this key.
std::string bed_key(const Tank& tank, const FillSpec& fill, const ContactLaw& law,
                    const SettleSpec& settle, double dt);

}  // namespace silodyn::dem
