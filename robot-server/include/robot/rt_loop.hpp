// Periodic real-time loop: a thread woken at absolute deadlines by clock_nanosleep
// (CLOCK_MONOTONIC, TIMER_ABSTIME), SCHED_FIFO and mlockall where permitted (else a warning
// and normal scheduling), overrun counting and wake-up jitter statistics.  All buffers are
// allocated before the loop starts; the body must not allocate either.
#pragma once
#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace robot {

/// Switch the calling thread to SCHED_FIFO at `priority`; false + message when not permitted.
bool configure_sched_fifo(int priority, std::string& msg);
/// mlockall(MCL_CURRENT | MCL_FUTURE) and pre-fault `stack_bytes` of stack.
bool lock_memory(std::string& msg, std::size_t stack_bytes = 256 * 1024);

struct Stats {
  double min = 0, mean = 0, p99 = 0, max = 0;  // [us]
};

struct LoopStats {
  long cycles = 0;
  long overruns = 0;          // periods whose body ended after the next deadline
  Stats latency_us;           // wake-up time minus deadline
  Stats period_us;            // time between successive wake-ups
  Stats body_us;              // execution time of the body
  bool realtime = false;      // SCHED_FIFO obtained
  bool memory_locked = false;
  std::string warnings;       // why realtime / memory locking were not obtained
};

/// Summary statistics of samples (sorts a copy; call outside the loop).
Stats summarise(std::vector<double> samples_us);

class PeriodicLoop {
 public:
  /// Body: (cycle index, seconds since the first deadline) -> false to stop early.
  using Body = std::function<bool(long, double)>;

  PeriodicLoop(double period_s, long max_cycles);
  /// Runs the loop on a new thread and joins it.  `priority` for SCHED_FIFO (1..99).
  LoopStats run(const Body& body, int priority = 80);

 private:
  std::int64_t period_ns_;
  long max_cycles_;
  std::vector<double> latency_, period_, body_;  // preallocated [us]
};

}  // namespace robot
