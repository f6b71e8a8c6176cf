"""Contracts of the closed loop that :func:`~kitempfc.sim.simulate.simulate` runs.

One simulator step of length ``dt`` [s] at time ``t = k dt``::

    plant --PlantState--> sensor --Measurement--> estimator --Estimate--> controller
      ^                                                                      |
      +------------- applied u_gamma <------ actuator <------ command u -----+

* :class:`~kitempfc.system.plants.KitePlant` (defined with the plants, re-exported
  here): the simulated kite; owns the *true* state ``(q, L)``.
* :class:`Sensor`: true plant output (time, state, reel rate, true wind) ->
  :class:`Measurement`.
* :class:`Estimator`: measurements -> the controller's information
  (:class:`Estimate`: state, tether length, reel rate, wind).
* :class:`Actuator`: the controller's steering command ``u_gamma`` -> the
  steering input the plant receives.

The controller itself is a :class:`~kitempfc.control.types.ClosedLoopController`.
Only the heading rate ``u_gamma`` passes through the actuator: ``u_tau`` is the
rate of the virtual point, which the controller integrates itself and which
never reaches the kite. Sensor and estimator run at the controller's sampling
instants; plant and actuator at every simulator step.

Every component is reset by the simulator at the start of a run, so one
object can be reused for repeated, reproducible runs (one run at a time).
The library's implementations are in :mod:`kitempfc.sim.components`.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ..control.types import StepResult
from ..system.plants import KitePlant, PlantState

__all__ = [
    "Actuator",
    "Estimate",
    "Estimator",
    "KitePlant",
    "Measurement",
    "PlantState",
    "Sensor",
    "StepRecord",
    "Winch",
]


class Measurement(NamedTuple):
    """What a :class:`Sensor` reports at time ``t``.

    Attributes
    ----------
    t : float
        Time of the measurement [s].
    q : ndarray, shape (3,)
        Measured ``(theta, phi, gamma)`` [rad].
    L : float
        Measured tether length [m].
    z : float
        Measured reel rate [m/s].
    wind : ndarray, shape (2,)
        Measured horizontal wind ``(v_x, v_y)`` [m/s] (at the ground station, or wherever the sensor says).
    airspeed : float
        Measured apparent wind speed at the kite [m/s] (NaN: not measured).
    kite_speed : float
        Measured kite speed over the ground [m/s] (a GPS; NaN: not measured).
    steering : float
        Measured actual steering ``delta`` [-] (the steering actuator's position; NaN: not measured).

    A NaN entry means "no new value at this sample" (a dropout, a sensor not fitted):
    estimators hold or predict through it, they never pass it to the controller.
    """

    t: float
    q: NDArray[np.float64]
    L: float
    z: float
    wind: NDArray[np.float64]
    airspeed: float = math.nan
    kite_speed: float = math.nan
    steering: float = math.nan


class Estimate(NamedTuple):
    """The controller's information at a sampling instant (the arguments of ``controller.step``).

    Attributes
    ----------
    q : ndarray, shape (3,)
        Estimated ``(theta, phi, gamma)`` [rad]; must lie inside Q (the controller refuses others).
    L : float
        Tether length [m], > 0.
    z : float
        Reel rate [m/s].
    wind : ndarray, shape (2,)
        Horizontal wind ``(v_x, v_y)`` [m/s] the controller's prediction uses.
    kite_speed : float
        Estimated kite speed over the ground [m/s] (NaN: the estimator has none). Passed to the
        controller's step as ``kite_speed`` when finite.
    steering : float
        Estimated actual steering ``delta`` [-] (NaN: none). Passed to the controller's step as
        ``steering`` when finite.
    """

    q: NDArray[np.float64]
    L: float
    z: float
    wind: NDArray[np.float64]
    kite_speed: float = math.nan
    steering: float = math.nan


class StepRecord(NamedTuple):
    """Argument of the ``on_step`` callback of :func:`~kitempfc.sim.simulate.simulate`.

    Attributes
    ----------
    k : int
        Simulator step (row of the :class:`~kitempfc.sim.simulate.SimulationResult`).
    t : float
        Time [s].
    measurement : Measurement
        What the sensor reported.
    estimate : Estimate
        What the controller was given.
    result : StepResult
        What the controller returned (``result.u`` is the command, before the actuator).
    """

    k: int
    t: float
    measurement: Measurement
    estimate: Estimate
    result: StepResult


@runtime_checkable
class Sensor(Protocol):
    """Maps the true plant output to a :class:`Measurement`."""

    def reset(self) -> None:
        """Start a run (e.g. re-seed the noise so that runs repeat)."""
        ...

    def measure(self, t: float, state: PlantState, *, reel_rate: float, wind: NDArray[np.float64]) -> Measurement:
        """Measure ``state``, the reel rate ``z`` [m/s] and the true wind ``wind`` [m/s] at time ``t`` [s]."""
        ...


@runtime_checkable
class Estimator(Protocol):
    """Maps measurements to the controller's information."""

    def reset(self) -> None:
        """Start a run (forget the filter state)."""
        ...

    def estimate(self, measurement: Measurement, *, command: NDArray[np.float64] | None) -> Estimate:
        """The controller's information after ``measurement``.

        ``command`` is the controller's previous command ``(u_tau [1/s], u_gamma [rad/s])``
        (``None`` at the first sample), for filters with a prediction step.
        """
        ...


@runtime_checkable
class Winch(Protocol):
    """Maps the scheduled reel rate to the reel rate of the simulator step (a supervisor may change it)."""

    def reset(self) -> None:
        """Start a run."""
        ...

    def reel_rate(self, t: float, scheduled: float, estimate: Estimate | None) -> float:
        """The reel rate [m/s] at time ``t`` [s], given the phase's ``scheduled`` rate [m/s] and the latest
        estimate (``None`` before the first). Called once per simulator step."""
        ...


@runtime_checkable
class Actuator(Protocol):
    """Maps the controller's steering command to the steering input the plant receives."""

    def reset(self) -> None:
        """Start a run (refill delay buffers, restart rate limits)."""
        ...

    def apply(self, command: float, dt: float) -> float:
        """Heading-rate input [rad/s] the plant receives over the next simulator step of ``dt`` [s],
        given the command ``command`` [rad/s] held by the controller. Called once per simulator step."""
        ...
