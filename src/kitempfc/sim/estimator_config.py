"""Configuration and records of :class:`~kitempfc.sim.estimators.KalmanEstimator` (``docs/estimation.md``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.model import wind_components

#: Longest dead time of the filters' command buffers [samples].
MAX_DEAD_TIME_SAMPLES = 1000

__all__ = ["CHANNELS", "FilterUpdate", "KalmanEstimatorConfig", "model_airspeed"]

#: Channels of the filter's measurement vector, in this order: ``(theta, phi, gamma)`` [rad], airspeed [m/s].
CHANNELS = ("theta", "phi", "gamma", "airspeed")


@dataclass(frozen=True)
class KalmanEstimatorConfig:
    """Configuration of :class:`KalmanEstimator` (frozen, validated, hashable).

    Parameters
    ----------
    dt : float
        Sample time [s] > 0: the time between two measurements, the controller's ``dt``.
        Measurements at another spacing are refused. Default 0.1 s.
    glide_ratio : float
        The controller's glide ratio ``E`` [-] > 0: the estimated wind ``w`` is the speed that
        reproduces the kite's speed with this ``E`` (``docs/estimation.md``). Default 5.
    initial_wind_speed : float
        Initial guess of ``w`` [m/s] > 0. Default 10.
    initial_wind_direction : float
        Direction the wind blows towards, from the x axis [rad], used until a ground wind is
        measured. Default 0.
    sigma_q : float or (3,) floats
        Standard deviation of the measurement noise on ``(theta, phi, gamma)`` [rad] > 0.
        Default 0.005.
    sigma_airspeed : float
        Standard deviation of the airspeed measurement noise [m/s] > 0. Default 1.
    process_q : float or (3,) floats
        Process noise spectral density on ``(theta, phi, gamma)`` [rad/sqrt(s)] >= 0 (model
        error of the kinematics). Default (0.002, 0.002, 0.01).
    process_wind : float
        Random-walk density of ``w`` [m/s/sqrt(s)] >= 0. Default 0.1.
    process_bias : float
        Random-walk density of the turn-rate bias [rad/s/sqrt(s)] >= 0. Default 0.001.
    initial_sigma_q : float or (3,) floats
        Initial standard deviation [rad] > 0 of an entry of ``(theta, phi, gamma)`` that is not
        measured when the filter starts (a measured entry starts with ``sigma_q``). Default 0.05.
    initial_sigma_wind : float
        Initial standard deviation of ``w`` [m/s] > 0. Default 3.
    initial_sigma_bias : float
        Initial standard deviation of the turn-rate bias [rad/s] > 0. Default 0.05.
    estimate_turn_bias : bool
        Add the turn-rate bias ``b`` to the state (``gamma_dot = u_gamma + b``). Default off.
    dead_time : float
        Known dead time of the steering input [s], a whole multiple ``d dt`` of ``dt`` with
        ``0 <= d <= 1000``: the command that acts over a sample is the one given ``d`` samples
        earlier; before the first commands arrive, 0 (straight flight, as
        :class:`~kitempfc.sim.components.DelayActuator`). Default 0.
    direction_time_constant : float
        Time constant of the first-order low-pass of the measured ground wind direction [s]
        >= 0 (0: the latest measured direction). Default 5 s.
    q_margin : float
        Distance [rad] of the estimate from the boundary of Q, ``0 < q_margin < pi/4``.
        Default 0.01.
    tether_length : float
        Tether length [m] > 0 used until the first valid length is measured. Default 100.
    substeps : int
        RK4 sub-steps per sample of the process model, >= 1. Default 4.
    """

    dt: float = 0.1
    glide_ratio: float = 5.0
    initial_wind_speed: float = 10.0
    initial_wind_direction: float = 0.0
    sigma_q: float | tuple[float, float, float] = 0.005
    sigma_airspeed: float = 1.0
    process_q: float | tuple[float, float, float] = (0.002, 0.002, 0.01)
    process_wind: float = 0.1
    process_bias: float = 0.001
    initial_sigma_q: float | tuple[float, float, float] = 0.05
    initial_sigma_wind: float = 3.0
    initial_sigma_bias: float = 0.05
    estimate_turn_bias: bool = False
    dead_time: float = 0.0
    direction_time_constant: float = 5.0
    q_margin: float = 0.01
    tether_length: float = 100.0
    substeps: int = 4

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "dt", v.positive("estimator dt", self.dt, unit="s"))
        put(self, "glide_ratio", v.positive("estimator glide_ratio E", self.glide_ratio))
        put(self, "initial_wind_speed", v.positive("initial_wind_speed", self.initial_wind_speed, unit="m/s"))
        put(self, "initial_wind_direction", v.finite("initial_wind_direction", self.initial_wind_direction, unit="rad"))
        put(self, "sigma_q", v.angle_triple("sigma_q", self.sigma_q, unit="rad", nonzero=True))
        put(self, "sigma_airspeed", v.positive("sigma_airspeed", self.sigma_airspeed, unit="m/s"))
        put(self, "process_q", v.angle_triple("process_q", self.process_q, unit="rad/sqrt(s)"))
        put(self, "process_wind", v.nonnegative("process_wind", self.process_wind, unit="m/s/sqrt(s)"))
        put(self, "process_bias", v.nonnegative("process_bias", self.process_bias, unit="rad/s/sqrt(s)"))
        put(self, "initial_sigma_q", v.angle_triple("initial_sigma_q", self.initial_sigma_q, unit="rad", nonzero=True))
        put(self, "initial_sigma_wind", v.positive("initial_sigma_wind", self.initial_sigma_wind, unit="m/s"))
        put(self, "initial_sigma_bias", v.positive("initial_sigma_bias", self.initial_sigma_bias, unit="rad/s"))
        if not isinstance(self.estimate_turn_bias, (bool, np.bool_)):
            raise ConfigurationError(f"estimate_turn_bias must be True or False, got {self.estimate_turn_bias!r}")
        put(self, "estimate_turn_bias", bool(self.estimate_turn_bias))
        d = v.samples("estimator dead_time", self.dead_time, self.dt, most=MAX_DEAD_TIME_SAMPLES)
        put(self, "dead_time", d * self.dt)
        put(
            self,
            "direction_time_constant",
            v.nonnegative("direction_time_constant", self.direction_time_constant, unit="s"),
        )
        margin = v.positive("q_margin", self.q_margin, unit="rad")
        if not margin < math.pi / 4:
            raise ConfigurationError(f"q_margin must be < pi/4 rad (Q would be empty), got {self.q_margin!r}")
        put(self, "q_margin", margin)
        put(self, "tether_length", v.positive("estimator tether_length", self.tether_length, unit="m"))
        put(self, "substeps", v.positive_int("estimator substeps", self.substeps))

    @property
    def measurement_sigmas(self) -> tuple[float, float, float]:
        """``sigma_q`` as three numbers ``(theta, phi, gamma)`` [rad]."""
        return v.angle_triple("sigma_q", self.sigma_q, unit="rad")

    @property
    def process_densities(self) -> tuple[float, float, float]:
        """``process_q`` as three numbers ``(theta, phi, gamma)`` [rad/sqrt(s)]."""
        return v.angle_triple("process_q", self.process_q, unit="rad/sqrt(s)")

    @property
    def initial_sigmas(self) -> tuple[float, float, float]:
        """``initial_sigma_q`` as three numbers ``(theta, phi, gamma)`` [rad]."""
        return v.angle_triple("initial_sigma_q", self.initial_sigma_q, unit="rad")

    @property
    def delay_samples(self) -> int:
        """Dead time ``d = dead_time / dt`` in samples."""
        return v.samples("estimator dead_time", self.dead_time, self.dt)

    @property
    def state_dim(self) -> int:
        """Dimension ``n`` of the filter state: 4, or 5 with the turn-rate bias."""
        return 5 if self.estimate_turn_bias else 4

    def replace(self, **changes: Any) -> KalmanEstimatorConfig:
        """A copy with ``changes`` applied (validated again)."""
        return v.replace_fields(self, changes)


class FilterUpdate(NamedTuple):
    """The measurement update of one sample (:attr:`KalmanEstimator.last_update`).

    Attributes
    ----------
    t : float
        Time of the measurement [s].
    channels : tuple of int
        Indices into :data:`CHANNELS` ``(theta, phi, gamma, airspeed)`` that were measured;
        empty when every entry was a dropout (prediction only).
    innovation : ndarray, shape (m,)
        Measurement minus prediction of those channels (heading wrapped to ``(-pi, pi]``)
        [rad, m/s].
    covariance : ndarray, shape (m, m)
        Innovation covariance ``S = H P^- H' + R``.
    nis : float
        Normalised innovation squared ``y' S^-1 y`` (chi-square with ``m`` degrees of freedom
        for a consistent filter); NaN without an update.
    """

    t: float
    channels: tuple[int, ...]
    innovation: NDArray[np.float64]
    covariance: NDArray[np.float64]
    nis: float


def model_airspeed(q: Any, wind: Any, glide_ratio: float, reel_rate: float = 0.0) -> float:
    """Apparent wind speed ``|v_w - v_kite|`` [m/s] at the kite of the kinematic model.

    In the local frame (north, east, radial) the apparent wind has the components
    ``-E (w_r - z)`` along the heading (the speed law), ``-w_N sin(gamma) + w_E cos(gamma)``
    across it and ``w_r - z`` radially; ``q = (theta, phi, gamma)`` [rad], ``wind`` the
    horizontal wind ``(v_x, v_y)`` [m/s], ``reel_rate`` ``z`` [m/s].
    """
    theta, phi, gamma = float(q[0]), float(q[1]), float(q[2])
    w_n, w_e, w_r = wind_components(theta, phi, (float(wind[0]), float(wind[1])))
    radial = w_r - reel_rate
    cross = -w_n * math.sin(gamma) + w_e * math.cos(gamma)
    return math.sqrt((glide_ratio * radial) ** 2 + cross**2 + radial**2)
