// The network server with real sockets on loopback: roles and permissions, wrong tokens,
// garbage bytes, oversized frames, the error limit, abrupt disconnects mid-run (the robot stops,
// the server keeps serving), the watchdog, and 50 monitors while the loop keeps its period.
#include <gtest/gtest.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <memory>
#include <thread>

#include "robot/server.hpp"

using namespace robot;
using namespace std::chrono_literals;

namespace {
const char* kCtl = "control-token-0123456789";
const char* kMon = "monitor-token-0123456789";

struct Harness {
  std::unique_ptr<RobotService> svc;
  std::unique_ptr<Server> srv;
  std::atomic<bool> quit{false};
  std::thread th;
  explicit Harness(double time_scale = 20.0, double watchdog_s = 1.0) {
    ServiceOptions o;
    o.time_scale = time_scale;
    o.ctrl = ControllerConfig::thesis_defaults();
    o.sim.robot = o.ctrl.robot;
    o.watchdog_s = watchdog_s;
    o.rt_priority = 80;  // SCHED_FIFO where permitted (as on the robot), else normal scheduling
    svc = std::make_unique<RobotService>(o);
    std::string msg;
    EXPECT_TRUE(svc->start(msg)) << msg;
    AccessConfig a;
    a.control_token = kCtl;
    a.monitor_token = kMon;
    a.limits.max_errors = 3;
    a.limits.max_message_bytes = 4096;
    srv = std::make_unique<Server>(*svc, a);
    EXPECT_TRUE(srv->listen("127.0.0.1", 0, msg)) << msg;
    th = std::thread([this] { srv->run(quit); });
  }
  ~Harness() {
    quit = true;
    th.join();
    svc->stop();
  }
};

struct Conn {
  int fd = -1;
  explicit Conn(int port) {
    fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<std::uint16_t>(port));
    inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
    EXPECT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
  }
  ~Conn() { close(); }
  void close() {
    if (fd >= 0) ::close(fd);
    fd = -1;
  }
  void raw(const std::string& b) { ASSERT_EQ(::send(fd, b.data(), b.size(), MSG_NOSIGNAL), (ssize_t)b.size()); }
  void send(const std::string& json) {
    const std::uint32_t n = static_cast<std::uint32_t>(json.size());
    raw(std::string{char(n >> 24), char(n >> 16), char(n >> 8), char(n)} + json);
  }
  bool read_exact(char* p, std::size_t n, int timeout_ms) {
    std::size_t got = 0;
    while (got < n) {
      pollfd pf{fd, POLLIN, 0};
      if (::poll(&pf, 1, timeout_ms) <= 0) return false;
      const ssize_t k = ::recv(fd, p + got, n - got, 0);
      if (k <= 0) return false;
      got += static_cast<std::size_t>(k);
    }
    return true;
  }
  /// Next frame, or a null Json if the connection closed / timed out.
  Json recv(int timeout_ms = 3000) {
    unsigned char h[4];
    if (!read_exact(reinterpret_cast<char*>(h), 4, timeout_ms)) return Json();
    const std::uint32_t n = (std::uint32_t{h[0]} << 24) | (h[1] << 16) | (h[2] << 8) | h[3];
    std::string b(n, '\0');
    if (!read_exact(b.data(), n, timeout_ms)) return Json();
    return Json::parse(b);
  }
  /// Next non-telemetry frame.
  Json reply(int timeout_ms = 3000) {
    while (true) {
      Json j = recv(timeout_ms);
      if (j.is_null() || !j.find("type") || j.find("type")->str() != "telemetry") return j;
    }
  }
  bool closed_by_peer(int timeout_ms = 3000) {
    char c;
    pollfd pf{fd, POLLIN, 0};
    while (::poll(&pf, 1, timeout_ms) > 0) {
      const ssize_t k = ::recv(fd, &c, 1, 0);
      if (k <= 0) return true;
    }
    return false;
  }
  Json hello(const char* role, const char* token) {
    send(std::string("{\"type\":\"hello\",\"protocol\":1,\"role\":\"") + role + "\",\"token\":\"" + token + "\"}");
    return reply();
  }
};

std::string type_of(const Json& j) { return j.find("type") ? j.find("type")->str() : "<none>"; }
std::string code_of(const Json& j) { return j.find("code") ? j.find("code")->str() : "<none>"; }

Json status(Conn& c) {
  c.send("{\"type\":\"status\",\"id\":99}");
  const Json r = c.reply();
  return r.find("status") ? *r.find("status") : Json();
}
}  // namespace

TEST(Server, ConstantTimeCompare) {
  EXPECT_TRUE(constant_time_equal("abc", "abc"));
  EXPECT_FALSE(constant_time_equal("abc", "abd"));
  EXPECT_FALSE(constant_time_equal("abc", "abcd"));
  EXPECT_FALSE(constant_time_equal("", "a"));
}

TEST(Server, RolesAndPermissions) {
  Harness h;
  Conn mon(h.srv->port());
  Json w = mon.hello("monitor", kMon);
  ASSERT_EQ(type_of(w), "welcome");
  EXPECT_EQ(w.find("ring")->find("sensors")->array().size(), 5u);
  // A monitor may read ...
  ASSERT_TRUE(status(mon).find("mode"));
  EXPECT_EQ(status(mon).find("mode")->str(), "idle");
  // ... but not drive (each on its own connection: refusals count toward the error limit).
  for (const char* t : {"run", "stop", "estop", "gains", "fault", "clear_stop"}) {
    Conn m(h.srv->port());
    ASSERT_EQ(type_of(m.hello("monitor", kMon)), "welcome");
    m.send(std::string("{\"type\":\"") + t + "\",\"id\":7}");
    const Json r = m.reply();
    EXPECT_EQ(code_of(r), "forbidden") << t;
    EXPECT_EQ(r.find("id")->number(), 7) << t;
  }
  // One control client at most.
  Conn ctl(h.srv->port());
  EXPECT_EQ(type_of(ctl.hello("control", kCtl)), "welcome");
  Conn ctl2(h.srv->port());
  EXPECT_EQ(code_of(ctl2.hello("control", kCtl)), "control_busy");
  EXPECT_TRUE(ctl2.closed_by_peer());
  // The control client drives.
  ctl.send("{\"type\":\"run\",\"id\":1,\"waypoints\":[[0,0],[1,0]],\"speed_mps\":0.1}");
  Json r = ctl.reply();
  ASSERT_EQ(type_of(r), "reply") << r.dump();
  EXPECT_EQ(r.find("id")->number(), 1);
  for (int i = 0; i < 100 && status(ctl).find("mode")->str() != "tracking"; ++i) std::this_thread::sleep_for(10ms);
  EXPECT_EQ(status(mon).find("mode")->str(), "tracking");
  ctl.send("{\"type\":\"gains\",\"id\":2,\"pi\":{\"kp\":0.05,\"ki\":0.3}}");
  EXPECT_EQ(type_of(ctl.reply()), "reply");
  ctl.send("{\"type\":\"gains\",\"id\":3,\"pi\":{\"kp\":-1}}");
  r = ctl.reply();
  EXPECT_EQ(code_of(r), "bad_request");
  EXPECT_NE(r.find("message")->str().find("kp"), std::string::npos);
  ctl.send("{\"type\":\"estop\",\"id\":4}");
  EXPECT_EQ(type_of(ctl.reply()), "reply");
  for (int i = 0; i < 100 && status(ctl).find("mode")->str() != "emergency_stop"; ++i) std::this_thread::sleep_for(10ms);
  EXPECT_EQ(status(mon).find("mode")->str(), "emergency_stop");
  EXPECT_NEAR(status(mon).find("gains")->find("pi")->find("kp")->number(), 0.05, 1e-12);
}

TEST(Server, WrongTokenAndProtocolAreRefused) {
  Harness h;
  {
    Conn c(h.srv->port());
    EXPECT_EQ(code_of(c.hello("control", kMon)), "auth_failed");  // the other role's token
    EXPECT_TRUE(c.closed_by_peer());
  }
  {
    Conn c(h.srv->port());
    EXPECT_EQ(code_of(c.hello("admin", kCtl)), "auth_failed");
  }
  {
    Conn c(h.srv->port());
    c.send("{\"type\":\"hello\",\"protocol\":2,\"role\":\"monitor\",\"token\":\"x\"}");
    EXPECT_EQ(code_of(c.reply()), "unsupported_protocol");
  }
  {
    Conn c(h.srv->port());
    c.send("{\"type\":\"status\"}");  // before hello
    EXPECT_EQ(code_of(c.reply()), "not_authenticated");
    EXPECT_TRUE(c.closed_by_peer());
  }
  // The server still serves.
  Conn ok(h.srv->port());
  EXPECT_EQ(type_of(ok.hello("monitor", kMon)), "welcome");
}

TEST(Server, GarbageOversizedAndRepeatedErrors) {
  Harness h;
  {  // oversized frame: error reply, then closed (the stream cannot be resynchronised)
    Conn c(h.srv->port());
    ASSERT_EQ(type_of(c.hello("monitor", kMon)), "welcome");
    c.raw(std::string("\x00\x01\x00\x00", 4));  // 65536 > 4096
    EXPECT_EQ(code_of(c.reply()), "bad_frame");
    EXPECT_TRUE(c.closed_by_peer());
  }
  {  // random bytes before hello
    Conn c(h.srv->port());
    c.raw(std::string("\x00\x00\x00\x05garbage-and-more", 20));
    EXPECT_EQ(code_of(c.reply()), "bad_json");
    EXPECT_TRUE(c.closed_by_peer());
  }
  {  // malformed messages after hello: an error each, closed at the limit (3)
    Conn c(h.srv->port());
    ASSERT_EQ(type_of(c.hello("monitor", kMon)), "welcome");
    c.send("{not json");
    EXPECT_EQ(code_of(c.reply()), "bad_json");
    c.send("[1,2]");
    EXPECT_EQ(code_of(c.reply()), "bad_request");
    c.send("{\"type\":\"nope\"}");
    EXPECT_EQ(code_of(c.reply()), "unknown_type");
    EXPECT_EQ(code_of(c.reply()), "too_many_errors");
    EXPECT_TRUE(c.closed_by_peer());
  }
  Conn ok(h.srv->port());
  EXPECT_EQ(type_of(ok.hello("monitor", kMon)), "welcome");
}

TEST(Server, ControlDisconnectMidRunStopsTheRobotAndServerKeepsServing) {
  Harness h;
  Conn mon(h.srv->port());
  ASSERT_EQ(type_of(mon.hello("monitor", kMon)), "welcome");
  {
    Conn ctl(h.srv->port());
    ASSERT_EQ(type_of(ctl.hello("control", kCtl)), "welcome");
    ctl.send("{\"type\":\"run\",\"id\":1,\"waypoints\":[[0,0],[10,0]]}");
    ASSERT_EQ(type_of(ctl.reply()), "reply");
    for (int i = 0; i < 200 && status(mon).find("mode")->str() != "tracking"; ++i) std::this_thread::sleep_for(10ms);
    ASSERT_EQ(status(mon).find("mode")->str(), "tracking");
  }  // abrupt close
  Json st;
  for (int i = 0; i < 200; ++i) {
    st = status(mon);
    if (st.find("mode")->str() == "emergency_stop") break;
    std::this_thread::sleep_for(10ms);
  }
  EXPECT_EQ(st.find("mode")->str(), "emergency_stop");
  EXPECT_EQ(st.find("control_lost")->number(), 1);
  // Motors off: the duties are zero once the stop has acted.
  EXPECT_EQ(st.find("duty")->array()[0].number(), 0.0);
  // A new control client can take over and drive again.
  Conn ctl(h.srv->port());
  ASSERT_EQ(type_of(ctl.hello("control", kCtl)), "welcome");
  ctl.send("{\"type\":\"run\",\"id\":2,\"waypoints\":[[0,0],[1,0]]}");
  EXPECT_EQ(type_of(ctl.reply()), "reply");
}

TEST(Server, WatchdogStopsTheMotorsWhenControlGoesSilent) {
  Harness h(20.0, 0.3);
  Conn ctl(h.srv->port());
  ASSERT_EQ(type_of(ctl.hello("control", kCtl)), "welcome");
  ctl.send("{\"type\":\"run\",\"id\":1,\"waypoints\":[[0,0],[20,0]]}");
  ASSERT_EQ(type_of(ctl.reply()), "reply");
  std::this_thread::sleep_for(100ms);
  Conn mon(h.srv->port());
  ASSERT_EQ(type_of(mon.hello("monitor", kMon)), "welcome");
  EXPECT_EQ(status(mon).find("mode")->str(), "tracking");
  std::this_thread::sleep_for(600ms);  // silence > 0.3 s
  const Json st = status(mon);
  EXPECT_EQ(st.find("mode")->str(), "emergency_stop");
  EXPECT_EQ(st.find("watchdog_trips")->number(), 1);
}

TEST(Server, FiftyMonitorsWhileTheLoopKeepsItsPeriod) {
  // 10x accelerated: 5 ms loop period.  50 monitors at 20 Hz = 1000 telemetry frames/s.
  Harness h(10.0);
  // Baseline without monitors: this VM's 2 shared vCPUs lose whole periods to steal time
  // (README, loop jitter), so the loaded rate is compared with the idle one, not only with 10.
  Conn probe0(h.srv->port());
  ASSERT_EQ(type_of(probe0.hello("monitor", kMon)), "welcome");
  const Json z0 = status(probe0);
  const auto w0 = std::chrono::steady_clock::now();
  std::this_thread::sleep_for(1s);
  const Json z1 = status(probe0);
  const double base_rate = (z1.find("t_s")->number() - z0.find("t_s")->number()) /
                           std::chrono::duration<double>(std::chrono::steady_clock::now() - w0).count();
  std::vector<std::unique_ptr<Conn>> mons;
  for (int i = 0; i < 50; ++i) {
    mons.push_back(std::make_unique<Conn>(h.srv->port()));
    ASSERT_EQ(type_of(mons.back()->hello("monitor", kMon)), "welcome") << i;
    mons.back()->send("{\"type\":\"subscribe\",\"id\":1,\"rate_hz\":20}");
  }
  Conn probe(h.srv->port());
  ASSERT_EQ(type_of(probe.hello("monitor", kMon)), "welcome");
  const Json a = status(probe);
  const auto t0 = std::chrono::steady_clock::now();
  int frames = 0;
  while (std::chrono::steady_clock::now() - t0 < 2s) {
    for (auto& m : mons) {
      pollfd pf{m->fd, POLLIN, 0};
      if (::poll(&pf, 1, 0) > 0 && type_of(m->recv(100)) == "telemetry") ++frames;
    }
  }
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const Json b = status(probe);
  const double sim_rate = (b.find("t_s")->number() - a.find("t_s")->number()) / wall;
  const double cycles = b.find("loop")->find("cycles")->number() - a.find("loop")->find("cycles")->number();
  const double overruns = b.find("loop")->find("overruns")->number() - a.find("loop")->find("overruns")->number();
  std::printf("50 monitors: %d telemetry frames in %.2f s; sim rate %.2f x (no monitors: %.2f x, "
              "nominal 10); %g cycles, %g overruns; max wake-up latency %.0f us\n", frames, wall,
              sim_rate, base_rate, cycles, overruns, b.find("loop")->find("latency_max_us")->number());
  EXPECT_GT(frames, 50 * 20 * 1.5);          // most of the 2 s x 20 Hz x 50 frames arrived
  EXPECT_GT(sim_rate, 8.5);                  // at most 15 % of the periods lost
  EXPECT_LT(overruns, 0.05 * cycles);        // fewer than 5 % of the wake-ups a period late
  // The cost relative to the idle rate (base_rate) is printed, not asserted: on this 2-core VM it moved
  // from 0 % to 10 % with the load of other processes (a benchmark figure, not a contract).
}
