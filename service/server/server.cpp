// The HTTP layer of silodyn serve (server.hpp): routes, authentication, limits, errors.
#include "server/server.hpp"

#include <fcntl.h>
#include <pthread.h>
#include <sys/file.h>
#include <sys/socket.h>
#include <unistd.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <regex>
#include <type_traits>

#include "core/core.hpp"
#include "io/results.hpp"
#include "scene/scene.hpp"
#include "server/job_store.hpp"
#include "server/workers.hpp"
#include "study/study.hpp"

// After the engine's headers: <httplib.h> pulls in <resolv.h>, whose `_res` macro breaks Eigen.
#include <httplib.h>

namespace silodyn::server {

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// ---- small pieces ----------------------------------------------------------------------------

void send_error(httplib::Response& res, int status, const std::string& code, const std::string& message,
                json extra = json::object()) {
  json body = {{"code", code}, {"message", message}};
  for (auto& [k, v] : extra.items()) body[k] = v;
  res.status = status;
  res.set_content(body.dump(-1, ' ', false, json::error_handler_t::replace), "application/json");
}

// Client bytes that are not UTF-8 (a study name, a header echoed in a message) are replaced
// rather than failing the response.
void send_json(httplib::Response& res, int status, const json& body) {
  res.status = status;
  res.set_content(body.dump(-1, ' ', false, json::error_handler_t::replace), "application/json");
}

// The offset of the first byte that is not part of valid UTF-8, or npos.
size_t invalid_utf8_at(const std::string& s) {
  size_t i = 0;
  while (i < s.size()) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    size_t n = c < 0x80 ? 1 : (c >> 5) == 6 ? 2 : (c >> 4) == 14 ? 3 : (c >> 3) == 30 ? 4 : 0;
    if (n == 0 || i + n > s.size() || (n == 2 && c < 0xc2) || (n == 4 && c > 0xf4)) return i;
    for (size_t k = 1; k < n; ++k)
      if ((static_cast<unsigned char>(s[i + k]) >> 6) != 2) return i;
    if (n == 3) {
      const unsigned char d = static_cast<unsigned char>(s[i + 1]);
      if ((c == 0xe0 && d < 0xa0) || (c == 0xed && d >= 0xa0)) return i;  // overlong, surrogate
    }
    if (n == 4) {
      const unsigned char d = static_cast<unsigned char>(s[i + 1]);
      if ((c == 0xf0 && d < 0x90) || (c == 0xf4 && d >= 0x90)) return i;
    }
    i += n;
  }
  return std::string::npos;
}

std::string iso_time(double unix_s) { return unix_s > 0 ? utc_iso(unix_s) : ""; }

json time_or_null(double unix_s) { return unix_s > 0 ? json(iso_time(unix_s)) : json(nullptr); }

double now_s() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// Compares every byte whatever the inputs: the time taken does not tell how much of a guess
// was right.
bool constant_time_equal(const std::string& a, const std::string& b) {
  const size_t n = std::max(a.size(), b.size());
  unsigned diff = unsigned(a.size() != b.size());
  for (size_t i = 0; i < n; ++i) {
    const unsigned char x = i < a.size() ? a[i] : 0, y = i < b.size() ? b[i] : 0;
    diff |= unsigned(x ^ y);
  }
  return diff == 0;
}

std::string body_hash(const std::string& body) {
  StateHasher h;
  h.add_bytes(body.data(), body.size());
  StateHasher g;  // a second, independently seeded hash: 128 bits against accidental clashes
  g.add(double(body.size()));
  g.add_bytes(body.data(), body.size());
  return hex64(h.value()) + hex64(g.value());
}

bool is_loopback(const std::string& host) {
  return host == "localhost" || host == "::1" || host.rfind("127.", 0) == 0;
}

struct BindAddress {
  std::string host;
  int port = 0;
};

BindAddress parse_bind(const std::string& s) {
  BindAddress b;
  std::string port;
  if (!s.empty() && s[0] == '[') {
    const size_t close = s.find(']');
    if (close == std::string::npos || close + 1 >= s.size() || s[close + 1] != ':')
      throw Error("--bind", "\"" + s + "\"", "HOST:PORT, e.g. 127.0.0.1:8080 or [::1]:8080");
    b.host = s.substr(1, close - 1);
    port = s.substr(close + 2);
  } else {
    const size_t colon = s.rfind(':');
    if (colon == std::string::npos || colon == 0 || s.find(':') != colon)
      throw Error("--bind", "\"" + s + "\"", "HOST:PORT, e.g. 127.0.0.1:8080 or [::1]:8080");
    b.host = s.substr(0, colon);
    port = s.substr(colon + 1);
  }
  char* end = nullptr;
  const long p = std::strtol(port.c_str(), &end, 10);
  if (port.empty() || *end || p < 0 || p > 65535)
    throw Error("--bind", "port \"" + port + "\"", "0 (any free port) to 65535");
  b.port = int(p);
  return b;
}

std::string read_token(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw Error("--token-file " + path, "cannot be read", "a readable file holding one token");
  std::string t((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  while (!t.empty() && std::isspace(static_cast<unsigned char>(t.back()))) t.pop_back();
  size_t i = 0;
  while (i < t.size() && std::isspace(static_cast<unsigned char>(t[i]))) ++i;
  t = t.substr(i);
  if (t.size() < 16) throw Error("--token-file " + path, "a token of " + std::to_string(t.size()) + " characters", "at least 16 characters");
  for (char c : t)
    if (c < 0x21 || c > 0x7e) throw Error("--token-file " + path, "a token with spaces or control characters", "one line of visible ASCII");
  return t;
}

// Connection threads: a fixed number; when all are busy and `queue_limit` connections wait,
// the accept loop waits too (the kernel's backlog holds further clients), so memory and
// threads stay bounded under any load.
class BoundedPool : public httplib::TaskQueue {
 public:
  BoundedPool(size_t threads, size_t queue_limit) : limit_(queue_limit) {
    for (size_t i = 0; i < threads; ++i) threads_.emplace_back([this] { work(); });
  }
  void enqueue(std::function<void()> fn) override {
    std::unique_lock<std::mutex> lock(mutex_);
    space_.wait(lock, [&] { return jobs_.size() < limit_ || shutdown_; });
    jobs_.push_back(std::move(fn));
    ready_.notify_one();
  }
  void shutdown() override {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      shutdown_ = true;
    }
    ready_.notify_all();
    space_.notify_all();
    for (auto& t : threads_) t.join();
  }

 private:
  void work() {
    for (;;) {
      std::function<void()> fn;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        ready_.wait(lock, [&] { return !jobs_.empty() || shutdown_; });
        if (jobs_.empty()) return;
        fn = std::move(jobs_.front());
        jobs_.pop_front();
        space_.notify_one();
      }
      fn();
    }
  }
  size_t limit_;
  std::mutex mutex_;
  std::condition_variable ready_, space_;
  std::deque<std::function<void()>> jobs_;
  std::vector<std::thread> threads_;
  bool shutdown_ = false;
};

// ---- the service -----------------------------------------------------------------------------

class Service {
 public:
  Service(const ServeOptions& o, JobStore& store, Workers& workers, std::string token)
      : o_(o), store_(store), workers_(workers), token_(std::move(token)) {}

  static bool is_result_path(const std::string& path) {
    static const std::regex result(R"(/v1/studies/[^/]+/result)");
    return std::regex_match(path, result);
  }

  void install(httplib::Server& svr) {
    // Runs after the headers, before the body is read.
    svr.set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) {
      // Byte ranges are the results file's only: httplib parses a Range header on any request
      // and would cut every answer to it (a status's JSON, an error, a submission's id).
      if (!is_result_path(req.path)) const_cast<httplib::Request&>(req).ranges.clear();
      if (!authorize(req, res)) return httplib::Server::HandlerResponse::Handled;
      // A declared length over the limit is answered now (httplib itself would first read and
      // discard the whole body).
      // A chunked body has no declared length, and httplib does not bound it: refused, so that
      // no request can make the server hold more than the limit.
      if (req.method == "POST" && req.path == "/v1/studies" && !json_content_type(req, res))
        return httplib::Server::HandlerResponse::Handled;
      if (req.has_header("Transfer-Encoding")) {
        res.set_header("Connection", "close");
        send_error(res, 411, "length_required", "send the body with a Content-Length header (chunked bodies are not accepted)");
        return httplib::Server::HandlerResponse::Handled;
      }
      if (req.has_header("Content-Length")) {
        const std::string v = req.get_header_value("Content-Length");
        if (v.empty() || v.find_first_not_of("0123456789") != std::string::npos) {  // (strtoull takes signs, spaces)
          res.set_header("Connection", "close");
          send_error(res, 400, "bad_request", "Content-Length \"" + v.substr(0, 32) + "\" is not a number of bytes (allowed: digits only)");
          return httplib::Server::HandlerResponse::Handled;
        }
        if (std::strtoull(v.c_str(), nullptr, 10) > o_.max_body_bytes) {  // (too many digits: ULLONG_MAX)
          res.set_header("Connection", "close");
          send_error(res, 413, "payload_too_large",
                     "Content-Length " + v.substr(0, 32) + " is over this server's limit of " +
                         std::to_string(o_.max_body_bytes) + " bytes");
          return httplib::Server::HandlerResponse::Handled;
        }
      }
      return httplib::Server::HandlerResponse::Unhandled;
    });
    svr.Get("/v1/health", [this](const httplib::Request&, httplib::Response& res) {
      send_json(res, 200, {{"status", "ok"}, {"version", o_.version}});
    });
    svr.Get("/v1/schema", [](const httplib::Request&, httplib::Response& res) {
      res.set_content(study::study_schema_text(), "application/schema+json");
    });
    svr.Post("/v1/studies", [this](const httplib::Request& req, httplib::Response& res) { submit(req, res); });
    svr.Get("/v1/studies", [this](const httplib::Request& req, httplib::Response& res) { list(req, res); });
    svr.Get(R"(/v1/studies/([^/]+))", [this](const httplib::Request& req, httplib::Response& res) {
      if (auto row = find(req, res)) send_json(res, 200, status_json(*row, true));
    });
    svr.Delete(R"(/v1/studies/([^/]+))", [this](const httplib::Request& req, httplib::Response& res) { remove(req, res); });
    svr.Get(R"(/v1/studies/([^/]+)/result)", [this](const httplib::Request& req, httplib::Response& res) { result(req, res); });
    svr.Get(R"(/v1/studies/([^/]+)/summary)", [this](const httplib::Request& req, httplib::Response& res) { summary(req, res); });

    svr.set_error_handler([](const httplib::Request& req, httplib::Response& res) {
      if (!res.body.empty()) return;  // a route's own error
      if (res.status == 404) {
        const std::string allow = allowed_methods(req.path);
        if (!allow.empty()) {
          res.set_header("Allow", allow);
          send_error(res, 405, "method_not_allowed", req.method + " is not allowed on " + req.path + " (allowed: " + allow + ")");
        } else {
          send_error(res, 404, "not_found", "no route " + req.method + " " + req.path + " (routes: schemas/openapi.yaml)");
        }
      } else if (res.status == 413) {
        res.set_header("Connection", "close");
        send_error(res, 413, "payload_too_large", "the request body is larger than the limit of this server");
      } else if (const std::string allow = allowed_methods(req.path);
                 res.status == 400 && ((req.method != "GET" && req.method != "POST" && req.method != "DELETE") ||
                                       (!allow.empty() && !method_listed(allow, req.method)))) {
        // httplib answers 400 before routing to a method it does not know, or to a POST with no
        // body: that is a wrong method on a known path (405) or an unknown route (404)
        if (!allow.empty()) res.set_header("Allow", allow);
        if (allow.empty()) send_error(res, 404, "not_found", "no route " + req.method + " " + req.path + " (routes: schemas/openapi.yaml)");
        else send_error(res, 405, "method_not_allowed", req.method + " is not allowed on " + req.path + " (allowed: " + allow + ")");
      } else if (res.status == 400) {
        send_error(res, 400, "bad_request", "the request could not be read");
      } else if (res.status == 416) {
        send_error(res, 416, "range_not_satisfiable", "the Range header could not be read (allowed: one or more byte ranges, bytes=FIRST-[LAST] or bytes=-SUFFIX)");
      } else {
        send_error(res, res.status, "http_error", "the request could not be served (HTTP " + std::to_string(res.status) + ")");
      }
    });
    svr.set_exception_handler([](const httplib::Request& req, httplib::Response& res, std::exception_ptr ep) {
      std::string what = "unknown exception";
      try {
        std::rethrow_exception(ep);
      } catch (const std::exception& e) {
        what = e.what();
      } catch (...) {
      }
      spdlog::error("{} {}: {}", req.method, req.path, what);
      send_error(res, 500, "internal", what);
    });
    svr.set_logger([](const httplib::Request& req, const httplib::Response& res) {
      spdlog::info("{} {} {} {}", req.remote_addr, req.method, req.path, res.status);
    });
  }

 private:
  static bool method_listed(const std::string& allow, const std::string& method) {  // "GET, POST"
    for (size_t at = 0; (at = allow.find(method, at)) != std::string::npos; at += method.size())
      if ((at == 0 || allow[at - 1] == ' ') && (at + method.size() == allow.size() || allow[at + method.size()] == ','))
        return true;
    return false;
  }
  static std::string allowed_methods(const std::string& path) {
    static const std::regex study(R"(/v1/studies/[^/]+)"), sub(R"(/v1/studies/[^/]+/(result|summary))");
    if (path == "/v1/studies") return "GET, POST";
    if (path == "/v1/health" || path == "/v1/schema" || std::regex_match(path, sub)) return "GET";
    if (std::regex_match(path, study)) return "GET, DELETE";
    return "";
  }

  // Runs before the body is read: a client without the token cannot make us read 1 MB.
  bool authorize(const httplib::Request& req, httplib::Response& res) {
    if (token_.empty() || req.path == "/v1/health") return true;  // (its other methods get 405)
    const std::string h = req.get_header_value("Authorization");
    // the scheme's name is case-insensitive (RFC 7235), the token is not
    const std::string prefix = "bearer ";
    bool scheme = h.size() > prefix.size();
    for (size_t k = 0; scheme && k < prefix.size(); ++k)
      scheme = std::tolower(static_cast<unsigned char>(h[k])) == prefix[k];
    if (scheme && constant_time_equal(h.substr(prefix.size()), token_)) return true;
    res.set_header("WWW-Authenticate", "Bearer realm=\"silodyn\"");
    res.set_header("Connection", "close");
    send_error(res, 401, "unauthorized",
               h.empty()  ? "this server needs an Authorization: Bearer <token> header"
               : !scheme ? "the Authorization header is not a bearer token (allowed: Authorization: Bearer <token>)"
                         : "the bearer token is not this server's");
    return false;
  }

  std::optional<StudyRow> find(const httplib::Request& req, httplib::Response& res) {
    const std::string id = req.matches[1];
    if (!valid_study_id(id)) {
      send_error(res, 400, "bad_id", "\"" + id.substr(0, 64) + "\" is not a study id (allowed: 24 lowercase hex characters)");
      return std::nullopt;
    }
    auto row = store_.get(id);
    if (!row) send_error(res, 404, "study_not_found", "no study " + id + " (finished studies stay until deleted)");
    return row;
  }

  json status_json(const StudyRow& r, bool with_cases) {
    const std::vector<CaseRow> cases = store_.cases(r.id);
    const std::map<int, Workers::LiveCase> live =
        r.state == "running" ? workers_.live_progress(r.id) : std::map<int, Workers::LiveCase>{};
    int finished = 0, failed = 0, refused = 0;
    double simulated = 0;
    json jc = json::array();
    for (const CaseRow& c : cases) {
      const bool done = c.state == "ok" || c.state == "failed" || c.state == "refused";
      finished += done;
      failed += c.state == "failed";
      refused += c.state == "refused";
      double sim = c.simulated_s;
      const auto it = c.state == "running" ? live.find(c.index) : live.end();
      if (it != live.end()) sim = it->second.simulated_s;
      simulated += sim;
      if (with_cases) {
        json one = {{"index", c.index}, {"name", c.name}, {"state", c.state}, {"simulated_s", sim},
                    {"end_s", c.end_s}, {"wall_time_s", c.wall_time_s}, {"error", c.error}};
        if (it != live.end()) {
          one["stage"] = it->second.settling ? "settle" : "maneuver";
          if (it->second.settling) one["settled_s"] = it->second.settled_s;
        }
        jc.push_back(std::move(one));
      }
    }
    const double end = r.finished_s > 0 ? r.finished_s : (r.started_s > 0 ? now_s() : 0);
    const std::string self = "/v1/studies/" + r.id;
    json j = {{"id", r.id},
              {"name", r.name},
              {"state", r.state},
              {"submitted_utc", iso_time(r.submitted_s)},
              {"started_utc", time_or_null(r.started_s)},
              {"finished_utc", time_or_null(r.finished_s)},
              {"case_count", r.case_count},
              {"cases_finished", finished},
              {"cases_failed", failed},
              {"cases_refused", refused},
              {"attempts", r.attempts},
              {"error", r.error},
              {"wall_time_s", r.started_s > 0 ? end - r.started_s : 0.0},
              {"simulated_s", simulated},
              {"links", {{"self", self}, {"result", self + "/result"}, {"summary", self + "/summary"}}}};
    if (with_cases) j["cases"] = jc;
    return j;
  }

  // Checked before httplib reads the body (it would parse a multipart body itself).
  static bool json_content_type(const httplib::Request& req, httplib::Response& res) {
    const std::string type = req.get_header_value("Content-Type");
    std::string mime = type.substr(0, type.find(';'));
    while (!mime.empty() && mime.back() == ' ') mime.pop_back();
    for (auto& ch : mime) ch = char(std::tolower(static_cast<unsigned char>(ch)));
    if (mime.empty() || mime == "application/json") return true;
    send_error(res, 415, "unsupported_media_type", "Content-Type " + type.substr(0, 100) + " (allowed: application/json)");
    return false;
  }

  void submit(const httplib::Request& req, httplib::Response& res) {
    if (req.body.size() > o_.max_body_bytes)
      return send_error(res, 413, "payload_too_large", "the body is over this server's limit of " + std::to_string(o_.max_body_bytes) + " bytes");
    const std::string key = req.get_header_value("Idempotency-Key");
    if (req.has_header("Idempotency-Key")) {
      bool ok = !key.empty() && key.size() <= 200;
      for (char ch : key) ok = ok && ch >= 0x21 && ch <= 0x7e;
      if (!ok)
        return send_error(res, 400, "bad_idempotency_key", "Idempotency-Key: found \"" + key.substr(0, 64) +
                                                               "\" (allowed: 1 to 200 visible ASCII characters)");
    }
    if (const size_t at = invalid_utf8_at(req.body); at != std::string::npos)
      return send_error(res, 400, "malformed_json", "the body is not UTF-8 (byte " + std::to_string(at) + ")");
    json j;
    try {
      j = parse_json_text(req.body);  // also refuses nesting over 64 deep, a key twice, 1e400
    } catch (const Error& e) {
      return send_error(res, 400, "malformed_json", "the body at " + e.where() + ": " + e.problem() + " (allowed: " + e.allowed() + ")");
    }
    // the case count first: reading and checking every case of a huge sweep is itself the cost
    if (const size_t n = study::case_count(j); n > size_t(o_.max_cases))
      return send_error(res, 422, "over_budget",
                        "the study is larger than this server accepts (" + std::to_string(n) + " cases)",
                        {{"limits", {{"cases", {{"found", n}, {"allowed", o_.max_cases}}}}}});
    study::Study st;
    try {
      st = study::read_study(j, submitted_study_context(), "the submitted study");
    } catch (const scene::InvalidInput& e) {
      json problems = json::array();
      for (const auto& p : e.problems())
        problems.push_back({{"pointer", p.pointer}, {"found", p.found}, {"allowed", p.allowed}});
      return send_error(res, 400, "invalid_study",
                        std::to_string(e.problems().size()) + " problem(s) in the submitted study",
                        {{"problems", problems}});
    }
    const auto [particle_steps, output_bytes] = st.estimate();
    if (int(st.cases.size()) > o_.max_cases || particle_steps > o_.max_particle_steps ||
        output_bytes > o_.max_output_bytes) {
      return send_error(res, 422, "over_budget",
                        "the study is larger than this server accepts (" + std::to_string(st.cases.size()) +
                            " cases, " + format_number(particle_steps, 3) + " particle-steps and " +
                            format_number(output_bytes, 3) + " bytes of series and snapshots estimated)",
                        {{"limits",
                          {{"cases", {{"found", st.cases.size()}, {"allowed", o_.max_cases}}},
                           {"particle_steps", {{"found", particle_steps}, {"allowed", o_.max_particle_steps}}},
                           {"output_bytes", {{"found", output_bytes}, {"allowed", o_.max_output_bytes}}}}}});
    }
    std::vector<NewCase> cases;
    for (const auto& c : st.cases) cases.push_back({c.name, c.scene.maneuver.max_time_s(), c.refusal()});
    const JobStore::Submitted s = store_.submit(st.name, req.body, body_hash(req.body), key, cases);
    if (s.key_conflict)
      return send_error(res, 422, "idempotency_key_reused",
                        "Idempotency-Key " + key + " was used for another body (study " + s.row.id + ")");
    if (s.replayed) res.set_header("Idempotent-Replayed", "true");
    else spdlog::info("study {} ({}): queued, {} case(s)", s.row.id, s.row.name, s.row.case_count);
    workers_.wake();
    res.set_header("Location", "/v1/studies/" + s.row.id);
    const auto row = store_.get(s.row.id);
    json accepted = status_json(row ? *row : s.row, true);
    // settings the study gives that have no effect (scene::unused_settings): it runs, but says so
    json notes = json::array();
    for (const auto& n : st.notes) notes.push_back({{"pointer", n.pointer}, {"note", n.allowed + " (no effect)"}});
    accepted["notes"] = notes;
    send_json(res, 202, accepted);
  }

  void list(const httplib::Request& req, httplib::Response& res) {
    int limit = 50;
    int64_t before = 0;
    for (const char* k : {"limit", "before"})
      if (req.get_param_value_count(k) > 1)
        return send_error(res, 400, "bad_query", std::string(k) + " given " + std::to_string(req.get_param_value_count(k)) +
                                                     " times (allowed: once)");
    if (req.has_param("limit")) {
      const std::string v = req.get_param_value("limit");
      char* end = nullptr;
      const long n = std::strtol(v.c_str(), &end, 10);
      if (v.empty() || v.size() > 3 || v.find_first_not_of("0123456789") != std::string::npos || *end || n < 1 || n > 200)
        return send_error(res, 400, "bad_query", "limit=" + v.substr(0, 32) + " (allowed: 1 to 200)");
      limit = int(n);
    }
    if (req.has_param("before")) {
      const std::string id = req.get_param_value("before");
      // (a study deleted since the page link was made still marks its place)
      const auto seq = valid_study_id(id) ? store_.list_position(id) : std::nullopt;
      if (!seq) return send_error(res, 400, "bad_query", "before=" + id.substr(0, 64) + " (allowed: the id of a listed study)");
      before = *seq;
    }
    for (const auto& [k, v] : req.params)
      if (k != "limit" && k != "before")
        return send_error(res, 400, "bad_query", "unknown parameter " + k.substr(0, 32) + " (allowed: limit, before)");
    const std::vector<StudyRow> rows = store_.list(limit + 1, before);
    json out = json::array();
    for (size_t i = 0; i < rows.size() && int(i) < limit; ++i) out.push_back(status_json(rows[i], false));
    json next = nullptr;
    if (int(rows.size()) > limit)
      next = "/v1/studies?limit=" + std::to_string(limit) + "&before=" + rows[size_t(limit) - 1].id;
    send_json(res, 200, {{"studies", out}, {"next", next}});
  }

  // The finished study's file, or the reason there is none (409 / 404).
  std::optional<std::string> result_file(const StudyRow& r, httplib::Response& res) {
    if (r.state == "queued" || r.state == "running") {
      send_error(res, 409, "not_finished", "study " + r.id + " is " + r.state + "; the result is served once it has finished");
      return std::nullopt;
    }
    const std::string path = Workers::result_path(o_.data_dir, r.id);
    if (!r.has_result || !fs::exists(path)) {
      send_error(res, 404, "no_result", "study " + r.id + " is " + r.state + " without a result file" +
                                            (r.error.empty() ? "" : " (" + r.error + ")"));
      return std::nullopt;
    }
    return path;
  }

  void result(const httplib::Request& req, httplib::Response& res) {
    const auto row = find(req, res);
    if (!row) return;
    const auto path = result_file(*row, res);
    if (!path) return;
    auto file = std::make_shared<std::ifstream>(*path, std::ios::binary);
    std::error_code ec;
    const auto size = fs::file_size(*path, ec);
    if (!*file || ec) return send_error(res, 500, "internal", "the result file of study " + row->id + " cannot be read");
    // Byte ranges. httplib (0.11) parses the Range header into req.ranges, then mishandles
    // some: a start at or past the end got 206 with a length that wraps around, an end past the
    // file a length it never sent, several ranges parts with a total length of 0. So one range
    // is checked and clamped here (RFC 9110: past the end 416; an end past the file is its
    // end), several are ignored (the whole file, as RFC 9110 allows). httplib reads req.ranges
    // only after this handler, hence the const_cast.
    auto& ranges = const_cast<httplib::Request&>(req).ranges;
    if (ranges.size() > 1) ranges.clear();
    if (ranges.size() == 1) {
      auto& [first, last] = ranges.front();
      using Offset = std::decay_t<decltype(last)>;
      bool satisfiable = true;
      if (first < 0) {  // bytes=-N: the last N bytes
        satisfiable = last > 0 && size > 0;
        last = std::min(last, Offset(size));
      } else {
        satisfiable = uintmax_t(first) < size && (last < 0 || last >= first);
        if (last >= 0 && uintmax_t(last) >= size) last = Offset(size) - 1;
      }
      if (!satisfiable) {
        ranges.clear();  // (else httplib would cut this error's own body to the range)
        res.set_header("Content-Range", "bytes */" + std::to_string(size));
        return send_error(res, 416, "range_not_satisfiable",
                          "the range is outside the result file (allowed: byte offsets 0 to " +
                              std::to_string(size > 0 ? size - 1 : 0) + ")");
      }
    }
    res.set_header("Content-Disposition", "attachment; filename=\"" + row->name + ".h5\"");
    res.set_content_provider(size_t(size), "application/x-hdf5",
                             [file](size_t offset, size_t length, httplib::DataSink& sink) {
                               std::vector<char> buf(std::min<size_t>(length, 1 << 20));
                               file->seekg(std::streamoff(offset));
                               file->read(buf.data(), std::streamsize(buf.size()));
                               const auto got = file->gcount();
                               if (got <= 0) return false;
                               return sink.write(buf.data(), size_t(got));
                             });
  }

  void summary(const httplib::Request& req, httplib::Response& res) {
    const auto row = find(req, res);
    if (!row) return;
    const auto path = result_file(*row, res);
    if (!path) return;
    send_json(res, 200, study::summary_json(io::read_results(*path)));
  }

  void remove(const httplib::Request& req, httplib::Response& res) {
    const auto row = find(req, res);
    if (!row) return;
    const auto state = store_.request_cancel(row->id);
    if (!state) return send_error(res, 404, "study_not_found", "no study " + row->id);
    if (*state == "cancelled" && row->state == "queued") {
      spdlog::info("study {}: cancelled before it started", row->id);
    } else if (*state == "running") {
      workers_.cancel(row->id);
      spdlog::info("study {}: cancel requested", row->id);
    } else {
      store_.remove(row->id);  // the database first: a study is never listed without its files
      std::error_code ec;
      fs::remove_all(Workers::study_dir(o_.data_dir, row->id), ec);
      spdlog::info("study {}: deleted", row->id);
      res.status = 204;
      return;
    }
    const auto now = store_.get(row->id);
    send_json(res, 202, status_json(now ? *now : *row, true));
  }

  const ServeOptions& o_;
  JobStore& store_;
  Workers& workers_;
  std::string token_;
};

}  // namespace

int serve(const ServeOptions& o) {
  if (o.data_dir.empty()) throw Error("--data", "missing", "a directory for the job database and results");
  const BindAddress bind = parse_bind(o.bind);
  const std::string token = o.token_file.empty() ? "" : read_token(o.token_file);
  if (token.empty() && !is_loopback(bind.host))
    throw Error("--bind " + o.bind, "a non-loopback address without --token-file",
                "127.0.0.1 / ::1 / localhost, or give --token-file so that clients must authenticate");
  std::error_code ec;
  fs::create_directories(fs::path(o.data_dir) / "studies", ec);
  if (ec) throw Error("--data " + o.data_dir, "cannot be created: " + ec.message(), "a writable directory");

  // Logs on stderr; stdout carries only the "listening on" line.
  auto logger = spdlog::stderr_color_mt("silodyn");
  spdlog::set_default_logger(logger);

  // SIGINT / SIGTERM are taken by one thread (sigwait), so every other thread, started below,
  // inherits the blocked mask.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  // One server per data directory: a second one would queue the first one's running studies
  // again (recover) and run them twice. The lock goes with the process (flock), so a server
  // killed with -9 leaves none behind.
  const std::string lock_path = (fs::path(o.data_dir) / "serve.lock").string();
  const int lock_fd = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock_fd < 0) throw Error("--data " + o.data_dir, std::string("cannot open ") + lock_path + ": " + std::strerror(errno), "a writable directory");
  struct Lock {
    int fd;
    ~Lock() { ::close(fd); }  // (so that a server started again in one process can take it)
  } lock{lock_fd};
  if (::flock(lock_fd, LOCK_EX | LOCK_NB) != 0)
    throw Error("--data " + o.data_dir, "another silodyn serve is using this data directory", "one server per data directory");
  JobStore store((fs::path(o.data_dir) / "silodyn.db").string());
  const JobStore::Recovered recovered = store.recover();
  if (const int n = recovered.requeued; n > 0) spdlog::info("{} interrupted stud{} queued again", n, n == 1 ? "y" : "ies");
  for (const auto& id : recovered.failed)
    spdlog::warn("study {}: the server died while running it {} times: failed, not run again", id,
                 JobStore::kMaxInterruptions);
  Workers workers(store, {o.data_dir, o.workers, o.threads_per_worker, o.version});
  // failed studies whose finished cases are still on disk as checkpoints get their results file
  if (const int n = workers.salvage(); n > 0)
    spdlog::info("{} failed stud{} given a results file from their checkpoints", n, n == 1 ? "y" : "ies");

  httplib::Server svr;
  const size_t http_threads = size_t(std::max(1, o.http_threads));
  svr.new_task_queue = [http_threads] { return new BoundedPool(http_threads, 4 * http_threads); };
  svr.set_payload_max_length(o.max_body_bytes);
  svr.set_read_timeout(10, 0);
  svr.set_write_timeout(60, 0);
  svr.set_keep_alive_max_count(100);
  // An open connection holds a connection thread while it waits for its next request: short, so
  // that idle clients (a pool of keep-alive connections, a port scan) do not hold up the others.
  svr.set_keep_alive_timeout(2);
  Service service(o, store, workers, token);
  service.install(svr);
  // httplib listens with a backlog of 5, so a burst of clients gets refused connections and
  // retries (1 s and more); the socket is listened on again with the system's maximum.
  int listen_fd = -1;
  // Not httplib's default options: its SO_REUSEPORT let a second server bind the same port and
  // take half of the connections (one of them perhaps without a token). SO_REUSEADDR only lets
  // a restarted server bind while old connections wait out TIME_WAIT.
  svr.set_socket_options([&listen_fd](socket_t sock) {
    int yes = 1;
    ::setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);
    listen_fd = sock;
  });

  int port = bind.port;
  if (port == 0) {
    port = svr.bind_to_any_port(bind.host);
    if (port < 0) throw Error("--bind " + o.bind, "cannot bind", "a free local address");
  } else if (!svr.bind_to_port(bind.host, port)) {
    throw Error("--bind " + o.bind, "cannot bind (in use, or not an address of this machine)", "a free local address");
  }
  if (listen_fd >= 0) ::listen(listen_fd, SOMAXCONN);
  const std::string shown = bind.host.find(':') != std::string::npos ? "[" + bind.host + "]" : bind.host;
  std::cout << "silodyn serve: listening on http://" << shown << ":" << port << " (data " << o.data_dir << ")"
            << std::endl;
  spdlog::info("workers: {}, token: {}, max body {} bytes, max cases {}, max particle-steps {}, max output bytes {}",
               o.workers, token.empty() ? "none (loopback)" : "required", o.max_body_bytes, o.max_cases,
               format_number(o.max_particle_steps, 3), format_number(o.max_output_bytes, 3));
  workers.start();

  std::thread waiter([&] {
    int sig = 0;
    sigwait(&signals, &sig);
    spdlog::info("signal {}: stopping", sig);
    svr.stop();
  });
  svr.listen_after_bind();
  // listen returned: either a signal (waiter stopped it) or a socket error. Make sure the
  // waiter ends in both cases.
  if (svr.is_running()) svr.stop();
  pthread_kill(waiter.native_handle(), SIGTERM);
  waiter.join();
  workers.stop();
  spdlog::info("stopped; interrupted studies resume on the next start");
  return 0;
}

}  // namespace silodyn::server
