/* Compiled RK shape functions (Li & Liu 2002, eqs. (28)-(31)): the hot loop of
 * dolfinx_meshfree.rk.evaluation.eval_chunk for values and gradients.
 *
 * Built once by dolfinx_meshfree/rk/compiled.py through cffi and cached on disk (keyed by a hash
 * of this text). Per group of points sharing one candidate list: the particle monomials of
 * degree <= 2n in the group's shifted, scaled basis y = (x_I - c)/s; per point the windows of
 * the candidates inside their support, the moments M = sum_I phi_I P_I P_I^T, the Jacobi-scaled
 * Cholesky factorisation with the pivot-based condition estimate, b = M^{-1} P(x), and
 * M db_j = dP_j - dM_j b, with dM_j b = sum_I dphi_I,j P_I (P_I . b), then
 * Psi_I = phi_I (P_I . b) and dPsi_I = phi_I (P_I . db_j) + dphi_I,j (P_I . b).
 * Per point, the candidates in support are first gathered (branch-free); every sum over them
 * is one pass over their rows P_I with the M (or D x M) partial sums held in registers:
 * independent accumulators, no reduction chain and no strided copy (measured 1.15-1.3x faster
 * than sums vectorised over the particles on structure-of-arrays copies). The numpy code (evaluation.eval_chunk_numpy) is the reference the tests
 * compare against.
 *
 * The constants RK_GAUSS_C, RK_GAUSS_E1 and RK_QUINTIC_SCALE (from kernels.py) and the basis
 * tables of one (d, order) (from basis.py) are prepended by compiled.py, so both
 * implementations use the same values; each (d, order) is its own module (see rk_eval).
 */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define RK_MAXM 20
#define RK_MAXD 3

/* the loops over d, m and n2 have compile-time trip counts: unroll them (by 8: full unrolling
 * of order 3 triples the build time for no measured gain) */
#if defined(__GNUC__) && !defined(__clang__)
#define RK_UNROLL _Pragma("GCC unroll 8")
#define RK_UNROLL_ALL _Pragma("GCC unroll 128")
#else
#define RK_UNROLL
#define RK_UNROLL_ALL
#endif

/* The basis tables of one (d, order) (basis.BasisTables, prepended by compiled.py as static
 * constants RK_S2_<d>_<o>, ...): compile-time data of each instantiation, so the fully unrolled
 * loops over them index registers, not memory (measured: the monomials of a group's particles
 * through run-time indices were 13 % of the 2D quadratic kernel, a chain of stores and loads) */
#define RK_TAB_PARAMS \
  const int32_t *restrict S2, const int32_t *restrict MI, const int NDS, \
      const int32_t *restrict DS, const double *restrict DF
#define RK_TAB_ARGS S2, MI, NDS, DS, DF
#define RK_TAB(D_, O_) \
  RK_S2_##D_##_##O_, RK_MI_##D_##_##O_, RK_NDS_##D_##_##O_, RK_DS_##D_##_##O_, RK_DF_##D_##_##O_

/* 1D window w(z) and w'(z) for 0 <= z < 1 (kernels.window, same operation order). */
static inline void rk_window(const int kernel, const double z, double *w, double *dw)
{
  if (kernel == 0) {
    const double t1 = 1.0 - z;
    const double t2p = 0.5 - z;
    const double t2 = t2p > 0.0 ? t2p : 0.0;
    const double t1s = t1 * t1, t2s = t2 * t2;
    *w = (4.0 / 3.0) * (t1s * t1) - (16.0 / 3.0) * (t2s * t2);
    *dw = 16.0 * t2s - 4.0 * t1s;
  } else if (kernel == 1) {
    const double t1 = 1.0 - z;
    const double t2p = 2.0 / 3.0 - z, t3p = 1.0 / 3.0 - z;
    const double t2 = t2p > 0.0 ? t2p : 0.0, t3 = t3p > 0.0 ? t3p : 0.0;
    double t1q = t1 * t1, t2q = t2 * t2, t3q = t3 * t3;
    t1q *= t1q;
    t2q *= t2q;
    t3q *= t3q;
    *w = RK_QUINTIC_SCALE * (t1q * t1 - 6.0 * (t2q * t2) + 15.0 * (t3q * t3));
    *dw = -5.0 * RK_QUINTIC_SCALE * (t1q - 6.0 * t2q + 15.0 * t3q);
  } else {
    const double u = z * (1.0 / RK_GAUSS_C);
    const double e = exp(-(u * u));
    *w = (e - RK_GAUSS_E1) * (1.0 / (1.0 - RK_GAUSS_E1));
    *dw = (-2.0 / (RK_GAUSS_C * RK_GAUSS_C * (1.0 - RK_GAUSS_E1))) * z * e;
  }
}

/* Window phi(x - x_I) and its x-gradient (kernels._kernel_components); 0 outside the support
 * (where the window and its gradient are exactly 0). */
static inline int rk_phi(const int D, const int kernel, const int shape, const double *dx,
                         const double ia, const int grad, double *w, double *g)
{
  if (shape == 0) {
    double r2 = dx[0] * dx[0];
    RK_UNROLL
    for (int i = 1; i < D; ++i)
      r2 = r2 + dx[i] * dx[i];
    if (r2 * ia * ia > 1.0000001)
      return 0;
    const double r = sqrt(r2);
    const double z = r * ia;
    if (!(z < 1.0))
      return 0;
    double dw;
    rk_window(kernel, z, w, &dw);
    if (grad) { /* a compile-time constant: the values-only build has no division here */
      const double fac = dw * ia / (r > 0.0 ? r : 1.0);
      RK_UNROLL
      for (int i = 0; i < D; ++i)
        g[i] = fac * dx[i];
    }
    return 1;
  }
  double ws[RK_MAXD], dws[RK_MAXD];
  RK_UNROLL
  for (int i = 0; i < D; ++i) {
    const double z = fabs(dx[i]) * ia;
    if (!(z < 1.0))
      return 0;
    double wi, dwi;
    rk_window(kernel, z, &wi, &dwi);
    ws[i] = wi;
    const double sg = dx[i] > 0.0 ? 1.0 : (dx[i] < 0.0 ? -1.0 : 0.0);
    dws[i] = dwi * ia * sg;
  }
  if (D == 1) {
    *w = ws[0];
    g[0] = dws[0];
  } else if (D == 2) {
    *w = ws[0] * ws[1];
    g[0] = dws[0] * ws[1];
    g[1] = ws[0] * dws[1];
  } else {
    const double w01 = ws[0] * ws[1];
    *w = w01 * ws[2];
    g[0] = dws[0] * ws[1] * ws[2];
    g[1] = ws[0] * dws[1] * ws[2];
    g[2] = w01 * dws[2];
  }
  return 1;
}

/* Solve L L^T u = r in place (moments._cho_solve); the diagonal of L holds 1 / L_jj. */
static inline void rk_cho_solve(const int M, const double *L, double *r)
{
  RK_UNROLL
  for (int i = 0; i < M; ++i) {
    double acc = r[i];
    RK_UNROLL
    for (int j = 0; j < i; ++j)
      acc -= r[j] * L[i * M + j];
    r[i] = acc * L[i * M + i];
  }
  RK_UNROLL
  for (int i = M - 1; i >= 0; --i) {
    double acc = r[i];
    RK_UNROLL
    for (int j = i + 1; j < M; ++j)
      acc -= r[j] * L[j * M + i];
    r[i] = acc * L[i * M + i];
  }
}

/* Jacobi-scale and factorise one moment matrix (moments.factor_moments); returns ok. The
 * diagonal of L holds 1 / L_jj (multiplications instead of divisions in the solves). */
static inline int rk_factor(const int M, const double *mom, const int32_t *mom_index,
                            const double cond_max, double *L, double *dsc, double *cond)
{
  double A[RK_MAXM * RK_MAXM];
  int good = 1;
  RK_UNROLL_ALL
  for (int a = 0; a < M; ++a) {
    const double dg = mom[mom_index[a * M + a]];
    const int gd = isfinite(dg) && dg > 0.0;
    good &= gd;
    dsc[a] = 1.0 / sqrt(gd ? dg : 1.0);
  }
  RK_UNROLL_ALL
  for (int a = 0; a < M; ++a)
    RK_UNROLL_ALL
    for (int b = 0; b < M; ++b)
      A[a * M + b] = mom[mom_index[a * M + b]] * dsc[a] * dsc[b];
  double pmin = INFINITY, lam = 0.0;
  RK_UNROLL
  for (int j = 0; j < M; ++j) {
    double p = A[j * M + j];
    RK_UNROLL
    for (int i = 0; i < j; ++i)
      p -= L[j * M + i] * L[j * M + i];
    pmin = p < pmin ? p : pmin;
    const double ilj = 1.0 / sqrt(p > 0.0 ? p : 1.0);
    L[j * M + j] = ilj;
    RK_UNROLL
    for (int r = j + 1; r < M; ++r) {
      double acc = A[r * M + j];
      RK_UNROLL
      for (int i = 0; i < j; ++i)
        acc -= L[r * M + i] * L[j * M + i];
      L[r * M + j] = acc * ilj;
    }
  }
  RK_UNROLL
  for (int a = 0; a < M; ++a) {
    double s = 0.0;
    RK_UNROLL
    for (int b = 0; b < M; ++b)
      s += fabs(A[a * M + b]);
    lam = s > lam ? s : lam;
  }
  *cond = pmin > 0.0 ? lam / pmin : INFINITY;
  return good && pmin > 0.0 && *cond <= cond_max;
}

/* The per-call arguments (shapes in the comments; g groups of q points, k candidates). */
typedef struct {
  int64_t g, q, k;
  const double *x;         /* (g, q, d) evaluation points */
  const int64_t *cand;     /* (g, k) particle indices, -1 padded */
  const double *pts;       /* (N, d) particles */
  const double *radii;     /* (N,) support radii */
  int32_t kernel, shape, deriv;
  double cond_max;
  double *phi;             /* (g, q, k); stacked: (g, q, 1 + d, k) [Psi; dPsi_1; ...] */
  double *dphi;            /* (g, q, k, d) or NULL; ignored when stacked */
  int32_t stacked;         /* 1: values and gradients in the one array phi (deriv only) */
  uint8_t *ok;             /* (g, q) */
  double *cond;            /* (g, q) */
  int64_t *nb;             /* (g, q) particles with phi > 0 */
} rk_args;

/* The set-up of group gi shared by its points (rk_groups, rk_values): the centre of its points,
 * the valid candidates (vidx, returned count nv), the scale 1/s (s the mean support radius),
 * and per valid candidate its coordinates (SoA, stride kp), 1/a_I and the monomials of degree
 * <= 2n of its shifted, scaled position. */
static inline __attribute__((always_inline)) int64_t rk_group_setup(
    const int D, const int N2, const int NS, const int32_t *restrict S2, const rk_args *a,
    const int64_t gi, const size_t kp, double *centre, double *inv_s_out, double *H,
    double *xs, double *iav, int64_t *vidx)
{
  const int64_t q = a->q, k = a->k;
  const double *xg = a->x + gi * q * D;
  const int64_t *cg = a->cand + gi * k;
  RK_UNROLL
  for (int i = 0; i < RK_MAXD; ++i)
    centre[i] = 0.0;
  for (int64_t p = 0; p < q; ++p)
    RK_UNROLL
    for (int i = 0; i < D; ++i)
      centre[i] += xg[p * D + i];
  RK_UNROLL
  for (int i = 0; i < D; ++i)
    centre[i] /= (double)q;
  double ssum = 0.0;
  int64_t nv = 0;
  for (int64_t I = 0; I < k; ++I)
    if (cg[I] >= 0) {
      ssum += a->radii[cg[I]];
      vidx[nv++] = I;
    }
  const double inv_s = 1.0 / (nv > 0 ? ssum / (double)nv : 1.0);
  *inv_s_out = inv_s;
  for (int64_t v = 0; v < nv; ++v) {
    const int64_t c = cg[vidx[v]];
    const double *xp = a->pts + c * D;
    iav[v] = 1.0 / a->radii[c];
    double y[RK_MAXD];
    RK_UNROLL
    for (int i = 0; i < D; ++i) {
      xs[i * kp + v] = xp[i];
      y[i] = (xp[i] - centre[i]) * inv_s;
    }
    double *restrict h = H + v * NS; /* (S2 is compile-time: the loads are register reuses) */
    h[0] = 1.0;
    RK_UNROLL_ALL
    for (int st = 0; st < N2 - 1; ++st)
      h[S2[3 * st]] = h[S2[3 * st + 1]] * y[S2[3 * st + 2]];
    RK_UNROLL_ALL
    for (int c = N2; c < NS; ++c) /* (row padding) */
      h[c] = 0.0;
  }
  return nv;
}

/* ---- RK_L points of a group at a time -------------------------------------------------------
 * rk_groups vectorised across the points instead of over the monomials: every valid candidate
 * is visited for RK_L points at once, its window (and gradient) clamped at z = 1, where the
 * cubic and quintic windows and their derivatives are exactly 0 (no mask needed); the moment
 * sums, the factorisations (rk_factorv), the solves and the sums over the particles run in
 * RK_L lanes, each lane with rk_groups' operations in its order. Cubic and quintic windows only
 * (the Gaussian takes rk_groups).
 * Three things keep it fast (measured on the bench_rk cases, the same results to the bit):
 * a candidate outside the support at all RK_L points is skipped before its square root and
 * window (3D quadratic values 1.7 -> 1.3 us per point); the sums over the candidates run in
 * chunks of at most 8 accumulators, which stay in registers (all N2 at once: 2D quadratic
 * values 0.32 against 0.26 us); and the output is written one point's row at a time. */
/* RK_L lanes of doubles: 4 (AVX2), or 8 where compiled.py defines RK_AVX512 (a CPU with
 * AVX-512F/DQ/VL; measured 1.1-1.2x faster per point than 4 lanes in 3D, the same in 2D) */
#ifdef RK_AVX512
#define RK_L 8
#define RK_TARGET "avx2,avx512f,avx512dq,avx512vl"
#else
#define RK_L 4
#define RK_TARGET "avx2"
#endif

/* (RK_L-lane helpers, always inlined: GCC's -Wpsabi note on wide vectors does not apply) */
typedef double rk_vec __attribute__((vector_size(RK_L * sizeof(double))));
typedef int64_t rk_mask __attribute__((vector_size(RK_L * sizeof(int64_t))));
#define RK_SPLAT(x_) ((rk_vec){0.0} + (x_))
static inline __attribute__((always_inline)) int rk_all(const rk_mask m)
{
  int64_t r = m[0];
  for (int l = 1; l < RK_L; ++l)
    r &= m[l];
  return r != 0;
}

/* max(x, 0) and min(x, 1) lane-wise by masks (no branch, no libm call) */
static inline __attribute__((always_inline)) rk_vec rk_posv(const rk_vec x)
{
  const rk_mask m = x > 0.0;
  return (rk_vec)((rk_mask)x & m);
}

static inline __attribute__((always_inline)) rk_vec rk_min1v(const rk_vec x)
{
  const rk_vec one = RK_SPLAT(1.0);
  const rk_mask m = x < 1.0;
  return (rk_vec)(((rk_mask)x & m) | ((rk_mask)one & ~m));
}

/* the windows of RK_L lanes, z >= 0 (rk_window lane-wise, z clamped at 1) */
static inline __attribute__((always_inline)) rk_vec rk_window_vec(const int kernel, rk_vec z)
{
  z = rk_min1v(z);
  const rk_vec t1 = 1.0 - z;
  if (kernel == 0) {
    const rk_vec t2 = rk_posv(0.5 - z);
    return (4.0 / 3.0) * (t1 * t1 * t1) - (16.0 / 3.0) * (t2 * t2 * t2);
  }
  const rk_vec t2 = rk_posv(2.0 / 3.0 - z), t3 = rk_posv(1.0 / 3.0 - z);
  rk_vec t1q = t1 * t1, t2q = t2 * t2, t3q = t3 * t3;
  t1q *= t1q;
  t2q *= t2q;
  t3q *= t3q;
  return RK_QUINTIC_SCALE * (t1q * t1 - 6.0 * (t2q * t2) + 15.0 * (t3q * t3));
}

/* |x| lane-wise, and the lanes where x is finite (|x| <= DBL_MAX is false for inf and nan) */
static inline __attribute__((always_inline)) rk_vec rk_absv(const rk_vec x)
{
  const rk_mask m = (rk_mask){0} + INT64_MAX;
  return (rk_vec)((rk_mask)x & m);
}

static inline __attribute__((always_inline)) rk_vec rk_rsqrtv(const rk_vec x)
{
  rk_vec r;
  for (int l = 0; l < RK_L; ++l)
    r[l] = sqrt(x[l]);
  return 1.0 / r;
}

static inline __attribute__((always_inline)) rk_vec rk_selectv(const rk_mask m, const rk_vec a,
                                                               const rk_vec b)
{
  return (rk_vec)(((rk_mask)a & m) | ((rk_mask)b & ~m));
}

/* rk_factor for RK_L lanes (the same operations lane-wise); ok: the lanes whose matrix passed */
static inline __attribute__((always_inline)) rk_mask rk_factorv(const int M, const rk_vec *mom,
                                                               const int32_t *mom_index,
                                                               const double cond_max, rk_vec *L,
                                                               rk_vec *dsc, rk_vec *cond)
{
  const rk_vec one = RK_SPLAT(1.0), inf = RK_SPLAT(INFINITY);
  rk_vec A[RK_MAXM * RK_MAXM];
  rk_mask good = (rk_mask){0} - 1;
  RK_UNROLL_ALL
  for (int a = 0; a < M; ++a) {
    const rk_vec dg = mom[mom_index[a * M + a]];
    const rk_mask gd = (dg > 0.0) & (rk_absv(dg) <= DBL_MAX);
    good &= gd;
    dsc[a] = rk_rsqrtv(rk_selectv(gd, dg, one));
  }
  RK_UNROLL_ALL
  for (int a = 0; a < M; ++a)
    RK_UNROLL_ALL
    for (int b = 0; b < M; ++b)
      A[a * M + b] = mom[mom_index[a * M + b]] * dsc[a] * dsc[b];
  rk_vec pmin = inf, lam = (rk_vec){0.0};
  for (int j = 0; j < M; ++j) {
    rk_vec p = A[j * M + j];
    for (int i = 0; i < j; ++i)
      p -= L[j * M + i] * L[j * M + i];
    pmin = rk_selectv(p < pmin, p, pmin);
    const rk_vec ilj = rk_rsqrtv(rk_selectv(p > 0.0, p, one));
    L[j * M + j] = ilj;
    for (int r = j + 1; r < M; ++r) {
      rk_vec acc = A[r * M + j];
      for (int i = 0; i < j; ++i)
        acc -= L[r * M + i] * L[j * M + i];
      L[r * M + j] = acc * ilj;
    }
  }
  for (int a = 0; a < M; ++a) {
    rk_vec sum = (rk_vec){0.0};
    for (int b = 0; b < M; ++b)
      sum += rk_absv(A[a * M + b]);
    lam = rk_selectv(sum > lam, sum, lam);
  }
  const rk_mask pos = pmin > 0.0;
  *cond = rk_selectv(pos, lam / rk_selectv(pos, pmin, one), inf);
  return good & pos & (*cond <= cond_max);
}

static inline __attribute__((always_inline)) void rk_cho_solvev(const int M, const rk_vec *L,
                                                                 rk_vec *r)
{
  for (int i = 0; i < M; ++i) {
    rk_vec acc = r[i];
    for (int j = 0; j < i; ++j)
      acc -= r[j] * L[i * M + j];
    r[i] = acc * L[i * M + i];
  }
  for (int i = M - 1; i >= 0; --i) {
    rk_vec acc = r[i];
    for (int j = i + 1; j < M; ++j)
      acc -= r[j] * L[j * M + i];
    r[i] = acc * L[i * M + i];
  }
}

#if defined(__GNUC__) && !defined(__clang__)
/* GCC 12 reports the whole-vector stores of pxv below as "may be used uninitialized" */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
/* w'(z) of RK_L lanes (rk_window lane-wise), z clamped at 1 where w' is 0 too */
static inline __attribute__((always_inline)) rk_vec rk_dwindow_vec(const int kernel, rk_vec z)
{
  z = rk_min1v(z);
  const rk_vec t1 = 1.0 - z;
  if (kernel == 0) {
    const rk_vec t2 = rk_posv(0.5 - z);
    return 16.0 * (t2 * t2) - 4.0 * (t1 * t1);
  }
  const rk_vec t2 = rk_posv(2.0 / 3.0 - z), t3 = rk_posv(1.0 / 3.0 - z);
  rk_vec t1q = t1 * t1, t2q = t2 * t2, t3q = t3 * t3;
  t1q *= t1q;
  t2q *= t2q;
  t3q *= t3q;
  return -5.0 * RK_QUINTIC_SCALE * (t1q - 6.0 * t2q + 15.0 * t3q);
}

/* One point p of group gi (after rk_group_setup; H's rows of stride NS): rk_groups' body, also
 * the single-point blocks of rk_values (a group of one point, the last point of a group),
 * where a lane block would waste all lanes but one (measured: 1.1-1.35x faster per point). The
 * scratch arrays act, wa, ca hold kp entries, dwa D kp. */
static inline __attribute__((always_inline)) void rk_point(
    const int D, const int M, const int N2, const int NS, const int deriv, RK_TAB_PARAMS,
    const rk_args *a, const int64_t gi, const int64_t p, const double *centre,
    const double inv_s, const int64_t nv, const size_t kp, const double *restrict H,
    const double *restrict xs, const double *restrict iav, const int64_t *restrict vidx,
    int64_t *restrict act, double *restrict wa, double *restrict dwa, double *restrict ca)
{
  const int64_t q = a->q, k = a->k;
  const int stacked = deriv && a->stacked != 0;
  const int tensor = a->shape != 0;
  const double *xg = a->x + gi * q * D;
  const double reach = tensor ? (double)D * 1.0000001 : 1.0000001;
  const int64_t P = gi * q + p;
  const double *xx = xg + p * D;
  /* gradient entry (I, j) at dph[I * si + j * sj] */
  double *ph = a->phi + P * k * (stacked ? 1 + D : 1);
  double *dph = !deriv ? NULL : (stacked ? ph + k : a->dphi + P * k * D);
  const int64_t si = stacked ? 1 : D, sj = stacked ? k : 1;
  memset(ph, 0, sizeof(double) * (size_t)(stacked ? k * (1 + D) : k));
  if (deriv && !stacked)
    memset(dph, 0, sizeof(double) * (size_t)(k * D));
  int64_t na = 0, npos = 0;
  if (a->kernel != 2) {
    /* RK_L candidates at a time (rk_values' window code with the lanes over the candidates;
     * xs and iav are padded by RK_L): those whose support (or its circumscribed ball)
     * contains x are kept, branch-free, with their windows and gradients (measured: a
     * single point 1.3-1.9x faster than with one candidate at a time) */
    rk_vec xv[RK_MAXD];
    for (int i = 0; i < D; ++i)
      xv[i] = RK_SPLAT(xx[i]);
    const rk_vec one = RK_SPLAT(1.0), zero = RK_SPLAT(0.0);
    for (int64_t v0 = 0; v0 < nv; v0 += RK_L) {
      rk_vec dx[RK_MAXD], ia, r2 = zero, wv, gw[RK_MAXD];
      memcpy(&ia, iav + v0, sizeof(ia));
      for (int i = 0; i < D; ++i) {
        rk_vec xc;
        memcpy(&xc, xs + i * kp + v0, sizeof(xc));
        dx[i] = xv[i] - xc;
        r2 += dx[i] * dx[i];
      }
      rk_mask in = r2 * (ia * ia) <= reach;
      for (int l = 0; l < RK_L; ++l)
        in[l] &= v0 + l < nv ? -1 : 0;
      if (!tensor) {
        rk_vec r;
        for (int l = 0; l < RK_L; ++l)
          r[l] = sqrt(r2[l]);
        const rk_vec z = r * ia;
        wv = rk_window_vec(a->kernel, z);
        if (deriv) {
          const rk_vec fac = rk_dwindow_vec(a->kernel, z) * ia / rk_selectv(r > 0.0, r, one);
          for (int i = 0; i < D; ++i)
            gw[i] = fac * dx[i];
        }
      } else {
        rk_vec ws[RK_MAXD], dws[RK_MAXD];
        for (int i = 0; i < D; ++i) {
          const rk_vec z = rk_absv(dx[i]) * ia;
          ws[i] = rk_window_vec(a->kernel, z);
          if (deriv) {
            const rk_vec sg = rk_selectv(dx[i] > 0.0, one, rk_selectv(dx[i] < 0.0, -one, zero));
            dws[i] = rk_dwindow_vec(a->kernel, z) * ia * sg;
          }
        }
        wv = ws[0];
        for (int i = 1; i < D; ++i)
          wv *= ws[i];
        if (deriv)
          for (int j = 0; j < D; ++j) {
            rk_vec g = j == 0 ? dws[0] : ws[0];
            for (int i = 1; i < D; ++i)
              g *= i == j ? dws[i] : ws[i];
            gw[j] = g;
          }
      }
      for (int l = 0; l < RK_L; ++l) { /* compaction: written at na, kept where in */
        act[na] = v0 + l;
        wa[na] = wv[l];
        if (deriv)
          for (int j = 0; j < D; ++j)
            dwa[j * kp + na] = gw[j][l];
        npos += in[l] && wv[l] > 0.0;
        na += in[l] != 0;
      }
    }
  } else {
    /* the Gaussian window: one candidate at a time, those in support first (branch-free) */
    for (int64_t v = 0; v < nv; ++v) {
      double r2 = 0.0;
      RK_UNROLL
      for (int i = 0; i < D; ++i) {
        const double di = xx[i] - xs[i * kp + v];
        r2 += di * di;
      }
      act[na] = v;
      na += r2 * iav[v] * iav[v] <= reach;
    }
    for (int64_t t = 0; t < na; ++t) {
      const int64_t v = act[t];
      double dx[RK_MAXD], w, gw[RK_MAXD];
      RK_UNROLL
      for (int i = 0; i < D; ++i)
        dx[i] = xx[i] - xs[i * kp + v];
      if (!rk_phi(D, a->kernel, a->shape, dx, iav[v], deriv, &w, gw)) {
        w = 0.0;
        RK_UNROLL
        for (int j = 0; j < D; ++j)
          gw[j] = 0.0;
      }
      wa[t] = w;
      npos += w > 0.0;
      if (deriv)
        RK_UNROLL
        for (int j = 0; j < D; ++j)
          dwa[j * kp + t] = gw[j];
    }
  }
  a->nb[P] = npos;
  /* moments (AoS rows of H, vectorised over the monomials) */
  double mom[N2 > 0 ? N2 : 1];
  RK_UNROLL
  for (int c = 0; c < N2; ++c)
    mom[c] = 0.0;
  for (int64_t t = 0; t < na; ++t) {
    const double *h = H + act[t] * NS;
    const double w = wa[t];
    RK_UNROLL
    for (int c = 0; c < N2; ++c)
      mom[c] += w * h[c];
  }
  double L[RK_MAXM * RK_MAXM], dsc[RK_MAXM];
  const int okm = rk_factor(M, mom, MI, a->cond_max, L, dsc, a->cond + P);
  a->ok[P] = 0;
  if (!okm)
    return;
  /* evaluation basis P((x - c)/s), b = M^{-1} P */
  double ye[RK_MAXD], pe[RK_MAXM], b[RK_MAXM];
  RK_UNROLL
  for (int i = 0; i < D; ++i)
    ye[i] = (xx[i] - centre[i]) * inv_s;
  pe[0] = 1.0;
  RK_UNROLL_ALL
  for (int st = 0; st < M - 1; ++st)
    pe[S2[3 * st]] = pe[S2[3 * st + 1]] * ye[S2[3 * st + 2]];
  RK_UNROLL
  for (int i = 0; i < M; ++i)
    b[i] = dsc[i] * pe[i];
  rk_cho_solve(M, L, b);
  int fin = 1;
  RK_UNROLL
  for (int i = 0; i < M; ++i) {
    b[i] *= dsc[i];
    fin &= isfinite(b[i]) != 0;
  }
  /* c_I = P_I . b */
  for (int64_t t = 0; t < na; ++t) {
    const double *h = H + act[t] * NS;
    double c = 0.0;
    RK_UNROLL
    for (int i = 0; i < M; ++i)
      c += h[i] * b[i];
    ca[t] = c;
  }
  double db[RK_MAXD][RK_MAXM];
  if (deriv) {
    /* M db_j = dP_j - dM_j b, dM_j b = sum_I dphi_I,j c_I P_I */
    /* one pass over the rows P_I (AoS), D x M independent accumulators */
    double acc[RK_MAXD][RK_MAXM];
    RK_UNROLL
    for (int j = 0; j < D; ++j)
      RK_UNROLL
      for (int i = 0; i < M; ++i)
        acc[j][i] = 0.0;
    for (int64_t t = 0; t < na; ++t) {
      const double *h = H + act[t] * NS;
      RK_UNROLL
      for (int j = 0; j < D; ++j) {
        const double s = dwa[j * kp + t] * ca[t];
        RK_UNROLL
        for (int i = 0; i < M; ++i)
          acc[j][i] += s * h[i];
      }
    }
    RK_UNROLL
    for (int j = 0; j < D; ++j)
      RK_UNROLL
      for (int i = 0; i < M; ++i)
        db[j][i] = -acc[j][i];
    RK_UNROLL_ALL
    for (int st = 0; st < NDS; ++st)
      db[DS[3 * st]][DS[3 * st + 1]] += DF[st] * inv_s * pe[DS[3 * st + 2]];
    RK_UNROLL
    for (int j = 0; j < D; ++j) {
      RK_UNROLL
      for (int i = 0; i < M; ++i)
        db[j][i] *= dsc[i];
      rk_cho_solve(M, L, db[j]);
      RK_UNROLL
      for (int i = 0; i < M; ++i) {
        db[j][i] *= dsc[i];
        fin &= isfinite(db[j][i]) != 0;
      }
    }
  }
  if (!fin)
    return;
  a->ok[P] = 1;
  /* Psi_I = phi_I c_I, dPsi_I,j = phi_I (P_I . db_j) + dphi_I,j c_I */
  for (int64_t t = 0; t < na; ++t)
    ph[vidx[act[t]]] = wa[t] * ca[t];
  if (deriv)
    for (int64_t t = 0; t < na; ++t) {
      const double *h = H + act[t] * NS;
      double *out = dph + vidx[act[t]] * si;
      RK_UNROLL
      for (int j = 0; j < D; ++j) {
        double hdb = 0.0;
        RK_UNROLL
        for (int i = 0; i < M; ++i)
          hdb += h[i] * db[j][i];
        out[j * sj] = wa[t] * hdb + dwa[j * kp + t] * ca[t];
      }
    }
}

static inline __attribute__((always_inline)) int rk_groups(const int D, const int M,
                                                           const int N2, const int deriv,
                                                           RK_TAB_PARAMS, const rk_args *a)
{
  const int64_t q = a->q, k = a->k;
  const size_t kp = (size_t)k + 1; /* (never a zero-size allocation) */
  double *restrict H = malloc(sizeof(double) * kp * N2);      /* (k, n2) particle monomials */
  /* (d, k) particle coordinates and 1 / a_I, padded by RK_L (rk_point's lanes; zeros) */
  double *restrict xs = calloc(kp * D + RK_L, sizeof(double));
  double *restrict iav = calloc(kp + RK_L, sizeof(double));
  int64_t *restrict vidx = malloc(sizeof(int64_t) * kp);      /* valid candidate -> column of cand */
  int64_t *restrict act = malloc(sizeof(int64_t) * kp);       /* active candidate -> valid index */
  double *restrict wa = malloc(sizeof(double) * kp);          /* (na,) windows */
  double *restrict dwa = malloc(sizeof(double) * kp * D);     /* (d, na) window gradients */
  double *restrict ca = malloc(sizeof(double) * kp);          /* (na,) P_I . b */
  if (!H || !xs || !iav || !vidx || !act || !wa || !dwa || !ca) {
    free(H); free(xs); free(iav); free(vidx); free(act); free(wa); free(dwa);
    free(ca);
    return -1;
  }
  for (int64_t gi = 0; gi < a->g; ++gi) {
    double centre[RK_MAXD], inv_s;
    const int64_t nv = rk_group_setup(D, N2, N2, S2, a, gi, kp, centre, &inv_s, H, xs, iav, vidx);
    for (int64_t p = 0; p < q; ++p)
      rk_point(D, M, N2, N2, deriv, RK_TAB_ARGS, a, gi, p, centre, inv_s, nv, kp, H, xs, iav,
               vidx, act, wa, dwa, ca);
  }
  free(H); free(xs); free(iav); free(vidx); free(act); free(wa); free(dwa);
  free(ca);
  return 0;
}

static inline __attribute__((always_inline)) int rk_values(const int D, const int M,
                                                           const int N2, const int kernel,
                                                           const int deriv, RK_TAB_PARAMS,
                                                           const rk_args *a)
{
  const int64_t q = a->q, k = a->k;
  const int tensor = a->shape != 0;
  const int stacked = deriv && a->stacked != 0;
  const size_t kp = (size_t)k + 1;
  /* the moment sums run over RK_NC chunks of RK_CS monomials (at most 8 accumulators in
   * registers); H's rows are padded to RK_NC * RK_CS */
  const int RK_NC = (N2 + 7) / 8, RK_CS = (N2 + RK_NC - 1) / RK_NC, NS = RK_NC * RK_CS;
  double *restrict H = malloc(sizeof(double) * kp * NS);
  double *restrict xs = calloc(kp * D + RK_L, sizeof(double)); /* (padded: rk_point) */
  double *restrict iav = calloc(kp + RK_L, sizeof(double));
  int64_t *restrict vidx = malloc(sizeof(int64_t) * kp);
  double *restrict wb = malloc(sizeof(double) * kp * RK_L); /* (nlive, RK_L) windows */
  int64_t *restrict live = malloc(sizeof(int64_t) * kp); /* candidates inside at some lane */
  double *restrict dwb = malloc(sizeof(double) * kp * RK_L * (deriv ? D : 1)); /* (nlive, D, L) */
  double *restrict cb = malloc(sizeof(double) * kp * RK_L); /* (nlive, RK_L) P_I . b */
  int64_t *restrict pos = malloc(sizeof(int64_t) * kp); /* candidate column -> live index */
  if (!H || !xs || !iav || !vidx || !wb || !live || !dwb || !cb || !pos) {
    free(H); free(xs); free(iav); free(vidx); free(wb); free(live); free(dwb); free(cb);
    free(pos);
    return -1;
  }
  /* row k of cb and dwb (never a live candidate's: nlive <= k) is 0, the row of the columns
   * outside the support: the output rows are gathers without a branch */
  for (int64_t I = 0; I < k; ++I)
    pos[I] = k;
  for (int l = 0; l < RK_L; ++l) {
    cb[k * RK_L + l] = 0.0;
    for (int j = 0; j < (deriv ? D : 1); ++j)
      dwb[(k * (deriv ? D : 1) + j) * RK_L + l] = 0.0;
  }
  for (int64_t gi = 0; gi < a->g; ++gi) {
    const double *xg = a->x + gi * q * D;
    double centre[RK_MAXD], inv_s;
    const int64_t nv = rk_group_setup(D, N2, NS, S2, a, gi, kp, centre, &inv_s, H, xs, iav, vidx);
    for (int64_t p0 = 0; p0 < q; p0 += RK_L) {
      const int nl = q - p0 < RK_L ? (int)(q - p0) : RK_L;
      if (nl == 1) { /* (the scalar code; its scratch: live, wb, dwb, cb, whose zero rows stay) */
        rk_point(D, M, N2, NS, deriv, RK_TAB_ARGS, a, gi, p0, centre, inv_s, nv, kp, H, xs, iav,
                 vidx, live, wb, dwb, cb);
        continue;
      }
      double px[RK_MAXD][RK_L];
      rk_vec pxv[RK_MAXD] = {{0.0}, {0.0}, {0.0}};
      for (int l = 0; l < RK_L; ++l) { /* the last block repeats its last point */
        const int64_t src = p0 + (l < nl ? l : nl - 1);
        for (int i = 0; i < D; ++i)
          px[i][l] = xg[src * D + i];
      }
      for (int i = 0; i < D; ++i)
        memcpy(pxv + i, px[i], sizeof(pxv[i]));
      rk_vec mom[NS];
      rk_mask npos4 = {0};
      int64_t nlive = 0;
      for (int64_t v = 0; v < nv; ++v) {
        rk_vec wv, gw[RK_MAXD]; /* windows, window gradients (deriv only) */
        const double ia = iav[v];
        if (!tensor) {
          rk_vec r2 = (rk_vec){0.0}, dxv[RK_MAXD];
          for (int i = 0; i < D; ++i) { /* one vector operation per dimension */
            dxv[i] = pxv[i] - xs[i * kp + v];
            r2 += dxv[i] * dxv[i];
          }
          /* outside the support at all 4 points (z >= 1 surely: r2 / a^2 > 1 + 1e-12): the
           * windows are 0 and add nothing; tested before the square root and the window */
          const rk_mask out = r2 * (ia * ia) > 1.0 + 1e-12;
          if (rk_all(out))
            continue;
          rk_vec r;
          for (int l = 0; l < RK_L; ++l)
            r[l] = sqrt(r2[l]);
          const rk_vec z = r * ia;
          wv = rk_window_vec(kernel, z);
          if (deriv) { /* (dw ia / r) dx, with r = 1 at the particle (kernels._kernel_components) */
            const rk_vec one = RK_SPLAT(1.0);
            const rk_vec fac = rk_dwindow_vec(kernel, z) * ia / rk_selectv(r > 0.0, r, one);
            for (int i = 0; i < D; ++i)
              gw[i] = fac * dxv[i];
          }
        } else {
          rk_vec dx[RK_MAXD], z[RK_MAXD], ws[RK_MAXD], dws[RK_MAXD];
          rk_mask out = {0};
          for (int i = 0; i < D; ++i) {
            dx[i] = pxv[i] - xs[i * kp + v];
            z[i] = rk_absv(dx[i]) * ia;
            out |= z[i] >= 1.0;
          }
          if (rk_all(out)) /* (as above: the windows are 0) */
            continue;
          for (int i = 0; i < D; ++i) {
            ws[i] = rk_window_vec(kernel, z[i]);
            if (deriv) {
              const rk_vec zero = (rk_vec){0.0}, one = RK_SPLAT(1.0);
              const rk_vec sg = rk_selectv(dx[i] > 0.0, one, rk_selectv(dx[i] < 0.0, -one, zero));
              dws[i] = rk_dwindow_vec(kernel, z[i]) * ia * sg;
            }
          }
          wv = ws[0];
          for (int i = 1; i < D; ++i)
            wv *= ws[i];
          if (deriv)
            for (int j = 0; j < D; ++j) { /* product rule, in rk_phi's order */
              rk_vec g = j == 0 ? dws[0] : ws[0];
              for (int i = 1; i < D; ++i)
                g *= i == j ? dws[i] : ws[i];
              gw[j] = g;
            }
        }
        memcpy(wb + nlive * RK_L, &wv, sizeof(wv));
        npos4 -= wv > 0.0; /* (true is -1) */
        if (deriv)
          for (int j = 0; j < D; ++j)
            memcpy(dwb + (nlive * D + j) * RK_L, gw + j, sizeof(wv));
        live[nlive++] = v;
      }
      /* the moments sum_t w_t H_t (the same sums in the same order as rk_groups), one chunk
       * of monomials at a time: its accumulators stay in registers (measured: all N2 at once
       * spill) */
      for (int c0 = 0; c0 < NS; c0 += RK_CS) {
        rk_vec acc[RK_CS];
        RK_UNROLL
        for (int c = 0; c < RK_CS; ++c)
          acc[c] = (rk_vec){0.0};
        for (int64_t t = 0; t < nlive; ++t) {
          rk_vec wv4;
          memcpy(&wv4, wb + t * RK_L, sizeof(wv4));
          const double *h = H + live[t] * NS + c0;
          RK_UNROLL
          for (int c = 0; c < RK_CS; ++c)
            acc[c] += wv4 * h[c];
        }
        RK_UNROLL
        for (int c = 0; c < RK_CS; ++c)
          mom[c0 + c] = acc[c];
      }
      /* the factorisations and b = M^{-1} P(x) of the RK_L lanes together */
      rk_vec L4[RK_MAXM * RK_MAXM], dsc4[RK_MAXM], cond4, b4[RK_MAXM];
      const rk_mask okm = rk_factorv(M, mom, MI, a->cond_max, L4, dsc4, &cond4);
      rk_vec pe[RK_MAXM];
      {
        rk_vec ye[RK_MAXD];
        for (int i = 0; i < D; ++i)
          ye[i] = (pxv[i] - centre[i]) * inv_s;
        pe[0] = (rk_vec)RK_SPLAT(1.0);
        RK_UNROLL_ALL
        for (int st = 0; st < M - 1; ++st)
          pe[S2[3 * st]] = pe[S2[3 * st + 1]] * ye[S2[3 * st + 2]];
        for (int i = 0; i < M; ++i)
          b4[i] = dsc4[i] * pe[i];
      }
      rk_cho_solvev(M, L4, b4);
      rk_mask fin = okm;
      for (int i = 0; i < M; ++i) {
        b4[i] *= dsc4[i];
        fin &= rk_absv(b4[i]) <= DBL_MAX;
      }
      /* c_I = P_I . b */
      for (int64_t t = 0; t < nlive; ++t) {
        const double *h = H + live[t] * NS;
        rk_vec c = (rk_vec){0.0};
        RK_UNROLL
        for (int i = 0; i < M; ++i)
          c += h[i] * b4[i];
        for (int l = 0; l < RK_L; ++l)
          cb[t * RK_L + l] = c[l];
      }
      rk_vec db[RK_MAXD][RK_MAXM];
      if (deriv) {
        /* M db_j = dP_j - dM_j b, dM_j b = sum_I dphi_I,j c_I P_I (rk_groups, lane-wise) */
        /* (per j, chunks of at most 8 rows summed in registers, as the moments; the rows of H
         * are long enough for the last chunk's reads) */
        const int MC = (M + 7) / 8, MS = (M + MC - 1) / MC;
        for (int j = 0; j < D; ++j)
          for (int i0 = 0; i0 < M; i0 += MS) {
            rk_vec acc[MS];
            RK_UNROLL
            for (int c = 0; c < MS; ++c)
              acc[c] = (rk_vec){0.0};
            for (int64_t t = 0; t < nlive; ++t) {
              rk_vec c4, g4;
              memcpy(&c4, cb + t * RK_L, sizeof(c4));
              memcpy(&g4, dwb + (t * D + j) * RK_L, sizeof(g4));
              const rk_vec sj = g4 * c4;
              const double *h = H + live[t] * NS + i0;
              RK_UNROLL
              for (int c = 0; c < MS; ++c)
                acc[c] += sj * h[c];
            }
            for (int c = 0; c < MS && i0 + c < M; ++c)
              db[j][i0 + c] = acc[c];
          }
        for (int j = 0; j < D; ++j)
          for (int i = 0; i < M; ++i)
            db[j][i] = -db[j][i];
        RK_UNROLL_ALL
        for (int st = 0; st < NDS; ++st)
          db[DS[3 * st]][DS[3 * st + 1]] += DF[st] * inv_s * pe[DS[3 * st + 2]];
        for (int j = 0; j < D; ++j) {
          for (int i = 0; i < M; ++i)
            db[j][i] *= dsc4[i];
          rk_cho_solvev(M, L4, db[j]);
          for (int i = 0; i < M; ++i) {
            db[j][i] *= dsc4[i];
            fin &= rk_absv(db[j][i]) <= DBL_MAX;
          }
        }
      }
      int valid[RK_L];
      for (int l = 0; l < nl; ++l) {
        const int64_t P = gi * q + p0 + l;
        a->nb[P] = npos4[l];
        a->cond[P] = cond4[l];
        valid[l] = fin[l] != 0;
        a->ok[P] = (uint8_t)valid[l];
      }
      /* Psi_I = phi_I c_I, dPsi_I,j = phi_I (P_I . db_j) + dphi_I,j c_I, lane-wise, in place
       * of c_I (cb) and dphi_I,j (dwb) */
      for (int64_t t = 0; t < nlive; ++t) {
        rk_vec w4, c4;
        memcpy(&w4, wb + t * RK_L, sizeof(w4));
        memcpy(&c4, cb + t * RK_L, sizeof(c4));
        if (deriv) {
          const double *h = H + live[t] * NS;
          rk_vec hdb[RK_MAXD];
          for (int j = 0; j < D; ++j)
            hdb[j] = (rk_vec){0.0};
          RK_UNROLL
          for (int i = 0; i < M; ++i) /* (the D sums side by side: independent chains) */
            for (int j = 0; j < D; ++j)
              hdb[j] += h[i] * db[j][i];
          for (int j = 0; j < D; ++j) {
            rk_vec g4;
            memcpy(&g4, dwb + (t * D + j) * RK_L, sizeof(g4));
            g4 = w4 * hdb[j] + g4 * c4;
            memcpy(dwb + (t * D + j) * RK_L, &g4, sizeof(g4));
          }
        }
        c4 = w4 * c4;
        memcpy(cb + t * RK_L, &c4, sizeof(c4));
      }
      /* then one output row (point) at a time, every column in order: the live candidates'
       * values, 0 elsewhere (measured: faster than zeroing the rows and scattering the live
       * columns, 2D quadratic 7 % of the call in memset) */
      for (int64_t t = 0; t < nlive; ++t)
        pos[vidx[live[t]]] = t;
      for (int l = 0; l < nl; ++l) {
        const int64_t P = gi * q + p0 + l;
        double *ph = a->phi + P * k * (stacked ? 1 + D : 1);
        double *dph = !deriv ? NULL : (stacked ? ph + k : a->dphi + P * k * D);
        if (!valid[l]) {
          memset(ph, 0, sizeof(double) * (size_t)(stacked ? k * (1 + D) : k));
          if (deriv && !stacked)
            memset(dph, 0, sizeof(double) * (size_t)(k * D));
          continue;
        }
        for (int64_t I = 0; I < k; ++I)
          ph[I] = cb[pos[I] * RK_L + l];
        if (deriv && stacked)
          for (int j = 0; j < D; ++j)
            for (int64_t I = 0; I < k; ++I)
              dph[j * k + I] = dwb[(pos[I] * D + j) * RK_L + l];
        else if (deriv)
          for (int64_t I = 0; I < k; ++I)
            for (int j = 0; j < D; ++j)
              dph[I * D + j] = dwb[(pos[I] * D + j) * RK_L + l];
      }
      for (int64_t t = 0; t < nlive; ++t)
        pos[vidx[live[t]]] = k;
    }
  }
  free(H); free(xs); free(iav); free(vidx); free(wb); free(live); free(dwb); free(cb);
  free(pos);
  return 0;
}
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif

#if defined(__GNUC__) && (defined(__x86_64__) || defined(__i386__))
#define RK_X86_DISPATCH 1
/* The lane code where the CPU has its instructions (checked at run time: a cached build stays
 * safe on another CPU); the scalar build elsewhere. The AVX2 build has no FMA (each lane rounds
 * as the scalar code's operations; measured no faster); AVX-512F implies FMA, which GCC
 * contracts (results within rounding, the tests compare to 1e-12). */
static int rk_has_avx2(void)
{
  static int has = -1;
  if (has < 0) {
    __builtin_cpu_init();
    const char *off = getenv("DOLFINX_MESHFREE_NO_AVX2"); /* (tests of the portable path) */
#ifdef RK_AVX512
    const int cpu = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
                    __builtin_cpu_supports("avx512vl");
#else
    const int cpu = __builtin_cpu_supports("avx2");
#endif
    has = cpu && !(off && off[0] && off[0] != '0');
  }
  return has;
}
#endif

/* One instantiation per (d, order) and per values-only / with gradients: m = C(n + d, d),
 * n2 = C(2n + d, d) and the derivative flag are compile-time (the values-only builds skip the
 * window gradients: measured 3-10 % faster per values-only call, the same with gradients). */
/* The lane kernel (rk_values, values-only and with gradients) is built for AVX2 (4 lanes) or
 * AVX-512 (8 lanes) only and chosen at run time where the CPU has it (measured with 4 lanes
 * against the scalar code, 2D quadratic RK, 18 points per cell,
 * values only: 0.27-0.28 against 0.53-0.59 us per point; with gradients per cell 2D linear
 * 0.46 -> 0.27, 3D quadratic 6.4 -> 4.0 us); elsewhere rk_groups runs (rk_values compiled
 * for SSE2 lanes measured 0.59 us). The window is a compile-time constant (cubic 0, quintic 1);
 * the Gaussian takes rk_groups. */
#ifdef RK_X86_DISPATCH
#define RK_VALUES_INST(D_, O_, M_, N2_) \
  __attribute__((target(RK_TARGET))) static int rk_v##D_##o##O_(const rk_args *a) \
  { \
    if (a->deriv) \
      return a->kernel == 0 ? rk_values(D_, M_, N2_, 0, 1, RK_TAB(D_, O_), a) \
                            : rk_values(D_, M_, N2_, 1, 1, RK_TAB(D_, O_), a); \
    return a->kernel == 0 ? rk_values(D_, M_, N2_, 0, 0, RK_TAB(D_, O_), a) \
                          : rk_values(D_, M_, N2_, 1, 0, RK_TAB(D_, O_), a); \
  }
#define RK_VALUES_CALL(D_, O_) \
  if (a->kernel != 2 && rk_has_avx2()) \
    return rk_v##D_##o##O_(a);
#else
#define RK_VALUES_INST(D_, O_, M_, N2_)
#define RK_VALUES_CALL(D_, O_)
#endif
#define RK_INST(D_, O_, M_, N2_) \
  RK_VALUES_INST(D_, O_, M_, N2_) \
  static int rk_d##D_##o##O_(const rk_args *a) \
  { \
    RK_VALUES_CALL(D_, O_) \
    return a->deriv ? rk_groups(D_, M_, N2_, 1, RK_TAB(D_, O_), a) \
                    : rk_groups(D_, M_, N2_, 0, RK_TAB(D_, O_), a); \
  }
/* The module's one instantiation: compiled.py defines RK_D, RK_O, RK_M = C(n + d, d) and
 * RK_N2 = C(2n + d, d) (the extra level expands them before RK_INST pastes its tokens) */
#define RK_INST_OF(D_, O_, M_, N2_) RK_INST(D_, O_, M_, N2_)
RK_INST_OF(RK_D, RK_O, RK_M, RK_N2)
#define RK_FN_OF(D_, O_) rk_d##D_##o##O_
#define RK_FN(D_, O_) RK_FN_OF(D_, O_)

/* The groups whose points spread over more than the smallest support radius of their valid
 * candidates (RKShapeFunctions.evaluate evaluates them point by point: a basis centred at the
 * group's centroid would condition badly): the numpy test of evaluate in one pass. */
void rk_far_groups(int64_t g, int64_t q, int64_t k, int32_t d, const double *x,
                   const int64_t *cand, const double *radii, uint8_t *far)
{
  for (int64_t gi = 0; gi < g; ++gi) {
    const double *xg = x + gi * q * d;
    double c[RK_MAXD] = {0.0, 0.0, 0.0}, s2 = 0.0, rad = INFINITY;
    for (int64_t p = 0; p < q; ++p)
      for (int i = 0; i < d; ++i)
        c[i] += xg[p * d + i];
    for (int i = 0; i < d; ++i)
      c[i] /= (double)q;
    for (int64_t p = 0; p < q; ++p) {
      double r2 = 0.0;
      for (int i = 0; i < d; ++i)
        r2 += (xg[p * d + i] - c[i]) * (xg[p * d + i] - c[i]);
      s2 = r2 > s2 ? r2 : s2;
    }
    for (int64_t I = 0; I < k; ++I) {
      const int64_t ci = cand[gi * k + I];
      if (ci >= 0 && radii[ci] < rad)
        rad = radii[ci];
    }
    far[gi] = (uint8_t)(sqrt(s2) > rad);
  }
}

/* Evaluate g groups; returns 0, -1 (out of memory) or -2 (d, order not this module's).
 * One (d, order) per module, built on its first use: a user of 2D linear and quadratic RK
 * builds those two (measured on a 2-core VM: 5.4 s and 8.3 s, 3D quadratic 18 s) instead of all
 * twelve at once (about 2 minutes). */
int rk_eval(int d, int order, const rk_args *a)
{
  if (d != RK_D || order != RK_O)
    return -2;
  return RK_FN(RK_D, RK_O)(a);
}
