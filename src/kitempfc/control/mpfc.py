"""Receding-horizon MPFC controller (paper §3 and §5).

:class:`MPFController` owns one transcribed :class:`~kitempfc.ocp.transcription.OCP` and
one NLP solver, built once. Each call of :meth:`MPFController.step` sets the
NLP parameters from the measurement, warm starts from the shifted previous
solution, solves, and returns a :class:`StepResult`.

Choices documented in ``docs/ocp.md``:

* **Initial virtual point.** At the first step (or after :meth:`reset`) the
  path parameter is the minimiser of ``||e(q, tau)||_{Q_f}`` over one period,
  i.e. a point of the paper's set ``H(q)`` (§4.1). By Lemma 2 it satisfies
  ``e^T Q_f m = 0``, the boundary of (6e).
* **Cold start (multi-start).** The OCP with terminal constraints has several
  local optima; from one and the same state IPOPT may return one with the
  virtual point stalled (``u_tau = 0``) or not depending on the guess. At a
  cold start (first step, after :meth:`reset`, or with ``warm_start=False``)
  the NLP is therefore solved from each guess in ``config.cold_start`` and the
  converged solution of least cost is kept: ``nominal-rate`` (straight-flight
  rollout, virtual point at the rate ``s / ||(theta', phi' cos theta)||`` at
  which it keeps pace with a kite on the path), ``zero-rate`` (the same with
  the virtual point standing still) and ``reference`` (kite guessed on the path
  ahead). The reported solve time and iterations are the totals.
* **Warm start.** The previous primal and dual solution shifted by one stage,
  the last stage repeated (state propagated with the last input).
* **Failures.** A solve that does not converge is reported in the
  :class:`StepResult` (``success=False``, the solver status). The applied
  input then comes from the last accepted plan, shifted by the number of
  steps since it was computed (``fallback="shifted-plan"``); without one, the
  virtual point keeps its nominal rate and ``u_gamma = 0``. Inputs are always
  finite and inside the bounds.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as v
from .._build.codegen import BufferedFunction
from ..errors import ConfigurationError, StateError
from ..ocp import NU, NX, OCP, MPFCConfig
from ..solvers import BackendResult, RTIBackend, SolverOptions, SQPOptions, make_backend
from ..system.model import PHI_MAX, THETA_MAX, KiteParameters, check_state, speed, wrap_angle
from ..system.paths import Path
from .types import FallbackPolicy, StepResult

__all__ = ["MPFController"]

_TWO_PI = 2.0 * math.pi


def _measured_state(q: ArrayLike, name: str) -> tuple[float, float, float]:
    """Validated ``(theta, phi, gamma)`` as floats; the rules and errors of :func:`~kitempfc.system.model.check_state`.

    Three floats (a list, tuple or 1-D array) inside Q are checked with scalar
    comparisons; anything else goes through ``check_state``, which raises the
    documented :class:`~kitempfc.errors.StateError` (or converts other array shapes).
    """
    qa: Any = q
    tq = type(qa)
    if (tq is np.ndarray and qa.shape == (3,)) or ((tq is tuple or tq is list) and len(qa) == 3):
        try:
            th, ph, ga = float(qa[0]), float(qa[1]), float(qa[2])
        except (TypeError, ValueError):
            th = ph = ga = math.nan
        if 0.0 <= th < THETA_MAX and -PHI_MAX < ph < PHI_MAX and math.isfinite(ga):
            return th, ph, ga
    qv = check_state(q, name=name)
    return float(qv[0]), float(qv[1]), float(qv[2])


@dataclass
class _Plan:
    X: NDArray[np.float64]
    U: NDArray[np.float64]
    lam_x: NDArray[np.float64]
    lam_g: NDArray[np.float64]
    age: int = 0
    w: NDArray[np.float64] | None = None  # the flat iterate X, U came from


class MPFController:
    """Model predictive path-following controller of eq. (6).

    Parameters
    ----------
    path : Path
        Reference path; any path of the same :class:`~kitempfc.system.paths.PathFamily`
        can be set later with :meth:`set_path` without rebuilding.
    kite : KiteParameters, optional
        Kite used by the prediction model (glide ratio, default tether length).
    config : MPFCConfig, optional
        The problem (default: the paper's values).
    solver : SQPOptions, RTIOptions or IpoptOptions, optional
        How the problem is solved: the option object of a registered back end
        (:mod:`kitempfc.solvers.registry`). Default :class:`~kitempfc.solvers.SQPOptions` ().
    fallback : FallbackPolicy, optional
        Explicit control law applied when a solve fails (e.g. a
        :class:`~kitempfc.control.field_controller.FieldController`).

    Examples
    --------
    >>> import kitempfc as k
    >>> ctrl = k.MPFController(k.lemniscate())
    >>> res = ctrl.step([0.4, 0.3, 0.0])
    >>> res.u.shape
    (2,)
    """

    def __init__(
        self,
        path: Path,
        kite: KiteParameters | None = None,
        config: MPFCConfig | None = None,
        *,
        solver: SolverOptions | None = None,
        fallback: FallbackPolicy | None = None,
    ) -> None:
        if not isinstance(path, Path):
            raise ConfigurationError(f"path must be a kitempfc.Path, got {type(path).__name__}")
        if kite is not None and not isinstance(kite, KiteParameters):
            raise ConfigurationError(f"kite must be a kitempfc.KiteParameters, got {type(kite).__name__}")
        if config is not None and not isinstance(config, MPFCConfig):
            raise ConfigurationError(f"config must be a kitempfc.MPFCConfig, got {type(config).__name__}")
        self.kite = kite if kite is not None else KiteParameters()
        self.config = config if config is not None else MPFCConfig()
        path.check_admissibility(self.kite, path.wind, max_turn_rate=self.config.u_gamma_max)
        self._path = path
        self.ocp = OCP(self.config, path.family)
        self.solver_options = SQPOptions() if solver is None else solver
        self.backend = make_backend(self.ocp, self.solver_options)
        # Buffered evaluation of the small OCP functions used every step (a plain CasADi call
        # from Python costs 20-50 us of argument conversion; see kitempfc._build.codegen).
        self._f_terminal = BufferedFunction(self.ocp.f_terminal)
        self._f_error = BufferedFunction(self.ocp.f_error)
        self._f_discrete = BufferedFunction(self.ocp.f_discrete)
        self._build_shift_indices()
        # RTI: when its prepared QP is valid, the back end ignores the guess, so none is built
        self._rti = self.backend if isinstance(self.backend, RTIBackend) else None
        self.fallback_policy = fallback
        self._Qf = np.asarray(self.config.Q_f)
        self._tau: float | None = None
        self._plan: _Plan | None = None

    # ------------------------------------------------------------- properties
    @property
    def path(self) -> Path:
        """The path currently followed."""
        return self._path

    @property
    def tau(self) -> float | None:
        """Current virtual-point parameter (``None`` before the first step)."""
        return self._tau

    def set_path(self, path: Path) -> None:
        """Switch to another path of the same family (no rebuild).

        The virtual point keeps its parameter ``tau`` and the warm start is
        kept, so the switch shows up as a jump of the path error.
        """
        if not isinstance(path, Path) or path.family is not self._path.family:
            raise ConfigurationError(
                f"set_path needs a path of family {self._path.family.name!r} (built for this controller); "
                f"got {path!r}. Build a new controller for another family."
            )
        self._path = path

    def reset(self, tau: float | None = None) -> None:
        """Forget the warm start; optionally set the virtual point's ``tau``."""
        self._plan = None
        self._tau = None if tau is None else v.finite("tau", tau)

    def initial_tau(self, q: ArrayLike) -> float:
        """The documented initial virtual point: argmin over tau of ``||e(q, tau)||_{Q_f}``."""
        return self._path.closest_tau(q, weights=self._Qf)

    # ------------------------------------------------------------------- step
    def step(
        self,
        q: ArrayLike,
        *,
        wind: ArrayLike = (10.0, 0.0),
        tether_length: float | None = None,
        reel_rate: float = 0.0,
        speed_estimate: float | None = None,
    ) -> StepResult:
        """Compute the input for the measured kite state ``q``.

        Parameters
        ----------
        q : array_like, shape (3,)
            Measured ``(theta, phi, gamma)`` [rad], inside Q (heading any finite angle).
        wind : array_like, shape (2,)
            Horizontal wind vector [m/s] used by the prediction.
        tether_length : float, optional
            Current tether length ``L`` [m] (> 0), held over the horizon.
            Default: ``kite.tether_length``.
        reel_rate : float
            Current reel rate ``z`` [m/s], held over the horizon (full model only).
        speed_estimate : float, optional
            Speed ``s`` [rad/s] used by the sampled-speed model; by default it is
            computed from the model at the measured state.

        Returns
        -------
        StepResult
        """
        th, ph, ga = _measured_state(q, "measured state q")
        ga = wrap_angle(ga)
        wa: Any = wind
        tw = type(wa)
        if ((tw is tuple or tw is list) and len(wa) == 2) or (tw is np.ndarray and wa.shape == (2,)):
            try:
                wx, wy = float(wa[0]), float(wa[1])
            except (TypeError, ValueError):
                wx = wy = math.nan
            if not (math.isfinite(wx) and math.isfinite(wy)):
                wx, wy = (float(c) for c in v.vector("wind", wind, 2))  # raises the documented error
        else:
            wx, wy = (float(c) for c in v.vector("wind", wind, 2))
        L = self.kite.tether_length if tether_length is None else v.positive("tether_length", tether_length, unit="m")
        z = v.finite("reel_rate", reel_rate, unit="m/s")
        E = self.kite.glide_ratio
        if speed_estimate is None:
            s0 = speed((th, ph, ga), (wx, wy), E, L, z)
        else:
            s0 = v.finite("speed_estimate", speed_estimate, unit="rad/s")
        qv = np.array([th, ph, ga])
        wv = np.array([wx, wy])
        if self._tau is None:
            self._tau = self.initial_tau(qv)
        tau0 = self._tau
        x0 = np.array([th, ph, ga, tau0])
        p = self.ocp.parameters(x0, wv, E, L, z, s0, self._path.parameter_vector)

        t_start = time.perf_counter()
        plan = self._plan
        if self.config.warm_start and plan is not None:
            rti = self._rti
            if rti is not None and plan.w is not None and rti.ready(p):
                # the real-time iteration uses its own prepared (shifted) iterate and ignores the guess
                sol = rti.solve(plan.w, p, plan.lam_x, plan.lam_g)
            else:
                w0, lam_x0, lam_g0 = self._initial_guess(x0, p, s0)
                sol = self.backend.solve(w0, p, lam_x0, lam_g0)
        else:
            sol = self._multi_start(x0, p, s0)
        solve_time = time.perf_counter() - t_start
        w = sol.w
        X = w[self._x_index]
        U = w[self._u_index]
        success = sol.success
        if np.isfinite(w).all():
            ft = self._f_terminal
            ti = ft.inputs
            ti[0][:] = X[-1]
            ti[1][:] = U[-1]
            ti[2][:] = p
            ft.eval()
            c6d, c6e = float(ft.outputs[0][0]), float(ft.outputs[1][0])
        else:
            c6d, c6e = math.nan, math.nan

        fallback = ""
        if success:
            u = U[0].copy()
            self._plan = _Plan(X=X, U=U, lam_x=sol.lam_x, lam_g=sol.lam_g, w=w)
        else:
            u, fallback = self._fallback_input(qv, tau0, wv, L, z, s0)
        u = self._clip(u)
        fe = self._f_error
        fe.inputs[0][:] = x0
        fe.inputs[1][:] = p
        fe.eval()
        e0 = fe.outputs[0].copy()
        self._tau = tau0 + self.config.dt * float(u[0])
        return StepResult(
            u=u,
            tau=tau0,
            error=e0,
            x_pred=X,
            u_pred=U,
            success=success,
            status=sol.status,
            iterations=sol.iterations,
            solve_time=solve_time,
            cost=sol.cost,
            terminal_6d=c6d,
            terminal_6e=c6e,
            fallback=fallback,
        )

    # --------------------------------------------------------------- internals
    def _clip(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        cfg = self.config
        out = np.array(u, dtype=float).reshape(NU)
        a, b = float(out[0]), float(out[1])  # scalar math: cheaper than numpy on two numbers
        if not (math.isfinite(a) and math.isfinite(b)):
            raise StateError(f"internal error: non-finite input {out} would reach the actuator")
        gmax = cfg.u_gamma_max
        return np.array([min(max(a, 0.0), cfg.u_tau_max), min(max(b, -gmax), gmax)])

    def _nominal_rate(self, tau: float, s: float) -> float:
        sample = self._path.sample(np.array([tau]))
        m, th = sample.m[0], sample.q[0, 0]
        rate = max(s, 0.0) / max(math.hypot(m[0], m[1] * math.cos(th)), 1e-9)
        return min(rate, self.config.u_tau_max)

    def _fallback_input(
        self, q: NDArray[np.float64], tau0: float, wind: NDArray[np.float64], L: float, z: float, s0: float
    ) -> tuple[NDArray[np.float64], str]:
        if self.fallback_policy is not None:
            u = np.asarray(
                self.fallback_policy(q, tau0, path=self._path, wind=wind, tether_length=L, reel_rate=z),
                dtype=float,
            ).reshape(-1)
            if u.size == NU and np.all(np.isfinite(u)):
                self._plan = None  # the old plan no longer matches the applied input
                return u, getattr(self.fallback_policy, "name", "policy")
        plan = self._plan
        if plan is not None and plan.age + 1 < plan.U.shape[0]:
            plan.age += 1
            return plan.U[plan.age].copy(), "shifted-plan"
        return np.array([self._nominal_rate(tau0, s0), 0.0]), "nominal-rate"

    def _build_shift_indices(self) -> None:
        """Index arrays of the one-stage shift of the flat vectors (fast path of :meth:`_initial_guess`)."""
        ocp, N = self.ocp, self.config.horizon
        X = np.minimum(np.arange(N + 1) + 1, N)
        U = np.minimum(np.arange(N) + 1, N - 1)
        src = np.empty(ocp.n_w, dtype=np.int64)
        src[ocp.x_index] = ocp.x_index[X]
        src[ocp.u_index] = ocp.u_index[U]
        self._shift_w = src  # w_new = w[src]: stage k <- k+1, last stage repeated
        blocks = (NX * X[:, None] + np.arange(NX)[None, :]).reshape(-1)
        self._shift_g = np.concatenate([blocks, np.arange(NX * (N + 1), ocp.n_g)])
        self._heading_idx = ocp.x_index[:, 2]
        self._x_index = ocp.x_index
        self._u_index = ocp.u_index
        self._x0_idx = ocp.x_index[0]
        self._xN_idx = ocp.x_index[N]
        self._xN1_idx = ocp.x_index[N - 1]
        self._uN1_idx = ocp.u_index[N - 1]
        self._h0 = int(ocp.x_index[0, 2])

    def _initial_guess(
        self, x0: NDArray[np.float64], p: NDArray[np.float64], s0: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, NDArray[np.float64] | None]:
        N = self.config.horizon
        plan = self._plan
        if self.config.warm_start and plan is not None and plan.age == 0:
            # Fast path of the branch below for the usual one-stage shift (same numbers, ~10x
            # less Python overhead): index arrays on the flat vectors, one model call for the tail.
            w_prev = plan.w if plan.w is not None else self.ocp.pack(plan.X, plan.U)
            w = w_prev[self._shift_w]
            fd = self._f_discrete
            fin = fd.inputs
            fin[0][:] = w[self._xN1_idx]
            fin[1][:] = w[self._uN1_idx]
            fin[2][:] = p
            fd.eval()
            w[self._xN_idx] = fd.outputs[0]
            turns = round((float(w[self._h0]) - float(x0[2])) / _TWO_PI)  # round half to even, as np.round
            if turns:
                w[self._heading_idx] -= _TWO_PI * turns
            w[self._x0_idx] = x0
            lam_x = plan.lam_x[self._shift_w]
            lam_x[self._x0_idx] = 0.0  # x_0 has no bounds
            return w, lam_x, plan.lam_g[self._shift_g]
        if self.config.warm_start and plan is not None:
            shift = plan.age + 1
            idx_x = np.minimum(np.arange(N + 1) + shift, N)
            idx_u = np.minimum(np.arange(N) + shift, N - 1)
            X = plan.X[idx_x].copy()
            U = plan.U[idx_u].copy()
            for k in range(N + 1 - shift, N + 1):  # propagate the repeated tail
                if k >= 1:
                    X[k] = self._f_discrete(X[k - 1], U[min(k - 1, N - 1)], p)[0]
            # keep the heading guess on the same branch as the measurement
            X[:, 2] -= 2 * np.pi * np.round((X[0, 2] - x0[2]) / (2 * np.pi))
            X[0] = x0
            lam_x = self._shift_stagewise(plan.lam_x, shift)
            lam_g = self._shift_constraints(plan.lam_g, shift)
            return self.ocp.pack(X, U), lam_x, lam_g
        return self._cold_guess(self.config.cold_start[0], x0, p, s0), None, None

    def _cold_guess(self, kind: str, x0: NDArray[np.float64], p: NDArray[np.float64], s0: float) -> NDArray[np.float64]:
        """Cold-start guesses (see the module docstring and docs/ocp.md).

        ``nominal-rate``: straight-flight rollout, virtual point at the nominal rate;
        ``zero-rate``: the same rollout with the virtual point standing still;
        ``reference``: the kite guessed on the path ahead of the virtual point.
        """
        N = self.config.horizon
        dt = self.config.dt
        u_nom = self._nominal_rate(x0[3], s0)
        X = np.empty((N + 1, NX))
        X[0] = x0
        if kind == "reference":
            taus = x0[3] + u_nom * dt * np.arange(N + 1)
            ref = self._path.sample(taus).q
            X[1:, :3] = ref[1:]
            X[1:, 2] += 2 * np.pi * np.round((x0[2] - ref[0, 2]) / (2 * np.pi))
            X[:, 3] = taus
            U = np.column_stack([np.full(N, u_nom), np.diff(X[:, 2]) / dt])
        else:
            u_tau = u_nom if kind == "nominal-rate" else 0.0
            U = np.tile(np.array([u_tau, 0.0]), (N, 1))
            for k in range(N):
                X[k + 1] = self._f_discrete(X[k], U[k], p)[0]
        X[:, 0] = np.clip(X[:, 0], 0.0, self.ocp.ubw[self.ocp.x_index[-1, 0]])
        lim = self.ocp.ubw[self.ocp.x_index[-1, 1]]
        X[:, 1] = np.clip(X[:, 1], -lim, lim)
        U[:, 1] = np.clip(U[:, 1], -self.config.u_gamma_max, self.config.u_gamma_max)
        return self.ocp.pack(X, U)

    def _multi_start(self, x0: NDArray[np.float64], p: NDArray[np.float64], s0: float) -> BackendResult:
        """Solve from every configured cold-start guess; keep the converged one of least cost."""
        best: BackendResult | None = None
        first: BackendResult | None = None
        iterations = 0
        for kind in self.config.cold_start:
            sol = self.backend.solve(self._cold_guess(kind, x0, p, s0), p, None, None)
            iterations += max(sol.iterations, 0)
            first = first or sol
            if sol.success and (best is None or sol.cost < best.cost):
                best = sol
        chosen = best if best is not None else first
        if chosen is None:  # pragma: no cover - cold_start is validated non-empty
            raise ConfigurationError("cold_start must name at least one guess")
        return dataclasses.replace(chosen, iterations=iterations)

    def _shift_stagewise(self, lam_x: NDArray[np.float64], shift: int) -> NDArray[np.float64]:
        N = self.config.horizon
        X, U = self.ocp.unpack(lam_x)
        X = X[np.minimum(np.arange(N + 1) + shift, N)]
        U = U[np.minimum(np.arange(N) + shift, N - 1)]
        X[0] = 0.0  # x_0 has no bounds
        return self.ocp.pack(X, U)

    def _shift_constraints(self, lam_g: NDArray[np.float64], shift: int) -> NDArray[np.float64]:
        N = self.config.horizon
        blocks = lam_g[: NX * (N + 1)].reshape(N + 1, NX)
        blocks = blocks[np.minimum(np.arange(N + 1) + shift, N)]
        return np.concatenate([blocks.reshape(-1), lam_g[NX * (N + 1) :]])
