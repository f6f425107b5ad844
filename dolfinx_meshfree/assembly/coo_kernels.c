/* Element matrices added into the values of the system's block pattern (assembly/coo.py).
 *
 * The pattern is a block CSR matrix (indptr, indices sorted per block row); its values are in
 * the order of the COO preallocation of the PETSc matrix, sorted by scalar row and column:
 * component row a of block row br holds its n = indptr[br + 1] - indptr[br] blocks one after
 * the other, so entry (a, b) of block j sits at
 * indptr[br] * bs * bs + a * n * bs + (j - indptr[br]) * bs + b.
 * Local row r = br * bs + a, column c = bc * bs + b; negative indices
 * (Dirichlet rows, pivots, padding) are skipped. Per element the valid columns are sorted by
 * block once (insertion sort, a few dozen), then each block row is one merge along its pattern
 * row, shared by its bs component rows.
 * Returns the number of entries not in the pattern (0 unless the pattern is wrong).
 */
#include <stdint.h>

int64_t coo_add(int64_t ne, int32_t nr, int32_t nk, const int32_t *rows, const int32_t *cols,
                const double *vals, int32_t bs, const int64_t *indptr, const int32_t *indices,
                double *coo, int32_t *work, int64_t *pos)
{
  int64_t missing = 0;
  int32_t *order = work, *bcol = work + nk, *cmod = work + 2 * nk;
  for (int64_t e = 0; e < ne; ++e) {
    const int32_t *re = rows + e * nr, *ce = cols + e * nk;
    const double *ve = vals + e * (int64_t)nr * nk;
    int32_t m = 0;
    for (int32_t k = 0; k < nk; ++k) {
      const int32_t c = ce[k];
      if (c < 0)
        continue;
      const int32_t b = c / bs;
      int32_t i = m++;
      while (i > 0 && bcol[i - 1] > b) {
        bcol[i] = bcol[i - 1];
        order[i] = order[i - 1];
        --i;
      }
      bcol[i] = b;
      order[i] = k;
    }
    for (int32_t t = 0; t < m; ++t) /* the column's component, once per element */
      cmod[t] = ce[order[t]] - bcol[t] * bs;
    int32_t last = -1; /* the block row whose positions pos[] holds */
    int64_t stride = 0; /* n * bs: from one component row of the block row to the next */
    for (int32_t r = 0; r < nr; ++r) {
      const int32_t row = re[r];
      if (row < 0)
        continue;
      const int32_t br = row / bs, a = row % bs;
      if (br != last) { /* the components of one block row share the merge */
        last = br;
        const int64_t start = indptr[br], end = indptr[br + 1];
        const int64_t base = start * bs * bs;
        stride = (end - start) * bs;
        int64_t j = start;
        for (int32_t t = 0; t < m; ++t) {
          const int32_t b = bcol[t];
          while (j < end && indices[j] < b)
            ++j;
          /* offset of (component 0, column t) in the value array */
          pos[t] = (j < end && indices[j] == b) ? base + (j - start) * bs + cmod[t] : -1;
        }
      }
      const double *vr = ve + (int64_t)r * nk;
      double *ca = coo + (int64_t)a * stride;
      for (int32_t t = 0; t < m; ++t) {
        if (pos[t] < 0) {
          ++missing;
          continue;
        }
        ca[pos[t]] += vr[order[t]];
      }
    }
  }
  return missing;
}

/* The COO keys (I, J) of the pattern in the value order above: block row br, component row a,
 * then its blocks j and their components b. */
void coo_keys(int64_t nb, int32_t bs, const int64_t *indptr, const int32_t *indices, int32_t *I,
              int32_t *J)
{
  int64_t p = 0;
  for (int64_t br = 0; br < nb; ++br)
    for (int32_t a = 0; a < bs; ++a) {
      const int32_t row = (int32_t)(br * bs + a);
      for (int64_t j = indptr[br]; j < indptr[br + 1]; ++j)
        for (int32_t b = 0; b < bs; ++b, ++p) {
          I[p] = row;
          J[p] = indices[j] * bs + b;
        }
    }
}
