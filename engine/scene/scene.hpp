// silodyn scene: one case's description as plain structs, read from and written to JSON, and
// the builder pieces that turn it into engine objects.
//
// A Scene is validated and immutable once read (schemas/study.md documents every key, its
// default and unit; schemas/study.schema.json is the same as JSON Schema). Reading never
// throws on bad input: every problem goes into a list (JSON pointer, what was found, what is
// allowed), so a user sees all of them at once. check_scene() adds the checks that need the
// built objects (particles fit the tank, DEM step against the stability limit, truck step).
#pragma once

#include <cstdint>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "cosim/cosim.hpp"
#include "dem/dem.hpp"
#include "vehicle/vehicle.hpp"

namespace silodyn::scene {

// One input problem: where (JSON pointer), what was found, what is allowed.
struct Problem {
  std::string pointer;
  std::string found;
  std::string allowed;
  std::string message() const;  // "<pointer>: found <found> (allowed: <allowed>)"
};

// Thrown where input must be refused as a whole (study files, HTTP bodies): carries every
// problem; what() lists them one per line.
class InvalidInput : public Error {
 public:
  InvalidInput(const std::string& source, std::vector<Problem> problems);
  const std::vector<Problem>& problems() const { return problems_; }

 private:
  std::vector<Problem> problems_;
};

// The most particles a case may have, given as cargo.particles or following from mass_kg.
inline constexpr double kMaxParticles = 2e7;

struct TankSpec {
  std::string preset = "box-1";  // "box-1" | "box-2" | "cylinder-3" | "" (own shape)
  std::string shape;             // "box" | "cylinder" | "mesh" when preset is ""
  double length_m = 3.0, width_m = 2.0, height_m = 1.5, radius_m = 0.977;
  int compartments = 1;
  double baffle_height_fraction = 1.0;
  std::string stl_file;  // resolved path
  double stl_scale = 1.0;
  // Compartments the tank has (presets: box-1 1, box-2 2, cylinder-3 3; a mesh 1: its walls
  // are what it is).
  int compartment_count() const;
};

enum class CargoModelKind { Granular, Rigid, None };

struct MaterialSpec {
  double radius_m = 0.0448, radius_spread = 0.0, density_kg_m3 = 2500.0;
  dem::ContactLaw law;  // paper's Table 2 by default
};

struct CargoSpec {
  CargoModelKind model = CargoModelKind::Granular;
  double mass_kg = 4700.0;
  uint32_t particles = 0;  // > 0: fill to this count instead of mass_kg
  uint64_t seed = 1;
  bool rigid_from_settled_bed = true;  // "settled_bed" | "uniform_fill"
  MaterialSpec material;
  // Solid volume of the particles (m^3) and their number: exact for a count, estimated from
  // the mean particle volume (uniform radius spread) for a target mass.
  double particle_volume_m3() const;
  double particle_count_estimate() const;
  // Rigid "uniform_fill": the load's mass (mass_kg, or the particles' for a count) and its bulk
  // density, the material's at a random dense packing (solid fraction 0.6, as the paper's
  // settled bed: 1500 kg/m^3 for its 2500 kg/m^3 spheres).
  double load_mass_kg() const;
  double bulk_density_kg_m3() const { return 0.6 * material.density_kg_m3; }
};

enum class ManeuverKind { Braking, LaneChange, SteadyCircle, StepSteer, TankDeceleration };

struct TankDecelerationSpec {
  double deceleration_g = 0.45, ramp_s = 0.0, duration_s = 2.0;
};

struct ManeuverSpec {
  ManeuverKind kind = ManeuverKind::Braking;
  vehicle::BrakingManeuver braking;
  vehicle::LaneChangeManeuver lane_change{vehicle::LaneChangeStandard::Iso3888_1, 20.0, 3.5};
  vehicle::CircleManeuver circle;
  vehicle::StepSteerManeuver step_steer;
  TankDecelerationSpec tank_deceleration;
  bool has_truck() const { return kind != ManeuverKind::TankDeceleration; }
  vehicle::Maneuver vehicle_maneuver() const;  // for the truck maneuvers
  double max_time_s() const;                   // upper bound of the simulated time
  double initial_speed_m_s() const;            // the truck's speed at t = 0 (0: no truck)
};

struct SolverSpec {
  double dem_dt_s = 1e-4;
  bool dem_dt_auto = false;  // dt chosen at build time: dem::auto_dt of the stability limit
  double truck_dt_s = 1e-3;
  int macro_steps = 1;
  cosim::CouplingSettings coupling;  // macro_steps is copied in by the builder
  double skin_fraction = 0.25;
  // the pair contacts' arithmetic in the maneuver (dem::ContactPrecision; settling is double)
  dem::ContactPrecision contact_precision = dem::ContactPrecision::Double;
  // The scene file left it to "auto" (its default): read_scene set contact_precision to
  // dem::auto_precision of the cargo's law. scene_to_json writes the resolved value (what runs);
  // a study's definition keeps "auto" (a sweep may change the law).
  bool contact_precision_auto = false;
  dem::SettleSpec settle;
};

struct OutputSpec {
  double interval_s = 1e-3;
  double snapshots_interval_s = 0.0;
};

struct Scene {
  // The vehicle as read: the object written inline, or the content of the file a name or path
  // named (so a recorded scene says which truck ran, whatever files lie where it is read again).
  nlohmann::json vehicle_ref = "paper_truck";
  vehicle::TruckParams truck;                  // the vehicle it names, read
  TankSpec tank;
  CargoSpec cargo;
  ManeuverSpec maneuver;
  SolverSpec solver;
  OutputSpec outputs;

  bool needs_dem() const;  // granular cargo, or rigid cargo from the settled bed
  bool granular() const { return cargo.model == CargoModelKind::Granular; }
};

// Where relative paths in a scene (vehicle files, STL files) are looked up.
struct ReadContext {
  std::string base_dir;  // the study file's directory ("" = current directory)
  // Extra directories searched for a vehicle given by name (`"paper_truck"`), after
  // <base_dir>/vehicles and the built-in studies/vehicles of this build.
  std::vector<std::string> vehicle_dirs;
  // false for studies submitted over HTTP: a scene may not name files on the server (vehicle
  // file paths, STL meshes); vehicles by name come from the built-in directories only.
  bool files_allowed = true;
};

// The file of a vehicle given by name ("paper_truck": <name>.json in <base_dir>/vehicles, the
// base directory, ctx.vehicle_dirs, this build's studies/vehicles, the installed share
// directory) or by path (one with a "/" or ending in .json, relative to base_dir). Throws Error
// (the directories searched) for a name that is in none of them.
std::string vehicle_file(const std::string& name_or_path, const ReadContext& ctx);

// A study or plan file read as JSON, with the ReadContext its relative paths resolve in (its
// own directory). A file that cannot be read or is not JSON is an InvalidInput naming `what`
// the file should be.
struct JsonFile {
  nlohmann::json json;
  ReadContext ctx;
};
JsonFile load_json_file(const std::string& path, const std::string& what);

// Reads a scene object; `prefix` is the JSON pointer of `j` in its document (for messages).
// Problems are appended; the returned scene has defaults wherever a value was bad.
Scene read_scene(const nlohmann::json& j, const std::string& prefix, const ReadContext& ctx,
                 std::vector<Problem>& problems);
// The scene as JSON with every default filled in (the vehicle as read: its object). The
// contact precision is the resolved one ("float32" or "double", never "auto"): what runs.
nlohmann::json scene_to_json(const Scene& s);

// Checks that need built objects: the fill fits (estimate from the tank volume and a random
// packing limit), the DEM step against the stability limit, the truck step limit.
void check_scene(const Scene& s, const std::string& prefix, std::vector<Problem>& problems);
// Notes, not problems: keys the scene as written (`j`) gives that this scene does not use (a
// linear-law stiffness with the Hertz law, iso1_offset_m with ISO 3888-2, a baffle height with
// one compartment, snapshots without granular cargo, a mass for cargo "none"). The scene runs;
// validate and run say which settings have no effect. `found` names the key, `allowed` why.
std::vector<Problem> unused_settings(const nlohmann::json& j, const Scene& s, const std::string& prefix);

// ---- builder pieces (the study's case runner assembles them) ------------------------------

dem::Tank build_tank(const TankSpec& t);
dem::FillSpec fill_spec(const CargoSpec& c);
// The DEM step this scene runs at (auto resolved against the stability limit of its law and
// smallest particle).
double dem_dt(const Scene& s);
// An upper bound of the DEM work of a case, particles x steps: the settle at its max_time_s
// (a cached bed skips it) and, for granular cargo, the maneuver at its max_time_s; 0 for a
// case without particles. What a server's --max-particle-steps budget counts.
double estimated_particle_steps(const Scene& s);
// An upper bound of what a case's results hold in memory while it runs and take in the results
// file, in bytes: its series (a row per outputs.interval_s, or per step when the interval is
// shorter, of at most kSeriesBytesPerRow) and its snapshots (28 bytes per particle each and
// kSnapshotOverheadBytes). What a
// server's --max-output-bytes budget counts.
inline constexpr double kSeriesBytesPerRow = 512;  // 64 float64 columns (vehicle, wheels, cargo)
// A snapshot's cost beyond its 28 bytes per particle: in the results file the object headers of
// its group and three datasets, and its entry in the .xmf beside it (measured: 7.7 KB a snapshot
// of 300 particles; the estimate said 325 MB where a review's study wrote 391 + 20 MB).
inline constexpr double kSnapshotOverheadBytes = 12288;
double estimated_output_bytes(const Scene& s);
// Position of the truck's tank origin O (centre of the tank floor) in DEM coordinates.
Vec3 tank_origin_in_dem(const dem::Tank& tank);

}  // namespace silodyn::scene
