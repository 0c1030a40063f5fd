// STL reading and writing (see walls.hpp).
//
// Format detection: a file is binary when its size is exactly 84 + 50 n bytes, n being the
// little-endian uint32 at byte 80. Many binary exporters start the 80-byte header with
// "solid", so the keyword alone decides nothing. A file of any other size is read as ASCII if
// it starts with "solid" and holds no NUL byte (ASCII STL never does); otherwise it is
// reported as a broken binary file (truncated, or with bytes after the last triangle).
//
// The facet normals stored in either format are ignored: the geometry is the vertices, and
// many exporters write zero or stale normals.

#include <array>
#include <bit>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#include "dem/walls.hpp"

namespace silodyn::dem {
namespace {

constexpr size_t kBinaryHeaderBytes = 80;
constexpr size_t kBinaryPreambleBytes = 84;  // header + uint32 triangle count
constexpr size_t kBinaryTriangleBytes = 50;  // normal, 3 vertices (12 float32) + uint16

uint32_t load_u32_le(const unsigned char* bytes) {
  return static_cast<uint32_t>(bytes[0]) | (static_cast<uint32_t>(bytes[1]) << 8) |
         (static_cast<uint32_t>(bytes[2]) << 16) | (static_cast<uint32_t>(bytes[3]) << 24);
}

float load_f32_le(const unsigned char* bytes) {
  return std::bit_cast<float>(load_u32_le(bytes));
}

void store_u32_le(uint32_t value, std::string& out) {
  for (int shift = 0; shift < 32; shift += 8) out.push_back(static_cast<char>(value >> shift));
}

void store_f32_le(float value, std::string& out) {
  store_u32_le(std::bit_cast<uint32_t>(value), out);
}

std::string read_whole_file(const std::string& path) {
  std::error_code ec;
  const auto status = std::filesystem::status(path, ec);
  if (ec || !std::filesystem::exists(status)) {
    throw Error(path, "cannot read STL file: no such file", "");
  }
  if (std::filesystem::is_directory(status)) {
    throw Error(path, "cannot read STL file: it is a directory", "");
  }
  if (!std::filesystem::is_regular_file(status)) {  // a pipe would block the reader, a device never end
    throw Error(path, "cannot read STL file: not a regular file (a pipe, device or socket)", "an STL file");
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path, "cannot open STL file for reading", "");
  in.seekg(0, std::ios::end);
  const std::streamoff size = in.tellg();
  if (size < 0) throw Error(path, "cannot determine the size of the STL file", "");
  in.seekg(0, std::ios::beg);
  std::string data(static_cast<size_t>(size), '\0');
  if (size > 0 && !in.read(data.data(), size)) throw Error(path, "read error", "");
  return data;
}

// ---- binary -----------------------------------------------------------------------------

std::vector<StlTriangle> parse_binary(const std::string& path, const std::string& data,
                                      uint32_t count) {
  if (count == 0) throw Error(path, "binary STL contains no triangles", "");
  std::vector<StlTriangle> triangles(count);
  const auto* bytes = reinterpret_cast<const unsigned char*>(data.data());
  for (uint32_t i = 0; i < count; ++i) {
    // Skip the 12-byte normal; read three vertices.
    const unsigned char* record = bytes + kBinaryPreambleBytes + kBinaryTriangleBytes * i + 12;
    Vec3* vertices[3] = {&triangles[i].a, &triangles[i].b, &triangles[i].c};
    for (int vertex = 0; vertex < 3; ++vertex) {
      for (int axis = 0; axis < 3; ++axis) {
        const float value = load_f32_le(record + 12 * vertex + 4 * axis);
        if (!std::isfinite(value)) {
          throw Error(path + ": triangle " + std::to_string(i + 1) + " of " + std::to_string(count),
                      "non-finite vertex coordinate", "finite numbers");
        }
        (*vertices[vertex])[axis] = static_cast<double>(value);
      }
    }
  }
  return triangles;
}

// ---- ASCII ------------------------------------------------------------------------------

bool equals_ignoring_case(std::string_view a, std::string_view b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i) {
    if (std::tolower(static_cast<unsigned char>(a[i])) !=
        std::tolower(static_cast<unsigned char>(b[i]))) {
      return false;
    }
  }
  return true;
}

bool is_space(char ch) {
  return ch == ' ' || ch == '\t' || ch == '\n' || ch == '\r' || ch == '\f' || ch == '\v';
}

bool starts_with_solid(const std::string& data) {
  size_t i = 0;
  while (i < data.size() && is_space(data[i])) ++i;
  if (data.size() - i < 5 || !equals_ignoring_case(std::string_view(data).substr(i, 5), "solid")) {
    return false;
  }
  return i + 5 == data.size() || is_space(data[i + 5]);
}

// Whitespace-separated tokens with the 1-based line each one is on.
class TokenReader {
 public:
  TokenReader(const std::string& path, std::string_view text) : path_(path), text_(text) {}

  // The next token, or an empty view at end of input.
  std::string_view next() {
    skip_space();
    const size_t start = pos_;
    while (pos_ < text_.size() && !is_space(text_[pos_])) ++pos_;
    return text_.substr(start, pos_ - start);
  }

  // Skips to the start of the next line (for the free-text name after solid / endsolid).
  void skip_rest_of_line() {
    while (pos_ < text_.size() && text_[pos_] != '\n') ++pos_;
  }

  bool at_end() {
    skip_space();
    return pos_ >= text_.size();
  }

  int line() const { return line_; }

  [[noreturn]] void fail(const std::string& what, const std::string& allowed = "") const {
    throw Error(path_ + ":" + std::to_string(line_), what, allowed);
  }

  // Consumes a keyword, failing with a message that says what was expected.
  void expect(std::string_view keyword, std::string_view context) {
    const std::string_view token = next();
    if (token.empty()) {
      fail("unexpected end of file (truncated?) " + std::string(context) + ": expected '" +
           std::string(keyword) + "'");
    }
    if (!equals_ignoring_case(token, keyword)) {
      fail("expected '" + std::string(keyword) + "' " + std::string(context) + ", found '" +
           std::string(token) + "'");
    }
  }

  // Consumes a decimal number. Non-finite values ("nan", "inf") and values outside the range
  // of double fail when `require_finite`; otherwise non-finite values are returned as read.
  double number(std::string_view context, bool require_finite) {
    std::string_view token = next();
    if (token.empty()) {
      fail("unexpected end of file (truncated?) " + std::string(context) + ": expected a number");
    }
    const std::string text(token);
    if (token.front() == '+') token.remove_prefix(1);
    double value = 0.0;
    const auto [end, ec] = std::from_chars(token.data(), token.data() + token.size(), value);
    if (end != token.data() + token.size() ||
        (ec != std::errc() && ec != std::errc::result_out_of_range)) {
      fail("expected a number " + std::string(context) + ", found '" + text + "'");
    }
    if (ec == std::errc::result_out_of_range) {
      value = std::numeric_limits<double>::quiet_NaN();
    }
    if (require_finite && !std::isfinite(value)) {
      fail("non-finite or out-of-range vertex coordinate '" + text + "'", "finite numbers");
    }
    return value;
  }

 private:
  void skip_space() {
    while (pos_ < text_.size() && is_space(text_[pos_])) {
      if (text_[pos_] == '\n') ++line_;
      ++pos_;
    }
  }

  const std::string& path_;
  std::string_view text_;
  size_t pos_ = 0;
  int line_ = 1;
};

std::vector<StlTriangle> parse_ascii(const std::string& path, const std::string& data) {
  TokenReader reader(path, data);
  std::vector<StlTriangle> triangles;
  reader.expect("solid", "at the start of an ASCII STL");
  reader.skip_rest_of_line();
  for (;;) {
    const std::string_view token = reader.next();
    if (token.empty()) {
      reader.fail("unexpected end of file (truncated?): expected 'facet' or 'endsolid'");
    }
    if (equals_ignoring_case(token, "endsolid")) {
      reader.skip_rest_of_line();
      if (reader.at_end()) break;
      // Several solids in one file are allowed; anything else after endsolid is not.
      reader.expect("solid", "after 'endsolid'");
      reader.skip_rest_of_line();
      continue;
    }
    if (!equals_ignoring_case(token, "facet")) {
      reader.fail("expected 'facet' or 'endsolid', found '" + std::string(token) + "'");
    }
    reader.expect("normal", "after 'facet'");
    for (int axis = 0; axis < 3; ++axis) reader.number("in 'facet normal'", false);
    reader.expect("outer", "after the facet normal");
    reader.expect("loop", "after 'outer'");
    StlTriangle triangle;
    Vec3* vertices[3] = {&triangle.a, &triangle.b, &triangle.c};
    for (Vec3* vertex : vertices) {
      reader.expect("vertex", "in 'outer loop' (a facet has exactly 3 vertices)");
      for (int axis = 0; axis < 3; ++axis) (*vertex)[axis] = reader.number("in 'vertex'", true);
    }
    reader.expect("endloop", "after the third vertex");
    reader.expect("endfacet", "after 'endloop'");
    triangles.push_back(triangle);
  }
  if (triangles.empty()) throw Error(path, "ASCII STL contains no triangles", "");
  return triangles;
}

}  // namespace

std::vector<StlTriangle> read_stl(const std::string& path) {
  const std::string data = read_whole_file(path);
  if (data.empty()) throw Error(path, "STL file is empty", "");
  const auto* bytes = reinterpret_cast<const unsigned char*>(data.data());
  uint64_t binary_size = 0;
  uint32_t count = 0;
  if (data.size() >= kBinaryPreambleBytes) {
    count = load_u32_le(bytes + kBinaryHeaderBytes);
    binary_size = kBinaryPreambleBytes + uint64_t{kBinaryTriangleBytes} * count;
    if (data.size() == binary_size) return parse_binary(path, data, count);
  }
  if (starts_with_solid(data) && data.find('\0') == std::string::npos) {
    return parse_ascii(path, data);
  }
  if (data.size() < kBinaryPreambleBytes) {
    throw Error(path,
                "truncated or not an STL file: " + std::to_string(data.size()) +
                    " bytes is too short for a binary STL (84-byte header), and it is not "
                    "ASCII STL (which starts with 'solid')",
                "");
  }
  if (data.size() < binary_size) {
    const uint64_t complete = (data.size() - kBinaryPreambleBytes) / kBinaryTriangleBytes;
    throw Error(
        path + ": triangle " + std::to_string(complete + 1) + " of " + std::to_string(count),
        "binary STL truncated: the header promises " + std::to_string(count) + " triangles (" +
            std::to_string(binary_size) + " bytes) but the file has " +
            std::to_string(data.size()) + " bytes",
        "");
  }
  throw Error(path,
              "malformed binary STL: " + std::to_string(data.size() - binary_size) +
                  " bytes after the " + std::to_string(count) +
                  " triangles the header promises (size must be 84 + 50 * count)",
              "");
}

void write_stl_binary(const std::string& path, const std::vector<StlTriangle>& triangles) {
  if (triangles.size() > std::numeric_limits<uint32_t>::max()) {
    throw Error(path,
                "too many triangles for a binary STL (" + std::to_string(triangles.size()) + ")",
                "at most 4294967295");
  }
  std::string out;
  out.reserve(kBinaryPreambleBytes + kBinaryTriangleBytes * triangles.size());
  // The header deliberately does not start with "solid".
  std::string header = "binary STL written by silodyn";
  header.resize(kBinaryHeaderBytes, '\0');
  out += header;
  store_u32_le(static_cast<uint32_t>(triangles.size()), out);
  for (size_t i = 0; i < triangles.size(); ++i) {
    const StlTriangle& t = triangles[i];
    if (!t.a.allFinite() || !t.b.allFinite() || !t.c.allFinite()) {
      throw Error(
          path + ": triangle " + std::to_string(i + 1) + " of " + std::to_string(triangles.size()),
          "non-finite vertex coordinate", "finite numbers");
    }
    Vec3 normal = (t.b - t.a).cross(t.c - t.a);  // stored as a courtesy; read_stl ignores it
    const double length = normal.norm();
    normal = length > 0.0 ? Vec3(normal / length) : Vec3::Zero();
    const std::array<const Vec3*, 4> vectors = {&normal, &t.a, &t.b, &t.c};
    for (const Vec3* v : vectors) {
      for (int axis = 0; axis < 3; ++axis) store_f32_le(static_cast<float>((*v)[axis]), out);
    }
    out.push_back('\0');  // uint16 attribute byte count = 0
    out.push_back('\0');
  }
  std::ofstream file(path, std::ios::binary | std::ios::trunc);
  if (!file) throw Error(path, "cannot open STL file for writing", "");
  file.write(out.data(), static_cast<std::streamsize>(out.size()));
  file.close();
  if (!file) throw Error(path, "write error", "");
}

}  // namespace silodyn::dem
