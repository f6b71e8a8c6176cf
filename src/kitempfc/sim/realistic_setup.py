r"""The realistic set-up: :class:`RealisticSetup`, its kinds and the V3 numbers the loop is built with.

A frozen, validated, hashable description of one realistic run (:mod:`kitempfc.sim.realistic` builds
and flies it): which plant and controller, the schedule, the dead time, the wind, the noise, the
actuator, the path and the model errors told to the controller. The choices and the measured results:
``docs/robustness.md``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.steering import V3_TURN_LAW, TurnLaw
from ..system.v3 import V3_CD_POWERED, V3_CL_POWERED, tether_drag_share

__all__ = [
    "ANEMOMETER_HEIGHT",
    "CONTROLLER_DT",
    "CONTROLLER_HORIZON",
    "DEPOWER_REEL_RATE",
    "DESIGN_WIND",
    "HEADING_RATE_SETUP",
    "PATH_A",
    "PATH_H",
    "REEL_IN_H",
    "REFERENCE_HEIGHT",
    "SHEAR_EXPONENT",
    "SIM_DT",
    "START_OFFSET",
    "STEERING_LIMIT",
    "TAU_SPEED_BOUND",
    "U_GAMMA_MAX",
    "WINCH_FULL",
    "WINCH_LOW",
    "WINCH_MIN_TETHER",
    "WINCH_REEL_IN",
    "ControllerVariant",
    "Loops",
    "PlantKind",
    "RealisticSetup",
    "Schedule",
    "model_glide_ratio",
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
#: Largest reel-in speed [m/s] of that winch in weak wind (reached at an estimated 5 m/s), and the
#: tether length [m] it does not reel in below: the kite stays powered and in the air.
WINCH_REEL_IN, WINCH_MIN_TETHER = 1.0, 150.0
#: Reel-in speed [m/s] beyond which the point-mass V3 is depowered: the pumping cycle's reel-in
#: (2 m/s) is, the weak-wind reel-in of the winch is not.
DEPOWER_REEL_RATE = 1.5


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
    winch_low_wind, winch_full_wind : float
        Estimated wind speeds [m/s] between which the dynamic steering set-up's winch goes from
        standing still to the scheduled reel-out speed (:class:`~kitempfc.sim.winch.WindAdaptiveWinch`),
        ``0 <= low < full <= 25``. Defaults 7.5 and 10.
    winch_reel_in : float
        Largest reel-in speed [m/s] of that winch below ``winch_low_wind`` (the kite stays powered up
        to :data:`DEPOWER_REEL_RATE`), ``0 <= speed <= 1.5``. Default 1.
    winch_min_tether_length : float
        Tether length [m] that winch does not reel in below, ``50 <= L <= 1000``. Default 150.
    turn_gain_memory : float
        Memory [s] of the dynamic steering controller's online estimate of its turn gain
        (:attr:`~kitempfc.ocp.DynamicSteeringModel.turn_gain_adaptation`), ``0 <= memory <= 1000``;
        0: the told gain is kept. Default 60 s.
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
    turn_gain_memory: float = 60.0
    winch_low_wind: float = WINCH_LOW
    winch_full_wind: float = WINCH_FULL
    winch_reel_in: float = WINCH_REEL_IN
    winch_min_tether_length: float = WINCH_MIN_TETHER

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
        put(self, "turn_gain_memory", bounded("turn_gain_memory", self.turn_gain_memory, 0.0, 1000.0, "s"))
        low = bounded("winch_low_wind", self.winch_low_wind, 0.0, 25.0, "m/s")
        full = bounded("winch_full_wind", self.winch_full_wind, 0.0, 25.0, "m/s")
        if not low < full:
            raise ConfigurationError(
                f"winch_full_wind must be > winch_low_wind = {low:g} m/s, got {self.winch_full_wind!r}"
            )
        put(self, "winch_low_wind", low)
        put(self, "winch_full_wind", full)
        put(self, "winch_reel_in", bounded("winch_reel_in", self.winch_reel_in, 0.0, DEPOWER_REEL_RATE, "m/s"))
        put(
            self,
            "winch_min_tether_length",
            bounded("winch_min_tether_length", self.winch_min_tether_length, 50.0, 1000.0, "m"),
        )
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
        return round(v.samples("told dead_time", told, CONTROLLER_DT, exact=False) * CONTROLLER_DT, 12)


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


#: The set-up of the u_gamma MPFC through the steering map: the realistic default before the
#: actuator-aware controller (no actuator rate limit, up-loops of ``a = 0.08``).
HEADING_RATE_SETUP = RealisticSetup(
    controller=ControllerVariant.HEADING_RATE, steering_rate_limit=math.inf, loops=Loops.UP, path_size=PATH_A
)
