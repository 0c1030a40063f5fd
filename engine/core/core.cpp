#include "core/core.hpp"

#include <elf.h>
#include <link.h>

#include <cstdio>
#include <cstring>
#include <istream>
#include <nlohmann/json.hpp>
#include <unordered_set>
#include <ctime>

namespace silodyn {

std::string hex64(uint64_t v) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(v));
  return buf;
}

std::string format_number(double v, int significant) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.*g", significant, v);
  return buf;
}

std::string utc_now() { return utc_iso(double(std::time(nullptr))); }

std::string utc_iso(double unix_s) {
  const std::time_t t = std::time_t(unix_s);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

namespace {

// Follows the parser's events to know the JSON pointer of the place being read, so that a
// duplicate key or a too-deep value can be named; throws from inside the parse.
class JsonLimits {
 public:
  bool operator()(int /*depth*/, nlohmann::json::parse_event_t ev, nlohmann::json& parsed) {
    using E = nlohmann::json::parse_event_t;
    switch (ev) {
      case E::object_start:
      case E::array_start:
        if (int(frames_.size()) >= kMaxJsonDepth)
          throw Error(pointer(), "arrays and objects nested more than " + std::to_string(kMaxJsonDepth) + " deep",
                      "at most " + std::to_string(kMaxJsonDepth) + " levels");
        frames_.push_back({ev == E::array_start, 0, {}, {}});
        break;
      case E::key: {
        Frame& f = frames_.back();
        f.key = parsed.get<std::string>();
        if (!f.keys.insert(f.key).second)
          throw Error(pointer(), "the key \"" + f.key.substr(0, 60) + "\" a second time in one object",
                      "each key once in an object");
        break;
      }
      case E::object_end:
      case E::array_end:
        frames_.pop_back();
        element_done();
        break;
      case E::value:
        element_done();
        break;
    }
    return true;
  }

  // the JSON pointer of the place being read ("/" at the top)
  std::string pointer() const {
    nlohmann::json::json_pointer p;  // (escapes each token, RFC 6901)
    for (const Frame& f : frames_) p = f.array ? p / f.index : p / f.key;
    return p.empty() ? "/" : p.to_string();
  }

 private:
  struct Frame {
    bool array;
    size_t index;
    std::string key;
    std::unordered_set<std::string> keys;
  };
  void element_done() {
    if (!frames_.empty() && frames_.back().array) ++frames_.back().index;
  }
  std::vector<Frame> frames_;
};

// nlohmann's parse error without its library prefix ("[json.exception.parse_error.101] parse
// error at "), its position first ("line 1, column 40"), bytes that are not printable ASCII as
// \xNN (invalid UTF-8 echoed raw garbled the terminal), and NaN or Infinity named.
std::pair<std::string, std::string> parse_error_text(const nlohmann::json::parse_error& e) {
  std::string m = e.what();
  if (const size_t at = m.find("parse error at "); at != std::string::npos) m = m.substr(at + 15);
  else if (const size_t br = m.find("] "); m.rfind("[json.exception.", 0) == 0 && br != std::string::npos) m = m.substr(br + 2);
  std::string where = "byte " + std::to_string(e.byte);
  if (m.rfind("line ", 0) == 0 || m.rfind("byte ", 0) == 0)  // (the position once, as the where)
    if (const size_t colon = m.find(": "); colon != std::string::npos) {
      where = m.substr(0, colon);
      m = m.substr(colon + 2);
    }
  std::string clean;
  for (unsigned char ch : m) {
    if (ch >= 0x20 && ch < 0x7f) {
      clean += char(ch);
    } else {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02X", ch);
      clean += buf;
    }
  }
  // the token being read when the text stopped being JSON: the last read text's tail after the
  // last character that cannot be in a word (NaN, Infinity and their prefixes are named)
  if (const size_t last = clean.rfind("last read: '"); last != std::string::npos && clean.back() == '\'') {
    const std::string read = clean.substr(last + 12, clean.size() - last - 13);
    const size_t from = read.find_last_not_of("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ-+");
    const std::string token = from == std::string::npos ? read : read.substr(from + 1);
    static const char* kNonNumbers[] = {"N", "Na", "NaN", "I", "In", "Inf", "Infinity", "-I", "-In", "-Inf", "-Infinity",
                                        "nan", "inf", "-inf"};
    for (const char* word : kNonNumbers)
      if (token == word) {
        clean += " (NaN and Infinity are not JSON numbers)";
        break;
      }
  }
  return {where, clean};
}

template <class Input>
nlohmann::json parse_with_limits(Input&& in) {
  JsonLimits limits;
  try {
    return nlohmann::json::parse(std::forward<Input>(in), std::ref(limits));
  } catch (const nlohmann::json::parse_error& e) {
    // e.byte: the byte at which the text stopped being JSON
    const auto [where, what] = parse_error_text(e);
    throw Error(where, "not valid JSON: " + what, "a JSON document");
  } catch (const nlohmann::json::exception& e) {  // out_of_range 406: a number beyond a double
    std::string m = e.what();
    if (const size_t br = m.find("] "); m.rfind("[json.exception.", 0) == 0 && br != std::string::npos) m = m.substr(br + 2);
    throw Error(limits.pointer(), "not valid JSON: " + m, "numbers within +-1.8e308");
  } catch (const std::ios_base::failure& e) {  // a stream that cannot be read (a directory opened as a file)
    throw Error("", "the text cannot be read (" + e.code().message() + ")", "a readable file of JSON text");
  }
}

}  // namespace

nlohmann::json parse_json_text(std::istream& in) { return parse_with_limits(in); }
nlohmann::json parse_json_text(const std::string& text) { return parse_with_limits(text); }

}  // namespace silodyn

namespace silodyn {

std::string build_id() {
  static const std::string id = [] {
    std::string out;
    // the first object dl_iterate_phdr reports is the executable itself
    dl_iterate_phdr(
        [](dl_phdr_info* info, size_t, void* data) -> int {
          auto& hex = *static_cast<std::string*>(data);
          for (int i = 0; i < info->dlpi_phnum; ++i) {
            const ElfW(Phdr)& ph = info->dlpi_phdr[i];
            if (ph.p_type != PT_NOTE) continue;
            const char* p = reinterpret_cast<const char*>(info->dlpi_addr + ph.p_vaddr);
            const char* end = p + ph.p_memsz;
            while (p + sizeof(ElfW(Nhdr)) <= end) {
              const auto* n = reinterpret_cast<const ElfW(Nhdr)*>(p);
              const char* name = p + sizeof(ElfW(Nhdr));
              const char* desc = name + ((n->n_namesz + 3) & ~3u);
              if (n->n_type == NT_GNU_BUILD_ID && n->n_namesz == 4 && std::memcmp(name, "GNU", 4) == 0 &&
                  desc + n->n_descsz <= end) {
                static const char digits[] = "0123456789abcdef";
                for (unsigned k = 0; k < n->n_descsz; ++k) {
                  const auto b = static_cast<unsigned char>(desc[k]);
                  hex += digits[b >> 4];
                  hex += digits[b & 15];
                }
                return 1;
              }
              p = desc + ((n->n_descsz + 3) & ~3u);
            }
          }
          return 1;  // only the executable
        },
        &out);
    return out;
  }();
  return id;
}

}  // namespace silodyn
