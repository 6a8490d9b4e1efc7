#include "robot/sim_runner.hpp"

#include <cmath>
#include <string>

namespace robot {

void start_pose_of_p(const Trajectory& traj, double d, double out[3]) {
  const RefState r = traj.sample(-1.0);
  out[0] = r.x + d * std::cos(r.yaw);
  out[1] = r.y + d * std::sin(r.yaw);
  out[2] = r.yaw;
}

MissionResult run_mission(const SimParams& sp, RobotController& ctrl, const Trajectory& traj,
                          const MissionOptions& opt) {
  SimPlant plant(sp);
  std::string msg;
  MissionResult res;
  if (!plant.configure(msg)) return res;
  ctrl.set_trajectory(&traj);
  const double ts = ctrl.config().periods.base_s;
  const double d = ctrl.config().robot.offset_d_m;
  const long n = static_cast<long>(std::ceil((traj.duration() + opt.extra_time_s) / ts));
  bool any_injected = false;
  for (const SimFault& f : sp.faults) any_injected |= f.type != FaultType::kNone;
  HwState st;
  HwCommand cmd;
  double sum_sq = 0;
  long n_err = 0;
  for (long k = 0; k <= n; ++k) {
    const double t = static_cast<double>(k) * ts;
    plant.read(t, ts, st);
    ctrl.step(st, cmd);
    plant.write(t, ts, cmd);
    // Error of the true axle point against the reference at the same time.
    if (ctrl.mode() == Mode::kTracking && t >= opt.settle_s) {
      const RefState r = traj.sample(t);
      const double* p = plant.true_pose();
      const double ax = p[0] - d * std::cos(p[2]), ay = p[1] - d * std::sin(p[2]);
      const double e = std::hypot(ax - r.x, ay - r.y);
      res.max_pos_error_m = std::max(res.max_pos_error_m, e);
      res.max_yaw_error_rad =
          std::max(res.max_yaw_error_rad, std::fabs(wrap_angle(p[2] - r.yaw)));
      sum_sq += e * e;
      ++n_err;
    }
    if (opt.on_step) opt.on_step(ctrl, plant);
  }
  res.duration_s = static_cast<double>(n) * ts;
  res.rms_pos_error_m = n_err ? std::sqrt(sum_sq / static_cast<double>(n_err)) : 0;
  const RefState goal = traj.sample(traj.duration() + 1.0);
  res.goal_pose[0] = goal.x + d * std::cos(goal.yaw);
  res.goal_pose[1] = goal.y + d * std::sin(goal.yaw);
  res.goal_pose[2] = goal.yaw;
  const double* p = plant.true_pose();
  for (int i = 0; i < 3; ++i) res.true_pose[i] = p[i];
  res.final_pos_error_m = std::hypot(p[0] - res.goal_pose[0], p[1] - res.goal_pose[1]);
  res.final_yaw_error_rad = std::fabs(wrap_angle(p[2] - res.goal_pose[2]));
  res.final_odom_error_m =
      std::hypot(ctrl.odometry().x() - p[0], ctrl.odometry().y() - p[1]);
  res.final_mode = ctrl.mode();
  res.false_alarm = !any_injected && ctrl.fault_count() > 0;
  return res;
}

}  // namespace robot
