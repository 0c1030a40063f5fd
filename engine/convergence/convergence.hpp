// silodyn convergence: error against run time for the engine's own settings
// (schemas/convergence.md, `silodyn convergence PLAN.json -o OUT.h5`).
//
// A convergence plan names a base case and ladders of settings (DEM step, coupling macro step
// and scheme, particle size at fixed cargo mass, output interval, ...: any JSON pointer into
// the scene). The reference is the first (finest) value of every ladder at once; each rung
// changes one ladder away from the reference. Seed reruns of the reference measure what chaos
// alone does: granular flow does not converge pointwise, so an error below the seed spread is
// not a discretisation error.
//
//  read_plan  : plan JSON -> a study::Study (cases: reference, seeds, rungs) + what each is
//  analyse    : the study's results -> per rung: wall time, throughput, the error of each
//               metric and the relative RMS error of each series against the reference, and
//               the observed order between neighbouring numeric rungs
//  markdown   : the report as a table; write_report: the results file with /convergence
#pragma once

#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/results.hpp"
#include "study/study.hpp"

namespace silodyn::convergence {

// One series compared against the reference: `group/name` or `group/name:column`.
struct SeriesSpec {
  std::string label;  // as written, e.g. "wheels/Fz:RL"
  std::string group, name, column;  // column "" for 1-D series
};

// What a case of the plan is.
struct Rung {
  std::string case_name;
  // "" reference, "seed" a seed rerun, "base" the base as written (the plan's base_rung: the
  // error at the base's own settings, several ladders away from the reference), else the
  // ladder's name
  std::string ladder;
  nlohmann::json value;
  double numeric = std::numeric_limits<double>::quiet_NaN();  // the value, when a number
  int position = 0;  // index of the value in its ladder (0 = the reference's)
};

struct Plan {
  study::Study study;
  std::vector<Rung> rungs;  // one per case, in case order (reference first)
  std::vector<std::string> ladders;
  std::vector<std::string> metrics;
  std::vector<SeriesSpec> series;
};

// Throws scene::InvalidInput listing every problem (JSON pointers into the plan).
Plan read_plan(const nlohmann::json& j, const scene::ReadContext& ctx, const std::string& source = "plan");
Plan load_plan(const std::string& path);

struct RungReport {
  Rung rung;
  std::string status, message;  // the case's status and error message
  // the case's wall time, its maneuver loop's alone (the cost of the setting: no building,
  // filling or settling), its DEM throughput and particles
  double wall_time_s = 0, run_time_s = 0, particle_steps_per_s = 0, particles = 0;
  // Per metric (names of Plan::metrics): the value, error = value - reference, error / |ref|,
  // and the observed order against the previous rung of the ladder (NaN where not defined).
  std::map<std::string, double> value, error, rel_error, order;
  // Per series label: RMS(rung - reference) / RMS(reference) over the common time span, on
  // the reference's time grid (the rung interpolated linearly).
  std::map<std::string, double> rel_rms, order_rms;
  // The part of the reference's time span the rung's series cover (1: all of it). Below
  // kMinSeriesSpan the series are not compared (rel_rms NaN): a rung that ends early would
  // read as close over the little it shares with the reference.
  double series_span = std::numeric_limits<double>::quiet_NaN();
  // Every metric and compared series bit for bit the reference's: the setting has no effect on
  // this scene (macro steps with rigid cargo), which the table says rather than "converged".
  bool identical = false;
  static constexpr double kMinSeriesSpan = 0.9;
};

struct Report {
  std::string study_name, reference;
  std::vector<RungReport> rungs;  // reference, seeds, the base (base_rung), every ladder's rungs
  std::map<std::string, std::string> units;
  // Seeds: the standard deviation of each metric over the reference and its seed reruns, and
  // the largest relative RMS difference of each series between a seed rerun and the reference.
  int seeds = 0;
  std::map<std::string, double> seed_std, seed_rel_rms;
};

Report analyse(const Plan& plan, const io::StudyRecord& results);
std::string markdown(const Report& r);
// The results file of the plan's study (as `silodyn run` writes it) plus /convergence: one
// group per rung with its errors as attributes, the seed spread and the Markdown table.
void write_report(const std::string& path, const io::StudyRecord& results, const Report& r);

}  // namespace silodyn::convergence
