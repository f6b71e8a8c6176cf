"""One run of a campaign, in one direction: described, built, flown, measured; failures recorded, never raised.

:func:`execute_run` chains four steps, each using only what the step before gives it:

1. :func:`describe` turns the spec and a :class:`~kitempfc.campaign.plan.PlannedRun` into a run
   description, once: a :class:`ScenarioRun` (the scenario, the kite, the initial state and the
   components with the varied values put in) or a :class:`RealisticRun` (the
   :class:`~kitempfc.sim.realistic.RealisticSetup`, :mod:`kitempfc.campaign.realistic`);
2. :func:`assemble` builds its closed loop (:class:`Loop`): the components from the registries and
   the controller from the per-process cache, or :func:`~kitempfc.sim.realistic.build_loop`; then
   the spec's faults around the sensor, the estimator and the controller;
3. :func:`fly` flies it (:func:`~kitempfc.sim.simulate.simulate`) and takes the result into the
   frame it is judged in (a ``WIND_FRAME`` set-up's wind frame, :func:`~kitempfc.sim.realistic.evaluated`);
   a plant leaving Q ends the flight as a crash;
4. :func:`measure` computes the metrics (:func:`~kitempfc.campaign.metrics.run_metrics`), and
   :func:`execute_run` makes the results row.

A run that raises is recorded with ``status = "failed"`` and the error's text; a plant leaving Q
is a crash (``status = "ok"``, ``m_crashed = 1``, the error text kept, the closed-loop metrics
NaN). :func:`prepare` builds every controller once in the calling process before workers start.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import __version__
from ..errors import ConfigurationError, KiteMPFCError, PathAssumptionError, StateError
from ..sim.realistic import ControllerVariant, RealisticSetup, build_loop, controller_config, evaluated
from ..sim.scenarios import get_scenario
from ..sim.simulate import PLANT_OUTPUTS, Phase, SimulationResult, simulate
from ..system.model import KiteParameters
from ..system.wind import ConstantWind, GustyWind
from ._parse import Options
from .components import BuildContext, ComponentKind, build_component
from .controllers import ControllerSetup, cached_controller, limited_backend
from .faults import FaultConfig, FaultCounts, FaultySensor, HoldLastEstimator, SolverFaultController
from .metrics import crashed_metrics, initial_errors, run_metrics
from .plan import PlannedRun
from .realistic import setup_of
from .spec import CampaignSpec, ComponentSpec, ControllerSpec
from .store import SERIES_COLUMNS
from .variations import TargetKind

__all__ = [
    "Flight",
    "Loop",
    "RealisticRun",
    "RunOutcome",
    "ScenarioRun",
    "assemble",
    "describe",
    "execute_run",
    "fly",
    "measure",
    "prepare",
]

_LEFT_Q = "the plant left the state space Q"


@dataclass(frozen=True)
class RunOutcome:
    """What a run gives back: its results row and, when asked for, its time series."""

    row: dict[str, Any]
    series: dict[str, np.ndarray] | None = None


# ------------------------------------------------------------------ 1. the run description
@dataclass(frozen=True)
class ScenarioRun:
    """A run on a scenario's loop with everything resolved: ``components`` are ``(kind, name, parameters)``
    with the varied values put in, ``seed`` the point's (each component's seed derives from it)."""

    scenario: str
    kite: KiteParameters
    q0: tuple[float, float, float]
    components: tuple[tuple[ComponentKind, str, Options], ...]
    controller: ControllerSpec
    duration: float
    dt: float | None
    reel_rate: float
    seed: int


@dataclass(frozen=True)
class RealisticRun:
    """A run of the realistic closed loop: its set-up, and the point's ``seed`` (for the faults)."""

    setup: RealisticSetup
    seed: int


RunDescription = ScenarioRun | RealisticRun


def _sub_seed(seed: int, k: int) -> int:
    return int(np.random.SeedSequence(seed, spawn_key=(k,)).generate_state(1, np.uint32)[0])


def _scenario_wind(wind: Any) -> ComponentSpec:
    if isinstance(wind, ConstantWind):
        return ComponentSpec(ComponentKind.WIND, "constant", (("direction", wind.direction), ("speed", wind.speed)))
    if isinstance(wind, GustyWind):
        return ComponentSpec(
            ComponentKind.WIND,
            "gusty",
            tuple(
                sorted(
                    {
                        "speed": wind.speed,
                        "direction": wind.direction,
                        "intensity": wind.intensity,
                        "seed": wind.seed,
                        "modes": wind.modes,
                    }.items()
                )
            ),
        )
    raise ConfigurationError(f"the scenario's wind {wind!r} cannot be varied; give setup.wind")


_DEFAULT_COMPONENT = {
    ComponentKind.PLANT: "kinematic",
    ComponentKind.SENSOR: "perfect",
    ComponentKind.ESTIMATOR: "pass-through",
    ComponentKind.ACTUATOR: "ideal",
}


def describe(spec: CampaignSpec, run: PlannedRun) -> RunDescription:
    """The run description of ``run``: the spec's set-up with the run's varied values put in."""
    if spec.realistic is not None:
        return _describe_realistic(spec, spec.realistic, run)
    values = dict(run.params)
    sc = get_scenario(spec.setup.scenario)
    kite_kw = {"glide_ratio": sc.kite.glide_ratio, "tether_length": sc.kite.tether_length, **dict(spec.setup.kite)}
    q0 = list(spec.setup.q0 if spec.setup.q0 is not None else sc.q0)
    comp_params: dict[ComponentKind, tuple[str, dict[str, Any]]] = {}
    for c in spec.setup.components:
        comp_params[c.kind] = (c.name, dict(c.params))
    for v in spec.variations:
        target, val = v.target, values[v.name]
        if target.kind is TargetKind.INITIAL:
            q0[("theta", "phi", "gamma").index(target.parameter)] = float(val)
        elif target.kind is TargetKind.KITE:
            kite_kw[target.parameter] = val
        else:
            kind = ComponentKind(target.kind.value)
            if kind not in comp_params:
                if kind is ComponentKind.WIND:
                    base = _scenario_wind(sc.wind)
                    comp_params[kind] = (base.name, dict(base.params))
                elif kind in _DEFAULT_COMPONENT:
                    comp_params[kind] = (_DEFAULT_COMPONENT[kind], {})
                else:
                    raise ConfigurationError(f"vary.{v.name} sets {target} but the spec has no setup.{kind.value}")
            p = comp_params[kind][1]
            p[target.parameter] = int(val) if target.parameter == "seed" and isinstance(val, float) else val
    try:
        kite = KiteParameters(**kite_kw)
    except ConfigurationError as exc:
        raise ConfigurationError(f"setup.kite: {exc}") from None
    return ScenarioRun(
        scenario=sc.name,
        kite=kite,
        q0=(float(q0[0]), float(q0[1]), float(q0[2])),
        components=tuple((kind, name, tuple(params.items())) for kind, (name, params) in comp_params.items()),
        controller=run.controller,
        duration=spec.duration if spec.duration is not None else sc.duration,
        dt=spec.setup.dt,
        reel_rate=spec.setup.reel_rate,
        seed=run.seed,
    )


def _describe_realistic(spec: CampaignSpec, base: Options, run: PlannedRun) -> RealisticRun:
    values = dict(run.params)
    fields = {v.target.parameter: values[v.name] for v in spec.variations}
    return RealisticRun(setup_of(base, run.controller, fields, seed=run.seed, duration=spec.duration), run.seed)


# ------------------------------------------------------------------ 2. the closed loop
@dataclass
class Loop:
    """The closed loop of one run, ready to fly.

    ``frame`` [rad] is the azimuth of the frame the path is flown in (the wind direction of a
    ``WIND_FRAME`` set-up, else 0) and ``evaluate`` takes a result into that frame; ``counts``
    are the faults injected.
    """

    controller: Any
    q0: np.ndarray
    phases: tuple[Phase, ...]
    wind: Any
    plant: Any
    sensor: Any
    estimator: Any
    actuator: Any
    tether_length: float
    duration: float
    dt: float | None
    tau0: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    frame: float = 0.0
    evaluate: Callable[[SimulationResult], SimulationResult] | None = None
    counts: FaultCounts = field(default_factory=FaultCounts)
    winch: Any = None


def _scenario_loop(d: ScenarioRun) -> Loop:
    sc = get_scenario(d.scenario)
    comp_params = {kind: (name, dict(params)) for kind, name, params in d.components}
    dt_c = sc.config.dt

    def build(kind: ComponentKind) -> Any:
        if kind not in comp_params:
            return None
        name, params = comp_params[kind]
        ctx = BuildContext(d.kite, _sub_seed(d.seed, list(ComponentKind).index(kind)), dt_c)
        return build_component(kind, name, params, ctx, key=f"setup.{kind.value}")

    path = build(ComponentKind.PATH)
    if path is not None:
        phases: tuple[Phase, ...] = (Phase("fly", path, d.duration, d.reel_rate),)
        name, params = comp_params[ComponentKind.PATH]
        path_key: Any = (name, tuple(sorted(params.items())))
    else:
        phases = sc.phases
        path_key = ("scenario", sc.name)
    controller = cached_controller(d.controller, ControllerSetup(phases[0].path, d.kite, sc.config), path_key)
    wind = build(ComponentKind.WIND)
    return Loop(
        controller=controller,
        q0=np.asarray(d.q0, dtype=float),
        phases=phases,
        wind=wind if wind is not None else sc.wind,
        plant=build(ComponentKind.PLANT),
        sensor=build(ComponentKind.SENSOR),
        estimator=build(ComponentKind.ESTIMATOR),
        actuator=build(ComponentKind.ACTUATOR),
        tether_length=d.kite.tether_length,
        duration=d.duration,
        dt=d.dt,
    )


def _realistic_loop(d: RealisticRun) -> Loop:
    setup = d.setup
    loop = build_loop(setup)
    return Loop(
        controller=loop.controller,
        q0=np.asarray(loop.q0),
        phases=loop.phases,
        wind=loop.wind,
        plant=loop.plant,
        sensor=loop.sensor,
        estimator=loop.estimator,
        actuator=loop.actuator,
        tether_length=setup.tether_length,
        duration=setup.duration,
        dt=loop.sim_dt,
        tau0=loop.tau0,
        meta={"setup": setup, "seed": setup.seed, "config": repr(loop.config)},
        frame=setup.wind_direction if setup.controller is ControllerVariant.WIND_FRAME else 0.0,
        evaluate=evaluated,
        winch=loop.winch,
    )


def _with_faults(loop: Loop, faults: FaultConfig, seed: int) -> Loop:
    """``loop`` with the faulty sensor (and the holding estimator) and the one-iteration solves of ``faults``."""
    if faults.sensor_faults:
        from ..sim.components import PerfectSensor

        estimator = loop.estimator
        loop.sensor = FaultySensor(
            loop.sensor if loop.sensor is not None else PerfectSensor(), faults, _sub_seed(seed, 100), loop.counts
        )
        if faults.guard:
            loop.estimator = HoldLastEstimator(estimator) if estimator is not None else HoldLastEstimator()
    if faults.solver_rate > 0:
        loop.controller = SolverFaultController(
            loop.controller, limited_backend(loop.controller), faults.solver_rate, _sub_seed(seed, 101), loop.counts
        )
    return loop


def assemble(description: RunDescription, faults: FaultConfig) -> Loop:
    """The closed loop of ``description`` with ``faults`` injected."""
    if isinstance(description, RealisticRun):
        return _with_faults(_realistic_loop(description), faults, description.seed)
    return _with_faults(_scenario_loop(description), faults, description.seed)


# ------------------------------------------------------------------ 3. the flight
@dataclass(frozen=True)
class Flight:
    """A flown loop: its result in the frame it is judged in, or ``None`` and the message of a crash."""

    result: SimulationResult | None
    crash: str = ""


def fly(loop: Loop, *, name: str) -> Flight:
    """Fly ``loop``; a plant leaving Q is a crash (``result`` None), any other error is raised."""
    try:
        res = simulate(
            loop.controller,
            loop.q0,
            loop.phases,
            wind=loop.wind,
            plant=loop.plant,
            tether_length=loop.tether_length,
            duration=loop.duration,
            name=name,
            meta=loop.meta,
            sensor=loop.sensor,
            estimator=loop.estimator,
            actuator=loop.actuator,
            dt=loop.dt,
            tau0=loop.tau0,
            winch=loop.winch,
        )
    except StateError as exc:
        if _LEFT_Q not in str(exc):
            raise
        return Flight(None, str(exc))
    return Flight(loop.evaluate(res) if loop.evaluate is not None else res)


# ------------------------------------------------------------------ 4. the metrics and the row
def measure(spec: CampaignSpec, loop: Loop, flight: Flight) -> dict[str, float]:
    """The metrics kept by ``spec`` (:attr:`~kitempfc.campaign.spec.CampaignSpec.metric_columns`) of ``flight``."""
    q0 = loop.q0 - np.array([0.0, loop.frame, 0.0]) if loop.frame else loop.q0
    d0, h0 = initial_errors(q0, loop.phases[0].path)
    if flight.result is None:
        values = crashed_metrics()
    else:
        values = run_metrics(
            flight.result,
            u_gamma_max=float(loop.controller.command_bound),
            tol=spec.tol,
            dwell=spec.dwell,
            duration=loop.duration,
        )
    values.update(distance0=d0, heading_error0=h0)
    if spec.faults.enabled:
        values.update(loop.counts.as_metrics())
    return {k: float(values.get(k, math.nan)) for k in spec.metric_columns}


def _series(res: SimulationResult) -> dict[str, np.ndarray]:
    cols = res.to_table()
    out = {name: np.asarray(cols[name], dtype=float) for name in SERIES_COLUMNS}
    for name in PLANT_OUTPUTS:
        if name in cols:
            out[name] = np.asarray(cols[name], dtype=float)
    return out


def _error_text(exc: BaseException) -> str:
    error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    if not isinstance(exc, KiteMPFCError):
        error += " | " + traceback.format_exc(limit=3).strip().splitlines()[-2].strip()
    return error


def execute_run(spec: CampaignSpec, run: PlannedRun) -> RunOutcome:
    """Run ``run`` of ``spec``; never raises for a failure of the run itself (recorded in the row)."""
    t0 = time.perf_counter()
    series = None
    try:
        loop = assemble(describe(spec, run), spec.faults)
        flight = fly(loop, name=f"run-{run.run_id}")
        metrics = measure(spec, loop, flight)
        status, error = "ok", flight.crash
        if spec.series and flight.result is not None:
            series = _series(flight.result)
    except Exception as exc:  # a run's failure is recorded, never raised
        status, error = "failed", _error_text(exc)
        metrics = dict.fromkeys(spec.metric_columns, math.nan)
    row: dict[str, Any] = {
        "spec_hash": spec.spec_hash,
        "run_id": run.run_id,
        "controller": run.controller.label,
        "condition": run.condition,
        **{f"p_{k}": v for k, v in run.params},
        "seed": run.seed,
        "status": status,
        "error": error,
        "wall_time": time.perf_counter() - t0,
        "version": __version__,
        **{f"m_{k}": v for k, v in metrics.items()},
    }
    return RunOutcome(row, series)


def prepare(spec: CampaignSpec, runs: tuple[PlannedRun, ...]) -> None:
    """Build every controller of ``runs`` once in this process, before any worker starts.

    Compiles the solver code into the compile cache and raises a
    :class:`~kitempfc.errors.ConfigurationError` for a set-up that cannot be built: the first
    run of each controller entry; in a realistic spec every run's set-up is checked and one
    loop is built per distinct control problem.
    """
    base = spec.realistic
    if base is None:
        seen: set[ControllerSpec] = set()
        for run in runs:
            if run.controller not in seen:
                seen.add(run.controller)
                assemble(describe(spec, run), spec.faults)
        return
    descriptions: list[RealisticRun] = []
    for run in runs:  # every set-up first: a bad combination is refused before anything is built
        try:
            descriptions.append(_describe_realistic(spec, base, run))
        except ConfigurationError as exc:
            raise ConfigurationError(
                f"run {run.run_id} (controller {run.controller.label!r}, {run.condition}): {exc}"
            ) from None
    problems: set[Any] = set()
    for description in descriptions:
        problem = (description.setup.controller, controller_config(description.setup))
        if problem not in problems:
            problems.add(problem)
            try:
                assemble(description, spec.faults)
            except PathAssumptionError:  # the controller refuses this set-up's path: its runs record it
                continue
