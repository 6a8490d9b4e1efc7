// Outer trajectory-tracking loop (every 200 ms): the kinematic sliding-mode law of
//   J.-M. Yang and J.-H. Kim, "Sliding mode control for trajectory tracking of nonholonomic
//   wheeled mobile robots", IEEE Trans. Robotics and Automation 15(3):578-587, 1999,
// as used for differential-drive robots by R. Solea, A. Filipescu, U. Nunes, "Sliding-mode
// control for trajectory-tracking of a wheeled mobile robot in presence of uncertainties",
// Asian Control Conference 2009.
//
// Errors in the robot frame (Kanayama):  xe, ye, the = th_r - th, with
//   xe' = w ye - v + vr cos the,   ye' = -w xe + vr sin the,   the' = wr - w.
// Sliding surfaces:  s1 = xe' + k1 xe,   s2 = ye' + k2 ye + k0 sgn(ye) the.
// Reaching law s' = -Q sat(s/phi) - P s; the boundary layer phi replaces sgn(s) against
// chattering.  Solving s1' for v' and s2' for w gives
//   v' = Q1 sat(s1/phi1) + P1 s1 + k1 xe' + w ye' + vr' cos the - vr the' sin the
//   w  = (Q2 sat(s2/phi2) + P2 s2 + k2 ye' + vr' sin the + vr wr cos the + k0 sgn(ye) wr
//         - w_prev xe') / (vr cos the + k0 sgn(ye))
// (the w' xe and w' ye terms are dropped: w is held over the 200 ms period), v integrated
// over the period.
// On s2 = 0 (xe = 0, small the) ye' (1 + k0 sgn(ye) / vr) = -k2 ye, so ye decays on both
// sides only if 0 < k0 < vr; we therefore schedule k0 = k0_ratio * |vr| with k0_ratio in
// (0, 1), which also keeps the denominator in [(1 - k0_ratio) vr, (1 + k0_ratio) vr] for small
// heading errors; at standstill the denominator is held at min_den.
#pragma once

#include "robot/trajectory.hpp"

namespace robot {

struct SmcParams {
  double k1 = 1.0, k2 = 1.0;             // [1/s]
  double k0_ratio = 0.5;                 // [1] k0 = k0_ratio * |vr|
  double p1 = 1.0, p2 = 1.0;             // [1/s]
  double q1 = 0.05, q2 = 0.05;           // [m/s^2], [m/s^2]
  double phi1 = 0.02, phi2 = 0.02;       // [m/s] boundary-layer widths
  double ts_s = 0.2;                     // [s]
  double v_max = 0.5;                    // [m/s] command limits
  double w_max = 1.0;                    // [rad/s]
  double min_den = 0.02;                 // [m/s] lower bound of vr cos the + k0 sgn ye
};

struct SmcOutput {
  double v = 0, w = 0;       // [m/s], [rad/s] commands for the axle midpoint
  double xe = 0, ye = 0, the = 0;  // [m, m, rad] errors in the robot frame
  double s1 = 0, s2 = 0;
};

class SlidingModeTracker {
 public:
  explicit SlidingModeTracker(const SmcParams& p) : p_(p) {}
  /// One step with the reference and the measured pose of A ([x, y, yaw]).
  SmcOutput update(const RefState& ref, const double pose_a[3]);
  void reset() { v_ = w_ = 0; }
  const SmcParams& params() const { return p_; }

 private:
  SmcParams p_;
  double v_ = 0, w_ = 0;  // [m/s], [rad/s] last commands
};

/// Inverse kinematics of the differential drive: (v, w) of A -> wheel rates [rad/s].
inline void inverse_kinematics(double v, double w, double r_left, double r_right,
                               double wheelbase, double& wl, double& wr) {
  wl = (v - 0.5 * wheelbase * w) / r_left;
  wr = (v + 0.5 * wheelbase * w) / r_right;
}

}  // namespace robot
