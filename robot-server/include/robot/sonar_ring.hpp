// Geometry of the sonar ring (base_link = axle midpoint A, REP-103) and the beam-cone model of a
// world of wall segments used by `--sim --world FILE`.  The model is the one of the Python
// simulator (evaluation/sim/sonar.py): rays spread over the cone (edges included), an echo from
// a wall hit within the critical incidence angle, else one specular bounce (multipath) and an
// echo if the second wall is hit within it; the first echo over the rays; Gaussian noise
// (std_m + rel * range); quantisation; clamp below the minimum range; above max = no echo;
// random dropouts.  One seed drives the noise.
#pragma once
#include <array>
#include <cstddef>
#include <random>
#include <string>
#include <vector>

namespace robot {

struct SonarSensor {
  double x_m = 0, y_m = 0, yaw_rad = 0;  // pose in base_link
  double beam_half_angle_rad = 0.26;
  double min_range_m = 0.15, max_range_m = 5.0;
  int radiation_type = 0;  // 0 ultrasound (sensor_msgs/Range)
};

struct SonarRing {
  std::string name;
  std::vector<SonarSensor> sensors;
};

/// The thesis' five MaxBotix EZ0 (pipeline/rings.py `thesis-ez0-5`): on an arc of 0.17 m about
/// base_link facing -60, -30, 0, 30, 60 deg, 15 deg half-angle, 6 in to 254 in.
SonarRing thesis_ez0_5();

struct Segment {
  double x0, y0, x1, y1;
};

/// Reads the world file format of evaluation/sim/world.py: YAML with `segments:` as a list of
/// [x0, y0, x1, y1] (block or flow style).  Throws std::runtime_error naming the file, the line
/// and the rule broken.
std::vector<Segment> load_world(const std::string& path, std::string* name = nullptr);

struct BeamModel {
  int rays_per_cone = 7;
  double critical_angle_rad = 25.0 * 3.14159265358979323846 / 180.0;
  bool multipath = true;
  double range_noise_std_m = 0.01;
  double range_noise_rel = 0.005;
  double quantisation_m = 0.0254;  // the EZ0's 1-inch steps
  bool clamp_below_min = true;     // the EZ0 reads 6 in for anything closer
  double dropout_prob = 0.01;
};

class WorldSonar {
 public:
  WorldSonar(std::vector<Segment> world, SonarRing ring, BeamModel model, unsigned long long seed);
  /// Range of sensor `i` with base_link at world pose `pose` [x, y, yaw]: metres or +inf (no echo).
  double reading(const double pose[3], std::size_t i);
  const SonarRing& ring() const { return ring_; }
  const std::vector<Segment>& world() const { return world_; }

 private:
  /// Nearest hit of a ray: distance (inf = none), incidence angle, segment index.
  double cast(double ox, double oy, double ang, double max_r, double& inc, int& k) const;
  std::vector<Segment> world_;
  SonarRing ring_;
  BeamModel m_;
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};
  std::uniform_real_distribution<double> uni_{0.0, 1.0};
};

}  // namespace robot
