// The worker pool (workers.hpp).
#include "server/workers.hpp"

#include <spdlog/spdlog.h>
#include <tbb/info.h>

#include <algorithm>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>

#include "core/core.hpp"
#include "io/results.hpp"
#include "study/study.hpp"

namespace silodyn::server {

namespace fs = std::filesystem;

scene::ReadContext submitted_study_context() {
  scene::ReadContext ctx;
  ctx.files_allowed = false;  // vehicles by name: the built-in and installed directories
  return ctx;
}

std::string Workers::study_dir(const std::string& data_dir, const std::string& id) {
  return (fs::path(data_dir) / "studies" / id).string();
}
std::string Workers::result_path(const std::string& data_dir, const std::string& id) {
  return (fs::path(study_dir(data_dir, id)) / "result.h5").string();
}

Workers::Workers(JobStore& store, WorkerOptions options) : store_(store), options_(std::move(options)) {
  options_.workers = std::max(1, options_.workers);
  if (options_.threads_per_worker <= 0)
    options_.threads_per_worker = std::max(1, tbb::info::default_concurrency() / options_.workers);
}

Workers::~Workers() { stop(); }

void Workers::start() {
  for (int i = 0; i < options_.workers; ++i) threads_.emplace_back([this] { loop(); });
}

void Workers::stop() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stopping_ = true;
    for (auto& [id, r] : running_) r->cancel = true;
  }
  cv_.notify_all();
  for (auto& t : threads_)
    if (t.joinable()) t.join();
  threads_.clear();
}

void Workers::wake() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    woken_ = true;
  }
  cv_.notify_one();
}

bool Workers::cancel(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = running_.find(id);
  if (it == running_.end()) return false;
  it->second->user_cancel = true;
  it->second->cancel = true;
  return true;
}

std::string client_error_text(std::string text, const std::string& data_dir) {
  for (char& c : text)
    if (c == '\n' || c == '\r' || c == '\t') c = ' ';
  if (!data_dir.empty())
    for (size_t at; (at = text.find(data_dir)) != std::string::npos;) text.replace(at, data_dir.size(), "DATA");
  return text.size() > 2000 ? text.substr(0, 1997) + "..." : text;
}

std::map<int, Workers::LiveCase> Workers::live_progress(const std::string& id) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = running_.find(id);
  return it == running_.end() ? std::map<int, LiveCase>{} : it->second->live;
}

void Workers::loop() {
  for (;;) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (stopping_) return;
      woken_ = false;
    }
    std::optional<StudyRow> row;
    try {
      row = store_.claim_next();
    } catch (const std::exception& e) {
      spdlog::error("job queue: {}", e.what());
    }
    if (!row) {
      std::unique_lock<std::mutex> lock(mutex_);
      cv_.wait_for(lock, std::chrono::seconds(2), [this] { return stopping_ || woken_; });
      continue;
    }
    try {
      run(*row);
    } catch (const std::exception& e) {
      // Anything the engine did not turn into a case failure (a disk error writing the result):
      // the study fails with the message; the service keeps running.
      spdlog::error("study {}: {}", row->id, e.what());
      try {
        store_.finish(row->id, "failed", client_error_text(e.what(), options_.data_dir), false);
      } catch (const std::exception& e2) {
        spdlog::error("job queue: {}", e2.what());
      }
    }
    std::lock_guard<std::mutex> lock(mutex_);
    running_.erase(row->id);
  }
}

// Cases finished in an earlier attempt: their checkpoints are the results (study::
// read_checkpoints: one that is missing or unreadable, or whose scene is not the one this build
// reads from the stored study, is run again).
std::string Workers::build() const { return options_.version + " build " + build_id(); }

// The checkpoints of the cases the store has finished (refused cases are recorded again at
// once); with check_build, only those this build made (a rerun after an upgrade runs them again).
study::Checkpoints Workers::read_checkpoints(const StudyRow& row, const study::Study& st, bool check_build) {
  const std::string case_dir = (fs::path(study_dir(options_.data_dir, row.id)) / "cases").string();
  std::vector<int> finished;
  for (const CaseRow& c : store_.cases(row.id))
    if (c.state == "ok" || c.state == "failed") finished.push_back(c.index);
  return study::read_checkpoints(case_dir, st, finished, build(), check_build);
}

int Workers::salvage() {
  int written = 0;
  for (const std::string& id : store_.failed_without_result()) {
    try {
      const auto row = store_.get(id);
      const fs::path case_dir = fs::path(study_dir(options_.data_dir, id)) / "cases";
      if (!row || !fs::is_directory(case_dir)) continue;
      const study::Study st = study::read_study(parse_json_text(row->definition), submitted_study_context(), "study " + id);
      // the cases as they ran, whichever build ran them: the file is what the study got
      study::Checkpoints cp = read_checkpoints(*row, st, false);
      if (cp.kept.empty()) continue;
      std::map<int, std::string> unusable(cp.unusable.begin(), cp.unusable.end());
      io::StudyRecord rec = study::empty_record(st);
      rec.silodyn_version = options_.version;
      rec.created_utc = utc_now();
      std::vector<bool> have(st.cases.size(), false);
      for (const auto& c : cp.kept) have[size_t(c.index)] = true;
      // every other case as the store has it: failed (the server died running it), finished but
      // its checkpoint unreadable, or not run
      for (const CaseRow& c : store_.cases(id)) {
        if (size_t(c.index) >= st.cases.size() || have[size_t(c.index)]) continue;
        const study::Case& sc = st.cases[size_t(c.index)];
        io::CaseRecord r;
        if (const auto u = unusable.find(c.index); u != unusable.end())
          r = study::not_run_record(sc, "failed", "finished (" + c.state + "), but its checkpoint is unusable: " + u->second);
        else if (c.state == "failed" || c.state == "refused")
          r = study::not_run_record(sc, c.state, c.error);
        else
          r = study::not_run_record(sc, "cancelled", "not run: " + row->error);
        r.wall_time_s = c.wall_time_s;
        r.simulated_time_s = c.simulated_s;
        rec.cases.push_back(std::move(r));
      }
      study::add_kept(rec, std::move(cp.kept));
      io::write_results(result_path(options_.data_dir, id), rec);
      store_.finish(id, "failed", row->error + " (results file written from the finished cases' checkpoints at a later start)", true);
      std::error_code ec;
      fs::remove_all(case_dir, ec);
      ++written;
      spdlog::info("study {}: results file written from the checkpoints of its finished cases", id);
    } catch (const std::exception& e) {
      spdlog::warn("study {}: no results file from its checkpoints yet ({}); trying again at the next start", id,
                   e.what());
    }
  }
  return written;
}

void Workers::run(const StudyRow& row) {
  auto live = std::make_shared<Running>();
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (stopping_) {
      store_.requeue(row.id);
      return;
    }
    running_[row.id] = live;
  }
  // A DELETE that reached the database before this worker was listed as running it.
  if (const auto now = store_.get(row.id); now && now->cancel_requested) {
    std::lock_guard<std::mutex> lock(mutex_);
    live->user_cancel = true;
    live->cancel = true;
  }
  spdlog::info("study {} ({}): running, attempt {}", row.id, row.name, row.attempts);
  const study::Study st =
      study::read_study(parse_json_text(row.definition), submitted_study_context(), "study " + row.id);

  const fs::path dir = study_dir(options_.data_dir, row.id);
  const fs::path case_dir = dir / "cases";
  fs::create_directories(case_dir);
  // Temporary files of an atomic write (io: ".NAME.tmp.HOST.PID.N") that a killed server left:
  // this server holds the data directory's lock and is the only one running this study, so
  // none of them is still being written.
  for (const fs::path& d : {dir, case_dir})
    for (const auto& e : fs::directory_iterator(d)) {
      const std::string name = e.path().filename().string();
      if (name.size() > 1 && name[0] == '.' && name.find(".tmp.") != std::string::npos && e.is_regular_file()) {
        std::error_code ec;
        fs::remove(e.path(), ec);
        if (!ec) spdlog::info("study {}: removed {}, left by an interrupted write", row.id, name);
      }
    }
  study::RunOptions o;
  study::Checkpoints cp = read_checkpoints(row, st, true);
  std::vector<io::CaseRecord>& kept = cp.kept;
  for (const auto& c : kept) o.skip.insert(c.index);
  std::vector<int> rerun = cp.missing;  // (or a case recover() failed: the server died running it)
  for (const auto& [index, why] : cp.unusable) {
    spdlog::warn("study {}: checkpoint of case {} unusable ({}); running it again", row.id, index, why);
    rerun.push_back(index);
  }
  if (!rerun.empty()) {
    spdlog::info("study {}: {} finished case(s) without a usable checkpoint, running them again", row.id, rerun.size());
    store_.reset_cases(row.id, rerun);
  }
  if (!kept.empty()) spdlog::info("study {}: {} case(s) kept from checkpoints", row.id, kept.size());

  o.threads = options_.threads_per_worker;
  o.cache_dir = (fs::path(options_.data_dir) / "beds").string();
  o.cancel = &live->cancel;
  o.on_progress = [&](const study::ProgressEvent& e) {
    if (e.kind == study::ProgressEvent::CaseStarted) store_.case_started(row.id, e.case_index);
    std::lock_guard<std::mutex> lock(mutex_);
    if (e.kind == study::ProgressEvent::CaseFinished) {
      live->live.erase(e.case_index);
    } else if (e.stage == study::ProgressEvent::Settle) {
      live->live[e.case_index] = LiveCase{true, 0.0, e.simulated_s};
    } else {
      live->live[e.case_index] = LiveCase{false, e.simulated_s, 0.0};
    }
  };
  o.on_case_record = [&](const io::CaseRecord& c) {
    if (c.status == "cancelled") return;  // not finished: runs again (or the study ends cancelled)
    study::write_checkpoint(case_dir.string(), st, c, build(), utc_now());
    store_.case_finished(row.id, c.index, c.status, c.simulated_time_s, c.wall_time_s, c.error);
  };
  io::StudyRecord rec = study::run_study(st, o);

  bool user_cancel = false, shutdown = false;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    user_cancel = live->user_cancel;
    shutdown = stopping_ && !user_cancel;
  }
  if (!user_cancel) {
    // DELETE may have reached the database while no worker held the study in running_.
    const auto now = store_.get(row.id);
    user_cancel = now && now->cancel_requested;
  }
  if (shutdown) {
    store_.requeue(row.id);
    spdlog::info("study {}: interrupted by shutdown, queued again", row.id);
    return;
  }
  study::add_kept(rec, std::move(kept));
  rec.silodyn_version = options_.version;
  rec.created_utc = utc_now();
  int failed = 0, ok = 0, refused = 0;
  for (const auto& c : rec.cases) {
    failed += c.status == "failed";
    ok += c.status == "ok";
    refused += c.status == "refused";
    if (c.status == "cancelled")
      store_.case_finished(row.id, c.index, "cancelled", c.simulated_time_s, c.wall_time_s, c.error);
  }
  const bool any_finished = ok + failed + refused > 0;
  if (any_finished) io::write_results(result_path(options_.data_dir, row.id), rec);
  // Like `silodyn run`'s exit code: a study with a failed or refused case is not done.
  std::string state = user_cancel ? "cancelled" : failed + refused > 0 ? "failed" : "done";
  std::string error;
  if (user_cancel) error = "cancelled";
  const auto list = [&](const char* status, int n, const char* verb) {
    std::string e = std::to_string(n) + " of " + std::to_string(rec.cases.size()) + " cases " + verb + ":";
    for (const auto& c : rec.cases)
      if (c.status == status) e += " " + c.name;
    return e;
  };
  if (!user_cancel && failed > 0) error = list("failed", failed, "failed");
  if (!user_cancel && refused > 0) error += (error.empty() ? "" : "; ") + list("refused", refused, "refused");
  store_.finish(row.id, state, error, any_finished);
  std::error_code ec;
  fs::remove_all(case_dir, ec);
  spdlog::info("study {}: {} ({} ok, {} failed, {} refused)", row.id, state, ok, failed, refused);
}

}  // namespace silodyn::server
