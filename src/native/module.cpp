// wbik._core: the native core's Python module (nanobind). Python stays the interface: wbik.native
// is this module's one user; each unit's bindings live beside it (bind_*.cpp).
#include "bindings.hpp"

NB_MODULE(_core, m) {
  m.doc() = "wbik's native core (C++ on Pinocchio). Driven by wbik itself, not a public API.";
  m.attr("PINOCCHIO_VERSION") = WBIK_PINOCCHIO_VERSION;
  wbik::bindings::bind_cascade(m);
  wbik::bindings::bind_collision(m);
  wbik::bindings::bind_manipulability(m);
  wbik::bindings::bind_polish(m);
  wbik::bindings::bind_pose_ik(m);
  wbik::bindings::bind_step(m);
  wbik::bindings::bind_task_rows(m);
}
