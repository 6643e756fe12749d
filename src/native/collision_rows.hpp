// The collision rows' kernels (wbik.collision's hot paths), on strided views of arrays the
// caller owns: the motion broad phase, the queries' active pairs and their results read in
// place, the velocity-damper rows with the cut to max_rows, and the tilt rows. The maths is in
// docs/collision.md. Pure functions: no allocation but the scratch they are given, no bounds
// checks (bind_collision.cpp checks shapes and indices before calling them).
#pragma once

#include <cstdint>
#include <utility>
#include <vector>

namespace wbik::collision {

// A strided vector (stride in elements).
template <typename T>
struct Vec1 {
  T* p = nullptr;
  int64_t n = 0;
  int64_t s = 1;
  T& operator[](int64_t i) const { return p[i * s]; }
};

// A strided matrix (strides in elements): Pinocchio's column-major Jacobians and the views of
// coal's results alike.
template <typename T>
struct Mat2 {
  T* p = nullptr;
  int64_t rows = 0;
  int64_t cols = 0;
  int64_t s0 = 0;
  int64_t s1 = 1;
  T& operator()(int64_t i, int64_t j) const { return p[i * s0 + j * s1]; }
};

using In1 = Vec1<const double>;
using Out1 = Vec1<double>;
using In2 = Mat2<const double>;
using Out2 = Mat2<double>;
using Idx = Vec1<const int64_t>;
using IdxOut = Vec1<int64_t>;

// Indices of keys[0..n) in increasing order, ties in index order: np.argsort(kind="stable").
// An insertion sort (the few dozen rows of a step).
void stable_order(const double* keys, int64_t n, int64_t* order);

// Lower each pair's distance bound low[k] by the motion bound sum_j R[k, j] |step[j]|; write
// the pairs whose bound is at most thr[k] (they need a query) into out; return their count.
int64_t advance_bounds(Out1 low, In2 R, In1 step, In1 thr, IdxOut out);

// Write into out the pairs of idx whose distance may have dropped to limit after step
// (dist[k] - R[k] |step| <= limit[k]); return their count.
int64_t may_be_under(Idx idx, In1 dist, In2 R, In1 step, In1 limit, IdxOut out);

// Make active (per pair) the set cand; write the pairs switched on and off into on and off;
// return their counts. want: scratch of one entry per pair.
std::pair<int64_t, int64_t> activation_changes(Idx cand, Vec1<bool> active, IdxOut on,
                                               IdxOut off, std::vector<char>& want);

// Distances of the pairs cand into D (from Dv, the view of coal's results) and, for those
// nearer than thr, the first witness point (Pv) and the normal (Nv) into PN (two rows a pair).
// Returns the number of those pairs, or -1 when a distance is not valid (|x| >= huge or nan:
// coal's EPA gave up; the caller asks again pair by pair).
int64_t read_results(Idx cand, In1 Dv, In2 Nv, In2 Pv, In1 thr, double huge, Out1 D, Out2 PN);

// Velocity-damper rows of the pairs idx into J[0..m) and lo[0..m). Row of pair k:
// n . v_2(p) - n . v_1(p), n . v(p) = n . J_lin + (p x n) . J_ang over the columns that move
// only one of the bodies (-relmask[k] signed: +1 second, -1 first); one witness point p serves
// both bodies. Bound lo = -beta (d - d_s) - (1 - beta) max(d - d_i, 0), 0 for a pair at d_s to
// snap. P, N (m x 3): first witness points and normals; d: distances; Jw: Pinocchio's WORLD
// joint Jacobians (6 x nv); damper[k] = (d_s, d_i, beta).
void distance_rows(Idx idx, In2 P, In2 N, In1 d, In2 Jw, In2 relmask, In2 damper, double snap,
                   Out2 J, Out1 lo);

struct BlockCounts {
  int64_t rows;  // pairs given a row
  int64_t cut;   // pairs nearer than their threshold left out by max_rows
  int64_t tilt;  // tilt candidates written into need
};

// Scratch of collision_block (grown as needed, reused between calls).
struct BlockScratch {
  std::vector<int64_t> hits, order, need_order;
  std::vector<double> gap;
};

// The rows of one step from the queried pairs cand (distances D; PN[2i], PN[2i + 1]: the first
// witness point and the normal of the i-th pair nearer than its threshold thr, in cand order).
// Stores the distances in low and dist; keeps at most max_rows pairs, the nearest by d - d_s;
// writes their rows into J/lo and their pair, distance, witness and normal into idx, d, Po, No;
// writes the rows that are tilt candidates (d < tilt_under) into need, nearest first.
BlockCounts collision_block(Idx cand, In1 D, In2 PN, In1 thr, Out1 low, Out1 dist, In1 d_s,
                            In2 Jw, In2 relmask, In2 damper, double snap, int64_t max_rows,
                            In1 tilt_under, Out2 J, Out1 lo, IdxOut idx, Out1 d, Out2 Po,
                            Out2 No, IdxOut need, BlockScratch& scratch);

// A pair's tracked side for the tilt rows (wbik.collision.tilt.tilt_tables): per pair the side
// (+1 first, -1 second, 0 none), its geometry index, the inflation and the segment
// start[k]..start[k] + count[k] of its vertices in V (v x 3; V2 their squared norms).
struct TiltTables {
  Vec1<const int64_t> which, geom, start, count;
  In1 infl;
  In2 V;
  In1 V2;
  double eps_p, eps_n;  // the reach cache's tolerances (TILT_EPS_P, TILT_EPS_N)
  double signs[3][2];   // sign pairs of the three appended rows (TILT_SIGNS)
};

// The tilt-reach cache of the pairs (per pair: B (3 x 2, row-major: normal, witness in the
// tracked geometry's frame), the reach, whether it is valid).
struct TiltCache {
  double* B;  // pairs x 3 x 2, C order
  Out1 reach;
  Vec1<bool> ok;
};

// Largest distance [m] to the witness of the tracked vertices V[a0..a0 + cnt) that one step's
// rotation could bring level (B = [n_l, p_l]: normal towards the other body and witness, in the
// tracked geometry's frame; slope = theta + eps_n); see docs/collision.md, "Tilt rows".
double tilt_reach(const double B[3][2], In2 V, In1 V2, int64_t a0, int64_t cnt, double infl,
                  double slope, double eps_p);

// The tilt rows of the candidate rows need (nearest first), appended after the m witness rows.
// The pose of pair k's tracked geometry is row geom[k] of placements: its rotation,
// column-major, then its translation (GeometryData.oMg's layout). Each tilted row of J is
// replaced by one of its four, the three others go to rows m + t... of J, lo, idx, d (same
// bound, pair and distance); the cache is updated. Returns how many rows were added, at most
// 3 max_tilt. theta, beta: per pair (the most relative rotation in one step, the damper rate).
int64_t tilt_rows(Idx need, int64_t m, In2 placements, const TiltTables& tilt, IdxOut idx,
                  Out1 d, Out1 lo, Out2 J, In2 P, In2 N, In1 theta, In1 beta, In1 d_s,
                  In2 relmask, In2 Jw, const TiltCache& cache, int64_t max_tilt);

}  // namespace wbik::collision
