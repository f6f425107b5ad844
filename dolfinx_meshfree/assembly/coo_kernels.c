/* Element matrices added into the values of the system's block pattern (assembly/coo.py).
 *
 * The pattern is a block CSR matrix (indptr, indices sorted per block row); its values are in
 * the order of the COO preallocation of the PETSc matrix, sorted by scalar row and column:
 * component row a of block row br holds its n = indptr[br + 1] - indptr[br] blocks one after
 * the other, so entry (a, b) of block j sits at
 * indptr[br] * bs * bs + a * n * bs + (j - indptr[br]) * bs + b.
 * Local row r = br * bs + a, column c = bc * bs + b; negative indices
 * (Dirichlet rows, pivots, padding) are skipped. The element rows are first bucketed by matrix
 * row (a counting sort; the elements' order is kept within a row, so every value is summed in
 * the element order); then, row by row, the blocks of the pattern row are marked once in mark
 * (nb int64, -1 on the first call; entry (br << 32) | (j - indptr[br]): a mark stays a true
 * fact of row br) and each column of each element row reads its position there. Measured
 * (P1 + quadratic RK, n = 48) against one merge along the pattern row per element row, which
 * walked the whole row (88 blocks) for the element's 32 columns: Poisson 2.5x faster,
 * elasticity 1.1x (there the merge was shared by the two component rows); about 2.5 ns per
 * entry now.
 * Returns the number of entries not in the pattern (0 unless the pattern is wrong).
 */
#include <stdint.h>
#include <stdlib.h>

int64_t coo_add(int64_t ne, int32_t nr, int32_t nk, const int32_t *rows, const int32_t *cols,
                const double *vals, int32_t bs, const int64_t *indptr, const int32_t *indices,
                int64_t nb, double *coo, int64_t *mark)
{
  const int64_t nrow = nb * bs, nent = ne * (int64_t)nr;
  int64_t *start = calloc((size_t)nrow + 1, sizeof(int64_t));
  int64_t *item = malloc(sizeof(int64_t) * (size_t)(nent > 0 ? nent : 1));
  int32_t *bcol = malloc(sizeof(int32_t) * (size_t)(ne * nk > 0 ? ne * nk : 1));
  int32_t *cmod = malloc(sizeof(int32_t) * (size_t)(ne * nk > 0 ? ne * nk : 1));
  if (!start || !item || !bcol || !cmod) {
    free(start); free(item); free(bcol); free(cmod);
    return -1;
  }
  for (int64_t i = 0; i < ne * nk; ++i) { /* the columns' blocks and components (-1: none) */
    const int32_t c = cols[i];
    bcol[i] = c < 0 ? -1 : c / bs;
    cmod[i] = c < 0 ? 0 : c - (c / bs) * bs;
  }
  /* the element rows bucketed by their matrix row (a counting sort, element order kept) */
  for (int64_t i = 0; i < nent; ++i)
    if (rows[i] >= 0)
      ++start[rows[i] + 1];
  for (int64_t R = 0; R < nrow; ++R)
    start[R + 1] += start[R];
  for (int64_t i = 0; i < nent; ++i)
    if (rows[i] >= 0)
      item[start[rows[i]]++] = i;
  int64_t missing = 0, last = -1, base = 0, stride = 0, begin = 0;
  for (int64_t R = 0; R < nrow; ++R) {
    const int64_t end = start[R]; /* (the fill moved each start to the next row's) */
    if (end == begin)
      continue;
    const int64_t br = R / bs, a = R - br * bs;
    if (br != last) { /* mark the blocks of the pattern row, tagged with the row */
      last = br;
      const int64_t s0 = indptr[br], s1 = indptr[br + 1];
      base = s0 * bs * bs;
      stride = (s1 - s0) * bs;
      for (int64_t j = s0; j < s1; ++j)
        mark[indices[j]] = (br << 32) | (j - s0);
    }
    double *ca = coo + base + a * stride;
    for (int64_t it = begin; it < end; ++it) {
      const int64_t i = item[it], e = i / nr;
      const double *vr = vals + i * nk;
      const int32_t *be = bcol + e * nk, *me = cmod + e * nk;
      for (int32_t k = 0; k < nk; ++k) {
        if (be[k] < 0)
          continue;
        const int64_t mk = mark[be[k]];
        if ((mk >> 32) != br) {
          ++missing;
          continue;
        }
        ca[(mk & 0xffffffff) * bs + me[k]] += vr[k];
      }
    }
    begin = end;
  }
  free(start); free(item); free(bcol); free(cmod);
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
 * entries, or -1 (out of memory).
 * The cells' part is symmetric, so only its upper half (j >= i) is collected: each cell's
 * blocks sorted once, row i visits in each of its cells the blocks from its own position on
 * (half the visits of the whole union), marked per row and sorted; the lower half is the
 * mirror, which comes out sorted. Row i is then lower(i), upper(i), and the extra pairs of
 * row i not among them (the row sorted again only then; the extra pairs need not be
 * symmetric). */
int64_t coo_pattern(int64_t ncell, int32_t nper, const int32_t *blocks, int64_t nblk,
                    int64_t npair, const int64_t *pr, const int64_t *pc, int64_t cap,
                    int64_t *indptr, int32_t *indices)
{
  const int64_t ne = ncell * nper;
  int32_t *sblk = malloc(sizeof(int32_t) * (size_t)(ne > 0 ? ne : 1));
  int64_t *cptr = calloc((size_t)nblk + 1, sizeof(int64_t)); /* (cell, position) of blocks */
  int64_t *pptr = calloc((size_t)nblk + 1, sizeof(int64_t)); /* extra pairs of each row */
  int64_t *uptr = malloc(sizeof(int64_t) * ((size_t)nblk + 1));
  int64_t *lptr = calloc((size_t)nblk + 1, sizeof(int64_t));
  int64_t *mark = malloc(sizeof(int64_t) * ((size_t)nblk + 1));
  int64_t *pcol = malloc(sizeof(int64_t) * ((size_t)npair + 1));
  int64_t nval = 0;
  for (int64_t e = 0; e < ne; ++e)
    nval += blocks[e] >= 0;
  int64_t *cpos = malloc(sizeof(int64_t) * ((size_t)nval + 1));
  int64_t ucap = 2 * nval + npair + 16;
  int32_t *uind = malloc(sizeof(int32_t) * (size_t)ucap);
  int32_t *lind = NULL;
  if (!sblk || !cptr || !pptr || !uptr || !lptr || !mark || !pcol || !cpos || !uind)
    goto fail;
  for (int64_t c = 0; c < ncell; ++c) { /* each cell's blocks, ascending (-1 first) */
    for (int32_t k = 0; k < nper; ++k)
      sblk[c * nper + k] = blocks[c * nper + k];
    coo_sort_row(sblk + c * nper, nper);
  }
  for (int64_t e = 0; e < ne; ++e)
    if (sblk[e] >= 0)
      ++cptr[sblk[e] + 1];
  for (int64_t p = 0; p < npair; ++p)
    ++pptr[pr[p] + 1];
  for (int64_t i = 0; i < nblk; ++i) {
    cptr[i + 1] += cptr[i];
    pptr[i + 1] += pptr[i];
  }
  for (int64_t e = 0; e < ne; ++e)
    if (sblk[e] >= 0)
      cpos[cptr[sblk[e]]++] = e;
  for (int64_t p = 0; p < npair; ++p)
    pcol[pptr[pr[p]]++] = pc[p];
  for (int64_t i = nblk; i > 0; --i) {
    cptr[i] = cptr[i - 1];
    pptr[i] = pptr[i - 1];
  }
  cptr[0] = pptr[0] = 0;
  for (int64_t i = 0; i < nblk; ++i)
    mark[i] = -1;
  /* the upper half of the cells' part: blocks j >= i of row i's cells */
  int64_t nu = 0;
  uptr[0] = 0;
  for (int64_t i = 0; i < nblk; ++i) {
    if (nu + (cptr[i + 1] - cptr[i]) * nper > ucap) {
      int64_t grow = ucap + ucap / 2 + (cptr[i + 1] - cptr[i]) * nper;
      int32_t *u2 = realloc(uind, sizeof(int32_t) * (size_t)grow);
      if (!u2)
        goto fail;
      uind = u2;
      ucap = grow;
    }
    const int64_t first = nu;
    for (int64_t q = cptr[i]; q < cptr[i + 1]; ++q) {
      const int64_t e = cpos[q], end = (e / nper + 1) * nper;
      for (int64_t f = e; f < end; ++f) {
        const int32_t j = sblk[f];
        if (mark[j] != i) {
          mark[j] = i;
          uind[nu++] = j;
        }
      }
    }
    coo_sort_row(uind + first, nu - first);
    uptr[i + 1] = nu;
  }
  /* the lower half: the mirror of the upper one (filled by ascending row: sorted) */
  for (int64_t i = 0; i < nblk; ++i)
    for (int64_t q = uptr[i]; q < uptr[i + 1]; ++q)
      if (uind[q] > i)
        ++lptr[uind[q] + 1];
  for (int64_t i = 0; i < nblk; ++i)
    lptr[i + 1] += lptr[i];
  lind = malloc(sizeof(int32_t) * (size_t)(lptr[nblk] > 0 ? lptr[nblk] : 1));
  if (!lind)
    goto fail;
  for (int64_t i = 0; i < nblk; ++i)
    for (int64_t q = uptr[i]; q < uptr[i + 1]; ++q)
      if (uind[q] > i)
        lind[lptr[uind[q]]++] = (int32_t)i;
  for (int64_t i = nblk; i > 0; --i)
    lptr[i] = lptr[i - 1];
  lptr[0] = 0;
  /* row i: lower(i), upper(i), then the extra pairs below the diagonal the mirror lacks */
  int64_t total = 0;
  indptr[0] = 0;
  for (int64_t i = 0; i < nblk; ++i) {
    const int64_t first = total;
    for (int64_t q = lptr[i]; q < lptr[i + 1]; ++q) {
      mark[lind[q]] = nblk + i; /* (tags above nblk: not the upper pass's) */
      if (total < cap)
        indices[total] = lind[q];
      ++total;
    }
    for (int64_t q = uptr[i]; q < uptr[i + 1]; ++q) {
      mark[uind[q]] = nblk + i;
      if (total < cap)
        indices[total] = uind[q];
      ++total;
    }
    int extra = 0;
    for (int64_t q = pptr[i]; q < pptr[i + 1]; ++q) {
      const int64_t j = pcol[q];
      if (mark[j] != nblk + i) {
        mark[j] = nblk + i;
        if (total < cap)
          indices[total] = (int32_t)j;
        ++total;
        extra = 1;
      }
    }
    if (extra && total <= cap)
      coo_sort_row(indices + first, total - first);
    indptr[i + 1] = total;
  }
  free(sblk); free(cptr); free(pptr); free(uptr); free(lptr); free(mark); free(pcol);
  free(cpos); free(uind); free(lind);
  return total;
fail:
  free(sblk); free(cptr); free(pptr); free(uptr); free(lptr); free(mark); free(pcol);
  free(cpos); free(uind); free(lind);
  return -1;
}
