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

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.plants import PlantState
from ..system.wind import WindModel
from .interfaces import Actuator, Estimate, Measurement

__all__ = [
    "ActuatorChain",
    "DelayActuator",
    "GaussianNoiseSensor",
    "IdealActuator",
    "PassThroughEstimator",
    "PerfectSensor",
    "RateLimitActuator",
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
class GaussianNoiseSensor:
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
    _sq: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _rng: np.random.Generator = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        raw = self.sigma_q
        if isinstance(raw, (int, float, np.integer, np.floating)) and not isinstance(raw, bool):
            parts: tuple[object, ...] = (raw, raw, raw)
        elif isinstance(raw, (tuple, list, np.ndarray)):
            parts = tuple(raw)
        else:
            parts = ()
        if len(parts) != 3:
            raise ConfigurationError(f"sigma_q must be one number or three (theta, phi, gamma), got {raw!r}")
        names = ("sigma_q[theta]", "sigma_q[phi]", "sigma_q[gamma]")
        sq = tuple(v.nonnegative(n, p, unit="rad") for n, p in zip(names, parts, strict=True))  # type: ignore[arg-type]
        object.__setattr__(self, "sigma_q", sq)
        object.__setattr__(self, "sigma_L", v.nonnegative("sigma_L", self.sigma_L, unit="m"))
        object.__setattr__(self, "sigma_wind", v.nonnegative("sigma_wind", self.sigma_wind, unit="m/s"))
        s = self.seed
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise ConfigurationError(f"sensor seed must be an integer >= 0, got {s!r}")
        object.__setattr__(self, "_sq", np.array(sq))
        self.reset()

    def reset(self) -> None:
        """Re-seed the generator: the next run repeats the noise sequence."""
        object.__setattr__(self, "_rng", np.random.default_rng(int(self.seed)))

    def measure(self, t: float, state: PlantState, *, reel_rate: float, wind: NDArray[np.float64]) -> Measurement:
        """The noisy measurement (new arrays; the plant's are not modified)."""
        n = self._rng.standard_normal(6)
        q = state.q + self._sq * n[:3]
        L = float(state.L + self.sigma_L * n[3])
        w = np.asarray(wind, dtype=float) + self.sigma_wind * n[4:6]
        return Measurement(t, q, L, reel_rate, w)


# ---------------------------------------------------------------- estimators
@dataclass(frozen=True)
class PassThroughEstimator:
    """Hands the measurement to the controller; optionally the wind of a model the controller "knows".

    Parameters
    ----------
    wind : WindModel, optional
        If given, the controller is told ``wind(t)`` [m/s] instead of the measured
        wind (a wind-model mismatch when it differs from the true wind). Default:
        the measured wind (the true wind with a :class:`PerfectSensor`).
    """

    wind: WindModel | None = None

    def __post_init__(self) -> None:
        if self.wind is not None and not callable(self.wind):
            raise ConfigurationError(
                f"estimator wind must be a WindModel (callable t -> (2,) wind [m/s]), got {self.wind!r}"
            )

    def reset(self) -> None:
        """Nothing to reset."""

    def estimate(self, measurement: Measurement, *, command: NDArray[np.float64] | None) -> Estimate:
        """``Estimate(q, L, z, wind)`` from the measurement (``command`` unused)."""
        m = measurement
        wind = m.wind if self.wind is None else np.asarray(self.wind(m.t), dtype=float)
        return Estimate(m.q, m.L, m.z, wind)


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
    def of_duration(cls, delay: float, dt: float, initial: float = 0.0) -> DelayActuator:
        """The delay ``delay`` [s] >= 0 rounded to the nearest whole number of simulator steps ``dt`` [s]."""
        d = v.nonnegative("actuator delay", delay, unit="s")
        h = v.positive("simulator step dt", dt, unit="s")
        return cls(round(d / h), initial)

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
