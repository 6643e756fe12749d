// Global IK on pose targets: the Levenberg-Marquardt loop of wbik.pose_ik in C++ (its Python
// loop is the reference the tests hold this one to). One attempt iterates
//   e = stacked target errors (log6 of target^-1 T, p - p_t, log3(R_t^T R))
//   J = stacked frame Jacobians (LOCAL; world-aligned for position targets)
//   dq = J^T (J J^T + lambda I)^-1 e,  lambda = LM_SCALE |e|^2 + floor,  q <- q - dq
// with |dq| capped, a projected step at the joint limits, and random restarts while the
// restart count and the time budget allow. docs/native.md lists the pieces.
#pragma once

#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/spatial/se3.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <cstdint>
#include <random>
#include <string>
#include <vector>

namespace wbik {

enum class PoseKind : int { kFrame = 0, kPosition = 1, kOrientation = 2 };

struct PoseTarget {
  PoseKind kind;
  pinocchio::FrameIndex frame;
  std::vector<int> rows;  // the masked rows of the task's error (0..5 or 0..2)
  bool full;
  pinocchio::SE3 goal;    // position targets read its translation, orientation its rotation
};

struct PoseSettings {
  double tolerance;
  int max_iterations;
  double time_budget;  // seconds, < 0: none
  long long restarts;
  double damping;
  bool cpu_clock;      // process CPU time (else the monotonic wall clock)
  double lm_scale, lm_floor, max_step;
  int stall;
};

struct PoseResult {
  Eigen::VectorXd q;
  bool success = false;
  long long iterations = 0, attempts = 0;
  double time = 0.0;
  std::vector<double> errors;   // each target's largest masked axis error at q
  std::vector<double> history;  // the largest axis error of all targets at each iteration
};

// How restarts draw a configuration (as wbik.Robot.random_configuration).
struct Sampler {
  Eigen::VectorXd q_ref, lower, upper, r_lo, r_span;
  std::vector<int64_t> limited_q, limited_v, free_v;
  int base_nv = 0;
};

class PoseIK {
 public:
  PoseIK(pinocchio::Model model, std::vector<PoseTarget> targets, Eigen::VectorXd lo,
         Eigen::VectorXd hi, Sampler sampler);
  PoseResult solve(const Eigen::VectorXd& q0, const PoseSettings& s, uint64_t seed);
  std::vector<PoseTarget>& targets() { return targets_; }
  const pinocchio::Model& model() const { return model_; }
  int rows() const { return m_; }

 private:
  double errors(const Eigen::VectorXd& q, Eigen::VectorXd& e, double& worst_extra);
  // At the q of the last errors() call.
  void jacobian(Eigen::MatrixXd& J);
  Eigen::VectorXd random_configuration(std::mt19937_64& rng);

  pinocchio::Model model_;
  pinocchio::Data data_;
  std::vector<PoseTarget> targets_;
  Eigen::VectorXd lo_, hi_;
  Sampler sampler_;
  int m_;
  bool simple_;
  pinocchio::Data::Matrix6x Jframe_;
  // The loop's buffers, sized on first use.
  Eigen::MatrixXd H_, Jf_;
  Eigen::LLT<Eigen::MatrixXd> llt_;
  Eigen::VectorXd dq_, dqf_;
  std::vector<int> free_, out_idx_;
};

}  // namespace wbik
