// Benchmark (not a test): the real-time loop at the 50 ms period running the full control
// step (SimPlant + controller + EKF bank) and printing wake-up jitter statistics.
//   loop_jitter_bench [cycles=600] [period_s=0.05]
#include <cstdio>
#include <cstdlib>
#include <iostream>

#include "robot/rt_loop.hpp"
#include "robot/sim_runner.hpp"

using namespace robot;

int main(int argc, char** argv) {
  const long cycles = argc > 1 ? std::atol(argv[1]) : 600;
  const double period = argc > 2 ? std::atof(argv[2]) : 0.05;
  if (cycles < 2 || !(period > 0.0005 && period < 10)) {
    std::fprintf(stderr, "usage: loop_jitter_bench [cycles>=2] [period_s in (0.0005, 10)]\n");
    return 64;
  }
  ControllerConfig c = ControllerConfig::thesis_defaults();
  Trajectory tr(hallway_path(), SpeedProfile{0.08, 0.05});
  start_pose_of_p(tr, c.robot.offset_d_m, c.initial_pose);
  SimParams sp;
  sp.robot = c.robot;
  sp.pose_fix_period_s = 1.0;
  for (int i = 0; i < 3; ++i) sp.initial_pose[i] = c.initial_pose[i];
  SimPlant plant(sp);
  RobotController ctrl(c);
  ctrl.set_trajectory(&tr);
  HwState st;
  HwCommand cmd;
  PeriodicLoop loop(period, cycles);
  const LoopStats ls = loop.run([&](long k, double) {
    const double t = static_cast<double>(k) * period;
    plant.read(t, period, st);
    ctrl.step(st, cmd);
    plant.write(t, period, cmd);
    return true;
  });
  std::cout << ls.warnings;
  std::printf("period %.3f s, %ld cycles, %ld overruns, %s, memory %s\n", period, ls.cycles,
              ls.overruns, ls.realtime ? "SCHED_FIFO" : "normal scheduling",
              ls.memory_locked ? "locked" : "not locked");
  auto row = [](const char* name, const Stats& s) {
    std::printf("%-22s min %9.1f  mean %9.1f  p99 %9.1f  max %9.1f\n", name, s.min, s.mean, s.p99,
                s.max);
  };
  row("wake-up latency [us]", ls.latency_us);
  row("period [us]", ls.period_us);
  row("step time [us]", ls.body_us);
  return 0;
}
