"""The converged SQP back end: Gauss–Newton iterations, line search, exact-Hessian stage, IPOPT fallback."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...errors import ConfigurationError
from ...ocp import OCP
from ..base import BackendResult
from ..ipopt import IpoptBackend, IpoptOptions
from .condensing import CondensedQP
from .options import SQPOptions

__all__ = ["SQPBackend"]


class SQPBackend:
    """Full-step SQP on the condensed QP, compiled, converged to a KKT tolerance (``solver=SQPOptions()``).

    See :mod:`kitempfc.solvers.sqp.condensing` and :class:`~kitempfc.solvers.sqp.options.SQPOptions`.
    When the SQP does not reach ``tol`` within ``max_iter`` iterations (or a QP fails) from a warm start,
    the SQP is restarted from the same guess with the exact Hessian
    (``second_stage="exact"``, status ``"exact-hessian:Solve_Succeeded"``);
    if that does not converge either, the solve is repeated by IPOPT
    (``fallback="ipopt"``); the status then reads ``"ipopt-fallback:<IPOPT status>"``.

    Parameters
    ----------
    ocp : OCP
    options : SQPOptions, optional
        Default :class:`SQPOptions` ().
    condensed : CondensedQP, optional
        Share the compiled functions of another back end (RTI).
    second_stage : bool
        Allow the exact-Hessian second stage (if ``options.second_stage`` asks for it, the default).

    Attributes
    ----------
    n_fallbacks : int
        Number of solves handed to IPOPT so far (the IPOPT back end, on the same
        transcription, is built at the first of them).
    n_second_stage : int
        Number of warm-started solves that needed the exact-Hessian second stage
        (status ``"exact-hessian:Solve_Succeeded"`` when it converged).
    """

    name = "sqp"

    def __init__(
        self,
        ocp: OCP,
        options: SQPOptions | None = None,
        *,
        condensed: CondensedQP | None = None,
        second_stage: bool = True,
    ) -> None:
        self.ocp = ocp
        self.options = options if options is not None else SQPOptions()
        if not isinstance(self.options, SQPOptions):
            raise ConfigurationError(f"SQPBackend needs SQPOptions, got {type(self.options).__name__}")
        self._cold_sqp_iter = (self.options.cold_gn_iter, self.options.cold_exact_iter)
        if condensed is None:
            condensed = CondensedQP(
                ocp,
                self.options.hessian,
                regularization=self.options.regularization,
                compile=self.options.compile,
                c_loop=self.options.c_loop,
                qp_primal_tol=self.options.qp_primal_tol,
            )
        elif condensed.hessian != self.options.hessian:
            self.options = replace(self.options, hessian=condensed.hessian)
        self.qp = condensed
        self._use_duals = bool(ocp.config.warm_start)
        self._second: Any = None
        if second_stage and self.options.second_stage == "exact" and self.options.hessian == "gauss-newton":
            self._second = CondensedQP(
                ocp,
                "exact",
                regularization=self.options.regularization,
                compile=self.options.compile,
                qp_primal_tol=self.options.qp_primal_tol,
            )
        self.n_second_stage = 0
        self._ipopt: IpoptBackend | None = None  # the fallback, built on first need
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
        """:class:`~kitempfc._build.codegen.CompileReport` of the SQP functions."""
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
        if self._ipopt is None:
            # the same transcription, IPOPT's defaults, the SQP's compile mode
            self._ipopt = IpoptBackend(self.ocp, IpoptOptions(compile=self.options.compile))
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
        # stall_iter iterations (KKT residual > stall_kkt; the steps Gauss-Newton finishes are at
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
        still above ``options.stall_kkt`` after ``options.stall_iter`` iterations) or ``"qp-failed"``.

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
            # the same algorithm, compiled (kitempfc.solvers.sqp.cloop): one foreign call per solve
            r = loop.run(
                tol=self.options.tol,
                max_iter=max_iter,
                stall_check=stall_check,
                stall_iter=self.options.stall_iter,
                stall_kkt=self.options.stall_kkt,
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
            if stall_check and it == self.options.stall_iter and err > self.options.stall_kkt:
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
