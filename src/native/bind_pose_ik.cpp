// Global IK's bindings (wbik.pose_ik drives them): one solve, or a batch in one call.
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include "bindings.hpp"
#include "model_archive.hpp"
#include "pose_ik.hpp"

namespace wbik::bindings {

using namespace nb::literals;

namespace {

using Goals = nb::ndarray<const double, nb::ndim<3>, nb::c_contig, nb::device::cpu>;
using Seeds = nb::ndarray<const uint64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

Eigen::VectorXd vec(const Vec& v) { return map(v); }

pinocchio::SE3 se3(const double* p) {
  Eigen::Map<const Eigen::Matrix<double, 4, 4, Eigen::RowMajor>> M(p);
  return pinocchio::SE3(M.topLeftCorner<3, 3>(), M.topRightCorner<3, 1>());
}

template <typename T>
nb::ndarray<nb::numpy, T, nb::ndim<1>> owned(std::vector<T> values) {
  auto* data = new std::vector<T>(std::move(values));
  nb::capsule owner(data, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
  return nb::ndarray<nb::numpy, T, nb::ndim<1>>(data->data(), {data->size()}, owner);
}

nb::ndarray<nb::numpy, double, nb::ndim<2>> owned_matrix(std::vector<double> values, size_t rows,
                                                         size_t cols) {
  auto* data = new std::vector<double>(std::move(values));
  nb::capsule owner(data, [](void* p) noexcept { delete static_cast<std::vector<double>*>(p); });
  return nb::ndarray<nb::numpy, double, nb::ndim<2>>(data->data(), {rows, cols}, owner);
}

}  // namespace

void bind_pose_ik(nb::module_& m) {
  nb::class_<PoseSettings>(m, "PoseSettings")
      .def(
          "__init__",
          [](PoseSettings* self, double tolerance, int max_iterations, double time_budget,
             long long restarts, double damping, bool cpu_clock, double lm_scale,
             double lm_floor, double max_step, int stall) {
            require(tolerance > 0 && max_iterations >= 0 && restarts >= 0 && stall >= 1,
                    "PoseSettings: tolerance > 0, max_iterations >= 0, restarts >= 0, stall >= 1");
            new (self) PoseSettings{tolerance, max_iterations, time_budget, restarts, damping,
                                    cpu_clock, lm_scale, lm_floor, max_step, stall};
          },
          "tolerance"_a, "max_iterations"_a, "time_budget"_a, "restarts"_a, "damping"_a,
          "cpu_clock"_a, "lm_scale"_a, "lm_floor"_a, "max_step"_a, "stall"_a);

  nb::class_<PoseIK>(m, "PoseIK")
      .def(
          "__init__",
          [](PoseIK* self, const nb::bytes& model, const std::vector<int>& kinds,
             const std::vector<int64_t>& frames, const std::vector<std::vector<int>>& rows,
             const Vec& lo, const Vec& hi, const Vec& q_ref, const Vec& lower, const Vec& upper,
             const std::vector<int64_t>& limited_q, const std::vector<int64_t>& limited_v,
             const std::vector<int64_t>& free_v, int base_nv, const Vec& r_lo,
             const Vec& r_span) {
            pinocchio::Model mdl = load_model(model);
            const auto nq = static_cast<size_t>(mdl.nq);
            require(kinds.size() == frames.size() && kinds.size() == rows.size() && !kinds.empty(),
                    "PoseIK: kinds, frames and rows need one entry per target");
            require(lo.shape(0) == nq && hi.shape(0) == nq && q_ref.shape(0) == nq &&
                        r_lo.shape(0) == nq && r_span.shape(0) == nq,
                    "PoseIK: lo, hi, q_ref, r_lo, r_span need nq entries");
            require(lower.shape(0) == limited_q.size() && upper.shape(0) == limited_q.size(),
                    "PoseIK: lower and upper need one entry per limited coordinate");
            std::vector<PoseTarget> targets;
            for (size_t k = 0; k < kinds.size(); ++k) {
              require(0 <= kinds[k] && kinds[k] <= 2, "PoseIK: a kind is 0 (frame), 1, or 2");
              require(frames[k] >= 0 && static_cast<size_t>(frames[k]) < mdl.frames.size(),
                      "PoseIK: no such frame index");
              const int width = kinds[k] == 0 ? 6 : 3;
              for (int r : rows[k]) require(0 <= r && r < width, "PoseIK: a masked row is out of range");
              targets.push_back({static_cast<PoseKind>(kinds[k]),
                                 static_cast<pinocchio::FrameIndex>(frames[k]), rows[k],
                                 static_cast<int>(rows[k].size()) == width,
                                 pinocchio::SE3::Identity()});
            }
            Sampler sampler{vec(q_ref), vec(lower), vec(upper), vec(r_lo), vec(r_span),
                            limited_q, limited_v, free_v, base_nv};
            new (self) PoseIK(std::move(mdl), std::move(targets), vec(lo), vec(hi),
                              std::move(sampler));
          },
          "model"_a, "kinds"_a, "frames"_a, "rows"_a, "lo"_a, "hi"_a, "q_ref"_a, "lower"_a,
          "upper"_a, "limited_q"_a, "limited_v"_a, "free_v"_a, "base_nv"_a, "r_lo"_a,
          "r_span"_a)
      .def(
          "set_goal",
          [](PoseIK& self, size_t k, const Mat& goal) {
            require(k < self.targets().size(), "PoseIK.set_goal: no such target");
            require(goal.shape(0) == 4 && goal.shape(1) == 4, "PoseIK.set_goal: goal is 4 x 4");
            self.targets()[k].goal = se3(goal.data());
          },
          "k"_a, "goal"_a)
      .def(
          "solve",
          [](PoseIK& self, const Vec& q0, const PoseSettings& s, uint64_t seed) {
            require(q0.shape(0) == static_cast<size_t>(self.model().nq), "PoseIK.solve: q0 needs nq entries");
            PoseResult r;
            {
              nb::gil_scoped_release release;
              r = self.solve(map(q0), s, seed);
            }
            std::vector<double> q(r.q.data(), r.q.data() + r.q.size());
            return std::make_tuple(owned(std::move(q)), r.success, r.iterations, r.attempts,
                                   r.time, r.errors, r.history);
          },
          "q0"_a, "settings"_a, "seed"_a,
          "One solve: (q, success, iterations, restarts, time, errors per target, history).")
      .def(
          "solve_batch",
          [](PoseIK& self, const Mat& q0s, const Goals& goals, const PoseSettings& s,
             const Seeds& seeds) {
            const size_t N = q0s.shape(0), T = self.targets().size();
            const size_t nq = static_cast<size_t>(self.model().nq);
            require(q0s.shape(1) == nq, "PoseIK.solve_batch: q0s is N x nq");
            require(goals.shape(0) == N && goals.shape(1) == 4 * T && goals.shape(2) == 4,
                    "PoseIK.solve_batch: goals is N x (4 targets) x 4");
            require(seeds.shape(0) == N, "PoseIK.solve_batch: one seed per problem");
            std::vector<double> Q(N * nq), times(N), errors(N * T);
            std::vector<uint8_t> success(N);
            std::vector<int64_t> iterations(N);
            {
              nb::gil_scoped_release release;
              for (size_t i = 0; i < N; ++i) {
                for (size_t k = 0; k < T; ++k)
                  self.targets()[k].goal = se3(goals.data() + (i * 4 * T + 4 * k) * 4);
                const PoseResult r = self.solve(
                    Eigen::Map<const Eigen::VectorXd>(q0s.data() + i * nq, nq), s, seeds.data()[i]);
                std::copy(r.q.data(), r.q.data() + nq, Q.begin() + i * nq);
                success[i] = r.success;
                iterations[i] = r.iterations;
                times[i] = r.time;
                std::copy(r.errors.begin(), r.errors.end(), errors.begin() + i * T);
              }
            }
            return std::make_tuple(owned_matrix(std::move(Q), N, nq), owned(std::move(success)),
                                   owned(std::move(iterations)), owned(std::move(times)),
                                   owned_matrix(std::move(errors), N, T));
          },
          "q0s"_a, "goals"_a, "settings"_a, "seeds"_a,
          "Many solves in one call (the GIL released): (Q, success, iterations, time, errors), "
          "errors being each target's largest masked axis error at Q (N x targets).");
}

}  // namespace wbik::bindings
