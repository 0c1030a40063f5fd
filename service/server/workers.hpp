// The service's worker pool: N threads take the oldest queued study from the JobStore and run
// it through the same engine code as `silodyn run` (study::run_study), one study per worker.
//
// Files of a study, under <data>/studies/<id>/:
//   cases/<index>.h5  one checkpoint per finished case (written atomically, before the
//                     database says the case is finished), so an interrupted study resumes
//                     without rerunning finished cases;
//   result.h5         the study's results file, written atomically once every case has run;
//                     the database marks the study finished only after the rename. A study
//                     that failed without one (salvage) gets it from the checkpoints.
#pragma once

#include <atomic>
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "io/results.hpp"
#include "scene/scene.hpp"
#include "study/study.hpp"
#include "server/job_store.hpp"

namespace silodyn::server {

struct WorkerOptions {
  std::string data_dir;
  int workers = 1;
  int threads_per_worker = 0;  // 0: cores / workers (at least 1)
  std::string version;         // written into results files
};

// How a submitted study is read: no files on the server may be named.
scene::ReadContext submitted_study_context();

class Workers {
 public:
  Workers(JobStore& store, WorkerOptions options);
  ~Workers();
  void start();
  // Interrupts running studies (they go back to the queue, finished cases kept) and joins.
  void stop();
  void wake();  // a study was queued
  // Asks the worker running `id` to stop it (the study ends cancelled). false: not running here.
  bool cancel(const std::string& id);
  // Where a running case is: settling its granular bed (its settling time so far) or in its
  // maneuver (the maneuver's simulated time).
  struct LiveCase {
    bool settling = false;
    double simulated_s = 0;  // maneuver time; 0 while settling
    double settled_s = 0;    // settling time, while settling
  };
  // The running cases of a study (case index -> where it is); empty if not running.
  std::map<int, LiveCase> live_progress(const std::string& id);

  // At a start, before start(): every failed study without a results file whose finished
  // cases left checkpoints (it died kMaxInterruptions times, or its results file could not be
  // written, a full disk say) gets one from them, with the cases not finished as the store has
  // them (failed with the error, or cancelled). Returns how many files it wrote; a study whose
  // file still cannot be written is left for the next start.
  int salvage();

  static std::string study_dir(const std::string& data_dir, const std::string& id);
  static std::string result_path(const std::string& data_dir, const std::string& id);

 private:
  struct Running {
    std::atomic<bool> cancel{false};
    bool user_cancel = false;
    std::map<int, LiveCase> live;  // guarded by Workers::mutex_
  };
  void loop();
  void run(const StudyRow& row);
  std::string build() const;  // the version and build id, stamped on each checkpoint
  study::Checkpoints read_checkpoints(const StudyRow& row, const study::Study& st, bool check_build);

  JobStore& store_;
  WorkerOptions options_;
  std::mutex mutex_;
  std::condition_variable cv_;
  bool stopping_ = false;
  bool woken_ = false;  // wake() since the last look at the queue
  std::map<std::string, std::shared_ptr<Running>> running_;
  std::vector<std::thread> threads_;
};

// An error as a client reads it (a study's `error`): on one line, at most 2000 characters, and
// with the data directory's path shown as DATA (the log keeps the whole text): HDF5's error
// stacks span lines and name the server's files.
std::string client_error_text(std::string text, const std::string& data_dir);

}  // namespace silodyn::server
