// Runs the controller against SimPlant in accelerated time (no threads, no sleeping): the
// deterministic harness used by the tests and by `robot-server --sim`.
#pragma once
#include <functional>

#include "robot/controller.hpp"
#include "robot/sim_plant.hpp"

namespace robot {

struct MissionResult {
  double duration_s = 0;            // [s] simulated time
  double max_pos_error_m = 0;       // [m] max |A_true - A_ref| while tracking (after settle_s)
  double rms_pos_error_m = 0;       // [m]
  double max_yaw_error_rad = 0;     // [rad] max |yaw_true - yaw_ref| while tracking
  double final_pos_error_m = 0;     // [m] |P_true - P_goal| at the end
  double final_yaw_error_rad = 0;   // [rad]
  double final_odom_error_m = 0;    // [m] |P_odom - P_true| at the end
  double true_pose[3] = {0, 0, 0};  // [m, m, rad] of P at the end
  double goal_pose[3] = {0, 0, 0};  // [m, m, rad] of P at the end of the path
  Mode final_mode = Mode::kIdle;
  bool false_alarm = false;         // a fault was isolated although none was injected
};

struct MissionOptions {
  double extra_time_s = 5.0;   // [s] run this long after the trajectory ends
  double settle_s = 0.0;       // [s] ignore the first seconds in the error statistics
  /// Called after every period (tests use it to record); may be empty.
  std::function<void(const RobotController&, const SimPlant&)> on_step;
};

/// Pose of P [x, y, yaw] that puts the axle midpoint A on the trajectory's start.
void start_pose_of_p(const Trajectory& traj, double offset_d_m, double out[3]);

MissionResult run_mission(const SimParams& sim, RobotController& ctrl, const Trajectory& traj,
                          const MissionOptions& opt = MissionOptions{});

}  // namespace robot
