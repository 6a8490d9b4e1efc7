#include "robot/rt_loop.hpp"

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>
#include <time.h>

#include <alloca.h>

#include <algorithm>
#include <cmath>
#include <cerrno>
#include <cstring>
#include <thread>

namespace robot {

namespace {
constexpr std::int64_t kNsPerS = 1000000000LL;
std::int64_t to_ns(const timespec& t) { return t.tv_sec * kNsPerS + t.tv_nsec; }
timespec from_ns(std::int64_t ns) {
  timespec t;
  t.tv_sec = ns / kNsPerS;
  t.tv_nsec = ns % kNsPerS;
  return t;
}
std::int64_t now_ns() {
  timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return to_ns(t);
}
}  // namespace

bool configure_sched_fifo(int priority, std::string& msg) {
  sched_param sp{};
  sp.sched_priority = priority;
  const int rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
  if (rc != 0) {
    msg = std::string("SCHED_FIFO priority ") + std::to_string(priority) +
          " not permitted (" + std::strerror(rc) + "); running with normal scheduling";
    return false;
  }
  msg = "SCHED_FIFO priority " + std::to_string(priority);
  return true;
}

bool lock_memory(std::string& msg, std::size_t stack_bytes) {
  if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
    msg = std::string("mlockall failed (") + std::strerror(errno) + "); pages may fault in the loop";
    return false;
  }
  // Touch the stack so its pages are resident before the loop.
  volatile unsigned char* buf = static_cast<volatile unsigned char*>(alloca(stack_bytes));
  for (std::size_t i = 0; i < stack_bytes; i += 4096) buf[i] = 0;
  msg = "memory locked";
  return true;
}

Stats summarise(std::vector<double> s) {
  Stats st;
  if (s.empty()) return st;
  std::sort(s.begin(), s.end());
  double sum = 0;
  for (double v : s) sum += v;
  st.min = s.front();
  st.max = s.back();
  st.mean = sum / static_cast<double>(s.size());
  // Nearest-rank 99th percentile.
  const std::size_t rank = static_cast<std::size_t>(std::ceil(0.99 * static_cast<double>(s.size())));
  st.p99 = s[std::min(s.size() - 1, rank > 0 ? rank - 1 : 0)];
  return st;
}

PeriodicLoop::PeriodicLoop(double period_s, long max_cycles)
    : period_ns_(static_cast<std::int64_t>(period_s * 1e9 + 0.5)), max_cycles_(max_cycles) {
  latency_.assign(static_cast<std::size_t>(max_cycles), 0.0);
  period_.assign(static_cast<std::size_t>(max_cycles), 0.0);
  body_.assign(static_cast<std::size_t>(max_cycles), 0.0);
}

LoopStats PeriodicLoop::run(const Body& body, int priority) {
  LoopStats ls;
  long n = 0;
  std::thread th([&] {
    std::string m1, m2;
    ls.realtime = configure_sched_fifo(priority, m1);
    ls.memory_locked = lock_memory(m2);
    if (!ls.realtime) ls.warnings += "warning: " + m1 + "\n";
    if (!ls.memory_locked) ls.warnings += "warning: " + m2 + "\n";
    // --- no allocation below this line ---
    const std::int64_t t0 = now_ns() + period_ns_;
    std::int64_t deadline = t0, prev_wake = 0;
    for (long k = 0; k < max_cycles_; ++k) {
      const timespec ts = from_ns(deadline);
      while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
      }
      const std::int64_t wake = now_ns();
      latency_[k] = static_cast<double>(wake - deadline) * 1e-3;
      period_[k] = k > 0 ? static_cast<double>(wake - prev_wake) * 1e-3 : 0.0;
      prev_wake = wake;
      const bool go = body(k, static_cast<double>(deadline - t0) * 1e-9);
      const std::int64_t done = now_ns();
      body_[k] = static_cast<double>(done - wake) * 1e-3;
      n = k + 1;
      if (!go) break;
      deadline += period_ns_;
      if (done > deadline) {  // overrun: skip the missed deadlines, keep the phase
        ++ls.overruns;
        while (deadline < done) deadline += period_ns_;
      }
    }
    munlockall();
  });
  th.join();
  ls.cycles = n;
  const auto nn = static_cast<std::size_t>(n);
  ls.latency_us = summarise(std::vector<double>(latency_.begin(), latency_.begin() + nn));
  if (nn > 1)
    ls.period_us = summarise(std::vector<double>(period_.begin() + 1, period_.begin() + nn));
  ls.body_us = summarise(std::vector<double>(body_.begin(), body_.begin() + nn));
  return ls;
}

}  // namespace robot
