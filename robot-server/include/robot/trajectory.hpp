// Reference trajectories for the axle midpoint A: a path of line and arc segments (built
// directly or from waypoints with filleted corners), timed by a trapezoidal speed profile.
// Built once before the loop; sample() does not allocate.
#pragma once
#include <stdexcept>
#include <string>
#include <vector>

namespace robot {

struct PathSegment {
  double x0 = 0, y0 = 0, yaw0 = 0;  // [m, m, rad] start pose
  double length_m = 0;              // [m] > 0
  double curvature = 0;             // [1/m] 0 = line, > 0 CCW arc
  double s0 = 0;                    // [m] arc length at the segment start
};

struct RefState {
  double x = 0, y = 0, yaw = 0;   // [m, m, rad] reference pose of A
  double v = 0, w = 0;            // [m/s], [rad/s]
  double dv = 0, dw = 0;          // [m/s^2], [rad/s^2]
  double s = 0;                   // [m] arc length reached
  bool done = false;              // profile finished (v = 0 at the end)
};

class Path {
 public:
  Path(double x0, double y0, double yaw0);
  Path& line(double length_m);
  /// Arc of `radius_m` > 0 turning by `angle_rad` (positive CCW / left).
  Path& arc(double radius_m, double angle_rad);
  /// Polyline through waypoints (metres, >= 2 points) with arcs of `corner_radius_m` at the
  /// interior corners.  Throws std::invalid_argument naming the waypoint and the rule broken.
  static Path from_waypoints(const std::vector<std::pair<double, double>>& pts,
                             double corner_radius_m);
  double length() const { return length_; }
  const std::vector<PathSegment>& segments() const { return seg_; }
  /// Pose and curvature at arc length s (clamped to [0, length]).
  void at(double s, double& x, double& y, double& yaw, double& curvature) const;

 private:
  void end_pose(double& x, double& y, double& yaw) const;
  std::vector<PathSegment> seg_;
  double x0_, y0_, yaw0_;
  double length_ = 0;
};

struct SpeedProfile {
  double v_max_mps = 0.08;   // [m/s] thesis hallway speed 80 mm/s
  double a_max_mps2 = 0.05;  // [m/s^2]
};

class Trajectory {
 public:
  Trajectory(Path path, SpeedProfile prof, double start_time_s = 0.0);
  /// Reference at time t [s] (before the start: the start pose at rest).
  RefState sample(double t_s) const;
  double duration() const { return t_total_; }
  const Path& path() const { return path_; }
  double start_time() const { return t0_; }
  /// Moves the whole profile in time (the server starts a run at the loop's current time).
  void set_start_time(double t0_s) { t0_ = t0_s; }

 private:
  Path path_;
  SpeedProfile prof_;
  double t0_;
  double t_acc_ = 0, t_flat_ = 0, t_total_ = 0, v_peak_ = 0;  // [s], [m/s]
};

/// The thesis hallway (5.2.2): cap-shaped corridor, two lateral branches of 14.8 m, 26.6 m
/// between them, 2.7 m wide.  The robot drove half of it: up the left branch (14.8 m) and
/// along half the crossing corridor (13.3 m), turning right at the corner on an arc of
/// `corner_radius_m` (default 1.0 m, inside the 1.35 m half-width), along the centreline.
Path hallway_path(double corner_radius_m = 1.0);

}  // namespace robot
