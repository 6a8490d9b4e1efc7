// The robot-server program as library functions, so the executable stays a thin main() and a
// later issue (TCP roles, sonar serial, MCAP recorder) adds to it without rewriting.
#pragma once
#include <ostream>
#include <string>
#include <vector>

#include "robot/sim_plant.hpp"

namespace robot {

struct AppOptions {
  bool sim = false;                  // --sim: hallway on SimPlant in accelerated time
  bool realtime = false;             // --realtime: pace the loop at the real 50 ms period
  std::string comedi_device;         // --comedi DEV: run on the DAQ
  double duration_s = -1;            // --duration S: stop after S seconds (default: whole run)
  unsigned long long seed = 1;       // --seed N
  double speed_mps = 0.08;           // --speed V
  double pose_fix_period_s = 1.0;    // --pose-fix-period S (0 = none)
  bool monitoring = true;            // --no-monitoring
  std::vector<SimFault> faults;      // --fault KIND:WHEEL:TIME[:MAG], KIND in radius_loss,
                                     //   motor_failure, encoder_stuck, bumper; WHEEL left|right
  bool help = false;
  // Server mode (issue 8): --serve with --sim; see spec/robot_protocol.md.
  bool serve = false;                // --serve: wait for clients instead of running the hallway
  std::string listen_host = "127.0.0.1";  // --listen HOST:PORT (port 0 = any free port)
  int listen_port = 7654;
  std::string access_file;           // --access FILE: tokens and limits (required with --serve)
  double time_scale = 1.0;           // --time-scale X: simulated seconds per wall second
  std::string world_file;            // --world FILE: beam-cone sonar model of this world
  std::string sonar_serial;          // --sonar-serial DEV: the board's packets (pty or UART)
  std::string board_feed;            // --board-feed PATH: true ranges to board_sim --feed (sim)
  std::string record_dir;            // --record-dir DIR: one MCAP Recording per run
  double watchdog_s = 1.0;           // --watchdog S: control silence that stops the motors
  double start_pose[3] = {0, 0, 0};  // --start-pose X,Y,YAW: axle midpoint A at t = 0 (sim)
};

/// Parses argv; throws std::invalid_argument naming the option and the rule broken.
AppOptions parse_args(int argc, const char* const* argv);
std::string usage();
/// Runs what the options ask for; returns the process exit code.
int run_app(const AppOptions& o, std::ostream& out, std::ostream& err);

}  // namespace robot
