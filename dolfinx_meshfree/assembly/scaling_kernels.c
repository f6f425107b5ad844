/* The block-scaled operator T^T A T on A's own CSR pattern (assembly/scaling.py).
 *
 * T is the identity but on the enrichment groups (Béchet et al. 2005), whose rows and columns
 * of A are full blocks: the dofs of a group share their support. So T^T A T has A's pattern and
 * only the entries in a group's rows or columns change. The local columns are numbered by
 * keys in their global order: the n_gs off-rank columns gs (sorted) below the owned range,
 * the owned ones, then the off-rank ones above it; mkey[c g + q] is the key of member q of the
 * group of column key c (-1: none, an FE column) and tcol[c g + q] = T[m_q, c], the column of
 * T of that dof over its group's members.
 *
 * 0. The key of every entry's column (ck; binary search of the off-rank ones in gs).
 * 1. A T, row by row: the row's entries are marked by key in scratch (nloc, any initial
 *    value: a mark is trusted only if it points into the row at that key); an entry of an
 *    enrichment column c gets sum_q A[row, m_q(c)] T[m_q(c), c].
 * 2. T^T (A T) on the enrichment rows (owned, rows n_fe .. n_own): the rows of a group have one
 *    pattern, so row r = sum_q T[m_q(r), r] (A T)[m_q(r), :], entry by entry.
 *
 * Returns 0, 1 where the pattern is not as assumed (a member's entry missing from a row, or
 * the rows of a group with different patterns) or 2 for a column not in gs: scaling.py then
 * uses MatPtAP.
 */
#include <stdint.h>
#include <string.h>

int64_t bs_scaled_values(int64_t n_own, int64_t n_fe, int64_t offset, int64_t below,
                         int64_t n_gs, const int64_t *gs, int32_t g, const int32_t *ai,
                         const int32_t *aj, const double *av, const int64_t *mkey,
                         const double *tcol, int64_t *scratch, int64_t *ck, double *at,
                         double *out)
{
  const int64_t nnz = ai[n_own];
  for (int64_t k = 0; k < nnz; ++k) {
    const int64_t c = aj[k];
    if (c >= offset && c < offset + n_own) {
      ck[k] = c - offset + below;
      continue;
    }
    int64_t lo = 0, hi = n_gs; /* first gs[i] >= c */
    while (lo < hi) {
      const int64_t mid = lo + (hi - lo) / 2;
      if (gs[mid] < c)
        lo = mid + 1;
      else
        hi = mid;
    }
    if (lo == n_gs || gs[lo] != c)
      return 2;
    ck[k] = lo < below ? lo : n_own + lo;
  }
  for (int64_t r = 0; r < n_own; ++r) {
    const int64_t k0 = ai[r], k1 = ai[r + 1];
    for (int64_t k = k0; k < k1; ++k)
      scratch[ck[k]] = k;
    for (int64_t k = k0; k < k1; ++k) {
      const int64_t c = ck[k];
      const int64_t *m = mkey + c * g;
      if (m[0] < 0) {
        at[k] = av[k];
        continue;
      }
      double s = 0.0;
      for (int32_t q = 0; q < g; ++q) {
        if (m[q] < 0)
          continue;
        const int64_t p = scratch[m[q]];
        if (p < k0 || p >= k1 || ck[p] != m[q])
          return 1;
        s += av[p] * tcol[c * g + q];
      }
      at[k] = s;
    }
  }
  memcpy(out, at, sizeof(double) * (size_t)ai[n_fe]);
  for (int64_t r = n_fe; r < n_own; ++r) {
    const int64_t k0 = ai[r], len = ai[r + 1] - k0, key = below + r;
    const int64_t *m = mkey + key * g;
    double *o = out + k0;
    for (int64_t j = 0; j < len; ++j)
      o[j] = 0.0;
    for (int32_t q = 0; q < g; ++q) {
      if (m[q] < 0)
        continue;
      const int64_t mr = m[q] - below;
      if (mr < n_fe || mr >= n_own || ai[mr + 1] - ai[mr] != len ||
          memcmp(ck + ai[mr], ck + k0, sizeof(int64_t) * (size_t)len) != 0)
        return 1;
      const double t = tcol[key * g + q], *a = at + ai[mr];
      for (int64_t j = 0; j < len; ++j)
        o[j] += t * a[j];
    }
  }
  return 0;
}
