"""Configuration of :class:`~kitempfc.sim.dynamic_estimator.DynamicKalmanEstimator` (``docs/estimation.md``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .. import _validate as v
from ..errors import ConfigurationError
from ..ocp.dynamic_steering import DynamicSteeringModel
from .estimator_config import MAX_DEAD_TIME_SAMPLES

__all__ = ["ROWS", "STATE", "DynamicEstimatorConfig"]

#: Names of the filter state.
STATE = ("theta", "phi", "chi", "u", "delta", "w")
#: Names of the measurement rows.
ROWS = ("theta", "phi", "gamma", "kite_speed", "airspeed")


@dataclass(frozen=True)
class DynamicEstimatorConfig:
    r"""Configuration of :class:`~kitempfc.sim.dynamic_estimator.DynamicKalmanEstimator` (frozen, validated, hashable).

    Parameters
    ----------
    model : DynamicSteeringModel
        The process model (the controller's, normally).
    glide_ratio : float
        ``E`` [-] of the speed law (> 0).
    dt : float
        Sample time [s] (> 0): the controller's.
    dead_time : float
        Dead time [s] of the set steering, a whole multiple ``d dt`` (``0 <= d <= 1000``).
    tether_length : float
        Tether length [m] until one is measured (> 0).
    initial_wind_speed : float
        Initial effective wind speed [m/s] (>= 0).
    initial_wind_direction : float
        Direction [rad] the wind blows towards, until the first anemometer reading.
    sigma_q : tuple of 3 float
        Measurement noise of ``(theta, phi, gamma)`` [rad] (> 0).
    sigma_kite_speed, sigma_airspeed : float
        Measurement noise of the kite speed and the airspeed [m/s] (> 0).
    process_densities : tuple of 5 float
        Spectral densities of the process noise on ``(theta, phi, chi, u, delta)``
        [rad/sqrt(s), rad/sqrt(s), rad/sqrt(s), m/s/sqrt(s), 1/sqrt(s)] (> 0).
    process_wind : float
        Spectral density of the random walk of ``w`` [m/s/sqrt(s)] (> 0).
    initial_sigmas : tuple of 6 float
        Initial standard deviations of the state (> 0), for the entries not started from a measurement.
    direction_time_constant : float
        Time constant [s] of the low pass of the anemometer's direction (>= 0; 0: the latest), started
        at ``initial_wind_direction``: one gusty reading at the start does not set the direction.
    substeps : int
        RK4 sub-steps per sample (>= 1).
    q_margin : float
        Margin [rad] kept from the boundary of Q (> 0).
    """

    model: DynamicSteeringModel = field(default_factory=DynamicSteeringModel)
    glide_ratio: float = 4.19
    dt: float = 0.2
    dead_time: float = 0.0
    tether_length: float = 300.0
    initial_wind_speed: float = 10.0
    initial_wind_direction: float = 0.0
    sigma_q: tuple[float, float, float] = (0.005, 0.005, 0.02)
    sigma_kite_speed: float = 0.5
    sigma_airspeed: float = 1.0
    process_densities: tuple[float, float, float, float, float] = (0.002, 0.002, 0.1, 1.5, 0.02)
    process_wind: float = 0.5
    initial_sigmas: tuple[float, float, float, float, float, float] = (0.05, 0.05, 0.3, 5.0, 0.1, 3.0)
    direction_time_constant: float = 5.0
    substeps: int = 2
    q_margin: float = 1e-3

    def __post_init__(self) -> None:
        put = object.__setattr__
        positive = {"nonzero": True, "scalar": False}
        if not isinstance(self.model, DynamicSteeringModel):
            raise ConfigurationError(f"model must be a kitempfc DynamicSteeringModel, got {self.model!r}")
        put(self, "glide_ratio", v.positive("glide_ratio", self.glide_ratio))
        put(self, "dt", v.positive("estimator dt", self.dt, unit="s"))
        d = v.samples("estimator dead_time", self.dead_time, self.dt, most=MAX_DEAD_TIME_SAMPLES)
        put(self, "dead_time", d * self.dt)
        put(self, "tether_length", v.positive("tether_length", self.tether_length, unit="m"))
        put(self, "initial_wind_speed", v.nonnegative("initial_wind_speed", self.initial_wind_speed, unit="m/s"))
        put(self, "initial_wind_direction", v.finite("initial_wind_direction", self.initial_wind_direction, unit="rad"))
        put(self, "sigma_q", v.entries("sigma_q", self.sigma_q, ("theta", "phi", "gamma"), unit="rad", **positive))
        put(self, "sigma_kite_speed", v.positive("sigma_kite_speed", self.sigma_kite_speed, unit="m/s"))
        put(self, "sigma_airspeed", v.positive("sigma_airspeed", self.sigma_airspeed, unit="m/s"))
        densities = v.entries("process_densities", self.process_densities, STATE[:5], unit="per sqrt(s)", **positive)
        put(self, "process_densities", densities)
        put(self, "process_wind", v.positive("process_wind", self.process_wind, unit="m/s/sqrt(s)"))
        initial = v.entries("initial_sigmas", self.initial_sigmas, STATE, unit="state units", **positive)
        put(self, "initial_sigmas", initial)
        put(
            self,
            "direction_time_constant",
            v.nonnegative("direction_time_constant", self.direction_time_constant, unit="s"),
        )
        put(self, "substeps", v.positive_int("substeps", self.substeps))
        margin = v.positive("q_margin", self.q_margin, unit="rad")
        if margin >= 0.5:
            raise ConfigurationError(f"q_margin must be < 0.5 rad, got {self.q_margin!r}")
        put(self, "q_margin", margin)

    @property
    def delay_samples(self) -> int:
        """The dead time in samples."""
        return v.samples("estimator dead_time", self.dead_time, self.dt)

    def replace(self, **changes: Any) -> DynamicEstimatorConfig:
        """A copy with some fields changed (validated again)."""
        return v.replace_fields(self, changes)
