// The service's durable job queue: studies and their cases in one SQLite database
// (<data>/silodyn.db). Every change is one transaction (WAL journal, synchronous=FULL), so a
// crash at any point leaves the last committed state: after a restart, recover() puts studies
// that were running back in the queue and their unfinished cases back to pending.
//
// States: study queued -> running -> done | failed | cancelled (queued -> cancelled too);
// case pending -> running -> ok | failed | cancelled, or refused from the start (its scene was
// refused; "invalid_cases": "record"). Thread-safe (one connection, one mutex).
#pragma once

#include <cstdint>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

struct sqlite3;

namespace silodyn::server {

struct CaseRow {
  int index = 0;
  std::string name;
  std::string state;  // pending | running | ok | failed | cancelled | refused
  double simulated_s = 0, end_s = 0, wall_time_s = 0;
  std::string error;
};

struct StudyRow {
  int64_t seq = 0;  // submission order
  std::string id;   // 24 lowercase hex characters
  std::string name;
  std::string state;  // queued | running | done | failed | cancelled
  double submitted_s = 0, started_s = 0, finished_s = 0;  // Unix time; 0 = not yet
  std::string error;
  std::string definition;  // the submitted study JSON (text, as received)
  std::string body_hash;   // of the submitted bytes (idempotency)
  std::string idempotency_key;
  int case_count = 0;
  int attempts = 0;  // times a worker started it (> 1 after an interrupted run)
  bool cancel_requested = false;
  bool has_result = false;  // a result file was written (state done, failed or cancelled)
};

struct NewCase {
  std::string name;
  double end_s = 0;  // the case's simulated end time (upper bound)
  std::string refused;  // not empty: the case's scene was refused (state refused, this error)
};

class JobStore {
 public:
  // Opens or creates the database. Throws silodyn::Error naming the file on failure or when
  // the database was written by a newer schema.
  explicit JobStore(const std::string& path);
  ~JobStore();
  JobStore(const JobStore&) = delete;
  JobStore& operator=(const JobStore&) = delete;

  // After a crash: studies the process died running are queued again (running cases ->
  // pending), except those it has now died running kMaxInterruptions times without finishing a
  // case in between (case_finished resets the count), which fail: a study that kills the
  // server, by running it out of memory say, would otherwise do so at every start, and the
  // studies queued behind it would never run. The cases it was running at its last death are
  // failed, its pending ones cancelled; Workers::salvage then writes the results file from the
  // finished cases' checkpoints.
  static constexpr int kMaxInterruptions = 3;
  struct Recovered {
    int requeued = 0;
    std::vector<std::string> failed;  // ids
  };
  Recovered recover();

  struct Submitted {
    StudyRow row;
    bool replayed = false;      // the idempotency key was seen with the same body
    bool key_conflict = false;  // the key was seen with another body (row: that study)
  };
  Submitted submit(const std::string& name, const std::string& definition, const std::string& body_hash,
                   const std::string& idempotency_key, const std::vector<NewCase>& cases);

  // The oldest queued study, now running (attempts + 1); nullopt when none is queued.
  std::optional<StudyRow> claim_next();
  void case_started(const std::string& id, int index);
  void case_finished(const std::string& id, int index, const std::string& state, double simulated_s,
                     double wall_time_s, const std::string& error);
  // Cases back to pending (an interrupted run's unfinished cases, or a checkpoint that is gone).
  void reset_cases(const std::string& id, const std::vector<int>& indices);
  void finish(const std::string& id, const std::string& state, const std::string& error, bool has_result);
  // Failed studies with no results file (died too often, or the file could not be written),
  // oldest first: Workers::salvage's work at a start.
  std::vector<std::string> failed_without_result();
  // A running study interrupted by shutdown: back to the queue, unfinished cases pending.
  void requeue(const std::string& id);

  // queued -> cancelled at once (returns "cancelled"); running -> cancel_requested (returns
  // "running"); otherwise returns the state unchanged; nullopt when there is no such study.
  std::optional<std::string> request_cancel(const std::string& id);
  bool remove(const std::string& id);  // its list position is kept (list_position)

  std::optional<StudyRow> get(const std::string& id);
  std::vector<CaseRow> cases(const std::string& id);
  // Newest first; `before_seq` > 0 lists only studies submitted before that one.
  std::vector<StudyRow> list(int limit, int64_t before_seq);
  // The seq of a study, or of one since removed (a page link may name it); nullopt if never seen.
  std::optional<int64_t> list_position(const std::string& id);
  int count_in_state(const std::string& state);

 private:
  sqlite3* db_ = nullptr;
  std::string path_;
  std::mutex mutex_;
  void exec(const char* sql);
};

// A fresh id: 24 lowercase hex characters from the OS random source.
std::string new_study_id();
bool valid_study_id(const std::string& s);

}  // namespace silodyn::server
