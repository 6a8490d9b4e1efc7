#include "robot/trajectory.hpp"

#include <algorithm>
#include <cmath>
#include <utility>

#include "robot/mat.hpp"
#include "robot/params.hpp"

namespace robot {

Path::Path(double x0, double y0, double yaw0) : x0_(x0), y0_(y0), yaw0_(yaw0) {}

void Path::end_pose(double& x, double& y, double& yaw) const {
  if (seg_.empty()) {
    x = x0_, y = y0_, yaw = yaw0_;
    return;
  }
  double k;
  at(length_, x, y, yaw, k);
}

Path& Path::line(double length_m) {
  if (!(length_m > 0)) throw std::invalid_argument("Path::line: length_m must be > 0");
  PathSegment s;
  end_pose(s.x0, s.y0, s.yaw0);
  s.length_m = length_m;
  s.curvature = 0;
  s.s0 = length_;
  seg_.push_back(s);
  length_ += length_m;
  return *this;
}

Path& Path::arc(double radius_m, double angle_rad) {
  if (!(radius_m > 0)) throw std::invalid_argument("Path::arc: radius_m must be > 0");
  if (angle_rad == 0) throw std::invalid_argument("Path::arc: angle_rad must be non-zero");
  PathSegment s;
  end_pose(s.x0, s.y0, s.yaw0);
  s.length_m = radius_m * std::fabs(angle_rad);
  s.curvature = (angle_rad > 0 ? 1.0 : -1.0) / radius_m;
  s.s0 = length_;
  seg_.push_back(s);
  length_ += s.length_m;
  return *this;
}

void Path::at(double s, double& x, double& y, double& yaw, double& k) const {
  if (seg_.empty()) {
    x = x0_, y = y0_, yaw = yaw0_, k = 0;
    return;
  }
  if (s < 0) s = 0;
  if (s > length_) s = length_;
  // Segments are few (tens): a linear scan keeps this allocation-free and simple.
  std::size_t i = 0;
  while (i + 1 < seg_.size() && s > seg_[i].s0 + seg_[i].length_m) ++i;
  const PathSegment& g = seg_[i];
  const double u = s - g.s0;
  k = g.curvature;
  if (g.curvature == 0) {
    x = g.x0 + u * std::cos(g.yaw0);
    y = g.y0 + u * std::sin(g.yaw0);
    yaw = g.yaw0;
  } else {
    const double r = 1.0 / g.curvature;  // signed radius
    const double a = u * g.curvature;
    x = g.x0 + r * (std::sin(g.yaw0 + a) - std::sin(g.yaw0));
    y = g.y0 - r * (std::cos(g.yaw0 + a) - std::cos(g.yaw0));
    yaw = wrap_angle(g.yaw0 + a);
  }
}

Path Path::from_waypoints(const std::vector<std::pair<double, double>>& pts, double rc) {
  if (pts.size() < 2)
    throw std::invalid_argument("Path::from_waypoints: need at least 2 waypoints, got " +
                                std::to_string(pts.size()));
  if (!(rc > 0)) throw std::invalid_argument("Path::from_waypoints: corner_radius_m must be > 0");
  const std::size_t n = pts.size();
  std::vector<double> len(n - 1), dir(n - 1);
  for (std::size_t i = 0; i + 1 < n; ++i) {
    const double dx = pts[i + 1].first - pts[i].first, dy = pts[i + 1].second - pts[i].second;
    len[i] = std::hypot(dx, dy);
    if (len[i] < 1e-9)
      throw std::invalid_argument("Path::from_waypoints: waypoint " + std::to_string(i + 1) +
                                  " repeats waypoint " + std::to_string(i));
    dir[i] = std::atan2(dy, dx);
  }
  // Tangent length of the fillet at interior corner i (between legs i-1 and i).
  std::vector<double> turn(n, 0.0), tan_len(n, 0.0);
  for (std::size_t i = 1; i + 1 < n; ++i) {
    turn[i] = wrap_angle(dir[i] - dir[i - 1]);
    if (std::fabs(std::fabs(turn[i]) - kPi) < 1e-6)
      throw std::invalid_argument("Path::from_waypoints: waypoint " + std::to_string(i) +
                                  " reverses the direction (180 deg turn)");
    tan_len[i] = rc * std::tan(0.5 * std::fabs(turn[i]));
  }
  Path p(pts[0].first, pts[0].second, dir[0]);
  for (std::size_t i = 0; i + 1 < n; ++i) {
    const double straight = len[i] - tan_len[i] - tan_len[i + 1];
    if (straight < -1e-9)
      throw std::invalid_argument("Path::from_waypoints: leg " + std::to_string(i) + "->" +
                                  std::to_string(i + 1) + " is too short for corner radius " +
                                  std::to_string(rc) + " m");
    if (straight > 1e-9) p.line(straight);
    if (i + 2 < n && std::fabs(turn[i + 1]) > 1e-9) p.arc(rc, turn[i + 1]);
  }
  return p;
}

Trajectory::Trajectory(Path path, SpeedProfile prof, double t0)
    : path_(std::move(path)), prof_(prof), t0_(t0) {
  if (!(prof_.v_max_mps > 0 && prof_.a_max_mps2 > 0))
    throw std::invalid_argument("SpeedProfile: v_max_mps and a_max_mps2 must be > 0");
  const double L = path_.length();
  // Trapezoid, or triangle when the path is too short to reach v_max.
  v_peak_ = std::min(prof_.v_max_mps, std::sqrt(L * prof_.a_max_mps2));
  t_acc_ = v_peak_ / prof_.a_max_mps2;
  const double d_acc = 0.5 * v_peak_ * t_acc_;
  t_flat_ = (L - 2 * d_acc) / v_peak_;
  if (t_flat_ < 0) t_flat_ = 0;
  t_total_ = 2 * t_acc_ + t_flat_;
}

RefState Trajectory::sample(double t_abs) const {
  RefState r;
  const double t = t_abs - t0_;
  const double a = prof_.a_max_mps2;
  double s, v, dv;
  if (t <= 0) {
    s = 0, v = 0, dv = 0;
  } else if (t < t_acc_) {
    s = 0.5 * a * t * t, v = a * t, dv = a;
  } else if (t < t_acc_ + t_flat_) {
    s = 0.5 * v_peak_ * t_acc_ + v_peak_ * (t - t_acc_), v = v_peak_, dv = 0;
  } else if (t < t_total_) {
    const double td = t_total_ - t;
    s = path_.length() - 0.5 * a * td * td, v = a * td, dv = -a;
  } else {
    s = path_.length(), v = 0, dv = 0;
    r.done = true;
  }
  double k;
  path_.at(s, r.x, r.y, r.yaw, k);
  r.s = s;
  r.v = v;
  r.dv = dv;
  r.w = k * v;
  r.dw = k * dv;
  return r;
}

Path hallway_path(double rc) {
  const double branch = 14.8, half_cross = 26.6 / 2.0;
  Path p(0.0, 0.0, 0.0);
  p.line(branch - rc).arc(rc, -kPi / 2).line(half_cross - rc);
  return p;
}

}  // namespace robot
