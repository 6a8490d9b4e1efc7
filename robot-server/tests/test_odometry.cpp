// Odometry against hand-derived straight runs, turns in place and arcs.
// Geometry used throughout: r = 0.08 m, b = 0.40 m, D = 0.05 m.
#include <gtest/gtest.h>

#include <cmath>

#include "robot/odometry.hpp"
#include "robot/params.hpp"

using namespace robot;

namespace {
OdometryParams geo(Discretisation m) {
  OdometryParams p;
  p.radius_m[0] = p.radius_m[1] = 0.08;
  p.wheelbase_m = 0.40;
  p.offset_d_m = 0.05;
  p.rad_per_count = 2 * kPi / 13000.0;
  p.method = m;
  return p;
}
}  // namespace

TEST(Odometry, StraightLineBothMethods) {
  // Both wheels turn 10 rad: A (and P) advance r * 10 = 0.8 m along the heading (30 deg).
  for (Discretisation m : {Discretisation::kEuler, Discretisation::kExact}) {
    Odometry o(geo(m));
    o.reset(1.0, 2.0, kPi / 6);
    for (int i = 0; i < 10; ++i) o.update_angles(1.0, 1.0);
    EXPECT_NEAR(o.x(), 1.0 + 0.8 * std::cos(kPi / 6), 1e-12);
    EXPECT_NEAR(o.y(), 2.0 + 0.8 * std::sin(kPi / 6), 1e-12);
    EXPECT_NEAR(o.yaw(), kPi / 6, 1e-12);
  }
}

TEST(Odometry, TurnInPlaceMovesPOnCircleOfRadiusD) {
  // Wheels -phi / +phi: A stays put, dth = 2 r phi / b.  For dth = pi/2, phi = pi/2 * b/(2r)
  // = 3.92699 rad.  P starts at A + D (1, 0) = (D, 0) and must end at A + D (0, 1) = (0, D).
  const double phi = (kPi / 2) * 0.40 / (2 * 0.08);
  Odometry o(geo(Discretisation::kExact));
  o.reset(0.05, 0.0, 0.0);
  o.update_angles(-phi, phi);  // one exact step
  EXPECT_NEAR(o.x(), 0.0, 1e-12);
  EXPECT_NEAR(o.y(), 0.05, 1e-12);
  EXPECT_NEAR(o.yaw(), kPi / 2, 1e-12);
  double a[3];
  o.axle_pose(a);
  EXPECT_NEAR(a[0], 0.0, 1e-12);
  EXPECT_NEAR(a[1], 0.0, 1e-12);

  // Thesis Euler form: one step gives (D, D*pi/2) (first order: x += -D dth sin 0 = 0,
  // y += D dth cos 0); in 1000 steps it converges to the exact point within 2e-4 m.
  Odometry e(geo(Discretisation::kEuler));
  e.reset(0.05, 0.0, 0.0);
  e.update_angles(-phi, phi);
  EXPECT_NEAR(e.x(), 0.05, 1e-12);
  EXPECT_NEAR(e.y(), 0.05 * kPi / 2, 1e-12);
  Odometry e2(geo(Discretisation::kEuler));
  e2.reset(0.05, 0.0, 0.0);
  for (int i = 0; i < 1000; ++i) e2.update_angles(-phi / 1000, phi / 1000);
  EXPECT_NEAR(e2.x(), 0.0, 2e-4);
  EXPECT_NEAR(e2.y(), 0.05, 2e-4);
}

TEST(Odometry, QuarterArcLeftFromEncoderCounts) {
  // Constant wheel ratio phiR/phiL = 3/2 gives an arc of radius R = (b/2)(3+2)/(3-2) = 1.0 m
  // for A.  Quarter turn: dth = r (phiR - phiL) / b = pi/2 -> phiR - phiL = 7.853982 rad,
  // so phiL = 2 * 7.853982 = 15.70796 rad, phiR = 23.56194 rad.  A goes from (0, 0, 0) to
  // (R, R, pi/2) = (1, 1); P = A + D (0, 1) = (1.0, 1.05).
  // In counts (13000 per rev): 32500 and 48750 counts, fed in 50 equal steps.
  Odometry o(geo(Discretisation::kExact));
  o.reset(0.05, 0.0, 0.0);
  o.update_counts(0, 0);
  for (int i = 1; i <= 50; ++i) o.update_counts(650 * i, 975 * i);
  EXPECT_NEAR(o.x(), 1.0, 1e-9);
  EXPECT_NEAR(o.y(), 1.05, 1e-9);
  EXPECT_NEAR(o.yaw(), kPi / 2, 1e-9);
  // The thesis' Euler form at the same 50 steps is within 2 cm (first-order error
  // ~ R dth / 2 per step, accumulated: 1.0 * (pi/100) / 2 * ~1.4).
  Odometry e(geo(Discretisation::kEuler));
  e.reset(0.05, 0.0, 0.0);
  e.update_counts(0, 0);
  for (int i = 1; i <= 50; ++i) e.update_counts(650 * i, 975 * i);
  EXPECT_NEAR(e.x(), 1.0, 0.03);
  EXPECT_NEAR(e.y(), 1.05, 0.03);
  EXPECT_NEAR(e.yaw(), kPi / 2, 1e-9);  // heading is exact in both forms
}

TEST(Odometry, FirstCountsOnlyLatch) {
  Odometry o(geo(Discretisation::kExact));
  o.reset(0, 0, 0);
  o.update_counts(123456, -98765);  // arbitrary start values: no motion
  EXPECT_EQ(o.x(), 0.0);
  o.update_counts(123456 + 13000, -98765 + 13000);  // one wheel revolution: 2 pi r
  EXPECT_NEAR(o.x(), 2 * kPi * 0.08, 1e-12);
}

TEST(Odometry, RightTurnWithUnequalRadii) {
  // Reconfigured radii rl = 0.072, rr = 0.08, wheels both 1 rad: ds = (0.072+0.08)/2 = 0.076,
  // dth = (0.08 - 0.072)/0.4 = 0.02 rad (left turn, the smaller left wheel lags).
  OdometryParams p = geo(Discretisation::kExact);
  p.offset_d_m = 0.0;
  Odometry o(p);
  o.reset(0, 0, 0);
  o.set_radius(0, 0.072);
  o.update_angles(1.0, 1.0);
  EXPECT_NEAR(o.yaw(), 0.02, 1e-12);
  EXPECT_NEAR(o.x(), 0.076 * std::sin(0.01) / 0.01 * std::cos(0.01), 1e-12);
}
