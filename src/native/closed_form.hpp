// The strict cascade's closed form: every level's damped least squares in the free space of the
// levels above it, checked against the joint box and the inequality rows. The maths is that of
// wbik.cascade.spaces.StackedBasis (docs/design.md, "the closed-form shortcut"); the NumPy
// cascade (wbik.cascade.reference) is the reference the tests hold this code to.
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Eigenvalues>
#include <Eigen/Householder>
#include <Eigen/QR>
#include <cstdint>
#include <memory>
#include <vector>

namespace wbik {

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MapRowMatrix = Eigen::Map<const RowMatrix>;
using MapVector = Eigen::Map<const Eigen::VectorXd>;
using MapVectorOut = Eigen::Map<Eigen::VectorXd>;

// Return codes besides a level index k >= 0 (that level's rows need the NumPy cascade:
// rank-revealing pivots). INFEASIBLE - k: level k's closed form leaves the box or its rows.
constexpr int kDone = -1;
constexpr int kInfeasible = -2;

// Thresholds, given by Python (wbik.cascade.records and wbik.limits hold the one copy).
struct Tolerances {
  double rank_rtol;    // relative pivot size below which a level is rank deficient
  double feas_tol;     // slack on the inequality rows
  double outside_tol;  // a joint further than this outside its limits is reported
};

// Rules 1 and 2 of wbik.cascade.smoothing.Smoothing (threshold 0: off).
struct Smoothing {
  double threshold;
  double null_space;
};

// The default joint box: velocity limits times dt, and position limits (minus a margin) as
// bounds on dq, widened to admit dq = 0 for a joint that starts outside.
struct DefaultBox {
  RowMatrix limits;                            // 2 x k: lower, upper position limits
  Eigen::Matrix<int64_t, 2, Eigen::Dynamic> index;  // 2 x k: q index, v index
  // Writes lb, ub; true when some joint starts outside its limits (the caller names it).
  bool write(const MapVector& q, const MapVector& vlim, double vdt, double margin,
             double outside_tol, MapVectorOut& lb, MapVectorOut& ub) const;
};

// Smoothing rule 3's trigger (wbik.cascade.smoothing.reversed_between_bounds, the NumPy
// reference): some joint's step changes sign against the previous one by at least `swing` of the
// box's width, on a bound before or after. Keeps this step's dq and box as the previous ones.
bool reversal_and_keep(const double* dq, const double* lb, const double* ub, double* dq_prev,
                       double* lb_prev, double* ub_prev, Eigen::Index n, double swing);

class LevelQP;  // level_qp.hpp
struct LevelQPSettings;

class ClosedForm {
 public:
  // meta = [L, last, eq_off[0..L], in_off[0..L]]: row offsets of each level's equality rows
  // then inequality rows in the stacked J, `last` the last level with rows.
  // task_off: [start, stop) of the equality rows of each task the smoothing examines, flat.
  ClosedForm(const std::vector<int64_t>& meta, int nv, DefaultBox box, Tolerances tol,
             std::vector<int64_t> task_off);
  ~ClosedForm();
  // The native level QPs (level_qp.hpp) with these settings, and the relaxation of their frozen
  // rows and bounds (wbik.cascade.records.DEGENERACY_RELAX).
  void set_level_qp(const LevelQPSettings& settings, double relax);
  // Forget the level QPs' warm starts.
  void reset_level_qp();

  // The cascade at one step. `params` = [write box (0/1), dt scale, margin, smoothing
  // threshold, smoothing null_space, trust region on (0/1), native level QPs (0/1), their
  // ProxQP eps]; x, ranks, sigma, added, trusted (rule 3 acted on the level) and qp_iters (the
  // native QP's iterations on a level it solved, else -1) are outputs. When a level's closed
  // form leaves the box, the rows above or its own inequality rows and the native QPs are on,
  // the level goes to its QP, and the cascade goes on from its answer when that certifies
  // (else the code is kInfeasible - k, as without them). sigma[k] is level
  // k's smallest projected singular value of a task over its largest row cost (levels 1..,
  // -1 where not computed), added[k] the damping smoothing rules 1 and 2 added to it
  // (wbik.cascade.smoothing). Returns the code; `outside` says the box found a joint outside.
  int solve(const MapRowMatrix& J, const MapVector& lo, const MapVector& hi, const MapVector& w,
            const MapVector& eps, MapVectorOut& lb, MapVectorOut& ub, const MapVector& q,
            const MapVector& vlim, const MapVector& params, MapVectorOut& x,
            Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>>& ranks, MapVectorOut& sigma,
            MapVectorOut& added, Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>>& trusted,
            Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>>& qp_iters, bool& outside);

  int levels() const { return L_; }
  int nv() const { return n_; }
  // Equality rows above the last level: with as many as nv, no level keeps any freedom.
  int rows_above_last() const { return m_; }

 private:
  bool feasible(const Eigen::VectorXd& x, const MapVectorOut& lb, const MapVectorOut& ub,
                const MapRowMatrix& J, int start, int stop) const;
  // Level k's QP (wbik.cascade.level_qp.solve_level_qp) in the free space the levels above leave
  // (x = x_base_ + N z, N = Q[:, eq_off_[k]:]; the whole space, with the box as the QP's box,
  // when no equality rows are above), its own inequality rows relaxed by slacks: x on success,
  // with the iterations. r is the level's weighted residual at x_base_, eps_k its damping,
  // added_k smoothing's on the level's row space.
  bool level_qp(int k, const Eigen::VectorXd& r, double eps_k, double added_k,
                const MapVectorOut& lb, const MapVectorOut& ub, const MapRowMatrix& J,
                const MapVector& w, double eps, Eigen::VectorXd& x, int& iterations);
  // Rule 3 for the level whose rows in its own coordinates are C_ (increment starting at
  // xq_base_[seg]): the extra damping found, with xq and x set to the damped step.
  double trust_region(const Eigen::VectorXd& r, double lam0, const MapVectorOut& lb,
                      const MapVectorOut& ub, const MapRowMatrix& J, int rows_end,
                      Eigen::Index seg, bool use_q, Eigen::VectorXd& xq, Eigen::VectorXd& x);

  std::vector<int64_t> task_off_;
  int L_, last_, n_, m_;
  std::vector<int64_t> eq_off_, in_off_;
  DefaultBox box_;
  Tolerances tol_;
  // Per-step buffers, sized once.
  RowMatrix WA_;
  Eigen::VectorXd wb_, lo_w_, hi_w_, xw_, xq_, xq_base_, x_base_, xt_, xtq_;
  Eigen::MatrixXd C_;  // the current level's rows in its own coordinates (transposed)
  Eigen::MatrixXd WAt_, P_;
  Eigen::MatrixXd G_, H_, H0_;  // a level's Gram matrix (lower triangle), damped, undamped
  Eigen::LLT<Eigen::MatrixXd> llt_, llt0_;
  // The native level QPs, one per level (warm-started from its own last solve; none until
  // set_level_qp), and their buffers.
  std::vector<std::unique_ptr<LevelQP>> level_qps_;
  std::unique_ptr<LevelQPSettings> qp_settings_;
  double relax_ = 0.0;
  Eigen::VectorXd r_level_, qg_, qlo_, qhi_, qbox_lo_, qbox_hi_, qz_;
  Eigen::MatrixXd qH_, qG_, qMt_, N_;
  RowMatrix qC_;
  Eigen::HouseholderQR<Eigen::MatrixXd> qr_;
};

}  // namespace wbik
