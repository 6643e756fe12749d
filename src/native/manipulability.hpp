// Yoshikawa's manipulability index of a frame Jacobian and its gradient (wbik.tasks.
// manipulability_task drives it; its module notes hold the maths). For the (6, k) Jacobian J6
// on the frame's support columns, the index uses rows r0 : r0 + m and the kept columns:
//   w = sqrt(det(Jr Jr^T)) (m <= k) or sqrt(det(Jr^T Jr)),  dw = <M, dJr>_F,
// M = w (Jr^+)^T by a Cholesky solve of the Gram matrix at full rank, else
// sum_i (prod_{l != i} sigma_l) u_i v_i^T from the SVD (near a singularity: no 1/sigma). The
// Jacobian's derivative follows from its own columns (l_i; omega_i):
//   grad_j = omega_j . sum_i A_ij (l_i x M_l,i + omega_i x M_a,i) + l_j . sum_i T_ij (omega_i x M_l,i)
// with A_ij = 1 when joint(j) is joint(i) or above it, T = A (WORLD) or A - 1 (LOCAL_WORLD_ALIGNED).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "closed_form.hpp"  // RowMatrix, MapRowMatrix, MapVectorOut

namespace wbik {

// w and M (the shape of Jr) with dw = <M, dJr>_F, for the (m, c) rows Jr of a Jacobian, m <= 6. The
// Cholesky path holds while the smallest diagonal entry of the Gram matrix's factor is above
// chol_rtol times the largest; the SVD takes over below.
double weight_matrix(const Eigen::Ref<const RowMatrix>& Jr, double chol_rtol,
                     Eigen::Ref<RowMatrix> M);

class Manipulability {
 public:
  // nv: columns of the frame Jacobians given to gradient; active: the frame's support columns
  // (k); keep: the positions in `active` of the columns in the index; above (k x k):
  // above(i, j) = 1 when joint(active[j]) is joint(active[i]) or above it; world: the Jacobian
  // is WORLD's (else LOCAL_WORLD_ALIGNED); rows r0 : r0 + m of the Jacobian enter the index.
  Manipulability(int nv, std::vector<int64_t> active, std::vector<int64_t> keep,
                 Eigen::Matrix<int8_t, Eigen::Dynamic, Eigen::Dynamic> above, bool world, int r0,
                 int m, double chol_rtol);

  // w, and its gradient over the support columns written into grad (k), from the frame's
  // (6, nv) Jacobian as Pinocchio returns it. A non-finite entry in J's support columns gives
  // w = NaN and a NaN gradient.
  double gradient(const MapRowMatrix& J, MapVectorOut& grad) const;

  int nv() const { return nv_; }
  int k() const { return static_cast<int>(active_.size()); }

 private:
  int nv_;
  std::vector<Eigen::Index> active_, keep_;
  Eigen::Matrix<int8_t, Eigen::Dynamic, Eigen::Dynamic> above_;
  bool world_;
  int r0_, m_;
  double chol_rtol_;
};

}  // namespace wbik
