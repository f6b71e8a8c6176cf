"""Types shared by the controllers and the simulator: step results and the controller contract."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..system.model import KiteParameters
from ..system.paths import Path
from ..system.plants import InputKind

__all__ = [
    "ClosedLoopController",
    "FallbackPolicy",
    "PathFollowingController",
    "PlanDiagnostics",
    "StepEvent",
    "StepEventKind",
    "StepResult",
]


class StepEventKind(enum.Enum):
    """What happened in a step beside the solve (:attr:`StepResult.events`)."""

    #: the path followed violates an assumption (2-4) for the current wind, tether length and reel rate
    PATH_INADMISSIBLE = "path inadmissible"
    #: the controller switched to a fallback path that is admissible
    FALLBACK_PATH = "fallback path"
    #: no path (the path nor a fallback) is admissible: the controller carries on with the path followed
    NO_ADMISSIBLE_PATH = "no admissible path"
    #: the original path is admissible again and followed again
    PATH_RESTORED = "path restored"


@dataclass(frozen=True)
class StepEvent:
    """One event of a step: its kind and a message saying what and why (values included)."""

    kind: StepEventKind
    message: str


@dataclass(frozen=True)
class PlanDiagnostics:
    """What a predictive controller's step planned (the optional part of a :class:`StepResult`).

    Attributes
    ----------
    x_pred : ndarray, shape (N+1, nx)
        Predicted augmented state of the returned NLP iterate: ``(theta, phi, gamma, tau)`` and
        the prediction model's further states (:attr:`kitempfc.ocp.PredictionModel.state_names`).
        The plan starts (``x_pred[0]``) from the state predicted for the time the command takes
        effect, ``dead_time`` after the measurement; without dead time that is the measured state
        and ``tau``.
    u_pred : ndarray, shape (N, 2)
        Predicted inputs of the returned NLP iterate.
    cost : float
        Objective value of the returned iterate.
    terminal_6d : float
        Value of the left-hand side of (6d) (``<= 0`` when satisfied; NaN if not evaluated).
    terminal_6e : float
        Value of ``e_N^T Q_f m(tau_N)`` (``>= 0`` when satisfied; NaN if not evaluated).
    """

    x_pred: NDArray[np.float64]
    u_pred: NDArray[np.float64]
    cost: float
    terminal_6d: float = math.nan
    terminal_6e: float = math.nan


@dataclass(frozen=True)
class StepResult:
    """Outcome of one controller step: the command and how it was found.

    Attributes
    ----------
    u : ndarray, shape (2,)
        The command ``(u_tau [1/s], u_1)``: ``u_1`` is what the controller's
        :attr:`~ClosedLoopController.command_kind` says (the heading rate ``u_gamma`` [rad/s]
        or the set steering ``delta_set`` [-]); always finite and in bounds. With a dead time
        it takes effect that long after the measurement.
    tau : float
        Virtual-point parameter at the start of the step (the measurement time).
    error : ndarray, shape (3,)
        Path error ``e = q - q_ref(tau)`` of the measured state at the start of the step (heading wrapped).
    success : bool
        Whether the controller's computation succeeded (the solver reported convergence).
    status : str
        Solver or law status (e.g. ``"Solve_Succeeded"``).
    iterations : int
        Solver iterations (0 for explicit laws).
    solve_time : float
        Wall time of the computation [s].
    fallback : str
        ``""`` if the computed command was applied, else the fallback used.
    tau_rate : float, optional
        Rate [1/s] at which the virtual point moves from ``tau`` over the step; ``None``
        means ``u[0]`` (no dead time). With a dead time it is the ``u_tau`` commanded
        that long earlier, the partner of the steering the kite now receives.
    events : tuple of StepEvent
        What happened beside the computation (e.g. the path became inadmissible in the wind
        and a fallback path is flown, :mod:`kitempfc.control.wind_frame`); empty by default.
    plan : PlanDiagnostics or None
        A predictive controller's plan (predictions, cost, terminal constraints); ``None``
        for a controller without one.
    path : Path or None
        The path this step followed when a supervisor flies another one than the path set (a
        fallback path, :mod:`kitempfc.control.wind_frame` in the ground frame); ``None``: the path set.
    """

    u: NDArray[np.float64]
    tau: float
    error: NDArray[np.float64]
    success: bool
    status: str
    iterations: int
    solve_time: float
    fallback: str = ""
    tau_rate: float | None = None
    events: tuple[StepEvent, ...] = ()
    plan: PlanDiagnostics | None = None
    path: Path | None = None


class FallbackPolicy(Protocol):
    """An explicit control law used when the NLP fails (e.g. the vector field of §4)."""

    def __call__(
        self,
        q: NDArray[np.float64],
        tau: float,
        *,
        path: Path,
        wind: NDArray[np.float64],
        tether_length: float,
        reel_rate: float,
    ) -> ArrayLike:
        """Return ``(u_tau, u_gamma)`` for the measured state and virtual point."""
        ...


@runtime_checkable
class ClosedLoopController(Protocol):
    """What :func:`~kitempfc.sim.simulate.simulate` needs from a controller: the controller contract.

    Every controller of the library implements it (the MPFC, the field controller, the tracking
    and guidance baselines, the wind-frame and fault wrappers). Its timing is its own (``dt``),
    and so is what its command means (``command_kind``); what a step planned, if anything, is in
    :attr:`StepResult.plan`.
    """

    @property
    def dt(self) -> float:
        """Sampling time [s] of the controller (> 0): the simulator calls :meth:`step` every ``dt``."""
        ...

    @property
    def command_kind(self) -> InputKind:
        """What ``StepResult.u[1]`` is: the heading rate or the set steering."""
        ...

    @property
    def command_bound(self) -> float:
        """The bound ``b`` of every command, ``|u[1]| <= b``, in the unit of :attr:`command_kind`."""
        ...

    @property
    def kite(self) -> KiteParameters:
        """The kite the controller assumes (glide ratio, tether length)."""
        ...

    def reset(self, tau: float | None = None) -> None:
        """Forget internal state before a run (optionally start the virtual point at ``tau``)."""
        ...

    def set_path(self, path: Path) -> None:
        """Switch the reference path (same family)."""
        ...

    def step(
        self,
        q: ArrayLike,
        *,
        wind: ArrayLike = ...,
        tether_length: float | None = ...,
        reel_rate: float = ...,
    ) -> StepResult:
        """The command for the estimated state ``q = (theta, phi, gamma)`` [rad] and the given wind [m/s],
        tether length [m] and reel rate [m/s].

        A controller whose prediction uses the kite speed or the actual steering also takes them, as
        the keywords ``kite_speed`` [m/s] and ``steering`` [-]; the simulator passes them when the
        estimator gives them (:attr:`kitempfc.sim.interfaces.Estimate.kite_speed`)."""
        ...


@runtime_checkable
class PathFollowingController(ClosedLoopController, Protocol):
    """A controller whose path and turn-rate bound a wrapper can read (e.g. the wind-frame wrapper)."""

    @property
    def path(self) -> Path:
        """The path followed now."""
        ...

    @property
    def u_gamma_max(self) -> float:
        """The heading-rate bound [rad/s] the controller checks its paths against (Assumption 4)."""
        ...
