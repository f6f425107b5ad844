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
 * The numpy code (evaluation._eval_chunk_numpy) is the reference the tests compare against.
 *
 * The constants RK_GAUSS_C, RK_GAUSS_E1 and RK_QUINTIC_SCALE are prepended by compiled.py from
 * kernels.py, so both implementations use the same values.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define RK_MAXM 20
#define RK_MAXD 3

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
                         const double ia, double *w, double *g)
{
  if (shape == 0) {
    double r2 = dx[0] * dx[0];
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
    const double fac = dw * ia / (r > 0.0 ? r : 1.0);
    for (int i = 0; i < D; ++i)
      g[i] = fac * dx[i];
    return 1;
  }
  double ws[RK_MAXD], dws[RK_MAXD];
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

/* Solve L L^T u = r in place (moments._cho_solve). */
static inline void rk_cho_solve(const int M, const double *L, double *r)
{
  for (int i = 0; i < M; ++i) {
    double acc = r[i];
    for (int j = 0; j < i; ++j)
      acc -= r[j] * L[i * M + j];
    r[i] = acc / L[i * M + i];
  }
  for (int i = M - 1; i >= 0; --i) {
    double acc = r[i];
    for (int j = i + 1; j < M; ++j)
      acc -= r[j] * L[j * M + i];
    r[i] = acc / L[i * M + i];
  }
}

/* Jacobi-scale and factorise one moment matrix (moments.factor_moments); returns ok. */
static inline int rk_factor(const int M, const double *mom, const int *mom_index,
                            const double cond_max, double *L, double *dsc, double *cond)
{
  double A[RK_MAXM * RK_MAXM];
  int good = 1;
  for (int a = 0; a < M; ++a) {
    const double dg = mom[mom_index[a * M + a]];
    const int gd = isfinite(dg) && dg > 0.0;
    good &= gd;
    dsc[a] = 1.0 / sqrt(gd ? dg : 1.0);
  }
  for (int a = 0; a < M; ++a)
    for (int b = 0; b < M; ++b)
      A[a * M + b] = mom[mom_index[a * M + b]] * dsc[a] * dsc[b];
  double pmin = INFINITY, lam = 0.0;
  for (int j = 0; j < M; ++j) {
    double p = A[j * M + j];
    for (int i = 0; i < j; ++i)
      p -= L[j * M + i] * L[j * M + i];
    pmin = p < pmin ? p : pmin;
    const double ljj = sqrt(p > 0.0 ? p : 1.0);
    L[j * M + j] = ljj;
    for (int r = j + 1; r < M; ++r) {
      double acc = A[r * M + j];
      for (int i = 0; i < j; ++i)
        acc -= L[r * M + i] * L[j * M + i];
      L[r * M + j] = acc / ljj;
    }
  }
  for (int a = 0; a < M; ++a) {
    double s = 0.0;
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
  const int32_t *steps2;   /* (n2 - 1, 3): exp2[c] = exp2[parent] + e_j */
  const int32_t *mom_index; /* (m, m) */
  int32_t nds;             /* number of derivative steps */
  const int32_t *ds;       /* (nds, 3): direction j, basis row a, lower row */
  const double *ds_fac;    /* (nds,) */
  int32_t kernel, shape, deriv;
  double cond_max;
  double *phi;             /* (g, q, k) */
  double *dphi;            /* (g, q, k, d) or NULL */
  uint8_t *ok;             /* (g, q) */
  double *cond;            /* (g, q) */
  int64_t *nb;             /* (g, q) particles with phi > 0 */
} rk_args;

static inline __attribute__((always_inline)) int rk_groups(const int D, const int M,
                                                           const int N2, const rk_args *a)
{
  const int64_t q = a->q, k = a->k;
  const int deriv = a->deriv != 0;
  double *H = malloc(sizeof(double) * (size_t)(k * N2 + 1));
  int64_t *act = malloc(sizeof(int64_t) * (size_t)(k + 1));
  double *wv = malloc(sizeof(double) * (size_t)(k + 1));
  double *dwv = malloc(sizeof(double) * (size_t)(k * D + 1));
  double *cv = malloc(sizeof(double) * (size_t)(k + 1));
  if (!H || !act || !wv || !dwv || !cv) {
    free(H); free(act); free(wv); free(dwv); free(cv);
    return -1;
  }
  for (int64_t gi = 0; gi < a->g; ++gi) {
    const double *xg = a->x + gi * q * D;
    const int64_t *cg = a->cand + gi * k;
    double centre[RK_MAXD] = {0.0, 0.0, 0.0};
    for (int64_t p = 0; p < q; ++p)
      for (int i = 0; i < D; ++i)
        centre[i] += xg[p * D + i];
    for (int i = 0; i < D; ++i)
      centre[i] /= (double)q;
    double ssum = 0.0;
    int64_t cnt = 0;
    for (int64_t I = 0; I < k; ++I)
      if (cg[I] >= 0) {
        ssum += a->radii[cg[I]];
        ++cnt;
      }
    const double inv_s = 1.0 / (cnt > 0 ? ssum / (double)cnt : 1.0);
    /* particle monomials of degree <= 2n, (k, n2) */
    for (int64_t I = 0; I < k; ++I) {
      if (cg[I] < 0)
        continue;
      double *h = H + I * N2;
      const double *xp = a->pts + cg[I] * D;
      double y[RK_MAXD];
      for (int i = 0; i < D; ++i)
        y[i] = (xp[i] - centre[i]) * inv_s;
      h[0] = 1.0;
      for (int s = 0; s < N2 - 1; ++s)
        h[a->steps2[3 * s]] = h[a->steps2[3 * s + 1]] * y[a->steps2[3 * s + 2]];
    }
    for (int64_t p = 0; p < q; ++p) {
      const int64_t P = gi * q + p;
      const double *xx = xg + p * D;
      double *ph = a->phi + P * k;
      double *dph = deriv ? a->dphi + P * k * D : NULL;
      memset(ph, 0, sizeof(double) * (size_t)k);
      if (deriv)
        memset(dph, 0, sizeof(double) * (size_t)(k * D));
      int64_t na = 0, npos = 0;
      for (int64_t I = 0; I < k; ++I) {
        const int64_t c = cg[I];
        if (c < 0)
          continue;
        const double *xp = a->pts + c * D;
        const double ia = 1.0 / a->radii[c];
        double dx[RK_MAXD], w, gw[RK_MAXD];
        for (int i = 0; i < D; ++i)
          dx[i] = xx[i] - xp[i];
        if (!rk_phi(D, a->kernel, a->shape, dx, ia, &w, gw))
          continue;
        act[na] = I;
        wv[na] = w;
        for (int j = 0; j < D; ++j)
          dwv[na * D + j] = gw[j];
        npos += w > 0.0;
        ++na;
      }
      a->nb[P] = npos;
      double mom[N2 > 0 ? N2 : 1];
      for (int c = 0; c < N2; ++c)
        mom[c] = 0.0;
      for (int64_t t = 0; t < na; ++t) {
        const double *h = H + act[t] * N2;
        const double w = wv[t];
        for (int c = 0; c < N2; ++c)
          mom[c] += w * h[c];
      }
      double L[RK_MAXM * RK_MAXM], dsc[RK_MAXM];
      const int okm = rk_factor(M, mom, a->mom_index, a->cond_max, L, dsc, a->cond + P);
      a->ok[P] = 0;
      if (!okm)
        continue;
      /* evaluation basis P((x - c)/s) */
      double ye[RK_MAXD], pe[RK_MAXM], b[RK_MAXM];
      for (int i = 0; i < D; ++i)
        ye[i] = (xx[i] - centre[i]) * inv_s;
      pe[0] = 1.0;
      for (int s = 0; s < M - 1; ++s)
        pe[a->steps2[3 * s]] = pe[a->steps2[3 * s + 1]] * ye[a->steps2[3 * s + 2]];
      for (int i = 0; i < M; ++i)
        b[i] = dsc[i] * pe[i];
      rk_cho_solve(M, L, b);
      int fin = 1;
      for (int i = 0; i < M; ++i) {
        b[i] *= dsc[i];
        fin &= isfinite(b[i]) != 0;
      }
      double db[RK_MAXD][RK_MAXM];
      for (int64_t t = 0; t < na; ++t) {
        const double *h = H + act[t] * N2;
        double s = 0.0;
        for (int i = 0; i < M; ++i)
          s += h[i] * b[i];
        cv[t] = s;
      }
      if (deriv) {
        /* M db_j = dP_j - dM_j b, dM_j b = sum_I dphi_I,j (P_I . b) P_I */
        double acc[RK_MAXD][RK_MAXM];
        for (int j = 0; j < D; ++j)
          for (int i = 0; i < M; ++i)
            acc[j][i] = 0.0;
        for (int64_t t = 0; t < na; ++t) {
          const double *h = H + act[t] * N2;
          for (int j = 0; j < D; ++j) {
            const double f = dwv[t * D + j] * cv[t];
            for (int i = 0; i < M; ++i)
              acc[j][i] += f * h[i];
          }
        }
        for (int j = 0; j < D; ++j)
          for (int i = 0; i < M; ++i)
            db[j][i] = -acc[j][i];
        for (int s = 0; s < a->nds; ++s)
          db[a->ds[3 * s]][a->ds[3 * s + 1]] += a->ds_fac[s] * inv_s * pe[a->ds[3 * s + 2]];
        for (int j = 0; j < D; ++j) {
          for (int i = 0; i < M; ++i)
            db[j][i] *= dsc[i];
          rk_cho_solve(M, L, db[j]);
          for (int i = 0; i < M; ++i) {
            db[j][i] *= dsc[i];
            fin &= isfinite(db[j][i]) != 0;
          }
        }
      }
      if (!fin)
        continue;
      a->ok[P] = 1;
      for (int64_t t = 0; t < na; ++t) {
        const int64_t I = act[t];
        ph[I] = wv[t] * cv[t];
        if (deriv) {
          const double *h = H + I * N2;
          for (int j = 0; j < D; ++j) {
            double s = 0.0;
            for (int i = 0; i < M; ++i)
              s += h[i] * db[j][i];
            dph[I * D + j] = wv[t] * s + dwv[t * D + j] * cv[t];
          }
        }
      }
    }
  }
  free(H); free(act); free(wv); free(dwv); free(cv);
  return 0;
}

/* One instantiation per (d, order): m = C(n + d, d), n2 = C(2n + d, d) are compile-time. */
#define RK_INST(D_, O_, M_, N2_) \
  static int rk_d##D_##o##O_(const rk_args *a) { return rk_groups(D_, M_, N2_, a); }
RK_INST(1, 0, 1, 1)
RK_INST(1, 1, 2, 3)
RK_INST(1, 2, 3, 5)
RK_INST(1, 3, 4, 7)
RK_INST(2, 0, 1, 1)
RK_INST(2, 1, 3, 6)
RK_INST(2, 2, 6, 15)
RK_INST(2, 3, 10, 28)
RK_INST(3, 0, 1, 1)
RK_INST(3, 1, 4, 10)
RK_INST(3, 2, 10, 35)
RK_INST(3, 3, 20, 84)

/* Evaluate g groups; returns 0, -1 (out of memory) or -2 (unsupported d, order). */
int rk_eval(int d, int order, const rk_args *a)
{
  static int (*const table[3][4])(const rk_args *) = {
      {rk_d1o0, rk_d1o1, rk_d1o2, rk_d1o3},
      {rk_d2o0, rk_d2o1, rk_d2o2, rk_d2o3},
      {rk_d3o0, rk_d3o1, rk_d3o2, rk_d3o3}};
  if (d < 1 || d > 3 || order < 0 || order > 3)
    return -2;
  return table[d - 1][order](a);
}
