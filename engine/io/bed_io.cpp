// Settled-bed HDF5 files (layout: engine/io/README.md), through the HDF5 C API and the
// helpers of hdf5_util.hpp (owned handles, checked calls, errors that name the file).
#include <hdf5.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "core/core.hpp"
#include "io/hdf5_util.hpp"
#include "io/io.hpp"

namespace silodyn::io {
namespace {

using detail::Hid;
using detail::read_string_attr;
using detail::read_uint_attr;
using detail::Site;
using detail::write_string_attr;

constexpr const char* kFormat = "silodyn-bed";
// 2: the contact history (/contacts); files of version 1 have none and are still read.
constexpr uint32_t kFormatVersion = 2;
constexpr uint32_t kOldestFormatVersion = 1;
// Rows per chunk of a particle dataset: 16384 x 3 doubles = 384 KiB, inside HDF5's default
// 1 MiB chunk cache.
constexpr hsize_t kChunkRows = 16384;
constexpr unsigned kDeflateLevel = 4;

std::string format_double(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

bool all_finite(double a, double b, double c) {
  return std::isfinite(a) && std::isfinite(b) && std::isfinite(c);
}

// The checks shared by save and load: one length for every per-particle vector, material
// indices in range, finite kinematics, positive finite radii and densities.
void validate(const Site& site, const dem::Bed& b) {
  const size_t n = b.x.size();
  const std::pair<const char*, size_t> lengths[] = {
      {"y", b.y.size()},           {"z", b.z.size()},
      {"vx", b.vx.size()},         {"vy", b.vy.size()},
      {"vz", b.vz.size()},         {"wx", b.wx.size()},
      {"wy", b.wy.size()},         {"wz", b.wz.size()},
      {"radius", b.radius.size()}, {"material", b.material.size()}};
  for (const auto& [name, len] : lengths) {
    if (len != n) {
      site.fail("bed has " + std::to_string(n) + " particles in x but " + std::to_string(len) +
                    " in " + name,
                "every per-particle vector of the same length");
    }
  }
  const size_t k = b.densities.size();
  for (size_t m = 0; m < k; ++m) {
    if (!(std::isfinite(b.densities[m]) && b.densities[m] > 0.0)) {
      site.fail("material " + std::to_string(m) + " has density " + format_double(b.densities[m]) +
                    " kg/m^3",
                "positive and finite");
    }
  }
  const size_t np = b.pair_first.size(), nw = b.wall_particle.size();
  if (b.pair_second.size() != np || b.pair_spring.size() != 3 * np ||
      (!b.pair_rolling.empty() && b.pair_rolling.size() != 3 * np)) {
    site.fail("the bed's pair contacts have lists of different lengths",
              "one first and second index and 3 spring components per pair");
  }
  if (b.wall_element.size() != nw || b.wall_spring.size() != 3 * nw ||
      (!b.wall_rolling.empty() && b.wall_rolling.size() != 3 * nw)) {
    site.fail("the bed's wall contacts have lists of different lengths",
              "one particle and element index and 3 spring components per contact");
  }
  for (size_t q = 0; q < np; ++q) {
    if (!(b.pair_first[q] < b.pair_second[q] && b.pair_second[q] < n)) {
      site.fail("pair contact " + std::to_string(q) + " joins particles " + std::to_string(b.pair_first[q]) +
                    " and " + std::to_string(b.pair_second[q]),
                "first < second < particle_count");
    }
  }
  for (size_t q = 0; q < nw; ++q) {
    if (b.wall_particle[q] >= n) {
      site.fail("wall contact " + std::to_string(q) + " has particle " + std::to_string(b.wall_particle[q]),
                "an index below particle_count");
    }
  }
  for (const auto* v : {&b.pair_spring, &b.pair_rolling, &b.wall_spring, &b.wall_rolling}) {
    for (double x : *v) {
      if (!std::isfinite(x)) site.fail("a contact spring is not finite");
    }
  }
  for (size_t i = 0; i < n; ++i) {
    const std::string p = "particle " + std::to_string(i);
    if (!all_finite(b.x[i], b.y[i], b.z[i])) site.fail(p + " has a non-finite position");
    if (!all_finite(b.vx[i], b.vy[i], b.vz[i])) site.fail(p + " has a non-finite velocity");
    if (!all_finite(b.wx[i], b.wy[i], b.wz[i])) {
      site.fail(p + " has a non-finite angular velocity");
    }
    if (!(std::isfinite(b.radius[i]) && b.radius[i] > 0.0)) {
      site.fail(p + " has radius " + format_double(b.radius[i]) + " m", "positive and finite");
    }
    if (b.material[i] >= k) {
      site.fail(p + " has material " + std::to_string(b.material[i]) + " but there are " +
                    std::to_string(k) + " materials",
                "an index below the number of densities");
    }
  }
}

// ---- writing -----------------------------------------------------------------------------

// A scalar unsigned attribute of the root group.
void write_u64_attr(const Site& site, hid_t root, const char* name, hid_t file_type,
                    uint64_t value) {
  detail::write_scalar_attr(site, root, "/", name, file_type, H5T_NATIVE_UINT64, &value);
}

// Creates dataset `where` (an absolute path; its group exists) and writes `data` to it.
void write_dataset(const Site& site, hid_t file, const char* where, hid_t file_type, hid_t mem_type,
                   const std::vector<hsize_t>& dims, const void* data, const char* units,
                   bool compress) {
  const std::string step = std::string("writing dataset ") + where;
  const int rank = static_cast<int>(dims.size());
  Hid space = site.own(H5Screate_simple(rank, dims.data(), nullptr), H5Sclose, step);
  Hid dcpl = site.own(H5Pcreate(H5P_DATASET_CREATE), H5Pclose, step);
  const bool empty = dims[0] == 0;
  if (compress && !empty) {
    std::vector<hsize_t> chunk = dims;
    chunk[0] = std::min(chunk[0], kChunkRows);
    site.check(H5Pset_chunk(dcpl.get(), rank, chunk.data()), step + " (chunking)");
    site.check(H5Pset_shuffle(dcpl.get()), step + " (shuffle filter)");
    site.check(H5Pset_deflate(dcpl.get(), kDeflateLevel), step + " (gzip filter)");
  }
  Hid dset = site.own(
      H5Dcreate2(file, where, file_type, space.get(), H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
      H5Dclose, step + " (create)");
  if (!empty) {
    site.check(H5Dwrite(dset.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data), step);
  }
  write_string_attr(site, dset.get(), std::string(where) + "/", "units", units);
}

std::vector<double> interleave(const std::vector<double>& a, const std::vector<double>& b,
                               const std::vector<double>& c) {
  std::vector<double> out(3 * a.size());
  for (size_t i = 0; i < a.size(); ++i) {
    out[3 * i] = a[i];
    out[3 * i + 1] = b[i];
    out[3 * i + 2] = c[i];
  }
  return out;
}

// Writes the whole file at `file_path`; every handle is closed when this returns or throws.
void write_bed_file(const Site& site, const std::string& file_path, const dem::Bed& bed) {
  // SEMI: closing the file fails (rather than silently staying open) if a handle is left.
  Hid fapl = site.own(H5Pcreate(H5P_FILE_ACCESS), H5Pclose, "creating file access properties");
  site.check(H5Pset_fclose_degree(fapl.get(), H5F_CLOSE_SEMI), "creating file access properties");
  Hid file = site.own(H5Fcreate(file_path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl.get()),
                      H5Fclose, "creating temporary file " + file_path);
  const hid_t root = file.get();
  write_string_attr(site, root, "/", "format", kFormat);
  write_u64_attr(site, root, "format_version", H5T_STD_U32LE, kFormatVersion);
  write_string_attr(site, root, "/", "tank_name", bed.tank_name);
  write_u64_attr(site, root, "seed", H5T_STD_U64LE, bed.seed);
  write_string_attr(site, root, "/", "key", bed.key);
  write_u64_attr(site, root, "particle_count", H5T_STD_U64LE, bed.size());

  const hsize_t n = bed.size();
  const hsize_t k = bed.densities.size();
  // The groups are created and closed at once; datasets are created by absolute path.
  site.own(H5Gcreate2(root, "particles", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose,
           "creating group /particles");
  site.own(H5Gcreate2(root, "materials", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose,
           "creating group /materials");
  const hid_t f64 = H5T_IEEE_F64LE;
  const hid_t dbl = H5T_NATIVE_DOUBLE;
  const struct {
    const char* where;
    const std::vector<double>* a;
    const std::vector<double>* b;
    const std::vector<double>* c;
    const char* units;
  } vectors[] = {
      {"/particles/position", &bed.x, &bed.y, &bed.z, "m"},
      {"/particles/velocity", &bed.vx, &bed.vy, &bed.vz, "m/s"},
      {"/particles/angular_velocity", &bed.wx, &bed.wy, &bed.wz, "rad/s"},
  };
  for (const auto& v : vectors) {
    const std::vector<double> rows = interleave(*v.a, *v.b, *v.c);
    write_dataset(site, root, v.where, f64, dbl, {n, 3}, rows.data(), v.units, true);
  }
  write_dataset(site, root, "/particles/radius", f64, dbl, {n}, bed.radius.data(), "m", true);
  write_dataset(site, root, "/particles/material", H5T_STD_U32LE, H5T_NATIVE_UINT32, {n},
                bed.material.data(), "1", true);
  write_dataset(site, root, "/materials/density", f64, dbl, {k}, bed.densities.data(), "kg/m^3",
                false);
  site.own(H5Gcreate2(root, "contacts", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose,
           "creating group /contacts");
  const auto index_pairs = [](const std::vector<uint32_t>& a, const std::vector<uint32_t>& b) {
    std::vector<uint32_t> out(2 * a.size());
    for (size_t i = 0; i < a.size(); ++i) out[2 * i] = a[i], out[2 * i + 1] = b[i];
    return out;
  };
  const hsize_t np = bed.pair_first.size(), nw = bed.wall_particle.size();
  const std::vector<uint32_t> pairs = index_pairs(bed.pair_first, bed.pair_second);
  const std::vector<uint32_t> walls = index_pairs(bed.wall_particle, bed.wall_element);
  write_dataset(site, root, "/contacts/pairs", H5T_STD_U32LE, H5T_NATIVE_UINT32, {np, 2}, pairs.data(), "1", true);
  write_dataset(site, root, "/contacts/pair_spring", f64, dbl, {np, 3}, bed.pair_spring.data(), "m", true);
  if (!bed.pair_rolling.empty())
    write_dataset(site, root, "/contacts/pair_rolling", f64, dbl, {np, 3}, bed.pair_rolling.data(), "m", true);
  write_dataset(site, root, "/contacts/walls", H5T_STD_U32LE, H5T_NATIVE_UINT32, {nw, 2}, walls.data(), "1", true);
  write_dataset(site, root, "/contacts/wall_spring", f64, dbl, {nw, 3}, bed.wall_spring.data(), "m", true);
  if (!bed.wall_rolling.empty())
    write_dataset(site, root, "/contacts/wall_rolling", f64, dbl, {nw, 3}, bed.wall_rolling.data(), "m", true);
  site.check(file.close(), "closing (flushing) temporary file " + file_path);
}

// ---- reading -----------------------------------------------------------------------------

Hid open_group(const Site& site, hid_t file, const char* name) {
  const std::string where = std::string("/") + name;
  const htri_t exists = H5Lexists(file, name, H5P_DEFAULT);
  if (exists < 0) site.hdf5_fail("looking for group " + where);
  if (exists == 0) site.fail("missing group " + where);
  return site.own(H5Gopen2(file, name, H5P_DEFAULT), H5Gclose, "opening group " + where);
}

// An open dataset with its shape, checked against what the layout requires.
struct OpenDataset {
  Hid dset;
  H5T_sign_t sign = H5T_SGN_ERROR;  // integer datasets only
  hsize_t rows = 0;
};

OpenDataset open_dataset(const Site& site, hid_t group, const char* name, const char* where,
                         H5T_class_t want_class, int want_columns /* 0: one-dimensional */) {
  const std::string w = where;
  const htri_t exists = H5Lexists(group, name, H5P_DEFAULT);
  if (exists < 0) site.hdf5_fail("looking for dataset " + w);
  if (exists == 0) site.fail("missing dataset " + w);
  OpenDataset out;
  out.dset = site.own(H5Dopen2(group, name, H5P_DEFAULT), H5Dclose, "opening dataset " + w);
  Hid type = site.own(H5Dget_type(out.dset.get()), H5Tclose, "reading the type of " + w);
  if (H5Tget_class(type.get()) != want_class) {
    site.fail("dataset " + w + " has the wrong element type",
              want_class == H5T_FLOAT ? "floating point" : "integer");
  }
  if (want_class == H5T_INTEGER) out.sign = H5Tget_sign(type.get());
  Hid space = site.own(H5Dget_space(out.dset.get()), H5Sclose, "reading the shape of " + w);
  const int rank = H5Sget_simple_extent_ndims(space.get());
  if (rank < 0) site.hdf5_fail("reading the shape of " + w);
  const int want_rank = want_columns == 0 ? 1 : 2;
  hsize_t dims[2] = {0, 0};
  if (rank == want_rank) H5Sget_simple_extent_dims(space.get(), dims, nullptr);
  if (rank != want_rank || (want_rank == 2 && dims[1] != static_cast<hsize_t>(want_columns))) {
    site.fail("dataset " + w + " has the wrong shape",
              want_rank == 1 ? "(n)" : "(n, " + std::to_string(want_columns) + ")");
  }
  // Guard the element count against overflow before anything is allocated from it.
  const hsize_t max_rows = std::numeric_limits<size_t>::max() / (8 * 3);
  if (dims[0] > max_rows) site.fail("dataset " + w + " is too large");
  detail::check_stored(site, out.dset.get(), w,
                       double(dims[0]) * std::max(1, want_columns) * double(H5Tget_size(type.get())));
  out.rows = dims[0];
  return out;
}

void read_doubles(const Site& site, const OpenDataset& ds, const char* where,
                  std::vector<double>& out, size_t columns) {
  out.resize(static_cast<size_t>(ds.rows) * columns);
  if (out.empty()) return;
  site.check(H5Dread(ds.dset.get(), H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()),
             std::string("reading dataset ") + where);
}

void split(const std::vector<double>& in, std::vector<double>& a, std::vector<double>& b,
           std::vector<double>& c) {
  const size_t n = in.size() / 3;
  a.resize(n);
  b.resize(n);
  c.resize(n);
  for (size_t i = 0; i < n; ++i) {
    a[i] = in[3 * i];
    b[i] = in[3 * i + 1];
    c[i] = in[3 * i + 2];
  }
}

dem::Bed read_bed_file(const Site& site, const std::string& path) {
  Hid file =
      site.own(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose, "opening the file");
  const hid_t root = file.get();
  const uint64_t version = detail::check_format(site, root, kFormat, kFormatVersion, "bed", kOldestFormatVersion);
  dem::Bed bed;
  bed.tank_name = read_string_attr(site, root, "/", "tank_name");
  bed.seed = read_uint_attr(site, root, "/", "seed");
  bed.key = read_string_attr(site, root, "/", "key");
  const uint64_t n = read_uint_attr(site, root, "/", "particle_count");

  Hid particles = open_group(site, root, "particles");
  const hid_t g = particles.get();
  struct Vector3Dataset {
    const char* name;
    const char* where;
    std::vector<double>* a;
    std::vector<double>* b;
    std::vector<double>* c;
  };
  const std::array<Vector3Dataset, 3> vector_datasets{{
      {"position", "/particles/position", &bed.x, &bed.y, &bed.z},
      {"velocity", "/particles/velocity", &bed.vx, &bed.vy, &bed.vz},
      {"angular_velocity", "/particles/angular_velocity", &bed.wx, &bed.wy, &bed.wz},
  }};
  const auto check_rows = [&](const OpenDataset& ds, const char* where) {
    if (ds.rows != n) {
      site.fail("dataset " + std::string(where) + " has " + std::to_string(ds.rows) +
                    " rows but particle_count is " + std::to_string(n),
                "the same length for every /particles dataset");
    }
  };
  std::vector<double> buf;
  for (const auto& v : vector_datasets) {
    const OpenDataset ds = open_dataset(site, g, v.name, v.where, H5T_FLOAT, 3);
    check_rows(ds, v.where);
    read_doubles(site, ds, v.where, buf, 3);
    split(buf, *v.a, *v.b, *v.c);
  }
  {
    const OpenDataset ds = open_dataset(site, g, "radius", "/particles/radius", H5T_FLOAT, 0);
    check_rows(ds, "/particles/radius");
    read_doubles(site, ds, "/particles/radius", bed.radius, 1);
  }
  {
    const OpenDataset ds = open_dataset(site, g, "material", "/particles/material", H5T_INTEGER, 0);
    check_rows(ds, "/particles/material");
    // Read at 64 bits in the file's signedness so that no value is clamped by conversion.
    const bool is_signed = ds.sign == H5T_SGN_2;
    std::vector<uint64_t> raw(static_cast<size_t>(n));
    if (!raw.empty()) {
      site.check(H5Dread(ds.dset.get(), is_signed ? H5T_NATIVE_INT64 : H5T_NATIVE_UINT64, H5S_ALL,
                         H5S_ALL, H5P_DEFAULT, raw.data()),
                 "reading dataset /particles/material");
    }
    bed.material.resize(raw.size());
    for (size_t i = 0; i < raw.size(); ++i) {
      int64_t as_signed = 0;
      std::memcpy(&as_signed, &raw[i], sizeof as_signed);
      if ((is_signed && as_signed < 0) || raw[i] > std::numeric_limits<uint32_t>::max()) {
        site.fail("particle " + std::to_string(i) + " has material " +
                      (is_signed ? std::to_string(as_signed) : std::to_string(raw[i])),
                  "an index below the number of densities");
      }
      bed.material[i] = static_cast<uint32_t>(raw[i]);
    }
  }
  particles.close();
  {
    Hid materials = open_group(site, root, "materials");
    const OpenDataset ds =
        open_dataset(site, materials.get(), "density", "/materials/density", H5T_FLOAT, 0);
    read_doubles(site, ds, "/materials/density", bed.densities, 1);
  }
  if (version >= 2) {
    Hid contacts = open_group(site, root, "contacts");
    const hid_t c = contacts.get();
    const auto read_indices = [&](const char* name, const char* where, std::vector<uint32_t>& a,
                                  std::vector<uint32_t>& b) {
      const OpenDataset ds = open_dataset(site, c, name, where, H5T_INTEGER, 2);
      std::vector<uint64_t> raw(static_cast<size_t>(ds.rows) * 2);
      if (!raw.empty()) {
        site.check(H5Dread(ds.dset.get(), H5T_NATIVE_UINT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, raw.data()),
                   std::string("reading dataset ") + where);
      }
      for (uint64_t v : raw) {
        if (v > std::numeric_limits<uint32_t>::max()) {
          site.fail("dataset " + std::string(where) + " holds index " + std::to_string(v),
                    "an index below particle_count");
        }
      }
      a.resize(ds.rows), b.resize(ds.rows);
      for (size_t i = 0; i < ds.rows; ++i) a[i] = uint32_t(raw[2 * i]), b[i] = uint32_t(raw[2 * i + 1]);
      return ds.rows;
    };
    const auto read_springs = [&](const char* name, const char* where, hsize_t rows, std::vector<double>& out,
                                  bool optional) {
      const htri_t exists = H5Lexists(c, name, H5P_DEFAULT);
      if (exists < 0) site.hdf5_fail(std::string("looking for dataset ") + where);
      if (exists == 0 && optional) return;
      const OpenDataset ds = open_dataset(site, c, name, where, H5T_FLOAT, 3);
      if (ds.rows != rows) {
        site.fail("dataset " + std::string(where) + " has " + std::to_string(ds.rows) + " rows but its contacts " +
                      std::to_string(rows),
                  "one row per contact");
      }
      read_doubles(site, ds, where, out, 3);
    };
    const hsize_t np = read_indices("pairs", "/contacts/pairs", bed.pair_first, bed.pair_second);
    read_springs("pair_spring", "/contacts/pair_spring", np, bed.pair_spring, false);
    read_springs("pair_rolling", "/contacts/pair_rolling", np, bed.pair_rolling, true);
    const hsize_t nw = read_indices("walls", "/contacts/walls", bed.wall_particle, bed.wall_element);
    read_springs("wall_spring", "/contacts/wall_spring", nw, bed.wall_spring, false);
    read_springs("wall_rolling", "/contacts/wall_rolling", nw, bed.wall_rolling, true);
  }
  return bed;
}

}  // namespace

void save_bed(const std::string& path, const dem::Bed& bed) {
  const detail::QuietHdf5 quiet;
  const Site site(path);
  validate(site, bed);
  const std::string tmp = detail::temp_path(path);
  try {
    write_bed_file(site, tmp, bed);
    if (const int err = detail::sync_path(tmp, false); err != 0) {
      site.fail("syncing temporary file " + tmp + " to disk failed: " + std::strerror(err));
    }
    std::error_code ec;
    std::filesystem::rename(tmp, path, ec);
    if (ec) site.fail("renaming " + tmp + " into place failed: " + ec.message());
  } catch (...) {
    std::error_code ignored;
    std::filesystem::remove(tmp, ignored);
    throw;
  }
  // Make the rename itself durable. Best effort: the file is complete and in place already.
  detail::sync_parent(path);
}

dem::Bed load_bed(const std::string& path) {
  const detail::QuietHdf5 quiet;
  const Site site(path);
  detail::check_is_hdf5_file(site, "bed");
  dem::Bed bed = detail::read_guarded(site, [&] { return read_bed_file(site, path); });
  validate(site, bed);
  return bed;
}

}  // namespace silodyn::io
