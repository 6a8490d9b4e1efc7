// Tiny fixed-size matrix helper for the EKF bank (3..7 states).  Header only, no allocation,
// no expression templates: small loops the compiler unrolls, so build time stays low.
#pragma once
#include <array>
#include <cmath>
#include <cstddef>

namespace robot {

template <std::size_t R, std::size_t C>
struct Mat {
  std::array<double, R * C> a{};  // row-major

  double& operator()(std::size_t r, std::size_t c) { return a[r * C + c]; }
  double operator()(std::size_t r, std::size_t c) const { return a[r * C + c]; }

  static Mat zeros() { return Mat{}; }
  static Mat identity() {
    Mat m{};
    for (std::size_t i = 0; i < (R < C ? R : C); ++i) m(i, i) = 1.0;
    return m;
  }
  Mat<C, R> t() const {
    Mat<C, R> m{};
    for (std::size_t r = 0; r < R; ++r)
      for (std::size_t c = 0; c < C; ++c) m(c, r) = (*this)(r, c);
    return m;
  }
};

template <std::size_t R, std::size_t C>
Mat<R, C> operator+(const Mat<R, C>& x, const Mat<R, C>& y) {
  Mat<R, C> m;
  for (std::size_t i = 0; i < R * C; ++i) m.a[i] = x.a[i] + y.a[i];
  return m;
}
template <std::size_t R, std::size_t C>
Mat<R, C> operator-(const Mat<R, C>& x, const Mat<R, C>& y) {
  Mat<R, C> m;
  for (std::size_t i = 0; i < R * C; ++i) m.a[i] = x.a[i] - y.a[i];
  return m;
}
template <std::size_t R, std::size_t K, std::size_t C>
Mat<R, C> operator*(const Mat<R, K>& x, const Mat<K, C>& y) {
  Mat<R, C> m{};
  for (std::size_t r = 0; r < R; ++r)
    for (std::size_t k = 0; k < K; ++k) {
      const double v = x(r, k);
      for (std::size_t c = 0; c < C; ++c) m(r, c) += v * y(k, c);
    }
  return m;
}

/// Inverse of a small symmetric positive-definite matrix by Gauss-Jordan with partial pivoting.
/// Returns false (and leaves `out` unspecified) when the matrix is numerically singular.
template <std::size_t N>
bool invert(const Mat<N, N>& in, Mat<N, N>& out) {
  Mat<N, N> a = in;
  out = Mat<N, N>::identity();
  for (std::size_t c = 0; c < N; ++c) {
    std::size_t p = c;
    for (std::size_t r = c + 1; r < N; ++r)
      if (std::fabs(a(r, c)) > std::fabs(a(p, c))) p = r;
    if (std::fabs(a(p, c)) < 1e-300) return false;
    if (p != c)
      for (std::size_t k = 0; k < N; ++k) {
        std::swap(a(p, k), a(c, k));
        std::swap(out(p, k), out(c, k));
      }
    const double inv = 1.0 / a(c, c);
    for (std::size_t k = 0; k < N; ++k) {
      a(c, k) *= inv;
      out(c, k) *= inv;
    }
    for (std::size_t r = 0; r < N; ++r) {
      if (r == c) continue;
      const double f = a(r, c);
      if (f == 0.0) continue;
      for (std::size_t k = 0; k < N; ++k) {
        a(r, k) -= f * a(c, k);
        out(r, k) -= f * out(c, k);
      }
    }
  }
  return true;
}

/// Determinant by LU (Gaussian elimination with partial pivoting).
template <std::size_t N>
double determinant(Mat<N, N> a) {
  double det = 1.0;
  for (std::size_t c = 0; c < N; ++c) {
    std::size_t p = c;
    for (std::size_t r = c + 1; r < N; ++r)
      if (std::fabs(a(r, c)) > std::fabs(a(p, c))) p = r;
    if (a(p, c) == 0.0) return 0.0;
    if (p != c) {
      for (std::size_t k = 0; k < N; ++k) std::swap(a(p, k), a(c, k));
      det = -det;
    }
    det *= a(c, c);
    for (std::size_t r = c + 1; r < N; ++r) {
      const double f = a(r, c) / a(c, c);
      for (std::size_t k = c; k < N; ++k) a(r, k) -= f * a(c, k);
    }
  }
  return det;
}

inline double wrap_angle(double a) {
  constexpr double kPi = 3.14159265358979323846;
  a = std::fmod(a + kPi, 2.0 * kPi);
  if (a < 0) a += 2.0 * kPi;
  return a - kPi;
}

}  // namespace robot
