r"""The steering prediction model: the kite turned by a steering actuator, not by a heading rate.

Beside the paper's model (input ``u_gamma`` = the heading rate), the OCP can predict with the
steering actuator of a real kite (configured by :class:`SteeringModel` in
:attr:`kitempfc.MPFCConfig.steering`). Augmented state and input::

    x = (theta, phi, gamma, tau, delta),   u = (u_tau, delta_set)

``delta`` [-] is the actual steering (a fraction of full range) and follows the set steering
``delta_set`` by a first-order lag; the heading rate is the identified turn-rate law of
``docs/flight-data.md``:

.. math::

   \dot\delta = (\delta_{set} - \delta) / T_\delta,\qquad
   \dot\gamma = c_1 v_a \delta + c_0 v_a + c_2\,g\cos\vartheta\sin\gamma / \max(v_k, v_{min}),

with the kite speed :math:`v_k = L s` [m/s] (``s`` the model's angular speed) and the airspeed
:math:`v_a = r\,v_k` (a documented ratio ``r``), plus a turn-rate bias ``b`` [rad/s] (an NLP
parameter, 0 unless the controller estimates it, ``bias_time_constant``). ``tau`` stays the fourth state, so everything
that reads the virtual point as ``x[3]`` works unchanged. The bounds are
``|delta_set| <= delta_max`` and, if ``rate_max`` is finite, ``|delta_set,k - delta_set,k-1| <=
rate_max * dt`` (the first against the last command, an NLP parameter). See ``docs/ocp.md``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.model import dynamics, wind_components, wrap_angle
from ..system.plants import InputKind
from .models import (
    FloatArray,
    ModelTracker,
    ParameterView,
    PredictionModel,
    ProblemSettings,
    StepInputs,
    kinematic_speed,
)

__all__ = ["GRAVITY", "AirspeedModel", "SteeringModel", "steering_for_turn_rate", "steering_turn_rate"]

#: Gravitational acceleration g [m/s^2] of the turn-rate law.
GRAVITY = 9.81


class AirspeedModel(enum.Enum):
    """How the turn-rate law's airspeed :math:`v_a` is predicted."""

    #: :math:`v_a = r v_k`, the stand-in of the identification (``SteeringModel.airspeed_ratio``)
    RATIO = "ratio"
    #: :math:`v_a = \sqrt{1 + E^2}\,(w_r - z)`, the apparent wind of the kinematic model (its
    #: tangential part is ``v_k - w_t = E (w_r - z)``, its radial part ``w_r - z``)
    KINEMATIC = "kinematic"


@dataclass(frozen=True)
class SteeringModel(PredictionModel):
    r"""The steering actuator and turn-rate law of the prediction model (defaults: Kitepower V3).

    A :class:`~kitempfc.ocp.models.PredictionModel`: state ``(theta, phi, gamma, tau, delta)``,
    input ``(u_tau, delta_set)``, the kinematic speed of the paper (full or sampled,
    :attr:`MPFCConfig.prediction`).

    Parameters
    ----------
    turn_gain : float
        :math:`c_1` [rad/m], > 0: turn rate per unit steering and airspeed. Default 0.179
        (identified from the actual steering, ``docs/flight-data.md``).
    turn_offset : float
        :math:`c_0` [rad/m], finite: turn rate per airspeed at zero steering (asymmetry).
        Default 0.0049.
    gravity_gain : float
        :math:`c_2` [-], finite: weight of the gravity term. Default 0.240.
    time_constant : float
        :math:`T_\delta` [s], > 0: time constant of the actual steering behind the set
        steering. Default 0.2 s (the identified 1.2 s best shift of the actual behind the
        set steering minus the set steering's 1.0 s dead time).
    delta_max : float
        Bound :math:`\delta_{max}` [-] on ``|delta_set|``, ``0 < delta_max <= 1``. Default
        0.35 (the actual steering saturates at ±35 %).
    rate_max : float
        Bound [1/s] on the change of the set steering per second, > 0, ``inf`` = none
        (default; a finite value adds ``N`` rows to the QP).
    airspeed_ratio : float
        :math:`r = v_a / v_k` [-], > 0. Default 0.99 (least-squares ratio of the V3's
        Pitot airspeed to its kite speed in traction).
    airspeed : AirspeedModel
        ``RATIO`` (default): :math:`v_a = r v_k`; ``KINEMATIC``: the apparent wind of the
        kinematic model, :math:`\sqrt{1 + E^2}(w_r - z)` (full speed model; with the
        sampled-speed prediction too, from the step's wind).
    min_kite_speed : float
        :math:`v_{min}` [m/s], > 0: floor of the kite speed in the gravity term. Default 3
        (the identification leaves out slower samples).
    bias_time_constant : float or None
        Time constant [s] (> 0) of the controller's estimate of a constant turn-rate bias
        :math:`b` [rad/s] added to the law (offset-free prediction: the heading measured
        against the heading predicted one sample earlier, low-pass filtered). ``None``
        (default): no estimate, ``b = 0``.

    The dead time of the set steering is not part of this object: it is
    :attr:`kitempfc.MPFCConfig.dead_time`, compensated by the controller's predictor.
    """

    turn_gain: float = 0.179
    turn_offset: float = 0.0049
    gravity_gain: float = 0.240
    time_constant: float = 0.2
    delta_max: float = 0.35
    rate_max: float = math.inf
    airspeed_ratio: float = 0.99
    min_kite_speed: float = 3.0
    bias_time_constant: float | None = None
    airspeed: AirspeedModel = AirspeedModel.RATIO

    def __post_init__(self) -> None:
        def put(name: str, value: float) -> None:
            object.__setattr__(self, name, value)

        put("turn_gain", v.positive("turn_gain c1", self.turn_gain, unit="rad/m"))
        put("turn_offset", v.finite("turn_offset c0", self.turn_offset, unit="rad/m"))
        put("gravity_gain", v.finite("gravity_gain c2", self.gravity_gain))
        put("time_constant", v.positive("time_constant T_delta", self.time_constant, unit="s"))
        dmax = v.positive("delta_max", self.delta_max)
        if dmax > 1.0:
            raise ConfigurationError(
                f"delta_max must be at most 1 (the steering is a fraction of its full range), got {self.delta_max!r}"
            )
        put("delta_max", dmax)
        try:
            rate = float(self.rate_max)
        except (TypeError, ValueError):
            rate = math.nan
        if not rate > 0:
            raise ConfigurationError(f"rate_max must be a number > 0 [1/s] (inf = no bound), got {self.rate_max!r}")
        put("rate_max", rate)
        put("airspeed_ratio", v.positive("airspeed_ratio r", self.airspeed_ratio))
        put("min_kite_speed", v.positive("min_kite_speed", self.min_kite_speed, unit="m/s"))
        if not isinstance(self.airspeed, AirspeedModel):
            raise ConfigurationError(
                f"airspeed must be a kitempfc AirspeedModel (RATIO or KINEMATIC), got {self.airspeed!r}"
            )
        if self.bias_time_constant is not None:
            if isinstance(self.bias_time_constant, bool):
                raise ConfigurationError(f"bias_time_constant must be a number > 0 [s] or None, got {True!r}")
            put("bias_time_constant", v.positive("bias_time_constant", self.bias_time_constant, unit="s"))

    @property
    def rate_bounded(self) -> bool:
        """Whether the set steering's rate is bounded (``rate_max`` finite)."""
        return math.isfinite(self.rate_max)

    def lag_factor(self, dt: float) -> float:
        """``1 - exp(-dt / T_delta)``: the exact step of the lag over ``dt`` [s] with the set steering held."""
        return -math.expm1(-dt / self.time_constant)

    # ------------------------------------------------------------------ PredictionModel
    @property
    def command_kind(self) -> InputKind:
        return InputKind.STEERING

    @property
    def extra_states(self) -> tuple[str, ...]:
        return ("delta",)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return ("steering_prev", "turn_bias") if self.rate_bounded else ("turn_bias",)

    def input_bound(self, config: ProblemSettings) -> float:
        return self.delta_max

    def xdot(self, x: Any, u: Any, p: ParameterView, config: ProblemSettings) -> Any:
        s = kinematic_speed(x, p, config)
        va = None
        if self.airspeed is AirspeedModel.KINEMATIC:
            w_r = wind_components(x[0], x[1], p.wind)[2]
            va = ca.sqrt(1 + p.glide_ratio**2) * (w_r - p.reel_rate)
        turn = steering_turn_rate(self, x[0:3], x[4], s, p.tether_length, va) + p.model["turn_bias"]
        return ca.vertcat(dynamics(x[0:3], turn, s), u[0], (u[1] - x[4]) / self.time_constant)

    def stage_rows(
        self, U: list[Any], p: ParameterView, config: ProblemSettings
    ) -> list[tuple[str, list[Any], float, float]]:
        if not self.rate_bounded:
            return []
        step = self.rate_max * config.dt
        rows: list[Any] = []
        prev = p.model["steering_prev"]
        for u in U:  # |delta_set,k - delta_set,k-1| <= rate dt, the first against the last command
            rows.append(u[1] - prev)
            prev = u[1]
        return [("steering-rate", rows, -step, step)]

    def reference_inputs(self, X: FloatArray, x0: FloatArray, dt: float) -> FloatArray:
        X[:, 4] = x0[4]  # the steering held
        return np.full(X.shape[0] - 1, x0[4])

    def tracker(self, config: ProblemSettings) -> ModelTracker:
        return _SteeringTracker(self, config.dt)


class _SteeringTracker(ModelTracker):
    """The actual steering (measured, or the lag driven by the commands), the last command and the bias."""

    def __init__(self, model: SteeringModel, dt: float) -> None:
        self.model = model
        self.dt = dt
        self.reset()

    def reset(self) -> None:
        self.delta: float | None = None  # estimate of the actual steering at the next step
        self.last_command = 0.0  # the last delta_set commanded (its rate bound)
        self.bias = 0.0  # estimated turn-rate bias [rad/s]
        self.expected: float | None = None  # heading predicted for the next measurement

    def state(self, inputs: StepInputs) -> FloatArray:
        if math.isfinite(inputs.steering):
            self.delta = inputs.steering
        self._update_bias(float(inputs.q[2]))
        q = inputs.q
        return np.array([q[0], q[1], q[2], inputs.tau, 0.0 if self.delta is None else self.delta])

    def _update_bias(self, gamma: float) -> None:
        """Move the turn-rate bias towards the heading residual of the last prediction."""
        tc = self.model.bias_time_constant
        if tc is None or self.expected is None:
            return
        residual = wrap_angle(gamma - self.expected) / self.dt
        bias = self.bias - math.expm1(-self.dt / tc) * residual
        if math.isfinite(bias):
            self.bias = bias

    def parameters(self) -> dict[str, float]:
        out = {"turn_bias": self.bias}
        if self.model.rate_bounded:
            out["steering_prev"] = self.last_command
        return out

    def commanded(self, x: FloatArray, command: float, acting: tuple[float, float], advance: Any) -> None:
        self.last_command = command
        out = advance(x, acting)
        gamma = float(out[2])
        self.expected = gamma if math.isfinite(gamma) else None
        delta = float(out[4])
        self.delta = delta if math.isfinite(delta) else float(x[4])

    def straight(self, inputs: StepInputs) -> float:
        return steering_for_turn_rate(self.model, inputs.q, 0.0, inputs.speed, inputs.tether_length)

    def from_heading_rate(self, u_gamma: float, inputs: StepInputs) -> float:
        return steering_for_turn_rate(self.model, inputs.q, u_gamma, inputs.speed, inputs.tether_length)


def steering_turn_rate(
    model: SteeringModel, q: Any, delta: Any, s: Any, tether_length: Any, airspeed: Any = None
) -> Any:
    """Heading rate [rad/s] of the turn-rate law at ``q = (theta, phi, gamma)`` (CasADi or numbers).

    ``delta`` the actual steering [-], ``s`` the angular speed [rad/s], ``tether_length`` [m],
    ``airspeed`` [m/s] (default ``r v_k``).
    """
    sym = any(isinstance(a, (ca.SX, ca.MX, ca.DM)) for a in (q[0], q[2], delta, s, tether_length, airspeed))
    xp: Any = ca if sym else math
    vk = tether_length * s
    va = model.airspeed_ratio * vk if airspeed is None else airspeed
    floor = ca.fmax(vk, model.min_kite_speed) if sym else max(vk, model.min_kite_speed)
    return (
        model.turn_gain * va * delta
        + model.turn_offset * va
        + model.gravity_gain * GRAVITY * xp.cos(q[0]) * xp.sin(q[2]) / floor
    )


def steering_for_turn_rate(model: SteeringModel, q: Any, turn_rate: float, s: float, tether_length: float) -> float:
    """The steering [-] at which the law gives ``turn_rate`` [rad/s] at ``q`` (clipped to ``±delta_max``)."""
    va = model.airspeed_ratio * tether_length * s
    if not va > 0:
        return 0.0
    rest = steering_turn_rate(model, (float(q[0]), 0.0, float(q[2])), 0.0, s, tether_length)
    delta = (turn_rate - rest) / (model.turn_gain * va)
    if not math.isfinite(delta):
        return 0.0
    return min(max(delta, -model.delta_max), model.delta_max)
