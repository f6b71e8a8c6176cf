"""The real-time iteration (RTI) back end: one Gauss–Newton SQP iteration per sample."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..._build.codegen import CompileReport
from ...errors import ConfigurationError, SolverError
from ...ocp import OCP
from ..base import BackendResult, warm_duals
from .backend import SQPBackend
from .compiled import build_sqp
from .options import RTIOptions

__all__ = ["RTIBackend"]


class RTIBackend:
    """Real-time iteration: one Gauss–Newton SQP iteration per sample (``solver=RTIOptions()``).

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

    Parameters
    ----------
    ocp : OCP
    options : RTIOptions, optional

    Attributes
    ----------
    workspace : SQPWorkspace
        The compiled Gauss–Newton SQP functions with sensitivities, shared with the converged
        SQP of the re-initialisations.
    """

    name = "rti"

    def __init__(self, ocp: OCP, options: RTIOptions | None = None) -> None:
        self.ocp = ocp
        rti = options if options is not None else RTIOptions()
        if not isinstance(rti, RTIOptions):
            raise ConfigurationError(f"RTIBackend needs RTIOptions, got {type(rti).__name__}")
        self.rti_options = rti
        self.options = rti.sqp
        ws = build_sqp(
            ocp,
            "gauss-newton",
            regularization=self.options.regularization,
            sensitivities=True,
            compile=self.options.compile,
            qp_primal_tol=self.options.qp_primal_tol,
        )
        self.workspace = ws
        # converged GN-SQP on the same compiled functions, for cold starts and path switches. Without
        # the exact-Hessian second stage: after the path switches of the pumping cycle it converged to
        # another local minimum than IPOPT, and RTI tracked the new path worse from there (RMS error of
        # the run +35 %, docs/performance.md); these steps are rare and not real-time iterations.
        self._init = SQPBackend(ocp, self.options, workspace=ws, second_stage=False)
        n_p = ocp.layout.size
        self._w_u0 = np.zeros(ocp.nu)
        if ws.feedback is None or ws.m_update is None:  # pragma: no cover - built with sensitivities=True
            raise SolverError("RTI needs the feedback and m-update functions of the SQP workspace")
        self._fb = ws.feedback
        self._mu = ws.m_update
        self._p_prep = np.zeros(n_p)
        self._prepared = False
        self._path_slice = ocp.layout.path
        N = ocp.config.horizon
        NX = self._nx = ocp.nx
        stride = NX + ocp.nu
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
    def compile_report(self) -> CompileReport:
        """How the RTI functions were obtained (compiled, cached or interpreted)."""
        return self.workspace.report

    def prepare(self, w: NDArray[np.float64], p: NDArray[np.float64]) -> None:
        """Linearise and condense at ``(w, p)`` (preparation phase)."""
        ws = self.workspace
        ws.w[:] = w
        ws.p[:] = p
        ws.prep.eval()
        fb_in = self._fb.inputs
        fb_in[1][:] = p
        fb_in[2][:] = ws.g
        fb_in[3][:] = ws.lbA
        fb_in[4][:] = ws.ubA
        self._mu.inputs[2][:] = ws.m  # m0
        self._p_prep[:] = p
        self._w_u0[:] = w[self._u0]
        self._prepared = True

    def uses_guess(self, p: NDArray[np.float64]) -> bool:
        """Whether :meth:`solve` with multipliers given reads the guess for ``p``.

        False when a QP is prepared and the path parameters are those it was prepared
        with: :meth:`solve` then runs a real-time iteration from the prepared, shifted
        iterate, so a caller need not build a guess.
        """
        path = self._path_slice
        return not (self._prepared and p[path].tobytes() == self._p_prep[path].tobytes())

    def statistics(self) -> dict[str, Any]:
        """How the functions were compiled."""
        return {"compile": self.compile_report.mode}

    def reset(self) -> None:
        """Forget the prepared QP and the converged SQP's state: the next solve is a cold start."""
        self._prepared = False
        self._init.reset()

    def build_fallback(self) -> None:
        """Build the IPOPT fallback of the converged SQP used at cold starts and path switches now."""
        self._init.build_fallback()

    def build_all(self) -> None:
        """Build the IPOPT fallback now if the options use it."""
        if self.options.fallback == "ipopt":
            self.build_fallback()

    def phase_times(self) -> tuple[float, float]:
        """The last call's :attr:`feedback_time` and :attr:`preparation_time` [s]."""
        return (self.feedback_time, self.preparation_time)

    def solve(
        self,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        lam_x0: NDArray[np.float64] | None,
        lam_g0: NDArray[np.float64] | None,
    ) -> BackendResult:
        ws = self.workspace
        path = self._path_slice
        cold = warm_duals(lam_x0, lam_g0) is None or not self._prepared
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
        # feedback phase: the QP vectors corrected for p in place, the QP solved (u_0 is read from w below)
        self._fb.inputs[0][:] = p
        self._fb.eval()
        ws.qp.eval()
        t1 = time.perf_counter()
        ok = math.isfinite(ws.qp_cost[0])
        # expansion of the full step (m corrected for p as well), then the next preparation
        self._mu.eval()
        ws.expand.eval()
        w = ws.w_new.copy()
        w[self._x0_slice] = p[self._x0_slice]
        # the QP meets the input bounds to its tolerance (~1e-9); make them exact
        u = w[self._u_all]
        np.maximum(u, self._u_lb, out=u)  # np.clip, without its Python-level overhead
        np.minimum(u, self._u_ub, out=u)
        w[self._u_all] = u
        res = BackendResult(
            w=w,
            lam_x=ws.lam_x_new.copy(),
            lam_g=ws.lam_g_new.copy(),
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
        p_next[x0] = ws[0 : self._nx]  # predicted state at the next sample
        self.prepare(ws, p_next)
