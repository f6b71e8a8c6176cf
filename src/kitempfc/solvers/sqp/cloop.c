/* kitempfc: the Gauss-Newton SQP loop of kitempfc.solvers.sqp.iteration, in C.
 *
 * Appended to CasADi's generated code of the SQP functions (same translation unit) by
 * kitempfc.solvers.sqp.compiled and called through ctypes (kitempfc.solvers.sqp.cloop), one call
 * per solve. The names of the generated functions come as preprocessor macros:
 *   KMPFC_LOOP    prefix of the exported symbols (KMPFC_LOOP_new, ..._run, ...)
 *   KMPFC_PREP    linearisation + condensing       KMPFC_QP      the DAQP QP
 *   KMPFC_EXPAND  dual recovery + primal update    KMPFC_MERIT   merit terms at a trial point
 * cloop_hotqp.c (the hot-started QP) precedes this file in the translation unit.
 * The structs below are the ABI with Python (mirrored by ctypes.Structure classes in cloop.py,
 * whose sizes are checked against KMPFC_LOOP_sizeof at load): change both together.
 *
 * The loop performs the same floating-point operations in the same order as the Python loop
 * (the functions it calls are the same generated code), so both give the same iterates.
 */
#if !defined(KMPFC_LOOP) || !defined(KMPFC_PREP) || !defined(KMPFC_QP) || !defined(KMPFC_EXPAND) \
    || !defined(KMPFC_MERIT)
#error "define KMPFC_LOOP, KMPFC_PREP, KMPFC_QP, KMPFC_EXPAND and KMPFC_MERIT"
#endif

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define KL_CAT_(a, b) a##b
#define KL_CAT(a, b) KL_CAT_(a, b)
#define KL_API(name) KL_CAT(KMPFC_LOOP, name)
#define KL_FN(f, suffix) KL_CAT(f, suffix)

/* Set-up of a loop: the buffers of the four functions and where the loop finds its data. */
typedef struct {
  /* argument / result pointer arrays of the generated functions, in their input / output order */
  const casadi_real **prep_in;
  casadi_real **prep_out;
  const casadi_real **qp_in;
  casadi_real **qp_out;
  const casadi_real **expand_in;
  casadi_real **expand_out;
  const casadi_real **merit_in;
  casadi_real **merit_out;
  /* receive the best near-converged iterate (KKT residual < 1e-2) */
  casadi_real *best_w, *best_lam_x, *best_lam_g;
  /* sizes: primal and constraint vectors of the NLP, QP variables and rows */
  long long n_w, n_g, n_u, n_a;
  /* positions of the prep outputs the loop reads */
  long long prep_kkt, prep_f, prep_viol;
  /* positions of the QP inputs and outputs */
  long long qp_h, qp_g, qp_a, qp_lba, qp_uba, qp_lbx, qp_ubx;
  long long qp_x, qp_cost, qp_lam_a, qp_lam_x;
} kmpfc_loop_setup;

/* Options of one run (SQPOptions and the back end's choices for this solve). */
typedef struct {
  double tol, stall_kkt;
  double best_err; /* the best KKT residual so far (an iterate is stored only if it improves on it) */
  long long max_iter, stall_iter;
  long long stall_check, line_search, hot_start; /* 0 / 1 */
} kmpfc_loop_options;

/* Outcome of one run; the hot-start counters are cumulative over the life of the loop. */
typedef struct {
  long long state; /* 0 converged, 1 max-iter, 2 stalled, 3 qp-failed */
  long long iterations;
  double kkt, best_err;
  long long hot_attempts, hot_accepted;
} kmpfc_loop_result;

typedef int (*kl_eval_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);
typedef int (*kl_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);

/* One generated function with its work arrays and memory slot. */
typedef struct {
  const casadi_real **arg;
  casadi_real **res;
  casadi_int *iw;
  casadi_real *w;
  int mem;
} kl_call;

typedef struct {
  kl_call prep, qp, ex, me;
  casadi_int n_w, n_g, n_u, n_a;
  /* iterate (prep inputs) and the prep outputs read */
  casadi_real *w, *lam_g, *lam_x;
  const casadi_real *kkt, *f, *viol;
  /* expand outputs */
  const casadi_real *w_new, *lam_g_new, *lam_x_new, *ls;
  /* merit input and outputs */
  casadi_real *w_trial;
  const casadi_real *m_f, *m_v;
  casadi_real *best_w, *best_lam_x, *best_lam_g;
  casadi_real *dz, *w_old, *lam_g_old, *lam_x_old;
  /* the QP (data: prep outputs; results: QP outputs) and the hot start (cloop_hotqp.c) */
  kl_qp qp_view;
  kl_hot hot;
  casadi_real *hw; /* hot-start workspace */
  long long n_hot, n_hot_ok;
} kl_loop;

static int kl_setup_call(kl_call *c, casadi_int n_in, casadi_int n_out, const casadi_real **in, casadi_real **out,
                         kl_work_fn work, int (*checkout)(void)) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i;
  if (work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 1;
  if (sz_arg < n_in) sz_arg = n_in;
  if (sz_res < n_out) sz_res = n_out;
  c->arg = (const casadi_real **)calloc((size_t)sz_arg, sizeof(casadi_real *));
  c->res = (casadi_real **)calloc((size_t)sz_res, sizeof(casadi_real *));
  c->iw = (casadi_int *)calloc(sz_iw > 0 ? (size_t)sz_iw : 1, sizeof(casadi_int));
  c->w = (casadi_real *)calloc(sz_w > 0 ? (size_t)sz_w : 1, sizeof(casadi_real));
  if (!c->arg || !c->res || !c->iw || !c->w) return 2;
  for (i = 0; i < n_in; ++i) c->arg[i] = in[i];
  for (i = 0; i < n_out; ++i) c->res[i] = out[i];
  c->mem = checkout();
  return c->mem < 0 ? 3 : 0;
}

static int kl_eval(kl_call *c, kl_eval_fn f) { return f(c->arg, c->res, c->iw, c->w, c->mem); }

static void kl_free_call(kl_call *c, void (*release)(int)) {
  if (c->mem >= 0) release(c->mem);
  c->mem = -1;
  free((void *)c->arg);
  free(c->res);
  free(c->iw);
  free(c->w);
  c->arg = 0;
  c->res = 0;
  c->iw = 0;
  c->w = 0;
}

/* Memory slots. Each generated function has CASADI_MAX_NUM_THREADS memory slots; a loop checks
 * one out of each of its four functions, so a process can hold that many loops at once (one
 * more fails in KMPFC_LOOP_new, and Python falls back to its loop). Every loop holds a reference
 * (incref/decref) so that the functions' memory exists while it is alive. One further reference
 * is taken by the first loop and never returned: when CasADi's reference count reaches zero,
 * decref frees the memory of every slot but keeps the released slots on its free list, and a
 * later checkout would hand out a freed slot. */
CASADI_SYMBOL_EXPORT void KL_API(_free)(void *handle) {
  kl_loop *L = (kl_loop *)handle;
  if (!L) return;
  kl_free_call(&L->prep, KL_FN(KMPFC_PREP, _release));
  kl_free_call(&L->qp, KL_FN(KMPFC_QP, _release));
  kl_free_call(&L->ex, KL_FN(KMPFC_EXPAND, _release));
  kl_free_call(&L->me, KL_FN(KMPFC_MERIT, _release));
  KL_FN(KMPFC_PREP, _decref)();
  KL_FN(KMPFC_QP, _decref)();
  KL_FN(KMPFC_EXPAND, _decref)();
  KL_FN(KMPFC_MERIT, _decref)();
  free(L->dz);
  free(L->w_old);
  free(L->lam_g_old);
  free(L->lam_x_old);
  free(L->hw);
  free(L);
}

static void kl_incref_all(void) {
  KL_FN(KMPFC_PREP, _incref)();
  KL_FN(KMPFC_QP, _incref)();
  KL_FN(KMPFC_EXPAND, _incref)();
  KL_FN(KMPFC_MERIT, _incref)();
}

static int kl_setup_calls(kl_loop *L, const kmpfc_loop_setup *s) {
  L->prep.mem = L->qp.mem = L->ex.mem = L->me.mem = -1;
  return kl_setup_call(&L->prep, KL_FN(KMPFC_PREP, _n_in)(), KL_FN(KMPFC_PREP, _n_out)(), s->prep_in, s->prep_out,
                       KL_FN(KMPFC_PREP, _work), KL_FN(KMPFC_PREP, _checkout))
         || kl_setup_call(&L->qp, KL_FN(KMPFC_QP, _n_in)(), KL_FN(KMPFC_QP, _n_out)(), s->qp_in, s->qp_out,
                          KL_FN(KMPFC_QP, _work), KL_FN(KMPFC_QP, _checkout))
         || kl_setup_call(&L->ex, KL_FN(KMPFC_EXPAND, _n_in)(), KL_FN(KMPFC_EXPAND, _n_out)(), s->expand_in,
                          s->expand_out, KL_FN(KMPFC_EXPAND, _work), KL_FN(KMPFC_EXPAND, _checkout))
         || kl_setup_call(&L->me, KL_FN(KMPFC_MERIT, _n_in)(), KL_FN(KMPFC_MERIT, _n_out)(), s->merit_in,
                          s->merit_out, KL_FN(KMPFC_MERIT, _work), KL_FN(KMPFC_MERIT, _checkout));
}

/* Size of the ABI structs (0 setup, 1 options, 2 result), for the check at load. */
CASADI_SYMBOL_EXPORT long long KL_API(_sizeof)(int which) {
  switch (which) {
    case 0: return (long long)sizeof(kmpfc_loop_setup);
    case 1: return (long long)sizeof(kmpfc_loop_options);
    case 2: return (long long)sizeof(kmpfc_loop_result);
    default: return -1;
  }
}

/* A new loop on the buffers of s (which must outlive it); NULL if out of memory or memory slots. */
CASADI_SYMBOL_EXPORT void *KL_API(_new)(const kmpfc_loop_setup *s) {
  static int pinned = 0;
  kl_loop *L;
  casadi_int n, m;
  if (!s || s->n_w <= 0 || s->n_u <= 0 || s->n_g < 0 || s->n_a < 0) return 0;
  L = (kl_loop *)calloc(1, sizeof(kl_loop));
  if (!L) return 0;
  if (!pinned) {
    kl_incref_all(); /* the reference for the life of the process (see above) */
    pinned = 1;
  }
  kl_incref_all();
  if (kl_setup_calls(L, s)) {
    KL_API(_free)(L);
    return 0;
  }
  L->n_w = (casadi_int)s->n_w;
  L->n_g = (casadi_int)s->n_g;
  L->n_u = n = (casadi_int)s->n_u;
  L->n_a = m = (casadi_int)s->n_a;
  L->w = (casadi_real *)s->prep_in[0];
  L->lam_g = (casadi_real *)s->prep_in[2];
  L->lam_x = (casadi_real *)s->prep_in[3];
  L->kkt = s->prep_out[s->prep_kkt];
  L->f = s->prep_out[s->prep_f];
  L->viol = s->prep_out[s->prep_viol];
  L->w_new = s->expand_out[0];
  L->lam_g_new = s->expand_out[1];
  L->lam_x_new = s->expand_out[2];
  L->ls = s->expand_out[3];
  L->w_trial = (casadi_real *)s->merit_in[0];
  L->m_f = s->merit_out[0];
  L->m_v = s->merit_out[1];
  L->qp_view.n = n;
  L->qp_view.m = m;
  L->qp_view.H = s->qp_in[s->qp_h];
  L->qp_view.g = s->qp_in[s->qp_g];
  L->qp_view.A = s->qp_in[s->qp_a];
  L->qp_view.lba = s->qp_in[s->qp_lba];
  L->qp_view.uba = s->qp_in[s->qp_uba];
  L->qp_view.lbx = s->qp_in[s->qp_lbx];
  L->qp_view.ubx = s->qp_in[s->qp_ubx];
  L->qp_view.x = s->qp_out[s->qp_x];
  L->qp_view.cost = s->qp_out[s->qp_cost];
  L->qp_view.lam_a = s->qp_out[s->qp_lam_a];
  L->qp_view.lam_x = s->qp_out[s->qp_lam_x];
  L->best_w = s->best_w;
  L->best_lam_x = s->best_lam_x;
  L->best_lam_g = s->best_lam_g;
  L->dz = (casadi_real *)calloc((size_t)L->n_w, sizeof(casadi_real));
  L->w_old = (casadi_real *)calloc((size_t)L->n_w, sizeof(casadi_real));
  L->lam_x_old = (casadi_real *)calloc((size_t)L->n_w, sizeof(casadi_real));
  L->lam_g_old = (casadi_real *)calloc(L->n_g > 0 ? (size_t)L->n_g : 1, sizeof(casadi_real));
  L->hw = (casadi_real *)calloc(kl_hot_work_size(n, m), sizeof(casadi_real));
  if (!L->dz || !L->w_old || !L->lam_x_old || !L->lam_g_old || !L->hw) {
    KL_API(_free)(L);
    return 0;
  }
  kl_hot_init(&L->hot, n, m, L->hw);
  return (void *)L;
}

/* The QP step of an iteration: the hot start if asked for, DAQP if it is not asked for or rejects. */
static void kl_solve_qp(kl_loop *L, long long hot_start) {
  if (hot_start) {
    ++L->n_hot;
    if (kl_hot_qp(&L->qp_view, &L->hot)) {
      ++L->n_hot_ok;
      return;
    }
  }
  L->qp_view.x[0] = NAN; /* a QP that fails leaves its output as the previous QP wrote it */
  if (kl_eval(&L->qp, KMPFC_QP)) L->qp_view.cost[0] = NAN;
}

/* Whether the QP data are usable (iteration.qp_data_finite): finite H, g, A; bounds not NaN. */
static int kl_qp_data_finite(const kl_qp *q) {
  casadi_int i;
  for (i = 0; i < q->n * q->n; ++i)
    if (!isfinite(q->H[i])) return 0;
  for (i = 0; i < q->n; ++i)
    if (!isfinite(q->g[i]) || isnan(q->lbx[i]) || isnan(q->ubx[i])) return 0;
  for (i = 0; i < q->m * q->n; ++i)
    if (!isfinite(q->A[i])) return 0;
  for (i = 0; i < q->m; ++i)
    if (isnan(q->lba[i]) || isnan(q->uba[i])) return 0;
  return 1;
}

/* The QP of the current buffers, for tests: mode 0 DAQP, 1 the hot start alone (returns whether
 * it accepted; the QP outputs hold the last QP's multipliers as its working set), 2 what an
 * iteration does (hot start, then DAQP if rejected). */
CASADI_SYMBOL_EXPORT int KL_API(_solve_qp)(void *handle, int mode) {
  kl_loop *L = (kl_loop *)handle;
  if (mode == 1) return kl_hot_qp(&L->qp_view, &L->hot);
  if (mode == 2) {
    kl_solve_qp(L, 1);
    return 1;
  }
  return kl_eval(&L->qp, KMPFC_QP) == 0;
}

static void kl_finish(kmpfc_loop_result *out, const kl_loop *L, long long state, long long it, double err,
                      double best_err) {
  out->state = state;
  out->iterations = it;
  out->kkt = err;
  out->best_err = best_err;
  out->hot_attempts = L->n_hot;
  out->hot_accepted = L->n_hot_ok;
}

/* State of the non-monotone line search within one run. */
typedef struct {
  double nu, hf[5], hv[5];
  int nh;
} kl_merit;

/* Line search (iteration.line_search): the full step is tried by linearising there (prep gives its
 * merit terms), a rejected one is backtracked on the merit function and the accepted point is
 * linearised. On return the iterate is the accepted point and the prep outputs belong to it. */
static void kl_line_search(kl_loop *L, kl_merit *ms) {
  const casadi_int n_w = L->n_w, n_g = L->n_g;
  const double lam_max = L->ls[0], gdz = L->ls[1];
  const double cand = 1.01 * lam_max + 1e-8;
  double v0, phi0, slope, alpha;
  casadi_int i, j, k;
  if (cand > ms->nu) ms->nu = cand;
  v0 = L->viol[0];
  if (ms->nh == 5) {
    for (k = 0; k < 4; ++k) {
      ms->hf[k] = ms->hf[k + 1];
      ms->hv[k] = ms->hv[k + 1];
    }
    ms->nh = 4;
  }
  ms->hf[ms->nh] = L->f[0];
  ms->hv[ms->nh] = v0;
  ++ms->nh;
  phi0 = ms->hf[0] + ms->nu * ms->hv[0];
  for (k = 1; k < ms->nh; ++k) {
    double phi = ms->hf[k] + ms->nu * ms->hv[k];
    if (phi > phi0) phi0 = phi;
  }
  slope = gdz - ms->nu * v0;
  if (slope > 0.0) slope = 0.0;
  memcpy(L->w_old, L->w, (size_t)n_w * sizeof(casadi_real));
  memcpy(L->lam_g_old, L->lam_g, (size_t)n_g * sizeof(casadi_real));
  memcpy(L->lam_x_old, L->lam_x, (size_t)n_w * sizeof(casadi_real));
  memcpy(L->w, L->w_new, (size_t)n_w * sizeof(casadi_real));
  memcpy(L->lam_g, L->lam_g_new, (size_t)n_g * sizeof(casadi_real));
  memcpy(L->lam_x, L->lam_x_new, (size_t)n_w * sizeof(casadi_real));
  kl_eval(&L->prep, KMPFC_PREP);
  if (L->f[0] + ms->nu * L->viol[0] <= phi0 + 1e-4 * slope) return;
  alpha = 1.0;
  for (i = 0; i < n_w; ++i) L->dz[i] = L->w_new[i] - L->w_old[i];
  for (j = 0; j < 20; ++j) {
    alpha *= 0.5;
    for (i = 0; i < n_w; ++i) {
      L->w_trial[i] = L->dz[i] * alpha;
      L->w_trial[i] += L->w_old[i];
    }
    kl_eval(&L->me, KMPFC_MERIT);
    if (L->m_f[0] + ms->nu * L->m_v[0] <= phi0 + 1e-4 * alpha * slope) break;
  }
  memcpy(L->w, L->w_trial, (size_t)n_w * sizeof(casadi_real));
  for (i = 0; i < n_g; ++i) L->lam_g[i] = (L->lam_g_new[i] - L->lam_g_old[i]) * alpha + L->lam_g_old[i];
  for (i = 0; i < n_w; ++i) L->lam_x[i] = (L->lam_x_new[i] - L->lam_x_old[i]) * alpha + L->lam_x_old[i];
  kl_eval(&L->prep, KMPFC_PREP);
}

/* One Gauss-Newton SQP run from the iterate in the prep inputs (written in place): the same
 * algorithm, operation for operation, as iteration.python_iterations / line_search. Returns the
 * state code (also in out->state). */
CASADI_SYMBOL_EXPORT int KL_API(_run)(void *handle, const kmpfc_loop_options *opts, kmpfc_loop_result *out) {
  kl_loop *L = (kl_loop *)handle;
  const casadi_int n_w = L->n_w, n_g = L->n_g;
  const long long max_iter = opts->max_iter;
  double best_err = opts->best_err, err = INFINITY;
  kl_merit ms;
  long long it;
  memset(&ms, 0, sizeof ms);
  if (kl_eval(&L->prep, KMPFC_PREP)) {
    kl_finish(out, L, 3, 0, NAN, best_err);
    return 3;
  }
  for (it = 0; it <= max_iter; ++it) {
    err = L->kkt[3];
    if (err <= opts->tol) {
      kl_finish(out, L, 0, it, err, best_err);
      return 0;
    }
    if (err < best_err && err < 1e-2) {
      best_err = err;
      memcpy(L->best_w, L->w, (size_t)n_w * sizeof(casadi_real));
      memcpy(L->best_lam_x, L->lam_x, (size_t)n_w * sizeof(casadi_real));
      memcpy(L->best_lam_g, L->lam_g, (size_t)n_g * sizeof(casadi_real));
    }
    if (it == max_iter || !isfinite(err)) break;
    if (opts->stall_check && it == opts->stall_iter && err > opts->stall_kkt) {
      kl_finish(out, L, 2, it, err, best_err);
      return 2;
    }
    if (!kl_qp_data_finite(&L->qp_view)) {
      kl_finish(out, L, 3, it, err, best_err);
      return 3;
    }
    kl_solve_qp(L, opts->hot_start);
    if (!isfinite(L->qp_view.cost[0]) || !isfinite(L->qp_view.x[0])) {
      kl_finish(out, L, 3, it, err, best_err);
      return 3;
    }
    kl_eval(&L->ex, KMPFC_EXPAND);
    if (opts->line_search) {
      kl_line_search(L, &ms);
    } else {
      memcpy(L->w, L->w_new, (size_t)n_w * sizeof(casadi_real));
      memcpy(L->lam_g, L->lam_g_new, (size_t)n_g * sizeof(casadi_real));
      memcpy(L->lam_x, L->lam_x_new, (size_t)n_w * sizeof(casadi_real));
      kl_eval(&L->prep, KMPFC_PREP);
    }
  }
  kl_finish(out, L, 1, max_iter, err, best_err);
  return 1;
}
