#include "scene/json_reader.hpp"

#include <cmath>

namespace silodyn::scene::detail {

using nlohmann::json;

std::string Range::text() const {
  const auto end = [](double v) {
    return std::isinf(v) ? std::string(v < 0 ? "-inf" : "inf") : format_number(v, 6);
  };
  if (std::isinf(hi) && !std::isinf(lo)) return std::string("a number ") + (lo_open ? "> " : ">= ") + end(lo);
  return std::string("a number in ") + (lo_open ? "(" : "[") + end(lo) + ", " + end(hi) +
         (hi_open ? ")" : "]");
}

std::string found_text(const json& v) {
  std::string s = v.dump();
  if (s.size() > 60) s = s.substr(0, 57) + "...";
  return s;
}

std::string escape_token(const std::string& key) {
  std::string out;
  for (char ch : key) out += ch == '~' ? "~0" : ch == '/' ? "~1" : std::string(1, ch);
  return out;
}

std::string join(const std::vector<std::string>& items, const std::string& sep) {
  std::string out;
  for (const auto& i : items) out += (out.empty() ? "" : sep) + i;
  return out;
}

bool JsonReader::object(const json& v, const std::string& ptr,
                        const std::vector<std::string>& allowed) {
  if (!v.is_object()) {
    problem(ptr, found_text(v), "an object");  // "" is the whole document (RFC 6901)
    return false;
  }
  for (auto it = v.begin(); it != v.end(); ++it) {
    bool known = false;
    for (const auto& a : allowed) known = known || a == it.key();
    if (!known)
      problem(ptr + "/" + escape_token(it.key()), "unknown key", allowed.empty() ? "no keys" : join(allowed, ", "));
  }
  return true;
}

double JsonReader::number(const json& obj, const std::string& ptr, const char* key, double def,
                          const Range& range) {
  if (!has(obj, key)) return def;
  const json& v = obj.at(key);
  const std::string p = ptr + "/" + key;
  if (!v.is_number()) {
    problem(p, found_text(v), range.text());
    return def;
  }
  const double x = v.get<double>();
  if (!std::isfinite(x) || !range.contains(x)) {
    problem(p, found_text(v), range.text());
    return def;
  }
  return x;
}

long long JsonReader::integer(const json& obj, const std::string& ptr, const char* key,
                              long long def, long long lo, long long hi) {
  if (!has(obj, key)) return def;
  const json& v = obj.at(key);
  const std::string p = ptr + "/" + key;
  const std::string allowed = "an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]";
  if (v.is_number_integer()) {
    const long long x = v.is_number_unsigned() && v.get<unsigned long long>() > 9.0e18
                            ? hi + 1
                            : v.get<long long>();
    if (x >= lo && x <= hi) return x;
  } else if (v.is_number_float()) {
    const double x = v.get<double>();
    if (std::isfinite(x) && x == std::floor(x) && x >= double(lo) && x <= double(hi))
      return static_cast<long long>(x);
  }
  problem(p, found_text(v), allowed);
  return def;
}

std::string JsonReader::choice(const json& obj, const std::string& ptr, const char* key,
                               const std::string& def, const std::vector<std::string>& allowed) {
  if (!has(obj, key)) return def;
  const json& v = obj.at(key);
  if (v.is_string())
    for (const auto& a : allowed)
      if (v.get<std::string>() == a) return a;
  std::vector<std::string> quoted;
  for (const auto& a : allowed) quoted.push_back("\"" + a + "\"");
  problem(ptr + "/" + key, found_text(v), "one of " + join(quoted, ", "));
  return def;
}

std::string JsonReader::text(const json& obj, const std::string& ptr, const char* key,
                             const std::string& def) {
  if (!has(obj, key)) return def;
  const json& v = obj.at(key);
  if (!v.is_string()) {
    problem(ptr + "/" + key, found_text(v), "a string");
    return def;
  }
  return v.get<std::string>();
}

}  // namespace silodyn::scene::detail
