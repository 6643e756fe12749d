// The collision rows' bindings (wbik.collision drives them through wbik.native): three objects
// that hold a built scene's constant tables (copied) and its per-step arrays (NumPy arrays the
// Python parts own and register once, so that each step's call passes only what changes), and
// stable_order. Every shape and pair index is checked here before the kernels of
// collision_rows.cpp run (they do no bounds checks).
#include <nanobind/stl/pair.h>
#include <nanobind/stl/tuple.h>

#include <algorithm>
#include <cstring>
#include <tuple>
#include <vector>

#include "bindings.hpp"
#include "collision_rows.hpp"

namespace wbik::bindings {

using namespace nb::literals;
namespace wc = wbik::collision;

namespace {

// Any strides: Pinocchio's Jacobians are column-major, the views of coal's results strided.
using In1 = nb::ndarray<const double, nb::ndim<1>, nb::device::cpu>;
using In2 = nb::ndarray<const double, nb::ndim<2>, nb::device::cpu>;
using Out1 = nb::ndarray<double, nb::ndim<1>, nb::device::cpu>;
using Out2 = nb::ndarray<double, nb::ndim<2>, nb::device::cpu>;
using Index = nb::ndarray<const int64_t, nb::ndim<1>, nb::device::cpu>;
using IndexOut = nb::ndarray<int64_t, nb::ndim<1>, nb::device::cpu>;
using Bools = nb::ndarray<bool, nb::ndim<1>, nb::device::cpu>;
using Cache = nb::ndarray<double, nb::ndim<3>, nb::c_contig, nb::device::cpu>;

template <typename T, typename... C>
wc::Vec1<T> v1(const nb::ndarray<T, nb::ndim<1>, C...>& a) {
  return {a.data(), static_cast<int64_t>(a.shape(0)), static_cast<int64_t>(a.stride(0))};
}

template <typename T, typename... C>
wc::Mat2<T> m2(const nb::ndarray<T, nb::ndim<2>, C...>& a) {
  return {a.data(), static_cast<int64_t>(a.shape(0)), static_cast<int64_t>(a.shape(1)),
          static_cast<int64_t>(a.stride(0)), static_cast<int64_t>(a.stride(1))};
}

template <typename T>
wc::Vec1<const T> as_const(wc::Vec1<T> v) {
  return {v.p, v.n, v.s};
}

template <typename T>
wc::Mat2<const T> as_const(wc::Mat2<T> v) {
  return {v.p, v.rows, v.cols, v.s0, v.s1};
}

// The first n entries of v.
template <typename T>
wc::Vec1<T> head(wc::Vec1<T> v, int64_t n) {
  return {v.p, n, v.s};
}

template <typename A>
int64_t len(const A& a) {
  return static_cast<int64_t>(a.shape(0));
}

// Every index of idx in [0, n).
void require_indices(wc::Idx idx, int64_t n, const char* what) {
  for (int64_t i = 0; i < idx.n; ++i) require(idx[i] >= 0 && idx[i] < n, what);
}

// A dense row-major copy of a (rows x cols) matrix, and its view.
struct Dense {
  std::vector<double> values;
  int64_t rows = 0, cols = 0;

  Dense() = default;
  explicit Dense(const In2& a) : rows(len(a)), cols(static_cast<int64_t>(a.shape(1))) {
    const auto v = m2(a);
    values.resize(static_cast<size_t>(rows * cols));
    for (int64_t i = 0; i < rows; ++i)
      for (int64_t j = 0; j < cols; ++j) values[static_cast<size_t>(i * cols + j)] = v(i, j);
  }
  wc::In2 view() const { return {values.data(), rows, cols, cols, 1}; }
};

template <typename T>
struct Copy1 {
  std::vector<T> values;

  Copy1() = default;
  explicit Copy1(const nb::ndarray<const T, nb::ndim<1>, nb::device::cpu>& a) {
    const auto v = v1(a);
    values.resize(static_cast<size_t>(v.n));
    for (int64_t i = 0; i < v.n; ++i) values[static_cast<size_t>(i)] = v[i];
  }
  int64_t size() const { return static_cast<int64_t>(values.size()); }
  wc::Vec1<const T> view() const { return {values.data(), size(), 1}; }
};

// The motion broad phase (wbik.collision.broadphase.BroadPhase): R (pairs x nv) copied; the
// bounds low, the last distances dist and the candidates' buffer out registered.
class MotionBounds {
 public:
  MotionBounds(const In2& R, Out1 low, Out1 dist, IndexOut out)
      : R_(R), low_(std::move(low)), dist_(std::move(dist)), out_(std::move(out)) {
    require(len(low_) == R_.rows && len(dist_) == R_.rows && len(out_) >= R_.rows,
            "MotionBounds: low, dist (pairs,) and out (pairs or more) for R (pairs, nv)");
  }

  int64_t advance(const In1& step, const In1& thr) {
    require(len(step) == R_.cols && len(thr) == R_.rows,
            "MotionBounds.advance: step (nv,) and thr (pairs,)");
    return wc::advance_bounds(v1(low_), R_.view(), v1(step), v1(thr), v1(out_));
  }

  int64_t may_be_under(const Index& idx, const In1& step, const In1& limit) {
    require(len(step) == R_.cols && len(limit) == R_.rows && len(idx) <= len(out_),
            "MotionBounds.may_be_under: step (nv,), limit (pairs,), at most pairs indices");
    require_indices(v1(idx), R_.rows, "MotionBounds.may_be_under: a pair index out of range");
    return wc::may_be_under(v1(idx), as_const(v1(dist_)), R_.view(), v1(step), v1(limit),
                            v1(out_));
  }

 private:
  Dense R_;
  Out1 low_, dist_;
  IndexOut out_;
};

// The batched queries' bookkeeping (wbik.collision.queries.DistanceQueries): the read-only
// views of coal's results (distance, normal, first witness point of every pair), the active
// flags, the switch lists and the outputs (distances, witness points and normals) registered.
class ResultReader {
 public:
  ResultReader(In1 D, In2 N, In2 P, Bools active, IndexOut on, IndexOut off, Out1 found, Out2 PN)
      : D_(std::move(D)), N_(std::move(N)), P_(std::move(P)), active_(std::move(active)),
        on_(std::move(on)), off_(std::move(off)), found_(std::move(found)), PN_(std::move(PN)) {
    const int64_t n = len(D_);
    require(len(N_) == n && len(P_) == n && N_.shape(1) == 3 && P_.shape(1) == 3 &&
                len(active_) == n && len(on_) == n && len(off_) == n && len(found_) == n &&
                len(PN_) == 2 * n && PN_.shape(1) == 3,
            "ResultReader: D (pairs,), N, P (pairs, 3), active, on, off, found (pairs,), PN "
            "(2 pairs, 3)");
  }

  std::pair<int64_t, int64_t> activate(const Index& cand) {
    require(len(cand) <= len(D_), "ResultReader.activate: at most one entry per pair");
    require_indices(v1(cand), len(D_), "ResultReader.activate: a pair index out of range");
    return wc::activation_changes(v1(cand), v1(active_), v1(on_), v1(off_), want_);
  }

  int64_t read(const Index& cand, const In1& thr, double huge) {
    const int64_t n = len(D_);
    require(len(cand) <= n && len(thr) == n,
            "ResultReader.read: at most one entry per pair, thr (pairs,)");
    require_indices(v1(cand), n, "ResultReader.read: a pair index out of range");
    return wc::read_results(v1(cand), v1(D_), m2(N_), m2(P_), v1(thr), huge, v1(found_),
                            m2(PN_));
  }

 private:
  In1 D_;
  In2 N_, P_;
  Bools active_;
  IndexOut on_, off_;
  Out1 found_;
  Out2 PN_;
  std::vector<char> want_;
};

// The rows (wbik.collision.rows.RowBuilder): the pairs' constant tables copied (relmask, d_s,
// the tilt tables); the per-dt tables and the tilt-reach cache (set_step) and the rows'
// scratch (set_scratch) registered.
class RowKernel {
 public:
  RowKernel(const In2& relmask, const In1& d_s, double snap, const Index& which, const Index& geom,
            const Index& start, const Index& count, const In1& infl, const In2& V, const In1& V2,
            double eps_p, double eps_n, const In2& signs)
      : relmask_(relmask), d_s_(d_s), which_(which), geom_(geom), start_(start),
        count_(count), infl_(infl), V_(V), V2_(V2), snap_(snap) {
    const int64_t n = relmask_.rows;
    require(d_s_.size() == n && which_.size() == n && geom_.size() == n &&
                start_.size() == n && count_.size() == n && infl_.size() == n,
            "RowKernel: d_s, which, geom, start, count, infl need one entry per row of relmask");
    require(V_.cols == 3 && V2_.size() == V_.rows && len(signs) == 3 && signs.shape(1) == 2,
            "RowKernel: V (v, 3), V2 (v,), signs (3, 2)");
    for (int64_t k = 0; k < n; ++k) {
      const auto i = static_cast<size_t>(k);
      const int64_t a = start_.values[i], c = count_.values[i];
      require(a >= 0 && c >= 0 && a + c <= V_.rows && geom_.values[i] >= 0,
              "RowKernel: a pair's vertices or geometry out of range");
      if (which_.values[i] != 0) max_geom_ = std::max(max_geom_, geom_.values[i]);
    }
    const auto s = m2(signs);
    tilt_.eps_p = eps_p;
    tilt_.eps_n = eps_n;
    for (int u = 0; u < 3; ++u)
      for (int c = 0; c < 2; ++c) tilt_.signs[u][c] = s(u, c);
  }

  int64_t pairs() const { return relmask_.rows; }
  int64_t nv() const { return relmask_.cols; }

  void set_step(Out2 damper, Out1 theta, Out1 tilt_under, Cache cache_B, Out1 cache_reach,
                Bools cache_ok) {
    const int64_t n = pairs();
    require(len(damper) == n && damper.shape(1) == 3 && len(theta) == n &&
                len(tilt_under) == n && len(cache_B) == n && cache_B.shape(1) == 3 &&
                cache_B.shape(2) == 2 && len(cache_reach) == n && len(cache_ok) == n,
            "RowKernel.set_step: damper (pairs, 3), theta, tilt_under (pairs,), cache_B "
            "(pairs, 3, 2), cache_reach, cache_ok (pairs,)");
    damper_ = std::move(damper);
    theta_ = std::move(theta);
    tilt_under_ = std::move(tilt_under);
    cache_B_ = std::move(cache_B);
    cache_reach_ = std::move(cache_reach);
    cache_ok_ = std::move(cache_ok);
    stepped_ = true;
  }

  void set_scratch(IndexOut index, Out1 distance, Out2 Po, Out2 No, IndexOut need) {
    const int64_t n = pairs();
    require(len(distance) == len(index) && len(Po) == n && Po.shape(1) == 3 && len(No) == n &&
                No.shape(1) == 3 && len(need) == n,
            "RowKernel.set_scratch: index, distance (rows,), Po, No (pairs, 3), need (pairs,)");
    index_ = std::move(index);
    distance_ = std::move(distance);
    Po_ = std::move(Po);
    No_ = std::move(No);
    need_ = std::move(need);
    scratched_ = true;
  }

  std::tuple<int64_t, int64_t, int64_t> block(const Index& cand, const In1& D, const In2& PN,
                                              const In1& thr, Out1& low, Out1& dist,
                                              const In2& Jw, int64_t max_rows, Out2& J,
                                              Out1& lo) {
    require(scratched_, "RowKernel.block: set_scratch first");
    return block_into(cand, D, PN, thr, low, dist, Jw, max_rows, J, lo, index_, distance_, Po_,
                      No_, need_);
  }

  std::tuple<int64_t, int64_t, int64_t> block_into(const Index& cand, const In1& D, const In2& PN,
                                                   const In1& thr, Out1& low, Out1& dist,
                                                   const In2& Jw, int64_t max_rows, Out2& J,
                                                   Out1& lo, IndexOut& index, Out1& distance,
                                                   Out2& Po, Out2& No, IndexOut& need) {
    require(stepped_, "RowKernel.block: set_step first");
    const int64_t n = pairs();
    require(len(D) == len(cand) && len(thr) == n && len(low) == n && len(dist) == n &&
                max_rows >= 0,
            "RowKernel.block: D (cand,), thr, low, dist (pairs,), max_rows >= 0");
    require_jacobian(Jw, "RowKernel.block: Jw must be (6, nv)");
    require_indices(v1(cand), n, "RowKernel.block: a pair index out of range");
    const auto c = v1(cand);
    const auto t = v1(thr);
    const auto d = v1(D);
    int64_t h = 0;
    for (int64_t i = 0; i < c.n; ++i) h += d[i] < t[c[i]];
    const int64_t m = std::min(h, max_rows);
    require(len(PN) >= 2 * h && PN.shape(1) == 3,
            "RowKernel.block: PN needs two rows per pair nearer than its threshold");
    require(J.shape(1) == static_cast<size_t>(nv()) && len(J) >= m && len(lo) >= m &&
                len(index) >= m && len(distance) >= m && len(Po) >= m && len(No) >= m &&
                len(need) >= m && Po.shape(1) == 3 && No.shape(1) == 3,
            "RowKernel.block: J (rows, nv), lo, index, distance, Po, No, need too short");
    const auto r = wc::collision_block(
        c, d, m2(PN), t, v1(low), v1(dist), d_s_.view(), m2(Jw), relmask_.view(),
        as_const(m2(damper_)), snap_, max_rows, as_const(v1(tilt_under_)), m2(J), v1(lo),
        v1(index), v1(distance), m2(Po), m2(No), v1(need), scratch_);
    return {r.rows, r.cut, r.tilt};
  }

  int64_t tilt(int64_t m, int64_t c, const In2& placements, const In2& Jw, Out2& J, Out1& lo,
               int64_t max_tilt) {
    require(stepped_ && scratched_, "RowKernel.tilt: set_step and set_scratch first");
    require(m >= 0 && c >= 0 && c <= m && max_tilt >= 0 && c <= len(need_),
            "RowKernel.tilt: 0 <= c <= m, max_tilt >= 0");
    const int64_t rows = m + 3 * max_tilt;
    require(J.shape(1) == static_cast<size_t>(nv()) && len(J) >= rows && len(lo) >= rows &&
                len(index_) >= rows && len(Po_) >= m,
            "RowKernel.tilt: J, lo and the scratch need m + 3 max_tilt rows");
    require(placements.shape(1) == 12 && len(placements) > max_geom_,
            "RowKernel.tilt: placements (geometries, 12)");
    require_jacobian(Jw, "RowKernel.tilt: Jw must be (6, nv)");
    const auto need = head(as_const(v1(need_)), c);
    require_indices(need, m, "RowKernel.tilt: a candidate row out of range");
    const auto index = v1(index_);
    for (int64_t q = 0; q < c; ++q)
      require(index[need[q]] >= 0 && index[need[q]] < pairs(),
              "RowKernel.tilt: a pair index out of range");
    tilt_.which = which_.view();
    tilt_.geom = geom_.view();
    tilt_.start = start_.view();
    tilt_.count = count_.view();
    tilt_.infl = infl_.view();
    tilt_.V = V_.view();
    tilt_.V2 = V2_.view();
    const wc::TiltCache cache{cache_B_.data(), v1(cache_reach_), v1(cache_ok_)};
    const auto damper = m2(damper_);
    const wc::In1 beta{damper.p + 2 * damper.s1, damper.rows, damper.s0};
    return wc::tilt_rows(need, m, m2(placements), tilt_, index, v1(distance_), v1(lo), m2(J),
                         as_const(m2(Po_)), as_const(m2(No_)), as_const(v1(theta_)), beta,
                         d_s_.view(), relmask_.view(), m2(Jw), cache, max_tilt);
  }

  void rows(const Index& idx, const In2& P, const In2& N, const In1& d, const In2& Jw, Out2& J,
            Out1& lo) {
    require(stepped_, "RowKernel.rows: set_step first");
    const int64_t m = len(idx);
    require(len(P) >= m && len(N) >= m && P.shape(1) == 3 && N.shape(1) == 3 && len(d) >= m &&
                len(J) >= m && J.shape(1) == static_cast<size_t>(nv()) && len(lo) >= m,
            "RowKernel.rows: P, N (m, 3), d, J (m, nv), lo (m,)");
    require_jacobian(Jw, "RowKernel.rows: Jw must be (6, nv)");
    require_indices(v1(idx), pairs(), "RowKernel.rows: a pair index out of range");
    wc::distance_rows(v1(idx), m2(P), m2(N), v1(d), m2(Jw), relmask_.view(),
                      as_const(m2(damper_)), snap_, m2(J), v1(lo));
  }

 private:
  void require_jacobian(const In2& Jw, const char* what) const {
    require(Jw.shape(0) == 6 && Jw.shape(1) == static_cast<size_t>(nv()), what);
  }

  Dense relmask_;
  Copy1<double> d_s_;
  Copy1<int64_t> which_, geom_, start_, count_;
  Copy1<double> infl_;
  Dense V_;
  Copy1<double> V2_;
  double snap_;
  int64_t max_geom_ = -1;
  wc::TiltTables tilt_{};
  Out2 damper_;
  Out1 theta_, tilt_under_;
  Cache cache_B_;
  Out1 cache_reach_;
  Bools cache_ok_;
  IndexOut index_;
  Out1 distance_;
  Out2 Po_, No_;
  IndexOut need_;
  bool stepped_ = false, scratched_ = false;
  wc::BlockScratch scratch_;
};

}  // namespace

void bind_collision(nb::module_& m) {
  m.def(
      "stable_order",
      [](const In1& keys, int64_t n) {
        require(n >= 0 && n <= len(keys), "stable_order: 0 <= n <= len(keys)");
        std::vector<double> k(static_cast<size_t>(n));
        const auto v = v1(keys);
        for (int64_t i = 0; i < n; ++i) k[static_cast<size_t>(i)] = v[i];
        auto* order = new std::vector<int64_t>(static_cast<size_t>(n));
        wc::stable_order(k.data(), n, order->data());
        nb::capsule owner(order,
                          [](void* p) noexcept { delete static_cast<std::vector<int64_t>*>(p); });
        return nb::ndarray<nb::numpy, int64_t, nb::ndim<1>>(order->data(), {order->size()},
                                                             owner);
      },
      "keys"_a, "n"_a,
      "Indices of keys[:n] in increasing order, ties in index order "
      "(np.argsort(kind='stable')): the order of the collision rows' cut and tilt candidates.");

  nb::class_<MotionBounds>(m, "MotionBounds")
      .def(nb::init<const In2&, Out1, Out1, IndexOut>(), "R"_a, "low"_a.noconvert(),
           "dist"_a.noconvert(), "out"_a.noconvert())
      .def("advance", &MotionBounds::advance, "step"_a, "thr"_a,
           "Lower the bounds by R |step|; the pairs at most thr go to out; returns their count.")
      .def("may_be_under", &MotionBounds::may_be_under, "idx"_a, "step"_a, "limit"_a,
           "The pairs of idx with dist - R |step| <= limit go to out; returns their count.");

  nb::class_<ResultReader>(m, "ResultReader")
      .def(nb::init<In1, In2, In2, Bools, IndexOut, IndexOut, Out1, Out2>(), "D"_a, "N"_a, "P"_a,
           "active"_a.noconvert(), "on"_a.noconvert(), "off"_a.noconvert(),
           "found"_a.noconvert(), "PN"_a.noconvert())
      .def("activate", &ResultReader::activate, "cand"_a,
           "Make active the set cand; the pairs switched on and off go to on and off; returns "
           "their counts.")
      .def("read", &ResultReader::read, "cand"_a, "thr"_a, "huge"_a,
           "Distances of cand into found, witness and normal of those nearer than thr into PN; "
           "returns their count, or -1 when a distance is not valid.");

  nb::class_<RowKernel>(m, "RowKernel")
      .def(nb::init<const In2&, const In1&, double, const Index&, const Index&, const Index&,
                    const Index&, const In1&, const In2&, const In1&, double, double,
                    const In2&>(),
           "relmask"_a, "d_s"_a, "snap"_a, "which"_a, "geom"_a, "start"_a, "count"_a, "infl"_a,
           "V"_a, "V2"_a, "eps_p"_a, "eps_n"_a, "signs"_a)
      .def_prop_ro("pairs", &RowKernel::pairs)
      .def_prop_ro("nv", &RowKernel::nv)
      .def("set_step", &RowKernel::set_step, "damper"_a.noconvert(), "theta"_a.noconvert(),
           "tilt_under"_a.noconvert(), "cache_B"_a.noconvert(), "cache_reach"_a.noconvert(),
           "cache_ok"_a.noconvert(), "Register the per-dt tables and the tilt-reach cache.")
      .def("set_scratch", &RowKernel::set_scratch, "index"_a.noconvert(),
           "distance"_a.noconvert(), "Po"_a.noconvert(), "No"_a.noconvert(),
           "need"_a.noconvert(), "Register the rows' scratch.")
      .def("block", &RowKernel::block, "cand"_a, "D"_a, "PN"_a, "thr"_a, "low"_a.noconvert(),
           "dist"_a.noconvert(), "Jw"_a, "max_rows"_a, "J"_a.noconvert(), "lo"_a.noconvert(),
           "The witness rows of one step into J, lo and the scratch; returns (rows, cut, tilt "
           "candidates).")
      .def("block_into", &RowKernel::block_into, "cand"_a, "D"_a, "PN"_a, "thr"_a,
           "low"_a.noconvert(), "dist"_a.noconvert(), "Jw"_a, "max_rows"_a, "J"_a.noconvert(),
           "lo"_a.noconvert(), "index"_a.noconvert(), "distance"_a.noconvert(),
           "Po"_a.noconvert(), "No"_a.noconvert(), "need"_a.noconvert(),
           "block, into the given outputs instead of the scratch.")
      .def("tilt", &RowKernel::tilt, "m"_a, "c"_a, "placements"_a, "Jw"_a, "J"_a.noconvert(),
           "lo"_a.noconvert(), "max_tilt"_a,
           "The tilt rows of the last block's c candidates after its m rows; returns how many.")
      .def("rows", &RowKernel::rows, "idx"_a, "P"_a, "N"_a, "d"_a, "Jw"_a, "J"_a.noconvert(),
           "lo"_a.noconvert(), "The distance rows of the pairs idx into J and lo.");
}

}  // namespace wbik::bindings
