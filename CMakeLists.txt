# The native core, wbik._core: C++17 on Pinocchio's C++ API, bound with nanobind, built by
# scikit-build-core (`pip install .`). It compiles against the `pin` wheel that the build
# installs (pyproject's build-system.requires pins the same range as the run-time dependency,
# and wbik checks at import that the two versions agree: Pinocchio's C++ ABI changes between
# releases).
cmake_minimum_required(VERSION 3.18)
project(wbik_core LANGUAGES NONE)

# Look for the compiler first, so that a missing one gets this message rather than CMake's.
include(CheckLanguage)
check_language(CXX)
if(NOT CMAKE_CXX_COMPILER)
  message(FATAL_ERROR "wbik's native core needs a C++17 compiler (g++ >= 9 or clang++ >= 10); "
                      "none was found. Install one (Debian: apt install g++) and retry.")
endif()
enable_language(CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)

# Where the cmeel wheels (pin, its dependencies, cmeel-eigen) put their CMake packages
# (cmake/cmeel_prefixes.py says why there can be several and which comes first).
execute_process(
  COMMAND "${Python_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/cmake/cmeel_prefixes.py"
  OUTPUT_VARIABLE WBIK_CMEEL_PREFIXES OUTPUT_STRIP_TRAILING_WHITESPACE)
if(NOT WBIK_CMEEL_PREFIXES)
  message(FATAL_ERROR "wbik's native core builds against the `pin` wheel, which is not installed "
                      "in ${Python_EXECUTABLE}'s environment")
endif()
message(STATUS "wbik: cmeel prefixes ${WBIK_CMEEL_PREFIXES}")
list(PREPEND CMAKE_PREFIX_PATH ${WBIK_CMEEL_PREFIXES})

execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE)
find_package(nanobind CONFIG REQUIRED)
find_package(pinocchio CONFIG REQUIRED)
# ProxSuite's dense ProxQP (header-only), for the native QP level: the proxsuite wheel
# (build-system.requires) puts its headers in the same cmeel prefix.
find_path(WBIK_PROXSUITE_INCLUDE proxsuite/proxqp/dense/dense.hpp
          PATHS ${WBIK_CMEEL_PREFIXES} PATH_SUFFIXES include NO_DEFAULT_PATH)
if(NOT WBIK_PROXSUITE_INCLUDE)
  message(FATAL_ERROR "wbik's native core needs ProxSuite's C++ headers, which the `proxsuite` "
                      "wheel installs under cmeel.prefix/include: install it in the build "
                      "environment (pip install proxsuite)")
endif()

nanobind_add_module(
  _core NB_STATIC
  src/native/module.cpp
  src/native/bind_cascade.cpp
  src/native/closed_form.cpp
  src/native/collision_rows.cpp
  src/native/bind_collision.cpp
  src/native/model_archive.cpp
  src/native/manipulability.cpp
  src/native/bind_manipulability.cpp
  src/native/polish.cpp
  src/native/level_qp.cpp
  src/native/bind_polish.cpp
  src/native/pose_ik.cpp
  src/native/bind_pose_ik.cpp
  src/native/step.cpp
  src/native/bind_step.cpp
  src/native/task_rows.cpp
  src/native/bind_task_rows.cpp
)
target_include_directories(_core PRIVATE src/native ${WBIK_PROXSUITE_INCLUDE})
# Build time is most of the install's: the units share Pinocchio's and Eigen's headers and
# instantiate the same kernels, so they compile as two unity files, one per core (235 s -> 120 s
# on two cores). -DWBIK_UNITY_BUILD=OFF compiles them one by one (an edit rebuilds less; with
# many cores that may also be faster, as two files use two cores at most).
option(WBIK_UNITY_BUILD "Compile the native core as two unity files" ON)
if(WBIK_UNITY_BUILD)
  set_target_properties(_core PROPERTIES UNITY_BUILD ON UNITY_BUILD_MODE GROUP)
  set_source_files_properties(
    src/native/task_rows.cpp src/native/bind_task_rows.cpp src/native/pose_ik.cpp
    src/native/bind_pose_ik.cpp src/native/model_archive.cpp src/native/step.cpp
    src/native/bind_step.cpp
    PROPERTIES UNITY_GROUP on_pinocchio)
  set_source_files_properties(
    src/native/module.cpp src/native/bind_cascade.cpp src/native/closed_form.cpp
    src/native/collision_rows.cpp src/native/bind_collision.cpp src/native/manipulability.cpp
    src/native/bind_manipulability.cpp src/native/polish.cpp src/native/bind_polish.cpp
    src/native/level_qp.cpp
    PROPERTIES UNITY_GROUP on_eigen)
endif()
target_link_libraries(_core PRIVATE pinocchio::pinocchio_default)
# hpp/fcl headers (Pinocchio 3.8 still includes them) print a deprecation note per unit.
target_compile_definitions(_core PRIVATE WBIK_PINOCCHIO_VERSION="${pinocchio_VERSION}"
                                         COAL_DISABLE_HPP_FCL_WARNINGS)
# No -march=native: the Pinocchio libraries of the wheel are built for the baseline ISA, and
# Eigen's alignment of fixed-size types (SE3, 4x4 matrices) must agree across that boundary
# (with AVX enabled here, the first call through Pinocchio crashes).
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(_core PRIVATE -O2 -Wall -Wextra -Wno-unused-parameter)
endif()
# The Pinocchio libraries sit in <site-packages>/cmeel.prefix/lib, next to wbik/ at run time.
set_target_properties(_core PROPERTIES INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib")

install(TARGETS _core LIBRARY DESTINATION wbik)
# robots/ and tasks/ are data at the repository top level; the wheel carries them inside the
# package so an installed wbik finds them from any working directory.
install(DIRECTORY robots/ DESTINATION wbik/robots)
install(DIRECTORY tasks/ DESTINATION wbik/tasks_data)
install(DIRECTORY retarget/ DESTINATION wbik/retarget_data)
