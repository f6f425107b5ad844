/* The enriched matrix on its own CSR arrays (assembly/aij.py).
 *
 * The owned rows of the block pattern (coo_kernels.c's layout) are merged with the rows other
 * ranks hold as ghosts, and split into PETSc's two blocks: the diagonal block (columns owned
 * here, local block index) and the off-diagonal block (other columns, global block index),
 * each sorted per row. An entry's place is coded as p >= 0 (block p of the diagonal CSR) or
 * -(q + 1) (block q of the off-diagonal CSR). The scalar arrays follow block row, component
 * row, block, component column; the value buffer is [diagonal | off-diagonal].
 */
#include <stdint.h>
#include <stdlib.h>

/* ascending order of n int64 keys (Shell sort with Ciura's gaps) */
static void aij_sort(int64_t *a, const int64_t n)
{
  static const int64_t gaps[] = {701, 301, 132, 57, 23, 10, 4, 1};
  for (int g = 0; g < 8; ++g) {
    const int64_t h = gaps[g];
    for (int64_t i = h; i < n; ++i) {
      const int64_t v = a[i];
      int64_t j = i;
      for (; j >= h && a[j - h] > v; j -= h)
        a[j] = a[j - h];
      a[j] = v;
    }
  }
}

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
