"""NLP solver back ends for the MPFC problem.

A back end takes a transcribed :class:`~kitempfc.problem.OCP` once and then
solves it many times for new parameters. The controller only sees the
:class:`Backend` protocol, so solvers (IPOPT, SQP variants, real-time
iterations) can be added in one place: register a factory in
:data:`BACKENDS` under the name used in :attr:`MPFCConfig.solver`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from ._casadi import SUCCESS_STATUSES, make_nlpsol
from .errors import ConfigurationError
from .problem import OCP, default_solver_options

__all__ = ["BACKENDS", "Backend", "BackendResult", "IpoptBackend", "SQPBackend", "make_backend"]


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
    :func:`~kitempfc.problem.default_solver_options`.
    """

    name = "ipopt"

    def __init__(self, ocp: OCP) -> None:
        cfg = ocp.config
        opts = default_solver_options("ipopt", cfg.warm_start)
        opts.update(cfg.solver_options or {})
        self.ocp = ocp
        self.solver = make_nlpsol("mpfc", "ipopt", ocp.nlp_dict(), opts)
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
    ``tol`` within ``max_iter`` iterations (or a QP fails), the solve is
    repeated by IPOPT from the same initial guess (``fallback="ipopt"``);
    the status then reads ``"ipopt-fallback:<IPOPT status>"``.

    Attributes
    ----------
    n_fallbacks : int
        Number of solves handed to IPOPT so far.
    """

    name = "sqp"

    def __init__(self, ocp: OCP) -> None:
        from .sqp import CondensedQP, SQPOptions

        self.ocp = ocp
        self.options = SQPOptions.from_mapping(ocp.config.solver_options, self.name)
        self.qp = CondensedQP(
            ocp, self.options.hessian, regularization=self.options.regularization, compile=self.options.compile
        )
        self._use_duals = bool(ocp.config.warm_start)
        self._ipopt: IpoptBackend | None = None
        self.n_fallbacks = 0
        self.last_kkt = math.nan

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
        if self._ipopt is None:
            cfg = self.ocp.config
            self._ipopt = IpoptBackend(OCP(cfg.replace(solver="ipopt", solver_options={}), self.ocp.family))
        self.n_fallbacks += 1
        res = self._ipopt.solve(w0, p, lam_x0, lam_g0)
        return BackendResult(
            w=res.w,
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
        qp = self.qp
        opts = self.options
        qp.w[:] = w0
        qp.p[:] = p
        if self._use_duals and lam_x0 is not None and lam_g0 is not None:
            qp.lam_x[:] = lam_x0
            qp.lam_g[:] = lam_g0
        else:
            qp.lam_x[:] = 0.0
            qp.lam_g[:] = 0.0
        exact = opts.hessian == "exact"
        tol = opts.tol
        kkt = qp.kkt
        for it in range(opts.max_iter + 1):
            qp.prep.eval()
            err = max(kkt[0], kkt[1], kkt[2])
            if err <= tol:
                self.last_kkt = err
                return BackendResult(
                    w=qp.w.copy(),
                    lam_x=qp.lam_x.copy(),
                    lam_g=qp.lam_g.copy(),
                    cost=float(qp.f[0]),
                    success=True,
                    status="Solve_Succeeded",
                    iterations=it,
                )
            if it == opts.max_iter or not math.isfinite(err):
                break
            if exact:
                qp.convexify()
            qp.qp.eval()
            if not math.isfinite(qp.qp_cost[0]):
                return self._fallback(w0, p, lam_x0, lam_g0, "qp-failed", it)
            qp.expand.eval()
            qp.w[:] = qp.w_new
            qp.lam_g[:] = qp.lam_g_new
            qp.lam_x[:] = qp.lam_x_new
        self.last_kkt = err
        return self._fallback(w0, p, lam_x0, lam_g0, "max-iter", opts.max_iter)


#: Registry: solver name -> factory ``(ocp) -> Backend``.
BACKENDS: dict[str, Callable[[OCP], Backend]] = {"ipopt": IpoptBackend, "sqp": SQPBackend}


def make_backend(ocp: OCP) -> Backend:
    """Create the back end named by ``ocp.config.solver``."""
    name = ocp.config.solver
    try:
        factory = BACKENDS[name]
    except KeyError:
        raise ConfigurationError(f"unknown solver {name!r}; available: {', '.join(sorted(BACKENDS))}") from None
    return factory(ocp)
