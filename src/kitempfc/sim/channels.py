"""The packed measurement of the measurement stages: ten numbers in :class:`Channel`\\ s.

A stage of a :class:`~kitempfc.sim.sensors.SensorChain` sees a measurement as ten numbers
``(theta, phi, gamma, L, z, v_x, v_y, v_a, v_k, delta)`` (:func:`pack`), grouped in
:class:`Channel`\\ s (one instrument each), and returns ten new numbers
(:class:`MeasurementStage`); NaN means "no new value" (a dropout).
"""

from __future__ import annotations

from enum import Enum
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from .interfaces import Measurement

__all__ = ["ALL_CHANNELS", "SIZE", "Channel", "MeasurementStage", "channel_mask", "pack", "unpack"]

#: Entries of the packed measurement ``(theta, phi, gamma, L, z, v_x, v_y, v_a, v_k, delta)``.
SIZE = 10


class Channel(Enum):
    """A measured quantity (one instrument): the entries of the packed measurement it owns."""

    Q = "q"  #: (theta, phi, gamma) [rad]
    L = "L"  #: tether length [m]
    Z = "z"  #: reel rate [m/s]
    WIND = "wind"  #: horizontal wind (v_x, v_y) [m/s]
    AIRSPEED = "airspeed"  #: apparent wind speed at the kite v_a [m/s]
    KITE_SPEED = "kite_speed"  #: kite speed over the ground v_k [m/s] (a GPS)
    STEERING = "steering"  #: actual steering delta [-] (the steering actuator's position)

    @property
    def entries(self) -> slice:
        """Slice of the packed measurement."""
        return _SLICES[self]


_SLICES = {
    Channel.Q: slice(0, 3),
    Channel.L: slice(3, 4),
    Channel.Z: slice(4, 5),
    Channel.WIND: slice(5, 7),
    Channel.AIRSPEED: slice(7, 8),
    Channel.KITE_SPEED: slice(8, 9),
    Channel.STEERING: slice(9, 10),
}

#: Every channel, in packing order.
ALL_CHANNELS: tuple[Channel, ...] = tuple(Channel)


def _channels(name: str, raw: object) -> tuple[Channel, ...]:
    items = (raw,) if isinstance(raw, Channel) else raw
    if not isinstance(items, (tuple, list)) or not items or not all(isinstance(c, Channel) for c in items):
        allowed = ", ".join(f"Channel.{c.name}" for c in Channel)
        raise ConfigurationError(f"{name} must be a Channel or a non-empty tuple of them ({allowed}), got {raw!r}")
    return tuple(dict.fromkeys(items))


def _set_channels(stage: Any, name: str) -> None:
    """Validate the ``channels`` field of a frozen stage; store it as a tuple and its mask as ``_mask``."""
    ch = _channels(name, stage.channels)
    object.__setattr__(stage, "channels", ch)
    object.__setattr__(stage, "_mask", channel_mask(ch))


def channel_mask(channels: tuple[Channel, ...]) -> NDArray[np.bool_]:
    """``True`` at the entries of the packed measurement that ``channels`` own."""
    m = np.zeros(SIZE, dtype=bool)
    for c in channels:
        m[c.entries] = True
    return m


def _intervals(name: str, raw: object) -> tuple[tuple[float, float], ...]:
    items = raw if isinstance(raw, (tuple, list)) else None
    if not items:
        raise ConfigurationError(f"{name} must be a non-empty tuple of (start, end) pairs in s, got {raw!r}")
    out = []
    for it in items:
        if not isinstance(it, (tuple, list)) or len(it) != 2:
            raise ConfigurationError(f"{name} must be (start, end) pairs in s, got the entry {it!r}")
        a = v.finite(f"{name} start", it[0], unit="s")
        b = v.finite(f"{name} end", it[1], unit="s")
        if not a < b:
            raise ConfigurationError(f"{name} needs start < end, got ({a!r}, {b!r})")
        out.append((a, b))
    return tuple(out)


def _inside(t: float, intervals: tuple[tuple[float, float], ...]) -> bool:
    return any(a <= t < b for a, b in intervals)


def pack(m: Measurement) -> NDArray[np.float64]:
    """The ten numbers ``(theta, phi, gamma, L, z, v_x, v_y, v_a, v_k, delta)`` of a measurement (a new array)."""
    y = np.empty(SIZE)
    y[0:3] = m.q
    y[3] = m.L
    y[4] = m.z
    y[5:7] = m.wind
    y[7] = m.airspeed
    y[8] = m.kite_speed
    y[9] = m.steering
    return y


def unpack(t: float, y: NDArray[np.float64]) -> Measurement:
    """The :class:`Measurement` at ``t`` [s] of ten packed numbers."""
    return Measurement(t, y[0:3].copy(), float(y[3]), float(y[4]), y[5:7].copy(), float(y[7]), float(y[8]), float(y[9]))


@runtime_checkable
class MeasurementStage(Protocol):
    """One step of a :class:`SensorChain`: ten packed numbers in, ten out."""

    def reset(self) -> None:
        """Start a run."""
        ...

    def apply(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Map the packed measurement ``y`` at time ``t`` [s] (do not modify ``y``)."""
        ...
