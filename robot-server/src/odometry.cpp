#include "robot/odometry.hpp"

#include <cmath>

#include "robot/mat.hpp"

namespace robot {

void Odometry::reset(double x_m, double y_m, double yaw_rad) {
  pose_[0] = x_m;
  pose_[1] = y_m;
  pose_[2] = wrap_angle(yaw_rad);
  have_counts_ = false;
  v_ = w_ = 0;
}

void Odometry::update_counts(std::int64_t left, std::int64_t right) {
  if (!have_counts_) {
    last_counts_[0] = left;
    last_counts_[1] = right;
    have_counts_ = true;
    return;
  }
  const double dl = static_cast<double>(left - last_counts_[0]) * p_.rad_per_count;
  const double dr = static_cast<double>(right - last_counts_[1]) * p_.rad_per_count;
  last_counts_[0] = left;
  last_counts_[1] = right;
  update_angles(dl, dr);
}

void Odometry::update_angles(double dphi_l, double dphi_r) {
  const double ds = 0.5 * (p_.radius_m[1] * dphi_r + p_.radius_m[0] * dphi_l);  // [m] of A
  const double dth = (p_.radius_m[1] * dphi_r - p_.radius_m[0] * dphi_l) / p_.wheelbase_m;
  const double th = pose_[2];
  const double d = p_.offset_d_m;
  if (p_.method == Discretisation::kEuler) {
    pose_[0] += ds * std::cos(th) - d * dth * std::sin(th);
    pose_[1] += ds * std::sin(th) + d * dth * std::cos(th);
  } else {
    // Chord of the arc travelled by A: length ds * sinc(dth/2), direction th + dth/2.
    const double h = 0.5 * dth;
    const double sinc = std::fabs(h) < 1e-9 ? 1.0 - h * h / 6.0 : std::sin(h) / h;
    pose_[0] += ds * sinc * std::cos(th + h) + d * (std::cos(th + dth) - std::cos(th));
    pose_[1] += ds * sinc * std::sin(th + h) + d * (std::sin(th + dth) - std::sin(th));
  }
  pose_[2] = wrap_angle(th + dth);
  v_ = ds / ts_;
  w_ = dth / ts_;
}

void Odometry::axle_pose(double out[3]) const {
  out[0] = pose_[0] - p_.offset_d_m * std::cos(pose_[2]);
  out[1] = pose_[1] - p_.offset_d_m * std::sin(pose_[2]);
  out[2] = pose_[2];
}

}  // namespace robot
