// silodyn run / validate / merge / inspect / schema: studies from the command line.
#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cerrno>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "io/results.hpp"
#include "convergence/convergence.hpp"
#include "study/study.hpp"

namespace silodyn::cli {

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

std::atomic<bool> g_cancel{false};
std::atomic<bool> g_writing{false};  // the results file is being written
extern "C" void on_interrupt(int sig) {
  g_cancel.store(true);
  if (g_writing.load()) {  // the cases are done: finish the file rather than lose them
    static const char msg[] =
        "\nsilodyn: finishing the results file (the finished cases are in it); Ctrl-C again abandons it\n";
    ssize_t ignored = ::write(STDERR_FILENO, msg, sizeof msg - 1);
    static_cast<void>(ignored);
  }
  // A second Ctrl-C kills at once. SIGTERM and SIGHUP stay handled: a closed terminal sends
  // SIGHUP twice (the shell forwards one, the kernel sends one as the session ends), and the
  // second killed the run with its cases in memory.
  if (sig == SIGINT) std::signal(sig, SIG_DFL);
}

// Ctrl-C, SIGTERM and SIGHUP (a closed terminal or SSH session) stop the running cases and
// keep the finished ones, until the results file is written; then the defaults again.
class InterruptScope {
 public:
  InterruptScope() {
    g_cancel = false;
    for (int s : kSignals) std::signal(s, on_interrupt);
  }
  ~InterruptScope() {
    for (int s : kSignals) std::signal(s, SIG_DFL);
  }
  InterruptScope(const InterruptScope&) = delete;
  InterruptScope& operator=(const InterruptScope&) = delete;

 private:
  static constexpr int kSignals[] = {SIGINT, SIGTERM, SIGHUP};
};

// One writer per results file: a second `run` (or `convergence`) to the same -o is refused
// while the first runs, instead of both finishing and one study's results silently replacing
// the other's. An advisory lock on ".<name>.lock" beside it, released when the process ends.
class OutputLock {
 public:
  bool acquire(const std::string& out, const char* command) {
    const fs::path p(out);
    path_ = (p.parent_path() / ("." + p.filename().string() + ".lock")).string();
    // The holder unlinks the file when it ends; a run that opened it just before then may get
    // the lock on a file no longer at the path, so the lock counts only if the path still names
    // the locked file (else try again on the file now there).
    for (int attempt = 0; attempt < 10; ++attempt) {
      fd_ = ::open(path_.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
      if (fd_ < 0) return true;  // (a directory that takes no lock files: output_writable has checked it)
      if (::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
        std::cerr << "silodyn " << command << ": -o " << out << ": another silodyn is writing this file"
                  << " (allowed: one run per results file; give another -o)\n";
        ::close(fd_);
        fd_ = -1;
        path_.clear();
        return false;
      }
      struct stat held {}, named {};
      if (::fstat(fd_, &held) == 0 && ::stat(path_.c_str(), &named) == 0 && held.st_dev == named.st_dev &&
          held.st_ino == named.st_ino)
        return true;
      ::close(fd_);
      fd_ = -1;
    }
    return true;  // (the path keeps changing under us: go on unlocked rather than refuse)
  }
  ~OutputLock() {
    if (fd_ < 0) return;
    ::unlink(path_.c_str());  // while held: see acquire (a kill -9 leaves the empty file, harmless)
    ::close(fd_);
  }

 private:
  std::string path_;
  int fd_ = -1;
};

// -o naming the study file itself (or a shard merge's input) would replace it with the results.
bool output_is_not_input(const std::string& out, const std::vector<std::string>& inputs, const char* command) {
  std::error_code ec;
  const fs::path o = fs::weakly_canonical(out, ec);
  for (const std::string& in : inputs) {
    std::error_code ec2;
    if (!ec && fs::weakly_canonical(in, ec2) == o && !ec2) {
      std::cerr << "silodyn " << command << ": -o " << out << " is the input file " << in
                << " (allowed: a results path that is not an input)\n";
      return false;
    }
  }
  return true;
}

std::string duration_text(double s) {
  if (!(s >= 0) || s > 1e7) return "?";
  const long n = std::lround(s);
  char buf[32];
  if (n >= 3600) std::snprintf(buf, sizeof buf, "%ldh%02ldm", n / 3600, n / 60 % 60);
  else if (n >= 60) std::snprintf(buf, sizeof buf, "%ldm%02lds", n / 60, n % 60);
  else std::snprintf(buf, sizeof buf, "%lds", n);
  return buf;
}

// Progress on stderr: a live bar on a terminal, JSON lines otherwise (or when asked).
class Progress {
 public:
  Progress(const std::string& mode, int total) : total_(total) {
    json_ = mode == "json" || (mode == "auto" && !isatty(STDERR_FILENO));
    quiet_ = mode == "none";
    start_ = std::chrono::steady_clock::now();
  }
  void operator()(const study::ProgressEvent& e) {
    if (quiet_) return;
    std::lock_guard<std::mutex> lock(mutex_);
    const double elapsed = seconds();
    if (e.kind == study::ProgressEvent::CaseFinished) {
      running_.erase(e.case_index);
      ++done_;
    } else if (e.stage == study::ProgressEvent::Settle) {
      running_[e.case_index] = 0.0;  // the maneuver has not started
    } else {
      running_[e.case_index] = e.end_s > 0 ? std::min(1.0, e.simulated_s / e.end_s) : 0.0;
    }
    if (json_) {
      // at most one progress line a second, but always the first of each stage of a case
      if (e.kind == study::ProgressEvent::CaseProgress) {
        const auto [at, first] = stage_.try_emplace(e.case_index, e.stage);
        const bool changed = first || at->second != e.stage;
        at->second = e.stage;
        if (!changed && elapsed - last_json_ < 1.0) return;
      } else if (e.kind == study::ProgressEvent::CaseFinished) {
        stage_.erase(e.case_index);
      }
      last_json_ = elapsed;
      json j = {{"event", e.kind == study::ProgressEvent::CaseStarted    ? "case_started"
                          : e.kind == study::ProgressEvent::CaseFinished ? "case_finished"
                                                                         : "case_progress"},
                {"case", e.case_name}, {"index", e.case_index}, {"simulated_s", e.simulated_s},
                {"finished", done_}, {"total", total_}, {"elapsed_s", elapsed}};
      if (e.kind == study::ProgressEvent::CaseProgress) {
        j["stage"] = e.stage == study::ProgressEvent::Settle ? "settle" : "maneuver";
        j["end_s"] = e.end_s;
      }
      if (e.kind == study::ProgressEvent::CaseFinished) {
        j["status"] = e.status;
        j["wall_time_s"] = e.wall_time_s;
        if (!e.error.empty()) j["error"] = e.error;
      }
      std::cerr << j.dump() << "\n";
      return;
    }
    if (e.kind == study::ProgressEvent::CaseFinished) {
      std::fprintf(stderr, "\r\033[K%-40s %-9s %8.1f s%s%s\n", e.case_name.c_str(), e.status.c_str(),
                   e.wall_time_s, e.error.empty() ? "" : "  ", e.error.substr(0, 200).c_str());
    } else if (elapsed - last_bar_ < 0.2) {
      return;
    }
    last_bar_ = elapsed;
    double fraction = done_;
    for (const auto& [i, f] : running_) fraction += f;
    fraction /= std::max(1, total_);
    const int width = 24, filled = int(fraction * width);
    const double eta = fraction > 0.01 ? elapsed * (1.0 - fraction) / fraction : -1;
    std::fprintf(stderr, "\r\033[K[%s%s] %d/%d cases | %s %st=%.2f/%.0f s | %s elapsed, ETA %s",
                 std::string(filled, '#').c_str(), std::string(width - filled, '.').c_str(), done_,
                 total_, e.case_name.c_str(), e.stage == study::ProgressEvent::Settle ? "settling its bed " : "",
                 e.simulated_s, e.end_s, duration_text(elapsed).c_str(), eta < 0 ? "?" : duration_text(eta).c_str());
    std::fflush(stderr);
  }
  void finish() {
    if (!quiet_ && !json_) std::fprintf(stderr, "\r\033[K");
  }

 private:
  double seconds() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  }
  int total_, done_ = 0;
  bool json_ = false, quiet_ = false;
  double last_bar_ = -1, last_json_ = -1;
  std::map<int, double> running_;
  std::map<int, study::ProgressEvent::Stage> stage_;  // the stage of each case's last progress line
  std::mutex mutex_;
  std::chrono::steady_clock::time_point start_;
};

// The summary table of a results record: case, status, wall time, and the metrics.
void print_table(const io::StudyRecord& r, std::ostream& os) {
  std::vector<std::string> metrics;
  std::map<std::string, std::string> units;
  for (const auto& c : r.cases)
    for (const auto& m : c.metrics)
      if (!units.count(m.name)) metrics.push_back(m.name), units[m.name] = m.units;
  size_t w = 4;
  for (const auto& c : r.cases) w = std::max(w, c.name.size());
  os << "study " << r.name << ": " << r.cases.size() << " of " << r.case_count << " cases"
     << (r.shard.empty() ? "" : " (shard " + r.shard + ")") << "\n";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%-*s  %-9s %9s", int(w), "case", "status", "wall_s");
  os << buf;
  for (const auto& m : metrics) os << "  " << m << " [" << units[m] << "]";
  os << "\n";
  for (const auto& c : r.cases) {
    std::snprintf(buf, sizeof buf, "%-*s  %-9s %9.2f", int(w), c.name.c_str(), c.status.c_str(), c.wall_time_s);
    os << buf;
    for (const auto& m : metrics) {
      std::string v = "-";
      for (const auto& cm : c.metrics)
        if (cm.name == m) v = format_number(cm.value, 5);
      const size_t col = m.size() + units[m].size() + 3;
      os << "  " << std::string(col > v.size() ? col - v.size() : 0, ' ') << v;
    }
    os << "\n";
    if (!c.error.empty()) os << "    " << c.error << "\n";
  }
}

void print_problems(const scene::InvalidInput& e) {
  std::cerr << e.what() << "\n";
}

// Refuses an output we could not write before running anything: a study's results must not
// be computed only to be lost at the end. The file is written to a temporary name and renamed
// over `out`, so `out` must be a regular file or not exist: a symbolic link is followed (out
// becomes its target, which is then replaced), a device, pipe or socket is refused (as root,
// -o /dev/null would otherwise have replaced the device with a file).
bool output_writable(std::string& out, const char* command, const char* option = "-o") {
  std::error_code ec;
  fs::path p = out;
  for (int k = 0; fs::is_symlink(fs::symlink_status(p, ec)); ++k) {  // (its target need not exist yet)
    const fs::path target = fs::read_symlink(p, ec);
    if (ec || k == 40) {
      std::cerr << "silodyn " << command << ": " << option << " " << out << ": a link that cannot be followed ("
                << (ec ? ec.message() : std::string("more than 40 links")) << ")\n";
      return false;
    }
    p = target.is_absolute() ? target : p.parent_path() / target;
  }
  out = p.lexically_normal().string();
  if (const fs::file_status st = fs::status(out, ec); fs::exists(st) && !fs::is_regular_file(st) && !fs::is_directory(st)) {
    std::cerr << "silodyn " << command << ": " << option << " " << out
              << ": is not a regular file (a device, pipe or socket; allowed: a new or regular file's path)\n";
    return false;
  }
  const fs::path out_dir = fs::path(out).parent_path().empty() ? fs::path(".") : fs::path(out).parent_path();
  if (!fs::is_directory(out_dir)) {
    std::cerr << "silodyn " << command << ": " << option << " " << out << ": " << out_dir.string()
              << (fs::exists(out_dir, ec) ? " is not a directory" : " does not exist")
              << " (allowed: a file in an existing directory)\n";
    return false;
  }
  if (fs::is_directory(out)) {
    std::cerr << "silodyn " << command << ": " << option << " " << out << ": is a directory (allowed: a file path)\n";
    return false;
  }
  const fs::path probe = out_dir / (".silodyn-probe-" + std::to_string(getpid()));
  std::FILE* f = std::fopen(probe.c_str(), "wb");
  if (!f) {
    std::cerr << "silodyn " << command << ": " << option << " " << out << ": cannot write in " << out_dir.string() << " ("
              << std::strerror(errno) << ")\n";
    return false;
  }
  std::fclose(f);
  fs::remove(probe);
  return true;
}

// Reads a results file the user names (inspect, merge). A file whose bytes were damaged in
// place can crash libhdf5 itself (engine/io/README.md, "Known limit"), during the read or
// after it has been refused (its cleanup at exit), so the file is read first in a child process
// (these commands run no threads yet): a child killed by a signal is reported as a damaged
// file, a refusal comes back with its message through a pipe, and only a file the child read
// whole is read again here.
io::StudyRecord read_results_checked(const std::string& path) {
  int fds[2];
  if (::pipe(fds) != 0) return io::read_results(path);  // (no pipe: read here, unguarded)
  std::cout.flush();
  std::cerr.flush();
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::close(fds[0]);
    const int null = ::open("/dev/null", O_WRONLY);  // (the library's or glibc's last words)
    if (null >= 0) ::dup2(null, 1), ::dup2(null, 2);
    int code = 0;
    try {
      io::read_results(path);
    } catch (const std::exception& e) {
      const std::string what = e.what();
      for (size_t at = 0; at < what.size();) {
        const ssize_t n = ::write(fds[1], what.data() + at, what.size() - at);
        if (n <= 0) break;
        at += size_t(n);
      }
      code = 3;
    }
    ::_exit(code);
  }
  ::close(fds[1]);
  if (pid < 0) {
    ::close(fds[0]);
    return io::read_results(path);  // (no child: read here, unguarded)
  }
  std::string message;
  char buf[4096];
  for (ssize_t n; (n = ::read(fds[0], buf, sizeof buf)) != 0;) {
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) break;
    message.append(buf, size_t(n));
  }
  ::close(fds[0]);
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (WIFEXITED(status) && WEXITSTATUS(status) == 3) throw Error(message);
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0)  // a signal (or a sanitizer's exit code in its place)
    throw Error(path,
                "damaged: reading it crashed the HDF5 library (" +
                    (WIFSIGNALED(status) ? std::string(::strsignal(WTERMSIG(status)))
                                         : "exit " + std::to_string(WEXITSTATUS(status))) + ")",
                "a results file as silodyn wrote it");
  return io::read_results(path);
}

// A --cache-dir the user names must be a directory we can make and write (the default one may
// fail quietly: a bed that cannot be cached costs time, not results).
bool cache_dir_usable(const std::string& dir, const char* command) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec || !fs::is_directory(dir)) {
    std::cerr << "silodyn " << command << ": --cache-dir " << dir << ": "
              << (ec ? "cannot be created (" + ec.message() + ")" : std::string("is not a directory"))
              << " (allowed: a directory that exists or can be created)\n";
    return false;
  }
  return true;
}

// Runs the study's cases (those of o's shard) with progress on stderr; Ctrl-C / SIGTERM stop
// the running cases and keep the finished ones.
io::StudyRecord run_with_progress(const study::Study& st, study::RunOptions o, const std::string& progress_mode) {
  int mine = 0;  // the cases this run runs: of its shard, not kept from checkpoints
  for (const auto& c : st.cases) mine += o.in_shard(c.index) && !o.skip.count(c.index);
  Progress progress(progress_mode, mine);
  o.on_progress = [&progress](const study::ProgressEvent& e) { progress(e); };
  o.cancel = &g_cancel;
  io::StudyRecord rec = study::run_study(st, o);
  progress.finish();
  rec.silodyn_version = SILODYN_VERSION;
  rec.created_utc = utc_now();
  return rec;
}

// Writes the results; if that fails, keeps them in the temporary directory instead of losing
// them. Returns the path written.
template <class Write>
std::string write_or_rescue(const std::string& out, const std::string& name, const char* command, Write write) {
  g_writing = true;  // a signal now lets the write finish (InterruptScope)
  if (const int n = io::remove_stale_temporaries(out); n > 0)
    std::cerr << "silodyn " << command << ": removed " << n << " temporary file(s) of an interrupted write of " << out << "\n";
  struct Done {
    ~Done() { g_writing = false; }  // the file is written (or not): a signal is a cancel again
  } done;
  try {
    write(out);
    return out;
  } catch (const Error& e) {
    const fs::path rescue = fs::temp_directory_path() / ("silodyn-" + name + "-" + std::to_string(getpid()) + ".h5");
    std::cerr << "silodyn " << command << ": writing " << out << " failed: " << e.what() << "\n";
    write(rescue.string());
    std::cerr << "silodyn " << command << ": the results are in " << rescue.string() << " instead\n";
    return rescue.string();
  }
}

std::string write_or_rescue(const std::string& out, const io::StudyRecord& rec, const char* command) {
  return write_or_rescue(out, rec.name, command, [&](const std::string& p) { io::write_results(p, rec); });
}

struct RunArgs {
  std::string study, output, shard, progress = "auto", cache_dir;
  int threads = 0;
  bool no_cache = false, fresh = false;
};

// `run`'s checkpoints: each finished case in ".<results name>.cases/" beside the results file
// (study::write_checkpoint), until the results file holds every case. A run killed (kill -9,
// out of memory, a power cut) or cancelled leaves them, and the same command resumes from them.
class RunCheckpoints {
 public:
  RunCheckpoints(const std::string& out, const study::Study& st) : st_(st) {
    const fs::path p(out);
    dir_ = (p.parent_path() / ("." + p.filename().string() + ".cases")).string();
  }
  const std::string& dir() const { return dir_; }
  // Cases of this run (its shard) finished by an earlier, interrupted run of the same study with
  // this build; the checkpoints that cannot be kept are removed.
  std::vector<io::CaseRecord> resume(const study::RunOptions& o, bool fresh) {
    std::error_code ec;
    if (!fs::is_directory(dir_, ec)) return {};
    if (fresh) {
      fs::remove_all(dir_, ec);
      return {};
    }
    std::vector<int> mine;
    for (const auto& c : st_.cases)
      if (o.in_shard(c.index)) mine.push_back(c.index);
    study::Checkpoints cp = study::read_checkpoints(dir_, st_, mine, build());
    for (const auto& [index, why] : cp.unusable) {
      std::cerr << "silodyn run: checkpoint " << study::checkpoint_path(dir_, index) << " not kept (" << why << ")\n";
      fs::remove(study::checkpoint_path(dir_, index), ec);
    }
    // a failed case runs again (its cause may have been the machine's: memory, a full disk)
    const auto failed = std::partition(cp.kept.begin(), cp.kept.end(), [](const auto& c) { return c.status != "failed"; });
    if (failed != cp.kept.end())
      std::cerr << "silodyn run: " << (cp.kept.end() - failed) << " case(s) that failed in the interrupted run run again\n";
    cp.kept.erase(failed, cp.kept.end());
    if (!cp.kept.empty())
      std::cerr << "silodyn run: resuming: " << cp.kept.size() << " of " << mine.size()
                << " case(s) finished by an interrupted run, kept from " << dir_ << " (--fresh runs them again)\n";
    return std::move(cp.kept);
  }
  // Thread-safe (one file per case). A checkpoint that cannot be written is told once; the run
  // goes on (an interruption would then lose that case).
  void write(const io::CaseRecord& c) {
    if (c.status == "cancelled") return;
    try {
      std::call_once(made_, [&] { fs::create_directories(dir_); });
      study::write_checkpoint(dir_, st_, c, build(), utc_now());
    } catch (const std::exception& e) {
      if (!warned_.exchange(true))
        std::cerr << "silodyn run: a case's checkpoint could not be written (" << e.what()
                  << "); the run goes on, but an interruption would lose the cases since\n";
    }
  }
  void remove() {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  static std::string build() { return std::string(SILODYN_VERSION) + " build " + build_id(); }

 private:
  const study::Study& st_;
  std::string dir_;
  std::once_flag made_;
  std::atomic<bool> warned_{false};
};

int run_study_command(const RunArgs& a) {
  study::Study st;
  try {
    st = study::load_study(a.study);
  } catch (const scene::InvalidInput& e) {
    print_problems(e);
    return 2;
  }
  for (const auto& n : st.notes)
    std::cerr << "silodyn run: note: " << n.pointer << ": " << n.allowed << " (no effect)\n";
  study::RunOptions o;
  o.threads = a.threads;
  if (!a.shard.empty()) {
    // the rule the results file's shard attribute is written under, checked before anything runs
    const std::optional<io::ShardId> id = io::parse_shard(a.shard);
    if (!id) {
      std::cerr << "silodyn run: --shard: found \"" << a.shard.substr(0, 40)
                << "\" (allowed: I/N with 1 <= I <= N, each at most 9 decimal digits)\n";
      return 2;
    }
    o.shard_index = id->i;
    o.shard_count = id->n;
  }
  std::string out = a.output;
  if (out.empty()) {
    out = "results/" + st.name + (o.shard_count > 1 ? ".shard-" + std::to_string(o.shard_index) + "-of-" + std::to_string(o.shard_count) : "") + ".h5";
    fs::create_directories("results");
  }
  if (!output_writable(out, "run") || !output_is_not_input(out, {a.study}, "run")) return 2;
  OutputLock lock;
  if (!lock.acquire(out, "run")) return 2;
  if (!a.no_cache && !a.cache_dir.empty() && !cache_dir_usable(a.cache_dir, "run")) return 2;
  o.cache_dir = a.no_cache ? "" : (a.cache_dir.empty() ? study::BedCache::default_dir() : a.cache_dir);
  RunCheckpoints checkpoints(out, st);
  std::vector<io::CaseRecord> kept = checkpoints.resume(o, a.fresh);
  for (const auto& c : kept) o.skip.insert(c.index);
  o.on_case_record = [&checkpoints](const io::CaseRecord& c) { checkpoints.write(c); };
  InterruptScope interrupts;
  io::StudyRecord rec = run_with_progress(st, o, a.progress);
  study::add_kept(rec, std::move(kept));
  const std::string written = write_or_rescue(out, rec, "run");
  print_table(rec, std::cout);
  std::cout << "results: " << written << "\n";
  bool all_ok = true, cancelled = false;
  for (const auto& c : rec.cases) {
    all_ok = all_ok && c.status == "ok";
    cancelled = cancelled || c.status == "cancelled";
  }
  if (cancelled) {
    std::cerr << "silodyn run: cancelled; finished cases are in " << written
              << "; the same command resumes from them (" << checkpoints.dir() << ")\n";
  } else if (written == out) {
    checkpoints.remove();  // the results file holds every case
  } else {
    std::cerr << "silodyn run: the finished cases are also kept in " << checkpoints.dir()
              << ": once " << out << " can be written, the same command writes it from them\n";
  }
  if (written != out) return 3;  // not where -o said: a script must not look there
  return all_ok ? 0 : 1;
}

struct ConvergenceArgs {
  std::string plan, output, markdown, progress = "auto", cache_dir;
  int threads = 0;
  bool no_cache = false;
};

int convergence_command(const ConvergenceArgs& a) {
  convergence::Plan plan;
  try {
    plan = convergence::load_plan(a.plan);
  } catch (const scene::InvalidInput& e) {
    print_problems(e);
    return 2;
  }
  std::string out = a.output;
  if (out.empty()) {
    out = "results/" + plan.study.name + ".h5";
    fs::create_directories("results");
  }
  std::string md = a.markdown.empty() ? (fs::path(out).replace_extension(".md")).string() : a.markdown;
  if (!output_writable(out, "convergence") || !output_writable(md, "convergence", "--markdown")) return 2;
  if (std::error_code ec; fs::weakly_canonical(out, ec) == fs::weakly_canonical(md, ec)) {  // (the table would replace the results)
    std::cerr << "silodyn convergence: --markdown " << md << " is the file -o names"
              << (a.markdown.empty() ? " (the table's default is the results' path with .md)" : "")
              << " (allowed: two different files)\n";
    return 2;
  }
  if (!output_is_not_input(out, {a.plan}, "convergence") || !output_is_not_input(md, {a.plan}, "convergence")) return 2;
  OutputLock lock;
  if (!lock.acquire(out, "convergence")) return 2;
  if (!a.no_cache && !a.cache_dir.empty() && !cache_dir_usable(a.cache_dir, "convergence")) return 2;
  study::RunOptions o;
  o.threads = a.threads;
  o.cache_dir = a.no_cache ? "" : (a.cache_dir.empty() ? study::BedCache::default_dir() : a.cache_dir);
  InterruptScope interrupts;
  const io::StudyRecord rec = run_with_progress(plan.study, o, a.progress);
  const convergence::Report report = convergence::analyse(plan, rec);
  const std::string requested = out;
  out = write_or_rescue(out, rec.name, "convergence",
                        [&](const std::string& p) { convergence::write_report(p, rec, report); });
  const std::string table = convergence::markdown(report);
  {
    std::ofstream f(md);
    f << table;
    if (!f) std::cerr << "silodyn convergence: writing " << md << " failed; the table is below\n";
  }
  std::cout << table << "\nresults: " << out << "\ntable: " << md << "\n";
  bool all_ok = true;
  for (const auto& c : rec.cases) all_ok = all_ok && c.status == "ok";
  if (out != requested) return 3;  // not where -o said
  return all_ok ? 0 : 1;
}

}  // namespace

void register_study_commands(CLI::App& app) {
  auto ra = std::make_shared<RunArgs>();
  auto* run = app.add_subcommand("run", "Run a study: every case, one HDF5 results file");
  run->add_option("study", ra->study, "study JSON file (schemas/study.md)")->required();
  run->add_option("-o,--output", ra->output, "results file (default results/<study name>.h5)");
  run->add_option("--threads", ra->threads, "worker threads (default: all cores)")->check(CLI::Range(1, 1024));
  run->add_option("--shard", ra->shard, "run only shard I of N (cases with index % N == I - 1), e.g. 2/4");
  run->add_option("--progress", ra->progress, "auto (bar on a terminal, JSON lines otherwise) | bar | json | none")
      ->check(CLI::IsMember({"auto", "bar", "json", "none"}));
  run->add_option("--cache-dir", ra->cache_dir, "settled-bed cache directory (default $SILODYN_CACHE_DIR or ~/.cache/silodyn/beds)");
  run->add_flag("--no-cache", ra->no_cache, "do not read or write the on-disk bed cache")->excludes("--cache-dir");
  run->add_flag("--fresh", ra->fresh,
                "run every case, not resuming from the checkpoints an interrupted run of the same study left");
  run->callback([ra] {
    try {
      exit_code = run_study_command(*ra);
    } catch (const Error& e) {
      std::cerr << "silodyn run: " << e.what() << "\n";
      exit_code = 2;
    }
  });

  auto ca = std::make_shared<ConvergenceArgs>();
  auto* conv = app.add_subcommand("convergence", "Error against run time: a reference, seed reruns and ladders of settings (schemas/convergence.md)");
  conv->add_option("plan", ca->plan, "convergence plan JSON file")->required();
  conv->add_option("-o,--output", ca->output, "results file (default results/<name>.h5), with /convergence");
  conv->add_option("--markdown", ca->markdown, "the Markdown table (default: the output with .md)");
  conv->add_option("--threads", ca->threads, "worker threads (default: all cores)")->check(CLI::Range(1, 1024));
  conv->add_option("--progress", ca->progress, "auto | bar | json | none")->check(CLI::IsMember({"auto", "bar", "json", "none"}));
  conv->add_option("--cache-dir", ca->cache_dir, "settled-bed cache directory");
  conv->add_flag("--no-cache", ca->no_cache, "do not read or write the on-disk bed cache")->excludes("--cache-dir");
  conv->callback([ca] {
    try {
      exit_code = convergence_command(*ca);
    } catch (const Error& e) {
      std::cerr << "silodyn convergence: " << e.what() << "\n";
      exit_code = 2;
    }
  });

  auto vpaths = std::make_shared<std::vector<std::string>>();
  auto* validate = app.add_subcommand("validate", "Check study files and convergence plans; list every problem (exit 0 all valid, 2 any invalid)");
  validate->add_option("study", *vpaths, "study JSON files or convergence plans")->required();
  validate->callback([vpaths] {
    exit_code = 0;
    for (const auto& path : *vpaths) {
      try {
        // A convergence plan (it has "ladders") is checked as `silodyn convergence` reads it.
        bool plan = false;
        if (std::ifstream f(path); f) {
          try {
            const json j = parse_json_text(f);
            plan = j.is_object() && j.contains("ladders");
          } catch (const Error&) {  // (loading it below says what is wrong)
          }
        }
        const study::Study st = plan ? convergence::load_plan(path).study : study::load_study(path);
        std::cout << path << ": valid, " << st.cases.size() << " case(s)";
        // "invalid_cases": "record": the study is valid, its refused cases are listed (they are
        // recorded, not run; `run` exits 1 for them).
        if (st.refused_count() > 0)
          std::cout << ", " << st.refused_count() << " would be refused (invalid_cases: record; the others run)";
        std::cout << "\n";
        for (const auto& c : st.cases) {
          std::cout << "  " << c.name << (c.refused() ? ": refused" : "") << "\n";
          for (const auto& p : c.problems) std::cout << "      " << p.message() << "\n";
        }
        for (const auto& n : st.notes) std::cout << "  note: " << n.pointer << ": " << n.allowed << " (no effect)\n";
        // what the study can cost: the budgets a server checks (service/server/README.md)
        const study::Study::Estimate cost = st.estimate();
        std::cout << "  estimate: up to " << format_number(cost.particle_steps, 3)
                  << " particle-steps (every bed settling to its max_time_s; a cached bed skips it) and "
                  << format_number(cost.output_bytes / 1e6, 3) << " MB of series and snapshots\n";
      } catch (const scene::InvalidInput& e) {
        print_problems(e);
        exit_code = 2;
      }
    }
  });

  auto* schema = app.add_subcommand("schema", "Print the study JSON Schema (schemas/study.schema.json)");
  schema->callback([] { std::cout << study::study_schema_text(); });

  auto mparts = std::make_shared<std::vector<std::string>>();
  auto mout = std::make_shared<std::string>();
  auto* merge = app.add_subcommand("merge", "Merge the shard files of one study into the file a single run gives");
  merge->add_option("parts", *mparts, "shard results files")->required()->check(CLI::ExistingFile);
  merge->add_option("-o,--output", *mout, "merged results file")->required();
  merge->callback([mparts, mout] {
    try {
      if (!output_is_not_input(*mout, *mparts, "merge")) {
        exit_code = 2;
        return;
      }
      std::vector<io::StudyRecord> shards;
      for (const auto& p : *mparts) shards.push_back(read_results_checked(p));
      io::StudyRecord merged = io::merge_results(shards, *mparts);
      merged.silodyn_version = SILODYN_VERSION;
      merged.created_utc = utc_now();
      io::write_results(*mout, merged);
      std::cout << "merged " << mparts->size() << " shards, " << merged.cases.size() << " cases: " << *mout << "\n";
      exit_code = 0;
    } catch (const Error& e) {
      std::cerr << "silodyn merge: " << e.what() << "\n";
      exit_code = 2;
    }
  });

  auto ipath = std::make_shared<std::string>();
  auto ijson = std::make_shared<bool>(false);
  auto* inspect = app.add_subcommand("inspect", "Print a results file's summary table");
  inspect->add_option("results", *ipath, "results HDF5 file")->required()->check(CLI::ExistingFile);
  inspect->add_flag("--json", *ijson, "the summary as JSON instead of a table");
  inspect->callback([ipath, ijson] {
    try {
      const io::StudyRecord r = read_results_checked(*ipath);
      if (*ijson) {
        const json j = study::summary_json(r);
        std::cout << j.dump(2) << "\n";
      } else {
        print_table(r, std::cout);
      }
      bool ok = true;
      for (const auto& c : r.cases) ok = ok && c.status == "ok";
      exit_code = ok ? 0 : 1;
    } catch (const Error& e) {
      std::cerr << "silodyn inspect: " << e.what() << "\n";
      exit_code = 2;
    }
  });
}

}  // namespace silodyn::cli
