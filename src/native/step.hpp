// The common step in one native call: the built-in tasks' rows (TaskRows), the default joint box
// and the closed-form cascade (ClosedForm), smoothing rule 3's trigger, the checks a step's
// status needs, and the copies its report keeps. wbik.cascade.native_step drives it; wherever a
// step needs more (a level's QP, a hard task refined or not held, a joint outside its limits), it
// says so in its flags and Python goes on from what it wrote (src/wbik/solver.py). (The last
// level's QP, when the box stops it, runs here too: closed_form.hpp.)
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "closed_form.hpp"
#include "task_rows.hpp"

namespace wbik {

// What StepKernel::step found (wbik.cascade.native_step.StepFlag mirrors them).
enum StepFlag : int {
  kOutside = 1,       // the box found a joint outside its limits (Python names it)
  kReversed = 2,      // rule 3's trigger fired on this step
  kResolved = 4,      // ... and the step was solved again with rule 3 on
  kTrusted = 8,       // rule 3 acted on some level
  kNonFinite = 16,    // dq is not finite
  kHardOutside = 32,  // a hard inequality row is violated at the start
  kNotHeld = 64,      // the hard equality rows are not held to the tolerance
  kRefined = 128,     // the contact refinement ran here: out holds the step it returned
  kHandedOver = 256,  // the contact refinement needs Python's (a box-constrained correction)
  kOffAfterStep = 512,  // a refined hard task is off by more than the tolerance at q + dq
};

// The Python-owned arrays the kernel works in (the row layout's, the box's, the closed form's
// per-level outputs, the previous step's dq and box), bound once; the binding keeps them alive.
struct StepArrays {
  double *J, *lo, *hi, *w, *eps, *lb, *ub;
  const double* vlim;
  int64_t *ranks, *trusted, *qp_iters;
  double *sigma, *added;
  double *dq_prev = nullptr, *lb_prev = nullptr, *ub_prev = nullptr;
};

// Row ranges of level 0 (the hard tasks) in the arrays: equalities [eq_start, eq_stop),
// inequalities [in_start, in_stop).
struct HardRows {
  Eigen::Index eq_start, eq_stop, in_start, in_stop;
};

class StepKernel {
 public:
  // rows may be null (no built-in task); m rows in the arrays, nq configuration coordinates.
  // reversal: smoothing's trust_region is "after_reversal", with that swing. refine: the
  // TaskRows indices of the hard equality tasks the contact refinement corrects here (empty:
  // none, or Python's refinement), at most max_iterations corrections.
  StepKernel(TaskRows* rows, ClosedForm& cf, StepArrays arrays, Eigen::Index m, Eigen::Index nq,
             HardRows hard, bool reversal, double swing, double start_tol,
             std::vector<int> refine, int max_iterations);
  void keep_box_in(double* dq_prev, double* lb_prev, double* ub_prev);
  // Smoothing rules 1 and 2's parameters (Smoothing.threshold, null_space).
  void set_smoothing(double threshold, double null_space);
  // The closed form's native level QPs on or off, with ProxQP's eps.
  void set_level_qp(bool on, double eps);
  Eigen::Index nv() const { return n_; }
  Eigen::Index nq() const { return nq_; }
  // Number of doubles step() writes into `out`.
  Eigen::Index out_size() const {
    return 4 * n_ + nq_ + 3 * m_ + 5 * cf_.levels() + static_cast<Eigen::Index>(refine_.size());
  }

  // One step at q: rows, box (velocity limit times vdt, position limits minus margin), closed
  // form (rule 3 on with `trust`), rule 3's trigger against the kept box (have_prev: there is
  // one), checks, then (with `refine`, on a step whose checks all passed) the contact
  // refinement of the tasks with gain > 0 among `refine`. Writes out = [velocity | dq | lb |
  // ub | q | J dq | lo | hi | ranks | sigma | added | trusted | qp_iters | residuals] (ranks to
  // qp_iters one entry per level; the residual at q + dq of each refined task, in order) once the closed
  // form is done. Returns the closed form's code (kDone, or the level Python takes over) and
  // sets `flags`.
  int step(const MapVector& q, double dt, double vdt, double margin, bool trust, bool have_prev,
           double tolerance, bool refine, double* out, int& flags);

 private:
  int solve(const MapVector& q, double vdt, double margin, bool trust, bool& outside);

  TaskRows* rows_;
  ClosedForm& cf_;
  StepArrays a_;
  Eigen::Index n_, m_, nq_;
  HardRows hard_;
  bool reversal_;
  double swing_, start_tol_;
  std::vector<int> refine_, refining_;
  int max_iterations_;
  Eigen::Matrix<double, 8, 1> params_;
  double* out_dq_ = nullptr;  // this step's dq, in `out`
};

}  // namespace wbik
