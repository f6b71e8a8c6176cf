r"""An extended Kalman filter for the dynamic steering model: state, actual steering, speed and wind.

:class:`DynamicKalmanEstimator` is an :class:`~kitempfc.sim.interfaces.Estimator` for controllers
that predict with :class:`~kitempfc.ocp.dynamic_steering.DynamicSteeringModel`. Filter state::

    x = (theta, phi, chi, u, delta, w)

the air-relative heading ``chi`` [rad] and speed ``u`` [m/s] of the model, the actual steering
``delta`` [-] and the effective wind speed ``w`` [m/s] at the kite along the low-passed direction
``psi`` of the ground anemometer (the wind vector ``w (cos psi, sin psi)``). Process model: the
dynamic steering model over one sample ``dt`` (classical RK4, :attr:`DynamicEstimatorConfig.substeps`
sub-steps) driven by the set steering that acts on the kite over that sample — the controller's
command ``dead_time`` earlier, kept in a buffer — with the measured tether length and reel rate;
``w`` is a random walk. Discrete process noise ``Q_d = diag(q_i^2) dt``.

Measurements (each when finite): ``theta``, ``phi``, the course ``gamma = atan2(v_E, v_N)`` (its
innovation wrapped), the kite speed over the ground ``|v_t|`` (a GPS) and the airspeed
``sqrt(u^2 + (w_r - z)^2)`` (a Pitot tube); the measured actual steering, if the sensor reports
it, replaces ``delta``. The output functions are differentiated exactly (CasADi). The estimate
handed to the controller carries the course, the kite speed and the actual steering besides
``(theta, phi)``, the wind vector, ``L`` and ``z``; it is always finite and inside Q (the state is
projected: ``theta``, ``phi`` inside Q with a margin, ``u >= 1 m/s``, ``|delta| <= 1``, ``w >= 0``).
A filter whose state or covariance is no longer finite is restarted from the measurement
(:attr:`DynamicKalmanEstimator.resets`). Consistency (NEES, NIS): ``tests/test_dynamic_estimator.py``
and ``docs/estimation.md``.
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
from ..ocp.dynamic_steering import GRAVITY, air_relative
from ..system.model import wind_components, wrap_angle
from .dynamic_estimator_config import ROWS, STATE, DynamicEstimatorConfig
from .estimator_config import FilterUpdate
from .interfaces import Estimate, Measurement
from .kalman_run import _finite_or_none, _KalmanRun, _make_ekf, _no_update, _reading, _rk4

__all__ = ["ROWS", "STATE", "DynamicEstimatorConfig", "DynamicKalmanEstimator"]


def _build_functions(cfg: DynamicEstimatorConfig) -> tuple[ca.Function, ca.Function]:
    """The RK4 transition ``(x, p) -> (x+, dx+/dx)`` and the outputs ``(x, p) -> (y, dy/dx)``.

    ``p = (delta_set, psi, L, z, dt)``; ``y = (theta, phi, gamma, kite speed, airspeed)``.
    """
    m = cfg.model
    E = cfg.glide_ratio
    x = ca.SX.sym("x", 6)
    p = ca.SX.sym("p", 5)
    dset, psi, length, z, h = p[0], p[1], p[2], p[3], p[4]

    def parts(xx: Any) -> tuple[Any, Any, Any, Any]:
        wind = ca.vertcat(xx[5] * ca.cos(psi), xx[5] * ca.sin(psi))
        w_n, w_e, w_r = wind_components(xx[0], xx[1], wind)
        return w_n, w_e, w_r - z, ca.sqrt(xx[3] * xx[3] + (w_r - z) ** 2 + 1e-12)

    def rhs(xx: Any) -> Any:
        w_n, w_e, W, va = parts(xx)
        theta, chi, u, delta = xx[0], xx[2], xx[3], xx[4]
        chi_dot = (
            m.turn_gain * va * delta
            + m.turn_offset * va
            + m.gravity_gain * GRAVITY * ca.cos(theta) * ca.sin(chi) / ca.fmax(u, m.min_speed)
        )
        u_dot = (
            (E * W - u) * va / m.speed_length
            - m.gravity_speed_gain * GRAVITY * ca.cos(theta) * ca.cos(chi)
            - m.turn_drag * (u * chi_dot) ** 2 / va
        )
        v_n = w_n + u * ca.cos(chi)
        v_e = w_e + u * ca.sin(chi)
        return ca.vertcat(
            v_n / length,
            v_e / (length * ca.cos(theta)),
            chi_dot,
            u_dot,
            (dset - delta) / m.time_constant,
            0.0,
        )

    xk = _rk4(rhs, x, h, cfg.substeps)
    transition = ca.Function("dyn_est_transition", [x, p], [xk, ca.jacobian(xk, x)])
    w_n, w_e, _, va = parts(x)
    v_n = w_n + x[3] * ca.cos(x[2])
    v_e = w_e + x[3] * ca.sin(x[2])
    y = ca.vertcat(x[0], x[1], ca.atan2(v_e, v_n), ca.sqrt(v_n * v_n + v_e * v_e + 1e-12), va)
    outputs = ca.Function("dyn_est_outputs", [x, p], [y, ca.jacobian(y, x)])
    return transition, outputs


@dataclass(frozen=True)
class DynamicKalmanEstimator(_KalmanRun):
    """Extended Kalman filter of the dynamic steering model's state and the effective wind; an ``Estimator``.

    The field is the configuration (compared, hashed); the filter's run state is rebuilt by
    :meth:`reset`. Besides :meth:`estimate`: :attr:`state`, :attr:`covariance`,
    :attr:`last_update` (its channels index :data:`ROWS`), :attr:`resets`, :attr:`wind_direction`.
    """

    _steering_name = "delta_set"
    _snap_first_direction = False

    config: DynamicEstimatorConfig = field(default_factory=DynamicEstimatorConfig)
    _transition: ca.Function = field(init=False, repr=False, compare=False)
    _outputs: ca.Function = field(init=False, repr=False, compare=False)
    _run: dict[str, Any] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.config, DynamicEstimatorConfig):
            raise ConfigurationError(
                f"DynamicKalmanEstimator config must be a DynamicEstimatorConfig, got {self.config!r}"
            )
        transition, outputs = _build_functions(self.config)
        object.__setattr__(self, "_transition", transition)
        object.__setattr__(self, "_outputs", outputs)
        self.reset()

    # ------------------------------------------------------------ run state
    def reset(self) -> None:
        """Forget the filter: the next measurement initialises it."""
        self._new_run(speed_seen=False)

    @property
    def state(self) -> NDArray[np.float64]:
        """Filter state ``(theta, phi, chi, u, delta, w)`` after the latest sample (a copy; NaN before the first)."""
        kf = self._run["kf"]
        return np.full(6, math.nan) if kf is None else np.array(kf.x, dtype=float)

    @property
    def covariance(self) -> NDArray[np.float64]:
        """Filter covariance after the latest sample (a copy; NaN before the first)."""
        kf = self._run["kf"]
        return np.full((6, 6), math.nan) if kf is None else np.array(kf.P, dtype=float)

    # ------------------------------------------------------------- helpers
    def _params(self, dset: float) -> NDArray[np.float64]:
        run = self._run
        return np.array([dset, self.wind_direction, run["L"], run["z"], self.config.dt])

    def _project(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        mrg = self.config.q_margin
        x[0] = min(max(x[0], mrg), math.pi / 2 - mrg)
        x[1] = min(max(x[1], -math.pi / 2 + mrg), math.pi / 2 - mrg)
        x[3] = max(x[3], 1.0)
        x[4] = min(max(x[4], -1.0), 1.0)
        x[5] = max(x[5], 0.0)
        return x

    def _start(self, m: _Reading, previous: NDArray[np.float64] | None) -> Any:
        """A filter started at the measurement (course and kite speed give ``chi``, ``u``), else ``previous``."""
        cfg = self.config
        kf = _make_ekf(6, self._transition)
        kf.dim_z = 5
        base = previous if previous is not None else np.array([math.pi / 4, 0.0, 0.0, 20.0, 0.0, 0.0])
        w = cfg.initial_wind_speed if previous is None else float(base[5])
        wind = w * self._run["dir"]
        q = m.q
        theta = q[0] if math.isfinite(q[0]) else base[0]
        phi = q[1] if math.isfinite(q[1]) else base[1]
        chi, u = float(base[2]), float(base[3])
        if math.isfinite(q[2]):
            w_n, w_e, w_r = wind_components(theta, phi, (float(wind[0]), float(wind[1])))
            vk = (
                m.kite_speed if math.isfinite(m.kite_speed) else cfg.glide_ratio * max(float(w_r) - self._run["z"], 1.0)
            )
            chi, u = air_relative((theta, phi, q[2]), vk, (float(w_n), float(w_e)))
        delta = m.steering if math.isfinite(m.steering) else (0.0 if previous is None else float(base[4]))
        kf.x = self._project(np.array([theta, phi, chi, u, delta, w], dtype=float))
        sig = list(cfg.initial_sigmas)
        for i in (0, 1):
            if math.isfinite(q[i]):
                sig[i] = cfg.sigma_q[i]
        kf.P = np.diag(np.square(sig))
        kf.Q = np.diag(np.square([*cfg.process_densities, cfg.process_wind])) * cfg.dt
        return kf

    # ----------------------------------------------------------- the filter
    def estimate(self, measurement: Measurement, *, command: NDArray[np.float64] | None) -> Estimate:
        """Predict with the set steering acting over the last sample, update with the valid measurements.

        Raises
        ------
        ConfigurationError
            If the measurement is malformed, the time since the previous one is not ``dt``, or
            ``command`` is not two finite numbers.
        """
        run = self._run
        m = _Reading.of(measurement)
        acting = self._acting(command)
        kf: Any = run["kf"]
        if kf is not None:
            self._check_gap(m.t)
            kf.predict(u=self._params(acting))
            kf.x = self._project(np.asarray(kf.x, dtype=float).reshape(-1))
        run["t"] = m.t
        self._wind_direction_update(m.wind)
        if math.isfinite(m.L) and m.L > 0.0:
            run["L"] = m.L
        if math.isfinite(m.z):
            run["z"] = m.z
        first_speed = math.isfinite(m.kite_speed) and math.isfinite(m.q[2]) and not run["speed_seen"]
        if kf is None or not self._healthy(kf) or first_speed:
            # started (or restarted) at the measurement; also at the first kite speed when the filter
            # had to start without one: its air-relative speed then came from the wind guess alone
            if kf is not None and not first_speed:
                run["resets"] += 1
            kf = self._start(m, None if kf is None else _finite_or_none(kf.x))
            run["kf"] = kf
            run["update"] = _no_update(m.t)
        else:
            self._update(kf, m)
            if not self._healthy(kf):
                run["resets"] += 1
                kf = self._start(m, _finite_or_none(kf.x_prior))
                run["kf"] = kf
        run["speed_seen"] = run["speed_seen"] or math.isfinite(m.kite_speed)
        return self._estimate(kf.x)

    def _estimate(self, x: NDArray[np.float64]) -> Estimate:
        run = self._run
        out, _ = self._outputs(x, self._params(0.0))
        y = np.asarray(out, dtype=float).reshape(-1)
        gamma = float(y[2]) if math.isfinite(float(y[2])) else float(x[2])
        kite_speed = float(y[3]) if math.isfinite(float(y[3])) and y[3] > 0 else math.nan
        return Estimate(
            np.array([x[0], x[1], gamma], dtype=float),
            float(run["L"]),
            float(run["z"]),
            float(x[5]) * run["dir"].copy(),
            kite_speed=kite_speed,
            steering=float(x[4]),
        )

    def _update(self, kf: Any, m: _Reading) -> None:
        """Joseph-form update with the valid rows; the course innovation wrapped."""
        cfg = self.config
        if math.isfinite(m.steering):  # a measured actual steering replaces the state's
            kf.x[4] = m.steering
        values = (m.q[0], m.q[1], m.q[2], m.kite_speed, m.airspeed)
        sigmas = (*cfg.sigma_q, cfg.sigma_kite_speed, cfg.sigma_airspeed)
        rows = [i for i, val in enumerate(values) if math.isfinite(val)]
        if not rows:
            self._run["update"] = _no_update(m.t)
            return
        y_all, jac = self._outputs(kf.x, self._params(0.0))
        hx = np.asarray(y_all, dtype=float).reshape(-1)[rows]
        H = np.asarray(jac, dtype=float)[rows]
        z = np.array([values[i] for i in rows], dtype=float)
        wrap_row = rows.index(2) if 2 in rows else -1

        def residual(zz: NDArray[np.float64], pred: NDArray[np.float64]) -> NDArray[np.float64]:
            res = np.asarray(zz, dtype=float) - np.asarray(pred, dtype=float)
            if wrap_row >= 0:
                res[wrap_row] = wrap_angle(float(res[wrap_row]))
            return res

        R = np.diag(np.square([sigmas[i] for i in rows]))
        kf.dim_z = len(rows)
        try:
            kf.update(z, lambda _x: H, lambda _x: hx, R=R, residual=residual)
        except np.linalg.LinAlgError:
            kf.x = np.full(6, math.nan)
            return
        kf.x = self._project(np.asarray(kf.x, dtype=float).reshape(-1))
        y = np.asarray(kf.y, dtype=float).reshape(-1)
        S = np.asarray(kf.S, dtype=float)
        nis = float(y @ np.asarray(kf.SI, dtype=float) @ y)
        self._run["update"] = FilterUpdate(m.t, tuple(rows), y, S, nis)


@dataclass(frozen=True)
class _Reading:
    """A validated measurement: NaN where a channel has no value."""

    t: float
    q: NDArray[np.float64]
    L: float
    z: float
    wind: NDArray[np.float64]
    airspeed: float
    kite_speed: float
    steering: float

    @staticmethod
    def of(m: Measurement) -> _Reading:
        t = v.finite("measurement time t", m.t, unit="s")
        try:
            q = np.asarray(m.q, dtype=float).reshape(-1)
            wind = np.asarray(m.wind, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(f"measurement q and wind must be real arrays, got {m.q!r}, {m.wind!r}") from exc
        if q.size != 3:
            raise ConfigurationError(f"measurement q must have 3 entries (theta, phi, gamma), got {q.size}")
        return _Reading(
            t=t,
            q=q,
            L=_reading("measurement L", m.L, "m"),
            z=_reading("measurement z", m.z, "m/s"),
            wind=wind,
            airspeed=_reading("measurement airspeed", m.airspeed, "m/s"),
            kite_speed=_reading("measurement kite_speed", m.kite_speed, "m/s"),
            steering=_reading("measurement steering", m.steering, "-"),
        )
