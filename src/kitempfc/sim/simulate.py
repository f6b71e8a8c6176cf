"""Closed-loop simulation: plant -> sensor -> estimator -> controller -> actuator -> plant.

:func:`simulate` flies a controller (a
:class:`~kitempfc.control.types.ClosedLoopController`) against a plant that is
independent of its prediction model, along a schedule of phases (:class:`Phase`:
path and reel rate), and logs one row per simulator step in a
:class:`SimulationResult`. The loop components and their contracts
(:mod:`kitempfc.sim.interfaces`):

* **plant** (:class:`~kitempfc.system.plants.KitePlant`): the true kite, by default
  :class:`~kitempfc.system.plants.Plant` -- the full kinematic model (with the
  ``1/cos(theta)`` on ``phi_dot``) and ``L_dot = z``, RK4 with sub-steps;
* **sensor**: true output -> measurement; default perfect;
* **estimator**: measurement -> the controller's state, tether length, reel
  rate and wind; default pass-through (the controller is told the measured,
  i.e. true, wind unless the estimator is given a wind model of its own);
* **actuator**: commanded heading rate -> applied heading rate; default ideal.

The simulator steps with ``dt`` (default: the controller's sampling time
``T_c = controller.dt``); the sensor, estimator and controller run every
``T_c / dt`` steps (a whole number) and the command is held in between;
plant and actuator run every step. Input, wind and reel rate are held
constant over each step (zero-order hold). With the defaults the loop is the
one of earlier releases, number for number. ``on_step`` observes every
controller step. See ``docs/simulation.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as v
from ..control.types import ClosedLoopController, StepEvent, StepResult
from ..errors import ConfigurationError, StateError
from ..system.model import KiteParameters, check_state, speed
from ..system.paths import Path, path_error
from ..system.plants import InputKind, KitePlant, Plant, PlantState, input_kind_of
from ..system.wind import ConstantWind, WindField, WindModel, kite_position
from .components import IdealActuator, PassThroughEstimator, PerfectSensor
from .interfaces import Actuator, Estimate, Estimator, Measurement, Sensor, StepRecord, Winch
from .results import PLANT_OUTPUTS, Phase, SimulationResult
from .winch import ScheduledWinch

__all__ = ["PLANT_OUTPUTS", "Phase", "SimulationResult", "simulate"]


def _component(kind: str, obj: Any, protocol: type, default: Any, rule: str) -> Any:
    if obj is None:
        return default
    if not isinstance(obj, protocol):
        raise ConfigurationError(f"{kind} must implement {rule}; got {obj!r} ({type(obj).__name__})")
    return obj


def _check_controller(controller: Any) -> None:
    """The controller implements the contract (:class:`~kitempfc.control.types.ClosedLoopController`)."""
    rule = (
        "the controller contract (kitempfc.control.types.ClosedLoopController): dt [s] > 0, command_kind "
        "(an InputKind), command_bound, kite (KiteParameters), reset, set_path and step"
    )
    if not isinstance(controller, ClosedLoopController):
        missing = [
            n
            for n in ("dt", "command_kind", "command_bound", "kite", "reset", "set_path", "step")
            if not hasattr(controller, n)
        ]
        raise ConfigurationError(
            f"controller must implement {rule}; {controller!r} ({type(controller).__name__}) lacks {', '.join(missing)}"
        )
    dt = controller.dt
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not dt > 0:
        raise ConfigurationError(f"controller.dt must be a sampling time > 0 s ({rule}); got {dt!r}")
    if not isinstance(controller.command_kind, InputKind):
        raise ConfigurationError(
            f"controller.command_kind must be a kitempfc InputKind; got {controller.command_kind!r}"
        )
    if not isinstance(controller.kite, KiteParameters):
        raise ConfigurationError(f"controller.kite must be a kitempfc KiteParameters; got {controller.kite!r}")


def _controller_ratio(T_c: float, dt: float) -> int:
    """Simulator steps per controller sample; ``T_c / dt`` must be a whole number >= 1."""
    ratio = T_c / dt
    r = round(ratio)
    if r < 1 or abs(ratio - r) > 1e-9 * r:
        raise ConfigurationError(
            f"the controller's sampling time controller.dt = {T_c} s must be a whole multiple of the simulator "
            f"step dt = {dt} s (ratio {ratio:.6g}); allowed: dt = controller.dt / m for an integer m >= 1"
        )
    return r


def simulate(
    controller: ClosedLoopController,
    q0: ArrayLike,
    phases: Sequence[Phase],
    *,
    wind: WindModel | WindField | None = None,
    plant: KitePlant | None = None,
    tether_length: float | None = None,
    duration: float | None = None,
    name: str = "run",
    meta: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
    sensor: Sensor | None = None,
    estimator: Estimator | None = None,
    actuator: Actuator | None = None,
    dt: float | None = None,
    tau0: float | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    winch: Winch | None = None,
) -> SimulationResult:
    """Run the closed loop of ``controller`` and an independent plant.

    Parameters
    ----------
    controller : ClosedLoopController
        Any controller of the contract (:class:`~kitempfc.control.types.ClosedLoopController`:
        ``dt``, ``command_kind``, ``command_bound``, ``kite``, ``reset``, ``set_path``, ``step``),
        e.g. an :class:`~kitempfc.control.mpfc.MPFController`. Reset before the run (with ``tau0``).
    q0 : array_like (3,)
        Initial kite state, inside Q.
    phases : sequence of Phase
        Path and reel-rate schedule, repeated cyclically if ``duration`` exceeds it.
        All paths must belong to the controller's path family. A phase's reel
        rate takes effect at the first simulator step at or after its start
        time, its path at the first controller sample at or after it.
    wind : WindModel, optional
        The *true* wind, acting on the plant and seen by the sensor. Default 10 m/s along x.
        What the controller is told is the estimator's (by default the measured wind).
    plant : KitePlant, optional
        Default: :class:`~kitempfc.system.plants.Plant` with the controller's kite.
    tether_length : float, optional
        Initial tether length [m]; default the kite's.
    duration : float, optional
        Simulated time [s]; default one pass through ``phases``.
    progress : callable ``(k, K)``, optional
        Called after each simulator step (for progress bars).
    sensor : Sensor, optional
        Default :class:`~kitempfc.sim.components.PerfectSensor`.
    estimator : Estimator, optional
        Default :class:`~kitempfc.sim.components.PassThroughEstimator` (measurement and measured wind).
    actuator : Actuator, optional
        Default :class:`~kitempfc.sim.components.IdealActuator`.
    dt : float, optional
        Simulator step [s], > 0; default the controller's sampling time
        ``controller.dt``, which must be a whole multiple of it: the controller runs
        every ``round(controller.dt / dt)`` steps, its command held in between.
    tau0 : float, optional
        Initial virtual-point parameter, passed to ``controller.reset(tau0)``;
        default the controller's own choice.
    on_step : callable ``(StepRecord) -> None``, optional
        Called after every controller step with the step index, time,
        measurement, estimate and the controller's :class:`StepResult`
        (before the actuator acts).
    winch : Winch, optional
        The reel rate of each step from the phase's (:mod:`kitempfc.sim.winch`). Default
        :class:`~kitempfc.sim.winch.ScheduledWinch`: the phase's reel rate.
    """
    setup = _setup(controller, q0, phases, wind, plant, tether_length, duration, sensor, estimator, actuator, dt)
    winch_obj = _reset_loop(controller, setup, winch, tau0)
    state = setup.plant.reset(setup.q0, setup.L0)
    log = _Log(setup.n)
    start = time.perf_counter()
    _run_loop(controller, phases, setup, state, log, on_step, progress, winch_obj)
    wall = time.perf_counter() - start
    return log.result(setup, phases, wall, name, meta)


def _reset_loop(controller: ClosedLoopController, setup: _Setup, winch: Winch | None, tau0: float | None) -> Winch:
    """Check the winch (default :class:`ScheduledWinch`) and reset it, the controller and the components."""
    winch_obj: Winch = _component(
        "winch", winch, Winch, ScheduledWinch(), "reset() and reel_rate(t, scheduled, estimate)"
    )
    winch_obj.reset()
    if tau0 is None:
        controller.reset()
    else:
        controller.reset(v.finite("tau0", tau0))
    setup.sensor.reset()
    setup.estimator.reset()
    setup.actuator.reset()
    return winch_obj


@dataclass(frozen=True)
class _Setup:
    """The validated components and time grid of one run."""

    q0: NDArray[np.float64]
    L0: float
    wind: WindModel | WindField
    plant: KitePlant
    sensor: Sensor
    estimator: Estimator
    actuator: Actuator
    dt: float
    ratio: int  # simulator steps per controller sample
    n: int
    t: NDArray[np.float64]
    phase_idx: NDArray[np.intp]


def _setup(
    controller: ClosedLoopController,
    q0: ArrayLike,
    phases: Sequence[Phase],
    wind: WindModel | WindField | None,
    plant: KitePlant | None,
    tether_length: float | None,
    duration: float | None,
    sensor: Sensor | None,
    estimator: Estimator | None,
    actuator: Actuator | None,
    dt: float | None,
) -> _Setup:
    if isinstance(phases, (str, bytes, Phase)) or not isinstance(phases, Sequence) or not phases:
        raise ConfigurationError(f"phases must be a non-empty sequence of Phase, got {phases!r}")
    for i, ph in enumerate(phases):
        if not isinstance(ph, Phase):
            raise ConfigurationError(f"phases[{i}] must be a kitempfc.Phase, got {ph!r} ({type(ph).__name__})")
    _check_controller(controller)
    if wind is not None and not callable(wind) and not isinstance(wind, WindField):
        raise ConfigurationError(
            f"wind must be a WindModel (callable t -> (v_x, v_y) [m/s]) or a WindField "
            f"(velocity(t, position) -> (v_x, v_y, v_z) [m/s]), got {wind!r}"
        )
    q = check_state(q0, name="initial state q0").copy()
    plant_ = _component("plant", plant, KitePlant, None, "reset(q0, L0) and advance(u_gamma, *, wind, reel_rate, dt)")
    sensor_obj: Sensor = _component(
        "sensor", sensor, Sensor, PerfectSensor(), "reset() and measure(t, state, *, reel_rate, wind)"
    )
    estimator_obj: Estimator = _component(
        "estimator", estimator, Estimator, PassThroughEstimator(), "reset() and estimate(measurement, *, command)"
    )
    actuator_obj: Actuator = _component(
        "actuator", actuator, Actuator, IdealActuator(), "reset() and apply(command, dt)"
    )
    plant_obj = plant_ if plant_ is not None else Plant(controller.kite)
    plant_kind, command_kind = input_kind_of(plant_obj, "input_kind"), controller.command_kind
    if plant_kind is not command_kind:
        raise ConfigurationError(
            f"the controller commands the {command_kind.value} but the plant {type(plant_obj).__name__} takes the "
            f"{plant_kind.value}; allowed: a plant and a controller of the same kind"
        )
    L = v.positive("tether_length", controller.kite.tether_length if tether_length is None else tether_length, unit="m")
    T_c = controller.dt
    if dt is None:
        dt, ratio = T_c, 1
    else:
        dt = v.positive("simulator step dt", dt, unit="s")
        ratio = _controller_ratio(T_c, dt)
    cycle = float(sum(ph.duration for ph in phases))
    total = cycle if duration is None else v.positive("duration", duration, unit="s")
    n = round(total / dt)
    if n < 1:
        raise ConfigurationError(f"duration {total} s is shorter than one sample dt = {dt} s")
    ends = np.cumsum([ph.duration for ph in phases])
    # phase of every sample, vectorised (the same arithmetic as per sample: t = k dt, t mod cycle)
    t_all: NDArray[np.float64] = np.arange(n, dtype=np.float64) * dt
    phase_idx = np.minimum(np.searchsorted(ends, t_all % cycle + 1e-9 * dt, side="right"), len(phases) - 1)
    return _Setup(
        q0=q,
        L0=L,
        wind=wind if wind is not None else ConstantWind(),
        plant=plant_obj,
        sensor=sensor_obj,
        estimator=estimator_obj,
        actuator=actuator_obj,
        dt=dt,
        ratio=ratio,
        n=n,
        t=t_all,
        phase_idx=phase_idx,
    )


class _Log:
    """Preallocated per-step logs (one row per simulator step); the loop writes scalars into them."""

    def __init__(self, n: int) -> None:
        self.q = np.empty((n, 3))
        self.tau = np.empty(n)
        self.u = np.empty((n, 2))
        self.e = np.empty((n, 3))
        self.L = np.empty(n)
        self.z = np.empty(n)
        self.s = np.empty(n)
        self.success = np.empty(n, dtype=bool)
        self.iterations = np.empty(n, dtype=np.int64)
        self.solve_time = np.empty(n)
        self.c6d = np.empty(n)
        self.c6e = np.empty(n)
        self.q_measured = np.empty((n, 3))
        self.q_estimated = np.empty((n, 3))
        self.wind = np.empty((n, 2))
        self.wind_estimated = np.empty((n, 2))
        self.e_estimated = np.empty((n, 3))
        self.u_applied = np.empty(n)
        self.sampled = np.zeros(n, dtype=bool)
        self.outputs = np.empty((n, len(PLANT_OUTPUTS)))
        self.fallback_path = np.full(n, -1, dtype=np.int64)
        self.fallback_paths: dict[int, tuple[int, Path]] = {}  # id -> (index, path)
        self.status: list[str] = []
        self.fallback: list[str] = []
        self.events: list[tuple[float, StepEvent]] = []

    def record(
        self,
        k: int,
        q: NDArray[np.float64],
        tau: float,
        e: NDArray[np.float64],
        L: float,
        z: float,
        s: float,
        wind: NDArray[np.float64],
        u_applied: float,
        res: StepResult,
        meas: Measurement,
        est: Estimate,
    ) -> None:
        """Write step ``k``'s row (the plant's outputs are written after the plant has stepped)."""
        self.q[k] = q
        self.tau[k] = tau
        self.u[k] = res.u
        self.e[k] = e
        self.L[k] = L
        self.z[k] = z
        self.s[k] = s
        self.success[k] = res.success
        self.iterations[k] = res.iterations
        self.solve_time[k] = res.solve_time
        self.status.append(res.status)
        self.fallback.append(res.fallback)
        plan = res.plan
        if plan is None:
            self.c6d[k] = self.c6e[k] = math.nan
        else:
            self.c6d[k] = plan.terminal_6d
            self.c6e[k] = plan.terminal_6e
        self.q_measured[k] = meas.q
        self.q_estimated[k] = est.q
        self.wind[k] = wind
        self.wind_estimated[k] = est.wind
        self.e_estimated[k] = res.error
        self.u_applied[k] = u_applied
        if res.path is not None:
            entry = self.fallback_paths.get(id(res.path))
            if entry is None:
                entry = self.fallback_paths[id(res.path)] = (len(self.fallback_paths), res.path)
            self.fallback_path[k] = entry[0]

    def sample(self, k: int, t: float, res: StepResult, phase_path: Path) -> Path:
        """Mark step ``k`` (at ``t`` [s]) as a controller sample, keep its events; the path it followed."""
        self.sampled[k] = True
        if res.events:
            self.events.extend((t, ev) for ev in res.events)
        return phase_path if res.path is None else res.path  # a supervisor may fly a fallback

    def result(
        self, setup: _Setup, phases: Sequence[Phase], wall: float, name: str, meta: dict[str, Any] | None
    ) -> SimulationResult:
        return SimulationResult(
            t=setup.t,
            q=self.q,
            tau=self.tau,
            u=self.u,
            e=self.e,
            L=self.L,
            z=self.z,
            s=self.s,
            phase=setup.phase_idx.astype(np.int64),
            success=self.success,
            iterations=self.iterations,
            solve_time=self.solve_time,
            status=tuple(self.status),
            fallback=tuple(self.fallback),
            terminal_6d=self.c6d,
            terminal_6e=self.c6e,
            phases=tuple(phases),
            wall_time=wall,
            name=name,
            meta=dict(meta or {}),
            q_measured=self.q_measured,
            q_estimated=self.q_estimated,
            wind=self.wind,
            wind_estimated=self.wind_estimated,
            e_estimated=self.e_estimated,
            u_gamma_applied=self.u_applied,
            sampled=self.sampled,
            fallback_path=self.fallback_path,
            fallback_paths=tuple(p for _, p in sorted(self.fallback_paths.values(), key=lambda e: e[0])),
            events=tuple(self.events),
            **{name: self.outputs[:, i] for i, name in enumerate(PLANT_OUTPUTS)},
        )


def _run_loop(
    controller: ClosedLoopController,
    phases: Sequence[Phase],
    setup: _Setup,
    state: PlantState,
    log: _Log,
    on_step: Callable[[StepRecord], None] | None,
    progress: Callable[[int, int], None] | None,
    winch: Winch,
) -> None:
    """The closed loop, step by step, into ``log`` (hot path: locals, scalar maths)."""
    q, L = state.q, state.L
    dt, ratio, n, phase_idx, wind_model = setup.dt, setup.ratio, setup.n, setup.phase_idx, setup.wind
    wind_at = wind_model.velocity if isinstance(wind_model, WindField) else None
    E = controller.kite.glide_ratio
    step = controller.step
    measure = setup.sensor.measure
    estimate = setup.estimator.estimate
    apply = setup.actuator.apply
    advance = setup.plant.advance
    half_pi = math.pi / 2
    active = -1
    path: Path = phases[0].path
    # set at k = 0, which always samples, and held until the next sample
    res: StepResult
    meas: Measurement
    est: Estimate
    command: NDArray[np.float64] | None = None
    latest: Estimate | None = None  # the winch sees the estimate of the last controller sample
    reel = winch.reel_rate
    t_c = 0.0
    for k in range(n):
        t = k * dt
        idx = int(phase_idx[k])
        ph = phases[idx]
        if wind_at is None:
            wv = np.asarray(wind_model(t), dtype=float)  # type: ignore[operator]
        else:  # the horizontal wind at the kite
            wv = np.asarray(wind_at(t, kite_position(float(q[0]), float(q[1]), L)), dtype=float)[:2]
        z = reel(t, ph.reel_rate, latest)
        if k % ratio == 0:
            if idx != active:
                controller.set_path(ph.path)
                path = ph.path
                active = idx
            meas = measure(t, state, reel_rate=z, wind=wv)
            est = estimate(meas, command=command)
            latest = est
            extra: dict[str, float] = {}  # what the estimator knows beyond (q, L, z, wind)
            if not math.isnan(est.kite_speed):
                extra["kite_speed"] = est.kite_speed
            if not math.isnan(est.steering):
                extra["steering"] = est.steering
            res = step(est.q, wind=est.wind, tether_length=est.L, reel_rate=est.z, **extra)
            command = res.u
            t_c = t
            path = log.sample(k, t, res, ph.path)
            if on_step is not None:
                on_step(StepRecord(k, t, meas, est, res))
            tau = res.tau
            # the controller's error is the true one when it was given the true state
            e = res.error if est.q is q else path_error(q, path.reference(tau))
        else:
            rate = res.tau_rate
            tau = res.tau + (t - t_c) * (float(res.u[0]) if rate is None else rate)
            e = path_error(q, path.reference(tau))
        ug = apply(float(res.u[1]), dt)
        th, phi, ga = float(q[0]), float(q[1]), float(q[2])
        s = speed((th, phi, ga), (float(wv[0]), float(wv[1])), E, L, z)
        log.record(k, q, tau, e, L, z, s, wv, ug, res, meas, est)
        state = advance(ug, wind=wv, reel_rate=z, dt=dt)
        q, L = state.q, state.L
        log.outputs[k] = state[2:]
        th, phi, ga = float(q[0]), float(q[1]), float(q[2])
        if not (math.isfinite(ga) and 0.0 <= th < half_pi and abs(phi) < half_pi and L > 0):
            raise StateError(
                f"the plant left the state space Q at t = {t + dt:.3f} s (q = {q}, L = {L:.3f} m); the run is stopped"
            )
        if progress is not None:
            progress(k + 1, n)
