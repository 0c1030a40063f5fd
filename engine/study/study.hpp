// silodyn study: a study file -> its cases -> one results record.
//
//  - read_study / load_study: parse and validate a study (schemas/study.md): the base scene,
//    the sweep expanded into named cases, every case's scene validated (scene::read_scene and
//    scene::check_scene). Any problem refuses the whole study (scene::InvalidInput, with every
//    problem listed). With `"invalid_cases": "record"` a case whose scene is refused stays in
//    the study, marked refused (Case::problems), and is not run; only problems of the study
//    itself (its keys, the base's own keys and values, the sweep, case names) refuse it.
//  - run_case: one case, a pure function of its scene (and the bed cache): builds only the
//    parts the scene needs, runs the maneuver, returns the case's io::CaseRecord (status
//    ok / failed / cancelled; a failure never escapes as an exception). A refused case is not
//    run: its record has status refused and its problems as the message.
//  - run_study: the job queue. Cases that are light (no DEM, or few particles) run side by
//    side, one per thread, each in its own one-thread TBB arena; heavy cases run one at a time
//    with every thread. A settled bed is computed once per distinct bed and reused
//    (BedCache: in memory and on disk, keyed by dem::bed_key). Results are deterministic and
//    independent of the scheduling (each case's DEM is bit-identical on any thread count).
#pragma once

#include <atomic>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "dem/dem.hpp"
#include "io/results.hpp"
#include "scene/scene.hpp"

namespace silodyn::study {

struct Case {
  std::string name;
  int index = 0;
  nlohmann::json parameters = nlohmann::json::object();  // swept values by JSON pointer
  nlohmann::json scene_json;  // the case's scene, defaults filled (refused: as written)
  scene::Scene scene;
  // Why the case's scene is refused (only with "invalid_cases": "record"; pointers into the
  // study file, as `silodyn validate` reports them). Empty: the case is valid.
  std::vector<scene::Problem> problems;
  bool refused() const { return !problems.empty(); }
  std::string refusal() const;  // the problems' messages joined by "; "
};

// What a study does with a case whose scene is invalid: refuse the whole study (default) or
// keep the case, not run it, and record it as refused.
enum class InvalidCases { Refuse, Record };

struct Study {
  std::string name, description;
  nlohmann::json definition;  // the study with defaults filled (base expanded)
  InvalidCases invalid_cases = InvalidCases::Refuse;
  std::vector<Case> cases;
  // Settings the study gives that have no effect (scene::unused_settings), once each, with
  // the pointer into the study where they were written. Not problems: the study runs.
  std::vector<scene::Problem> notes;
  int refused_count() const;
  // Upper bounds of what the cases that run (not the refused) cost, summed: DEM work and the
  // output held in memory (scene::estimated_particle_steps, scene::estimated_output_bytes).
  // What validate prints and a server's budgets check.
  struct Estimate {
    double particle_steps = 0, output_bytes = 0;
  };
  Estimate estimate() const;
};

inline constexpr int kMaxCases = 10000;

// Throws scene::InvalidInput listing every problem (JSON pointers into the study).
Study read_study(const nlohmann::json& j, const scene::ReadContext& ctx,
                 const std::string& source = "study");
// How many cases the study's sweep makes, without reading any case's scene (cheap: for a budget
// check before read_study, which reads and checks every case), its problems or not (read_study
// lists them).
size_t case_count(const nlohmann::json& j);
// Reads a file (relative paths in it are relative to its directory). A file that is missing
// or not JSON is an InvalidInput too.
Study load_study(const std::string& path);
// schemas/study.schema.json as built into this executable.
const std::string& study_schema_text();

// Settled beds, computed once per content key and kept in memory and (if `dir` is not empty)
// on disk as <dir>/<key>.h5. Thread-safe: cases needing the same bed at the same time wait
// for the first one to settle it.
class BedCache {
 public:
  explicit BedCache(std::string dir = "") : dir_(std::move(dir)) {}
  // `source` is set to "memory", "disk" or "settled".
  dem::Bed get(const dem::Tank& tank, const dem::FillSpec& fill, const dem::ContactLaw& law,
               const dem::SettleSpec& settle, const dem::DemSettings& settings,
               std::string& source);
  static std::string default_dir();  // $SILODYN_CACHE_DIR, else $XDG_CACHE_HOME or ~/.cache + /silodyn/beds

 private:
  struct Entry;
  std::string dir_;
  std::mutex mutex_;
  std::map<std::string, std::shared_ptr<Entry>> entries_;
};

// What a running study reports (from worker threads: the callback must be thread-safe).
struct ProgressEvent {
  enum Kind { CaseStarted, CaseProgress, CaseFinished } kind = CaseProgress;
  // CaseProgress while the case settles its granular bed (before its maneuver): simulated_s is
  // the settling time so far and end_s solver.settle.max_time_s. A bed from the cache or
  // settled by another case has no such events.
  enum Stage { Maneuver, Settle } stage = Maneuver;
  int case_index = 0;
  std::string case_name;
  double simulated_s = 0, end_s = 0;  // case's simulated time and its upper bound
  std::string status;                 // CaseFinished: ok | failed | cancelled | refused
  std::string error;
  double wall_time_s = 0;
  int finished = 0, total = 0;  // cases of this run (shard) finished so far and in all
};

struct RunOptions {
  int threads = 0;                     // 0: all cores
  int shard_index = 1, shard_count = 1;  // run cases with index % count == index - 1
  bool in_shard(int case_index) const { return case_index % shard_count == shard_index - 1; }
  std::string cache_dir;               // "" : no disk cache
  std::function<void(const ProgressEvent&)> on_progress;
  const std::atomic<bool>* cancel = nullptr;  // set -> running cases stop, the rest are skipped
  // Cases (by index) not to run, e.g. finished in an earlier attempt and kept as checkpoints:
  // they are left out of the returned record.
  std::set<int> skip;
  // Called with each finished case's record on the thread that ran it, before the case's
  // CaseFinished event (checkpoints). Must be thread-safe; if it throws, run_study finishes
  // the other cases and then rethrows the first exception.
  std::function<void(const io::CaseRecord&)> on_case_record;
};

struct CaseContext {
  BedCache* beds = nullptr;
  const std::atomic<bool>* cancel = nullptr;
  std::function<void(double simulated_s)> on_progress;  // ~ every 1 % of the case
  std::function<void(double settled_s)> on_settle;      // every 256 steps of settling its bed
};

io::CaseRecord run_case(const Case& c, const CaseContext& ctx);

// Every metric a case of this scene can record (schemas/results.md; a metric is present only
// when the case reached it): its maneuver's, the granular cargo's, the coupling's. What a
// convergence plan's "metrics" may name.
std::vector<std::string> metric_names(const scene::Scene& s);

// The time series a case of this scene records (group, name, units, column names; no values):
// the truck's vehicle/ and wheels/ series and the cargo/ ones. What a convergence plan's
// "series" may name.
std::vector<io::Series> series_layout(const scene::Scene& s);
io::StudyRecord run_study(const Study& s, const RunOptions& options);

// ---- checkpoints: each finished case in a file of its own, for a study that is interrupted ----
// `<dir>/<index>.h5`, a results file of that one case (written atomically). The HTTP service
// keeps them per study; `silodyn run` beside its results file (".<name>.h5.cases/"). `build`
// names the build that ran the case (version and core's build_id()); it is stored with the
// case, with a mesh tank's file content hash (the scene names the file only).
std::string checkpoint_path(const std::string& dir, int index);
void write_checkpoint(const std::string& dir, const Study& st, const io::CaseRecord& c, const std::string& build,
                      const std::string& created_utc);
struct Checkpoints {
  std::vector<io::CaseRecord> kept;                  // usable: the case as it ran
  std::vector<int> missing;                          // no file
  std::vector<std::pair<int, std::string>> unusable;  // a file, and why it cannot be kept
};
// The checkpoints of the cases `indices` of `st` in `dir`. One is kept only if it holds that
// case of this study (name, definition) with the scene this build reads from it and, with
// check_build, was made by `build` with the same mesh file content (a rebuild that changes the
// physics changes no scene). A results file made from checkpoints after the fact (the service's
// salvage) does not check the build.
Checkpoints read_checkpoints(const std::string& dir, const Study& st, const std::vector<int>& indices,
                             const std::string& build, bool check_build = true);
// A study's record with no cases yet: its name, definition and case count.
io::StudyRecord empty_record(const Study& st);
// Puts the records of cases kept from checkpoints (RunOptions::skip) into the record run_study
// returned, in index order, as a run of every case would have them.
void add_kept(io::StudyRecord& rec, std::vector<io::CaseRecord> kept);
// The record of a case that did not run (cancelled before it started, not run after a failure).
io::CaseRecord not_run_record(const Case& c, const std::string& status, const std::string& error);

// A results record as JSON: the study, and per case its status, error, timing, components and
// metrics (value and units). `silodyn inspect --json` prints it; the HTTP service serves it as
// a study's summary.
nlohmann::json summary_json(const io::StudyRecord& r);

}  // namespace silodyn::study
