// The collision rows' kernels (see collision_rows.hpp; the maths: docs/collision.md).
#include "collision_rows.hpp"

#include <algorithm>
#include <cmath>

namespace wbik::collision {

void stable_order(const double* keys, int64_t n, int64_t* order) {
  for (int64_t i = 0; i < n; ++i) order[i] = i;
  for (int64_t i = 1; i < n; ++i) {
    const int64_t j = order[i];
    int64_t a = i - 1;
    while (a >= 0 && keys[order[a]] > keys[j]) {
      order[a + 1] = order[a];
      --a;
    }
    order[a + 1] = j;
  }
}

namespace {

// sum_j R[k, j] |step[j]|: how much pair k's distance can have shrunk over step.
double motion(In2 R, int64_t k, In1 step) {
  double s = 0.0;
  for (int64_t j = 0; j < R.cols; ++j) s += R(k, j) * std::abs(step[j]);
  return s;
}

}  // namespace

int64_t advance_bounds(Out1 low, In2 R, In1 step, In1 thr, IdxOut out) {
  int64_t c = 0;
  for (int64_t k = 0; k < R.rows; ++k) {
    low[k] -= motion(R, k, step);
    if (low[k] <= thr[k]) out[c++] = k;
  }
  return c;
}

int64_t may_be_under(Idx idx, In1 dist, In2 R, In1 step, In1 limit, IdxOut out) {
  int64_t c = 0;
  for (int64_t i = 0; i < idx.n; ++i) {
    const int64_t k = idx[i];
    if (dist[k] - motion(R, k, step) <= limit[k]) out[c++] = k;
  }
  return c;
}

std::pair<int64_t, int64_t> activation_changes(Idx cand, Vec1<bool> active, IdxOut on,
                                               IdxOut off, std::vector<char>& want) {
  want.assign(static_cast<size_t>(active.n), 0);
  for (int64_t i = 0; i < cand.n; ++i) want[static_cast<size_t>(cand[i])] = 1;
  int64_t a = 0, b = 0;
  for (int64_t k = 0; k < active.n; ++k) {
    const bool w = want[static_cast<size_t>(k)] != 0;
    if (w && !active[k]) {
      on[a++] = k;
    } else if (active[k] && !w) {
      off[b++] = k;
    }
    active[k] = w;
  }
  return {a, b};
}

int64_t read_results(Idx cand, In1 Dv, In2 Nv, In2 Pv, In1 thr, double huge, Out1 D, Out2 PN) {
  int64_t h = 0;
  for (int64_t i = 0; i < cand.n; ++i) {
    const int64_t k = cand[i];
    const double x = Dv[k];
    if (!(-huge < x && x < huge)) return -1;
    D[i] = x;
    if (x < thr[k]) {
      for (int64_t a = 0; a < 3; ++a) {
        PN(2 * h, a) = Pv(k, a);
        PN(2 * h + 1, a) = Nv(k, a);
      }
      ++h;
    }
  }
  return h;
}

void distance_rows(Idx idx, In2 P, In2 N, In1 d, In2 Jw, In2 relmask, In2 damper, double snap,
                   Out2 J, Out1 lo) {
  const int64_t nv = Jw.cols;
  for (int64_t r = 0; r < idx.n; ++r) {
    const int64_t k = idx[r];
    const double n0 = N(r, 0), n1 = N(r, 1), n2 = N(r, 2);
    const double p0 = P(r, 0), p1 = P(r, 1), p2 = P(r, 2);
    const double c0 = p1 * n2 - p2 * n1;
    const double c1 = p2 * n0 - p0 * n2;
    const double c2 = p0 * n1 - p1 * n0;
    for (int64_t j = 0; j < nv; ++j) {
      const double w = relmask(k, j);
      if (w != 0.0) {
        J(r, j) = -w * (n0 * Jw(0, j) + n1 * Jw(1, j) + n2 * Jw(2, j) + c0 * Jw(3, j) +
                        c1 * Jw(4, j) + c2 * Jw(5, j));
      } else {
        J(r, j) = 0.0;
      }
    }
    const double dk = d[r];
    const double gap = dk - damper(k, 0);
    const double beta = damper(k, 2);
    double low = (beta - 1.0) * std::max(dk - damper(k, 1), 0.0) - beta * gap;
    if (-snap < gap && gap < 0.0) low = 0.0;  // at d_s up to round-off: hold, do not push
    lo[r] = low;
  }
}

BlockCounts collision_block(Idx cand, In1 D, In2 PN, In1 thr, Out1 low, Out1 dist, In1 d_s,
                            In2 Jw, In2 relmask, In2 damper, double snap, int64_t max_rows,
                            In1 tilt_under, Out2 J, Out1 lo, IdxOut idx, Out1 d, Out2 Po,
                            Out2 No, IdxOut need, BlockScratch& scratch) {
  auto& hits = scratch.hits;
  auto& order = scratch.order;
  auto& gap = scratch.gap;
  hits.resize(static_cast<size_t>(cand.n));
  int64_t h = 0;
  for (int64_t i = 0; i < cand.n; ++i) {
    const int64_t k = cand[i];
    const double x = D[i];
    low[k] = x;
    dist[k] = x;
    if (x < thr[k]) hits[static_cast<size_t>(h++)] = k;
  }
  const int64_t m = std::min(h, max_rows);
  order.resize(static_cast<size_t>(h));
  if (h > max_rows) {
    gap.resize(static_cast<size_t>(h));
    for (int64_t i = 0; i < h; ++i) {
      const int64_t k = hits[static_cast<size_t>(i)];
      gap[static_cast<size_t>(i)] = dist[k] - d_s[k];
    }
    stable_order(gap.data(), h, order.data());
  } else {
    for (int64_t i = 0; i < h; ++i) order[static_cast<size_t>(i)] = i;
  }
  for (int64_t r = 0; r < m; ++r) {
    const int64_t i = order[static_cast<size_t>(r)];
    const int64_t k = hits[static_cast<size_t>(i)];
    idx[r] = k;
    d[r] = dist[k];
    for (int64_t a = 0; a < 3; ++a) {
      Po(r, a) = PN(2 * i, a);
      No(r, a) = PN(2 * i + 1, a);
    }
  }
  distance_rows(Idx{idx.p, m, idx.s}, In2{Po.p, m, 3, Po.s0, Po.s1},
                In2{No.p, m, 3, No.s0, No.s1}, In1{d.p, m, d.s}, Jw, relmask, damper, snap, J,
                lo);
  int64_t c = 0;
  gap.resize(static_cast<size_t>(m));
  for (int64_t r = 0; r < m; ++r) {
    const int64_t k = idx[r];
    if (d[r] < tilt_under[k]) {
      need[c] = r;
      gap[static_cast<size_t>(c)] = d[r] - d_s[k];
      ++c;
    }
  }
  if (c > 1) {
    auto& sorted = scratch.need_order;
    sorted.resize(static_cast<size_t>(c));
    stable_order(gap.data(), c, sorted.data());
    std::vector<int64_t>& rows = order;  // free again: the candidates' rows, reordered
    rows.resize(static_cast<size_t>(c));
    for (int64_t i = 0; i < c; ++i) rows[static_cast<size_t>(i)] = need[sorted[static_cast<size_t>(i)]];
    for (int64_t i = 0; i < c; ++i) need[i] = rows[static_cast<size_t>(i)];
  }
  return {m, h - m, c};
}

double tilt_reach(const double B[3][2], In2 V, In1 V2, int64_t a0, int64_t cnt, double infl,
                  double slope, double eps_p) {
  const double nl_pl = B[0][0] * B[0][1] + B[1][0] * B[1][1] + B[2][0] * B[2][1];
  const double pl_pl = B[0][1] * B[0][1] + B[1][1] * B[1][1] + B[2][1] * B[2][1];
  double best = -1.0;
  for (int64_t i = a0; i < a0 + cnt; ++i) {
    const double xn = V(i, 0) * B[0][0] + V(i, 1) * B[1][0] + V(i, 2) * B[2][0];
    const double xp = V(i, 0) * B[0][1] + V(i, 1) * B[1][1] + V(i, 2) * B[2][1];
    const double depth = (nl_pl - infl) - xn;
    const double dist2 = std::max(V2[i] - 2.0 * xp + pl_pl, 0.0);
    if (depth <= slope * std::sqrt(dist2) + (slope + 1.0) * eps_p + 1e-9 && dist2 > best) {
      best = dist2;
    }
  }
  return best >= 0.0 ? std::sqrt(best) : 0.0;
}

int64_t tilt_rows(Idx need, int64_t m, In2 placements, const TiltTables& tilt, IdxOut idx,
                  Out1 d, Out1 lo, Out2 J, In2 P, In2 N, In1 theta, In1 beta, In1 d_s,
                  In2 relmask, In2 Jw, const TiltCache& cache, int64_t max_tilt) {
  const int64_t nv = J.cols;
  const double eps_p = tilt.eps_p, eps_n = tilt.eps_n;
  int64_t t = 0;
  double B[3][2];
  double n[3], p[3];
  for (int64_t q = 0; q < need.n; ++q) {
    if (t >= 3 * max_tilt) break;
    const int64_t r = need[q];
    const int64_t k = idx[r];
    const bool first = tilt.which[k] == 1;
    const double s = first ? 1.0 : -1.0;
    const double shift = first ? 0.0 : d[r];  // the second witness is p + d n
    const int64_t g = tilt.geom[k];
    auto T = [&](int64_t i) { return placements(g, i); };  // R[i, j] = T[3 j + i], t = T[9:12]
    for (int i = 0; i < 3; ++i) {
      n[i] = s * N(r, i);
      p[i] = P(r, i) + shift * N(r, i) - T(9 + i);
    }
    // Normal (towards the other body) and witness in the tracked geometry's frame.
    for (int i = 0; i < 3; ++i) {
      B[i][0] = T(3 * i) * n[0] + T(3 * i + 1) * n[1] + T(3 * i + 2) * n[2];
      B[i][1] = T(3 * i) * p[0] + T(3 * i + 1) * p[1] + T(3 * i + 2) * p[2];
    }
    double* cached = cache.B + 6 * k;  // cached[2 i + c] = B[i][c]
    double dp = 0.0;
    bool hit = cache.ok[k];
    if (hit) {
      double dn = 0.0;
      for (int i = 0; i < 3; ++i) {
        dn += (B[i][0] - cached[2 * i]) * (B[i][0] - cached[2 * i]);
        dp += (B[i][1] - cached[2 * i + 1]) * (B[i][1] - cached[2 * i + 1]);
      }
      if (dn > eps_n * eps_n || dp > eps_p * eps_p) hit = false;
    }
    if (!hit) {
      cache.reach[k] = tilt_reach(B, tilt.V, tilt.V2, tilt.start[k], tilt.count[k], tilt.infl[k],
                                  theta[k] + eps_n, eps_p);
      for (int i = 0; i < 3; ++i) {
        cached[2 * i] = B[i][0];
        cached[2 * i + 1] = B[i][1];
      }
      cache.ok[k] = true;
      dp = 0.0;
    }
    const double rho = cache.reach[k] + std::sqrt(dp);  // the witness moved by sqrt(dp)
    if (rho < 1e-6) continue;
    // A thin margin only: the worst tilt error rho theta must exceed what the step leaves,
    // (1 - beta)(d - d_s), for the single witness row not to be enough.
    if ((1.0 - beta[k]) * (d[r] - d_s[k]) >= rho * theta[k]) continue;
    // Orthonormal t1, t2 spanning the plane normal to n (Duff et al. 2017).
    const double nx = n[0], ny = n[1], nz = n[2];
    const double sg = nz >= 0.0 ? 1.0 : -1.0;
    const double c = -1.0 / (sg + nz);
    const double e = nx * ny * c;
    const double t1[3] = {rho * (1.0 + sg * nx * nx * c), rho * sg * e, -rho * sg * nx};
    const double t2[3] = {rho * e, rho * (sg + ny * ny * c), -rho * ny};
    const int64_t row = m + t;
    for (int64_t j = 0; j < nv; ++j) {
      const double w = relmask(k, j);
      const double a = (t1[0] * Jw(3, j) + t1[1] * Jw(4, j) + t1[2] * Jw(5, j)) * w;
      const double b = (t2[0] * Jw(3, j) + t2[1] * Jw(4, j) + t2[2] * Jw(5, j)) * w;
      const double jr = J(r, j);
      J(r, j) = jr - a - b;
      for (int u = 0; u < 3; ++u) J(row + u, j) = tilt.signs[u][0] * a + tilt.signs[u][1] * b + jr;
    }
    for (int u = 0; u < 3; ++u) {
      lo[row + u] = lo[r];
      idx[row + u] = k;
      d[row + u] = d[r];
    }
    t += 3;
  }
  return t;
}

}  // namespace wbik::collision
