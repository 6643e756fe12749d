// The rows of the built-in tasks, written natively into the solver's row arrays: one kinematics
// pass (joint Jacobians, frame placements, the CoM when a task needs it) and each task's
// J dq = -gain e, exactly as the tasks' Python fill_rows write them (src/wbik/tasks/; the tests
// hold the two equal through Solver(jit=False), which always fills in Python).
#pragma once

#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/spatial/se3.hpp>

#include <Eigen/Core>
#include <vector>

#include "closed_form.hpp"

namespace wbik {

// The task kinds of src/wbik/cascade/native_rows.py (the table that maps task classes here).
enum class RowKind : int {
  kFrame = 0,        // FrameTask: Jlog6(T_t^-1 T) J_local, e = log6(T_t^-1 T)
  kPosition = 1,     // PositionTask: LOCAL_WORLD_ALIGNED translation rows, e = p - p_t
  kOrientation = 2,  // OrientationTask: Jlog3(R_t^T R) J_local angular rows, e = log3(R_t^T R)
  kPosture = 3,      // PostureTask / JointTask: selected rows of I, e = difference(q_t, q)
  kCoM = 4,          // CoMTask: Jcom, e = c - c_t
  kDamping = 5,      // DampingTask: I, e = 0
};

struct RowTask {
  RowKind kind;
  pinocchio::FrameIndex frame = 0;
  int row = 0;                 // first row in the layout's arrays
  double gain = 1.0;
  std::vector<int> selection;  // posture: the velocity coordinates it drives
  pinocchio::SE3 goal = pinocchio::SE3::Identity();  // frame; position (translation); orientation
  Eigen::VectorXd q_goal;      // posture
  Eigen::Vector3d point = Eigen::Vector3d::Zero();   // CoM
  int dim() const;
};

class TaskRows {
 public:
  explicit TaskRows(pinocchio::Model model);
  int add(RowKind kind, pinocchio::FrameIndex frame, int row, std::vector<int> selection);
  RowTask& task(size_t k) { return tasks_.at(k); }
  size_t size() const { return tasks_.size(); }
  const pinocchio::Model& model() const { return model_; }
  // Kinematics at q, then every task's rows into J (row-major, nv columns) and lo.
  void fill(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Map<RowMatrix>& J,
            Eigen::Map<Eigen::VectorXd>& lo);

 private:
  pinocchio::Model model_;
  pinocchio::Data data_;
  std::vector<RowTask> tasks_;
  bool needs_com_ = false;
  pinocchio::Data::Matrix6x Jframe_;
  Eigen::Matrix<double, 6, 6> Jlog6_;
  Eigen::VectorXd dq_goal_;
};

}  // namespace wbik
