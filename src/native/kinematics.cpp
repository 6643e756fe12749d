// Pinocchio on the C++ side: a model and its data, and their bindings.
#include <boost/archive/binary_iarchive.hpp>
#include <boost/iostreams/device/array.hpp>
#include <boost/iostreams/stream_buffer.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/serialization/model.hpp>

#include "bindings.hpp"
#include "model_archive.hpp"

namespace wbik::bindings {

using namespace nb::literals;

pinocchio::Model load_model(const nb::bytes& serialized) {
  pinocchio::Model model;
  boost::iostreams::stream_buffer<boost::iostreams::basic_array_source<char>> stream(
      serialized.c_str(), serialized.size());
  boost::archive::binary_iarchive archive(stream);
  archive >> model;
  return model;
}

namespace {

// A Pinocchio model (constant) with its data (per-step buffers), built from the model that
// Python's Pinocchio serialised (its binary archive: the text one cannot read back the infinite
// velocity limits of a free flyer): the same model whatever file or edits it came from.
struct Kinematics {
  explicit Kinematics(const nb::bytes& serialized)
      : model(load_model(serialized)), data(model) {}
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

void bind_kinematics(nb::module_& m) {
  nb::class_<Kinematics>(m, "Kinematics")
      .def(nb::init<nb::bytes>(), "serialized_model"_a,
           "From `Model.saveToBinary` into a `pinocchio.serialization.StreamBuffer`, as bytes.")
      .def_prop_ro("nq", [](const Kinematics& k) { return k.model.nq; })
      .def_prop_ro("nv", [](const Kinematics& k) { return k.model.nv; })
      .def("update", &Kinematics::update, "q"_a)
      .def("frame_placement", &Kinematics::frame_placement, "index"_a);
}

}  // namespace wbik::bindings
