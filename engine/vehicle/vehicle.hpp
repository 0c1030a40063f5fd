// silodyn vehicle: the silo truck as a multibody system, its tyres, brakes, driver and the
// benchmark maneuvers, with a cargo behind cargo::CargoModel.
//
//  - Truck: sprung body (frame + tank, rigid cargo lumped in exactly) in 6 DOF; front and rear
//    solid axles with bounce and roll relative to the frame (pivot at a roll centre); four wheel
//    spins; front steering. Spring-damper per wheel station plus anti-roll stiffness; radial
//    tyre spring-damper that cannot pull (lift-off). Tyres: Pacejka's similarity method on a
//    Magic-Formula reference curve, combined slip, load-dependent stiffness and friction, and
//    first-order contact-deflection dynamics (relaxation lengths) that stay finite at standstill
//    and on a locked wheel; TMeasy as an optional second steady characteristic. Brakes: dry
//    friction per wheel that sticks at omega = 0 exactly.
//  - Truck::step(dt, wrench) advances one fixed step under the cargo's wrench on the tank;
//    tank_kinematics() is what the cargo sees. ManeuverSession::step(dt, wrench) does the same
//    with a maneuver's controls, metrics and time series: the co-simulation's entry point.
//  - run(Scenario): a maneuver standalone (full braking, ISO 3888-1/-2 double lane change,
//    steady-state circle, step steer) with a driver whose states (steer angle, speed-error
//    integral) are stepped with the truck; returns metrics and sampled time series.
//  - run_prescribed_tank_motion: no truck at all, the tank follows an acceleration history.
//
// Frames (ISO 8855, x forward, y left, z up): world W with the road plane z = 0; chassis frame
// B on the sprung body, origin P on the centre line below the front axle at road level in the
// design position; tank frame T parallel to B with origin `tank_origin_m` (in B). SI units.
// Equations, state vector and the integration scheme: engine/vehicle/README.md.
#pragma once

#include <array>
#include <functional>
#include <memory>
#include <nlohmann/json_fwd.hpp>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "cargo/cargo.hpp"
#include "core/core.hpp"

namespace silodyn::vehicle {

// ---- parameters ---------------------------------------------------------------------------

// TMeasy steady characteristic (Rill), the optional second model: per direction the initial
// slope (per unit slip), the maximum and the sliding force with their slips, at the nominal load
// pn = Fz0 and at 2 pn. Forces and slopes are given per newton of the respective load (so the
// value at 2 pn multiplies 2 pn), slips are plain. Interpolation in the load: quadratic for
// forces and slopes, linear for slips (Rill, Road Vehicle Dynamics, ch. 3).
struct TMeasyCurve {
  double dF0_pn, Fm_pn, sm_pn, Fs_pn, ss_pn;
  double dF0_2pn, Fm_2pn, sm_2pn, Fs_2pn, ss_2pn;
};
enum class TyreModel { Similarity, TMeasy };

// One tyre type. The reference characteristics are at the nominal load Fz0 on the reference
// surface; `friction_scale` of a road multiplies the friction (similarity method).
struct TyreParams {
  TyreModel model = TyreModel::Similarity;
  // TMeasy truck-tyre guess data (Rill; Project Chrono's GuessTruck80Par), used when
  // model == TMeasy; the similarity parameters below are fitted to the same data.
  TMeasyCurve tm_x{17.69, 0.885, 0.12, 0.544, 0.9, 13.80, 0.748, 0.15, 0.504, 0.95};
  TMeasyCurve tm_y{5.948, 0.7725, 0.388, 0.711, 0.825, 5.506, 0.7305, 0.388, 0.668, 0.913};
  double unloaded_radius_m = 0.538;
  double vertical_stiffness_N_per_m = 9.7e5;
  double vertical_damping_Ns_per_m = 2000.0;
  double spin_inertia_kg_m2 = 20.0;  // wheel + tyre + hub + brake drum, about the spin axis
  double nominal_load_N = 19620.0;   // Fz0
  // Longitudinal: peak friction mu_x(Fz) = mu_x0 (1 + mu_x_load * dfz), dfz = (Fz - Fz0)/Fz0;
  // slip stiffness C_x(Fz) = Fz (kx0 + kx_load * dfz) N per unit slip; MF shape C and curvature E.
  double mu_x0 = 0.885, mu_x_load = -0.155;
  double kx0 = 17.69, kx_load = -3.89;
  double shape_x = 1.579, curvature_x = 0.0;
  // Lateral, same form, slip s_y = tan(alpha) in free rolling.
  double mu_y0 = 0.7725, mu_y_load = -0.0544;
  double ky0 = 5.948, ky_load = -0.442;
  double shape_y = 1.249, curvature_y = -0.58;
  // Transient: relaxation lengths at Fz0 give the contact stiffnesses c = C(Fz0) / sigma.
  double relaxation_length_x_m = 0.4, relaxation_length_y_m = 0.5;
  double contact_damping_x_Ns_per_m = 4000.0, contact_damping_y_Ns_per_m = 2000.0;
  double rolling_resistance = 0.006;       // rolling resistance coefficient, -
  double slip_speed_floor_m_per_s = 0.01;  // v_N in the slip denominators r|omega| + v_N
  // 2 = twin tyres: two identical tyres of these data sharing the station's spin and slip (load
  // Fz/2 each, twice the force, vertical/contact stiffness and damping and spin inertia doubled).
  // Vehicle file: `rear_twin_tyres` (bool) sets it for the rear axle; the front has 1.
  int tyres_per_wheel = 1;
};

struct AxleParams {
  double x_m = 0.0;                   // axle centre, in B (front axle 0, rear -wheelbase)
  double mass_kg = 700.0;             // axle + wheels + brakes (unsprung)
  double roll_inertia_kg_m2 = 400.0;  // about the axle centre (x); wheel spin excluded
  double pitch_inertia_kg_m2 = 50.0;  // about y (non-spinning part)
  double yaw_inertia_kg_m2 = 400.0;   // about z
  double track_m = 1.66;
  double roll_centre_height_m = 0.8;        // pivot of the axle's roll and bounce joint, in B (z)
  double spring_track_m = 1.0;              // lateral distance of the two spring-damper stations
  double spring_stiffness_N_per_m = 3.0e5;  // per station
  double damping_Ns_per_m = 1.5e4;          // per station
  double anti_roll_Nm_per_rad = 0.0;
  bool steered = false;
  bool driven = false;
  TyreParams tyre;
};

struct TruckParams {
  std::string name = "truck";
  double wheelbase_m = 3.1;
  // Sprung body without cargo (frame, cab, engine, tank shell): mass, CoM in B, inertia about
  // the CoM (B axes).
  double sprung_mass_kg = 8500.0;
  Vec3 sprung_com_m{-1.5, 0.0, 1.2};
  Vec3 sprung_inertia_kg_m2{6000.0, 30000.0, 30000.0};
  AxleParams front, rear;
  Vec3 tank_origin_m{-2.1, 0.0, 1.3};  // origin O of the tank frame T, in B
  // Outline for cones and output: width, overhangs ahead of the front / behind the rear axle.
  double width_m = 2.5, front_overhang_m = 1.4, rear_overhang_m = 1.6;
  double drag_area_m2 = 5.0;  // c_d A
  double air_density_kg_m3 = 1.2;
  double drag_height_m = 1.6;
  double brake_build_up_s = 0.4;  // 0 -> full brake torque, linear ramp
  // Road: ratio of the road's friction coefficient to the reference surface of the tyre data
  // (similarity method: peak and sliding forces scale with it, slip stiffnesses do not). 1 = the
  // reference (dry) road; vehicle file `road_friction_scale` (optional, default 1, in [0.05, 2]).
  double road_friction_scale = 1.0;
  // Driver (optimal preview control on a bicycle model; engine/vehicle/README.md): preview
  // window T = max(preview_time_s, preview_min_m / v), first-order steering lag, road-wheel
  // angle and rate limits, PI speed control.
  double preview_time_s = 1.0, preview_min_m = 6.0;
  double steer_lag_s = 0.15, steer_max_rad = 0.6, steer_rate_max_rad_s = 0.8;
  double speed_kp_Nm_per_m_s = 8000.0, speed_ki_Nm_per_m = 2000.0;
  double drive_torque_max_Nm = 6000.0;  // per driven wheel

  double total_mass_kg() const { return sprung_mass_kg + front.mass_kg + rear.mass_kg; }
};

// Read a vehicle file (studies/vehicles/*.json). Throws silodyn::Error naming the JSON pointer.
TruckParams truck_from_json(const nlohmann::json& j);
// A vehicle file's JSON (Error naming the file and the place for one that cannot be read or is
// not JSON), and the truck it describes.
nlohmann::json read_vehicle_file(const std::string& path);
TruckParams load_truck(const std::string& path);
// The vehicle file's "payload" block as a rigid load settled on the tank floor (in T).
cargo::MassProperties rigid_payload_from_json(const nlohmann::json& j);

// ---- the multibody model ------------------------------------------------------------------

// Wheels: 0 front left, 1 front right, 2 rear left, 3 rear right.
inline constexpr int kWheels = 4;

struct WheelControls {
  double brake_torque_Nm = 0.0;  // brake capacity (>= 0), dry friction
  double drive_torque_Nm = 0.0;  // driveline torque on the wheel (+ = forward)
};
struct Controls {
  std::array<WheelControls, kWheels> wheel{};
  double steer_rad = 0.0;  // road-wheel steer angle of the steered axle (+ = left)
};

struct WheelOutput {
  double Fz = 0, Fx = 0, Fy = 0;  // N, normal and tyre-frame longitudinal / lateral
  double slip_x = 0, slip_y = 0;  // steady slips (finite by the v_N floor)
  double omega = 0;               // rad/s
  double brake_torque = 0;        // N m transmitted by the brake (stick or slip)
  double rolling_speed = 0;       // m/s, contact point speed along the wheel heading
  double loaded_radius = 0;       // m
  Vec3 centre_W = Vec3::Zero();   // wheel centre, world
};

// Sprung body, axles and wheels. Construction puts the loaded truck in static equilibrium at
// speed v0 (levelled ride height: spring preloads carry the static load, tyres deflected).
class Truck {
 public:
  // `lumped` is added exactly to the sprung body; `static_extra` is cargo whose weight acts as
  // an external wrench (granular cargo at rest) and which the preloads must carry as well.
  Truck(const TruckParams& p, const cargo::MassProperties& lumped, double v0_m_s,
        const cargo::MassProperties& static_extra = {});

  void set_controls(const Controls& c) { controls_ = c; }
  // Advance one fixed step dt (s) with `cargo_wrench` (about O, in T) acting on the tank.
  void step(double dt, const Wrench& cargo_wrench = {});

  double time() const { return t_; }
  // Tank frame motion from the last step (accelerations of the last evaluated step).
  FrameKinematics tank_kinematics() const;
  const std::array<WheelOutput, kWheels>& wheels() const { return wheel_out_; }
  // Pose and rates.
  Vec3 position_W() const { return r_; }                   // of P
  Mat3 rotation() const { return q_.toRotationMatrix(); }  // B -> W
  Vec3 velocity_B() const { return v_; }                   // of P, in B
  Vec3 omega_B() const { return w_; }
  Vec3 accel_P_B() const { return a_P_; }  // inertial acceleration of P, in B
  // Acceleration of the whole vehicle's CoM, cargo included: the truck's bodies (with the
  // lumped cargo) plus the cargo that is not lumped (granular), whose momentum changes by its
  // weight less the force it puts on the tank (the wrench of the last step). In B.
  Vec3 accel_com_B() const;
  // Roll, pitch, yaw (ISO 8855 z-y-x Cardan angles), rad.
  Vec3 attitude() const;
  double forward_speed() const;       // of P along the heading in the road plane
  double lateral_accel() const;       // of the whole CoM, perpendicular to heading
  double longitudinal_accel() const;  // of the whole CoM, along heading
  Vec3 whole_com_W() const;           // CoM of truck + all cargo, the cargo where it is now
  double whole_com_height() const { return whole_com_W().z(); }
  // Where the cargo's centre of mass is now (m, in T), for whole_com_W: a granular bed moves in
  // the tank (the coupling sets it every macro step). Until set: where the cargo was at rest.
  void set_cargo_com(const Vec3& com_T) { cargo_com_T_ = com_T; }
  double total_mass() const { return m_s_ + p_.front.mass_kg + p_.rear.mass_kg; }  // lumped cargo incl.
  double vehicle_mass() const { return total_mass() + extra_mass_; }               // all cargo incl.
  const TruckParams& params() const { return p_; }
  double steer() const { return controls_.steer_rad; }
  // Static (t = 0) loads per wheel, N.
  const std::array<double, kWheels>& static_wheel_loads() const { return fz_static_; }
  // Axle relative coordinates: bounce (m) and roll (rad), front then rear.
  std::array<double, 4> axle_coords() const { return {qa_[0], qa_[1], qa_[2], qa_[3]}; }
  bool finite() const;
  // Largest step the explicit parts stay stable at, with a factor-2 margin: 1/omega_max and
  // 1/rate_max over the stiffest modes (axle hop and roll, wheel spin on the tyre's contact
  // stiffness, suspension and tyre damping). Paper truck: ~9 ms. Sessions refuse larger steps.
  double step_limit_s() const;

 private:
  TruckParams p_;
  // sprung body incl. lumped cargo: mass, CoM in B, inertia about CoM
  double m_s_ = 0;
  Vec3 c_s_ = Vec3::Zero();
  Mat3 I_s_ = Mat3::Zero();
  // cargo: the lumped part (in m_s_), the mass that is not lumped, the cargo's CoM now (in T)
  // and the force the cargo put on the tank in the last step (in T = B axes)
  cargo::MassProperties lumped_;
  double extra_mass_ = 0;
  Vec3 cargo_com_T_ = Vec3::Zero();
  Vec3 cargo_force_B_ = Vec3::Zero();
  // state
  double t_ = 0;
  Vec3 r_ = Vec3::Zero();                                  // P in W
  Eigen::Quaterniond q_ = Eigen::Quaterniond::Identity();  // B -> W
  Vec3 v_ = Vec3::Zero(), w_ = Vec3::Zero();               // in B
  std::array<double, 4> qa_{}, ua_{};                      // z_f, phi_f, z_r, phi_r and their rates
  std::array<double, kWheels> spin_{};                     // wheel spin rates
  std::array<double, kWheels> ux_{}, uy_{};                // tyre contact deflections, m
  // derived / cached
  std::array<double, 2> pivot_drop_{};  // d_a: roll centre to axle centre, m
  std::array<double, 4> preload_{};     // per spring station (front left, right, rear left, right), N
  std::array<double, kWheels> fz_static_{};
  Vec3 a_P_ = Vec3::Zero(), alpha_ = Vec3::Zero();
  Controls controls_;
  std::array<WheelOutput, kWheels> wheel_out_{};
};

// Reference tyre characteristic (similarity method): steady forces of one tyre for slips
// (s_x, s_y), load Fz per tyre and a friction scale. Used by the truck and by tests.
struct SteadyTyreForce {
  double Fx = 0, Fy = 0;
  double fx = 0, fy = 0;  // secant slopes F/s (N per unit slip), used by the transient model
};
SteadyTyreForce steady_tyre_force(const TyreParams& t, double s_x, double s_y, double Fz,
                                  double friction_scale = 1.0);
// One step of the first-order contact deflection in one direction (Rill's TMeasy dynamics):
// (f/v_ref + d) udot = -f v_s / v_ref - c u, implicit in u with coefficients frozen; force
// F = c u_new + d udot. f: secant slope of the steady characteristic (N per unit slip), v_s: slip
// velocity (m/s), v_ref = r|omega| + v_N, c, d: contact stiffness and damping.
struct DeflectionStep {
  double u = 0, force = 0;
};
DeflectionStep tyre_deflection_step(double u, double v_s, double f, double v_ref, double c,
                                    double d, double dt);
double peak_friction_x(const TyreParams& t, double Fz);  // mu_x(Fz)
double peak_friction_y(const TyreParams& t, double Fz);
double cornering_stiffness(const TyreParams& t, double Fz);  // N/rad, one tyre
double sliding_friction_x(const TyreParams& t, double Fz);   // F_x / Fz of a locked wheel

// ---- scenarios, maneuvers and results -----------------------------------------------------

enum class CargoKind { None, Rigid };

struct BrakingManeuver {
  double v0_m_s = 20.0;
  double front_brake_torque_Nm = 10000.0;  // per wheel
  double rear_brake_torque_Nm = 5000.0;    // per wheel
  double t_max_s = 15.0;
};
enum class LaneChangeStandard { Iso3888_1, Iso3888_2 };
struct LaneChangeManeuver {
  LaneChangeStandard standard = LaneChangeStandard::Iso3888_1;
  double speed_m_s = 10.0;
  // ISO 3888-1: lane 2's right edge, left of lane 1's right edge. Check the standard's drawing.
  double iso1_offset_m = 3.5;
};
struct CircleManeuver {
  double radius_m = 50.0;
  double speed_m_s = 8.0;
  double t_max_s = 40.0;  // run long enough to be steady; metrics over the last 5 s
};
struct StepSteerManeuver {
  double speed_m_s = 15.0;
  double steer_rad = 0.03;  // road-wheel angle after the step
  double t_step_s = 0.5;
  double t_max_s = 6.0;
};

struct Scenario {
  TruckParams truck;
  CargoKind cargo = CargoKind::Rigid;
  cargo::MassProperties rigid_cargo;  // in T, used when cargo == Rigid
  double dt_s = 1e-3;
  int sample_every = 10;  // time-series decimation (steps)
  bool record = true;     // record time series
};

struct WheelLock {
  bool locked = false;
  double onset_s = -1;  // start of the first lock interval (>= 0.1 s long)
  double locked_s = 0;  // total time locked
};

// `stopped`: the forward speed fell to 0.01 m/s before t_max_s. Only then are
// stopping_distance_m / stopping_time_s set (distance and time from the brake command to the
// stop); otherwise both are -1 (no NaN) and distance_m / time_s say how far and how long the run
// went. distance_m / time_s are always the run's end (equal to the stopping values if stopped).
struct BrakingMetrics {
  double stopping_distance_m = -1, stopping_time_s = -1;
  double distance_m = 0, time_s = 0;
  // ECE R13 mean fully developed deceleration, d_m = (v_b^2 - v_e^2) / (25.92 (s_e - s_b)) in
  // km/h and m, v_b = 0.8 v0, v_e = 0.1 v0, s_b, s_e the distances travelled from the brake
  // command to v_b, v_e (interpolated between steps); 0 if the speed never fell to v_e.
  double mfdd_m_s2 = 0;
  double peak_decel_m_s2 = 0;
  std::array<WheelLock, kWheels> lock{};
  std::array<double, kWheels> min_Fz_N{};
  double peak_pitch_rad = 0;  // largest |pitch| of the sprung body
  bool stopped = false;
};

struct LaneChangeMetrics {
  double peak_roll_rad = 0, peak_lateral_accel_m_s2 = 0;
  double peak_ltr_front = 0, peak_ltr_rear = 0;  // |Fz_L - Fz_R| / (Fz_L + Fz_R)
  std::array<double, kWheels> min_Fz_N{};
  double peak_yaw_rate_rad_s = 0;
  double max_path_deviation_m = 0;  // body outline's centre vs the driver's reference path
  int cones_hit = 0, cones_total = 0;
  bool wheel_lift_off = false;               // some wheel had Fz = 0
  std::array<double, kWheels> lift_off_s{};  // time each wheel spent lifted
  bool rollover = false;
  double rollover_time_s = -1;
  bool completed = false;  // reached the end of the course, its outline's centre inside every lane on the way
};

// Means over the last 5 s of the run. `steady` only when that window was reached without a
// rollover and the truck held the circle: the mean radius (speed / yaw rate) and the mean
// speed within kSteadyTolerance of the maneuver's (a truck that spun out or slid wide has
// means, but they are not the steady state asked for).
struct CircleMetrics {
  static constexpr double kSteadyTolerance = 0.1;
  double speed_m_s = 0, lateral_accel_m_s2 = 0, yaw_rate_rad_s = 0, radius_m = 0;
  double steer_rad = 0;      // mean road-wheel steer angle
  double ackermann_rad = 0;  // wheelbase / actual radius
  bool averaged = false;     // the 5 s window was reached
  bool steady = false;
  bool rollover = false;
};

// The steady yaw rate is the mean over the run's last second; `steady` only when that second
// was reached without a rollover and the yaw rate had settled in it (its range within
// kSteadyTolerance of its mean): rise time and overshoot mean something only then. The peak
// yaw rate and roll are over the whole run, whatever happened.
struct StepSteerMetrics {
  static constexpr double kSteadyTolerance = 0.1;
  double steady_yaw_rate_rad_s = 0, peak_yaw_rate_rad_s = 0;
  double yaw_rate_rise_time_s = 0;  // from the step to 90 % of the steady yaw rate
  double overshoot = 0;             // peak / steady - 1
  double steady_lateral_accel_m_s2 = 0, peak_roll_rad = 0;
  bool steady = false;
  bool rollover = false;
};

// Sampled time series: one named column per quantity, same length.
struct TimeSeries {
  std::vector<std::string> names;
  std::vector<std::vector<double>> columns;
  size_t rows() const { return columns.empty() ? 0 : columns[0].size(); }
  const std::vector<double>& column(const std::string& name) const;
};

struct RunResult {
  std::string maneuver;
  std::string status = "ok";  // "ok", "rollover", "diverged: ..." (no NaN reported)
  double simulated_s = 0;
  long steps = 0;
  BrakingMetrics braking;
  LaneChangeMetrics lane_change;
  CircleMetrics circle;
  StepSteerMetrics step_steer;
  TimeSeries series;
  nlohmann::json metrics_json() const;  // the metrics of this maneuver
};

using Maneuver =
    std::variant<BrakingManeuver, LaneChangeManeuver, CircleManeuver, StepSteerManeuver>;

// A maneuver stepped from outside, for the co-simulation: the session owns the truck, the
// maneuver's controls (brake ramp, driver), the metrics and the time series; the caller owns
// the cargo and hands its wrench in each step. With CargoKind::Rigid the scenario's rigid cargo
// is lumped into the truck (then pass no wrench); for a granular cargo use CargoKind::None and
// give its resting mass properties (in T) as `static_extra` so the truck starts in equilibrium.
class ManeuverSession {
 public:
  ManeuverSession(const Scenario& s, const Maneuver& m,
                  const cargo::MassProperties& static_extra = {});
  ~ManeuverSession();
  ManeuverSession(const ManeuverSession&) = delete;
  ManeuverSession& operator=(const ManeuverSession&) = delete;
  // One fixed step dt (s) with the cargo's wrench on the tank for this step (about O, in T).
  // Returns false once the maneuver has ended (stopped, course done, rolled over, diverged).
  bool step(double dt, const Wrench& cargo_wrench = {});
  // Where a cargo that moves in the tank has its centre of mass now (m, in T): Truck::set_cargo_com.
  void set_cargo_com(const Vec3& com_T);
  bool done() const;
  const Truck& truck() const;
  FrameKinematics tank_kinematics() const { return truck().tank_kinematics(); }
  RunResult result() const;  // metrics and series so far (final once done())

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Standalone: a session stepped at s.dt_s until the maneuver ends.
RunResult run(const Scenario& s, const Maneuver& m);
inline RunResult run(const Scenario& s, const BrakingManeuver& m) {
  return run(s, Maneuver{m});
}
inline RunResult run(const Scenario& s, const LaneChangeManeuver& m) {
  return run(s, Maneuver{m});
}
inline RunResult run(const Scenario& s, const CircleManeuver& m) {
  return run(s, Maneuver{m});
}
inline RunResult run(const Scenario& s, const StepSteerManeuver& m) {
  return run(s, Maneuver{m});
}

// ISO 3888 course: lane sections and cones (world x, y), for the given vehicle width.
struct LaneSection {
  double x_start, x_end, y_right, y_left;
};
struct Course {
  std::vector<LaneSection> lanes;
  std::vector<std::array<double, 2>> cones;
  double x_end = 0;
};
Course iso3888_course(LaneChangeStandard s, double vehicle_width_m, double iso1_offset_m = 3.5);

// ---- the DEM-only scene: the tank follows a prescribed motion, no truck ---------------------

// Piecewise-linear history of the tank origin's acceleration (in T, m/s^2); omega = alpha = 0,
// the tank stays level (gravity (0, 0, -g) in T).
struct PrescribedTankMotion {
  std::vector<double> t_s;
  std::vector<Vec3> accel_m_s2;
  FrameKinematics at(double t) const;
  // A braking pulse: 0 -> decel over ramp_s, held until t_end_s (braking: a_x = -decel).
  static PrescribedTankMotion braking(double decel_m_s2, double ramp_s, double t_end_s);
};
struct PrescribedRunResult {
  TimeSeries series;  // t, kinematics, cargo wrench
  double simulated_s = 0;
};
PrescribedRunResult run_prescribed_tank_motion(const PrescribedTankMotion& motion,
                                               cargo::CargoModel& cargo, double dt_s,
                                               double t_end_s, int sample_every = 10);

}  // namespace silodyn::vehicle
