"""Validated configuration of the MPFC problem (paper eq. 6, defaults of eq. 12).

:class:`MPFCConfig` is frozen and hashable; see :mod:`kitempfc.ocp.transcription`
for the NLP it describes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.model import PHI_MAX

__all__ = ["Graph", "MPFCConfig", "Prediction", "default_solver_options"]

Prediction = Literal["full", "sampled-speed"]
Graph = Literal["SX", "MX"]


def _diag3(name: str, value: Any, size: int) -> tuple[float, ...]:
    arr = v.vector(name, value, size)
    if np.any(arr < 0):
        raise ConfigurationError(f"{name} must be non-negative (diagonal weights), got {tuple(arr)}")
    return tuple(float(a) for a in arr)


@dataclass(frozen=True)
class MPFCConfig:
    r"""Validated options of the MPFC problem (defaults: the paper's eq. 12).

    Parameters
    ----------
    horizon : int
        Number of shooting intervals :math:`N` (>= 1). Default 10.
    dt : float
        Sampling time :math:`\delta` [s] (> 0). Default 0.1 s. ``T = N*dt``.
    Q, Q_e, R : tuple of float
        Diagonals of the stage weight :math:`Q` (3), the terminal weight
        :math:`Q_f` (3) and the input weight :math:`R` on ``(u_tau, u_gamma)`` (2).
    u_gamma_max : float
        Steering limit [rad/s], > 0. Default 20.
    u_tau_max : float
        Upper bound on the virtual speed [1/s] (> 0, ``inf`` allowed; the paper has none).
    terminal_penalty : bool
        Include :math:`\tfrac12\|e_N\|_{Q_f}^2`.
    terminal_decrease : bool
        Impose (6d).
    terminal_progress : bool
        Impose (6e).
    prediction : {"full", "sampled-speed"}
        Speed model of the prediction: the full model ``s(q, wind, E, L, z)`` or
        the speed sampled at the horizon start and held (scenario 2a).
    rk4_steps : int
        RK4 steps per shooting interval (>= 1). Default 1 (as in the paper).
    state_margin : float
        Margin [rad] kept from the open boundary of Q on ``x_1 ... x_N``:
        ``theta in [0, pi/2 - margin]``, ``|phi| <= pi/2 - margin``.
    graph : {"SX", "MX"}
        CasADi expression graph used for the NLP.
    solver : str
        Solver back end, a key of :data:`kitempfc.solvers.registry.BACKENDS`: ``"sqp"``
        (condensed SQP, compiled, converged to a KKT tolerance, IPOPT fallback),
        ``"rti"`` (real-time iteration, an approximation), ``"ipopt"``. The default
        ``"auto"`` is ``"sqp"``, or ``"ipopt"`` when ``solver_options`` holds
        ``"ipopt.*"`` keys (see ``docs/performance.md``).
    solver_options : mapping, optional
        Options passed to the plug-in, merged over the defaults of
        :func:`default_solver_options`. Keys are validated by CasADi when the
        NLP is built; unknown keys raise :class:`ConfigurationError`.
    warm_start : bool
        Warm start each solve from the shifted previous solution (primal and dual).
    cold_start : tuple of str
        Initial guesses tried at a cold start, best converged cost kept; any of
        ``"nominal-rate"``, ``"zero-rate"``, ``"reference"`` (see
        :mod:`kitempfc.control.mpfc`). One entry = a single cold solve.
    """

    horizon: int = 10
    dt: float = 0.1
    Q: tuple[float, float, float] = (1000.0, 1000.0, 3.0)
    Q_e: tuple[float, float, float] = (500.0, 500.0, 150.0)
    R: tuple[float, float] = (0.1, 0.01)
    u_gamma_max: float = 20.0
    u_tau_max: float = math.inf
    terminal_penalty: bool = True
    terminal_decrease: bool = True
    terminal_progress: bool = True
    prediction: Prediction = "full"
    rk4_steps: int = 1
    state_margin: float = 1e-3
    graph: Graph = "SX"
    solver: str = "auto"  # fast default, see kitempfc.solvers.registry.auto_backend
    solver_options: Mapping[str, Any] | None = None
    warm_start: bool = True
    cold_start: tuple[str, ...] = ("nominal-rate", "zero-rate", "reference")
    _frozen_options: tuple[tuple[str, Any], ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        v.positive_int("horizon N", self.horizon)
        v.positive("sampling time dt", self.dt, unit="s")
        object.__setattr__(self, "Q", _diag3("Q", self.Q, 3))
        object.__setattr__(self, "Q_e", _diag3("Q_e", self.Q_e, 3))
        object.__setattr__(self, "R", _diag3("R", self.R, 2))
        v.positive("u_gamma_max", self.u_gamma_max, unit="rad/s")
        if not (isinstance(self.u_tau_max, (int, float)) and self.u_tau_max > 0):
            raise ConfigurationError(f"u_tau_max must be > 0 (inf allowed), got {self.u_tau_max!r}")
        if self.prediction not in ("full", "sampled-speed"):
            raise ConfigurationError(f"prediction must be 'full' or 'sampled-speed', got {self.prediction!r}")
        if self.graph not in ("SX", "MX"):
            raise ConfigurationError(f"graph must be 'SX' or 'MX', got {self.graph!r}")
        v.positive_int("rk4_steps", self.rk4_steps)
        margin = v.nonnegative("state_margin", self.state_margin, unit="rad")
        if margin >= PHI_MAX:
            raise ConfigurationError(f"state_margin must be < pi/2, got {margin}")
        if self.solver_options is not None and not isinstance(self.solver_options, Mapping):
            raise ConfigurationError(f"solver_options must be a mapping, got {type(self.solver_options).__name__}")
        object.__setattr__(self, "solver_options", dict(self.solver_options or {}))
        guesses = tuple(self.cold_start) if not isinstance(self.cold_start, str) else (self.cold_start,)
        allowed = ("nominal-rate", "zero-rate", "reference")
        if not guesses or any(g not in allowed for g in guesses):
            raise ConfigurationError(f"cold_start must be a non-empty tuple of {allowed}, got {self.cold_start!r}")
        object.__setattr__(self, "cold_start", guesses)

    @property
    def horizon_time(self) -> float:
        """Prediction horizon ``T = N * dt`` [s]."""
        return self.horizon * self.dt

    def replace(self, **changes: Any) -> MPFCConfig:
        """Return a copy with some fields changed (validated again)."""
        fields = {k: getattr(self, k) for k in self.__dataclass_fields__ if not k.startswith("_")}
        fields.update(changes)
        return MPFCConfig(**fields)


def default_solver_options(solver: str, warm_start: bool) -> dict[str, Any]:
    """Defaults used for each solver plug-in (silent, tuned for MPC)."""
    if solver == "ipopt":
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-8,
            "ipopt.max_iter": 200,
            "print_time": False,
        }
        if warm_start:
            opts.update(
                {
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-8,
                    "ipopt.warm_start_mult_bound_push": 1e-8,
                    "ipopt.warm_start_slack_bound_push": 1e-8,
                    "ipopt.mu_init": 1e-4,
                }
            )
        return opts
    return {"print_time": False}
