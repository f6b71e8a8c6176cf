"""IPOPT back end (the paper's solver) through ``casadi.nlpsol``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from .._build.casadi_support import SUCCESS_STATUSES, compile_nlpsol_oracle, make_nlpsol
from .._build.codegen import COMPILE_MODES, CompileMode, CompileReport
from ..errors import ConfigurationError
from ..ocp import OCP
from .base import BackendResult, warm_duals

__all__ = ["IpoptBackend", "IpoptOptions"]


@dataclass(frozen=True)
class IpoptOptions:
    """Options of the IPOPT back end (``MPFController(..., solver=IpoptOptions(...))``).

    Parameters
    ----------
    tol : float
        IPOPT's convergence tolerance ``tol`` (> 0). Default 1e-8.
    max_iter : int
        IPOPT's iteration limit (>= 1). Default 200.
    warm_start : bool
        With the controller's warm start (``MPFCConfig.warm_start``), start IPOPT from the
        shifted primal and dual solution with the pushes below and a small initial barrier
        parameter ``mu_init``. Default on; off gives IPOPT's own initialisation.
    warm_start_push : float
        ``warm_start_bound_push``, ``warm_start_mult_bound_push`` and
        ``warm_start_slack_bound_push`` (> 0). Default 1e-8.
    mu_init : float
        Initial barrier parameter of a warm-started solve (> 0). Default 1e-4.
    compile : {"auto", "always", "never"}
        Compile the NLP's oracle functions to C (SX graphs only; see
        :func:`kitempfc._build.casadi_support.compile_nlpsol_oracle`). Same iterates.
    extra : tuple of (str, value) pairs
        Further IPOPT options by IPOPT's name (without the ``ipopt.`` prefix), e.g.
        ``(("linear_solver", "mumps"),)``; a mapping is accepted and stored sorted. Names
        are checked by CasADi when the solver is built (an unknown one raises
        :class:`~kitempfc.errors.ConfigurationError`). They override the fields above.
    """

    tol: float = 1e-8
    max_iter: int = 200
    warm_start: bool = True
    warm_start_push: float = 1e-8
    mu_init: float = 1e-4
    compile: CompileMode = "auto"
    extra: tuple[tuple[str, str | int | float], ...] = ()

    def __post_init__(self) -> None:
        for name in ("tol", "warm_start_push", "mu_init"):
            object.__setattr__(self, name, v.positive(name, getattr(self, name)))
        object.__setattr__(self, "max_iter", v.positive_int("max_iter", self.max_iter))
        if not isinstance(self.warm_start, bool):
            raise ConfigurationError(f"warm_start must be True or False, got {self.warm_start!r}")
        if self.compile not in COMPILE_MODES:
            raise ConfigurationError(f"compile must be one of {COMPILE_MODES}, got {self.compile!r}")
        raw: Any = self.extra
        items = sorted(raw.items()) if isinstance(raw, Mapping) else list(raw)
        pairs: list[tuple[str, str | int | float]] = []
        for item in items:
            if not (isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str) and item[0]):
                raise ConfigurationError(f"extra must hold (name, value) pairs of IPOPT options, got {item!r}")
            name, value = item
            if name.startswith("ipopt."):
                raise ConfigurationError(f"extra takes IPOPT's option names without the 'ipopt.' prefix, got {name!r}")
            if isinstance(value, bool) or not isinstance(value, (str, int, float)):
                raise ConfigurationError(f"IPOPT option {name!r} must be a string or a number, got {value!r}")
            pairs.append((name, value))
        object.__setattr__(self, "extra", tuple(pairs))

    def nlpsol_options(self, warm_start: bool) -> dict[str, Any]:
        """The ``casadi.nlpsol`` options for a controller that warm starts (``warm_start``) or not."""
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": self.tol,
            "ipopt.max_iter": self.max_iter,
            "print_time": False,
        }
        if warm_start and self.warm_start:
            opts.update(
                {
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": self.warm_start_push,
                    "ipopt.warm_start_mult_bound_push": self.warm_start_push,
                    "ipopt.warm_start_slack_bound_push": self.warm_start_push,
                    "ipopt.mu_init": self.mu_init,
                }
            )
        opts.update({f"ipopt.{name}": value for name, value in self.extra})
        return opts

    def replace(self, **changes: Any) -> IpoptOptions:
        """Return a copy with some fields changed (validated again)."""
        return v.replace_fields(self, changes, noun="option")


class IpoptBackend:
    """IPOPT through ``casadi.nlpsol`` (the paper's solver).

    With the (default) SX graph the NLP's oracle functions are compiled C
    (:func:`kitempfc._build.casadi_support.compile_nlpsol_oracle`, cached; ``options.compile``
    as for the SQP); the iterates are the same as interpreted, the solve ~1.8× faster.

    Parameters
    ----------
    ocp : OCP
    options : IpoptOptions, optional
    """

    name = "ipopt"

    def __init__(self, ocp: OCP, options: IpoptOptions | None = None) -> None:
        cfg = ocp.config
        self.options = options if options is not None else IpoptOptions()
        if not isinstance(self.options, IpoptOptions):
            raise ConfigurationError(f"IpoptBackend needs IpoptOptions, got {type(self.options).__name__}")
        opts = self.options.nlpsol_options(cfg.warm_start)
        self.ocp = ocp
        if cfg.graph == "SX":
            self.solver, self.compile_report = compile_nlpsol_oracle(
                "mpfc", "ipopt", ocp.nlp_dict(), opts, mode=self.options.compile
            )
        else:  # an MX graph is the "as written" configuration: left to CasADi's virtual machine
            self.solver = make_nlpsol("mpfc", "ipopt", ocp.nlp_dict(), opts)
            self.compile_report = CompileReport("interpreted", reason="MX graph (not compiled)")
        self._use_duals = bool(cfg.warm_start)

    def reset(self) -> None:
        """Nothing to forget: every IPOPT solve starts from the guess and multipliers it is given."""

    def uses_guess(self, p: NDArray[np.float64]) -> bool:
        """Always: every IPOPT solve starts from the guess it is given."""
        return True

    def statistics(self) -> dict[str, Any]:
        """None kept (IPOPT reports per solve)."""
        return {}

    def build_all(self) -> None:
        """Nothing to build beyond the constructor's."""

    def phase_times(self) -> None:
        """One phase."""
        return None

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
        duals = warm_duals(lam_x0, lam_g0, enabled=self._use_duals)
        if duals is not None:
            args["lam_x0"], args["lam_g0"] = duals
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
