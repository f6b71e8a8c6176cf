"""Flight data in the library's conventions: a cycle's samples (:class:`FlightCycle`), its data quality,
the flight phases and a flight of several cycles.

Made by :func:`kitempfc.data.loader.load_cycle` and :func:`~kitempfc.data.loader.load_flight` (the
mapping from the data set's columns is described there); :mod:`kitempfc.data.loader` re-exports
every name here.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from ..errors import DataError

__all__ = ["DataQuality", "Flight", "FlightCycle", "FlightPhase"]


class FlightPhase(IntEnum):
    """Flight phase of a sample, from the data set's ``phase`` column (0-5).

    ``phase`` 1 and 2 (the two parts of reel-out) are :attr:`TRACTION`, 4 (reel-in) is
    :attr:`RETRACTION`; 0 and 5 (the two parts of the reel-in to reel-out transition) and 3
    (reel-out to reel-in) are :attr:`TRANSITION`.
    """

    TRANSITION = 0
    TRACTION = 1
    RETRACTION = 2


@dataclass(frozen=True)
class DataQuality:
    """Data-quality report of one cycle file.

    Attributes
    ----------
    n_samples : int
        Number of rows.
    duration : float
        Last minus first time stamp [s].
    sample_interval : float
        Median time step [s] (0.1 s for this data set).
    gaps : tuple of (float, float)
        ``(t, dt)`` for every time step longer than 1.5 sample intervals: time [s from the
        cycle start] at the end of the gap and the step [s]. Non-increasing steps are an error.
    nan_counts : dict of str to int
        Number of NaN / empty entries per column, over all columns of the file (including those
        the loader does not read); columns without any are left out.
    wind_update_interval : float
        Median time [s] between changes of ``ground_wind_velocity`` (the ground anemometer
        updates at about 1 Hz; between updates the value is repeated). ``nan`` if it never changes.
    wind_direction_update_interval : float
        The same for ``ground_upwind_direction`` [s].
    """

    n_samples: int
    duration: float
    sample_interval: float
    gaps: tuple[tuple[float, float], ...]
    nan_counts: dict[str, int]
    wind_update_interval: float
    wind_direction_update_interval: float

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dictionary."""
        return {
            "n_samples": self.n_samples,
            "duration_s": self.duration,
            "sample_interval_s": self.sample_interval,
            "gaps": [list(g) for g in self.gaps],
            "nan_counts": dict(self.nan_counts),
            "wind_update_interval_s": self.wind_update_interval,
            "wind_direction_update_interval_s": self.wind_direction_update_interval,
        }


@dataclass(frozen=True, eq=False)
class FlightCycle:
    r"""One pumping cycle of flight data in the library's conventions.

    All arrays have length ``n`` (one entry per sample, 10 Hz) and are read-only.

    Attributes
    ----------
    cycle_id : int
        Cycle number (from the file name ``..._NNNN.csv``, else given).
    source : str
        File the cycle was read from.
    t0_unix : float
        Unix time of the first sample [s].
    t : array
        Time from the first sample [s].
    theta, phi, gamma : array
        Elevation :math:`\vartheta`, azimuth :math:`\varphi` (from downwind, positive clockwise
        seen from above) and heading :math:`\gamma` (0 = towards the zenith, +pi/2 = increasing
        :math:`\varphi`), wrapped to (-pi, pi] [rad].
    tether_length : array
        :math:`L` = radial distance of the kite [m].
    reel_rate : array
        :math:`z = \dot L` measured at the drum [m/s], positive for reel-out.
    theta_dot, phi_dot : array
        :math:`\dot\vartheta` and :math:`\dot\varphi` [rad/s] from the ``kite_0`` velocity
        projected on the local north and east directions (divided by :math:`L` and
        :math:`L\cos\vartheta`).
    kite_speed : array
        Tangential kite speed :math:`v_k` [m/s]: the ``kite_0`` velocity projected on the tangent
        plane of the sphere.
    radial_speed : array
        Radial component of the ``kite_0`` velocity [m/s], positive outwards.
    airspeed : array
        Pitot airspeed :math:`v_a` [m/s] (``airspeed_apparent_windspeed``).
    steering_set, steering_actual : array
        Set and realised steering :math:`\delta` [-], as a fraction of the range in one direction
        (the data set's percent divided by 100), in [-1, 1].
    depower_set, depower_actual : array
        Set and realised depower [-], fraction of the full range.
    tether_force : array
        Tether force at the ground station [N].
    wind_speed : array
        Ground anemometer wind speed (6 m height) [m/s], updated at about 1 Hz.
    wind_upwind_direction : array
        Ground wind vane direction the wind comes from, clockwise from north [rad].
    reference_upwind_direction : array
        Upwind direction of the data set's wind reference frame (``est_upwind_direction``, a
        running average), clockwise from north [rad]; the x axis of the library frame points the
        opposite way (downwind).
    wind : array, shape (n, 2)
        Ground wind vector ``(v_x, v_y)`` [m/s] in the library frame of the sample: x downwind
        along the reference direction, y 90 deg clockwise of x seen from above (towards
        increasing :math:`\varphi`).
    height : array
        Kite height above the ground station [m].
    phase : array of int
        :class:`FlightPhase` code per sample.
    phase_index : array of int
        The data set's own ``phase`` column (0-5), for finer splits.
    pattern_section : array of int
        The data set's ``pattern_section`` (0 left turn, 1 left-to-right straight, 2 right turn,
        3 right-to-left straight, -1 other; seen from the ground station).
    quality : DataQuality
        Data-quality report of the file.
    """

    cycle_id: int
    source: str
    t0_unix: float
    t: NDArray[np.float64]
    theta: NDArray[np.float64]
    phi: NDArray[np.float64]
    gamma: NDArray[np.float64]
    tether_length: NDArray[np.float64]
    reel_rate: NDArray[np.float64]
    theta_dot: NDArray[np.float64]
    phi_dot: NDArray[np.float64]
    kite_speed: NDArray[np.float64]
    radial_speed: NDArray[np.float64]
    airspeed: NDArray[np.float64]
    steering_set: NDArray[np.float64]
    steering_actual: NDArray[np.float64]
    depower_set: NDArray[np.float64]
    depower_actual: NDArray[np.float64]
    tether_force: NDArray[np.float64]
    wind_speed: NDArray[np.float64]
    wind_upwind_direction: NDArray[np.float64]
    reference_upwind_direction: NDArray[np.float64]
    wind: NDArray[np.float64]
    height: NDArray[np.float64]
    phase: NDArray[np.int8]
    phase_index: NDArray[np.int8]
    pattern_section: NDArray[np.int8]
    quality: DataQuality = field(repr=False)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    @property
    def dt(self) -> float:
        """Median sample interval [s]."""
        return self.quality.sample_interval

    @property
    def q(self) -> NDArray[np.float64]:
        """States ``(theta, phi, gamma)`` as an array of shape (n, 3) [rad]."""
        return np.column_stack([self.theta, self.phi, self.gamma])

    @property
    def angular_speed(self) -> NDArray[np.float64]:
        r"""Angular speed on the sphere :math:`s = v_k / L` [rad/s]."""
        return self.kite_speed / self.tether_length

    @property
    def traction(self) -> NDArray[np.bool_]:
        """Mask of the traction (reel-out) samples."""
        return self.phase == FlightPhase.TRACTION

    @property
    def retraction(self) -> NDArray[np.bool_]:
        """Mask of the retraction (reel-in) samples."""
        return self.phase == FlightPhase.RETRACTION

    @property
    def transition(self) -> NDArray[np.bool_]:
        """Mask of the transition samples."""
        return self.phase == FlightPhase.TRANSITION

    def mask(self, phase: str | FlightPhase) -> NDArray[np.bool_]:
        """Mask of the samples of ``phase`` ("traction", "retraction", "transition" or "all")."""
        if isinstance(phase, str) and phase == "all":
            return np.ones(self.n, dtype=bool)
        return self.phase == _phase(phase)


@dataclass(frozen=True, eq=False)
class Flight:
    """Several cycles of one flight, in the order given (normally chronological)."""

    cycles: tuple[FlightCycle, ...]

    @property
    def cycle_ids(self) -> tuple[int, ...]:
        """The cycle numbers."""
        return tuple(c.cycle_id for c in self.cycles)

    def cycle(self, cycle_id: int) -> FlightCycle:
        """The cycle numbered ``cycle_id``; raises :class:`~kitempfc.errors.DataError` if absent."""
        for c in self.cycles:
            if c.cycle_id == cycle_id:
                return c
        raise DataError(f"cycle {cycle_id} is not in this flight; cycles: {list(self.cycle_ids)}")

    def select(self, cycle_ids: Iterable[int]) -> Flight:
        """A flight with only the cycles ``cycle_ids`` (in that order)."""
        return Flight(tuple(self.cycle(i) for i in cycle_ids))

    def __len__(self) -> int:
        return len(self.cycles)


def _phase(phase: str | FlightPhase) -> FlightPhase:
    if isinstance(phase, FlightPhase):
        return phase
    try:
        return FlightPhase[str(phase).upper()]
    except KeyError:
        names = ", ".join(p.name.lower() for p in FlightPhase)
        raise DataError(f"unknown flight phase {phase!r}; allowed: {names}, all") from None
