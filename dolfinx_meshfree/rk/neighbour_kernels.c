/* The particles whose support ball meets each cell of an affine simplex mesh (rk/neighbours.py).
 *
 * Built and cached like the RK kernel (rk/compiled.py). The particles are sorted into a uniform
 * grid of buckets as wide as the largest support; each cell tests the particles of the buckets
 * its bounding box, grown by that width, overlaps: particle I is a candidate of cell T iff
 * dist(x_I, T)^2 < rho_I^2. The bounding box gives a sure miss, a node inside the ball a sure
 * hit, the rest take the exact point-simplex distance (the projection and clamping of
 * geometry/locate.py, _segment_d2 and _triangle_d2). The candidates of a cell are written in
 * ascending order. Returns the number of pairs found (written only while below cap).
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

static inline double nb_dot(const int gd, const double *a, const double *b)
{
  double s = 0.0;
  for (int i = 0; i < gd; ++i)
    s += a[i] * b[i];
  return s;
}

/* squared distance from p to the segment ab */
static double nb_segment_d2(const int gd, const double *p, const double *a, const double *b)
{
  double e[3], w[3];
  for (int i = 0; i < gd; ++i) {
    e[i] = b[i] - a[i];
    w[i] = p[i] - a[i];
  }
  double t = nb_dot(gd, w, e) / nb_dot(gd, e, e);
  t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
  double r2 = 0.0;
  for (int i = 0; i < gd; ++i) {
    const double r = w[i] - t * e[i];
    r2 += r * r;
  }
  return r2;
}

/* squared distance from p to the triangle abc (any embedding dimension) */
static double nb_triangle_d2(const int gd, const double *p, const double *a, const double *b,
                             const double *c)
{
  double e1[3], e2[3], w[3];
  for (int i = 0; i < gd; ++i) {
    e1[i] = b[i] - a[i];
    e2[i] = c[i] - a[i];
    w[i] = p[i] - a[i];
  }
  const double g11 = nb_dot(gd, e1, e1), g12 = nb_dot(gd, e1, e2), g22 = nb_dot(gd, e2, e2);
  const double r1 = nb_dot(gd, w, e1), r2 = nb_dot(gd, w, e2);
  const double det = g11 * g22 - g12 * g12;
  const double s = (g22 * r1 - g12 * r2) / det, t = (g11 * r2 - g12 * r1) / det;
  if (s >= 0.0 && t >= 0.0 && s + t <= 1.0) {
    double d = 0.0;
    for (int i = 0; i < gd; ++i) {
      const double r = w[i] - s * e1[i] - t * e2[i];
      d += r * r;
    }
    return d;
  }
  double d = nb_segment_d2(gd, p, a, b);
  const double d1 = nb_segment_d2(gd, p, b, c), d2 = nb_segment_d2(gd, p, a, c);
  d = d1 < d ? d1 : d;
  return d2 < d ? d2 : d;
}

/* squared distance from p to the tetrahedron v[0..3] (3D) */
static double nb_tetrahedron_d2(const double *p, const double *v)
{
  const double *v0 = v, *v1 = v + 3, *v2 = v + 6, *v3 = v + 9;
  double A[3][3], y[3];
  for (int i = 0; i < 3; ++i) {
    A[i][0] = v1[i] - v0[i];
    A[i][1] = v2[i] - v0[i];
    A[i][2] = v3[i] - v0[i];
    y[i] = p[i] - v0[i];
  }
  /* barycentric coordinates by Cramer's rule */
  const double det = A[0][0] * (A[1][1] * A[2][2] - A[1][2] * A[2][1])
                     - A[0][1] * (A[1][0] * A[2][2] - A[1][2] * A[2][0])
                     + A[0][2] * (A[1][0] * A[2][1] - A[1][1] * A[2][0]);
  double lam[3];
  for (int k = 0; k < 3; ++k) {
    double M[3][3];
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        M[i][j] = j == k ? y[i] : A[i][j];
    lam[k] = (M[0][0] * (M[1][1] * M[2][2] - M[1][2] * M[2][1])
              - M[0][1] * (M[1][0] * M[2][2] - M[1][2] * M[2][0])
              + M[0][2] * (M[1][0] * M[2][1] - M[1][1] * M[2][0])) / det;
  }
  if (lam[0] >= 0.0 && lam[1] >= 0.0 && lam[2] >= 0.0 && lam[0] + lam[1] + lam[2] <= 1.0)
    return 0.0;
  static const int faces[4][3] = {{0, 1, 2}, {0, 1, 3}, {0, 2, 3}, {1, 2, 3}};
  double d = INFINITY;
  for (int f = 0; f < 4; ++f) {
    const double df = nb_triangle_d2(3, p, v + 3 * faces[f][0], v + 3 * faces[f][1],
                                     v + 3 * faces[f][2]);
    d = df < d ? df : d;
  }
  return d;
}

static double nb_simplex_d2(const int nv, const int gd, const double *p, const double *v)
{
  if (nv == 2)
    return nb_segment_d2(gd, p, v, v + gd);
  if (nv == 3)
    return nb_triangle_d2(gd, p, v, v + gd, v + 2 * gd);
  return nb_tetrahedron_d2(p, v);
}

/* nc cells of nv nodes (V: (nc, nv, gd)), N particles X (N, gd) with ball radii rho (N,).
 * count (nc,): candidates per cell; flat: their indices, cell after cell (up to cap).
 * Returns the number of pairs, or -1 (out of memory). */
int64_t nb_cell_candidates(int64_t nc, int32_t nv, int32_t gd, const double *V, int64_t N,
                           const double *X, const double *rho, int64_t cap, int64_t *count,
                           int64_t *flat)
{
  if (N == 0 || nc == 0) {
    for (int64_t c = 0; c < nc; ++c)
      count[c] = 0;
    return 0;
  }
  double lo[3] = {0.0, 0.0, 0.0}, hi[3] = {0.0, 0.0, 0.0}, s = 0.0;
  for (int i = 0; i < gd; ++i)
    lo[i] = hi[i] = X[i];
  for (int64_t p = 0; p < N; ++p) {
    for (int i = 0; i < gd; ++i) {
      const double x = X[p * gd + i];
      lo[i] = x < lo[i] ? x : lo[i];
      hi[i] = x > hi[i] ? x : hi[i];
    }
    s = rho[p] > s ? rho[p] : s;
  }
  /* buckets as wide as the largest ball, at most about 4 per particle */
  int64_t g[3] = {1, 1, 1}, nbk = 1;
  s = s > 0.0 ? s : 1.0;
  for (;;) {
    nbk = 1;
    for (int i = 0; i < gd; ++i) {
      g[i] = (int64_t)((hi[i] - lo[i]) / s) + 1;
      nbk *= g[i];
    }
    if (nbk <= 4 * N + 64)
      break;
    s *= 1.25;
  }
  int64_t *start = calloc((size_t)nbk + 1, sizeof(int64_t));
  int64_t *bucket = malloc(sizeof(int64_t) * (size_t)N);
  int64_t *order = malloc(sizeof(int64_t) * (size_t)N);
  if (!start || !bucket || !order) {
    free(start); free(bucket); free(order);
    return -1;
  }
  for (int64_t p = 0; p < N; ++p) {
    int64_t b = 0;
    for (int i = gd - 1; i >= 0; --i) {
      int64_t k = (int64_t)((X[p * gd + i] - lo[i]) / s);
      k = k < 0 ? 0 : (k >= g[i] ? g[i] - 1 : k);
      b = b * g[i] + k;
    }
    bucket[p] = b;
    ++start[b + 1];
  }
  for (int64_t b = 0; b < nbk; ++b)
    start[b + 1] += start[b];
  for (int64_t p = 0; p < N; ++p) /* ascending particle order within each bucket */
    order[start[bucket[p]]++] = p;
  for (int64_t b = nbk; b > 0; --b)
    start[b] = start[b - 1];
  start[0] = 0;
  int64_t total = 0;
  for (int64_t c = 0; c < nc; ++c) {
    const double *v = V + c * nv * gd;
    double clo[3] = {0.0, 0.0, 0.0}, chi[3] = {0.0, 0.0, 0.0};
    for (int i = 0; i < gd; ++i)
      clo[i] = chi[i] = v[i];
    for (int j = 1; j < nv; ++j)
      for (int i = 0; i < gd; ++i) {
        const double x = v[j * gd + i];
        clo[i] = x < clo[i] ? x : clo[i];
        chi[i] = x > chi[i] ? x : chi[i];
      }
    int64_t b0[3] = {0, 0, 0}, b1[3] = {0, 0, 0};
    for (int i = 0; i < gd; ++i) {
      int64_t k0 = (int64_t)floor((clo[i] - s - lo[i]) / s);
      int64_t k1 = (int64_t)floor((chi[i] + s - lo[i]) / s);
      b0[i] = k0 < 0 ? 0 : k0;
      b1[i] = k1 >= g[i] ? g[i] - 1 : k1;
    }
    const int64_t first = total;
    for (int64_t k2 = b0[2]; k2 <= b1[2]; ++k2)
      for (int64_t k1 = b0[1]; k1 <= b1[1]; ++k1)
        for (int64_t k0 = b0[0]; k0 <= b1[0]; ++k0) {
          const int64_t b = (k2 * g[1] + k1) * g[0] + k0;
          for (int64_t q = start[b]; q < start[b + 1]; ++q) {
            const int64_t p = order[q];
            const double *x = X + p * gd;
            const double r2 = rho[p] * rho[p];
            double bd2 = 0.0; /* to the bounding box: a sure miss */
            for (int i = 0; i < gd; ++i) {
              const double e = clo[i] - x[i] > 0.0 ? clo[i] - x[i]
                               : (x[i] - chi[i] > 0.0 ? x[i] - chi[i] : 0.0);
              bd2 += e * e;
            }
            if (bd2 >= r2)
              continue;
            int hit = 0; /* a node inside the ball: a sure hit */
            for (int j = 0; j < nv && !hit; ++j) {
              double d2 = 0.0;
              for (int i = 0; i < gd; ++i) {
                const double e = x[i] - v[j * gd + i];
                d2 += e * e;
              }
              hit = d2 < r2;
            }
            if (!hit)
              hit = nb_simplex_d2(nv, gd, x, v) < r2;
            if (!hit)
              continue;
            if (total < cap) { /* insertion into the ascending list of the cell */
              int64_t t = total;
              while (t > first && flat[t - 1] > p) {
                flat[t] = flat[t - 1];
                --t;
              }
              flat[t] = p;
            }
            ++total;
          }
        }
    count[c] = total - first;
  }
  free(start); free(bucket); free(order);
  return total;
}
