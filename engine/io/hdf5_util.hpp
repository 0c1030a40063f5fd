// Internal to engine/io: what bed_io.cpp and results.cpp share on top of the HDF5 C API.
//
// Every hid_t lives in an Hid (closed on scope exit, whatever path is taken), every HDF5 call
// is checked through a Site, and every failure becomes a silodyn::Error
// "<file>: <step> failed (HDF5: ...)". QuietHdf5 switches HDF5's automatic error printing off
// while we are inside the library.
#pragma once

#include <fcntl.h>
#include <hdf5.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <new>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "core/core.hpp"

namespace silodyn::io::detail {

// Owns one HDF5 identifier and closes it with the matching H5?close.
class Hid {
 public:
  using Closer = herr_t (*)(hid_t);

  Hid() = default;
  Hid(hid_t id, Closer closer) : id_(id), closer_(closer) {}
  Hid(Hid&& other) noexcept
      : id_(std::exchange(other.id_, H5I_INVALID_HID)), closer_(other.closer_) {}
  Hid& operator=(Hid&& other) noexcept {
    if (this != &other) {
      reset();
      id_ = std::exchange(other.id_, H5I_INVALID_HID);
      closer_ = other.closer_;
    }
    return *this;
  }
  Hid(const Hid&) = delete;
  Hid& operator=(const Hid&) = delete;
  ~Hid() { reset(); }

  hid_t get() const { return id_; }
  // Closes now and returns the close status (for a file, closing is when data is flushed).
  herr_t close() {
    const herr_t status = id_ >= 0 ? closer_(id_) : 0;
    id_ = H5I_INVALID_HID;
    return status;
  }

 private:
  void reset() {
    if (id_ >= 0) closer_(id_);
    id_ = H5I_INVALID_HID;
  }

  hid_t id_ = H5I_INVALID_HID;
  Closer closer_ = nullptr;
};

// Cases running side by side read and write cached beds at the same time. Debian's libhdf5
// is built thread-safe (H5is_library_threadsafe), but HDF5 builds without that option are
// not, so every entry point of this module holds this one lock while inside the library.
inline std::recursive_mutex& hdf5_lock() {
  static std::recursive_mutex m;
  return m;
}

// Holds the HDF5 lock, turns HDF5's automatic error printing off and restores whatever was
// there before on scope exit. Every public io function starts with one.
class QuietHdf5 {
 public:
  QuietHdf5() : lock_(hdf5_lock()) {
    saved_ = H5Eget_auto2(H5E_DEFAULT, &func_, &data_) >= 0;
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  }
  QuietHdf5(const QuietHdf5&) = delete;
  QuietHdf5& operator=(const QuietHdf5&) = delete;
  ~QuietHdf5() {
    if (saved_) H5Eset_auto2(H5E_DEFAULT, func_, data_);
  }

 private:
  std::lock_guard<std::recursive_mutex> lock_;
  H5E_auto2_t func_ = nullptr;
  void* data_ = nullptr;
  bool saved_ = false;
};

inline herr_t collect_hdf5_error(unsigned n, const H5E_error2_t* err, void* client_data) {
  auto* descs = static_cast<std::vector<std::string>*>(client_data);
  if (err->desc != nullptr && err->desc[0] != '\0') {
    descs->emplace_back(err->desc);
  } else if (n == 0 && err->func_name != nullptr) {
    descs->emplace_back(std::string(err->func_name) + " failed");
  }
  return 0;
}

// " (HDF5: <outermost description>; <innermost description>)" from the current error stack,
// or "" if the stack is empty.
inline std::string hdf5_detail() {
  std::vector<std::string> descs;
  H5Ewalk2(H5E_DEFAULT, H5E_WALK_DOWNWARD, collect_hdf5_error, &descs);
  if (descs.empty()) return "";
  std::string detail = " (HDF5: " + descs.front();
  if (descs.size() > 1 && descs.back() != descs.front()) detail += "; " + descs.back();
  return detail + ")";
}

// The file an operation is about, for error messages.
class Site {
 public:
  explicit Site(const std::string& path) : path_(path) {}

  const std::string& path() const { return path_; }
  [[noreturn]] void fail(const std::string& what, const std::string& allowed = "") const {
    throw Error(path_, what, allowed);
  }
  [[noreturn]] void hdf5_fail(const std::string& step) const {
    fail(step + " failed" + hdf5_detail());
  }
  Hid own(hid_t id, Hid::Closer closer, const std::string& step) const {
    if (id < 0) hdf5_fail(step);
    return Hid(id, closer);
  }
  void check(herr_t status, const std::string& step) const {
    if (status < 0) hdf5_fail(step);
  }

 private:
  const std::string& path_;
};

// ---- writing -----------------------------------------------------------------------------

// A variable-length string type (in memory and in the file).
inline Hid make_string_type(const Site& site, H5T_cset_t cset = H5T_CSET_UTF8) {
  Hid type = site.own(H5Tcopy(H5T_C_S1), H5Tclose, "creating a string type");
  site.check(H5Tset_size(type.get(), H5T_VARIABLE), "creating a string type");
  site.check(H5Tset_cset(type.get(), cset), "creating a string type");
  return type;
}

// A scalar variable-length UTF-8 string attribute `name` on `loc`, which is `where` ("/x/").
inline void write_string_attr(const Site& site, hid_t loc, const std::string& where,
                              const char* name, const std::string& value) {
  const std::string step = "writing attribute " + where + name;
  if (value.find('\0') != std::string::npos) site.fail(where + name + " contains a NUL byte");
  Hid type = make_string_type(site);
  Hid space = site.own(H5Screate(H5S_SCALAR), H5Sclose, step);
  Hid attr = site.own(H5Acreate2(loc, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT),
                      H5Aclose, step);
  const char* data = value.c_str();
  site.check(H5Awrite(attr.get(), type.get(), &data), step);
}

// A scalar numeric attribute: `value` in memory type `mem_type`, stored as `file_type`.
inline void write_scalar_attr(const Site& site, hid_t loc, const std::string& where,
                              const char* name, hid_t file_type, hid_t mem_type,
                              const void* value) {
  const std::string step = "writing attribute " + where + name;
  Hid space = site.own(H5Screate(H5S_SCALAR), H5Sclose, step);
  Hid attr = site.own(H5Acreate2(loc, name, file_type, space.get(), H5P_DEFAULT, H5P_DEFAULT),
                      H5Aclose, step);
  site.check(H5Awrite(attr.get(), mem_type, value), step);
}

// fsync of a file or directory; returns errno or 0.
inline int sync_path(const std::string& p, bool directory) {
  const int fd = ::open(p.c_str(), directory ? (O_RDONLY | O_DIRECTORY) : O_RDONLY);
  if (fd < 0) return errno;
  const int rc = ::fsync(fd);
  const int err = rc == 0 ? 0 : errno;
  ::close(fd);
  return err;
}

// The temporary name a file is written under before it is renamed to `final_path`: in the same
// directory, ".<name>.tmp.<host>.<pid>.<n>", unique across threads of one process (n) and
// across processes sharing a directory, containers included (host: pids repeat there).
inline std::string temp_path(const std::string& final_path) {
  static std::atomic<unsigned> counter{0};
  char host[64] = "host";
  if (::gethostname(host, sizeof host - 1) != 0) std::snprintf(host, sizeof host, "host");
  host[sizeof host - 1] = 0;
  const std::filesystem::path p(final_path);
  // Appended piecewise: GCC 12 warns falsely (-Wrestrict) about "." + std::string.
  std::string name = ".";
  name.append(p.filename().string()).append(".tmp.").append(host).append(".");
  name.append(std::to_string(::getpid())).append(".").append(std::to_string(counter++));
  return (p.parent_path() / name).string();
}

// fsync of the directory holding `path` (best effort: makes a rename into it durable).
inline void sync_parent(const std::string& path) {
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  static_cast<void>(sync_path(parent.empty() ? std::string(".") : parent.string(), true));
}

// ---- reading -----------------------------------------------------------------------------

// Why `path` cannot be opened as an HDF5 file, checked before HDF5 is asked to open it.
inline void check_is_hdf5_file(const Site& site, const std::string& kind) {
  std::error_code ec;
  const std::filesystem::file_status status = std::filesystem::status(site.path(), ec);
  if (status.type() == std::filesystem::file_type::not_found) site.fail("file not found");
  if (status.type() == std::filesystem::file_type::directory) {
    site.fail("is a directory, not a " + kind + " file");
  }
  const htri_t is_hdf5 = H5Fis_hdf5(site.path().c_str());
  if (is_hdf5 < 0) site.hdf5_fail("opening the file");
  if (is_hdf5 == 0) site.fail("not an HDF5 file");
}

inline bool has_attr(const Site& site, hid_t loc, const std::string& where, const char* name) {
  const htri_t exists = H5Aexists(loc, name);
  if (exists < 0) site.hdf5_fail("looking for attribute " + where + name);
  return exists > 0;
}

// Opens scalar (single-value) attribute `name` of `loc`, which is `where` ("/x/").
inline Hid open_attr(const Site& site, hid_t loc, const std::string& where, const char* name) {
  if (!has_attr(site, loc, where, name)) site.fail("missing attribute " + where + name);
  Hid attr =
      site.own(H5Aopen(loc, name, H5P_DEFAULT), H5Aclose, "opening attribute " + where + name);
  Hid space = site.own(H5Aget_space(attr.get()), H5Sclose, "reading attribute " + where + name);
  if (H5Sget_simple_extent_npoints(space.get()) != 1) {
    site.fail("attribute " + where + name + " is not a single value");
  }
  return attr;
}

// Reads a scalar string from an attribute or a dataset (`is_dataset`): variable-length, or
// fixed-length as other writers may produce.
inline std::string read_string(const Site& site, hid_t obj, bool is_dataset,
                               const std::string& step) {
  Hid file_type = site.own(is_dataset ? H5Dget_type(obj) : H5Aget_type(obj), H5Tclose, step);
  if (H5Tget_class(file_type.get()) != H5T_STRING) site.fail(step + ": not a string");
  const htri_t is_variable = H5Tis_variable_str(file_type.get());
  if (is_variable < 0) site.hdf5_fail(step);
  const H5T_cset_t cset = H5Tget_cset(file_type.get());
  if (cset < 0) site.hdf5_fail(step);
  const auto read = [&](hid_t mem_type, void* buf) {
    site.check(is_dataset ? H5Dread(obj, mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, buf)
                          : H5Aread(obj, mem_type, buf),
               step);
  };
  if (is_variable > 0) {
    Hid mem_type = make_string_type(site, cset);
    char* raw = nullptr;
    read(mem_type.get(), &raw);
    const std::unique_ptr<char, herr_t (*)(void*)> owned(raw, H5free_memory);
    return raw != nullptr ? std::string(raw) : std::string();
  }
  // Fixed-length: read with room for a terminator.
  const size_t size = H5Tget_size(file_type.get());
  if (size == 0) site.hdf5_fail(step);
  Hid mem_type = site.own(H5Tcopy(H5T_C_S1), H5Tclose, step);
  site.check(H5Tset_size(mem_type.get(), size + 1), step);
  site.check(H5Tset_strpad(mem_type.get(), H5T_STR_NULLTERM), step);
  site.check(H5Tset_cset(mem_type.get(), cset), step);
  std::vector<char> buf(size + 1, '\0');
  read(mem_type.get(), buf.data());
  return std::string(buf.data());
}

inline std::string read_string_attr(const Site& site, hid_t loc, const std::string& where,
                                    const char* name) {
  Hid attr = open_attr(site, loc, where, name);
  return read_string(site, attr.get(), false, "reading attribute " + where + name);
}

// A scalar integer attribute, read at 64 bits (any integer type in the file), signed or not.
template <class T>
T read_integer_attr(const Site& site, hid_t loc, const std::string& where, const char* name) {
  static_assert(sizeof(T) == 8, "read at 64 bits");
  Hid attr = open_attr(site, loc, where, name);
  const std::string step = "reading attribute " + where + name;
  Hid file_type = site.own(H5Aget_type(attr.get()), H5Tclose, step);
  if (H5Tget_class(file_type.get()) != H5T_INTEGER) {
    site.fail("attribute " + where + name + " is not an integer");
  }
  T value = 0;
  site.check(H5Aread(attr.get(), std::is_signed_v<T> ? H5T_NATIVE_INT64 : H5T_NATIVE_UINT64, &value),
             step);
  return value;
}
inline int64_t read_int_attr(const Site& site, hid_t loc, const std::string& where,
                             const char* name) {
  return read_integer_attr<int64_t>(site, loc, where, name);
}
inline uint64_t read_uint_attr(const Site& site, hid_t loc, const std::string& where,
                               const char* name) {
  return read_integer_attr<uint64_t>(site, loc, where, name);
}

// A dataset's shape must fit the bytes the file stores for it: no filter silodyn writes packs
// more than 1032 bytes into one (deflate's limit), so a damaged shape that asks for more is
// refused before anything is allocated from it (a huge allocation, zeroed, took minutes and
// gigabytes before the read could fail).
inline void check_stored(const Site& site, hid_t dset, const std::string& where, double bytes_wanted) {
  const double stored = static_cast<double>(H5Dget_storage_size(dset));
  if (bytes_wanted > 1032.0 * stored + 65536.0) {
    site.fail("damaged: dataset " + where + " has a shape of " + std::to_string(static_cast<uint64_t>(bytes_wanted)) +
              " bytes but stores " + std::to_string(static_cast<uint64_t>(stored)));
  }
}

// Runs a file's whole read: a damaged file whose sizes ask for more memory than there is
// (std::bad_alloc, std::length_error) ends in an Error naming the file, not in the bare
// exception.
template <class Read>
auto read_guarded(const Site& site, Read&& read) {
  try {
    return read();
  } catch (const std::bad_alloc&) {
    site.fail("damaged: a size it holds is beyond what can be allocated");
  } catch (const std::length_error&) {
    site.fail("damaged: a size it holds is beyond what can be allocated");
  }
  throw std::logic_error("unreachable");  // (Site::fail throws)
}

// Checks the root attributes `format` and `format_version` that every silodyn file has.
// Versions from `oldest` (0: only `version`) up to `version` are read; returns the file's.
inline uint64_t check_format(const Site& site, hid_t root, const std::string& format, uint64_t version,
                             const std::string& kind, uint64_t oldest = 0) {
  if (!has_attr(site, root, "/", "format")) {
    site.fail("missing attribute /format (not a silodyn " + kind + " file?)");
  }
  const std::string found = read_string_attr(site, root, "/", "format");
  if (found != format) {
    site.fail("attribute /format is \"" + found + "\", not a silodyn " + kind + " file",
              "\"" + format + "\"");
  }
  const uint64_t found_version = read_uint_attr(site, root, "/", "format_version");
  const uint64_t low = oldest == 0 ? version : oldest;
  if (found_version < low || found_version > version) {
    site.fail("unsupported format_version " + std::to_string(found_version),
              low == version ? std::to_string(version) : std::to_string(low) + " to " + std::to_string(version));
  }
  return found_version;
}

}  // namespace silodyn::io::detail
