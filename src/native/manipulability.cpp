// Yoshikawa's manipulability index and its gradient (see manipulability.hpp). The sizes are
// small (at most 6 rows, a limb's columns): plain loops on the stack and on per-thread scratch
// buffers, no allocation once a thread has seen its sizes; Eigen only for the SVD path.
#include "manipulability.hpp"

#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

namespace wbik {

namespace {

constexpr int kMaxRows = 6;
using Gram = double[kMaxRows][kMaxRows];

// In-place lower Cholesky factor of the SPD g x g matrix G; false when a pivot is <= 0.
bool cholesky(Gram& G, Eigen::Index g) {
  for (Eigen::Index j = 0; j < g; ++j) {
    double s = G[j][j];
    for (Eigen::Index p = 0; p < j; ++p) s -= G[j][p] * G[j][p];
    if (s <= 0.0) return false;
    const double d = std::sqrt(s);
    G[j][j] = d;
    for (Eigen::Index i = j + 1; i < g; ++i) {
      double t = G[i][j];
      for (Eigen::Index p = 0; p < j; ++p) t -= G[i][p] * G[j][p];
      G[i][j] = t / d;
    }
  }
  return true;
}

// Solves L L^T X = B in place for the g x n right-hand sides X (row-major, B on entry), L the
// lower factor: the columns' substitutions side by side (each column's arithmetic is that of
// one solve).
void cho_solve(const Gram& L, Eigen::Index g, RowMatrix& X) {
  const Eigen::Index n = X.cols();
  for (Eigen::Index i = 0; i < g; ++i) {
    double* xi = X.row(i).data();
    for (Eigen::Index p = 0; p < i; ++p) {
      const double* xp = X.row(p).data();
      for (Eigen::Index j = 0; j < n; ++j) xi[j] -= L[i][p] * xp[j];
    }
    for (Eigen::Index j = 0; j < n; ++j) xi[j] /= L[i][i];
  }
  for (Eigen::Index i = g - 1; i >= 0; --i) {
    double* xi = X.row(i).data();
    for (Eigen::Index p = i + 1; p < g; ++p) {
      const double* xp = X.row(p).data();
      for (Eigen::Index j = 0; j < n; ++j) xi[j] -= L[p][i] * xp[j];
    }
    for (Eigen::Index j = 0; j < n; ++j) xi[j] /= L[i][i];
  }
}

// The gradient's buffers, per thread (a Manipulability may be shared between threads).
struct Scratch {
  Eigen::Matrix<double, 6, Eigen::Dynamic> J6;
  RowMatrix Jr, M, X;
  Eigen::Matrix<double, 3, Eigen::Dynamic> u, v;
};
thread_local Scratch scratch;

}  // namespace

double weight_matrix(const Eigen::Ref<const RowMatrix>& Jr, double chol_rtol,
                     Eigen::Ref<RowMatrix> M) {
  const Eigen::Index m = Jr.rows(), c = Jr.cols();
  const bool wide = m <= c;
  // B (g, n) = Jr or Jr^T: the Gram matrix G = B B^T of the shorter side (g <= m <= 6), and
  // M = w G^-1 B (transposed back when B = Jr^T).
  const Eigen::Index g = wide ? m : c;
  RowMatrix& X = scratch.X;
  if (wide)
    X = Jr;
  else
    X = Jr.transpose();
  const Eigen::Index n = X.cols();
  Gram G;
  for (Eigen::Index i = 0; i < g; ++i)
    for (Eigen::Index j = 0; j <= i; ++j) {
      const double *bi = X.row(i).data(), *bj = X.row(j).data();
      double t = 0.0;
      for (Eigen::Index a = 0; a < n; ++a) t += bi[a] * bj[a];
      G[i][j] = G[j][i] = t;
    }
  if (cholesky(G, g)) {
    double lo = std::numeric_limits<double>::infinity(), hi = 0.0, w = 1.0;
    for (Eigen::Index i = 0; i < g; ++i) {
      lo = std::min(lo, G[i][i]);
      hi = std::max(hi, G[i][i]);
      w *= G[i][i];  // det(B B^T) = prod(diag(L))^2
    }
    if (lo > chol_rtol * hi) {  // no column in the index (g = 0): the empty product, 1
      cho_solve(G, g, X);
      if (wide)
        M = w * X;
      else
        M = w * X.transpose();
      return w;
    }
  }
  // Near a singularity: M = sum_i (prod_{l != i} sigma_l) u_i v_i^T, no 1/sigma.
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(Eigen::MatrixXd(Jr),
                                        Eigen::ComputeThinU | Eigen::ComputeThinV);
  const Eigen::VectorXd& s = svd.singularValues();
  Eigen::VectorXd cofactor(s.size());
  for (Eigen::Index i = 0; i < s.size(); ++i) {
    double ci = 1.0;
    for (Eigen::Index j = 0; j < s.size(); ++j)
      if (j != i) ci *= s[j];
    cofactor[i] = ci;
  }
  M.noalias() = svd.matrixU() * cofactor.asDiagonal() * svd.matrixV().transpose();
  return s.prod();
}

Manipulability::Manipulability(int nv, std::vector<int64_t> active, std::vector<int64_t> keep,
                               Eigen::Matrix<int8_t, Eigen::Dynamic, Eigen::Dynamic> above,
                               bool world, int r0, int m, double chol_rtol)
    : nv_(nv),
      active_(active.begin(), active.end()),
      keep_(keep.begin(), keep.end()),
      above_(std::move(above)),
      world_(world),
      r0_(r0),
      m_(m),
      chol_rtol_(chol_rtol) {}

double Manipulability::gradient(const MapRowMatrix& J, MapVectorOut& grad) const {
  const Eigen::Index k = static_cast<Eigen::Index>(active_.size());
  const Eigen::Index kk = static_cast<Eigen::Index>(keep_.size());
  auto& J6 = scratch.J6;
  J6.resize(6, k);
  for (Eigen::Index i = 0; i < k; ++i)
    for (Eigen::Index a = 0; a < 6; ++a) J6(a, i) = J(a, active_[i]);
  if (!J6.allFinite()) {
    grad.setConstant(std::numeric_limits<double>::quiet_NaN());
    return std::numeric_limits<double>::quiet_NaN();
  }
  auto &Jr = scratch.Jr, &M = scratch.M;
  Jr.resize(m_, kk);
  M.resize(m_, kk);
  for (Eigen::Index b = 0; b < kk; ++b)
    for (Eigen::Index a = 0; a < m_; ++a) Jr(a, b) = J6(r0_ + a, keep_[b]);
  const double w = weight_matrix(Jr, chol_rtol_, M);

  // Per support column i: u_i = l_i x M_l,i + omega_i x M_a,i and v_i = omega_i x M_l,i, with
  // the weight matrix on the Jacobian's six rows (zero off the index's rows and columns).
  auto &u = scratch.u, &v = scratch.v;
  u.setZero(3, k);
  v.setZero(3, k);
  for (Eigen::Index b = 0; b < kk; ++b) {
    const Eigen::Index i = keep_[b];
    double Mi[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    for (Eigen::Index a = 0; a < m_; ++a) Mi[r0_ + a] = M(a, b);
    const double l0 = J6(0, i), l1 = J6(1, i), l2 = J6(2, i);
    const double o0 = J6(3, i), o1 = J6(4, i), o2 = J6(5, i);
    const double a0 = Mi[0], a1 = Mi[1], a2 = Mi[2], b0 = Mi[3], b1 = Mi[4], b2 = Mi[5];
    u(0, i) = l1 * a2 - l2 * a1 + o1 * b2 - o2 * b1;
    u(1, i) = l2 * a0 - l0 * a2 + o2 * b0 - o0 * b2;
    u(2, i) = l0 * a1 - l1 * a0 + o0 * b1 - o1 * b0;
    v(0, i) = o1 * a2 - o2 * a1;
    v(1, i) = o2 * a0 - o0 * a2;
    v(2, i) = o0 * a1 - o1 * a0;
  }
  // grad_j = omega_j . sum_i A_ij u_i + l_j . sum_i T_ij v_i, T = A (WORLD) or A - 1.
  for (Eigen::Index j = 0; j < k; ++j) {
    double s = 0.0;
    for (Eigen::Index i = 0; i < k; ++i) {
      const bool above = above_(i, j) != 0;
      if (above) s += J6(3, j) * u(0, i) + J6(4, j) * u(1, i) + J6(5, j) * u(2, i);
      const double t = world_ ? (above ? 1.0 : 0.0) : (above ? 0.0 : -1.0);  // T_ij
      if (t != 0.0) s += t * (J6(0, j) * v(0, i) + J6(1, j) * v(1, i) + J6(2, j) * v(2, i));
    }
    grad[j] = s;
  }
  return w;
}

}  // namespace wbik
