#include "robot/controller.hpp"

#include <cmath>

namespace robot {

const char* mode_name(Mode m) {
  switch (m) {
    case Mode::kIdle: return "idle";
    case Mode::kTracking: return "tracking";
    case Mode::kDone: return "done";
    case Mode::kBumperStop: return "bumper_stop";
    case Mode::kSafeStop: return "safe_stop";
    case Mode::kEmergencyStop: return "emergency_stop";
  }
  return "?";
}

ControllerConfig ControllerConfig::thesis_defaults() {
  ControllerConfig c;
  c.pi.kp = 0;  // derive
  c.ekf.ts_s = 0;
  return c;
}

namespace {
OdometryParams odom_params(const ControllerConfig& c) {
  OdometryParams p;
  p.radius_m[0] = p.radius_m[1] = c.robot.wheel_radius_m;
  p.wheelbase_m = c.robot.wheelbase_m;
  p.offset_d_m = c.robot.offset_d_m;
  p.rad_per_count = c.robot.rad_per_count();
  p.method = Discretisation::kExact;
  return p;
}
PiParams pi_params(const ControllerConfig& c) {
  if (c.pi.kp > 0) return c.pi;
  PiParams p = PiParams::pole_cancelling(c.robot.motor_gain_rad_s(),
                                         c.robot.motor_time_constant_s(), c.pi_tau_cl_s,
                                         c.periods.base_s);
  return p;
}
ControllerConfig resolved(ControllerConfig c) {
  c.pi = pi_params(c);
  if (c.ekf.ts_s <= 0) {
    const EkfModel noise = c.ekf;
    c.ekf = EkfModel::from_robot(c.robot, c.periods.base_s);
    c.ekf.q_xy_m = noise.q_xy_m, c.ekf.q_yaw_rad = noise.q_yaw_rad;
    c.ekf.q_rate_rad_s = noise.q_rate_rad_s, c.ekf.r_rate_rad_s = noise.r_rate_rad_s;
    c.ekf.r_fix_xy_m = noise.r_fix_xy_m, c.ekf.r_fix_yaw_rad = noise.r_fix_yaw_rad;
    c.ekf.p_floor = noise.p_floor;
    c.ekf.prior_fault = noise.prior_fault;
  }
  c.smc.ts_s = c.periods.base_s * c.periods.tracking_divider;
  c.detector.ts_s = c.periods.base_s;
  return c;
}
}  // namespace

RobotController::RobotController(const ControllerConfig& c)
    : cfg_(resolved(c)),
      odom_(odom_params(cfg_)),
      pi_{PiController(cfg_.pi), PiController(cfg_.pi)},
      smc_(cfg_.smc),
      detector_(cfg_.detector) {
  odom_.set_period(cfg_.periods.base_s);
  odom_.reset(cfg_.initial_pose[0], cfg_.initial_pose[1], cfg_.initial_pose[2]);
  radius_[0] = radius_[1] = cfg_.robot.wheel_radius_m;
  const auto hyps = EkfBank::default_hypotheses(cfg_.radius_loss_hypothesis);
  bank_.init(cfg_.ekf, hyps.data(), hyps.size(), cfg_.initial_pose);
}

void RobotController::set_trajectory(const Trajectory* traj) {
  traj_ = traj;
  smc_.reset();
  if (mode_ == Mode::kIdle || mode_ == Mode::kDone) mode_ = traj ? Mode::kTracking : Mode::kIdle;
}

void RobotController::clear_bumper_stop() {
  if (mode_ == Mode::kBumperStop) {
    mode_ = traj_ ? Mode::kTracking : Mode::kIdle;
    pi_[0].reset();
    pi_[1].reset();
    smc_.reset();
  }
}

void RobotController::abort_trajectory() {
  traj_ = nullptr;
  if (mode_ == Mode::kTracking || mode_ == Mode::kDone) mode_ = Mode::kIdle;
  smc_.reset();
  smc_out_ = SmcOutput{};
}

void RobotController::emergency_stop() { mode_ = Mode::kEmergencyStop; }

void RobotController::clear_stop() {
  if (mode_ == Mode::kEmergencyStop || mode_ == Mode::kBumperStop || mode_ == Mode::kSafeStop) {
    traj_ = nullptr;
    mode_ = Mode::kIdle;
    pi_[0].reset();
    pi_[1].reset();
    smc_.reset();
  }
}

void RobotController::set_pi_gains(double kp, double ki) {
  cfg_.pi.kp = kp;
  cfg_.pi.ki = ki;
  pi_[0] = PiController(cfg_.pi);
  pi_[1] = PiController(cfg_.pi);
}

void RobotController::set_smc_params(const SmcParams& p) {
  const double ts = cfg_.smc.ts_s;
  cfg_.smc = p;
  cfg_.smc.ts_s = ts;
  smc_ = SlidingModeTracker(cfg_.smc);
}

void RobotController::reconfigure(std::size_t hyp) {
  const Hypothesis& h = bank_.filter(hyp).hypothesis();
  if (n_events_ >= kMaxEvents) return;
  FaultEvent& e = events_[n_events_++];
  e.t_detect_s = detector_.detected() ? detector_.detection_time() : t_;
  e.t_isolate_s = t_;
  e.kind = h.kind;
  e.wheel = h.wheel;
  if (!cfg_.reconfigure) {
    e.action = "none (reporting only)";
    return;
  }
  if (h.kind == HypothesisKind::kRadiusLoss) {
    // Corrected radius in odometry and inverse kinematics; the pose jumps to the isolated
    // filter's estimate (it has tracked the faulty geometry since the onset).
    const HypothesisEkf& f = bank_.filter(hyp);
    radius_[0] = f.radius(0);
    radius_[1] = f.radius(1);
    odom_.set_radius(0, radius_[0]);
    odom_.set_radius(1, radius_[1]);
    const StateVec& x = f.x();
    // Keep the latched encoder counts: reset() would drop one period of travel.
    Odometry fresh(odom_.params());
    fresh.set_period(cfg_.periods.base_s);
    fresh.reset(x(0, 0), x(1, 0), x(2, 0));
    fresh.update_counts(last_counts_[0], last_counts_[1]);
    odom_ = fresh;
    bank_.rebase(radius_, hyp);
    e.action = "corrected radius";
  } else {
    mode_ = Mode::kSafeStop;
    e.action = "safe stop";
  }
  detector_.reset();
}

void RobotController::step(const HwState& s, HwCommand& cmd) {
  const double ts = cfg_.periods.base_s;
  // 1. Wheel rates from the encoder increments over the period that just ended.
  double dphi[2] = {0, 0};
  if (have_counts_) {
    for (int w = 0; w < 2; ++w) {
      dphi[w] = static_cast<double>(s.encoder_counts[w] - last_counts_[w]) *
                cfg_.robot.rad_per_count();
      wheel_meas_[w] = dphi[w] / ts;
    }
  }
  last_counts_[0] = s.encoder_counts[0];
  last_counts_[1] = s.encoder_counts[1];
  // 2. Odometry (feedback of the tracking loop).
  odom_.update_counts(s.encoder_counts[0], s.encoder_counts[1]);
  // 3. Monitoring: the bank sees the duties that acted over the period.
  if (cfg_.monitoring && have_counts_) {
    const BankOutput& out = bank_.step(last_duty_, wheel_meas_, s.pose_fix_valid ? s.pose_fix : nullptr);
    const std::size_t iso = detector_.update(out, t_);
    if (iso > 0 && mode_ != Mode::kSafeStop) reconfigure(iso);
  }
  have_counts_ = true;
  // 4. Bumpers stop the robot (latched).
  if (s.bumper[0] || s.bumper[1]) mode_ = Mode::kBumperStop;
  // 5. Outer loop every `tracking_divider` periods.
  if (mode_ == Mode::kTracking && traj_ && tick_ % cfg_.periods.tracking_divider == 0) {
    ref_ = traj_->sample(t_);
    double pa[3];
    odom_.axle_pose(pa);
    smc_out_ = smc_.update(ref_, pa);
    if (ref_.done) {
      mode_ = Mode::kDone;
      smc_out_.v = smc_out_.w = 0;
    }
    inverse_kinematics(smc_out_.v, smc_out_.w, radius_[0], radius_[1], cfg_.robot.wheelbase_m,
                       wheel_ref_[0], wheel_ref_[1]);
  }
  if (mode_ != Mode::kTracking) wheel_ref_[0] = wheel_ref_[1] = 0;
  // 6. Inner PI loops, or motors off in the stop modes.
  cmd.brake = (mode_ == Mode::kBumperStop || mode_ == Mode::kSafeStop ||
               mode_ == Mode::kEmergencyStop);
  for (int w = 0; w < 2; ++w) {
    if (cmd.brake) {
      pi_[w].reset();
      cmd.motor_duty[w] = 0;
    } else {
      cmd.motor_duty[w] = pi_[w].update(wheel_ref_[w], wheel_meas_[w]);
    }
    last_duty_[w] = cmd.motor_duty[w];
  }
  ++tick_;
  t_ = static_cast<double>(tick_) * ts;
}

}  // namespace robot
