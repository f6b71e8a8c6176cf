r"""The plant of the flight replay (:mod:`kitempfc.data.replay`): the kite with the laws identified from flight data.

:class:`IdentifiedLawPlant` (a :class:`~kitempfc.system.plants.KitePlant`) is the kite on the sphere,

.. math:: \dot\vartheta = s\cos\gamma,\quad \dot\varphi\cos\vartheta = s\sin\gamma,\quad \dot L = z,

with

* **speed** :math:`s = v_k/L` from the paper's law with the identified glide ratio :math:`E` and
  shear exponent :math:`\alpha` (:func:`kitempfc.data.laws.paper_speed`): the wind the simulator
  passes is the wind at the height ``wind_height`` (the cycle's mean traction height), scaled to the
  kite's height :math:`h = L\sin\vartheta` (at least the anemometer height) by
  :math:`(h/h_w)^\alpha`;
* **heading rate** from the identified turn-rate law on the *set* steering, delayed by its dead time
  :math:`d` (:func:`kitempfc.data.laws.turn_rate` with ``steering="set"``):
  :math:`\dot\gamma(t) = c_1 v_a(t)\,\delta_\mathrm{set}(t-d) + c_0 v_a(t) + c_2\,g\cos\vartheta\sin\gamma/v_k`.

The controller commands a heading rate :math:`u_\gamma`. A :class:`SteeringMap` (what a flight
computer does) inverts the turn-rate law at the *current* state to the set steering
:math:`\delta_\mathrm{set}` that would give :math:`u_\gamma`, clipped to the kite's range
:math:`\pm\delta_\mathrm{max}`; the plant turns at the law's rate for the set steering of :math:`d`
seconds earlier, at the state it has then. Without saturation and without the dead time the map and
the plant cancel exactly (the heading rate is :math:`u_\gamma`). :class:`TurnLaw` and :class:`SteeringMap`
live in :mod:`kitempfc.system.steering` (re-exported by :mod:`kitempfc.data.replay`).

Stand-ins for what the law needs and the model does not have (:class:`ReplayModel`, read from the
*fit* cycles, never from the replayed one):

* **airspeed** :math:`v_a = r\,v_k`, with :math:`r` the least-squares ratio (through the origin) of the
  Pitot airspeed to the kite speed over the traction samples of the fit cycles;
* **steering range** :math:`\delta_\mathrm{max}` = the largest :math:`|\delta_\mathrm{set}|` of the fit
  cycles' traction samples (the range over which the set-steering law was fitted; compare the
  *actual* steering's saturation in ``docs/flight-data.md``);
* the gravity term divides by :math:`\max(v_k, 3\ \mathrm{m/s})` (the identification leaves out the
  samples below 3 m/s).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError, DataError
from ..system.model import speed
from ..system.plants import PlantState
from ..system.steering import MIN_GRAVITY_SPEED, SteeringMap, TurnLaw
from .laws import REFERENCE_HEIGHT
from .loader import Flight, FlightCycle
from .prediction_models import LawParams

__all__ = [
    "IdentifiedLawPlant",
    "ReplayModel",
    "SteeringLog",
    "replay_model",
    "sample_replay_model",
]


# ------------------------------------------------------------------------------------------------ laws


@dataclass(frozen=True)
class ReplayModel:
    """Everything the replay plant and the controller take from the identification and the fit cycles.

    Attributes
    ----------
    glide_ratio, shear_exponent : float
        :math:`E`, :math:`\\alpha` of the paper's speed law (traction).
    turn : TurnLaw
        Turn-rate law on the set steering (traction).
    steering_limit : float
        Range :math:`\\delta_\\mathrm{max}` of the set steering [-] (largest magnitude on the fit cycles).
    airspeed_ratio : float
        :math:`r = v_a / v_k` [-] (least squares on the fit cycles).
    reference_height : float
        Height of the ground anemometer [m].
    fit_cycles : tuple of int
        The cycles these numbers come from.
    """

    glide_ratio: float
    shear_exponent: float
    turn: TurnLaw
    steering_limit: float
    airspeed_ratio: float
    reference_height: float = REFERENCE_HEIGHT
    fit_cycles: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        v.positive("glide_ratio", self.glide_ratio)
        v.finite("shear_exponent", self.shear_exponent)
        if not (math.isfinite(self.steering_limit) and 0 < self.steering_limit <= 1):
            raise ConfigurationError(
                f"steering_limit must be in (0, 1] (fraction of the range), got {self.steering_limit!r}"
            )
        v.positive("airspeed_ratio", self.airspeed_ratio)
        v.positive("reference_height", self.reference_height, unit="m")


def replay_model(
    params: LawParams, fit_cycles: Sequence[FlightCycle], *, reference_height: float = REFERENCE_HEIGHT
) -> ReplayModel:
    """:class:`ReplayModel` from the traction laws (``read_params(...).laws["traction"]``) and the fit cycles."""
    if not fit_cycles:
        raise ConfigurationError("replay_model needs at least one fit cycle, got none")
    va, vk, ds = [], [], []
    for c in fit_cycles:
        m = c.traction & np.isfinite(c.airspeed) & np.isfinite(c.kite_speed) & (c.kite_speed > MIN_GRAVITY_SPEED)
        va.append(c.airspeed[m])
        vk.append(c.kite_speed[m])
        ds.append(np.abs(c.steering_set[c.traction]))
    a, k = np.concatenate(va), np.concatenate(vk)
    d = np.concatenate(ds)
    if a.size == 0 or not np.any(np.isfinite(d)):
        raise DataError(
            f"fit cycles {[c.cycle_id for c in fit_cycles]} have no traction samples with airspeed and steering"
        )
    ratio = float(np.dot(a, k) / np.dot(k, k))
    turn = TurnLaw(params.gain, params.offset, params.gravity, params.dead_time)
    return ReplayModel(
        params.glide_ratio,
        params.shear_exponent,
        turn,
        float(np.nanmax(d)),
        ratio,
        reference_height,
        tuple(c.cycle_id for c in fit_cycles),
    )


def sample_replay_model(flight: Flight, fit_cycles: Sequence[int]) -> ReplayModel:
    """Identify the laws on ``fit_cycles`` of ``flight`` (:func:`~kitempfc.data.identify.identify`); the model."""
    from .identify import IdentifyConfig, identify

    fit = tuple(int(i) for i in fit_cycles)
    rest = tuple(i for i in flight.cycle_ids if i not in fit) or fit
    ident = identify(flight, IdentifyConfig(fit_cycles=fit, test_cycles=rest, bootstrap=1))
    paper = ident.law("speed_paper").params
    turn = ident.law("turn_rate_set").params
    params = LawParams(
        glide_ratio=paper["glide_ratio"].value,
        shear_exponent=paper["shear_exponent"].value,
        gain=turn["gain"].value,
        offset=turn["offset"].value,
        gravity=turn["gravity"].value,
        dead_time=turn["dead_time"].value,
    )
    return replay_model(params, flight.select(fit).cycles, reference_height=ident.config.reference_height)


# ------------------------------------------------------------------------------------------------ plant


@dataclass(frozen=True)
class SteeringLog:
    """Per plant step: demanded and applied (delayed) set steering [-], saturation, heading rate, command [rad/s]."""

    demanded: NDArray[np.float64]
    applied: NDArray[np.float64]
    saturated: NDArray[np.bool_]
    turn_rate: NDArray[np.float64]
    u_gamma: NDArray[np.float64]


class IdentifiedLawPlant:
    """The kite with the identified speed and turn-rate laws and the set steering's dead time (a ``KitePlant``).

    Parameters
    ----------
    model : ReplayModel
    wind_height : float
        Height [m] at which the wind passed to :meth:`advance` applies (scaled from there to the kite's
        height with the shear exponent).
    substeps : int
        RK4 sub-steps per :meth:`advance` (>= 1).
    """

    def __init__(self, model: ReplayModel, *, wind_height: float, substeps: int = 4) -> None:
        self.model = model
        self.wind_height = v.positive("wind_height", wind_height, unit="m")
        self.substeps = v.positive_int("plant substeps", substeps)
        self.steering_map = SteeringMap(model.turn, model.steering_limit, model.airspeed_ratio)
        self._x = np.zeros(4)
        self._dt: float | None = None
        self._buffer: deque[float] = deque()
        self._log: list[tuple[float, float, bool, float, float]] = []

    def kite_speed(self, x: NDArray[np.float64], wind: NDArray[np.float64], reel_rate: float) -> float:
        """Tangential kite speed :math:`v_k` [m/s] of the paper's law with the wind sheared to the kite's height."""
        theta, L = float(x[0]), float(x[3])
        h = max(L * math.sin(theta), self.model.reference_height)
        scale = (h / self.wind_height) ** self.model.shear_exponent
        s = speed(x[:3], (wind[0] * scale, wind[1] * scale), self.model.glide_ratio, L, reel_rate)
        return float(s) * L

    def _rhs(self, x: NDArray[np.float64], delta: float, wind: NDArray[np.float64], z: float) -> NDArray[np.float64]:
        vk = self.kite_speed(x, wind, z)
        s = vk / x[3]
        va = self.steering_map.airspeed(max(vk, MIN_GRAVITY_SPEED))
        rate = self.model.turn.rate(delta, va, float(x[0]), float(x[2]), vk)
        return np.array([s * math.cos(x[2]), s * math.sin(x[2]) / math.cos(x[0]), rate, z])

    def reset(self, q0: NDArray[np.float64], L0: float) -> PlantState:
        """Start at ``(q0, L0)``; the dead-time buffer is filled at the first step with the steering for u_gamma = 0."""
        self._x = np.array([*np.asarray(q0, dtype=float).reshape(3), float(L0)])
        self._dt = None
        self._buffer = deque()
        self._log = []
        return PlantState(self._x[:3].copy(), float(self._x[3]))

    def _delay_steps(self, dt: float) -> int:
        return v.samples("the plant's steering dead_time", self.model.turn.dead_time, dt)

    def advance(self, u_gamma: float, *, wind: NDArray[np.float64], reel_rate: float, dt: float) -> PlantState:
        """One step of ``dt`` [s]: map ``u_gamma`` to the set steering, turn with the one of ``d`` s earlier."""
        w = np.asarray(wind, dtype=float)
        x = self._x
        vk = self.kite_speed(x, w, reel_rate)
        demanded, sat = self.steering_map(float(u_gamma), float(x[0]), float(x[2]), vk)
        if self._dt is None:
            self._dt = dt
            n = self._delay_steps(dt)
            straight, _ = self.steering_map(0.0, float(x[0]), float(x[2]), vk)
            self._buffer = deque([straight] * n)
        elif abs(dt - self._dt) > 1e-12 * self._dt:
            raise ConfigurationError(f"plant step dt changed from {self._dt!r} s to {dt!r} s; allowed: one dt per run")
        self._buffer.append(demanded)
        applied = self._buffer.popleft()
        rate0 = float(self._rhs(x, applied, w, reel_rate)[2])
        h = dt / self.substeps
        for _ in range(self.substeps):
            k1 = self._rhs(x, applied, w, reel_rate)
            k2 = self._rhs(x + h / 2 * k1, applied, w, reel_rate)
            k3 = self._rhs(x + h / 2 * k2, applied, w, reel_rate)
            k4 = self._rhs(x + h * k3, applied, w, reel_rate)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self._x = x
        self._log.append((demanded, applied, sat, rate0, float(u_gamma)))
        return PlantState(x[:3].copy(), float(x[3]))

    def log(self) -> SteeringLog:
        """The steering of every step since :meth:`reset`."""
        arr = np.array(self._log, dtype=float).reshape(-1, 5)
        return SteeringLog(arr[:, 0], arr[:, 1], arr[:, 2].astype(bool), arr[:, 3], arr[:, 4])
