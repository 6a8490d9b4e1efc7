// Discrete PI speed controller for one wheel, with output saturation and back-calculation
// anti-windup (Astrom & Hagglund, "Advanced PID Control", 2006, sec. 3.5; tracking time
// constant Tt = Ti).  Runs at the base period (50 ms).
#pragma once

namespace robot {

struct PiParams {
  double kp = 0.05;      // [duty per rad/s]
  double ki = 0.35;      // [duty per rad]  (= kp / Ti)
  double ts_s = 0.05;    // [s]
  double u_min = -1.0;   // [duty]
  double u_max = 1.0;    // [duty]

  /// Gains that cancel the motor pole: plant K/(tau s + 1) [rad/s per duty], closed loop
  /// becomes first order with time constant tau_cl (before sampling delay).
  static PiParams pole_cancelling(double k_rad_s, double tau_s, double tau_cl_s, double ts_s);
};

class PiController {
 public:
  explicit PiController(const PiParams& p) : p_(p) {}
  /// One step: reference and measured wheel speed [rad/s] -> saturated duty.
  double update(double ref, double meas);
  void reset() { integ_ = 0.0; last_u_ = 0.0; }
  bool saturated() const { return saturated_; }
  double integral() const { return integ_; }
  const PiParams& params() const { return p_; }

 private:
  PiParams p_;
  double integ_ = 0.0;   // [duty] integral state
  double last_u_ = 0.0;  // [duty]
  bool saturated_ = false;
};

}  // namespace robot
