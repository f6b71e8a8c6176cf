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
  the last stage repeated (state propagated with the last input);
  :mod:`kitempfc.control.warmstart` builds the guesses.
* **Failures.** A solve that does not converge is reported in the
  :class:`StepResult` (``success=False``, the solver status), and so is a solve
  that raises (``status="solver-exception:<type>: <message>"``: one exception
  boundary around the back end turns a CasADi ``RuntimeError``, a numpy
  ``LinAlgError``, a ``FloatingPointError``, ... into a failed step), a solve
  skipped because the NLP parameters are not finite (``status="non-finite NLP
  parameters: ..."``) and a "converged" iterate that is not finite. The applied
  input then comes from the fallback chain, in order: the explicit ``fallback``
  policy if one is given (if it raises or returns anything but two finite
  numbers, the status says so and the chain goes on), the last accepted plan
  shifted by the number of steps since it was computed
  (``fallback="shifted-plan"``), and finally the nominal rate of the virtual point
  with ``u_gamma = 0`` (``fallback="nominal-rate"``). Inputs are always finite and
  inside the bounds. After a solve that raised, the next step starts cold.
  Input errors (a state outside Q, a non-finite wind, ...) are raised before
  the solve. See ``docs/reliability.md``.
* **Dead-time compensation.** With ``config.dead_time = d * dt > 0`` the
  ``u_gamma`` commanded at step ``k`` reaches the kite at step ``k + d``. The
  controller keeps its last ``d`` commands ``(u_tau, u_gamma)``; each step it
  propagates the measured ``(theta, phi, gamma, tau)`` through the ``d`` pending
  intervals with the prediction model (``f_discrete``, the step's wind, ``L``,
  ``z`` and speed) and those inputs, solves the OCP from the predicted state
  (its speed, unless ``speed_estimate`` is given, computed there), and returns
  the first input of the plan as the command. The virtual point's rate is
  delayed with the steering: ``tau`` moves with the ``u_tau`` commanded ``d``
  samples earlier (``StepResult.tau_rate``), so the pair ``(u_tau, u_gamma)``
  acts together, as the OCP assumes, and the predicted ``tau`` is exact. After a
  reset the pending inputs are ``(nominal rate, 0)``: straight flight, as
  :class:`~kitempfc.sim.components.DelayActuator` with its default ``initial = 0``,
  and the virtual point keeping pace. ``d = 0`` is the controller without
  compensation, number for number.
* **Reset.** :meth:`reset` forgets the plan, the virtual point, the pending
  inputs and the back end's state between solves, so that results do not depend
  on what was solved before.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Iterator

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as v
from ..errors import ConfigurationError, StateError
from ..ocp import NU, OCP, MPFCConfig
from ..ocp.models import StepInputs
from ..solvers import Backend, BackendResult, SolverOptions, SQPOptions, make_backend
from ..system.model import KiteParameters
from ..system.paths import Path
from ..system.plants import InputKind
from . import virtual_point as vp
from .deadtime import DeadTimePredictor
from .fallback import policy_input
from .interface import ConfiguredController, controller_setup
from .ocp_functions import OCPFunctions
from .solves import brief, failed_result, least_cost, nonfinite_parameters
from .step_inputs import measure, model_measurements
from .types import FallbackPolicy, PlanDiagnostics, StepResult
from .warmstart import Plan, WarmStart

__all__ = ["MPFController"]


class MPFController(ConfiguredController):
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
        kite, config = controller_setup(path, kite, config)
        if fallback is not None and not callable(fallback):
            raise ConfigurationError(
                f"fallback must be a FallbackPolicy (callable (q, tau, *, path, wind, tether_length, reel_rate) "
                f"-> (u_tau, u_gamma)) or None, got {fallback!r} ({type(fallback).__name__})"
            )
        self.kite = kite
        self.config = config
        self.config.model.check_path(path, self.kite, self.config)
        self._path = path
        self.ocp = OCP(self.config, path.family)
        self.solver_options = SQPOptions() if solver is None else solver
        self.backend = make_backend(self.ocp, self.solver_options)
        self._fns = OCPFunctions(self.ocp)  # the small OCP functions used every step, buffered
        self._warm = WarmStart(self.ocp, self._fns.discrete)
        self._x_index = self.ocp.x_index
        self._u_index = self.ocp.u_index
        self.fallback_policy = fallback
        self._Qf = np.asarray(self.config.Q_f)
        self._tau: float | None = None
        self._plan: Plan | None = None
        self._cold_next = False  # after a solve that raised, start the next one cold
        self._delay = self.config.delay_samples
        self._tracker = self.config.model.tracker(self.config)  # the model's own state between steps
        self._deadtime = DeadTimePredictor(self._delay, self._fns, self.ocp.layout, self._tracker)
        self._u_max = self.config.model.input_bound(self.config)
        self._path_speed_max = vp.path_speed_max(path, self.config.tau_speed_bound)

    @property
    def command_kind(self) -> InputKind:
        """What ``u[1]`` is: the prediction model's input (the heading rate, or the set steering)."""
        return self.config.model.command_kind

    @property
    def command_bound(self) -> float:
        """The bound of ``|u[1]|``: ``u_gamma_max`` [rad/s], or the steering model's ``delta_max`` [-]."""
        return self._u_max

    @contextlib.contextmanager
    def solving_with(self, backend: Backend) -> Iterator[None]:
        """Solve the steps inside the ``with`` block with ``backend`` (a back end of this controller's OCP),
        then return to the controller's own (e.g. a one-iteration back end on chosen steps)."""
        own = self.backend
        self.backend = backend
        try:
            yield
        finally:
            self.backend = own

    @property
    def model_parameters(self) -> dict[str, float]:
        """The prediction model's NLP parameters the next step starts from (e.g. the steering model's
        ``turn_bias`` [rad/s]); empty for the paper's model."""
        return self._tracker.parameters()

    def tau_rate_bound(self, s: float) -> float:
        """The per-step bound ``c * max(s, 0) / max|m|_S`` [1/s] on ``u_tau`` (``inf`` without ``tau_speed_bound``)."""
        return vp.tau_rate_bound(self.config.tau_speed_bound, s, self._path_speed_max, self.config.u_tau_max)

    # ------------------------------------------------------------- properties
    @property
    def tau(self) -> float | None:
        """Current virtual-point parameter (``None`` before the first step)."""
        return self._tau

    def set_path(self, path: Path) -> None:
        """Switch to another path of the same family (no rebuild).

        The virtual point keeps its parameter ``tau`` and the warm start is
        kept, so the switch shows up as a jump of the path error. The path must
        pass the same input-admissibility check (Assumption 4) as at construction:
        in its wind, for this controller's kite and turn-rate bound ``config.u_gamma_max``.

        Raises
        ------
        ConfigurationError
            If ``path`` is not a path of this controller's family.
        PathAssumptionError
            If the path is not admissible at this controller's turn-rate bound.
        """
        if not isinstance(path, Path) or path.family is not self._path.family:
            raise ConfigurationError(
                f"set_path needs a path of family {self._path.family.name!r} (built for this controller); "
                f"got {path!r}. Build a new controller for another family."
            )
        if path is not self._path:
            self.config.model.check_path(path, self.kite, self.config)
            self._path_speed_max = vp.path_speed_max(path, self.config.tau_speed_bound)
        self._path = path

    def reset(self, tau: float | None = None) -> None:
        """Forget the warm start and the back end's state; optionally set the virtual point's ``tau``.

        After a reset the controller behaves as a freshly built one: the next step
        is a cold start and its result does not depend on the solves before.
        """
        tau_value = None if tau is None else v.finite("tau", tau)
        self._plan = None
        self._tau = tau_value
        self._cold_next = False
        self._deadtime.reset()
        self._tracker.reset()
        self._reset_backend()

    def _reset_backend(self) -> None:
        """Clear what the back end keeps between solves (:meth:`Backend.reset`)."""
        self.backend.reset()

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
        steering: float | None = None,
        kite_speed: float | None = None,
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
        steering : float, optional
            Steering model only: the measured actual steering ``delta`` [-]. By default the
            controller's own estimate: the lag of the model driven by the set steering it
            commanded (through the dead time), starting at 0 after a reset.
        kite_speed : float, optional
            Models with a speed state only (:class:`~kitempfc.ocp.dynamic_steering.DynamicSteeringModel`):
            the measured (estimated) kite speed over the ground [m/s], > 0. By default the
            speed the model predicted at the last step.

        Returns
        -------
        StepResult
        """
        inputs, xm = self._step_inputs(q, wind, tether_length, reel_rate, speed_estimate, steering, kite_speed)
        x0, p, s_start = self._start(xm, inputs, own_speed=speed_estimate is None)
        t_start = time.perf_counter()
        sol = self._guarded_solve(x0, p, s_start)
        solve_time = time.perf_counter() - t_start
        w = sol.w
        X = w[self._x_index]
        U = w[self._u_index]
        finite = bool(np.isfinite(w).all())
        c6d, c6e = self._fns.terminal(X, U, p) if finite else (math.nan, math.nan)
        success, status, fallback = sol.success, sol.status, ""
        if success and not finite:
            success, status = False, f"{status}; non-finite iterate"
        if success:
            u = U[0].copy()
            self._plan = Plan(X=X, U=U, lam_x=sol.lam_x, lam_g=sol.lam_g, w=w)
        else:
            u, fallback, status = self._fallback_command(inputs, x0, p, s_start, status)
        u = self._clip(u)
        e0 = self._fns.error(xm, p)
        rate = self._send(xm, u, p, inputs.tau)
        return StepResult(
            u=u,
            tau=inputs.tau,
            error=e0,
            success=success,
            status=status,
            iterations=sol.iterations,
            solve_time=solve_time,
            fallback=fallback,
            tau_rate=rate,
            plan=PlanDiagnostics(X, U, sol.cost, c6d, c6e),
        )

    def _step_inputs(
        self,
        q: ArrayLike,
        wind: ArrayLike,
        tether_length: float | None,
        reel_rate: float,
        speed_estimate: float | None,
        steering: float | None,
        kite_speed: float | None,
    ) -> tuple[StepInputs, NDArray[np.float64]]:
        """The step's validated inputs (the virtual point set at the first step) and the augmented state.

        The speed is the model's own at the augmented state if it has one and no estimate is given.
        """
        m = measure(self.kite, q, wind, tether_length, reel_rate, speed_estimate)
        if self._tau is None:
            self._tau = self.initial_tau(m.q)
        measured_steering, measured_speed = model_measurements(self.config.model, steering, kite_speed)
        inputs = StepInputs(
            m.q, self._tau, m.wind, m.L, m.z, m.s, steering=measured_steering, kite_speed=measured_speed
        )
        xm = self._tracker.state(inputs)
        s_model = self._tracker.angular_speed(xm, inputs)
        if s_model is not None and speed_estimate is None:
            inputs = dataclasses.replace(inputs, speed=s_model)
        return inputs, xm

    def _start(
        self, xm: NDArray[np.float64], inputs: StepInputs, own_speed: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """The state the plan starts from, the NLP parameters and the speed [rad/s] of the solve.

        Without dead time that is the augmented state ``xm`` of the measurement; with it, the state
        predicted through the pending inputs (:class:`~kitempfc.control.deadtime.DeadTimePredictor`).
        The virtual-point bound, if any, is set from the speed.
        """
        p = self.ocp.parameters(
            xm,
            inputs.wind,
            self.kite.glide_ratio,
            inputs.tether_length,
            inputs.reel_rate,
            inputs.speed,
            self._path.parameter_vector,
            model=self._tracker.parameters(),
        )
        x0, s_start = xm, inputs.speed
        if self._delay:
            if self._deadtime.pending is None:
                start = (self._nominal_rate(float(xm[3]), inputs.speed), self._tracker.initial_command())
                self._deadtime.start(start)
            x0, p, s_start = self._deadtime.predict(xm, p, inputs, own_speed, self.kite.glide_ratio)
        lay = self.ocp.layout
        if lay.tau_bound is not None:
            p[lay.tau_bound] = self.tau_rate_bound(s_start)
        return x0, p, s_start

    def _send(
        self, xm: NDArray[np.float64], u: NDArray[np.float64], p: NDArray[np.float64], tau0: float
    ) -> float | None:
        """Pass the command ``u`` on: through the pending inputs, to the model's tracker; move the virtual point.

        Returns the rate [1/s] the virtual point moves at over the step, ``None`` for ``u[0]`` (no dead time).
        """
        rate: float | None = None
        acting = (float(u[0]), float(u[1]))  # the command the kite receives now
        if self._delay and self._deadtime.pending is not None:
            acting = self._deadtime.send(acting)
            rate = acting[0]
        self._tracker.commanded(xm, float(u[1]), acting, self._fns.advance_with(p))
        tau_next = tau0 + self.config.dt * (float(u[0]) if rate is None else rate)
        self._tau = tau_next if math.isfinite(tau_next) else tau0
        return rate

    def _fallback_command(
        self, inputs: StepInputs, x0: NDArray[np.float64], p: NDArray[np.float64], s_start: float, status: str
    ) -> tuple[NDArray[np.float64], str, str]:
        """The fallback chain's input at the plan's start ``x0``, the fallback's name and the step's status."""
        q_start = inputs.q if not self._delay else self._fns.output(x0, p)
        at_start = dataclasses.replace(inputs, q=q_start, tau=float(x0[3]), speed=s_start)
        u, fallback, note = self._fallback_input(at_start)
        return u, fallback, f"{status}; {note}" if note else status

    def _guarded_solve(self, x0: NDArray[np.float64], p: NDArray[np.float64], s0: float) -> BackendResult:
        """The step's solve behind the exception boundary (non-finite parameters are not passed on)."""
        if not np.isfinite(p).all():
            bad = nonfinite_parameters(self.ocp.layout, p)
            return failed_result(self.ocp, f"non-finite NLP parameters: {bad}; solve skipped")
        try:
            return self._solve(x0, p, s0)
        except Exception as exc:  # the exception boundary: a solver-side failure is a failed step
            return self._solver_exception(exc)

    def _solver_exception(self, exc: Exception) -> BackendResult:
        """Report an exception raised by the back end and recover its state (next solve cold)."""
        self._cold_next = True
        with contextlib.suppress(Exception):  # the report matters more than a failing clean-up
            self._reset_backend()
        return failed_result(self.ocp, f"solver-exception:{brief(exc)}")

    def _solve(self, x0: NDArray[np.float64], p: NDArray[np.float64], s0: float) -> BackendResult:
        """Warm-started solve from the shifted plan, the prepared real-time iteration, or the multi-start."""
        plan = self._plan
        if self._cold_next or not (self.config.warm_start and plan is not None):
            self._cold_next = False
            return self._multi_start(x0, p, s0)
        if plan.w is not None and not self.backend.uses_guess(p):
            # e.g. the real-time iteration with a prepared QP: it solves from its own iterate
            return self.backend.solve(plan.w, p, plan.lam_x, plan.lam_g)
        guess = self._warm.shifted(plan, x0, p)
        return self.backend.solve(guess.w, p, guess.lam_x, guess.lam_g)

    # --------------------------------------------------------------- internals
    def _clip(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        cfg = self.config
        out = np.array(u, dtype=float).reshape(NU)
        a, b = float(out[0]), float(out[1])  # scalar math: cheaper than numpy on two numbers
        if not (math.isfinite(a) and math.isfinite(b)):
            raise StateError(f"internal error: non-finite input {out} would reach the actuator")
        gmax = self._u_max
        return np.array([min(max(a, 0.0), cfg.u_tau_max), min(max(b, -gmax), gmax)])

    def _nominal_rate(self, tau: float, s: float) -> float:
        """Rate [1/s] at which the virtual point at ``tau`` keeps pace with a kite at the speed ``s`` [rad/s]."""
        bound = None if self.config.tau_speed_bound is None else self.tau_rate_bound(s)
        return vp.nominal_rate(self._path, tau, s, self.config.u_tau_max, bound)

    def _fallback_input(self, inputs: StepInputs) -> tuple[NDArray[np.float64], str, str]:
        """The fallback chain: policy, shifted plan, nominal rate; returns ``(u, fallback, note)``."""
        note = ""
        if self.fallback_policy is not None:
            u, name, note = policy_input(
                self.fallback_policy,
                inputs,
                path=self._path,
                kite=self.kite,
                tracker=self._tracker,
                command_kind=self.command_kind,
            )
            if u is not None:
                self._plan = None  # the old plan no longer matches the applied input
                return u, name, ""
        plan = self._plan
        if plan is not None and plan.age + 1 < plan.U.shape[0]:
            plan.age += 1
            return plan.U[plan.age].copy(), "shifted-plan", note
        straight = self._tracker.straight(inputs)
        return np.array([self._nominal_rate(inputs.tau, inputs.speed), straight]), "nominal-rate", note

    def _multi_start(self, x0: NDArray[np.float64], p: NDArray[np.float64], s0: float) -> BackendResult:
        """Solve from every configured cold-start guess; keep the converged one of least cost."""
        chosen = least_cost(self._cold_solve(kind, x0, p, s0) for kind in self.config.cold_start)
        if chosen is None:  # pragma: no cover - cold_start is validated non-empty
            raise ConfigurationError("cold_start must name at least one guess")
        return chosen

    def _cold_solve(self, kind: str, x0: NDArray[np.float64], p: NDArray[np.float64], s0: float) -> BackendResult:
        """The solve from the cold-start guess ``kind``; a raise is a failed solve (the others keep their chance)."""
        try:
            guess = self._warm.cold(kind, x0, p, self._path, self._nominal_rate(float(x0[3]), s0))
            return self.backend.solve(guess, p, None, None)
        except Exception as exc:  # one guess failing leaves the others their chance
            sol = self._solver_exception(exc)
            self._cold_next = False  # this is the cold start
            return sol
