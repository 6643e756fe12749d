#include "step.hpp"

#include <algorithm>
#include <cmath>

namespace wbik {

StepKernel::StepKernel(TaskRows* rows, ClosedForm& cf, StepArrays arrays, Eigen::Index m,
                       Eigen::Index nq, HardRows hard, bool reversal, double swing,
                       double start_tol, std::vector<int> refine, int max_iterations)
    : rows_(rows), cf_(cf), a_(arrays), n_(cf.nv()), m_(m), nq_(nq), hard_(hard),
      reversal_(reversal), swing_(swing), start_tol_(start_tol), refine_(std::move(refine)),
      max_iterations_(max_iterations) {
  params_.setZero();
  params_[0] = 1.0;  // the closed form writes the default box
}

void StepKernel::keep_box_in(double* dq_prev, double* lb_prev, double* ub_prev) {
  a_.dq_prev = dq_prev;
  a_.lb_prev = lb_prev;
  a_.ub_prev = ub_prev;
}

void StepKernel::set_level_qp(bool on, double eps) {
  params_[6] = on ? 1.0 : 0.0;
  params_[7] = eps;
}

void StepKernel::set_smoothing(double threshold, double null_space) {
  params_[3] = threshold;
  params_[4] = null_space;
}

int StepKernel::solve(const MapVector& q, double vdt, double margin, bool trust, bool& outside) {
  const int L = cf_.levels();
  MapRowMatrix J(a_.J, m_, n_);
  MapVector lo(a_.lo, m_), hi(a_.hi, m_), w(a_.w, m_), eps(a_.eps, L), vlim(a_.vlim, n_);
  MapVectorOut lb(a_.lb, n_), ub(a_.ub, n_), x(out_dq_, n_), sigma(a_.sigma, L),
      added(a_.added, L);
  Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>> ranks(a_.ranks, L), trusted(a_.trusted, L),
      qp_iters(a_.qp_iters, L);
  params_[1] = vdt;
  params_[2] = margin;
  params_[5] = trust ? 1.0 : 0.0;
  MapVector params(params_.data(), 8);
  return cf_.solve(J, lo, hi, w, eps, lb, ub, q, vlim, params, x, ranks, sigma, added, trusted,
                   qp_iters, outside);
}

int StepKernel::step(const MapVector& q, double dt, double vdt, double margin, bool trust,
                     bool have_prev, double tolerance, bool refine, double* out, int& flags) {
  flags = 0;
  const Eigen::Index n = n_, m = m_, L = cf_.levels();
  double* v = out;
  out_dq_ = out + n;
  if (rows_ != nullptr) {
    Eigen::Map<RowMatrix> J(a_.J, m, n);
    Eigen::Map<Eigen::VectorXd> lo(a_.lo, m), hi(a_.hi, m);
    rows_->fill(q, J, lo, hi);
  }
  bool outside = false;
  int code = solve(q, vdt, margin, trust, outside);
  if (outside) flags |= kOutside;
  if (code != kDone) return code;
  Eigen::Map<Eigen::VectorXd> dq(out_dq_, n);
  bool finite = std::isfinite(dq.squaredNorm()) || dq.allFinite();
  if (reversal_ && a_.dq_prev != nullptr) {
    // As Solver._reversed and _update_trust_region: a first step's box is kept whatever it
    // holds; a later one is tested and kept when finite.
    bool reversed = false;
    if (!have_prev) {
      std::copy(out_dq_, out_dq_ + n, a_.dq_prev);
      std::copy(a_.lb, a_.lb + n, a_.lb_prev);
      std::copy(a_.ub, a_.ub + n, a_.ub_prev);
    } else if (finite) {
      reversed = reversal_and_keep(out_dq_, a_.lb, a_.ub, a_.dq_prev, a_.lb_prev, a_.ub_prev, n,
                                   swing_);
    }
    if (reversed) {
      flags |= kReversed;
      if (!trust) {  // rule 3 takes a step that would reverse a joint at once
        flags |= kResolved;
        bool ignored = false;
        code = solve(q, vdt, margin, true, ignored);
        if (code != kDone) return code;
        finite = std::isfinite(dq.squaredNorm()) || dq.allFinite();
        std::copy(out_dq_, out_dq_ + n, a_.dq_prev);
      }
    }
  }
  if (!finite) flags |= kNonFinite;
  MapRowMatrix J(a_.J, m, n);
  MapVector lo(a_.lo, m), hi(a_.hi, m);
  for (auto i = hard_.in_start; i < hard_.in_stop; ++i)
    if (lo[i] > start_tol_ || hi[i] < -start_tol_) flags |= kHardOutside;
  const auto me = hard_.eq_stop - hard_.eq_start;
  if (me > 0) {
    const double r2 = (J.middleRows(hard_.eq_start, me) * dq - lo.segment(hard_.eq_start, me))
                          .squaredNorm();
    if (!(r2 <= tolerance * tolerance)) flags |= kNotHeld;
  }
  for (Eigen::Index k = 0; k < L; ++k)
    if (a_.trusted[k] != 0) flags |= kTrusted;
  double* residuals = out + 4 * n + nq_ + 3 * m + 5 * L;
  constexpr int not_plain = kOutside | kNonFinite | kHardOutside | kNotHeld;
  if (refine && rows_ != nullptr && !refine_.empty() && !(flags & not_plain)) {
    // As wbik.refinement.ContactRefinement.apply: the tasks with gain > 0 this step.
    refining_.clear();
    for (int k : refine_)
      if (rows_->task(static_cast<size_t>(k)).gain > 0) refining_.push_back(k);
    if (!refining_.empty()) {
      Eigen::Map<RowMatrix> Jm(a_.J, m, n);
      Eigen::Map<Eigen::VectorXd> lom(a_.lo, m);
      const Refinement r = rows_->refine(q, Eigen::VectorXd(dq), MapVector(a_.lb, n),
                                         MapVector(a_.ub, n), tolerance, refining_, Jm, lom,
                                         max_iterations_);
      if (r.handed_over) {
        flags |= kHandedOver;
      } else {
        flags |= kRefined;
        dq = r.dq;
        if (reversal_ && a_.dq_prev != nullptr) std::copy(out_dq_, out_dq_ + n, a_.dq_prev);
        for (size_t i = 0; i < r.residuals.size(); ++i) {
          residuals[i] = r.residuals[i];
          if (!(r.residuals[i] <= tolerance)) flags |= kOffAfterStep;
        }
      }
    }
  }
  // The report's copies: the arrays change next step.
  Eigen::Map<Eigen::VectorXd>(v, n) = dq / dt;
  double* p = out + 2 * n;
  std::copy(a_.lb, a_.lb + n, p);
  std::copy(a_.ub, a_.ub + n, p + n);
  std::copy(q.data(), q.data() + nq_, p + 2 * n);
  p += 2 * n + nq_;
  Eigen::Map<Eigen::VectorXd>(p, m).noalias() = J * dq;
  std::copy(a_.lo, a_.lo + m, p + m);
  std::copy(a_.hi, a_.hi + m, p + 2 * m);
  p += 3 * m;
  for (Eigen::Index k = 0; k < L; ++k) {
    p[k] = static_cast<double>(a_.ranks[k]);
    p[L + k] = a_.sigma[k];
    p[2 * L + k] = a_.added[k];
    p[3 * L + k] = static_cast<double>(a_.trusted[k]);
    p[4 * L + k] = static_cast<double>(a_.qp_iters[k]);
  }
  return code;
}

}  // namespace wbik
