// Hardware behind one interface (ros2_control style): read() fills plain state buffers,
// write() sends plain command buffers.  SimPlant and ComediHal implement it.
#pragma once
#include <cstdint>
#include <string>

namespace robot {

/// What the hardware reports each period.  Plain data, no allocation.
struct HwState {
  std::int64_t encoder_counts[2] = {0, 0};  // [counts] cumulative, [0] left, [1] right, +forward
  bool bumper[2] = {false, false};          // [0] left, [1] right; true = contact
  // Absolute pose measurement of the reference point P (external tracker, GPS outdoors, or a
  // map-matching correction); valid only on the periods where one arrived.
  bool pose_fix_valid = false;
  double pose_fix[3] = {0, 0, 0};           // [m, m, rad] world frame, REP-103
  double stamp_s = 0.0;                     // [s] time of the read
};

/// What the controller sends each period.
struct HwCommand {
  double motor_duty[2] = {0.0, 0.0};  // [1] in [-1, 1]: armature voltage / supply, [0] left
  bool brake = false;                 // true = emergency stop (both duties forced to 0)
};

/// One hardware back-end.  read/write are called from the real-time loop: they must not allocate.
class HardwareInterface {
 public:
  virtual ~HardwareInterface() = default;
  /// Bring the hardware up; false with a message on failure.
  virtual bool configure(std::string& msg) = 0;
  /// Sample the inputs for the period that ends at `time_s` (length `period_s`).
  virtual bool read(double time_s, double period_s, HwState& state) = 0;
  /// Apply the outputs for the period that starts at `time_s`.
  virtual bool write(double time_s, double period_s, const HwCommand& cmd) = 0;
};

}  // namespace robot
