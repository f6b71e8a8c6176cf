"""Horizontal wind models ``v_w(t)`` [m/s] for the plant and the controller.

The wind vector lives in the ground plane; its x axis points downwind of the
ground station at azimuth ``phi = 0`` (see ``docs/conventions.md``).

A :class:`WindModel` depends on time only. A :class:`WindField` (a profile, a
turbulence box) depends on time and position; the simulator samples it at the
kite's position ``L (cos theta cos phi, cos theta sin phi, sin theta)`` [m] and
passes its horizontal part to the plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError

__all__ = ["ConstantWind", "GustyWind", "WindField", "WindModel", "kite_position"]

#: Most sinusoids per component of :class:`GustyWind` (each is summed at every call).
MAX_MODES = 10_000


@runtime_checkable
class WindModel(Protocol):
    """Anything that returns the horizontal wind vector at time ``t`` [s]."""

    def __call__(self, t: float) -> NDArray[np.float64]:
        """Return ``(v_x, v_y)`` [m/s] at time ``t`` [s]."""
        ...


@runtime_checkable
class WindField(Protocol):
    """Wind that depends on position: ``velocity(t, position)`` in the ground frame."""

    def velocity(self, t: float, position: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return ``(v_x, v_y, v_z)`` [m/s] at time ``t`` [s] and ground-frame ``position`` ``(x, y, z)`` [m]
        (``z`` up, ``x`` along ``phi = 0``)."""
        ...


def kite_position(theta: float, phi: float, tether_length: float) -> NDArray[np.float64]:
    """Ground-frame position ``L (cos theta cos phi, cos theta sin phi, sin theta)`` [m] of the kite."""
    c = math.cos(theta)
    return tether_length * np.array([c * math.cos(phi), c * math.sin(phi), math.sin(theta)])


@dataclass(frozen=True)
class ConstantWind:
    """Constant horizontal wind.

    Parameters
    ----------
    speed : float
        Wind speed [m/s], >= 0. Default 10 m/s (project assumption; the paper
        gives none).
    direction : float
        Direction the wind blows *towards*, measured from the x axis [rad].
        Default 0 (along x, as in the paper's Appendix).
    """

    speed: float = 10.0
    direction: float = 0.0

    def __post_init__(self) -> None:
        v.nonnegative("wind speed", self.speed, unit="m/s")
        v.finite("wind direction", self.direction, unit="rad")

    def __call__(self, t: float) -> NDArray[np.float64]:
        return np.array([self.speed * math.cos(self.direction), self.speed * math.sin(self.direction)])


@dataclass(frozen=True)
class GustyWind:
    """Seeded turbulent wind: a mean wind plus a sum of random sinusoids.

    ``v(t) = mean + intensity * mean_speed * sum_k a_k sin(2 pi f_k t + p_k)``
    per component, with frequencies in ``[0.02, 0.5]`` Hz. Deterministic for a
    given ``seed``; intended for robustness studies.

    Parameters
    ----------
    speed : float
        Mean wind speed [m/s], >= 0.
    direction : float
        Mean direction [rad].
    intensity : float
        Turbulence intensity (standard deviation / mean speed), >= 0.
    seed : int
        Seed of the random phases and amplitudes.
    modes : int
        Number of sinusoids per component, ``1 <= modes <= MAX_MODES`` (10 000).
    """

    speed: float = 10.0
    direction: float = 0.0
    intensity: float = 0.1
    seed: int = 0
    modes: int = 8
    _table: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        v.nonnegative("wind speed", self.speed, unit="m/s")
        v.finite("wind direction", self.direction, unit="rad")
        v.nonnegative("turbulence intensity", self.intensity)
        if v.positive_int("modes", self.modes) > MAX_MODES:
            raise ConfigurationError(f"modes must be <= {MAX_MODES} sinusoids per component, got {self.modes!r}")
        v.seed("wind seed", self.seed)
        rng = np.random.default_rng(self.seed)
        freq = rng.uniform(0.02, 0.5, size=(2, self.modes))
        phase = rng.uniform(0.0, 2 * np.pi, size=(2, self.modes))
        amp = rng.normal(size=(2, self.modes))
        amp *= math.sqrt(2.0 / self.modes)  # unit standard deviation per component
        object.__setattr__(self, "_table", np.stack([freq, phase, amp]))

    def __call__(self, t: float) -> NDArray[np.float64]:
        freq, phase, amp = self._table
        fluct = np.sum(amp * np.sin(2 * np.pi * freq * t + phase), axis=1)
        mean = np.array([math.cos(self.direction), math.sin(self.direction)]) * self.speed
        return mean + self.intensity * self.speed * fluct
