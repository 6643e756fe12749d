// The built-in tasks' native rows (wbik.cascade.native_rows drives them).
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <cmath>

#include "bindings.hpp"
#include "model_archive.hpp"
#include "task_rows.hpp"

namespace wbik::bindings {

using namespace nb::literals;

void bind_task_rows(nb::module_& m) {
  // A target pose's check (wbik.tasks.frame_task.as_se3; wbik._checks.check_rotation_rows is
  // the reference and writes the messages): 0 a finite pose whose rotation block is a
  // rotation to `tol` (max |R^T R - I|), 1 a non-finite entry, 2 not orthonormal, 3 a
  // reflection (det R <= 0).
  m.def(
      "pose_check",
      [](const nb::ndarray<const double, nb::shape<4, 4>, nb::c_contig, nb::device::cpu>& M,
         double tol) {
        const double* v = M.data();
        double sum = 0.0;
        for (int i = 0; i < 16; ++i) sum += v[i];
        if (!std::isfinite(sum)) return 1;
        const Eigen::Map<const Eigen::Matrix<double, 4, 4, Eigen::RowMajor>> T(v);
        const Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
        const double err = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
        if (!(err <= tol)) return 2;
        if (!(R.determinant() > 0)) return 3;
        return 0;
      },
      "M"_a, "tol"_a);
  nb::class_<TaskRows>(m, "TaskRows")
      .def(
          "__init__",
          [](TaskRows* self, const nb::bytes& model) { new (self) TaskRows(load_model(model)); },
          "model"_a)
      .def(
          "add",
          [](TaskRows& self, int kind, int64_t frame, int row, const std::vector<int>& selection) {
            require(0 <= kind && kind <= 6, "TaskRows.add: kind is 0..6");
            require(frame >= 0, "TaskRows.add: frame must be >= 0");
            require(row >= 0, "TaskRows.add: row must be >= 0");
            return self.add(static_cast<RowKind>(kind), static_cast<pinocchio::FrameIndex>(frame),
                            row, selection);
          },
          "kind"_a, "frame"_a, "row"_a, "selection"_a)
      .def(
          "set",
          [](TaskRows& self, size_t k, double gain, const Vec& goal) {
            require(k < self.size(), "TaskRows.set: no such task");
            RowTask& t = self.task(k);
            const size_t n = goal.shape(0);
            const double* g = goal.data();
            switch (t.kind) {
              case RowKind::kFrame:  // a 4 x 4 placement, row-major
                require(n == 16, "TaskRows.set: a frame goal is a flattened 4 x 4 placement");
                t.goal = pinocchio::SE3(
                    Eigen::Map<const Eigen::Matrix<double, 4, 4, Eigen::RowMajor>>(g).topLeftCorner<3, 3>(),
                    Eigen::Vector3d(g[3], g[7], g[11]));
                break;
              case RowKind::kPosition:
                require(n == 3, "TaskRows.set: a position goal is a point (3,)");
                t.goal.translation() = Eigen::Map<const Eigen::Vector3d>(g);
                break;
              case RowKind::kOrientation:
                require(n == 9, "TaskRows.set: an orientation goal is a flattened 3 x 3 rotation");
                t.goal.rotation() = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(g);
                break;
              case RowKind::kPosture:
                require(n == static_cast<size_t>(self.model().nq), "TaskRows.set: a posture goal has nq entries");
                t.q_goal = Eigen::Map<const Eigen::VectorXd>(g, static_cast<Eigen::Index>(n));
                break;
              case RowKind::kCoM:
                require(n == 3, "TaskRows.set: a CoM goal is a point (3,)");
                t.point = Eigen::Map<const Eigen::Vector3d>(g);
                break;
              case RowKind::kDamping:
                break;
              case RowKind::kCoMPolygon: {
                // [length / 2, width / 2, margin, recompute tolerance, collinear tolerance,
                //  generation, contact frames...]: a new generation (the task bound again, a
                //  new sole) or other contacts make a new polygon, as the Python task's cache.
                const size_t c = t.selection.size();
                require(n == 6 + c, "TaskRows.set: a CoM polygon's goal is [half length, half "
                                    "width, margin, recompute tol, collinear tol, generation, "
                                    "frames...]");
                SupportPolygon& s = t.polygon;
                bool same = s.generation == g[5];
                for (size_t i = 0; i < c; ++i) {
                  const double f = g[6 + i];
                  require(f >= 0 && f < static_cast<double>(self.model().frames.size()),
                          "TaskRows.set: no such contact frame");
                  same = same && t.selection[i] == static_cast<int>(f);
                  t.selection[i] = static_cast<int>(f);
                }
                if (!same) s.cached = false;
                s.half_length = g[0];
                s.half_width = g[1];
                s.margin = g[2];
                s.recompute_tol = g[3];
                s.collinear_tol = g[4];
                s.generation = g[5];
                break;
              }
            }
            t.gain = gain;
          },
          "k"_a, "gain"_a, "goal"_a, "A task's gain and goal (its layout depends on its kind).")
      .def(
          "set_bounds",
          [](TaskRows& self, size_t k, const Vec& lower, const Vec& upper) {
            require(k < self.size(), "TaskRows.set_bounds: no such task");
            RowTask& t = self.task(k);
            require(t.inequality(), "TaskRows.set_bounds: an inequality task's bounds");
            const auto m = static_cast<size_t>(t.dim());
            require(lower.shape(0) == m && upper.shape(0) == m,
                    "TaskRows.set_bounds: one lower and one upper bound per row");
            t.polygon.lower = map(lower);
            t.polygon.upper = map(upper);
          },
          "k"_a, "lower"_a, "upper"_a,
          "An inequality task's bounds on e (+-inf: an open side).")
      .def(
          "fill",
          [](TaskRows& self, const Vec& q, nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu>& J,
             VecOut& lo, VecOut& hi) {
            require(q.shape(0) == static_cast<size_t>(self.model().nq), "TaskRows.fill: q needs nq entries");
            require(J.shape(1) == static_cast<size_t>(self.model().nv) && lo.shape(0) == J.shape(0) &&
                        hi.shape(0) == J.shape(0),
                    "TaskRows.fill: J is rows x nv and lo, hi have one entry per row");
            for (size_t k = 0; k < self.size(); ++k)
              require(static_cast<size_t>(self.task(k).row + self.task(k).dim()) <= J.shape(0),
                      "TaskRows.fill: a task's rows end past J");
            Eigen::Map<RowMatrix> Jm(J.data(), static_cast<Eigen::Index>(J.shape(0)),
                                     static_cast<Eigen::Index>(J.shape(1)));
            Eigen::Map<Eigen::VectorXd> lom(lo.data(), static_cast<Eigen::Index>(lo.shape(0)));
            Eigen::Map<Eigen::VectorXd> him(hi.data(), static_cast<Eigen::Index>(hi.shape(0)));
            nb::gil_scoped_release release;
            self.fill(map(q), Jm, lom, him);
          },
          "q"_a, "J"_a, "lo"_a, "hi"_a,
          "Kinematics at q and every task's rows into J, lo and hi.")
      .def(
          "refine",
          [](TaskRows& self, const Vec& q, const Vec& dq, const Vec& lb, const Vec& ub,
             double tolerance, const std::vector<int>& hard, const Mat& J, const Vec& lo,
             int max_iterations) {
            const auto nv = static_cast<size_t>(self.model().nv);
            require(q.shape(0) == static_cast<size_t>(self.model().nq) && dq.shape(0) == nv &&
                        lb.shape(0) == nv && ub.shape(0) == nv,
                    "TaskRows.refine: q has nq entries, dq, lb, ub nv");
            require(J.shape(1) == nv && lo.shape(0) == J.shape(0),
                    "TaskRows.refine: J is rows x nv and lo has one entry per row");
            for (int k : hard) {
              require(k >= 0 && static_cast<size_t>(k) < self.size(), "TaskRows.refine: no such task");
              const RowTask& t = self.task(static_cast<size_t>(k));
              require(t.kind == RowKind::kFrame || t.kind == RowKind::kPosition ||
                          t.kind == RowKind::kOrientation || t.kind == RowKind::kPosture,
                      "TaskRows.refine: a hard task must be a frame, position, orientation or "
                      "posture task");
              require(t.gain > 0, "TaskRows.refine: a refined task needs gain > 0");
              require(static_cast<size_t>(t.row + t.dim()) <= J.shape(0),
                      "TaskRows.refine: a task's rows end past J");
            }
            Eigen::Map<const RowMatrix> Jc(J.data(), static_cast<Eigen::Index>(J.shape(0)),
                                           static_cast<Eigen::Index>(J.shape(1)));
            // refine reads J and lo only; the maps are const in spirit.
            Eigen::Map<RowMatrix> Jm(const_cast<double*>(Jc.data()), Jc.rows(), Jc.cols());
            Eigen::Map<Eigen::VectorXd> lom(const_cast<double*>(lo.data()),
                                            static_cast<Eigen::Index>(lo.shape(0)));
            Refinement r;
            {
              nb::gil_scoped_release release;
              r = self.refine(map(q), Eigen::VectorXd(map(dq)), map(lb), map(ub), tolerance, hard,
                              Jm, lom, max_iterations);
            }
            auto* out = new std::vector<double>(r.dq.data(), r.dq.data() + r.dq.size());
            nb::capsule owner(out, [](void* p) noexcept { delete static_cast<std::vector<double>*>(p); });
            nb::ndarray<nb::numpy, double, nb::ndim<1>> dq_out(out->data(), {out->size()}, owner);
            return std::make_tuple(r.handed_over, r.corrected, dq_out, r.residuals);
          },
          "q"_a, "dq"_a, "lb"_a, "ub"_a, "tolerance"_a, "hard"_a, "J"_a, "lo"_a,
          "max_iterations"_a,
          "The contact refinement of hard equality tasks: (handed_over, corrected, dq, "
          "residuals).");
}

}  // namespace wbik::bindings
