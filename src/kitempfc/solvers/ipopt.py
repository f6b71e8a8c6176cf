"""IPOPT back end (the paper's solver) through ``casadi.nlpsol``."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._build.casadi_support import SUCCESS_STATUSES, compile_nlpsol_oracle, make_nlpsol
from .._build.codegen import COMPILE_MODES, CompileReport
from ..errors import ConfigurationError
from ..ocp import OCP, default_solver_options
from .base import BackendResult

__all__ = ["IpoptBackend"]


class IpoptBackend:
    """IPOPT through ``casadi.nlpsol`` (the paper's solver).

    Options from ``config.solver_options`` are merged over
    :func:`~kitempfc.ocp.transcription.default_solver_options`. With the (default) SX graph the
    NLP's oracle functions are compiled C (:func:`kitempfc._build.casadi_support.compile_nlpsol_oracle`,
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
