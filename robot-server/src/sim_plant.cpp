#include "robot/sim_plant.hpp"

#include <algorithm>
#include <cmath>

#include "robot/mat.hpp"

namespace robot {

const char* fault_type_name(FaultType t) {
  switch (t) {
    case FaultType::kNone: return "none";
    case FaultType::kRadiusLoss: return "radius_loss";
    case FaultType::kMotorFailure: return "motor_failure";
    case FaultType::kEncoderStuck: return "encoder_stuck";
    case FaultType::kBumperContact: return "bumper";
  }
  return "?";
}

SimPlant::SimPlant(const SimParams& p) : p_(p), rng_(p.seed) {
  for (int i = 0; i < 3; ++i) pose_[i] = p_.initial_pose[i];
  next_fix_s_ = p_.pose_fix_period_s;
}

bool SimPlant::configure(std::string& msg) {
  if (!(p_.substep_s > 0.0 && p_.substep_s <= 0.01)) {
    msg = "SimParams.substep_s must be in (0, 0.01] s";
    return false;
  }
  if (!(p_.robot.wheel_radius_m > 0 && p_.robot.wheelbase_m > 0)) {
    msg = "SimParams.robot: wheel_radius_m and wheelbase_m must be > 0";
    return false;
  }
  msg = "sim plant ready";
  return true;
}

bool SimPlant::fault_active(FaultType type, int wheel) const {
  for (const SimFault& f : p_.faults)
    if (f.type == type && f.wheel == wheel && t_ >= f.start_s) return true;
  return false;
}

double SimPlant::fault_factor(FaultType type, int wheel) const {
  double k = 1.0;
  for (const SimFault& f : p_.faults)
    if (f.type == type && f.wheel == wheel && t_ >= f.start_s) k *= (1.0 - f.magnitude);
  return k;
}

double SimPlant::true_radius(int w) const {
  return p_.robot.wheel_radius_m * (1.0 + p_.radius_error[w]) *
         fault_factor(FaultType::kRadiusLoss, w);
}

void SimPlant::step(double dt) {
  const RobotParams& r = p_.robot;
  const double tau = r.motor_time_constant_s();
  const double a = std::exp(-dt / tau);  // exact ZOH of the first-order motor
  for (int w = 0; w < 2; ++w) {
    const double duty = std::clamp(duty_[w], -1.0, 1.0);  // H-bridge saturation
    const double gain = r.motor_gain_rad_s() * (1.0 + p_.motor_gain_error[w]) *
                        fault_factor(FaultType::kMotorFailure, w);
    const double w_old = omega_[w];
    omega_[w] = a * w_old + (1.0 - a) * gain * duty;
    wheel_angle_[w] += 0.5 * (w_old + omega_[w]) * dt;
  }
  // Ground speeds of the two wheels (slip removes a fraction of the travel).
  double vw[2];
  for (int w = 0; w < 2; ++w) {
    const double s = p_.slip[w] + (p_.slip_noise_std > 0 ? p_.slip_noise_std * normal_(rng_) : 0);
    vw[w] = true_radius(w) * omega_[w] * (1.0 - s);
  }
  const double b = r.wheelbase_m * (1.0 + p_.wheelbase_error);
  const double v = 0.5 * (vw[0] + vw[1]);
  const double om = (vw[1] - vw[0]) / b;
  const double d = r.offset_d_m;
  // Midpoint integration of the point-P kinematics: P = A + D (cos th, sin th).
  const double th_mid = pose_[2] + 0.5 * om * dt;
  pose_[0] += dt * (v * std::cos(th_mid) - d * om * std::sin(th_mid));
  pose_[1] += dt * (v * std::sin(th_mid) + d * om * std::cos(th_mid));
  pose_[2] = wrap_angle(pose_[2] + om * dt);
}

bool SimPlant::read(double time_s, double /*period_s*/, HwState& s) {
  while (t_ + 1e-12 < time_s) {
    const double dt = std::min(p_.substep_s, time_s - t_);
    step(dt);
    t_ += dt;
  }
  t_ = std::max(t_, time_s);  // no drift from summing substeps
  const double cpr = p_.robot.counts_per_wheel_rev();
  for (int w = 0; w < 2; ++w) {
    const double counts = wheel_angle_[w] / (2.0 * kPi) * cpr;
    if (fault_active(FaultType::kEncoderStuck, w)) {
      if (!frozen_[w]) {
        frozen_[w] = true;
        frozen_counts_[w] = counts;
      }
      s.encoder_counts[w] = static_cast<std::int64_t>(std::floor(frozen_counts_[w]));
      continue;
    }
    const double noise =
        p_.encoder_noise_std_counts > 0 ? p_.encoder_noise_std_counts * normal_(rng_) : 0.0;
    s.encoder_counts[w] = static_cast<std::int64_t>(std::floor(counts + noise));
  }
  for (int w = 0; w < 2; ++w) s.bumper[w] = fault_active(FaultType::kBumperContact, w);
  s.pose_fix_valid = false;
  if (p_.pose_fix_period_s > 0 && t_ + 1e-9 >= next_fix_s_) {
    s.pose_fix_valid = true;
    s.pose_fix[0] = pose_[0] + p_.pose_fix_std_xy_m * normal_(rng_);
    s.pose_fix[1] = pose_[1] + p_.pose_fix_std_xy_m * normal_(rng_);
    s.pose_fix[2] = wrap_angle(pose_[2] + p_.pose_fix_std_yaw_rad * normal_(rng_));
    next_fix_s_ += p_.pose_fix_period_s;
  }
  s.stamp_s = t_;
  return true;
}

bool SimPlant::write(double /*time_s*/, double /*period_s*/, const HwCommand& cmd) {
  for (int w = 0; w < 2; ++w) duty_[w] = cmd.brake ? 0.0 : cmd.motor_duty[w];
  return true;
}

bool SimPlant::inject_fault(const SimFault& f) {
  for (SimFault& slot : p_.faults) {
    if (slot.type == FaultType::kNone) {
      slot = f;
      return true;
    }
  }
  return false;
}

void SimPlant::clear_faults() {
  for (SimFault& slot : p_.faults) slot = SimFault{};
  frozen_[0] = frozen_[1] = false;
}

}  // namespace robot
