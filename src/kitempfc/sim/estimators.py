r"""State and wind estimation for the closed loop: an extended Kalman filter (``docs/estimation.md``).

:class:`KalmanEstimator` is an :class:`~kitempfc.sim.interfaces.Estimator`: from noisy,
possibly incomplete measurements of ``(theta, phi, gamma)`` (and, if fitted, the airspeed and
the ground wind direction) it estimates the kite state and the *effective* wind speed at the
kite, which the controller is never told.

Filter state (``n = 4``, or 5 with the turn-rate bias)::

    x = (theta, phi, gamma, w [, b])

``w`` [m/s] is the wind speed that, put into the controller's speed law with the controller's
glide ratio ``E`` (:attr:`KalmanEstimatorConfig.glide_ratio`), reproduces the kite's speed;
``b`` [rad/s] an additive bias of the turn rate. Process model: the kinematic model of
:mod:`kitempfc.system.model` integrated over one sample ``dt`` with classical RK4
(:attr:`~KalmanEstimatorConfig.substeps` sub-steps) under the heading-rate command that acts on
the kite over that sample (the controller's command ``dead_time / dt`` samples earlier, kept
in a buffer), the wind vector ``w (cos psi, sin psi)`` with ``psi`` the low-passed direction of
the measured ground wind, the measured tether length and reel rate; ``w`` and ``b`` are random
walks. Discrete process noise ``Q_d = diag(q_i^2) dt`` from the spectral densities ``q_i`` of
the configuration. The covariance is propagated with the Jacobian of the RK4 map (CasADi,
exact) and updated in Joseph form by :class:`filterpy.kalman.ExtendedKalmanFilter`.

Measurements: the finite entries of ``q`` (rows with NaN are dropped for this sample: a
dropout), the heading innovation wrapped to ``(-pi, pi]``; the airspeed, when finite, through
the model's apparent wind ``|v_w - v_kite|`` at the kite. The estimate handed to the
controller is always finite and inside Q: ``theta`` is clipped to
``[margin, pi/2 - margin]`` and ``phi`` to ``[-pi/2 + margin, pi/2 - margin]``
(:attr:`~KalmanEstimatorConfig.q_margin`), the filter state too (a projection onto the
state space; the model's ``1/cos(theta)`` needs it), and ``w >= 0``. A filter whose state or
covariance is no longer finite (or whose innovation covariance cannot be inverted) is restarted
from the measurement and the initial covariance; :attr:`KalmanEstimator.resets` counts these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.model import dynamics, speed, wind_components, wrap_angle
from .estimator_config import CHANNELS, FilterUpdate, KalmanEstimatorConfig, model_airspeed
from .interfaces import Estimate, Measurement
from .kalman_run import _finite_or_none, _KalmanRun, _make_ekf, _no_update, _reading, _rk4

__all__ = ["FilterUpdate", "KalmanEstimator", "KalmanEstimatorConfig", "model_airspeed"]


_AIRSPEED = CHANNELS.index("airspeed")
_GAMMA = CHANNELS.index("gamma")


def _build_functions(cfg: KalmanEstimatorConfig) -> tuple[ca.Function, ca.Function]:
    """The RK4 transition ``(x, p) -> (x+, dx+/dx)`` and the airspeed ``(x, p) -> (a, da/dx)``.

    ``p = (u_gamma [rad/s], psi [rad], L [m], z [m/s], dt [s])``.
    """
    n = cfg.state_dim
    x = ca.SX.sym("x", n)
    p = ca.SX.sym("p", 5)
    u, psi, length, z, h = p[0], p[1], p[2], p[3], p[4]
    E = cfg.glide_ratio

    def rhs(xx: Any) -> Any:
        wind = ca.vertcat(xx[3] * ca.cos(psi), xx[3] * ca.sin(psi))
        s = speed(xx[0:3], wind, E, length, z)
        turn = u + xx[4] if n == 5 else u
        return ca.vertcat(dynamics(xx[0:3], turn, s), ca.SX.zeros(n - 3))

    xk = _rk4(rhs, x, h, cfg.substeps)
    transition = ca.Function("est_transition", [x, p], [xk, ca.jacobian(xk, x)])

    theta, phi, gamma = x[0], x[1], x[2]
    wind = ca.vertcat(x[3] * ca.cos(psi), x[3] * ca.sin(psi))
    w_n, w_e, w_r = wind_components(theta, phi, wind)
    radial = w_r - z
    along = -E * radial  # apparent wind along the heading: w_N cos + w_E sin - L s
    cross = -w_n * ca.sin(gamma) + w_e * ca.cos(gamma)
    airspeed = ca.sqrt(along**2 + cross**2 + radial**2 + 1e-12)
    airspeed_fn = ca.Function("est_airspeed", [x, p], [airspeed, ca.jacobian(airspeed, x)])
    return transition, airspeed_fn


@dataclass(frozen=True)
class KalmanEstimator(_KalmanRun):
    """Extended Kalman filter of ``(theta, phi, gamma)`` and the effective wind speed; an ``Estimator``.

    Parameters
    ----------
    config : KalmanEstimatorConfig
        Noise, initial guess, sample time, glide ratio, dead time (frozen, validated).

    The field is the configuration (compared, hashed); the filter's run state is rebuilt by
    :meth:`reset`, which :func:`~kitempfc.sim.simulate.simulate` calls at the start of each
    run. Besides :meth:`estimate`, the run state can be read: :attr:`state`,
    :attr:`covariance`, :attr:`last_update`, :attr:`resets`, :attr:`wind_direction`.
    """

    config: KalmanEstimatorConfig = field(default_factory=KalmanEstimatorConfig)
    _transition: ca.Function = field(init=False, repr=False, compare=False)
    _airspeed: ca.Function = field(init=False, repr=False, compare=False)
    _run: dict[str, Any] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.config, KalmanEstimatorConfig):
            raise ConfigurationError(f"KalmanEstimator config must be a KalmanEstimatorConfig, got {self.config!r}")
        transition, airspeed = _build_functions(self.config)
        object.__setattr__(self, "_transition", transition)
        object.__setattr__(self, "_airspeed", airspeed)
        self.reset()

    # ------------------------------------------------------------ run state
    def reset(self) -> None:
        """Forget the filter: the next measurement initialises it."""
        self._new_run()

    @property
    def state(self) -> NDArray[np.float64]:
        """Filter state ``(theta, phi, gamma, w[, b])`` after the latest sample (a copy; NaN before the first)."""
        kf = self._run["kf"]
        return np.full(self.config.state_dim, math.nan) if kf is None else np.array(kf.x, dtype=float)

    @property
    def covariance(self) -> NDArray[np.float64]:
        """Filter covariance ``P`` after the latest sample (a copy; NaN before the first)."""
        kf = self._run["kf"]
        n = self.config.state_dim
        return np.full((n, n), math.nan) if kf is None else np.array(kf.P, dtype=float)

    # ------------------------------------------------------------- helpers
    def _initial_covariance(self, measured: NDArray[np.bool_]) -> NDArray[np.float64]:
        """``P0``: the measurement variance for the entries started from the measurement, else the initial one."""
        cfg = self.config
        start = np.where(measured, cfg.measurement_sigmas, cfg.initial_sigmas)
        sig = [*start.tolist(), cfg.initial_sigma_wind]
        if cfg.estimate_turn_bias:
            sig.append(cfg.initial_sigma_bias)
        return np.diag(np.square(sig))

    def _start(self, q: NDArray[np.float64], previous: NDArray[np.float64] | None) -> Any:
        """A filter started at the measured entries of ``q``, the others from ``previous`` (the
        last finite state) or mid-Q; the wind from the initial guess, the bias at 0."""
        cfg = self.config
        kf = _make_ekf(cfg.state_dim, self._transition)
        fallback = np.array([math.pi / 4, 0.0, 0.0])
        if previous is not None and np.all(np.isfinite(previous[:3])):
            fallback = previous[:3]
        wind, bias = cfg.initial_wind_speed, 0.0
        x = np.where(np.isfinite(q), q, fallback)
        state = [x[0], x[1], x[2], wind] + ([bias] if cfg.estimate_turn_bias else [])
        kf.x = self._project(np.array(state, dtype=float))
        kf.P = self._initial_covariance(np.isfinite(q))
        dens = [*cfg.process_densities, cfg.process_wind] + ([cfg.process_bias] if cfg.estimate_turn_bias else [])
        kf.Q = np.diag(np.square(dens)) * cfg.dt
        return kf

    def _project(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Clip ``theta``, ``phi`` into Q with the margin and ``w`` to >= 0."""
        m = self.config.q_margin
        x[0] = min(max(x[0], m), math.pi / 2 - m)
        x[1] = min(max(x[1], -math.pi / 2 + m), math.pi / 2 - m)
        x[3] = max(x[3], 0.0)
        return x

    def _params(self, u_gamma: float) -> NDArray[np.float64]:
        run = self._run
        return np.array([u_gamma, self.wind_direction, run["L"], run["z"], self.config.dt])

    # ----------------------------------------------------------- the filter
    def estimate(self, measurement: Measurement, *, command: NDArray[np.float64] | None) -> Estimate:
        """Predict with the command acting over the last sample, update with the valid measurements.

        Raises
        ------
        ConfigurationError
            If the measurement is malformed (``q`` not 3 numbers, a non-finite time), the time
            since the previous measurement is not the configured ``dt``, or ``command`` is not
            two finite numbers.
        """
        run = self._run
        m = measurement
        t = v.finite("measurement time t", m.t, unit="s")
        try:
            q = np.asarray(m.q, dtype=float).reshape(-1)
            wind = np.asarray(m.wind, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"measurement q and wind must be real arrays, got {m.q!r}, {m.wind!r}") from exc
        if q.size != 3:
            raise ConfigurationError(f"measurement q must have 3 entries (theta, phi, gamma), got {q.size}")
        acting = self._acting(command)
        kf: Any = run["kf"]
        if kf is not None:
            self._check_gap(t)
            # predict over the past sample with its inputs (direction, L, z of the previous sample)
            kf.predict(u=self._params(acting))
            kf.x = self._project(kf.x)
        run["t"] = t
        self._wind_direction_update(wind)
        length, reel = _reading("measurement L", m.L, "m"), _reading("measurement z", m.z, "m/s")
        if math.isfinite(length) and length > 0.0:
            run["L"] = length
        if math.isfinite(reel):
            run["z"] = reel

        if kf is None or not self._healthy(kf):
            if kf is not None:
                run["resets"] += 1
            kf = self._start(q, None if kf is None else _finite_or_none(kf.x))
            run["kf"] = kf
            run["update"] = _no_update(t)
        else:
            self._update(kf, t, q, _reading("measurement airspeed", m.airspeed, "m/s"))
            if not self._healthy(kf):
                run["resets"] += 1
                kf = self._start(q, _finite_or_none(kf.x_prior))
                run["kf"] = kf
        x = kf.x
        w = float(x[3])
        return Estimate(
            np.array([x[0], x[1], x[2]], dtype=float),
            float(run["L"]),
            float(run["z"]),
            w * run["dir"].copy(),
        )

    def _update(self, kf: Any, t: float, q: NDArray[np.float64], airspeed: float) -> None:
        """Joseph-form update with the valid rows; the heading innovation wrapped."""
        cfg = self.config
        n = cfg.state_dim
        rows = [i for i in range(3) if math.isfinite(q[i])]
        z = [float(q[i]) for i in rows]
        hx = [float(kf.x[i]) for i in rows]
        H = np.zeros((len(rows), n))
        for r, i in enumerate(rows):
            H[r, i] = 1.0
        sig = [cfg.measurement_sigmas[i] for i in rows]
        if math.isfinite(airspeed):
            a, da = self._airspeed(kf.x, self._params(0.0))
            rows.append(_AIRSPEED)
            z.append(airspeed)
            hx.append(float(a))
            H = np.vstack([H, np.asarray(da, dtype=float).reshape(1, n)])
            sig.append(cfg.sigma_airspeed)
        if not rows:
            self._run["update"] = _no_update(t)
            return
        wrap_row = rows.index(_GAMMA) if _GAMMA in rows else -1

        def residual(zz: NDArray[np.float64], pred: NDArray[np.float64]) -> NDArray[np.float64]:
            y = np.asarray(zz, dtype=float) - np.asarray(pred, dtype=float)
            if wrap_row >= 0:
                y[wrap_row] = wrap_angle(float(y[wrap_row]))
            return y

        R = np.diag(np.square(sig))
        h_arr, hx_arr = H, np.array(hx)
        try:
            kf.update(np.array(z), lambda _x: h_arr, lambda _x: hx_arr, R=R, residual=residual)
        except np.linalg.LinAlgError:
            kf.x = np.full(n, math.nan)  # marks the filter for a restart
            return
        kf.x = self._project(np.asarray(kf.x, dtype=float).reshape(-1))
        y = np.asarray(kf.y, dtype=float).reshape(-1)
        S = np.asarray(kf.S, dtype=float)
        nis = float(y @ np.asarray(kf.SI, dtype=float) @ y)
        self._run["update"] = FilterUpdate(t, tuple(rows), y, S, nis)
