// Active-set polishing of an approximate QP solution with a KKT certificate: the native form of
// wbik.qp.polish (the NumPy reference), its non-negative least squares included.
#pragma once

#include "closed_form.hpp"

namespace wbik {

// polish()'s outcome: a certified point; no certified point on any guess; or a guess that only
// the reference can decide (the native non-negative least squares ran out of iterations).
enum class PolishCode : int { kCertified = 0, kRejected = 1, kUndecided = 2 };

// The thresholds of wbik.qp.polish, passed from Python so that the two cannot drift apart.
struct PolishTolerances {
  double active_tol[2];     // ACTIVE_TOLS
  double dual_active_rtol;  // DUAL_ACTIVE_RTOL
  double feas_tol;          // FEAS_TOL
  double kkt_rtol;          // KKT_RTOL
};

// min 1/2 x'Hx + g'x s.t. lo <= C x <= hi (infinite entries: no bound), from the approximate
// point x0 and, when duals has one entry per row, the backend's row multipliers (positive at
// hi, negative at lo). On kCertified, x holds the exact optimum of the first guessed active set
// that certifies, the guesses tried in the reference's order.
PolishCode polish(const MapRowMatrix& H, const MapVector& g, const MapRowMatrix& C,
                  const MapVector& lo, const MapVector& hi, const MapVector& x0,
                  const MapVector& duals, const PolishTolerances& tol, Eigen::VectorXd& x);

}  // namespace wbik
