"""Measurement stages of a :class:`~kitempfc.sim.sensors.SensorChain`: noise, bias, latency,
sample-and-hold, dropouts, frozen channels.

A stage sees a measurement as ten numbers ``(theta, phi, gamma, L, z, v_x, v_y,
v_a, v_k, delta)`` (:func:`pack`), grouped in :class:`Channel`\\ s (one instrument each), and
returns ten new numbers; NaN means "no new value" (a dropout). The packing is defined in
:mod:`.channels`, the dropouts and frozen channels in :mod:`.fault_stages`; all are
re-exported here. Stages are
frozen dataclasses (configuration compared and hashed); their run state
(generator, buffers) is rebuilt by ``reset()``. Formulas: ``docs/wind.md``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from .channels import ALL_CHANNELS, SIZE, Channel, MeasurementStage, _set_channels, pack, unpack
from .fault_stages import Dropout, Freeze, ScheduledDropout

__all__ = [
    "ALL_CHANNELS",
    "SIZE",
    "Bias",
    "Channel",
    "Dropout",
    "Freeze",
    "GaussianDraws",
    "Latency",
    "MeasurementStage",
    "Noise",
    "SampleHold",
    "ScheduledDropout",
    "pack",
    "unpack",
]


class GaussianDraws:
    """Seeded Gaussian noise of a frozen dataclass: ``sigma * n``, ``n`` standard normal, one per entry of ``_sigma``.

    The class defines ``sigma_q`` and ``seed`` (>= 0) and, in its ``__post_init__``, validates
    them (:meth:`_sigmas`, :func:`~kitempfc._validate.seed`), sets ``_sigma`` (the standard
    deviation of each drawn number) and ``_entries`` (the entry of the packed measurement each
    perturbs) and then calls :meth:`reset`; the numbers come from
    ``numpy.random.default_rng(seed)``, in the order of ``_sigma``.
    """

    sigma_q: float | tuple[float, float, float]
    seed: int
    _sigma: NDArray[np.float64]
    _entries: NDArray[np.intp]
    _rng: np.random.Generator

    def _sigmas(self, units: dict[str, str]) -> tuple[tuple[float, float, float], dict[str, float]]:
        """Validate and store ``sigma_q`` [rad] and the fields named in ``units`` (>= 0, in that unit).

        Returns the stored values: ``sigma_q`` (three numbers) and the others by name.
        """
        out: dict[str, float] = {}
        sq = v.angle_triple("sigma_q", self.sigma_q, unit="rad")
        object.__setattr__(self, "sigma_q", sq)
        for name, unit in units.items():
            out[name] = v.nonnegative(name, getattr(self, name), unit=unit)
            object.__setattr__(self, name, out[name])
        return sq, out

    def reset(self) -> None:
        """Re-seed: the next run repeats the noise."""
        object.__setattr__(self, "_rng", np.random.default_rng(self.seed))

    def draw(self) -> NDArray[np.float64]:
        """The next noise sample, ``sigma * n`` (a new array)."""
        return self._sigma * self._rng.standard_normal(self._sigma.size)

    def perturb(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """The packed measurement ``y`` with the next noise sample added to its entries (a new array)."""
        out = y.copy()
        out[self._entries] += self.draw()
        return out


@dataclass(frozen=True)
class Noise(GaussianDraws):
    """Independent zero-mean Gaussian noise per channel.

    ``y + sigma * n`` with ``n`` eight standard normal numbers per sample from
    ``numpy.random.default_rng(seed)`` for the first eight entries and, when the kite speed or the
    steering has noise, two more from ``numpy.random.default_rng([seed, 1])`` (so that the noise of
    the other channels does not depend on them); re-seeded by :meth:`reset`.

    Parameters
    ----------
    sigma_q : float or (3,) floats
        On ``(theta, phi, gamma)`` [rad], >= 0.
    sigma_L : float
        On the tether length [m], >= 0.
    sigma_z : float
        On the reel rate [m/s], >= 0.
    sigma_wind : float
        On each wind component [m/s], >= 0.
    sigma_airspeed : float
        On the airspeed [m/s], >= 0.
    sigma_kite_speed : float
        On the kite speed [m/s], >= 0.
    sigma_steering : float
        On the actual steering [-], >= 0.
    seed : int
        >= 0.
    """

    sigma_q: float | tuple[float, float, float] = 0.0
    sigma_L: float = 0.0
    sigma_z: float = 0.0
    sigma_wind: float = 0.0
    sigma_airspeed: float = 0.0
    seed: int = 0
    sigma_kite_speed: float = 0.0
    sigma_steering: float = 0.0
    _sigma: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _entries: NDArray[np.intp] = field(init=False, repr=False, compare=False)
    _rng: np.random.Generator = field(init=False, repr=False, compare=False)
    _extra: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _rng_extra: np.random.Generator = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        units = {"sigma_L": "m", "sigma_z": "m/s", "sigma_wind": "m/s", "sigma_airspeed": "m/s"}
        sq, s = self._sigmas({**units, "sigma_kite_speed": "m/s", "sigma_steering": ""})
        object.__setattr__(self, "seed", v.seed("noise seed", self.seed))
        sw = s["sigma_wind"]
        sigma = [*sq, s["sigma_L"], s["sigma_z"], sw, sw, s["sigma_airspeed"]]
        object.__setattr__(self, "_sigma", np.array(sigma))
        object.__setattr__(self, "_entries", np.arange(8))
        object.__setattr__(self, "_extra", np.array([s["sigma_kite_speed"], s["sigma_steering"]]))
        self.reset()

    def reset(self) -> None:
        """Re-seed both generators: the next run repeats the noise."""
        super().reset()
        object.__setattr__(self, "_rng_extra", np.random.default_rng([self.seed, 1]))

    def apply(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``y + sigma * n``."""
        out = self.perturb(y)
        if self._extra[0] > 0.0 or self._extra[1] > 0.0:
            out[8:10] += self._extra * self._rng_extra.standard_normal(2)
        return out


@dataclass(frozen=True)
class Bias:
    """Constant offsets: ``y + b``.

    Parameters
    ----------
    q : (3,) floats
        On ``(theta, phi, gamma)`` [rad].
    L : float
        [m].
    z : float
        [m/s].
    wind : (2,) floats
        On ``(v_x, v_y)`` [m/s].
    airspeed : float
        [m/s].
    kite_speed : float
        [m/s].
    steering : float
        [-].
    """

    q: tuple[float, float, float] = (0.0, 0.0, 0.0)
    L: float = 0.0
    z: float = 0.0
    wind: tuple[float, float] = (0.0, 0.0)
    airspeed: float = 0.0
    kite_speed: float = 0.0
    steering: float = 0.0
    _b: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        q = tuple(float(x) for x in v.vector("bias q (rad)", self.q, 3))
        w = tuple(float(x) for x in v.vector("bias wind (m/s)", self.wind, 2))
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "wind", w)
        object.__setattr__(self, "L", v.finite("bias L", self.L, unit="m"))
        object.__setattr__(self, "z", v.finite("bias z", self.z, unit="m/s"))
        object.__setattr__(self, "airspeed", v.finite("bias airspeed", self.airspeed, unit="m/s"))
        object.__setattr__(self, "kite_speed", v.finite("bias kite_speed", self.kite_speed, unit="m/s"))
        object.__setattr__(self, "steering", v.finite("bias steering", self.steering))
        object.__setattr__(
            self, "_b", np.array([*q, self.L, self.z, *w, self.airspeed, self.kite_speed, self.steering])
        )

    def reset(self) -> None:
        """Nothing to reset."""

    def apply(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``y + b``."""
        return y + self._b


@dataclass(frozen=True)
class Latency:
    """Transport delay: at ``t`` the channels carry their values of ``t - delay``.

    The stage buffers what it receives; at ``t`` it delivers the newest
    buffered value taken at or before ``t - delay`` (exact when ``delay`` is a
    whole number of controller samples, else the sample before), and before
    ``t0 + delay`` the first value received at ``t0`` (as a dead time starts
    from a known value). The time stamp stays ``t`` (the latency is not announced).

    Parameters
    ----------
    delay : float
        ``d`` [s], >= 0.
    channels : Channel or tuple of Channel
        The delayed channels. Default all.
    """

    delay: float
    channels: Channel | tuple[Channel, ...] = ALL_CHANNELS
    _mask: NDArray[np.bool_] = field(init=False, repr=False, compare=False)
    _buf: deque[tuple[float, NDArray[np.float64]]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "delay", v.nonnegative("latency delay", self.delay, unit="s"))
        _set_channels(self, "latency channels")
        self.reset()

    def reset(self) -> None:
        """Empty the buffer."""
        object.__setattr__(self, "_buf", deque())

    def apply(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """The delayed measurement."""
        buf = self._buf
        buf.append((t, y.copy()))
        cutoff = t - self.delay + 1e-9
        while len(buf) > 1 and buf[1][0] <= cutoff:
            buf.popleft()
        out = y.copy()
        out[self._mask] = buf[0][1][self._mask]
        return out


@dataclass(frozen=True)
class SampleHold:
    """Channels updated at a lower rate: a new value at the first sample of each period, held in between.

    The channel takes a new value at the first sample with
    ``floor((t - offset) / period)`` larger than at its last update.

    Parameters
    ----------
    period : float
        Update period [s], > 0 (e.g. 1 s for the Kitepower ground anemometer).
    channels : Channel or tuple of Channel
        The held channels. Default the wind.
    offset : float
        Phase of the update grid [s].
    """

    period: float
    channels: Channel | tuple[Channel, ...] = Channel.WIND
    offset: float = 0.0
    _mask: NDArray[np.bool_] = field(init=False, repr=False, compare=False)
    _period_index: list[int | None] = field(init=False, repr=False, compare=False)
    _held: list[NDArray[np.float64]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "period", v.positive("sample-and-hold period", self.period, unit="s"))
        object.__setattr__(self, "offset", v.finite("sample-and-hold offset", self.offset, unit="s"))
        _set_channels(self, "sample-and-hold channels")
        self.reset()

    def reset(self) -> None:
        """Forget the held value."""
        object.__setattr__(self, "_period_index", [None])
        object.__setattr__(self, "_held", [np.empty(0)])

    def apply(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """The measurement with the held channels."""
        k = math.floor((t - self.offset) / self.period + 1e-9)
        out = y.copy()
        if k != self._period_index[0]:
            self._period_index[0] = k
            self._held[0] = y[self._mask].copy()
        else:
            out[self._mask] = self._held[0]
        return out
