"""Run state shared by the library's Kalman filters (:mod:`.estimators`, :mod:`.dynamic_estimator`).

The EKF with an RK4 transition (filterpy), the dead-time buffer of the steering command, the
check of the sample time, the low-passed wind direction and the restart counter.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any, ClassVar

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigurationError
from .estimator_config import FilterUpdate


def _make_ekf(dim_x: int, transition: ca.Function) -> Any:
    """filterpy's EKF whose prediction goes through the RK4 map and its Jacobian.

    filterpy is an optional dependency (the ``realistic`` extra): imported here, so that
    ``import kitempfc`` works without it, and a missing install is a clear error.
    """
    try:
        from filterpy.kalman import ExtendedKalmanFilter
    except ImportError as exc:  # pragma: no cover - the test environment has the extra
        raise ConfigurationError(
            "KalmanEstimator needs filterpy (pip install 'kitempfc[realistic]'), which is not installed"
        ) from exc

    class _EKF(ExtendedKalmanFilter):
        def predict_x(self, u: Any = 0) -> None:
            """``x <- f(x, p)`` and ``F <- df/dx`` at the prior, ``u`` being the parameter vector ``p``."""
            x_next, jac = transition(self.x, u)
            self.x: NDArray[np.float64] = np.asarray(x_next, dtype=float).reshape(-1)
            self.F = np.asarray(jac, dtype=float)

    return _EKF(dim_x=dim_x, dim_z=3)


def _reading(name: str, value: object, unit: str) -> float:
    """A measured number as a float (NaN and infinities allowed: no value this sample)."""
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be a real number in {unit} (NaN: not measured), got {value!r}") from exc


def _rk4(rhs: Callable[[Any], Any], x: Any, h: Any, substeps: int) -> Any:
    """``substeps`` classical RK4 steps of ``dx/dt = rhs(x)`` over ``h`` [s] (symbolic: the filters' transition)."""
    step = h / substeps
    xk = x
    for _ in range(substeps):
        k1 = rhs(xk)
        k2 = rhs(xk + step / 2 * k1)
        k3 = rhs(xk + step / 2 * k2)
        k4 = rhs(xk + step * k3)
        xk = xk + step / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return xk


def _finite_or_none(x: NDArray[np.float64]) -> NDArray[np.float64] | None:
    x = np.asarray(x, dtype=float).reshape(-1)
    return x if np.all(np.isfinite(x)) else None


def _no_update(t: float) -> FilterUpdate:
    """The record of a sample without a measurement update (the filter started, or nothing measured)."""
    return FilterUpdate(t, (), np.zeros(0), np.zeros((0, 0)), math.nan)


class _KalmanRun:
    """Run state of a Kalman filter, a frozen dataclass with ``config`` (``dt``, ``delay_samples``,
    ``initial_wind_direction``, ``direction_time_constant``, ``tether_length``); kept in ``_run``.
    """

    config: Any
    _run: dict[str, Any]
    #: Name of the steering entry of the command, for errors.
    _steering_name: ClassVar[str] = "u_gamma"
    #: Whether the first measured wind direction replaces the initial one (else it is low-passed from it).
    _snap_first_direction: ClassVar[bool] = True

    def _new_run(self, **extra: Any) -> None:
        """A fresh run state: no filter, the command buffer of the dead time filled with zeros."""
        cfg = self.config
        run = {
            "kf": None,
            "t": math.nan,
            "pending": deque([0.0] * cfg.delay_samples),
            "dir": np.array([math.cos(cfg.initial_wind_direction), math.sin(cfg.initial_wind_direction)]),
            "dir_seen": False,
            "L": cfg.tether_length,
            "z": 0.0,
            "resets": 0,
            "update": _no_update(math.nan),
        }
        object.__setattr__(self, "_run", {**run, **extra})

    @property
    def resets(self) -> int:
        """Restarts of a diverged filter (non-finite state or covariance) since :meth:`reset`."""
        return int(self._run["resets"])

    @property
    def last_update(self) -> FilterUpdate:
        """The measurement update of the latest sample."""
        update: FilterUpdate = self._run["update"]
        return update

    @property
    def wind_direction(self) -> float:
        """The low-passed wind direction ``psi`` [rad] (towards which the wind blows, from x)."""
        d = self._run["dir"]
        return math.atan2(float(d[1]), float(d[0]))

    def _acting(self, command: NDArray[np.float64] | None) -> float:
        """The steering entry of the command that acts over the coming sample (``dead_time`` ago; 0 before)."""
        steer = 0.0
        if command is not None:
            c = np.asarray(command, dtype=float).reshape(-1)
            if c.size != 2 or not np.all(np.isfinite(c)):
                raise ConfigurationError(
                    f"command must be two finite numbers (u_tau, {self._steering_name}), got {command!r}"
                )
            steer = float(c[1])
        if self.config.delay_samples:
            self._run["pending"].append(steer)
            return float(self._run["pending"].popleft())
        return steer

    def _check_gap(self, t: float) -> None:
        """Refuse a measurement at ``t`` [s] that is not ``dt`` after the previous one."""
        run, dt = self._run, self.config.dt
        gap = t - run["t"]
        if abs(gap - dt) > 1e-6 * dt:
            raise ConfigurationError(
                f"measurements must arrive every dt = {dt} s (the estimator's sample time), "
                f"got {gap!r} s between t = {run['t']!r} and t = {t!r}"
            )

    def _healthy(self, kf: Any) -> bool:
        return bool(np.all(np.isfinite(kf.x)) and np.all(np.isfinite(kf.P)) and np.all(np.diag(kf.P) >= 0.0))

    def _wind_direction_update(self, wind: NDArray[np.float64]) -> None:
        """Low-pass the unit vector of the measured ground wind (a circular mean, no wrap issue)."""
        run = self._run
        if wind.shape != (2,) or not np.all(np.isfinite(wind)):
            return
        norm = float(np.hypot(wind[0], wind[1]))
        if norm < 1e-6:  # no direction in a calm
            return
        unit = wind / norm
        tc = self.config.direction_time_constant
        if (self._snap_first_direction and not run["dir_seen"]) or tc == 0.0:
            d = unit
        else:
            alpha = self.config.dt / (tc + self.config.dt)
            d = (1.0 - alpha) * run["dir"] + alpha * unit
            n = float(np.hypot(d[0], d[1]))
            d = unit if n < 1e-9 else d / n
        run["dir"], run["dir_seen"] = d, True
