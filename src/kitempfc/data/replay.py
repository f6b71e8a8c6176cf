r"""Flight replay: the MPFC flies a cycle's fitted path on a plant with the laws identified from flight data.

The plant and what it takes from the identification (:class:`IdentifiedLawPlant`, :class:`ReplayModel`)
live in :mod:`kitempfc.data.replay_plant` and are re-exported here.

:func:`replay_cycle` runs the MPFC (``MPFCConfig(dead_time=d)``) on the cycle's fitted
lemniscate (:func:`fitted_lemniscate`: :math:`\vartheta = h + a\sin 2\tau`,
:math:`\varphi = \varphi_0 + b\cos\tau`, free :math:`b/a` and :math:`\varphi_0`, flown in the real
kite's direction) from the real kite's state at the start of traction, over the traction phase's
duration, with the measured tether length at its start and the mean reel-out speed, in the mean
ground wind; it reports the simulated kite's distance to the path next to the real kite's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..analysis.metrics import compute_metrics
from ..control.mpfc import MPFController
from ..errors import ConfigurationError, DataError
from ..ocp import MPFCConfig
from ..sim.scenarios import Scenario, register_scenario
from ..sim.simulate import Phase, SimulationResult, simulate
from ..solvers import SolverOptions, SQPOptions
from ..system.model import KiteParameters, speed
from ..system.paths import Path, PathFamily
from ..system.steering import MIN_GRAVITY_SPEED, SteeringMap, TurnLaw
from ..system.wind import ConstantWind
from .loader import FlightCycle
from .pathfit import LemniscateFit, closest_distance, fit_cycle
from .replay_plant import IdentifiedLawPlant, ReplayModel, SteeringLog, replay_model, sample_replay_model

__all__ = [
    "FITTED_LEMNISCATE",
    "MIN_GRAVITY_SPEED",
    "U_GAMMA_MARGIN",
    "DistanceStats",
    "IdentifiedLawPlant",
    "ReplayModel",
    "ReplayPlan",
    "ReplayResult",
    "ReplayScenario",
    "SteeringLog",
    "SteeringMap",
    "TurnLaw",
    "fitted_lemniscate",
    "flight_replay_scenario",
    "plan_replay",
    "replay_cycle",
    "replay_model",
    "required_turn_rate",
    "sample_replay_model",
]

#: The MPFC's bound u_gamma_max as a multiple of the path's largest required heading rate (:func:`required_turn_rate`).
#: The kite's own limit is the steering map's saturation, which depends on the state; the controller is
#: not told it.
U_GAMMA_MARGIN = 1.5

#: The lemniscate with free size ratio and centre: ``theta = h + a sin 2tau``, ``phi = phi0 + b cos tau``.
FITTED_LEMNISCATE = PathFamily(
    lambda tau, p: p["h"] + p["a"] * ca.sin(2 * tau),
    lambda tau, p: p["phi0"] + p["b"] * ca.cos(tau),
    ("h", "a", "b", "phi0"),
    name="fitted-lemniscate",
)


def fitted_lemniscate(h: float, a: float, b: float, phi0: float = 0.0, **kwargs: Any) -> Path:
    """A :data:`FITTED_LEMNISCATE` path [rad]; ``a < 0`` flies it the other way. ``kwargs`` go to :class:`Path`."""
    return Path(FITTED_LEMNISCATE, {"h": h, "a": a, "b": b, "phi0": phi0}, **kwargs)


# ------------------------------------------------------------------------------------------------ replay


@dataclass(frozen=True)
class DistanceStats:
    """Distance to the path: median, 90th percentile and RMS [rad] and [m] over ``n`` samples."""

    median_rad: float
    p90_rad: float
    rms_rad: float
    median_m: float
    p90_m: float
    rms_m: float
    n: int

    @staticmethod
    def of(dist: NDArray[np.float64], length: NDArray[np.float64]) -> DistanceStats:
        """Statistics of ``dist`` [rad] (and ``dist * length`` [m])."""
        if dist.size == 0:
            nan = math.nan
            return DistanceStats(nan, nan, nan, nan, nan, nan, 0)
        dm = dist * length
        med, p90 = (float(x) for x in np.percentile(dist, [50, 90]))
        med_m, p90_m = (float(x) for x in np.percentile(dm, [50, 90]))
        rms = math.sqrt(float(np.mean(dist**2)))
        rms_m = math.sqrt(float(np.mean(dm**2)))
        return DistanceStats(med, p90, rms, med_m, p90_m, rms_m, int(dist.size))


@dataclass(frozen=True)
class ReplayResult:
    """One replayed cycle: the simulated and the real kite's distance to the cycle's fitted path.

    ``sim`` are the statistics over the samples at ``t >= transient`` (the approach left out, the same
    window for every cycle), ``real`` over every traction sample of the real kite. ``converged`` and
    ``converge_time`` [s] are those of :func:`kitempfc.compute_metrics` (position error to the virtual
    point below its tolerance for its dwell time; NaN when not met). Distances are the pathfit metric
    :func:`kitempfc.data.pathfit.closest_distance` for both.
    """

    cycle: int
    fit: LemniscateFit
    path: Path
    model: ReplayModel
    config: MPFCConfig
    simulation: SimulationResult
    steering: SteeringLog
    sim_distance: NDArray[np.float64]
    real_t: NDArray[np.float64]
    real_theta: NDArray[np.float64]
    real_phi: NDArray[np.float64]
    real_distance: NDArray[np.float64]
    sim: DistanceStats
    real: DistanceStats
    converged: bool
    converge_time: float
    failures: int
    saturated_fraction: float
    wind_speed: float
    reel_rate: float
    extra: dict[str, float] = field(default_factory=dict)


def required_turn_rate(path: Path, kite: KiteParameters, wind: tuple[float, float], reel_rate: float) -> float:
    """Largest heading rate [rad/s] the path needs on the reference at the model speed (Assumption 4's number)."""
    g = path.grid(2000)
    s = speed(g.q.T, wind, kite.glide_ratio, kite.tether_length, reel_rate)
    metric = np.hypot(g.m[:, 0], g.m[:, 1] * np.cos(g.q[:, 0]))
    return float(np.max(np.abs(g.m[:, 2]) * np.maximum(s, 0.0) / metric))


def _direction(theta: NDArray[np.float64], phi: NDArray[np.float64], fit: LemniscateFit) -> float:
    """+1 if the real kite moves with increasing tau along the fitted curve, else -1."""
    tau, _ = closest_distance(theta, phi, (fit.h, fit.a, fit.b, fit.phi0))
    step = np.angle(np.exp(1j * np.diff(tau)))
    return 1.0 if float(np.median(step)) >= 0 else -1.0


@dataclass(frozen=True)
class ReplayPlan:
    """What a replay flies: the cycle, the fitted path, the controller's problem and the schedule.

    ``q0`` the real kite's state at the start of traction, ``L0`` [m] its tether length there,
    ``reel_rate`` [m/s] the mean traction reel-out speed, ``duration`` [s] the traction phase's,
    ``wind_speed`` [m/s] the mean ground wind, ``wind_height`` [m] the mean traction height and
    ``wind_at_height`` [m/s] the ground wind scaled to it (what the plant and the controller get).
    """

    cycle: FlightCycle
    model: ReplayModel
    fit: LemniscateFit
    path: Path
    kite: KiteParameters
    config: MPFCConfig
    q0: tuple[float, float, float]
    tau0: float
    L0: float
    reel_rate: float
    duration: float
    wind_speed: float
    wind_height: float
    wind_at_height: float
    sim_dt: float

    def plant(self) -> IdentifiedLawPlant:
        """A fresh plant for this replay."""
        return IdentifiedLawPlant(self.model, wind_height=self.wind_height)

    def phases(self) -> tuple[Phase, ...]:
        """The single traction phase."""
        return (Phase("traction", self.path, self.duration, self.reel_rate),)

    def simulate(
        self,
        *,
        config: MPFCConfig | None = None,
        solver: SolverOptions | None = None,
        duration: float | None = None,
        progress: Callable[[int, int], None] | None = None,
        plant: IdentifiedLawPlant | None = None,
    ) -> SimulationResult:
        """Run the closed loop (``config``/``solver``/``duration`` replace the plan's)."""
        cfg = config if config is not None else self.config
        controller = MPFController(self.path, self.kite, cfg, solver=solver if solver is not None else SQPOptions())
        T = self.duration if duration is None else v.positive("duration", duration, unit="s")
        return simulate(
            controller,
            np.asarray(self.q0),
            self.phases(),
            wind=ConstantWind(self.wind_at_height, 0.0),
            plant=plant if plant is not None else self.plant(),
            tether_length=self.L0,
            duration=T,
            dt=self.sim_dt,
            tau0=self.tau0,
            name=f"flight-replay-{self.cycle.cycle_id}",
            meta={"cycle": self.cycle.cycle_id, "fit_cycles": list(self.model.fit_cycles), "config": repr(cfg)},
            progress=progress,
        )


def plan_replay(
    cycle: FlightCycle, model: ReplayModel, *, horizon: int = 10, dt: float = 0.2, sim_dt: float = 0.1
) -> ReplayPlan:
    """The :class:`ReplayPlan` of ``cycle`` (see :func:`replay_cycle` for the arguments)."""
    m = cycle.traction
    idx = np.flatnonzero(m)
    if idx.size < 20:
        raise DataError(f"cycle {cycle.cycle_id} has {idx.size} traction samples; the replay needs >= 20")
    i0, i1 = int(idx[0]), int(idx[-1])
    delay = v.samples("identified dead_time", model.turn.dead_time, dt, exact=False, signed=True) * dt
    if not horizon * dt > delay:
        raise ConfigurationError(
            f"horizon N * dt = {horizon * dt:g} s must exceed the dead time {delay:g} s (rounded to dt = {dt:g} s); "
            "allowed: a longer N or dt"
        )
    fit = fit_cycle(cycle)
    th, ph = cycle.theta[m], cycle.phi[m]
    sign = _direction(th, ph, fit)
    wind_speed = float(np.mean(cycle.wind_speed[m]))
    wind_height = float(np.mean(np.maximum(cycle.height[m], model.reference_height)))
    w_kite = wind_speed * (wind_height / model.reference_height) ** model.shear_exponent
    L0 = float(cycle.tether_length[i0])
    z = float(np.mean(cycle.reel_rate[m]))
    T = float(cycle.t[i1] - cycle.t[i0])
    kite = KiteParameters(glide_ratio=model.glide_ratio, tether_length=L0)
    probe = fitted_lemniscate(fit.h, sign * fit.a, fit.b, fit.phi0, check_admissibility=False)
    u_max = U_GAMMA_MARGIN * required_turn_rate(probe, kite, (w_kite, 0.0), z)
    config = MPFCConfig(horizon=horizon, dt=dt, dead_time=delay, u_gamma_max=u_max)
    path = fitted_lemniscate(fit.h, sign * fit.a, fit.b, fit.phi0, kite=kite, wind=(w_kite, 0.0), u_gamma_max=u_max)
    q0 = (float(cycle.theta[i0]), float(cycle.phi[i0]), float(cycle.gamma[i0]))
    tau0 = float(closest_distance(np.array(q0[:1]), np.array(q0[1:2]), (fit.h, sign * fit.a, fit.b, fit.phi0))[0][0])
    return ReplayPlan(
        cycle, model, fit, path, kite, config, q0, tau0, L0, z, T, wind_speed, wind_height, w_kite, sim_dt
    )


def replay_cycle(
    cycle: FlightCycle,
    model: ReplayModel,
    *,
    horizon: int = 10,
    dt: float = 0.2,
    sim_dt: float = 0.1,
    solver: SolverOptions | None = None,
    transient: float = 15.0,
    duration: float | None = None,
) -> ReplayResult:
    """Fly the MPFC on ``cycle``'s fitted lemniscate with the :class:`IdentifiedLawPlant` of ``model``.

    ``horizon`` N and ``dt`` [s] of the controller (the horizon ``N dt`` must exceed the dead time,
    which is rounded to a whole number of ``dt``); ``sim_dt`` [s] the plant step (a divisor of ``dt``
    and of the dead time); ``duration`` [s] defaults to the traction phase's; ``transient`` [s] is
    left out of the statistics (the approach from the real kite's initial state).
    """
    v.nonnegative("transient", transient, unit="s")
    plan = plan_replay(cycle, model, horizon=horizon, dt=dt, sim_dt=sim_dt)
    plant = plan.plant()
    res = plan.simulate(solver=solver, duration=duration, plant=plant)
    steering = plant.log()
    m = cycle.traction
    fit = plan.fit
    p = (fit.h, fit.a, fit.b, fit.phi0)
    _, dsim = closest_distance(res.q[:, 0], res.q[:, 1], p)
    th, ph = cycle.theta[m], cycle.phi[m]
    _, dreal = closest_distance(th, ph, p)
    metrics = compute_metrics(res)
    tc = metrics.converge_time
    converged = math.isfinite(tc) and tc >= 0
    late = res.t >= transient - 1e-9
    i0 = int(np.flatnonzero(m)[0])
    wind = np.array([plan.wind_at_height, 0.0])
    speed_sim = np.array(
        [plant.kite_speed(np.array([*q, L]), wind, plan.reel_rate) for q, L in zip(res.q, res.L, strict=True)]
    )
    return ReplayResult(
        cycle=cycle.cycle_id,
        fit=fit,
        path=plan.path,
        model=model,
        config=plan.config,
        simulation=res,
        steering=steering,
        sim_distance=dsim,
        real_t=np.asarray(cycle.t[m] - cycle.t[i0], dtype=float),
        real_theta=np.asarray(th, dtype=float),
        real_phi=np.asarray(ph, dtype=float),
        real_distance=dreal,
        sim=DistanceStats.of(dsim[late], res.L[late]),
        real=DistanceStats.of(dreal, cycle.tether_length[m]),
        converged=converged,
        converge_time=tc,
        failures=int(metrics.failures),
        saturated_fraction=float(np.mean(steering.saturated)) if steering.saturated.size else 0.0,
        wind_speed=plan.wind_speed,
        reel_rate=plan.reel_rate,
        extra={
            "wind_at_height": plan.wind_at_height,
            "wind_height_m": plan.wind_height,
            "u_gamma_max": plan.config.u_gamma_max,
            "L0_m": plan.L0,
            "transient_s": float(transient),
            "kite_speed_mean_sim": float(np.mean(speed_sim)),
            "kite_speed_mean_real": float(np.mean(cycle.kite_speed[m])),
        },
    )


# ------------------------------------------------------------------------------------------------ scenario

#: Cycle the ``flight-replay`` scenario flies and the cycle its laws are identified on (the shipped sample).
SCENARIO_CYCLE = 2
SCENARIO_FIT_CYCLE = 1


@dataclass(frozen=True)
class ReplayScenario(Scenario):
    """A :class:`~kitempfc.sim.scenarios.Scenario` that flies a :class:`ReplayPlan` on its identified-law plant."""

    plan: ReplayPlan | None = None

    def _simulate(
        self,
        cfg: MPFCConfig,
        options: SolverOptions,
        dur: float,
        progress: Callable[[int, int], None] | None,
    ) -> SimulationResult:
        """Simulate the replay on its identified-law plant (called by :meth:`Scenario.run`)."""
        if self.plan is None:
            raise ConfigurationError(
                f"scenario {self.name!r} has no replay plan; build it with flight_replay_scenario()"
            )
        return self.plan.simulate(config=cfg, solver=options, duration=dur, progress=progress)


def flight_replay_scenario() -> ReplayScenario:
    """The ``flight-replay`` scenario: cycle 2 of the shipped sample, laws identified on cycle 1."""
    from .loader import load_flight, sample_path

    flight = load_flight(sample_path())
    model = sample_replay_model(flight, [SCENARIO_FIT_CYCLE])
    plan = plan_replay(flight.cycle(SCENARIO_CYCLE), model)
    return ReplayScenario(
        "flight-replay",
        f"MPFC on the fitted lemniscate of sample cycle {SCENARIO_CYCLE}; plant with the laws and the "
        f"{model.turn.dead_time:g} s steering dead time identified on cycle {SCENARIO_FIT_CYCLE} "
        "(docs/flight-data.md, Replay).",
        plan.config,
        plan.phases(),
        plan.duration,
        q0=plan.q0,
        kite=plan.kite,
        wind=ConstantWind(plan.wind_at_height, 0.0),
        paper="extension: flight-data replay",
        plan=plan,
    )


register_scenario("flight-replay", flight_replay_scenario, docs="docs/flight-data.md")
