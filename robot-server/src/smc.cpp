#include "robot/smc.hpp"

#include <algorithm>
#include <cmath>

#include "robot/mat.hpp"

namespace robot {

namespace {
double sat(double x) { return std::clamp(x, -1.0, 1.0); }
double sgn(double x) { return x >= 0 ? 1.0 : -1.0; }
}  // namespace

SmcOutput SlidingModeTracker::update(const RefState& r, const double pa[3]) {
  SmcOutput o;
  const double dx = r.x - pa[0], dy = r.y - pa[1];
  const double c = std::cos(pa[2]), s = std::sin(pa[2]);
  const double xe = c * dx + s * dy;
  const double ye = -s * dx + c * dy;
  const double the = wrap_angle(r.yaw - pa[2]);
  const double xe_d = w_ * ye - v_ + r.v * std::cos(the);
  const double ye_d = -w_ * xe + r.v * std::sin(the);
  const double the_d = r.w - w_;
  const double sy = sgn(ye);
  const double k0 = p_.k0_ratio * std::fabs(r.v);
  const double s1 = xe_d + p_.k1 * xe;
  const double s2 = ye_d + p_.k2 * ye + k0 * sy * the;

  const double v_dot = p_.q1 * sat(s1 / p_.phi1) + p_.p1 * s1 + p_.k1 * xe_d + w_ * ye_d +
                       r.dv * std::cos(the) - r.v * the_d * std::sin(the);
  const double den = std::max(r.v * std::cos(the) + k0 * sy, p_.min_den);
  double w = (p_.q2 * sat(s2 / p_.phi2) + p_.p2 * s2 + p_.k2 * ye_d + r.dv * std::sin(the) +
              r.v * r.w * std::cos(the) + k0 * sy * r.w - w_ * xe_d) /
             den;
  double v = v_ + p_.ts_s * v_dot;
  v = std::clamp(v, -p_.v_max, p_.v_max);
  w = std::clamp(w, -p_.w_max, p_.w_max);
  v_ = v;
  w_ = w;
  o.v = v, o.w = w, o.xe = xe, o.ye = ye, o.the = the, o.s1 = s1, o.s2 = s2;
  return o;
}

}  // namespace robot
