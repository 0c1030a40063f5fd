// Study results files (layout: schemas/results.md), through the HDF5 C API, its high-level
// dimension scales, and the helpers of hdf5_util.hpp.
//
// The same StudyRecord gives the same file, byte for byte: no object carries a timestamp,
// and everything is written in one fixed order. Groups track link creation order, so that
// read_results() returns cases, series and metrics in the order they were written.
#include "io/results.hpp"

#include <hdf5.h>
#include <hdf5_hl.h>
#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "core/core.hpp"
#include "io/hdf5_util.hpp"

namespace silodyn::io {
namespace {

namespace fs = std::filesystem;
using detail::Hid;
using detail::read_string_attr;
using detail::Site;
using detail::write_string_attr;

constexpr const char* kFormat = "silodyn-results";
constexpr uint64_t kFormatVersion = 1;
constexpr unsigned kDeflateLevel = 4;
// Target bytes per chunk of a time series (8192 rows of a 1-D float64 series).
constexpr size_t kChunkBytes = 64 * 1024;
// The fixed float64 fields of /study/summary after name and status, with their units.
constexpr std::pair<const char*, const char*> kSummaryFields[] = {
    {"wall_time_s", "s"}, {"particle_steps_per_s", "1/s"}, {"simulated_time_s", "s"}};
// A 2-D series `<name>` with column names has a string dimension scale `<name>` + this
// suffix beside it, attached to its dimension 1 (xarray needs a scale on every dimension).
constexpr const char* kColumnScaleSuffix = "_column";

std::string in_quotes(const std::string& s) {
  return "\"" + s + "\"";
}

std::string format_double(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

// ---- validation (before anything is created; again after reading) --------------------------

// A name that is safe as an HDF5 link name and inside a file name.
bool valid_name(const std::string& s) {
  if (s.empty() || s == "." || s == "..") return false;
  return std::all_of(s.begin(), s.end(), [](char ch) {
    return (ch >= 'A' && ch <= 'Z') || (ch >= 'a' && ch <= 'z') || (ch >= '0' && ch <= '9') ||
           ch == '.' || ch == '_' || ch == '-';
  });
}

}  // namespace

std::optional<ShardId> parse_shard(const std::string& s) {
  const size_t slash = s.find('/');
  const auto number = [](const std::string& t) -> std::optional<int> {
    if (t.empty() || t.size() > 9 ||
        !std::all_of(t.begin(), t.end(), [](char c) { return c >= '0' && c <= '9'; })) {
      return std::nullopt;
    }
    return std::stoi(t);
  };
  if (slash == std::string::npos) return std::nullopt;
  const auto i = number(s.substr(0, slash));
  const auto n = number(s.substr(slash + 1));
  if (!i || !n || *i < 1 || *i > *n) return std::nullopt;
  return ShardId{*i, *n};
}

namespace {

bool is_summary_field(const std::string& name) {
  if (name == "name" || name == "status") return true;
  return std::any_of(std::begin(kSummaryFields), std::end(kSummaryFields),
                     [&](const auto& f) { return name == f.first; });
}

template <class T>
void check_finite(const Site& site, const std::string& where, const std::vector<T>& v,
                  size_t cols) {
  for (size_t k = 0; k < v.size(); ++k) {
    if (!std::isfinite(v[k])) {
      site.fail(where + " row " + std::to_string(k / cols) +
                (cols > 1 ? " column " + std::to_string(k % cols) : "") + " is " +
                format_double(v[k]) + " (results hold finite numbers only)");
    }
  }
}

void validate_case(const Site& site, const CaseRecord& c,
                   std::map<std::string, std::string>& units) {
  const std::string w = "/cases/" + c.name;
  const std::string label = "case " + c.name + ": ";
  if (c.status != "ok" && c.status != "failed" && c.status != "cancelled" && c.status != "refused") {
    site.fail(label + "status " + in_quotes(c.status), "ok, failed, cancelled, refused");
  }
  const std::pair<const char*, double> numbers[] = {
      {"wall_time_s", c.wall_time_s},
      {"particle_steps_per_s", c.particle_steps_per_s},
      {"simulated_time_s", c.simulated_time_s}};
  for (const auto& [name, v] : numbers) {
    if (!std::isfinite(v)) site.fail(label + name + " is " + format_double(v), "finite");
  }
  check_finite(site, label + "dataset " + w + "/time", c.time, 1);
  std::set<std::string> seen;
  for (const Series& s : c.series) {
    const std::string ds = w + "/" + s.group + "/" + s.name;
    if (!valid_name(s.group) || s.group == "time" || s.group == "metrics" ||
        s.group == "snapshots") {
      site.fail(label + "series group " + in_quotes(s.group),
                "[A-Za-z0-9._-]+ other than time, metrics, snapshots");
    }
    if (!valid_name(s.name)) {
      site.fail(label + "series name " + in_quotes(s.name), "[A-Za-z0-9._-]+");
    }
    if (!seen.insert(s.group + "/" + s.name).second) site.fail(label + "two series " + ds);
    if (s.cols == 0) site.fail(label + "series " + ds + " has 0 columns");
    if (s.values.size() != c.time.size() * s.cols) {
      site.fail(label + "series " + ds + " has " + std::to_string(s.values.size()) +
                " values, not time rows x columns = " + std::to_string(c.time.size()) + " x " +
                std::to_string(s.cols));
    }
    if (!s.column_names.empty() && (s.cols == 1 || s.column_names.size() != s.cols)) {
      site.fail(label + "series " + ds + " has " + std::to_string(s.column_names.size()) +
                    " column names for " + std::to_string(s.cols) + " columns",
                "none, or one per column of a 2-D series");
    }
    check_finite(site, label + "dataset " + ds, s.values, s.cols);
  }
  for (const Series& s : c.series) {  // the column scales must not take a series' name
    const std::string scale = s.group + "/" + s.name + kColumnScaleSuffix;
    if (!s.column_names.empty() && seen.count(scale) != 0) {
      site.fail(label + "series " + w + "/" + scale + " has the name of the column scale of " +
                w + "/" + s.group + "/" + s.name);
    }
  }
  if (c.status != "ok" && !c.metrics.empty()) {
    site.fail(
        label + "status " + c.status + " but " + std::to_string(c.metrics.size()) + " metrics",
        "no metrics unless ok");
  }
  seen.clear();
  for (const Metric& m : c.metrics) {
    const std::string ds = w + "/metrics/" + m.name;
    if (!valid_name(m.name) || is_summary_field(m.name)) {
      site.fail(label + "metric name " + in_quotes(m.name),
                "[A-Za-z0-9._-]+ other than a fixed /study/summary field");
    }
    if (!seen.insert(m.name).second) site.fail(label + "two metrics " + m.name);
    if (!std::isfinite(m.value)) {
      site.fail(label + "dataset " + ds + " is " + format_double(m.value) +
                " (results hold finite numbers only)");
    }
    const auto [it, added] = units.emplace(m.name, m.units);
    if (!added && it->second != m.units) {
      site.fail(label + "metric " + m.name + " has units " + in_quotes(m.units) + " but " +
                in_quotes(it->second) + " in an earlier case");
    }
  }
  for (size_t k = 0; k < c.snapshots.size(); ++k) {
    const Snapshot& s = c.snapshots[k];
    const std::string g = w + "/snapshots/" + std::to_string(k);
    const size_t n = s.radius.size();
    if (s.position.size() != 3 * n || s.velocity.size() != 3 * n) {
      site.fail(label + "snapshot " + std::to_string(k) + " has " + std::to_string(n) +
                    " radii but " + std::to_string(s.position.size()) + " position and " +
                    std::to_string(s.velocity.size()) + " velocity values",
                "3 per particle");
    }
    if (!std::isfinite(s.time_s)) site.fail(label + g + " time_s is " + format_double(s.time_s));
    check_finite(site, label + "dataset " + g + "/position", s.position, 3);
    check_finite(site, label + "dataset " + g + "/velocity", s.velocity, 3);
    check_finite(site, label + "dataset " + g + "/radius", s.radius, 1);
  }
}

void validate(const Site& site, const StudyRecord& st) {
  if (st.case_count < 0 || st.cases.size() > static_cast<size_t>(st.case_count)) {
    site.fail(std::to_string(st.cases.size()) + " cases but case_count " +
              std::to_string(st.case_count));
  }
  std::optional<ShardId> shard;
  if (!st.shard.empty()) {
    shard = parse_shard(st.shard);
    if (!shard) site.fail("shard " + in_quotes(st.shard), "\"I/N\" with 1 <= I <= N, or \"\"");
  }
  std::set<std::string> names;
  std::map<std::string, std::string> units;
  int previous = -1;
  for (const CaseRecord& c : st.cases) {
    if (!valid_name(c.name)) site.fail("case name " + in_quotes(c.name), "[A-Za-z0-9._-]+");
    if (!names.insert(c.name).second) site.fail("two cases named " + c.name);
    if (c.index <= previous || c.index >= st.case_count) {
      site.fail("case " + c.name + " has index " + std::to_string(c.index) + " after index " +
                    std::to_string(previous),
                "increasing indices below case_count " + std::to_string(st.case_count));
    }
    previous = c.index;
    if (shard && c.index % shard->n != shard->i - 1) {
      site.fail("case " + c.name + " (index " + std::to_string(c.index) +
                ") does not belong to shard " + st.shard);
    }
    validate_case(site, c, units);
  }
}

// ---- writing -----------------------------------------------------------------------------

// Creation properties shared by every group (no timestamps, links in creation order).
Hid group_plist(const Site& site) {
  Hid gcpl = site.own(H5Pcreate(H5P_GROUP_CREATE), H5Pclose, "creating group properties");
  site.check(H5Pset_obj_track_times(gcpl.get(), false), "creating group properties");
  site.check(H5Pset_link_creation_order(gcpl.get(), H5P_CRT_ORDER_TRACKED | H5P_CRT_ORDER_INDEXED),
             "creating group properties");
  return gcpl;
}

Hid make_group(const Site& site, hid_t loc, const std::string& name, const std::string& where) {
  Hid gcpl = group_plist(site);
  return site.own(H5Gcreate2(loc, name.c_str(), H5P_DEFAULT, gcpl.get(), H5P_DEFAULT), H5Gclose,
                  "creating group " + where);
}

Hid dataset_plist(const Site& site, const std::string& step) {
  Hid dcpl = site.own(H5Pcreate(H5P_DATASET_CREATE), H5Pclose, step);
  site.check(H5Pset_obj_track_times(dcpl.get(), false), step);
  return dcpl;
}

// Dataset `name` of `loc` (full path `where`): `rows` x `cols` elements (cols = 1: 1-D),
// chunked along the rows (unlimited, so that 0 rows is valid) with shuffle and gzip.
Hid write_array(const Site& site, hid_t loc, const std::string& where, const std::string& name,
                hid_t file_type, hid_t mem_type, hsize_t rows, hsize_t cols, const void* data,
                const std::string& units) {
  const std::string step = "writing dataset " + where;
  const int rank = cols == 1 ? 1 : 2;
  const hsize_t dims[2] = {rows, cols};
  const hsize_t maxdims[2] = {H5S_UNLIMITED, cols};
  const hsize_t target = std::max<hsize_t>(1, kChunkBytes / (H5Tget_size(file_type) * cols));
  const hsize_t chunk[2] = {std::clamp<hsize_t>(rows, 1, target), cols};
  Hid space = site.own(H5Screate_simple(rank, dims, maxdims), H5Sclose, step);
  Hid dcpl = dataset_plist(site, step);
  site.check(H5Pset_chunk(dcpl.get(), rank, chunk), step + " (chunking)");
  site.check(H5Pset_shuffle(dcpl.get()), step + " (shuffle filter)");
  site.check(H5Pset_deflate(dcpl.get(), kDeflateLevel), step + " (gzip filter)");
  Hid dset = site.own(
      H5Dcreate2(loc, name.c_str(), file_type, space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
      H5Dclose, step + " (create)");
  if (rows > 0) {
    site.check(H5Dwrite(dset.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data), step);
  }
  write_string_attr(site, dset.get(), where + "/", "units", units);
  return dset;
}

void write_string_array_attr(const Site& site, hid_t loc, const std::string& where,
                             const char* name, const std::vector<std::string>& values) {
  const std::string step = "writing attribute " + where + name;
  std::vector<const char*> ptrs;
  for (const std::string& v : values) {
    if (v.find('\0') != std::string::npos) site.fail(where + name + " contains a NUL byte");
    ptrs.push_back(v.c_str());
  }
  Hid type = detail::make_string_type(site);
  const hsize_t n = values.size();
  Hid space = site.own(H5Screate_simple(1, &n, nullptr), H5Sclose, step);
  Hid attr = site.own(H5Acreate2(loc, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT),
                      H5Aclose, step);
  site.check(H5Awrite(attr.get(), type.get(), ptrs.data()), step);
}

void write_int_attr(const Site& site, hid_t loc, const std::string& where, const char* name,
                    int64_t value) {
  detail::write_scalar_attr(site, loc, where, name, H5T_STD_I32LE, H5T_NATIVE_INT64, &value);
}

void write_double_attr(const Site& site, hid_t loc, const std::string& where, const char* name,
                       double value) {
  detail::write_scalar_attr(site, loc, where, name, H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, &value);
}

// A scalar string dataset (variable-length UTF-8).
void write_string_dataset(const Site& site, hid_t loc, const std::string& where,
                          const std::string& name, const std::string& value) {
  const std::string step = "writing dataset " + where;
  if (value.find('\0') != std::string::npos) site.fail(where + " contains a NUL byte");
  Hid type = detail::make_string_type(site);
  Hid space = site.own(H5Screate(H5S_SCALAR), H5Sclose, step);
  Hid dcpl = dataset_plist(site, step);
  Hid dset = site.own(
      H5Dcreate2(loc, name.c_str(), type.get(), space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
      H5Dclose, step);
  const char* data = value.c_str();
  site.check(H5Dwrite(dset.get(), type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, &data), step);
}

// The column scale of 2-D series `series` (full path `where`): a 1-D string dataset
// `<name>_column` holding the column names, made a dimension scale of that name and attached
// to dimension 1 of the series.
void write_column_scale(const Site& site, hid_t loc, hid_t series, const std::string& where,
                        const std::string& series_name, const std::vector<std::string>& names) {
  const std::string name = series_name + kColumnScaleSuffix;
  const std::string step = "writing dataset " + where + kColumnScaleSuffix;
  std::vector<const char*> ptrs;
  for (const std::string& v : names) {
    if (v.find('\0') != std::string::npos) site.fail(where + "/columns contains a NUL byte");
    ptrs.push_back(v.c_str());
  }
  Hid type = detail::make_string_type(site);
  const hsize_t n = names.size();
  Hid space = site.own(H5Screate_simple(1, &n, nullptr), H5Sclose, step);
  Hid dcpl = dataset_plist(site, step);
  Hid dset = site.own(
      H5Dcreate2(loc, name.c_str(), type.get(), space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
      H5Dclose, step);
  site.check(H5Dwrite(dset.get(), type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, ptrs.data()), step);
  site.check(H5DSset_scale(dset.get(), name.c_str()),
             "making " + where + kColumnScaleSuffix + " a dimension scale");
  site.check(H5DSattach_scale(series, dset.get(), 1),
             "attaching " + where + kColumnScaleSuffix + " to dimension 1 of " + where);
}

std::string json_string(const std::string& s) {
  std::string out = "\"";
  for (const char ch : s) {
    const auto u = static_cast<unsigned char>(ch);
    if (ch == '"' || ch == '\\') {
      out += '\\';
      out += ch;
    } else if (u < 0x20) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\u%04x", u);
      out += buf;
    } else {
      out += ch;
    }
  }
  return out + "\"";
}

// /study/summary: one compound row per case; NaN where a case lacks a metric.
void write_summary(const Site& site, hid_t study, const StudyRecord& st) {
  const std::string step = "writing dataset /study/summary";
  std::vector<std::pair<std::string, std::string>> fields;  // float64 fields and their units
  for (const auto& [name, unit] : kSummaryFields) fields.emplace_back(name, unit);
  std::map<std::string, size_t> column;
  for (const CaseRecord& c : st.cases) {
    for (const Metric& m : c.metrics) {
      if (column.emplace(m.name, fields.size()).second) fields.emplace_back(m.name, m.units);
    }
  }
  // Row layout in memory: two string pointers, then the doubles.
  const size_t strings = 2 * sizeof(char*);
  const size_t row_size = strings + fields.size() * sizeof(double);
  const auto make_type = [&](hid_t f64) {
    Hid type = site.own(H5Tcreate(H5T_COMPOUND, row_size), H5Tclose, step);
    Hid str = detail::make_string_type(site);
    site.check(H5Tinsert(type.get(), "name", 0, str.get()), step);
    site.check(H5Tinsert(type.get(), "status", sizeof(char*), str.get()), step);
    for (size_t j = 0; j < fields.size(); ++j) {
      site.check(H5Tinsert(type.get(), fields[j].first.c_str(), strings + j * sizeof(double), f64),
                 step);
    }
    return type;
  };
  Hid mem_type = make_type(H5T_NATIVE_DOUBLE);
  Hid file_type = make_type(H5T_IEEE_F64LE);
  site.check(H5Tpack(file_type.get()), step);

  std::vector<unsigned char> rows(st.cases.size() * row_size);
  for (size_t r = 0; r < st.cases.size(); ++r) {
    const CaseRecord& c = st.cases[r];
    unsigned char* row = rows.data() + r * row_size;
    const char* name = c.name.c_str();
    const char* status = c.status.c_str();
    std::memcpy(row, &name, sizeof name);
    std::memcpy(row + sizeof(char*), &status, sizeof status);
    std::vector<double> v(fields.size(), std::numeric_limits<double>::quiet_NaN());
    v[0] = c.wall_time_s;
    v[1] = c.particle_steps_per_s;
    v[2] = c.simulated_time_s;
    for (const Metric& m : c.metrics) v[column.at(m.name)] = m.value;
    std::memcpy(row + strings, v.data(), v.size() * sizeof(double));
  }
  const hsize_t n = st.cases.size();
  Hid space = site.own(H5Screate_simple(1, &n, nullptr), H5Sclose, step);
  Hid dcpl = dataset_plist(site, step);
  Hid dset = site.own(H5Dcreate2(study, "summary", file_type.get(), space.get(), H5P_DEFAULT,
                                 dcpl.get(), H5P_DEFAULT),
                      H5Dclose, step);
  if (n > 0) {
    site.check(H5Dwrite(dset.get(), mem_type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, rows.data()),
               step);
  }
  std::string units = "{";
  for (const auto& [name, unit] : fields) {
    units += (units.size() > 1 ? ", " : "") + json_string(name) + ": " + json_string(unit);
  }
  write_string_attr(site, dset.get(), "/study/summary/", "units", units + "}");
}

void write_case(const Site& site, hid_t cases, const CaseRecord& c) {
  const std::string w = "/cases/" + c.name;
  Hid group = make_group(site, cases, c.name, w);
  const hid_t g = group.get();
  const std::string wa = w + "/";
  write_int_attr(site, g, wa, "index", c.index);
  write_string_attr(site, g, wa, "status", c.status);
  write_string_attr(site, g, wa, "error", c.error);
  write_string_attr(site, g, wa, "parameters", c.parameters);
  write_string_attr(site, g, wa, "scene", c.scene);
  write_string_attr(site, g, wa, "components", c.components);
  write_double_attr(site, g, wa, "wall_time_s", c.wall_time_s);
  write_double_attr(site, g, wa, "maneuver_wall_time_s", c.maneuver_wall_time_s);
  write_double_attr(site, g, wa, "particle_steps_per_s", c.particle_steps_per_s);
  write_double_attr(site, g, wa, "simulated_time_s", c.simulated_time_s);
  detail::write_scalar_attr(site, g, wa, "particles", H5T_STD_U64LE, H5T_NATIVE_UINT64,
                            &c.particles);

  const hsize_t rows = c.time.size();
  Hid time = write_array(site, g, w + "/time", "time", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, rows, 1,
                         c.time.data(), "s");
  site.check(H5DSset_scale(time.get(), "time"), "making " + w + "/time a dimension scale");

  // Series groups in first-appearance order, each created once.
  std::vector<std::pair<std::string, Hid>> groups;
  for (const Series& s : c.series) {
    auto it = std::find_if(groups.begin(), groups.end(),
                           [&](const auto& entry) { return entry.first == s.group; });
    if (it == groups.end()) {
      groups.emplace_back(s.group, make_group(site, g, s.group, w + "/" + s.group));
      it = groups.end() - 1;
    }
    const std::string ds = w + "/" + s.group + "/" + s.name;
    Hid dset = write_array(site, it->second.get(), ds, s.name, H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE,
                           rows, s.cols, s.values.data(), s.units);
    write_string_attr(site, dset.get(), ds + "/", "description", s.description);
    if (!s.column_names.empty()) {
      write_string_array_attr(site, dset.get(), ds + "/", "columns", s.column_names);
    }
    site.check(H5DSattach_scale(dset.get(), time.get(), 0),
               "attaching " + w + "/time to dimension 0 of " + ds);
    if (!s.column_names.empty()) {
      write_column_scale(site, it->second.get(), dset.get(), ds, s.name, s.column_names);
    }
  }
  groups.clear();

  if (!c.metrics.empty()) {
    Hid metrics = make_group(site, g, "metrics", w + "/metrics");
    for (const Metric& m : c.metrics) {
      const std::string ds = w + "/metrics/" + m.name;
      const std::string step = "writing dataset " + ds;
      Hid space = site.own(H5Screate(H5S_SCALAR), H5Sclose, step);
      Hid dcpl = dataset_plist(site, step);
      Hid dset = site.own(H5Dcreate2(metrics.get(), m.name.c_str(), H5T_IEEE_F64LE, space.get(),
                                     H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
                          H5Dclose, step);
      site.check(H5Dwrite(dset.get(), H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, &m.value),
                 step);
      write_string_attr(site, dset.get(), ds + "/", "units", m.units);
      write_string_attr(site, dset.get(), ds + "/", "description", m.description);
    }
  }

  if (!c.snapshots.empty()) {
    Hid snapshots = make_group(site, g, "snapshots", w + "/snapshots");
    for (size_t k = 0; k < c.snapshots.size(); ++k) {
      const Snapshot& s = c.snapshots[k];
      const std::string sw = w + "/snapshots/" + std::to_string(k);
      Hid snap = make_group(site, snapshots.get(), std::to_string(k), sw);
      write_double_attr(site, snap.get(), sw + "/", "time_s", s.time_s);
      const hsize_t n = s.radius.size();
      const hid_t f32 = H5T_IEEE_F32LE;
      const hid_t flt = H5T_NATIVE_FLOAT;
      write_array(site, snap.get(), sw + "/position", "position", f32, flt, n, 3, s.position.data(),
                  "m");
      write_array(site, snap.get(), sw + "/velocity", "velocity", f32, flt, n, 3, s.velocity.data(),
                  "m/s");
      write_array(site, snap.get(), sw + "/radius", "radius", f32, flt, n, 1, s.radius.data(), "m");
    }
  }
}

// An analysis group: its path's groups are created where missing, then the attributes.
void write_attribute_group(const Site& site, hid_t root, const AttributeGroup& g) {
  if (g.path.size() < 2 || g.path[0] != '/' || g.path.rfind("/cases", 0) == 0 || g.path.rfind("/study", 0) == 0)
    site.fail("analysis group " + in_quotes(g.path), "an absolute path outside /cases and /study");
  std::vector<Hid> chain;
  hid_t loc = root;
  std::string where;
  size_t start = 1;
  while (start <= g.path.size()) {
    const size_t end = std::min(g.path.find('/', start), g.path.size());
    const std::string name = g.path.substr(start, end - start);
    if (name.empty() || !valid_name(name)) site.fail("analysis group " + in_quotes(g.path), "names [A-Za-z0-9._-]+");
    where += "/" + name;
    const htri_t exists = H5Lexists(loc, name.c_str(), H5P_DEFAULT);
    site.check(exists, "looking up " + where);
    chain.push_back(exists > 0 ? site.own(H5Gopen2(loc, name.c_str(), H5P_DEFAULT), H5Gclose, "opening " + where)
                               : make_group(site, loc, name, where));
    loc = chain.back().get();
    start = end + 1;
  }
  for (const auto& [k, v] : g.text) write_string_attr(site, loc, where + "/", k.c_str(), v);
  for (const auto& [k, v] : g.numbers) {
    if (!std::isfinite(v)) site.fail(where + "/" + k + " is not finite", "finite numbers");
    write_double_attr(site, loc, where + "/", k.c_str(), v);
  }
}

void write_results_file(const Site& site, const std::string& file_path, const StudyRecord& st) {
  // SEMI: closing the file fails (rather than silently staying open) if a handle is left.
  Hid fapl = site.own(H5Pcreate(H5P_FILE_ACCESS), H5Pclose, "creating file access properties");
  site.check(H5Pset_fclose_degree(fapl.get(), H5F_CLOSE_SEMI), "creating file access properties");
  Hid fcpl = site.own(H5Pcreate(H5P_FILE_CREATE), H5Pclose, "creating file properties");
  site.check(H5Pset_obj_track_times(fcpl.get(), false), "creating file properties");
  site.check(H5Pset_link_creation_order(fcpl.get(), H5P_CRT_ORDER_TRACKED | H5P_CRT_ORDER_INDEXED),
             "creating file properties");
  Hid file = site.own(H5Fcreate(file_path.c_str(), H5F_ACC_TRUNC, fcpl.get(), fapl.get()), H5Fclose,
                      "creating temporary file " + file_path);
  const hid_t root = file.get();
  write_string_attr(site, root, "/", "format", kFormat);
  write_int_attr(site, root, "/", "format_version", kFormatVersion);
  write_string_attr(site, root, "/", "silodyn_version", st.silodyn_version);
  write_string_attr(site, root, "/", "created_utc", st.created_utc);
  write_string_attr(site, root, "/", "study_name", st.name);
  write_int_attr(site, root, "/", "case_count", st.case_count);
  if (!st.shard.empty()) write_string_attr(site, root, "/", "shard", st.shard);
  {
    Hid study = make_group(site, root, "study", "/study");
    write_string_dataset(site, study.get(), "/study/definition", "definition", st.definition);
    write_summary(site, study.get(), st);
  }
  {
    Hid cases = make_group(site, root, "cases", "/cases");
    for (const CaseRecord& c : st.cases) write_case(site, cases.get(), c);
  }
  for (const AttributeGroup& g : st.extra) write_attribute_group(site, root, g);
  site.check(file.close(), "closing (flushing) temporary file " + file_path);
}

std::string xml_escape(const std::string& s) {
  std::string out;
  for (const char ch : s) {
    switch (ch) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      default:
        out += ch;
    }
  }
  return out;
}

// XDMF 3: a temporal collection of the case's snapshots, as points with radius and velocity,
// whose data items point into the results file `h5_name` (a file name beside the .xmf).
std::string xdmf_text(const std::string& h5_name, const CaseRecord& c) {
  const std::string file = xml_escape(h5_name);
  std::string x =
      "<?xml version=\"1.0\" ?>\n"
      "<Xdmf Version=\"3.0\">\n"
      "  <Domain>\n"
      "    <Grid Name=\"" +
      c.name + "\" GridType=\"Collection\" CollectionType=\"Temporal\">\n";
  for (size_t k = 0; k < c.snapshots.size(); ++k) {
    const std::string n = std::to_string(c.snapshots[k].radius.size());
    const std::string at = file + ":/cases/" + c.name + "/snapshots/" + std::to_string(k) + "/";
    const auto item = [&](const std::string& dims, const std::string& name) {
      return "<DataItem Dimensions=\"" + dims +
             "\" NumberType=\"Float\" Precision=\"4\" Format=\"HDF\">" + at + name + "</DataItem>";
    };
    x += "      <Grid Name=\"" + std::to_string(k) +
         "\" GridType=\"Uniform\">\n"
         "        <Time Value=\"" +
         format_double(c.snapshots[k].time_s) +
         "\"/>\n"
         "        <Topology TopologyType=\"Polyvertex\" NumberOfElements=\"" +
         n +
         "\" NodesPerElement=\"1\"/>\n"
         "        <Geometry GeometryType=\"XYZ\">\n"
         "          " +
         item(n + " 3", "position") +
         "\n"
         "        </Geometry>\n"
         "        <Attribute Name=\"radius\" AttributeType=\"Scalar\" Center=\"Node\">\n"
         "          " +
         item(n, "radius") +
         "\n"
         "        </Attribute>\n"
         "        <Attribute Name=\"velocity\" AttributeType=\"Vector\" Center=\"Node\">\n"
         "          " +
         item(n + " 3", "velocity") +
         "\n"
         "        </Attribute>\n"
         "      </Grid>\n";
  }
  return x + "    </Grid>\n  </Domain>\n</Xdmf>\n";
}

// Files written under temporary names (detail::temp_path, in the final directory) and
// renamed into place by commit(); whatever was not renamed is removed on destruction.
class AtomicFiles {
 public:
  explicit AtomicFiles(const Site& site) : site_(site) {}
  AtomicFiles(const AtomicFiles&) = delete;
  AtomicFiles& operator=(const AtomicFiles&) = delete;
  ~AtomicFiles() {
    for (const auto& f : files_) {
      std::error_code ignored;
      if (!f.renamed) fs::remove(f.tmp, ignored);
    }
  }

  // The temporary name to write `final_path` under.
  const std::string& add(const std::string& final_path) {
    files_.push_back({final_path, detail::temp_path(final_path), false});
    return files_.back().tmp;
  }

  // fsyncs every file, then renames each into place, in the order added.
  void commit() {
    for (const auto& f : files_) {
      if (const int err = detail::sync_path(f.tmp, false); err != 0) {
        site_.fail("syncing temporary file " + f.tmp + " to disk failed: " + std::strerror(err));
      }
    }
    for (auto& f : files_) {
      std::error_code ec;
      fs::rename(f.tmp, f.final_path, ec);
      if (ec) site_.fail("renaming " + f.tmp + " to " + f.final_path + " failed: " + ec.message());
      f.renamed = true;
    }
    // Make the renames durable. Best effort: the files are complete and in place already.
    detail::sync_parent(site_.path());
  }

 private:
  struct File {
    std::string final_path, tmp;
    bool renamed;
  };
  const Site& site_;
  std::vector<File> files_;
};

// ---- reading -----------------------------------------------------------------------------

bool has_link(const Site& site, hid_t loc, const std::string& name, const std::string& where) {
  const htri_t exists = H5Lexists(loc, name.c_str(), H5P_DEFAULT);
  if (exists < 0) site.hdf5_fail("looking for " + where);
  return exists > 0;
}

Hid open_group(const Site& site, hid_t loc, const std::string& name, const std::string& where) {
  if (!has_link(site, loc, name, where)) site.fail("missing group " + where);
  return site.own(H5Gopen2(loc, name.c_str(), H5P_DEFAULT), H5Gclose, "opening group " + where);
}

// The names of a group's links, in creation order when the group tracks it (ours do), else
// in name order.
std::vector<std::string> link_names(const Site& site, hid_t group, const std::string& where) {
  const std::string step = "listing group " + where;
  H5G_info_t info;
  site.check(H5Gget_info(group, &info), step);
  Hid gcpl = site.own(H5Gget_create_plist(group), H5Pclose, step);
  unsigned flags = 0;
  site.check(H5Pget_link_creation_order(gcpl.get(), &flags), step);
  const H5_index_t index = (flags & H5P_CRT_ORDER_INDEXED) ? H5_INDEX_CRT_ORDER : H5_INDEX_NAME;
  std::vector<std::string> names;
  for (hsize_t i = 0; i < info.nlinks; ++i) {
    const ssize_t len =
        H5Lget_name_by_idx(group, ".", index, H5_ITER_INC, i, nullptr, 0, H5P_DEFAULT);
    if (len < 0) site.hdf5_fail(step);
    std::string name(static_cast<size_t>(len) + 1, '\0');
    if (H5Lget_name_by_idx(group, ".", index, H5_ITER_INC, i, name.data(), name.size(),
                           H5P_DEFAULT) < 0) {
      site.hdf5_fail(step);
    }
    name.resize(static_cast<size_t>(len));
    names.push_back(std::move(name));
  }
  return names;
}

double read_double_attr(const Site& site, hid_t loc, const std::string& where, const char* name) {
  Hid attr = detail::open_attr(site, loc, where, name);
  const std::string step = "reading attribute " + where + name;
  Hid type = site.own(H5Aget_type(attr.get()), H5Tclose, step);
  const H5T_class_t cls = H5Tget_class(type.get());
  if (cls != H5T_FLOAT && cls != H5T_INTEGER) {
    site.fail("attribute " + where + name + " is not a number");
  }
  double value = 0;
  site.check(H5Aread(attr.get(), H5T_NATIVE_DOUBLE, &value), step);
  return value;
}

int read_int(const Site& site, hid_t loc, const std::string& where, const char* name) {
  const int64_t v = detail::read_int_attr(site, loc, where, name);
  if (v < std::numeric_limits<int>::min() || v > std::numeric_limits<int>::max()) {
    site.fail("attribute " + where + name + " is " + std::to_string(v) + ", out of range");
  }
  return static_cast<int>(v);
}

std::vector<std::string> read_string_array_attr(const Site& site, hid_t loc,
                                                const std::string& where, const char* name) {
  const std::string step = "reading attribute " + where + name;
  Hid attr = site.own(H5Aopen(loc, name, H5P_DEFAULT), H5Aclose, step);
  Hid space = site.own(H5Aget_space(attr.get()), H5Sclose, step);
  const hssize_t count = H5Sget_simple_extent_npoints(space.get());
  Hid file_type = site.own(H5Aget_type(attr.get()), H5Tclose, step);
  if (count < 0 || H5Tget_class(file_type.get()) != H5T_STRING) {
    site.fail("attribute " + where + name + " is not an array of strings");
  }
  const size_t n = static_cast<size_t>(count);
  const H5T_cset_t cset = H5Tget_cset(file_type.get());
  std::vector<std::string> out;
  if (H5Tis_variable_str(file_type.get()) > 0) {
    Hid mem_type = detail::make_string_type(site, cset);
    std::vector<char*> raw(n, nullptr);
    const herr_t status = H5Aread(attr.get(), mem_type.get(), raw.data());
    for (char* p : raw) {
      if (status >= 0) out.emplace_back(p != nullptr ? p : "");
      H5free_memory(p);
    }
    site.check(status, step);
  } else {  // fixed-length, as other writers may produce
    const size_t size = H5Tget_size(file_type.get());
    Hid mem_type = site.own(H5Tcopy(H5T_C_S1), H5Tclose, step);
    site.check(H5Tset_size(mem_type.get(), size), step);
    site.check(H5Tset_strpad(mem_type.get(), H5T_STR_NULLPAD), step);
    site.check(H5Tset_cset(mem_type.get(), cset), step);
    std::vector<char> buf(n * size);
    site.check(H5Aread(attr.get(), mem_type.get(), buf.data()), step);
    for (size_t i = 0; i < n; ++i) {
      const char* p = buf.data() + i * size;
      out.emplace_back(p, std::find(p, p + size, '\0'));
    }
  }
  return out;
}

// Reads a floating-point dataset of rank 0, 1 (cols = 1) or 2 as `T`; returns rows and cols.
template <class T>
std::pair<size_t, size_t> read_array(const Site& site, hid_t dset, const std::string& where,
                                     std::vector<T>& out) {
  Hid type = site.own(H5Dget_type(dset), H5Tclose, "reading the type of " + where);
  if (H5Tget_class(type.get()) != H5T_FLOAT) {
    site.fail("dataset " + where + " has the wrong element type", "floating point");
  }
  Hid space = site.own(H5Dget_space(dset), H5Sclose, "reading the shape of " + where);
  const int rank = H5Sget_simple_extent_ndims(space.get());
  if (rank < 0 || rank > 2) {
    site.fail("dataset " + where + " has rank " + std::to_string(rank), "0 to 2");
  }
  hsize_t dims[2] = {1, 1};  // a scalar is one row of one column
  if (rank > 0) H5Sget_simple_extent_dims(space.get(), dims, nullptr);
  if (dims[1] == 0 || dims[0] > std::numeric_limits<size_t>::max() / sizeof(T) / dims[1]) {
    site.fail("dataset " + where + " has a bad shape");
  }
  detail::check_stored(site, dset, where, double(dims[0]) * double(dims[1]) * double(H5Tget_size(type.get())));
  out.resize(static_cast<size_t>(dims[0] * dims[1]));
  const hid_t mem = sizeof(T) == sizeof(float) ? H5T_NATIVE_FLOAT : H5T_NATIVE_DOUBLE;
  if (!out.empty()) {
    site.check(H5Dread(dset, mem, H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()),
               "reading dataset " + where);
  }
  return {static_cast<size_t>(dims[0]), static_cast<size_t>(dims[1])};
}

Hid open_dataset(const Site& site, hid_t loc, const std::string& name, const std::string& where) {
  if (!has_link(site, loc, name, where)) site.fail("missing dataset " + where);
  return site.own(H5Dopen2(loc, name.c_str(), H5P_DEFAULT), H5Dclose, "opening dataset " + where);
}

// An optional string attribute ("" when absent).
std::string read_optional_string(const Site& site, hid_t loc, const std::string& where,
                                 const char* name) {
  return detail::has_attr(site, loc, where, name) ? read_string_attr(site, loc, where, name) : "";
}

CaseRecord read_case(const Site& site, hid_t cases, const std::string& name) {
  const std::string w = "/cases/" + name;
  const std::string wa = w + "/";
  Hid group = open_group(site, cases, name, w);
  const hid_t g = group.get();
  CaseRecord c;
  c.name = name;
  c.index = read_int(site, g, wa, "index");
  c.status = read_string_attr(site, g, wa, "status");
  c.error = read_string_attr(site, g, wa, "error");
  c.parameters = read_string_attr(site, g, wa, "parameters");
  c.scene = read_string_attr(site, g, wa, "scene");
  c.components = read_string_attr(site, g, wa, "components");
  c.wall_time_s = read_double_attr(site, g, wa, "wall_time_s");
  // (files written before session 26 have no maneuver_wall_time_s: 0)
  c.maneuver_wall_time_s = H5Aexists(g, "maneuver_wall_time_s") > 0 ? read_double_attr(site, g, wa, "maneuver_wall_time_s") : 0.0;
  c.particle_steps_per_s = read_double_attr(site, g, wa, "particle_steps_per_s");
  c.simulated_time_s = read_double_attr(site, g, wa, "simulated_time_s");
  c.particles = detail::read_uint_attr(site, g, wa, "particles");
  {
    Hid time = open_dataset(site, g, "time", w + "/time");
    if (read_array(site, time.get(), w + "/time", c.time).second != 1) {
      site.fail("dataset " + w + "/time is not one-dimensional");
    }
  }
  for (const std::string& child : link_names(site, g, w)) {
    const std::string cw = w + "/" + child;
    if (child == "time") continue;
    Hid sub = open_group(site, g, child, cw);
    if (child == "metrics") {
      for (const std::string& m : link_names(site, sub.get(), cw)) {
        const std::string ds = cw + "/" + m;
        Hid dset = open_dataset(site, sub.get(), m, ds);
        std::vector<double> v;
        read_array(site, dset.get(), ds, v);  // a scalar reads as one value
        if (v.size() != 1) site.fail("dataset " + ds + " is not a single value");
        c.metrics.push_back({m, v[0], read_string_attr(site, dset.get(), ds + "/", "units"),
                             read_optional_string(site, dset.get(), ds + "/", "description")});
      }
    } else if (child == "snapshots") {
      const size_t count = link_names(site, sub.get(), cw).size();
      for (size_t k = 0; k < count; ++k) {
        const std::string sw = cw + "/" + std::to_string(k);
        Hid snap = open_group(site, sub.get(), std::to_string(k), sw);
        Snapshot s;
        s.time_s = read_double_attr(site, snap.get(), sw + "/", "time_s");
        const std::pair<const char*, std::vector<float>*> arrays[] = {
            {"position", &s.position}, {"velocity", &s.velocity}, {"radius", &s.radius}};
        for (const auto& [an, vec] : arrays) {
          Hid dset = open_dataset(site, snap.get(), an, sw + "/" + an);
          read_array(site, dset.get(), sw + "/" + an, *vec);
        }
        c.snapshots.push_back(std::move(s));
      }
    } else {
      for (const std::string& sn : link_names(site, sub.get(), cw)) {
        const std::string ds = cw + "/" + sn;
        Hid dset = open_dataset(site, sub.get(), sn, ds);
        // A dimension scale (the `<name>_column` labels of a 2-D series) is not a series.
        const htri_t is_scale = H5DSis_scale(dset.get());
        if (is_scale < 0) site.hdf5_fail("checking whether " + ds + " is a dimension scale");
        if (is_scale > 0) continue;
        Series s;
        s.group = child;
        s.name = sn;
        const auto [rows, cols] = read_array(site, dset.get(), ds, s.values);
        s.cols = cols;
        if (rows != c.time.size()) {
          site.fail("dataset " + ds + " has " + std::to_string(rows) + " rows but " + w +
                    "/time has " + std::to_string(c.time.size()));
        }
        s.units = read_string_attr(site, dset.get(), ds + "/", "units");
        s.description = read_optional_string(site, dset.get(), ds + "/", "description");
        if (detail::has_attr(site, dset.get(), ds + "/", "columns")) {
          s.column_names = read_string_array_attr(site, dset.get(), ds + "/", "columns");
        }
        c.series.push_back(std::move(s));
      }
    }
  }
  return c;
}

StudyRecord read_results_file(const Site& site) {
  Hid file = site.own(H5Fopen(site.path().c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose,
                      "opening the file");
  const hid_t root = file.get();
  detail::check_format(site, root, kFormat, kFormatVersion, "results");
  StudyRecord st;
  st.silodyn_version = read_string_attr(site, root, "/", "silodyn_version");
  st.created_utc = read_string_attr(site, root, "/", "created_utc");
  st.name = read_string_attr(site, root, "/", "study_name");
  st.case_count = read_int(site, root, "/", "case_count");
  st.shard = read_optional_string(site, root, "/", "shard");
  {
    Hid study = open_group(site, root, "study", "/study");
    Hid def = open_dataset(site, study.get(), "definition", "/study/definition");
    st.definition = detail::read_string(site, def.get(), true, "reading dataset /study/definition");
  }
  Hid cases = open_group(site, root, "cases", "/cases");
  for (const std::string& name : link_names(site, cases.get(), "/cases")) {
    st.cases.push_back(read_case(site, cases.get(), name));
  }
  std::stable_sort(st.cases.begin(), st.cases.end(),
                   [](const CaseRecord& a, const CaseRecord& b) { return a.index < b.index; });
  return st;
}

// "1, 4, 7" (at most the first 8, then "...").
std::string index_list(const std::vector<int>& v) {
  std::string out;
  for (size_t k = 0; k < v.size() && k < 8; ++k) out += (k ? ", " : "") + std::to_string(v[k]);
  return v.size() > 8 ? out + ", ..." : out;
}

}  // namespace

int remove_stale_temporaries(const std::string& path) {
  namespace fs = std::filesystem;
  char host[64] = "host";
  if (::gethostname(host, sizeof host - 1) != 0) std::snprintf(host, sizeof host, "host");
  host[sizeof host - 1] = 0;
  const fs::path p(path);
  const fs::path dir = p.parent_path().empty() ? fs::path(".") : p.parent_path();
  const std::string stem = p.stem().string(), name = p.filename().string(), tag = std::string(".tmp.") + host + ".";
  int removed = 0;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string f = it->path().filename().string();
    // ".<name>.tmp.<host>.<pid>.<n>" or ".<stem>.<case>.xmf.tmp.<host>.<pid>.<n>"
    const size_t at = f.find(tag);
    if (f.size() < 2 || f[0] != '.' || at == std::string::npos) continue;
    const std::string target = f.substr(1, at - 1);
    const bool ours = target == name || (target.rfind(stem + ".", 0) == 0 && target.size() > 4 &&
                                         target.compare(target.size() - 4, 4, ".xmf") == 0);
    if (!ours) continue;
    const std::string rest = f.substr(at + tag.size());  // "<pid>.<n>"
    const size_t dot = rest.find('.');
    if (dot == 0 || dot == std::string::npos || rest.find_first_not_of("0123456789.") != std::string::npos) continue;
    const long pid = std::strtol(rest.substr(0, dot).c_str(), nullptr, 10);
    if (pid <= 0 || pid == long(::getpid()) || ::kill(pid_t(pid), 0) == 0 || errno != ESRCH) continue;
    std::error_code rm;
    if (it->is_regular_file(rm) && fs::remove(it->path(), rm)) ++removed;
  }
  return removed;
}

void write_results(const std::string& path, const StudyRecord& study) {
  const detail::QuietHdf5 quiet;
  const Site site(path);
  validate(site, study);
  AtomicFiles files(site);
  write_results_file(site, files.add(path), study);
  const fs::path p(path);
  for (const CaseRecord& c : study.cases) {
    if (c.snapshots.empty()) continue;
    const std::string xmf =
        (p.parent_path() / (p.stem().string() + "." + c.name + ".xmf")).string();
    const std::string& tmp = files.add(xmf);
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    out << xdmf_text(p.filename().string(), c);
    out.close();
    if (!out) site.fail("writing temporary XDMF file " + tmp + " failed");
  }
  files.commit();
}

StudyRecord read_results(const std::string& path) {
  const detail::QuietHdf5 quiet;
  const Site site(path);
  detail::check_is_hdf5_file(site, "results");
  StudyRecord st = detail::read_guarded(site, [&] { return read_results_file(site); });
  validate(site, st);
  return st;
}

StudyRecord merge_results(const std::vector<StudyRecord>& shards, const std::vector<std::string>& sources) {
  const std::string where = "merging shards";
  const auto fail = [&](const std::string& what) { throw Error(where, what, ""); };
  if (shards.empty()) fail("no shards given");
  const StudyRecord& first = shards.front();
  std::optional<ShardId> first_id;
  std::vector<const CaseRecord*> by_index;
  std::vector<std::string> shard_of;  // the shard each case came from
  std::set<std::string> shards_seen;
  // a shard by its file where the caller knows it: "a.h5 (shard 1/3, study "x")"
  const auto named = [&](size_t i, const std::string& text) {
    return i < sources.size() ? sources[i] + " (" + text + ")" : text;
  };
  for (size_t si = 0; si < shards.size(); ++si) {
    const StudyRecord& s = shards[si];
    const std::optional<ShardId> id = parse_shard(s.shard);
    const std::string label = named(si, "shard " + (s.shard.empty() ? std::string("\"\"") : s.shard) +
                                            ", study " + in_quotes(s.name));
    if (!id) fail(label + " is not a shard file (shard attribute \"I/N\" expected)");
    if (!first_id) {
      first_id = id;
      by_index.assign(static_cast<size_t>(std::max(0, first.case_count)), nullptr);
      shard_of.assign(by_index.size(), "");
    }
    const std::string theirs = sources.empty() ? "shard " + first.shard + "'s" : sources[0] + "'s";
    if (s.name != first.name) {
      fail(label + " is from another study than " + theirs + " " + in_quotes(first.name));
    }
    if (s.definition != first.definition) {
      fail(label + " is from another study: its definition differs from " + theirs);
    }
    if (s.case_count != first.case_count || id->n != first_id->n) {
      fail(label + " is from another study: " + std::to_string(s.case_count) + " cases in " +
           std::to_string(id->n) + " shards, but " + theirs + " are " +
           std::to_string(first.case_count) + " in " + std::to_string(first_id->n));
    }
    if (!shards_seen.insert(s.shard).second) fail("shard " + s.shard + " is given twice");
    for (const CaseRecord& c : s.cases) {
      if (c.index < 0 || c.index >= first.case_count || c.index % id->n != id->i - 1) {
        fail("case " + std::to_string(c.index) + " (" + c.name + ") does not belong in shard " +
             s.shard);
      }
      const auto k = static_cast<size_t>(c.index);
      if (by_index[k] != nullptr) {
        fail("case " + std::to_string(c.index) + " is in shard " + shard_of[k] + " and in shard " +
             s.shard);
      }
      by_index[k] = &c;
      shard_of[k] = s.shard;
    }
  }
  for (int i = 1; i <= first_id->n; ++i) {
    std::vector<int> missing;
    for (int k = i - 1; k < first.case_count; k += first_id->n) {
      if (by_index[static_cast<size_t>(k)] == nullptr) missing.push_back(k);
    }
    if (missing.empty()) continue;
    const std::string id = std::to_string(i) + "/" + std::to_string(first_id->n);
    if (shards_seen.count(id) == 0) {
      fail("shard " + id + " is missing (cases " + index_list(missing) + ")");
    }
    fail("shard " + id + " lacks case " + index_list(missing));
  }
  StudyRecord out;
  out.name = first.name;
  out.definition = first.definition;
  out.silodyn_version = first.silodyn_version;
  out.case_count = first.case_count;
  for (const StudyRecord& s : shards) out.created_utc = std::max(out.created_utc, s.created_utc);
  for (const CaseRecord* c : by_index) out.cases.push_back(*c);
  return out;
}

}  // namespace silodyn::io
