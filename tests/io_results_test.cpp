// Study results files (schemas/results.md): exact round trips, atomic writes that refuse
// non-finite numbers, /study/summary with its NaN gaps, dimension scales, XDMF snapshot files,
// byte-identical files for identical records, and shard merges.
#include <gtest/gtest.h>
#include <hdf5.h>
#include <hdf5_hl.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <initializer_list>
#include <iterator>
#include <limits>
#include <string>
#include <vector>

#include "core/core.hpp"
#include "hdf5_test_dir.hpp"
#include "io/io.hpp"
#include "io/results.hpp"

namespace fs = std::filesystem;
using silodyn::Error;
using silodyn::Rng;
using silodyn::io::CaseRecord;
using silodyn::io::merge_results;
using silodyn::io::Metric;
using silodyn::io::read_results;
using silodyn::io::Series;
using silodyn::io::Snapshot;
using silodyn::io::StudyRecord;
using silodyn::io::write_results;

namespace {

Series series(const std::string& group, const std::string& name, const std::string& units,
              size_t rows, size_t cols, Rng& rng, std::vector<std::string> columns = {}) {
  Series s{group, name, units, "the " + name + " of the test", cols, std::move(columns), {}};
  for (size_t k = 0; k < rows * cols; ++k) s.values.push_back(rng.uniform(-1e4, 1e4));
  return s;
}

// A case like the engine's: vehicle, wheels, cargo series, metrics, optionally snapshots.
CaseRecord make_case(const std::string& name, int index, size_t rows, size_t snapshots = 0) {
  Rng rng(1000 + static_cast<uint64_t>(index));
  CaseRecord c;
  c.name = name;
  c.index = index;
  c.status = "ok";
  c.parameters = R"({"/vehicle/load": )" + std::to_string(index) + "}";
  c.scene = R"({"maneuver": {"type": "braking"}, "note": "\u00fc"})";
  c.components = R"(["truck", "brake_ramp", "cargo:granular", "dem:linear"])";
  c.wall_time_s = 12.5 + index;
  c.particle_steps_per_s = 3.25e6;
  c.simulated_time_s = 0.01 * static_cast<double>(rows);
  c.particles = 5000;
  for (size_t i = 0; i < rows; ++i) c.time.push_back(0.01 * static_cast<double>(i));
  c.series.push_back(series("vehicle", "position", "m", rows, 2, rng));
  c.series.push_back(series("vehicle", "speed", "m/s", rows, 1, rng));
  c.series.push_back(series("wheels", "Fz", "N", rows, 4, rng, {"FL", "FR", "RL", "RR"}));
  c.series.push_back(series("cargo", "cog", "m", rows, 3, rng, {"x", "y", "z"}));
  c.series.push_back(
      series("cargo", "wrench", "N, N m", rows, 6, rng, {"Fx", "Fy", "Fz", "Mx", "My", "Mz"}));
  if (rows > 3) {  // values a lossy path (text, float32, -0 normalisation) would change
    c.series[1].values[0] = -0.0;
    c.series[1].values[1] = std::numeric_limits<double>::denorm_min();
    c.series[1].values[2] = std::numeric_limits<double>::max();
  }
  c.metrics = {{"stopping_distance", 40.0 + index, "m", "distance to standstill"},
               {"mfdd", 4.5, "m/s^2", "mean fully developed deceleration (ECE R13)"},
               {"rear_axle_locked", 1.0, "1", "1 when the rear axle locked"}};
  for (size_t k = 0; k < snapshots; ++k) {
    Snapshot s;
    s.time_s = 0.5 * static_cast<double>(k);
    for (int p = 0; p < 7; ++p) {
      for (int d = 0; d < 3; ++d) {
        s.position.push_back(static_cast<float>(rng.uniform(-1, 1)));
        s.velocity.push_back(static_cast<float>(rng.normal()));
      }
      s.radius.push_back(0.0448f);
    }
    c.snapshots.push_back(std::move(s));
  }
  return c;
}

StudyRecord make_study(int cases) {
  StudyRecord st;
  st.name = "braking-sweep";
  st.definition = R"({"name": "braking-sweep", "cases": "all"})";
  st.silodyn_version = "0.1.0";
  st.created_utc = "2026-12-13T14:05:00Z";
  st.case_count = cases;
  for (int i = 0; i < cases; ++i) {
    st.cases.push_back(make_case("case-" + std::to_string(i), i, 50 + 10 * i, i == 0 ? 2 : 0));
  }
  return st;
}

// The shard I/N of `whole`, as `silodyn run --shard I/N` would record it.
StudyRecord shard_of(const StudyRecord& whole, int i, int n) {
  StudyRecord s = whole;
  s.shard = std::to_string(i) + "/" + std::to_string(n);
  s.cases.clear();
  for (const CaseRecord& c : whole.cases) {
    if (c.index % n == i - 1) s.cases.push_back(c);
  }
  return s;
}

std::vector<std::string> list_dir(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& entry : fs::directory_iterator(dir)) names.push_back(entry.path().filename());
  std::sort(names.begin(), names.end());
  return names;
}

std::string file_bytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

class ResultsIo : public Hdf5TestDir {
 protected:
  ResultsIo() : Hdf5TestDir("silodyn_io_results_test") {}
};

TEST_F(ResultsIo, RoundTripIsExact) {
  const StudyRecord st = make_study(3);
  const std::string path = dir_ / "results.h5";
  write_results(path, st);
  const StudyRecord back = read_results(path);
  EXPECT_TRUE(back == st);
  ASSERT_EQ(back.cases.size(), 3u);
  EXPECT_EQ(back.cases[0].series[2].column_names,
            (std::vector<std::string>{"FL", "FR", "RL", "RR"}));
  EXPECT_EQ(back.cases[0].metrics[1].units, "m/s^2");
  EXPECT_TRUE(std::signbit(back.cases[0].series[1].values[0]));  // -0 stays -0
  EXPECT_EQ(back.cases[2].snapshots.size(), 0u);
  EXPECT_EQ(list_dir(dir_), (std::vector<std::string>{"results.case-0.xmf", "results.h5"}));

  // A shard round-trips its shard attribute.
  const StudyRecord shard = shard_of(st, 2, 2);
  write_results(path, shard);
  EXPECT_TRUE(read_results(path) == shard);
}

TEST_F(ResultsIo, ZeroRowSeriesAndFailedCaseWithoutMetrics) {
  StudyRecord st = make_study(3);
  CaseRecord& failed = st.cases[1];
  failed.status = "failed";
  failed.error = "guard: particle 17 left the tank at t = 0 s";
  failed.metrics.clear();
  failed.time.clear();
  for (Series& s : failed.series) s.values.clear();  // 0 rows, still with their columns
  st.cases[2].series.clear();                        // a case with no series at all
  st.cases[2].time.clear();
  st.cases[2].status = "cancelled";
  st.cases[2].metrics.clear();
  const std::string path = dir_ / "results.h5";
  write_results(path, st);
  EXPECT_TRUE(read_results(path) == st);

  // The empty datasets are valid HDF5 with shape (0, cols) and the time scale attached.
  const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  const hid_t cog = H5Dopen2(file, "/cases/case-1/cargo/cog", H5P_DEFAULT);
  const hid_t time = H5Dopen2(file, "/cases/case-1/time", H5P_DEFAULT);
  ASSERT_GE(cog, 0);
  const hid_t space = H5Dget_space(cog);
  hsize_t dims[2] = {9, 9};
  EXPECT_EQ(H5Sget_simple_extent_ndims(space), 2);
  H5Sget_simple_extent_dims(space, dims, nullptr);
  EXPECT_EQ(dims[0], 0u);
  EXPECT_EQ(dims[1], 3u);
  EXPECT_GT(H5DSis_attached(cog, time, 0), 0);
  EXPECT_EQ(H5Lexists(file, "/cases/case-1/metrics", H5P_DEFAULT), 0);
  H5Sclose(space);
  H5Dclose(time);
  H5Dclose(cog);
  H5Fclose(file);
}

TEST_F(ResultsIo, TimeIsADimensionScaleOfEverySeries) {
  const std::string path = dir_ / "results.h5";
  write_results(path, make_study(1));
  const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  const hid_t time = H5Dopen2(file, "/cases/case-0/time", H5P_DEFAULT);
  EXPECT_GT(H5DSis_scale(time), 0);
  char name[16] = {};
  EXPECT_EQ(H5DSget_scale_name(time, name, sizeof name), 4);
  EXPECT_STREQ(name, "time");
  for (const char* ds :
       {"vehicle/position", "vehicle/speed", "wheels/Fz", "cargo/cog", "cargo/wrench"}) {
    const hid_t d = H5Dopen2(file, (std::string("/cases/case-0/") + ds).c_str(), H5P_DEFAULT);
    ASSERT_GE(d, 0) << ds;
    EXPECT_GT(H5DSis_attached(d, time, 0), 0) << ds;
    const hid_t dcpl = H5Dget_create_plist(d);
    EXPECT_EQ(H5Pget_layout(dcpl), H5D_CHUNKED) << ds;
    EXPECT_EQ(H5Pget_nfilters(dcpl), 2) << ds;  // shuffle, gzip
    H5Pclose(dcpl);
    H5Dclose(d);
  }
  H5Dclose(time);
  H5Fclose(file);
}

// The strings of 1-D variable-length string dataset `path`.
std::vector<std::string> read_strings(hid_t file, const std::string& path) {
  std::vector<std::string> out;
  const hid_t d = H5Dopen2(file, path.c_str(), H5P_DEFAULT);
  EXPECT_GE(d, 0) << path;
  if (d < 0) return out;
  const hid_t space = H5Dget_space(d);
  const hssize_t n = H5Sget_simple_extent_npoints(space);
  const hid_t str = H5Tcopy(H5T_C_S1);
  H5Tset_size(str, H5T_VARIABLE);
  H5Tset_cset(str, H5T_CSET_UTF8);
  std::vector<char*> raw(static_cast<size_t>(std::max<hssize_t>(n, 0)), nullptr);
  EXPECT_GE(H5Dread(d, str, H5S_ALL, H5S_ALL, H5P_DEFAULT, raw.data()), 0) << path;
  for (char* p : raw) {
    out.emplace_back(p != nullptr ? p : "");
    H5free_memory(p);
  }
  H5Tclose(str);
  H5Sclose(space);
  H5Dclose(d);
  return out;
}

TEST_F(ResultsIo, ColumnNamesAreADimensionScaleOfDimensionOne) {
  StudyRecord st = make_study(2);
  CaseRecord& empty = st.cases[1];  // 0 rows: the scales still hold the column names
  empty.time.clear();
  for (Series& s : empty.series) s.values.clear();
  const std::string path = dir_ / "results.h5";
  write_results(path, st);
  EXPECT_TRUE(read_results(path) == st);  // the scales are not read as series

  const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  const std::pair<const char*, std::vector<std::string>> named[] = {
      {"wheels/Fz", {"FL", "FR", "RL", "RR"}},
      {"cargo/cog", {"x", "y", "z"}},
      {"cargo/wrench", {"Fx", "Fy", "Fz", "Mx", "My", "Mz"}}};
  for (const char* c : {"case-0", "case-1"}) {
    const std::string w = std::string("/cases/") + c + "/";
    for (const auto& [ds, columns] : named) {
      const std::string scale_path = w + ds + "_column";
      const hid_t d = H5Dopen2(file, (w + ds).c_str(), H5P_DEFAULT);
      const hid_t scale = H5Dopen2(file, scale_path.c_str(), H5P_DEFAULT);
      const hid_t time = H5Dopen2(file, (w + "time").c_str(), H5P_DEFAULT);
      ASSERT_GE(d, 0) << w << ds;
      ASSERT_GE(scale, 0) << scale_path;
      EXPECT_GT(H5DSis_scale(scale), 0) << scale_path;
      char name[32] = {};
      EXPECT_GT(H5DSget_scale_name(scale, name, sizeof name), 0) << scale_path;
      EXPECT_EQ(std::string(name), std::string(fs::path(ds).filename()) + "_column");
      EXPECT_EQ(H5DSget_num_scales(d, 0), 1) << ds;
      EXPECT_EQ(H5DSget_num_scales(d, 1), 1) << ds;
      EXPECT_GT(H5DSis_attached(d, time, 0), 0) << ds;
      EXPECT_GT(H5DSis_attached(d, scale, 1), 0) << ds;
      EXPECT_EQ(read_strings(file, scale_path), columns) << scale_path;
      EXPECT_GT(H5Aexists(d, "columns"), 0) << ds;  // kept for h5py
      H5Dclose(time);
      H5Dclose(scale);
      H5Dclose(d);
    }
    // A 2-D series without column names and a 1-D series have no column scale.
    for (const char* ds : {"vehicle/position", "vehicle/speed"}) {
      EXPECT_EQ(H5Lexists(file, (w + ds + "_column").c_str(), H5P_DEFAULT), 0) << ds;
    }
  }
  H5Fclose(file);
}

TEST_F(ResultsIo, ColumnScaleNamesAreReserved) {
  const std::string path = dir_ / "results.h5";
  StudyRecord st = make_study(1);
  Rng rng(7);
  const size_t rows = st.cases[0].time.size();
  // A 1-D series that merely ends in _column is a series like any other.
  st.cases[0].series.push_back(series("cargo", "speed_column", "1", rows, 1, rng));
  write_results(path, st);
  EXPECT_TRUE(read_results(path) == st);
  // One named like the column scale of a 2-D series with column names is refused.
  st.cases[0].series.push_back(series("cargo", "cog_column", "1", rows, 1, rng));
  expect_error([&] { write_results(path, st); },
               {path, "/cases/case-0/cargo/cog_column", "column scale", "cargo/cog"});
}

// Reads field `name` of every row of /study/summary as doubles.
std::vector<double> summary_column(hid_t summary, const char* name, size_t rows) {
  const hid_t type = H5Tcreate(H5T_COMPOUND, sizeof(double));
  H5Tinsert(type, name, 0, H5T_NATIVE_DOUBLE);
  std::vector<double> v(rows, -1.0);
  EXPECT_GE(H5Dread(summary, type, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()), 0) << name;
  H5Tclose(type);
  return v;
}

TEST_F(ResultsIo, SummaryHasOneRowPerCaseWithNaNGaps) {
  StudyRecord st = make_study(3);
  st.cases[1].status = "failed";
  st.cases[1].error = "stopped";
  st.cases[1].metrics.clear();
  st.cases[2].metrics.erase(st.cases[2].metrics.begin());  // no stopping_distance
  st.cases[2].metrics.push_back({"peak_roll_angle", 0.125, "rad", "largest roll"});
  const std::string path = dir_ / "results.h5";
  write_results(path, st);

  const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  const hid_t summary = H5Dopen2(file, "/study/summary", H5P_DEFAULT);
  ASSERT_GE(summary, 0);
  const hid_t type = H5Dget_type(summary);
  std::vector<std::string> fields;
  for (int k = 0; k < H5Tget_nmembers(type); ++k) {
    char* n = H5Tget_member_name(type, static_cast<unsigned>(k));
    fields.emplace_back(n);
    H5free_memory(n);
  }
  H5Tclose(type);
  EXPECT_EQ(fields, (std::vector<std::string>{
                        "name", "status", "wall_time_s", "particle_steps_per_s", "simulated_time_s",
                        "stopping_distance", "mfdd", "rear_axle_locked", "peak_roll_angle"}));
  const std::vector<double> sd = summary_column(summary, "stopping_distance", 3);
  EXPECT_EQ(sd[0], 40.0);
  EXPECT_TRUE(std::isnan(sd[1]));
  EXPECT_TRUE(std::isnan(sd[2]));
  const std::vector<double> roll = summary_column(summary, "peak_roll_angle", 3);
  EXPECT_TRUE(std::isnan(roll[0]));
  EXPECT_EQ(roll[2], 0.125);
  EXPECT_EQ(summary_column(summary, "wall_time_s", 3), (std::vector<double>{12.5, 13.5, 14.5}));

  // The string fields, read as variable-length strings.
  const hid_t str = H5Tcopy(H5T_C_S1);
  H5Tset_size(str, H5T_VARIABLE);
  H5Tset_cset(str, H5T_CSET_UTF8);
  const hid_t status_type = H5Tcreate(H5T_COMPOUND, sizeof(char*));
  H5Tinsert(status_type, "status", 0, str);
  std::vector<char*> status(3, nullptr);
  EXPECT_GE(H5Dread(summary, status_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, status.data()), 0);
  EXPECT_STREQ(status[1], "failed");
  for (char* p : status) H5free_memory(p);
  H5Tclose(status_type);

  const hid_t attr = H5Aopen(summary, "units", H5P_DEFAULT);
  char* units = nullptr;
  EXPECT_GE(H5Aread(attr, str, &units), 0);
  EXPECT_STREQ(units,
               R"({"wall_time_s": "s", "particle_steps_per_s": "1/s", "simulated_time_s": "s", )"
               R"("stopping_distance": "m", "mfdd": "m/s^2", "rear_axle_locked": "1", )"
               R"("peak_roll_angle": "rad"})");
  H5free_memory(units);
  H5Aclose(attr);
  H5Tclose(str);
  H5Dclose(summary);
  H5Fclose(file);
}

TEST_F(ResultsIo, NonFiniteValuesAreRefusedAndNothingIsWritten) {
  const std::string path = dir_ / "results.h5";
  StudyRecord st = make_study(2);
  st.cases[1].series[3].values[5 * 3 + 1] = std::nan("");
  expect_error([&] { write_results(path, st); },
               {path, "case case-1", "/cases/case-1/cargo/cog", "row 5", "column 1", "nan"});
  st = make_study(2);
  st.cases[0].metrics[1].value = std::numeric_limits<double>::infinity();
  expect_error([&] { write_results(path, st); }, {path, "/cases/case-0/metrics/mfdd", "inf"});
  st = make_study(2);
  st.cases[0].snapshots[1].velocity[4] = -std::numeric_limits<float>::infinity();
  expect_error([&] { write_results(path, st); },
               {path, "/cases/case-0/snapshots/1/velocity", "row 1"});
  st = make_study(2);
  st.cases[1].time[0] = std::nan("");
  expect_error([&] { write_results(path, st); }, {path, "/cases/case-1/time", "row 0"});
  EXPECT_TRUE(list_dir(dir_).empty());  // neither the file nor a temporary one
}

TEST_F(ResultsIo, InvalidRecordsAreRefused) {
  const std::string path = dir_ / "results.h5";
  StudyRecord st = make_study(2);
  st.cases[1].name = "a/b";
  expect_error([&] { write_results(path, st); }, {path, "case name \"a/b\""});
  st = make_study(2);
  st.cases[1].index = 0;
  expect_error([&] { write_results(path, st); }, {path, "case-1", "index 0"});
  st = make_study(2);
  st.cases[0].series[0].values.pop_back();
  expect_error([&] { write_results(path, st); }, {path, "vehicle/position", "values"});
  st = make_study(2);
  st.cases[1].status = "failed";
  expect_error([&] { write_results(path, st); }, {path, "case-1", "metrics"});
  st = make_study(2);
  st.shard = "3/2";
  expect_error([&] { write_results(path, st); }, {path, "shard \"3/2\""});
  st = make_study(2);
  st.cases[1].metrics[0].units = "km";
  expect_error([&] { write_results(path, st); }, {path, "stopping_distance", "km"});
  EXPECT_TRUE(list_dir(dir_).empty());
}

TEST_F(ResultsIo, WriteOverAnExistingFileReplacesItAtomically) {
  const std::string path = dir_ / "results.h5";
  write_results(path, make_study(1));
  const StudyRecord second = make_study(3);
  write_results(path, second);
  EXPECT_TRUE(read_results(path) == second);
  const std::vector<std::string> files = {"results.case-0.xmf", "results.h5"};
  const std::string before = file_bytes(path);

  // Refused before anything is created.
  StudyRecord bad = make_study(2);
  bad.cases[0].series[1].values[3] = std::nan("");
  expect_error([&] { write_results(path, bad); }, {path, "vehicle/speed"});
  // Fails half-way through writing the temporary file (a NUL byte in a string attribute).
  bad = make_study(2);
  bad.cases[1].error = std::string("bad\0byte", 8);
  expect_error([&] { write_results(path, bad); }, {path, "/cases/case-1/error", "NUL"});
  EXPECT_EQ(file_bytes(path), before);
  EXPECT_TRUE(read_results(path) == second);
  EXPECT_EQ(list_dir(dir_), files);  // no temporary file left behind
}

TEST_F(ResultsIo, WriteIntoMissingDirectoryThrowsAndLeavesNothing) {
  const std::string path = dir_ / "no_such_dir" / "results.h5";
  expect_error([&] { write_results(path, make_study(1)); }, {path, "creating temporary file"});
  EXPECT_TRUE(list_dir(dir_).empty());
}

TEST_F(ResultsIo, FailedRenameRemovesTheTemporaryFiles) {
  const fs::path path = dir_ / "results.h5";
  fs::create_directories(path);  // a directory where the file should go: rename fails
  expect_error([&] { write_results(path, make_study(1)); }, {path.string(), "renaming"});
  EXPECT_EQ(list_dir(dir_), std::vector<std::string>{"results.h5"});
  EXPECT_TRUE(fs::is_directory(path));
}

TEST_F(ResultsIo, IdenticalRecordsGiveIdenticalFiles) {
  // Byte-for-byte: no timestamps in object headers, one fixed write order.
  const StudyRecord st = make_study(3);
  write_results(dir_ / "a.h5", st);
  write_results(dir_ / "b.h5", st);
  const std::string a = file_bytes(dir_ / "a.h5");
  EXPECT_GT(a.size(), 1000u);
  EXPECT_TRUE(a == file_bytes(dir_ / "b.h5"));
}

TEST_F(ResultsIo, XdmfFileReferencesTheSnapshots) {
  const std::string path = dir_ / "run.h5";
  const StudyRecord st = make_study(2);  // snapshots in case-0 only
  write_results(path, st);
  EXPECT_EQ(list_dir(dir_), (std::vector<std::string>{"run.case-0.xmf", "run.h5"}));
  const std::string x = file_bytes(dir_ / "run.case-0.xmf");
  for (const char* part :
       {"<Xdmf Version=\"3.0\">", "CollectionType=\"Temporal\"", "TopologyType=\"Polyvertex\"",
        "NumberOfElements=\"7\"", "GeometryType=\"XYZ\"", "<Time Value=\"0\"/>",
        "<Time Value=\"0.5\"/>", "Dimensions=\"7 3\"", "Precision=\"4\"",
        "run.h5:/cases/case-0/snapshots/0/position", "run.h5:/cases/case-0/snapshots/1/position",
        "run.h5:/cases/case-0/snapshots/1/velocity", "run.h5:/cases/case-0/snapshots/1/radius",
        "<Attribute Name=\"radius\"", "<Attribute Name=\"velocity\" AttributeType=\"Vector\""}) {
    EXPECT_NE(x.find(part), std::string::npos) << part << " not in:\n" << x;
  }
  EXPECT_EQ(x.find("snapshots/2"), std::string::npos);
  // Every referenced path exists in the results file.
  const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  for (const char* p : {"/cases/case-0/snapshots/1/position", "/cases/case-0/snapshots/1/velocity",
                        "/cases/case-0/snapshots/1/radius"}) {
    EXPECT_GT(H5Lexists(file, p, H5P_DEFAULT), 0) << p;
  }
  H5Fclose(file);
}

TEST_F(ResultsIo, MergeOfShardsEqualsTheWholeStudy) {
  const StudyRecord whole = make_study(5);
  const std::string p1 = dir_ / "part1.h5";
  const std::string p2 = dir_ / "part2.h5";
  write_results(p1, shard_of(whole, 1, 2));  // cases 0, 2, 4
  write_results(p2, shard_of(whole, 2, 2));  // cases 1, 3
  // In either order.
  const StudyRecord merged = merge_results({read_results(p2), read_results(p1)});
  EXPECT_TRUE(merged == whole);
  EXPECT_EQ(merged.shard, "");
  // And the merged file is the file the single run would have written, byte for byte.
  write_results(dir_ / "merged.h5", merged);
  write_results(dir_ / "whole.h5", whole);
  EXPECT_TRUE(file_bytes(dir_ / "merged.h5") == file_bytes(dir_ / "whole.h5"));
  // A 1-way "split" merges too.
  EXPECT_TRUE(merge_results({shard_of(whole, 1, 1)}) == whole);
}

TEST_F(ResultsIo, MergeErrorsNameTheShard) {
  const StudyRecord whole = make_study(7);
  const StudyRecord s1 = shard_of(whole, 1, 3);
  const StudyRecord s2 = shard_of(whole, 2, 3);
  const StudyRecord s3 = shard_of(whole, 3, 3);
  expect_error([&] { merge_results({s1, s3}); }, {"shard 2/3 is missing", "cases 1, 4"});
  expect_error([&] { merge_results({s1, s2, s3, s2}); }, {"shard 2/3", "twice"});
  StudyRecord short2 = s2;
  short2.cases.pop_back();
  expect_error([&] { merge_results({s1, short2, s3}); }, {"shard 2/3", "case 4"});
  StudyRecord extra = s1;
  extra.cases.push_back(s2.cases[0]);  // case 1 belongs to shard 2/3
  expect_error([&] { merge_results({extra, s2, s3}); }, {"case 1", "shard 1/3"});
  StudyRecord other = s2;
  other.name = "another-study";
  expect_error(
      [&] {
        merge_results({s1, other, s3});
      },
      {"shard 2/3", "another study", "another-study", "braking-sweep"});
  other = s3;
  other.definition += " ";
  expect_error([&] { merge_results({s1, s2, other}); }, {"shard 3/3", "definition"});
  other = shard_of(whole, 2, 4);
  expect_error([&] { merge_results({s1, other}); }, {"shard 2/4", "another study"});
  expect_error([&] { merge_results({whole}); }, {"not a shard"});
  expect_error([&] { merge_results({}); }, {"no shards"});
}

TEST_F(ResultsIo, ReadErrorsNameTheFile) {
  const std::string missing = dir_ / "missing.h5";
  expect_error([&] { read_results(missing); }, {missing, "not found"});
  const std::string text = dir_ / "text.h5";
  std::ofstream(text) << "not hdf5";
  expect_error([&] { read_results(text); }, {text, "not an HDF5 file"});

  // A bed file is HDF5 but not a results file.
  const std::string bed_path = dir_ / "bed.h5";
  silodyn::dem::Bed bed;
  bed.tank_name = "box";
  silodyn::io::save_bed(bed_path, bed);
  expect_error([&] { read_results(bed_path); },
               {bed_path, "/format", "silodyn-bed", "silodyn-results"});

  const std::string path = dir_ / "results.h5";
  write_results(path, make_study(1));
  const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  const hid_t attr = H5Aopen(file, "format_version", H5P_DEFAULT);
  const int version = 2;
  EXPECT_GE(H5Awrite(attr, H5T_NATIVE_INT, &version), 0);
  H5Aclose(attr);
  H5Fclose(file);
  expect_error([&] { read_results(path); }, {path, "unsupported format_version 2"});
}

}  // namespace
