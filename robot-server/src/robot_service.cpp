#include "robot/robot_service.hpp"

#include <fcntl.h>
#include <time.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <thread>
#include <limits>
#include <stdexcept>

#include "robot/rt_loop.hpp"

namespace robot {

namespace {
constexpr std::int64_t kNs = 1000000000LL;
}

RobotService::RobotService(const ServiceOptions& o) : o_(o), ring_(thesis_ez0_5()) {}

RobotService::~RobotService() { stop(); }

std::int64_t RobotService::now_ns() const {
  timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec * kNs + t.tv_nsec;
}

std::vector<std::string> RobotService::hypothesis_names() const {
  std::vector<std::string> out;
  for (std::size_t i = 0; i < ctrl_->bank().size(); ++i) {
    const Hypothesis& h = ctrl_->bank().filter(i).hypothesis();
    std::string n = hypothesis_kind_name(h.kind);
    if (h.wheel >= 0) n += h.wheel == 0 ? "_left" : "_right";
    out.push_back(n);
  }
  return out;
}

bool RobotService::start(std::string& msg) {
  try {
    if (!o_.world_path.empty()) {
      world_ = load_world(o_.world_path, &world_name_);
      world_sonar_ = std::make_unique<WorldSonar>(world_, ring_, BeamModel{}, o_.seed * 7919 + 17);
    }
  } catch (const std::exception& e) {
    msg = e.what();
    return false;
  }
  if (!o_.board_feed.empty()) {
    if (!world_sonar_) {
      msg = "board feed " + o_.board_feed + ": needs a world (--world FILE) for the true ranges";
      return false;
    }
    // True ranges: the same beam cones and multipath, but no noise, quantisation, clamping or
    // dropouts: the board (EZ0 model, ADC, filter) adds its own.
    BeamModel truth;
    truth.range_noise_std_m = 0;
    truth.range_noise_rel = 0;
    truth.quantisation_m = 0;
    truth.clamp_below_min = false;
    truth.dropout_prob = 0;
    feed_sonar_ = std::make_unique<WorldSonar>(world_, ring_, truth, o_.seed * 7919 + 29);
    // A FIFO opened O_WRONLY|O_NONBLOCK fails (ENXIO) until its reader has opened it: wait up
    // to 5 s here, before the loop starts; the loop itself never blocks on the feed.
    std::signal(SIGPIPE, SIG_IGN);  // a vanished reader gives EPIPE (a dropped line), not death
    for (int i = 0; i < 500 && feed_fd_ < 0; ++i) {
      feed_fd_ = ::open(o_.board_feed.c_str(), O_WRONLY | O_NONBLOCK | O_CLOEXEC);
      if (feed_fd_ < 0 && errno != ENXIO) break;
      if (feed_fd_ < 0) std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    if (feed_fd_ < 0) {
      msg = "board feed " + o_.board_feed + ": cannot open for writing: " + std::strerror(errno) +
            (errno == ENXIO ? " (no reader on the FIFO after 5 s; start board_sim --feed first)" : "");
      return false;
    }
  }
  if (!o_.sonar_serial.empty()) {
    serial_ = std::make_unique<SerialSonar>(ring_.sensors.size());
    if (!serial_->start(o_.sonar_serial, msg)) return false;
  }
  plant_ = std::make_unique<SimPlant>(o_.sim);
  if (!plant_->configure(msg)) return false;
  ctrl_ = std::make_unique<RobotController>(o_.ctrl);
  last_hb_ns_ = now_ns();
  th_ = std::thread([this] { loop(); });
  return true;
}

void RobotService::stop() {
  quit_ = true;
  if (th_.joinable()) th_.join();
  if (serial_) serial_->stop();
  if (feed_fd_ >= 0) ::close(feed_fd_);  // EOF on the feed ends the board simulator's run
  feed_fd_ = -1;
  std::lock_guard<std::mutex> lk(own_m_);
  for (auto& r : recs_)
    if (r->running()) r->stop();
}

bool RobotService::post(const Command& c) {
  std::lock_guard<std::mutex> lk(cmd_m_);
  if (n_cmds_ == cmds_.size()) return false;
  cmds_[n_cmds_++] = c;
  return true;
}

Snapshot RobotService::snapshot() {
  std::lock_guard<std::mutex> lk(snap_m_);
  return snap_;
}

void RobotService::drain_samples(std::deque<Sample>& out, std::size_t max_keep) {
  Sample s;
  while (net_q_.pop(s)) {
    out.push_back(s);
    if (out.size() > max_keep) out.pop_front();
  }
}

Trajectory* RobotService::make_trajectory(const std::vector<std::pair<double, double>>& pts,
                                          double corner_radius_m, double speed_mps,
                                          double accel_mps2) {
  if (!(speed_mps >= 0.01 && speed_mps <= 0.5))
    throw std::invalid_argument("speed_mps must be in [0.01, 0.5]");
  if (!(accel_mps2 > 0 && accel_mps2 <= 1.0))
    throw std::invalid_argument("accel_mps2 must be in (0, 1]");
  auto t = std::make_unique<Trajectory>(Path::from_waypoints(pts, corner_radius_m),
                                        SpeedProfile{speed_mps, accel_mps2});
  std::lock_guard<std::mutex> lk(own_m_);
  trajs_.push_back(std::move(t));
  return trajs_.back().get();
}

Recorder* RobotService::new_recorder(int run_id, std::string& msg) {
  if (o_.record_dir.empty()) return nullptr;
  auto rec = std::make_unique<Recorder>();
  RecorderInfo info;
  char name[64];
  std::snprintf(name, sizeof name, "/run-%03d.mcap", run_id);
  info.path = o_.record_dir + name;
  info.ring = ring_;
  info.has_truth = true;
  info.hypothesis_names = hypothesis_names();
  // Recording.metadata: where it came from and, with a world model, the world itself so that a
  // ground-truth raster can be rebuilt from the file (evaluation.sim.world.World.from_metadata).
  std::string md = "{\"source\":\"robot-server\",\"run_id\":" + std::to_string(run_id) +
                   ",\"time_scale\":" + std::to_string(o_.time_scale) +
                   ",\"sonar_source\":\"" +
                   (feed_fd_ >= 0 ? "board_in_the_loop"
                               : serial_ ? "serial" : (world_sonar_ ? "world_model" : "none")) + "\"";
  if (!world_.empty()) {
    md += ",\"world\":{\"name\":\"" + world_name_ + "\",\"segments\":[";
    for (std::size_t i = 0; i < world_.size(); ++i) {
      char b[160];
      std::snprintf(b, sizeof b, "%s[%.9g,%.9g,%.9g,%.9g]", i ? "," : "", world_[i].x0,
                    world_[i].y0, world_[i].x1, world_[i].y1);
      md += b;
    }
    md += "]}";
  }
  md += "}";
  info.metadata_json = md;
  if (!rec->start(info, msg)) return nullptr;
  Recorder* r = rec.get();
  std::lock_guard<std::mutex> lk(own_m_);
  recs_.push_back(std::move(rec));
  return r;
}

std::vector<std::string> RobotService::close_detached_recorders() {
  std::vector<std::string> closed;
  std::lock_guard<std::mutex> lk(own_m_);
  for (auto& r : recs_) {
    if (r->running() && r->detached.load()) {
      r->stop();
      closed.push_back(r->path());
    }
  }
  return closed;
}

void RobotService::heartbeat() { last_hb_ns_ = now_ns(); }

void RobotService::set_control_attached(bool a) {
  last_hb_ns_ = now_ns();
  control_attached_ = a;
}

StreamCounters RobotService::serial_counters() {
  return serial_ ? serial_->counters() : StreamCounters{};
}

void RobotService::apply(const Command& c) {
  RobotController& ctl = *ctrl_;
  switch (c.type) {
    case CommandType::kRun: {
      ctl.clear_stop();
      ctl.abort_trajectory();
      c.traj->set_start_time(ctl.time_s());
      ctl.set_trajectory(c.traj);
      if (cur_rec_) cur_rec_->detached = true;
      cur_rec_ = c.rec;
      local_.run_id = c.run_id;
      local_.run_active = true;
      local_.run_start_s = ctl.time_s();
      local_.run_duration_s = c.traj->duration();
      not_tracking_since_ = -1;
      break;
    }
    case CommandType::kStop: ctl.abort_trajectory(); break;
    case CommandType::kEStop: ctl.emergency_stop(); break;
    case CommandType::kControlLost:
      if (ctl.mode() == Mode::kTracking) ctl.emergency_stop();
      ++local_.control_lost;
      break;
    case CommandType::kClearStop: ctl.clear_stop(); break;
    case CommandType::kGains:
      if (c.set_pi) ctl.set_pi_gains(c.kp, c.ki);
      if (c.set_smc) ctl.set_smc_params(c.smc);
      break;
    case CommandType::kInjectFault: {
      SimFault f = c.fault;
      if (f.start_s <= 0) f.start_s = plant_->time_s();
      if (plant_->inject_fault(f)) ++local_.injected;
      break;
    }
    case CommandType::kClearFaults: plant_->clear_faults(); break;
  }
}

void RobotService::loop() {
  if (o_.rt_priority > 0) {
    std::string m;
    configure_sched_fifo(o_.rt_priority, m);
  }
  RobotController& ctl = *ctrl_;
  SimPlant& plant = *plant_;
  const double ts = ctl.config().periods.base_s;
  const double d = ctl.config().robot.offset_d_m;
  const std::int64_t period_ns = static_cast<std::int64_t>(std::llround(ts / o_.time_scale * 1e9));
  const std::int64_t wd_ns = static_cast<std::int64_t>(o_.watchdog_s * 1e9);
  local_.loop.period_wall_s = static_cast<double>(period_ns) * 1e-9;
  HwState st;
  HwCommand cmd;
  std::array<Command, 32> batch{};
  BoardPacket pk[8];
  double lat_sum = 0;
  std::int64_t deadline = now_ns() + period_ns;
  long k = 0;
  while (!quit_.load(std::memory_order_relaxed)) {
    timespec dl{static_cast<time_t>(deadline / kNs), static_cast<long>(deadline % kNs)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &dl, nullptr) == EINTR) {
    }
    const std::int64_t woke = now_ns();
    const double lat_us = static_cast<double>(woke - deadline) * 1e-3;
    lat_sum += lat_us;
    local_.loop.latency_max_us = std::max(local_.loop.latency_max_us, lat_us);
    ++local_.loop.cycles;
    local_.loop.latency_mean_us = lat_sum / static_cast<double>(local_.loop.cycles);
    deadline += period_ns;
    if (woke > deadline) {  // later than a whole period: count it, keep the phase
      ++local_.loop.overruns;
      while (deadline < woke) deadline += period_ns;
    }
    // 1. Commands (try_lock: never wait for the network thread).
    std::size_t nb = 0;
    {
      std::unique_lock<std::mutex> lk(cmd_m_, std::try_to_lock);
      if (lk.owns_lock()) {
        for (std::size_t i = 0; i < n_cmds_; ++i) batch[nb++] = cmds_[i];
        n_cmds_ = 0;
      }
    }
    for (std::size_t i = 0; i < nb; ++i) apply(batch[i]);
    // 2. Watchdog on the control client's silence (wall clock).
    if (control_attached_.load() && ctl.mode() == Mode::kTracking &&
        woke - last_hb_ns_.load() > wd_ns) {
      ctl.emergency_stop();
      ++local_.watchdog_trips;
    }
    // 3. One period of plant + controller.
    const double t = static_cast<double>(k) * ts;
    plant.read(t, ts, st);
    ctl.step(st, cmd);
    plant.write(t, ts, cmd);
    ++k;
    // 4. Sample: odometry and truth of A, controller state, probabilities, sonar.
    Sample s;
    s.t_s = t;
    ctl.odometry().axle_pose(s.odom);
    s.v_mps = ctl.odometry().last_v();
    s.w_radps = ctl.odometry().last_w();
    const double* p = plant.true_pose();
    s.has_truth = true;
    s.truth[0] = p[0] - d * std::cos(p[2]);
    s.truth[1] = p[1] - d * std::sin(p[2]);
    s.truth[2] = p[2];
    s.mode = static_cast<int>(ctl.mode());
    const RefState& r = ctl.last_ref();
    s.ref[0] = r.x, s.ref[1] = r.y, s.ref[2] = r.yaw;
    for (int w = 0; w < 2; ++w) {
      s.wheel_ref[w] = ctl.wheel_ref(w);
      s.wheel_meas[w] = ctl.wheel_meas(w);
      s.duty[w] = cmd.motor_duty[w];
    }
    s.xe = ctl.last_smc().xe, s.ye = ctl.last_smc().ye, s.the = ctl.last_smc().the;
    const BankOutput& bo = ctl.bank_output();
    s.n_prob = std::min<std::size_t>(bo.n, s.prob.size());
    for (std::size_t i = 0; i < s.n_prob; ++i) s.prob[i] = bo.prob[i];
    s.fault_events = static_cast<int>(ctl.fault_count());
    if (feed_fd_ >= 0) {
      // One feed line `time_s,s0_m,...,s4_m` per cycle (nan = nothing in range), formatted on
      // the stack; one write of < PIPE_BUF bytes to a FIFO is atomic: all of it or EAGAIN.
      char line[160];
      int len = std::snprintf(line, sizeof line, "%.4f", t);
      for (std::size_t i = 0; i < ring_.sensors.size() && len > 0 && len < 140; ++i) {
        const double r = feed_sonar_->reading(s.truth, i);
        const std::size_t room = sizeof line - static_cast<std::size_t>(len);
        len += std::isfinite(r) ? std::snprintf(line + len, room, ",%.4f", r)
                                : std::snprintf(line + len, room, ",nan");
      }
      if (len > 0 && len < 158) {
        line[len++] = '\n';
        if (::write(feed_fd_, line, static_cast<std::size_t>(len)) == len) ++local_.feed_lines;
        else ++local_.feed_dropped;
      } else {
        ++local_.feed_dropped;
      }
    }
    if (serial_) {
      const std::size_t n = serial_->try_take(pk, 2);
      for (std::size_t j = 0; j < n; ++j)
        for (std::size_t i = 0; i < pk[j].n_values && s.n_sonar < s.sonar.size(); ++i) {
          const std::uint16_t v = pk[j].values_mm[i];
          s.sonar[s.n_sonar++] = {t, static_cast<int>(i),
                                  v == kNoReading ? std::numeric_limits<double>::infinity()
                                                  : v / 1000.0};
        }
    } else if (world_sonar_) {
      for (std::size_t i = 0; i < ring_.sensors.size(); ++i)
        s.sonar[s.n_sonar++] = {t, static_cast<int>(i), world_sonar_->reading(s.truth, i)};
    }
    local_.sonar_readings += s.n_sonar;
    // 5. Run bookkeeping: the recording ends run_tail_s after the robot stops tracking.
    if (local_.run_active) {
      if (ctl.mode() != Mode::kTracking) {
        if (not_tracking_since_ < 0) not_tracking_since_ = t;
        if (t - not_tracking_since_ >= o_.run_tail_s) {
          local_.run_active = false;
          if (cur_rec_) {
            cur_rec_->push(s);
            cur_rec_->detached = true;
            cur_rec_ = nullptr;
          }
        }
      } else {
        not_tracking_since_ = -1;
      }
    }
    if (cur_rec_) cur_rec_->push(s);
    net_q_.push(s);  // full (no consumer) = dropped: telemetry is best effort
    // 6. Publish the snapshot.
    local_.t_s = t + ts;
    local_.mode = ctl.mode();
    for (int i = 0; i < 3; ++i) {
      local_.odom[i] = s.odom[i];
      local_.truth[i] = s.truth[i];
      local_.ref[i] = s.ref[i];
    }
    local_.has_truth = true;
    for (int w = 0; w < 2; ++w) {
      local_.wheel_ref[w] = s.wheel_ref[w];
      local_.wheel_meas[w] = s.wheel_meas[w];
      local_.duty[w] = s.duty[w];
    }
    local_.n_prob = s.n_prob;
    local_.prob = s.prob;
    local_.n_faults = std::min<std::size_t>(ctl.fault_count(), local_.faults.size());
    for (std::size_t i = 0; i < local_.n_faults; ++i) local_.faults[i] = ctl.fault(i);
    local_.pi_kp = ctl.config().pi.kp;
    local_.pi_ki = ctl.config().pi.ki;
    local_.smc = ctl.config().smc;
    std::unique_lock<std::mutex> lk(snap_m_, std::try_to_lock);
    if (lk.owns_lock()) snap_ = local_;
  }
  if (cur_rec_) cur_rec_->detached = true;
}

}  // namespace robot
