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

/* ascending order of a short array (Shell sort with Ciura's gaps: no call per comparison),
 * for the int32 rows of the pattern and the int64 keys of aij_merge */
#define COO_SHELL_SORT(NAME, TYPE)                                                            \
  static void NAME(TYPE *a, const int64_t n)                                                  \
  {                                                                                           \
    static const int64_t gaps[] = {701, 301, 132, 57, 23, 10, 4, 1};                          \
    for (int g = 0; g < 8; ++g) {                                                             \
      const int64_t h = gaps[g];                                                              \
      for (int64_t i = h; i < n; ++i) {                                                       \
        const TYPE v = a[i];                                                                  \
        int64_t j = i;                                                                        \
        for (; j >= h && a[j - h] > v; j -= h)                                                \
          a[j] = a[j - h];                                                                    \
        a[j] = v;                                                                             \
      }                                                                                       \
    }                                                                                         \
  }
COO_SHELL_SORT(coo_sort_row, int32_t)
COO_SHELL_SORT(aij_sort, int64_t)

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

/* ---- The enriched matrix on its own CSR arrays (assembly/aij.py).
 *
 * The owned rows of the block pattern (coo_kernels.c's layout) are merged with the rows other
 * ranks hold as ghosts, and split into PETSc's two blocks: the diagonal block (columns owned
 * here, local block index) and the off-diagonal block (other columns, global block index),
 * each sorted per row. An entry's place is coded as p >= 0 (block p of the diagonal CSR) or
 * -(q + 1) (block q of the off-diagonal CSR). The scalar arrays follow block row, component
 * row, block, component column; the value buffer is [diagonal | off-diagonal].
 */

/* The sorted unique columns of one part of a row (keys (col << 24) | tag, tag the source
 * entry); writes the columns from out[0] and each tag's code; returns their number. */
static int64_t aij_unique(int64_t *key, const int64_t n, const int64_t first, const int diag,
                          int64_t *out_d, int32_t *out_i, int64_t *code)
{
  aij_sort(key, n);
  int64_t cnt = 0, prev = -1;
  for (int64_t t = 0; t < n; ++t) {
    const int64_t col = key[t] >> 24, tag = key[t] & 0xffffff;
    if (col != prev) {
      if (diag)
        out_i[cnt] = (int32_t)col;
      else
        out_d[cnt] = col;
      ++cnt;
      prev = col;
    }
    const int64_t p = first + cnt - 1;
    code[tag] = diag ? p : -(p + 1);
  }
  return cnt;
}

/* Merge the m owned block rows of the local pattern (indptr, indices: local block columns,
 * sorted and unique per row, as BlockPattern keeps them;
 * gblk: global block of every local block; owned columns are local blocks < m, global
 * lo + local) with nr received entries (rrow: local row, rcol: global block column). Writes
 * dptr, dcol (local), optr, ocol (global), the codes of the local entries (lcode, indptr[m])
 * and of the received ones (rcode, nr). Returns 0, -1 (out of memory) or -2 (a row longer
 * than 2^24 - 1 entries). */
int64_t aij_merge(int64_t m, const int64_t *indptr, const int32_t *indices, const int64_t *gblk,
                  int64_t lo, int64_t nr, const int32_t *rrow, const int64_t *rcol,
                  int64_t *dptr, int32_t *dcol, int64_t *optr, int64_t *ocol, int64_t *lcode,
                  int64_t *rcode)
{
  int64_t *rstart = calloc((size_t)m + 1, sizeof(int64_t));
  int64_t *ritem = malloc(sizeof(int64_t) * (size_t)(nr > 0 ? nr : 1));
  if (!rstart || !ritem) {
    free(rstart); free(ritem);
    return -1;
  }
  for (int64_t t = 0; t < nr; ++t)
    ++rstart[rrow[t] + 1];
  for (int64_t i = 0; i < m; ++i)
    rstart[i + 1] += rstart[i];
  int64_t longest = 0;
  for (int64_t i = 0; i < m; ++i) {
    const int64_t len = indptr[i + 1] - indptr[i] + rstart[i + 1] - rstart[i];
    longest = len > longest ? len : longest;
  }
  {
    int64_t *fill = malloc(sizeof(int64_t) * (size_t)(m > 0 ? m : 1));
    if (!fill) {
      free(rstart); free(ritem);
      return -1;
    }
    for (int64_t i = 0; i < m; ++i)
      fill[i] = rstart[i];
    for (int64_t t = 0; t < nr; ++t)
      ritem[fill[rrow[t]]++] = t;
    free(fill);
  }
  if (longest >= (1 << 24)) {
    free(rstart); free(ritem);
    return -2;
  }
  int64_t *kd = malloc(sizeof(int64_t) * (size_t)(longest > 0 ? longest : 1));
  int64_t *ko = malloc(sizeof(int64_t) * (size_t)(longest > 0 ? longest : 1));
  int64_t *code = malloc(sizeof(int64_t) * (size_t)(longest > 0 ? longest : 1));
  if (!kd || !ko || !code) {
    free(rstart); free(ritem); free(kd); free(ko); free(code);
    return -1;
  }
  dptr[0] = optr[0] = 0;
  for (int64_t i = 0; i < m; ++i) {
    const int64_t s0 = indptr[i], nl = indptr[i + 1] - s0;
    const int64_t r0 = rstart[i], nrr = rstart[i + 1] - r0;
    int64_t nd = 0, no = 0;
    if (nrr == 0) { /* no received entry: the owned columns are sorted already (local order) */
      int64_t cd = 0;
      for (int64_t k = 0; k < nl; ++k) {
        const int64_t c = indices[s0 + k];
        if (c < m) {
          dcol[dptr[i] + cd] = (int32_t)c;
          lcode[s0 + k] = dptr[i] + cd++;
        } else
          ko[no++] = (gblk[c] << 24) | k;
      }
      const int64_t co = aij_unique(ko, no, optr[i], 0, ocol + optr[i], NULL, code);
      for (int64_t t = 0; t < no; ++t) {
        const int64_t k = ko[t] & 0xffffff;
        lcode[s0 + k] = code[k];
      }
      dptr[i + 1] = dptr[i] + cd;
      optr[i + 1] = optr[i] + co;
      continue;
    }
    for (int64_t k = 0; k < nl; ++k) { /* tags 0..nl-1: the local entries */
      const int64_t c = indices[s0 + k];
      if (c < m)
        kd[nd++] = (c << 24) | k;
      else
        ko[no++] = (gblk[c] << 24) | k;
    }
    for (int64_t k = 0; k < nrr; ++k) { /* tags nl..: the received ones */
      const int64_t g = rcol[ritem[r0 + k]];
      if (g >= lo && g < lo + m)
        kd[nd++] = ((g - lo) << 24) | (nl + k);
      else
        ko[no++] = (g << 24) | (nl + k);
    }
    const int64_t cd = aij_unique(kd, nd, dptr[i], 1, NULL, dcol + dptr[i], code);
    const int64_t co = aij_unique(ko, no, optr[i], 0, ocol + optr[i], NULL, code);
    dptr[i + 1] = dptr[i] + cd;
    optr[i + 1] = optr[i] + co;
    for (int64_t k = 0; k < nl; ++k)
      lcode[s0 + k] = code[k];
    for (int64_t k = 0; k < nrr; ++k)
      rcode[ritem[r0 + k]] = code[nl + k];
  }
  free(rstart); free(ritem); free(kd); free(ko); free(code);
  return 0;
}

/* The scalar CSR arrays of the split block pattern: rows m * bs; di, dj (local columns),
 * oi, oj (global columns). */
void aij_scalar(int64_t m, int32_t bs, const int64_t *dptr, const int32_t *dcol,
                const int64_t *optr, const int64_t *ocol, int32_t *di, int32_t *dj, int32_t *oi,
                int32_t *oj)
{
  int64_t pd = 0, po = 0;
  di[0] = oi[0] = 0;
  for (int64_t i = 0; i < m; ++i)
    for (int32_t a = 0; a < bs; ++a) {
      for (int64_t j = dptr[i]; j < dptr[i + 1]; ++j)
        for (int32_t b = 0; b < bs; ++b)
          dj[pd++] = dcol[j] * bs + b;
      for (int64_t j = optr[i]; j < optr[i + 1]; ++j)
        for (int32_t b = 0; b < bs; ++b)
          oj[po++] = (int32_t)(ocol[j] * bs + b);
      di[i * bs + a + 1] = (int32_t)pd;
      oi[i * bs + a + 1] = (int32_t)po;
    }
}

/* Add nrow rows of values in the COO layout of coo_kernels.c into the value buffer: row t
 * (matrix block row row[t]) holds cnt[t] blocks whose codes follow in code; its values come
 * as component row a, block k, component b. nd: scalar entries of the diagonal block. */
void aij_add_rows(int64_t nrow, const int64_t *row, const int64_t *cnt, const int64_t *code,
                  int32_t bs, const int64_t *dptr, const int64_t *optr, int64_t nd,
                  const double *vals, double *buf)
{
  int64_t s = 0, e = 0;
  for (int64_t t = 0; t < nrow; ++t) {
    const int64_t i = row[t], n = cnt[t];
    const int64_t ndi = dptr[i + 1] - dptr[i], noi = optr[i + 1] - optr[i];
    for (int32_t a = 0; a < bs; ++a) {
      double *bd = buf + dptr[i] * bs * bs + a * ndi * bs - dptr[i] * bs;
      double *bo = buf + nd + optr[i] * bs * bs + a * noi * bs - optr[i] * bs;
      for (int64_t k = 0; k < n; ++k, s += bs) {
        const int64_t c = code[e + k];
        double *dst = c >= 0 ? bd + c * bs : bo + (-c - 1) * bs;
        for (int32_t b = 0; b < bs; ++b)
          dst[b] += vals[s + b];
      }
    }
    e += n;
  }
}
