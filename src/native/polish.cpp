// See polish.hpp; each step mirrors wbik.qp.polish (its docstring has the maths).
#include "polish.hpp"

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <vector>

namespace wbik {
namespace {

using Mask = std::vector<char>;

// The equality-constrained optimum on the rows at_lo | at_hi, and whether it certifies.
PolishCode solve_on_active(const MapRowMatrix& H, const MapVector& g, const MapRowMatrix& C,
                           const MapVector& lo, const MapVector& hi, const Mask& at_lo,
                           const Mask& at_hi, const PolishTolerances& tol,
                           Eigen::VectorXd& x) {
  const Eigen::Index n = H.rows(), m = C.rows();
  std::vector<Eigen::Index> rows;
  for (Eigen::Index i = 0; i < m; ++i)
    if (at_lo[i] || at_hi[i]) rows.push_back(i);
  const auto k = static_cast<Eigen::Index>(rows.size());
  Eigen::MatrixXd CaT(n, k);  // the active rows, as columns
  Eigen::VectorXd ba(k);
  bool both = false;  // a row active at both ends: its multiplier has no sign
  for (Eigen::Index j = 0; j < k; ++j) {
    const Eigen::Index i = rows[j];
    CaT.col(j) = C.row(i).transpose();
    ba[j] = at_lo[i] ? lo[i] : hi[i];  // pinned to lo when active at both
    both = both || (at_lo[i] && at_hi[i]);
  }
  Eigen::Index rank = 0;
  Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr;
  if (k == 0) {
    x = H.partialPivLu().solve(-g);
  } else {
    qr.compute(CaT);
    const Eigen::Index kk = std::min(n, k);
    const double d0 = std::abs(qr.matrixQR()(0, 0));
    for (Eigen::Index i = 0; i < kk; ++i)
      if (std::abs(qr.matrixQR()(i, i)) > 1e-10 * std::max(d0, 1.0)) ++rank;
    const Eigen::MatrixXd Q = qr.householderQ();
    const auto& perm = qr.colsPermutation().indices();
    Eigen::VectorXd x_p = Eigen::VectorXd::Zero(n);
    if (rank) {
      Eigen::VectorXd b(rank);
      for (Eigen::Index i = 0; i < rank; ++i) b[i] = ba[perm[i]];
      const Eigen::VectorXd y = qr.matrixQR()
                                    .topLeftCorner(rank, rank)
                                    .triangularView<Eigen::Upper>()
                                    .transpose()
                                    .solve(b);
      x_p = Q.leftCols(rank) * y;
    }
    const double bscale = 1.0 + ba.cwiseAbs().maxCoeff();
    if ((CaT.transpose() * x_p - ba).cwiseAbs().maxCoeff() > tol.feas_tol * bscale)
      return PolishCode::kRejected;  // the guessed rows cannot all hold: wrong active set
    const Eigen::Index nz = n - rank;
    if (nz) {
      const auto Z = Q.rightCols(nz);
      const Eigen::MatrixXd ZH = Z.transpose() * H;
      Eigen::LLT<Eigen::MatrixXd> llt(ZH * Z);
      if (llt.info() != Eigen::Success) return PolishCode::kRejected;
      x = x_p - Z * llt.solve(ZH * x_p + Z.transpose() * g);
    } else {
      x = x_p;
    }
  }
  if (!x.allFinite()) return PolishCode::kRejected;
  const Eigen::VectorXd c = C * x;
  for (Eigen::Index i = 0; i < m; ++i) {
    // (an infinite bound never binds: -inf - inf and inf + inf keep their sign)
    if (c[i] < lo[i] - tol.feas_tol * (1.0 + std::abs(lo[i])) ||
        c[i] > hi[i] + tol.feas_tol * (1.0 + std::abs(hi[i])))
      return PolishCode::kRejected;
  }
  const Eigen::VectorXd grad = H * x + g;
  if (k == 0) {
    const double gs = 1.0 + (g.size() ? g.cwiseAbs().maxCoeff() : 0.0);
    return grad.cwiseAbs().maxCoeff() <= tol.kkt_rtol * gs ? PolishCode::kCertified
                                                            : PolishCode::kRejected;
  }
  // The reference's non-negative least squares grad = sum lambda_i n_i (n_i = C_i at lo,
  // -C_i at hi) is decided here when the active rows are independent: the least-squares
  // multipliers mu of grad = Ca' mu are unique; nnls's residual lies between theirs and that of
  // mu with its wrong-signed entries cut to zero.
  if (rank < k || both) return PolishCode::kUndecided;
  const auto& perm = qr.colsPermutation().indices();
  const Eigen::VectorXd qg = qr.householderQ().transpose() * grad;
  const Eigen::VectorXd mu_p =
      qr.matrixQR().topLeftCorner(k, k).triangularView<Eigen::Upper>().solve(qg.head(k));
  Eigen::VectorXd mu(k), mu_cut(k);
  for (Eigen::Index i = 0; i < k; ++i) mu[perm[i]] = mu_p[i];
  for (Eigen::Index j = 0; j < k; ++j) {
    const bool low = at_lo[rows[j]];
    const double lambda = low ? mu[j] : -mu[j];
    mu_cut[j] = lambda > 0.0 ? mu[j] : 0.0;
  }
  const double scale = 1.0 + (g.size() ? g.cwiseAbs().maxCoeff() : 0.0) +
                       H.cwiseAbs().maxCoeff() * (1.0 + x.cwiseAbs().maxCoeff());
  const double limit = tol.kkt_rtol * scale * std::sqrt(static_cast<double>(n));
  if ((CaT * mu - grad).norm() > limit) return PolishCode::kRejected;
  if ((CaT * mu_cut - grad).norm() <= limit) return PolishCode::kCertified;
  return PolishCode::kUndecided;
}

}  // namespace

PolishCode polish(const MapRowMatrix& H, const MapVector& g, const MapRowMatrix& C,
                  const MapVector& lo, const MapVector& hi, const MapVector& x0,
                  const MapVector& duals, const PolishTolerances& tol, Eigen::VectorXd& x) {
  const Eigen::Index m = C.rows();
  if (H.rows() == 0 || !x0.allFinite()) return PolishCode::kRejected;  // no variable: no QP
  Mask at_lo(m), at_hi(m);
  if (m == 0) return solve_on_active(H, g, C, lo, hi, at_lo, at_hi, tol, x);
  // The guesses of wbik.qp.polish._guesses, in its order: the rows the multipliers push on,
  // then the rows near a bound at each of ACTIVE_TOLS.
  const bool use_duals = duals.size() == m && duals.allFinite();
  const Eigen::VectorXd r = C * x0;
  for (int guess = use_duals ? 0 : 1; guess < 3; ++guess) {
    if (guess == 0) {
      const double big = tol.dual_active_rtol * std::max(duals.cwiseAbs().maxCoeff(), 1e-300);
      for (Eigen::Index i = 0; i < m; ++i) {
        at_lo[i] = std::isfinite(lo[i]) && duals[i] < -big;
        at_hi[i] = std::isfinite(hi[i]) && duals[i] > big;
      }
    } else {
      const double t = tol.active_tol[guess - 1];
      for (Eigen::Index i = 0; i < m; ++i) {
        at_lo[i] = std::isfinite(lo[i]) && r[i] - lo[i] <= t * (1.0 + std::abs(lo[i]));
        at_hi[i] = std::isfinite(hi[i]) && hi[i] - r[i] <= t * (1.0 + std::abs(hi[i]));
      }
    }
    const PolishCode code = solve_on_active(H, g, C, lo, hi, at_lo, at_hi, tol, x);
    if (code != PolishCode::kRejected) return code;
  }
  return PolishCode::kRejected;
}

}  // namespace wbik
