r"""A controller that follows the convergence vector field of problem (11).

:class:`FieldController` turns the field ``v(q, tau) = F w*`` of
:func:`kitempfc.control.field.convergence_field` into inputs:

* **Steering.** The kite's heading is a state, so it is steered towards the
  field's direction ``gamma_d = atan2(cos(theta) v_phi, v_theta)``. Two laws:

  ``steering="feedforward"`` -- the field's own heading rate plus feedback,

  .. math:: u_\gamma = v_3 + k_\gamma\,\operatorname{wrap}(\gamma_d-\gamma);

  when ``gamma = gamma_d`` and ``k_gamma = 0`` this is the paper's
  ``u_gamma = e_3 v`` and the model velocity equals ``v`` (Proposition 6's
  hypothesis). Used for the continuous-time Proposition 6 check.

  ``steering="predictive"`` (default) -- sampled-data dead-beat: the field is
  evaluated again at the state predicted one sample ahead (Euler step with
  the feed-forward input), and ``u_gamma = wrap(gamma_d(q+) - gamma)/dt``, so
  the heading reaches the field direction at the end of the sample. This
  halves the residual error of the zero-order hold at ``dt = 0.1 s`` (RMS
  0.0025 vs 0.0048 rad on the lemniscate) at the price of a second field
  evaluation.

  Both are clipped to ``|u_gamma| <= u_gamma_max``.
* **Virtual point.** The field is evaluated at the ``Q_f``-closest path
  point ``tau*(q)`` (a local minimiser of ``V_T(q, tau)`` near the current
  ``tau``, i.e. a point of the set ``H(q)`` of §4.1, where
  ``e^T Q_f m = 0``). Evaluating it at a lagging ``tau`` with
  ``e^T Q_f m > 0`` is harmful: (11b) does not see the virtual point's
  motion, so it then forbids moving forward along ``m`` and, as
  ``e -> 0``, the field flips to ``w_1 < 0`` (flying backwards). Since
  ``v = w_1 m + w_2 e``, the field moves the projection at the rate ``w_1``;
  the virtual point gets it as feed-forward plus a correction towards
  ``tau*``,

  .. math:: u_\tau = \max\bigl(0,\ w_1 + k_\tau(\tau^*-\tau)\bigr),

  with ``k_tau = 1/dt`` by default (dead-beat at the sampling rate). On the
  path ``w_1 = s/||m||_S``, the nominal rate. With ``tau = tau*`` one has
  ``dV_T/dt = e^T Q_f q_dot`` (the ``tau`` term vanishes), which is what
  Proposition 6 bounds.
* **No field.** Where (11) has no solution (kite too slow for the demanded
  decrease), the maximum-decrease direction ``w = argmin g^T w`` subject to
  ``w^T H w = s^2`` is used instead (best achievable decrease of ``V_T``).

Inputs are always finite, ``u_tau >= 0`` and ``|u_gamma| <= u_gamma_max``.

The class duck-types :class:`~kitempfc.control.mpfc.MPFController` as used by
:func:`~kitempfc.sim.simulate.simulate` (``config``, ``kite``, ``reset``,
``set_path``, ``step``) and implements the
:class:`~kitempfc.control.mpfc.FallbackPolicy` protocol (``__call__``), so it can
also serve as the MPC's fallback::

    field = FieldController(path)
    mpc = MPFController(path, fallback=field)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as val
from ..errors import ConfigurationError
from ..ocp import MPFCConfig
from ..system.model import KiteParameters, check_state, dynamics, wrap_angle
from ..system.paths import Path, path_error
from .field import FieldResult, convergence_field
from .interface import HeadingRateCommand, require_path
from .types import PlanDiagnostics, StepResult

__all__ = ["FieldController", "FieldInput"]


@dataclass(frozen=True)
class FieldInput:
    """Input computed by the field law, with diagnostics.

    Attributes
    ----------
    u : ndarray (2,)
        ``(u_tau [1/s], u_gamma [rad/s])``, finite and within bounds.
    field : FieldResult
        The field at the point.
    mode : str
        ``"field"`` or ``"max-decrease"`` (field does not exist).
    heading_target : float
        ``gamma_d`` [rad].
    tau_star : float
        Path parameter ``tau*`` at which the field was evaluated.
    """

    u: NDArray[np.float64]
    field: FieldResult
    mode: str
    heading_target: float
    tau_star: float


class FieldController(HeadingRateCommand):
    """Vector-field path-following controller (baseline and MPC fallback).

    Parameters
    ----------
    path : Path
        Reference path.
    kite : KiteParameters, optional
        Kite model parameters (default :class:`KiteParameters`).
    config : MPFCConfig, optional
        Supplies ``dt``, ``Q``, ``Q_f`` and ``u_gamma_max``
        (default: the paper's values).
    heading_gain : float
        ``k_gamma`` [1/s], >= 0. Default 5. ``0`` gives the paper's
        ``u_gamma = e_3 v`` (no heading feedback).
    progress_gain : float, optional
        ``k_tau`` [1/s], >= 0. Default ``1/dt``.
    window : (float, float)
        Search window ``(back, ahead)`` for ``tau*`` around the current
        ``tau`` [-]. Default ``(0.5, 1.0)``.
    steering : {"predictive", "feedforward"}
        Steering law (see the module docstring). Default ``"predictive"``.

    Attributes
    ----------
    name : str
        ``"vector-field"`` (reported by the MPC as its fallback name).
    """

    name = "vector-field"

    def __init__(
        self,
        path: Path,
        kite: KiteParameters | None = None,
        config: MPFCConfig | None = None,
        *,
        heading_gain: float = 5.0,
        progress_gain: float | None = None,
        window: tuple[float, float] = (0.5, 1.0),
        steering: str = "predictive",
    ) -> None:
        require_path(path)
        self.kite = kite if kite is not None else KiteParameters()
        self.config = config if config is not None else MPFCConfig()
        self.heading_gain = val.nonnegative("heading_gain", heading_gain, unit="1/s")
        k_tau = 1.0 / self.config.dt if progress_gain is None else progress_gain
        self.progress_gain = val.nonnegative("progress_gain", k_tau, unit="1/s")
        self.window = (val.positive("window[0]", window[0]), val.positive("window[1]", window[1]))
        if steering not in ("predictive", "feedforward"):
            raise ConfigurationError(f"steering must be 'predictive' or 'feedforward', got {steering!r}")
        self.steering = steering
        self._path = path
        self._Q = np.asarray(self.config.Q, dtype=float)
        self._Qf = np.asarray(self.config.Q_f, dtype=float)
        if np.any(self._Q <= 0) or np.any(self._Qf <= 0):
            raise ConfigurationError(
                "the field needs positive definite Q and Q_f (all diagonal entries > 0), "
                f"got Q = {self.config.Q}, Q_f = {self.config.Q_f}"
            )
        self._tau: float | None = None

    # ------------------------------------------------------------ interface
    @property
    def tau(self) -> float | None:
        """Current virtual-point parameter (``None`` before the first step)."""
        return self._tau

    def set_path(self, path: Path) -> None:
        """Switch to another path (any family; the field needs no rebuild)."""
        require_path(path)
        self._path = path

    def reset(self, tau: float | None = None) -> None:
        """Forget the virtual point; optionally set its ``tau``."""
        self._tau = None if tau is None else val.finite("tau", tau)

    def initial_tau(self, q: ArrayLike) -> float:
        """Initial virtual point: argmin over tau of ``||e(q, tau)||_{Q_f}`` (as the MPC)."""
        return self._path.closest_tau(q, weights=self._Qf)

    # ------------------------------------------------------------------ law
    def control(
        self,
        q: ArrayLike,
        tau: float,
        *,
        path: Path | None = None,
        wind: ArrayLike = (10.0, 0.0),
        tether_length: float | None = None,
        reel_rate: float = 0.0,
        _predict: bool = True,
    ) -> FieldInput:
        """Field-following input at ``(q, tau)`` with diagnostics (see the module docstring)."""
        pth = self._path if path is None else path
        qv = check_state(q, name="state q")
        t = val.finite("tau", tau)
        wv = val.vector("wind", wind, 2)
        L = val.positive("tether_length", self.kite.tether_length if tether_length is None else tether_length, unit="m")
        z = val.finite("reel_rate", reel_rate, unit="m/s")
        t_star = self.project(qv, t, path=pth, search=_predict)
        fr = convergence_field(
            qv,
            t_star,
            pth,
            kite=self.kite,
            wind=wv,
            tether_length=L,
            reel_rate=z,
            Q=tuple(self._Q),
            Q_f=tuple(self._Qf),
        )
        if fr.exists:
            w, v, mode = fr.w, fr.v, "field"
            gamma_d = float(fr.heading)
        else:
            w, v = self._max_decrease(fr, qv[0])
            mode = "max-decrease"
            cos_th = math.cos(qv[0])
            gamma_d = math.atan2(cos_th * v[1], v[0]) + (math.pi if fr.speed < 0 else 0.0)
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(v)) and math.isfinite(gamma_d)):
            # degenerate point (e.g. zero speed): hold the heading, nominal virtual point
            w = np.array([self._nominal_rate(fr, qv[0]), 0.0])
            v = np.zeros(3)
            gamma_d = float(qv[2])
            mode = "hold"
        u_gamma = float(v[2]) + self.heading_gain * float(wrap_angle(gamma_d - qv[2]))
        u_tau = float(w[0]) + self.progress_gain * (t_star - t)
        u = self._clip(np.array([u_tau, u_gamma]))
        if self.steering == "predictive" and mode != "hold" and _predict:
            dt = self.config.dt
            qdot = np.asarray(dynamics(qv, u[1], float(fr.speed)), dtype=float).reshape(3)
            q_next = qv + dt * qdot
            q_next[0] = min(max(q_next[0], 0.0), math.pi / 2 - 1e-6)
            q_next[1] = min(max(q_next[1], -math.pi / 2 + 1e-6), math.pi / 2 - 1e-6)
            ahead = self.control(q_next, t + dt * u[0], path=pth, wind=wv, tether_length=L, reel_rate=z, _predict=False)
            u[1] = float(wrap_angle(ahead.heading_target - qv[2])) / dt
            u = self._clip(u)
        return FieldInput(u=u, field=fr, mode=mode, heading_target=gamma_d, tau_star=t_star)

    def project(self, q: ArrayLike, tau: float, *, path: Path | None = None, search: bool = True) -> float:
        """Local minimiser ``tau*`` of ``V_T = 1/2 ||e(q, tau)||_{Q_f}^2`` near ``tau``.

        A grid over ``[tau - window[0], tau + window[1]]`` (skipped with
        ``search=False``) followed by Newton steps (finite-difference
        curvature). Searching locally keeps ``tau*`` continuous where the path
        crosses itself.
        """
        pth = self._path if path is None else path
        qv = np.asarray(q, dtype=float).reshape(3)
        back, ahead = self.window
        t = float(tau)
        if search:
            grid = np.linspace(tau - back, tau + ahead, 41)
            smp = pth.sample(grid)
            err = path_error(qv, smp.q)
            V = 0.5 * np.sum(self._Qf * err**2, axis=1)
            t = float(grid[int(np.argmin(V))])
        lo, hi = tau - back, tau + ahead
        dh = 1e-4
        for _ in range(4):
            smp = pth.sample(np.array([t - dh, t, t + dh]))
            err = path_error(qv, smp.q)
            d1 = -np.sum(self._Qf * err * smp.m, axis=1)  # dV/dtau at the three points
            d2 = (d1[2] - d1[0]) / (2 * dh)
            step = -d1[1] / d2 if d2 > 0 else -d1[1] / max(float(np.sum(self._Qf * smp.m[1] ** 2)), 1e-12)
            step = float(np.clip(step, -0.1, 0.1))
            t = min(max(t + step, lo), hi)
            if abs(step) < 1e-10:
                break
        return t

    def __call__(
        self,
        q: NDArray[np.float64],
        tau: float,
        *,
        path: Path,
        wind: NDArray[np.float64],
        tether_length: float,
        reel_rate: float,
    ) -> NDArray[np.float64]:
        """:class:`~kitempfc.control.mpfc.FallbackPolicy`: return ``(u_tau, u_gamma)``."""
        return self.control(q, tau, path=path, wind=wind, tether_length=tether_length, reel_rate=reel_rate).u

    def step(
        self,
        q: ArrayLike,
        *,
        wind: ArrayLike = (10.0, 0.0),
        tether_length: float | None = None,
        reel_rate: float = 0.0,
        speed_estimate: float | None = None,
    ) -> StepResult:
        """One sample of the closed loop (same interface as :meth:`MPFController.step`).

        ``speed_estimate`` is accepted for interface compatibility and ignored
        (the field uses the model speed at ``q``).
        """
        qv = check_state(q, name="measured state q")
        qv[2] = wrap_angle(qv[2])
        if self._tau is None:
            self._tau = self.initial_tau(qv)
        tau0 = self._tau
        t0 = time.perf_counter()
        fi = self.control(qv, tau0, wind=wind, tether_length=tether_length, reel_rate=reel_rate)
        elapsed = time.perf_counter() - t0
        u = fi.u
        pth = self._path
        smp = pth.sample(np.array([tau0]))
        e, m = path_error(qv, smp.q[0]), smp.m[0]
        s = float(fi.field.speed)
        qdot = np.asarray(dynamics(qv, u[1], s), dtype=float).reshape(3)
        c6d = 0.5 * float(np.sum(self._Q * e * e)) + float(np.sum(self._Qf * e * qdot))
        c6e = float(np.sum(self._Qf * e * m))
        self._tau = tau0 + self.config.dt * float(u[0])
        return StepResult(
            u=u,
            tau=tau0,
            error=e.copy(),
            success=True,
            status=fi.mode,
            iterations=0,
            solve_time=elapsed,
            fallback="",
            plan=PlanDiagnostics(
                x_pred=np.array([[qv[0], qv[1], qv[2], tau0]]),
                u_pred=u.reshape(1, 2).copy(),
                cost=0.5 * float(np.sum(self._Qf * e * e)),
                terminal_6d=c6d,
                terminal_6e=c6e,
            ),
        )

    # ------------------------------------------------------------ internals
    def _max_decrease(self, fr: FieldResult, theta: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``argmin g^T w`` s.t. ``w^T H w = s^2``: the steepest achievable decrease of ``V_T``."""
        e, m = fr.error, fr.tangent
        F = np.stack([m, e], axis=1)
        S = np.diag([1.0, math.cos(theta) ** 2, 0.0])
        H = F.T @ S @ F
        g = F.T @ (self._Qf * e)
        H = H + 1e-12 * max(float(np.trace(H)), 1e-300) * np.eye(2)
        Hg = np.linalg.solve(H, g)
        den = float(g @ Hg)
        if not den > 0:
            return np.full(2, np.nan), np.full(3, np.nan)
        w = np.asarray(-abs(float(fr.speed)) * Hg / math.sqrt(den), dtype=float)
        return w, np.asarray(F @ w, dtype=float)

    def _nominal_rate(self, fr: FieldResult, theta: float) -> float:
        m = fr.tangent
        ms = math.hypot(m[0], m[1] * math.cos(theta))
        return max(float(fr.speed), 0.0) / max(ms, 1e-9)

    def _clip(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        cfg = self.config
        out = np.nan_to_num(np.asarray(u, dtype=float).reshape(2), nan=0.0, posinf=0.0, neginf=0.0)
        out[0] = min(max(out[0], 0.0), cfg.u_tau_max)
        out[1] = min(max(out[1], -cfg.u_gamma_max), cfg.u_gamma_max)
        return out
