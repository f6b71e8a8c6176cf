/* kitempfc: the hot-started QP of the C loop (cloop.c, which follows this file in the same
 * translation unit).
 *
 * The QP  min 1/2 x'Hx + g'x  s.t.  lba <= A x <= uba,  lbx <= x <= ubx  (H positive definite,
 * dense, column-major) is solved with the working set of the last QP's multipliers (their
 * signs: + upper bound active, - lower bound active) as equalities: Cholesky of the free part
 * of H, a Schur complement for the working rows. The result is checked for primal feasibility
 * of every other row and bound (DAQP's tolerance, on rows normalised by their norm) and for the
 * signs of the new multipliers. If both hold it is the unique solution of the convex QP and is
 * written to the outputs, what DAQP returns up to rounding; otherwise kl_hot_qp returns 0, the
 * outputs other than the bound multipliers are untouched, and the caller solves the QP with DAQP.
 */
#include <math.h>
#include <stddef.h>

/* Largest QP handled by the hot start (its sign arrays have this size). */
#define KL_HOT_MAX 64

/* The QP's data and outputs (the buffers of the generated DAQP function). */
typedef struct {
  casadi_int n, m;
  const casadi_real *H, *g, *A, *lba, *uba, *lbx, *ubx;
  casadi_real *x, *lam_a, *lam_x, *cost;
} kl_qp;

/* Working set (free variables F, working rows W) and the factorised KKT system. */
typedef struct {
  casadi_int nF, nW;
  casadi_int *F, *Wr;
  casadi_real *HF; /* H_FF, then its Cholesky factor */
  casadi_real *Y;  /* L^-1 A_WF' */
  casadi_real *S;  /* Y'Y, then its factor */
  casadi_real *r;  /* rhs, then z, then x_F */
  casadi_real *mu; /* multipliers of the working rows */
  casadi_real *xb; /* x (bound values on the fixed variables) */
  signed char sx[KL_HOT_MAX], sa[KL_HOT_MAX];
} kl_hot;

/* Reals of workspace kl_hot_init needs for a QP with n variables and m rows. */
static size_t kl_hot_work_size(casadi_int n, casadi_int m) {
  return (size_t)(2 * n * n + 2 * m * m + n * m + 8 * (n + m) + 8);
}

static void kl_hot_init(kl_hot *h, casadi_int n, casadi_int m, casadi_real *w) {
  h->HF = w;
  h->Y = (w += n * n);
  h->S = (w += n * m);
  h->r = (w += m * m);
  h->mu = (w += n);
  h->xb = (w += m);
  h->F = (casadi_int *)(void *)(w += n);
  h->Wr = (casadi_int *)(void *)(w += n);
}

/* In-place Cholesky of the leading n x n block of the column-major S (leading dimension ld);
 * returns 0 if not positive definite. Lower factor in the lower triangle. */
static int kl_chol(casadi_real *S, casadi_int n, casadi_int ld) {
  casadi_int i, j, k;
  for (j = 0; j < n; ++j) {
    double d = S[j + j * ld];
    for (k = 0; k < j; ++k) d -= S[j + k * ld] * S[j + k * ld];
    if (!(d > 0.0)) return 0;
    d = sqrt(d);
    S[j + j * ld] = d;
    for (i = j + 1; i < n; ++i) {
      double v = S[i + j * ld];
      for (k = 0; k < j; ++k) v -= S[i + k * ld] * S[j + k * ld];
      S[i + j * ld] = v / d;
    }
  }
  return 1;
}

/* Solve L y = b (forward) and L' y = b (backward) in place, L from kl_chol. */
static void kl_fwd(const casadi_real *Lf, casadi_int n, casadi_int ld, casadi_real *b) {
  casadi_int i, k;
  for (i = 0; i < n; ++i) {
    double v = b[i];
    for (k = 0; k < i; ++k) v -= Lf[i + k * ld] * b[k];
    b[i] = v / Lf[i + i * ld];
  }
}

static void kl_bwd(const casadi_real *Lf, casadi_int n, casadi_int ld, casadi_real *b) {
  casadi_int i, k;
  for (i = n - 1; i >= 0; --i) {
    double v = b[i];
    for (k = i + 1; k < n; ++k) v -= Lf[k + i * ld] * b[k];
    b[i] = v / Lf[i + i * ld];
  }
}

/* The working set from the signs of the last multipliers; 0 if it cannot be used. */
static int kl_hot_working_set(const kl_qp *q, kl_hot *h) {
  casadi_int i, j;
  if (q->n > KL_HOT_MAX || q->m > KL_HOT_MAX) return 0;
  h->nF = h->nW = 0;
  for (j = 0; j < q->n; ++j) {
    h->sx[j] = q->lam_x[j] > 0.0 ? 1 : (q->lam_x[j] < 0.0 ? -1 : 0);
    if (h->sx[j] > 0) {
      if (!isfinite(q->ubx[j])) return 0;
      h->xb[j] = q->ubx[j];
    } else if (h->sx[j] < 0) {
      if (!isfinite(q->lbx[j])) return 0;
      h->xb[j] = q->lbx[j];
    } else {
      h->xb[j] = 0.0;
      h->F[h->nF++] = j;
    }
  }
  for (i = 0; i < q->m; ++i) {
    h->sa[i] = q->lam_a[i] > 0.0 ? 1 : (q->lam_a[i] < 0.0 ? -1 : 0);
    if (h->sa[i] > 0 && !isfinite(q->uba[i])) return 0;
    if (h->sa[i] < 0 && !isfinite(q->lba[i])) return 0;
    if (h->sa[i]) h->Wr[h->nW++] = i;
  }
  return h->nW <= h->nF;
}

/* Solve the equality-constrained QP of the working set: x in xb, the row multipliers in mu. */
static int kl_hot_solve(const kl_qp *q, kl_hot *h) {
  const casadi_int n = q->n, m = q->m, nF = h->nF, nW = h->nW;
  const casadi_real *H = q->H, *A = q->A;
  casadi_real *HF = h->HF, *Y = h->Y, *S = h->S, *r = h->r, *mu = h->mu, *xb = h->xb;
  casadi_int j, k, a, b;
  /* H_FF and r = -(g_F + H_FB x_B) */
  for (b = 0; b < nF; ++b)
    for (a = 0; a < nF; ++a) HF[a + b * nF] = H[h->F[a] + h->F[b] * n];
  for (a = 0; a < nF; ++a) {
    double v = q->g[h->F[a]];
    for (j = 0; j < n; ++j)
      if (h->sx[j]) v += H[h->F[a] + j * n] * xb[j];
    r[a] = -v;
  }
  if (!kl_chol(HF, nF, nF)) return 0;
  kl_fwd(HF, nF, nF, r); /* z */
  for (k = 0; k < nW; ++k) {
    casadi_real *y = Y + k * nF;
    for (a = 0; a < nF; ++a) y[a] = A[h->Wr[k] + h->F[a] * m];
    kl_fwd(HF, nF, nF, y);
  }
  for (k = 0; k < nW; ++k) {
    casadi_int row = h->Wr[k];
    double c = h->sa[row] > 0 ? q->uba[row] : q->lba[row];
    double v;
    for (j = 0; j < n; ++j)
      if (h->sx[j]) c -= A[row + j * m] * xb[j];
    v = -c;
    for (a = 0; a < nF; ++a) v += Y[a + k * nF] * r[a];
    mu[k] = v;
    for (b = 0; b <= k; ++b) {
      double s2 = 0.0;
      for (a = 0; a < nF; ++a) s2 += Y[a + k * nF] * Y[a + b * nF];
      S[k + b * nW] = s2;
      S[b + k * nW] = s2;
    }
  }
  if (nW > 0) {
    if (!kl_chol(S, nW, nW)) return 0;
    kl_fwd(S, nW, nW, mu);
    kl_bwd(S, nW, nW, mu);
    for (a = 0; a < nF; ++a) {
      double v = r[a];
      for (k = 0; k < nW; ++k) v -= Y[a + k * nF] * mu[k];
      r[a] = v;
    }
  }
  kl_bwd(HF, nF, nF, r); /* x_F */
  for (a = 0; a < nF; ++a) xb[h->F[a]] = r[a];
  return 1;
}

/* Dual signs of the working rows, primal feasibility of the rest; writes the bound multipliers. */
static int kl_hot_check(const kl_qp *q, kl_hot *h) {
  const casadi_int n = q->n, m = q->m;
  const casadi_real *A = q->A, *xb = h->xb;
  casadi_int i, j, k, a;
  for (k = 0; k < h->nW; ++k) {
    casadi_int row = h->Wr[k];
    if (q->lba[row] == q->uba[row]) continue;
    if ((h->sa[row] > 0 && h->mu[k] < 0.0) || (h->sa[row] < 0 && h->mu[k] > 0.0)) return 0;
  }
  for (i = 0; i < m; ++i) {
    double v = 0.0, nrm = 0.0, tol;
    if (h->sa[i]) continue;
    for (j = 0; j < n; ++j) {
      v += A[i + j * m] * xb[j];
      nrm += A[i + j * m] * A[i + j * m];
    }
    tol = 1e-10 * (nrm > 1.0 ? sqrt(nrm) : 1.0);
    if (v > q->uba[i] + tol || v < q->lba[i] - tol) return 0;
  }
  for (a = 0; a < h->nF; ++a) {
    casadi_int ja = h->F[a];
    if (xb[ja] > q->ubx[ja] + 1e-10 || xb[ja] < q->lbx[ja] - 1e-10) return 0;
  }
  /* multipliers of the fixed variables: -(H x + g + A_W' mu) on B, with the right signs */
  for (j = 0; j < n; ++j) {
    double v = 0.0;
    if (h->sx[j]) {
      v = q->g[j];
      for (i = 0; i < n; ++i) v += q->H[j + i * n] * xb[i];
      for (k = 0; k < h->nW; ++k) v += A[h->Wr[k] + j * m] * h->mu[k];
      v = -v;
      if (q->lbx[j] != q->ubx[j] && ((h->sx[j] > 0 && v < 0.0) || (h->sx[j] < 0 && v > 0.0))) return 0;
    }
    q->lam_x[j] = v;
  }
  return 1;
}

/* The hot start (see the top of this file); 1 if accepted and written to the outputs. */
static int kl_hot_qp(const kl_qp *q, kl_hot *h) {
  casadi_int i, j, k;
  double cost = 0.0;
  if (!kl_hot_working_set(q, h) || !kl_hot_solve(q, h) || !kl_hot_check(q, h)) return 0;
  for (j = 0; j < q->n; ++j) {
    double hx = 0.0;
    for (i = 0; i < q->n; ++i) hx += q->H[j + i * q->n] * h->xb[i];
    cost += h->xb[j] * (0.5 * hx + q->g[j]);
    q->x[j] = h->xb[j];
  }
  for (i = 0; i < q->m; ++i) q->lam_a[i] = 0.0;
  for (k = 0; k < h->nW; ++k) q->lam_a[h->Wr[k]] = h->mu[k];
  q->cost[0] = cost;
  return 1;
}
