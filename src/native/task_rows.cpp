#include "task_rows.hpp"

#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/spatial/explog.hpp>

#include <stdexcept>

namespace wbik {

int RowTask::dim() const {
  switch (kind) {
    case RowKind::kFrame:
      return 6;
    case RowKind::kPosture:
      return static_cast<int>(selection.size());
    case RowKind::kDamping:
      return static_cast<int>(selection.size());
    default:
      return 3;
  }
}

TaskRows::TaskRows(pinocchio::Model model)
    : model_(std::move(model)), data_(model_), Jframe_(6, model_.nv), dq_goal_(model_.nv) {}

int TaskRows::add(RowKind kind, pinocchio::FrameIndex frame, int row, std::vector<int> selection) {
  if (frame >= model_.frames.size()) throw std::invalid_argument("TaskRows.add: no such frame");
  for (int i : selection)
    if (i < 0 || i >= model_.nv) throw std::invalid_argument("TaskRows.add: a selected coordinate is out of range");
  RowTask t;
  t.kind = kind;
  t.frame = frame;
  t.row = row;
  t.selection = std::move(selection);
  if (kind == RowKind::kPosture) t.q_goal = pinocchio::neutral(model_);
  needs_com_ = needs_com_ || kind == RowKind::kCoM;
  tasks_.push_back(std::move(t));
  return static_cast<int>(tasks_.size()) - 1;
}

void TaskRows::fill(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Map<RowMatrix>& J,
                    Eigen::Map<Eigen::VectorXd>& lo) {
  pinocchio::computeJointJacobians(model_, data_, q);
  pinocchio::updateFramePlacements(model_, data_);
  // From the joint Jacobians just computed: no second kinematics pass.
  if (needs_com_) pinocchio::jacobianCenterOfMass(model_, data_, false);
  for (const auto& t : tasks_) {
    auto rows = J.middleRows(t.row, t.dim());
    auto target = lo.segment(t.row, t.dim());
    switch (t.kind) {
      case RowKind::kFrame: {
        const pinocchio::SE3 M = t.goal.actInv(data_.oMf[t.frame]);
        Jframe_.setZero();
        pinocchio::getFrameJacobian(model_, data_, t.frame, pinocchio::LOCAL, Jframe_);
        pinocchio::Jlog6(M, Jlog6_);
        rows.noalias() = Jlog6_ * Jframe_;
        target = -t.gain * pinocchio::log6(M).toVector();
        break;
      }
      case RowKind::kPosition: {
        Jframe_.setZero();
        pinocchio::getFrameJacobian(model_, data_, t.frame, pinocchio::LOCAL_WORLD_ALIGNED, Jframe_);
        rows = Jframe_.topRows<3>();
        target = t.gain * (t.goal.translation() - data_.oMf[t.frame].translation());
        break;
      }
      case RowKind::kOrientation: {
        const Eigen::Matrix3d R = t.goal.rotation().transpose() * data_.oMf[t.frame].rotation();
        Jframe_.setZero();
        pinocchio::getFrameJacobian(model_, data_, t.frame, pinocchio::LOCAL, Jframe_);
        Eigen::Matrix3d Jlog3;
        pinocchio::Jlog3(R, Jlog3);
        rows.noalias() = Jlog3 * Jframe_.bottomRows<3>();
        target = -t.gain * pinocchio::log3(R);
        break;
      }
      case RowKind::kPosture: {
        pinocchio::difference(model_, t.q_goal, q, dq_goal_);
        rows.setZero();
        for (int i = 0; i < t.dim(); ++i) {
          rows(i, t.selection[i]) = 1.0;
          target[i] = -t.gain * dq_goal_[t.selection[i]];
        }
        break;
      }
      case RowKind::kCoM: {
        rows = data_.Jcom;
        target = -t.gain * (data_.com[0] - t.point);
        break;
      }
      case RowKind::kDamping: {
        rows.setZero();
        for (int i = 0; i < t.dim(); ++i) rows(i, t.selection[i]) = 1.0;
        target.setZero();
        break;
      }
    }
  }
}

}  // namespace wbik
