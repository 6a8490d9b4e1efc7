// Physical parameters of the thesis robot (THESIS.md part 2) and the values derived from them.
// Numbers the thesis gives are marked [thesis]; the others are assumptions stated here once.
#pragma once
#include <cmath>

namespace robot {

constexpr double kPi = 3.14159265358979323846;

struct RobotParams {
  double wheel_radius_m = 0.080;        // [m] 160 mm wheels [thesis]
  double wheelbase_m = 0.400;           // [m] wheel track, assumed (not given in the thesis text)
  double offset_d_m = 0.050;            // [m] rotation-centre offset D ahead of the axle, assumed
  double mass_kg = 25.0;                // [kg] [thesis]
  double encoder_pulses_per_rev = 500;  // [1] Telemecanique encoders [thesis]
  double gear_ratio = 52.0 / 2.0;       // [1] 52:2 reduction [thesis]
  // Encoders on the motor shaft (before the gearbox): counts per wheel revolution =
  // pulses * gear ratio = 13000, i.e. 38.7 um of travel per count.  Set false for a
  // wheel-shaft encoder (500 counts per wheel revolution, 1.005 mm per count).
  bool encoder_on_motor_shaft = true;
  double supply_v = 12.0;               // [V] Bosch 12 V 40 W motors [thesis]
  double nominal_speed_rpm = 151.0;     // [rpm] at the gearbox output, at 2.5 N m [thesis]
  double nominal_torque_nm = 2.5;       // [N m] [thesis]
  double no_load_speed_rpm = 180.0;     // [rpm] at 12 V, assumed (linear torque-speed line)
  double rotor_inertia_kgm2 = 5.0e-5;   // [kg m^2] motor rotor, assumed
  bool castor_ignored = true;           // castor kinematics left out, as in the thesis

  /// Encoder counts per wheel revolution.
  double counts_per_wheel_rev() const {
    return encoder_on_motor_shaft ? encoder_pulses_per_rev * gear_ratio : encoder_pulses_per_rev;
  }
  /// Wheel angle per encoder count [rad].
  double rad_per_count() const { return 2.0 * kPi / counts_per_wheel_rev(); }
  /// No-load wheel speed at full duty [rad/s]: the steady-state gain duty -> wheel speed.
  double motor_gain_rad_s() const { return no_load_speed_rpm * 2.0 * kPi / 60.0; }
  /// Stall torque at the wheel [N m] from the linear torque-speed line through the nominal point.
  double stall_torque_nm() const {
    return nominal_torque_nm / (1.0 - nominal_speed_rpm / no_load_speed_rpm);
  }
  /// Mechanical time constant [s] of one wheel: J / b, with J = half the robot mass reflected to
  /// the wheel (m/2 r^2) plus the rotor reflected through the gear (N^2 J_rotor), and
  /// b = stall torque / no-load speed (the slope of the torque-speed line).
  double motor_time_constant_s() const {
    const double j = 0.5 * mass_kg * wheel_radius_m * wheel_radius_m +
                     gear_ratio * gear_ratio * rotor_inertia_kgm2;
    return j / (stall_torque_nm() / motor_gain_rad_s());
  }
};

/// Timing of the tasks [thesis]: speed loops and odometry every 50 ms, tracking every 200 ms.
struct TaskPeriods {
  double base_s = 0.050;      // [s] odometry, PI speed loops, EKF bank
  int tracking_divider = 4;   // outer sliding-mode loop every 4 base periods = 200 ms
};

}  // namespace robot
