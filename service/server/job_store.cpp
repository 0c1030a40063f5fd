// SQLite behind JobStore (job_store.hpp). Schema version 3 (PRAGMA user_version); version 1
// (no case state 'refused') and version 2 (no studies.interruptions) are migrated on open.
#include "server/job_store.hpp"

#include <sqlite3.h>

#include <chrono>
#include <cstdio>
#include <mutex>
#include <random>

#include "core/core.hpp"

namespace silodyn::server {

namespace {

constexpr int kSchemaVersion = 3;

const char* kSchema = R"sql(
CREATE TABLE IF NOT EXISTS studies (
  seq INTEGER PRIMARY KEY AUTOINCREMENT,
  id TEXT NOT NULL UNIQUE,
  name TEXT NOT NULL,
  state TEXT NOT NULL CHECK (state IN ('queued','running','done','failed','cancelled')),
  submitted_s REAL NOT NULL,
  started_s REAL NOT NULL DEFAULT 0,
  finished_s REAL NOT NULL DEFAULT 0,
  error TEXT NOT NULL DEFAULT '',
  definition TEXT NOT NULL,
  body_hash TEXT NOT NULL,
  idempotency_key TEXT UNIQUE,
  case_count INTEGER NOT NULL,
  attempts INTEGER NOT NULL DEFAULT 0,
  cancel_requested INTEGER NOT NULL DEFAULT 0,
  has_result INTEGER NOT NULL DEFAULT 0,
  interruptions INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS cases (
  study_id TEXT NOT NULL REFERENCES studies(id) ON DELETE CASCADE,
  idx INTEGER NOT NULL,
  name TEXT NOT NULL,
  state TEXT NOT NULL CHECK (state IN ('pending','running','ok','failed','cancelled','refused')),
  simulated_s REAL NOT NULL DEFAULT 0,
  end_s REAL NOT NULL DEFAULT 0,
  wall_time_s REAL NOT NULL DEFAULT 0,
  error TEXT NOT NULL DEFAULT '',
  PRIMARY KEY (study_id, idx)
);
CREATE INDEX IF NOT EXISTS studies_by_state ON studies(state, seq);
CREATE TABLE IF NOT EXISTS removed_studies (
  id TEXT PRIMARY KEY,
  seq INTEGER NOT NULL
);
)sql";

// Version 1 -> 2: the cases table's CHECK gains 'refused'. SQLite cannot change a CHECK in
// place: the old table is renamed, kSchema creates the new one, the rows are copied over.
const char* kMigrate1To2Before = "ALTER TABLE cases RENAME TO cases_v1;";
const char* kMigrate1To2After = R"sql(
INSERT INTO cases (study_id, idx, name, state, simulated_s, end_s, wall_time_s, error)
  SELECT study_id, idx, name, state, simulated_s, end_s, wall_time_s, error FROM cases_v1;
DROP TABLE cases_v1;
)sql";
// Versions 1 and 2 -> 3: studies.interruptions (times the server died while running it), and
// removed_studies (a deleted study's place in the list, for a page link that names it), which
// kSchema creates.
const char* kMigrateTo3 = "ALTER TABLE studies ADD COLUMN interruptions INTEGER NOT NULL DEFAULT 0;";

double now_s() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// One prepared statement; binds by position (1-based), steps, reads columns.
class Stmt {
 public:
  Stmt(sqlite3* db, const char* sql, const std::string& where) : db_(db), where_(where) {
    if (sqlite3_prepare_v2(db, sql, -1, &s_, nullptr) != SQLITE_OK) fail("preparing");
  }
  ~Stmt() { sqlite3_finalize(s_); }
  Stmt& bind(int i, const std::string& v) {
    check(sqlite3_bind_text(s_, i, v.data(), int(v.size()), SQLITE_TRANSIENT));
    return *this;
  }
  Stmt& bind(int i, double v) {
    check(sqlite3_bind_double(s_, i, v));
    return *this;
  }
  Stmt& bind(int i, int64_t v) {
    check(sqlite3_bind_int64(s_, i, v));
    return *this;
  }
  Stmt& bind(int i, int v) { return bind(i, int64_t(v)); }
  Stmt& bind_null(int i) {
    check(sqlite3_bind_null(s_, i));
    return *this;
  }
  bool step() {  // true: a row is available
    const int rc = sqlite3_step(s_);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    fail("running");
    return false;
  }
  std::string text(int c) const {
    const unsigned char* t = sqlite3_column_text(s_, c);
    return t ? std::string(reinterpret_cast<const char*>(t), size_t(sqlite3_column_bytes(s_, c))) : "";
  }
  double real(int c) const { return sqlite3_column_double(s_, c); }
  int64_t integer(int c) const { return sqlite3_column_int64(s_, c); }

 private:
  void check(int rc) {
    if (rc != SQLITE_OK) fail("binding");
  }
  [[noreturn]] void fail(const char* step) const {
    throw Error(where_, std::string(step) + " a statement failed: " + sqlite3_errmsg(db_));
  }
  sqlite3* db_;
  sqlite3_stmt* s_ = nullptr;
  std::string where_;
};

constexpr const char* kStudyColumns =
    "seq, id, name, state, submitted_s, started_s, finished_s, error, definition, body_hash, "
    "coalesce(idempotency_key, ''), case_count, attempts, cancel_requested, has_result";

StudyRow read_study_row(const Stmt& s) {
  StudyRow r;
  r.seq = s.integer(0);
  r.id = s.text(1);
  r.name = s.text(2);
  r.state = s.text(3);
  r.submitted_s = s.real(4);
  r.started_s = s.real(5);
  r.finished_s = s.real(6);
  r.error = s.text(7);
  r.definition = s.text(8);
  r.body_hash = s.text(9);
  r.idempotency_key = s.text(10);
  r.case_count = int(s.integer(11));
  r.attempts = int(s.integer(12));
  r.cancel_requested = s.integer(13) != 0;
  r.has_result = s.integer(14) != 0;
  return r;
}

}  // namespace

JobStore::JobStore(const std::string& path) : path_(path) {
  const int flags = SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX;
  if (sqlite3_open_v2(path.c_str(), &db_, flags, nullptr) != SQLITE_OK) {
    const std::string msg = db_ ? sqlite3_errmsg(db_) : "out of memory";
    sqlite3_close(db_);
    db_ = nullptr;
    throw Error(path, "cannot open the job database: " + msg, "a writable file in the data directory");
  }
  sqlite3_busy_timeout(db_, 5000);
  try {
    exec("PRAGMA journal_mode=WAL");
    exec("PRAGMA synchronous=FULL");
    exec("PRAGMA foreign_keys=ON");
    int version = 0;
    {
      Stmt s(db_, "PRAGMA user_version", path_);
      if (s.step()) version = int(s.integer(0));
    }
    if (version > kSchemaVersion)
      throw Error(path, "job database schema version " + std::to_string(version) + " (written by a newer silodyn)",
                  "version " + std::to_string(kSchemaVersion) + " or older");
    exec("BEGIN IMMEDIATE");
    if (version == 1) exec(kMigrate1To2Before);
    exec(kSchema);
    if (version == 1) exec(kMigrate1To2After);
    if (version == 1 || version == 2) exec(kMigrateTo3);
    exec(("PRAGMA user_version=" + std::to_string(kSchemaVersion)).c_str());
    exec("COMMIT");
  } catch (...) {
    sqlite3_close(db_);
    db_ = nullptr;
    throw;
  }
}

JobStore::~JobStore() {
  if (db_) sqlite3_close(db_);
}

void JobStore::exec(const char* sql) {
  char* err = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &err) != SQLITE_OK) {
    const std::string msg = err ? err : sqlite3_errmsg(db_);
    sqlite3_free(err);
    throw Error(path_, "job database: " + msg);
  }
}

namespace {
// BEGIN IMMEDIATE ... COMMIT, rolled back if the body throws.
template <class F>
auto transaction(sqlite3* db, const std::string& where, F&& body) {
  auto run = [&](const char* sql) {
    char* err = nullptr;
    if (sqlite3_exec(db, sql, nullptr, nullptr, &err) != SQLITE_OK) {
      const std::string msg = err ? err : sqlite3_errmsg(db);
      sqlite3_free(err);
      throw Error(where, std::string("job database: ") + msg);
    }
  };
  run("BEGIN IMMEDIATE");
  try {
    if constexpr (std::is_void_v<decltype(body())>) {
      body();
      run("COMMIT");
    } else {
      auto result = body();
      run("COMMIT");
      return result;
    }
  } catch (...) {
    sqlite3_exec(db, "ROLLBACK", nullptr, nullptr, nullptr);
    throw;
  }
}
}  // namespace

JobStore::Recovered JobStore::recover() {
  std::lock_guard<std::mutex> lock(mutex_);
  return transaction(db_, path_, [&] {
    Recovered out;
    // Studies still 'running' were running when the process died (a clean stop requeues them).
    Stmt(db_, "UPDATE studies SET interruptions=interruptions+1 WHERE state='running'", path_).step();
    {
      Stmt q(db_, "SELECT id FROM studies WHERE state='running' AND interruptions>=?", path_);
      q.bind(1, kMaxInterruptions);
      while (q.step()) out.failed.push_back(q.text(0));
    }
    const std::string why = "the server died while running this study " + std::to_string(kMaxInterruptions) +
                            " times (killed, or out of memory: a study's series are held in memory until each "
                            "case ends); not run again";
    for (const auto& id : out.failed) {
      // the case (or cases) it was running when it died the last time: the likely cause
      Stmt r(db_, "UPDATE cases SET state='failed', error=? WHERE study_id=? AND state='running'", path_);
      r.bind(1, "the server died while running this case (killed, or out of memory)").bind(2, id).step();
      Stmt c(db_, "UPDATE cases SET state='cancelled' WHERE study_id=? AND state='pending'", path_);
      c.bind(1, id).step();
      Stmt u(db_, "UPDATE studies SET state='failed', finished_s=?, error=? WHERE id=?", path_);
      u.bind(1, now_s()).bind(2, why).bind(3, id).step();
    }
    Stmt(db_, "UPDATE cases SET state='pending', simulated_s=0 WHERE state='running'", path_).step();
    Stmt s(db_, "UPDATE studies SET state='queued' WHERE state='running'", path_);
    s.step();
    out.requeued = sqlite3_changes(db_);
    return out;
  });
}

JobStore::Submitted JobStore::submit(const std::string& name, const std::string& definition,
                                     const std::string& body_hash, const std::string& idempotency_key,
                                     const std::vector<NewCase>& cases) {
  std::lock_guard<std::mutex> lock(mutex_);
  return transaction(db_, path_, [&] {
    Submitted out;
    if (!idempotency_key.empty()) {
      Stmt q(db_, (std::string("SELECT ") + kStudyColumns + " FROM studies WHERE idempotency_key=?").c_str(), path_);
      q.bind(1, idempotency_key);
      if (q.step()) {
        out.row = read_study_row(q);
        out.replayed = out.row.body_hash == body_hash;
        out.key_conflict = !out.replayed;
        return out;
      }
    }
    StudyRow r;
    r.name = name;
    r.state = "queued";
    r.submitted_s = now_s();
    r.definition = definition;
    r.body_hash = body_hash;
    r.idempotency_key = idempotency_key;
    r.case_count = int(cases.size());
    for (int attempt = 0;; ++attempt) {
      r.id = new_study_id();
      Stmt q(db_, "SELECT 1 FROM studies WHERE id=?", path_);
      q.bind(1, r.id);
      if (!q.step()) break;
      if (attempt > 8) throw Error(path_, "could not draw an unused study id");
    }
    Stmt ins(db_,
             "INSERT INTO studies (id, name, state, submitted_s, definition, body_hash, idempotency_key, case_count) "
             "VALUES (?, ?, 'queued', ?, ?, ?, ?, ?)",
             path_);
    ins.bind(1, r.id).bind(2, r.name).bind(3, r.submitted_s).bind(4, r.definition).bind(5, r.body_hash);
    if (idempotency_key.empty()) ins.bind_null(6);
    else ins.bind(6, idempotency_key);
    ins.bind(7, r.case_count);
    ins.step();
    r.seq = sqlite3_last_insert_rowid(db_);
    for (size_t i = 0; i < cases.size(); ++i) {
      const bool refused = !cases[i].refused.empty();
      Stmt ci(db_, "INSERT INTO cases (study_id, idx, name, state, end_s, error) VALUES (?, ?, ?, ?, ?, ?)", path_);
      ci.bind(1, r.id).bind(2, int(i)).bind(3, cases[i].name).bind(4, std::string(refused ? "refused" : "pending"));
      ci.bind(5, cases[i].end_s).bind(6, cases[i].refused);
      ci.step();
    }
    out.row = r;
    return out;
  });
}

std::optional<StudyRow> JobStore::claim_next() {
  std::lock_guard<std::mutex> lock(mutex_);
  return transaction(db_, path_, [&]() -> std::optional<StudyRow> {
    Stmt q(db_, (std::string("SELECT ") + kStudyColumns + " FROM studies WHERE state='queued' ORDER BY seq LIMIT 1").c_str(), path_);
    if (!q.step()) return std::nullopt;
    StudyRow r = read_study_row(q);
    if (r.started_s == 0) r.started_s = now_s();
    r.state = "running";
    r.attempts += 1;
    Stmt u(db_, "UPDATE studies SET state='running', started_s=?, attempts=? WHERE id=?", path_);
    u.bind(1, r.started_s).bind(2, r.attempts).bind(3, r.id);
    u.step();
    return r;
  });
}

void JobStore::case_started(const std::string& id, int index) {
  std::lock_guard<std::mutex> lock(mutex_);
  Stmt u(db_, "UPDATE cases SET state='running' WHERE study_id=? AND idx=?", path_);
  u.bind(1, id).bind(2, index);
  u.step();
}

void JobStore::case_finished(const std::string& id, int index, const std::string& state, double simulated_s,
                             double wall_time_s, const std::string& error) {
  std::lock_guard<std::mutex> lock(mutex_);
  Stmt u(db_, "UPDATE cases SET state=?, simulated_s=?, wall_time_s=?, error=? WHERE study_id=? AND idx=?", path_);
  u.bind(1, state).bind(2, simulated_s).bind(3, wall_time_s).bind(4, error).bind(5, id).bind(6, index);
  u.step();
  // a case run to its end: the study progresses, so the deaths so far were not all its doing (a
  // study running beside one that kills the server is not failed for it)
  if (state == "ok" || state == "failed") {
    Stmt r(db_, "UPDATE studies SET interruptions=0 WHERE id=?", path_);
    r.bind(1, id).step();
  }
}

void JobStore::reset_cases(const std::string& id, const std::vector<int>& indices) {
  std::lock_guard<std::mutex> lock(mutex_);
  transaction(db_, path_, [&] {
    for (int i : indices) {
      Stmt u(db_, "UPDATE cases SET state='pending', simulated_s=0, wall_time_s=0, error='' WHERE study_id=? AND idx=?", path_);
      u.bind(1, id).bind(2, i);
      u.step();
    }
  });
}

void JobStore::finish(const std::string& id, const std::string& state, const std::string& error, bool has_result) {
  std::lock_guard<std::mutex> lock(mutex_);
  transaction(db_, path_, [&] {
    Stmt u(db_, "UPDATE studies SET state=?, error=?, finished_s=?, has_result=? WHERE id=?", path_);
    u.bind(1, state).bind(2, error).bind(3, now_s()).bind(4, int(has_result)).bind(5, id);
    u.step();
    Stmt c(db_, "UPDATE cases SET state='cancelled' WHERE study_id=? AND state IN ('pending','running')", path_);
    c.bind(1, id);
    c.step();
  });
}

std::vector<std::string> JobStore::failed_without_result() {
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<std::string> ids;
  Stmt q(db_, "SELECT id FROM studies WHERE state='failed' AND has_result=0 ORDER BY seq", path_);
  while (q.step()) ids.push_back(q.text(0));
  return ids;
}

void JobStore::requeue(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  transaction(db_, path_, [&] {
    Stmt c(db_, "UPDATE cases SET state='pending', simulated_s=0 WHERE study_id=? AND state IN ('running','cancelled')", path_);
    c.bind(1, id);
    c.step();
    Stmt u(db_, "UPDATE studies SET state='queued' WHERE id=? AND state='running'", path_);
    u.bind(1, id);
    u.step();
  });
}

std::optional<std::string> JobStore::request_cancel(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  return transaction(db_, path_, [&]() -> std::optional<std::string> {
    Stmt q(db_, "SELECT state FROM studies WHERE id=?", path_);
    q.bind(1, id);
    if (!q.step()) return std::nullopt;
    const std::string state = q.text(0);
    if (state == "queued") {
      Stmt u(db_, "UPDATE studies SET state='cancelled', finished_s=?, error='cancelled before it started' WHERE id=?", path_);
      u.bind(1, now_s()).bind(2, id);
      u.step();
      Stmt c(db_, "UPDATE cases SET state='cancelled' WHERE study_id=? AND state != 'refused'", path_);
      c.bind(1, id);
      c.step();
      return std::string("cancelled");
    }
    if (state == "running") {
      Stmt u(db_, "UPDATE studies SET cancel_requested=1 WHERE id=?", path_);
      u.bind(1, id);
      u.step();
    }
    return state;
  });
}

bool JobStore::remove(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  return transaction(db_, path_, [&] {
    Stmt c(db_, "DELETE FROM cases WHERE study_id=?", path_);
    c.bind(1, id);
    c.step();
    Stmt keep(db_, "INSERT OR REPLACE INTO removed_studies (id, seq) SELECT id, seq FROM studies WHERE id=?", path_);
    keep.bind(1, id).step();
    Stmt u(db_, "DELETE FROM studies WHERE id=?", path_);
    u.bind(1, id);
    u.step();
    return sqlite3_changes(db_) > 0;
  });
}

std::optional<int64_t> JobStore::list_position(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  for (const char* sql : {"SELECT seq FROM studies WHERE id=?", "SELECT seq FROM removed_studies WHERE id=?"}) {
    Stmt q(db_, sql, path_);
    q.bind(1, id);
    if (q.step()) return q.integer(0);
  }
  return std::nullopt;
}

std::optional<StudyRow> JobStore::get(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  Stmt q(db_, (std::string("SELECT ") + kStudyColumns + " FROM studies WHERE id=?").c_str(), path_);
  q.bind(1, id);
  if (!q.step()) return std::nullopt;
  return read_study_row(q);
}

std::vector<CaseRow> JobStore::cases(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  Stmt q(db_, "SELECT idx, name, state, simulated_s, end_s, wall_time_s, error FROM cases WHERE study_id=? ORDER BY idx", path_);
  q.bind(1, id);
  std::vector<CaseRow> out;
  while (q.step()) {
    CaseRow c;
    c.index = int(q.integer(0));
    c.name = q.text(1);
    c.state = q.text(2);
    c.simulated_s = q.real(3);
    c.end_s = q.real(4);
    c.wall_time_s = q.real(5);
    c.error = q.text(6);
    out.push_back(std::move(c));
  }
  return out;
}

std::vector<StudyRow> JobStore::list(int limit, int64_t before_seq) {
  std::lock_guard<std::mutex> lock(mutex_);
  Stmt q(db_, (std::string("SELECT ") + kStudyColumns + " FROM studies WHERE seq < ? ORDER BY seq DESC LIMIT ?").c_str(), path_);
  q.bind(1, before_seq > 0 ? before_seq : INT64_MAX).bind(2, limit);
  std::vector<StudyRow> out;
  while (q.step()) out.push_back(read_study_row(q));
  return out;
}

int JobStore::count_in_state(const std::string& state) {
  std::lock_guard<std::mutex> lock(mutex_);
  Stmt q(db_, "SELECT count(*) FROM studies WHERE state=?", path_);
  q.bind(1, state);
  return q.step() ? int(q.integer(0)) : 0;
}

std::string new_study_id() {
  static std::mutex m;
  static std::random_device rd;
  std::lock_guard<std::mutex> lock(m);
  std::string id;
  static const char* hex = "0123456789abcdef";
  for (int i = 0; i < 3; ++i) {
    const uint32_t a = rd(), b = rd();
    const uint64_t v = (uint64_t(a) << 32) | b;
    for (int k = 0; k < 8; ++k) id += hex[(v >> (4 * k)) & 15];
  }
  return id;
}

bool valid_study_id(const std::string& s) {
  if (s.size() != 24) return false;
  for (char c : s)
    if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) return false;
  return true;
}

}  // namespace silodyn::server
