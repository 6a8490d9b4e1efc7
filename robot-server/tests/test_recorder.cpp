// CDR encoding golden bytes and the MCAP writer's record framing.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iterator>

#include "robot/mcap_writer.hpp"
#include "robot/recorder.hpp"

using namespace robot;

// sensor_msgs/msg/Range at t = 1.5 s, frame "s0", ultrasound, fov 0.5, min 0.25, max 4, range 2:
//   00 01 00 00                encapsulation (CDR little endian)
//   01 00 00 00                stamp.sec = 1
//   00 65 CD 1D                stamp.nanosec = 500000000 = 0x1DCD6500
//   03 00 00 00 73 30 00       frame_id: length 3 (with NUL), "s0\0"
//   00                         radiation_type (uint8, offset 15: no padding)
//   00 00 00 3F                field_of_view 0.5f   (offset 16, 4-aligned)
//   00 00 80 3E                min_range 0.25f
//   00 00 80 40                max_range 4.0f
//   00 00 00 40                range 2.0f
TEST(Cdr, RangeGoldenBytes) {
  SonarSensor s;
  s.beam_half_angle_rad = 0.25;
  s.min_range_m = 0.25;
  s.max_range_m = 4.0;
  const auto b = cdr_range(1.5, "s0", s, 2.0);
  const std::vector<std::uint8_t> want = {0x00, 0x01, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x65,
                                          0xCD, 0x1D, 0x03, 0x00, 0x00, 0x00, 0x73, 0x30, 0x00, 0x00,
                                          0x00, 0x00, 0x00, 0x3F, 0x00, 0x00, 0x80, 0x3E, 0x00, 0x00,
                                          0x80, 0x40, 0x00, 0x00, 0x00, 0x40};
  EXPECT_EQ(b, want);
}

// Odometry, offsets after the encapsulation: sec 0, nanosec 4, frame_id length 8 and "odom\0"
// 12..16, pad to 20, child_frame_id length 20 and "base_link\0" 24..33, pad to 40 where the
// first double (position.x) starts.  Then 3 + 4 + 36 + 6 + 36 = 85 doubles: 40 + 680 = 720.
TEST(Cdr, OdometryAlignment) {
  const double p[3] = {1.0, 2.0, 0.0};
  const auto b = cdr_odometry(0.0, "odom", "base_link", p, 0, 0);
  ASSERT_EQ(b.size(), 4u + 720u);
  double x;
  std::memcpy(&x, b.data() + 4 + 40, 8);
  EXPECT_EQ(x, 1.0);
}

TEST(Crc32, KnownValue) {
  // CRC-32/ISO-HDLC check value of "123456789".
  EXPECT_EQ(crc32("123456789", 9), 0xCBF43926u);
}

TEST(Mcap, RecordsFramedAndClosedWithMagic) {
  const std::string path = ::testing::TempDir() + "/t.mcap";
  McapWriter w;
  std::string msg;
  ASSERT_TRUE(w.open(path, "ros2", "test", msg)) << msg;
  const auto s = w.add_schema("std_msgs/msg/String", "ros2msg", "string data\n");
  const auto c = w.add_channel(s, "/x", "cdr");
  const auto m = cdr_string("hi");
  w.add_message(c, 5, m.data(), m.size());
  ASSERT_TRUE(w.close());
  std::ifstream f(path, std::ios::binary);
  const std::vector<unsigned char> d((std::istreambuf_iterator<char>(f)), {});
  ASSERT_GT(d.size(), 16u);
  const unsigned char magic[8] = {0x89, 'M', 'C', 'A', 'P', '0', '\r', '\n'};
  EXPECT_TRUE(std::equal(magic, magic + 8, d.begin()));
  EXPECT_TRUE(std::equal(magic, magic + 8, d.end() - 8));
  EXPECT_EQ(d[8], 0x01);  // Header record first
}
