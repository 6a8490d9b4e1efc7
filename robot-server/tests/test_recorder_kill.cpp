// The recorder's promise (recorder.hpp): a kill -9 leaves the file readable up to the last
// record, and every sample the recorder thread has flushed is in it.  A child process records
// a stream of known samples through the real Recorder (its thread, its MCAP writer, its flush
// per batch) and publishes Recorder::flushed() in shared memory; the parent kills it with
// SIGKILL at 20 seeded random moments between the start of the recording and just past its
// close, then reads each file record by record: only the last record may be cut short, every
// record before it is whole, /odom is the exact prefix of the samples pushed (times and poses),
// and every topic holds at least the samples flushed before the kill.
// ROBOT_KILL_KEEP_DIR=DIR keeps the 20 files there with kills.tsv (name, flushed, pushed,
// phase) for tests/test_robot_e2e.py, which reads them with the project's Python reader.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iterator>
#include <map>
#include <random>
#include <thread>

#include "robot/recorder.hpp"

using namespace robot;

namespace {
constexpr int kSamples = 1800;          // 90 s of robot time at the 50 ms period
constexpr int kPeriodUs = 500;          // pushed every 0.5 ms: time scale 100
constexpr double kDt = 0.05;
const char* const kHyp[] = {"nominal", "radius_loss_left", "radius_loss_right",
                            "motor_failure_left", "motor_failure_right"};

struct Shared {
  std::atomic<std::uint64_t> flushed{0}, pushed{0};
  std::atomic<int> phase{0};  // 1 recording, 2 stopping, 3 closed
};

Sample sample(int i) {
  Sample s;
  s.t_s = i * kDt;
  s.odom[0] = i * 0.001;
  s.odom[1] = 0.5;
  s.odom[2] = 0.01 * (i % 100);
  s.has_truth = true;
  std::copy(s.odom, s.odom + 3, s.truth);
  s.mode = 1;
  s.n_prob = 5;
  for (std::size_t k = 0; k < 5; ++k) s.prob[k] = 0.2;
  s.n_sonar = 5;
  for (int k = 0; k < 5; ++k) s.sonar[static_cast<std::size_t>(k)] = {s.t_s, k, 1.0 + 0.1 * k};
  return s;
}

[[noreturn]] void child(const std::string& path, Shared* sh) {
  Recorder rec;
  RecorderInfo info;
  info.path = path;
  info.ring = thesis_ez0_5();
  info.has_truth = true;
  info.hypothesis_names.assign(kHyp, kHyp + 5);
  std::string msg;
  if (!rec.start(info, msg)) _exit(3);
  sh->phase = 1;
  auto next = std::chrono::steady_clock::now();
  for (int i = 0; i < kSamples; ++i) {
    rec.push(sample(i));
    sh->pushed = static_cast<std::uint64_t>(i + 1);
    sh->flushed = rec.flushed();
    next += std::chrono::microseconds(kPeriodUs);
    std::this_thread::sleep_until(next);
  }
  sh->phase = 2;
  rec.stop();
  sh->flushed = rec.flushed();
  sh->phase = 3;
  _exit(0);
}

template <class T>
T le(const std::vector<unsigned char>& d, std::size_t at) {
  T v;
  std::memcpy(&v, d.data() + at, sizeof v);  // MCAP and CDR (as written) are little endian
  return v;
}

struct Readback {
  bool magic = false, complete = false;
  std::size_t whole_records = 0, tail_bytes = 0;
  std::string damage;  // a record that is whole but wrong
  std::map<std::string, std::uint64_t> per_topic;
  std::uint64_t odom_prefix = 0;  // /odom messages that match the samples 0.. in order
};

Readback read_back(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  const std::vector<unsigned char> d((std::istreambuf_iterator<char>(f)), {});
  Readback r;
  const unsigned char magic[8] = {0x89, 'M', 'C', 'A', 'P', '0', '\r', '\n'};
  if (d.size() < 8 || std::memcmp(d.data(), magic, 8) != 0) return r;
  r.magic = true;
  std::map<std::uint16_t, std::string> topics;
  std::size_t pos = 8;
  bool odom_ok = true;
  while (d.size() - pos >= 9) {
    const unsigned op = d[pos];
    const std::uint64_t len = le<std::uint64_t>(d, pos + 1);
    if (len > d.size() - pos - 9) break;  // the cut: only the last record may be partial
    const std::size_t b = pos + 9;
    if (op == 0 || op > 0x10) {
      r.damage = "unknown opcode " + std::to_string(op) + " at byte " + std::to_string(pos);
      break;
    }
    if (op == 0x04) {  // Channel: id u16, schema u16, topic string
      const std::uint16_t id = le<std::uint16_t>(d, b);
      const std::uint32_t n = le<std::uint32_t>(d, b + 4);
      topics[id] = std::string(reinterpret_cast<const char*>(d.data() + b + 8), n);
    } else if (op == 0x05) {  // Message: channel u16, sequence u32, log and publish time u64
      const std::uint16_t ch = le<std::uint16_t>(d, b);
      if (!topics.count(ch)) {
        r.damage = "message on unknown channel " + std::to_string(ch);
        break;
      }
      const std::string& t = topics[ch];
      const std::uint64_t k = r.per_topic[t]++;
      if (t == "/odom" && odom_ok) {
        const Sample s = sample(static_cast<int>(k));
        const std::uint64_t log_ns = le<std::uint64_t>(d, b + 6);
        const double x = le<double>(d, b + 22 + 4 + 40);  // CDR: position.x (test_recorder.cpp)
        odom_ok = log_ns == static_cast<std::uint64_t>(std::llround(s.t_s * 1e9)) &&
                  x == s.odom[0] && le<std::uint32_t>(d, b + 2) == k;
        if (odom_ok) ++r.odom_prefix;
      }
    } else if (op == 0x02) {  // Footer, then the closing magic
      r.complete = pos + 9 + len + 8 == d.size() && std::memcmp(d.data() + d.size() - 8, magic, 8) == 0;
    }
    ++r.whole_records;
    pos = b + len;
  }
  r.tail_bytes = d.size() - pos;
  return r;
}
}  // namespace

TEST(RecorderKill, KillMinus9At20RandomMomentsLosesNothingFlushed) {
  const char* keep = std::getenv("ROBOT_KILL_KEEP_DIR");
  const std::string dir = keep && *keep ? keep : ::testing::TempDir();
  std::ofstream manifest;
  if (keep && *keep) manifest.open(dir + "/kills.tsv");
  auto* sh = static_cast<Shared*>(
      mmap(nullptr, sizeof(Shared), PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0));
  ASSERT_NE(sh, MAP_FAILED);
  std::mt19937 rng(20261217);
  // From the start of the recording to past its close (0.9 s of samples, then stop()).
  std::uniform_int_distribution<int> moment_us(0, kSamples * kPeriodUs + 100000);
  int cut = 0, closed = 0;
  std::uint64_t min_flushed = ~0ull, max_flushed = 0;
  for (int k = 0; k < 20; ++k) {
    const int at_us = moment_us(rng);
    char name[32];
    std::snprintf(name, sizeof name, "kill-%02d.mcap", k);
    const std::string path = dir + "/" + name;
    new (sh) Shared();
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) child(path, sh);
    for (int i = 0; i < 5000 && sh->phase.load() == 0; ++i) std::this_thread::sleep_for(std::chrono::microseconds(200));
    ASSERT_GE(sh->phase.load(), 1) << "the recorder did not start";
    std::this_thread::sleep_for(std::chrono::microseconds(at_us));
    // What is known flushed now is in the kernel: it must be in the file after the kill.
    const std::uint64_t flushed = sh->flushed.load();
    ::kill(pid, SIGKILL);
    int st = 0;
    ASSERT_EQ(waitpid(pid, &st, 0), pid);
    const std::uint64_t pushed = sh->pushed.load();
    const int phase = sh->phase.load();
    const bool killed = WIFSIGNALED(st) && WTERMSIG(st) == SIGKILL;
    EXPECT_TRUE(killed || (WIFEXITED(st) && WEXITSTATUS(st) == 0)) << name;
    Readback r = read_back(path);
    std::printf("%s: kill at %6.1f ms (phase %d), %4llu pushed, %4llu flushed; file: %zu records, "
                "%llu odom, tail %zu bytes%s\n", name, at_us / 1000.0, phase,
                static_cast<unsigned long long>(pushed), static_cast<unsigned long long>(flushed),
                r.whole_records, static_cast<unsigned long long>(r.per_topic["/odom"]), r.tail_bytes,
                r.complete ? ", complete" : "");
    ASSERT_TRUE(r.magic) << name;
    EXPECT_EQ(r.damage, "") << name;
    EXPECT_EQ(r.odom_prefix, r.per_topic["/odom"]) << name << ": /odom is not the samples' prefix";
    EXPECT_LE(r.per_topic["/odom"], pushed) << name;
    for (const char* t : {"/odom", "/ground_truth", "/sonar/0", "/sonar/4", "/controller/state",
                          "/fault/probabilities"})
      EXPECT_GE(r.per_topic[t], flushed) << name << ": " << t << " lost flushed samples";
    if (flushed > 0) {
      EXPECT_EQ(r.per_topic["/tf_static"], 1u) << name;
    }
    if (phase == 3 && !killed) {
      EXPECT_TRUE(r.complete) << name;
    }
    if (!r.complete) {
      EXPECT_LT(r.tail_bytes, 9u + 4096u) << name;  // one record cut, at most
    }
    cut += !r.complete;
    closed += r.complete;
    min_flushed = std::min(min_flushed, flushed);
    max_flushed = std::max(max_flushed, flushed);
    if (manifest) manifest << name << '\t' << flushed << '\t' << pushed << '\t' << phase << '\n';
  }
  std::printf("20 kills: %d files cut short, %d complete; flushed at the kill %llu..%llu samples\n",
              cut, closed, static_cast<unsigned long long>(min_flushed),
              static_cast<unsigned long long>(max_flushed));
  munmap(sh, sizeof(Shared));
}
