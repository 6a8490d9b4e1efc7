// The control step (with the EKF bank) and the SimPlant read/write must not allocate: this
// binary replaces the global operator new and counts calls while 4000 periods run.
#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <new>

#include "robot/sim_runner.hpp"

#pragma GCC diagnostic ignored "-Wmismatched-new-delete"

static std::atomic<long> g_allocs{0};
static std::atomic<bool> g_count{false};

void* operator new(std::size_t n) {
  if (g_count.load()) ++g_allocs;
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

using namespace robot;

TEST(NoAlloc, ControlStepAndPlantDoNotAllocate) {
  ControllerConfig c = ControllerConfig::thesis_defaults();
  Trajectory tr(hallway_path(), SpeedProfile{0.08, 0.05});
  start_pose_of_p(tr, c.robot.offset_d_m, c.initial_pose);
  SimParams sp;
  sp.robot = c.robot;
  sp.pose_fix_period_s = 1.0;
  sp.encoder_noise_std_counts = 0.5;
  sp.faults[0] = SimFault{FaultType::kRadiusLoss, 0, 30.0, 0.1};  // exercise reconfiguration
  for (int i = 0; i < 3; ++i) sp.initial_pose[i] = c.initial_pose[i];
  SimPlant plant(sp);
  RobotController ctrl(c);
  ctrl.set_trajectory(&tr);
  HwState st;
  HwCommand cmd;
  g_allocs = 0;
  g_count = true;
  for (int k = 0; k < 4000; ++k) {
    plant.read(k * 0.05, 0.05, st);
    ctrl.step(st, cmd);
    plant.write(k * 0.05, 0.05, cmd);
  }
  g_count = false;
  EXPECT_EQ(g_allocs.load(), 0);
  EXPECT_GE(ctrl.fault_count(), 1u);  // the reconfiguration path ran inside the window
}

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}
