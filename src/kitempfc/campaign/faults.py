"""Fault injection for campaigns: a faulty sensor, a holding estimator, a solver limited to one iteration.

The spec's ``[faults]`` table (:class:`FaultConfig`) switches them on; every fault is drawn
from the run's seed, so a run repeats exactly. Per controller sample (the sensor runs at the
controller's samples, the first sample is never faulted so that there is a value to hold):

* ``nan_rate``: probability that one component of the measured ``(theta, phi, gamma)``
  (chosen at random) is NaN;
* ``freeze_rate``: probability that the sensor freezes: it repeats its last measurement
  (state, tether length, wind) for ``freeze_samples`` samples;
* ``dropout_rate``: probability that the sensor drops out: every measured value is NaN for
  ``dropout_samples`` samples;
* ``solver_rate``: probability that the controller's step runs its SQP with
  ``max_iter = 1`` and no fallback solver (:class:`SolverFaultController`); the step then
  usually reports an unconverged solve, and the controller's fallback chain
  (``StepResult.fallback``: the explicit policy, the shifted plan, the nominal rate) gives
  the input.

With sensor faults the estimator is wrapped in :class:`HoldLastEstimator` (``guard =
true``, the default), which hands the controller the last finite value of each measured
quantity; with ``guard = false`` the set-up's own estimator receives the faulted
measurements as they are: the library's
:class:`~kitempfc.sim.components.PassThroughEstimator` holds each quantity's last valid value
itself, so nothing changes with it; an estimator that passes a NaN on makes the controller
refuse it (:class:`~kitempfc.errors.StateError`) and the run is recorded as failed.

The counts are the metrics ``faults_nan``, ``faults_frozen``, ``faults_dropout`` (samples
affected) and ``faults_solver`` (steps limited).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ConfigurationError
from ..sim.channels import Channel, channel_mask, pack, unpack
from ..sim.components import PassThroughEstimator
from ..sim.fault_stages import Hold, dropped
from ..sim.interfaces import Estimate, Estimator, Measurement, Sensor
from ..system.plants import PlantState

__all__ = ["FaultConfig", "FaultCounts", "FaultySensor", "HoldLastEstimator", "SolverFaultController"]

#: Longest freeze or dropout [controller samples].
MAX_FAULT_SAMPLES = 100_000


def _rate(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0.0 <= value <= 1.0):
        raise ConfigurationError(f"{key} must be a probability, 0 <= p <= 1, got {value!r}")
    return float(value)


def _samples(key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_FAULT_SAMPLES:
        raise ConfigurationError(
            f"{key} must be a whole number of samples, 1 <= n <= {MAX_FAULT_SAMPLES}, got {value!r}"
        )
    return value


@dataclass(frozen=True)
class FaultConfig:
    """Faults injected in every run of a campaign (probabilities per controller sample; see the module docstring)."""

    nan_rate: float = 0.0
    freeze_rate: float = 0.0
    freeze_samples: int = 5
    dropout_rate: float = 0.0
    dropout_samples: int = 3
    solver_rate: float = 0.0
    guard: bool = True

    def __post_init__(self) -> None:
        for name in ("nan_rate", "freeze_rate", "dropout_rate", "solver_rate"):
            object.__setattr__(self, name, _rate(f"faults.{name}", getattr(self, name)))
        for name in ("freeze_samples", "dropout_samples"):
            _samples(f"faults.{name}", getattr(self, name))
        if not isinstance(self.guard, bool):
            raise ConfigurationError(f"faults.guard must be true or false, got {self.guard!r}")

    @classmethod
    def from_table(cls, table: Any, key: str) -> FaultConfig:
        """From the spec's ``[faults]`` table (errors name ``key.<name>``)."""
        if not isinstance(table, Mapping):
            raise ConfigurationError(f"{key} must be a table, got {table!r}")
        allowed = tuple(f for f in cls.__dataclass_fields__)
        unknown = sorted(set(table) - set(allowed))
        if unknown:
            raise ConfigurationError(
                f"{', '.join(f'{key}.{u}' for u in unknown)}: unknown key(s); allowed in {key}: {', '.join(allowed)}"
            )
        return cls(**dict(table))

    @property
    def sensor_faults(self) -> bool:
        """Whether the sensor is faulty."""
        return self.nan_rate > 0 or self.freeze_rate > 0 or self.dropout_rate > 0

    @property
    def enabled(self) -> bool:
        """Whether any fault is injected."""
        return self.sensor_faults or self.solver_rate > 0

    def metric_names(self) -> tuple[str, ...]:
        """The fault counts kept as metrics (none without faults)."""
        return ("faults_nan", "faults_frozen", "faults_dropout", "faults_solver") if self.enabled else ()

    def as_dict(self) -> dict[str, Any]:
        """Plain data (for the canonical spec)."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@dataclass
class FaultCounts:
    """Faults injected in one run (samples or steps affected)."""

    nan: int = 0
    frozen: int = 0
    dropout: int = 0
    solver: int = 0

    def as_metrics(self) -> dict[str, float]:
        """The ``faults_*`` metrics."""
        return {
            "faults_nan": float(self.nan),
            "faults_frozen": float(self.frozen),
            "faults_dropout": float(self.dropout),
            "faults_solver": float(self.solver),
        }


#: Entries a freeze repeats: the state, the tether length, the wind and the airspeed.
_FROZEN = channel_mask((Channel.Q, Channel.L, Channel.WIND, Channel.AIRSPEED))
#: Entries a dropout empties: all but the reel rate.
_DROPPED = ~channel_mask((Channel.Z,))
#: Entries a faulted sample (and :class:`HoldLastEstimator`) does not pass on: the kite speed and the steering.
_UNREPORTED = channel_mask((Channel.KITE_SPEED, Channel.STEERING))


@dataclass(frozen=True)
class FaultySensor:
    """Wraps a sensor and injects NaN values, freezes and dropouts at seeded random samples.

    On the packed measurement (:mod:`kitempfc.sim.channels`): a freeze repeats the last unfaulted
    state, tether length, wind and airspeed (a :class:`~kitempfc.sim.fault_stages.Hold`), a
    dropout empties every entry but the reel rate, a NaN fault one entry of ``(theta, phi,
    gamma)`` (:func:`~kitempfc.sim.fault_stages.dropped`); a faulted sample reports neither the
    kite speed nor the steering. ``counts`` holds the run's :class:`FaultCounts` (rebuilt by
    :meth:`reset`).
    """

    inner: Sensor
    config: FaultConfig
    seed: int
    counts: FaultCounts = field(default_factory=FaultCounts, compare=False)
    _state: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def reset(self) -> None:
        """Re-seed the fault schedule and the inner sensor; zero the counts."""
        self.inner.reset()
        self._state.clear()
        self._state.update(rng=np.random.default_rng(self.seed), k=0, frozen=0, dropout=0, last=Hold(_FROZEN))
        self.counts.nan = self.counts.frozen = self.counts.dropout = self.counts.solver = 0

    def measure(self, t: float, state: PlantState, *, reel_rate: float, wind: NDArray[np.float64]) -> Measurement:
        """The inner sensor's measurement, faulted per the schedule."""
        st = self._state
        m = self.inner.measure(t, state, reel_rate=reel_rate, wind=wind)
        rng: np.random.Generator = st["rng"]
        draws = rng.random(4)  # always four draws per sample: the schedule does not depend on the outcome
        cfg = self.config
        first = st["k"] == 0
        st["k"] += 1
        if not first and st["frozen"] == 0 and st["dropout"] == 0:
            if draws[0] < cfg.freeze_rate:
                st["frozen"] = cfg.freeze_samples
            elif draws[1] < cfg.dropout_rate:
                st["dropout"] = cfg.dropout_samples
        last: Hold = st["last"]
        if st["frozen"] > 0 and last.value is not None:
            st["frozen"] -= 1
            self.counts.frozen += 1
            return unpack(t, dropped(last.repeat(pack(m)), _UNREPORTED))
        st["frozen"] = 0
        if st["dropout"] > 0:
            st["dropout"] -= 1
            self.counts.dropout += 1
            return unpack(t, dropped(pack(m), _DROPPED))
        y = pack(m)
        last.keep(y)
        if not first and draws[2] < cfg.nan_rate:
            self.counts.nan += 1
            mask = _UNREPORTED.copy()
            mask[int(draws[3] * 3) % 3] = True
            return unpack(m.t, dropped(y, mask))
        return m


@dataclass(frozen=True)
class HoldLastEstimator:
    """Hands the inner estimator the last finite value of each measured quantity (state, tether length, wind).

    A measurement whose ``q`` has a NaN entry is replaced by the last finite ``q`` as a
    whole (likewise ``L`` and the wind: a :class:`~kitempfc.sim.fault_stages.Hold` each);
    before the first finite value a NaN passes on. The reel rate and the airspeed pass as
    measured, the kite speed and the steering not at all. ``held`` counts the samples at which
    something was held.
    """

    inner: Estimator = field(default_factory=PassThroughEstimator)
    _state: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def reset(self) -> None:
        """Forget the held values."""
        self.inner.reset()
        self._state.clear()
        holds = tuple(Hold(channel_mask((c,))) for c in (Channel.Q, Channel.L, Channel.WIND))
        self._state.update(holds=holds, held=0)

    @property
    def held(self) -> int:
        """Samples of the run at which a value was held."""
        return int(self._state.get("held", 0))

    def estimate(self, measurement: Measurement, *, command: NDArray[np.float64] | None) -> Estimate:
        """The inner estimate of the measurement with its non-finite parts replaced by the last finite ones."""
        st = self._state
        y = pack(measurement)
        held = False
        for hold in st["holds"]:
            if np.all(np.isfinite(y[hold.mask])):
                hold.keep(y)
            elif hold.value is not None:
                y, held = hold.repeat(y), True
        st["held"] += int(held)
        return self.inner.estimate(unpack(measurement.t, dropped(y, _UNREPORTED)), command=command)


class SolverFaultController:
    """Wraps an :class:`~kitempfc.control.mpfc.MPFController` with an SQP back end; on seeded random steps
    the NLP is solved by ``limited`` (the same OCP, ``max_iter = 1``, no fallback solver) instead.

    Parameters
    ----------
    controller : MPFController
        With ``SQPOptions`` (the real-time iteration keeps a back end of its own and is refused).
    limited : Backend
        The one-iteration back end, built on ``controller.ocp``; reset before each use, so a step
        does not depend on earlier ones.
    rate : float
        Probability per step, 0 <= p <= 1 (the first step after a reset is never limited).
    seed : int
    counts : FaultCounts
        ``solver`` counts the limited steps.
    """

    def __init__(self, controller: Any, limited: Any, rate: float, seed: int, counts: FaultCounts) -> None:
        from ..solvers import SQPOptions

        if not isinstance(getattr(controller, "solver_options", None), SQPOptions):
            raise ConfigurationError(
                "faults.solver_rate needs a controller with the converged SQP (kinds mpfc, mpfc-no-terminal); "
                f"got {type(controller).__name__} with {getattr(controller, 'solver_options', None)!r}"
            )
        self.controller = controller
        self.limited = limited
        self.rate = _rate("faults.solver_rate", rate)
        self.seed = int(seed)
        self.counts = counts
        self._rng = np.random.default_rng(self.seed)
        self._k = 0

    @property
    def dt(self) -> float:
        """The wrapped controller's sampling time [s]."""
        return float(self.controller.dt)

    @property
    def command_kind(self) -> Any:
        """The wrapped controller's command kind."""
        return self.controller.command_kind

    @property
    def command_bound(self) -> float:
        """The wrapped controller's command bound."""
        return float(self.controller.command_bound)

    @property
    def kite(self) -> Any:
        """The wrapped controller's kite."""
        return self.controller.kite

    def reset(self, tau: float | None = None) -> None:
        """Reset the controller and the fault schedule."""
        self.controller.reset(tau)
        self._rng = np.random.default_rng(self.seed)
        self._k = 0

    def set_path(self, path: Any) -> None:
        """Switch the controller's path."""
        self.controller.set_path(path)

    def step(self, q: ArrayLike, **kwargs: Any) -> Any:
        """The controller's step, with the one-iteration back end on the steps drawn."""
        limit = self._rng.random() < self.rate and self._k > 0
        self._k += 1
        if not limit:
            return self.controller.step(q, **kwargs)
        self.counts.solver += 1
        self.limited.reset()
        with self.controller.solving_with(self.limited):
            return self.controller.step(q, **kwargs)
