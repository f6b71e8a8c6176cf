r"""The dynamic steering model: the kite's air-relative flight, its steering actuator, gravity and inertia.

A :class:`~kitempfc.ocp.models.PredictionModel` for kites whose steering, speed and course the paper's
model does not predict (a real kite: a dynamic point mass with a slow steering actuator). The state
is the *air-relative* flight of the kite in the tangent plane of the sphere::

    x = (theta, phi, chi, tau, delta, u),   u_in = (u_tau, delta_set)

``chi`` [rad] is the heading of the kite's velocity relative to the air in the tangent plane
(the direction the wing points when it flies without sideslip), ``u`` [m/s] the speed of that
air-relative velocity and ``delta`` [-] the actual steering. With the wind ``(w_N, w_E, w_r)`` at
the kite and the reel rate ``z``, the kite's tangential velocity is ``v_t = w_t + u e_chi``:

.. math::

   v_N = w_N + u\cos\chi,\quad v_E = w_E + u\sin\chi,\quad
   \dot\vartheta = v_N / L,\quad \dot\varphi = v_E / (L\cos\vartheta),\\
   \dot\chi = c_1 v_a\delta + c_0 v_a + c_2\,g\cos\vartheta\sin\chi / \max(u, u_{min}) + b,\\
   \dot u = (E W - u)\,v_a/\ell - k_g\,g\cos\vartheta\cos\chi - k_t (u\dot\chi)^2 / v_a,\\
   \dot\delta = (\delta_{set} - \delta)/T_\delta,\qquad
   v_a = \sqrt{u^2 + W^2},\ W = w_r - z.

The turn law acts on the air-relative heading: the wing yaws with the steering and the airspeed,
and the course over the ground follows it together with the crosswind, ``gamma = atan2(v_E, v_N)``
(the model's output, of which the path error is taken). The speed law is the tangential force
balance of a point mass with the lift-to-drag ratio ``E`` (the NLP's glide ratio), relaxing to the
massless speed ``u = E W`` with the length ``ell = 2 m / (rho A C_D)`` [m] (the inertia), slowed by
gravity when climbing (``k_g = 1`` for a point mass) and by the drag of turning (``k_t``). In the
massless limit without gravity and crosswind it is the paper's speed law. Identified from a log
(:mod:`kitempfc.experiments.identify_model`) or given by hand; ``docs/ocp.md`` has the derivation and
the defaults' sources.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError, PathAssumptionError
from ..system.model import KiteParameters, wind_components
from ..system.plants import InputKind
from .air_relative import GRAVITY, air_relative, ground_course
from .dynamic_tracker import DynamicTracker
from .models import FloatArray, ModelTracker, ParameterView, PredictionModel, ProblemSettings

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ..system.paths import Path

__all__ = ["COEFFICIENTS", "GRAVITY", "DynamicSteeringModel", "air_relative", "ground_course"]

#: The bounds and weights that are NLP parameters besides the coefficients.
_TUNING = ("delta_max", "rate_max", "speed_floor", "speed_floor_weight", "steering_rate_weight")
#: The model's coefficients, NLP parameters of the OCP (one compiled solver for every value).
COEFFICIENTS = (
    "turn_gain",
    "turn_offset",
    "gravity_gain",
    "time_constant",
    "speed_length",
    "gravity_speed_gain",
    "turn_drag",
)


@dataclass(frozen=True)
class DynamicSteeringModel(PredictionModel):
    r"""The dynamic steering model (see the module docstring). Defaults: the point-mass V3.

    Parameters
    ----------
    turn_gain : float
        :math:`c_1` [rad/m], > 0. Default 0.179 (the V3's yaw law, ``docs/flight-data.md``).
    turn_offset : float
        :math:`c_0` [rad/m], finite. Default 0.0049.
    gravity_gain : float
        :math:`c_2` [-], finite: the gravity term of the air-relative turn. Default 0.25.
    time_constant : float
        :math:`T_\delta` [s], > 0: lag of the actual behind the set steering. Default 0.2 s: the V3's
        rate-limited actuator (0.26 /s, no lag) behind set steerings that change by at most the rate
        bound per sample, as seen by the closed loop (``docs/robustness.md``).
    delta_max : float
        Bound on ``|delta_set|`` [-], ``0 < delta_max <= 1``. Default 0.35.
    rate_max : float
        Bound [1/s] on the change of the set steering per second, > 0, ``inf`` = none. Default 0.26 /s
        (the V3's identified rate limit).
    speed_length : float
        :math:`\ell = 2m/(\rho A C_D)` [m], > 0: the inertia of the speed. Default 24.
    gravity_speed_gain : float
        :math:`k_g` [-], >= 0: gravity along the flight direction. Default 1.1.
    turn_drag : float
        :math:`k_t` [-], >= 0: the speed lost to turning. Default 0.08.
    min_speed : float
        :math:`u_{min}` [m/s], > 0: floor of the speed in the gravity term. Default 3.
    speed_floor : float
        Speed [m/s] (>= 0) below which the plan is penalised, ``w_v (u_floor - u)^2`` per second on
        every predicted state: a soft floor that lets the controller leave the path rather than fly
        into a stall (0: none). Default 12 m/s, about half the V3's speed on the path in 10 m/s wind.
    speed_floor_weight : float
        :math:`w_v` [1/(m/s)^2/s] (>= 0). Default 10.
    steering_rate_weight : float
        Weight [s] (>= 0) of the squared rate of the set steering ``((delta_k - delta_{k-1}) / dt)^2``
        per second, the first against the last command: smooth commands. Default 0.3 s.
    turn_gain_adaptation : float
        Memory [s] (>= 0) of the controller's online estimate of the turn gain ``c1``: at every
        step the heading the model predicted over the last sample is compared with the one of the
        estimate, and ``c1`` is updated by recursive least squares on the steering term
        ``c1 v_a delta dt``, with the exponential forgetting ``exp(-dt / memory)``, bounded to
        ``c1 / 2 .. 2 c1``; the OCP, the dead-time predictor and the plan use the estimate. 0
        (default): the told ``c1`` is kept.

    The coefficients, the range and the rate bound, the speed floor and the weights are NLP
    parameters: models that differ in their values share one compiled solver (whether the rate
    bound, the speed floor and the rate cost are there at all is structural).

    The dead time of the set steering is :attr:`kitempfc.MPFCConfig.dead_time`; the lift-to-drag
    ratio ``E`` is the controller's glide ratio (:attr:`kitempfc.KiteParameters.glide_ratio`).
    """

    turn_gain: float = 0.179
    turn_offset: float = 0.0049
    gravity_gain: float = 0.25
    time_constant: float = 0.2
    delta_max: float = 0.35
    rate_max: float = 0.26
    speed_length: float = 24.0
    gravity_speed_gain: float = 1.1
    turn_drag: float = 0.08
    min_speed: float = 3.0
    speed_floor: float = 12.0
    speed_floor_weight: float = 10.0
    steering_rate_weight: float = 0.3
    turn_gain_adaptation: float = 0.0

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
        put("speed_length", v.positive("speed_length ell", self.speed_length, unit="m"))
        put("gravity_speed_gain", v.nonnegative("gravity_speed_gain k_g", self.gravity_speed_gain))
        put("turn_drag", v.nonnegative("turn_drag k_t", self.turn_drag))
        put("min_speed", v.positive("min_speed", self.min_speed, unit="m/s"))
        put("speed_floor", v.nonnegative("speed_floor", self.speed_floor, unit="m/s"))
        put("speed_floor_weight", v.nonnegative("speed_floor_weight", self.speed_floor_weight))
        put("steering_rate_weight", v.nonnegative("steering_rate_weight", self.steering_rate_weight, unit="s"))
        put("turn_gain_adaptation", v.nonnegative("turn_gain_adaptation", self.turn_gain_adaptation, unit="s"))

    @property
    def rate_bounded(self) -> bool:
        """Whether the set steering's rate is bounded (``rate_max`` finite)."""
        return math.isfinite(self.rate_max)

    # ------------------------------------------------------------------ PredictionModel
    @property
    def command_kind(self) -> InputKind:
        return InputKind.STEERING

    @property
    def state_names(self) -> tuple[str, ...]:
        return ("theta", "phi", "chi", "tau", "delta", "u")

    @property
    def extra_states(self) -> tuple[str, ...]:
        return ("delta", "u")

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """The last command (for the rate bound and cost), a turn-rate bias and the model's coefficients:
        NLP parameters, so that models with other coefficients share one compiled solver."""
        uses_prev = self.rate_bounded or self.steering_rate_weight > 0
        bounds = ("delta_max", "rate_max") if self.rate_bounded else ("delta_max",)
        floor = ("speed_floor", "speed_floor_weight") if self._floored else ()
        cost = ("steering_rate_weight",) if self.steering_rate_weight > 0 else ()
        return (("steering_prev",) if uses_prev else ()) + ("turn_bias", *COEFFICIENTS, *bounds, *floor, *cost)

    @property
    def _floored(self) -> bool:
        return self.speed_floor > 0 and self.speed_floor_weight > 0

    def parameter_defaults(self) -> dict[str, float]:
        out = {
            "steering_prev": 0.0,
            "turn_bias": 0.0,
            **{c: float(getattr(self, c)) for c in (*COEFFICIENTS, *_TUNING)},
        }
        return {name: out[name] for name in self.parameter_names}

    def input_bound(self, config: ProblemSettings) -> float:
        return self.delta_max

    def input_box(self, config: ProblemSettings) -> float:
        """The whole range 1: ``delta_max`` is a parameter of a row of its own (:meth:`stage_rows`)."""
        return 1.0

    def _tangential(self, x: Any, p: ParameterView) -> tuple[Any, Any, Any]:
        """``(w_N, w_E, W)``: the tangential wind and the radial apparent wind ``w_r - z`` at ``x``."""
        w_n, w_e, w_r = wind_components(x[0], x[1], p.wind)
        return w_n, w_e, w_r - p.reel_rate

    def turn_rate(self, x: Any, p: ParameterView) -> Any:
        """The air-relative turn rate ``chi_dot`` [rad/s] at ``x`` (CasADi; the coefficients from ``p``)."""
        _, _, W = self._tangential(x, p)
        u = x[5]
        va = ca.sqrt(u * u + W * W)
        c = p.model
        return (
            c["turn_gain"] * va * x[4]
            + c["turn_offset"] * va
            + c["gravity_gain"] * GRAVITY * ca.cos(x[0]) * ca.sin(x[2]) / ca.fmax(u, self.min_speed)
            + c["turn_bias"]
        )

    def xdot(self, x: Any, u: Any, p: ParameterView, config: ProblemSettings) -> Any:
        w_n, w_e, W = self._tangential(x, p)
        theta, chi, speed_u, delta = x[0], x[2], x[5], x[4]
        va = ca.sqrt(speed_u * speed_u + W * W)
        v_n = w_n + speed_u * ca.cos(chi)
        v_e = w_e + speed_u * ca.sin(chi)
        chi_dot = self.turn_rate(x, p)
        c = p.model
        u_dot = (
            (p.glide_ratio * W - speed_u) * va / c["speed_length"]
            - c["gravity_speed_gain"] * GRAVITY * ca.cos(theta) * ca.cos(chi)
            - c["turn_drag"] * (speed_u * chi_dot) ** 2 / va
        )
        L = p.tether_length
        return ca.vertcat(
            v_n / L,
            v_e / (L * ca.cos(theta)),
            chi_dot,
            u[0],
            (u[1] - delta) / c["time_constant"],
            u_dot,
        )

    @property
    def output_is_state(self) -> bool:
        return False

    def output(self, x: Any, p: ParameterView) -> Any:
        w_n, w_e, _ = self._tangential(x, p)
        gamma, _ = ground_course(x[2], x[5], w_n, w_e)
        return ca.vertcat(x[0], x[1], gamma)

    def output_rate(self, x: Any, xdot: Any, p: ParameterView) -> Any:
        return ca.jtimes(self.output(x, p), x, xdot)

    def stage_rows(
        self, U: list[Any], p: ParameterView, config: ProblemSettings
    ) -> list[tuple[str, list[Any], float, float]]:
        c = p.model
        out = [("steering-range", [uk[1] / c["delta_max"] for uk in U], -1.0, 1.0)]
        if not self.rate_bounded:
            return out
        dt = config.dt
        rows: list[Any] = []
        prev = c["steering_prev"]
        for uk in U:
            rows.append((uk[1] - prev) / c["rate_max"])
            prev = uk[1]
        return [*out, ("steering-rate", rows, -dt, dt)]

    def residuals(self, X: list[Any], U: list[Any], p: ParameterView, config: ProblemSettings) -> list[Any]:
        out: list[Any] = []
        dt = config.dt
        c = p.model
        if self._floored:
            scale = ca.sqrt(dt * c["speed_floor_weight"])
            out += [scale * ca.fmax(0.0, c["speed_floor"] - x[5]) for x in X[1:]]
        if self.steering_rate_weight > 0:
            scale = ca.sqrt(dt * c["steering_rate_weight"]) / dt
            prev = c["steering_prev"]
            for uk in U:
                out.append(scale * (uk[1] - prev))
                prev = uk[1]
        return out

    def reference_inputs(self, X: FloatArray, x0: FloatArray, dt: float) -> FloatArray:
        X[:, 4] = x0[4]
        X[:, 5] = x0[5]
        return np.full(X.shape[0] - 1, x0[4])

    def required_steering(
        self, path: Path, wind: Any, tether_length: float, reel_rate: float, glide_ratio: float, points: int = 720
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(tau, delta)``: the steering the model needs to fly ``path`` on its reference at the massless speed.

        The air-relative speed is ``u = E W`` (gravity and inertia left out), the ground speed along the
        path's course ``gamma_ref`` then ``w_par + sqrt(u^2 - w_perp^2)``, the turn rate
        ``gamma_ref' * v_k / (L |m|_S)``; the steering is the turn law inverted at that state (NaN where
        the crosswind exceeds ``u``: no flight along the path there).
        """
        g = path.grid(points)
        q, m = g.q, g.m
        wv = np.asarray(wind, dtype=float).reshape(2)
        w_n, w_e, w_r = (np.asarray(c, dtype=float) for c in wind_components(q[:, 0], q[:, 1], (wv[0], wv[1])))
        W = w_r - reel_rate
        u = glide_ratio * W
        gamma = q[:, 2]
        w_par = w_n * np.cos(gamma) + w_e * np.sin(gamma)
        w_perp = -w_n * np.sin(gamma) + w_e * np.cos(gamma)
        with np.errstate(invalid="ignore"):
            along = np.sqrt(u * u - w_perp * w_perp)
            vk = w_par + along
            chi = np.arctan2(vk * np.sin(gamma) - w_e, vk * np.cos(gamma) - w_n)
            metric = np.hypot(m[:, 0], m[:, 1] * np.cos(q[:, 0]))
            rate = m[:, 2] * vk / (tether_length * metric)
            va = np.sqrt(u * u + W * W)
            rest = self.turn_offset * va + self.gravity_gain * GRAVITY * np.cos(q[:, 0]) * np.sin(chi) / np.maximum(
                u, self.min_speed
            )
            delta = (rate - rest) / (self.turn_gain * va)
        delta[~(u > np.abs(w_perp))] = np.nan
        return g.tau, delta

    def check_config(self, config: ProblemSettings) -> None:
        """The lag ``T_delta`` at least half the RK4 step ``dt / rk4_steps``: a shorter lag makes the
        discretised steering oscillate or diverge (RK4 is stable on ``x' = -x/T`` up to ``h/T = 2.79``),
        and the plan with it."""
        step = config.dt / config.rk4_steps
        if self.time_constant < 0.5 * step:
            need = math.ceil(config.dt / (2.0 * self.time_constant))
            raise ConfigurationError(
                f"time_constant T_delta = {self.time_constant:g} s is shorter than half the integrator step "
                f"dt / rk4_steps = {step:g} s: the prediction would not resolve the steering's lag; "
                f"use rk4_steps >= {need} or T_delta >= {0.5 * step:g} s"
            )

    def check_path(
        self,
        path: Path,
        kite: KiteParameters,
        config: ProblemSettings,
        *,
        wind: tuple[float, float] | None = None,
        reel_rate: float = 0.0,
        tether_length: float | None = None,
    ) -> None:
        """Assumption 4 with the turn authority of the steering: ``|delta| <= delta_max`` along the path.

        In ``wind`` [m/s] (default: the path's) at ``tether_length`` [m] (default: the kite's) and
        ``reel_rate`` [m/s], at the massless speed (:meth:`required_steering`). Raises
        :class:`~kitempfc.errors.PathAssumptionError` naming where and how much if the steering exceeds
        ``delta_max`` or the crosswind exceeds the air-relative speed.
        """
        w = path.wind if wind is None else wind
        L = kite.tether_length if tether_length is None else tether_length
        tau, delta = self.required_steering(path, w, L, reel_rate, kite.glide_ratio)
        bad = ~np.isfinite(delta)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise PathAssumptionError(
                f"path {path.name!r} violates Assumption 4 (input admissibility) for the dynamic steering model: at "
                f"tau = {tau[k]:.6g} the crosswind exceeds the air-relative speed E (w_r - z) in wind {w} m/s",
                assumption=4,
                tau=float(tau[k]),
            )
        k = int(np.argmax(np.abs(delta)))
        if abs(delta[k]) > self.delta_max:
            raise PathAssumptionError(
                f"path {path.name!r} violates Assumption 4 (input admissibility) for the dynamic steering model: at "
                f"tau = {tau[k]:.6g} it needs the steering {delta[k]:.4g}, beyond delta_max = {self.delta_max:g} "
                f"(wind {w} m/s, L = {L:g} m, z = {reel_rate:g} m/s, E = {kite.glide_ratio:.4g})",
                assumption=4,
                tau=float(tau[k]),
            )

    def tracker(self, config: ProblemSettings) -> ModelTracker:
        return DynamicTracker(self, config)
