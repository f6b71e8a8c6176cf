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
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as v
from .._build.codegen import BufferedFunction
from ..errors import ConfigurationError, StateError
from ..ocp import NU, OCP, MPFCConfig
from ..ocp.models import StepInputs
from ..solvers import Backend, BackendResult, SolverOptions, SQPOptions, make_backend
from ..system.model import PHI_MAX, THETA_MAX, KiteParameters, check_state, speed, wrap_angle
from ..system.paths import Path
from ..system.plants import InputKind
from .types import FallbackPolicy, PlanDiagnostics, StepResult
from .warmstart import Plan, WarmStart

__all__ = ["MPFController"]

#: Longest exception message kept in a step's status.
_STATUS_MESSAGE_CHARS = 160


def _brief(exc: BaseException) -> str:
    """``"<type>: <message>"`` on one line, shortened for a status string."""
    first = " ".join(str(exc).split())  # one line
    if len(first) > _STATUS_MESSAGE_CHARS:
        first = first[: _STATUS_MESSAGE_CHARS - 3] + "..."
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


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


@dataclass(frozen=True)
class _Measurement:
    """The validated inputs of one step: ``q`` (3,) [rad], wind (2,) [m/s], ``L`` [m], ``z`` [m/s], ``s`` [rad/s]."""

    q: NDArray[np.float64]
    wind: NDArray[np.float64]
    L: float
    z: float
    s: float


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
        if fallback is not None and not callable(fallback):
            raise ConfigurationError(
                f"fallback must be a FallbackPolicy (callable (q, tau, *, path, wind, tether_length, reel_rate) "
                f"-> (u_tau, u_gamma)) or None, got {fallback!r} ({type(fallback).__name__})"
            )
        self.kite = kite if kite is not None else KiteParameters()
        self.config = config if config is not None else MPFCConfig()
        self.config.model.check_path(path, self.kite, self.config)
        self._path = path
        self.ocp = OCP(self.config, path.family)
        self.solver_options = SQPOptions() if solver is None else solver
        self.backend = make_backend(self.ocp, self.solver_options)
        # Buffered evaluation of the small OCP functions used every step (a plain CasADi call
        # from Python costs 20-50 us of argument conversion; see kitempfc._build.codegen).
        self._f_terminal = BufferedFunction(self.ocp.f_terminal)
        self._f_error = BufferedFunction(self.ocp.f_error)
        self._f_discrete = BufferedFunction(self.ocp.f_discrete)
        self._f_output = BufferedFunction(self.ocp.f_output)
        self._output_is_state = self.config.model.output_is_state
        self._warm = WarmStart(self.ocp, self._f_discrete)
        self._x_index = self.ocp.x_index
        self._u_index = self.ocp.u_index
        self.fallback_policy = fallback
        self._Qf = np.asarray(self.config.Q_f)
        self._tau: float | None = None
        self._plan: Plan | None = None
        self._cold_next = False  # after a solve that raised, start the next one cold
        self._delay = self.config.delay_samples
        self._pending: deque[tuple[float, float]] | None = None  # the last d commands (u_tau, u_1)
        self._tracker = self.config.model.tracker(self.config)  # the model's own state between steps
        self._u_max = self.config.model.input_bound(self.config)
        self._has_steering = "delta" in self.config.model.extra_states
        self._path_speed_max = self._checked_path_speed(path)

    @property
    def command_kind(self) -> InputKind:
        """What ``u[1]`` is: the prediction model's input (the heading rate, or the set steering)."""
        return self.config.model.command_kind

    @property
    def dt(self) -> float:
        """Sampling time [s] (``config.dt``)."""
        return self.config.dt

    @property
    def command_bound(self) -> float:
        """The bound of ``|u[1]|``: ``u_gamma_max`` [rad/s], or the steering model's ``delta_max`` [-]."""
        return self._u_max

    @property
    def u_gamma_max(self) -> float:
        """The heading-rate bound [rad/s] paths are checked against (``config.u_gamma_max``)."""
        return self.config.u_gamma_max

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

    def _checked_path_speed(self, path: Path) -> float:
        """``max_tau |m(tau)|_S`` of ``path``; with ``tau_speed_bound``, refuses a bound the path cannot keep."""
        c = self.config.tau_speed_bound
        if c is None:
            return math.nan
        grid = path.grid(2000)
        metric = np.hypot(grid.m[:, 0], grid.m[:, 1] * np.cos(grid.q[:, 0]))
        m_max, m_min = float(np.max(metric)), float(np.min(metric))
        if not c > m_max / m_min:
            raise ConfigurationError(
                f"tau_speed_bound c = {c:g} is too small for path {path!r}: the bound u_tau <= c s / max|m|_S "
                f"must let the virtual point keep pace with a kite on the path, u_tau = s / |m(tau)|_S, so c must "
                f"exceed max|m|_S / min|m|_S = {m_max / m_min:.4g} ({m_max:.4g} / {m_min:.4g})"
            )
        return m_max

    def tau_rate_bound(self, s: float) -> float:
        """The per-step bound ``c * max(s, 0) / max|m|_S`` [1/s] on ``u_tau`` (``inf`` without ``tau_speed_bound``)."""
        c = self.config.tau_speed_bound
        if c is None:
            return math.inf
        bound = c * max(s, 0.0) / self._path_speed_max
        return min(bound, self.config.u_tau_max) if math.isfinite(bound) else 0.0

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
            self._path_speed_max = self._checked_path_speed(path)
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
        self._pending = None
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
        m = self._measure(q, wind, tether_length, reel_rate, speed_estimate)
        if self._tau is None:
            self._tau = self.initial_tau(m.q)
        tau0 = self._tau
        measured_steering = math.nan
        if steering is not None:
            if not self._has_steering:
                raise ConfigurationError(
                    "steering (the measured actual steering) is only used by a prediction model with the actual "
                    "steering as a state (MPFCConfig(model=SteeringModel(...))); this controller's model is "
                    f"{type(self.config.model).__name__}"
                )
            measured_steering = v.finite("steering (actual steering delta)", steering)
        measured_speed = math.nan
        if kite_speed is not None:
            if "u" not in self.config.model.extra_states:
                raise ConfigurationError(
                    "kite_speed (the measured kite speed) is only used by a prediction model with the speed as a "
                    "state (MPFCConfig(model=DynamicSteeringModel(...))); this controller's model is "
                    f"{type(self.config.model).__name__}"
                )
            measured_speed = v.positive("kite_speed", kite_speed, unit="m/s")
        inputs = StepInputs(m.q, tau0, m.wind, m.L, m.z, m.s, steering=measured_steering, kite_speed=measured_speed)
        xm = self._tracker.state(inputs)
        s_model = self._tracker.angular_speed(xm, inputs)
        if s_model is not None and speed_estimate is None:
            m = dataclasses.replace(m, s=s_model)
            inputs = dataclasses.replace(inputs, speed=s_model)
        p = self.ocp.parameters(
            xm,
            m.wind,
            self.kite.glide_ratio,
            m.L,
            m.z,
            m.s,
            self._path.parameter_vector,
            model=self._tracker.parameters(),
        )
        x0, s_start = xm, m.s
        if self._delay:
            x0, p, s_start = self._predict(xm, p, inputs, speed_estimate is None)
        lay = self.ocp.layout
        if lay.tau_bound is not None:
            p[lay.tau_bound] = self.tau_rate_bound(s_start)

        t_start = time.perf_counter()
        sol = self._guarded_solve(x0, p, s_start)
        solve_time = time.perf_counter() - t_start
        w = sol.w
        X = w[self._x_index]
        U = w[self._u_index]
        finite = bool(np.isfinite(w).all())
        c6d, c6e = self._terminal_values(X, U, p) if finite else (math.nan, math.nan)
        success, status, fallback = sol.success, sol.status, ""
        if success and not finite:
            success, status = False, f"{status}; non-finite iterate"
        if success:
            u = U[0].copy()
            self._plan = Plan(X=X, U=U, lam_x=sol.lam_x, lam_g=sol.lam_g, w=w)
        else:
            q_start = m.q if not self._delay else self._output(x0, p)
            u, fallback, note = self._fallback_input(
                dataclasses.replace(inputs, q=q_start, tau=float(x0[3]), speed=s_start)
            )
            if note:
                status = f"{status}; {note}"
        u = self._clip(u)
        fe = self._f_error
        fe.inputs[0][:] = xm
        fe.inputs[1][:] = p
        fe.eval()
        e0 = fe.outputs[0].copy()
        rate: float | None = None
        pending = self._pending  # set by _predict when there is a dead time
        acting = (float(u[0]), float(u[1]))  # the command the kite receives now
        if self._delay and pending is not None:
            pending.append(acting)
            acting = pending.popleft()
            rate = acting[0]
        self._tracker.commanded(xm, float(u[1]), acting, self._advance_with(p))
        tau_next = tau0 + self.config.dt * (float(u[0]) if rate is None else rate)
        self._tau = tau_next if math.isfinite(tau_next) else tau0
        return StepResult(
            u=u,
            tau=tau0,
            error=e0,
            success=success,
            status=status,
            iterations=sol.iterations,
            solve_time=solve_time,
            fallback=fallback,
            tau_rate=rate,
            plan=PlanDiagnostics(X, U, sol.cost, c6d, c6e),
        )

    def _output(self, x: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
        """The kite state ``(theta, phi, gamma)`` of the augmented state ``x`` (the model's output)."""
        if self._output_is_state:
            return x[:3].copy()
        fo = self._f_output
        fo.inputs[0][:] = x
        fo.inputs[1][:] = p
        fo.eval()
        q = fo.outputs[0].copy()
        q[2] = wrap_angle(float(q[2]))
        return q

    def _advance_with(self, p: NDArray[np.float64]) -> Any:
        """The model's one-sample map ``(x, u) -> x_next`` with the parameters ``p`` (for the model's tracker)."""
        fd = self._f_discrete

        def advance(x: NDArray[np.float64], u: tuple[float, float]) -> NDArray[np.float64]:
            fd.inputs[0][:] = x
            fd.inputs[1][:] = u
            fd.inputs[2][:] = p
            fd.eval()
            return fd.outputs[0]

        return advance

    def _predict(
        self, xm: NDArray[np.float64], p: NDArray[np.float64], m: StepInputs, own_speed: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """The state when the next command takes effect: ``xm`` propagated through the pending inputs.

        Returns the predicted ``(theta, phi, gamma, tau)`` (heading wrapped), the NLP parameters
        starting there and the speed [rad/s] used by the solve (recomputed at the predicted
        state unless the caller gave an estimate).
        """
        pending = self._pending
        if pending is None:
            start = (self._nominal_rate(float(xm[3]), m.speed), self._tracker.initial_command())
            pending = self._pending = deque([start] * self._delay)
        fd = self._f_discrete
        fin = fd.inputs
        x = xm
        for u in pending:
            fin[0][:] = x
            fin[1][:] = u
            fin[2][:] = p
            fd.eval()
            x = fd.outputs[0].copy()
        x[2] = wrap_angle(float(x[2]))
        s = m.speed
        th, ph = float(x[0]), float(x[1])
        if own_speed and 0.0 <= th < THETA_MAX and abs(ph) < PHI_MAX and math.isfinite(float(x[2])):
            own = self._tracker.angular_speed(x, m)
            if own is not None:
                s = own
            else:
                wind = (float(m.wind[0]), float(m.wind[1]))
                s = speed((th, ph, float(x[2])), wind, self.kite.glide_ratio, m.tether_length, m.reel_rate)
        lay = self.ocp.layout
        p = p.copy()
        p[lay.x0] = x
        p[lay.sampled_speed] = s
        return x, p, s

    def _measure(
        self,
        q: ArrayLike,
        wind: ArrayLike,
        tether_length: float | None,
        reel_rate: float,
        speed_estimate: float | None,
    ) -> _Measurement:
        """Validate the step's inputs (scalar fast paths; the documented errors otherwise)."""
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
        if speed_estimate is None:
            s0 = speed((th, ph, ga), (wx, wy), self.kite.glide_ratio, L, z)
        else:
            s0 = v.finite("speed_estimate", speed_estimate, unit="rad/s")
        return _Measurement(np.array([th, ph, ga]), np.array([wx, wy]), L, z, s0)

    def _failed(self, status: str) -> BackendResult:
        """A failed solve without an iterate (``w`` all NaN)."""
        ocp = self.ocp
        return BackendResult(
            w=np.full(ocp.n_w, math.nan),
            lam_x=np.zeros(ocp.n_w),
            lam_g=np.zeros(ocp.n_g),
            cost=math.nan,
            success=False,
            status=status,
            iterations=0,
        )

    def _guarded_solve(self, x0: NDArray[np.float64], p: NDArray[np.float64], s0: float) -> BackendResult:
        """The step's solve behind the exception boundary (non-finite parameters are not passed on)."""
        if not np.isfinite(p).all():
            lay = self.ocp.layout
            parts = {
                "x0 (theta, phi, gamma, tau)": p[lay.x0],
                "wind": p[lay.wind],
                "glide ratio": p[lay.glide_ratio],
                "tether length": p[lay.tether_length],
                "reel rate": p[lay.reel_rate],
                "sampled speed": p[lay.sampled_speed],
                "path parameters": p[lay.path],
            }
            if lay.tau_bound is not None:
                parts["tau bound"] = p[lay.tau_bound : lay.tau_bound + 1]
            parts.update({n.replace("_", " "): p[i : i + 1] for n, i in lay.model.items()})
            bad = ", ".join(
                f"{n} = {np.round(val, 6).tolist()}" for n, val in parts.items() if not np.isfinite(val).all()
            )
            return self._failed(f"non-finite NLP parameters: {bad}; solve skipped")
        try:
            return self._solve(x0, p, s0)
        except Exception as exc:  # the exception boundary: a solver-side failure is a failed step
            return self._solver_exception(exc)

    def _solver_exception(self, exc: Exception) -> BackendResult:
        """Report an exception raised by the back end and recover its state (next solve cold)."""
        self._cold_next = True
        with contextlib.suppress(Exception):  # the report matters more than a failing clean-up
            self._reset_backend()
        return self._failed(f"solver-exception:{_brief(exc)}")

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

    def _terminal_values(
        self, X: NDArray[np.float64], U: NDArray[np.float64], p: NDArray[np.float64]
    ) -> tuple[float, float]:
        """Left-hand sides of (6d) and (6e) at the predicted ``x_N``, ``u_{N-1}``."""
        ft = self._f_terminal
        ti = ft.inputs
        ti[0][:] = X[-1]
        ti[1][:] = U[-1]
        ti[2][:] = p
        ft.eval()
        return float(ft.outputs[0][0]), float(ft.outputs[1][0])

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
        """Rate ``s / ||(theta', phi' cos theta)||`` [1/s] at which the virtual point keeps pace (0 if undefined)."""
        sample = self._path.sample(np.array([tau]))
        m, th = sample.m[0], sample.q[0, 0]
        rate = min(max(s, 0.0) / max(math.hypot(m[0], m[1] * math.cos(th)), 1e-9), self.config.u_tau_max)
        if self.config.tau_speed_bound is not None:
            rate = min(rate, self.tau_rate_bound(s))
        return rate if math.isfinite(rate) else 0.0

    def _policy_input(self, inputs: StepInputs) -> tuple[NDArray[np.float64] | None, str, str]:
        """The explicit policy's input, its name and, if it gave none, why (``(None, name, note)``)."""
        policy = self.fallback_policy
        name = str(getattr(policy, "name", "policy"))
        q, wind, L, z = inputs.q, inputs.wind, inputs.tether_length, inputs.reel_rate
        try:
            raw = policy(q.copy(), inputs.tau, path=self._path, wind=wind.copy(), tether_length=L, reel_rate=z)  # type: ignore[misc]
            u = np.asarray(raw, dtype=float).reshape(-1)
        except Exception as exc:  # a failing policy must not end the step: the chain goes on
            return None, name, f"fallback policy {name!r} raised {_brief(exc)}"
        if u.size != NU or not np.all(np.isfinite(u)):
            return None, name, f"fallback policy {name!r} returned {raw!r}, not two finite numbers"
        if self.command_kind is not InputKind.HEADING_RATE:  # the policy's heading rate, as the model's command
            at_q = dataclasses.replace(inputs, speed=speed(q, wind, self.kite.glide_ratio, L, z))
            u = np.array([u[0], self._tracker.from_heading_rate(float(u[1]), at_q)])
        return u, name, ""

    def _fallback_input(self, inputs: StepInputs) -> tuple[NDArray[np.float64], str, str]:
        """The fallback chain: policy, shifted plan, nominal rate; returns ``(u, fallback, note)``."""
        note = ""
        if self.fallback_policy is not None:
            u, name, note = self._policy_input(inputs)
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
        best: BackendResult | None = None
        first: BackendResult | None = None
        iterations = 0
        for kind in self.config.cold_start:
            try:
                guess = self._warm.cold(kind, x0, p, self._path, self._nominal_rate(float(x0[3]), s0))
                sol = self.backend.solve(guess, p, None, None)
            except Exception as exc:  # one guess failing leaves the others their chance
                sol = self._solver_exception(exc)
                self._cold_next = False  # this is the cold start
            iterations += max(sol.iterations, 0)
            first = first or sol
            if sol.success and (best is None or sol.cost < best.cost):
                best = sol
        chosen = best if best is not None else first
        if chosen is None:  # pragma: no cover - cold_start is validated non-empty
            raise ConfigurationError("cold_start must name at least one guess")
        return dataclasses.replace(chosen, iterations=iterations)
