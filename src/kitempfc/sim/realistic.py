r"""Realistic closed loop: the MPFC flying a V3-like kite through sensors, an estimator and a steering actuator.

One run is described by a frozen, validated :class:`RealisticSetup`; :func:`build_loop` makes the
pieces (controller, plant, wind field, sensor chain, estimator, actuator, phases, initial state) and
:func:`run_setup` flies them with :func:`~kitempfc.sim.simulate.simulate`::

    true wind field --> plant (kinematic / steered kinematic / point-mass V3)
          |                  |  (theta, phi, gamma, L)
          v                  v
    ground anemometer --> sensor chain (noise) --> Kalman filter (state, effective wind)
                                                          |  estimates only
                                                          v
    plant <-- steering actuator (dead time, range, rate) <-- steering map <-- MPFC

The controller is given the filter's estimate of the state and of the effective wind speed, whose
initial guess is ``wind_guess_error`` off the truth, and the direction of the ground anemometer's
wind (low-passed by the filter); it never sees the plant's state or wind. Every random element
(the turbulence box, the sensor noise) is seeded from :attr:`RealisticSetup.seed` through
:class:`numpy.random.SeedSequence`. The choices (path, horizon, the steering bound the controller
assumes, the filter's tuning) and the measured results: ``docs/robustness.md``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _validate as v
from ..control.mpfc import MPFController
from ..control.wind_frame import ModelPathCheck, PathFrame, WindFrameController, WindFrameOptions
from ..errors import ConfigurationError, PathAssumptionError
from ..ocp import DynamicSteeringModel, MPFCConfig
from ..solvers import SolverOptions, SQPOptions
from ..system.model import KiteParameters, wrap_angle
from ..system.paths import Path, lemniscate
from ..system.plants import KitePlant, Plant
from ..system.pointmass import PointMassKitePlant, PointMassParameters
from ..system.steering import (
    V3_TURN_LAW,
    SteeringActuatorParameters,
    SteeringKiteParameters,
    SteeringKitePlant,
    SteeringMap,
    TurnLaw,
)
from ..system.wind import WindField
from ..system.windfield import MannTurbulence, PowerLawProfile
from .components import ActuatorChain, DelayActuator, IdealActuator, SaturationActuator
from .dynamic_estimator import DynamicEstimatorConfig, DynamicKalmanEstimator
from .estimators import KalmanEstimator, KalmanEstimatorConfig
from .interfaces import Actuator, Estimator, Winch
from .realistic_setup import (
    ANEMOMETER_HEIGHT,
    CONTROLLER_DT,
    CONTROLLER_HORIZON,
    DEPOWER_REEL_RATE,
    DESIGN_WIND,
    HEADING_RATE_SETUP,
    PATH_A,
    PATH_H,
    REFERENCE_HEIGHT,
    SHEAR_EXPONENT,
    SIM_DT,
    START_OFFSET,
    STEERING_LIMIT,
    TAU_SPEED_BOUND,
    U_GAMMA_MAX,
    ControllerVariant,
    Loops,
    PlantKind,
    RealisticSetup,
    Schedule,
    model_glide_ratio,
    u_gamma_bound,
)
from .sensors import GroundAnemometer, Noise, SensorChain, TrueOutputs
from .simulate import Phase, SimulationResult, simulate
from .winch import ScheduledWinch, WindAdaptiveWinch

__all__ = [
    "CONTROLLER_DT",
    "CONTROLLER_HORIZON",
    "HEADING_RATE_SETUP",
    "PATH_A",
    "PATH_H",
    "STEERING_LIMIT",
    "U_GAMMA_MAX",
    "ControllerVariant",
    "Loops",
    "PlantKind",
    "RealisticLoop",
    "RealisticSetup",
    "Schedule",
    "build_loop",
    "controller_config",
    "evaluated",
    "fly",
    "in_wind_frame",
    "phases_of",
    "run_setup",
    "u_gamma_bound",
]


def controller_config(setup: RealisticSetup) -> MPFCConfig:
    """The MPFC problem of ``setup``: N = 10, dt = 0.2 s, the dead time compensated, the bounds (and the
    dynamic steering model with the actuator's rate for ``DYNAMIC_STEERING``)."""
    if setup.controller is ControllerVariant.DYNAMIC_STEERING:
        # no terminal constraints: with the rate-limited steering a kite far off the path (after a
        # lull) has no plan that meets (6d) within the horizon; the terminal penalty stays
        return MPFCConfig(
            horizon=CONTROLLER_HORIZON,
            dt=CONTROLLER_DT,
            u_gamma_max=U_GAMMA_MAX,
            dead_time=setup.compensated_delay,
            tau_speed_bound=TAU_SPEED_BOUND,
            terminal_decrease=False,
            terminal_progress=False,
            model=dynamic_model(setup),
        )
    return MPFCConfig(
        horizon=CONTROLLER_HORIZON,
        dt=CONTROLLER_DT,
        u_gamma_max=U_GAMMA_MAX,
        dead_time=setup.compensated_delay,
        tau_speed_bound=TAU_SPEED_BOUND,
    )


def dynamic_model(setup: RealisticSetup) -> DynamicSteeringModel:
    """The dynamic steering model of the V3 point mass (its defaults: a soft speed floor, a cost on the
    rate of the set steering) with the set-up's actuator range and rate, its turn-gain error and the
    memory of the online turn-gain estimate."""
    return DynamicSteeringModel(
        turn_gain=(1.0 + setup.turn_gain_error) * DynamicSteeringModel().turn_gain,
        delta_max=STEERING_LIMIT,
        rate_max=setup.steering_rate_limit,
        turn_gain_adaptation=setup.turn_gain_memory,
    )


def _true_kite(setup: RealisticSetup) -> KiteParameters:
    """The kinematic kite of the kinematic plants: the V3's glide ratio at the initial tether length."""
    return KiteParameters(glide_ratio=model_glide_ratio(setup.tether_length), tether_length=setup.tether_length)


def _model_kite(setup: RealisticSetup) -> KiteParameters:
    """The controller's and filter's kite: the glide ratio with the set-up's error."""
    E = (1.0 + setup.glide_ratio_error) * model_glide_ratio(setup.tether_length)
    return KiteParameters(glide_ratio=E, tether_length=setup.tether_length)


def _paths(setup: RealisticSetup, kite: KiteParameters) -> tuple[Path, Path]:
    """The reel-out figure of eight and the reel-in one, flown with the set-up's loops.

    For the heading-rate variants checked at the design wind and the controller's bound; the dynamic
    steering controller checks them itself with its steering authority (``check_path``).
    """
    size = setup.path_size
    a = size if setup.loops is Loops.UP else -size  # a < 0: the same curve flown the other way
    kw: dict[str, Any] = {"kite": kite, "wind": (DESIGN_WIND, 0.0), "u_gamma_max": U_GAMMA_MAX}
    if setup.controller is ControllerVariant.DYNAMIC_STEERING:
        kw = {"kite": kite, "wind": (DESIGN_WIND, 0.0), "check_admissibility": False}
    out_path = lemniscate(h=setup.path_elevation, a=a, **kw)
    if setup.reel_in_elevation == setup.path_elevation:
        return out_path, out_path
    return out_path, lemniscate(h=setup.reel_in_elevation, a=a, **kw)


#: Fallback paths of the dynamic steering controller's supervisor: the lemniscate widened by these
#: factors of ``a`` (a wider figure of eight turns slower: it needs less steering).
FALLBACK_WIDTHS = (1.25, 1.5)
#: How long [s] the nominal path must pass the supervisor's check before it is flown again.
FALLBACK_RESTORE_AFTER = 10.0


def fallback_paths(path: Path) -> tuple[Path, ...]:
    """The supervisor's fallbacks of a lemniscate ``path``: the same one widened (:data:`FALLBACK_WIDTHS`).

    Built in the path's wind for its kite, unchecked: the supervisor checks each with the
    controller's model in the wind flown.
    """
    a = path.parameters["a"]
    return tuple(
        Path(path.family, {**path.parameters, "a": f * a}, kite=path.kite, wind=path.wind, check_admissibility=False)
        for f in FALLBACK_WIDTHS
    )


def _supervised(nominal: Path, kite: KiteParameters, cfg: MPFCConfig, solver: SolverOptions) -> WindFrameController:
    """The dynamic steering MPFC inside its path supervisor (ground frame): built on the first of the
    nominal path and its fallbacks its model can fly in the path's wind (the nominal one, unless
    the turn authority it is told is too small), re-checked in the estimated wind at every step, at
    the initial tether length without reeling (the winch answers a lull by reeling in)."""
    check = ModelPathCheck(cfg.model, kite, cfg, tether_length=kite.tether_length, reel_rate=0.0)
    fallbacks = functools.cache(fallback_paths)  # the same fallback objects for the start and the wrapper
    first = None
    for candidate in (nominal, *fallbacks(nominal)):
        try:
            check(candidate, candidate.wind, 0.0, kite.tether_length)
        except PathAssumptionError as exc:
            why = exc
            continue
        first = candidate
        break
    if first is None:
        raise why
    mpfc = MPFController(first, kite, cfg, solver=solver)
    options = WindFrameOptions(frame=PathFrame.GROUND, restore_after=FALLBACK_RESTORE_AFTER)
    return WindFrameController(mpfc, options, fallback_paths=fallbacks, check=check, path=nominal)


#: Pumping cycle [s]: reel-out, transition, reel-in, transition.
PUMPING_TIMES = (40.0, 5.0, 20.0, 5.0)
#: Reel-in speed [m/s] as a multiple of the reel-out speed (the tether returns to L0 every cycle).
REEL_IN_RATIO = -2.0


def _phases(setup: RealisticSetup, out_path: Path, in_path: Path) -> tuple[Phase, ...]:
    z = setup.reel_out_speed
    if setup.schedule is Schedule.FIGURE_EIGHT:
        return (Phase("reel-out", out_path, setup.duration, z),)
    t_out, t_up, t_in, t_down = PUMPING_TIMES
    return (
        Phase("reel-out", out_path, t_out, z),
        Phase("transition-in", in_path, t_up, 0.0),
        Phase("reel-in", in_path, t_in, REEL_IN_RATIO * z),
        Phase("transition-out", out_path, t_down, 0.0),
    )


def phases_of(setup: RealisticSetup) -> tuple[Phase, ...]:
    """The path and reel schedule of ``setup`` (paths checked at the design wind and the controller's bound)."""
    return _phases(setup, *_paths(setup, _model_kite(setup)))


def _wind_field(setup: RealisticSetup) -> WindField:
    mean = PowerLawProfile(
        speed_ref=setup.wind_speed,
        height_ref=REFERENCE_HEIGHT,
        alpha=SHEAR_EXPONENT,
        direction=setup.wind_direction,
    )
    if setup.turbulence_intensity == 0.0:
        return mean
    top = 1.2 * setup.tether_length + 20.0  # the box reaches above the highest point of the kite
    return MannTurbulence(
        mean=mean,
        intensity=setup.turbulence_intensity,
        seed=setup.seeds[0],
        duration=setup.duration + 10.0,
        vertical_points=max(32, math.ceil(top / 6.0) + 1),
    )


def _steering_actuator(setup: RealisticSetup) -> SteeringActuatorParameters:
    # the V3's identified lag-free actuator with its range and the set-up's rate limit
    return SteeringActuatorParameters(
        dead_time=setup.dead_time, limit=STEERING_LIMIT, rate_limit=setup.steering_rate_limit
    )


def _plant(setup: RealisticSetup, kite: KiteParameters) -> tuple[KitePlant, Actuator]:
    if setup.plant is PlantKind.KINEMATIC:
        delay = DelayActuator.of_duration(setup.dead_time, SIM_DT) if setup.dead_time > 0 else IdealActuator()
        return Plant(kite, substeps=4), ActuatorChain((SaturationActuator(U_GAMMA_MAX), delay))
    act = _steering_actuator(setup)
    steered = setup.controller is ControllerVariant.DYNAMIC_STEERING  # the set steering is the command
    told = 1.0 + setup.turn_gain_error  # the steering map's turn gain, as the flight computer is told
    if setup.plant is PlantKind.STEERED_KINEMATIC:
        params = SteeringKiteParameters(glide_ratio=kite.glide_ratio, actuator=act)
        law = TurnLaw(told * V3_TURN_LAW.gain, V3_TURN_LAW.offset, V3_TURN_LAW.gravity, V3_TURN_LAW.dead_time)
        smap = None if steered else SteeringMap(law, STEERING_LIMIT)
        return SteeringKitePlant(params, steering_map=smap), IdealActuator()
    pm = PointMassParameters(actuator=act, depower_reel_rate=DEPOWER_REEL_RATE)
    # the point mass yaws its wing by the law without gravity (gravity acts through the forces)
    yaw = TurnLaw(told * V3_TURN_LAW.gain, V3_TURN_LAW.offset, 0.0, 0.0)
    smap = None if steered else SteeringMap(yaw, STEERING_LIMIT)
    return PointMassKitePlant(pm, steering_map=smap), IdealActuator()


def estimator_config(setup: RealisticSetup, kite: KiteParameters) -> KalmanEstimatorConfig:
    """The filter of ``setup``: the initial wind guess off by ``wind_guess_error``, the noise as measured."""
    return KalmanEstimatorConfig(
        dt=CONTROLLER_DT,
        glide_ratio=kite.glide_ratio,
        initial_wind_speed=(1.0 + setup.wind_guess_error) * setup.wind_speed,
        initial_wind_direction=0.0,
        sigma_q=max(setup.noise_sigma, 1e-3),
        process_q=(0.005, 0.005, 0.05),
        process_wind=0.3,
        dead_time=setup.compensated_delay,
        tether_length=setup.tether_length,
    )


def dynamic_estimator_config(setup: RealisticSetup, kite: KiteParameters, config: MPFCConfig) -> DynamicEstimatorConfig:
    """The dynamic filter of ``setup``: the controller's model, the initial wind guess off by ``wind_guess_error``."""
    model = config.model
    if not isinstance(model, DynamicSteeringModel):
        raise ConfigurationError(f"the dynamic filter needs a DynamicSteeringModel, got {model!r}")
    return DynamicEstimatorConfig(
        model=model,
        glide_ratio=kite.glide_ratio,
        dt=config.dt,
        dead_time=config.dead_time,
        tether_length=setup.tether_length,
        initial_wind_speed=(1.0 + setup.wind_guess_error) * setup.wind_speed,
        sigma_q=(max(setup.noise_sigma, 1e-3),) * 3,
        sigma_kite_speed=max(setup.speed_noise_sigma, 0.05),
        process_wind=1.0,
    )


def _winch(setup: RealisticSetup) -> Winch:
    """The dynamic steering set-up reels out slower in weak wind and reels in, powered, in weaker wind
    (:class:`WindAdaptiveWinch`); the others
    keep the schedule."""
    if setup.controller is ControllerVariant.DYNAMIC_STEERING:
        return WindAdaptiveWinch(
            low=setup.winch_low_wind,
            full=setup.winch_full_wind,
            reel_in=setup.winch_reel_in,
            min_tether_length=setup.winch_min_tether_length,
        )
    return ScheduledWinch()


@dataclass(frozen=True)
class RealisticLoop:
    """The pieces of one realistic run (:func:`build_loop`); ``config`` is the MPFC's problem."""

    setup: RealisticSetup
    controller: MPFController | WindFrameController
    config: MPFCConfig
    plant: KitePlant
    wind: WindField
    sensor: SensorChain
    estimator: Estimator
    actuator: Actuator
    phases: tuple[Phase, ...]
    q0: tuple[float, float, float]
    tau0: float
    sim_dt: float
    winch: Winch = field(default_factory=ScheduledWinch)


def build_loop(
    setup: RealisticSetup, *, config: MPFCConfig | None = None, solver: SolverOptions | None = None
) -> RealisticLoop:
    """Build the controller, plant, wind field, sensor chain, estimator, actuator, phases and initial state."""
    if not isinstance(setup, RealisticSetup):
        raise ConfigurationError(f"setup must be a RealisticSetup, got {type(setup).__name__}")
    kite = _model_kite(setup)
    cfg = config if config is not None else controller_config(setup)
    out_path, in_path = _paths(setup, kite)
    options = solver if solver is not None else SQPOptions()
    controller: MPFController | WindFrameController
    start_phi = 0.0
    if setup.controller is ControllerVariant.DYNAMIC_STEERING:
        controller = _supervised(out_path, kite, cfg, options)
    elif setup.controller is ControllerVariant.WIND_FRAME:
        controller = WindFrameController(MPFController(out_path, kite, cfg, solver=options), WindFrameOptions())
        start_phi = setup.wind_direction  # the kite starts on the path turned with the wind
    else:
        controller = MPFController(out_path, kite, cfg, solver=options)
    plant, actuator = _plant(setup, _true_kite(setup))
    wind = _wind_field(setup)
    sensor = SensorChain(
        (Noise(sigma_q=setup.noise_sigma, seed=setup.seeds[1]),),
        source=TrueOutputs(anemometer=GroundAnemometer(wind, ANEMOMETER_HEIGHT), kite=kite, airspeed=False),
    )
    estimator: Estimator
    if setup.controller is ControllerVariant.DYNAMIC_STEERING:
        estimator = DynamicKalmanEstimator(dynamic_estimator_config(setup, kite, cfg))
        sensor = SensorChain(
            (Noise(sigma_q=setup.noise_sigma, sigma_kite_speed=setup.speed_noise_sigma, seed=setup.seeds[1]),),
            source=TrueOutputs(
                anemometer=GroundAnemometer(wind, ANEMOMETER_HEIGHT), kite=kite, airspeed=False, kite_speed=True
            ),
        )
    else:
        estimator = KalmanEstimator(estimator_config(setup, kite))
    tau0 = math.pi / 2  # the crossing of the figure of eight
    ref = out_path.reference(tau0)
    q0 = (float(ref[0]) + START_OFFSET, float(ref[1]) + start_phi, float(ref[2]))
    return RealisticLoop(
        setup=setup,
        controller=controller,
        config=cfg,
        plant=plant,
        wind=wind,
        sensor=sensor,
        estimator=estimator,
        actuator=actuator,
        phases=_phases(setup, out_path, in_path),
        q0=q0,
        tau0=tau0,
        sim_dt=SIM_DT,
        winch=_winch(setup),
    )


def run_setup(
    setup: RealisticSetup,
    *,
    config: MPFCConfig | None = None,
    solver: SolverOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
    name: str = "realistic",
) -> SimulationResult:
    """Fly ``setup`` (:func:`build_loop`, :func:`~kitempfc.sim.simulate.simulate`); ``meta['setup']`` is the set-up."""
    return fly(build_loop(setup, config=config, solver=solver), progress=progress, name=name)


def fly(
    loop: RealisticLoop, *, progress: Callable[[int, int], None] | None = None, name: str = "realistic"
) -> SimulationResult:
    """Fly the built ``loop`` (:func:`~kitempfc.sim.simulate.simulate`); its controller keeps its state
    afterwards (e.g. the online turn-gain estimate); ``meta['setup']`` is the set-up."""
    setup = loop.setup
    return simulate(
        loop.controller,
        np.asarray(loop.q0),
        loop.phases,
        wind=loop.wind,
        plant=loop.plant,
        tether_length=setup.tether_length,
        duration=setup.duration,
        name=name,
        meta={"setup": setup, "seed": setup.seed, "config": repr(loop.config)},
        progress=progress,
        sensor=loop.sensor,
        estimator=loop.estimator,
        actuator=loop.actuator,
        dt=loop.sim_dt,
        tau0=loop.tau0,
        winch=loop.winch,
    )


def in_wind_frame(result: SimulationResult, direction: float) -> SimulationResult:
    """``result`` seen in the frame of the wind direction ``direction`` [rad]: azimuth ``phi - psi_w`` and the
    path error recomputed against the phases' paths (for runs whose controller flies the path in that frame)."""
    psi = v.finite("wind direction", direction, unit="rad")
    q = result.q.copy()
    q[:, 1] -= psi
    ref = np.empty_like(q)
    for i, ph in enumerate(result.phases):
        rows = result.phase == i
        if np.any(rows):
            ref[rows] = ph.path.sample(result.tau[rows]).q
    e = q - ref
    e[:, 2] = wrap_angle(e[:, 2])
    return dataclasses.replace(result, q=q, e=e)


def evaluated(result: SimulationResult) -> SimulationResult:
    """The result in the frame its path was flown in: the wind frame of a ``WIND_FRAME`` set-up, else as is."""
    setup = result.meta.get("setup")
    if isinstance(setup, RealisticSetup) and setup.controller is ControllerVariant.WIND_FRAME:
        return in_wind_frame(result, setup.wind_direction)
    return result
