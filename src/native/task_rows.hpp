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
  kCoMPolygon = 6,   // CoMPolygonTask: n_i^T Jcom_xy, e_i = n_i^T c_xy - (h_i - margin), e <= upper
};

// A support polygon's half-planes (CoMPolygonTask.halfplanes, the reference): the convex hull of
// the soles' corners, kept until a contact moves by more than the recompute tolerance.
struct SupportPolygon {
  double half_length = 0.0, half_width = 0.0, margin = 0.0, recompute_tol = 0.0;
  double collinear_tol = 0.0;  // a hull corner this close [m] to its neighbours' line is dropped
  double generation = -1.0;    // the Python task's polygon generation (a change: a new polygon)
  Eigen::VectorXd lower, upper;  // per row; +-inf where a side is open
  bool cached = false;
  Eigen::VectorXd key;  // per contact its translation and rotation(0:2, 0)
  Eigen::Matrix<double, Eigen::Dynamic, 2> normals;
  Eigen::VectorXd offsets;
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
  SupportPolygon polygon;      // CoM polygon (its contact frames in `selection`)
  int dim() const;
  bool inequality() const { return kind == RowKind::kCoMPolygon; }
};

// What TaskRows::refine returns: the step to return, each task's residual at q + dq, whether
// the correction was kept; or `handed_over` when a case needs the Python refinement (a
// correction outside the joint box, a singular correction system).
struct Refinement {
  bool handed_over = false;
  bool corrected = false;
  Eigen::VectorXd dq;
  std::vector<double> residuals;
};

class TaskRows {
 public:
  explicit TaskRows(pinocchio::Model model);
  int add(RowKind kind, pinocchio::FrameIndex frame, int row, std::vector<int> selection);
  RowTask& task(size_t k) { return tasks_.at(k); }
  size_t size() const { return tasks_.size(); }
  const pinocchio::Model& model() const { return model_; }
  // Kinematics at q, then every task's rows into J (row-major, nv columns) and lo (an
  // equality's targets, an inequality's lower bounds), hi (an inequality's upper bounds).
  void fill(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Map<RowMatrix>& J,
            Eigen::Map<Eigen::VectorXd>& lo, Eigen::Map<Eigen::VectorXd>& hi);
  // The contact refinement of src/wbik/refinement.py for hard equality tasks `hard` (indices
  // of frame, position, orientation or posture tasks with gain > 0, their rows at q in J, lo
  // from fill): measure them at q + dq against their one-step targets, correct with the
  // least-norm Gauss-Newton step while that helps (at most `max_iterations`).
  Refinement refine(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::VectorXd& dq,
                    const Eigen::Ref<const Eigen::VectorXd>& lb,
                    const Eigen::Ref<const Eigen::VectorXd>& ub, double tolerance,
                    const std::vector<int>& hard, const Eigen::Map<RowMatrix>& J,
                    const Eigen::Map<Eigen::VectorXd>& lo, int max_iterations);

 private:
  // A task's rows (J, -gain e) at the kinematics held in `data` (joint Jacobians computed).
  // q is a VectorXd, not a Ref: Pinocchio's explicit instantiations of integrate and difference
  // are for VectorXd only, and any other type compiles their joint visitors again here (40 s).
  // (The kinematics functions take any vector, through make_const_ref.)
  void write_rows(const RowTask& t, pinocchio::Data& data, const Eigen::VectorXd& q,
                  Eigen::Ref<RowMatrix> rows, Eigen::Ref<Eigen::VectorXd> target);
  // A CoM polygon's rows and bounds at the kinematics in data_ (CoM and its Jacobian computed).
  void write_polygon_rows(RowTask& t, Eigen::Ref<RowMatrix> rows, Eigen::Ref<Eigen::VectorXd> lo,
                          Eigen::Ref<Eigen::VectorXd> hi);
  // A task's error from the placements in `data` and q alone.
  Eigen::VectorXd placement_error(const RowTask& t, const pinocchio::Data& data,
                                  const Eigen::VectorXd& q);
  // Residuals |target_i - e_i(q (+) dq)| and the misses d_i (stacked), scratch at q (+) dq.
  double measure(const Eigen::VectorXd& q, const Eigen::VectorXd& dq,
                 const std::vector<int>& hard, const std::vector<Eigen::VectorXd>& targets,
                 std::vector<double>& residuals, Eigen::VectorXd& miss);

  pinocchio::Model model_;
  pinocchio::Data data_;
  pinocchio::Data scratch_;  // the refinement's kinematics at q (+) dq
  Eigen::VectorXd q_;       // the step's q, copied from the caller's Ref (see write_rows)
  Eigen::VectorXd q_plus_;
  std::vector<RowTask> tasks_;
  bool needs_com_ = false;
  pinocchio::Data::Matrix6x Jframe_;
  Eigen::Matrix<double, 6, 6> Jlog6_;
  Eigen::VectorXd dq_goal_;
  Eigen::VectorXd key_;  // a support polygon's contacts this step (its cache's key)
};

}  // namespace wbik
