#include "closed_form.hpp"

#include "level_qp.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <limits>

namespace wbik {

bool DefaultBox::write(const MapVector& q, const MapVector& vlim, double vdt, double margin,
                       double outside_tol, MapVectorOut& lb, MapVectorOut& ub) const {
  ub = vlim * vdt;
  lb = -ub;
  bool outside = false;
  for (Eigen::Index k = 0; k < index.cols(); ++k) {
    const double qk = q[index(0, k)];
    const double lo = limits(0, k) - qk + margin;
    const double hi = limits(1, k) - qk - margin;
    if (lo > outside_tol || hi < -outside_tol) outside = true;
    const auto i = index(1, k);
    lb[i] = std::max(lb[i], std::min(lo, 0.0));
    ub[i] = std::min(ub[i], std::max(hi, 0.0));
  }
  return outside;
}

bool reversal_and_keep(const double* dq, const double* lb, const double* ub, double* dq_prev,
                       double* lb_prev, double* ub_prev, Eigen::Index n, double swing) {
  const double keep = 1.0 - 1e-9;  // "on its bound": within 1e-9 of it
  bool reversed = false;
  for (Eigen::Index i = 0; i < n; ++i) {
    const double x = dq[i], lo = lb[i], hi = ub[i], xp = dq_prev[i];
    if (x * xp < 0.0 &&
        (x >= hi * keep || x <= lo * keep || xp >= ub_prev[i] * keep || xp <= lb_prev[i] * keep) &&
        std::abs(x - xp) >= swing * (hi - lo))
      reversed = true;
    dq_prev[i] = x;
    lb_prev[i] = lo;
    ub_prev[i] = hi;
  }
  return reversed;
}

namespace {

// The lower triangle of Ct Ct^T, which is all the Cholesky factorisation reads (half the work).
void gram(const Eigen::MatrixXd& Ct, Eigen::MatrixXd& G) {
  G.setZero(Ct.rows(), Ct.rows());
  G.selfadjointView<Eigen::Lower>().rankUpdate(Ct);
}

// Rules 1 and 2 of wbik.cascade.smoothing for one level (the NumPy cascade is the reference):
// each examined task's smallest projected singular value over its largest row cost (the
// smallest of min(m, r) values above the rank floor, as smoothing.task_sigma), from Ct = (the
// level's rows in its own basis)^T, r x rows; `tasks` holds [start, stop) pairs. Returns the
// damping to add; writes sigma (the smallest over the tasks) and f (the largest singular
// factor). r is the level's weighted residual, `above` the largest f of the levels above.
double smoothing_damping(const Eigen::MatrixXd& Ct, const Eigen::Ref<const Eigen::VectorXd>& w,
                         const Eigen::Ref<const RowMatrix>& WA, const Eigen::VectorXd& r,
                         const std::vector<int64_t>& tasks, int64_t a, const Smoothing& sm,
                         double above, double rank_rtol, double& sigma, double& f) {
  f = 0.0;
  if (!(sm.threshold > 0.0)) return 0.0;  // smoothing off: nothing to compute
  double low = std::numeric_limits<double>::infinity(), added = 0.0;
  const double eps2 = sm.threshold * sm.threshold;
  const auto rows = Ct.cols();
  for (size_t t = 0; t + 1 < tasks.size(); t += 2) {
    const auto ta = tasks[t] - a, tb = tasks[t + 1] - a;
    if (ta < 0 || tb > rows || tb <= ta) continue;
    const double wt = w.segment(ta, tb - ta).cwiseAbs().maxCoeff();
    if (!(wt > 0.0)) continue;
    const auto C = Ct.middleCols(ta, tb - ta);  // r x m: the task's rows, transposed
    const Eigen::MatrixXd G = C.cols() <= C.rows() ? Eigen::MatrixXd(C.transpose() * C)
                                                   : Eigen::MatrixXd(C * C.transpose());
    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(G, Eigen::EigenvaluesOnly);
    // Directions the levels above pin down (round-off next to the unprojected rows) are
    // no authority, not a singularity: the smallest eigenvalue above that floor counts.
    const double ref = rank_rtol * WA.middleRows(ta, tb - ta).cwiseAbs().maxCoeff();
    const auto& g = es.eigenvalues();
    Eigen::Index i = 0;
    while (i < g.size() && !(g[i] > ref * ref)) ++i;
    if (i == g.size()) continue;
    const double sigma_t = std::sqrt(g[i]);
    low = std::min(low, sigma_t / wt);
    const double s = sigma_t / (wt * sm.threshold);
    if (s < 1.0) {
      const double ft = 1.0 - s * s;
      f = std::max(f, ft);
      const double scaled = r.segment(ta, tb - ta).squaredNorm() / (wt * wt);
      added = std::max(added, wt * wt * ft * std::max(eps2, scaled));
    }
  }
  if (low < std::numeric_limits<double>::infinity()) sigma = low;
  if (above > 0.0 && sm.null_space > 0.0) added += sm.null_space * above * r.squaredNorm();
  return added;
}

}  // namespace

ClosedForm::ClosedForm(const std::vector<int64_t>& meta, int nv, DefaultBox box, Tolerances tol,
                       std::vector<int64_t> task_off)
    : task_off_(std::move(task_off)),
      L_(static_cast<int>(meta.at(0))),
      last_(static_cast<int>(meta.at(1))),
      n_(nv),
      box_(std::move(box)),
      tol_(tol) {
  eq_off_.assign(meta.begin() + 2, meta.begin() + 3 + L_);
  in_off_.assign(meta.begin() + 3 + L_, meta.begin() + 4 + 2 * L_);
  m_ = last_ >= 0 ? static_cast<int>(eq_off_[last_]) : 0;
  const auto me_all = eq_off_[L_];
  WA_.resize(me_all, n_);
  wb_.resize(me_all);
  WAt_.resize(n_, m_);
  P_.resize(n_, me_all);
  xq_.resize(n_);
  qr_ = Eigen::HouseholderQR<Eigen::MatrixXd>(n_, m_);
}

ClosedForm::~ClosedForm() = default;

void ClosedForm::set_level_qp(const LevelQPSettings& settings, double relax) {
  qp_settings_ = std::make_unique<LevelQPSettings>(settings);
  if (level_qps_.empty())
    for (int k = 0; k < L_; ++k) level_qps_.push_back(std::make_unique<LevelQP>());
  relax_ = relax;
}

void ClosedForm::reset_level_qp() {
  for (auto& qp : level_qps_) qp->reset();
}

bool ClosedForm::level_qp(int k, const Eigen::VectorXd& r, double eps_k, double added_k,
                          const MapVectorOut& lb, const MapVectorOut& ub, const MapRowMatrix& J,
                          const MapVector& w, double eps, Eigen::VectorXd& x, int& iterations) {
  // wbik.cascade.level_qp.solve_level_qp in the increments z from x_base_ (the reference's
  // whole-space case solves for x itself: the same QP, shifted), slacks s after z.
  const int n = n_;
  const Eigen::Index a = eq_off_[k], rows = eq_off_[k + 1] - a, d = n - a;
  // Level 0's inequality rows are the hard rows, "above" it; a later level's own rows get slacks.
  const Eigen::Index own0 = k == 0 ? in_off_[1] : in_off_[k];
  const Eigen::Index own1 = k == 0 ? in_off_[1] : in_off_[k + 1];
  const Eigen::Index mi = own1 - own0, r0 = in_off_[0], above = own0 - r0, nz = d + mi;
  const bool box = a == 0;
  qH_.setZero(nz, nz);
  qg_.setZero(nz);
  if (rows > 0 && k == last_) {
    // The last level's rows in the free space (C_) and their Gram matrix (G_): its closed form
    // has just computed them.
    qH_.topLeftCorner(d, d) = G_.selfadjointView<Eigen::Lower>();
    qg_.head(d).noalias() = -(C_ * r);
  } else if (rows > 0) {
    // The level's weighted rows in the QP's coordinates, transposed (d x rows): those of Q's
    // free columns (P holds every level's rows in the basis Q), or of x itself (no rows above).
    if (box)
      qMt_ = WA_.middleRows(a, rows).transpose();
    else
      qMt_ = P_.block(a, a, d, rows);
    gram(qMt_, qG_);
    qH_.topLeftCorner(d, d) = qG_.selfadjointView<Eigen::Lower>();
    qg_.head(d).noalias() = -(qMt_ * r);
  }
  // The proximal damping floored so that H stays definite, then smoothing's on the level's row
  // space: the whole free space for the last level (its closed form spans it), the level's own
  // columns of Q otherwise.
  qH_.diagonal().head(d).array() += std::max(eps_k, 1e-12);
  if (added_k > 0.0) {
    if (k == last_) {
      qH_.diagonal().head(d).array() += added_k;
    } else if (!box) {  // the level's own columns are the free space's first ones
      qH_.diagonal().head(rows).array() += added_k;
    } else {  // in x: added B B^T, B the level's own columns of Q
      qMt_ = Eigen::MatrixXd::Identity(n, n).middleCols(a, rows);
      qMt_.applyOnTheLeft(qr_.householderQ());
      qH_.topLeftCorner(n, n).noalias() += added_k * qMt_ * qMt_.transpose();
    }
  }
  for (Eigen::Index i = 0; i < mi; ++i) qH_(d + i, d + i) = std::max(w[own0 + i] * w[own0 + i], 1e-12);
  const double scale = qH_.diagonal().maxCoeff();
  if (scale > 0.0) {
    qH_ /= scale;
    qg_ /= scale;
  }
  const double inf = std::numeric_limits<double>::infinity();
  if (box) {
    // Rows above (held at x_base_: relative bounds admit z = 0), then the level's own rows.
    qC_.setZero(above + mi, nz);
    qlo_.resize(above + mi);
    qhi_.resize(above + mi);
    for (Eigen::Index i = 0; i < above; ++i) {
      qC_.row(i).head(n) = J.row(r0 + i);
      const double c = J.row(r0 + i).dot(x_base_);
      qlo_[i] = std::min(lo_w_[r0 + i], c) - c;
      qhi_[i] = std::max(hi_w_[r0 + i], c) - c;
    }
    qbox_lo_.setConstant(nz, -inf);
    qbox_hi_.setConstant(nz, inf);
    qbox_lo_.head(n) = lb - x_base_;
    qbox_hi_.head(n) = ub - x_base_;
  } else {
    N_ = Eigen::MatrixXd::Identity(n, n).rightCols(d);
    N_.applyOnTheLeft(qr_.householderQ());
    Eigen::Index nb = 0;
    for (int i = 0; i < n; ++i) nb += std::isfinite(lb[i]) || std::isfinite(ub[i]);
    qC_.setZero(nb + above + mi, nz);
    qlo_.resize(nb + above + mi);
    qhi_.resize(nb + above + mi);
    // z = 0 (x_base) must be feasible exactly, and a degenerate vertex is relaxed by relax_.
    for (int i = 0, row = 0; i < n; ++i) {
      if (!(std::isfinite(lb[i]) || std::isfinite(ub[i]))) continue;
      qC_.row(row).head(d) = N_.row(i);
      qlo_[row] = std::min(lb[i] - x_base_[i], 0.0) - relax_;
      qhi_[row] = std::max(ub[i] - x_base_[i], 0.0) + relax_;
      ++row;
    }
    for (Eigen::Index i = 0; i < above; ++i) {
      qC_.row(nb + i).head(d).noalias() = J.row(r0 + i) * N_;
      const double c = J.row(r0 + i).dot(x_base_);
      qlo_[nb + i] = std::min(lo_w_[r0 + i] - c, 0.0) - relax_;
      qhi_[nb + i] = std::max(hi_w_[r0 + i] - c, 0.0) + relax_;
    }
    qbox_lo_.resize(0);
    qbox_hi_.resize(0);
  }
  // The level's own rows, relaxed by their slacks: lo <= C (x_base + N z) - s <= hi.
  const Eigen::Index own_row = qC_.rows() - mi;
  for (Eigen::Index i = 0; i < mi; ++i) {
    if (box)
      qC_.row(own_row + i).head(n) = J.row(own0 + i);
    else
      qC_.row(own_row + i).head(d).noalias() = J.row(own0 + i) * N_;
    qC_(own_row + i, d + i) = -1.0;
    const double c = J.row(own0 + i).dot(x_base_);
    qlo_[own_row + i] = lo_w_[own0 + i] - c;
    qhi_[own_row + i] = hi_w_[own0 + i] - c;
  }
  LevelQPSettings settings = *qp_settings_;
  settings.eps = eps;
  if (!level_qps_[static_cast<size_t>(k)]->solve(qH_, qg_, qC_, qlo_, qhi_, box, qbox_lo_,
                                                 qbox_hi_, settings, qz_, iterations))
    return false;
  if (box)
    x = x_base_ + qz_.head(n);
  else
    x = x_base_ + N_ * qz_.head(d);
  x = x.cwiseMax(lb).cwiseMin(ub);
  return true;
}

bool ClosedForm::feasible(const Eigen::VectorXd& x, const MapVectorOut& lb,
                          const MapVectorOut& ub, const MapRowMatrix& J, int start,
                          int stop) const {
  // The box exactly (x is clipped to it at the end, so only rounding may leave it); the
  // inequality rows to feas_tol.
  for (int i = 0; i < n_; ++i)
    if (x[i] < lb[i] || x[i] > ub[i]) return false;
  for (int i = start; i < stop; ++i) {
    const double c = J.row(i).dot(x);
    if (c < lo_w_[i] - tol_.feas_tol || c > hi_w_[i] + tol_.feas_tol) return false;
  }
  return true;
}

double ClosedForm::trust_region(const Eigen::VectorXd& r, double lam0, const MapVectorOut& lb,
                                const MapVectorOut& ub, const MapRowMatrix& J, int rows_end,
                                Eigen::Index seg, bool use_q, Eigen::VectorXd& xq,
                                Eigen::VectorXd& x) {
  const int n = n_;
  const auto dim = C_.rows();
  // C_ C_^T is the level's Gram matrix, G_ (lower triangle: what the solver reads).
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(G_);
  const Eigen::VectorXd g = es.eigenvalues().cwiseMax(0.0);
  const Eigen::MatrixXd& V = es.eigenvectors();
  const Eigen::VectorXd c = V.transpose() * (C_ * r);
  const int r0 = static_cast<int>(in_off_[0]);
  const int nr = rows_end - r0;
  // x(extra) for the damping lam0 + extra: the level's increment on top of xq_base_.
  auto place = [&](double extra, Eigen::VectorXd& xq_out, Eigen::VectorXd& x_out) {
    xq_out = xq_base_;
    xq_out.segment(seg, dim).noalias() += V * c.cwiseQuotient((g.array() + (lam0 + extra)).matrix());
    if (use_q)
      x_out.noalias() = qr_.householderQ() * xq_out;
    else
      x_out = xq_out;
  };
  // Room of every coordinate and row above, and which of them the undamped step pushes on a
  // bound (left to the QP).
  Eigen::VectorXd room_hi(n + nr), room_lo(n + nr), s0(n + nr);
  room_hi.head(n) = ub - x_base_;
  room_lo.head(n) = lb - x_base_;
  s0.head(n) = x - x_base_;
  for (int i = 0; i < nr; ++i) {
    const auto row = J.row(r0 + i);
    const double cx = row.dot(x_base_);
    room_hi[n + i] = hi_w_[r0 + i] - cx;
    room_lo[n + i] = lo_w_[r0 + i] - cx;
    s0[n + i] = row.dot(x) - cx;
  }
  std::vector<char> free(n + nr);
  for (int i = 0; i < n + nr; ++i)
    free[i] = !((s0[i] > 0 && room_hi[i] <= 1e-12) || (s0[i] < 0 && room_lo[i] >= -1e-12));
  auto feasible_at = [&](double extra) {
    place(extra, xt_, xtq_);
    const Eigen::VectorXd& xs = xtq_;
    for (int i = 0; i < n; ++i) {
      if (!free[i]) continue;
      const double s = xs[i] - x_base_[i];
      if (s > room_hi[i] || s < room_lo[i]) return false;
    }
    for (int i = 0; i < nr; ++i) {
      if (!free[n + i]) continue;
      const auto row = J.row(r0 + i);
      const double s = row.dot(xs) - row.dot(x_base_);
      if (s > room_hi[n + i] || s < room_lo[n + i]) return false;
    }
    return true;
  };
  double lam = 0.0;
  if (!feasible_at(0.0)) {
    const double scale = std::max({g.size() ? g.maxCoeff() : 0.0, lam0, 1e-12});
    double hi = 1e-8 * scale, lo = 0.0;
    bool found = true;
    int decades = 0;  // up to 1e4 * scale, counted (as the NumPy reference: no rounding decides)
    while (!feasible_at(hi)) {
      if (decades == 12) {
        found = false;
        break;
      }
      lo = hi;
      hi *= 10.0;
      ++decades;
    }
    if (found) {
      for (int it = 0; it < 100; ++it) {
        if (hi - lo <= 1e-12 * hi) break;
        const double mid = lo > 0.0 ? std::sqrt(lo * hi) : 0.5 * hi;
        if (feasible_at(mid))
          hi = mid;
        else
          lo = mid;
      }
    }
    lam = hi;
  }
  place(lam, xq, x);
  return lam;
}

int ClosedForm::solve(const MapRowMatrix& J, const MapVector& lo, const MapVector& hi,
                      const MapVector& w, const MapVector& eps, MapVectorOut& lb,
                      MapVectorOut& ub, const MapVector& q, const MapVector& vlim,
                      const MapVector& params, MapVectorOut& x_out,
                      Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>>& ranks,
                      MapVectorOut& sigma, MapVectorOut& added,
                      Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>>& trusted,
                      Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>>& qp_iters,
                      bool& outside) {
  const int n = n_;
  outside = false;
  sigma.setConstant(-1.0);
  added.setZero();
  trusted.setZero();
  qp_iters.setConstant(-1);
  const bool native_qp = params.size() > 7 && params[6] != 0.0 && !level_qps_.empty();
  const bool trust = params[5] != 0.0;
  Eigen::Index seg_start = 0;
  const Smoothing sm{params[3], params[4]};
  double above = 0.0;  // the largest singular factor of the task levels above
  if (params[0] != 0.0)
    outside = box_.write(q, vlim, params[1], params[2], tol_.outside_tol, lb, ub);
  ranks.setZero();
  x_out.setZero();
  if (last_ < 0) return kDone;
  const auto me_all = eq_off_[L_];
  WA_ = w.head(me_all).asDiagonal() * J.topRows(me_all);
  wb_ = w.head(me_all).cwiseProduct(lo.head(me_all));
  // Inequality bounds: the hard ones clipped to admit x = 0, frozen ones widened below.
  lo_w_ = lo;
  hi_w_ = hi;
  for (auto i = in_off_[0]; i < in_off_[1]; ++i) {
    lo_w_[i] = std::min(lo_w_[i], 0.0);
    hi_w_[i] = std::max(hi_w_[i], 0.0);
  }
  const int m = m_;
  if (m >= n) return 0;
  if (m > 0) {
    WAt_ = WA_.topRows(m).transpose();
    qr_.compute(WAt_);
    // Every level's weighted rows in the basis Q (P = Q^T (W A)^T), by applying the m
    // reflectors: Q itself (n x n) is never formed.
    P_ = WA_.transpose();
    P_.applyOnTheLeft(qr_.householderQ().adjoint());
    const auto& R = qr_.matrixQR();
    for (int k = 0; k < last_; ++k) {
      const auto a = eq_off_[k], b = eq_off_[k + 1];
      if (b <= a) continue;
      // A level's rank from its QR pivots, relative to its unprojected rows below the first
      // block (as wbik.cascade.spaces.StackedBasis decides).
      double top = a > 0 ? WA_.middleRows(a, b - a).cwiseAbs().maxCoeff() : 0.0;
      double low = std::numeric_limits<double>::infinity();
      for (auto i = a; i < b; ++i) {
        const double v = std::abs(R(i, i));
        top = std::max(top, v);
        low = std::min(low, v);
      }
      if (low <= 1e3 * tol_.rank_rtol * top) return k;
    }
  }
  // x = Q xq: level k < last moves along its own columns of Q, the last level along the
  // columns after them (the free space).
  Eigen::VectorXd& x = xw_;
  Eigen::VectorXd& xq = xq_;
  x.setZero(n);
  xq.setZero(n);
  for (int k = 0; k <= last_; ++k) {
    const auto a = eq_off_[k], b = eq_off_[k + 1];
    xq_base_ = xq;  // where the level starts (its QP's z = 0)
    x_base_ = x;
    r_level_.resize(0);
    if (b > a) {
      const auto rows = b - a;
      r_level_ = m > 0 ? Eigen::VectorXd(wb_.segment(a, rows) - P_.middleCols(a, rows).transpose() * xq)
                       : Eigen::VectorXd(wb_.segment(a, rows) - WA_.middleRows(a, rows) * x);
      const Eigen::VectorXd& r = r_level_;
      if (k < last_) {
        // The level's rows in its own columns: C^T = Q_k^T (W_k A_k)^T, a diagonal block of R.
        C_ = P_.block(a, a, rows, rows);  // kept in C_ for rule 3, not copied again
        const Eigen::MatrixXd& Ct = C_;
        double f = 0.0;
        if (k > 0)
          added[k] = smoothing_damping(Ct, w.segment(a, rows), WA_.middleRows(a, rows), r,
                                       task_off_, a, sm, above, tol_.rank_rtol, sigma[k], f);
        above = std::max(above, f);
        gram(Ct, G_);
        H_ = G_;
        H_.diagonal().array() += eps[k] + added[k];
        llt_.compute(H_);
        if (llt_.info() != Eigen::Success) return k;
        xq.segment(a, rows) += llt_.solve(Ct * r);
        ranks[k] = rows;
        seg_start = a;
      } else {
        const int d = n - m;
        // Fewer rows than free directions: the row basis (rank-revealing) is NumPy's job.
        if (rows < d) return k;
        const double ref = m > 0 ? WA_.middleRows(a, rows).cwiseAbs().maxCoeff() : 0.0;
        // (W A)_last in the free space, transposed: d x rows (kept in C_ for rule 3)
        if (m > 0)
          C_ = P_.block(m, a, d, rows);
        else
          C_ = WA_.middleRows(a, rows).transpose();
        const Eigen::MatrixXd& Mt = C_;
        double f = 0.0;
        if (k > 0)
          added[k] = smoothing_damping(Mt, w.segment(a, rows), WA_.middleRows(a, rows), r,
                                       task_off_, a, sm, above, tol_.rank_rtol, sigma[k], f);
        gram(Mt, G_);
        H_ = G_;
        H_.diagonal().array() += eps[k] + added[k];
        llt_.compute(H_);
        if (llt_.info() != Eigen::Success) return k;
        // Conditioning from the factor's diagonal, as the Python reference measures it. With
        // smoothing's damping added it is the undamped rows' conditioning that says whether
        // the level spans the whole free space (its rank, reported): else NumPy's row basis.
        const auto diag = llt_.matrixLLT().diagonal();
        double low = diag.minCoeff(), high = diag.maxCoeff();
        if (added[k] > 0.0) {
          H0_ = G_;
          H0_.diagonal().array() += eps[k];
          llt0_.compute(H0_);
          if (llt0_.info() != Eigen::Success) return k;
          const auto d0 = llt0_.matrixLLT().diagonal();
          low = d0.minCoeff();
          high = d0.maxCoeff();
        }
        if (low * low <= 1e-6 * std::max(high * high, ref * ref)) return k;
        xq.tail(d) += llt_.solve(Mt * r);
        ranks[k] = d;  // well conditioned on the whole free space (checked above)
        seg_start = m;
      }
      if (m > 0)
        x.noalias() = qr_.householderQ() * xq;
      else
        x = xq;
      // Rule 3 (wbik.cascade.smoothing.fit_in_box, the same search): the least extra damping
      // that keeps the step inside the box and the rows above.
      const int above_end = static_cast<int>(in_off_[k]);
      if (trust && k > 0 &&
          !feasible(x, lb, ub, J, static_cast<int>(in_off_[0]), above_end)) {
        const double lam = trust_region(r, eps[k] + added[k], lb, ub, J, above_end, seg_start,
                                        m > 0, xq, x);
        added[k] += lam;
        trusted[k] = 1;
      }
    }
    if (!feasible(x, lb, ub, J, static_cast<int>(in_off_[0]), static_cast<int>(in_off_[k + 1]))) {
      // Stopped by the box, the rows above or its own: the level's QP, from where it started.
      int iterations = 0;
      if (!(native_qp &&
            level_qp(k, r_level_, eps[k], added[k], lb, ub, J, w, params[7], x, iterations)))
        return kInfeasible - k;
      qp_iters[k] = iterations;
      // The levels below go on from the QP's answer, in the basis Q.
      if (m > 0)
        xq.noalias() = qr_.householderQ().adjoint() * x;
      else
        xq = x;
    }
    if (0 < k && k < last_) {
      for (auto i = in_off_[k]; i < in_off_[k + 1]; ++i) {
        const double c = J.row(i).dot(x);
        lo_w_[i] = std::min(lo_w_[i], c);
        hi_w_[i] = std::max(hi_w_[i], c);
      }
    }
  }
  x_out = x.cwiseMax(lb).cwiseMin(ub);
  return kDone;
}

}  // namespace wbik
