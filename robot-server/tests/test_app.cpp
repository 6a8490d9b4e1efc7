#include <gtest/gtest.h>

#include <sstream>
#include <stdexcept>

#include "robot/app.hpp"

using namespace robot;

namespace {
AppOptions parse(std::initializer_list<const char*> a) {
  std::vector<const char*> v{"robot-server"};
  v.insert(v.end(), a.begin(), a.end());
  return parse_args(static_cast<int>(v.size()), v.data());
}
std::string error_of(std::initializer_list<const char*> a) {
  try {
    parse(a);
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}
}  // namespace

TEST(App, ParsesFaults) {
  const AppOptions o = parse({"--sim", "--fault", "radius_loss:left:30", "--fault",
                              "motor_failure:right:40:0.5", "--seed", "3"});
  ASSERT_EQ(o.faults.size(), 2u);
  EXPECT_EQ(o.faults[0].type, FaultType::kRadiusLoss);
  EXPECT_DOUBLE_EQ(o.faults[0].magnitude, 0.10);
  EXPECT_EQ(o.faults[1].wheel, 1);
  EXPECT_DOUBLE_EQ(o.faults[1].magnitude, 0.5);
  EXPECT_EQ(o.seed, 3u);
}

TEST(App, BadArgumentsNameOptionAndRule) {
  EXPECT_NE(error_of({"--sim", "--speed", "fast"}).find("option --speed: 'fast' is not a number"),
            std::string::npos);
  EXPECT_NE(error_of({"--sim", "--speed", "2"}).find("outside"), std::string::npos);
  EXPECT_NE(error_of({"--sim", "--fault", "flat:left:3"}).find("kind 'flat'"), std::string::npos);
  EXPECT_NE(error_of({"--sim", "--fault", "radius_loss:middle:3"}).find("wheel 'middle'"),
            std::string::npos);
  EXPECT_NE(error_of({}).find("exactly one of --sim"), std::string::npos);
  EXPECT_NE(error_of({"--sim", "--bogus"}).find("unknown option '--bogus'"), std::string::npos);
}

TEST(App, BoardFeedNeedsWorldAndSerial) {
  // board in the loop: world (true ranges) + feed (to board_sim) + serial (the board's answer)
  const AppOptions o = parse({"--sim", "--world", "w.yaml", "--board-feed", "/tmp/f", "--sonar-serial",
                              "/dev/pts/9"});
  EXPECT_EQ(o.board_feed, "/tmp/f");
  EXPECT_EQ(o.world_file, "w.yaml");
  EXPECT_EQ(o.sonar_serial, "/dev/pts/9");
  EXPECT_NE(error_of({"--sim", "--board-feed", "/tmp/f", "--sonar-serial", "/dev/pts/9"})
                .find("option --board-feed: needs --sim, --world FILE"),
            std::string::npos);
  EXPECT_NE(error_of({"--sim", "--world", "w.yaml", "--board-feed", "/tmp/f"})
                .find("--sonar-serial DEV"),
            std::string::npos);
  // without the feed, world and serial are two competing sonar sources
  EXPECT_NE(error_of({"--sim", "--world", "w.yaml", "--sonar-serial", "/dev/pts/9"})
                .find("give one sonar source"),
            std::string::npos);
}

TEST(App, ShortSimRunReportsPoseErrorAndFaults) {
  std::ostringstream out, err;
  const AppOptions o = parse({"--sim", "--duration", "40", "--fault", "motor_failure:left:20"});
  EXPECT_EQ(run_app(o, out, err), 0);
  const std::string s = out.str();
  EXPECT_NE(s.find("final pose error"), std::string::npos) << s;
  EXPECT_NE(s.find("fault detected: motor_failure left"), std::string::npos) << s;
}
