// core_lines.cpp -- what it costs one core to use data the other core last wrote (the reason the
// DEM keeps each thread's particles on one core; engine/dem/README.md, "Session 6").
//
// Built with the rest as build/bin/core_lines (tests/CMakeLists.txt; not a test; needs two
// cores); tests/bench/dem_threads.sh runs it before and after its rounds.
// Prints one JSON line: round_trip_ns (one cache line bounced between cores 0 and 1), and for a
// 1 MB buffer read by core 0 in order and at random lines, the time after core 1 wrote it and
// after core 0 itself wrote it (microseconds, medians of 5).
#include <pthread.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <random>
#include <thread>
#include <vector>

namespace {

void pin(int cpu) {
  cpu_set_t set;
  CPU_ZERO(&set);
  CPU_SET(cpu, &set);
  pthread_setaffinity_np(pthread_self(), sizeof set, &set);
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

alignas(64) std::atomic<int> flag{0};

double round_trip_ns(int rounds) {
  std::thread other([&] {
    pin(1);
    for (int i = 0; i < rounds; ++i) {
      while (flag.load(std::memory_order_acquire) != 2 * i + 1) {
      }
      flag.store(2 * i + 2, std::memory_order_release);
    }
  });
  pin(0);
  const auto t0 = std::chrono::steady_clock::now();
  for (int i = 0; i < rounds; ++i) {
    flag.store(2 * i + 1, std::memory_order_release);
    while (flag.load(std::memory_order_acquire) != 2 * i + 2) {
    }
  }
  const double s = seconds_since(t0);
  other.join();
  return 1e9 * s / rounds;
}

}  // namespace

int main() {
  const double rt = round_trip_ns(200000);
  std::vector<double> buf((1 << 20) / sizeof(double), 1.0);
  std::vector<uint32_t> lines(buf.size() / 8);
  std::mt19937 rng(1);
  for (auto& l : lines) l = static_cast<uint32_t>(rng() % lines.size()) * 8;
  volatile double sink = 0.0;
  auto read_in_order = [&] {  // eight sums, so the loop waits on memory, not on its adds
    double s[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    for (size_t k = 0; k < buf.size(); k += 8)
      for (int l = 0; l < 8; ++l) s[l] += buf[k + l];
    sink = sink + s[0] + s[1] + s[2] + s[3] + s[4] + s[5] + s[6] + s[7];
  };
  auto read_random = [&] {
    double s = 0.0;
    for (uint32_t l : lines) s += buf[l];
    sink = sink + s;
  };
  auto time_read = [&](bool other_wrote, bool random) {
    std::vector<double> t;
    for (int rep = 0; rep < 5; ++rep) {
      if (other_wrote) {
        std::thread w([&] {
          pin(1);
          for (double& x : buf) x += 1.0;
        });
        w.join();
      } else {
        for (double& x : buf) x += 1.0;
      }
      const auto t0 = std::chrono::steady_clock::now();
      random ? read_random() : read_in_order();
      t.push_back(1e6 * seconds_since(t0));
    }
    return median(t);
  };
  pin(0);
  std::printf(
      "{\"bench\": \"core_lines\", \"round_trip_ns\": %.1f, \"read_1MB_in_order_other_wrote_us\": %.1f, "
      "\"read_1MB_in_order_self_wrote_us\": %.1f, \"read_random_lines_other_wrote_us\": %.1f, "
      "\"read_random_lines_self_wrote_us\": %.1f}\n",
      rt, time_read(true, false), time_read(false, false), time_read(true, true), time_read(false, true));
  return 0;
}
