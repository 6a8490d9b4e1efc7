#include "robot/recorder.hpp"

#include <chrono>
#include <cmath>

#include "robot/ros_msgdefs.hpp"

namespace robot {

const char* const kStateLabels[] = {
    "mode", "ref_x_m", "ref_y_m", "ref_yaw_rad", "wheel_ref_left_radps", "wheel_ref_right_radps",
    "wheel_meas_left_radps", "wheel_meas_right_radps", "duty_left", "duty_right", "xe_m", "ye_m",
    "the_rad", "v_mps", "w_radps"};
const std::size_t kStateLabelCount = sizeof(kStateLabels) / sizeof(kStateLabels[0]);

bool SampleQueue::push(const Sample& s) {
  const std::size_t h = head_.load(std::memory_order_relaxed);
  const std::size_t n = (h + 1) % buf_.size();
  if (n == tail_.load(std::memory_order_acquire)) return false;
  buf_[h] = s;
  head_.store(n, std::memory_order_release);
  return true;
}

bool SampleQueue::pop(Sample& s) {
  const std::size_t t = tail_.load(std::memory_order_relaxed);
  if (t == head_.load(std::memory_order_acquire)) return false;
  s = buf_[t];
  tail_.store((t + 1) % buf_.size(), std::memory_order_release);
  return true;
}

namespace {
void quat(double yaw, double q[4]) {
  q[0] = 0;
  q[1] = 0;
  q[2] = std::sin(yaw / 2);
  q[3] = std::cos(yaw / 2);
}
}  // namespace

std::vector<std::uint8_t> cdr_range(double t_s, const std::string& frame, const SonarSensor& s,
                                    double range_m) {
  CdrWriter c;
  c.header(t_s, frame);
  c.u8(static_cast<std::uint8_t>(s.radiation_type));
  c.f32(static_cast<float>(2.0 * s.beam_half_angle_rad));
  c.f32(static_cast<float>(s.min_range_m));
  c.f32(static_cast<float>(s.max_range_m));
  c.f32(static_cast<float>(range_m));
  return c.bytes();
}

std::vector<std::uint8_t> cdr_odometry(double t_s, const std::string& frame,
                                       const std::string& child, const double p[3], double v,
                                       double w) {
  CdrWriter c;
  c.header(t_s, frame);
  c.str(child);
  double q[4];
  quat(p[2], q);
  c.f64(p[0]);
  c.f64(p[1]);
  c.f64(0);
  for (double x : q) c.f64(x);
  for (int i = 0; i < 36; ++i) c.f64(0);  // pose covariance (unknown: zeros, as rosbag tools)
  c.f64(v);
  c.f64(0);
  c.f64(0);
  c.f64(0);
  c.f64(0);
  c.f64(w);
  for (int i = 0; i < 36; ++i) c.f64(0);
  return c.bytes();
}

std::vector<std::uint8_t> cdr_tf_static(double t_s, const SonarRing& ring) {
  CdrWriter c;
  c.u32(static_cast<std::uint32_t>(ring.sensors.size()));
  for (std::size_t i = 0; i < ring.sensors.size(); ++i) {
    const SonarSensor& s = ring.sensors[i];
    c.header(t_s, "base_link");
    c.str("sonar_" + std::to_string(i));
    c.f64(s.x_m);
    c.f64(s.y_m);
    c.f64(0);
    double q[4];
    quat(s.yaw_rad, q);
    for (double x : q) c.f64(x);
  }
  return c.bytes();
}

std::vector<std::uint8_t> cdr_float64_array(const std::vector<std::string>& labels,
                                            const double* data, std::size_t n) {
  CdrWriter c;
  // MultiArrayLayout: one dimension per label (size 1, stride 1), data_offset 0.
  c.u32(static_cast<std::uint32_t>(labels.size()));
  for (const std::string& l : labels) {
    c.str(l);
    c.u32(1);
    c.u32(1);
  }
  c.u32(0);
  c.u32(static_cast<std::uint32_t>(n));
  for (std::size_t i = 0; i < n; ++i) c.f64(data[i]);
  return c.bytes();
}

std::vector<std::uint8_t> cdr_string(const std::string& s) {
  CdrWriter c;
  c.str(s);
  return c.bytes();
}

Recorder::~Recorder() { stop(); }

namespace {
const char kQosVolatile[] =
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
    "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  avoid_ros_namespace_conventions: false\n";
std::uint64_t ns(double t) { return static_cast<std::uint64_t>(std::llround(t * 1e9)); }
}  // namespace

bool Recorder::start(const RecorderInfo& info, std::string& msg) {
  info_ = info;
  if (!w_.open(info.path, "ros2", "robot-server", msg)) return false;
  const auto s_range = w_.add_schema("sensor_msgs/msg/Range", "ros2msg", kRangeMsgdef);
  const auto s_odom = w_.add_schema("nav_msgs/msg/Odometry", "ros2msg", kOdometryMsgdef);
  const auto s_tf = w_.add_schema("tf2_msgs/msg/TFMessage", "ros2msg", kTfMessageMsgdef);
  const auto s_arr =
      w_.add_schema("std_msgs/msg/Float64MultiArray", "ros2msg", kFloat64MultiArrayMsgdef);
  const auto s_str = w_.add_schema("std_msgs/msg/String", "ros2msg", kStringMsgdef);
  std::string qos_latched = kQosVolatile;
  qos_latched.replace(qos_latched.find("durability: 2"), 13, "durability: 1");
  const std::map<std::string, std::string> vol{{"offered_qos_profiles", kQosVolatile}};
  ch_tf_ = w_.add_channel(s_tf, "/tf_static", "cdr", {{"offered_qos_profiles", qos_latched}});
  ch_odom_ = w_.add_channel(s_odom, "/odom", "cdr", vol);
  for (std::size_t i = 0; i < info.ring.sensors.size(); ++i)
    ch_sonar_.push_back(w_.add_channel(s_range, "/sonar/" + std::to_string(i), "cdr", vol));
  if (info.has_truth) ch_truth_ = w_.add_channel(s_odom, "/ground_truth", "cdr", vol);
  ch_state_ = w_.add_channel(s_arr, "/controller/state", "cdr", vol);
  ch_prob_ = w_.add_channel(s_arr, "/fault/probabilities", "cdr", vol);
  ch_events_ = w_.add_channel(s_str, "/fault/events", "cdr", vol);
  w_.flush();
  stop_ = false;
  th_ = std::thread([this] { run(); });
  return w_.ok();
}

void Recorder::write(const Sample& s) {
  if (written_ == 0) {
    const auto tf = cdr_tf_static(s.t_s, info_.ring);
    w_.add_message(ch_tf_, ns(s.t_s), tf.data(), tf.size());
  }
  const std::uint64_t t = ns(s.t_s);
  const auto od = cdr_odometry(s.t_s, "odom", "base_link", s.odom, s.v_mps, s.w_radps);
  w_.add_message(ch_odom_, t, od.data(), od.size());
  if (info_.has_truth && s.has_truth) {
    const auto tr = cdr_odometry(s.t_s, "map", "base_link", s.truth, 0, 0);
    w_.add_message(ch_truth_, t, tr.data(), tr.size());
  }
  for (std::size_t k = 0; k < s.n_sonar; ++k) {
    const SonarReading& r = s.sonar[k];
    if (r.sensor < 0 || static_cast<std::size_t>(r.sensor) >= ch_sonar_.size()) continue;
    const auto m = cdr_range(r.t_s, "sonar_" + std::to_string(r.sensor),
                             info_.ring.sensors[static_cast<std::size_t>(r.sensor)], r.range_m);
    w_.add_message(ch_sonar_[static_cast<std::size_t>(r.sensor)], ns(r.t_s), m.data(), m.size());
  }
  static const std::vector<std::string> labels(kStateLabels, kStateLabels + kStateLabelCount);
  const double st[] = {static_cast<double>(s.mode), s.ref[0], s.ref[1], s.ref[2], s.wheel_ref[0],
                       s.wheel_ref[1], s.wheel_meas[0], s.wheel_meas[1], s.duty[0], s.duty[1],
                       s.xe, s.ye, s.the, s.v_mps, s.w_radps};
  const auto sm = cdr_float64_array(labels, st, kStateLabelCount);
  w_.add_message(ch_state_, t, sm.data(), sm.size());
  if (s.n_prob) {
    const auto pm = cdr_float64_array(info_.hypothesis_names, s.prob.data(), s.n_prob);
    w_.add_message(ch_prob_, t, pm.data(), pm.size());
  }
  if (s.fault_events != last_events_) {
    last_events_ = s.fault_events;
    const auto em = cdr_string("fault isolated (count " + std::to_string(s.fault_events) + ")");
    w_.add_message(ch_events_, t, em.data(), em.size());
  }
  ++written_;
}

void Recorder::run() {
  Sample s;
  while (true) {
    bool any = false;
    while (q_.pop(s)) {
      write(s);
      any = true;
    }
    if (any) {
      w_.flush();  // whole records reach the kernel: survive a kill -9 of the process
      flushed_.store(written_.load());
    }
    if (stop_.load()) {
      while (q_.pop(s)) write(s);
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
}

bool Recorder::stop() {
  if (!th_.joinable()) return false;
  stop_ = true;
  th_.join();
  std::map<std::string, std::string> md{{"format_version", "1"},
                                        {"ring_name", info_.ring.name},
                                        {"metadata_json", info_.metadata_json},
                                        {"rejected_json", "{}"}};
  w_.add_metadata("sonarslam", md);
  return w_.close();
}

}  // namespace robot
