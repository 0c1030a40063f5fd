// silodyn io: study results in one HDF5 file (layout: schemas/results.md).
//
// The data model is plain: a StudyRecord (the study's definition and its cases) holds one
// CaseRecord per case; a case holds its attributes, named time-series datasets grouped as in
// the file (vehicle/, wheels/, cargo/), scalar metrics with units and optional particle
// snapshots. engine/study fills these; write_results() writes them (one writer, atomically:
// temporary file + rename); read_results() reads a file back (for merge and inspect).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace silodyn::io {

// One time-series dataset: `rows` x `cols` doubles, row-major (cols = 1: a 1-D dataset).
// `column_names` label the columns when cols > 1 (wheels: FL FR RL RR; cog: x y z;
// wrench: Fx Fy Fz Mx My Mz); empty for 1-D datasets.
struct Series {
  std::string group;  // "vehicle", "wheels" or "cargo"
  std::string name;   // dataset name, e.g. "speed", "Fz", "cog"
  std::string units;  // SI unit string, "1" for dimensionless
  std::string description;
  size_t cols = 1;
  std::vector<std::string> column_names;
  std::vector<double> values;  // rows * cols, row-major
  size_t rows() const { return cols == 0 ? 0 : values.size() / cols; }
  bool operator==(const Series&) const = default;
};

struct Metric {
  std::string name;   // e.g. "stopping_distance"
  double value = 0;   // finite; booleans as 0 / 1. A metric the case did not reach (no stop,
                      // no lock) is not in the list at all.
  std::string units;  // "m", "m/s^2", "N", "rad", "s", "1"
  std::string description;
  bool operator==(const Metric&) const = default;
};

// Particle positions at one instant (tank frame), for the XDMF snapshot files.
struct Snapshot {
  double time_s = 0;
  std::vector<float> position;  // n x 3, tank frame, m
  std::vector<float> velocity;  // n x 3, relative to the tank, m/s
  std::vector<float> radius;    // n
  bool operator==(const Snapshot&) const = default;
};

struct CaseRecord {
  std::string name;          // unique within the study, [A-Za-z0-9._-]+
  int index = 0;             // position in the expanded case list (0-based)
  std::string status;        // "ok" | "failed" | "cancelled" | "refused" (scene refused, not run)
  std::string error;         // message when not ok, else ""
  std::string parameters;    // JSON object text: the swept values, by JSON pointer
  std::string scene;         // JSON text: the case's full scene with defaults filled
  std::string components;    // JSON array text: the parts the case was built with
  double wall_time_s = 0;           // the whole case: building, fill and settle (or cache), run
  double maneuver_wall_time_s = 0;  // the maneuver loop alone (what a setting's cost is)
  double particle_steps_per_s = 0;  // 0 without DEM
  double simulated_time_s = 0;
  uint64_t particles = 0;
  std::vector<double> time;  // s, the dimension scale of every series (rows = time.size())
  std::vector<Series> series;
  std::vector<Metric> metrics;
  std::vector<Snapshot> snapshots;
  bool operator==(const CaseRecord&) const = default;
};

// A group of named scalar attributes added to a results file by an analysis (e.g. one group
// per rung under /convergence). Written by write_results after the cases (parents created);
// read_results does not read them back.
struct AttributeGroup {
  std::string path;  // absolute, not under /cases or /study, e.g. "/convergence/dem_dt-5e-05"
  std::vector<std::pair<std::string, std::string>> text;
  std::vector<std::pair<std::string, double>> numbers;  // finite
  bool operator==(const AttributeGroup&) const = default;
};

struct StudyRecord {
  std::string name;
  std::string definition;       // the study JSON with defaults filled (text)
  std::string silodyn_version;  // filled by the writer's caller
  std::string created_utc;      // ISO 8601, e.g. 2026-12-13T14:05:00Z
  int case_count = 0;           // cases in the whole study (a shard holds fewer)
  std::string shard;            // "" for a whole study, "I/N" for a shard
  std::vector<CaseRecord> cases;  // in index order
  std::vector<AttributeGroup> extra;
  bool operator==(const StudyRecord&) const = default;
};

// Writes `study` to `path` atomically: a temporary file in the same directory, renamed into
// place after a successful close. Writes XDMF files for snapshots beside it
// (<path stem>.<case>.xmf). Throws silodyn::Error naming the file and the step that failed.
void write_results(const std::string& path, const StudyRecord& study);

// Removes the temporary files a write_results to `path` left when its process was killed
// (".<name>[.<case>.xmf].tmp.<host>.<pid>.<n>" beside it, this host, a pid no longer running).
// Returns how many it removed. Best effort: errors are ignored.
int remove_stale_temporaries(const std::string& path);

// Reads a file written by write_results (everything, snapshots included). Cases come in index
// order, series grouped by group (groups in first-appearance order, then the order written),
// metrics in the order written: a record whose series of one group are adjacent reads back
// equal (==). Throws silodyn::Error naming the file and what is wrong (not a silodyn results
// file, version, a record write_results would refuse).
StudyRecord read_results(const std::string& path);

// Merges the shards of one study (same name and definition, disjoint cases that together are
// all case_count cases) into the record a single run would give (shard "", created_utc the
// latest of the shards', silodyn_version the first shard's). Throws silodyn::Error saying
// which shard is missing, duplicated or from another study (by its file, when `sources` names
// each shard's).
StudyRecord merge_results(const std::vector<StudyRecord>& shards, const std::vector<std::string>& sources = {});

// A shard's name, "I/N" with 1 <= I <= N in plain decimal digits (at most 9 each): what a
// results file's shard attribute holds, and so what `run --shard` accepts.
struct ShardId {
  int i = 0;  // 1-based
  int n = 0;
};
std::optional<ShardId> parse_shard(const std::string& s);

}  // namespace silodyn::io
