#include "robot/pi_controller.hpp"

#include <algorithm>

namespace robot {

PiParams PiParams::pole_cancelling(double k, double tau, double tau_cl, double ts) {
  PiParams p;
  p.kp = tau / (k * tau_cl);
  p.ki = p.kp / tau;
  p.ts_s = ts;
  return p;
}

double PiController::update(double ref, double meas) {
  const double e = ref - meas;
  const double v = p_.kp * e + integ_;
  const double u = std::clamp(v, p_.u_min, p_.u_max);
  saturated_ = (u != v);
  // Back-calculation: the integrator is pulled towards the saturated output with Tt = Ti.
  const double ti = p_.ki > 0 ? p_.kp / p_.ki : 1.0;
  integ_ += p_.ts_s * (p_.ki * e + (u - v) / ti);
  last_u_ = u;
  return u;
}

}  // namespace robot
