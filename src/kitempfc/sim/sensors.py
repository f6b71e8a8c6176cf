"""Composable sensors: true outputs (ground anemometer, airspeed) and a chain of measurement stages.

A :class:`SensorChain` implements :class:`~kitempfc.sim.interfaces.Sensor`: its
``source`` (default :class:`TrueOutputs`) turns the plant's true output into a
:class:`~kitempfc.sim.interfaces.Measurement`, then each stage maps it, in
order, at every controller sample::

    SensorChain((Latency(0.2), Noise(sigma_q=0.002, seed=1), Dropout(0.05, Channel.WIND, seed=2)))

The stages (defined in :mod:`.sensor_stages`, re-exported here) see the
measurement as ten numbers ``(theta, phi, gamma, L, z, v_x, v_y, v_a, v_k, delta)`` grouped
in :class:`Channel`\\ s and return ten new numbers; NaN means "no new value" (a
dropout). The chain resets every stage at the start of a run. Formulas:
``docs/wind.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.model import KiteParameters, speed, wind_components
from ..system.plants import PlantState
from ..system.wind import WindField, WindModel
from .interfaces import Measurement, Sensor
from .sensor_stages import (
    ALL_CHANNELS,
    Bias,
    Channel,
    Dropout,
    Freeze,
    Latency,
    MeasurementStage,
    Noise,
    SampleHold,
    ScheduledDropout,
    pack,
    unpack,
)

__all__ = [
    "ALL_CHANNELS",
    "Bias",
    "Channel",
    "Dropout",
    "Freeze",
    "GroundAnemometer",
    "Latency",
    "MeasurementStage",
    "Noise",
    "SampleHold",
    "ScheduledDropout",
    "SensorChain",
    "TrueOutputs",
    "apparent_wind_speed",
]


# ---------------------------------------------------------------- true outputs
def apparent_wind_speed(
    q: NDArray[np.float64], tether_length: float, reel_rate: float, wind: NDArray[np.float64], glide_ratio: float
) -> float:
    """Airspeed ``|v_w - v_k|`` [m/s] of the kinematic kite model.

    In the local frame (north, east, radial) the kite moves at
    ``v_k = (s L cos gamma, s L sin gamma, z)`` with ``s`` the model's speed
    (:func:`~kitempfc.system.model.speed`) and the wind is ``(w_N, w_E, w_r)``
    (:func:`~kitempfc.system.model.wind_components`, horizontal wind only).
    """
    th, ph, ga = float(q[0]), float(q[1]), float(q[2])
    w = (float(wind[0]), float(wind[1]))
    w_n, w_e, w_r = wind_components(th, ph, w)
    vk = speed((th, ph, ga), w, glide_ratio, tether_length, reel_rate) * tether_length
    return math.sqrt((w_n - vk * math.cos(ga)) ** 2 + (w_e - vk * math.sin(ga)) ** 2 + (w_r - reel_rate) ** 2)


@dataclass(frozen=True)
class GroundAnemometer:
    """An anemometer at ``height`` [m] above the ground station, measuring a wind field there.

    Parameters
    ----------
    wind : WindField or WindModel
        The wind it sits in (give the simulator's true wind for a consistent run).
    height : float
        Height above the ground station [m], > 0. Default 6 m (the Kitepower V3 mast,
        ``docs/flight-data.md``).
    """

    wind: WindField | WindModel
    height: float = 6.0

    def __post_init__(self) -> None:
        if not isinstance(self.wind, WindField) and not callable(self.wind):
            raise ConfigurationError(
                f"anemometer wind must be a WindField (velocity(t, position)) or a WindModel (t -> (2,)), "
                f"got {self.wind!r}"
            )
        object.__setattr__(self, "height", v.positive("anemometer height", self.height, unit="m"))

    def measure(self, t: float) -> NDArray[np.float64]:
        """Horizontal wind ``(v_x, v_y)`` [m/s] at ``(0, 0, height)`` and time ``t`` [s]."""
        w = self.wind
        if isinstance(w, WindField):
            return np.asarray(w.velocity(t, np.array([0.0, 0.0, self.height])), dtype=float)[:2]
        return np.asarray(w(t), dtype=float)[:2]


@dataclass(frozen=True)
class TrueOutputs:
    """Exact measurement with the wind of a ground anemometer and the airspeed at the kite.

    ``q``, ``L``, ``z`` are the true ones; the wind channel is ``anemometer``'s
    (or, without one, the true wind at the kite the simulator passes); the
    airspeed is the plant's ``PlantState.airspeed`` when finite, else
    :func:`apparent_wind_speed` of the kinematic model with ``kite.glide_ratio``
    (NaN when ``airspeed=False``).

    Parameters
    ----------
    anemometer : GroundAnemometer, optional
        Where the wind is measured. Default: at the kite.
    kite : KiteParameters
        Glide ratio of the kinematic airspeed.
    airspeed : bool
        Whether the airspeed channel is measured.
    kite_speed : bool
        Whether the kite speed over the ground is measured (the plant's ``PlantState.kite_speed``;
        NaN if the plant does not report it). Default False.
    steering : bool
        Whether the actual steering is measured (the plant's ``PlantState.steering``). Default False.
    """

    anemometer: GroundAnemometer | None = None
    kite: KiteParameters = field(default_factory=KiteParameters)
    airspeed: bool = True
    kite_speed: bool = False
    steering: bool = False

    def __post_init__(self) -> None:
        if self.anemometer is not None and not isinstance(self.anemometer, GroundAnemometer):
            raise ConfigurationError(f"anemometer must be a GroundAnemometer or None, got {self.anemometer!r}")
        if not isinstance(self.kite, KiteParameters):
            raise ConfigurationError(f"kite must be KiteParameters, got {self.kite!r}")
        for name in ("airspeed", "kite_speed", "steering"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigurationError(f"{name} must be True or False, got {getattr(self, name)!r}")

    def reset(self) -> None:
        """Nothing to reset."""

    def measure(self, t: float, state: PlantState, *, reel_rate: float, wind: NDArray[np.float64]) -> Measurement:
        """The true outputs at ``t`` [s]."""
        va = math.nan
        if self.airspeed:
            va = float(state.airspeed)
            if not math.isfinite(va):
                va = apparent_wind_speed(state.q, state.L, reel_rate, wind, self.kite.glide_ratio)
        w = self.anemometer.measure(t) if self.anemometer is not None else np.asarray(wind, dtype=float)
        vk = float(state.kite_speed) if self.kite_speed else math.nan
        delta = float(state.steering) if self.steering else math.nan
        return Measurement(t, np.array(state.q, dtype=float), float(state.L), float(reel_rate), w, va, vk, delta)


# ----------------------------------------------------------------------- chain
@dataclass(frozen=True)
class SensorChain:
    """A :class:`~kitempfc.sim.interfaces.Sensor`: ``source`` then the stages, in order.

    Parameters
    ----------
    stages : tuple of MeasurementStage
        Applied in order (may be empty).
    source : Sensor
        The measurement the stages start from. Default :class:`TrueOutputs()`
        (true state, wind at the kite, kinematic airspeed).
    """

    stages: tuple[MeasurementStage, ...] = ()
    source: Sensor = field(default_factory=TrueOutputs)

    def __post_init__(self) -> None:
        raw = self.stages
        stages = tuple(raw) if isinstance(raw, (tuple, list)) else None
        if stages is None or not all(isinstance(s, MeasurementStage) for s in stages):
            raise ConfigurationError(
                f"SensorChain stages must be a tuple of measurement stages (reset(), apply(t, y)), got {raw!r}"
            )
        object.__setattr__(self, "stages", stages)
        if not isinstance(self.source, Sensor):
            raise ConfigurationError(
                f"SensorChain source must be a Sensor (reset(), measure(t, state, *, reel_rate, wind)), "
                f"got {self.source!r}"
            )

    def reset(self) -> None:
        """Reset the source and every stage."""
        self.source.reset()
        for s in self.stages:
            s.reset()

    def measure(self, t: float, state: PlantState, *, reel_rate: float, wind: NDArray[np.float64]) -> Measurement:
        """The source's measurement through the stages."""
        raw = self.source.measure(t, state, reel_rate=reel_rate, wind=wind)
        y = pack(raw)
        for s in self.stages:
            y = s.apply(t, y)
        return unpack(t, y)
