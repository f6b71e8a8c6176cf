"""The dynamic steering model's controller-side state (:class:`DynamicTracker`): the air-relative
state of the estimate, the actual steering and speed predicted between steps, the last command and
the online estimate of the turn gain."""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from ..system.model import wind_components
from .air_relative import GRAVITY, air_relative, chi_of_course, ground_course
from .models import FloatArray, ModelTracker, ProblemSettings, StepInputs

__all__ = ["DynamicTracker", "TrackedModel"]

#: Prior standard deviation of the online turn-gain estimate, as a fraction of the told ``c1``.
_GAIN_SIGMA = 0.2
#: Standard deviation [rad] of the heading error of one sample that is not the turn gain's.
_HEADING_NOISE = 0.01


class TrackedModel(Protocol):
    """What the tracker reads of its model (:class:`~kitempfc.ocp.DynamicSteeringModel`)."""

    @property
    def turn_gain(self) -> float:
        """``turn_gain`` c1 [rad/m]."""
        ...

    @property
    def turn_offset(self) -> float:
        """``turn_offset`` c0 [rad/m]."""
        ...

    @property
    def gravity_gain(self) -> float:
        """``gravity_gain`` c2 [-]."""
        ...

    @property
    def min_speed(self) -> float:
        """``min_speed`` [m/s]."""
        ...

    @property
    def delta_max(self) -> float:
        """``delta_max`` [-]."""
        ...

    @property
    def turn_gain_adaptation(self) -> float:
        """``turn_gain_adaptation`` memory [s]."""
        ...

    def parameter_defaults(self) -> dict[str, float]:
        """The NLP parameters of the model at its own values."""
        ...


class DynamicTracker(ModelTracker):
    """The air-relative state of the estimate, the actual steering and speed between steps, the last command."""

    def __init__(self, model: TrackedModel, config: ProblemSettings) -> None:
        self.model = model
        self.dt = config.dt
        memory = model.turn_gain_adaptation
        self.forgetting = math.exp(-config.dt / memory) if memory > 0 else 0.0
        self.reset()

    def reset(self) -> None:
        self.delta: float | None = None  # the actual steering predicted for the next step
        self.speed: float | None = None  # the air-relative speed predicted for the next step
        self.last_command = 0.0
        self.turn_gain = self.model.turn_gain  # the estimate of c1 [rad/m]
        self._gain_var = (_GAIN_SIGMA * self.turn_gain) ** 2  # its variance
        self._pending: tuple[float, float] | None = None  # (heading predicted, its sensitivity to c1)
        self._airflow = math.nan  # W = w_r - z [m/s] of the last state

    def _adapt(self, chi: float) -> None:
        """Recursive least squares on ``c1``: the heading ``chi`` [rad] against the one predicted."""
        pending, self._pending = self._pending, None
        if pending is None or self.forgetting == 0.0:
            return
        predicted, s = pending
        e = math.remainder(chi - predicted, 2.0 * math.pi)
        if not (math.isfinite(e) and math.isfinite(s)):
            return
        var = self._gain_var / self.forgetting
        k = var * s / (_HEADING_NOISE**2 + s * s * var)
        c1 = self.model.turn_gain
        self.turn_gain = min(max(self.turn_gain + k * e, 0.5 * c1), 2.0 * c1)
        self._gain_var = min((1.0 - k * s) * var, (_GAIN_SIGMA * c1) ** 2)

    def _wind_ned(self, inputs: StepInputs) -> tuple[float, float, float]:
        q = inputs.q
        w_n, w_e, w_r = wind_components(float(q[0]), float(q[1]), (float(inputs.wind[0]), float(inputs.wind[1])))
        return float(w_n), float(w_e), float(w_r) - inputs.reel_rate

    def state(self, inputs: StepInputs) -> FloatArray:
        q = inputs.q
        w_n, w_e, airflow = self._wind_ned(inputs)
        if math.isfinite(inputs.kite_speed):
            chi, u = air_relative(q, inputs.kite_speed, (w_n, w_e))
        elif self.speed is not None:  # no measured speed: the one predicted at the last step
            u = self.speed
            chi = chi_of_course(float(q[2]), u, w_n, w_e)
        else:  # nor a prediction: the paper's speed at the estimate
            chi, u = air_relative(q, max(inputs.speed * inputs.tether_length, 1.0), (w_n, w_e))
        if math.isfinite(inputs.steering):
            self.delta = inputs.steering
        delta = 0.0 if self.delta is None else self.delta
        self._adapt(chi)
        self._airflow = airflow
        return np.array([q[0], q[1], chi, inputs.tau, delta, u])

    def parameters(self) -> dict[str, float]:
        out = self.model.parameter_defaults()
        if "steering_prev" in out:
            out["steering_prev"] = self.last_command
        out["turn_gain"] = self.turn_gain
        return out

    def commanded(self, x: FloatArray, command: float, acting: tuple[float, float], advance: Any) -> None:
        self.last_command = command
        out = advance(x, acting)
        delta, u = float(out[4]), float(out[5])
        if self.forgetting > 0.0:  # the heading predicted for the next step and its sensitivity to c1
            va = math.hypot(float(x[5]), self._airflow)
            self._pending = (float(out[2]), va * 0.5 * (float(x[4]) + delta) * self.dt)
        self.delta = delta if math.isfinite(delta) else float(x[4])
        self.speed = u if math.isfinite(u) and u > 0 else float(x[5])

    def angular_speed(self, x: FloatArray, inputs: StepInputs) -> float | None:
        w_n, w_e, _ = wind_components(float(x[0]), float(x[1]), (float(inputs.wind[0]), float(inputs.wind[1])))
        _, vk = ground_course(float(x[2]), float(x[5]), float(w_n), float(w_e))
        return vk / inputs.tether_length

    def straight(self, inputs: StepInputs) -> float:
        return self.from_heading_rate(0.0, inputs)

    def from_heading_rate(self, u_gamma: float, inputs: StepInputs) -> float:
        """The steering of the air-relative turn rate ``u_gamma`` at the step's state (clipped)."""
        m = self.model
        x = self.state_at(inputs)
        _, _, W = self._wind_ned(inputs)
        va = math.hypot(float(x[5]), W)
        if not va > 0:
            return 0.0
        rest = m.turn_offset * va + m.gravity_gain * GRAVITY * math.cos(x[0]) * math.sin(x[2]) / max(x[5], m.min_speed)
        delta = (u_gamma - rest) / (m.turn_gain * va)
        if not math.isfinite(delta):
            return 0.0
        return min(max(delta, -m.delta_max), m.delta_max)

    def state_at(self, inputs: StepInputs) -> FloatArray:
        """The augmented state of ``inputs`` without updating the tracker."""
        saved = (self.delta, self.speed, self.turn_gain, self._gain_var, self._pending, self._airflow)
        try:
            return self.state(inputs)
        finally:
            self.delta, self.speed, self.turn_gain, self._gain_var, self._pending, self._airflow = saved
