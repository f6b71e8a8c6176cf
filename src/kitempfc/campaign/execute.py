"""One run of a campaign: its set-up resolved and built, flown, measured; failures recorded, never raised.

:func:`build_run` resolves the scenario, the components and the varied values of a
:class:`~kitempfc.campaign.plan.PlannedRun` and builds the closed loop (the controller from the
per-process cache); :func:`execute_run` flies it and returns the results row. A run that raises
is recorded with ``status = "failed"`` and the error's text; a plant leaving Q is a crash
(``status = "ok"``, ``m_crashed = 1``, the error text kept, the closed-loop metrics NaN).
:func:`prepare` builds every controller once in the calling process before workers start.
"""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import __version__
from ..errors import ConfigurationError, KiteMPFCError, StateError
from ..sim.scenarios import get_scenario
from ..sim.simulate import PLANT_OUTPUTS, Phase, SimulationResult, simulate
from ..system.model import KiteParameters
from ..system.wind import ConstantWind, GustyWind
from .components import BuildContext, ComponentKind, build_component
from .controllers import ControllerSetup, cached_controller, limited_backend
from .faults import FaultCounts, FaultySensor, HoldLastEstimator, SolverFaultController
from .metrics import crashed_metrics, initial_errors, run_metrics
from .plan import PlannedRun
from .spec import CampaignSpec, ComponentSpec, ControllerSpec
from .store import SERIES_COLUMNS
from .variations import TargetKind

__all__ = ["RunOutcome", "build_run", "execute_run", "prepare"]

_LEFT_Q = "the plant left the state space Q"


@dataclass(frozen=True)
class RunOutcome:
    """What a run gives back: its results row and, when asked for, its time series."""

    row: dict[str, Any]
    series: dict[str, np.ndarray] | None = None


@dataclass
class _Built:
    """The closed loop of one run, ready to simulate."""

    controller: Any
    q0: np.ndarray
    phases: tuple[Phase, ...]
    wind: Any
    plant: Any
    sensor: Any
    estimator: Any
    actuator: Any
    kite: KiteParameters
    duration: float
    dt: float | None
    counts: FaultCounts = field(default_factory=FaultCounts)
    path: Any = None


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


def build_run(spec: CampaignSpec, run: PlannedRun) -> _Built:
    """Resolve the set-up of ``run`` (scenario, components, varied values) and build its closed loop."""
    sc = get_scenario(spec.setup.scenario)
    values = dict(run.params)
    by_target = {v.target: v.name for v in spec.variations}
    kite_kw = {"glide_ratio": sc.kite.glide_ratio, "tether_length": sc.kite.tether_length, **dict(spec.setup.kite)}
    q0 = list(spec.setup.q0 if spec.setup.q0 is not None else sc.q0)
    comp_params: dict[ComponentKind, tuple[str, dict[str, Any]]] = {}
    for c in spec.setup.components:
        comp_params[c.kind] = (c.name, dict(c.params))
    for target, name in by_target.items():
        val = values[name]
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
                    raise ConfigurationError(f"vary.{name} sets {target} but the spec has no setup.{kind.value}")
            if target.kind is not TargetKind.INITIAL:
                p = comp_params[kind][1]
                p[target.parameter] = int(val) if target.parameter == "seed" and isinstance(val, float) else val
    try:
        kite = KiteParameters(**kite_kw)
    except ConfigurationError as exc:
        raise ConfigurationError(f"setup.kite: {exc}") from None
    config = sc.config
    dt_c = config.dt

    def build(kind: ComponentKind) -> Any:
        if kind not in comp_params:
            return None
        name, params = comp_params[kind]
        ctx = BuildContext(kite, _sub_seed(run.seed, list(ComponentKind).index(kind)), dt_c)
        return build_component(kind, name, params, ctx, key=f"setup.{kind.value}")

    duration = spec.duration if spec.duration is not None else sc.duration
    path = build(ComponentKind.PATH)
    if path is not None:
        phases: tuple[Phase, ...] = (Phase("fly", path, duration, spec.setup.reel_rate),)
        path_key: Any = comp_params[ComponentKind.PATH]
        path_key = (path_key[0], tuple(sorted(path_key[1].items())))
    else:
        phases = sc.phases
        path_key = ("scenario", sc.name)
    ctrl_setup = ControllerSetup(phases[0].path, kite, config)
    controller = cached_controller(run.controller, ctrl_setup, path_key)
    wind = build(ComponentKind.WIND)
    sensor = build(ComponentKind.SENSOR)
    estimator = build(ComponentKind.ESTIMATOR)
    built = _Built(
        controller=controller,
        q0=np.asarray(q0, dtype=float),
        phases=phases,
        wind=wind if wind is not None else sc.wind,
        plant=build(ComponentKind.PLANT),
        sensor=sensor,
        estimator=estimator,
        actuator=build(ComponentKind.ACTUATOR),
        kite=kite,
        duration=duration,
        dt=spec.setup.dt,
        path=phases[0].path,
    )
    faults = spec.faults
    if faults.sensor_faults:
        from ..sim.components import PerfectSensor

        built.sensor = FaultySensor(
            sensor if sensor is not None else PerfectSensor(), faults, _sub_seed(run.seed, 100), built.counts
        )
        if faults.guard:
            built.estimator = HoldLastEstimator(estimator) if estimator is not None else HoldLastEstimator()
    if faults.solver_rate > 0:
        built.controller = SolverFaultController(
            controller, limited_backend(controller), faults.solver_rate, _sub_seed(run.seed, 101), built.counts
        )
    return built


def _series(res: SimulationResult) -> dict[str, np.ndarray]:
    cols = res.to_table()
    out = {name: np.asarray(cols[name], dtype=float) for name in SERIES_COLUMNS}
    for name in PLANT_OUTPUTS:
        if name in cols:
            out[name] = np.asarray(cols[name], dtype=float)
    return out


def execute_run(spec: CampaignSpec, run: PlannedRun) -> RunOutcome:
    """Run ``run`` of ``spec``; never raises for a failure of the run itself (recorded in the row)."""
    t0 = time.perf_counter()
    metrics = dict.fromkeys(spec.metric_columns, math.nan)
    status, error, series = "ok", "", None
    try:
        b = build_run(spec, run)
        if spec.faults.enabled:
            metrics.update({k: v for k, v in b.counts.as_metrics().items() if k in metrics})
        d0, h0 = initial_errors(b.q0, b.path)
        try:
            res = simulate(
                b.controller,
                b.q0,
                b.phases,
                wind=b.wind,
                plant=b.plant,
                tether_length=b.kite.tether_length,
                duration=b.duration,
                name=f"run-{run.run_id}",
                sensor=b.sensor,
                estimator=b.estimator,
                actuator=b.actuator,
                dt=b.dt,
            )
        except StateError as exc:
            if _LEFT_Q not in str(exc):
                raise
            values = crashed_metrics()
            error = str(exc)
        else:
            u_max = float(b.controller.command_bound)
            values = run_metrics(res, u_gamma_max=u_max, tol=spec.tol, dwell=spec.dwell)
            if spec.series:
                series = _series(res)
        values.update(distance0=d0, heading_error0=h0)
        if spec.faults.enabled:
            values.update(b.counts.as_metrics())
        metrics = {k: float(values.get(k, math.nan)) for k in metrics}
    except Exception as exc:  # a run's failure is recorded, never raised
        status = "failed"
        error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        if not isinstance(exc, KiteMPFCError):
            error += " | " + traceback.format_exc(limit=3).strip().splitlines()[-2].strip()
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
    """Build every controller of ``runs`` (distinct by controller) and the first run's set-up, in this process.

    Compiles the solver code into the compile cache before the workers start and raises
    a :class:`~kitempfc.errors.ConfigurationError` for a set-up that cannot be built.
    """
    seen: set[ControllerSpec] = set()
    for run in runs:
        if run.controller in seen:
            continue
        seen.add(run.controller)
        build_run(spec, run)
