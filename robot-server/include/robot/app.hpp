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
};

/// Parses argv; throws std::invalid_argument naming the option and the rule broken.
AppOptions parse_args(int argc, const char* const* argv);
std::string usage();
/// Runs what the options ask for; returns the process exit code.
int run_app(const AppOptions& o, std::ostream& out, std::ostream& err);

}  // namespace robot
