"""NLP solver back ends for the MPFC problem.

A back end takes a transcribed :class:`~kitempfc.problem.OCP` once and then
solves it many times for new parameters. The controller only sees the
:class:`Backend` protocol, so solvers (IPOPT, SQP variants, real-time
iterations) can be added in one place: register a factory in
:data:`BACKENDS` under the name used in :attr:`MPFCConfig.solver`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from ._casadi import SUCCESS_STATUSES, compile_nlpsol_oracle, make_nlpsol
from .codegen import COMPILE_MODES, CompileReport
from .errors import ConfigurationError, SolverError
from .problem import NU, NX, OCP, default_solver_options

_STALL_ITER = 10  # Gauss-Newton iterations after which a far-from-converged run is handed over
_STALL_KKT = 1e-3

__all__ = [
    "BACKENDS",
    "Backend",
    "BackendResult",
    "IpoptBackend",
    "RTIBackend",
    "SQPBackend",
    "auto_backend",
    "make_backend",
]


@dataclass(frozen=True)
class BackendResult:
    """Raw result of one NLP solve.

    Attributes
    ----------
    w : ndarray
        Primal iterate (stage-wise, see :class:`~kitempfc.problem.OCP`).
    lam_x, lam_g : ndarray
        Multipliers of the variable bounds and of the constraints.
    cost : float
        Objective value.
    success : bool
        Converged (status in the back end's success set and a finite iterate).
    status : str
        Back-end status string.
    iterations : int
        Iterations used.
    """

    w: NDArray[np.float64]
    lam_x: NDArray[np.float64]
    lam_g: NDArray[np.float64]
    cost: float
    success: bool
    status: str
    iterations: int


class Backend(Protocol):
    """What the controller needs from a solver back end."""

    name: str

    def solve(
        self,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        lam_x0: NDArray[np.float64] | None,
        lam_g0: NDArray[np.float64] | None,
    ) -> BackendResult:
        """Solve the NLP from the initial guess ``w0`` for parameters ``p``."""
        ...


class IpoptBackend:
    """IPOPT through ``casadi.nlpsol`` (the paper's solver).

    Options from ``config.solver_options`` are merged over
    :func:`~kitempfc.problem.default_solver_options`. With the (default) SX graph the
    NLP's oracle functions are compiled C (:func:`kitempfc._casadi.compile_nlpsol_oracle`,
    cached; the kitempfc key ``"compile"``: ``"auto"``/``"always"``/``"never"``, as for the
    SQP); the iterates are the same as interpreted, the solve ~1.8× faster.
    """

    name = "ipopt"

    def __init__(self, ocp: OCP) -> None:
        cfg = ocp.config
        opts = default_solver_options("ipopt", cfg.warm_start)
        opts.update(cfg.solver_options or {})
        compile_mode = opts.pop("compile", "auto")
        if compile_mode not in COMPILE_MODES:
            raise ConfigurationError(
                f"solver_options['compile'] for IPOPT must be one of {COMPILE_MODES}, got {compile_mode!r}"
            )
        self.ocp = ocp
        if cfg.graph == "SX":
            self.solver, self.compile_report = compile_nlpsol_oracle(
                "mpfc", "ipopt", ocp.nlp_dict(), opts, mode=compile_mode
            )
        else:  # an MX graph is the "as written" configuration: left to CasADi's virtual machine
            self.solver = make_nlpsol("mpfc", "ipopt", ocp.nlp_dict(), opts)
            self.compile_report = CompileReport("interpreted", reason="MX graph (not compiled)")
        self._use_duals = bool(cfg.warm_start)

    def solve(
        self,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        lam_x0: NDArray[np.float64] | None,
        lam_g0: NDArray[np.float64] | None,
    ) -> BackendResult:
        ocp = self.ocp
        args: dict[str, Any] = {
            "x0": w0,
            "p": p,
            "lbx": ocp.lbw,
            "ubx": ocp.ubw,
            "lbg": ocp.lbg,
            "ubg": ocp.ubg,
        }
        if self._use_duals and lam_x0 is not None and lam_g0 is not None:
            args["lam_x0"] = lam_x0
            args["lam_g0"] = lam_g0
        sol = self.solver(**args)
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        w = np.asarray(sol["x"], dtype=float).reshape(-1)
        finite = bool(np.all(np.isfinite(w)))
        return BackendResult(
            w=w,
            lam_x=np.asarray(sol["lam_x"], dtype=float).reshape(-1),
            lam_g=np.asarray(sol["lam_g"], dtype=float).reshape(-1),
            cost=float(sol["f"]) if finite else math.nan,
            success=bool(stats.get("success", False)) and status in SUCCESS_STATUSES and finite,
            status=status,
            iterations=int(stats.get("iter_count", -1)),
        )


class SQPBackend:
    """Full-step SQP on the condensed QP, compiled, converged to a KKT tolerance (``solver="sqp"``).

    See :mod:`kitempfc.sqp`. Options (``MPFCConfig.solver_options``) are the
    fields of :class:`~kitempfc.sqp.SQPOptions`. When the SQP does not reach
    ``tol`` within ``max_iter`` iterations (or a QP fails) from a warm start,
    the SQP is restarted from the same guess with the exact Hessian
    (``second_stage="exact"``, status ``"exact-hessian:Solve_Succeeded"``);
    if that does not converge either, the solve is repeated by IPOPT
    (``fallback="ipopt"``); the status then reads ``"ipopt-fallback:<IPOPT status>"``.

    Parameters
    ----------
    ocp : OCP
    condensed : CondensedQP, optional
        Share the compiled functions of another back end (RTI).
    second_stage : bool
        Allow the exact-Hessian second stage (if ``solver_options`` ask for it, the default).

    Attributes
    ----------
    n_fallbacks : int
        Number of solves handed to IPOPT so far.
    n_second_stage : int
        Number of warm-started solves that needed the exact-Hessian second stage
        (status ``"exact-hessian:Solve_Succeeded"`` when it converged).
    """

    name = "sqp"

    def __init__(self, ocp: OCP, *, condensed: Any = None, second_stage: bool = True) -> None:
        from .sqp import COLD_SQP_EXACT_ITER, COLD_SQP_GN_ITER, CondensedQP, SQPOptions

        self.ocp = ocp
        self.options = SQPOptions.from_mapping(ocp.config.solver_options, self.name)
        self._cold_sqp_iter = (COLD_SQP_GN_ITER, COLD_SQP_EXACT_ITER)
        if condensed is None:
            condensed = CondensedQP(
                ocp,
                self.options.hessian,
                regularization=self.options.regularization,
                compile=self.options.compile,
                c_loop=self.options.c_loop,
            )
        elif condensed.hessian != self.options.hessian:
            self.options = replace(self.options, hessian=condensed.hessian)
        self.qp = condensed
        self._use_duals = bool(ocp.config.warm_start)
        self._second: Any = None
        if second_stage and self.options.second_stage == "exact" and self.options.hessian == "gauss-newton":
            self._second = CondensedQP(
                ocp, "exact", regularization=self.options.regularization, compile=self.options.compile
            )
        self.n_second_stage = 0
        self._ipopt: IpoptBackend | None = None
        if self.options.fallback == "ipopt":  # built now, so that a fallback solve is not slowed by the build
            cfg = ocp.config
            self._ipopt = IpoptBackend(OCP(cfg.replace(solver="ipopt", solver_options={}), ocp.family))
        self.n_fallbacks = 0
        self.last_kkt = math.nan
        self._nu = 0.0
        self._merit_hist: list[tuple[float, float]] = []
        self._best_err = math.inf
        self._best_w = np.zeros(self.qp.n_w)
        self._best_lam_x = np.zeros(self.qp.n_w)
        self._best_lam_g = np.zeros(self.qp.n_g)
        self._u_idx = ocp.u_index.reshape(-1)
        self._u_lb = ocp.lbw[self._u_idx]
        self._u_ub = ocp.ubw[self._u_idx]

    @property
    def compile_report(self) -> Any:
        """:class:`~kitempfc.codegen.CompileReport` of the SQP functions."""
        return self.qp.report

    def _fallback(
        self,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        lam_x0: NDArray[np.float64] | None,
        lam_g0: NDArray[np.float64] | None,
        reason: str,
        iterations: int,
    ) -> BackendResult:
        if self.options.fallback == "none":
            qp = self.qp
            return BackendResult(
                w=qp.w.copy(),
                lam_x=qp.lam_x.copy(),
                lam_g=qp.lam_g.copy(),
                cost=float(qp.f[0]),
                success=False,
                status=reason,
                iterations=iterations,
            )
        if self._ipopt is None:  # pragma: no cover - built in __init__ when fallback == "ipopt"
            raise SolverError("IPOPT fallback requested but not built")
        self.n_fallbacks += 1
        if self._best_err < 1e-2 and self._use_duals:
            # the SQP got close: IPOPT warm started from its best iterate needs few iterations
            res = self._ipopt.solve(self._best_w, p, self._best_lam_x, self._best_lam_g)
            if not res.success:
                res = self._ipopt.solve(w0, p, lam_x0, lam_g0)
        else:
            res = self._ipopt.solve(w0, p, lam_x0, lam_g0)
        w = res.w.copy()
        w[self._u_idx] = np.clip(w[self._u_idx], self._u_lb, self._u_ub)  # IPOPT relaxes bounds by ~1e-8
        return BackendResult(
            w=w,
            lam_x=res.lam_x,
            lam_g=res.lam_g,
            cost=res.cost,
            success=res.success,
            status=f"ipopt-fallback:{res.status}",
            iterations=iterations + res.iterations,
        )

    def solve(
        self,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        lam_x0: NDArray[np.float64] | None,
        lam_g0: NDArray[np.float64] | None,
    ) -> BackendResult:
        opts = self.options
        warm = self._use_duals and lam_x0 is not None and lam_g0 is not None
        self._best_err = math.inf
        # cold_solver="sqp" needs the exact-Hessian stage; without it (RTI's re-initialisation, or
        # second_stage="none") the cold guesses go to IPOPT after cold_max_iter Gauss-Newton iterations
        cold_sqp = not warm and opts.cold_solver == "sqp" and self._second is not None
        max_iter = opts.max_iter if warm else (self._cold_sqp_iter[0] if cold_sqp else opts.cold_max_iter)
        # with a second stage to go to, a Gauss-Newton run that is still far from converged after
        # _STALL_ITER iterations (KKT residual > _STALL_KKT; the steps Gauss-Newton finishes are at
        # ~1e-5 there, linear rate ~0.3) hands over early instead of using all max_iter iterations
        stall = self._second is not None and warm
        state, it = self._iterate(
            self.qp, w0, p, lam_x0 if warm else None, lam_g0 if warm else None, max_iter, stall_check=stall
        )
        if state == "converged":
            return self._converged(self.qp, it, "Solve_Succeeded")
        second = self._second
        if second is not None and cold_sqp:
            # cold start: the exact Hessian continues from where Gauss-Newton got (from the guess
            # itself if that fails): 3x faster than restarting from the guess, and on 61 states as
            # often at the least cost found (see docs/performance.md)
            w_gn = self.qp.w.copy()
            for start in (w_gn, w0) if np.isfinite(w_gn).all() else (w0,):
                state2, it2 = self._iterate(second, start, p, None, None, self._cold_sqp_iter[1])
                it += it2
                if state2 == "converged":
                    return self._converged(second, it, "exact-hessian:Solve_Succeeded")
        elif second is not None and warm:
            # Gauss-Newton stalled (neglected curvature of (6d)): the exact Hessian from the same guess
            self.n_second_stage += 1
            state2, it2 = self._iterate(second, w0, p, lam_x0, lam_g0, opts.second_max_iter)
            it += it2
            if state2 == "converged":
                return self._converged(second, it, "exact-hessian:Solve_Succeeded")
        return self._fallback(w0, p, lam_x0, lam_g0, state, it)

    def _converged(self, qp: Any, iterations: int, status: str) -> BackendResult:
        w = qp.w.copy()
        # DAQP meets the input bounds to ~1e-12; return them exact (they are hard limits)
        u = w[self._u_idx]
        np.maximum(u, self._u_lb, out=u)  # np.clip, without its Python-level overhead
        np.minimum(u, self._u_ub, out=u)
        w[self._u_idx] = u
        return BackendResult(
            w=w,
            lam_x=qp.lam_x.copy(),
            lam_g=qp.lam_g.copy(),
            cost=float(qp.f[0]),
            success=True,
            status=status,
            iterations=iterations,
        )

    def _iterate(
        self,
        qp: Any,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        lam_x0: NDArray[np.float64] | None,
        lam_g0: NDArray[np.float64] | None,
        max_iter: int,
        *,
        stall_check: bool = False,
    ) -> tuple[str, int]:
        """SQP iterations on the condensed QP ``qp``; returns ``(state, iterations)``.

        ``state`` is ``"converged"``, ``"max-iter"``, ``"stalled"`` (``stall_check``: KKT residual
        still above ``_STALL_KKT`` after ``_STALL_ITER`` iterations) or ``"qp-failed"``.

        On return ``qp.w``, ``qp.lam_x``, ``qp.lam_g`` hold the last iterate; the best
        near-converged iterate (KKT residual < 1e-2) is kept for the IPOPT fallback.
        """
        qp.w[:] = w0
        qp.p[:] = p
        if lam_x0 is not None and lam_g0 is not None:
            qp.lam_x[:] = lam_x0
            qp.lam_g[:] = lam_g0
        else:
            qp.lam_x[:] = 0.0
            qp.lam_g[:] = 0.0
        exact = qp.hessian != "gauss-newton"  # may be indefinite: convexify
        if exact:
            qp.reset_convexify()  # each solve starts from the same state: no dependence on earlier solves
        line_search = self.options.line_search
        loop = qp.loop
        if loop is not None and self.options.c_loop:  # c_loop=False: the loop of a shared (RTI) QP stays unused
            # the same algorithm, compiled (kitempfc._cloop): one foreign call per solve
            r = loop.run(
                tol=self.options.tol,
                max_iter=max_iter,
                stall_check=stall_check,
                stall_iter=_STALL_ITER,
                stall_kkt=_STALL_KKT,
                line_search=line_search,
                best_err=self._best_err,
                # a cold start has no previous working set worth trying; without the hot start its
                # result does not depend on what the loop solved before (DAQP has no state)
                hot_start=self.options.qp_hot_start and lam_x0 is not None,
            )
            self.last_kkt = r.kkt
            # the best near-converged iterate only serves the fallback of an unconverged solve
            if r.state != "converged" and r.best_err < self._best_err:
                self._best_err = r.best_err
                np.copyto(self._best_w, qp.best_w)
                np.copyto(self._best_lam_x, qp.best_lam_x)
                np.copyto(self._best_lam_g, qp.best_lam_g)
            return r.state, r.iterations
        self._nu = 0.0
        self._merit_hist = []
        tol = self.options.tol
        kkt = qp.kkt
        prep, solve_qp, expand = qp.prep.eval, qp.qp.eval, qp.expand.eval
        err = math.inf
        prep()
        for it in range(max_iter + 1):
            err = float(kkt[3])
            if err <= tol:
                self.last_kkt = err
                return "converged", it
            if err < self._best_err and err < 1e-2:  # only a near-converged iterate helps the fallback
                self._best_err = err
                np.copyto(self._best_w, qp.w)
                np.copyto(self._best_lam_x, qp.lam_x)
                np.copyto(self._best_lam_g, qp.lam_g)
            if it == max_iter or not math.isfinite(err):
                break
            if stall_check and it == _STALL_ITER and err > _STALL_KKT:
                self.last_kkt = err
                return "stalled", it
            if exact:
                qp.convexify()
            solve_qp()
            if not math.isfinite(qp.qp_cost[0]):
                self.last_kkt = err
                return "qp-failed", it
            expand()
            if line_search:
                self._line_search(qp)  # leaves the accepted iterate linearised (prep evaluated)
            else:
                qp.w[:] = qp.w_new
                qp.lam_g[:] = qp.lam_g_new
                qp.lam_x[:] = qp.lam_x_new
                prep()
        self.last_kkt = err
        return "max-iter", max_iter

    def _line_search(self, qp: Any) -> float:
        """Non-monotone Armijo backtracking on the l1 merit ``f + nu |c|_1``; returns the step length.

        ``nu`` never decreases within a solve and exceeds the largest QP multiplier.
        The reference value is the largest merit of the last five iterates
        (Grippo-Lampariello-Lucidi), so full steps that increase the merit a little
        (Maratos effect of the nonlinear terminal constraints) are still accepted
        and the local convergence of the full-step SQP is kept. The full step is
        tried first, by linearising there (``prep``, which an accepted step needs
        anyway, gives its merit terms): close to a solution the search costs nothing
        extra. A rejected full step is backtracked on the merit function alone, and the
        accepted trial point is linearised. On return the iterate (``qp.w``, ``qp.lam_g``,
        ``qp.lam_x``) is the accepted point and the ``prep`` outputs belong to it.
        """
        lam_max, gdz = qp.ls_data.tolist()  # computed with the step by ``expand``
        self._nu = max(self._nu, 1.01 * lam_max + 1e-8)
        nu = self._nu
        v0 = float(qp.viol[0])
        hist = self._merit_hist
        hist.append((float(qp.f[0]), v0))
        if len(hist) > 5:
            del hist[0]
        phi0 = hist[0][0] + nu * hist[0][1]
        for f, v in hist[1:]:
            phi = f + nu * v
            if phi > phi0:
                phi0 = phi
        slope = min(gdz - nu * v0, 0.0)  # directional derivative of the merit along the SQP step
        np.copyto(qp.w_old, qp.w)
        np.copyto(qp.lam_g_old, qp.lam_g)
        np.copyto(qp.lam_x_old, qp.lam_x)
        qp.w[:] = qp.w_new
        qp.lam_g[:] = qp.lam_g_new
        qp.lam_x[:] = qp.lam_x_new
        qp.prep.eval()
        if qp.f[0] + nu * qp.viol[0] <= phi0 + 1e-4 * slope:
            return 1.0
        dz = qp.w_new - qp.w_old
        alpha = 1.0
        for _ in range(20):
            alpha *= 0.5
            np.multiply(dz, alpha, out=qp.w_trial)
            qp.w_trial += qp.w_old
            qp.merit.eval()
            if qp.merit_f[0] + nu * qp.merit_viol[0] <= phi0 + 1e-4 * alpha * slope:
                break
        qp.w[:] = qp.w_trial
        np.subtract(qp.lam_g_new, qp.lam_g_old, out=qp.lam_g)
        qp.lam_g *= alpha
        qp.lam_g += qp.lam_g_old
        np.subtract(qp.lam_x_new, qp.lam_x_old, out=qp.lam_x)
        qp.lam_x *= alpha
        qp.lam_x += qp.lam_x_old
        qp.prep.eval()
        return alpha


class RTIBackend:
    """Real-time iteration: one Gauss–Newton SQP iteration per sample (``solver="rti"``).

    Each :meth:`solve` is split into

    * **feedback**: the QP prepared at the previous sample is corrected for the
      new parameters ``p`` (measured state, wind, tether length, reel rate,
      sampled speed, path) through its precomputed first-order sensitivity
      ``d(QP data)/dp`` and solved; only ``u_0`` is needed to actuate;
    * **preparation** (for the next sample, after the feedback): the full
      primal step is expanded, shifted by one stage, and the next QP is
      linearised and condensed around it with the current parameters and the
      predicted next state.

    The result is *not* a converged NLP solution (``status="rti"``). On a cold
    start (no multipliers given, i.e. no previous plan) and when the path
    parameters change (:meth:`MPFController.set_path`, a jump rather than a
    small perturbation) the converged Gauss–Newton SQP is run instead
    (``status="rti-reinit:..."`` after a switch), so the iteration restarts
    from a KKT point; such a step counts entirely as feedback time. Times of the
    last call: :attr:`feedback_time`, :attr:`preparation_time` [s].
    """

    name = "rti"

    def __init__(self, ocp: OCP) -> None:
        from .sqp import CondensedQP, SQPOptions

        self.ocp = ocp
        opts = dict(ocp.config.solver_options or {})
        self.options = SQPOptions.from_mapping(opts, self.name)
        if self.options.hessian != "gauss-newton":
            raise ConfigurationError(f"solver 'rti' supports hessian='gauss-newton' only, got {self.options.hessian!r}")
        self.qp = CondensedQP(
            ocp,
            "gauss-newton",
            regularization=self.options.regularization,
            sensitivities=True,
            compile=self.options.compile,
        )
        # converged GN-SQP on the same compiled functions, for cold starts and path switches. Without
        # the exact-Hessian second stage: after the path switches of the pumping cycle it converged to
        # another local minimum than IPOPT, and RTI tracked the new path worse from there (RMS error of
        # the run +35 %, docs/performance.md); these steps are rare and not real-time iterations.
        self._init = SQPBackend(ocp, condensed=self.qp, second_stage=False)
        q, o = self.qp, self.qp.o
        po = q.prep.outputs
        n_p = ocp.layout.size
        self._w_u0 = np.zeros(NU)
        if self.qp.fb is None:  # pragma: no cover - built with sensitivities=True
            raise SolverError("RTI needs the feedback function of the condensed QP")
        self._fb = self.qp.fb
        if self.qp.m_update is None:  # pragma: no cover - built with sensitivities=True
            raise SolverError("RTI needs the m-update function of the condensed QP")
        self._mu = self.qp.m_update
        self._m = po[o["m"]]
        self._p_prep = np.zeros(n_p)
        self._prepared = False
        self._path_slice = ocp.layout.path
        N = ocp.config.horizon
        stride = NX + NU
        # shift of the stage-wise w by one stage: (x_k, u_k) <- (x_{k+1}, u_{k+1}); x_{N-1} <- x_N,
        # u_{N-1} kept, x_N repeated (its defect is corrected by the next QP)
        shift = np.arange(stride * N + NX)
        shift[: stride * (N - 1)] += stride
        shift[stride * (N - 1) : stride * (N - 1) + NX] = np.arange(stride * N, stride * N + NX)
        self._shift_w = shift
        self._x0_slice = ocp.layout.x0
        self._u_all = ocp.u_index.reshape(-1)
        self._u_lb = ocp.lbw[self._u_all]
        self._u_ub = ocp.ubw[self._u_all]
        self._u0 = ocp.u_index[0]
        self.feedback_time = math.nan
        self.preparation_time = math.nan

    @property
    def compile_report(self) -> Any:
        """:class:`~kitempfc.codegen.CompileReport` of the RTI functions."""
        return self.qp.report

    def prepare(self, w: NDArray[np.float64], p: NDArray[np.float64]) -> None:
        """Linearise and condense at ``(w, p)`` (preparation phase)."""
        q = self.qp
        q.w[:] = w
        q.p[:] = p
        q.prep.eval()
        fb_in = self._fb.inputs
        fb_in[1][:] = p
        fb_in[2][:] = q.gvec
        fb_in[3][:] = q.lbA
        fb_in[4][:] = q.ubA
        self._mu.inputs[2][:] = self._m  # m0
        self._p_prep[:] = p
        self._w_u0[:] = w[self._u0]
        self._prepared = True

    def ready(self, p: NDArray[np.float64]) -> bool:
        """Whether :meth:`solve` with multipliers given runs a real-time iteration for ``p``.

        True when a QP is prepared and the path parameters are those it was prepared
        with; the guess passed to :meth:`solve` is then not used (the iterate is the
        prepared, shifted one), so a caller need not build it.
        """
        path = self._path_slice
        return self._prepared and p[path].tobytes() == self._p_prep[path].tobytes()

    def feedback(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Correct the prepared QP for ``p``, solve it, return the applied input ``u_0`` (feedback phase).

        Two compiled calls: the first-order update of the QP vectors (written in place into
        the QP's inputs) and the QP itself.
        """
        fb = self._fb
        fb.inputs[0][:] = p
        fb.eval()
        self.qp.qp.eval()
        return self._w_u0 + self.qp.qp_x[:NU]

    def solve(
        self,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        lam_x0: NDArray[np.float64] | None,
        lam_g0: NDArray[np.float64] | None,
    ) -> BackendResult:
        q = self.qp
        path = self._path_slice
        cold = lam_x0 is None or lam_g0 is None or not self._prepared
        if cold or p[path].tobytes() != self._p_prep[path].tobytes():
            # cold start, or a path switch (a jump, not a small perturbation): converge first
            t0 = time.perf_counter()
            res = self._init.solve(w0, p, lam_x0, lam_g0)
            t1 = time.perf_counter()
            self._prepare_next(res.w, p)
            self.feedback_time = t1 - t0  # the input is known only after the converged solve
            self.preparation_time = time.perf_counter() - t1
            if not cold:
                res = replace(res, status=f"rti-reinit:{res.status}")
            return res
        t0 = time.perf_counter()
        self._fb.inputs[0][:] = p  # feedback phase, as in :meth:`feedback` (u_0 is read from w below)
        self._fb.eval()
        q.qp.eval()
        t1 = time.perf_counter()
        ok = math.isfinite(q.qp_cost[0])
        # expansion of the full step (m corrected for p as well), then the next preparation
        self._mu.eval()
        q.expand.eval()
        w = q.w_new.copy()
        w[self._x0_slice] = p[self._x0_slice]
        # the QP meets the input bounds to its tolerance (~1e-9); make them exact
        u = w[self._u_all]
        np.maximum(u, self._u_lb, out=u)  # np.clip, without its Python-level overhead
        np.minimum(u, self._u_ub, out=u)
        w[self._u_all] = u
        res = BackendResult(
            w=w,
            lam_x=q.lam_x_new.copy(),
            lam_g=q.lam_g_new.copy(),
            cost=math.nan,
            success=ok,
            status="rti" if ok else "rti-qp-failed",
            iterations=1,
        )
        if ok:
            self._prepare_next(w, p)
        else:
            self._prepared = False
        t2 = time.perf_counter()
        self.feedback_time = t1 - t0
        self.preparation_time = t2 - t1
        return res

    def _prepare_next(self, w: NDArray[np.float64], p: NDArray[np.float64]) -> None:
        ws = w[self._shift_w]
        x0 = self._x0_slice
        p_next = p.copy()
        p_next[x0] = ws[0:NX]  # predicted state at the next sample
        self.prepare(ws, p_next)


def auto_backend(ocp: OCP) -> Backend:
    """The default back end (``solver="auto"``).

    :class:`SQPBackend` (converged, fast), unless ``solver_options`` contains
    IPOPT options (``"ipopt.*"`` keys), which select :class:`IpoptBackend`.
    """
    opts = ocp.config.solver_options or {}
    if any(str(k).startswith("ipopt.") for k in opts):
        return IpoptBackend(ocp)
    return SQPBackend(ocp)


#: Registry: solver name -> factory ``(ocp) -> Backend``.
BACKENDS: dict[str, Callable[[OCP], Backend]] = {
    "auto": auto_backend,
    "ipopt": IpoptBackend,
    "sqp": SQPBackend,
    "rti": RTIBackend,
}


def make_backend(ocp: OCP) -> Backend:
    """Create the back end named by ``ocp.config.solver``."""
    name = ocp.config.solver
    try:
        factory = BACKENDS[name]
    except KeyError:
        raise ConfigurationError(f"unknown solver {name!r}; available: {', '.join(sorted(BACKENDS))}") from None
    return factory(ocp)
