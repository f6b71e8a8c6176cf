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
import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _validate as v
from ..control.mpfc import MPFController
from ..control.wind_frame import PathFrame, WindFrameController, WindFrameOptions
from ..errors import ConfigurationError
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
from ..system.v3 import V3_CD_POWERED, V3_CL_POWERED, tether_drag_share
from ..system.wind import WindField
from ..system.windfield import MannTurbulence, PowerLawProfile
from .components import ActuatorChain, DelayActuator, IdealActuator, SaturationActuator
from .dynamic_estimator import DynamicEstimatorConfig, DynamicKalmanEstimator
from .estimators import KalmanEstimator, KalmanEstimatorConfig
from .interfaces import Actuator, Estimator, Winch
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
    "in_wind_frame",
    "phases_of",
    "run_setup",
    "u_gamma_bound",
]

#: The figure of eight the V3 flies (``docs/flight-data.md``, *The real path*: h = 0.58-0.69 rad,
#: a = 0.077-0.094 rad, b/a = 3.3-4.4): ``lemniscate(h=0.60, a=0.08)`` (b = 4a = 0.32 rad).
PATH_H = 0.60
PATH_A = 0.08
#: Multiple c of the virtual-point bound u_tau <= c s / max|m|_S (excludes aliased optima, docs/ocp.md).
TAU_SPEED_BOUND = 4.0
#: Mean elevation [rad] of the reel-in lemniscate of the pumping cycle.
REEL_IN_H = 0.80
#: Controller sampling time [s] and horizon: 2 s of prediction, longer than the 1 s dead time.
CONTROLLER_DT = 0.2
CONTROLLER_HORIZON = 10
#: Simulator step [s] (plant, actuator and turbulence sampled at 10 Hz).
SIM_DT = 0.1
#: Steering range ``delta_max`` [-] of the set steering (the V3's traction range, ``docs/flight-data.md``).
STEERING_LIMIT = 0.35
#: Wind speed [m/s] the controller's bound and the path's admissibility check are designed for.
DESIGN_WIND = 10.0
#: Reference height [m] of the wind speed: about the kite's mean height on the path at L = 300 m.
REFERENCE_HEIGHT = 170.0
#: Shear exponent of the power-law mean profile (identified on the V3 data, ``docs/flight-data.md``).
SHEAR_EXPONENT = 0.229
#: Height [m] of the ground anemometer (the V3 mast).
ANEMOMETER_HEIGHT = 6.0
#: Offset [rad] of the initial elevation above the path's crossing point.
START_OFFSET = 0.05
#: Estimated wind speeds [m/s] between which the dynamic steering set-up's winch goes from standing
#: still to the scheduled reel-out speed (:class:`~kitempfc.sim.winch.WindAdaptiveWinch`).
WINCH_LOW, WINCH_FULL = 7.5, 10.0


class PlantKind(enum.Enum):
    """The simulated kite."""

    #: the paper's kinematic kite (heading rate in; a dead time as a delay of the heading rate)
    KINEMATIC = "kinematic kite, heading rate input"
    #: the kinematic kite flown through the V3 turn-rate law and the steering actuator
    STEERED_KINEMATIC = "kinematic kite, turn-rate law and steering actuator"
    #: the dynamic point-mass V3 on a reeling tether, steering actuator, depowered reel-in
    POINT_MASS = "point-mass V3 kite on a reeling tether"


class ControllerVariant(enum.Enum):
    """Which MPFC flies the kite."""

    #: the u_gamma MPFC with dead-time compensation; the plant's steering map turns u_gamma into steering
    HEADING_RATE = "u_gamma MPFC with dead-time compensation, through the steering map"
    #: the same MPFC flying the path in the frame of the estimated wind direction (WindFrameController)
    WIND_FRAME = "u_gamma MPFC in the frame of the estimated wind direction"
    #: the actuator-aware MPFC: the set steering commanded through the dead time, the rate and range
    #: of the actuator, predicted with the dynamic steering model (air-relative turn law, gravity,
    #: inertia) from the dynamic Kalman filter's state, kite speed, steering and wind
    DYNAMIC_STEERING = "set-steering MPFC with the dynamic steering model and its Kalman filter"


class Loops(enum.Enum):
    """Which way the figure of eight is flown."""

    #: climbing at the sides of the figure of eight, descending through its centre (the library's
    #: ``lemniscate(h, a)`` with ``a > 0``)
    UP = "up-loops: climbing turns at the sides"
    #: descending at the sides, climbing through the centre, as the V3 flies (its traction samples at
    #: the sides descend, ``docs/robustness.md``): ``lemniscate(h, -a)``
    DOWN = "down-loops: descending turns at the sides"


class Schedule(enum.Enum):
    """The reel and path schedule."""

    #: reel-out on the figure of eight for the whole run
    FIGURE_EIGHT = "reel-out on the figure of eight"
    #: pumping cycles: reel-out, transition, depowered reel-in, transition
    PUMPING = "pumping cycles"


def _enum(name: str, value: object, kind: type[enum.Enum]) -> None:
    if not isinstance(value, kind):
        allowed = ", ".join(f"{kind.__name__}.{m.name}" for m in kind)
        raise ConfigurationError(f"{name} must be one of {allowed}, got {value!r}")


@dataclass(frozen=True)
class RealisticSetup:
    r"""One run of the realistic closed loop (frozen, validated, hashable).

    Parameters
    ----------
    plant : PlantKind
        The simulated kite. Default the point-mass V3.
    controller : ControllerVariant
        Default ``DYNAMIC_STEERING``: the actuator-aware MPFC commanding the set steering.
    schedule : Schedule
        Default reel-out on the figure of eight.
    dead_time : float
        Steering dead time :math:`d` [s], ``0 <= d <= 2`` (the controller compensates it rounded to
        its sampling time :data:`CONTROLLER_DT`). Default 1.0 s (identified on the V3 data).
    turbulence_intensity : float
        :math:`TI = \sigma_u / U_\mathrm{ref}` [-] of the Mann turbulence, ``0 <= TI <= 0.5``. Default 0.1.
    noise_sigma : float
        Standard deviation of the measurement noise on :math:`(\vartheta, \varphi, \gamma)` [rad],
        ``0 <= sigma <= 0.1``. Default 0.005.
    wind_speed : float
        True mean wind speed :math:`U_\mathrm{ref}` [m/s] at :data:`REFERENCE_HEIGHT`, ``3 <= U <= 25``. Default 10.
    wind_direction : float
        Direction the mean wind blows towards, from the ground frame's x axis [rad], ``|psi_w| <= 1.2``
        (a path flown in the ground frame then sits off the wind). Default 0.
    wind_guess_error : float
        The filter's initial wind speed is ``(1 + error) U`` [-], ``-0.9 <= error <= 2``. Default 0.3.
    tether_length : float
        Initial tether length :math:`L_0` [m], ``50 <= L0 <= 1000``. Default 300.
    reel_out_speed : float
        Reel-out speed [m/s], ``0 <= z < U / 2``. Default 1.0 (the V3's traction mean is about 1 m/s).
    reel_in_elevation : float
        Mean elevation ``h`` [rad] of the lemniscate flown in the reel-in and the transition before it
        (pumping schedule), ``0.4 <= h <= 1.0``. Default 0.80: the depowered kite reels in higher
        (``docs/robustness.md``).
    duration : float
        Simulated time [s], ``> 0``. Default 120.
    seed : int
        Seed of every random element (>= 0).
    steering_rate_limit : float
        Rate limit [1/s] of the steering actuator (> 0; ``inf``: none). Default 0.26 /s (identified
        on the V3 data, ``docs/plants.md``).
    loops : Loops
        Which way the figure of eight is flown. Default ``Loops.DOWN``, as the V3 flies.
    path_elevation : float
        Mean elevation ``h`` [rad] of the reel-out lemniscate, ``0.3 <= h <= 1.0``. Default 0.60.
    dead_time_error, turn_gain_error, glide_ratio_error : float
        Relative errors [-] of what the controller (and its filter) is told: the dead time
        ``(1 + error) d``, the turn gain ``(1 + error) c_1`` (of the dynamic steering model, or of the
        steering map that turns u_gamma into steering) and the glide ratio ``(1 + error) E``; each in
        ``[-0.5, 0.5]``. Default 0: the controller's model as identified.
    speed_noise_sigma : float
        Standard deviation [m/s] of the noise on the measured kite speed (the GPS the dynamic steering
        controller's filter reads), ``0 <= sigma <= 5``. Default 0.5.
    path_size : float
        Size ``a`` [rad] of the lemniscates (``b = 4 a`` wide), ``0.03 <= a <= 0.2``. Default 0.10: with
        the V3's actuator the down-loops of ``a = 0.08`` need the whole steering range at the sides
        (``docs/robustness.md``).

    :data:`HEADING_RATE_SETUP` is the set-up of the u_gamma MPFC (``HEADING_RATE``, no rate limit,
    up-loops, ``a = 0.08``), the realistic default before the actuator-aware controller.
    """

    plant: PlantKind = PlantKind.POINT_MASS
    controller: ControllerVariant = ControllerVariant.DYNAMIC_STEERING
    schedule: Schedule = Schedule.FIGURE_EIGHT
    dead_time: float = 1.0
    turbulence_intensity: float = 0.10
    noise_sigma: float = 0.005
    wind_speed: float = 10.0
    wind_direction: float = 0.0
    wind_guess_error: float = 0.3
    tether_length: float = 300.0
    reel_out_speed: float = 1.0
    reel_in_elevation: float = REEL_IN_H
    duration: float = 120.0
    seed: int = 0
    steering_rate_limit: float = 0.26
    loops: Loops = Loops.DOWN
    path_elevation: float = 0.60
    path_size: float = 0.10
    speed_noise_sigma: float = 0.5
    dead_time_error: float = 0.0
    turn_gain_error: float = 0.0
    glide_ratio_error: float = 0.0

    def __post_init__(self) -> None:
        put = object.__setattr__
        _enum("plant", self.plant, PlantKind)
        _enum("controller", self.controller, ControllerVariant)
        _enum("schedule", self.schedule, Schedule)
        _enum("loops", self.loops, Loops)

        def bounded(name: str, value: Any, low: float, high: float, unit: str) -> float:
            x = v.finite(name, value, unit=unit)
            if not low <= x <= high:
                raise ConfigurationError(f"{name} must be in [{low:g}, {high:g}] {unit}, got {value!r}".rstrip())
            return x

        put(self, "dead_time", bounded("dead_time", self.dead_time, 0.0, CONTROLLER_HORIZON * CONTROLLER_DT, "s"))
        put(self, "turbulence_intensity", bounded("turbulence_intensity", self.turbulence_intensity, 0.0, 0.5, ""))
        put(self, "noise_sigma", bounded("noise_sigma", self.noise_sigma, 0.0, 0.1, "rad"))
        put(self, "wind_speed", bounded("wind_speed", self.wind_speed, 3.0, 25.0, "m/s"))
        put(self, "wind_direction", bounded("wind_direction", self.wind_direction, -1.2, 1.2, "rad"))
        put(self, "wind_guess_error", bounded("wind_guess_error", self.wind_guess_error, -0.9, 2.0, ""))
        put(self, "tether_length", bounded("tether_length", self.tether_length, 50.0, 1000.0, "m"))
        z = v.nonnegative("reel_out_speed", self.reel_out_speed, unit="m/s")
        if not z < self.wind_speed / 2:
            raise ConfigurationError(
                f"reel_out_speed must be < wind_speed / 2 = {self.wind_speed / 2:g} m/s (the kite must pull), got {z!r}"
            )
        put(self, "reel_out_speed", z)
        put(self, "reel_in_elevation", bounded("reel_in_elevation", self.reel_in_elevation, 0.4, 1.0, "rad"))
        put(self, "path_elevation", bounded("path_elevation", self.path_elevation, 0.3, 1.0, "rad"))
        put(self, "path_size", bounded("path_size", self.path_size, 0.03, 0.2, "rad"))
        put(self, "speed_noise_sigma", bounded("speed_noise_sigma", self.speed_noise_sigma, 0.0, 5.0, "m/s"))
        for name in ("dead_time_error", "turn_gain_error", "glide_ratio_error"):
            put(self, name, bounded(name, getattr(self, name), -0.5, 0.5, ""))
        put(self, "duration", v.positive("duration", self.duration, unit="s"))
        put(self, "seed", v.seed("seed", self.seed))
        try:
            rate = float(self.steering_rate_limit)
        except (TypeError, ValueError):
            rate = math.nan
        if not rate > 0:
            raise ConfigurationError(
                f"steering_rate_limit must be a number > 0 [1/s] (inf: none), got {self.steering_rate_limit!r}"
            )
        put(self, "steering_rate_limit", rate)
        if self.controller is ControllerVariant.DYNAMIC_STEERING and self.plant is PlantKind.KINEMATIC:
            raise ConfigurationError(
                "controller DYNAMIC_STEERING commands the set steering: it needs a plant with a steering actuator "
                "(PlantKind.POINT_MASS or STEERED_KINEMATIC), not PlantKind.KINEMATIC"
            )

    def replace(self, **changes: Any) -> RealisticSetup:
        """A copy with some fields changed (validated again)."""
        return v.replace_fields(self, changes)

    @property
    def seeds(self) -> tuple[int, int]:
        """``(turbulence, noise)`` seeds drawn from :attr:`seed` by :class:`numpy.random.SeedSequence`."""
        children = np.random.SeedSequence(self.seed).spawn(2)
        turb, noise = (int(c.generate_state(1, dtype=np.uint32)[0]) for c in children)
        return turb, noise

    @property
    def compensated_delay(self) -> float:
        """The dead time [s] compensated by controller and filter: the dead time they are told,
        ``(1 + dead_time_error) dead_time``, to the nearest sample, ties up."""
        told = (1.0 + self.dead_time_error) * self.dead_time
        return round(math.floor(told / CONTROLLER_DT + 0.5 + 1e-9) * CONTROLLER_DT, 12)


# ------------------------------------------------------------------------------------------------ pieces


def model_glide_ratio(tether_length: float) -> float:
    """Glide ratio [-] of the controller's kinematic model: the V3's powered ``C_L / C_D`` with the tether's drag."""
    return V3_CL_POWERED / (V3_CD_POWERED + tether_drag_share(tether_length))


def u_gamma_bound(
    wind_speed: float = DESIGN_WIND,
    *,
    path_h: float = PATH_H,
    path_a: float = PATH_A,
    tether_length: float = 300.0,
    reel_rate: float = 1.0,
    law: TurnLaw = V3_TURN_LAW,
    limit: float = STEERING_LIMIT,
) -> float:
    r"""The heading rate [rad/s] the steering range gives at the path's highest point, rounded down to 0.1 rad/s.

    :math:`u_\gamma^{max} = c_1 v_a \delta_\max` with the quasi-steady airspeed
    :math:`v_a = (U\cos\vartheta_\max - z)\sqrt{1 + E^2}` at the top of the figure of eight
    (:math:`\vartheta_\max = h + a`, :math:`\varphi = 0`), where the radial wind, and with it the airspeed,
    is smallest on the path (the offset :math:`c_0 v_a` helps one way and hinders the other: left out).
    """
    E = model_glide_ratio(tether_length)
    W = wind_speed * math.cos(path_h + path_a) - reel_rate
    if not W > 0:
        raise ConfigurationError(f"no traction at the top of the path: radial wind {W:.3g} m/s; needs > 0")
    va = W * math.hypot(1.0, E)
    return math.floor(10 * law.gain * va * limit) / 10


#: The steering bound the controller assumes [rad/s] (:func:`u_gamma_bound` at the design wind).
U_GAMMA_MAX = u_gamma_bound()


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
            input_delay=setup.compensated_delay,
            tau_speed_bound=TAU_SPEED_BOUND,
            terminal_decrease=False,
            terminal_progress=False,
            model=dynamic_model(setup),
        )
    return MPFCConfig(
        horizon=CONTROLLER_HORIZON,
        dt=CONTROLLER_DT,
        u_gamma_max=U_GAMMA_MAX,
        input_delay=setup.compensated_delay,
        tau_speed_bound=TAU_SPEED_BOUND,
    )


#: The set-up of the u_gamma MPFC through the steering map: the realistic default before the
#: actuator-aware controller (no actuator rate limit, up-loops of ``a = 0.08``).
HEADING_RATE_SETUP = RealisticSetup(
    controller=ControllerVariant.HEADING_RATE, steering_rate_limit=math.inf, loops=Loops.UP, path_size=PATH_A
)


def dynamic_model(setup: RealisticSetup) -> DynamicSteeringModel:
    """The dynamic steering model of the V3 point mass (its defaults: a soft speed floor, a cost on the
    rate of the set steering) with the set-up's actuator range and rate and its turn-gain error."""
    return DynamicSteeringModel(
        turn_gain=(1.0 + setup.turn_gain_error) * DynamicSteeringModel().turn_gain,
        delta_max=STEERING_LIMIT,
        rate_max=setup.steering_rate_limit,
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
    kw: dict[str, Any] = {"kite": kite, "wind": (DESIGN_WIND, 0.0), "max_turn_rate": U_GAMMA_MAX}
    if setup.controller is ControllerVariant.DYNAMIC_STEERING:
        kw = {"kite": kite, "wind": (DESIGN_WIND, 0.0), "check_admissibility": False}
    out_path = lemniscate(h=setup.path_elevation, a=a, **kw)
    if setup.reel_in_elevation == setup.path_elevation:
        return out_path, out_path
    return out_path, lemniscate(h=setup.reel_in_elevation, a=a, **kw)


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
        law = TurnLaw(told * V3_TURN_LAW.gain, V3_TURN_LAW.offset, V3_TURN_LAW.gravity, V3_TURN_LAW.delay_s)
        smap = None if steered else SteeringMap(law, STEERING_LIMIT)
        return SteeringKitePlant(params, steering_map=smap), IdealActuator()
    pm = PointMassParameters(actuator=act)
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
        input_delay=setup.compensated_delay,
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
        dead_time=config.input_delay,
        tether_length=setup.tether_length,
        initial_wind_speed=(1.0 + setup.wind_guess_error) * setup.wind_speed,
        sigma_q=(max(setup.noise_sigma, 1e-3),) * 3,
        sigma_kite_speed=max(setup.speed_noise_sigma, 0.05),
        process_wind=1.0,
    )


def _winch(setup: RealisticSetup) -> Winch:
    """The dynamic steering set-up reels out slower in weak wind (:class:`WindAdaptiveWinch`); the others
    keep the schedule."""
    if setup.controller is ControllerVariant.DYNAMIC_STEERING:
        return WindAdaptiveWinch(low=WINCH_LOW, full=WINCH_FULL)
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
    mpfc = MPFController(out_path, kite, cfg, solver=solver if solver is not None else SQPOptions())
    controller: MPFController | WindFrameController = mpfc
    start_phi = 0.0
    if setup.controller is ControllerVariant.WIND_FRAME:
        controller = WindFrameController(mpfc, WindFrameOptions(frame=PathFrame.WIND))
        start_phi = setup.wind_direction  # the kite starts on the path turned with the wind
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
    loop = build_loop(setup, config=config, solver=solver)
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
