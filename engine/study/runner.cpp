// The job queue of a study (run_study) and the settled-bed cache.
#include <tbb/global_control.h>
#include <tbb/info.h>
#include <tbb/task_arena.h>

#include <cstdlib>
#include <exception>
#include <filesystem>
#include <thread>

#include "io/io.hpp"
#include "study/study.hpp"

namespace silodyn::study {

namespace fs = std::filesystem;
using nlohmann::json;

struct BedCache::Entry {
  std::mutex mutex;  // held while the bed is being made: later askers wait for it
  bool ready = false;
  dem::Bed bed;
};

std::string BedCache::default_dir() {
  if (const char* d = std::getenv("SILODYN_CACHE_DIR"); d && *d) return d;
  if (const char* x = std::getenv("XDG_CACHE_HOME"); x && *x) return std::string(x) + "/silodyn/beds";
  if (const char* h = std::getenv("HOME"); h && *h) return std::string(h) + "/.cache/silodyn/beds";
  return "";
}

dem::Bed BedCache::get(const dem::Tank& tank, const dem::FillSpec& fill, const dem::ContactLaw& law,
                       const dem::SettleSpec& settle, const dem::DemSettings& settings,
                       std::string& source) {
  const std::string key = dem::bed_key(tank, fill, law, settle, settings.dt);
  std::shared_ptr<Entry> entry;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto& e = entries_[key];
    if (!e) e = std::make_shared<Entry>();
    entry = e;
  }
  std::lock_guard<std::mutex> lock(entry->mutex);
  if (entry->ready) {
    source = "memory";
    return entry->bed;
  }
  const fs::path file = dir_.empty() ? fs::path() : fs::path(dir_) / (key + ".h5");
  if (!dir_.empty() && fs::exists(file)) {
    try {
      dem::Bed b = io::load_bed(file.string());
      if (b.key == key) {
        entry->bed = std::move(b);
        entry->ready = true;
        source = "disk";
        return entry->bed;
      }
    } catch (const Error&) {
      // An unreadable cache file is not the user's problem: settle again and replace it.
    }
  }
  dem::DemSystem sys(tank, law, settings, dem::fill_tank(tank, fill));
  dem::settle(sys, settle);
  dem::Bed b = sys.bed();
  b.key = key;
  if (!dir_.empty()) {
    try {
      fs::create_directories(dir_);
      io::save_bed(file.string(), b);
    } catch (const std::exception&) {
      // A read-only or full cache directory costs time, not results.
    }
  }
  entry->bed = std::move(b);
  entry->ready = true;
  source = "settled";
  return entry->bed;
}

namespace {

// Cases with DEM particles at or above this count get every thread; the others run side by
// side, one thread each.
constexpr double kHeavyParticles = 2000;

double estimated_particles(const scene::Scene& s) {
  return s.granular() ? s.cargo.particle_count_estimate() : 0.0;
}

}  // namespace

io::StudyRecord run_study(const Study& st, const RunOptions& o) {
  if (o.shard_count < 1 || o.shard_index < 1 || o.shard_index > o.shard_count)
    throw Error("--shard", std::to_string(o.shard_index) + "/" + std::to_string(o.shard_count),
                "I/N with 1 <= I <= N");
  const int threads = o.threads > 0 ? o.threads : tbb::info::default_concurrency();
  tbb::global_control gc(tbb::global_control::max_allowed_parallelism, size_t(threads));

  io::StudyRecord rec = empty_record(st);
  rec.shard = o.shard_count > 1 ? std::to_string(o.shard_index) + "/" + std::to_string(o.shard_count) : "";
  std::vector<const Case*> mine;
  for (const auto& c : st.cases)
    if (o.in_shard(c.index) && !o.skip.count(c.index)) mine.push_back(&c);
  rec.cases.resize(mine.size());

  BedCache beds(o.cache_dir);
  std::atomic<int> finished{0};
  std::mutex progress_mutex;
  std::exception_ptr callback_error;
  const int total = int(mine.size());
  const auto event = [](ProgressEvent::Kind kind, const Case& c, double t, double end) {
    ProgressEvent e;
    e.kind = kind;
    e.case_index = c.index;
    e.case_name = c.name;
    e.simulated_s = t;
    e.end_s = end;
    return e;
  };
  const auto emit = [&](ProgressEvent e) {
    if (!o.on_progress) return;
    e.total = total;
    std::lock_guard<std::mutex> lock(progress_mutex);
    e.finished = finished.load();
    o.on_progress(e);
  };
  const auto run_one = [&](size_t slot) {
    const Case& c = *mine[slot];
    const double end = c.scene.maneuver.max_time_s();
    io::CaseRecord r;
    if (c.refused()) {  // its scene was refused at reading: recorded, never run
      r = run_case(c, CaseContext{});
    } else if (o.cancel && o.cancel->load()) {
      r = not_run_record(c, "cancelled", "cancelled before it started");
    } else {
      emit(event(ProgressEvent::CaseStarted, c, 0, end));
      CaseContext ctx;
      ctx.beds = &beds;
      ctx.cancel = o.cancel;
      ctx.on_progress = [&](double t) { emit(event(ProgressEvent::CaseProgress, c, t, end)); };
      ctx.on_settle = [&](double t) {
        ProgressEvent e = event(ProgressEvent::CaseProgress, c, t, c.scene.solver.settle.max_time_s);
        e.stage = ProgressEvent::Settle;
        emit(e);
      };
      r = run_case(c, ctx);
    }
    if (o.on_case_record) {
      try {
        o.on_case_record(r);
      } catch (...) {
        std::lock_guard<std::mutex> lock(progress_mutex);
        if (!callback_error) callback_error = std::current_exception();
      }
    }
    ++finished;
    ProgressEvent e = event(ProgressEvent::CaseFinished, c, r.simulated_time_s, end);
    e.status = r.status;
    e.error = r.error;
    e.wall_time_s = r.wall_time_s;
    rec.cases[slot] = std::move(r);
    emit(e);
  };

  std::vector<size_t> light, heavy;
  for (size_t i = 0; i < mine.size(); ++i) {
    if (mine[i]->refused()) run_one(i);  // nothing to run: recorded at once
    else (estimated_particles(mine[i]->scene) >= kHeavyParticles ? heavy : light).push_back(i);
  }
  if (!light.empty()) {
    const size_t workers = std::min<size_t>(size_t(threads), light.size());
    if (workers <= 1) {
      tbb::task_arena arena(threads);
      for (size_t i : light) arena.execute([&] { run_one(i); });
    } else {
      std::atomic<size_t> next{0};
      std::vector<std::thread> pool;
      for (size_t w = 0; w < workers; ++w)
        pool.emplace_back([&] {
          tbb::task_arena arena(1);
          for (size_t k; (k = next++) < light.size();) arena.execute([&] { run_one(light[k]); });
        });
      for (auto& t : pool) t.join();
    }
  }
  if (!heavy.empty()) {
    tbb::task_arena arena(threads);
    for (size_t i : heavy) arena.execute([&] { run_one(i); });
  }
  if (callback_error) std::rethrow_exception(callback_error);
  return rec;
}

json summary_json(const io::StudyRecord& r) {
  json j = {{"study", r.name}, {"case_count", r.case_count}, {"created_utc", r.created_utc},
            {"silodyn_version", r.silodyn_version}, {"cases", json::array()}};
  for (const auto& c : r.cases) {
    json m = json::object();
    for (const auto& x : c.metrics) m[x.name] = {{"value", x.value}, {"units", x.units}};
    j["cases"].push_back({{"name", c.name}, {"status", c.status}, {"error", c.error},
                          {"wall_time_s", c.wall_time_s}, {"particle_steps_per_s", c.particle_steps_per_s},
                          {"components", json::parse(c.components.empty() ? "[]" : c.components)},
                          {"metrics", m}});
  }
  return j;
}

}  // namespace silodyn::study
