r"""The candidate models of the prediction benchmark (:mod:`kitempfc.data.validate`, which re-exports
every name here): :func:`predict` integrates one of :data:`MODELS` from measured states of a cycle.

The models and their inputs are described in :mod:`kitempfc.data.validate`; the kinematics on the
sphere are integrated by RK4, two steps per sample interval.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.model import speed
from ..system.pointmass import PointMassParameters
from .laws import REFERENCE_HEIGHT, delayed
from .loader import G0, FlightCycle
from .pointmass_predict import predict_point_mass

__all__ = [
    "MODELS",
    "ORACLE_MODELS",
    "PHASES",
    "LawParams",
    "SpeedDynamics",
    "ValidateConfig",
    "fit_speed_dynamics",
    "position_error",
    "predict",
]


#: Candidate models, in the order of the table.
MODELS: tuple[str, ...] = (
    "paper-full-measured-rate",
    "paper-full",
    "paper-sampled-measured-rate",
    "identified-turn",
    "controller-side",
    "point-mass",
    "constant-velocity",
    "true-speed-floor",
)


#: Models fed measurements of the future (bounds, not predictions).
ORACLE_MODELS: frozenset[str] = frozenset(
    {"paper-full-measured-rate", "paper-sampled-measured-rate", "true-speed-floor"}
)


#: Phases evaluated.
PHASES: tuple[str, ...] = ("traction", "retraction")


_MIN_KITE_SPEED = 3.0  # [m/s] floor of v_k in the gravity term g cos(theta) sin(gamma) / v_k of the turn-rate law


_SUBSTEPS = 2  # RK4 steps per sample interval


@dataclass(frozen=True)
class LawParams:
    """Identified parameters of one phase.

    ``glide_ratio`` :math:`E` [-] and ``shear_exponent`` :math:`\\alpha` [-] of the paper's speed
    law; ``gain`` :math:`c_1` [rad/m], ``offset`` :math:`c_0` [rad/m], ``gravity`` :math:`c_2` [-]
    and ``dead_time`` :math:`d` [s] of the turn-rate law on the set steering.
    """

    glide_ratio: float
    shear_exponent: float
    gain: float
    offset: float
    gravity: float
    dead_time: float


@dataclass(frozen=True)
class ValidateConfig:
    """Settings of :func:`validate`.

    Parameters
    ----------
    horizons_s : tuple of float
        Prediction horizons [s], each a whole number (>= 1) of sample intervals.
    phases : tuple of str
        Phases to evaluate (``traction``, ``retraction``).
    speed_mean_window_s : float
        Window of the trailing mean of the measured speed :math:`\bar v_k` the ``controller-side``
        speed relaxes to [s] (> 0).
    residual_decay_s : float
        Time constant of the decay of the turn-rate law's residual at :math:`t_0` [s] (> 0).
    point_mass : PointMassParameters
        The kite of the ``point-mass`` model (default: the V3).
    point_mass_wind_window_s : float
        Window of the trailing mean of the wind estimated at the kite for ``point-mass`` [s] (> 0).
    """

    horizons_s: tuple[float, ...] = (0.5, 1.0)
    phases: tuple[str, ...] = PHASES
    speed_mean_window_s: float = 10.0
    residual_decay_s: float = 0.2
    point_mass: PointMassParameters = field(default_factory=PointMassParameters)
    point_mass_wind_window_s: float = 10.0

    def __post_init__(self) -> None:
        if not self.horizons_s:
            raise ConfigurationError("horizons_s must hold at least one horizon [s], got ()")
        for h in self.horizons_s:
            v.positive("horizon_s", h, unit="s")
        for p in self.phases:
            if p not in PHASES:
                raise ConfigurationError(f"phase must be one of {list(PHASES)}, got {p!r}")
        v.positive("speed_mean_window_s", self.speed_mean_window_s, unit="s")
        v.positive("residual_decay_s", self.residual_decay_s, unit="s")
        if not isinstance(self.point_mass, PointMassParameters):
            raise ConfigurationError(f"point_mass must be PointMassParameters, got {type(self.point_mass).__name__}")
        v.positive("point_mass_wind_window_s", self.point_mass_wind_window_s, unit="s")


@dataclass(frozen=True)
class SpeedDynamics:
    r"""Speed model of the ``controller-side`` prediction.

    :math:`\dot v_k = k_g\,(-g\cos\vartheta\cos\gamma) + \lambda(\bar v_k - v_k) + c`: gravity
    along the flight direction, relaxation at rate :math:`\lambda` [1/s] to the trailing mean
    :math:`\bar v_k` of the measured speed, and a constant :math:`c` [m/s^2]; ``k_g`` [-].
    Fitted by :func:`fit_speed_dynamics` (least squares on the fit cycles); the default is
    the speed held.
    """

    gravity: float = 0.0
    relaxation: float = 0.0
    constant: float = 0.0
    n: int = 0

    def rate(
        self, th: NDArray[np.float64], ga: NDArray[np.float64], vk: NDArray[np.float64], vbar: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        r""":math:`\dot v_k` [m/s^2]."""
        return np.asarray(
            -self.gravity * G0 * np.cos(th) * np.cos(ga) + self.relaxation * (vbar - vk) + self.constant, dtype=float
        )


_A = NDArray[np.float64]
# rates(theta, phi, gamma, x, f) -> (v_k [m/s], L [m], gamma_dot [rad/s], x_dot); f: time since t0 in samples,
# x an extra state (the kite speed of the controller-side model, else unused)
_Rates = Callable[[_A, _A, _A, _A, float], tuple[_A, _A, _A, _A]]


def _at(x: _A, i0: NDArray[np.int64], f: float) -> _A:
    """``x`` linearly interpolated at sample ``i0 + f`` (``f`` >= 0)."""
    j = math.floor(f)
    w = f - j
    lo = x[i0 + j]
    if w == 0.0:
        return lo
    return np.asarray((1.0 - w) * lo + w * x[np.minimum(i0 + j + 1, x.size - 1)], dtype=float)


def _integrate(q0: tuple[_A, _A, _A], steps: int, dt: float, rates: _Rates, x0: _A | None = None) -> tuple[_A, _A, _A]:
    """RK4 of the kinematics and one extra state ``x`` (the kite speed) over ``steps`` intervals of ``dt`` [s]."""

    def f(y: tuple[_A, ...], t: float) -> tuple[_A, ...]:
        th, ph, ga, x = y
        vk, L, gd, xd = rates(th, ph, ga, x, t)
        s = vk / L
        return s * np.cos(ga), s * np.sin(ga) / np.cos(th), gd, xd

    y: tuple[_A, ...] = (*(np.array(a, dtype=float) for a in q0), np.zeros_like(q0[0]) if x0 is None else x0)
    h = 1.0 / _SUBSTEPS
    hs = h * dt
    for k in range(steps * _SUBSTEPS):
        t = k * h
        k1 = f(y, t)
        k2 = f(tuple(a + 0.5 * hs * d for a, d in zip(y, k1, strict=True)), t + 0.5 * h)
        k3 = f(tuple(a + 0.5 * hs * d for a, d in zip(y, k2, strict=True)), t + 0.5 * h)
        k4 = f(tuple(a + hs * d for a, d in zip(y, k3, strict=True)), t + h)
        y = tuple(a + hs / 6.0 * (p + 2 * q + 2 * r + e) for a, p, q, r, e in zip(y, k1, k2, k3, k4, strict=True))
    return y[0], y[1], y[2]


def _turn_law(lp: LawParams, va: _A, steer: _A, th: _A, ga: _A, vk: _A) -> _A:
    grav = G0 * np.cos(th) * np.sin(ga) / np.maximum(vk, _MIN_KITE_SPEED)
    return np.asarray(lp.gain * va * steer + lp.offset * va + lp.gravity * grav, dtype=float)


def _trailing_mean(x: _A, width: int) -> _A:
    """Mean of ``x`` over the ``width`` samples up to and including each sample (fewer at the start)."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(1, x.size + 1)
    lo = np.maximum(i - width, 0)
    return np.asarray((c[i] - c[lo]) / (i - lo), dtype=float)


def fit_speed_dynamics(
    cycles: Sequence[FlightCycle], phase: str, config: ValidateConfig | None = None
) -> SpeedDynamics:
    r"""Least-squares fit of :class:`SpeedDynamics` to the central-difference :math:`\dot v_k` of ``phase`` samples."""
    cfg = config or ValidateConfig()
    X, y = [], []
    for c in cycles:
        n_mean = max(1, round(cfg.speed_mean_window_s / c.dt))
        m = c.mask(phase).copy()
        m[:n_mean] = False
        vbar = _trailing_mean(c.kite_speed, n_mean)
        X.append(np.column_stack([-G0 * np.cos(c.theta) * np.cos(c.gamma), vbar - c.kite_speed, np.ones(c.n)])[m])
        y.append(np.gradient(c.kite_speed, c.t)[m])
    A = np.concatenate(X) if X else np.zeros((0, 3))
    b = np.concatenate(y) if y else np.zeros(0)
    ok = np.all(np.isfinite(A), axis=1) & np.isfinite(b)
    if int(ok.sum()) < 3:
        raise ConfigurationError(f"fitting the speed dynamics needs >= 3 {phase} samples, got {int(ok.sum())}")
    beta, *_ = np.linalg.lstsq(A[ok], b[ok], rcond=None)
    return SpeedDynamics(float(beta[0]), float(beta[1]), float(beta[2]), int(ok.sum()))


def predict(
    cycle: FlightCycle,
    starts: NDArray[np.int64],
    steps: int,
    model: str,
    lp: LawParams,
    config: ValidateConfig | None = None,
    *,
    reference_height: float = REFERENCE_HEIGHT,
    speed_dynamics: SpeedDynamics | None = None,
) -> tuple[_A, _A, _A]:
    """Predicted ``(theta, phi, gamma)`` [rad] ``steps`` samples after each start index of ``cycle`` with ``model``.

    ``starts`` must leave ``steps`` samples after them (and, for ``controller-side``, the speed
    window before them). ``speed_dynamics`` is the speed model of ``controller-side`` (default:
    the speed held).
    """
    cfg = config or ValidateConfig()
    if model not in MODELS:
        raise ConfigurationError(f"model must be one of {list(MODELS)}, got {model!r}")
    i0 = np.asarray(starts, dtype=np.int64)
    if model == "point-mass":
        return predict_point_mass(cycle, i0, steps, cfg.point_mass, window_s=cfg.point_mass_wind_window_s)
    if model == "constant-velocity":
        return _constant_velocity(cycle, i0, steps)
    start = _Start(cycle, i0, lp, reference_height)
    if model == "controller-side":
        rates = _controller_side(start, cfg, speed_dynamics or SpeedDynamics())
        return _integrate(start.q0, steps, cycle.dt, rates, np.array(start.vk0, dtype=float))
    return _integrate(start.q0, steps, cycle.dt, _kinematic_rates(start, model))


class _Start:
    """What the kinematic models take from the cycle at the start indices ``i0`` (and the laws ``lp``)."""

    def __init__(self, cycle: FlightCycle, i0: NDArray[np.int64], lp: LawParams, reference_height: float) -> None:
        self.cycle, self.i0, self.lp, self.reference_height = cycle, i0, lp, reference_height
        self.dt = cycle.dt
        self.q0 = (cycle.theta[i0], cycle.phi[i0], cycle.gamma[i0])
        self.L0, self.z0 = cycle.tether_length[i0], cycle.reel_rate[i0]
        self.vk0, self.va0 = cycle.kite_speed[i0], cycle.airspeed[i0]
        shift = v.samples("dead_time", lp.dead_time, self.dt, exact=False, signed=True)
        self.steer = delayed(cycle.steering_set, shift)  # commanded steering reaching the kite at each sample
        self.gamma_u = np.unwrap(cycle.gamma)
        self.rate = np.gradient(self.gamma_u, cycle.t)  # central differences: oracle rows only
        self.w0 = cycle.wind[i0]
        self.zero = np.zeros_like(self.vk0)

    def L_ext(self, f: float) -> _A:
        """The tether length extrapolated from ``t0`` with the reel rate at ``t0`` [m]."""
        return np.asarray(self.L0 + self.z0 * f * self.dt, dtype=float)

    def paper_vk(self, th: _A, ph: _A, ga: _A, f: float) -> _A:
        """The paper's kite speed [m/s] in the ground wind at ``t0`` scaled to the predicted height."""
        lp = self.lp
        L = self.L_ext(f)
        h = np.maximum(L * np.sin(th), self.reference_height)
        scale = (h / self.reference_height) ** lp.shear_exponent
        s = speed((th, ph, ga), (self.w0[:, 0] * scale, self.w0[:, 1] * scale), lp.glide_ratio, L, self.z0)
        return np.asarray(s * L, dtype=float)


def _kinematic_rates(st: _Start, model: str) -> _Rates:
    """The rates of the models that integrate the kinematics without an extra state."""
    c, i0, lp, zero = st.cycle, st.i0, st.lp, st.zero
    if model == "true-speed-floor":

        def rates(th: _A, ph: _A, ga: _A, x: _A, f: float) -> tuple[_A, _A, _A, _A]:
            return _at(c.kite_speed, i0, f), _at(c.tether_length, i0, f), _at(st.rate, i0, f), zero

    elif model == "paper-full-measured-rate":

        def rates(th: _A, ph: _A, ga: _A, x: _A, f: float) -> tuple[_A, _A, _A, _A]:
            return st.paper_vk(th, ph, ga, f), st.L_ext(f), _at(st.rate, i0, f), zero

    elif model == "paper-full":

        def rates(th: _A, ph: _A, ga: _A, x: _A, f: float) -> tuple[_A, _A, _A, _A]:
            vk = st.paper_vk(th, ph, ga, f)
            return vk, st.L_ext(f), _turn_law(lp, st.va0, _at(st.steer, i0, f), th, ga, vk), zero

    elif model == "paper-sampled-measured-rate":

        def rates(th: _A, ph: _A, ga: _A, x: _A, f: float) -> tuple[_A, _A, _A, _A]:
            return st.vk0, st.L_ext(f), _at(st.rate, i0, f), zero

    else:  # identified-turn

        def rates(th: _A, ph: _A, ga: _A, x: _A, f: float) -> tuple[_A, _A, _A, _A]:
            return st.vk0, st.L_ext(f), _turn_law(lp, st.va0, _at(st.steer, i0, f), th, ga, st.vk0), zero

    return rates


def _controller_side(st: _Start, cfg: ValidateConfig, sd: SpeedDynamics) -> _Rates:
    """The rates of ``controller-side``: the kite speed is the extra state, driven by ``sd``."""
    c, i0, lp, dt = st.cycle, st.i0, st.lp, st.dt
    va0, vk0, steer, gamma_u = st.va0, st.vk0, st.steer, st.gamma_u
    n_mean = max(1, round(cfg.speed_mean_window_s / dt))
    if np.any(i0 < 1):
        raise ConfigurationError("controller-side needs a past sample before every start index")
    vbar = _trailing_mean(c.kite_speed, n_mean)[i0]
    # the law's residual at t0 from the past only: backward difference of the heading at t0 - dt/2
    back = (gamma_u[i0] - gamma_u[i0 - 1]) / dt
    law_past = _turn_law(
        lp,
        0.5 * (va0 + c.airspeed[i0 - 1]),
        0.5 * (steer[i0] + steer[i0 - 1]),
        0.5 * (c.theta[i0] + c.theta[i0 - 1]),
        0.5 * (gamma_u[i0] + gamma_u[i0 - 1]),
        0.5 * (vk0 + c.kite_speed[i0 - 1]),
    )
    resid = np.where(np.isfinite(back - law_past), back - law_past, 0.0)
    tau_r = cfg.residual_decay_s
    ratio = va0 / np.maximum(vk0, _MIN_KITE_SPEED)

    def rates(th: _A, ph: _A, ga: _A, x: _A, f: float) -> tuple[_A, _A, _A, _A]:
        vk = np.maximum(x, 0.0)
        gd = _turn_law(lp, ratio * vk, _at(steer, i0, f), th, ga, vk) + resid * math.exp(-f * dt / tau_r)
        return vk, st.L_ext(f), gd, sd.rate(th, ga, vk, vbar)

    return rates


def _constant_velocity(cycle: FlightCycle, i0: NDArray[np.int64], steps: int) -> tuple[_A, _A, _A]:
    """The measured ``(theta_dot, phi_dot)`` at ``t0`` held; the heading of that velocity at the end."""
    th_dot, ph_dot = cycle.theta_dot[i0], cycle.phi_dot[i0]
    T = steps * cycle.dt
    th = cycle.theta[i0] + th_dot * T
    ph = cycle.phi[i0] + ph_dot * T
    return th, ph, np.arctan2(ph_dot * np.cos(th), th_dot)


def position_error(th1: _A, ph1: _A, th2: _A, ph2: _A) -> _A:
    """Angle [rad] between the unit vectors of ``(th1, ph1)`` and ``(th2, ph2)`` (elevation, azimuth)."""

    def unit(th: _A, ph: _A) -> _A:
        return np.stack([np.cos(th) * np.cos(ph), np.cos(th) * np.sin(ph), np.sin(th)], axis=-1)

    p, q = unit(th1, ph1), unit(th2, ph2)
    cross = np.linalg.norm(np.cross(p, q), axis=-1)
    return np.asarray(np.arctan2(cross, np.sum(p * q, axis=-1)), dtype=float)
