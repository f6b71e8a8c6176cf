r"""Steering: the turn-rate law, the flight computer's steering map, the steering actuator and a steered kite.

Turn-rate law (identified from the Kitepower V3 flight data, ``docs/flight-data.md``)

.. math:: \dot\gamma = c_1 v_a \delta + c_0 v_a + c_2\,\frac{g\cos\vartheta\sin\gamma}{\max(v_k, v_\mathrm{min})}

with :math:`\delta` the steering [-] (fraction of the full range), :math:`v_a` the airspeed and
:math:`v_k` the kite speed [m/s] (:class:`TurnLaw`). :class:`SteeringMap` inverts it at the current
state to the set steering that gives a demanded heading rate, clipped to the steering range.

:class:`SteeringActuator` is the actuator between the set steering :math:`\delta_\mathrm{set}` and the
actual steering :math:`\delta`: a dead time :math:`d`, a saturation :math:`|\delta_c| \le \delta_\max` and a
first-order lag with a rate limit,

.. math:: \delta_c(t) = \mathrm{clip}(\delta_\mathrm{set}(t - d), \pm\delta_\max),\qquad
          \dot\delta = \mathrm{clip}\big((\delta_c - \delta)/T,\ \pm r\big),

solved exactly for the piecewise-constant set steering (no time discretisation: a step in
:math:`\delta_\mathrm{set}` reaches :math:`\delta` exactly :math:`d` seconds later).

:class:`SteeringKitePlant` is the kinematic kite of the paper flown through that actuator: the paper's
speed law with a glide ratio that falls with the steering, :math:`E(\delta) = E_0 (1 - k_E|\delta|)`,
and the heading rate of the turn-rate law on the actual steering (``docs/plants.md``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from .._build.codegen import BufferedFunction, CompileReport, compile_functions
from ..errors import ConfigurationError
from .model import wind_components
from .plants import InputKind, PlantState

__all__ = [
    "G0",
    "MIN_GRAVITY_SPEED",
    "V3_TURN_LAW",
    "SteeringActuator",
    "SteeringActuatorParameters",
    "SteeringKiteParameters",
    "SteeringKitePlant",
    "SteeringMap",
    "TurnLaw",
    "steered_rk4",
]

#: Standard gravity [m/s^2].
G0 = 9.80665
#: Smallest kite speed [m/s] the gravity term of the turn-rate law divides by.
MIN_GRAVITY_SPEED = 3.0
_TOL = 1e-9  # [s] times closer than this are the same instant (float sums of the step)


@dataclass(frozen=True)
class TurnLaw:
    r"""The turn-rate law :math:`\dot\gamma = c_1 v_a\delta + c_0 v_a + c_2 g\cos\vartheta\sin\gamma/v_k`.

    ``gain`` :math:`c_1` [rad/m] (> 0), ``offset`` :math:`c_0` [rad/m], ``gravity`` :math:`c_2` [-],
    ``dead_time`` the dead time :math:`d` [s] of the steering signal the law was fitted on (the
    :class:`~kitempfc.data.replay.IdentifiedLawPlant` applies it; the actuator of a
    :class:`SteeringKitePlant` has its own).
    """

    gain: float
    offset: float
    gravity: float
    dead_time: float

    def __post_init__(self) -> None:
        if not (isinstance(self.gain, (int, float)) and math.isfinite(self.gain) and self.gain > 0):
            raise ConfigurationError(f"turn-rate gain c1 must be finite and > 0 rad/m, got {self.gain!r}")
        v.finite("turn-rate offset c0", self.offset, unit="rad/m")
        v.finite("turn-rate gravity c2", self.gravity)
        v.nonnegative("steering dead_time", self.dead_time, unit="s")

    def _free(self, airspeed: float, theta: float, gamma: float, kite_speed: float) -> float:
        """The part of the rate that does not depend on the steering [rad/s]."""
        vk = max(kite_speed, MIN_GRAVITY_SPEED)
        return self.offset * airspeed + self.gravity * G0 * math.cos(theta) * math.sin(gamma) / vk

    def rate(self, steering: float, airspeed: float, theta: float, gamma: float, kite_speed: float) -> float:
        """Heading rate [rad/s] for the (already delayed) ``steering`` [-] at the given state."""
        return self.gain * airspeed * steering + self._free(airspeed, theta, gamma, kite_speed)

    def steering_for(self, u_gamma: float, airspeed: float, theta: float, gamma: float, kite_speed: float) -> float:
        """Steering [-] that gives the heading rate ``u_gamma`` [rad/s] at the given state (not clipped)."""
        if not airspeed > 0:
            raise ConfigurationError(f"airspeed must be > 0 m/s to invert the turn-rate law, got {airspeed!r}")
        return (u_gamma - self._free(airspeed, theta, gamma, kite_speed)) / (self.gain * airspeed)


#: The turn-rate law on the *actual* steering identified on cycles 1-10 of the V3 flight data
#: (``docs/flight-data.md``: c1 = 0.179 rad/m, c0 = 0.0049 rad/m, c2 = 0.240; no dead time).
V3_TURN_LAW = TurnLaw(gain=0.179, offset=0.0049, gravity=0.240, dead_time=0.0)


@dataclass(frozen=True)
class SteeringMap:
    """The flight computer's map from a demanded heading rate to the set steering (inverse turn law, clipped).

    ``law`` the turn-rate law it inverts, ``limit`` the set-steering range :math:`\\delta_\\max` [-] in
    (0, 1], ``airspeed_ratio`` :math:`r` [-]: the airspeed stand-in :math:`v_a = r v_k` used when the
    airspeed is not given.
    """

    law: TurnLaw
    limit: float
    airspeed_ratio: float = 1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.limit, (int, float)) and math.isfinite(self.limit) and 0 < self.limit <= 1):
            raise ConfigurationError(
                f"steering map limit must be in (0, 1] (fraction of the range), got {self.limit!r}"
            )
        v.positive("steering map airspeed_ratio", self.airspeed_ratio)

    def airspeed(self, kite_speed: float) -> float:
        """Airspeed stand-in :math:`v_a = r v_k` [m/s]."""
        return self.airspeed_ratio * max(kite_speed, 0.0)

    def __call__(
        self, u_gamma: float, theta: float, gamma: float, kite_speed: float, airspeed: float | None = None
    ) -> tuple[float, bool]:
        """``(delta_set, saturated)`` for the demanded ``u_gamma`` [rad/s] at the given state.

        ``airspeed`` [m/s] is the measured airspeed; without it the stand-in :meth:`airspeed` of
        ``max(kite_speed, MIN_GRAVITY_SPEED)``.
        """
        if airspeed is None or not airspeed > 0:
            va = self.airspeed(max(kite_speed, MIN_GRAVITY_SPEED))
        else:
            va = float(airspeed)
        raw = self.law.steering_for(u_gamma, va, theta, gamma, kite_speed)
        clipped = min(max(raw, -self.limit), self.limit)
        return clipped, clipped != raw


# ------------------------------------------------------------------------------------------------ actuator


def steering_input(steering_map: SteeringMap | None) -> tuple[SteeringMap | None, InputKind]:
    """A steered plant's map and input kind: the set steering without a map, the heading rate with one."""
    if steering_map is not None and not isinstance(steering_map, SteeringMap):
        raise ConfigurationError(f"steering_map must be a SteeringMap or None, got {type(steering_map).__name__}")
    return steering_map, InputKind.STEERING if steering_map is None else InputKind.HEADING_RATE


@dataclass(frozen=True)
class SteeringActuatorParameters:
    r"""Parameters of the steering actuator (:class:`SteeringActuator`).

    Parameters
    ----------
    dead_time : float
        Dead time :math:`d` [s] from the set steering to the actuator (>= 0).
    time_constant : float
        First-order lag time constant :math:`T` [s] (>= 0; 0: no lag, the rate limit alone).
    limit : float
        Saturation :math:`\delta_\max` [-] of the actual steering, in (0, 1].
    rate_limit : float
        Largest :math:`|\dot\delta|` [1/s] (> 0; ``math.inf``: none).

    The defaults are those identified on the V3 flight data (``docs/plants.md``:
    ``python benchmarks/v3_parameters.py``).
    """

    dead_time: float = 0.5
    time_constant: float = 0.0
    limit: float = 0.35
    rate_limit: float = 0.26

    def __post_init__(self) -> None:
        v.nonnegative("actuator dead_time", self.dead_time, unit="s")
        v.nonnegative("actuator time_constant", self.time_constant, unit="s")
        if not (isinstance(self.limit, (int, float)) and math.isfinite(self.limit) and 0 < self.limit <= 1):
            raise ConfigurationError(f"actuator limit must be in (0, 1] (fraction of the range), got {self.limit!r}")
        r = self.rate_limit
        if not (isinstance(r, (int, float)) and not math.isnan(r) and r > 0):
            raise ConfigurationError(f"actuator rate_limit must be > 0 1/s (math.inf: none), got {r!r}")

    @staticmethod
    def ideal() -> SteeringActuatorParameters:
        """No dead time, no lag, no rate limit, full range: the actual steering is the set steering."""
        return SteeringActuatorParameters(dead_time=0.0, time_constant=0.0, limit=1.0, rate_limit=math.inf)


def _evolve(delta: float, target: float, t: float, T: float, r: float) -> float:
    """Actual steering after ``t`` [s] of :math:`\\dot\\delta = \\mathrm{clip}((c-\\delta)/T, \\pm r)` (exact)."""
    if t <= 0.0:
        return delta
    e = target - delta
    if e == 0.0:
        return delta
    s = 1.0 if e > 0 else -1.0
    band = r * T if T > 0.0 else 0.0  # below this error the lag, above it the rate limit governs
    if abs(e) > band:
        t_lin = (abs(e) - band) / r if math.isfinite(r) else 0.0
        if t <= t_lin:
            return delta + s * r * t
        t -= t_lin
        e = s * band
        if T == 0.0:
            return target
    elif T == 0.0:
        return target
    return target - e * math.exp(-t / T)


class SteeringActuator:
    """The stateful steering actuator: dead time, saturation, first-order lag and rate limit, solved exactly.

    :meth:`reset` sets the time to 0 and the actual steering (and the set steering assumed before 0) to
    ``delta0``; :meth:`advance` holds a set steering over ``dt`` and returns the actual steering at
    ``nodes + 1`` equally spaced instants of the step (both ends included).
    """

    def __init__(self, parameters: SteeringActuatorParameters | None = None) -> None:
        self.parameters = parameters if parameters is not None else SteeringActuatorParameters()
        self._t = 0.0
        self._delta = 0.0
        self._history: deque[tuple[float, float]] = deque()  # (time from which, set steering)

    @property
    def time(self) -> float:
        """Time since :meth:`reset` [s]."""
        return self._t

    @property
    def steering(self) -> float:
        """Actual steering :math:`\\delta` [-] now."""
        return self._delta

    def reset(self, delta0: float = 0.0) -> None:
        """Time 0, actual steering ``delta0`` [-] (clipped to the limit), and ``delta0`` set since ever."""
        d0 = v.finite("initial steering delta0", delta0)
        lim = self.parameters.limit
        self._delta = min(max(d0, -lim), lim)
        self._t = 0.0
        self._history = deque([(-math.inf, d0)])

    def advance(self, delta_set: float, dt: float, nodes: int = 1) -> NDArray[np.float64]:
        """Hold ``delta_set`` [-] over ``dt`` [s]; the actual steering at ``nodes + 1`` instants of the step."""
        ds = v.finite("set steering delta_set", delta_set)
        h = v.positive("actuator step dt", dt, unit="s")
        n = nodes if type(nodes) is int and nodes >= 1 else v.positive_int("actuator nodes", nodes)
        p = self.parameters
        T, r, lim = p.time_constant, p.rate_limit, p.limit
        self._history.append((self._t, ds))
        t0 = self._t
        # the delayed, saturated command is piecewise constant: its value from each switch time on
        switches = [(t_k + p.dead_time, min(max(val, -lim), lim)) for t_k, val in self._history]
        j = 0
        while j + 1 < len(switches) and switches[j + 1][0] <= t0 + _TOL:
            j += 1
        out = np.empty(n + 1)
        jumps = T == 0.0 and math.isinf(r)
        if jumps:
            self._delta = switches[j][1]
        out[0] = self._delta
        delta, now = self._delta, t0
        for k in range(1, n + 1):
            end = t0 + h * k / n
            while now < end - _TOL:
                nxt = end
                if j + 1 < len(switches) and switches[j + 1][0] < end - _TOL:
                    nxt = switches[j + 1][0]
                delta = _evolve(delta, switches[j][1], nxt - now, T, r)
                now = nxt
                while j + 1 < len(switches) and switches[j + 1][0] <= now + _TOL:
                    j += 1
            while j + 1 < len(switches) and switches[j + 1][0] <= end + _TOL:
                j += 1
            if jumps:  # no lag and no rate limit: the actual steering is the delayed command, right-continuous
                delta = switches[j][1]
            out[k] = delta
        self._delta, self._t = delta, t0 + h
        # forget set points that can no longer reach the actuator (keep the last one before the window)
        horizon = self._t - p.dead_time - _TOL
        while len(self._history) > 1 and self._history[1][0] <= horizon:
            self._history.popleft()
        return out


# ------------------------------------------------------------------------------------------------ plant


@dataclass(frozen=True)
class SteeringKiteParameters:
    r"""Parameters of the kinematic kite with a steering actuator (:class:`SteeringKitePlant`).

    Parameters
    ----------
    glide_ratio : float
        Glide ratio :math:`E_0` [-] without steering (> 0). Default 2.19, the paper's speed law
        identified on the V3 flight data (``docs/flight-data.md``).
    steering_loss : float
        :math:`k_E` [-] in :math:`E(\delta) = E_0 (1 - k_E|\delta|)`, in [0, 1/δ_max) so that E stays > 0.
        Default 0: the flight data do not show a loss (``docs/plants.md``).
    turn : TurnLaw
        Turn-rate law on the actual steering (default :data:`V3_TURN_LAW`).
    actuator : SteeringActuatorParameters
    """

    glide_ratio: float = 2.19
    steering_loss: float = 0.0
    turn: TurnLaw = V3_TURN_LAW
    actuator: SteeringActuatorParameters = field(default_factory=SteeringActuatorParameters)

    def __post_init__(self) -> None:
        v.positive("glide_ratio E0", self.glide_ratio)
        k = v.nonnegative("steering_loss k_E", self.steering_loss)
        if not isinstance(self.turn, TurnLaw):
            raise ConfigurationError(f"turn must be a TurnLaw, got {type(self.turn).__name__}")
        if not isinstance(self.actuator, SteeringActuatorParameters):
            raise ConfigurationError(f"actuator must be SteeringActuatorParameters, got {type(self.actuator).__name__}")
        if not k * self.actuator.limit < 1:
            raise ConfigurationError(
                f"steering_loss k_E = {k!r} with actuator limit {self.actuator.limit!r}: "
                "E(delta) = E0 (1 - k_E |delta|) must stay > 0; allowed k_E * limit < 1"
            )


def steered_rk4(rhs: Callable[[Any, Any], Any], x: Any, deltas: Any, dt: Any, substeps: int) -> Any:
    """RK4 of ``x' = rhs(x, delta)`` over ``dt`` in ``substeps`` steps.

    ``deltas`` holds the steering at the ``2 * substeps + 1`` half-step nodes of the step.
    """
    h = dt / substeps
    xk = x
    for i in range(substeps):
        d0, d1, d2 = deltas[2 * i], deltas[2 * i + 1], deltas[2 * i + 2]
        k1 = rhs(xk, d0)
        k2 = rhs(xk + h / 2 * k1, d1)
        k3 = rhs(xk + h / 2 * k2, d1)
        k4 = rhs(xk + h * k3, d2)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return xk


def _kinematic_outputs(x: Any, delta: Any, wind: Any, z: Any, E0: Any, kE: Any) -> tuple[Any, Any]:
    """Kite speed and airspeed [m/s] of the kinematic kite at ``x = (theta, phi, gamma, L)`` (CasADi)."""
    w_n, w_e, w_r = wind_components(x[0], x[1], wind)
    E = E0 * (1 - kE * ca.fabs(delta))
    radial = w_r - z
    vk = w_n * ca.cos(x[2]) + w_e * ca.sin(x[2]) + E * radial
    cross = -w_n * ca.sin(x[2]) + w_e * ca.cos(x[2])
    va = ca.sqrt((w_n * ca.cos(x[2]) + w_e * ca.sin(x[2]) - vk) ** 2 + cross**2 + radial**2)
    return vk, va


_STEERING_CACHE: dict[int, tuple[ca.Function, ca.Function, CompileReport]] = {}


def _steering_functions(substeps: int) -> tuple[ca.Function, ca.Function, CompileReport]:
    """The compiled step and probe of :class:`SteeringKitePlant`; the parameters are an input (one build per count)."""
    if substeps in _STEERING_CACHE:
        return _STEERING_CACHE[substeps]
    x = ca.SX.sym("x", 4)
    deltas = ca.SX.sym("delta", 2 * substeps + 1)
    wind = ca.SX.sym("wind", 2)
    z = ca.SX.sym("z")
    dt = ca.SX.sym("dt")
    p = ca.SX.sym("p", 5)  # E0, k_E, c1, c0, c2
    E0, kE, c1, c0, c2 = (p[i] for i in range(5))

    def rhs(xx: Any, d: Any) -> Any:
        vk, va = _kinematic_outputs(xx, d, wind, z, E0, kE)
        s = vk / xx[3]
        rate = c1 * va * d + c0 * va + c2 * G0 * ca.cos(xx[0]) * ca.sin(xx[2]) / ca.fmax(vk, MIN_GRAVITY_SPEED)
        return ca.vertcat(s * ca.cos(xx[2]), s * ca.sin(xx[2]) / ca.cos(xx[0]), rate, z)

    xn = steered_rk4(rhs, x, deltas, dt, substeps)
    vk1, va1 = _kinematic_outputs(xn, deltas[-1], wind, z, E0, kE)
    step = ca.Function("steering_plant_step", [x, deltas, wind, z, dt, p], [xn, ca.vertcat(vk1, va1)])
    d0 = ca.SX.sym("d0")
    vk0, va0 = _kinematic_outputs(x, d0, wind, z, E0, kE)
    probe = ca.Function("steering_plant_probe", [x, d0, wind, z, p], [ca.vertcat(vk0, va0)])
    (fstep, fprobe), report = compile_functions([step, probe], f"kmpfc_steering_plant_{substeps}", mode="auto")
    _STEERING_CACHE[substeps] = (fstep, fprobe, report)
    return fstep, fprobe, report


class SteeringKitePlant:
    r"""Kinematic kite flown through a steering actuator (a :class:`~kitempfc.system.plants.KitePlant`).

    State :math:`(\vartheta, \varphi, \gamma, L)` and the actuator's; per step

    .. math:: v_k = w_N\cos\gamma + w_E\sin\gamma + E(\delta)(w_r - z),\quad
              \dot\vartheta = \frac{v_k}{L}\cos\gamma,\quad \dot\varphi\cos\vartheta = \frac{v_k}{L}\sin\gamma,\quad
              \dot\gamma = c_1 v_a\delta + c_0 v_a + c_2\frac{g\cos\vartheta\sin\gamma}{v_k},\quad \dot L = z,

    with :math:`v_a` the magnitude of the apparent wind of that kinematic velocity. Without a
    ``steering_map`` the input is the set steering (``input_kind`` :attr:`InputKind.STEERING`); with one
    it is the heading rate, mapped at the start of each step to the set steering at the current state and
    airspeed (:attr:`InputKind.HEADING_RATE`).

    Parameters
    ----------
    parameters : SteeringKiteParameters
    steering_map : SteeringMap, optional
    substeps : int
        RK4 sub-steps per :meth:`advance` (>= 1).

    Attributes
    ----------
    compile_report : CompileReport
        How the step function was obtained (compiled, cached, or interpreted without a C compiler).
    """

    def __init__(
        self,
        parameters: SteeringKiteParameters | None = None,
        *,
        steering_map: SteeringMap | None = None,
        substeps: int = 4,
    ) -> None:
        self.parameters = parameters if parameters is not None else SteeringKiteParameters()
        if not isinstance(self.parameters, SteeringKiteParameters):
            raise ConfigurationError(f"parameters must be SteeringKiteParameters, got {type(self.parameters).__name__}")
        self.steering_map, self.input_kind = steering_input(steering_map)
        self.substeps = v.positive_int("plant substeps", substeps)
        self.actuator = SteeringActuator(self.parameters.actuator)
        step, probe, self.compile_report = _steering_functions(self.substeps)
        self._fast = BufferedFunction(step)
        self._probe = BufferedFunction(probe)
        pr = self.parameters
        self._p = np.array([pr.glide_ratio, pr.steering_loss, pr.turn.gain, pr.turn.offset, pr.turn.gravity])
        self._fast.inputs[5][:] = self._p
        self._probe.inputs[4][:] = self._p
        self._x = np.zeros(4)

    def reset(self, q0: NDArray[np.float64], L0: float) -> PlantState:
        """Start at ``(q0, L0)`` with the actual steering (and the set steering before the start) at 0."""
        self._x = np.array([*np.asarray(q0, dtype=float).reshape(3), float(L0)])
        self.actuator.reset(0.0)
        return PlantState(self._x[:3].copy(), float(self._x[3]), steering=0.0)

    def speeds(self, wind: NDArray[np.float64], reel_rate: float, steering: float | None = None) -> tuple[float, float]:
        """``(v_k, v_a)`` [m/s] at the current state and ``steering`` (default: the actual one) for the given wind
        and reel rate."""
        f = self._probe
        f.inputs[0][:] = self._x
        f.inputs[1][0] = self.actuator.steering if steering is None else steering
        f.inputs[2][:] = wind
        f.inputs[3][0] = reel_rate
        f.eval()
        return float(f.outputs[0][0]), float(f.outputs[0][1])

    def _map(self, smap: SteeringMap, u_gamma: float, wind: NDArray[np.float64], reel_rate: float) -> float:
        """Set steering for ``u_gamma`` at the current state: the map at the speeds of that steering (fixed point)."""
        theta, gamma = float(self._x[0]), float(self._x[2])
        delta = self.actuator.steering
        for _ in range(20):  # E(delta) moves v_k and v_a a little: iterate the map to its fixed point
            vk, va = self.speeds(wind, reel_rate, delta)
            new, _ = smap(u_gamma, theta, gamma, vk, va)
            if abs(new - delta) < 1e-13:
                return new
            delta = new
        return delta

    def advance(self, u: float, *, wind: NDArray[np.float64], reel_rate: float, dt: float) -> PlantState:
        """One step of ``dt`` [s] with the set steering (or, with a steering map, the heading rate) ``u`` held."""
        w = np.asarray(wind, dtype=float)
        smap = self.steering_map
        delta_set = float(u) if smap is None else self._map(smap, float(u), w, reel_rate)
        deltas = self.actuator.advance(delta_set, dt, 2 * self.substeps)
        f = self._fast
        f.inputs[0][:] = self._x
        f.inputs[1][:] = deltas
        f.inputs[2][:] = w
        f.inputs[3][0] = reel_rate
        f.inputs[4][0] = dt
        f.eval()
        self._x = f.outputs[0].copy()
        vk, va = float(f.outputs[1][0]), float(f.outputs[1][1])
        return PlantState(self._x[:3].copy(), float(self._x[3]), kite_speed=vk, airspeed=va, steering=float(deltas[-1]))
