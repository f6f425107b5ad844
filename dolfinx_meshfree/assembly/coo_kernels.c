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

/* ascending order of a short row (Shell sort with Ciura's gaps: no call per comparison) */
static void coo_sort_row(int32_t *a, const int64_t n)
{
  static const int64_t gaps[] = {701, 301, 132, 57, 23, 10, 4, 1};
  for (int g = 0; g < 8; ++g) {
    const int64_t h = gaps[g];
    for (int64_t i = h; i < n; ++i) {
      const int32_t v = a[i];
      int64_t j = i;
      for (; j >= h && a[j - h] > v; j -= h)
        a[j] = a[j - h];
      a[j] = v;
    }
  }
}

/* The block pattern of assembly/petsc.create_matrix: block rows i and j couple when a cell
 * lists both (blocks (ncell, nper), -1 padded) or (i, j) is one of the npair extra pairs.
 * indptr (nblk + 1) and the sorted indices (up to cap) are written; returns the number of
 * entries, or -1 (out of memory). */
int64_t coo_pattern(int64_t ncell, int32_t nper, const int32_t *blocks, int64_t nblk,
                    int64_t npair, const int64_t *pr, const int64_t *pc, int64_t cap,
                    int64_t *indptr, int32_t *indices)
{
  int64_t *cptr = calloc((size_t)nblk + 1, sizeof(int64_t)); /* cells of each block */
  int64_t *pptr = calloc((size_t)nblk + 1, sizeof(int64_t)); /* extra pairs of each row */
  int64_t *mark = malloc(sizeof(int64_t) * ((size_t)nblk + 1));
  int64_t nval = 0;
  for (int64_t e = 0; e < ncell * nper; ++e)
    nval += blocks[e] >= 0;
  int64_t *ccell = malloc(sizeof(int64_t) * ((size_t)nval + 1));
  int64_t *pcol = malloc(sizeof(int64_t) * ((size_t)npair + 1));
  if (!cptr || !pptr || !mark || !ccell || !pcol) {
    free(cptr); free(pptr); free(mark); free(ccell); free(pcol);
    return -1;
  }
  for (int64_t e = 0; e < ncell * nper; ++e)
    if (blocks[e] >= 0)
      ++cptr[blocks[e] + 1];
  for (int64_t p = 0; p < npair; ++p)
    ++pptr[pr[p] + 1];
  for (int64_t i = 0; i < nblk; ++i) {
    cptr[i + 1] += cptr[i];
    pptr[i + 1] += pptr[i];
  }
  for (int64_t c = 0; c < ncell; ++c)
    for (int32_t k = 0; k < nper; ++k) {
      const int32_t b = blocks[c * nper + k];
      if (b >= 0)
        ccell[cptr[b]++] = c;
    }
  for (int64_t p = 0; p < npair; ++p)
    pcol[pptr[pr[p]]++] = pc[p];
  for (int64_t i = nblk; i > 0; --i) {
    cptr[i] = cptr[i - 1];
    pptr[i] = pptr[i - 1];
  }
  cptr[0] = pptr[0] = 0;
  for (int64_t i = 0; i < nblk; ++i)
    mark[i] = -1;
  int64_t total = 0;
  indptr[0] = 0;
  for (int64_t i = 0; i < nblk; ++i) {
    const int64_t first = total;
    for (int64_t q = cptr[i]; q < cptr[i + 1]; ++q) {
      const int32_t *row = blocks + ccell[q] * nper;
      for (int32_t k = 0; k < nper; ++k) {
        const int32_t j = row[k];
        if (j >= 0 && mark[j] != i) {
          mark[j] = i;
          if (total < cap)
            indices[total] = j;
          ++total;
        }
      }
    }
    for (int64_t q = pptr[i]; q < pptr[i + 1]; ++q) {
      const int64_t j = pcol[q];
      if (mark[j] != i) {
        mark[j] = i;
        if (total < cap)
          indices[total] = (int32_t)j;
        ++total;
      }
    }
    if (total <= cap)
      coo_sort_row(indices + first, total - first);
    indptr[i + 1] = total;
  }
  free(cptr); free(pptr); free(mark); free(ccell); free(pcol);
  return total;
}
