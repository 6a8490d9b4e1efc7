#include "robot/ekf_bank.hpp"

#include <algorithm>
#include <cmath>

namespace robot {

const char* hypothesis_kind_name(HypothesisKind k) {
  switch (k) {
    case HypothesisKind::kNominal: return "nominal";
    case HypothesisKind::kRadiusLoss: return "radius_loss";
    case HypothesisKind::kMotorFailure: return "motor_failure";
  }
  return "?";
}

EkfModel EkfModel::from_robot(const RobotParams& rp, double ts) {
  EkfModel m;
  m.radius_m[0] = m.radius_m[1] = rp.wheel_radius_m;
  m.wheelbase_m = rp.wheelbase_m;
  m.offset_d_m = rp.offset_d_m;
  m.motor_gain_rad_s = rp.motor_gain_rad_s();
  m.motor_tau_s = rp.motor_time_constant_s();
  m.ts_s = ts;
  return m;
}

void HypothesisEkf::init(const EkfModel& m, const Hypothesis& h, const double pose[3]) {
  m_ = m;
  h_ = h;
  x_ = StateVec{};
  x_(0, 0) = pose[0], x_(1, 0) = pose[1], x_(2, 0) = pose[2];
  P_ = StateCov{};
  P_(0, 0) = P_(1, 1) = 1e-4;
  P_(2, 2) = 1e-4;
  for (std::size_t i = 3; i < kEkfStates; ++i) P_(i, i) = 1e-2;
  Q_ = StateCov{};
  Q_(0, 0) = Q_(1, 1) = m.q_xy_m * m.q_xy_m;
  Q_(2, 2) = m.q_yaw_rad * m.q_yaw_rad;
  for (std::size_t i = 3; i < kEkfStates; ++i) Q_(i, i) = m.q_rate_rad_s * m.q_rate_rad_s;
}

StateVec HypothesisEkf::f(const StateVec& x, const double duty[2]) const {
  const double ts = m_.ts_s, tau = m_.motor_tau_s;
  const double a = std::exp(-ts / tau);
  const double beta = tau * (1.0 - a) / ts;
  StateVec y = x;
  double mean[2];
  for (int w = 0; w < 2; ++w) {
    const double uss = h_.gain_scale[w] * m_.motor_gain_rad_s * std::clamp(duty[w], -1.0, 1.0);
    const double om = x(3 + w, 0);
    y(3 + w, 0) = a * om + (1.0 - a) * uss;
    mean[w] = beta * om + (1.0 - beta) * uss;
    y(5 + w, 0) = mean[w];
  }
  const double rl = radius(0), rr = radius(1);
  const double ds = 0.5 * (rr * mean[1] + rl * mean[0]) * ts;
  const double dth = (rr * mean[1] - rl * mean[0]) / m_.wheelbase_m * ts;
  const double th = x(2, 0), h = 0.5 * dth, d = m_.offset_d_m;
  const double sinc = std::fabs(h) < 1e-9 ? 1.0 - h * h / 6.0 : std::sin(h) / h;
  y(0, 0) = x(0, 0) + ds * sinc * std::cos(th + h) + d * (std::cos(th + dth) - std::cos(th));
  y(1, 0) = x(1, 0) + ds * sinc * std::sin(th + h) + d * (std::sin(th + dth) - std::sin(th));
  y(2, 0) = th + dth;  // not wrapped here: keeps the numeric Jacobian smooth
  return y;
}

void HypothesisEkf::predict(const double duty[2]) {
  // Jacobian by central differences: 14 model evaluations of a few dozen flops each.
  StateCov F{};
  for (std::size_t j = 0; j < kEkfStates; ++j) {
    const double hstep = 1e-6 * std::max(1.0, std::fabs(x_(j, 0)));
    StateVec xp = x_, xm = x_;
    xp(j, 0) += hstep;
    xm(j, 0) -= hstep;
    const StateVec fp = f(xp, duty), fm = f(xm, duty);
    for (std::size_t i = 0; i < kEkfStates; ++i) F(i, j) = (fp(i, 0) - fm(i, 0)) / (2 * hstep);
  }
  x_ = f(x_, duty);
  x_(2, 0) = wrap_angle(x_(2, 0));
  P_ = F * P_ * F.t() + Q_;
}

template <std::size_t M>
double HypothesisEkf::update(const Mat<M, kEkfStates>& H, Mat<M, 1> nu, const Mat<M, M>& R) {
  const Mat<M, M> S = H * P_ * H.t() + R;
  Mat<M, M> Si;
  if (!invert(S, Si)) return -1e9;
  const Mat<kEkfStates, M> K = P_ * H.t() * Si;
  x_ = x_ + K * nu;
  x_(2, 0) = wrap_angle(x_(2, 0));
  // Joseph form keeps P symmetric positive definite.
  const StateCov IKH = StateCov::identity() - K * H;
  P_ = IKH * P_ * IKH.t() + K * R * K.t();
  const double maha = (nu.t() * Si * nu)(0, 0);
  const double det = determinant(S);
  constexpr double kLog2Pi = 1.8378770664093453;
  return -0.5 * (maha + std::log(std::max(det, 1e-300)) + static_cast<double>(M) * kLog2Pi);
}

double HypothesisEkf::update_rates(const double m_meas[2]) {
  Mat<2, kEkfStates> H{};
  H(0, 5) = 1.0;
  H(1, 6) = 1.0;
  Mat<2, 1> nu;
  nu(0, 0) = m_meas[0] - x_(5, 0);
  nu(1, 0) = m_meas[1] - x_(6, 0);
  Mat<2, 2> R{};
  R(0, 0) = R(1, 1) = m_.r_rate_rad_s * m_.r_rate_rad_s;
  return update(H, nu, R);
}

double HypothesisEkf::update_pose(const double fix[3]) {
  Mat<3, kEkfStates> H{};
  H(0, 0) = H(1, 1) = H(2, 2) = 1.0;
  Mat<3, 1> nu;
  nu(0, 0) = fix[0] - x_(0, 0);
  nu(1, 0) = fix[1] - x_(1, 0);
  nu(2, 0) = wrap_angle(fix[2] - x_(2, 0));
  Mat<3, 3> R{};
  R(0, 0) = R(1, 1) = m_.r_fix_xy_m * m_.r_fix_xy_m;
  R(2, 2) = m_.r_fix_yaw_rad * m_.r_fix_yaw_rad;
  return update(H, nu, R);
}

std::array<Hypothesis, 5> EkfBank::default_hypotheses(double loss) {
  std::array<Hypothesis, 5> h{};
  h[0].kind = HypothesisKind::kNominal;
  for (int w = 0; w < 2; ++w) {
    Hypothesis& r = h[1 + w];
    r.kind = HypothesisKind::kRadiusLoss;
    r.wheel = w;
    r.radius_scale[w] = 1.0 - loss;
    Hypothesis& m = h[3 + w];
    m.kind = HypothesisKind::kMotorFailure;
    m.wheel = w;
    m.gain_scale[w] = 0.0;
  }
  return h;
}

void EkfBank::init(const EkfModel& m, const Hypothesis* hyps, std::size_t n,
                   const double pose[3]) {
  model_ = m;
  n_ = std::min(n, kMaxHypotheses);
  for (std::size_t i = 0; i < n_; ++i) {
    hyp_[i] = hyps[i];
    ekf_[i].init(m, hyps[i], pose);
  }
  out_.n = n_;
  reset_priors();
}

void EkfBank::reset_priors() {
  for (std::size_t i = 0; i < n_; ++i) {
    out_.prob[i] = i == 0 ? 1.0 - model_.prior_fault * static_cast<double>(n_ - 1)
                          : model_.prior_fault;
    logp_[i] = std::log(out_.prob[i]);
  }
}

const BankOutput& EkfBank::step(const double duty[2], const double m_meas[2], const double* fix) {
  for (std::size_t i = 0; i < n_; ++i) {
    ekf_[i].predict(duty);
    double ll = ekf_[i].update_rates(m_meas);
    if (fix) ll += ekf_[i].update_pose(fix);
    out_.loglik[i] = ll;
    logp_[i] += ll;
  }
  // Normalise in the log domain, then apply the floor and renormalise.
  double mx = logp_[0];
  for (std::size_t i = 1; i < n_; ++i) mx = std::max(mx, logp_[i]);
  double sum = 0;
  for (std::size_t i = 0; i < n_; ++i) sum += std::exp(logp_[i] - mx);
  double sum2 = 0;
  for (std::size_t i = 0; i < n_; ++i) {
    out_.prob[i] = std::max(std::exp(logp_[i] - mx) / sum, model_.p_floor);
    sum2 += out_.prob[i];
  }
  for (std::size_t i = 0; i < n_; ++i) {
    out_.prob[i] /= sum2;
    logp_[i] = std::log(out_.prob[i]);
  }
  return out_;
}

void EkfBank::rebase(const double new_radius_m[2], std::size_t from) {
  const StateVec x = ekf_[from].x();
  const StateCov P = ekf_[from].P();
  model_.radius_m[0] = new_radius_m[0];
  model_.radius_m[1] = new_radius_m[1];
  const double pose[3] = {x(0, 0), x(1, 0), x(2, 0)};
  for (std::size_t i = 0; i < n_; ++i) {
    ekf_[i].init(model_, hyp_[i], pose);
    ekf_[i].set_state(x, P);
  }
  reset_priors();
}

void FaultDetector::reset() {
  dwell_.fill(0);
  detect_dwell_ = 0;
  detected_ = false;
  t_detect_ = -1;
}

std::size_t FaultDetector::update(const BankOutput& out, double t_s) {
  const int need_detect = static_cast<int>(std::ceil(p_.detect_dwell_s / p_.ts_s - 1e-9));
  const int need_iso = static_cast<int>(std::ceil(p_.isolate_dwell_s / p_.ts_s - 1e-9));
  if (out.prob[0] < p_.detect_nominal_below) {
    if (++detect_dwell_ >= need_detect && !detected_) {
      detected_ = true;
      t_detect_ = t_s;
    }
  } else {
    detect_dwell_ = 0;
  }
  std::size_t isolated = 0;
  for (std::size_t i = 1; i < out.n; ++i) {
    if (out.prob[i] > p_.isolate_above) {
      if (++dwell_[i] == need_iso) isolated = i;
    } else {
      dwell_[i] = 0;
    }
  }
  return isolated;
}

}  // namespace robot
