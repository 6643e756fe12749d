// The common step's bindings (wbik.cascade.native_step drives them).
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <memory>
#include <vector>

#include "bindings.hpp"
#include "step.hpp"

namespace wbik::bindings {

using namespace nb::literals;

namespace {

using MatOut = nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

// The kernel and the Python objects whose memory it works in, kept alive with it.
struct BoundStep {
  std::vector<nb::object> keep;  // the arrays and native objects it points into
  std::vector<nb::object> keep_box;
  std::unique_ptr<StepKernel> kernel;
};

}  // namespace

void bind_step(nb::module_& m) {
  m.attr("STEP_OUTSIDE") = static_cast<int>(kOutside);
  m.attr("STEP_REVERSED") = static_cast<int>(kReversed);
  m.attr("STEP_RESOLVED") = static_cast<int>(kResolved);
  m.attr("STEP_TRUSTED") = static_cast<int>(kTrusted);
  m.attr("STEP_NON_FINITE") = static_cast<int>(kNonFinite);
  m.attr("STEP_HARD_OUTSIDE") = static_cast<int>(kHardOutside);
  m.attr("STEP_NOT_HELD") = static_cast<int>(kNotHeld);
  m.attr("STEP_REFINED") = static_cast<int>(kRefined);
  m.attr("STEP_HANDED_OVER") = static_cast<int>(kHandedOver);
  m.attr("STEP_OFF_AFTER_STEP") = static_cast<int>(kOffAfterStep);
  nb::class_<BoundStep>(m, "StepKernel")
      .def(
          "__init__",
          [](BoundStep* self, nb::object rows, nb::object closed_form, MatOut J, VecOut lo,
             VecOut hi, VecOut w, VecOut eps, VecOut lb, VecOut ub, Vec vlim, IdxOut ranks,
             VecOut sigma, VecOut added, IdxOut trusted, IdxOut qp_iters, int nq,
             const std::tuple<int64_t, int64_t, int64_t, int64_t>& hard, bool reversal,
             double swing, double start_tol, const std::vector<int>& refine,
             int max_iterations) {
            ClosedForm& cf = nb::cast<ClosedForm&>(closed_form);
            TaskRows* tr = rows.is_none() ? nullptr : &nb::cast<TaskRows&>(rows);
            const size_t n = static_cast<size_t>(cf.nv()), mr = J.shape(0);
            const size_t L = static_cast<size_t>(cf.levels());
            require(J.shape(1) == n && lo.shape(0) == mr && hi.shape(0) == mr &&
                        w.shape(0) == mr,
                    "StepKernel: J is rows x nv, lo, hi, w one entry per row");
            require(lb.shape(0) == n && ub.shape(0) == n && vlim.shape(0) == n,
                    "StepKernel: lb, ub, vlim need nv entries");
            require(eps.shape(0) == L && ranks.shape(0) == L && sigma.shape(0) == L &&
                        added.shape(0) == L && trusted.shape(0) == L && qp_iters.shape(0) == L,
                    "StepKernel: eps, ranks, sigma, added, trusted need one entry per level");
            require(tr == nullptr || (tr->model().nv == static_cast<int>(n) &&
                                      tr->model().nq == nq),
                    "StepKernel: the rows' model must have nv and nq coordinates");
            const auto [e0, e1, i0, i1] = hard;
            require(0 <= e0 && e0 <= e1 && e1 <= static_cast<int64_t>(mr) && 0 <= i0 &&
                        i0 <= i1 && i1 <= static_cast<int64_t>(mr),
                    "StepKernel: hard row ranges must lie within the rows");
            for (size_t k = 0; tr != nullptr && k < tr->size(); ++k)
              require(static_cast<size_t>(tr->task(k).row + tr->task(k).dim()) <= mr,
                      "StepKernel: a task's rows end past J");
            require(refine.empty() || tr != nullptr, "StepKernel: refine needs the rows");
            for (int k : refine) {
              require(k >= 0 && static_cast<size_t>(k) < tr->size(),
                      "StepKernel: refine: no such task");
              const RowKind kind = tr->task(static_cast<size_t>(k)).kind;
              require(kind == RowKind::kFrame || kind == RowKind::kPosition ||
                          kind == RowKind::kOrientation || kind == RowKind::kPosture,
                      "StepKernel: refine: a frame, position, orientation or posture task");
            }
            require(max_iterations >= 0, "StepKernel: max_iterations must be >= 0");
            StepArrays a{J.data(),     lo.data(),    hi.data(),    w.data(),
                         eps.data(),   lb.data(),    ub.data(),    vlim.data(),
                         ranks.data(), trusted.data(), qp_iters.data(), sigma.data(), added.data()};
            new (self) BoundStep();
            self->keep = {rows,
                          closed_form,
                          nb::cast(J),
                          nb::cast(lo),
                          nb::cast(hi),
                          nb::cast(w),
                          nb::cast(eps),
                          nb::cast(lb),
                          nb::cast(ub),
                          nb::cast(vlim),
                          nb::cast(ranks),
                          nb::cast(sigma),
                          nb::cast(added),
                          nb::cast(trusted),
                          nb::cast(qp_iters)};
            self->kernel = std::make_unique<StepKernel>(
                tr, cf, a, static_cast<Eigen::Index>(mr), nq, HardRows{e0, e1, i0, i1},
                reversal, swing, start_tol, refine, max_iterations);
          },
          // The arrays it writes are taken as they are: a converted copy would be written.
          "rows"_a.none(), "closed_form"_a, "J"_a.noconvert(), "lo"_a.noconvert(),
          "hi"_a.noconvert(), "w"_a.noconvert(), "eps"_a.noconvert(), "lb"_a.noconvert(),
          "ub"_a.noconvert(), "vlim"_a, "ranks"_a.noconvert(), "sigma"_a.noconvert(),
          "added"_a.noconvert(), "trusted"_a.noconvert(), "qp_iters"_a.noconvert(), "nq"_a,
          "hard"_a,
          "reversal"_a, "swing"_a, "start_tol"_a, "refine"_a, "max_iterations"_a)
      .def_prop_ro("out_size", [](const BoundStep& self) { return self.kernel->out_size(); })
      .def(
          "keep_box_in",
          [](BoundStep& self, VecOut dq_prev, VecOut lb_prev, VecOut ub_prev) {
            const auto n = static_cast<size_t>(self.kernel->nv());
            require(dq_prev.shape(0) == n && lb_prev.shape(0) == n && ub_prev.shape(0) == n,
                    "StepKernel.keep_box_in: every array must have nv entries");
            self.keep_box = {nb::cast(dq_prev), nb::cast(lb_prev), nb::cast(ub_prev)};
            self.kernel->keep_box_in(dq_prev.data(), lb_prev.data(), ub_prev.data());
          },
          "dq_prev"_a.noconvert(), "lb_prev"_a.noconvert(), "ub_prev"_a.noconvert())
      .def(
          "set_level_qp",
          [](BoundStep& self, bool on, double eps) { self.kernel->set_level_qp(on, eps); },
          "on"_a, "eps"_a)
      .def(
          "set_smoothing",
          [](BoundStep& self, double threshold, double null_space) {
            self.kernel->set_smoothing(threshold, null_space);
          },
          "threshold"_a, "null_space"_a)
      .def(
          "step",
          [](BoundStep& self, const Vec& q, double dt, double vdt, double margin, bool trust,
             bool have_prev, double tolerance, bool refine, VecOut& out) {
            require(out.shape(0) == static_cast<size_t>(self.kernel->out_size()),
                    "StepKernel.step: out needs out_size entries");
            require(q.shape(0) == static_cast<size_t>(self.kernel->nq()),
                    "StepKernel.step: q needs nq entries");
            int flags = 0, code;
            {
              nb::gil_scoped_release release;  // pure C++ on buffers the caller owns
              code = self.kernel->step(map(q), dt, vdt, margin, trust, have_prev, tolerance,
                                       refine, out.data(), flags);
            }
            return std::make_tuple(code, flags);
          },
          "q"_a, "dt"_a, "vdt"_a, "margin"_a, "trust"_a, "have_prev"_a, "tolerance"_a,
          "refine"_a, "out"_a,
          "One step (step.hpp): returns (code, flags); writes out once the code is DONE.");
}

}  // namespace wbik::bindings
