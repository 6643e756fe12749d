// The built-in tasks' native rows (wbik.cascade.native_rows drives them).
#include <nanobind/stl/vector.h>

#include "bindings.hpp"
#include "model_archive.hpp"
#include "task_rows.hpp"

namespace wbik::bindings {

using namespace nb::literals;

void bind_task_rows(nb::module_& m) {
  nb::class_<TaskRows>(m, "TaskRows")
      .def(
          "__init__",
          [](TaskRows* self, const nb::bytes& model) { new (self) TaskRows(load_model(model)); },
          "model"_a)
      .def(
          "add",
          [](TaskRows& self, int kind, int64_t frame, int row, const std::vector<int>& selection) {
            require(0 <= kind && kind <= 5, "TaskRows.add: kind is 0..5");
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
            }
            t.gain = gain;
          },
          "k"_a, "gain"_a, "goal"_a, "A task's gain and goal (its layout depends on its kind).")
      .def(
          "fill",
          [](TaskRows& self, const Vec& q, nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu>& J,
             VecOut& lo) {
            require(q.shape(0) == static_cast<size_t>(self.model().nq), "TaskRows.fill: q needs nq entries");
            require(J.shape(1) == static_cast<size_t>(self.model().nv) && lo.shape(0) == J.shape(0),
                    "TaskRows.fill: J is rows x nv and lo has one entry per row");
            for (size_t k = 0; k < self.size(); ++k)
              require(static_cast<size_t>(self.task(k).row + self.task(k).dim()) <= J.shape(0),
                      "TaskRows.fill: a task's rows end past J");
            Eigen::Map<RowMatrix> Jm(J.data(), static_cast<Eigen::Index>(J.shape(0)),
                                     static_cast<Eigen::Index>(J.shape(1)));
            Eigen::Map<Eigen::VectorXd> lom(lo.data(), static_cast<Eigen::Index>(lo.shape(0)));
            nb::gil_scoped_release release;
            self.fill(map(q), Jm, lom);
          },
          "q"_a, "J"_a, "lo"_a, "Kinematics at q and every task's rows into J and lo.");
}

}  // namespace wbik::bindings
