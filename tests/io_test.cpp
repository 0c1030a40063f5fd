// Settled-bed HDF5 files: bit-identical round trips, atomic saves, and load errors that name
// the file. Malformed files are made with the HDF5 C API directly.
#include "io/io.hpp"

#include <gtest/gtest.h>
#include <hdf5.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <thread>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <initializer_list>
#include <limits>
#include <string>
#include <vector>

#include "core/core.hpp"
#include "hdf5_test_dir.hpp"
#include "dem/bed.hpp"

namespace fs = std::filesystem;
using silodyn::Error;
using silodyn::Rng;
using silodyn::dem::Bed;
using silodyn::io::load_bed;
using silodyn::io::save_bed;

namespace {

Bed random_bed(size_t n, uint64_t seed) {
  Rng rng(seed);
  Bed bed;
  bed.densities = {1510.0, 2650.0, 830.5};
  for (size_t i = 0; i < n; ++i) {
    bed.x.push_back(rng.uniform(-4.0, 4.0));
    bed.y.push_back(rng.uniform(-1.2, 1.2));
    bed.z.push_back(rng.uniform(0.0, 2.4));
    bed.vx.push_back(1e-3 * rng.normal());
    bed.vy.push_back(1e-3 * rng.normal());
    bed.vz.push_back(1e-3 * rng.normal());
    bed.wx.push_back(rng.normal());
    bed.wy.push_back(rng.normal());
    bed.wz.push_back(rng.normal());
    bed.radius.push_back(rng.uniform(0.002, 0.004));
    bed.material.push_back(static_cast<uint32_t>(rng.next_u64() % bed.densities.size()));
  }
  // contact history: pairs of neighbours, every fifth particle on a wall, with rolling springs
  for (size_t i = 0; i + 1 < n; i += 2) {
    bed.pair_first.push_back(uint32_t(i));
    bed.pair_second.push_back(uint32_t(i + 1));
    for (int d = 0; d < 3; ++d) bed.pair_spring.push_back(1e-5 * rng.normal()), bed.pair_rolling.push_back(1e-4 * rng.normal());
  }
  for (size_t i = 0; i < n; i += 5) {
    bed.wall_particle.push_back(uint32_t(i));
    bed.wall_element.push_back(uint32_t(i % 7));
    for (int d = 0; d < 3; ++d) bed.wall_spring.push_back(1e-5 * rng.normal()), bed.wall_rolling.push_back(1e-4 * rng.normal());
  }
  bed.tank_name = "Feldbinder EUT 35.3 \xc3\xbc";  // UTF-8 survives
  bed.seed = 0xfedcba9876543210ULL;                // needs all 64 bits
  bed.key = silodyn::hex64(rng.next_u64()) + silodyn::hex64(rng.next_u64());
  return bed;
}

template <class T>
bool same_bits(const std::vector<T>& a, const std::vector<T>& b) {
  return a.size() == b.size() &&
         (a.empty() || std::memcmp(a.data(), b.data(), a.size() * sizeof(T)) == 0);
}

void expect_identical(const Bed& a, const Bed& b) {
  EXPECT_TRUE(same_bits(a.x, b.x));
  EXPECT_TRUE(same_bits(a.y, b.y));
  EXPECT_TRUE(same_bits(a.z, b.z));
  EXPECT_TRUE(same_bits(a.vx, b.vx));
  EXPECT_TRUE(same_bits(a.vy, b.vy));
  EXPECT_TRUE(same_bits(a.vz, b.vz));
  EXPECT_TRUE(same_bits(a.wx, b.wx));
  EXPECT_TRUE(same_bits(a.wy, b.wy));
  EXPECT_TRUE(same_bits(a.wz, b.wz));
  EXPECT_TRUE(same_bits(a.radius, b.radius));
  EXPECT_TRUE(same_bits(a.material, b.material));
  EXPECT_TRUE(same_bits(a.densities, b.densities));
  EXPECT_TRUE(same_bits(a.pair_first, b.pair_first));
  EXPECT_TRUE(same_bits(a.pair_second, b.pair_second));
  EXPECT_TRUE(same_bits(a.pair_spring, b.pair_spring));
  EXPECT_TRUE(same_bits(a.pair_rolling, b.pair_rolling));
  EXPECT_TRUE(same_bits(a.wall_particle, b.wall_particle));
  EXPECT_TRUE(same_bits(a.wall_element, b.wall_element));
  EXPECT_TRUE(same_bits(a.wall_spring, b.wall_spring));
  EXPECT_TRUE(same_bits(a.wall_rolling, b.wall_rolling));
  EXPECT_EQ(a.tank_name, b.tank_name);
  EXPECT_EQ(a.seed, b.seed);
  EXPECT_EQ(a.key, b.key);
}

std::vector<std::string> list_dir(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& entry : fs::directory_iterator(dir)) names.push_back(entry.path().filename());
  std::sort(names.begin(), names.end());
  return names;
}

// ---- helpers that edit files behind save_bed's back ----------------------------------------

void set_string_attr(hid_t loc, const char* name, const std::string& value) {
  if (H5Aexists(loc, name) > 0) {
    ASSERT_GE(H5Adelete(loc, name), 0);
  }
  const hid_t type = H5Tcopy(H5T_C_S1);
  ASSERT_GE(H5Tset_size(type, H5T_VARIABLE), 0);
  const hid_t space = H5Screate(H5S_SCALAR);
  const hid_t attr = H5Acreate2(loc, name, type, space, H5P_DEFAULT, H5P_DEFAULT);
  ASSERT_GE(attr, 0);
  const char* data = value.c_str();
  EXPECT_GE(H5Awrite(attr, type, &data), 0);
  H5Aclose(attr);
  H5Sclose(space);
  H5Tclose(type);
}

void set_u32_attr(hid_t loc, const char* name, uint32_t value) {
  if (H5Aexists(loc, name) > 0) {
    ASSERT_GE(H5Adelete(loc, name), 0);
  }
  const hid_t space = H5Screate(H5S_SCALAR);
  const hid_t attr = H5Acreate2(loc, name, H5T_STD_U32LE, space, H5P_DEFAULT, H5P_DEFAULT);
  ASSERT_GE(attr, 0);
  EXPECT_GE(H5Awrite(attr, H5T_NATIVE_UINT32, &value), 0);
  H5Aclose(attr);
  H5Sclose(space);
}

// Replaces dataset `name` (a full path) by one with the given shape and contents.
void replace_dataset(hid_t file, const char* name, hid_t type, std::vector<hsize_t> dims,
                     const void* data) {
  ASSERT_GE(H5Ldelete(file, name, H5P_DEFAULT), 0);
  const hid_t space = H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr);
  const hid_t dset = H5Dcreate2(file, name, type, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
  ASSERT_GE(dset, 0);
  EXPECT_GE(H5Dwrite(dset, type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data), 0);
  H5Dclose(dset);
  H5Sclose(space);
}

// Opens a saved file read-write, lets `edit` change it, and closes it.
void edit_file(const fs::path& path, const std::function<void(hid_t)>& edit) {
  const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  edit(file);
  ASSERT_GE(H5Fclose(file), 0);
}

class BedIo : public Hdf5TestDir {
 protected:
  BedIo() : Hdf5TestDir("silodyn_io_test") {}
};

TEST_F(BedIo, RoundTripOfThousandParticlesIsBitIdentical) {
  Bed bed = random_bed(1000, 20240611);
  // Values that a lossy path (text, float32, a -0 normalisation) would change.
  bed.vx[0] = -0.0;
  bed.x[1] = std::numeric_limits<double>::denorm_min();
  bed.y[2] = std::numeric_limits<double>::max();
  bed.wz[3] = -std::numeric_limits<double>::min();
  const fs::path path = dir_ / "bed.h5";
  save_bed(path, bed);
  const Bed loaded = load_bed(path);
  EXPECT_EQ(loaded.size(), 1000u);
  expect_identical(bed, loaded);
  EXPECT_EQ(list_dir(dir_), std::vector<std::string>{"bed.h5"});  // no *.tmp.* left
}

std::string read_string_attr(hid_t loc, const char* name) {
  const hid_t attr = H5Aopen(loc, name, H5P_DEFAULT);
  if (attr < 0) return "<missing>";
  // Written as variable-length UTF-8 (HDF5 converts no string between character sets).
  const hid_t type = H5Tcopy(H5T_C_S1);
  H5Tset_size(type, H5T_VARIABLE);
  H5Tset_cset(type, H5T_CSET_UTF8);
  char* raw = nullptr;
  std::string value = "<unreadable>";
  if (H5Aread(attr, type, &raw) >= 0 && raw != nullptr) value = raw;
  H5free_memory(raw);
  H5Tclose(type);
  H5Aclose(attr);
  return value;
}

uint64_t read_u64_attr(hid_t loc, const char* name) {
  uint64_t value = 0;
  const hid_t attr = H5Aopen(loc, name, H5P_DEFAULT);
  EXPECT_GE(attr, 0) << name;
  EXPECT_GE(H5Aread(attr, H5T_NATIVE_UINT64, &value), 0) << name;
  H5Aclose(attr);
  return value;
}

// The layout engine/io/README.md documents (what h5py and other readers rely on).
TEST_F(BedIo, FileHasTheDocumentedLayout) {
  const fs::path path = dir_ / "bed.h5";
  const Bed bed = random_bed(40000, 11);  // more than one chunk
  save_bed(path, bed);
  const hid_t file = H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  EXPECT_EQ(read_string_attr(file, "format"), "silodyn-bed");
  EXPECT_EQ(read_u64_attr(file, "format_version"), 2u);
  EXPECT_EQ(read_string_attr(file, "tank_name"), bed.tank_name);
  EXPECT_EQ(read_u64_attr(file, "seed"), bed.seed);
  EXPECT_EQ(read_string_attr(file, "key"), bed.key);
  EXPECT_EQ(read_u64_attr(file, "particle_count"), 40000u);
  struct Expected {
    const char* name;
    H5T_class_t type_class;
    size_t type_size;
    int rank;
    const char* units;
    bool compressed;
  };
  const Expected expected[] = {
      {"/particles/position", H5T_FLOAT, 8, 2, "m", true},
      {"/particles/velocity", H5T_FLOAT, 8, 2, "m/s", true},
      {"/particles/angular_velocity", H5T_FLOAT, 8, 2, "rad/s", true},
      {"/particles/radius", H5T_FLOAT, 8, 1, "m", true},
      {"/particles/material", H5T_INTEGER, 4, 1, "1", true},
      {"/materials/density", H5T_FLOAT, 8, 1, "kg/m^3", false},
      {"/contacts/pairs", H5T_INTEGER, 4, 2, "1", true},
      {"/contacts/pair_spring", H5T_FLOAT, 8, 2, "m", true},
      {"/contacts/pair_rolling", H5T_FLOAT, 8, 2, "m", true},
      {"/contacts/walls", H5T_INTEGER, 4, 2, "1", true},
      {"/contacts/wall_spring", H5T_FLOAT, 8, 2, "m", true},
      {"/contacts/wall_rolling", H5T_FLOAT, 8, 2, "m", true},
  };
  const auto rows = [&](const std::string& name) -> hsize_t {
    if (name.rfind("/contacts/pair", 0) == 0) return bed.pair_first.size();
    if (name.rfind("/contacts/wall", 0) == 0) return bed.wall_particle.size();
    return name.rfind("/particles/", 0) == 0 ? 40000u : bed.densities.size();
  };
  for (const auto& e : expected) {
    SCOPED_TRACE(e.name);
    const hid_t dset = H5Dopen2(file, e.name, H5P_DEFAULT);
    ASSERT_GE(dset, 0);
    const hid_t type = H5Dget_type(dset);
    EXPECT_EQ(H5Tget_class(type), e.type_class);
    EXPECT_EQ(H5Tget_size(type), e.type_size);
    if (e.type_class == H5T_INTEGER) {
      EXPECT_EQ(H5Tget_sign(type), H5T_SGN_NONE);
    }
    EXPECT_EQ(H5Tget_order(type), H5T_ORDER_LE);
    H5Tclose(type);
    const hid_t space = H5Dget_space(dset);
    hsize_t dims[2] = {0, 0};
    EXPECT_EQ(H5Sget_simple_extent_ndims(space), e.rank);
    H5Sget_simple_extent_dims(space, dims, nullptr);
    EXPECT_EQ(dims[0], rows(e.name));
    if (e.rank == 2) {
      EXPECT_EQ(dims[1], std::string(e.name).find("pairs") != std::string::npos ||
                                 std::string(e.name).find("walls") != std::string::npos
                             ? 2u
                             : 3u);
    }
    H5Sclose(space);
    EXPECT_EQ(read_string_attr(dset, "units"), e.units);
    const hid_t dcpl = H5Dget_create_plist(dset);
    if (e.compressed) {
      EXPECT_EQ(H5Pget_layout(dcpl), H5D_CHUNKED);
      ASSERT_EQ(H5Pget_nfilters(dcpl), 2);
      const auto filter = [&](unsigned index) {
        unsigned flags = 0;
        unsigned values[8] = {};
        size_t n_values = 8;
        return H5Pget_filter2(dcpl, index, &flags, &n_values, values, 0, nullptr, nullptr);
      };
      EXPECT_EQ(filter(0), H5Z_FILTER_SHUFFLE);
      EXPECT_EQ(filter(1), H5Z_FILTER_DEFLATE);
    }
    H5Pclose(dcpl);
    H5Dclose(dset);
  }
  // Position row 123 is (x, y, z) of particle 123.
  const hid_t dset = H5Dopen2(file, "/particles/position", H5P_DEFAULT);
  std::vector<double> position(3 * 40000);
  EXPECT_GE(H5Dread(dset, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, position.data()), 0);
  EXPECT_EQ(position[3 * 123 + 0], bed.x[123]);
  EXPECT_EQ(position[3 * 123 + 1], bed.y[123]);
  EXPECT_EQ(position[3 * 123 + 2], bed.z[123]);
  H5Dclose(dset);
  H5Fclose(file);
  // Compression pays: the shuffled, deflated file is smaller than the raw numbers.
  const size_t contacts = bed.pair_first.size() + bed.wall_particle.size();  // 2 indices, 6 springs
  EXPECT_LT(fs::file_size(path), 40000u * (10 * 8 + 4) + contacts * (2 * 4 + 6 * 8));
}

TEST_F(BedIo, SaveOverExistingFileReplacesIt) {
  const fs::path path = dir_ / "bed.h5";
  save_bed(path, random_bed(50, 1));
  const Bed second = random_bed(70, 2);
  save_bed(path, second);
  expect_identical(second, load_bed(path));
  EXPECT_EQ(list_dir(dir_), std::vector<std::string>{"bed.h5"});
}

TEST_F(BedIo, EmptyBedRoundTrips) {
  Bed empty;
  empty.tank_name = "";
  empty.key = "";
  const fs::path path = dir_ / "empty.h5";
  save_bed(path, empty);
  const Bed loaded = load_bed(path);
  EXPECT_EQ(loaded.size(), 0u);
  expect_identical(empty, loaded);

  Bed no_particles;  // particles none, materials some
  no_particles.densities = {1500.0};
  no_particles.tank_name = "t";
  save_bed(path, no_particles);
  expect_identical(no_particles, load_bed(path));
  EXPECT_EQ(list_dir(dir_), std::vector<std::string>{"empty.h5"});
}

TEST_F(BedIo, LoadOfMissingFileThrowsNamingIt) {
  const std::string path = dir_ / "does_not_exist.h5";
  expect_error([&] { load_bed(path); }, {path, "not found"});
}

TEST_F(BedIo, LoadOfNonHdf5FileThrowsNamingIt) {
  const std::string path = dir_ / "bed.h5";
  std::ofstream(path) << "{\"this\": \"is JSON, not HDF5\"}\n";
  expect_error([&] { load_bed(path); }, {path, "not an HDF5 file"});
  const std::string empty = dir_ / "empty.h5";
  std::ofstream{empty};
  expect_error([&] { load_bed(empty); }, {empty, "not an HDF5 file"});
}

TEST_F(BedIo, LoadOfHdf5FileWithWrongOrMissingFormatThrows) {
  const std::string path = dir_ / "other.h5";
  const hid_t file = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  ASSERT_GE(file, 0);
  ASSERT_GE(H5Fclose(file), 0);
  expect_error([&] { load_bed(path); }, {path, "missing attribute /format"});

  edit_file(path, [](hid_t f) { set_string_attr(f, "format", "silodyn-results"); });
  expect_error([&] { load_bed(path); }, {path, "/format", "silodyn-results", "silodyn-bed"});

  // A real bed file whose format attribute was changed.
  save_bed(path, random_bed(10, 3));
  edit_file(path, [](hid_t f) { set_string_attr(f, "format", "not-a-bed"); });
  expect_error([&] { load_bed(path); }, {path, "/format", "not-a-bed"});
}

TEST_F(BedIo, LoadOfUnsupportedVersionThrows) {
  const std::string path = dir_ / "bed.h5";
  save_bed(path, random_bed(10, 4));
  edit_file(path, [](hid_t f) { set_u32_attr(f, "format_version", 3); });
  expect_error([&] { load_bed(path); }, {path, "format_version 3", "1 to 2"});
}

// A damaged shape that asks for far more than the file stores is refused at once, before
// anything is allocated from it (a results file's did the same: gigabytes zeroed, then minutes).
TEST_F(BedIo, ADatasetShapeBeyondItsStoredBytesIsRefused) {
  const std::string path = dir_ / "bed.h5";
  save_bed(path, random_bed(10, 4));
  edit_file(path, [](hid_t f) {
    ASSERT_GE(H5Ldelete(f, "/particles/radius", H5P_DEFAULT), 0);
    const hsize_t dims[1] = {hsize_t(1) << 32}, chunk[1] = {1024};
    const hid_t space = H5Screate_simple(1, dims, nullptr);
    const hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
    H5Pset_chunk(dcpl, 1, chunk);
    const hid_t d = H5Dcreate2(f, "/particles/radius", H5T_IEEE_F64LE, space, H5P_DEFAULT, dcpl, H5P_DEFAULT);
    ASSERT_GE(d, 0);  // no chunk written: 32 GiB of shape, 0 bytes stored
    H5Dclose(d), H5Pclose(dcpl), H5Sclose(space);
  });
  expect_error([&] { load_bed(path); }, {path, "damaged: dataset /particles/radius", "stores 0"});
}

// A file of format version 1 (before the contact history) is still read, with no history.
TEST_F(BedIo, VersionOneFileLoadsWithoutContacts) {
  const std::string path = dir_ / "bed.h5";
  const Bed bed = random_bed(10, 4);
  save_bed(path, bed);
  edit_file(path, [](hid_t f) {
    set_u32_attr(f, "format_version", 1);
    ASSERT_GE(H5Ldelete(f, "/contacts", H5P_DEFAULT), 0);
  });
  const Bed loaded = load_bed(path);
  EXPECT_TRUE(same_bits(loaded.x, bed.x));
  EXPECT_TRUE(loaded.pair_first.empty() && loaded.pair_spring.empty() && loaded.wall_particle.empty());
}

TEST_F(BedIo, LoadAndSaveRejectContactsThatDoNotFit) {
  const std::string path = dir_ / "bed.h5";
  Bed bed = random_bed(10, 4);
  bed.pair_second[1] = bed.pair_first[1];  // a particle paired with itself
  expect_error([&] { save_bed(path, bed); }, {path, "pair contact 1", "first < second"});
  bed = random_bed(10, 4);
  bed.wall_spring.pop_back();
  expect_error([&] { save_bed(path, bed); }, {path, "wall contacts have lists of different lengths"});
  bed = random_bed(10, 4);
  save_bed(path, bed);
  edit_file(path, [](hid_t f) { ASSERT_GE(H5Ldelete(f, "/contacts/pair_spring", H5P_DEFAULT), 0); });
  expect_error([&] { load_bed(path); }, {path, "missing dataset /contacts/pair_spring"});
}

TEST_F(BedIo, LoadOfMismatchedDatasetLengthsThrows) {
  const std::string path = dir_ / "bed.h5";
  save_bed(path, random_bed(10, 5));
  const std::vector<double> nine(9, 0.003);
  edit_file(path, [&](hid_t f) {
    replace_dataset(f, "/particles/radius", H5T_NATIVE_DOUBLE, {9}, nine.data());
  });
  expect_error([&] { load_bed(path); }, {path, "/particles/radius", "9 rows", "10"});

  save_bed(path, random_bed(10, 5));
  const std::vector<double> zeros(33, 0.0);
  edit_file(path, [&](hid_t f) {
    replace_dataset(f, "/particles/velocity", H5T_NATIVE_DOUBLE, {11, 3}, zeros.data());
  });
  expect_error([&] { load_bed(path); }, {path, "/particles/velocity", "11 rows"});

  save_bed(path, random_bed(10, 5));
  edit_file(path, [&](hid_t f) {
    replace_dataset(f, "/particles/position", H5T_NATIVE_DOUBLE, {10, 2}, zeros.data());
  });
  expect_error([&] { load_bed(path); }, {path, "/particles/position", "wrong shape"});
}

TEST_F(BedIo, LoadRejectsOutOfRangeMaterialAndNonFiniteValues) {
  const std::string path = dir_ / "bed.h5";
  save_bed(path, random_bed(10, 6));
  std::vector<uint32_t> material(10, 0);
  material[7] = 3;  // there are 3 densities
  edit_file(path, [&](hid_t f) {
    replace_dataset(f, "/particles/material", H5T_NATIVE_UINT32, {10}, material.data());
  });
  expect_error([&] { load_bed(path); }, {path, "particle 7", "material 3"});

  save_bed(path, random_bed(10, 6));
  std::vector<double> position(30, 0.5);
  position[3 * 4 + 2] = std::nan("");
  edit_file(path, [&](hid_t f) {
    replace_dataset(f, "/particles/position", H5T_NATIVE_DOUBLE, {10, 3}, position.data());
  });
  expect_error([&] { load_bed(path); }, {path, "particle 4", "non-finite position"});

  save_bed(path, random_bed(10, 6));
  edit_file(path, [&](hid_t f) { ASSERT_GE(H5Ldelete(f, "/materials/density", H5P_DEFAULT), 0); });
  expect_error([&] { load_bed(path); }, {path, "missing dataset /materials/density"});
}

TEST_F(BedIo, SaveIntoMissingDirectoryThrowsAndLeavesNothing) {
  const fs::path missing = dir_ / "no_such_dir";
  const std::string path = missing / "bed.h5";
  expect_error([&] { save_bed(path, random_bed(20, 7)); }, {path, "creating temporary file"});
  EXPECT_FALSE(fs::exists(missing));
  EXPECT_TRUE(list_dir(dir_).empty());
}

TEST_F(BedIo, SaveOfInconsistentBedThrowsAndWritesNothing) {
  const std::string path = dir_ / "bed.h5";
  Bed bed = random_bed(20, 8);
  bed.vy.pop_back();
  expect_error([&] { save_bed(path, bed); }, {path, "vy"});
  bed = random_bed(20, 8);
  bed.material[5] = 9;
  expect_error([&] { save_bed(path, bed); }, {path, "particle 5", "material 9"});
  bed = random_bed(20, 8);
  bed.wx[2] = std::numeric_limits<double>::infinity();
  expect_error([&] { save_bed(path, bed); }, {path, "particle 2", "angular velocity"});
  EXPECT_TRUE(list_dir(dir_).empty());
}

TEST_F(BedIo, FailedRenameRemovesTheTemporaryFile) {
  // The final name is a non-empty directory: everything is written, then the rename fails.
  const fs::path path = dir_ / "bed.h5";
  fs::create_directories(path / "occupied");
  expect_error([&] { save_bed(path, random_bed(20, 9)); }, {path.string(), "renaming"});
  EXPECT_EQ(list_dir(dir_), std::vector<std::string>{"bed.h5"});
  EXPECT_TRUE(fs::is_directory(path));
}

}  // namespace

// Cases running side by side read and write cached beds at the same time. Two threads each
// save and load their own beds 30 times: every bed comes back exactly. (Debian's libhdf5
// reports itself thread-safe; the io module also serialises its own calls, for builds that
// are not.)
TEST_F(BedIo, ConcurrentSavesAndLoadsFromTwoThreadsAreSafe) {
  std::atomic<int> mismatches{0};
  const auto work = [&](int who) {
    for (int k = 0; k < 30; ++k) {
      const Bed bed = random_bed(200 + who, 1000 * who + k);
      std::string name = std::to_string(who);  // built piecewise: GCC 12 warns falsely on "t" + ...
      name += "_";
      name += std::to_string(k);
      name += ".h5";
      const std::string path = (dir_ / name).string();
      save_bed(path, bed);
      const Bed back = load_bed(path);
      if (back.x != bed.x || back.vz != bed.vz || back.radius != bed.radius) ++mismatches;
    }
  };
  std::thread a(work, 1), b(work, 2);
  a.join();
  b.join();
  EXPECT_EQ(mismatches.load(), 0);
}
