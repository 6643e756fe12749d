#include "pose_ik.hpp"

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/spatial/explog.hpp>

#include <Eigen/Cholesky>
#include <chrono>
#include <ctime>
#include <limits>

namespace wbik {

namespace {

double now(bool cpu) {
  if (cpu) {
    timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
  }
  using clock = std::chrono::steady_clock;
  return std::chrono::duration<double>(clock::now().time_since_epoch()).count();
}

// dq = J^T (J J^T + lam I)^-1 r, capped at max_step (2-norm); H and llt are the caller's
// buffers (no allocation once sized).
void lm_step(const Eigen::MatrixXd& J, const Eigen::VectorXd& r, double lam, double max_step,
             Eigen::MatrixXd& H, Eigen::LLT<Eigen::MatrixXd>& llt, Eigen::VectorXd& dq) {
  H.noalias() = J * J.transpose();
  H.diagonal().array() += lam;
  llt.compute(H);
  dq.noalias() = J.transpose() * llt.solve(r);
  const double s = dq.squaredNorm();
  if (s > max_step * max_step) dq *= max_step / std::sqrt(s);
}

}  // namespace

PoseIK::PoseIK(pinocchio::Model model, std::vector<PoseTarget> targets, Eigen::VectorXd lo,
               Eigen::VectorXd hi, Sampler sampler)
    : model_(std::move(model)),
      data_(model_),
      targets_(std::move(targets)),
      lo_(std::move(lo)),
      hi_(std::move(hi)),
      sampler_(std::move(sampler)),
      m_(0),
      simple_(model_.nq == model_.nv),
      Jframe_(6, model_.nv) {
  for (const auto& t : targets_) m_ += static_cast<int>(t.rows.size());
}

double PoseIK::errors(const Eigen::VectorXd& q, Eigen::VectorXd& e, double& worst_extra) {
  // One pass for the placements and the joint Jacobians that jacobian() reads at this q.
  pinocchio::computeJointJacobians(model_, data_, q);
  e.resize(m_);
  worst_extra = 0.0;
  int row = 0;
  for (const auto& t : targets_) {
    const pinocchio::SE3& T = pinocchio::updateFramePlacement(model_, data_, t.frame);
    Eigen::Matrix<double, 6, 1> full;
    int size = 6;
    if (t.kind == PoseKind::kFrame) {
      const pinocchio::SE3 M = t.goal.actInv(T);
      full = pinocchio::log6(M).toVector();
      // A frame target also needs its position error in the target's axes, R_t^T (p - p_t).
      for (int i : t.rows)
        if (i < 3) worst_extra = std::max(worst_extra, std::abs(M.translation()[i]));
    } else if (t.kind == PoseKind::kPosition) {
      full.head<3>() = T.translation() - t.goal.translation();
      size = 3;
    } else {
      full.head<3>() = pinocchio::log3(t.goal.rotation().transpose() * T.rotation());
      size = 3;
    }
    (void)size;
    for (int i : t.rows) e[row++] = full[i];
  }
  return e.squaredNorm();
}

void PoseIK::jacobian(Eigen::MatrixXd& J) {
  J.resize(m_, model_.nv);
  int row = 0;
  for (const auto& t : targets_) {
    Jframe_.setZero();
    const auto ref = t.kind == PoseKind::kPosition ? pinocchio::LOCAL_WORLD_ALIGNED : pinocchio::LOCAL;
    pinocchio::getFrameJacobian(model_, data_, t.frame, ref, Jframe_);
    const int offset = t.kind == PoseKind::kOrientation ? 3 : 0;
    for (int i : t.rows) J.row(row++) = Jframe_.row(i + offset);
  }
}

Eigen::VectorXd PoseIK::random_configuration(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const auto& s = sampler_;
  if (simple_) {
    Eigen::VectorXd q(model_.nq);
    for (int i = 0; i < model_.nq; ++i) q[i] = s.r_lo[i] + s.r_span[i] * unit(rng);
    return q;
  }
  Eigen::VectorXd q = s.q_ref;
  for (size_t k = 0; k < s.limited_q.size(); ++k)
    q[s.limited_q[k]] = s.lower[k] + (s.upper[k] - s.lower[k]) * unit(rng);
  Eigen::VectorXd v = Eigen::VectorXd::Zero(model_.nv);
  for (auto i : s.free_v) v[i] = -M_PI + 2.0 * M_PI * unit(rng);  // continuous joints
  for (int i = 0; i < s.base_nv; ++i) v[i] = -0.5 + unit(rng);
  for (auto i : s.limited_v) v[i] = 0.0;
  Eigen::VectorXd out(model_.nq);
  pinocchio::integrate(model_, q, v, out);
  return out.cwiseMax(lo_).cwiseMin(hi_);
}

PoseResult PoseIK::solve(const Eigen::VectorXd& q0, const PoseSettings& s, uint64_t seed) {
  const double t0 = now(s.cpu_clock);
  const double deadline =
      s.time_budget < 0 ? std::numeric_limits<double>::infinity() : t0 + s.time_budget;
  std::mt19937_64 rng(seed);
  const double tol = s.tolerance, tol2 = tol * tol;
  const double floor = std::max(s.damping, s.lm_floor);
  PoseResult out;
  Eigen::VectorXd q = q0.cwiseMax(lo_).cwiseMin(hi_);
  Eigen::VectorXd best_q = q, e, qn, qc, d;
  Eigen::MatrixXd J;
  double best_e2 = std::numeric_limits<double>::infinity();
  while (true) {
    double best = std::numeric_limits<double>::infinity();
    int bad = 0;
    for (int it = 0; it <= s.max_iterations; ++it) {
      double worst = 0.0;
      const double e2 = errors(q, e, worst);
      const double e_max = m_ ? e.cwiseAbs().maxCoeff() : 0.0;
      out.history.push_back(e_max);
      if (e2 <= m_ * tol2 && std::max(worst, e_max) <= tol) {
        out.success = true;
        best_q = q;
        break;
      }
      if (e2 < best_e2) {
        best_q = q;
        best_e2 = e2;
      }
      if (e2 < 0.5 * best) {
        best = e2;
        bad = 0;
      } else if (++bad >= s.stall) {
        break;
      }
      if ((out.iterations & 3) == 0 && now(s.cpu_clock) > deadline) break;
      jacobian(J);
      const double lam = s.lm_scale * e2 + floor;
      lm_step(J, e, lam, s.max_step, H_, llt_, dq_);
      const Eigen::VectorXd& dq = dq_;
      ++out.iterations;
      if (simple_) {
        qn = q - dq;
        qc = qn.cwiseMax(lo_).cwiseMin(hi_);
        d = qc - qn;
        if (d.squaredNorm() > 0.0) {
          // Projected step: joints that crossed a limit stay on it, the others take the step
          // that best does the rest.
          std::vector<int>& free = free_;
          std::vector<int>& out_idx = out_idx_;
          free.clear();
          out_idx.clear();
          for (int i = 0; i < model_.nv; ++i) (d[i] != 0.0 ? out_idx : free).push_back(i);
          if (!free.empty()) {
            Eigen::MatrixXd& Jf = Jf_;
            Jf.resize(m_, static_cast<Eigen::Index>(free.size()));
            for (size_t j = 0; j < free.size(); ++j) Jf.col(j) = J.col(free[j]);
            Eigen::VectorXd r = e;
            for (int i : out_idx) r -= J.col(i) * (q[i] - qc[i]);
            lm_step(Jf, r, lam, s.max_step, H_, llt_, dqf_);
            const Eigen::VectorXd& dqf = dqf_;
            for (size_t j = 0; j < free.size(); ++j) {
              const int i = free[j];
              qc[i] = std::min(std::max(q[i] - dqf[j], lo_[i]), hi_[i]);
            }
          }
        }
        q = qc;
      } else {
        // VectorXd arguments, not the expression -dq: Pinocchio's explicit instantiation of
        // integrate is for VectorXd (qn and qc are free on this branch; no allocation).
        qn = -dq;
        qc.resize(model_.nq);
        pinocchio::integrate(model_, q, qn, qc);
        q = qc.cwiseMax(lo_).cwiseMin(hi_);
      }
    }
    if (out.success || out.attempts >= s.restarts || now(s.cpu_clock) > deadline) break;
    ++out.attempts;
    q = random_configuration(rng);
  }
  out.time = now(s.cpu_clock) - t0;
  out.q = best_q;
  // Each target's largest masked axis error at the answer.
  double worst = 0.0;
  errors(out.q, e, worst);
  int row = 0;
  for (const auto& t : targets_) {
    double top = 0.0;
    for (size_t i = 0; i < t.rows.size(); ++i) top = std::max(top, std::abs(e[row++]));
    out.errors.push_back(top);
  }
  return out;
}

}  // namespace wbik
