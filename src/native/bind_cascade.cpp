// The closed-form cascade's bindings (wbik.cascade.compiled drives them).
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include "bindings.hpp"
#include "level_qp.hpp"

namespace wbik::bindings {

using namespace nb::literals;

void bind_cascade(nb::module_& m) {
  m.attr("DONE") = kDone;
  m.attr("INFEASIBLE") = kInfeasible;
  // Smoothing rule 3's trigger and the step's box kept for the next one (closed_form.hpp).
  m.def(
      "reversal_and_keep",
      [](const Vec& dq, const Vec& lb, const Vec& ub, VecOut& dq_prev, VecOut& lb_prev,
         VecOut& ub_prev, double swing) {
        const size_t n = dq.shape(0);
        require(lb.shape(0) == n && ub.shape(0) == n && dq_prev.shape(0) == n &&
                    lb_prev.shape(0) == n && ub_prev.shape(0) == n,
                "reversal_and_keep: every array must have nv entries");
        return reversal_and_keep(dq.data(), lb.data(), ub.data(), dq_prev.data(), lb_prev.data(),
                                 ub_prev.data(), static_cast<Eigen::Index>(n), swing);
      },
      "dq"_a, "lb"_a, "ub"_a, "dq_prev"_a.noconvert(), "lb_prev"_a.noconvert(),
      "ub_prev"_a.noconvert(), "swing"_a);
  nb::class_<ClosedForm>(m, "ClosedForm")
      .def(
          "__init__",
          [](ClosedForm* self, const std::vector<int64_t>& meta, int nv, const Mat& box_lim,
             const IdxMat& box_idx, double rank_rtol, double feas_tol, double outside_tol,
             std::vector<int64_t> task_off) {
            require(box_lim.shape(0) == 2 && box_idx.shape(0) == 2 &&
                        box_lim.shape(1) == box_idx.shape(1),
                    "ClosedForm: box_lim and box_idx must be 2 x k");
            require(meta.size() >= 2 && meta[0] >= 0 &&
                        meta.size() == static_cast<size_t>(4 + 2 * meta[0]),
                    "ClosedForm: meta must be [L, last, eq_off[0..L], in_off[0..L]]");
            DefaultBox box;
            const auto k = static_cast<Eigen::Index>(box_lim.shape(1));
            box.limits = map(box_lim);
            box.index = Eigen::Map<const Eigen::Matrix<int64_t, 2, Eigen::Dynamic, Eigen::RowMajor>>(
                box_idx.data(), 2, k);
            new (self) ClosedForm(meta, nv, std::move(box), {rank_rtol, feas_tol, outside_tol},
                                  std::move(task_off));
          },
          "meta"_a, "nv"_a, "box_lim"_a, "box_idx"_a, "rank_rtol"_a, "feas_tol"_a,
          "outside_tol"_a, "task_off"_a)
      .def_prop_ro("rows_above_last", &ClosedForm::rows_above_last)
      .def(
          "set_level_qp",
          [](ClosedForm& self, int max_iter, int max_iter_in, double infeasibility_eps,
             double active_tol_first, double active_tol_second, double dual_active_rtol,
             double feas_tol, double kkt_rtol, double relax) {
            require(max_iter > 0 && max_iter_in > 0, "ClosedForm.set_level_qp: iterations > 0");
            LevelQPSettings s;
            s.max_iter = max_iter;
            s.max_iter_in = max_iter_in;
            s.infeasibility_eps = infeasibility_eps;
            s.polish = {{active_tol_first, active_tol_second}, dual_active_rtol, feas_tol,
                        kkt_rtol};
            self.set_level_qp(s, relax);
          },
          "max_iter"_a, "max_iter_in"_a, "infeasibility_eps"_a, "active_tol_first"_a,
          "active_tol_second"_a, "dual_active_rtol"_a, "feas_tol"_a, "kkt_rtol"_a, "relax"_a,
          "The native level QPs (ProxQP, polished), used when params[6] != 0.")
      .def("reset_level_qp", &ClosedForm::reset_level_qp, "Forget the level QPs' warm starts.")
      .def(
          "solve",
          [](ClosedForm& self, const Mat& J, const Vec& lo, const Vec& hi, const Vec& w,
             const Vec& eps, VecOut& lb, VecOut& ub, const Vec& q, const Vec& vlim,
             const Vec& params, VecOut& x, IdxOut& ranks, VecOut& sigma, VecOut& added,
             IdxOut& trusted, IdxOut& qp_iters) {
            const size_t n = static_cast<size_t>(self.nv());
            require(J.shape(1) == n && lb.shape(0) == n && ub.shape(0) == n && x.shape(0) == n &&
                        vlim.shape(0) == n,
                    "ClosedForm.solve: J, lb, ub, x, vlim must have nv columns/entries");
            require(lo.shape(0) == J.shape(0) && hi.shape(0) == J.shape(0) &&
                        w.shape(0) == J.shape(0),
                    "ClosedForm.solve: lo, hi, w need one entry per row of J");
            require(eps.shape(0) == static_cast<size_t>(self.levels()) &&
                        ranks.shape(0) == static_cast<size_t>(self.levels()) &&
                        sigma.shape(0) == static_cast<size_t>(self.levels()) &&
                        added.shape(0) == static_cast<size_t>(self.levels()) &&
                        trusted.shape(0) == static_cast<size_t>(self.levels()) &&
                        qp_iters.shape(0) == static_cast<size_t>(self.levels()) &&
                        params.shape(0) == 8,
                    "ClosedForm.solve: eps, ranks, sigma, added, trusted, qp_iters need one "
                    "entry per level, params 8");
            auto lbm = map(lb), ubm = map(ub), xm = map(x), sm = map(sigma), am = map(added);
            Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>> rm(ranks.data(), self.levels());
            Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>> tm(trusted.data(),
                                                                     self.levels());
            Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>> qm(qp_iters.data(),
                                                                     self.levels());
            bool outside = false;
            int code;
            {
              nb::gil_scoped_release release;  // pure C++ on buffers the caller owns
              code = self.solve(map(J), map(lo), map(hi), map(w), map(eps), lbm, ubm, map(q),
                                map(vlim), map(params), xm, rm, sm, am, tm, qm, outside);
            }
            return std::make_tuple(code, outside);
          },
          "J"_a, "lo"_a, "hi"_a, "w"_a, "eps"_a, "lb"_a, "ub"_a, "q"_a, "vlim"_a, "params"_a,
          "x"_a, "ranks"_a, "sigma"_a, "added"_a, "trusted"_a, "qp_iters"_a,
          "The closed-form cascade; writes x, ranks, sigma, added (and lb, ub when params[0] != "
          "0). "
          "Returns (code, outside).");

}

}  // namespace wbik::bindings
