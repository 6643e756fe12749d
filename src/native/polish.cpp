// See polish.hpp; each step mirrors wbik.qp.polish (its docstring has the maths).
#include "polish.hpp"

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace wbik {
namespace {

using Mask = std::vector<char>;

// min |M y - b| over y >= 0 by Lawson and Hanson's active-set method (the problem
// scipy.optimize.nnls solves for the reference): the residual norm, or +inf when it runs past
// max_iter inner steps or leaves the finite numbers.
double nnls_residual(const Eigen::MatrixXd& M, const Eigen::VectorXd& b, int max_iter) {
  const Eigen::Index k = M.cols();
  Eigen::VectorXd y = Eigen::VectorXd::Zero(k), z(k);
  Mask passive(static_cast<size_t>(k), 0), excluded(static_cast<size_t>(k), 0);
  const double eps = std::numeric_limits<double>::epsilon();
  // The round-off of w = M^T (b - M y): a column whose w is below it does not enter.
  const double tol = 10.0 * eps * static_cast<double>(std::max<Eigen::Index>(M.rows(), k)) *
                     (M.size() ? M.cwiseAbs().colwise().sum().maxCoeff() : 0.0) *
                     std::max(1.0, b.size() ? b.cwiseAbs().maxCoeff() : 0.0);
  // The least squares on the passive columns, zero elsewhere.
  auto solve_passive = [&]() {
    std::vector<Eigen::Index> cols;
    for (Eigen::Index j = 0; j < k; ++j)
      if (passive[j]) cols.push_back(j);
    Eigen::MatrixXd Mp(M.rows(), static_cast<Eigen::Index>(cols.size()));
    for (size_t c = 0; c < cols.size(); ++c) Mp.col(static_cast<Eigen::Index>(c)) = M.col(cols[c]);
    const Eigen::VectorXd zp = Mp.colPivHouseholderQr().solve(b);
    z.setZero();
    for (size_t c = 0; c < cols.size(); ++c) z[cols[c]] = zp[static_cast<Eigen::Index>(c)];
  };
  int iterations = 0;
  for (;;) {
    const Eigen::VectorXd w = M.transpose() * (b - M * y);
    Eigen::Index best = -1;
    for (Eigen::Index j = 0; j < k; ++j)
      if (!passive[j] && !excluded[j] && w[j] > tol && (best < 0 || w[j] > w[best])) best = j;
    if (best < 0) break;  // the KKT conditions hold
    if (++iterations > max_iter) return std::numeric_limits<double>::infinity();
    passive[best] = 1;
    solve_passive();
    if (!(z[best] > 0.0)) {
      // It entered on round-off (the passive columns span it): out, until y moves.
      passive[best] = 0;
      excluded[best] = 1;
      continue;
    }
    for (;;) {
      bool positive = true;
      for (Eigen::Index j = 0; j < k; ++j)
        if (passive[j] && !(z[j] > 0.0)) positive = false;
      if (positive) {
        y = z;
        break;
      }
      if (++iterations > max_iter) return std::numeric_limits<double>::infinity();
      // Step from y towards z until a passive entry reaches zero; it leaves the passive set.
      double alpha = 1.0;
      for (Eigen::Index j = 0; j < k; ++j)
        if (passive[j] && !(z[j] > 0.0)) {
          const double d = y[j] - z[j];
          alpha = std::min(alpha, d > 0.0 ? y[j] / d : 0.0);
        }
      y += alpha * (z - y);
      const double zero = 10.0 * eps * std::max(1.0, y.cwiseAbs().maxCoeff());
      for (Eigen::Index j = 0; j < k; ++j)
        if (passive[j] && y[j] <= zero) {
          passive[j] = 0;
          y[j] = 0.0;
        }
      if (!y.allFinite()) return std::numeric_limits<double>::infinity();
      solve_passive();
    }
    std::fill(excluded.begin(), excluded.end(), 0);  // y moved: every column may enter again
  }
  return (M * y - b).norm();
}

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
  const double scale = 1.0 + (g.size() ? g.cwiseAbs().maxCoeff() : 0.0) +
                       H.cwiseAbs().maxCoeff() * (1.0 + x.cwiseAbs().maxCoeff());
  const double limit = tol.kkt_rtol * scale * std::sqrt(static_cast<double>(n));
  // The reference's non-negative least squares grad = sum lambda_i n_i (n_i = C_i at lo,
  // -C_i at hi, a row active at both ends in both columns).
  auto nnls_decides = [&]() {
    Eigen::Index cols = 0;
    for (Eigen::Index i : rows) cols += (at_lo[i] ? 1 : 0) + (at_hi[i] ? 1 : 0);
    Eigen::MatrixXd Mn(n, cols);
    Eigen::Index c = 0;
    for (Eigen::Index i : rows)
      if (at_lo[i]) Mn.col(c++) = C.row(i).transpose();
    for (Eigen::Index i : rows)
      if (at_hi[i]) Mn.col(c++) = -C.row(i).transpose();
    const double resid = nnls_residual(Mn, grad, 50 * static_cast<int>(cols + 1));
    if (!std::isfinite(resid)) return PolishCode::kUndecided;  // (out of iterations)
    return resid <= limit ? PolishCode::kCertified : PolishCode::kRejected;
  };
  // Decided at once when the active rows are independent: the least-squares multipliers mu of
  // grad = Ca' mu are unique, and nnls's residual lies between theirs and that of mu with its
  // wrong-signed entries cut to zero; by the non-negative least squares otherwise.
  if (rank < k || both) return nnls_decides();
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
  if ((CaT * mu - grad).norm() > limit) return PolishCode::kRejected;
  if ((CaT * mu_cut - grad).norm() <= limit) return PolishCode::kCertified;
  return nnls_decides();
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
