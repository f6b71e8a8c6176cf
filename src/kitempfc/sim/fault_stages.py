"""Fault stages of a :class:`~kitempfc.sim.sensors.SensorChain`: random and scheduled dropouts, frozen channels.

A dropped channel is NaN ("no new value", :func:`dropped`); a frozen one repeats a value it
had (:class:`Hold`). The campaigns' :class:`~kitempfc.campaign.faults.FaultySensor` and
:class:`~kitempfc.campaign.faults.HoldLastEstimator` are built on the same two pieces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from .channels import ALL_CHANNELS, Channel, _inside, _intervals, _set_channels

__all__ = ["Dropout", "Freeze", "Hold", "ScheduledDropout", "dropped"]


def dropped(y: NDArray[np.float64], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``y`` with the entries of ``mask`` NaN (a new array)."""
    out = y.copy()
    out[mask] = math.nan
    return out


class Hold:
    """The last value of some entries of the packed measurement, to repeat while they are stuck or missing.

    Parameters
    ----------
    mask : (10,) bool
        The held entries (:func:`~kitempfc.sim.channels.channel_mask`).
    """

    def __init__(self, mask: NDArray[np.bool_]) -> None:
        self.mask = mask
        self.value: NDArray[np.float64] | None = None

    def reset(self) -> None:
        """Forget the held value."""
        self.value = None

    def keep(self, y: NDArray[np.float64]) -> None:
        """Hold the entries of ``y`` (a copy)."""
        self.value = y[self.mask].copy()

    def repeat(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``y`` with the held value in the held entries (a new array; ``y`` itself before a value is held)."""
        out = y.copy()
        if self.value is not None:
            out[self.mask] = self.value
        return out


@dataclass(frozen=True)
class Dropout:
    """Random dropouts: at each sample, with probability ``probability``, the channels become NaN.

    One uniform number per sample from ``numpy.random.default_rng(seed)`` (re-seeded by
    :meth:`reset`); all the stage's channels drop together.

    Parameters
    ----------
    probability : float
        ``0 <= p <= 1``.
    channels : Channel or tuple of Channel
        Default all.
    seed : int
        >= 0.
    """

    probability: float
    channels: Channel | tuple[Channel, ...] = ALL_CHANNELS
    seed: int = 0
    _mask: NDArray[np.bool_] = field(init=False, repr=False, compare=False)
    _rng: np.random.Generator = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        p = v.nonnegative("dropout probability", self.probability)
        if p > 1.0:
            raise ConfigurationError(f"dropout probability must be <= 1, got {p!r}")
        object.__setattr__(self, "probability", p)
        object.__setattr__(self, "seed", v.seed("dropout seed", self.seed))
        _set_channels(self, "dropout channels")
        self.reset()

    def reset(self) -> None:
        """Re-seed: the next run drops the same samples."""
        object.__setattr__(self, "_rng", np.random.default_rng(self.seed))

    def apply(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``y`` with the channels NaN at a dropped sample."""
        return dropped(y, self._mask) if self._rng.random() < self.probability else y.copy()


@dataclass(frozen=True)
class ScheduledDropout:
    """The channels are NaN for ``start <= t < end`` of each interval (a scheduled outage).

    Parameters
    ----------
    intervals : tuple of (start, end)
        [s], ``start < end``.
    channels : Channel or tuple of Channel
        Default all.
    """

    intervals: tuple[tuple[float, float], ...]
    channels: Channel | tuple[Channel, ...] = ALL_CHANNELS
    _mask: NDArray[np.bool_] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "intervals", _intervals("dropout intervals", self.intervals))
        _set_channels(self, "dropout channels")

    def reset(self) -> None:
        """Nothing to reset."""

    def apply(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``y`` with the channels NaN inside an interval."""
        return dropped(y, self._mask) if _inside(t, self.intervals) else y.copy()


@dataclass(frozen=True)
class Freeze:
    """A stuck sensor: inside each interval the channels repeat their value of the last sample before it.

    A fault the estimator cannot see (the values are finite). If the first
    sample of a run falls inside an interval, its own value is frozen.

    Parameters
    ----------
    intervals : tuple of (start, end)
        [s], ``start < end``; stuck for ``start <= t < end``.
    channels : Channel or tuple of Channel
        Default all.
    """

    intervals: tuple[tuple[float, float], ...]
    channels: Channel | tuple[Channel, ...] = ALL_CHANNELS
    _mask: NDArray[np.bool_] = field(init=False, repr=False, compare=False)
    _hold: Hold = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "intervals", _intervals("freeze intervals", self.intervals))
        _set_channels(self, "freeze channels")
        self.reset()

    def reset(self) -> None:
        """Forget the last value."""
        object.__setattr__(self, "_hold", Hold(self._mask))

    def apply(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``y``, with the channels stuck inside an interval."""
        hold = self._hold
        if hold.value is not None and _inside(t, self.intervals):
            return hold.repeat(y)
        hold.keep(y)
        return y.copy()
