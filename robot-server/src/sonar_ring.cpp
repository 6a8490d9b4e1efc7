#include "robot/sonar_ring.hpp"

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <sstream>
#include <stdexcept>

namespace robot {

SonarRing thesis_ez0_5() {
  SonarRing r;
  r.name = "thesis-ez0-5";
  constexpr double pi = 3.14159265358979323846;
  for (double deg : {-60.0, -30.0, 0.0, 30.0, 60.0}) {
    const double a = deg * pi / 180.0;
    SonarSensor s;
    s.x_m = 0.17 * std::cos(a);
    s.y_m = 0.17 * std::sin(a);
    s.yaw_rad = a;
    s.beam_half_angle_rad = 15.0 * pi / 180.0;
    s.min_range_m = 6 * 0.0254;
    s.max_range_m = 254 * 0.0254;
    r.sensors.push_back(s);
  }
  return r;
}

std::vector<Segment> load_world(const std::string& path, std::string* name) {
  std::ifstream f(path);
  if (!f) throw std::runtime_error(path + ": cannot open world file");
  std::vector<Segment> out;
  std::string line;
  int lineno = 0;
  bool in_segments = false;
  std::vector<double> nums;  // numbers of the current [ ... ] group
  int depth = 0;
  auto fail = [&](const std::string& why) {
    throw std::runtime_error(path + ":" + std::to_string(lineno) + ": " + why);
  };
  while (std::getline(f, line)) {
    ++lineno;
    const std::size_t hash = line.find('#');
    if (hash != std::string::npos) line = line.substr(0, hash);
    std::size_t p = 0;
    while (p < line.size() && (line[p] == ' ' || line[p] == '\t')) ++p;
    if (p == line.size()) continue;
    if (p == 0 && line[0] != '-' && line[0] != '[' && depth == 0) {  // a top-level key
      const std::size_t colon = line.find(':');
      if (colon == std::string::npos) fail("expected 'key: value' at the top level");
      const std::string key = line.substr(0, colon);
      std::string rest = line.substr(colon + 1);
      in_segments = key == "segments";
      if (key == "name" && name) {
        std::string v = rest;
        while (!v.empty() && (v.front() == ' ' || v.front() == '"' || v.front() == '\'')) v.erase(0, 1);
        while (!v.empty() && (v.back() == ' ' || v.back() == '"' || v.back() == '\'')) v.pop_back();
        *name = v;
      }
      if (!in_segments) continue;
      line = rest;
      p = 0;
    }
    if (!in_segments) continue;
    // Inside `segments`: scan brackets; every innermost [ ... ] must hold 4 numbers.
    for (std::size_t i = p; i < line.size(); ++i) {
      const char c = line[i];
      if (c == '[') {
        ++depth;
        nums.clear();
      } else if (c == ']') {
        if (depth == 0) fail("unbalanced ']'");
        if (!nums.empty()) {
          if (nums.size() != 4)
            fail("segment has " + std::to_string(nums.size()) + " numbers, expected [x0, y0, x1, y1]");
          const Segment s{nums[0], nums[1], nums[2], nums[3]};
          if (std::hypot(s.x1 - s.x0, s.y1 - s.y0) <= 0) fail("segment has zero length");
          out.push_back(s);
          nums.clear();
        }
        --depth;
      } else if (c == '-' || c == '+' || c == '.' || (c >= '0' && c <= '9')) {
        if (depth == 0 && c == '-' && (i + 1 == line.size() || line[i + 1] == ' ')) continue;  // list dash
        if (depth == 0) fail("number outside [ ]");
        char* end = nullptr;
        const double v = std::strtod(line.c_str() + i, &end);
        if (end == line.c_str() + i || !std::isfinite(v)) fail("bad number");
        nums.push_back(v);
        i = static_cast<std::size_t>(end - line.c_str()) - 1;
      } else if (c == ',' || c == ' ' || c == '\t') {
      } else {
        fail(std::string("unexpected character '") + c + "' in segments");
      }
    }
  }
  if (depth != 0) fail("unbalanced '['");
  if (out.empty()) throw std::runtime_error(path + ": no segments (a world needs at least one)");
  return out;
}

WorldSonar::WorldSonar(std::vector<Segment> world, SonarRing ring, BeamModel model,
                       unsigned long long seed)
    : world_(std::move(world)), ring_(std::move(ring)), m_(model), rng_(seed) {}

double WorldSonar::cast(double ox, double oy, double ang, double max_r, double& inc, int& k) const {
  const double dx = std::cos(ang), dy = std::sin(ang);
  double best = std::numeric_limits<double>::infinity();
  k = -1;
  for (std::size_t j = 0; j < world_.size(); ++j) {
    const Segment& s = world_[j];
    const double ex = s.x1 - s.x0, ey = s.y1 - s.y0;
    const double den = dx * ey - dy * ex;
    if (std::fabs(den) < 1e-12) continue;
    const double wx = s.x0 - ox, wy = s.y0 - oy;
    const double t = (wx * ey - wy * ex) / den;   // along the ray
    const double u = (wx * dy - wy * dx) / den;   // along the segment
    if (t < 1e-6 || t > max_r || u < 0 || u > 1) continue;
    if (t < best) {
      best = t;
      k = static_cast<int>(j);
    }
  }
  if (k >= 0) {
    const Segment& s = world_[static_cast<std::size_t>(k)];
    const double ex = s.x1 - s.x0, ey = s.y1 - s.y0, el = std::hypot(ex, ey);
    // angle between the ray and the wall normal, in [0, pi/2]
    inc = std::acos(std::min(1.0, std::fabs(dx * (-ey) + dy * ex) / el));
  }
  return best;
}

double WorldSonar::reading(const double pose[3], std::size_t i) {
  const SonarSensor& s = ring_.sensors[i];
  const double c = std::cos(pose[2]), sn = std::sin(pose[2]);
  const double ox = pose[0] + c * s.x_m - sn * s.y_m, oy = pose[1] + sn * s.x_m + c * s.y_m;
  const double axis = pose[2] + s.yaw_rad;
  const double inf = std::numeric_limits<double>::infinity();
  double r = inf;
  for (int q = 0; q < m_.rays_per_cone; ++q) {
    const double frac = m_.rays_per_cone > 1 ? -1.0 + 2.0 * q / (m_.rays_per_cone - 1) : 0.0;
    const double ang = axis + s.beam_half_angle_rad * frac;
    double inc = 0;
    int k = -1;
    const double r1 = cast(ox, oy, ang, s.max_range_m, inc, k);
    if (!std::isfinite(r1)) continue;
    if (inc <= m_.critical_angle_rad) {
      r = std::min(r, r1);
      continue;
    }
    if (!m_.multipath) continue;
    const Segment& w = world_[static_cast<std::size_t>(k)];
    const double ex = w.x1 - w.x0, ey = w.y1 - w.y0, el = std::hypot(ex, ey);
    const double nx = -ey / el, ny = ex / el;
    const double dx = std::cos(ang), dy = std::sin(ang), dn = dx * nx + dy * ny;
    const double d2x = dx - 2 * dn * nx, d2y = dy - 2 * dn * ny;
    double inc2 = 0;
    int k2 = -1;
    const double r2 = cast(ox + r1 * dx, oy + r1 * dy, std::atan2(d2y, d2x), s.max_range_m - r1,
                           inc2, k2);
    if (std::isfinite(r2) && inc2 <= m_.critical_angle_rad) r = std::min(r, r1 + r2);
  }
  const bool got = std::isfinite(r);
  const double noise = normal_(rng_) * (m_.range_noise_std_m + m_.range_noise_rel * (got ? r : 0));
  const bool drop = uni_(rng_) < m_.dropout_prob;
  if (!got || drop) return inf;
  r += noise;
  if (m_.quantisation_m > 0) r = std::round(r / m_.quantisation_m) * m_.quantisation_m;
  if (r > s.max_range_m) return inf;
  if (r < s.min_range_m) r = m_.clamp_below_min ? s.min_range_m : std::max(r, 0.0);
  return r;
}

}  // namespace robot
