// wbik._core: the native core's Python bindings (nanobind). Python stays the interface: the
// classes here are driven by wbik.cascade.compiled (the closed-form cascade) and wbik's
// kinematics; nothing outside wbik should import this module directly.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

#include <pinocchio/serialization/archive.hpp>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/serialization/model.hpp>

#include "closed_form.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using Vec = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using VecOut = nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Mat = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using IdxMat = nb::ndarray<const int64_t, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using IdxOut = nb::ndarray<int64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

wbik::MapVector map(const Vec& v) { return {v.data(), static_cast<Eigen::Index>(v.shape(0))}; }
wbik::MapVectorOut map(VecOut& v) { return {v.data(), static_cast<Eigen::Index>(v.shape(0))}; }
wbik::MapRowMatrix map(const Mat& m) {
  return {m.data(), static_cast<Eigen::Index>(m.shape(0)), static_cast<Eigen::Index>(m.shape(1))};
}

void require(bool ok, const char* what) {
  if (!ok) throw nb::value_error(what);
}

// A Pinocchio model (constant) with its data (per-step buffers), built from the model that
// Python's Pinocchio serialised (its binary archive: the text one cannot read back the infinite
// velocity limits of a free flyer): the same model whatever file or edits it came from.
struct Kinematics {
  explicit Kinematics(nb::bytes serialized) {
    boost::iostreams::stream_buffer<boost::iostreams::basic_array_source<char>> stream(
        serialized.c_str(), serialized.size());
    boost::archive::binary_iarchive archive(stream);
    archive >> model;
    data = pinocchio::Data(model);
  }
  void update(const Vec& q) {
    require(q.shape(0) == static_cast<size_t>(model.nq), "Kinematics.update: q has the wrong size");
    pinocchio::forwardKinematics(model, data, map(q));
    pinocchio::updateFramePlacements(model, data);
  }
  // The 4 x 4 homogeneous placement of frame `index` in the world, at the last update.
  nb::ndarray<nb::numpy, double, nb::shape<4, 4>> frame_placement(size_t index) {
    require(index < model.frames.size(), "Kinematics.frame_placement: no such frame index");
    auto* out = new double[16];
    Eigen::Map<Eigen::Matrix<double, 4, 4, Eigen::RowMajor>> placement(out);
    placement = data.oMf[index].toHomogeneousMatrix();
    nb::capsule owner(out, [](void* p) noexcept { delete[] static_cast<double*>(p); });
    return nb::ndarray<nb::numpy, double, nb::shape<4, 4>>(out, {4, 4}, owner);
  }
  pinocchio::Model model;
  pinocchio::Data data;
};

}  // namespace

NB_MODULE(_core, m) {
  m.doc() = "wbik's native core (C++ on Pinocchio). Driven by wbik itself, not a public API.";
  m.attr("PINOCCHIO_VERSION") = WBIK_PINOCCHIO_VERSION;
  m.attr("DONE") = wbik::kDone;
  m.attr("INFEASIBLE") = wbik::kInfeasible;

  nb::class_<wbik::ClosedForm>(m, "ClosedForm")
      .def(
          "__init__",
          [](wbik::ClosedForm* self, const std::vector<int64_t>& meta, int nv, const Mat& box_lim,
             const IdxMat& box_idx, double rank_rtol, double feas_tol, double outside_tol) {
            require(box_lim.shape(0) == 2 && box_idx.shape(0) == 2 &&
                        box_lim.shape(1) == box_idx.shape(1),
                    "ClosedForm: box_lim and box_idx must be 2 x k");
            require(meta.size() >= 2 && meta[0] >= 0 &&
                        meta.size() == static_cast<size_t>(4 + 2 * meta[0]),
                    "ClosedForm: meta must be [L, last, eq_off[0..L], in_off[0..L]]");
            wbik::DefaultBox box;
            const auto k = static_cast<Eigen::Index>(box_lim.shape(1));
            box.limits = map(box_lim);
            box.index = Eigen::Map<const Eigen::Matrix<int64_t, 2, Eigen::Dynamic, Eigen::RowMajor>>(
                box_idx.data(), 2, k);
            new (self) wbik::ClosedForm(meta, nv, std::move(box), {rank_rtol, feas_tol, outside_tol});
          },
          "meta"_a, "nv"_a, "box_lim"_a, "box_idx"_a, "rank_rtol"_a, "feas_tol"_a,
          "outside_tol"_a)
      .def_prop_ro("rows_above_last", &wbik::ClosedForm::rows_above_last)
      .def(
          "solve",
          [](wbik::ClosedForm& self, const Mat& J, const Vec& lo, const Vec& hi, const Vec& w,
             const Vec& eps, VecOut& lb, VecOut& ub, const Vec& q, const Vec& vlim,
             const Vec& params, VecOut& x, IdxOut& ranks) {
            const size_t n = static_cast<size_t>(self.nv());
            require(J.shape(1) == n && lb.shape(0) == n && ub.shape(0) == n && x.shape(0) == n &&
                        vlim.shape(0) == n,
                    "ClosedForm.solve: J, lb, ub, x, vlim must have nv columns/entries");
            require(lo.shape(0) == J.shape(0) && hi.shape(0) == J.shape(0) &&
                        w.shape(0) == J.shape(0),
                    "ClosedForm.solve: lo, hi, w need one entry per row of J");
            require(eps.shape(0) == static_cast<size_t>(self.levels()) &&
                        ranks.shape(0) == static_cast<size_t>(self.levels()) &&
                        params.shape(0) == 3,
                    "ClosedForm.solve: eps, ranks need one entry per level, params 3");
            auto lbm = map(lb), ubm = map(ub), xm = map(x);
            Eigen::Map<Eigen::Matrix<int64_t, Eigen::Dynamic, 1>> rm(ranks.data(), self.levels());
            bool outside = false;
            int code;
            {
              nb::gil_scoped_release release;  // pure C++ on buffers the caller owns
              code = self.solve(map(J), map(lo), map(hi), map(w), map(eps), lbm, ubm, map(q),
                                map(vlim), map(params), xm, rm, outside);
            }
            return std::make_tuple(code, outside);
          },
          "J"_a, "lo"_a, "hi"_a, "w"_a, "eps"_a, "lb"_a, "ub"_a, "q"_a, "vlim"_a, "params"_a,
          "x"_a, "ranks"_a,
          "The closed-form cascade; writes x, ranks (and lb, ub when params[0] != 0). Returns "
          "(code, outside).");

  nb::class_<Kinematics>(m, "Kinematics")
      .def(nb::init<nb::bytes>(), "serialized_model"_a,
           "From `Model.saveToBinary` into a `pinocchio.serialization.StreamBuffer`, as bytes.")
      .def_prop_ro("nq", [](const Kinematics& k) { return k.model.nq; })
      .def_prop_ro("nv", [](const Kinematics& k) { return k.model.nv; })
      .def("update", &Kinematics::update, "q"_a)
      .def("frame_placement", &Kinematics::frame_placement, "index"_a);
}
