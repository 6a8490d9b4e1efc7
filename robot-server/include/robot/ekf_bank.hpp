// Monitoring and diagnosis: a bank of extended Kalman filters over the kinematic + motor model,
// one per hypothesis (nominal and faults), with multiple-model adaptive estimation (MMAE:
// Magill 1965; Maybeck & Stevens, "Reconfigurable flight control via multiple model adaptive
// control methods", IEEE Trans. AES 27(3), 1991): each hypothesis' probability is multiplied
// by the Gaussian likelihood of its filter's innovation and renormalised, with a floor so a
// later fault can still win.
//
// State (7): [x, y, th] of P, wheel rates [wl, wr] at the end of the period, and the mean wheel
// rates [ml, mr] over the last period (what differenced encoders measure exactly).
// Input: the duties applied over the period.  Per wheel (first-order motor, ZOH, a = e^-Ts/tau):
//   uss = g K sat(duty),  w+ = a w + (1-a) uss,  m+ = beta w + (1-beta) uss,
//   beta = tau (1-a) / Ts;  pose propagated with the mean rates, radii r (exact arc, offset D).
// Measurements: encoder mean rates [ml, mr] every period; an absolute pose fix [x, y, th] when
// one arrives (wheel-radius faults are invisible to the encoders alone: they change only the
// ground travel, so they are isolated on the fixes).
// Default hypotheses (5): nominal; left / right wheel radius loss (radius * (1 - 10 %));
// left / right motor failure (torque gain 0: dead motor or open H-bridge).
#pragma once
#include <array>
#include <cstddef>

#include "robot/mat.hpp"
#include "robot/params.hpp"

namespace robot {

enum class HypothesisKind { kNominal, kRadiusLoss, kMotorFailure };
const char* hypothesis_kind_name(HypothesisKind k);

struct Hypothesis {
  HypothesisKind kind = HypothesisKind::kNominal;
  int wheel = -1;                      // 0 left, 1 right, -1 none
  double radius_scale[2] = {1.0, 1.0};  // [1] multiplies the nominal radius
  double gain_scale[2] = {1.0, 1.0};    // [1] multiplies the motor gain
};

struct EkfModel {
  double radius_m[2] = {0.08, 0.08};  // [m] nominal radii (the bank's baseline)
  double wheelbase_m = 0.4;           // [m]
  double offset_d_m = 0.05;           // [m]
  double motor_gain_rad_s = 18.85;    // [rad/s per duty]
  double motor_tau_s = 0.14;          // [s]
  double ts_s = 0.05;                 // [s]
  // Noise (standard deviations per period / per measurement).
  double q_xy_m = 0.002, q_yaw_rad = 0.002;  // pose process noise (slip, model error)
  double q_rate_rad_s = 0.05;                // wheel-rate process noise
  double r_rate_rad_s = 0.02;                // encoder mean-rate noise (quantisation + jitter)
  double r_fix_xy_m = 0.02, r_fix_yaw_rad = 0.01;  // pose fix noise
  double p_floor = 1e-4;                     // [1] probability floor
  double prior_fault = 0.01;                 // [1] prior of each fault hypothesis

  static EkfModel from_robot(const RobotParams& rp, double ts_s);
};

constexpr std::size_t kEkfStates = 7;
using StateVec = Mat<kEkfStates, 1>;
using StateCov = Mat<kEkfStates, kEkfStates>;

/// One EKF under one hypothesis.
class HypothesisEkf {
 public:
  void init(const EkfModel& m, const Hypothesis& h, const double pose[3]);
  void predict(const double duty[2]);
  /// Update with the encoder mean rates; returns the log-likelihood of the innovation.
  double update_rates(const double m_meas[2]);
  /// Update with a pose fix; returns the log-likelihood.
  double update_pose(const double fix[3]);
  const StateVec& x() const { return x_; }
  const StateCov& P() const { return P_; }
  void set_state(const StateVec& x, const StateCov& P) { x_ = x; P_ = P; }
  const Hypothesis& hypothesis() const { return h_; }
  double radius(int w) const { return m_.radius_m[w] * h_.radius_scale[w]; }

 private:
  StateVec f(const StateVec& x, const double duty[2]) const;
  template <std::size_t M>
  double update(const Mat<M, kEkfStates>& H, Mat<M, 1> innov, const Mat<M, M>& R);

  EkfModel m_;
  Hypothesis h_;
  StateVec x_{};
  StateCov P_{};
  StateCov Q_{};
};

struct BankOutput {
  static constexpr std::size_t kMax = 8;
  std::size_t n = 0;
  std::array<double, kMax> prob{};      // posterior probabilities, sum 1
  std::array<double, kMax> loglik{};    // last step's log-likelihoods
};

class EkfBank {
 public:
  static constexpr std::size_t kMaxHypotheses = BankOutput::kMax;
  /// The default five hypotheses (see the file comment) for radius-loss fraction `radius_loss`.
  static std::array<Hypothesis, 5> default_hypotheses(double radius_loss = 0.10);

  EkfBank() = default;
  /// Hypothesis 0 must be the nominal one.  Priors: prior_fault each, the rest nominal.
  void init(const EkfModel& m, const Hypothesis* hyps, std::size_t n, const double pose[3]);
  /// One period: predict with the duties applied over it, update with encoder mean rates and,
  /// if `fix` is non-null, a pose fix; then the MMAE probability update.
  const BankOutput& step(const double duty[2], const double m_meas[2], const double* fix);
  /// Re-base after a reconfiguration: the new nominal radii become the baseline, every filter
  /// restarts from filter `from`'s estimate, probabilities back to the priors.
  void rebase(const double new_radius_m[2], std::size_t from);
  void reset_priors();
  const BankOutput& output() const { return out_; }
  const HypothesisEkf& filter(std::size_t i) const { return ekf_[i]; }
  std::size_t size() const { return n_; }
  const EkfModel& model() const { return model_; }

 private:
  EkfModel model_;
  std::array<Hypothesis, kMaxHypotheses> hyp_{};
  std::array<HypothesisEkf, kMaxHypotheses> ekf_{};
  std::array<double, kMaxHypotheses> logp_{};
  std::size_t n_ = 0;
  BankOutput out_;
};

/// Detection and isolation on the bank's probabilities with thresholds and dwell times.
struct DetectorParams {
  double detect_nominal_below = 0.5;  // [1] fault detected when P(nominal) stays below this ...
  double detect_dwell_s = 0.5;        // [s] ... for this long
  double isolate_above = 0.9;         // [1] hypothesis j isolated when P(j) stays above this ...
  double isolate_dwell_s = 1.0;       // [s] ... for this long
  double ts_s = 0.05;                 // [s]
};

class FaultDetector {
 public:
  explicit FaultDetector(const DetectorParams& p) : p_(p) {}
  /// Feed one period's probabilities.  Returns the isolated hypothesis index (> 0) on the
  /// period it becomes isolated, else 0.
  std::size_t update(const BankOutput& out, double t_s);
  bool detected() const { return detected_; }
  double detection_time() const { return t_detect_; }  // [s], valid when detected()
  void reset();

 private:
  DetectorParams p_;
  std::array<int, BankOutput::kMax> dwell_{};
  int detect_dwell_ = 0;
  bool detected_ = false;
  double t_detect_ = -1;
};

}  // namespace robot
