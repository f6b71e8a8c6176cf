"""The Gauss–Newton SQP loop of :class:`~kitempfc.solvers.sqp.backend.SQPBackend` in C.

:meth:`SQPBackend._iterate <kitempfc.solvers.sqp.backend.SQPBackend>` runs one SQP
iteration as three compiled calls (``prep``, the DAQP QP, ``expand``) plus a
few lines of Python (convergence test, best-iterate bookkeeping, the
non-monotone line search, the copies of the iterate). At ~7 iterations per
warm-started step the Python part costs about as much as the compiled calls.
This module emits the *same* loop as C source (:data:`LOOP_TEMPLATE`), compiled
into the shared object of the SQP functions by
:func:`kitempfc._build.codegen.compile_functions`, and :class:`CompiledLoop` calls it
through :mod:`ctypes` on the numpy buffers the Python loop uses, so one solve is
one foreign call.

The C loop performs the same floating-point operations in the same order as
the Python loop (the functions it calls are the same generated code), so both
give the same iterates; ``tests/test_backends.py`` checks that. It covers the
Gauss–Newton Hessian only (no convexification); the exact-Hessian second stage
and the IPOPT fallback stay in Python.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["LOOP_TEMPLATE", "CompiledLoop", "LoopResult", "loop_source"]

#: Return codes of the C loop (same meaning as the ``state`` of ``SQPBackend._iterate``).
STATES = {0: "converged", 1: "max-iter", 2: "stalled", 3: "qp-failed"}

# Placeholders: @P@ prep, @Q@ QP, @E@ expand, @M@ merit (CasADi function names), @X@ symbol prefix.
# Indices into the output lists are passed at set-up time.
LOOP_TEMPLATE = r"""
/* ---- kitempfc: Gauss-Newton SQP loop (see kitempfc/_cloop.py) ---- */
#include <stdlib.h>
#include <string.h>
#include <math.h>

typedef struct {
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w; int mem;
} @X@_call;

typedef struct {
  @X@_call prep, qp, ex, me;
  casadi_int n_w, n_g;
  /* iterate (prep inputs) */
  casadi_real *w, *lam_g, *lam_x;
  /* prep outputs */
  const casadi_real *kkt, *f, *viol;
  /* expand outputs */
  const casadi_real *w_new, *lam_g_new, *lam_x_new, *ls;
  /* merit input / outputs */
  casadi_real *w_trial; const casadi_real *m_f, *m_v;
  /* best near-converged iterate */
  casadi_real *best_w, *best_lam_x, *best_lam_g;
  casadi_real *dz, *w_old, *lam_g_old, *lam_x_old;
  /* hot-started QP (see @X@_eqp) */
  casadi_int n_u, n_a;
  int hot;
  const casadi_real *qh, *qg, *qa, *qlba, *quba, *qlbx, *qubx;
  casadi_real *qx, *qlam_a, *qlam_x, *qcost;
  casadi_real *hw;  /* workspace */
  long long n_hot, n_hot_ok;
} @X@_loop;

static int @X@_setup_call(@X@_call* c, casadi_int n_in, casadi_int n_out, const casadi_real** in,
                          casadi_real** out,
                          int (*work)(casadi_int*, casadi_int*, casadi_int*, casadi_int*),
                          int (*checkout)(void)) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  if (work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 1;
  if (sz_arg < n_in) sz_arg = n_in;
  if (sz_res < n_out) sz_res = n_out;
  c->arg = (const casadi_real**) calloc(sz_arg, sizeof(casadi_real*));
  c->res = (casadi_real**) calloc(sz_res, sizeof(casadi_real*));
  c->iw = (casadi_int*) calloc(sz_iw > 0 ? sz_iw : 1, sizeof(casadi_int));
  c->w = (casadi_real*) calloc(sz_w > 0 ? sz_w : 1, sizeof(casadi_real));
  if (!c->arg || !c->res || !c->iw || !c->w) return 2;
  for (i = 0; i < n_in; ++i) c->arg[i] = in[i];
  for (i = 0; i < n_out; ++i) c->res[i] = out[i];
  c->mem = checkout();
  return c->mem < 0 ? 3 : 0;
}

static int @X@_eval(@X@_call* c, int (*f)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int)) {
  return f(c->arg, c->res, c->iw, c->w, c->mem);
}

static void @X@_free_call(@X@_call* c, void (*release)(int)) {
  if (c->mem >= 0) release(c->mem);
  c->mem = -1;
  free((void*) c->arg); free(c->res); free(c->iw); free(c->w);
  c->arg = 0; c->res = 0; c->iw = 0; c->w = 0;
}

/* Release the memory slots and buffers of a loop (the generated functions have
 * CASADI_MAX_NUM_THREADS slots each; a process can hold that many loops at once). */
CASADI_SYMBOL_EXPORT void @X@_free(void* handle) {
  @X@_loop* L = (@X@_loop*) handle;
  if (!L) return;
  @X@_free_call(&L->prep, @P@_release); @X@_free_call(&L->qp, @Q@_release);
  @X@_free_call(&L->ex, @E@_release); @X@_free_call(&L->me, @M@_release);
  @P@_decref(); @Q@_decref(); @E@_decref(); @M@_decref();
  free(L->dz); free(L->w_old); free(L->lam_g_old); free(L->lam_x_old); free(L->hw);
  free(L);
}

CASADI_SYMBOL_EXPORT void* @X@_new(const casadi_real** prep_in, casadi_real** prep_out,
                                   const casadi_real** qp_in, casadi_real** qp_out,
                                   const casadi_real** ex_in, casadi_real** ex_out,
                                   const casadi_real** me_in, casadi_real** me_out,
                                   casadi_real* best_w, casadi_real* best_lam_x, casadi_real* best_lam_g,
                                   const long long* idx) {
  /* idx: n_w, n_g, o_kkt, o_f, o_viol; QP inputs h, g, a, lba, uba, lbx, ubx; QP outputs x, cost,
   * lam_a, lam_x; n_u, n_a */
  @X@_loop* L = (@X@_loop*) calloc(1, sizeof(@X@_loop));
  if (!L) return 0;
  static int pinned = 0;
  if (!pinned) {
    /* one reference for the life of the process: CasADi's decref frees every memory slot when the
     * count reaches zero but keeps the released ones on its free list, which would hand them out again */
    @P@_incref(); @Q@_incref(); @E@_incref(); @M@_incref();
    pinned = 1;
  }
  @P@_incref(); @Q@_incref(); @E@_incref(); @M@_incref();
  L->n_w = (casadi_int) idx[0];
  L->n_g = (casadi_int) idx[1];
  L->prep.mem = L->qp.mem = L->ex.mem = L->me.mem = -1;
  if (@X@_setup_call(&L->prep, @P@_n_in(), @P@_n_out(), prep_in, prep_out, @P@_work, @P@_checkout)
      || @X@_setup_call(&L->qp, @Q@_n_in(), @Q@_n_out(), qp_in, qp_out, @Q@_work, @Q@_checkout)
      || @X@_setup_call(&L->ex, @E@_n_in(), @E@_n_out(), ex_in, ex_out, @E@_work, @E@_checkout)
      || @X@_setup_call(&L->me, @M@_n_in(), @M@_n_out(), me_in, me_out, @M@_work, @M@_checkout)) {
    @X@_free(L);
    return 0;
  }
  L->w = (casadi_real*) prep_in[0];
  L->lam_g = (casadi_real*) prep_in[2];
  L->lam_x = (casadi_real*) prep_in[3];
  L->kkt = prep_out[idx[2]];
  L->f = prep_out[idx[3]];
  L->viol = prep_out[idx[4]];
  L->w_new = ex_out[0]; L->lam_g_new = ex_out[1]; L->lam_x_new = ex_out[2]; L->ls = ex_out[3];
  L->w_trial = (casadi_real*) me_in[0]; L->m_f = me_out[0]; L->m_v = me_out[1];
  L->qh = qp_in[idx[5]]; L->qg = qp_in[idx[6]]; L->qa = qp_in[idx[7]]; L->qlba = qp_in[idx[8]];
  L->quba = qp_in[idx[9]]; L->qlbx = qp_in[idx[10]]; L->qubx = qp_in[idx[11]];
  L->qx = qp_out[idx[12]]; L->qcost = qp_out[idx[13]]; L->qlam_a = qp_out[idx[14]]; L->qlam_x = qp_out[idx[15]];
  L->n_u = (casadi_int) idx[16]; L->n_a = (casadi_int) idx[17]; L->hot = 0;
  L->best_w = best_w; L->best_lam_x = best_lam_x; L->best_lam_g = best_lam_g;
  L->dz = (casadi_real*) calloc(L->n_w, sizeof(casadi_real));
  L->w_old = (casadi_real*) calloc(L->n_w, sizeof(casadi_real));
  L->lam_x_old = (casadi_real*) calloc(L->n_w, sizeof(casadi_real));
  L->lam_g_old = (casadi_real*) calloc(L->n_g > 0 ? L->n_g : 1, sizeof(casadi_real));
  {
    casadi_int n = L->n_u, m = L->n_a;
    /* HFF, L factor, S, Y (n x m), vectors */
    L->hw = (casadi_real*) calloc(2 * n * n + 2 * m * m + n * m + 8 * (n + m) + 8, sizeof(casadi_real));
  }
  if (!L->dz || !L->w_old || !L->lam_x_old || !L->lam_g_old || !L->hw) { @X@_free(L); return 0; }
  return (void*) L;
}

/* In-place Cholesky of the leading n x n block of the column-major S (leading dimension ld);
 * returns 0 if not positive definite. Lower factor in the lower triangle. */
static int @X@_chol(casadi_real* S, casadi_int n, casadi_int ld) {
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

/* Solve L y = b (forward) and L' y = b (backward) in place, L from @X@_chol. */
static void @X@_fwd(const casadi_real* Lf, casadi_int n, casadi_int ld, casadi_real* b) {
  casadi_int i, k;
  for (i = 0; i < n; ++i) {
    double v = b[i];
    for (k = 0; k < i; ++k) v -= Lf[i + k * ld] * b[k];
    b[i] = v / Lf[i + i * ld];
  }
}
static void @X@_bwd(const casadi_real* Lf, casadi_int n, casadi_int ld, casadi_real* b) {
  casadi_int i, k;
  for (i = n - 1; i >= 0; --i) {
    double v = b[i];
    for (k = i + 1; k < n; ++k) v -= Lf[k + i * ld] * b[k];
    b[i] = v / Lf[i + i * ld];
  }
}

/* Hot-started QP: solve the QP's KKT system with the working set of the last QP's multipliers
 * (their signs: + upper bound active, - lower bound active) as equalities, then check the result
 * for primal feasibility of every other row and bound and the signs of the new multipliers. If
 * both hold it is the (unique: H is positive definite) solution of the convex QP and is written
 * to the QP's outputs, exactly what DAQP returns up to rounding; otherwise 0 is returned and the
 * caller solves the QP with DAQP. */
static int @X@_eqp(@X@_loop* L) {
  const casadi_int n = L->n_u, m = L->n_a;
  const casadi_real *H = L->qh, *g = L->qg, *A = L->qa;
  casadi_real *x = L->qx, *la = L->qlam_a, *lx = L->qlam_x;
  casadi_real *w = L->hw;
  casadi_real *HF = w; w += n * n;            /* H_FF, then its Cholesky factor */
  casadi_real *Y = w; w += n * m;             /* L^-1 A_WF' */
  casadi_real *S = w; w += m * m;             /* Y'Y, then its factor */
  casadi_real *r = w; w += n;                 /* rhs, then z, then x_F */
  casadi_real *mu = w; w += m;
  casadi_real *xb = w; w += n;                /* x (bound values on B) */
  casadi_int *F = (casadi_int*) (void*) w; w += n;   /* free variables */
  casadi_int *Wr = (casadi_int*) (void*) w; w += m;  /* working rows */
  signed char sx[64], sa[64];
  casadi_int nF = 0, nW = 0, i, j, k, a, b;
  if (n > 64 || m > 64) return 0;
  for (j = 0; j < n; ++j) {
    sx[j] = lx[j] > 0.0 ? 1 : (lx[j] < 0.0 ? -1 : 0);
    if (sx[j] > 0) { if (!isfinite(L->qubx[j])) return 0; xb[j] = L->qubx[j]; }
    else if (sx[j] < 0) { if (!isfinite(L->qlbx[j])) return 0; xb[j] = L->qlbx[j]; }
    else { xb[j] = 0.0; F[nF++] = j; }
  }
  for (i = 0; i < m; ++i) {
    sa[i] = la[i] > 0.0 ? 1 : (la[i] < 0.0 ? -1 : 0);
    if (sa[i] > 0 && !isfinite(L->quba[i])) return 0;
    if (sa[i] < 0 && !isfinite(L->qlba[i])) return 0;
    if (sa[i]) Wr[nW++] = i;
  }
  if (nW > nF) return 0;
  /* H_FF and r = -(g_F + H_FB x_B) */
  for (b = 0; b < nF; ++b) {
    casadi_int jb = F[b];
    for (a = 0; a < nF; ++a) HF[a + b * nF] = H[F[a] + jb * n];
  }
  for (a = 0; a < nF; ++a) {
    casadi_int ja = F[a];
    double v = g[ja];
    for (j = 0; j < n; ++j) if (sx[j]) v += H[ja + j * n] * xb[j];
    r[a] = -v;
  }
  if (!@X@_chol(HF, nF, nF)) return 0;
  @X@_fwd(HF, nF, nF, r);  /* z */
  for (k = 0; k < nW; ++k) {
    casadi_int row = Wr[k];
    casadi_real* y = Y + k * nF;
    for (a = 0; a < nF; ++a) y[a] = A[row + F[a] * m];
    @X@_fwd(HF, nF, nF, y);
  }
  for (k = 0; k < nW; ++k) {
    casadi_int row = Wr[k];
    double c = sa[row] > 0 ? L->quba[row] : L->qlba[row];
    for (j = 0; j < n; ++j) if (sx[j]) c -= A[row + j * m] * xb[j];
    double v = -c;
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
    if (!@X@_chol(S, nW, nW)) return 0;
    @X@_fwd(S, nW, nW, mu);
    @X@_bwd(S, nW, nW, mu);
    for (a = 0; a < nF; ++a) {
      double v = r[a];
      for (k = 0; k < nW; ++k) v -= Y[a + k * nF] * mu[k];
      r[a] = v;
    }
  }
  @X@_bwd(HF, nF, nF, r);  /* x_F */
  for (a = 0; a < nF; ++a) xb[F[a]] = r[a];
  /* dual signs of the working rows */
  for (k = 0; k < nW; ++k) {
    casadi_int row = Wr[k];
    if (L->qlba[row] == L->quba[row]) continue;
    if ((sa[row] > 0 && mu[k] < 0.0) || (sa[row] < 0 && mu[k] > 0.0)) return 0;
  }
  /* primal feasibility of the other rows and of the free variables (DAQP's tolerance, on rows
   * normalised by their norm) */
  for (i = 0; i < m; ++i) {
    if (sa[i]) continue;
    double v = 0.0, nrm = 0.0;
    for (j = 0; j < n; ++j) { v += A[i + j * m] * xb[j]; nrm += A[i + j * m] * A[i + j * m]; }
    double tol = 1e-10 * (nrm > 1.0 ? sqrt(nrm) : 1.0);
    if (v > L->quba[i] + tol || v < L->qlba[i] - tol) return 0;
  }
  for (a = 0; a < nF; ++a) {
    casadi_int ja = F[a];
    if (xb[ja] > L->qubx[ja] + 1e-10 || xb[ja] < L->qlbx[ja] - 1e-10) return 0;
  }
  /* multipliers of the fixed variables: -(H x + g + A_W' mu) on B, with the right signs */
  for (j = 0; j < n; ++j) {
    double v = 0.0;
    if (sx[j]) {
      v = g[j];
      for (i = 0; i < n; ++i) v += H[j + i * n] * xb[i];
      for (k = 0; k < nW; ++k) v += A[Wr[k] + j * m] * mu[k];
      v = -v;
      if (L->qlbx[j] != L->qubx[j] && ((sx[j] > 0 && v < 0.0) || (sx[j] < 0 && v > 0.0))) return 0;
    }
    lx[j] = v;
  }
  /* accepted: write x, lam_a, cost */
  double cost = 0.0;
  for (j = 0; j < n; ++j) {
    double hx = 0.0;
    for (i = 0; i < n; ++i) hx += H[j + i * n] * xb[i];
    cost += xb[j] * (0.5 * hx + g[j]);
    x[j] = xb[j];
  }
  for (i = 0; i < m; ++i) la[i] = 0.0;
  for (k = 0; k < nW; ++k) la[Wr[k]] = mu[k];
  L->qcost[0] = cost;
  return 1;
}

CASADI_SYMBOL_EXPORT void @X@_set_hot(void* handle, int on) { ((@X@_loop*) handle)->hot = on; }
CASADI_SYMBOL_EXPORT void @X@_hot_stats(void* handle, long long* out) {
  out[0] = ((@X@_loop*) handle)->n_hot; out[1] = ((@X@_loop*) handle)->n_hot_ok;
}

/* One Gauss-Newton SQP run from the iterate in the prep inputs; the same algorithm, operation for
 * operation, as SQPBackend._iterate / _line_search: the full step is tried by linearising there (prep
 * gives its merit terms), a rejected one is backtracked on the merit function.
 * opts: tol, stall_kkt; iopts: max_iter, stall_check, stall_iter, line_search.
 * out: iterations, last kkt, best_err (in/out). Returns the state code. */
CASADI_SYMBOL_EXPORT int @X@_run(void* handle, const double* opts, const long long* iopts, double* out) {
  @X@_loop* L = (@X@_loop*) handle;
  const double tol = opts[0], stall_kkt = opts[1];
  const long long max_iter = iopts[0], stall_check = iopts[1], stall_iter = iopts[2], line_search = iopts[3];
  casadi_int n_w = L->n_w, n_g = L->n_g, i, j, k;
  double best_err = out[2], err = INFINITY, nu = 0.0;
  double hf[5], hv[5];
  int nh = 0;
  long long it;
  if (@X@_eval(&L->prep, @P@)) { out[0] = 0.0; out[1] = NAN; out[2] = best_err; return 3; }
  for (it = 0; it <= max_iter; ++it) {
    err = L->kkt[3];
    if (err <= tol) { out[0] = (double) it; out[1] = err; out[2] = best_err; return 0; }
    if (err < best_err && err < 1e-2) {
      best_err = err;
      memcpy(L->best_w, L->w, n_w * sizeof(casadi_real));
      memcpy(L->best_lam_x, L->lam_x, n_w * sizeof(casadi_real));
      memcpy(L->best_lam_g, L->lam_g, n_g * sizeof(casadi_real));
    }
    if (it == max_iter || !isfinite(err)) break;
    if (stall_check && it == stall_iter && err > stall_kkt) {
      out[0] = (double) it; out[1] = err; out[2] = best_err; return 2;
    }
    if (L->hot) {
      ++L->n_hot;
      if (@X@_eqp(L)) ++L->n_hot_ok;
      else @X@_eval(&L->qp, @Q@);
    } else {
      @X@_eval(&L->qp, @Q@);
    }
    if (!isfinite(L->qcost[0])) { out[0] = (double) it; out[1] = err; out[2] = best_err; return 3; }
    @X@_eval(&L->ex, @E@);
    if (!line_search) {
      memcpy(L->w, L->w_new, n_w * sizeof(casadi_real));
      memcpy(L->lam_g, L->lam_g_new, n_g * sizeof(casadi_real));
      memcpy(L->lam_x, L->lam_x_new, n_w * sizeof(casadi_real));
      @X@_eval(&L->prep, @P@);
      continue;
    }
    /* line search (SQPBackend._line_search): full step tried by linearising there */
    double lam_max = L->ls[0], gdz = L->ls[1];
    double cand = 1.01 * lam_max + 1e-8;
    if (cand > nu) nu = cand;
    double v0 = L->viol[0];
    if (nh == 5) {
      for (k = 0; k < 4; ++k) { hf[k] = hf[k + 1]; hv[k] = hv[k + 1]; }
      nh = 4;
    }
    hf[nh] = L->f[0]; hv[nh] = v0; ++nh;
    double phi0 = hf[0] + nu * hv[0];
    for (k = 1; k < nh; ++k) { double phi = hf[k] + nu * hv[k]; if (phi > phi0) phi0 = phi; }
    double slope = gdz - nu * v0;
    if (slope > 0.0) slope = 0.0;
    memcpy(L->w_old, L->w, n_w * sizeof(casadi_real));
    memcpy(L->lam_g_old, L->lam_g, n_g * sizeof(casadi_real));
    memcpy(L->lam_x_old, L->lam_x, n_w * sizeof(casadi_real));
    memcpy(L->w, L->w_new, n_w * sizeof(casadi_real));
    memcpy(L->lam_g, L->lam_g_new, n_g * sizeof(casadi_real));
    memcpy(L->lam_x, L->lam_x_new, n_w * sizeof(casadi_real));
    @X@_eval(&L->prep, @P@);
    if (L->f[0] + nu * L->viol[0] <= phi0 + 1e-4 * slope) continue;
    double alpha = 1.0;
    for (i = 0; i < n_w; ++i) L->dz[i] = L->w_new[i] - L->w_old[i];
    for (j = 0; j < 20; ++j) {
      alpha *= 0.5;
      for (i = 0; i < n_w; ++i) { L->w_trial[i] = L->dz[i] * alpha; L->w_trial[i] += L->w_old[i]; }
      @X@_eval(&L->me, @M@);
      if (L->m_f[0] + nu * L->m_v[0] <= phi0 + 1e-4 * alpha * slope) break;
    }
    memcpy(L->w, L->w_trial, n_w * sizeof(casadi_real));
    for (i = 0; i < n_g; ++i) L->lam_g[i] = (L->lam_g_new[i] - L->lam_g_old[i]) * alpha + L->lam_g_old[i];
    for (i = 0; i < n_w; ++i) L->lam_x[i] = (L->lam_x_new[i] - L->lam_x_old[i]) * alpha + L->lam_x_old[i];
    @X@_eval(&L->prep, @P@);
  }
  out[0] = (double) max_iter; out[1] = err; out[2] = best_err;
  return 1;
}
"""


def loop_source(prefix: str, prep: str, qp: str, expand: str, merit: str) -> str:
    """The C loop for the generated functions of the given names (see :data:`LOOP_TEMPLATE`)."""
    return (
        LOOP_TEMPLATE.replace("@X@", prefix)
        .replace("@P@", prep)
        .replace("@Q@", qp)
        .replace("@E@", expand)
        .replace("@M@", merit)
    )


@dataclass(frozen=True)
class LoopResult:
    """Outcome of one C-loop run: ``state`` as in ``SQPBackend._iterate``, iterations, KKT, best error."""

    state: str
    iterations: int
    kkt: float
    best_err: float


_P = ctypes.c_void_p


def _pointers(arrays: Sequence[NDArray[np.float64]]) -> ctypes.Array[ctypes.c_void_p]:
    arr = (ctypes.c_void_p * max(len(arrays), 1))()
    for i, a in enumerate(arrays):
        arr[i] = a.ctypes.data
    return arr


class CompiledLoop:
    """ctypes binding of the C loop in the shared object ``so_path``.

    The buffers are those of a :class:`~kitempfc.solvers.sqp.condensing.CondensedQP` (they must stay
    alive and never be rebound, which ``CondensedQP`` guarantees); ``best`` are the
    arrays that receive the best near-converged iterate.
    """

    def __init__(
        self,
        so_path: str,
        prefix: str,
        buffers: dict[str, tuple[Sequence[NDArray[np.float64]], Sequence[NDArray[np.float64]]]],
        best: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
        indices: Sequence[int],
    ) -> None:
        self.ok = False
        self.reason = ""
        self._handle: int | None = None
        self._so_path, self._prefix = so_path, prefix
        try:
            self._lib = ctypes.CDLL(so_path)
            new = getattr(self._lib, f"{prefix}_new")
            self._free = getattr(self._lib, f"{prefix}_free")
            self._run = getattr(self._lib, f"{prefix}_run")
        except (OSError, AttributeError) as exc:
            self.reason = f"loading the compiled SQP loop from {so_path} failed: {exc}"
            return
        new.restype = _P
        new.argtypes = [_P] * 12
        self._free.restype = None
        self._free.argtypes = [_P]
        self._run.restype = ctypes.c_int
        self._run.argtypes = [_P, _P, _P, _P]
        self._set_hot = getattr(self._lib, f"{prefix}_set_hot")
        self._set_hot.restype = None
        self._set_hot.argtypes = [_P, ctypes.c_int]
        self._hot_stats = getattr(self._lib, f"{prefix}_hot_stats")
        self._hot_stats.restype = None
        self._hot_stats.argtypes = [_P, _P]
        self._keep: list[object] = [buffers, best]
        ptrs = []
        for key in ("prep", "qp", "expand", "merit"):
            ins, outs = buffers[key]
            ptrs += [_pointers(ins), _pointers(outs)]
        self._keep.append(ptrs)
        idx = np.asarray(indices, dtype=np.int64)
        self._keep.append(idx)
        handle = new(
            *[ctypes.cast(p, _P) for p in ptrs],
            best[0].ctypes.data,
            best[1].ctypes.data,
            best[2].ctypes.data,
            idx.ctypes.data,
        )
        if not handle:
            self.reason = (
                "setting up the compiled SQP loop failed (out of memory, or more than "
                "CASADI_MAX_NUM_THREADS = 64 loops alive in this process)"
            )
            return
        self._handle = int(handle)
        self.ok = True
        self._opts = np.zeros(2)
        self._iopts = np.zeros(4, dtype=np.int64)
        self._out = np.zeros(3)
        self._last_key: tuple[float, float, int, bool, int, bool] | None = None
        self._hot = False
        self._args = (
            ctypes.c_void_p(self._handle),
            ctypes.c_void_p(self._opts.ctypes.data),
            ctypes.c_void_p(self._iopts.ctypes.data),
            ctypes.c_void_p(self._out.ctypes.data),
        )

    def set_hot_start(self, on: bool) -> None:
        """Try the hot-started QP (working set of the previous QP) before DAQP in every iteration."""
        self._hot = bool(on)
        self._set_hot(ctypes.c_void_p(self._handle), int(self._hot))

    def hot_start_stats(self) -> tuple[int, int]:
        """``(attempts, accepted)`` of the hot-started QP since the loop was built."""
        out = np.zeros(2, dtype=np.int64)
        self._hot_stats(ctypes.c_void_p(self._handle), out.ctypes.data)
        return int(out[0]), int(out[1])

    def __del__(self) -> None:
        handle = getattr(self, "_handle", None)
        free = getattr(self, "_free", None)
        if handle and free is not None:
            self._handle = None
            # at interpreter shutdown ctypes may already be torn down; the OS frees the memory then
            with contextlib.suppress(Exception):
                free(ctypes.c_void_p(handle))

    def run(
        self,
        *,
        tol: float,
        max_iter: int,
        stall_check: bool,
        stall_iter: int,
        stall_kkt: float,
        line_search: bool,
        best_err: float,
        hot_start: bool | None = None,
    ) -> LoopResult:
        """Run the loop from the iterate in the ``prep`` inputs (written in place).

        ``hot_start`` switches the hot-started QP for this and later runs (``None``: unchanged).
        """
        if hot_start is not None and hot_start != self._hot:
            self.set_hot_start(hot_start)
        key = (tol, stall_kkt, max_iter, stall_check, stall_iter, line_search)
        if key != self._last_key:  # the options rarely change: write them only then
            self._opts[0] = tol
            self._opts[1] = stall_kkt
            self._iopts[0] = max_iter
            self._iopts[1] = int(stall_check)
            self._iopts[2] = stall_iter
            self._iopts[3] = int(line_search)
            self._last_key = key
        self._out[2] = best_err
        code = self._run(*self._args)
        out = self._out
        kkt = float(out[1])
        return LoopResult(
            STATES.get(code, "qp-failed"), int(out[0]), kkt if math.isfinite(kkt) else math.nan, float(out[2])
        )
