// The truck-cargo exchange (cosim.hpp; orders and stability: README.md).
#include "cosim/cosim.hpp"

#include <algorithm>
#include <cmath>

#include "dem/dem.hpp"

namespace silodyn::cosim {

std::string scheme_name(Scheme s) { return s == Scheme::Jacobi ? "jacobi" : "gauss_seidel"; }
std::string input_name(InputMode m) { return m == InputMode::Extrapolate ? "extrapolate" : "hold"; }
std::string wrench_name(WrenchSample w) { return w == WrenchSample::Last ? "last" : "average"; }

SessionCargo session_cargo(const cargo::GranularCargo& cargo) {
  if (cargo.lumps_reference()) return {vehicle::CargoKind::Rigid, cargo.at_rest(), {}};
  return {vehicle::CargoKind::None, {}, cargo.at_rest()};
}

namespace {

FrameKinematics extrapolate(const FrameKinematics& now, const FrameKinematics& before) {
  FrameKinematics k;
  k.accel_origin = 2.0 * now.accel_origin - before.accel_origin;
  k.omega = 2.0 * now.omega - before.omega;
  k.alpha = 2.0 * now.alpha - before.alpha;
  k.gravity = 2.0 * now.gravity - before.gravity;
  return k;
}

Wrench combine(const Wrench& a, double fa, const Wrench& b, double fb) {
  return {fa * a.force + fb * b.force, fa * a.torque + fb * b.torque};
}

// Velocity of the tank origin O and angular velocity, both in T (= B axes).
struct TankVelocity {
  Vec3 v, w;
};
TankVelocity tank_velocity(const vehicle::Truck& t) {
  return {t.velocity_B() + t.omega_B().cross(t.params().tank_origin_m), t.omega_B()};
}
double power(const Wrench& w, const TankVelocity& v) { return w.force.dot(v.v) + w.torque.dot(v.w); }

}  // namespace

Coupler::Coupler(vehicle::ManeuverSession& session, cargo::GranularCargo& cargo,
                 const CouplingSettings& settings, double cargo_energy_scale_J)
    : session_(session), cargo_(cargo), s_(settings),
      h_(settings.macro_steps * cargo.system().dt()), energy_scale_(cargo_energy_scale_J) {
  if (settings.macro_steps < 1)
    throw Error("coupling", "macro_steps " + std::to_string(settings.macro_steps), ">= 1");
  const dem::Bed b = cargo.system().bed();
  double m_max = 0;
  for (size_t i = 0; i < b.size(); ++i)
    m_max = std::max(m_max, b.densities[b.material[i]] * 4.0 / 3.0 * kPi * std::pow(b.radius[i], 3));
  const double m = cargo.system().total_mass();
  knock_share_ = m > 0 ? m_max / m : 0.0;
}

double Coupler::time() const { return session_.truck().time(); }

bool Coupler::finest() const {
  return s_.macro_steps == 1 && s_.scheme == Scheme::GaussSeidel && s_.input == InputMode::Hold &&
         !cargo_.lumps_reference();
}

std::string Coupler::fix() const {
  if (cargo_.lumps_reference()) return "solver.coupling.inertia_split false (the default)";
  if (finest())
    return "nothing smaller to take: the default coupling at macro_steps 1 is stable up to mass "
           "ratio 3, so at this setting it comes from the cargo itself (particles striking the tank): "
           "more contact damping (cargo.material.c_n_Ns_m, or a lower restitution for Hertz), a softer "
           "contact (a knock's peak force grows with the square root of the stiffness), or smaller and "
           "more particles";
  std::string f = "a smaller macro step (solver.macro_steps " + std::to_string(s_.macro_steps) + " -> " +
                  std::to_string(std::max(1, s_.macro_steps / 4)) + ")";
  if (s_.scheme == Scheme::Jacobi) f += " or the gauss_seidel scheme";
  if (s_.input == InputMode::Extrapolate) f += " or input hold";
  return f;
}

bool Coupler::step() {
  if (session_.done()) return false;
  const FrameKinematics k_now = session_.tank_kinematics();
  const FrameKinematics k_end =
      s_.input == InputMode::Extrapolate && n_ > 0 ? extrapolate(k_now, k_prev_) : k_now;
  const TankVelocity v0 = tank_velocity(session_.truck());
  const cargo::GranularCargo::MacroStep out =
      cargo_.advance(k_now, k_end, h_, s_.wrench == WrenchSample::Average);
  total_ = out.total;
  const Wrench& produced = out.interface;
  // What the truck applies over this macro step.
  if (s_.scheme == Scheme::GaussSeidel || n_ == 0)
    applied_ = produced;
  else if (s_.input == InputMode::Extrapolate && n_ > 1)
    applied_ = combine(produced_prev_, 2.0, produced_prev2_, -1.0);
  else
    applied_ = produced_prev_;
  // An unstable exchange drives the whole bed, so the force grows far beyond anything the
  // cargo's weight explains. One particle striking the tank is physics, not instability (a
  // single sphere's knock on a wall reaches 100 x its weight): its knock, up to three times
  // the largest contact force of the macro step (a sphere driven into a corner touches three
  // walls), is allowed on top in proportion to the particle's share of the bed's mass. All of
  // it for a single sphere; 1 % of it in a bed of 100, where a knock cannot reach 20 x the
  // bed's weight anyway but a marginally unstable exchange can (mass ratio 3, Jacobi, 10 steps).
  const double mg = cargo_.at_rest().mass_kg * kStandardGravity;
  const double contact = 3.0 * knock_share_ * cargo_.system().contact_force(out.max_overlap);
  if (!(applied_.force.norm() <= s_.max_force_g * mg + contact))
    throw CouplingUnstable("coupling at t = " + format_number(time(), 6) + " s",
                           "the cargo's interface force " + format_number(applied_.force.norm()) +
                               " N exceeds " + format_number(s_.max_force_g) + " x the cargo's weight (" +
                               format_number(s_.max_force_g * mg) + " N) plus one particle's knock (" +
                               format_number(contact) + " N)" +
                               (finest() ? "" : ": the explicit coupling is unstable"),
                           fix());
  session_.set_cargo_com(cargo_.cog());
  const bool more = session_.step(h_, applied_);
  // Interface energy residual: work the truck received (its own tank velocity, midpoint) minus
  // the work the cargo gave (the velocity its held or extrapolated kinematics imply).
  const TankVelocity v1 = tank_velocity(session_.truck());
  const TankVelocity truck_mid{0.5 * (v0.v + v1.v), 0.5 * (v0.w + v1.w)};
  // The cargo's kinematics over the macro step: k_now at the start, heading for k_end; its tank
  // velocity at the midpoint follows from the acceleration over the first half (frame
  // rotation of the velocity, omega x v, neglected: second order in h).
  const Vec3 a_mid = 0.75 * k_now.accel_origin + 0.25 * k_end.accel_origin;
  const Vec3 alpha_mid = 0.75 * k_now.alpha + 0.25 * k_end.alpha;
  const TankVelocity cargo_mid{v0.v + 0.5 * h_ * a_mid, v0.w + 0.5 * h_ * alpha_mid};
  residual_ += h_ * (power(applied_, truck_mid) - power(produced, cargo_mid));
  if (!(std::abs(residual_) <= s_.residual_limit * energy_scale_))
    throw CouplingUnstable("coupling at t = " + format_number(time(), 6) + " s",
                           "interface energy residual " + format_number(residual_) + " J exceeds " +
                               format_number(s_.residual_limit * 100) + " % of the cargo's energy scale " +
                               format_number(energy_scale_) +
                               " J: the explicit coupling is unstable or too coarse at this setting (it does not conserve energy)",
                           fix());
  produced_prev2_ = produced_prev_;
  produced_prev_ = produced;
  k_prev_ = k_now;
  ++n_;
  return more;
}

}  // namespace silodyn::cosim
