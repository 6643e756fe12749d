// One QP level solved natively: ProxSuite's dense ProxQP, warm-started from the last solve of the
// same shape (then cold, once), polished on its active set (polish.hpp) and used only when ProxQP
// solved it and the polished point's KKT certificate holds: the cases of
// wbik.cascade.level_qp.solve_certified (the reference) that certify without its fallback; the
// reference takes every other one.
// ProxSuite's headers stay in level_qp.cpp.
#pragma once

#include <Eigen/Core>
#include <memory>

#include "closed_form.hpp"
#include "polish.hpp"

namespace wbik {

// wbik.qp.proxqp_backend's settings (Python holds the one copy) and the polish's thresholds.
struct LevelQPSettings {
  double eps = 1e-7;
  int max_iter = 500;
  int max_iter_in = 20;
  double infeasibility_eps = 1e-8;
  PolishTolerances polish{};
};

class LevelQP {
 public:
  LevelQP();
  ~LevelQP();
  LevelQP(LevelQP&&) noexcept;
  LevelQP& operator=(LevelQP&&) noexcept;
  // Forget the warm start.
  void reset();
  // min 1/2 z'Hz + g'z  s.t. lo <= C z <= hi (and box_lo <= z <= box_hi with `box`). H is
  // symmetric (both triangles). True when ProxQP solved it and the polished point certifies:
  // z, with ProxQP's iterations; false when the Python path must decide (not solved, a polish
  // the reference must decide or rejects, an error).
  bool solve(const Eigen::MatrixXd& H, const Eigen::VectorXd& g, const RowMatrix& C,
             const Eigen::VectorXd& lo, const Eigen::VectorXd& hi, bool box,
             const Eigen::VectorXd& box_lo, const Eigen::VectorXd& box_hi,
             const LevelQPSettings& settings, Eigen::VectorXd& z, int& iterations);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace wbik
