// Sliding-mode tracker on SimPlant through the whole cascade (PI loops, odometry feedback).
// Plant noise: 0.5-count encoder noise, 0.2 % random slip, seed 7.  Error = |A_true - A_ref|.
// Stated bounds (measured values printed):
//   line at 0.2 m/s from a 0.10 m lateral / 0.1 rad heading offset: < 10 mm after 15 s;
//   circle R = 1 m at 0.1 m/s: < 10 mm; thesis hallway at 80 mm/s: < 10 mm throughout,
//   final pose error < 20 mm.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "robot/sim_runner.hpp"

using namespace robot;

namespace {
SimParams noisy_plant(const ControllerConfig& c) {
  SimParams sp;
  sp.robot = c.robot;
  sp.encoder_noise_std_counts = 0.5;
  sp.slip_noise_std = 0.002;
  sp.seed = 7;
  return sp;
}
}  // namespace

TEST(Smc, ZeroErrorGivesFeedforward) {
  SlidingModeTracker smc(SmcParams{});
  RefState r;
  r.x = 1, r.y = 2, r.yaw = 0.3, r.v = 0.1, r.w = 0.05;
  const double pa[3] = {1, 2, 0.3};
  // First step from rest: xe' = vr, so v ramps; w equals wr because s2 = 0 at zero error.
  const SmcOutput o = smc.update(r, pa);
  EXPECT_NEAR(o.w, 0.05, 1e-12);
  EXPECT_GT(o.v, 0.0);
}

TEST(Smc, TracksLineFromOffset) {
  ControllerConfig c = ControllerConfig::thesis_defaults();
  Path p(0, 0, 0);
  p.line(8.0);
  Trajectory tr(p, SpeedProfile{0.2, 0.1});
  c.initial_pose[0] = c.robot.offset_d_m * std::cos(0.1);
  c.initial_pose[1] = 0.10 + c.robot.offset_d_m * std::sin(0.1);
  c.initial_pose[2] = 0.1;
  SimParams sp = noisy_plant(c);
  for (int i = 0; i < 3; ++i) sp.initial_pose[i] = c.initial_pose[i];
  RobotController ctrl(c);
  MissionOptions mo;
  mo.settle_s = 15.0;
  const MissionResult r = run_mission(sp, ctrl, tr, mo);
  std::printf("line: max error after 15 s %.4f m, final %.4f m\n", r.max_pos_error_m,
              r.final_pos_error_m);
  EXPECT_LT(r.max_pos_error_m, 0.010);
  EXPECT_EQ(r.final_mode, Mode::kDone);
}

TEST(Smc, TracksCircle) {
  ControllerConfig c = ControllerConfig::thesis_defaults();
  Path p(0, 0, 0);
  p.arc(1.0, 2 * kPi);
  Trajectory tr(p, SpeedProfile{0.1, 0.05});
  start_pose_of_p(tr, c.robot.offset_d_m, c.initial_pose);
  SimParams sp = noisy_plant(c);
  for (int i = 0; i < 3; ++i) sp.initial_pose[i] = c.initial_pose[i];
  RobotController ctrl(c);
  const MissionResult r = run_mission(sp, ctrl, tr);
  std::printf("circle: max error %.4f m, rms %.4f m, final %.4f m\n", r.max_pos_error_m,
              r.rms_pos_error_m, r.final_pos_error_m);
  EXPECT_LT(r.max_pos_error_m, 0.010);
  EXPECT_LT(r.final_pos_error_m, 0.020);
}

TEST(Smc, TracksThesisHallway) {
  ControllerConfig c = ControllerConfig::thesis_defaults();
  Trajectory tr(hallway_path(), SpeedProfile{0.08, 0.05});
  start_pose_of_p(tr, c.robot.offset_d_m, c.initial_pose);
  SimParams sp = noisy_plant(c);
  for (int i = 0; i < 3; ++i) sp.initial_pose[i] = c.initial_pose[i];
  RobotController ctrl(c);
  const MissionResult r = run_mission(sp, ctrl, tr);
  std::printf("hallway: max error %.4f m, rms %.4f m, max yaw error %.4f rad, final %.4f m\n",
              r.max_pos_error_m, r.rms_pos_error_m, r.max_yaw_error_rad, r.final_pos_error_m);
  EXPECT_LT(r.max_pos_error_m, 0.010);
  EXPECT_LT(r.final_pos_error_m, 0.020);
  EXPECT_EQ(r.final_mode, Mode::kDone);
  EXPECT_EQ(ctrl.fault_count(), 0u);
}

TEST(Smc, WheelbaseAndRadiusErrorsStayBounded) {
  // Systematic errors the controller does not know about (0.1 % left radius, 1 % wheelbase):
  // the tracker follows its own odometry, so the true error is the odometry drift; over the
  // hallway it stays below 1.5 m (measured value printed) and the run completes.
  ControllerConfig c = ControllerConfig::thesis_defaults();
  c.monitoring = false;
  Trajectory tr(hallway_path(), SpeedProfile{0.08, 0.05});
  start_pose_of_p(tr, c.robot.offset_d_m, c.initial_pose);
  SimParams sp = noisy_plant(c);
  sp.radius_error[0] = 0.001;
  sp.wheelbase_error = 0.01;
  for (int i = 0; i < 3; ++i) sp.initial_pose[i] = c.initial_pose[i];
  RobotController ctrl(c);
  const MissionResult r = run_mission(sp, ctrl, tr);
  std::printf("hallway with 0.1%% radius / 1%% wheelbase error: final %.3f m, odometry error %.3f m\n",
              r.final_pos_error_m, r.final_odom_error_m);
  EXPECT_EQ(r.final_mode, Mode::kDone);
  EXPECT_GT(r.final_odom_error_m, 0.05);  // the drift is real ...
  EXPECT_LT(r.final_pos_error_m, 1.5);    // ... and bounded
}
