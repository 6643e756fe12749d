#include "task_rows.hpp"

#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/spatial/explog.hpp>

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <limits>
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
    case RowKind::kCoMPolygon:
      return 4 * static_cast<int>(selection.size());
    default:
      return 3;
  }
}

TaskRows::TaskRows(pinocchio::Model model)
    : model_(std::move(model)),
      data_(model_),
      scratch_(model_),
      q_(model_.nq),
      q_plus_(model_.nq),
      Jframe_(6, model_.nv),
      dq_goal_(model_.nv) {}

int TaskRows::add(RowKind kind, pinocchio::FrameIndex frame, int row, std::vector<int> selection) {
  if (frame >= model_.frames.size()) throw std::invalid_argument("TaskRows.add: no such frame");
  if (kind == RowKind::kCoMPolygon) {
    if (selection.empty()) throw std::invalid_argument("TaskRows.add: a CoM polygon needs contacts");
    for (int f : selection)
      if (f < 0 || static_cast<size_t>(f) >= model_.frames.size())
        throw std::invalid_argument("TaskRows.add: no such contact frame");
  } else {
    for (int i : selection)
      if (i < 0 || i >= model_.nv)
        throw std::invalid_argument("TaskRows.add: a selected coordinate is out of range");
  }
  RowTask t;
  t.kind = kind;
  t.frame = frame;
  t.row = row;
  t.selection = std::move(selection);
  if (kind == RowKind::kPosture) t.q_goal = pinocchio::neutral(model_);
  needs_com_ = needs_com_ || kind == RowKind::kCoM || kind == RowKind::kCoMPolygon;
  if (kind == RowKind::kCoMPolygon) {
    const auto m = static_cast<Eigen::Index>(t.dim());
    t.polygon.lower.setConstant(m, -std::numeric_limits<double>::infinity());
    t.polygon.upper.setConstant(m, std::numeric_limits<double>::infinity());
  }
  tasks_.push_back(std::move(t));
  return static_cast<int>(tasks_.size()) - 1;
}

void TaskRows::write_rows(const RowTask& t, pinocchio::Data& data, const Eigen::VectorXd& q,
                          Eigen::Ref<RowMatrix> rows,
                          Eigen::Ref<Eigen::VectorXd> target) {
  switch (t.kind) {
    case RowKind::kFrame: {
      const pinocchio::SE3 M = t.goal.actInv(data.oMf[t.frame]);
      Jframe_.setZero();
      pinocchio::getFrameJacobian(model_, data, t.frame, pinocchio::LOCAL, Jframe_);
      pinocchio::Jlog6(M, Jlog6_);
      rows.noalias() = Jlog6_ * Jframe_;
      target = -t.gain * pinocchio::log6(M).toVector();
      break;
    }
    case RowKind::kPosition: {
      Jframe_.setZero();
      pinocchio::getFrameJacobian(model_, data, t.frame, pinocchio::LOCAL_WORLD_ALIGNED, Jframe_);
      rows = Jframe_.topRows<3>();
      target = t.gain * (t.goal.translation() - data.oMf[t.frame].translation());
      break;
    }
    case RowKind::kOrientation: {
      const Eigen::Matrix3d R = t.goal.rotation().transpose() * data.oMf[t.frame].rotation();
      Jframe_.setZero();
      pinocchio::getFrameJacobian(model_, data, t.frame, pinocchio::LOCAL, Jframe_);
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
      rows = data.Jcom;
      target = -t.gain * (data.com[0] - t.point);
      break;
    }
    case RowKind::kDamping: {
      rows.setZero();
      for (int i = 0; i < t.dim(); ++i) rows(i, t.selection[i]) = 1.0;
      target.setZero();
      break;
    }
    case RowKind::kCoMPolygon:  // an inequality: fill() writes it (write_polygon_rows)
      throw std::logic_error("TaskRows: a CoM polygon's rows are written by fill");
  }
}

namespace {

// The convex hull of 2-D points, counter-clockwise (Andrew's monotone chain), without the corners
// within `tol` [m] of the line through their neighbours: wbik.tasks.com_polygon_task.
// convex_hull_2d, the same arithmetic in the same order.
std::vector<Eigen::Vector2d> convex_hull(std::vector<Eigen::Vector2d> pts, double tol) {
  std::sort(pts.begin(), pts.end(), [](const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
    return a[0] < b[0] || (a[0] == b[0] && a[1] < b[1]);
  });
  if (pts.size() <= 2) return pts;
  auto cross = [](const Eigen::Vector2d& o, const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
  };
  std::vector<Eigen::Vector2d> lower, upper;
  for (const auto& p : pts) {
    while (lower.size() >= 2 && cross(lower[lower.size() - 2], lower.back(), p) <= 0) lower.pop_back();
    lower.push_back(p);
  }
  for (auto it = pts.rbegin(); it != pts.rend(); ++it) {
    while (upper.size() >= 2 && cross(upper[upper.size() - 2], upper.back(), *it) <= 0)
      upper.pop_back();
    upper.push_back(*it);
  }
  lower.pop_back();
  upper.pop_back();
  lower.insert(lower.end(), upper.begin(), upper.end());
  std::vector<Eigen::Vector2d>& hull = lower;
  // Round-off leaves corners that lie on an edge (by 1e-16 m either way): dropped, so the
  // polygon's edges are the same whichever way the round-off went.
  size_t i = 0;
  while (hull.size() > 3 && i < hull.size()) {
    const size_t k = hull.size();
    const auto& a = hull[(i + k - 1) % k];
    const auto& b = hull[i];
    const auto& c = hull[(i + 1) % k];
    const double dx = c[0] - a[0], dy = c[1] - a[1];
    if (cross(a, b, c) <= tol * std::sqrt(dx * dx + dy * dy)) {
      hull.erase(hull.begin() + static_cast<std::ptrdiff_t>(i));
      i = 0;
    } else {
      ++i;
    }
  }
  return hull;
}

}  // namespace

void TaskRows::write_polygon_rows(RowTask& t, Eigen::Ref<RowMatrix> rows,
                                  Eigen::Ref<Eigen::VectorXd> lo, Eigen::Ref<Eigen::VectorXd> hi) {
  SupportPolygon& s = t.polygon;
  const auto c = static_cast<Eigen::Index>(t.selection.size());
  Eigen::VectorXd& key = key_;  // (a buffer: no allocation per step)
  key.resize(5 * c);
  for (Eigen::Index i = 0; i < c; ++i) {
    const pinocchio::SE3& T = data_.oMf[static_cast<size_t>(t.selection[i])];
    key.segment<3>(5 * i) = T.translation();
    key[5 * i + 3] = T.rotation()(0, 0);
    key[5 * i + 4] = T.rotation()(1, 0);
  }
  if (!(s.cached && key.size() == s.key.size() &&
        (key - s.key).cwiseAbs().maxCoeff() <= s.recompute_tol)) {
    std::vector<Eigen::Vector2d> pts;
    const double cx[4] = {s.half_length, s.half_length, -s.half_length, -s.half_length};
    const double cy[4] = {s.half_width, -s.half_width, -s.half_width, s.half_width};
    for (Eigen::Index i = 0; i < c; ++i) {
      const pinocchio::SE3& T = data_.oMf[static_cast<size_t>(t.selection[i])];
      const auto& R = T.rotation();
      const auto& p = T.translation();
      for (int j = 0; j < 4; ++j)
        pts.emplace_back(p[0] + R(0, 0) * cx[j] + R(0, 1) * cy[j],
                         p[1] + R(1, 0) * cx[j] + R(1, 1) * cy[j]);
    }
    const std::vector<Eigen::Vector2d> V = convex_hull(std::move(pts), s.collinear_tol);
    const auto k = static_cast<Eigen::Index>(V.size());
    s.normals.resize(k, 2);
    s.offsets.resize(k);
    for (Eigen::Index i = 0; i < k; ++i) {
      const Eigen::Vector2d e = V[static_cast<size_t>((i + 1) % k)] - V[static_cast<size_t>(i)];
      const double norm = std::sqrt(e[1] * e[1] + e[0] * e[0]);
      s.normals(i, 0) = e[1] / norm;
      s.normals(i, 1) = -e[0] / norm;
      s.offsets[i] = s.normals(i, 0) * V[static_cast<size_t>(i)][0] +
                     s.normals(i, 1) * V[static_cast<size_t>(i)][1];
    }
    s.key = key;
    s.cached = true;
  }
  // e_i = n_i^T c_xy - (h_i - margin), J_i = n_i^T Jcom_xy; padding rows e = -1, J = 0 (always
  // held), so the QP keeps its shape; bounds gain (bound - e), open sides left infinite.
  const auto k = s.offsets.size();
  const double cxy[2] = {data_.com[0][0], data_.com[0][1]};
  rows.setZero();
  for (Eigen::Index i = 0; i < t.dim(); ++i) {
    double e = -1.0;
    if (i < k) {
      e = (s.normals(i, 0) * cxy[0] + s.normals(i, 1) * cxy[1]) - (s.offsets[i] - s.margin);
      rows.row(i) = s.normals(i, 0) * data_.Jcom.row(0) + s.normals(i, 1) * data_.Jcom.row(1);
    }
    const double l = s.lower[i], u = s.upper[i];
    lo[i] = std::isinf(l) ? l : t.gain * (l - e);
    hi[i] = std::isinf(u) ? u : t.gain * (u - e);
  }
}

void TaskRows::fill(const Eigen::Ref<const Eigen::VectorXd>& q, Eigen::Map<RowMatrix>& J,
                    Eigen::Map<Eigen::VectorXd>& lo, Eigen::Map<Eigen::VectorXd>& hi) {
  q_ = q;
  // With a CoM task, one pass gives the joint Jacobians and the CoM's (this overload of
  // jacobianCenterOfMass is the one the library compiles; the other builds here for 30 s).
  if (needs_com_)
    pinocchio::jacobianCenterOfMass(model_, data_, q_, false);
  else
    pinocchio::computeJointJacobians(model_, data_, q_);
  pinocchio::updateFramePlacements(model_, data_);
  for (auto& t : tasks_) {
    if (t.inequality())
      write_polygon_rows(t, J.middleRows(t.row, t.dim()), lo.segment(t.row, t.dim()),
                         hi.segment(t.row, t.dim()));
    else
      write_rows(t, data_, q_, J.middleRows(t.row, t.dim()), lo.segment(t.row, t.dim()));
  }
}

Eigen::VectorXd TaskRows::placement_error(const RowTask& t, const pinocchio::Data& data,
                                          const Eigen::VectorXd& q) {
  switch (t.kind) {
    case RowKind::kFrame:
      return pinocchio::log6(t.goal.actInv(data.oMf[t.frame])).toVector();
    case RowKind::kPosition:
      return data.oMf[t.frame].translation() - t.goal.translation();
    case RowKind::kOrientation:
      return pinocchio::log3(t.goal.rotation().transpose() * data.oMf[t.frame].rotation());
    case RowKind::kPosture: {
      pinocchio::difference(model_, t.q_goal, q, dq_goal_);
      Eigen::VectorXd e(t.dim());
      for (int i = 0; i < t.dim(); ++i) e[i] = dq_goal_[t.selection[i]];
      return e;
    }
    default:
      throw std::logic_error("TaskRows: no placement error for this kind");
  }
}

double TaskRows::measure(const Eigen::VectorXd& q, const Eigen::VectorXd& dq,
                         const std::vector<int>& hard, const std::vector<Eigen::VectorXd>& targets,
                         std::vector<double>& residuals, Eigen::VectorXd& miss) {
  pinocchio::integrate(model_, q, dq, q_plus_);
  pinocchio::framesForwardKinematics(model_, scratch_, q_plus_);
  residuals.clear();
  int rows = 0;
  for (int k : hard) rows += tasks_[k].dim();
  miss.resize(rows);
  double worst = 0.0;
  int row = 0;
  for (size_t i = 0; i < hard.size(); ++i) {
    const RowTask& t = tasks_[hard[i]];
    const Eigen::VectorXd d = targets[i] - placement_error(t, scratch_, q_plus_);
    miss.segment(row, t.dim()) = d;
    row += t.dim();
    residuals.push_back(d.norm());
    worst = std::max(worst, residuals.back());
  }
  return worst;
}

Refinement TaskRows::refine(const Eigen::Ref<const Eigen::VectorXd>& q, const Eigen::VectorXd& dq,
                            const Eigen::Ref<const Eigen::VectorXd>& lb,
                            const Eigen::Ref<const Eigen::VectorXd>& ub, double tolerance,
                            const std::vector<int>& hard, const Eigen::Map<RowMatrix>& J,
                            const Eigen::Map<Eigen::VectorXd>& lo, int max_iterations) {
  Refinement best;
  q_ = q;
  // The one-step targets (1 - gain) e(q), from the rows J dq = -gain e at q.
  std::vector<Eigen::VectorXd> targets;
  int m = 0;
  for (int k : hard) {
    const RowTask& t = tasks_[k];
    targets.push_back((t.gain - 1.0) / t.gain * lo.segment(t.row, t.dim()));
    m += t.dim();
  }
  Eigen::VectorXd miss, miss_new;
  std::vector<double> residuals;
  double worst = measure(q_, dq, hard, targets, best.residuals, miss);
  best.dq = dq;
  Eigen::VectorXd q_best_plus = q_plus_;
  RowMatrix Jc(m, model_.nv);
  Eigen::VectorXd scratch_target(m);
  for (int i = 0; i < max_iterations; ++i) {
    if (worst <= (i ? tolerance : 0.0)) break;
    // The first correction uses the step's own rows at q; later ones the rows at q (+) dq.
    int row = 0;
    if (i == 0) {
      for (int k : hard) {
        const RowTask& t = tasks_[k];
        Jc.middleRows(row, t.dim()) = J.middleRows(t.row, t.dim());
        row += t.dim();
      }
    } else {
      pinocchio::computeJointJacobians(model_, scratch_, q_best_plus);
      pinocchio::updateFramePlacements(model_, scratch_);
      for (int k : hard) {
        const RowTask& t = tasks_[k];
        write_rows(t, scratch_, q_best_plus, Jc.middleRows(row, t.dim()),
                   scratch_target.segment(row, t.dim()));
        row += t.dim();
      }
    }
    // The least-norm correction: delta = J^T (J J^T + mu I)^-1 r.
    Eigen::MatrixXd G = Jc * Jc.transpose();
    G.diagonal().array() += 1e-12 * std::max(G.diagonal().maxCoeff(), 1.0);
    Eigen::LLT<Eigen::MatrixXd> llt(G);
    if (llt.info() != Eigen::Success) {
      best.handed_over = true;
      return best;
    }
    const Eigen::VectorXd delta = Jc.transpose() * llt.solve(miss);
    if (((delta - (lb - best.dq)).array() < 0).any() || ((delta - (ub - best.dq)).array() > 0).any() ||
        !delta.allFinite()) {
      best.handed_over = true;  // a bounded least squares: the Python refinement's
      return best;
    }
    // Compose on the manifold from q (+) dq, then express the step from q again.
    Eigen::VectorXd q_new(model_.nq), dq_new(model_.nv);
    pinocchio::integrate(model_, q_best_plus, delta, q_new);
    pinocchio::difference(model_, q_, q_new, dq_new);
    dq_new = dq_new.cwiseMax(lb).cwiseMin(ub);
    const double w = measure(q_, dq_new, hard, targets, residuals, miss_new);
    if (!(w < worst)) break;  // strictly better, NaN-safe
    worst = w;
    best.dq = dq_new;
    best.residuals = residuals;
    best.corrected = true;
    miss = miss_new;
    q_best_plus = q_plus_;
  }
  return best;
}

}  // namespace wbik
