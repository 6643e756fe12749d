#include "level_qp.hpp"

#include <cmath>
#include <exception>
#include <proxsuite/proxqp/dense/dense.hpp>

namespace wbik {

namespace pq = proxsuite::proxqp;

struct LevelQP::Impl {
  std::unique_ptr<pq::dense::QP<double>> qp;
  Eigen::Index n = -1, n_in = -1;
  bool box = false;
  // The polish's problem: the rows, then the box as rows (finite bounds only).
  RowMatrix C_all;
  Eigen::VectorXd lo_all, hi_all, duals, x0, out;
  Eigen::MatrixXd Cc;  // C, column-major, for ProxSuite
};

LevelQP::LevelQP() : impl_(std::make_unique<Impl>()) {}
LevelQP::~LevelQP() = default;
LevelQP::LevelQP(LevelQP&&) noexcept = default;
LevelQP& LevelQP::operator=(LevelQP&&) noexcept = default;

void LevelQP::reset() { impl_->qp.reset(); }

namespace {

void configure(pq::dense::QP<double>& qp, const LevelQPSettings& s) {
  qp.settings.eps_abs = s.eps;
  qp.settings.eps_rel = 0.0;
  qp.settings.max_iter = s.max_iter;
  qp.settings.max_iter_in = s.max_iter_in;
  qp.settings.eps_primal_inf = s.infeasibility_eps;
  qp.settings.eps_dual_inf = s.infeasibility_eps;
  qp.settings.verbose = false;
  qp.settings.initial_guess = pq::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT;
}

}  // namespace

bool LevelQP::solve(const Eigen::MatrixXd& H, const Eigen::VectorXd& g, const RowMatrix& C,
                    const Eigen::VectorXd& lo, const Eigen::VectorXd& hi, bool box,
                    const Eigen::VectorXd& box_lo, const Eigen::VectorXd& box_hi,
                    const LevelQPSettings& s, Eigen::VectorXd& z, int& iterations) {
  Impl& m = *impl_;
  const Eigen::Index n = H.rows(), n_in = C.rows();
  iterations = 0;
  if (n == 0) return false;
  m.Cc = C;
  using OptMat = proxsuite::optional<pq::dense::MatRef<double>>;
  using OptVec = proxsuite::optional<pq::dense::VecRef<double>>;
  const OptMat Copt = n_in ? OptMat(m.Cc) : OptMat(proxsuite::nullopt);
  const OptVec lopt = n_in ? OptVec(lo) : OptVec(proxsuite::nullopt);
  const OptVec hopt = n_in ? OptVec(hi) : OptVec(proxsuite::nullopt);
  auto init = [&]() {
    m.qp = std::make_unique<pq::dense::QP<double>>(n, 0, n_in, box);
    configure(*m.qp, s);
    if (box)
      m.qp->init(H, g, proxsuite::nullopt, proxsuite::nullopt, Copt, lopt, hopt, box_lo, box_hi);
    else
      m.qp->init(H, g, proxsuite::nullopt, proxsuite::nullopt, Copt, lopt, hopt);
    m.n = n;
    m.n_in = n_in;
    m.box = box;
  };
  // The polish's rows: C, then the box's finite bounds as rows of the identity.
  Eigen::Index nb = 0;
  if (box)
    for (Eigen::Index i = 0; i < n; ++i) nb += std::isfinite(box_lo[i]) || std::isfinite(box_hi[i]);
  m.C_all.setZero(n_in + nb, n);
  m.C_all.topRows(n_in) = C;
  m.lo_all.resize(n_in + nb);
  m.hi_all.resize(n_in + nb);
  m.lo_all.head(n_in) = lo;
  m.hi_all.head(n_in) = hi;
  for (Eigen::Index i = 0, r = n_in; box && i < n; ++i)
    if (std::isfinite(box_lo[i]) || std::isfinite(box_hi[i])) {
      m.C_all(r, i) = 1.0;
      m.lo_all[r] = box_lo[i];
      m.hi_all[r] = box_hi[i];
      ++r;
    }
  // A solved answer whose polished point certifies, from the warm start, else cold (once), as
  // wbik.cascade.level_qp.solve_certified asks: a warm start from another step's active set can
  // stall ProxQP, or end on a point whose polish fails, where a cold start does neither.
  // Anything else (not solved, a polish that only the reference decides, or rejects) goes to the
  // Python path, whose report says what happened there.
  try {
    bool fresh = !m.qp || m.n != n || m.n_in != n_in || m.box != box;
    if (fresh) {
      init();
    } else if (box) {
      m.qp->update(H, g, proxsuite::nullopt, proxsuite::nullopt, Copt, lopt, hopt, box_lo, box_hi);
    } else {
      m.qp->update(H, g, proxsuite::nullopt, proxsuite::nullopt, Copt, lopt, hopt);
    }
    for (;;) {
      m.qp->solve();
      const auto& res = m.qp->results;
      // (warm and cold solves' iterations together, as solve_certified counts them)
      iterations += static_cast<int>(res.info.iter);
      const bool solved = res.info.status == pq::QPSolverOutput::PROXQP_SOLVED;
      if (solved && res.x.allFinite()) {
        // The multipliers of the rows, then of the box's finite bounds.
        m.duals.resize(n_in + nb);
        m.duals.head(n_in) = res.z.head(n_in);
        for (Eigen::Index i = 0, r = n_in; box && i < n; ++i)
          if (std::isfinite(box_lo[i]) || std::isfinite(box_hi[i])) m.duals[r++] = res.z[n_in + i];
        m.x0 = res.x;
        const MapRowMatrix Hm(H.data(), n, n);  // symmetric: its row-major view is itself
        const MapRowMatrix Cm(m.C_all.data(), m.C_all.rows(), n);
        const PolishCode code =
            wbik::polish(Hm, MapVector(g.data(), n), Cm, MapVector(m.lo_all.data(), n_in + nb),
                         MapVector(m.hi_all.data(), n_in + nb), MapVector(m.x0.data(), n),
                         MapVector(m.duals.data(), n_in + nb), s.polish, m.out);
        if (code == PolishCode::kCertified) {
          z = m.out;
          return true;
        }
      }
      if (fresh) return false;
      init();  // once, cold
      fresh = true;
    }
  } catch (const std::exception&) {  // ProxSuite's checks: the Python path decides
    m.qp.reset();
    return false;
  }
}

}  // namespace wbik
