#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "robot/rt_loop.hpp"
#include "robot/sim_plant.hpp"
#ifdef ROBOT_HAVE_COMEDI
#include "robot/comedi_hal.hpp"
#endif

using namespace robot;

TEST(SimPlant, SteadyStateSpeedAndEncoderCounts) {
  // Duty 0.1 -> steady wheel speed 0.1 * 18.85 = 1.885 rad/s.  After 10 s (>> tau = 0.14 s)
  // the wheel has turned 1.885 * (10 - tau) rad -> counts = angle / 2pi * 13000.
  SimParams sp;
  SimPlant p(sp);
  std::string msg;
  ASSERT_TRUE(p.configure(msg));
  HwCommand cmd;
  cmd.motor_duty[0] = cmd.motor_duty[1] = 0.1;
  HwState s;
  p.write(0, 0.05, cmd);
  p.read(10.0, 0.05, s);
  const double w = 0.1 * sp.robot.motor_gain_rad_s();
  const double tau = sp.robot.motor_time_constant_s();
  EXPECT_NEAR(p.true_wheel_speed(0), w, 1e-6);
  const double counts = w * (10.0 - tau) / (2 * kPi) * 13000.0;
  EXPECT_NEAR(static_cast<double>(s.encoder_counts[0]), counts, 2.0);
  // Straight run: P moved r * angle along x.
  EXPECT_NEAR(p.true_pose()[0], 0.08 * w * (10.0 - tau), 1e-4);
}

TEST(SimPlant, SaturationAndMotorFailure) {
  SimParams sp;
  sp.faults[0] = SimFault{FaultType::kMotorFailure, 1, 1.0, 1.0};
  SimPlant p(sp);
  HwCommand cmd;
  cmd.motor_duty[0] = cmd.motor_duty[1] = 5.0;  // saturates at 1
  HwState s;
  p.write(0, 0.05, cmd);
  p.read(1.0, 0.05, s);
  // 1 s = 7 time constants: within K e^-7 = 0.017 rad/s of the no-load speed.
  EXPECT_NEAR(p.true_wheel_speed(0), sp.robot.motor_gain_rad_s(), 0.02);
  p.read(3.0, 0.05, s);
  EXPECT_NEAR(p.true_wheel_speed(1), 0.0, 1e-3);  // dead motor coasts to rest
}

TEST(SimPlant, SameSeedSameNoise) {
  SimParams sp;
  sp.encoder_noise_std_counts = 3.0;
  sp.seed = 5;
  SimPlant a(sp), b(sp);
  HwState sa, sb;
  for (int k = 1; k < 50; ++k) {
    a.read(k * 0.05, 0.05, sa);
    b.read(k * 0.05, 0.05, sb);
    EXPECT_EQ(sa.encoder_counts[0], sb.encoder_counts[0]);
  }
}

TEST(SimPlant, ConfigureRejectsBadSubstep) {
  SimParams sp;
  sp.substep_s = 0.5;
  SimPlant p(sp);
  std::string msg;
  EXPECT_FALSE(p.configure(msg));
  EXPECT_NE(msg.find("substep_s"), std::string::npos);
}

TEST(RtStats, NearestRankPercentile) {
  // 1..100: min 1, max 100, mean 50.5, p99 = 99th value = 99.
  std::vector<double> v;
  for (int i = 100; i >= 1; --i) v.push_back(i);
  const Stats s = summarise(v);
  EXPECT_EQ(s.min, 1);
  EXPECT_EQ(s.max, 100);
  EXPECT_DOUBLE_EQ(s.mean, 50.5);
  EXPECT_EQ(s.p99, 99);
}

#ifdef ROBOT_HAVE_COMEDI
TEST(ComediHal, MissingDeviceFailsWithMessage) {
  ComediConfig c;
  c.device = "/dev/comedi_does_not_exist";
  ComediHal hal(c);
  std::string msg;
  EXPECT_FALSE(hal.configure(msg));
  EXPECT_NE(msg.find("/dev/comedi_does_not_exist"), std::string::npos) << msg;
  EXPECT_NE(msg.find("cannot open device"), std::string::npos) << msg;
  HwState s;
  EXPECT_FALSE(hal.read(0, 0.05, s));
  EXPECT_STREQ(hal.last_error(), "read before configure");
}
#endif
