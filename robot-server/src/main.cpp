// robot-server: thin entry point; everything lives in robot_core (see include/robot/app.hpp).
#include <iostream>
#include <stdexcept>

#include "robot/app.hpp"

int main(int argc, char** argv) {
  try {
    const robot::AppOptions o = robot::parse_args(argc, argv);
    return robot::run_app(o, std::cout, std::cerr);
  } catch (const std::invalid_argument& e) {
    std::cerr << "robot-server: " << e.what() << "\n" << robot::usage();
    return 64;
  }
}
