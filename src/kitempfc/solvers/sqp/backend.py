"""The converged SQP back end: Gauss–Newton iterations, line search, exact-Hessian stage, IPOPT fallback."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..._build.codegen import CompileReport
from ...errors import ConfigurationError
from ...ocp import OCP
from ..base import BackendResult, warm_duals
from ..ipopt import IpoptBackend, IpoptOptions
from .compiled import build_sqp
from .convexify import Convexifier
from .iteration import BestIterate, iterate
from .options import SQPOptions
from .workspace import SQPWorkspace

__all__ = ["SQPBackend"]


class SQPBackend:
    """Full-step SQP on the condensed QP, compiled, converged to a KKT tolerance (``solver=SQPOptions()``).

    See :mod:`kitempfc.solvers.sqp` and :class:`~kitempfc.solvers.sqp.options.SQPOptions`.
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
    workspace : SQPWorkspace, optional
        Share the compiled functions and buffers of another back end (RTI).
    second_stage : bool
        Allow the exact-Hessian second stage (if ``options.second_stage`` asks for it, the default).

    Attributes
    ----------
    workspace : SQPWorkspace
        The compiled SQP functions and their buffers (:func:`~kitempfc.solvers.sqp.compiled.build_sqp`).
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
        workspace: SQPWorkspace | None = None,
        second_stage: bool = True,
    ) -> None:
        self.ocp = ocp
        self.options = options if options is not None else SQPOptions()
        if not isinstance(self.options, SQPOptions):
            raise ConfigurationError(f"SQPBackend needs SQPOptions, got {type(self.options).__name__}")
        self._cold_sqp_iter = (self.options.cold_gn_iter, self.options.cold_exact_iter)
        opts = self.options
        if workspace is None:
            workspace = build_sqp(
                ocp,
                opts.hessian,
                regularization=opts.regularization,
                compile=opts.compile,
                c_loop=opts.c_loop,
                qp_primal_tol=opts.qp_primal_tol,
            )
        elif workspace.hessian != opts.hessian:
            self.options = opts = replace(opts, hessian=workspace.hessian)
        self.workspace = workspace
        self._convexify = Convexifier(workspace) if workspace.hessian != "gauss-newton" else None
        self._use_duals = bool(ocp.config.warm_start)
        self._second: SQPWorkspace | None = None
        self._second_convexify: Convexifier | None = None
        if second_stage and opts.second_stage == "exact" and opts.hessian == "gauss-newton":
            self._second = build_sqp(
                ocp, "exact", regularization=opts.regularization, compile=opts.compile, qp_primal_tol=opts.qp_primal_tol
            )
            self._second_convexify = Convexifier(self._second)
        self.n_second_stage = 0
        self._ipopt: IpoptBackend | None = None  # the fallback, built on first need
        self.n_fallbacks = 0
        self.last_kkt = math.nan
        self._best = BestIterate.zeros(workspace.n_w, workspace.n_g)
        self._u_idx = ocp.u_index.reshape(-1)
        self._u_lb = ocp.lbw[self._u_idx]
        self._u_ub = ocp.ubw[self._u_idx]

    @property
    def compile_report(self) -> CompileReport:
        """How the SQP functions were obtained (compiled, cached or interpreted)."""
        return self.workspace.report

    def reset(self) -> None:
        """Forget what the last solves left behind: QP outputs, the best iterate, the last KKT residual.

        A QP that fails leaves its outputs as the previous QP wrote them; after ``reset()`` the next
        solve is that of a freshly built back end (the compiled functions and the IPOPT fallback stay).
        """
        for ws in (self.workspace, self._second):
            if ws is not None:
                ws.clear_outputs()
        self._best.err = math.inf
        for arr in (self._best.w, self._best.lam_x, self._best.lam_g):
            arr.fill(0.0)
        self.last_kkt = math.nan

    def uses_guess(self, p: NDArray[np.float64]) -> bool:
        """Always: every SQP solve starts from the guess it is given."""
        return True

    def statistics(self) -> dict[str, Any]:
        """IPOPT fallbacks and second-stage solves so far, and how the functions were compiled."""
        return {
            "ipopt_fallbacks": self.n_fallbacks,
            "second_stage": self.n_second_stage,
            "compile": self.compile_report.mode,
        }

    def build_all(self) -> None:
        """Build the IPOPT fallback now if the options use it (:meth:`build_fallback`)."""
        if self.options.fallback == "ipopt":
            self.build_fallback()

    def phase_times(self) -> None:
        """One phase."""
        return None

    def build_fallback(self) -> IpoptBackend:
        """Build the IPOPT fallback now (it is otherwise built at its first use, inside a solve).

        It uses the same transcription, IPOPT's default options and the SQP's compile mode. Call it
        before a timed or real-time run so that no solve pays for the build.
        """
        if self._ipopt is None:
            self._ipopt = IpoptBackend(self.ocp, IpoptOptions(compile=self.options.compile))
        return self._ipopt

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
            ws = self.workspace
            return BackendResult(
                w=ws.w.copy(),
                lam_x=ws.lam_x.copy(),
                lam_g=ws.lam_g.copy(),
                cost=float(ws.f[0]),
                success=False,
                status=reason,
                iterations=iterations,
            )
        ipopt = self.build_fallback()
        self.n_fallbacks += 1
        best = self._best
        if best.err < 1e-2 and self._use_duals:
            # the SQP got close: IPOPT warm started from its best iterate needs few iterations
            res = ipopt.solve(best.w, p, best.lam_x, best.lam_g)
            if not res.success:
                res = ipopt.solve(w0, p, lam_x0, lam_g0)
        else:
            res = ipopt.solve(w0, p, lam_x0, lam_g0)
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
        warm = warm_duals(lam_x0, lam_g0, enabled=self._use_duals) is not None
        self._best.err = math.inf
        # cold_solver="sqp" needs the exact-Hessian stage; without it (RTI's re-initialisation, or
        # second_stage="none") the cold guesses go to IPOPT after cold_max_iter Gauss-Newton iterations
        cold_sqp = not warm and opts.cold_solver == "sqp" and self._second is not None
        max_iter = opts.max_iter if warm else (self._cold_sqp_iter[0] if cold_sqp else opts.cold_max_iter)
        # with a second stage to go to, a Gauss-Newton run that is still far from converged after
        # stall_iter iterations (KKT residual > stall_kkt; the steps Gauss-Newton finishes are at
        # ~1e-5 there, linear rate ~0.3) hands over early instead of using all max_iter iterations
        stall = self._second is not None and warm
        state, it = self._iterate(
            self.workspace, w0, p, lam_x0 if warm else None, lam_g0 if warm else None, max_iter, stall_check=stall
        )
        if state == "converged":
            return self._converged(self.workspace, it, "Solve_Succeeded")
        second = self._second
        if second is not None and cold_sqp:
            # cold start: the exact Hessian continues from where Gauss-Newton got (from the guess
            # itself if that fails): 3x faster than restarting from the guess, and on 61 states as
            # often at the least cost found (see docs/performance.md)
            w_gn = self.workspace.w.copy()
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

    def _converged(self, ws: SQPWorkspace, iterations: int, status: str) -> BackendResult:
        w = ws.w.copy()
        # DAQP meets the input bounds to ~1e-12; return them exact (they are hard limits)
        u = w[self._u_idx]
        np.maximum(u, self._u_lb, out=u)  # np.clip, without its Python-level overhead
        np.minimum(u, self._u_ub, out=u)
        w[self._u_idx] = u
        return BackendResult(
            w=w,
            lam_x=ws.lam_x.copy(),
            lam_g=ws.lam_g.copy(),
            cost=float(ws.f[0]),
            success=True,
            status=status,
            iterations=iterations,
        )

    def _iterate(
        self,
        ws: SQPWorkspace,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        lam_x0: NDArray[np.float64] | None,
        lam_g0: NDArray[np.float64] | None,
        max_iter: int,
        *,
        stall_check: bool = False,
    ) -> tuple[str, int]:
        """SQP iterations on ``ws`` from ``(w0, lam_x0, lam_g0)`` (:func:`~kitempfc.solvers.sqp.iteration.iterate`).

        Returns ``(state, iterations)``; on return ``ws.w``, ``ws.lam_x``, ``ws.lam_g`` hold the
        last iterate, and the best near-converged one is kept for the IPOPT fallback.
        """
        ws.w[:] = w0
        ws.p[:] = p
        if lam_x0 is not None and lam_g0 is not None:
            ws.lam_x[:] = lam_x0
            ws.lam_g[:] = lam_g0
        else:
            ws.lam_x[:] = 0.0
            ws.lam_g[:] = 0.0
        convexify = self._second_convexify if ws is self._second else self._convexify
        if convexify is not None:
            convexify.reset()  # each solve starts from the same state: no dependence on earlier solves
        res = iterate(
            ws,
            self.options,
            max_iter,
            self._best,
            stall_check=stall_check,
            # a cold start has no previous working set worth trying; without the hot start its
            # result does not depend on what the loop solved before (DAQP has no state)
            hot_start=self.options.qp_hot_start and lam_x0 is not None,
            convexify=convexify,
        )
        self.last_kkt = res.kkt
        return res.state, res.iterations
