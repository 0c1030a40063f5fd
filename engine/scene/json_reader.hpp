// Internal to engine/scene and engine/study: reads typed values out of JSON objects with
// defaults and ranges, collecting problems instead of throwing.
#pragma once

#include <initializer_list>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "scene/scene.hpp"

namespace silodyn::scene::detail {

// A closed or half-open interval for messages and checks.
struct Range {
  double lo = -std::numeric_limits<double>::infinity();
  double hi = std::numeric_limits<double>::infinity();
  bool lo_open = false, hi_open = false;
  bool contains(double x) const {
    return (lo_open ? x > lo : x >= lo) && (hi_open ? x < hi : x <= hi);
  }
  std::string text() const;  // "a number in (0, 1]"
};
inline Range closed(double lo, double hi) { return {lo, hi, false, false}; }
inline Range left_open(double lo, double hi) { return {lo, hi, true, false}; }

std::string found_text(const nlohmann::json& v);  // a short dump of what was found
std::string escape_token(const std::string& key);  // RFC 6901: a key as one reference token (~0, ~1)
std::string join(const std::vector<std::string>& items, const std::string& sep);

class JsonReader {
 public:
  explicit JsonReader(std::vector<Problem>& problems) : problems_(problems) {}
  void problem(const std::string& pointer, const std::string& found, const std::string& allowed) {
    problems_.push_back({pointer, found, allowed});
  }
  // True when `v` is an object (else a problem is recorded); unknown keys are problems.
  bool object(const nlohmann::json& v, const std::string& ptr,
              const std::vector<std::string>& allowed);
  double number(const nlohmann::json& obj, const std::string& ptr, const char* key, double def,
                const Range& range);
  // An integer in [lo, hi] (JSON integer, or a float with an integral value).
  long long integer(const nlohmann::json& obj, const std::string& ptr, const char* key,
                    long long def, long long lo, long long hi);
  std::string choice(const nlohmann::json& obj, const std::string& ptr, const char* key,
                     const std::string& def, const std::vector<std::string>& allowed);
  std::string text(const nlohmann::json& obj, const std::string& ptr, const char* key,
                   const std::string& def);
  bool has(const nlohmann::json& obj, const char* key) const {
    return obj.is_object() && obj.contains(key);
  }
  size_t count() const { return problems_.size(); }

 private:
  std::vector<Problem>& problems_;
};

}  // namespace silodyn::scene::detail
