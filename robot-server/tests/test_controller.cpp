#include <gtest/gtest.h>

#include <cmath>

#include "robot/sim_runner.hpp"

using namespace robot;

TEST(Controller, BumperStopsTheRobot) {
  // Bumper closes at t = 10 s while driving at 80 mm/s: motors off at once (latched), the
  // wheels coast down with the motor time constant (0.14 s): stopped within 1 s.
  ControllerConfig c = ControllerConfig::thesis_defaults();
  Trajectory tr(hallway_path(), SpeedProfile{0.08, 0.05});
  start_pose_of_p(tr, c.robot.offset_d_m, c.initial_pose);
  SimParams sp;
  sp.robot = c.robot;
  for (int i = 0; i < 3; ++i) sp.initial_pose[i] = c.initial_pose[i];
  sp.faults[0] = SimFault{FaultType::kBumperContact, 1, 10.0, 0};
  RobotController ctrl(c);
  double x_at_11 = 0, speed_at_9 = 0;
  bool braked_at_10 = false;
  MissionOptions mo;
  mo.extra_time_s = -tr.duration() + 15.0;  // 15 s in total
  mo.on_step = [&](const RobotController& rc, const SimPlant& p) {
    const double t = rc.time_s();  // time of the next step
    if (std::fabs(t - 9.0) < 1e-9) speed_at_9 = p.true_wheel_speed(0);
    if (std::fabs(t - 10.05) < 1e-9) braked_at_10 = rc.mode() == Mode::kBumperStop;
    if (std::fabs(t - 11.0) < 1e-9) x_at_11 = p.true_pose()[0];
  };
  const MissionResult r = run_mission(sp, ctrl, tr, mo);
  EXPECT_NEAR(speed_at_9, 0.08 / 0.08, 0.05);  // 1 rad/s at 80 mm/s before the contact
  EXPECT_TRUE(braked_at_10);
  EXPECT_EQ(r.final_mode, Mode::kBumperStop);
  EXPECT_NEAR(r.true_pose[0], x_at_11, 1e-4);  // no motion after the first second
  ctrl.clear_bumper_stop();
  EXPECT_EQ(ctrl.mode(), Mode::kTracking);
}

TEST(Controller, TrackingPeriodIs200ms) {
  // The outer loop runs on ticks 0, 4, 8, ...: the reference it used only changes then.
  ControllerConfig c = ControllerConfig::thesis_defaults();
  Trajectory tr(hallway_path(), SpeedProfile{0.08, 0.05});
  RobotController ctrl(c);
  ctrl.set_trajectory(&tr);
  HwState s;
  HwCommand cmd;
  double last_s = -1;
  int changes = 0;
  for (int k = 0; k < 40; ++k) {
    ctrl.step(s, cmd);
    if (ctrl.last_ref().s != last_s) {
      ++changes;
      EXPECT_EQ(k % 4, 0) << "tick " << k;
      last_s = ctrl.last_ref().s;
    }
  }
  EXPECT_GE(changes, 8);
}
