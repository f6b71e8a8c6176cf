"""Validated configuration of the MPFC problem (paper eq. 6, defaults of eq. 12).

:class:`MPFCConfig` describes the *problem* (horizon, sampling time, weights, bounds,
terminal options, prediction model) and how the controller starts its solves (warm start,
cold-start guesses). It is frozen and hashable, and every field is converted and checked
once, at construction. How the problem is *solved* is a separate, typed option object
passed to the controller as ``solver=`` (:class:`~kitempfc.solvers.SQPOptions`,
:class:`~kitempfc.solvers.RTIOptions`, :class:`~kitempfc.solvers.IpoptOptions`).
See :mod:`kitempfc.ocp.transcription` for the NLP it describes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.model import PHI_MAX
from .models import HeadingRateModel, PredictionModel

__all__ = ["COLD_START_GUESSES", "MAX_HORIZON", "ColdStartGuess", "Graph", "MPFCConfig", "Prediction"]

Prediction = Literal["full", "sampled-speed"]
Graph = Literal["SX", "MX"]
ColdStartGuess = Literal["nominal-rate", "zero-rate", "reference"]
#: The initial guesses a cold start can try (see :mod:`kitempfc.control.mpfc`).
COLD_START_GUESSES: tuple[str, ...] = get_args(ColdStartGuess)
#: Largest horizon ``N`` accepted by :class:`MPFCConfig` (see its ``horizon``).
MAX_HORIZON = 100


def _diag(name: str, value: Any, size: int) -> tuple[float, ...]:
    arr = v.vector(name, value, size)
    if np.any(arr < 0):
        raise ConfigurationError(f"{name} must be non-negative (diagonal weights), got {tuple(arr)}")
    return tuple(float(a) for a in arr)


def _flag(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigurationError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def _choice(name: str, value: Any, allowed: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in allowed:
        raise ConfigurationError(f"{name} must be one of {allowed}, got {value!r}")
    return value


@dataclass(frozen=True)
class MPFCConfig:
    r"""The MPFC problem of eq. (6), validated (defaults: the paper's eq. 12).

    Parameters
    ----------
    horizon : int
        Number of shooting intervals :math:`N`, ``1 <= N <= MAX_HORIZON`` (100). Default 10.
        The condensed QP of the SQP back ends is dense in the ``2N`` inputs and its
        generated C code grows with ``N**2``; the C compiler's time grows faster still,
        so the first build of a long horizon takes many minutes (it is cached
        afterwards). ``MAX_HORIZON`` is ten times the paper's ``N = 10``: beyond it a
        build would not finish in useful time.
    dt : float
        Sampling time :math:`\delta` [s] (> 0). Default 0.1 s. ``T = N*dt``.
    Q, Q_f, R : tuple of float
        Diagonals of the stage weight :math:`Q` (3), the terminal weight
        :math:`Q_f` (3) and the input weight :math:`R` on ``(u_tau, u_gamma)`` (2), >= 0.
    u_gamma_max : float
        Steering limit :math:`u_\gamma^{max}` [rad/s], > 0: the bound of the OCP, of every
        applied input and of the path's input admissibility check (Assumption 4). Default 20.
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
    warm_start : bool
        Warm start each solve from the shifted previous solution (primal and dual).
    cold_start : tuple of str
        Initial guesses tried at a cold start, best converged cost kept; any of
        :data:`COLD_START_GUESSES` (``"nominal-rate"``, ``"zero-rate"``, ``"reference"``,
        see :mod:`kitempfc.control.mpfc`). One entry = a single cold solve.
    dead_time : float
        Known dead time :math:`d\,\delta` [s] of the steering input ``u_gamma`` between the
        controller's command and the kite, compensated outside the NLP by a predictor
        (see :mod:`kitempfc.control.mpfc` and ``docs/ocp.md``). Default 0 (none). It must be a
        whole multiple ``d * dt`` of the sampling time (to 1e-9 relative) with
        ``0 <= d <= horizon``: the state the plan starts from is an open-loop prediction over
        the ``d`` pending intervals, and it is not extrapolated further than the horizon
        ``N * dt`` over which the prediction model is trusted anyway. With the steering
        models it is the dead time of the set steering ``delta_set``.
    tau_speed_bound : float or None
        Multiple :math:`c` (> 0) in the virtual-point bound
        :math:`u_\tau \max_\tau |m(\tau)|_S \le c\, s_0` (``s_0`` the kite's angular speed at
        the state the plan starts from, :math:`|m|_S` the path speed in the sphere's metric),
        imposed on every stage as ``u_tau <= c s_0 / max|m|_S``, a bound computed per step
        and passed as an NLP parameter. It excludes optima in which the virtual point laps
        the path within a sample (``docs/ocp.md``, *Virtual-point bound*). ``None``
        (default): no such bound, the paper's problem. The controller refuses a ``c`` below
        the path's ``max|m|_S / min|m|_S``, at which the virtual point could not keep pace
        with a kite on the path.
    model : PredictionModel
        The prediction model (:mod:`kitempfc.ocp.models`): :class:`~kitempfc.ocp.models.HeadingRateModel`
        (default: the paper's model, the heading rate ``u_gamma`` as input) or
        :class:`~kitempfc.ocp.steering.SteeringModel` (state ``(theta, phi, gamma, tau, delta)``,
        input ``(u_tau, delta_set)``: the kite turned by a steering actuator).

    Numbers given as strings or numpy scalars are converted (``dt="0.1"`` gives ``0.1``);
    booleans must be ``True`` or ``False``. Instances are hashable and compare by value.
    """

    horizon: int = 10
    dt: float = 0.1
    Q: tuple[float, float, float] = (1000.0, 1000.0, 3.0)
    Q_f: tuple[float, float, float] = (500.0, 500.0, 150.0)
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
    warm_start: bool = True
    cold_start: tuple[ColdStartGuess, ...] = ("nominal-rate", "zero-rate", "reference")
    dead_time: float = 0.0
    tau_speed_bound: float | None = None
    model: PredictionModel = field(default_factory=HeadingRateModel)

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        horizon = v.positive_int("horizon N", self.horizon)
        if horizon > MAX_HORIZON:
            raise ConfigurationError(
                f"horizon N must be <= {MAX_HORIZON} shooting intervals, got {horizon}: the solvers' condensed QP "
                f"is dense in the 2N inputs and building its compiled code for larger N does not finish in useful "
                f"time; use a longer sampling time dt for a longer horizon N*dt"
            )
        put("horizon", horizon)
        put("dt", v.positive("sampling time dt", self.dt, unit="s"))
        put("Q", _diag("Q", self.Q, 3))
        put("Q_f", _diag("Q_f", self.Q_f, 3))
        put("R", _diag("R", self.R, 2))
        put("u_gamma_max", v.positive("u_gamma_max", self.u_gamma_max, unit="rad/s"))
        try:
            u_tau_max = float(self.u_tau_max)
        except (TypeError, ValueError):
            u_tau_max = math.nan
        if not u_tau_max > 0:
            raise ConfigurationError(f"u_tau_max must be a number > 0 [1/s] (inf allowed), got {self.u_tau_max!r}")
        put("u_tau_max", u_tau_max)
        for name in ("terminal_penalty", "terminal_decrease", "terminal_progress", "warm_start"):
            put(name, _flag(name, getattr(self, name)))
        put("prediction", _choice("prediction", self.prediction, get_args(Prediction)))
        put("graph", _choice("graph", self.graph, get_args(Graph)))
        put("rk4_steps", v.positive_int("rk4_steps", self.rk4_steps))
        margin = v.nonnegative("state_margin", self.state_margin, unit="rad")
        if margin >= PHI_MAX:
            raise ConfigurationError(f"state_margin must be < pi/2 rad, got {margin}")
        put("state_margin", margin)
        raw = self.cold_start
        guesses = (raw,) if isinstance(raw, str) else raw
        try:
            guesses = tuple(guesses)
        except TypeError:
            guesses = ()
        if not guesses or any(not isinstance(g, str) or g not in COLD_START_GUESSES for g in guesses):
            raise ConfigurationError(f"cold_start must be a non-empty tuple of {COLD_START_GUESSES}, got {raw!r}")
        put("cold_start", guesses)
        put("dead_time", self._checked_delay())
        if self.tau_speed_bound is not None:
            if isinstance(self.tau_speed_bound, (bool, np.bool_)):
                raise ConfigurationError(f"tau_speed_bound must be a number > 0 or None, got {self.tau_speed_bound!r}")
            put("tau_speed_bound", v.positive("tau_speed_bound c", self.tau_speed_bound))
        if not isinstance(self.model, PredictionModel):
            raise ConfigurationError(
                f"model must be a kitempfc PredictionModel (HeadingRateModel(), SteeringModel(...)), "
                f"got {self.model!r} ({type(self.model).__name__})"
            )
        self.model.check_config(self)

    def _checked_delay(self) -> float:
        """``dead_time`` [s] as a float: ``d * dt`` for a whole ``d`` with ``0 <= d <= horizon``."""
        raw = self.dead_time
        delay = v.nonnegative("dead_time", raw, unit="s")
        d = v.samples("dead_time", delay, self.dt)
        if d > self.horizon:
            raise ConfigurationError(
                f"dead_time must be at most horizon * dt = {self.horizon * self.dt:.6g} s (d <= N = "
                f"{self.horizon} samples: the predictor does not extrapolate beyond the horizon), got {raw!r} s "
                f"({d} samples); use a longer horizon N or sampling time dt"
            )
        return delay

    @property
    def delay_samples(self) -> int:
        """Dead time ``d = dead_time / dt`` in samples."""
        return v.samples("dead_time", self.dead_time, self.dt)

    @property
    def nx(self) -> int:
        """Size of the augmented state (``model.nx``: 4 ``(theta, phi, gamma, tau)`` and the model's own states)."""
        return self.model.nx

    @property
    def horizon_time(self) -> float:
        """Prediction horizon ``T = N * dt`` [s]."""
        return self.horizon * self.dt

    def replace(self, **changes: Any) -> MPFCConfig:
        """Return a copy with some fields changed (validated again)."""
        return v.replace_fields(self, changes)
