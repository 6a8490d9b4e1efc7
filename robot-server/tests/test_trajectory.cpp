#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>

#include "robot/params.hpp"
#include "robot/trajectory.hpp"

using namespace robot;

TEST(Trajectory, HallwayGeometry) {
  // Line 14.8 - 1, quarter arc of radius 1 to the right, line 13.3 - 1:
  // length 13.8 + pi/2 + 12.3 = 27.6708 m; ends at (14.8, -13.3) heading -pi/2.
  const Path p = hallway_path(1.0);
  EXPECT_NEAR(p.length(), 26.1 + kPi / 2, 1e-9);
  double x, y, yaw, k;
  p.at(p.length(), x, y, yaw, k);
  EXPECT_NEAR(x, 14.8, 1e-9);
  EXPECT_NEAR(y, -13.3, 1e-9);
  EXPECT_NEAR(yaw, -kPi / 2, 1e-9);
  p.at(13.8 + kPi / 4, x, y, yaw, k);  // middle of the arc, centre (13.8, -1)
  EXPECT_NEAR(x, 13.8 + std::sin(kPi / 4), 1e-9);
  EXPECT_NEAR(y, -1 + std::cos(kPi / 4), 1e-9);
  EXPECT_NEAR(k, -1.0, 1e-12);
}

TEST(Trajectory, TrapezoidProfile) {
  // 80 mm/s, 0.05 m/s^2: ramps of 1.6 s covering 0.064 m each; duration = L/v + v/a.
  const Trajectory t(hallway_path(), SpeedProfile{0.08, 0.05});
  const double L = t.path().length();
  EXPECT_NEAR(t.duration(), L / 0.08 + 0.08 / 0.05, 1e-9);
  EXPECT_NEAR(t.sample(0.8).v, 0.04, 1e-12);
  EXPECT_NEAR(t.sample(0.8).s, 0.5 * 0.05 * 0.64, 1e-12);
  EXPECT_NEAR(t.sample(100).v, 0.08, 1e-12);
  EXPECT_TRUE(t.sample(t.duration() + 0.1).done);
  EXPECT_NEAR(t.sample(t.duration() + 0.1).s, L, 1e-12);
  // On the arc the angular rate is v * curvature.
  const double t_arc = (13.8 + 0.5) / 0.08 + 0.8;  // somewhere on the arc
  EXPECT_NEAR(t.sample(t_arc).w, -0.08, 1e-12);
}

TEST(Trajectory, WaypointsWithFillets) {
  // Square corner at (2, 0) with radius 0.5: tangent length r tan(45 deg) = 0.5, so
  // line 1.5, arc pi/4 m, line 1.5: length 3 + pi/4, ends at (2, 2) heading pi/2.
  const Path p = Path::from_waypoints({{0, 0}, {2, 0}, {2, 2}}, 0.5);
  ASSERT_EQ(p.segments().size(), 3u);
  EXPECT_NEAR(p.length(), 3 + kPi / 4, 1e-9);
  double x, y, yaw, k;
  p.at(p.length(), x, y, yaw, k);
  EXPECT_NEAR(x, 2, 1e-9);
  EXPECT_NEAR(y, 2, 1e-9);
  EXPECT_NEAR(yaw, kPi / 2, 1e-9);
}

TEST(Trajectory, BadWaypointsNameTheRule) {
  try {
    Path::from_waypoints({{0, 0}, {1, 0}, {1, 0}}, 0.2);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("waypoint 2 repeats waypoint 1"), std::string::npos);
  }
  try {
    Path::from_waypoints({{0, 0}, {0.3, 0}, {0.3, 1}}, 0.5);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("too short for corner radius"), std::string::npos);
  }
  EXPECT_THROW(Path::from_waypoints({{0, 0}}, 0.5), std::invalid_argument);
  EXPECT_THROW(Path(0, 0, 0).arc(-1, 1), std::invalid_argument);
}
