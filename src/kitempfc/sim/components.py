"""Sensors, estimators and actuators for :func:`~kitempfc.sim.simulate.simulate` (contracts in :mod:`.interfaces`).

Defaults (used when :func:`~kitempfc.sim.simulate.simulate` is given none):
:class:`PerfectSensor`, :class:`PassThroughEstimator` and :class:`IdealActuator`;
together they hand the controller the true state and the true wind and the
plant the command, exactly.

Each component is a frozen dataclass: its fields are the configuration
(compared and hashed); the run state (a random generator, a delay buffer) is
kept outside the fields, is rebuilt by ``reset()`` -- which the simulator calls
at the start of every run -- and makes a component usable by one run at a time.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError, StateError
from ..system.plants import PlantState
from ..system.wind import WindModel
from .interfaces import Actuator, Estimate, Measurement
from .sensor_stages import GaussianDraws, pack, unpack

__all__ = [
    "ActuatorChain",
    "DelayActuator",
    "FirstOrderLagActuator",
    "GaussianNoiseSensor",
    "IdealActuator",
    "PassThroughEstimator",
    "PerfectSensor",
    "RateLimitActuator",
    "SaturationActuator",
]


#: Longest dead time of :class:`DelayActuator` [simulator steps] (its buffer holds one number per step).
MAX_DELAY_SAMPLES = 1_000_000


# ------------------------------------------------------------------- sensors
@dataclass(frozen=True)
class PerfectSensor:
    """Measures exactly: the measurement *is* the true plant output (the same arrays)."""

    def reset(self) -> None:
        """Nothing to reset."""

    def measure(self, t: float, state: PlantState, *, reel_rate: float, wind: NDArray[np.float64]) -> Measurement:
        """``Measurement(t, state.q, state.L, reel_rate, wind)``."""
        return Measurement(t, state.q, state.L, reel_rate, wind)


@dataclass(frozen=True)
class GaussianNoiseSensor(GaussianDraws):
    """Adds independent zero-mean Gaussian noise to the state, the tether length and the wind.

    ``q_meas = q + sigma_q * n_q``, ``L_meas = L + sigma_L * n_L``,
    ``wind_meas = wind + sigma_wind * n_w`` with standard normal ``n`` drawn from
    ``numpy.random.default_rng(seed)``, six numbers per measurement in that order
    (so the state noise does not depend on ``sigma_L`` or ``sigma_wind``).
    :meth:`reset` re-seeds: the same seed gives the same noise sequence in every
    run. The reel rate is passed through. A measured state may leave Q (e.g.
    ``theta < 0`` near the zenith); the controller then refuses it with a
    :class:`~kitempfc.errors.StateError`.

    Parameters
    ----------
    sigma_q : float or (3,) floats
        Standard deviation of the noise on ``(theta, phi, gamma)`` [rad], >= 0 (one
        number: the same for the three).
    sigma_L : float
        Standard deviation of the tether-length noise [m], >= 0.
    sigma_wind : float
        Standard deviation of the noise on each wind component [m/s], >= 0.
    seed : int
        Seed of the generator, >= 0.
    """

    sigma_q: float | tuple[float, float, float] = 0.0
    sigma_L: float = 0.0
    sigma_wind: float = 0.0
    seed: int = 0
    _sigma: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _entries: NDArray[np.intp] = field(init=False, repr=False, compare=False)
    _rng: np.random.Generator = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        sq, s = self._sigmas({"sigma_L": "m", "sigma_wind": "m/s"})
        object.__setattr__(self, "seed", v.seed("sensor seed", self.seed))
        sigma = [*sq, s["sigma_L"], s["sigma_wind"], s["sigma_wind"]]
        object.__setattr__(self, "_sigma", np.array(sigma))
        object.__setattr__(self, "_entries", _NOISY_ENTRIES)
        self.reset()

    def measure(self, t: float, state: PlantState, *, reel_rate: float, wind: NDArray[np.float64]) -> Measurement:
        """The noisy measurement (new arrays; the plant's are not modified)."""
        return unpack(t, self.perturb(pack(Measurement(t, state.q, state.L, reel_rate, wind))))


#: Entries of the packed measurement :class:`GaussianNoiseSensor` perturbs: ``(theta, phi, gamma, L, v_x, v_y)``.
_NOISY_ENTRIES = np.array([0, 1, 2, 3, 5, 6])


# ---------------------------------------------------------------- estimators
@dataclass(frozen=True)
class PassThroughEstimator:
    """Hands the measurement to the controller, holding the last valid value through dropouts.

    A NaN entry of the measurement (a dropout, see
    :class:`~kitempfc.sim.interfaces.Measurement`) is replaced by the last finite
    value of that entry in this run; the controller never receives NaN. Before
    the first finite value of an entry it needs (``q``, ``L``, ``z``, and the wind
    unless ``wind`` is given) there is nothing to hold and it raises a
    :class:`~kitempfc.errors.StateError` naming the entry. The airspeed is not
    passed on. Without NaN the measurement's own arrays are handed on.

    Parameters
    ----------
    wind : WindModel, optional
        If given, the controller is told ``wind(t)`` [m/s] instead of the measured
        wind (a wind-model mismatch when it differs from the true wind). Default:
        the measured wind (the true wind with a :class:`PerfectSensor`).
    """

    wind: WindModel | None = None
    _last: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.wind is not None and not callable(self.wind):
            raise ConfigurationError(
                f"estimator wind must be a WindModel (callable t -> (2,) wind [m/s]), got {self.wind!r}"
            )
        self.reset()

    def reset(self) -> None:
        """Forget the held values."""
        object.__setattr__(self, "_last", np.full(7, np.nan))

    def estimate(self, measurement: Measurement, *, command: NDArray[np.float64] | None) -> Estimate:
        """``Estimate(q, L, z, wind)`` from the measurement, NaN entries held (``command`` unused)."""
        m = measurement
        last = self._last
        q, L, z = m.q, m.L, m.z
        w = m.wind if self.wind is None else np.asarray(self.wind(m.t), dtype=float)
        if math.isfinite(L) and math.isfinite(z) and np.isfinite(q).all() and np.isfinite(w).all():
            last[0:3] = q
            last[3] = L
            last[4] = z
            last[5:7] = w
            return Estimate(q, L, z, w)
        y = np.concatenate([np.asarray(q, dtype=float), [L, z], np.asarray(w, dtype=float)])
        ok = np.isfinite(y)
        last[ok] = y[ok]
        if not np.isfinite(last).all():
            missing = [n for n, f in zip(_ENTRIES, np.isfinite(last), strict=True) if not f]
            raise StateError(
                f"PassThroughEstimator has no valid value of {', '.join(missing)} to hold at t = {m.t:.3f} s: "
                "the sensor delivered only NaN (dropouts) for it so far; start the run with a valid "
                "measurement or use an estimator that predicts"
            )
        return Estimate(last[0:3].copy(), float(last[3]), float(last[4]), last[5:7].copy())


#: Names of the entries :class:`PassThroughEstimator` holds.
_ENTRIES = ("theta", "phi", "gamma", "L", "z", "wind_x", "wind_y")


# ----------------------------------------------------------------- actuators
@dataclass(frozen=True)
class IdealActuator:
    """The plant receives the command exactly."""

    def reset(self) -> None:
        """Nothing to reset."""

    def apply(self, command: float, dt: float) -> float:
        """``command``."""
        return command


@dataclass(frozen=True)
class DelayActuator:
    """Dead time of a whole number of simulator steps.

    The steering input applied at step ``k`` is the command of step
    ``k - samples``; for ``k < samples`` it is ``initial`` (the buffer is filled
    with it by :meth:`reset`). ``samples = 0`` is the ideal actuator. The delay
    counts *simulator* steps of ``dt``: with a controller sampled every ``r``
    steps the dead time is ``samples * dt`` [s].

    Parameters
    ----------
    samples : int
        Dead time in simulator steps, ``0 <= samples <= MAX_DELAY_SAMPLES`` (10**6).
    initial : float
        Heading rate [rad/s] applied before the first command arrives. Default 0
        (straight flight).
    """

    samples: int = 1
    initial: float = 0.0
    _buffer: deque[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        d = self.samples
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not 0 <= d <= MAX_DELAY_SAMPLES:
            raise ConfigurationError(
                f"actuator delay samples must be an integer >= 0 and <= {MAX_DELAY_SAMPLES} "
                f"(simulator steps; the buffer holds one number per step), got {d!r}"
            )
        object.__setattr__(self, "samples", int(d))
        object.__setattr__(self, "initial", v.finite("actuator initial input", self.initial, unit="rad/s"))
        self.reset()

    @classmethod
    def of_duration(cls, dead_time: float, dt: float, initial: float = 0.0) -> DelayActuator:
        """The dead time ``dead_time`` [s] >= 0 to the nearest whole number of simulator steps ``dt`` [s], ties up."""
        return cls(v.samples("actuator dead_time", dead_time, dt, exact=False), initial)

    def reset(self) -> None:
        """Fill the buffer with ``samples`` copies of ``initial``."""
        object.__setattr__(self, "_buffer", deque([self.initial] * self.samples))

    def apply(self, command: float, dt: float) -> float:
        """The command of ``samples`` steps ago."""
        buf = self._buffer
        buf.append(command)
        return buf.popleft()


@dataclass(frozen=True)
class RateLimitActuator:
    """Slew-rate limit and saturation of the steering input.

    ``u_k = clip(u_{k-1} + clip(c_k - u_{k-1}, -max_rate dt, max_rate dt), -limit, limit)``
    with ``u_{-1} = initial``.

    Parameters
    ----------
    max_rate : float
        Largest change of the heading rate per second [rad/s^2], > 0.
    limit : float, optional
        Saturation ``|u_gamma| <= limit`` [rad/s], > 0; default none.
    initial : float
        Input before the first step [rad/s].
    """

    max_rate: float
    limit: float | None = None
    initial: float = 0.0
    _last: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "max_rate", v.positive("actuator max_rate", self.max_rate, unit="rad/s^2"))
        if self.limit is not None:
            object.__setattr__(self, "limit", v.positive("actuator limit", self.limit, unit="rad/s"))
        object.__setattr__(self, "initial", v.finite("actuator initial input", self.initial, unit="rad/s"))
        self.reset()

    def reset(self) -> None:
        """Restart from ``initial``."""
        object.__setattr__(self, "_last", [self.initial])

    def apply(self, command: float, dt: float) -> float:
        """The rate-limited, saturated input."""
        prev = self._last[0]
        step = self.max_rate * dt
        u = prev + min(max(command - prev, -step), step)
        lim = self.limit
        if lim is not None:
            u = min(max(u, -lim), lim)
        self._last[0] = u
        return u


@dataclass(frozen=True)
class FirstOrderLagActuator:
    """First-order lag ``T du/dt = c - u`` of the steering input, exact for a command held over each step.

    Over a step of ``dt`` with command ``c`` held, the lag's output goes from
    ``u_k`` to ``u_{k+1} = c + (u_k - c) e^{-dt/T}``; the input the plant receives
    over that step is its mean, ``c + (u_k - c) (T / dt) (1 - e^{-dt/T})``, so the
    heading change of a kinematic plant (``gamma_dot = u``) over the step is exact.
    A step command from ``u = 0`` gives the output ``1 - e^{-t/T}``.

    Parameters
    ----------
    time_constant : float
        ``T`` [s], > 0.
    initial : float
        Output before the first step [rad/s].
    """

    time_constant: float
    initial: float = 0.0
    _state: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        tc = v.positive("actuator time_constant T", self.time_constant, unit="s")
        object.__setattr__(self, "time_constant", tc)
        object.__setattr__(self, "initial", v.finite("actuator initial input", self.initial, unit="rad/s"))
        self.reset()

    @classmethod
    def of_bandwidth(cls, frequency: float, initial: float = 0.0) -> FirstOrderLagActuator:
        """The lag with -3 dB cut-off ``frequency`` [Hz] > 0: ``T = 1 / (2 pi f)``."""
        f = v.positive("actuator bandwidth", frequency, unit="Hz")
        return cls(1.0 / (2.0 * math.pi * f), initial)

    def reset(self) -> None:
        """Restart from ``initial``."""
        object.__setattr__(self, "_state", [self.initial])

    @property
    def output(self) -> float:
        """The lag's output ``u`` [rad/s] at the end of the last step."""
        return self._state[0]

    def apply(self, command: float, dt: float) -> float:
        """The mean of the lag's output over the step."""
        u0 = self._state[0]
        r = dt / self.time_constant
        decay = math.exp(-r)
        self._state[0] = command + (u0 - command) * decay
        mean_factor = -math.expm1(-r) / r if r > 0.0 else 1.0
        return command + (u0 - command) * mean_factor


@dataclass(frozen=True)
class SaturationActuator:
    """Saturation ``u = clip(c, -limit, limit)`` of the steering input.

    Parameters
    ----------
    limit : float
        ``|u_gamma| <= limit`` [rad/s], > 0.
    """

    limit: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "limit", v.positive("actuator limit", self.limit, unit="rad/s"))

    def reset(self) -> None:
        """Nothing to reset."""

    def apply(self, command: float, dt: float) -> float:
        """The clipped command."""
        lim = self.limit
        return min(max(command, -lim), lim)


@dataclass(frozen=True)
class ActuatorChain:
    """Actuators in series: the output of each is the command of the next (e.g. rate limit, then delay)."""

    stages: tuple[Actuator, ...]

    def __post_init__(self) -> None:
        raw = self.stages
        stages = tuple(raw) if isinstance(raw, (tuple, list)) else ()
        bad = [s for s in stages if not isinstance(s, Actuator)]
        if not stages or bad:
            raise ConfigurationError(
                f"ActuatorChain needs one or more actuators (reset(), apply(command, dt)), got {self.stages!r}"
            )
        object.__setattr__(self, "stages", stages)

    def reset(self) -> None:
        """Reset every stage."""
        for s in self.stages:
            s.reset()

    def apply(self, command: float, dt: float) -> float:
        """Pass ``command`` through the stages in order."""
        u = command
        for s in self.stages:
            u = s.apply(u, dt)
        return u
