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

The dynamics, the heading and any further states come from the prediction model
(``MPFCConfig.model``, :mod:`kitempfc.ocp.models`): with the steering model
``x_k = (theta, phi, gamma, tau, delta)`` and ``u_k = (u_tau, delta_set)``; the sizes are
``OCP.nx`` and ``OCP.nu``, and the path error is taken of the model's output
``q = (theta, phi, gamma)`` of ``x``.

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

Optional rows after the terminal constraints (``OCP.stage_rows``), one per stage:
``u_tau,k <= b`` with the per-step bound ``b`` an NLP parameter (``MPFCConfig.tau_speed_bound``),
then the model's own rows (:meth:`~kitempfc.ocp.models.PredictionModel.stage_rows`, e.g. the
steering model's ``|delta_set,k - delta_set,k-1| <= rate_max * delta``, the first against the
last command, an NLP parameter). Without these options the NLP is the paper's, number for number.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..system.model import PHI_MAX, THETA_MAX
from ..system.paths import PathFamily
from .config import MPFCConfig
from .models import ParameterView

__all__ = ["NU", "NX", "OCP", "ParameterLayout"]

NX = 4  #: augmented state (theta, phi, gamma, tau) of the paper's model (``OCP.nx``: 5 with steering)
NU = 2  #: input (u_tau, u_gamma), or (u_tau, delta_set) with the steering model


@dataclass(frozen=True)
class ParameterLayout:
    """Slices of the NLP parameter vector ``p``.

    ``model`` maps the prediction model's own parameters
    (:attr:`~kitempfc.ocp.models.PredictionModel.parameter_names`) to their index.
    """

    x0: slice
    wind: slice
    glide_ratio: int
    tether_length: int
    reel_rate: int
    sampled_speed: int
    path: slice
    size: int
    tau_bound: int | None = None
    model: dict[str, int] = field(default_factory=dict)

    def view(self, p: Any) -> ParameterView:
        """The entries of ``p`` a prediction model reads."""
        return ParameterView(
            wind=p[self.wind],
            glide_ratio=p[self.glide_ratio],
            tether_length=p[self.tether_length],
            reel_rate=p[self.reel_rate],
            sampled_speed=p[self.sampled_speed],
            model={name: p[i] for name, i in self.model.items()},
        )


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
        #: sizes of the augmented state and the input
        self.nx = config.nx
        self.nu = NU
        n_path = family.n_parameters
        o = self.nx
        size = o + 6 + n_path
        tau_bound = None
        if config.tau_speed_bound is not None:
            tau_bound, size = size, size + 1
        model_parameters = {name: size + i for i, name in enumerate(config.model.parameter_names)}
        size += len(model_parameters)
        self.layout = ParameterLayout(
            x0=slice(0, o),
            wind=slice(o, o + 2),
            glide_ratio=o + 2,
            tether_length=o + 3,
            reel_rate=o + 4,
            sampled_speed=o + 5,
            path=slice(o + 6, o + 6 + n_path),
            size=size,
            tau_bound=tau_bound,
            model=model_parameters,
        )
        self._build()

    # ----------------------------------------------------------------- build
    def _build(self) -> None:
        cfg = self.config
        sym: Callable[..., Any] = ca.SX.sym if cfg.graph == "SX" else ca.MX.sym
        p = sym("p", self.layout.size)
        self._build_model_functions()
        self._build_nlp(sym, p)
        self._build_bounds()

    def _build_model_functions(self) -> None:
        """``f_ode``, ``f_discrete`` (RK4), ``f_error`` and ``f_terminal`` as CasADi SX functions."""
        cfg = self.config
        lay = self.layout
        Qd = ca.DM(cfg.Q)
        Qf = ca.DM(cfg.Q_f)

        # --- continuous dynamics of the augmented state, as a Function so the
        # graph stays compact (one call node per RK4 stage).
        xs = ca.SX.sym("x", self.nx)
        us = ca.SX.sym("u", self.nu)
        ps = ca.SX.sym("p", lay.size)
        model = cfg.model
        pv = lay.view(ps)
        xdot = model.xdot(xs, us, pv, cfg)
        f_ode = ca.Function("f_ode", [xs, us, ps], [xdot], ["x", "u", "p"], ["xdot"])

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

        # --- path error e(x, p_path) of the model's output q, with wrapped heading difference
        q_out = model.output(xs, pv)
        qref = self.family.reference(xs[3], ps[lay.path])
        m_ref = self.family.tangent(xs[3], ps[lay.path])
        dgam = q_out[2] - qref[2]
        e_s = ca.vertcat(q_out[0] - qref[0], q_out[1] - qref[1], ca.atan2(ca.sin(dgam), ca.cos(dgam)))
        self.f_error = ca.Function("e", [xs, ps], [e_s, m_ref], ["x", "p"], ["e", "m"])
        #: the model's output ``q = (theta, phi, gamma)`` of an augmented state
        self.f_output = ca.Function("q_of_x", [xs, ps], [q_out], ["x", "p"], ["q"])

        # terminal constraint expressions as a function of (x_N, u_{N-1}, p); qdot of the model's output
        qdot_T = model.output_rate(xs, f_ode(xs, us, ps), pv)
        c6d = 0.5 * ca.dot(e_s, Qd * e_s) + ca.dot(e_s, Qf * qdot_T)
        c6e = ca.dot(e_s, Qf * m_ref)
        self.f_terminal = ca.Function("terminal", [xs, us, ps], [c6d, c6e], ["x", "u", "p"], ["c6d", "c6e"])

    def _build_nlp(self, sym: Callable[..., Any], p: Any) -> None:
        """Decision variables (stage-wise), objective and constraints, with their bounds ``lbg``, ``ubg``."""
        cfg = self.config
        N = cfg.horizon
        x0_hat = p[self.layout.x0]
        Qd = ca.DM(cfg.Q)
        Qf = ca.DM(cfg.Q_f)
        Rd = ca.DM(cfg.R)

        # --- decision variables, stage-wise
        nx = self.nx
        X = [sym(f"x_{k}", nx) for k in range(N + 1)]
        U = [sym(f"u_{k}", self.nu) for k in range(N)]
        w: list[Any] = []
        for k in range(N):
            w += [X[k], U[k]]
        w.append(X[N])

        J: Any = 0
        g: list[Any] = [X[0] - x0_hat]
        lbg: list[float] = [0.0] * nx
        ubg: list[float] = [0.0] * nx
        for k in range(N):
            e_k = self.f_error(X[k], p)[0]
            J += cfg.dt * (0.5 * ca.dot(e_k, Qd * e_k) + ca.dot(U[k], Rd * U[k]))
            g.append(X[k + 1] - self.f_discrete(X[k], U[k], p))
            lbg += [0.0] * nx
            ubg += [0.0] * nx
        e_N = self.f_error(X[N], p)[0]
        if cfg.terminal_penalty:
            J += 0.5 * ca.dot(e_N, Qf * e_N)
        #: the prediction model's own least-squares terms (``J`` gains ``1/2 |r|^2``; empty for the paper's model)
        self.model_residual: Any = ca.vertcat(*cfg.model.residuals(X, U, self.layout.view(p), cfg))
        if self.model_residual.numel() > 0:
            J += 0.5 * ca.dot(self.model_residual, self.model_residual)
        c6d, c6e = self.f_terminal(X[N], U[N - 1], p)
        self.terminal_rows: dict[str, int] = {}
        row = nx * (N + 1)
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
        #: first rows in ``g`` of the per-stage rows after the terminal constraints, by name
        self.stage_rows: dict[str, int] = {}
        lay = self.layout
        if lay.tau_bound is not None:  # u_tau,k <= c s_0 / max|m|_S, the bound a parameter
            self.stage_rows["tau-bound"] = row
            for k in range(N):
                g.append(U[k][0] - p[lay.tau_bound])
                lbg.append(-math.inf)
                ubg.append(0.0)
            row += N
        for name, rows, low, high in cfg.model.stage_rows(U, lay.view(p), cfg):
            self.stage_rows[name] = row
            for r in rows:
                g.append(r)
                lbg.append(low)
                ubg.append(high)
            row += len(rows)

        self.w = ca.vertcat(*w)
        self.p = p
        self.J = J
        self.g = ca.vertcat(*g)
        self.lbg = np.array(lbg)
        self.ubg = np.array(ubg)
        self.n_w = int(self.w.shape[0])
        self.n_g = int(self.g.shape[0])

    def _build_bounds(self) -> None:
        """Variable bounds ``lbw``, ``ubw`` and the stage-wise index arrays ``x_index``, ``u_index``."""
        cfg = self.config
        N = cfg.horizon
        big = math.inf
        th_hi = THETA_MAX - cfg.state_margin
        ph_hi = PHI_MAX - cfg.state_margin
        nx, nu = self.nx, self.nu
        x_lb = np.array([0.0, -ph_hi, -big, -big] + [-big] * (nx - 4))
        x_ub = np.array([th_hi, ph_hi, big, big] + [big] * (nx - 4))
        u_max = cfg.model.input_box(cfg)
        u_lb = np.array([0.0, -u_max])
        u_ub = np.array([cfg.u_tau_max, u_max])
        lbw: list[NDArray[np.float64]] = []
        ubw: list[NDArray[np.float64]] = []
        for k in range(N):
            if k == 0:  # x_0 is fixed by the equality constraint
                lbw.append(np.full(nx, -big))
                ubw.append(np.full(nx, big))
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
        stride = nx + nu
        self.x_index = np.array([[k * stride + i for i in range(nx)] for k in range(N + 1)])
        self.u_index = np.array([[k * stride + nx + i for i in range(nu)] for k in range(N)])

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
        *,
        tau_bound: float = math.inf,
        model: dict[str, float] | None = None,
    ) -> NDArray[np.float64]:
        """Assemble ``p`` (``tau_bound`` [1/s] if in the layout; ``model``: the prediction model's parameters
        by name, the model's defaults for those not given)."""
        lay = self.layout
        p = np.empty(lay.size)
        if lay.tau_bound is not None:
            p[lay.tau_bound] = tau_bound
        if lay.model:
            values = model if model is not None and lay.model.keys() <= model.keys() else None
            if values is None:  # the model's defaults for the names not given
                values = {**self.config.model.parameter_defaults(), **(model or {})}
            for name, i in lay.model.items():
                p[i] = values[name]
        p[lay.x0] = x0
        p[lay.wind] = wind
        p[lay.glide_ratio] = glide_ratio
        p[lay.tether_length] = tether_length
        p[lay.reel_rate] = reel_rate
        p[lay.sampled_speed] = sampled_speed
        p[lay.path] = path_parameters
        return p

    def pack(self, X: NDArray[np.float64], U: NDArray[np.float64]) -> NDArray[np.float64]:
        """Stack state ``(N+1, nx)`` and input ``(N, 2)`` trajectories into ``w``."""
        w = np.empty(self.n_w)
        w[self.x_index] = X
        w[self.u_index] = U
        return w

    def unpack(self, w: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Split ``w`` into state ``(N+1, nx)`` and input ``(N, 2)`` trajectories."""
        w = np.asarray(w, dtype=float).reshape(-1)
        return w[self.x_index], w[self.u_index]
