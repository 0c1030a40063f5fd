// One case: scene in, results record out. Builds only what the scene needs (design.md,
// idea 1) and names it in the record's `components`.
#include <chrono>
#include <deque>
#include <cmath>
#include <optional>

#include "cargo/cargo.hpp"
#include "cosim/cosim.hpp"
#include "study/study.hpp"

namespace silodyn::study {

using nlohmann::json;
using scene::CargoModelKind;
using scene::ManeuverKind;

namespace {

struct Cancelled {};

const std::vector<std::string> kWheelColumns = {"FL", "FR", "RL", "RR"};

// The case's time series, filled row by row through the references add() returns.
class Recorder {
 public:
  io::Series& add(const std::string& group, const std::string& name, const std::string& units,
                  const std::string& description, std::vector<std::string> columns = {}) {
    io::Series s;
    s.group = group;
    s.name = name;
    s.units = units;
    s.description = description;
    s.cols = columns.empty() ? 1 : columns.size();
    s.column_names = std::move(columns);
    series_.push_back(std::move(s));
    return series_.back();
  }
  std::vector<io::Series> take() {
    return {std::make_move_iterator(series_.begin()), std::make_move_iterator(series_.end())};
  }

 private:
  std::deque<io::Series> series_;  // a deque: references from add() stay valid
};

std::string wall_kind_name(dem::WallKind k) {
  switch (k) {
    case dem::WallKind::Plane: return "walls:plane";
    case dem::WallKind::Rectangle: return "walls:rectangle";
    case dem::WallKind::Cylinder: return "walls:cylinder";
    case dem::WallKind::Disc: return "walls:disc";
    case dem::WallKind::Triangle: return "walls:triangle";
  }
  return "walls:other";
}

void add_metric(io::CaseRecord& rec, const std::string& name, double value, const std::string& units,
                const std::string& description) {
  if (std::isfinite(value)) rec.metrics.push_back({name, value, units, description});
}

void maneuver_metrics(const vehicle::RunResult& r, ManeuverKind kind, io::CaseRecord& rec) {
  if (kind == ManeuverKind::Braking) {
    const vehicle::BrakingMetrics& b = r.braking;
    if (b.stopped) {
      add_metric(rec, "stopping_distance", b.stopping_distance_m, "m", "distance from the brake command to standstill");
      add_metric(rec, "stopping_time", b.stopping_time_s, "s", "time from the brake command to standstill");
    }
    add_metric(rec, "distance", b.distance_m, "m", "distance travelled in the run");
    if (b.mfdd_m_s2 > 0) add_metric(rec, "mfdd", b.mfdd_m_s2, "m/s^2", "mean fully developed deceleration (ECE R13)");
    add_metric(rec, "peak_deceleration", b.peak_decel_m_s2, "m/s^2", "largest deceleration of the vehicle's centre of mass");
    for (int axle = 0; axle < 2; ++axle) {
      const auto& l = b.lock[2 * axle];
      const auto& rr = b.lock[2 * axle + 1];
      const std::string a = axle == 0 ? "front" : "rear";
      const bool locked = l.locked || rr.locked;
      add_metric(rec, a + "_axle_locked", locked ? 1.0 : 0.0, "1", "1 if a " + a + " wheel locked for at least 0.1 s");
      if (locked) {
        double onset = 1e300;
        if (l.locked) onset = std::min(onset, l.onset_s);
        if (rr.locked) onset = std::min(onset, rr.onset_s);
        add_metric(rec, a + "_lock_onset", onset, "s", "start of the first " + a + " wheel lock");
      }
      add_metric(rec, "min_" + a + "_normal_load", std::min(b.min_Fz_N[2 * axle], b.min_Fz_N[2 * axle + 1]), "N",
                 "smallest normal load of a " + a + " wheel");
    }
    add_metric(rec, "peak_pitch_angle", b.peak_pitch_rad, "rad", "largest |pitch| of the sprung body");
  } else if (kind == ManeuverKind::LaneChange) {
    const vehicle::LaneChangeMetrics& l = r.lane_change;
    add_metric(rec, "peak_roll_angle", l.peak_roll_rad, "rad", "largest |roll| of the sprung body");
    add_metric(rec, "peak_load_transfer_ratio", std::max(l.peak_ltr_front, l.peak_ltr_rear), "1",
               "largest |Fz_L - Fz_R| / (Fz_L + Fz_R) of either axle");
    add_metric(rec, "peak_ltr_front", l.peak_ltr_front, "1", "front axle load transfer ratio, peak");
    add_metric(rec, "peak_ltr_rear", l.peak_ltr_rear, "1", "rear axle load transfer ratio, peak");
    add_metric(rec, "peak_lateral_acceleration", l.peak_lateral_accel_m_s2, "m/s^2", "largest |lateral acceleration|");
    double fz_min = 1e300;
    for (double f : l.min_Fz_N) fz_min = std::min(fz_min, f);
    add_metric(rec, "min_normal_load", fz_min, "N", "smallest normal load of any wheel");
    add_metric(rec, "max_path_deviation", l.max_path_deviation_m, "m",
               "largest lateral distance of the driver's reference point from the course's path, from the first lane to the end");
    add_metric(rec, "cones_hit", l.cones_hit, "1", "cones the vehicle outline touched");
    add_metric(rec, "completed", l.completed ? 1 : 0, "1", "1 if the course was completed");
    add_metric(rec, "rollover", l.rollover ? 1 : 0, "1", "1 if the vehicle rolled over");
    add_metric(rec, "wheel_lift_off", l.wheel_lift_off ? 1 : 0, "1", "1 if a wheel lifted off");
  } else if (kind == ManeuverKind::SteadyCircle) {
    const vehicle::CircleMetrics& c = r.circle;
    if (c.averaged) {
      add_metric(rec, "speed", c.speed_m_s, "m/s", "mean forward speed over the last 5 s");
      add_metric(rec, "radius", c.radius_m, "m", "mean radius over the last 5 s (speed / yaw rate)");
    }
    add_metric(rec, "steady", c.steady ? 1 : 0, "1",
               "1 if the truck held the circle: radius and speed over the last 5 s within 10 % of the maneuver's, no rollover");
    add_metric(rec, "rollover", c.rollover ? 1 : 0, "1", "1 if the vehicle rolled over");
    if (c.steady) {
      add_metric(rec, "lateral_acceleration", c.lateral_accel_m_s2, "m/s^2", "steady lateral acceleration");
      add_metric(rec, "yaw_rate", c.yaw_rate_rad_s, "rad/s", "steady yaw rate");
      add_metric(rec, "steer_angle", c.steer_rad, "rad", "mean road-wheel steer angle");
    }
  } else if (kind == ManeuverKind::StepSteer) {
    const vehicle::StepSteerMetrics& st = r.step_steer;
    add_metric(rec, "peak_yaw_rate", st.peak_yaw_rate_rad_s, "rad/s", "yaw rate of largest magnitude, with its sign");
    add_metric(rec, "peak_roll_angle", st.peak_roll_rad, "rad", "largest |roll| of the sprung body");
    add_metric(rec, "steady", st.steady ? 1 : 0, "1",
               "1 if the yaw rate settled: the last second reached without a rollover, its range within 10 % of its mean");
    add_metric(rec, "rollover", st.rollover ? 1 : 0, "1", "1 if the vehicle rolled over");
    if (st.steady) {
      add_metric(rec, "steady_yaw_rate", st.steady_yaw_rate_rad_s, "rad/s", "mean yaw rate over the last second");
      add_metric(rec, "yaw_rate_rise_time", st.yaw_rate_rise_time_s, "s", "step to 90 % of the steady yaw rate");
      add_metric(rec, "yaw_rate_overshoot", st.overshoot, "1", "peak / steady - 1");
    }
  }
}

}  // namespace

std::vector<std::string> metric_names(const scene::Scene& s) {
  std::vector<std::string> m;
  switch (s.maneuver.kind) {
    case ManeuverKind::Braking:
      m = {"stopping_distance", "stopping_time", "distance", "mfdd", "peak_deceleration", "front_axle_locked",
           "front_lock_onset", "min_front_normal_load", "rear_axle_locked", "rear_lock_onset", "min_rear_normal_load",
           "peak_pitch_angle"};
      break;
    case ManeuverKind::LaneChange:
      m = {"peak_roll_angle", "peak_load_transfer_ratio", "peak_ltr_front", "peak_ltr_rear", "peak_lateral_acceleration",
           "min_normal_load", "max_path_deviation", "cones_hit", "completed", "rollover", "wheel_lift_off"};
      break;
    case ManeuverKind::SteadyCircle:
      m = {"lateral_acceleration", "yaw_rate", "steer_angle", "speed", "radius", "steady", "rollover"};
      break;
    case ManeuverKind::StepSteer:
      m = {"steady_yaw_rate", "peak_yaw_rate", "yaw_rate_rise_time", "yaw_rate_overshoot", "peak_roll_angle", "steady",
           "rollover"};
      break;
    case ManeuverKind::TankDeceleration: break;
  }
  if (s.granular()) {
    for (const char* g : {"cargo_cog_x_shift", "cargo_cog_y_shift", "max_overlap_fraction", "cargo_energy_damping",
                          "cargo_energy_friction", "cargo_energy_frame_work", "cargo_energy_residual",
                          "cargo_energy_residual_relative"})
      m.push_back(g);
    if (s.maneuver.has_truck()) m.push_back("coupling_energy_residual");
  }
  return m;
}

namespace {

// The granular part of a case: the DEM system on the cached bed, its records and metrics.
struct Granular {
  std::unique_ptr<cargo::GranularCargo> cargo;
  Vec3 cog0 = Vec3::Zero(), max_shift = Vec3::Zero();
  double max_overlap_fraction = 0;
  double max_energy_residual = 0;  // J, largest |residual| of the cargo's energy balance
  std::vector<io::Snapshot> snapshots;
  Vec3 origin = Vec3::Zero();

  void track() {
    const Vec3 d = cargo->cog() - cog0;
    for (int k = 0; k < 3; ++k)
      if (std::abs(d[k]) > std::abs(max_shift[k])) max_shift[k] = d[k];
    max_overlap_fraction = std::max(max_overlap_fraction, cargo->last_output().max_overlap_fraction);
    max_energy_residual = std::max(max_energy_residual, std::abs(cargo->last_output().energy.residual));
  }
  void snapshot(double t) {
    const dem::Bed b = cargo->system().bed();
    io::Snapshot s;
    s.time_s = t;
    for (size_t i = 0; i < b.size(); ++i) {
      s.position.insert(s.position.end(), {float(b.x[i] - origin.x()), float(b.y[i] - origin.y()), float(b.z[i] - origin.z())});
      s.velocity.insert(s.velocity.end(), {float(b.vx[i]), float(b.vy[i]), float(b.vz[i])});
      s.radius.push_back(float(b.radius[i]));
    }
    snapshots.push_back(std::move(s));
  }
  void metrics(io::CaseRecord& rec) const {
    add_metric(rec, "cargo_cog_x_shift", max_shift.x(), "m", "largest |x shift| of the cargo centre of mass from the start (signed)");
    add_metric(rec, "cargo_cog_y_shift", max_shift.y(), "m", "largest |y shift| of the cargo centre of mass from the start (signed)");
    add_metric(rec, "max_overlap_fraction", max_overlap_fraction, "1", "largest contact overlap / smaller radius");
    // The energy balance (dem::EnergyLedger, tank frame, from the maneuver's start).
    const dem::EnergyLedger& e = cargo->last_output().energy;
    add_metric(rec, "cargo_energy_damping", e.damping, "J", "energy the contact dashpots took from the cargo");
    add_metric(rec, "cargo_energy_friction", e.friction, "J", "energy Coulomb sliding and rolling resistance took from the cargo");
    add_metric(rec, "cargo_energy_frame_work", e.frame_work, "J", "work of the tank's motion on the cargo (inertial forces, tank frame)");
    add_metric(rec, "cargo_energy_residual", max_energy_residual, "J", "largest |residual| of the cargo's energy balance");
    const double lost = e.damping + e.friction;
    if (lost > 0)
      add_metric(rec, "cargo_energy_residual_relative", max_energy_residual / lost, "1",
                 "largest |residual| of the energy balance / the energy dissipated");
  }
};

long steps_per(double interval, double h) { return std::max(1L, std::lround(interval / h)); }

// A DEM stop or a fill / settle failure said in the study's terms: the phase, what was found
// (the engine's own measurement, unchanged) and what to change in the study file (the engine's
// own advice names API knobs such as guards.max_overlap_fraction that a study cannot set).
enum class Phase { Bed, Maneuver };

Error in_scene_terms(const Error& e, const scene::Scene& s, Phase phase, size_t particles) {
  const scene::MaterialSpec& m = s.cargo.material;
  const bool hertz = m.law.model == dem::NormalModel::Hertz;
  const std::string stiffer = hertz ? "raise cargo.material.youngs_modulus_Pa (now " + format_number(m.law.youngs_modulus, 4) + " Pa)"
                                    : "raise cargo.material.k_n_N_m (now " + format_number(m.law.k_n, 4) + " N/m)";
  const double dt = scene::dem_dt(s);
  const std::string step = "solver.dem_dt_s (now " + format_number(dt, 4) + " s" + (s.solver.dem_dt_auto ? ", auto" : "") + ")";
  const std::string bed = "settling the bed (" + std::to_string(particles) + " particles, tank " +
                          scene::build_tank(s.tank).name + ")";
  const auto* stop = dynamic_cast<const dem::SimulationStopped*>(&e);
  const std::string where = (phase == Phase::Bed ? bed : std::string("maneuver")) + ": " + e.where();
  if (stop && stop->guard() == dem::SimulationStopped::Guard::Overlap) {
    std::string fix = "a contact stiff enough for the load: " + stiffer +
                      (hertz ? "" : " (overlap = load / k_n under a resting load, v sqrt(m / k_n) in an impact at speed v)");
    if (phase == Phase::Bed) {
      const double drag = s.solver.settle.drag_rate;
      fix += "; or let the particles land more gently while settling: raise solver.settle.drag_rate_1_s (now " +
             format_number(drag, 4) + " 1/s" +
             (drag > 0 ? ": they fall at up to g / drag_rate = " + format_number(kStandardGravity / drag, 3) + " m/s)"
                       : ": no drag, they land at free-fall speed)");
    }
    return Error(where, e.problem(), fix);
  }
  if (stop)  // non-finite state, energy growth or a contact force beyond range: the step
    return Error(where, e.problem(),
                 "a stable step: lower " + step + "; \"auto\" takes half the stability limit of the contact law");
  if (e.where() == "fill") {
    const double fraction = s.cargo.particle_volume_m3() / scene::build_tank(s.tank).interior_volume;
    return Error("filling the tank (" + scene::build_tank(s.tank).name + "): fill", e.problem(),
                 "less cargo (cargo.mass_kg or cargo.particles), a larger tank or larger particles "
                 "(cargo.material.radius_m): random insertion places particles up to about 35 % of the "
                 "tank's volume (this cargo: " + format_number(100 * fraction, 3) + " %)");
  }
  if (e.where() == "settle") {
    const dem::SettleSpec& st = s.solver.settle;
    return Error(bed + ": settle", e.problem(),
                 "a bed at rest within solver.settle.max_time_s (now " + format_number(st.max_time_s, 4) +
                     " s): raise it, or raise solver.settle.ke_per_weight (now " + format_number(st.ke_per_weight, 3) +
                     ") or solver.settle.drag_rate_1_s (now " + format_number(st.drag_rate, 4) +
                     " 1/s); frictionless (mu = 0) and undamped beds keep creeping longest");
  }
  return e;
}

// The series every granular or rigid cargo records (cog and wrench), and the granular extras.
struct CargoSeries {
  io::Series* cog = nullptr;
  io::Series* wrench = nullptr;
  io::Series* ke = nullptr;
  io::Series* contacts = nullptr;
  io::Series* energy = nullptr;
  CargoSeries(Recorder& out, bool any_cargo, bool granular) {
    if (any_cargo) {
      cog = &out.add("cargo", "cog", "m", "cargo centre of mass, tank frame", {"x", "y", "z"});
      wrench = &out.add("cargo", "wrench", "N, N m", "cargo on the tank about the tank origin",
                        {"Fx", "Fy", "Fz", "Mx", "My", "Mz"});
    }
    if (granular) {
      ke = &out.add("cargo", "kinetic_energy", "J", "cargo kinetic energy relative to the tank");
      contacts = &out.add("cargo", "contacts", "1", "particle-particle and particle-wall contacts");
      energy = &out.add("cargo", "energy", "J",
                        "energy balance in the tank frame since the start: kinetic + elastic + potential "
                        "(= -work of gravity) - frame_work + damping + friction = start + residual",
                        {"kinetic", "elastic", "potential", "frame_work", "damping", "friction", "residual"});
    }
  }
  void record(const Vec3& cg, const Wrench& w, const dem::StepOutput* o) {
    if (cog) {
      cog->values.insert(cog->values.end(), {cg.x(), cg.y(), cg.z()});
      wrench->values.insert(wrench->values.end(), {w.force.x(), w.force.y(), w.force.z(), w.torque.x(),
                                                  w.torque.y(), w.torque.z()});
    }
    if (ke && o) {
      ke->values.push_back(o->kinetic_energy);
      contacts->values.push_back(double(o->pair_contacts + o->wall_contacts));
      const dem::EnergyLedger& e = o->energy;
      energy->values.insert(energy->values.end(), {e.kinetic, e.elastic, -e.gravity_work, e.frame_work, e.damping,
                                                   e.friction, e.residual});
    }
  }
};

// The vehicle and wheel series of schemas/results.md.
struct TruckSeries {
  io::Series &pos, &speed, &acc, &att, &yaw_rate, &steer, &fz, &fx, &fy, &omega, &slip, &brake;
  explicit TruckSeries(Recorder& out)
      : pos(out.add("vehicle", "position", "m", "x, y of the chassis reference point, world", {"x", "y"})),
        speed(out.add("vehicle", "speed", "m/s", "forward speed in the road plane")),
        acc(out.add("vehicle", "acceleration", "m/s^2", "longitudinal, lateral acceleration of the centre of mass",
                    {"longitudinal", "lateral"})),
        att(out.add("vehicle", "attitude", "rad", "roll, pitch, yaw (ISO 8855 z-y-x)", {"roll", "pitch", "yaw"})),
        yaw_rate(out.add("vehicle", "yaw_rate", "rad/s", "yaw rate of the sprung body")),
        steer(out.add("vehicle", "steer", "rad", "road-wheel steer angle")),
        fz(out.add("wheels", "Fz", "N", "normal load", kWheelColumns)),
        fx(out.add("wheels", "Fx", "N", "longitudinal tyre force", kWheelColumns)),
        fy(out.add("wheels", "Fy", "N", "lateral tyre force", kWheelColumns)),
        omega(out.add("wheels", "omega", "rad/s", "wheel spin rate", kWheelColumns)),
        slip(out.add("wheels", "slip_x", "1", "longitudinal slip", kWheelColumns)),
        brake(out.add("wheels", "brake_torque", "N m", "torque transmitted by the brake", kWheelColumns)) {}
  void record(const vehicle::Truck& tr) {
    const Vec3 p = tr.position_W(), a = tr.attitude();
    pos.values.insert(pos.values.end(), {p.x(), p.y()});
    speed.values.push_back(tr.forward_speed());
    acc.values.insert(acc.values.end(), {tr.longitudinal_accel(), tr.lateral_accel()});
    att.values.insert(att.values.end(), {a.x(), a.y(), a.z()});
    yaw_rate.values.push_back(tr.omega_B().z());
    steer.values.push_back(tr.steer());
    for (int k = 0; k < vehicle::kWheels; ++k) {
      const auto& wo = tr.wheels()[k];
      fz.values.push_back(wo.Fz);
      fx.values.push_back(wo.Fx);
      fy.values.push_back(wo.Fy);
      omega.values.push_back(wo.omega);
      slip.values.push_back(wo.slip_x);
      brake.values.push_back(wo.brake_torque);
    }
  }
};

}  // namespace

std::vector<io::Series> series_layout(const scene::Scene& s) {
  Recorder out;  // as the runners below lay them out (run_tank_deceleration, run_truck_maneuver)
  if (s.maneuver.has_truck()) {
    TruckSeries truck(out);
    CargoSeries cargo(out, s.cargo.model != CargoModelKind::None, s.granular());
  } else {
    CargoSeries cargo(out, true, true);
  }
  return out.take();
}

namespace {

// What the builder made for a case: only the parts its scene needs.
struct Parts {
  std::optional<dem::Tank> tank;
  dem::DemSettings settings;
  Granular g;                  // g.cargo set for granular cargo
  cargo::MassProperties rigid;  // rigid cargo's mass properties (in T)
  json components = json::array();
};

Parts build_parts(const scene::Scene& s, const CaseContext& ctx, io::CaseRecord& rec) {
  Parts p;
  const dem::ContactLaw& law = s.cargo.material.law;
  p.settings.dt = scene::dem_dt(s);
  p.settings.skin_fraction = s.solver.skin_fraction;
  p.settings.contact_precision = s.solver.contact_precision;
  std::optional<dem::Bed> bed;
  if (s.needs_dem()) {
    p.tank = scene::build_tank(s.tank);
    std::vector<std::string> kinds;
    for (const auto& e : p.tank->elements) {
      const std::string k = wall_kind_name(e.kind);
      if (std::find(kinds.begin(), kinds.end(), k) == kinds.end()) kinds.push_back(k);
    }
    for (const auto& k : kinds) p.components.push_back(k);
    if (s.solver.dem_dt_auto) p.components.push_back("dem:auto_dt=" + format_number(p.settings.dt, 4));
    std::string source;
    BedCache local;
    dem::SettleSpec settle = s.solver.settle;
    settle.poll = [&ctx](double settled_s) {  // a cancel reaches a case that is still settling its bed
      if (ctx.cancel && ctx.cancel->load(std::memory_order_relaxed)) throw Cancelled{};
      if (ctx.on_settle) ctx.on_settle(settled_s);
    };
    try {
      bed = (ctx.beds ? *ctx.beds : local).get(*p.tank, scene::fill_spec(s.cargo), law, settle, p.settings, source);
    } catch (const Error& e) {
      throw in_scene_terms(e, s, Phase::Bed, size_t(std::llround(s.cargo.particle_count_estimate())));
    }
    // Where the bed came from (memory, disk, settled now) depends on the run, not on the case:
    // it is not a component (shards must merge into the single run's file).
    p.components.push_back("bed:settled");
  }
  if (s.cargo.model == CargoModelKind::Granular) {
    p.g.origin = scene::tank_origin_in_dem(*p.tank);
    p.g.cargo = std::make_unique<cargo::GranularCargo>(std::make_unique<dem::DemSystem>(*p.tank, law, p.settings, *bed),
                                                       p.g.origin, s.solver.coupling.inertia_split);
    rec.particles = p.g.cargo->system().size();
    p.g.cog0 = p.g.cargo->at_rest().com_m;
    p.components.push_back("cargo:granular");
    p.components.push_back(law.model == dem::NormalModel::Hertz ? "dem:hertz" : "dem:linear");
    if (law.tangential()) p.components.push_back("dem:tangential_history");
    if (law.rolling()) p.components.push_back("dem:rolling_resistance");
    if (s.outputs.snapshots_interval_s > 0) p.components.push_back("snapshots");
  } else if (s.cargo.model == CargoModelKind::Rigid && s.cargo.rigid_from_settled_bed) {
    const dem::MassProperties m = dem::DemSystem(*p.tank, law, p.settings, *bed).mass_properties();
    p.rigid = {m.mass, m.cog - scene::tank_origin_in_dem(*p.tank), m.inertia_cog};
    p.components.push_back("cargo:rigid(settled_bed)");
  } else if (s.cargo.model == CargoModelKind::Rigid) {
    const dem::Tank t = scene::build_tank(s.tank);
    p.rigid = cargo::uniform_fill_load(t, s.cargo.load_mass_kg(), s.cargo.bulk_density_kg_m3(), scene::tank_origin_in_dem(t));
    p.components.push_back("cargo:rigid(uniform_fill)");
  } else {
    p.components.push_back("cargo:none");
  }
  return p;
}

// The running state shared by both kinds of maneuver.
struct RunState {
  const CaseContext& ctx;
  Recorder out;
  std::vector<double> time;
  double simulated = 0;  // maneuver time reached, also when the case fails
  double dem_run_s = 0;  // wall time of the maneuver loop
  void check_cancel() const {
    if (ctx.cancel && ctx.cancel->load(std::memory_order_relaxed)) throw Cancelled{};
  }
};

// No truck: the tank follows a prescribed braking deceleration (DEM benchmarks).
void run_tank_deceleration(const scene::Scene& s, Parts& p, RunState& run) {
  p.components.push_back("maneuver:tank_deceleration");
  Granular& g = p.g;
  const auto& td = s.maneuver.tank_deceleration;
  const auto motion = vehicle::PrescribedTankMotion::braking(td.deceleration_g * kStandardGravity, td.ramp_s, td.duration_s);
  const double h = p.settings.dt;
  const long steps = std::lround(td.duration_s / h), every = steps_per(s.outputs.interval_s, h);
  const long snap_every = s.outputs.snapshots_interval_s > 0 ? steps_per(s.outputs.snapshots_interval_s, h) : 0;
  CargoSeries cargo_out(run.out, true, true);
  if (snap_every) g.snapshot(0.0);
  const auto t_run = std::chrono::steady_clock::now();
  for (long n = 0; n < steps; ++n) {
    run.check_cancel();
    const double t = (n + 1) * h;  // the state after this step
    const FrameKinematics k = motion.at(n * h);
    const Wrench w = g.cargo->advance(k, k, h, true).total;
    run.simulated = t;
    g.track();
    if ((n + 1) % every == 0 || n + 1 == steps) {
      run.time.push_back(t);
      cargo_out.record(g.cargo->cog(), w, &g.cargo->last_output());
    }
    if (snap_every && (n + 1) % snap_every == 0) g.snapshot(t);
    if (run.ctx.on_progress && n % std::max(1L, steps / 100) == 0) run.ctx.on_progress(t);
  }
  run.dem_run_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_run).count();
}

// A truck maneuver, with the cargo lumped (rigid), absent, or coupled (granular).
void run_truck_maneuver(const scene::Scene& s, const std::string& name, Parts& p, RunState& run,
                        io::CaseRecord& rec) {
  Granular& g = p.g;
  vehicle::Scenario sc;
  sc.truck = s.truck;
  sc.record = false;
  sc.cargo = s.cargo.model == CargoModelKind::Rigid ? vehicle::CargoKind::Rigid : vehicle::CargoKind::None;
  sc.rigid_cargo = p.rigid;
  cargo::MassProperties static_extra;
  cosim::CouplingSettings coupling = s.solver.coupling;
  coupling.macro_steps = s.solver.macro_steps;
  if (g.cargo) {
    const cosim::SessionCargo sc_cargo = cosim::session_cargo(*g.cargo);
    sc.cargo = sc_cargo.kind;
    sc.rigid_cargo = sc_cargo.lumped;
    static_extra = sc_cargo.static_extra;
  }
  const double h = g.cargo ? coupling.macro_steps * p.settings.dt : s.solver.truck_dt_s;
  sc.dt_s = h;
  p.components.push_back("truck");
  const char* mname[] = {"maneuver:braking", "maneuver:lane_change", "maneuver:steady_circle",
                         "maneuver:step_steer", "maneuver:tank_deceleration"};
  p.components.push_back(mname[int(s.maneuver.kind)]);
  if (g.cargo)
    p.components.push_back("coupling:" + cosim::scheme_name(coupling.scheme) + ",macro_steps=" +
                           std::to_string(coupling.macro_steps) + ",input=" + cosim::input_name(coupling.input) +
                           ",wrench=" + cosim::wrench_name(coupling.wrench) +
                           (coupling.inertia_split ? ",inertia_split" : ""));
  vehicle::ManeuverSession session(sc, s.maneuver.vehicle_maneuver(), static_extra);
  std::optional<cosim::Coupler> coupler;
  if (g.cargo) {
    const double v0 = std::max(1.0, s.maneuver.initial_speed_m_s());
    const double energy_scale = g.cargo->at_rest().mass_kg *
                                (0.5 * v0 * v0 + kStandardGravity * (p.tank->hi.z() - p.tank->lo.z()));
    coupler.emplace(session, *g.cargo, coupling, energy_scale);
  }
  const long every = steps_per(s.outputs.interval_s, h);
  const long snap_every = s.outputs.snapshots_interval_s > 0 && g.cargo ? steps_per(s.outputs.snapshots_interval_s, h) : 0;
  const long progress_every = std::max(1L, std::lround(s.maneuver.max_time_s() / h / 100));
  TruckSeries truck_out(run.out);
  CargoSeries cargo_out(run.out, s.cargo.model != CargoModelKind::None, bool(g.cargo));
  Wrench w;  // the cargo's whole wrench on the tank over the last step, for output
  const auto record = [&](double t) {
    const vehicle::Truck& tr = session.truck();
    run.time.push_back(t);
    truck_out.record(tr);
    if (g.cargo)
      cargo_out.record(g.cargo->cog(), w, &g.cargo->last_output());
    else
      cargo_out.record(p.rigid.com_m, cargo::RigidCargo::inertial_wrench(p.rigid, tr.tank_kinematics()), nullptr);
  };
  if (snap_every) g.snapshot(0.0);
  const auto t_run = std::chrono::steady_clock::now();
  long n = 0;
  bool recorded_last = false;
  while (!session.done()) {
    run.check_cancel();
    bool more;
    if (coupler) {
      more = coupler->step();
      w = coupler->cargo_wrench();
      g.track();
    } else {
      more = session.step(h, w);
    }
    ++n;
    run.simulated = n * h;
    recorded_last = n % every == 0;
    if (recorded_last) record(n * h);
    if (snap_every && n % snap_every == 0) g.snapshot(n * h);
    if (run.ctx.on_progress && n % progress_every == 0) run.ctx.on_progress(n * h);
    if (!more) break;
  }
  if (!recorded_last && n > 0) record(n * h);
  run.dem_run_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_run).count();
  const vehicle::RunResult res = session.result();
  if (res.status.rfind("diverged", 0) == 0) throw Error("case " + name, res.status, "a stable run");
  maneuver_metrics(res, s.maneuver.kind, rec);
  if (coupler)
    add_metric(rec, "coupling_energy_residual", coupler->interface_energy_residual(), "J",
               "work the truck received minus work the cargo gave through the coupling");
}

// Series recorded up to a failure stay, trimmed to whole rows of the time axis; a run that went
// non-finite keeps only its rows before that (no NaN reaches a file).
void trim_series(io::CaseRecord& rec) {
  for (auto& sr : rec.series) sr.values.resize(std::min(sr.values.size(), rec.time.size() * sr.cols));
  for (auto& sr : rec.series)
    if (sr.values.size() < rec.time.size() * sr.cols) rec.time.resize(sr.values.size() / sr.cols);
  size_t finite_rows = rec.time.size();
  for (const auto& sr : rec.series)
    for (size_t i = 0; i < finite_rows * sr.cols; ++i)
      if (!std::isfinite(sr.values[i])) {
        finite_rows = i / sr.cols;
        break;
      }
  rec.time.resize(finite_rows);
  for (auto& sr : rec.series) sr.values.resize(rec.time.size() * sr.cols);
}

}  // namespace

io::CaseRecord run_case(const Case& c, const CaseContext& ctx) {
  const auto t_start = std::chrono::steady_clock::now();
  io::CaseRecord rec;
  rec.name = c.name;
  rec.index = c.index;
  rec.parameters = c.parameters.dump();
  rec.scene = c.scene_json.dump();
  if (c.refused()) {  // "invalid_cases": "record": the scene was refused, nothing is built
    rec.status = "refused";
    rec.error = c.refusal();
    rec.components = "[]";
    return rec;
  }
  RunState run{ctx, {}, {}, 0.0, 0.0};
  json components = json::array();
  uint64_t particle_steps = 0;
  try {
    Parts parts = build_parts(c.scene, ctx, rec);
    try {
      if (c.scene.maneuver.has_truck())
        run_truck_maneuver(c.scene, c.name, parts, run, rec);
      else
        run_tank_deceleration(c.scene, parts, run);
    } catch (const dem::SimulationStopped& e) {  // (the snapshots up to the stop show why)
      components = parts.components;
      rec.snapshots = std::move(parts.g.snapshots);
      throw in_scene_terms(e, c.scene, Phase::Maneuver, rec.particles);
    } catch (...) {  // failed or cancelled: the snapshots taken are kept, as the series are
      components = parts.components;
      rec.snapshots = std::move(parts.g.snapshots);
      throw;
    }
    components = parts.components;
    if (parts.g.cargo) {
      parts.g.metrics(rec);
      particle_steps = parts.g.cargo->particle_steps();
      rec.snapshots = std::move(parts.g.snapshots);
    }
    rec.status = "ok";
  } catch (const Cancelled&) {
    rec.status = "cancelled";
    rec.error = "cancelled by the user";
    rec.metrics.clear();
  } catch (const std::exception& e) {
    rec.status = "failed";
    rec.error = e.what();
    rec.metrics.clear();
  }
  rec.time = std::move(run.time);
  rec.series = run.out.take();
  trim_series(rec);
  rec.components = components.dump();
  rec.simulated_time_s = run.simulated;
  rec.particle_steps_per_s = run.dem_run_s > 0 ? double(particle_steps) / run.dem_run_s : 0.0;
  rec.maneuver_wall_time_s = run.dem_run_s;
  rec.wall_time_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
  return rec;
}

}  // namespace silodyn::study
