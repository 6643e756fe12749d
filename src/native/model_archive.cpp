// A Pinocchio model from Python's Pinocchio: its binary archive (the text one cannot read back
// a free flyer's infinite velocity limits), the same model whatever file or edits it came from.
#include "model_archive.hpp"

#include <boost/archive/binary_iarchive.hpp>
#include <boost/iostreams/device/array.hpp>
#include <boost/iostreams/stream_buffer.hpp>
#include <pinocchio/serialization/model.hpp>

namespace wbik::bindings {

pinocchio::Model load_model(const nanobind::bytes& serialized) {
  pinocchio::Model model;
  boost::iostreams::stream_buffer<boost::iostreams::basic_array_source<char>> stream(
      serialized.c_str(), serialized.size());
  boost::archive::binary_iarchive archive(stream);
  archive >> model;
  return model;
}

}  // namespace wbik::bindings
