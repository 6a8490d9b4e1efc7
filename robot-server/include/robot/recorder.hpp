// Records a run on the robot as MCAP in the project's Recording format (pipeline/mcap_io.py,
// docs/CONTRACTS.md), ROS 2 messages CDR-encoded with the Humble definitions:
//   /tf_static             tf2_msgs/msg/TFMessage   base_link -> sonar_<i>, once at the start
//   /sonar/<i>             sensor_msgs/msg/Range    frame sonar_<i>, fov = full cone, +inf = no echo
//   /odom                  nav_msgs/msg/Odometry    odom -> base_link (the robot's odometry of A)
//   /ground_truth          nav_msgs/msg/Odometry    map -> base_link (simulation only)
//   /controller/state      std_msgs/msg/Float64MultiArray, layout labels = kStateLabels
//   /fault/probabilities   std_msgs/msg/Float64MultiArray, labels = hypothesis names
//   /fault/events          std_msgs/msg/String      one line per isolated fault
// base_link is the axle midpoint A (the unicycle point the tracker steers).
// The control loop push()es one Sample per period into a lock-free single-producer queue (never
// blocks; full queue = the sample is dropped and counted); the recorder thread writes and
// flushes after every batch, so a kill -9 leaves the file readable up to the last record.
#pragma once
#include <array>
#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "robot/mcap_writer.hpp"
#include "robot/sonar_ring.hpp"

namespace robot {

struct SonarReading {
  double t_s = 0;
  int sensor = 0;
  double range_m = 0;  // +inf = no echo
};

/// One control period, plain data (copied by value through the queues).
struct Sample {
  double t_s = 0;
  double odom[3] = {0, 0, 0};   // [m, m, rad] A in the odom frame
  double v_mps = 0, w_radps = 0;
  bool has_truth = false;
  double truth[3] = {0, 0, 0};  // [m, m, rad] A, world frame (sim)
  int mode = 0;                 // robot::Mode as int
  double ref[3] = {0, 0, 0};    // reference pose of A
  double wheel_ref[2] = {0, 0}, wheel_meas[2] = {0, 0}, duty[2] = {0, 0};
  double xe = 0, ye = 0, the = 0;
  std::size_t n_prob = 0;
  std::array<double, 8> prob{};
  std::size_t n_sonar = 0;
  std::array<SonarReading, 16> sonar{};
  int fault_events = 0;          // cumulative count of isolated faults
};

/// Labels of /controller/state's data, in order.
extern const char* const kStateLabels[];
extern const std::size_t kStateLabelCount;

/// Single-producer single-consumer ring of Samples (lock-free, fixed capacity).
class SampleQueue {
 public:
  explicit SampleQueue(std::size_t capacity) : buf_(capacity + 1) {}
  bool push(const Sample& s);   // producer; false if full
  bool pop(Sample& s);          // consumer; false if empty
 private:
  std::vector<Sample> buf_;
  std::atomic<std::size_t> head_{0}, tail_{0};
};

struct RecorderInfo {
  std::string path;
  SonarRing ring;
  bool has_truth = false;
  std::vector<std::string> hypothesis_names;
  std::string metadata_json = "{}";  // Recording.metadata (e.g. the world's segments)
};

class Recorder {
 public:
  Recorder() : q_(8192) {}
  ~Recorder();
  /// Opens the file, writes schemas, channels and /tf_static, starts the writer thread.
  bool start(const RecorderInfo& info, std::string& msg);
  /// From the control loop: never blocks, no allocation.
  void push(const Sample& s) {
    if (!q_.push(s)) dropped_.fetch_add(1, std::memory_order_relaxed);
  }
  /// Drains the queue, writes the metadata, DataEnd, summary and footer.
  bool stop();
  const std::string& path() const { return info_.path; }
  std::uint64_t dropped() const { return dropped_.load(); }
  std::uint64_t messages() const { return written_.load(); }
  /// Samples whose records have been flushed to the kernel (they survive a kill -9).
  std::uint64_t flushed() const { return flushed_.load(); }
  bool running() const { return th_.joinable(); }
  /// Set by the control loop once it will push no more samples (the owner may then stop()).
  std::atomic<bool> detached{false};

 private:
  void run();
  void write(const Sample& s);
  RecorderInfo info_;
  McapWriter w_;
  SampleQueue q_;
  std::thread th_;
  std::atomic<bool> stop_{false};
  std::atomic<std::uint64_t> dropped_{0}, written_{0}, flushed_{0};
  std::uint16_t ch_odom_ = 0, ch_truth_ = 0, ch_state_ = 0, ch_prob_ = 0, ch_events_ = 0, ch_tf_ = 0;
  std::vector<std::uint16_t> ch_sonar_;
  int last_events_ = 0;
};

// CDR encoders of the messages (exposed for the tests).
std::vector<std::uint8_t> cdr_range(double t_s, const std::string& frame, const SonarSensor& s,
                                    double range_m);
std::vector<std::uint8_t> cdr_odometry(double t_s, const std::string& frame,
                                       const std::string& child, const double pose[3],
                                       double v_mps, double w_radps);
std::vector<std::uint8_t> cdr_tf_static(double t_s, const SonarRing& ring);
std::vector<std::uint8_t> cdr_float64_array(const std::vector<std::string>& labels,
                                            const double* data, std::size_t n);
std::vector<std::uint8_t> cdr_string(const std::string& s);

}  // namespace robot
