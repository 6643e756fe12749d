// The manipulability index's bindings (wbik.tasks.manipulability_task drives them).
#include <nanobind/stl/vector.h>

#include "bindings.hpp"
#include "manipulability.hpp"

namespace wbik::bindings {

using namespace nb::literals;

void bind_manipulability(nb::module_& m) {
  nb::class_<Manipulability>(m, "Manipulability")
      .def(
          "__init__",
          [](Manipulability* self, int nv, const std::vector<int64_t>& active,
             const std::vector<int64_t>& keep, const IdxMat& above, bool world, int r0, int rows,
             double chol_rtol) {
            const auto k = static_cast<int64_t>(active.size());
            require(nv >= 0, "Manipulability: nv >= 0");
            for (int64_t c : active)
              require(0 <= c && c < nv, "Manipulability: an active column is out of range");
            for (size_t b = 0; b < keep.size(); ++b)
              require(0 <= keep[b] && keep[b] < k && (b == 0 || keep[b - 1] < keep[b]),
                      "Manipulability: keep must be increasing positions in active");
            require(above.shape(0) == active.size() && above.shape(1) == active.size(),
                    "Manipulability: above must be k x k (k active columns)");
            require(0 <= r0 && 1 <= rows && r0 + rows <= 6,
                    "Manipulability: rows r0 : r0 + m must lie in 0 : 6");
            Eigen::Matrix<int8_t, Eigen::Dynamic, Eigen::Dynamic> mask(k, k);
            for (int64_t i = 0; i < k; ++i)
              for (int64_t j = 0; j < k; ++j) mask(i, j) = above(i, j) != 0;
            new (self) Manipulability(nv, active, keep, std::move(mask), world, r0, rows,
                                      chol_rtol);
          },
          "nv"_a, "active"_a, "keep"_a, "above"_a, "world"_a, "r0"_a, "m"_a, "chol_rtol"_a)
      .def_prop_ro("k", &Manipulability::k)
      .def(
          "gradient",
          [](const Manipulability& self, const Mat& J, VecOut& grad) {
            require(J.shape(0) == 6 && J.shape(1) == static_cast<size_t>(self.nv()),
                    "Manipulability.gradient: J must be 6 x nv");
            require(grad.shape(0) == static_cast<size_t>(self.k()),
                    "Manipulability.gradient: grad needs one entry per active column");
            auto g = map(grad);
            return self.gradient(map(J), g);
          },
          "J"_a, "grad"_a,
          "w, with its gradient over the active columns written into grad.");
}

}  // namespace wbik::bindings
