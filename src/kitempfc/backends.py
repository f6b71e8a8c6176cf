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

__all__ = ["BACKENDS", "Backend", "BackendResult", "IpoptBackend", "make_backend"]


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


#: Registry: solver name -> factory ``(ocp) -> Backend``.
BACKENDS: dict[str, Callable[[OCP], Backend]] = {"ipopt": IpoptBackend}


def make_backend(ocp: OCP) -> Backend:
    """Create the back end named by ``ocp.config.solver``."""
    name = ocp.config.solver
    try:
        factory = BACKENDS[name]
    except KeyError:
        raise ConfigurationError(f"unknown solver {name!r}; available: {', '.join(sorted(BACKENDS))}") from None
    return factory(ocp)
