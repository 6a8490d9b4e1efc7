// The network server with real sockets on loopback: roles and permissions, wrong tokens,
// garbage bytes, oversized frames, the error limit, abrupt disconnects mid-run (the robot stops,
// the server keeps serving), the watchdog, 50 monitors while the loop keeps its period, and 200
// idle connections that never say hello while monitors and the control client still get in.
#include <gtest/gtest.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <fcntl.h>
#include <poll.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <memory>
#include <thread>
#include <vector>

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

std::string type_of(const Json& j) { const Json* t = member(j, "type"); return t && t->is_string() ? t->get<std::string>() : "<none>"; }
std::string code_of(const Json& j) { const Json* t = member(j, "code"); return t && t->is_string() ? t->get<std::string>() : "<none>"; }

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
    return parse_json(b);
  }
  /// Next non-telemetry frame.
  Json reply(int timeout_ms = 3000) {
    while (true) {
      Json j = recv(timeout_ms);
      if (type_of(j) != "telemetry") return j;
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


Json status(Conn& c) {
  c.send("{\"type\":\"status\",\"id\":99}");
  const Json r = c.reply();
  return member(r, "status") ? *member(r, "status") : Json();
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
  EXPECT_EQ(w.at("ring").at("sensors").size(), 5u);
  // A monitor may read ...
  ASSERT_TRUE(status(mon).contains("mode"));
  EXPECT_EQ(status(mon).at("mode").get<std::string>(), "idle");
  // ... but not drive (each on its own connection: refusals count toward the error limit).
  for (const char* t : {"run", "stop", "estop", "gains", "fault", "clear_stop"}) {
    Conn m(h.srv->port());
    ASSERT_EQ(type_of(m.hello("monitor", kMon)), "welcome");
    m.send(std::string("{\"type\":\"") + t + "\",\"id\":7}");
    const Json r = m.reply();
    EXPECT_EQ(code_of(r), "forbidden") << t;
    EXPECT_EQ(r.at("id").get<double>(), 7) << t;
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
  EXPECT_EQ(r.at("id").get<double>(), 1);
  for (int i = 0; i < 100 && status(ctl).at("mode").get<std::string>() != "tracking"; ++i) std::this_thread::sleep_for(10ms);
  EXPECT_EQ(status(mon).at("mode").get<std::string>(), "tracking");
  ctl.send("{\"type\":\"gains\",\"id\":2,\"pi\":{\"kp\":0.05,\"ki\":0.3}}");
  EXPECT_EQ(type_of(ctl.reply()), "reply");
  ctl.send("{\"type\":\"gains\",\"id\":3,\"pi\":{\"kp\":-1}}");
  r = ctl.reply();
  EXPECT_EQ(code_of(r), "bad_request");
  EXPECT_NE(r.at("message").get<std::string>().find("kp"), std::string::npos);
  ctl.send("{\"type\":\"estop\",\"id\":4}");
  EXPECT_EQ(type_of(ctl.reply()), "reply");
  for (int i = 0; i < 100 && status(ctl).at("mode").get<std::string>() != "emergency_stop"; ++i) std::this_thread::sleep_for(10ms);
  EXPECT_EQ(status(mon).at("mode").get<std::string>(), "emergency_stop");
  EXPECT_NEAR(status(mon).at("gains").at("pi").at("kp").get<double>(), 0.05, 1e-12);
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
    for (int i = 0; i < 200 && status(mon).at("mode").get<std::string>() != "tracking"; ++i) std::this_thread::sleep_for(10ms);
    ASSERT_EQ(status(mon).at("mode").get<std::string>(), "tracking");
  }  // abrupt close
  Json st;
  for (int i = 0; i < 200; ++i) {
    st = status(mon);
    if (st.at("mode").get<std::string>() == "emergency_stop") break;
    std::this_thread::sleep_for(10ms);
  }
  EXPECT_EQ(st.at("mode").get<std::string>(), "emergency_stop");
  EXPECT_EQ(st.at("control_lost").get<double>(), 1);
  // Motors off: the duties are zero once the stop has acted.
  EXPECT_EQ(st.at("duty")[0].get<double>(), 0.0);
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
  EXPECT_EQ(status(mon).at("mode").get<std::string>(), "tracking");
  std::this_thread::sleep_for(600ms);  // silence > 0.3 s
  const Json st = status(mon);
  EXPECT_EQ(st.at("mode").get<std::string>(), "emergency_stop");
  EXPECT_EQ(st.at("watchdog_trips").get<double>(), 1);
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
  const double base_rate = (z1.at("t_s").get<double>() - z0.at("t_s").get<double>()) /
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
  const double sim_rate = (b.at("t_s").get<double>() - a.at("t_s").get<double>()) / wall;
  const double cycles = b.at("loop").at("cycles").get<double>() - a.at("loop").at("cycles").get<double>();
  const double overruns = b.at("loop").at("overruns").get<double>() - a.at("loop").at("overruns").get<double>();
  std::printf("50 monitors: %d telemetry frames in %.2f s; sim rate %.2f x (no monitors: %.2f x, "
              "nominal 10); %g cycles, %g overruns; max wake-up latency %.0f us\n", frames, wall,
              sim_rate, base_rate, cycles, overruns, b.at("loop").at("latency_max_us").get<double>());
  EXPECT_GT(frames, 50 * 20 * 1.5);          // most of the 2 s x 20 Hz x 50 frames arrived
  EXPECT_GT(sim_rate, 8.5);                  // at most 15 % of the periods lost
  EXPECT_LT(overruns, 0.05 * cycles);        // fewer than 5 % of the wake-ups a period late
  // The cost relative to the idle rate (base_rate) is printed, not asserted: on this 2-core VM it moved
  // from 0 % to 10 % with the load of other processes (a benchmark figure, not a contract).
}

namespace {
// A non-blocking connect to 127.0.0.1:port that must complete within timeout_ms; -1 otherwise.
int connect_idle(int port, int timeout_ms) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
  if (fd < 0) return -1;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    pollfd pf{fd, POLLOUT, 0};
    int err = 0;
    socklen_t len = sizeof err;
    if (errno != EINPROGRESS || ::poll(&pf, 1, timeout_ms) != 1 ||
        getsockopt(fd, SOL_SOCKET, SO_ERROR, &err, &len) != 0 || err != 0) {
      ::close(fd);
      return -1;
    }
  }
  return fd;
}
}  // namespace

TEST(Server, IdleConnectionsCannotStarveMonitorsOrControl) {
  // 200 connections that never say hello (the attack of issue 17: 64 of them used to fill every
  // client slot for the 5 s hello timeout).  The attacker keeps all 200 open: each one the server
  // drops is reopened within 50 ms (bounded: 6 s and 20000 reconnects).
  constexpr int kIdle = 200;
  rlimit rl{};
  ASSERT_EQ(getrlimit(RLIMIT_NOFILE, &rl), 0);
  const rlim_t need = 1024;  // 200 attacker + 32 pending + monitors, both ends, and the rest
  if (rl.rlim_cur < need) {
    rl.rlim_cur = std::min<rlim_t>(need, rl.rlim_max);
    setrlimit(RLIMIT_NOFILE, &rl);
    getrlimit(RLIMIT_NOFILE, &rl);
  }
  if (rl.rlim_cur < 600) GTEST_SKIP() << "ulimit -n is " << rl.rlim_cur << ", the test needs 600";
  Harness h(10.0);  // 10x accelerated: the 5 ms loop period of the 50-monitor test
  const int port = h.srv->port();
  std::atomic<bool> stop{false};
  std::atomic<int> open_now{0};
  std::atomic<long> reconnects{0};
  std::thread attacker([&] {
    std::vector<int> fds(kIdle, -1);
    const auto t_end = std::chrono::steady_clock::now() + 6s;
    while (!stop && std::chrono::steady_clock::now() < t_end && reconnects < 20000) {
      int n = 0;
      for (int& fd : fds) {
        if (fd >= 0) {  // dropped by the server (EOF, or its error frame)?
          pollfd pf{fd, POLLIN, 0};
          char b[256];
          if (::poll(&pf, 1, 0) > 0 && ::recv(fd, b, sizeof b, 0) >= 0) {
            ::close(fd);
            fd = -1;
          }
        }
        if (fd < 0) {
          fd = connect_idle(port, 100);
          ++reconnects;
        }
        n += fd >= 0;
      }
      open_now = n;
      std::this_thread::sleep_for(50ms);
    }
    for (int fd : fds)
      if (fd >= 0) ::close(fd);
  });
  for (int i = 0; i < 100 && open_now < kIdle; ++i) std::this_thread::sleep_for(10ms);
  ASSERT_EQ(open_now.load(), kIdle) << "the attacker could not open its connections";

  // Monitors come and go: each is answered (welcome, then a status) within 1 s of its connect.
  double worst_s = 0;
  std::vector<std::unique_ptr<Conn>> kept;
  for (int i = 0; i < 10; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    // A monitor whose hello the server has not read before 32 newer connections arrive is the oldest
    // pending one and is evicted (server_full), as the policy says; a client then reconnects. Within the
    // same 1 s from its first connect (CI flake 2026-12-22: monitor 5 evicted under load).
    std::unique_ptr<Conn> m;
    std::string got;
    int attempts = 0;
    do {
      m = std::make_unique<Conn>(port);
      got = type_of(m->hello("monitor", kMon));
      ++attempts;
    } while (got != "welcome" && std::chrono::steady_clock::now() - t0 < 1s);
    ASSERT_EQ(got, "welcome") << "monitor " << i << " after " << attempts << " connects";
    const Json st = status(*m);
    const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    ASSERT_TRUE(st.contains("mode")) << "monitor " << i;
    worst_s = std::max(worst_s, dt);
    EXPECT_LT(dt, 1.0) << "monitor " << i;
    if (i % 2 == 0) kept.push_back(std::move(m));
    std::this_thread::sleep_for(50ms);
  }
  // The one control client gets in too, and drives.
  Conn ctl(port);
  ASSERT_EQ(type_of(ctl.hello("control", kCtl)), "welcome");
  ctl.send("{\"type\":\"run\",\"id\":1,\"waypoints\":[[0,0],[10,0]]}");
  ASSERT_EQ(type_of(ctl.reply()), "reply");

  // The control loop keeps its period while the attack goes on (the 50-monitor test's bounds).
  Conn& probe = *kept.front();
  const Json a = status(probe);
  const auto t0 = std::chrono::steady_clock::now();
  while (std::chrono::steady_clock::now() - t0 < 2s) {
    ctl.send("{\"type\":\"ping\"}");  // the control watchdog
    ASSERT_EQ(type_of(ctl.reply()), "pong");
    std::this_thread::sleep_for(100ms);
  }
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const Json b = status(probe);
  const int idle_open = open_now.load();
  stop = true;
  attacker.join();
  const double sim_rate = (b.at("t_s").get<double>() - a.at("t_s").get<double>()) / wall;
  const double cycles = b.at("loop").at("cycles").get<double>() - a.at("loop").at("cycles").get<double>();
  const double overruns =
      b.at("loop").at("overruns").get<double>() - a.at("loop").at("overruns").get<double>();
  const Server::Stats s = h.srv->stats();
  std::printf("%d idle connections held open (%ld connects, %ld evicted, %ld hello timeouts); "
              "10 monitors answered, slowest %.3f s; sim rate %.2f x (nominal 10), %g cycles, "
              "%g overruns; pending %d, monitors %d\n",
              idle_open, reconnects.load(), s.evicted, s.hello_timeouts, worst_s, sim_rate, cycles,
              overruns, b.at("clients").at("pending").get<int>(), b.at("clients").at("monitors").get<int>());
  EXPECT_EQ(b.at("mode").get<std::string>(), "tracking");
  EXPECT_LE(b.at("clients").at("pending").get<int>(), 32);
  EXPECT_GT(s.evicted, 0);               // the cap did its work
  EXPECT_GT(sim_rate, 8.5);              // at most 15 % of the periods lost
  EXPECT_LT(overruns, 0.05 * cycles);    // fewer than 5 % of the wake-ups a period late
}

TEST(Server, PendingCapEvictsTheOldestAndMonitorSlotsAreTheirOwn) {
  // Small limits to see each rule: 3 pending slots, 2 monitor slots.
  ServiceOptions o;
  o.time_scale = 20.0;
  o.ctrl = ControllerConfig::thesis_defaults();
  o.sim.robot = o.ctrl.robot;
  RobotService svc(o);
  std::string msg;
  ASSERT_TRUE(svc.start(msg)) << msg;
  AccessConfig cfg;
  cfg.control_token = kCtl;
  cfg.monitor_token = kMon;
  cfg.limits.max_pending = 3;
  cfg.limits.max_monitors = 2;
  cfg.limits.hello_timeout_s = 0.5;
  Server srv(svc, cfg);
  ASSERT_TRUE(srv.listen("127.0.0.1", 0, msg)) << msg;
  std::atomic<bool> quit{false};
  std::thread th([&] { srv.run(quit); });
  {
    Conn p1(srv.port());
    std::this_thread::sleep_for(30ms);
    Conn p2(srv.port()), p3(srv.port());
    std::this_thread::sleep_for(30ms);
    Conn p4(srv.port());  // the 4th pending connection pushes out the oldest (p1)
    EXPECT_EQ(code_of(p1.recv(1000)), "server_full");
    EXPECT_TRUE(p1.closed_by_peer(1000));
    // The hello deadline closes the silent ones (p2..p4).
    EXPECT_EQ(code_of(p2.recv(2000)), "auth_timeout");
    EXPECT_TRUE(p2.closed_by_peer(1000));
    EXPECT_EQ(code_of(p4.recv(2000)), "auth_timeout");
    // Monitors: the two slots, then server_full (pending connections never count against them).
    Conn m1(srv.port());
    EXPECT_EQ(type_of(m1.hello("monitor", kMon)), "welcome");
    Conn m2(srv.port());
    EXPECT_EQ(type_of(m2.hello("monitor", kMon)), "welcome");
    Conn m3(srv.port());
    EXPECT_EQ(code_of(m3.hello("monitor", kMon)), "server_full");
    // The control client has its own slot.
    Conn c(srv.port());
    EXPECT_EQ(type_of(c.hello("control", kCtl)), "welcome");
    // A monitor slot freed is a slot again.
    m1.close();
    std::this_thread::sleep_for(50ms);
    Conn m4(srv.port());
    EXPECT_EQ(type_of(m4.hello("monitor", kMon)), "welcome");
    const Json st = status(m4);
    EXPECT_EQ(st.at("clients").at("monitors").get<int>(), 2);
    EXPECT_TRUE(st.at("clients").at("control").get<bool>());
  }
  EXPECT_GE(srv.stats().evicted, 1);
  EXPECT_GE(srv.stats().hello_timeouts, 3);
  quit = true;
  th.join();
  svc.stop();
}

TEST(Json, ProtocolRulesOnTopOfNlohmann) {
  const std::string deep16 = std::string(16, '[') + std::string(16, ']');
  const std::string deep17 = std::string(17, '[') + std::string(17, ']');
  EXPECT_NO_THROW(parse_json(deep16));
  EXPECT_THROW(parse_json(deep17), JsonError);
  EXPECT_THROW(parse_json("{\"a\":1e999}"), JsonError);             // no infinity in JSON
  EXPECT_THROW(parse_json("\"\xff\""), JsonError);                  // invalid UTF-8
  EXPECT_THROW(parse_json("{\"a\":1} x"), JsonError);               // trailing bytes
  try {
    parse_json("{\"type\":}");
    ADD_FAILURE();
  } catch (const JsonError& e) {
    EXPECT_EQ(std::string(e.what()).rfind("JSON at byte 9: ", 0), 0u) << e.what();
  }
  Json j;
  j["z"] = std::nan("");
  j["a"] = std::string("caf\xc3");  // cut UTF-8 (an error text may quote a client's bytes)
  j["n"] = 5;
  j["x"] = 0.05;
  EXPECT_EQ(dump_json(j), "{\"a\":\"caf\xef\xbf\xbd\",\"n\":5,\"x\":0.05,\"z\":null}");
}
