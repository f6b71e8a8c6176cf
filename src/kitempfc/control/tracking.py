r"""Time-parametrised trajectory-tracking NMPC: the classical alternative to path following.

:class:`TrackingController` solves the same optimal control problem as
:class:`~kitempfc.control.mpfc.MPFController` -- the same transcription
(:class:`~kitempfc.ocp.transcription.OCP`: multiple shooting, RK4, stage weight ``Q``, input
weight ``R``, terminal penalty ``Q_f``), the same prediction model and the same solver back
ends -- but without the virtual-point freedom. The reference point moves on a fixed schedule

.. math::

   \tau(t) = \tau_0 + \omega_{ref}\, t,

so the OCP's virtual-point input is fixed by its bounds, ``u_tau_k = omega_ref`` on every
interval (``lbw = ubw = omega_ref``), and the terminal constraints (6d), (6e) are off (they
are constructs of path following; (6e) ties the virtual point to the kite). The controller
can only steer the kite onto a point that moves on its own: when the kite is slower or faster
than the schedule, it lags or leads the reference point and the tracking error stays.

* **Reference rate.** By default ``omega_ref`` keeps the lap time of a kite flying on the path
  at the speed of the model's speed law (:func:`reference_rate`):

  .. math::

     T_{lap} = \int_0^P \frac{\|m(\tau)\|_S}{s(q_{ref}(\tau))}\,d\tau,\qquad
     \omega_{ref} = \frac{P}{T_{lap}} = \frac{P\,\bar v}{\ell},

  with ``P`` the path's period, ``||m||_S = ||(theta', phi' cos theta)||`` the arc-length
  rate on the unit sphere, ``s`` the speed law at the path point flown at the path heading
  (the controller's kite, the path's wind, its tether length, no reel rate), ``l`` the path
  length [rad] and ``v = l / T_lap`` the time-averaged reference speed [rad/s]. Alternatively a
  reference speed ``v`` (``omega_ref = P v / l``) or the rate itself can be given
  (:class:`TrackingOptions`).
* **Initial phase.** ``tau_0`` is the path point closest to the first measured state
  (:meth:`~kitempfc.system.paths.Path.closest_tau` with weights ``Q_f``, as the MPFC's initial
  virtual point); after :meth:`TrackingController.reset` ``(tau)`` it is the given value.
  The ``k``-th step after a reset uses ``tau_k = tau_0 + omega_ref k dt``, computed from ``k``
  (no accumulated rounding).
* **Path switch.** :meth:`TrackingController.set_path` keeps the phase ``tau``; with a derived
  rate the new path's ``omega_ref`` applies from the next step on (one back end per rate,
  built when first needed and kept).
* **Solves.** Warm start from the shifted previous plan; at a cold start the guesses of
  ``config.cold_start`` that are consistent with a fixed rate (``nominal-rate``, ``reference``;
  ``zero-rate`` is skipped) are tried and the converged one of least cost is kept. A failed
  solve applies the previous plan shifted, else straight flight (``u_gamma = 0``), and is
  reported (``success=False``, ``fallback``). The command is always ``(omega_ref, u_gamma)``
  with ``|u_gamma| <= u_gamma_max``, finite.

A steering dead time (``MPFCConfig.dead_time > 0``) is not compensated by this controller
and is refused.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as val
from ..errors import ConfigurationError
from ..ocp import OCP, MPFCConfig
from ..solvers import Backend, BackendResult, IpoptOptions, SQPOptions, make_backend
from ..system.model import KiteParameters, check_state, speed, wrap_angle
from ..system.paths import Path
from .interface import HeadingRateCommand, checked_options, controller_setup
from .ocp_functions import OCPFunctions
from .solves import failed_result, least_cost
from .step_inputs import tether_and_reel
from .types import PlanDiagnostics, StepResult
from .warmstart import Plan, WarmStart

__all__ = ["ReferenceRate", "TrackingController", "TrackingOptions", "reference_rate"]

#: Path points used to integrate the lap time of :func:`reference_rate`.
_RATE_POINTS = 2000


@dataclass(frozen=True)
class ReferenceRate:
    """The schedule rate of a path and how it was obtained (:func:`reference_rate`).

    Attributes
    ----------
    omega_ref : float
        Rate of the reference point ``d tau / dt`` [1/s].
    path_length : float
        Length ``l`` of one period of the path on the unit sphere [rad].
    lap_time : float
        Time ``T_lap = P / omega_ref`` of one lap [s].
    mean_speed : float
        Time-averaged reference speed ``l / T_lap`` [rad/s].
    """

    omega_ref: float
    path_length: float
    lap_time: float
    mean_speed: float


def _arc_rate(path: Path, taus: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``||m(tau)||_S`` [rad per unit tau] and the reference states at ``taus``."""
    smp = path.sample(taus)
    ms = np.hypot(smp.m[:, 0], smp.m[:, 1] * np.cos(smp.q[:, 0]))
    return np.asarray(ms, dtype=float), smp.q


def reference_rate(
    path: Path,
    kite: KiteParameters | None = None,
    *,
    wind: ArrayLike | None = None,
    tether_length: float | None = None,
    reel_rate: float = 0.0,
    reference_speed: float | None = None,
) -> ReferenceRate:
    r"""Constant rate ``omega_ref`` [1/s] of the reference point on ``path``.

    Without ``reference_speed``: the rate whose lap time equals that of a kite flying the
    path at the speed law's speed, ``T_lap = int_0^P ||m||_S / s dtau`` (see the module
    docstring); ``wind`` [m/s] defaults to the path's wind, ``tether_length`` [m] to the kite's,
    ``reel_rate`` [m/s] to 0. With ``reference_speed`` ``v`` [rad/s] (> 0):
    ``omega_ref = P v / l``.

    Raises
    ------
    ConfigurationError
        If the speed law is not positive everywhere on the path (the kite could not fly it),
        or an argument is not valid.
    """
    if not isinstance(path, Path):
        raise ConfigurationError(f"path must be a kitempfc.Path, got {type(path).__name__}")
    kp = kite if kite is not None else KiteParameters()
    taus = np.linspace(0.0, path.period, _RATE_POINTS, endpoint=False)
    ms, q = _arc_rate(path, taus)
    dtau = path.period / _RATE_POINTS
    length = float(np.sum(ms) * dtau)
    if reference_speed is not None:
        v_ref = val.positive("reference_speed", reference_speed, unit="rad/s")
        omega = path.period * v_ref / length
        return ReferenceRate(omega, length, path.period / omega, v_ref)
    wv = val.vector("wind", path.wind if wind is None else wind, 2)
    L = val.positive("tether_length", kp.tether_length if tether_length is None else tether_length, unit="m")
    z = val.finite("reel_rate", reel_rate, unit="m/s")
    s = np.asarray(speed((q[:, 0], q[:, 1], q[:, 2]), (float(wv[0]), float(wv[1])), kp.glide_ratio, L, z))
    if not np.all(s > 0):
        k = int(np.argmin(s))
        raise ConfigurationError(
            f"the speed law is not positive on the path (s = {float(s[k]):.4g} rad/s at tau = {taus[k]:.4g} with wind "
            f"{tuple(float(c) for c in wv)} m/s, E = {kp.glide_ratio}, L = {L} m, z = {z} m/s): no reference rate; "
            "give TrackingOptions(omega_ref=...) or reference_speed explicitly"
        )
    lap = float(np.sum(ms / s) * dtau)
    return ReferenceRate(path.period / lap, length, lap, length / lap)


def _optional_positive(name: str, value: Any, unit: str) -> float | None:
    return None if value is None else val.positive(name, value, unit=unit)


@dataclass(frozen=True)
class TrackingOptions:
    """Options of the tracking controller's schedule (frozen, validated, hashable).

    Parameters
    ----------
    omega_ref : float, optional
        Fixed rate of the reference point ``d tau / dt`` [1/s], > 0. Default: derived.
    reference_speed : float, optional
        Reference kite speed ``v`` [rad/s] on the unit sphere, > 0; ``omega_ref = P v / l``.
        Default: derived from the speed law (:func:`reference_rate`). At most one of
        ``omega_ref`` and ``reference_speed`` may be given.
    """

    omega_ref: float | None = None
    reference_speed: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "omega_ref", _optional_positive("omega_ref", self.omega_ref, "1/s"))
        object.__setattr__(
            self, "reference_speed", _optional_positive("reference_speed", self.reference_speed, "rad/s")
        )
        if self.omega_ref is not None and self.reference_speed is not None:
            raise ConfigurationError(
                f"give at most one of omega_ref ({self.omega_ref} 1/s) and reference_speed "
                f"({self.reference_speed} rad/s): both fix the schedule's rate"
            )

    def replace(self, **changes: Any) -> TrackingOptions:
        """Return a copy with some fields changed (validated again)."""
        return val.replace_fields(self, changes)


@dataclass
class _Solver:
    """One transcription with ``u_tau`` fixed to a rate, its back end and its warm start."""

    omega: float
    ocp: OCP
    backend: Backend
    warm: WarmStart
    functions: OCPFunctions


class TrackingController(HeadingRateCommand):
    """Trajectory-tracking NMPC with the reference point on a fixed schedule (module docstring).

    Parameters
    ----------
    path : Path
        Reference path (the trajectory is ``q_ref(tau_0 + omega_ref t)``).
    kite : KiteParameters, optional
        Kite of the prediction model (default :class:`KiteParameters`).
    config : MPFCConfig, optional
        The OCP's horizon, ``dt``, weights, bounds and prediction model (default: the paper's
        values). The terminal constraints are always off: the controller uses
        ``config.replace(terminal_decrease=False, terminal_progress=False)`` (:attr:`config`).
        ``dead_time`` must be 0.
    options : TrackingOptions, optional
        The schedule's rate (default: derived from the speed law).
    solver : SQPOptions or IpoptOptions, optional
        The back end (default :class:`~kitempfc.solvers.SQPOptions` ()).
    **fields
        Fields of :class:`TrackingOptions` given directly (``omega_ref=0.6``); they override
        ``options``.

    Attributes
    ----------
    name : str
        ``"tracking-nmpc"``.
    """

    name = "tracking-nmpc"

    def __init__(
        self,
        path: Path,
        kite: KiteParameters | None = None,
        config: MPFCConfig | None = None,
        *,
        options: TrackingOptions | None = None,
        solver: SQPOptions | IpoptOptions | None = None,
        **fields: Any,
    ) -> None:
        self.kite, cfg = controller_setup(path, kite, config)
        opts = checked_options(options, TrackingOptions)
        if solver is not None and not isinstance(solver, (SQPOptions, IpoptOptions)):
            raise ConfigurationError(
                f"solver must be SQPOptions or IpoptOptions (converged solves), got {type(solver).__name__}"
            )
        self.options = opts.replace(**fields) if fields else opts
        if cfg.dead_time > 0:
            raise ConfigurationError(
                f"the tracking controller does not compensate a steering dead time: dead_time must be 0, "
                f"got {cfg.dead_time} s"
            )
        self.config = cfg.replace(terminal_decrease=False, terminal_progress=False)
        self.solver_options = SQPOptions() if solver is None else solver
        path.check_admissibility(self.kite, path.wind, u_gamma_max=self.config.u_gamma_max)
        self._path = path
        self._solvers: dict[float, _Solver] = {}
        self._active = self._solver_for(self.rate_for(path))
        self._Qf = np.asarray(self.config.Q_f)
        self._tau0: float | None = None
        self._k = 0
        self._plan: Plan | None = None
        self._cold_next = False

    # ------------------------------------------------------------- interface
    @property
    def omega_ref(self) -> float:
        """Rate of the reference point [1/s] used by the next step."""
        return self._active.omega

    @property
    def tau(self) -> float | None:
        """Reference point of the next step (``None`` before the first step)."""
        return None if self._tau0 is None else self._tau0 + self._active.omega * self._k * self.config.dt

    def rate_for(self, path: Path) -> float:
        """``omega_ref`` [1/s] for ``path``: the given rate, or from the reference speed or speed law."""
        if self.options.omega_ref is not None:
            return self.options.omega_ref
        return reference_rate(path, self.kite, reference_speed=self.options.reference_speed).omega_ref

    def reset(self, tau: float | None = None) -> None:
        """Forget the plan and the schedule; optionally set the initial phase ``tau_0``."""
        self._tau0 = None if tau is None else val.finite("tau", tau)
        self._k = 0
        self._plan = None
        self._cold_next = False
        for s in self._solvers.values():
            s.backend.reset()

    def set_path(self, path: Path) -> None:
        """Switch to another path of the same family; the schedule continues from the current ``tau``."""
        if not isinstance(path, Path) or path.family is not self._path.family:
            raise ConfigurationError(
                f"set_path needs a path of family {self._path.family.name!r} (built for this controller); got {path!r}"
            )
        if path is self._path:
            return
        path.check_admissibility(self.kite, path.wind, u_gamma_max=self.config.u_gamma_max)
        omega = self.rate_for(path)
        if self._tau0 is not None and omega != self._active.omega:
            self._tau0 = self.tau  # restart the schedule at the current phase with the new rate
            self._k = 0
            self._plan = None  # the plan was made for the other rate
        self._path = path
        self._active = self._solver_for(omega)

    def initial_tau(self, q: ArrayLike) -> float:
        """The initial phase: argmin over tau of ``||e(q, tau)||_{Q_f}`` (as the MPFC's virtual point)."""
        return self._path.closest_tau(q, weights=self._Qf)

    # ------------------------------------------------------------------ step
    def step(
        self,
        q: ArrayLike,
        *,
        wind: ArrayLike = (10.0, 0.0),
        tether_length: float | None = None,
        reel_rate: float = 0.0,
        speed_estimate: float | None = None,
    ) -> StepResult:
        """Input for the measured state ``q`` (same interface as :meth:`MPFController.step`).

        ``speed_estimate`` [rad/s] is the speed held by the sampled-speed prediction model
        (default: the model speed at ``q``).
        """
        qv = check_state(q, name="measured state q")
        qv[2] = wrap_angle(float(qv[2]))
        wv = val.vector("wind", wind, 2)
        L, z = tether_and_reel(self.kite, tether_length, reel_rate)
        if speed_estimate is None:
            state = (float(qv[0]), float(qv[1]), float(qv[2]))
            s0 = float(speed(state, (float(wv[0]), float(wv[1])), self.kite.glide_ratio, L, z))
        else:
            s0 = val.finite("speed_estimate", speed_estimate, unit="rad/s")
        if self._tau0 is None:
            self._tau0 = self.initial_tau(qv)
        sv = self._active
        omega = sv.omega
        tau_k = self._tau0 + omega * self._k * self.config.dt
        xm = np.array([qv[0], qv[1], qv[2], tau_k])
        p = sv.ocp.parameters(xm, wv, self.kite.glide_ratio, L, z, s0, self._path.parameter_vector)

        t0 = time.perf_counter()
        sol = self._guarded_solve(sv, xm, p)
        solve_time = time.perf_counter() - t0
        X, U = sv.ocp.unpack(sol.w)
        success, status, fallback = sol.success, sol.status, ""
        if success and not np.isfinite(sol.w).all():
            success, status = False, f"{status}; non-finite iterate"
        if success:
            u_gamma = float(U[0, 1])
            self._plan = Plan(X=X, U=U, lam_x=sol.lam_x, lam_g=sol.lam_g, w=sol.w)
        else:
            plan = self._plan
            if plan is not None and plan.age + 1 < plan.U.shape[0]:
                plan.age += 1
                u_gamma, fallback = float(plan.U[plan.age, 1]), "shifted-plan"
            else:
                u_gamma, fallback = 0.0, "straight"
        gmax = self.config.u_gamma_max
        u_gamma = min(max(u_gamma, -gmax), gmax) if math.isfinite(u_gamma) else 0.0
        e0 = sv.functions.error(xm, p)
        self._k += 1
        return StepResult(
            u=np.array([omega, u_gamma]),
            tau=tau_k,
            error=e0,
            success=success,
            status=status,
            iterations=sol.iterations,
            solve_time=solve_time,
            fallback=fallback,
            plan=PlanDiagnostics(X, U, sol.cost),
        )

    # ------------------------------------------------------------- internals
    def _solver_for(self, omega: float) -> _Solver:
        """The transcription with ``u_tau`` fixed to ``omega`` (built once per rate)."""
        sv = self._solvers.get(omega)
        if sv is None:
            if not omega <= self.config.u_tau_max:
                raise ConfigurationError(
                    f"omega_ref = {omega:.6g} 1/s exceeds the configured u_tau_max = {self.config.u_tau_max} 1/s"
                )
            ocp = OCP(self.config, self._path.family)
            cols = ocp.u_index[:, 0]
            ocp.lbw[cols] = omega
            ocp.ubw[cols] = omega
            backend = make_backend(ocp, self.solver_options)
            fns = OCPFunctions(ocp)
            sv = _Solver(omega, ocp, backend, WarmStart(ocp, fns.discrete), fns)
            self._solvers[omega] = sv
        return sv

    def _guarded_solve(self, sv: _Solver, x0: NDArray[np.float64], p: NDArray[np.float64]) -> BackendResult:
        """Warm or multi-start solve behind an exception boundary (a raise is a failed step)."""
        try:
            plan = self._plan
            if self._cold_next or not (self.config.warm_start and plan is not None):
                self._cold_next = False
                return self._multi_start(sv, x0, p)
            guess = sv.warm.shifted(plan, x0, p)
            return sv.backend.solve(guess.w, p, guess.lam_x, guess.lam_g)
        except Exception as exc:  # the exception boundary: solver-side failures are failed steps
            self._cold_next = True
            sv.backend.reset()
            return failed_result(sv.ocp, f"solver-exception:{type(exc).__name__}: {' '.join(str(exc).split())[:160]}")

    def _multi_start(self, sv: _Solver, x0: NDArray[np.float64], p: NDArray[np.float64]) -> BackendResult:
        """Solve from the cold-start guesses of a fixed rate; keep the converged one of least cost."""
        kinds = [k for k in self.config.cold_start if k != "zero-rate"] or ["nominal-rate"]
        solves = (sv.backend.solve(sv.warm.cold(kind, x0, p, self._path, sv.omega), p, None, None) for kind in kinds)
        chosen = least_cost(solves)
        return failed_result(sv.ocp, "no cold-start guess") if chosen is None else chosen
