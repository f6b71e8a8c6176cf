"""The real-time iteration (RTI) back end: one Gauss–Newton SQP iteration per sample."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...errors import ConfigurationError, SolverError
from ...ocp import NU, NX, OCP
from ..base import BackendResult
from .backend import SQPBackend
from .condensing import CondensedQP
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
    """

    name = "rti"

    def __init__(self, ocp: OCP, options: RTIOptions | None = None) -> None:
        self.ocp = ocp
        rti = options if options is not None else RTIOptions()
        if not isinstance(rti, RTIOptions):
            raise ConfigurationError(f"RTIBackend needs RTIOptions, got {type(rti).__name__}")
        self.rti_options = rti
        self.options = rti.sqp
        self.qp = CondensedQP(
            ocp,
            "gauss-newton",
            regularization=self.options.regularization,
            sensitivities=True,
            compile=self.options.compile,
            qp_primal_tol=self.options.qp_primal_tol,
        )
        # converged GN-SQP on the same compiled functions, for cold starts and path switches. Without
        # the exact-Hessian second stage: after the path switches of the pumping cycle it converged to
        # another local minimum than IPOPT, and RTI tracked the new path worse from there (RMS error of
        # the run +35 %, docs/performance.md); these steps are rare and not real-time iterations.
        self._init = SQPBackend(ocp, self.options, condensed=self.qp, second_stage=False)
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
        """:class:`~kitempfc._build.codegen.CompileReport` of the RTI functions."""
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
