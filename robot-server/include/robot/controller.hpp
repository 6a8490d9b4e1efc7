// The robot's control and monitoring tasks in one allocation-free step() per base period
// (50 ms): odometry, bumper stop, outer sliding-mode tracker every 4th period (200 ms),
// inverse kinematics, inner PI speed loops, EKF-bank diagnosis and reconfiguration.
// The real-time loop (rt_loop.hpp) or a test calls step() between hw.read() and hw.write().
#pragma once
#include <array>
#include <cstddef>

#include "robot/ekf_bank.hpp"
#include "robot/hardware.hpp"
#include "robot/odometry.hpp"
#include "robot/params.hpp"
#include "robot/pi_controller.hpp"
#include "robot/smc.hpp"
#include "robot/trajectory.hpp"

namespace robot {

enum class Mode {
  kIdle,        // no trajectory: wheels held at zero speed
  kTracking,    // following the trajectory
  kDone,        // trajectory finished: wheels held at zero speed
  kBumperStop,  // a bumper closed: motors off (latched until reset)
  kSafeStop,    // a fault without a reconfiguration (motor failure): motors off (latched)
  kEmergencyStop,  // operator emergency stop, control watchdog or control client lost:
                   // motors off (latched until clear_stop() or a new trajectory)
};
const char* mode_name(Mode m);

struct ControllerConfig {
  RobotParams robot;
  TaskPeriods periods;
  PiParams pi;                 // if pi.kp <= 0, derived from the motor model (tau_cl below)
  double pi_tau_cl_s = 0.15;   // [s] closed-loop time constant of the speed loops
  SmcParams smc;
  EkfModel ekf;                // if ekf.ts_s <= 0, derived from `robot`
  DetectorParams detector;
  double radius_loss_hypothesis = 0.10;  // [1] radius-loss hypotheses: r * (1 - this)
  bool monitoring = true;
  bool reconfigure = true;     // false: detect and report only
  double initial_pose[3] = {0, 0, 0};  // [m, m, rad] of P

  /// Defaults for the thesis robot (PI from the motor model, EKF model from `robot`).
  static ControllerConfig thesis_defaults();
};

struct FaultEvent {
  double t_detect_s = -1;    // [s] first time P(nominal) stayed below the threshold
  double t_isolate_s = -1;   // [s]
  HypothesisKind kind = HypothesisKind::kNominal;
  int wheel = -1;
  const char* action = "";   // "corrected radius" or "safe stop"
};

class RobotController {
 public:
  explicit RobotController(const ControllerConfig& c);

  /// The trajectory must outlive the controller's use of it (not copied, not owned).
  void set_trajectory(const Trajectory* traj);
  /// One base period.  No allocation, no system calls.
  void step(const HwState& s, HwCommand& cmd);
  /// Clears a bumper stop (the thesis' operator action).
  void clear_bumper_stop();
  /// Abandons the trajectory: wheels brought to zero speed by the PI loops (mode idle).
  void abort_trajectory();
  /// Motors off at once, latched (Mode::kEmergencyStop).  No allocation.
  void emergency_stop();
  /// Clears an emergency, bumper or safe stop: back to idle (the trajectory is dropped).
  void clear_stop();
  /// New PI gains for both wheel loops (integral states reset).
  void set_pi_gains(double kp, double ki);
  /// New sliding-mode parameters (ts_s keeps the tracking period).
  void set_smc_params(const SmcParams& p);

  Mode mode() const { return mode_; }
  double time_s() const { return t_; }
  const Odometry& odometry() const { return odom_; }
  const SmcOutput& last_smc() const { return smc_out_; }
  const RefState& last_ref() const { return ref_; }
  const BankOutput& bank_output() const { return bank_.output(); }
  const EkfBank& bank() const { return bank_; }
  double wheel_ref(int w) const { return wheel_ref_[w]; }    // [rad/s]
  double wheel_meas(int w) const { return wheel_meas_[w]; }  // [rad/s]
  std::size_t fault_count() const { return n_events_; }
  const FaultEvent& fault(std::size_t i) const { return events_[i]; }
  const ControllerConfig& config() const { return cfg_; }

 private:
  void reconfigure(std::size_t hyp);

  ControllerConfig cfg_;
  Odometry odom_;
  PiController pi_[2];
  SlidingModeTracker smc_;
  EkfBank bank_;
  FaultDetector detector_;
  const Trajectory* traj_ = nullptr;
  Mode mode_ = Mode::kIdle;
  long tick_ = 0;
  double t_ = 0;                   // [s] controller time = tick * Ts
  double radius_[2];               // [m] radii used by kinematics (reconfigurable)
  double wheel_ref_[2] = {0, 0};   // [rad/s]
  double wheel_meas_[2] = {0, 0};  // [rad/s]
  double last_duty_[2] = {0, 0};   // [1] applied over the period now ending
  std::int64_t last_counts_[2] = {0, 0};
  bool have_counts_ = false;
  SmcOutput smc_out_;
  RefState ref_;
  static constexpr std::size_t kMaxEvents = 8;
  std::array<FaultEvent, kMaxEvents> events_{};
  std::size_t n_events_ = 0;
  bool pending_detect_ = false;
};

}  // namespace robot
