// PI speed loop on one SimPlant wheel, measured through the quantised encoder.
// Spec: a 5 rad/s step (0.4 m/s) settles within 2 % by 1.0 s with < 10 % overshoot;
// after 3 s of saturation (reference above the motor's 18.85 rad/s) anti-windup lets the
// loop settle within 2 % of a new 5 rad/s reference within 1.0 s.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "robot/pi_controller.hpp"
#include "robot/sim_plant.hpp"

using namespace robot;

namespace {
struct StepRun {
  std::vector<double> t, w;  // [s], [rad/s] measured
};

StepRun drive(const std::vector<std::pair<double, double>>& refs, double t_end) {
  RobotParams rp;
  SimParams sp;
  sp.robot = rp;
  SimPlant plant(sp);
  const double ts = 0.05;
  PiController pi(PiParams::pole_cancelling(rp.motor_gain_rad_s(), rp.motor_time_constant_s(), 0.15, ts));
  HwState st;
  HwCommand cmd;
  StepRun r;
  std::int64_t last = 0;
  for (int k = 0; k * ts <= t_end + 1e-9; ++k) {
    const double t = k * ts;
    plant.read(t, ts, st);
    const double meas = k == 0 ? 0.0 : (st.encoder_counts[0] - last) * rp.rad_per_count() / ts;
    last = st.encoder_counts[0];
    double ref = 0;
    for (auto& p : refs)
      if (t >= p.first) ref = p.second;
    cmd.motor_duty[0] = cmd.motor_duty[1] = pi.update(ref, meas);
    plant.write(t, ts, cmd);
    r.t.push_back(t);
    r.w.push_back(plant.true_wheel_speed(0));
  }
  return r;
}

// Last time the speed was outside +/- tol of target after t0 (settling time is this - t0).
double settle_time(const StepRun& r, double t0, double target, double tol) {
  double last_out = t0;
  for (std::size_t i = 0; i < r.t.size(); ++i)
    if (r.t[i] >= t0 && std::fabs(r.w[i] - target) > tol) last_out = r.t[i];
  return last_out - t0;
}
}  // namespace

TEST(Pi, PoleCancellingGains) {
  // kp = tau / (K tau_cl), ki = kp / tau.
  const PiParams p = PiParams::pole_cancelling(20.0, 0.2, 0.1, 0.05);
  EXPECT_DOUBLE_EQ(p.kp, 0.1);
  EXPECT_DOUBLE_EQ(p.ki, 0.5);
}

TEST(Pi, StepSettlesWithinSpec) {
  const StepRun r = drive({{0.0, 5.0}}, 4.0);
  double peak = 0;
  for (double w : r.w) peak = std::max(peak, w);
  const double ts2 = settle_time(r, 0.0, 5.0, 0.02 * 5.0);
  std::printf("PI 5 rad/s step: 2%% settling %.2f s, overshoot %.1f %%\n", ts2,
              100 * (peak - 5.0) / 5.0);
  EXPECT_LT(ts2, 1.0);
  EXPECT_LT(peak, 5.0 * 1.10);
}

TEST(Pi, AntiWindupRecoversFromSaturation) {
  const StepRun r = drive({{0.0, 30.0}, {3.0, 5.0}}, 6.0);
  // Saturated: the wheel reaches the no-load speed 18.85 rad/s.
  EXPECT_NEAR(r.w[59], RobotParams{}.motor_gain_rad_s(), 0.2);
  const double ts2 = settle_time(r, 3.0, 5.0, 0.02 * 5.0);
  std::printf("PI recovery after 3 s saturation: %.2f s\n", ts2);
  EXPECT_LT(ts2, 1.0);
}

TEST(Pi, IntegratorStaysBoundedUnderSaturation) {
  PiController pi(PiParams{0.05, 0.35, 0.05, -1.0, 1.0});
  for (int i = 0; i < 1000; ++i) pi.update(100.0, 0.0);  // error 100 rad/s for 50 s
  EXPECT_TRUE(pi.saturated());
  // Back-calculation equilibrium: ki e + (1 - kp e - I)/Ti = 0 -> I = 1 - kp e + ki Ti e = 1.
  EXPECT_NEAR(pi.integral(), 1.0, 1e-6);
}
