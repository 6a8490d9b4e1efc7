#include "robot/app.hpp"

#include <cmath>
#include <cstdlib>
#include <iomanip>
#include <stdexcept>

#ifdef ROBOT_HAVE_COMEDI
#include "robot/comedi_hal.hpp"
#endif
#include <atomic>
#include <csignal>

#include "robot/controller.hpp"
#include "robot/robot_service.hpp"
#include "robot/server.hpp"
#include "robot/rt_loop.hpp"
#include "robot/sim_runner.hpp"

namespace robot {

std::string usage() {
  return "usage: robot-server --sim [--realtime] [--duration S] [--seed N] [--speed M_PER_S]\n"
         "                    [--pose-fix-period S] [--no-monitoring]\n"
         "                    [--fault KIND:WHEEL:TIME_S[:MAGNITUDE]]...\n"
         "       robot-server --comedi /dev/comediN [--duration S] [--speed M_PER_S]\n"
         "       robot-server --sim --serve --access FILE [--listen HOST:PORT] [--time-scale X]\n"
         "                    [--world FILE | --sonar-serial DEV] [--record-dir DIR] [--watchdog S]\n"
         "                    [--world FILE --board-feed FIFO --sonar-serial DEV]  (board in the loop)\n"
         "                    [--start-pose X,Y,YAW] [--seed N] [--pose-fix-period S]\n"
         "  KIND: radius_loss | motor_failure | encoder_stuck | bumper;  WHEEL: left | right\n";
}

namespace {
double parse_double(const std::string& opt, const std::string& v, double lo, double hi) {
  char* end = nullptr;
  const double x = std::strtod(v.c_str(), &end);
  if (v.empty() || *end != '\0' || !std::isfinite(x))
    throw std::invalid_argument("option " + opt + ": '" + v + "' is not a number");
  if (x < lo || x > hi)
    throw std::invalid_argument("option " + opt + ": " + v + " outside [" + std::to_string(lo) +
                                ", " + std::to_string(hi) + "]");
  return x;
}

SimFault parse_fault(const std::string& v) {
  std::vector<std::string> f;
  std::size_t a = 0;
  while (true) {
    const std::size_t b = v.find(':', a);
    f.push_back(v.substr(a, b == std::string::npos ? std::string::npos : b - a));
    if (b == std::string::npos) break;
    a = b + 1;
  }
  if (f.size() < 3 || f.size() > 4)
    throw std::invalid_argument("option --fault: '" + v + "' must be KIND:WHEEL:TIME_S[:MAGNITUDE]");
  SimFault s;
  if (f[0] == "radius_loss") s.type = FaultType::kRadiusLoss, s.magnitude = 0.10;
  else if (f[0] == "motor_failure") s.type = FaultType::kMotorFailure, s.magnitude = 1.0;
  else if (f[0] == "encoder_stuck") s.type = FaultType::kEncoderStuck;
  else if (f[0] == "bumper") s.type = FaultType::kBumperContact;
  else
    throw std::invalid_argument("option --fault: kind '" + f[0] +
                                "' is not one of radius_loss, motor_failure, encoder_stuck, bumper");
  if (f[1] == "left") s.wheel = 0;
  else if (f[1] == "right") s.wheel = 1;
  else throw std::invalid_argument("option --fault: wheel '" + f[1] + "' is not left or right");
  s.start_s = parse_double("--fault TIME_S", f[2], 0, 1e6);
  if (f.size() == 4) s.magnitude = parse_double("--fault MAGNITUDE", f[3], 0, 1);
  return s;
}
}  // namespace

AppOptions parse_args(int argc, const char* const* argv) {
  AppOptions o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw std::invalid_argument("option " + a + ": needs a value");
      return argv[++i];
    };
    if (a == "--sim") o.sim = true;
    else if (a == "--realtime") o.realtime = true;
    else if (a == "--no-monitoring") o.monitoring = false;
    else if (a == "--help" || a == "-h") o.help = true;
    else if (a == "--comedi") o.comedi_device = value();
    else if (a == "--serve") o.serve = true;
    else if (a == "--access") o.access_file = value();
    else if (a == "--world") o.world_file = value();
    else if (a == "--sonar-serial") o.sonar_serial = value();
    else if (a == "--board-feed") o.board_feed = value();
    else if (a == "--record-dir") o.record_dir = value();
    else if (a == "--time-scale") o.time_scale = parse_double(a, value(), 0.01, 1000);
    else if (a == "--watchdog") o.watchdog_s = parse_double(a, value(), 0.05, 3600);
    else if (a == "--listen") {
      const std::string v = value();
      const std::size_t c = v.rfind(':');
      if (c == std::string::npos || c == 0)
        throw std::invalid_argument("option --listen: '" + v + "' must be HOST:PORT");
      o.listen_host = v.substr(0, c);
      o.listen_port = static_cast<int>(parse_double(a + " PORT", v.substr(c + 1), 0, 65535));
    } else if (a == "--start-pose") {
      const std::string v = value();
      std::size_t p0 = 0;
      for (int k = 0; k < 3; ++k) {
        const std::size_t p1 = k < 2 ? v.find(',', p0) : v.size();
        if (p1 == std::string::npos)
          throw std::invalid_argument("option --start-pose: '" + v + "' must be X,Y,YAW");
        o.start_pose[k] = parse_double(a, v.substr(p0, p1 - p0), -1e4, 1e4);
        p0 = p1 + 1;
      }
    }
    else if (a == "--duration") o.duration_s = parse_double(a, value(), 0.05, 1e6);
    else if (a == "--speed") o.speed_mps = parse_double(a, value(), 0.01, 0.5);
    else if (a == "--pose-fix-period") o.pose_fix_period_s = parse_double(a, value(), 0, 3600);
    else if (a == "--seed") o.seed = static_cast<unsigned long long>(parse_double(a, value(), 0, 1e15));
    else if (a == "--fault") {
      if (o.faults.size() >= static_cast<std::size_t>(SimParams::kMaxFaults))
        throw std::invalid_argument("option --fault: at most " +
                                    std::to_string(SimParams::kMaxFaults) + " faults");
      o.faults.push_back(parse_fault(value()));
    } else {
      throw std::invalid_argument("unknown option '" + a + "'");
    }
  }
  if (!o.help && o.sim == !o.comedi_device.empty())
    throw std::invalid_argument("exactly one of --sim or --comedi DEV is required");
  if (o.serve && !o.sim) throw std::invalid_argument("option --serve: needs --sim (the DAQ server is not built)");
  if (o.serve && o.access_file.empty()) throw std::invalid_argument("option --serve: needs --access FILE");
  if (!o.board_feed.empty() && (!o.sim || o.world_file.empty() || o.sonar_serial.empty()))
    throw std::invalid_argument(
        "option --board-feed: needs --sim, --world FILE (the true ranges) and --sonar-serial DEV "
        "(the board's answer)");
  if (o.board_feed.empty() && !o.world_file.empty() && !o.sonar_serial.empty())
    throw std::invalid_argument(
        "options --world and --sonar-serial: give one sonar source (or both with --board-feed)");
  return o;
}

namespace {
void print_faults(const RobotController& c, std::ostream& out) {
  if (c.fault_count() == 0) out << "faults detected: none\n";
  for (std::size_t i = 0; i < c.fault_count(); ++i) {
    const FaultEvent& e = c.fault(i);
    out << "fault detected: " << hypothesis_kind_name(e.kind) << " "
        << (e.wheel == 0 ? "left" : "right") << "  detected at " << e.t_detect_s
        << " s, isolated at " << e.t_isolate_s << " s, action: " << e.action << "\n";
  }
}

void print_loop(const LoopStats& ls, std::ostream& out) {
  out << ls.warnings;
  out << "loop: " << ls.cycles << " cycles, " << ls.overruns << " overruns, "
      << (ls.realtime ? "SCHED_FIFO" : "normal scheduling") << "\n"
      << "wake-up latency [us]: min " << ls.latency_us.min << " mean " << ls.latency_us.mean
      << " p99 " << ls.latency_us.p99 << " max " << ls.latency_us.max << "\n";
}
}  // namespace

namespace {
std::atomic<bool> g_quit{false};
void on_signal(int) { g_quit = true; }

int run_server(const AppOptions& o, std::ostream& out, std::ostream& err) {
  AccessConfig access;
  try {
    access = load_access_config(o.access_file);
  } catch (const std::exception& e) {
    err << e.what() << "\n";
    return 64;
  }
  ServiceOptions so;
  so.time_scale = o.time_scale;
  so.ctrl = ControllerConfig::thesis_defaults();
  so.ctrl.monitoring = o.monitoring;
  const double d = so.ctrl.robot.offset_d_m;
  // The controller and the plant work on P; --start-pose gives the axle midpoint A.
  const double p0[3] = {o.start_pose[0] + d * std::cos(o.start_pose[2]),
                        o.start_pose[1] + d * std::sin(o.start_pose[2]), o.start_pose[2]};
  for (int i = 0; i < 3; ++i) so.ctrl.initial_pose[i] = so.sim.initial_pose[i] = p0[i];
  so.sim.robot = so.ctrl.robot;
  so.sim.seed = o.seed;
  so.sim.encoder_noise_std_counts = 0.5;
  so.sim.slip_noise_std = 0.002;
  so.sim.pose_fix_period_s = o.pose_fix_period_s;
  for (std::size_t i = 0; i < o.faults.size(); ++i) so.sim.faults[i] = o.faults[i];
  so.world_path = o.world_file;
  so.sonar_serial = o.sonar_serial;
  so.board_feed = o.board_feed;
  so.record_dir = o.record_dir;
  so.watchdog_s = o.watchdog_s;
  so.seed = o.seed;
  so.rt_priority = 80;  // SCHED_FIFO for the control loop where permitted (else normal scheduling)
  RobotService svc(so);
  std::string msg;
  if (!svc.start(msg)) {
    err << "robot-server: " << msg << "\n";
    return 2;
  }
  Server server(svc, access);
  if (!server.listen(o.listen_host, o.listen_port, msg)) {
    err << "robot-server: " << msg << "\n";
    return 2;
  }
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  std::signal(SIGPIPE, SIG_IGN);
  out << "robot-server listening on " << o.listen_host << ":" << server.port() << " (protocol "
      << kProtocolVersion << ", time scale " << o.time_scale << ")" << std::endl;
  server.run(g_quit);
  svc.stop();
  const Server::Stats st = server.stats();
  out << "robot-server: stopped; " << st.accepted << " connections, " << st.auth_failures
      << " authentication failures, " << st.errors_sent << " error replies" << std::endl;
  return 0;
}
}  // namespace

int run_app(const AppOptions& o, std::ostream& out, std::ostream& err) {
  if (o.help) {
    out << usage();
    return 0;
  }
  if (o.serve) return run_server(o, out, err);
  ControllerConfig cfg = ControllerConfig::thesis_defaults();
  cfg.monitoring = o.monitoring;
  Trajectory traj(hallway_path(), SpeedProfile{o.speed_mps, 0.05});
  start_pose_of_p(traj, cfg.robot.offset_d_m, cfg.initial_pose);
  RobotController ctrl(cfg);
  out << std::fixed << std::setprecision(3);
  if (o.sim) {
    SimParams sp;
    sp.robot = cfg.robot;
    sp.seed = o.seed;
    for (int i = 0; i < 3; ++i) sp.initial_pose[i] = cfg.initial_pose[i];
    sp.encoder_noise_std_counts = 0.5;
    sp.slip_noise_std = 0.002;
    sp.pose_fix_period_s = o.pose_fix_period_s;
    for (std::size_t i = 0; i < o.faults.size(); ++i) sp.faults[i] = o.faults[i];
    out << "hallway: " << traj.path().length() << " m at " << o.speed_mps << " m/s, "
        << traj.duration() << " s planned\n";
    if (!o.realtime) {
      MissionOptions mo;
      mo.extra_time_s = 5.0;
      if (o.duration_s > 0) mo.extra_time_s = o.duration_s - traj.duration();
      const MissionResult r = run_mission(sp, ctrl, traj, mo);
      out << "simulated " << r.duration_s << " s, final mode " << mode_name(r.final_mode) << "\n"
          << "final pose (P, true): x " << r.true_pose[0] << " m, y " << r.true_pose[1]
          << " m, yaw " << r.true_pose[2] << " rad; goal x " << r.goal_pose[0] << " y "
          << r.goal_pose[1] << " yaw " << r.goal_pose[2] << "\n"
          << "final pose error: " << r.final_pos_error_m << " m, " << r.final_yaw_error_rad
          << " rad; odometry error " << r.final_odom_error_m << " m\n"
          << "tracking error (A vs reference): max " << r.max_pos_error_m << " m, rms "
          << r.rms_pos_error_m << " m\n";
      print_faults(ctrl, out);
      return 0;
    }
    // Real-time pacing of the same plant: the loop the robot runs, with jitter statistics.
    SimPlant plant(sp);
    std::string msg;
    plant.configure(msg);
    ctrl.set_trajectory(&traj);
    const double ts = cfg.periods.base_s;
    const double dur = o.duration_s > 0 ? o.duration_s : traj.duration() + 5.0;
    const long n = static_cast<long>(std::ceil(dur / ts));
    PeriodicLoop loop(ts, n);
    HwState st;
    HwCommand cmd;
    const LoopStats ls = loop.run([&](long k, double) {
      const double t = static_cast<double>(k) * ts;
      plant.read(t, ts, st);
      ctrl.step(st, cmd);
      plant.write(t, ts, cmd);
      return true;
    });
    print_loop(ls, out);
    const double* p = plant.true_pose();
    out << "pose (P, true) after " << dur << " s: x " << p[0] << " y " << p[1] << " yaw " << p[2]
        << "\n";
    print_faults(ctrl, out);
    return 0;
  }
#ifdef ROBOT_HAVE_COMEDI
  ComediConfig cc;
  cc.device = o.comedi_device;
  ComediHal hal(cc);
  std::string msg;
  if (!hal.configure(msg)) {
    err << msg << "\n";
    return 2;
  }
  out << msg << "\n";
  ctrl.set_trajectory(&traj);
  const double ts = cfg.periods.base_s;
  const double dur = o.duration_s > 0 ? o.duration_s : traj.duration() + 5.0;
  PeriodicLoop loop(ts, static_cast<long>(std::ceil(dur / ts)));
  HwState st;
  HwCommand cmd;
  bool io_ok = true;
  const LoopStats ls = loop.run([&](long k, double) {
    const double t = static_cast<double>(k) * ts;
    io_ok = hal.read(t, ts, st);
    if (!io_ok) return false;
    ctrl.step(st, cmd);
    io_ok = hal.write(t, ts, cmd);
    return io_ok;
  });
  print_loop(ls, out);
  print_faults(ctrl, out);
  if (!io_ok) {
    err << "I/O error: " << hal.last_error() << "\n";
    return 3;
  }
  return 0;
#else
  err << "robot-server was built without comedilib; --comedi is unavailable\n";
  return 2;
#endif
}

}  // namespace robot
