// The robot as a service for the network server: the control loop thread (SimPlant in
// accelerated or real time), the sonar source (beam-cone model of a world, or the board over a
// serial line), the per-run MCAP recorder, and the thread-safe edges the server uses:
//   post(Command)   a small mutex-protected mailbox the loop drains with try_lock (never blocks)
//   snapshot()      the loop publishes its state each period with try_lock
//   drain_samples() per-period Samples through a lock-free SPSC queue (telemetry history)
// The loop also runs the control watchdog: while a control client is attached and the robot is
// tracking, a silence longer than watchdog_s (wall clock) is an emergency stop.
#pragma once
#include <array>
#include <atomic>
#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "robot/controller.hpp"
#include "robot/recorder.hpp"
#include "robot/serial_sonar.hpp"
#include "robot/sim_plant.hpp"
#include "robot/sonar_ring.hpp"
#include "robot/trajectory.hpp"

namespace robot {

struct ServiceOptions {
  double time_scale = 1.0;          // [1] simulated seconds per wall second (sim)
  SimParams sim;                    // the plant
  ControllerConfig ctrl;
  std::string world_path;           // beam-cone sonar from this world file (sim)
  std::string sonar_serial;         // board packets from this serial device (pty or UART)
  std::string board_feed;           // board in the loop: true ranges to this FIFO each cycle (sim;
                                    // needs world_path; the board_sim --feed reading it answers
                                    // on sonar_serial)
  std::string record_dir;           // empty = runs are not recorded
  double watchdog_s = 1.0;          // [s] wall: control silence that stops the motors
  double run_tail_s = 2.0;          // [s] sim: recording continues this long after a run ends
  unsigned long long seed = 1;
  int rt_priority = 0;              // > 0: try SCHED_FIFO at this priority for the loop
};

enum class CommandType { kRun, kStop, kEStop, kClearStop, kGains, kInjectFault, kClearFaults,
                         kControlLost };

struct Command {
  CommandType type = CommandType::kStop;
  Trajectory* traj = nullptr;    // kRun (owned by the service)
  Recorder* rec = nullptr;       // kRun: the run's recorder, or null
  int run_id = 0;
  bool set_pi = false;
  double kp = 0, ki = 0;
  bool set_smc = false;
  SmcParams smc;
  SimFault fault;                // kInjectFault: start_s <= 0 means "now"
};

struct LoopInfo {
  long cycles = 0;
  long overruns = 0;             // wake-ups later than one period
  double latency_max_us = 0;
  double latency_mean_us = 0;
  double period_wall_s = 0;
};

struct Snapshot {
  double t_s = 0;
  Mode mode = Mode::kIdle;
  double odom[3] = {0, 0, 0};
  bool has_truth = false;
  double truth[3] = {0, 0, 0};
  double ref[3] = {0, 0, 0};
  double wheel_ref[2] = {0, 0}, wheel_meas[2] = {0, 0}, duty[2] = {0, 0};
  std::size_t n_prob = 0;
  std::array<double, 8> prob{};
  std::size_t n_faults = 0;
  std::array<FaultEvent, 8> faults{};
  int run_id = 0;
  bool run_active = false;
  double run_start_s = 0, run_duration_s = 0;
  LoopInfo loop;
  long watchdog_trips = 0;
  long control_lost = 0;
  double pi_kp = 0, pi_ki = 0;
  SmcParams smc;
  std::uint64_t sonar_readings = 0;
  std::uint64_t feed_lines = 0;     // board feed lines written
  std::uint64_t feed_dropped = 0;   // board feed lines dropped (FIFO full or reader gone)
  int injected = 0;              // faults injected in the plant so far
};

class RobotService {
 public:
  explicit RobotService(const ServiceOptions& o);
  ~RobotService();
  /// Loads the world / opens the serial device, starts the loop; false + message on failure.
  bool start(std::string& msg);
  void stop();

  /// Thread-safe; false if the mailbox is full.
  bool post(const Command& c);
  Snapshot snapshot();
  /// Moves the per-period samples produced since the last call into `out` (one consumer only).
  void drain_samples(std::deque<Sample>& out, std::size_t max_keep);

  /// Builds (and keeps) a trajectory through waypoints; throws std::invalid_argument.
  Trajectory* make_trajectory(const std::vector<std::pair<double, double>>& pts,
                              double corner_radius_m, double speed_mps, double accel_mps2);
  /// Opens the recorder of a new run (null if recording is off); msg on failure.
  Recorder* new_recorder(int run_id, std::string& msg);
  /// Closes the recorders the loop has let go of; returns the paths closed.
  std::vector<std::string> close_detached_recorders();

  void heartbeat();
  void set_control_attached(bool a);
  const ServiceOptions& options() const { return o_; }
  const SonarRing& ring() const { return ring_; }
  std::vector<std::string> hypothesis_names() const;
  bool sim() const { return true; }
  /// Counters of the serial decoder (zeros without a serial source).
  StreamCounters serial_counters();
  bool has_serial() const { return serial_ != nullptr; }
  std::string world_name() const { return world_name_; }

 private:
  void loop();
  void apply(const Command& c);
  std::int64_t now_ns() const;

  ServiceOptions o_;
  SonarRing ring_;
  std::vector<Segment> world_;
  std::string world_name_;
  std::unique_ptr<WorldSonar> world_sonar_;
  std::unique_ptr<SerialSonar> serial_;
  std::unique_ptr<WorldSonar> feed_sonar_;  // noise-free true ranges for the board feed
  int feed_fd_ = -1;
  std::unique_ptr<SimPlant> plant_;
  std::unique_ptr<RobotController> ctrl_;
  std::thread th_;
  std::atomic<bool> quit_{false};

  std::mutex cmd_m_;
  std::array<Command, 32> cmds_{};
  std::size_t n_cmds_ = 0;

  std::mutex snap_m_;
  Snapshot snap_;

  SampleQueue net_q_{4096};

  std::mutex own_m_;  // trajectories and recorders owned here
  std::vector<std::unique_ptr<Trajectory>> trajs_;
  std::vector<std::unique_ptr<Recorder>> recs_;

  std::atomic<std::int64_t> last_hb_ns_{0};
  std::atomic<bool> control_attached_{false};

  // loop-thread state
  Recorder* cur_rec_ = nullptr;
  Snapshot local_;
  double not_tracking_since_ = -1;
};

}  // namespace robot
