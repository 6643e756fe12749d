// A Pinocchio model from Python: Pinocchio's binary archive (wbik.native.serialize_model).
#pragma once

#include <nanobind/nanobind.h>
#include <pinocchio/multibody/model.hpp>

namespace wbik::bindings {

pinocchio::Model load_model(const nanobind::bytes& serialized);

}  // namespace wbik::bindings
