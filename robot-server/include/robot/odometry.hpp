// Odometry of the reference point P, which sits a distance D ahead of the wheel axle midpoint A
// (the thesis' rotation-centre offset).  Continuous model, with wheel rates wl, wr [rad/s]:
//   v = (rr*wr + rl*wl)/2,  w = (rr*wr - rl*wl)/b
//   xP' = v cos th - D w sin th,   yP' = v sin th + D w cos th,   th' = w
// discretised with the sampling period Ts.
#pragma once
#include <cstdint>

namespace robot {

enum class Discretisation {
  kEuler,  // the thesis' first-order form: x += Ts*(v cos th - D w sin th), ...
  kExact,  // exact for constant wheel rates over Ts (A moves on an arc; P = A + D*heading)
};

struct OdometryParams {
  double radius_m[2] = {0.08, 0.08};  // [m] left, right wheel radius used by the model
  double wheelbase_m = 0.40;          // [m]
  double offset_d_m = 0.05;           // [m] D
  double rad_per_count = 0.0;         // [rad/count] wheel angle per encoder count
  Discretisation method = Discretisation::kExact;
};

class Odometry {
 public:
  explicit Odometry(const OdometryParams& p) : p_(p) {}

  /// Sets the pose of P and forgets the previous encoder reading.
  void reset(double x_m, double y_m, double yaw_rad);
  /// One step from cumulative encoder counts (the first call only latches the counts).
  void update_counts(std::int64_t left, std::int64_t right);
  /// One step from wheel angle increments [rad] over the period.
  void update_angles(double dphi_left_rad, double dphi_right_rad);

  double x() const { return pose_[0]; }    // [m]
  double y() const { return pose_[1]; }    // [m]
  double yaw() const { return pose_[2]; }  // [rad], wrapped to (-pi, pi]
  const double* pose() const { return pose_; }
  /// Pose of the axle midpoint A = P - D*(cos th, sin th): the unicycle point the tracker steers.
  void axle_pose(double out[3]) const;
  double last_v() const { return v_; }  // [m/s] over the last period (needs period_s set)
  double last_w() const { return w_; }  // [rad/s]
  void set_period(double ts_s) { ts_ = ts_s; }
  void set_radius(int wheel, double r_m) { p_.radius_m[wheel] = r_m; }
  const OdometryParams& params() const { return p_; }

 private:
  OdometryParams p_;
  double pose_[3] = {0, 0, 0};  // [m, m, rad] of P
  double ts_ = 0.05;            // [s] only used to report v, w
  double v_ = 0, w_ = 0;        // [m/s], [rad/s]
  std::int64_t last_counts_[2] = {0, 0};
  bool have_counts_ = false;
};

}  // namespace robot
