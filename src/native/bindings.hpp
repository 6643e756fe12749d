// What the binding units share: nanobind array types, maps onto Eigen, the input check, and one
// bind_* function per unit (module.cpp calls each). A new native piece = one .cpp with its
// bind_* function, one line in module.cpp, one source in CMakeLists.txt.
#pragma once

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include "closed_form.hpp"

namespace wbik::bindings {

namespace nb = nanobind;

using Vec = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using VecOut = nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Mat = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using IdxMat = nb::ndarray<const int64_t, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using IdxOut = nb::ndarray<int64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

inline MapVector map(const Vec& v) { return {v.data(), static_cast<Eigen::Index>(v.shape(0))}; }
inline MapVectorOut map(VecOut& v) { return {v.data(), static_cast<Eigen::Index>(v.shape(0))}; }
inline MapRowMatrix map(const Mat& m) {
  return {m.data(), static_cast<Eigen::Index>(m.shape(0)), static_cast<Eigen::Index>(m.shape(1))};
}

// Bad input from Python: a ValueError naming the argument, before any work.
inline void require(bool ok, const char* what) {
  if (!ok) throw nb::value_error(what);
}

void bind_cascade(nb::module_& m);
void bind_collision(nb::module_& m);
void bind_manipulability(nb::module_& m);
void bind_polish(nb::module_& m);
void bind_pose_ik(nb::module_& m);
void bind_step(nb::module_& m);
void bind_task_rows(nb::module_& m);

}  // namespace wbik::bindings
