r"""The MPFC optimal control problem (paper eq. 6) and its transcription.

:class:`MPFCConfig` holds the validated options. :class:`OCP` transcribes the
problem once, by direct multiple shooting with RK4, into a parametric NLP

.. math::

   \min_{w} J(w, p)\quad\text{s.t.}\quad g_{lb} \le g(w, p) \le g_{ub},
   \quad w_{lb} \le w \le w_{ub},

whose parameters ``p`` carry everything that changes between samples (the
measured state, wind, glide ratio, tether length, reel rate, sampled speed and
path parameters). The NLP is then solved many times without being rebuilt.

Decision variables, stage-wise (acados-style ``_0 ... _e`` naming)::

    w = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N],
    x_k = (theta, phi, gamma, tau),  u_k = (u_tau, u_gamma)

Discrete objective (rectangle rule on the nodes, ``delta`` the sample time)::

    J = delta * sum_k ( 1/2 |e_k|_Q^2 + |u_k|_R^2 ) + 1/2 |e_N|_Qf^2

with ``e_k = (theta - theta_ref, phi - phi_ref, wrap(gamma - gamma_ref))``.

Terminal constraints, at ``x_N`` and the last interval's control ``u_{N-1}``::

    (6d)  1/2 |e_N|_Q^2 + e_N^T Qf qdot_N <= 0,   qdot_N = f(q_N, u_{N-1})
    (6e)  e_N^T Qf m(tau_N) >= 0

``qdot(T)`` is the left derivative of the predicted trajectory at ``T``, i.e. it
is driven by the control acting on the last interval. An extra terminal control
would be a free variable that appears nowhere else: its heading-rate component
``e_gamma * Qf_33 * u_gamma`` alone could satisfy (6d) whenever ``e_gamma != 0``,
which makes the constraint nearly vacuous. See ``docs/ocp.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from . import _validate as v
from .errors import ConfigurationError
from .model import PHI_MAX, THETA_MAX, dynamics, speed
from .paths import PathFamily

__all__ = ["NU", "NX", "OCP", "MPFCConfig", "ParameterLayout"]

NX = 4  #: augmented state (theta, phi, gamma, tau)
NU = 2  #: input (u_tau, u_gamma)

Prediction = Literal["full", "sampled-speed"]
Graph = Literal["SX", "MX"]


def _diag3(name: str, value: Any, size: int) -> tuple[float, ...]:
    arr = v.vector(name, value, size)
    if np.any(arr < 0):
        raise ConfigurationError(f"{name} must be non-negative (diagonal weights), got {tuple(arr)}")
    return tuple(float(a) for a in arr)


@dataclass(frozen=True)
class MPFCConfig:
    r"""Validated options of the MPFC problem (defaults: the paper's eq. 12).

    Parameters
    ----------
    horizon : int
        Number of shooting intervals :math:`N` (>= 1). Default 10.
    dt : float
        Sampling time :math:`\delta` [s] (> 0). Default 0.1 s. ``T = N*dt``.
    Q, Q_e, R : tuple of float
        Diagonals of the stage weight :math:`Q` (3), the terminal weight
        :math:`Q_f` (3) and the input weight :math:`R` on ``(u_tau, u_gamma)`` (2).
    u_gamma_max : float
        Steering limit [rad/s], > 0. Default 20.
    u_tau_max : float
        Upper bound on the virtual speed [1/s] (> 0, ``inf`` allowed; the paper has none).
    terminal_penalty : bool
        Include :math:`\tfrac12\|e_N\|_{Q_f}^2`.
    terminal_decrease : bool
        Impose (6d).
    terminal_progress : bool
        Impose (6e).
    prediction : {"full", "sampled-speed"}
        Speed model of the prediction: the full model ``s(q, wind, E, L, z)`` or
        the speed sampled at the horizon start and held (scenario 2a).
    rk4_steps : int
        RK4 steps per shooting interval (>= 1). Default 1 (as in the paper).
    state_margin : float
        Margin [rad] kept from the open boundary of Q on ``x_1 ... x_N``:
        ``theta in [0, pi/2 - margin]``, ``|phi| <= pi/2 - margin``.
    graph : {"SX", "MX"}
        CasADi expression graph used for the NLP.
    solver : str
        Solver back end, a key of :data:`kitempfc.backends.BACKENDS`: ``"sqp"``
        (condensed SQP, compiled, converged to a KKT tolerance, IPOPT fallback),
        ``"rti"`` (real-time iteration, an approximation), ``"ipopt"``. The default
        ``"auto"`` is ``"sqp"``, or ``"ipopt"`` when ``solver_options`` holds
        ``"ipopt.*"`` keys (see ``docs/performance.md``).
    solver_options : mapping, optional
        Options passed to the plug-in, merged over the defaults of
        :func:`default_solver_options`. Keys are validated by CasADi when the
        NLP is built; unknown keys raise :class:`ConfigurationError`.
    warm_start : bool
        Warm start each solve from the shifted previous solution (primal and dual).
    cold_start : tuple of str
        Initial guesses tried at a cold start, best converged cost kept; any of
        ``"nominal-rate"``, ``"zero-rate"``, ``"reference"`` (see
        :mod:`kitempfc.controller`). One entry = a single cold solve.
    """

    horizon: int = 10
    dt: float = 0.1
    Q: tuple[float, float, float] = (1000.0, 1000.0, 3.0)
    Q_e: tuple[float, float, float] = (500.0, 500.0, 150.0)
    R: tuple[float, float] = (0.1, 0.01)
    u_gamma_max: float = 20.0
    u_tau_max: float = math.inf
    terminal_penalty: bool = True
    terminal_decrease: bool = True
    terminal_progress: bool = True
    prediction: Prediction = "full"
    rk4_steps: int = 1
    state_margin: float = 1e-3
    graph: Graph = "SX"
    solver: str = "auto"  # fast default, see kitempfc.backends.auto_backend
    solver_options: Mapping[str, Any] | None = None
    warm_start: bool = True
    cold_start: tuple[str, ...] = ("nominal-rate", "zero-rate", "reference")
    _frozen_options: tuple[tuple[str, Any], ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        v.positive_int("horizon N", self.horizon)
        v.positive("sampling time dt", self.dt, unit="s")
        object.__setattr__(self, "Q", _diag3("Q", self.Q, 3))
        object.__setattr__(self, "Q_e", _diag3("Q_e", self.Q_e, 3))
        object.__setattr__(self, "R", _diag3("R", self.R, 2))
        v.positive("u_gamma_max", self.u_gamma_max, unit="rad/s")
        if not (isinstance(self.u_tau_max, (int, float)) and self.u_tau_max > 0):
            raise ConfigurationError(f"u_tau_max must be > 0 (inf allowed), got {self.u_tau_max!r}")
        if self.prediction not in ("full", "sampled-speed"):
            raise ConfigurationError(f"prediction must be 'full' or 'sampled-speed', got {self.prediction!r}")
        if self.graph not in ("SX", "MX"):
            raise ConfigurationError(f"graph must be 'SX' or 'MX', got {self.graph!r}")
        v.positive_int("rk4_steps", self.rk4_steps)
        margin = v.nonnegative("state_margin", self.state_margin, unit="rad")
        if margin >= PHI_MAX:
            raise ConfigurationError(f"state_margin must be < pi/2, got {margin}")
        if self.solver_options is not None and not isinstance(self.solver_options, Mapping):
            raise ConfigurationError(f"solver_options must be a mapping, got {type(self.solver_options).__name__}")
        object.__setattr__(self, "solver_options", dict(self.solver_options or {}))
        guesses = tuple(self.cold_start) if not isinstance(self.cold_start, str) else (self.cold_start,)
        allowed = ("nominal-rate", "zero-rate", "reference")
        if not guesses or any(g not in allowed for g in guesses):
            raise ConfigurationError(f"cold_start must be a non-empty tuple of {allowed}, got {self.cold_start!r}")
        object.__setattr__(self, "cold_start", guesses)

    @property
    def horizon_time(self) -> float:
        """Prediction horizon ``T = N * dt`` [s]."""
        return self.horizon * self.dt

    def replace(self, **changes: Any) -> MPFCConfig:
        """Return a copy with some fields changed (validated again)."""
        fields = {k: getattr(self, k) for k in self.__dataclass_fields__ if not k.startswith("_")}
        fields.update(changes)
        return MPFCConfig(**fields)


def default_solver_options(solver: str, warm_start: bool) -> dict[str, Any]:
    """Defaults used for each solver plug-in (silent, tuned for MPC)."""
    if solver == "ipopt":
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-8,
            "ipopt.max_iter": 200,
            "print_time": False,
        }
        if warm_start:
            opts.update(
                {
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-8,
                    "ipopt.warm_start_mult_bound_push": 1e-8,
                    "ipopt.warm_start_slack_bound_push": 1e-8,
                    "ipopt.mu_init": 1e-4,
                }
            )
        return opts
    return {"print_time": False}


@dataclass(frozen=True)
class ParameterLayout:
    """Slices of the NLP parameter vector ``p``."""

    x0: slice
    wind: slice
    glide_ratio: int
    tether_length: int
    reel_rate: int
    sampled_speed: int
    path: slice
    size: int


class OCP:
    """Parametric multiple-shooting NLP of the MPFC problem, built once.

    Parameters
    ----------
    config : MPFCConfig
    family : PathFamily
        Path family; its parameter values are NLP parameters, so any member
        of the family can be followed without rebuilding.
    """

    def __init__(self, config: MPFCConfig, family: PathFamily) -> None:
        self.config = config
        self.family = family
        n_path = family.n_parameters
        self.layout = ParameterLayout(
            x0=slice(0, 4),
            wind=slice(4, 6),
            glide_ratio=6,
            tether_length=7,
            reel_rate=8,
            sampled_speed=9,
            path=slice(10, 10 + n_path),
            size=10 + n_path,
        )
        self._build()

    # ----------------------------------------------------------------- build
    def _build(self) -> None:
        cfg = self.config
        sym: Callable[..., Any] = ca.SX.sym if cfg.graph == "SX" else ca.MX.sym
        N = cfg.horizon
        lay = self.layout
        p = sym("p", lay.size)
        x0_hat = p[lay.x0]

        Qd = ca.DM(cfg.Q)
        Qe = ca.DM(cfg.Q_e)
        Rd = ca.DM(cfg.R)

        # --- continuous dynamics of the augmented state, as a Function so the
        # graph stays compact (one call node per RK4 stage).
        xs = ca.SX.sym("x", NX)
        us = ca.SX.sym("u", NU)
        ps = ca.SX.sym("p", lay.size)
        q_s = xs[0:3]
        if cfg.prediction == "full":
            s_s = speed(q_s, ps[lay.wind], ps[lay.glide_ratio], ps[lay.tether_length], ps[lay.reel_rate])
        else:
            s_s = ps[lay.sampled_speed]
        qdot = dynamics(q_s, us[1], s_s)
        f_ode = ca.Function("f_ode", [xs, us, ps], [ca.vertcat(qdot, us[0])], ["x", "u", "p"], ["xdot"])

        h = cfg.dt / cfg.rk4_steps
        xk = xs
        for _ in range(cfg.rk4_steps):
            k1 = f_ode(xk, us, ps)
            k2 = f_ode(xk + h / 2 * k1, us, ps)
            k3 = f_ode(xk + h / 2 * k2, us, ps)
            k4 = f_ode(xk + h * k3, us, ps)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.f_discrete = ca.Function("F", [xs, us, ps], [xk], ["x", "u", "p"], ["x_next"])
        self.f_ode = f_ode

        # --- path error e(x, p_path) with wrapped heading difference
        qref = self.family.reference(xs[3], ps[lay.path])
        m_ref = self.family.tangent(xs[3], ps[lay.path])
        dgam = xs[2] - qref[2]
        e_s = ca.vertcat(xs[0] - qref[0], xs[1] - qref[1], ca.atan2(ca.sin(dgam), ca.cos(dgam)))
        self.f_error = ca.Function("e", [xs, ps], [e_s, m_ref], ["x", "p"], ["e", "m"])

        # terminal constraint expressions as a function of (x_N, u_{N-1}, p)
        qdot_T = f_ode(xs, us, ps)[0:3]
        c6d = 0.5 * ca.dot(e_s, Qd * e_s) + ca.dot(e_s, Qe * qdot_T)
        c6e = ca.dot(e_s, Qe * m_ref)
        self.f_terminal = ca.Function("terminal", [xs, us, ps], [c6d, c6e], ["x", "u", "p"], ["c6d", "c6e"])

        # --- decision variables, stage-wise
        X = [sym(f"x_{k}", NX) for k in range(N + 1)]
        U = [sym(f"u_{k}", NU) for k in range(N)]
        w: list[Any] = []
        for k in range(N):
            w += [X[k], U[k]]
        w.append(X[N])

        J: Any = 0
        g: list[Any] = [X[0] - x0_hat]
        lbg: list[float] = [0.0] * NX
        ubg: list[float] = [0.0] * NX
        for k in range(N):
            e_k = self.f_error(X[k], p)[0]
            J += cfg.dt * (0.5 * ca.dot(e_k, Qd * e_k) + ca.dot(U[k], Rd * U[k]))
            g.append(X[k + 1] - self.f_discrete(X[k], U[k], p))
            lbg += [0.0] * NX
            ubg += [0.0] * NX
        e_N = self.f_error(X[N], p)[0]
        if cfg.terminal_penalty:
            J += 0.5 * ca.dot(e_N, Qe * e_N)
        c6d, c6e = self.f_terminal(X[N], U[N - 1], p)
        self.terminal_rows: dict[str, int] = {}
        row = NX * (N + 1)
        if cfg.terminal_decrease:
            g.append(c6d)
            lbg.append(-math.inf)
            ubg.append(0.0)
            self.terminal_rows["6d"] = row
            row += 1
        if cfg.terminal_progress:
            g.append(c6e)
            lbg.append(0.0)
            ubg.append(math.inf)
            self.terminal_rows["6e"] = row
            row += 1

        self.w = ca.vertcat(*w)
        self.p = p
        self.J = J
        self.g = ca.vertcat(*g)
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)
        self.n_w = int(self.w.shape[0])
        self.n_g = int(self.g.shape[0])

        # --- variable bounds
        big = math.inf
        th_hi = THETA_MAX - cfg.state_margin
        ph_hi = PHI_MAX - cfg.state_margin
        x_lb = np.array([0.0, -ph_hi, -big, -big])
        x_ub = np.array([th_hi, ph_hi, big, big])
        u_lb = np.array([0.0, -cfg.u_gamma_max])
        u_ub = np.array([cfg.u_tau_max, cfg.u_gamma_max])
        lbw: list[NDArray[np.float64]] = []
        ubw: list[NDArray[np.float64]] = []
        for k in range(N):
            if k == 0:  # x_0 is fixed by the equality constraint
                lbw.append(np.full(NX, -big))
                ubw.append(np.full(NX, big))
            else:
                lbw.append(x_lb)
                ubw.append(x_ub)
            lbw += [u_lb]
            ubw += [u_ub]
        lbw.append(x_lb)
        ubw.append(x_ub)
        self.lbw = np.concatenate(lbw)
        self.ubw = np.concatenate(ubw)

        # index helpers
        stride = NX + NU
        self.x_index = np.array([[k * stride + i for i in range(NX)] for k in range(N + 1)])
        self.u_index = np.array([[k * stride + NX + i for i in range(NU)] for k in range(N)])

    # ---------------------------------------------------------------- helpers
    def nlp_dict(self) -> dict[str, Any]:
        """The NLP as a CasADi ``{'x', 'p', 'f', 'g'}`` dictionary."""
        return {"x": self.w, "p": self.p, "f": self.J, "g": self.g}

    def parameters(
        self,
        x0: NDArray[np.float64],
        wind: NDArray[np.float64],
        glide_ratio: float,
        tether_length: float,
        reel_rate: float,
        sampled_speed: float,
        path_parameters: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Assemble the parameter vector ``p``."""
        lay = self.layout
        p = np.empty(lay.size)
        p[lay.x0] = x0
        p[lay.wind] = wind
        p[lay.glide_ratio] = glide_ratio
        p[lay.tether_length] = tether_length
        p[lay.reel_rate] = reel_rate
        p[lay.sampled_speed] = sampled_speed
        p[lay.path] = path_parameters
        return p

    def pack(self, X: NDArray[np.float64], U: NDArray[np.float64]) -> NDArray[np.float64]:
        """Stack state ``(N+1, 4)`` and input ``(N, 2)`` trajectories into ``w``."""
        w = np.empty(self.n_w)
        w[self.x_index] = X
        w[self.u_index] = U
        return w

    def unpack(self, w: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Split ``w`` into state ``(N+1, 4)`` and input ``(N, 2)`` trajectories."""
        w = np.asarray(w, dtype=float).reshape(-1)
        return w[self.x_index], w[self.u_index]
