// EKF bank on the hallway run (SimPlant: 0.5-count encoder noise, 0.2 % random slip, 0.3 %
// radius and 1 % motor-gain mismatch the bank does not model, pose fixes every 1 s with 2 cm /
// 0.01 rad noise).  Each fault is injected at t = 30 s (robot at 80 mm/s on the first leg).
// Stated bounds: motor failures isolated within 2.0 s of the onset, 10 % radius losses within
// 10 s; the isolated hypothesis is the injected one; no isolation in 3 fault-free hallway runs
// (3 x 357 s) with different seeds.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "robot/sim_runner.hpp"

using namespace robot;

namespace {
struct Case {
  FaultType type;
  int wheel;
  HypothesisKind expect;
  double bound_s;
};

SimParams plant(const ControllerConfig& c, unsigned long long seed) {
  SimParams sp;
  sp.robot = c.robot;
  sp.encoder_noise_std_counts = 0.5;
  sp.slip_noise_std = 0.002;
  sp.radius_error[0] = 0.001;
  sp.motor_gain_error[1] = -0.01;
  sp.pose_fix_period_s = 1.0;
  sp.seed = seed;
  for (int i = 0; i < 3; ++i) sp.initial_pose[i] = c.initial_pose[i];
  return sp;
}

ControllerConfig config(const Trajectory& tr) {
  ControllerConfig c = ControllerConfig::thesis_defaults();
  start_pose_of_p(tr, c.robot.offset_d_m, c.initial_pose);
  return c;
}
}  // namespace

TEST(EkfBank, ProbabilitiesArePriorsThenNormalised) {
  EkfModel m = EkfModel::from_robot(RobotParams{}, 0.05);
  const auto h = EkfBank::default_hypotheses();
  EkfBank bank;
  const double pose[3] = {0, 0, 0};
  bank.init(m, h.data(), h.size(), pose);
  EXPECT_NEAR(bank.output().prob[0], 0.96, 1e-12);
  // Standing still with zero duty: every hypothesis predicts zero rates; all likelihoods
  // are equal, so the probabilities stay at the priors.
  const double duty[2] = {0, 0}, rates[2] = {0, 0};
  for (int i = 0; i < 20; ++i) bank.step(duty, rates, nullptr);
  double sum = 0;
  for (std::size_t i = 0; i < bank.size(); ++i) sum += bank.output().prob[i];
  EXPECT_NEAR(sum, 1.0, 1e-12);
  EXPECT_NEAR(bank.output().prob[0], 0.96, 1e-9);
}

TEST(EkfBank, MotorFailureFilterPredictsDecay) {
  // Under the dead-motor hypothesis a full duty gives no drive: w+ = a w, a = exp(-Ts/tau).
  const RobotParams rp;
  EkfModel m = EkfModel::from_robot(rp, 0.05);
  const auto h = EkfBank::default_hypotheses();
  HypothesisEkf f;
  const double pose[3] = {0, 0, 0};
  f.init(m, h[3], pose);
  StateVec x = f.x();
  x(3, 0) = 2.0;
  f.set_state(x, f.P());
  const double duty[2] = {1.0, 0.0};
  f.predict(duty);
  EXPECT_NEAR(f.x()(3, 0), 2.0 * std::exp(-0.05 / rp.motor_time_constant_s()), 1e-12);
}

class FaultIsolation : public ::testing::TestWithParam<Case> {};

TEST_P(FaultIsolation, IsolatesInjectedFaultInTime) {
  const Case cs = GetParam();
  Trajectory tr(hallway_path(), SpeedProfile{0.08, 0.05});
  ControllerConfig c = config(tr);
  SimParams sp = plant(c, 11);
  sp.faults[0] = SimFault{cs.type, cs.wheel, 30.0, cs.type == FaultType::kRadiusLoss ? 0.10 : 1.0};
  RobotController ctrl(c);
  MissionOptions mo;
  mo.extra_time_s = 2.0;
  // Odometry error 1 s after the reconfiguration (pose reset to the isolated filter's).
  double odom_err_after = -1;
  mo.on_step = [&](const RobotController& rc, const SimPlant& p) {
    if (rc.fault_count() > 0 && odom_err_after < 0 && rc.time_s() >= rc.fault(0).t_isolate_s + 1.0)
      odom_err_after = std::hypot(rc.odometry().x() - p.true_pose()[0],
                                  rc.odometry().y() - p.true_pose()[1]);
  };
  const MissionResult r = run_mission(sp, ctrl, tr, mo);
  ASSERT_GE(ctrl.fault_count(), 1u);
  const FaultEvent& e = ctrl.fault(0);
  std::printf("%s %s: detected %.2f s, isolated %.2f s after onset; action %s; odometry error "
              "1 s later %.3f m; final error %.3f m\n",
              fault_type_name(cs.type), cs.wheel ? "right" : "left", e.t_detect_s - 30.0,
              e.t_isolate_s - 30.0, e.action, odom_err_after, r.final_pos_error_m);
  EXPECT_EQ(e.kind, cs.expect);
  EXPECT_EQ(e.wheel, cs.wheel);
  EXPECT_GE(e.t_isolate_s, 30.0);
  EXPECT_LE(e.t_isolate_s - 30.0, cs.bound_s);
  EXPECT_EQ(ctrl.fault_count(), 1u);
  if (cs.expect == HypothesisKind::kMotorFailure) {
    EXPECT_EQ(r.final_mode, Mode::kSafeStop);
  } else {
    EXPECT_EQ(r.final_mode, Mode::kDone);
    EXPECT_NEAR(ctrl.odometry().params().radius_m[cs.wheel], 0.072, 1e-12);
    EXPECT_LT(odom_err_after, 0.05);  // the corrected odometry restarts from a good pose
  }
}

INSTANTIATE_TEST_SUITE_P(
    FourFaults, FaultIsolation,
    ::testing::Values(Case{FaultType::kRadiusLoss, 0, HypothesisKind::kRadiusLoss, 10.0},
                      Case{FaultType::kRadiusLoss, 1, HypothesisKind::kRadiusLoss, 10.0},
                      Case{FaultType::kMotorFailure, 0, HypothesisKind::kMotorFailure, 2.0},
                      Case{FaultType::kMotorFailure, 1, HypothesisKind::kMotorFailure, 2.0}),
    [](const ::testing::TestParamInfo<Case>& i) {
      return std::string(fault_type_name(i.param.type)) + (i.param.wheel ? "_right" : "_left");
    });

TEST(EkfBank, NoFalseAlarmOverLongFaultFreeRuns) {
  Trajectory tr(hallway_path(), SpeedProfile{0.08, 0.05});
  double total = 0, min_nominal = 1.0;
  for (unsigned long long seed : {21ull, 22ull, 23ull}) {
    ControllerConfig c = config(tr);
    SimParams sp = plant(c, seed);
    RobotController ctrl(c);
    MissionOptions mo;
    mo.on_step = [&](const RobotController& rc, const SimPlant&) {
      if (rc.time_s() > 2.0) min_nominal = std::min(min_nominal, rc.bank_output().prob[0]);
    };
    const MissionResult r = run_mission(sp, ctrl, tr, mo);
    total += r.duration_s;
    EXPECT_EQ(ctrl.fault_count(), 0u) << "seed " << seed;
    EXPECT_FALSE(r.false_alarm);
    EXPECT_EQ(r.final_mode, Mode::kDone);
  }
  std::printf("fault-free: %.0f s simulated, min P(nominal) %.4f\n", total, min_nominal);
  EXPECT_GT(total, 1000.0);
}
