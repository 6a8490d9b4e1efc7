// Simulated thesis robot behind HardwareInterface: two first-order DC motors with saturation,
// differential-drive kinematics of the reference point P (offset D ahead of the axle), wheel
// radius / wheelbase errors, slip, quantised noisy encoders, bumpers, optional absolute pose
// fixes, and injectable faults.  Time only advances through read(), so it runs as fast as
// the caller drives it (tests run the 6-minute hallway in well under a second).
#pragma once
#include <array>
#include <random>

#include "robot/hardware.hpp"
#include "robot/params.hpp"

namespace robot {

enum class FaultType {
  kNone,
  kRadiusLoss,     // wheel radius becomes r * (1 - magnitude) (deflated / worn tyre)
  kMotorFailure,   // motor torque gain becomes gain * (1 - magnitude); 1 = dead motor
  kEncoderStuck,   // encoder counts freeze at their value
  kBumperContact,  // bumper closes (an obstacle); magnitude ignored
};

const char* fault_type_name(FaultType t);

struct SimFault {
  FaultType type = FaultType::kNone;
  int wheel = 0;            // 0 left, 1 right (bumper index for kBumperContact)
  double start_s = 0.0;     // [s] plant time at which the fault appears
  double magnitude = 0.0;   // [1] see FaultType
};

struct SimParams {
  RobotParams robot;                    // nominal parameters (what the controller believes)
  double radius_error[2] = {0.0, 0.0};  // [1] true radius = nominal * (1 + error), per wheel
  double wheelbase_error = 0.0;         // [1] true wheelbase = nominal * (1 + error)
  double motor_gain_error[2] = {0.0, 0.0};  // [1] true gain = nominal * (1 + error)
  double slip[2] = {0.0, 0.0};          // [1] constant fraction of wheel travel lost on the ground
  double slip_noise_std = 0.0;          // [1] random slip fraction per substep (white, std)
  double encoder_noise_std_counts = 0.0;  // [counts] additive noise on each read (not integrated)
  double substep_s = 0.001;             // [s] integration step of the physics
  double pose_fix_period_s = 0.0;       // [s] absolute pose fix every so often; 0 = never
  double pose_fix_std_xy_m = 0.02;      // [m]
  double pose_fix_std_yaw_rad = 0.01;   // [rad]
  double initial_pose[3] = {0, 0, 0};   // [m, m, rad] pose of P at t = 0
  unsigned long long seed = 1;          // every random draw comes from this seed
  static constexpr int kMaxFaults = 8;
  std::array<SimFault, kMaxFaults> faults{};  // unused entries have type kNone
};

class SimPlant final : public HardwareInterface {
 public:
  explicit SimPlant(const SimParams& p);

  bool configure(std::string& msg) override;
  /// Integrates the physics from the previous read up to `time_s` under the last command,
  /// then samples encoders, bumpers and (when due) a pose fix.
  bool read(double time_s, double period_s, HwState& state) override;
  /// Latches the command; it acts from now until the next read.
  bool write(double time_s, double period_s, const HwCommand& cmd) override;

  // Ground truth, for tests and reports only (the controller never sees it).
  const double* true_pose() const { return pose_; }          // [m, m, rad] of point P
  double true_wheel_speed(int w) const { return omega_[w]; } // [rad/s]
  double time_s() const { return t_; }
  /// Effective true radius of a wheel at the current time [m].
  double true_radius(int w) const;
  /// Adds a fault at run time (its start_s is plant time; use time_s() for "now").  False if all
  /// kMaxFaults slots are taken.
  bool inject_fault(const SimFault& f);
  /// Removes every fault (an encoder frozen by kEncoderStuck reports the wheel's true count again).
  void clear_faults();

 private:
  void step(double dt);
  double fault_factor(FaultType type, int wheel) const;  // 1 - magnitude of the active fault
  bool fault_active(FaultType type, int wheel) const;

  SimParams p_;
  double t_ = 0.0;                 // [s]
  double pose_[3] = {0, 0, 0};     // [m, m, rad] of P
  double omega_[2] = {0, 0};       // [rad/s] wheel speeds
  double wheel_angle_[2] = {0, 0}; // [rad] integrated wheel angles
  double frozen_counts_[2] = {0, 0};
  bool frozen_[2] = {false, false};
  double duty_[2] = {0, 0};        // [1] latched command
  double next_fix_s_ = 0.0;        // [s]
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};
};

}  // namespace robot
