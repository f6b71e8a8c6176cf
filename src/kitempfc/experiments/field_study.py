r"""Convergence-field figures of the study: the existence map of problem (11) and Proposition 6.

* :func:`existence_map` / :func:`plot_field_existence`: the set ``S`` where the
  field of problem (11) exists and the level set ``V_alpha`` in the
  ``(phi, theta)`` plane (``field_existence.png`` of ``kitempfc study``);
* :func:`proposition6_run` / :func:`plot_proposition6` /
  :func:`proposition6_markdown`: ``V_T`` and the bound of Proposition 6 along a
  run of the field controller (``proposition6.png`` and the table in ``study.md``).

Background and the numbers these produce: ``docs/field.md`` §7-8. matplotlib is
imported only inside the plotting functions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..control.field import convergence_field
from ..control.field_controller import FieldController
from ..ocp import MPFCConfig
from ..system.model import KiteParameters, dynamics, wrap_angle
from ..system.paths import Path, lemniscate, path_error
from ..system.plants import Plant

__all__ = [
    "ExistenceMap",
    "Proposition6Run",
    "consistent_heading",
    "existence_map",
    "plot_field_existence",
    "plot_proposition6",
    "proposition6_markdown",
    "proposition6_run",
]


# --------------------------------------------------------- field existence
@dataclass(frozen=True)
class ExistenceMap:
    """The set ``S`` and the level set ``V_alpha`` on a ``(phi, theta)`` grid.

    Attributes
    ----------
    phi, theta : ndarray (n,), (n,)
        Grid axes [rad].
    exists : ndarray (n, n) bool
        Field exists (rows: theta, columns: phi).
    V : ndarray (n, n)
        ``V_T = 1/2 ||e||_{Q_f}^2`` at each grid point.
    alpha : float
        Largest level with ``{V_T <= alpha}`` inside ``S`` on the grid.
    tau, gamma : float
        The fixed path parameter and heading.
    """

    phi: NDArray[np.float64]
    theta: NDArray[np.float64]
    exists: NDArray[np.bool_]
    V: NDArray[np.float64]
    alpha: float
    tau: float
    gamma: float


def existence_map(
    path: Path | None = None,
    tau: float = 0.5,
    gamma: float | None = None,
    *,
    n: int = 200,
    half_width: float = 0.5,
    kite: KiteParameters | None = None,
    wind: Sequence[float] = (10.0, 0.0),
    Q: Sequence[float] = (1000.0, 1000.0, 3.0),
    Q_f: Sequence[float] = (500.0, 500.0, 150.0),
) -> ExistenceMap:
    """Evaluate where the field exists for fixed ``tau`` and heading ``gamma`` (default ``gamma_ref(tau)``)."""
    pth = path if path is not None else lemniscate()
    ref = pth.sample(np.array([tau])).q[0]
    gam = float(ref[2]) if gamma is None else float(gamma)
    th = np.linspace(max(ref[0] - half_width, 0.0), min(ref[0] + half_width, math.pi / 2 - 1e-3), n)
    ph = np.linspace(max(ref[1] - half_width, -math.pi / 2 + 1e-3), min(ref[1] + half_width, math.pi / 2 - 1e-3), n)
    T, P = np.meshgrid(th, ph, indexing="ij")
    q = np.stack([T, P, np.full_like(T, gam)], axis=-1)
    fr = convergence_field(q, tau, pth, kite=kite, wind=wind, Q=Q, Q_f=Q_f)
    e = path_error(q, ref)
    V = 0.5 * np.sum(np.asarray(Q_f) * e**2, axis=-1)
    ex = np.asarray(fr.exists, dtype=bool)
    alpha = float(np.min(V[~ex])) if np.any(~ex) else float(np.max(V))
    return ExistenceMap(phi=ph, theta=th, exists=ex, V=V, alpha=alpha, tau=float(tau), gamma=gam)


def plot_field_existence(
    filename: str,
    path: Path | None = None,
    tau: float = 0.5,
    gamma: float | None = None,
    *,
    n: int = 200,
    half_width: float = 0.5,
) -> ExistenceMap:
    """Figure of the set ``S`` (field exists) and ``V_alpha`` in the ``(phi, theta)`` plane; returns the data."""
    from ..analysis.plotting import subplots

    pth = path if path is not None else lemniscate()
    em = existence_map(pth, tau, gamma, n=n, half_width=half_width)
    fig, ax = subplots(figsize=(6.5, 5.2))
    ax.contourf(em.phi, em.theta, em.exists.astype(float), levels=[-0.5, 0.5, 1.5], colors=["#f4c7c3", "#cfe8cf"])
    ax.contour(em.phi, em.theta, em.V, levels=[em.alpha], colors="k", linewidths=1.5)
    g = pth.grid(400)
    ax.plot(np.append(g.q[:, 1], g.q[0, 1]), np.append(g.q[:, 0], g.q[0, 0]), "b-", lw=1, label="path")
    ref = pth.sample(np.array([tau])).q[0]
    ax.plot(ref[1], ref[0], "bo", label=f"q_ref(tau = {tau:g})")
    ax.plot([], [], color="#cfe8cf", lw=8, label="S: field exists")
    ax.plot([], [], color="#f4c7c3", lw=8, label="no real solution")
    ax.plot([], [], "k-", label=f"V_alpha, alpha = {em.alpha:.3g}")
    ax.set(
        xlabel="azimuth phi [rad]",
        ylabel="elevation theta [rad]",
        xlim=(em.phi[0], em.phi[-1]),
        ylim=(em.theta[0], em.theta[-1]),
    )
    ax.set_title(f"Field of (11): tau = {tau:g}, gamma = {em.gamma:.2f} rad")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(filename, dpi=120)
    return em


# ------------------------------------------------------------ Proposition 6
@dataclass(frozen=True)
class Proposition6Run:
    """A run of the field controller and the quantities of Proposition 6.

    Attributes
    ----------
    t : ndarray (K,)
    V : ndarray (K,)
        ``V_T = 1/2 ||e||_{Q_f}^2`` with ``e`` at the projection ``tau*(q)``
        (there ``e^T Q_f m = 0``, so ``dV_T/dt = e^T Q_f q_dot``).
    rate : ndarray (K,)
        Instantaneous ``dV_T/dt = e^T Q_f q_dot`` with the applied input.
    bound : ndarray (K,)
        ``-1/2 ||e||_Q^2``: Proposition 6 claims ``rate <= bound``.
    field_rate : ndarray (K,)
        ``e^T Q_f v = g^T w*``, the rate if the kite moved exactly along ``v``
        (``<= bound`` by (11b) wherever the field exists).
    heading_mismatch : ndarray (K,)
        ``|wrap(gamma - gamma_d)|`` [rad] (Proposition 6 assumes 0).
    exists : ndarray (K,) bool
        Field exists along the run.
    integral_margin : ndarray (K,)
        ``V_T(0) - int_0^t 1/2 ||e||_Q^2 - V_T(t)`` (``>= 0`` iff the integrated bound holds).
    heading_gain : float
        ``k_gamma`` used (0 = the paper's ``u_gamma = e_3 v``).
    """

    t: NDArray[np.float64]
    V: NDArray[np.float64]
    rate: NDArray[np.float64]
    bound: NDArray[np.float64]
    field_rate: NDArray[np.float64]
    heading_mismatch: NDArray[np.float64]
    exists: NDArray[np.bool_]
    integral_margin: NDArray[np.float64]
    heading_gain: float


def consistent_heading(ctrl: FieldController, q: NDArray[np.float64], tau: float, iterations: int = 100) -> float:
    """Heading ``gamma`` with ``gamma = gamma_d(theta, phi, gamma)`` (fixed point; the field depends on gamma)."""
    qq = np.asarray(q, dtype=float).copy()
    for _ in range(iterations):
        fi = ctrl.control(qq, tau)
        step = float(wrap_angle(fi.heading_target - qq[2]))
        qq[2] = qq[2] + step
        if abs(step) < 1e-13:
            break
    return float(qq[2])


def proposition6_run(
    q0: Sequence[float] | None = None,
    *,
    path: Path | None = None,
    duration: float = 3.0,
    dt: float = 0.005,
    heading_gain: float = 40.0,
) -> Proposition6Run:
    """Fly the field controller from ``q0`` (default: near ``q_ref(0.5)``, inside ``V_alpha``) with small ``dt``.

    The initial heading solves ``gamma = angle(v(q))`` (Proposition 6's
    hypothesis). ``heading_gain = 0`` applies the paper's law
    ``u_gamma = e_3 v`` without heading feedback.
    """
    pth = path if path is not None else lemniscate()
    kite = KiteParameters()
    cfg = MPFCConfig(dt=dt)
    ctrl = FieldController(pth, kite, cfg, heading_gain=heading_gain, steering="feedforward")
    plant = Plant(kite, substeps=4)
    if q0 is None:
        ref = pth.sample(np.array([0.5])).q[0]
        q = np.array([ref[0] + 0.04, ref[1] - 0.03, ref[2]])
    else:
        q = np.asarray(q0, dtype=float).copy()
    tau = ctrl.initial_tau(q)
    tau = ctrl.project(q, tau)
    q[2] = consistent_heading(ctrl, q, tau)
    n = round(duration / dt)
    Qf = np.asarray(cfg.Q_f)
    Qd = np.asarray(cfg.Q)
    cols: dict[str, list[float]] = {k: [] for k in ("t", "V", "c", "rate", "frate", "mis", "ex")}
    for k in range(n + 1):
        fi = ctrl.control(q, tau)
        fr = fi.field
        e = fr.error
        qdot = np.asarray(dynamics(q, float(fi.u[1]), float(fr.speed)), dtype=float).reshape(3)
        cols["t"].append(k * dt)
        cols["V"].append(0.5 * float(np.sum(Qf * e * e)))
        cols["c"].append(0.5 * float(np.sum(Qd * e * e)))
        cols["rate"].append(float(np.sum(Qf * e * qdot)))
        cols["frate"].append(float(np.sum(Qf * e * fr.v)) if fr.exists else math.nan)
        cols["mis"].append(abs(float(wrap_angle(q[2] - fi.heading_target))))
        cols["ex"].append(float(fr.exists))
        if k == n:
            break
        tau = tau + dt * float(fi.u[0])
        q, _ = plant.step(q, float(fi.u[1]), wind=(10.0, 0.0), tether_length=kite.tether_length, reel_rate=0.0, dt=dt)
    t = np.asarray(cols["t"])
    V = np.asarray(cols["V"])
    c = np.asarray(cols["c"])
    integ = np.concatenate([[0.0], np.cumsum(0.5 * (c[1:] + c[:-1]) * dt)])
    return Proposition6Run(
        t=t,
        V=V,
        rate=np.asarray(cols["rate"]),
        bound=-c,
        field_rate=np.asarray(cols["frate"]),
        heading_mismatch=np.asarray(cols["mis"]),
        exists=np.asarray(cols["ex"]) > 0.5,
        integral_margin=V[0] - integ - V,
        heading_gain=float(heading_gain),
    )


def plot_proposition6(filename: str, runs: Sequence[Proposition6Run]) -> None:
    """Figure: ``V_T`` with the integrated bound, the rate vs ``-1/2 ||e||_Q^2``, and the heading mismatch."""
    from ..analysis.plotting import subplots

    fig, axes = subplots(1, 3, figsize=(16, 4.2))
    for i, r in enumerate(runs):
        col = f"C{i}"
        lab = f"k_gamma = {r.heading_gain:g}" + (" (paper: u_gamma = e3 v)" if r.heading_gain == 0 else "")
        axes[0].semilogy(r.t, r.V, color=col, label=f"V_T, {lab}")
        axes[0].semilogy(
            r.t, np.maximum(r.V + r.integral_margin, 1e-8), "--", color=col, lw=0.8, label="V_T(0) - int 1/2||e||_Q^2"
        )
        axes[1].plot(r.t, r.rate - r.bound, color=col, label=lab)
        axes[2].semilogy(r.t, np.maximum(r.heading_mismatch, 1e-12), color=col, label=lab)
    axes[0].set(xlabel="t [s]", ylabel="V_T = 1/2 ||e||^2_Qf")
    axes[0].legend(fontsize=7)
    axes[0].set_title("V_T and the integrated bound of Prop. 6")
    axes[1].axhline(0.0, color="k", lw=0.8)
    axes[1].set(xlabel="t [s]", ylabel="dV_T/dt + 1/2 ||e||^2_Q")
    axes[1].set_title("rate bound holds where the curve is <= 0")
    axes[1].legend(fontsize=7)
    axes[2].set(xlabel="t [s]", ylabel="|gamma - angle(v)| [rad]")
    axes[2].set_title("heading mismatch (Prop. 6 assumes 0)")
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(filename, dpi=120)


def proposition6_markdown(runs: Sequence[Proposition6Run]) -> str:
    """Markdown table of the Proposition 6 check (one row per run), as appended to ``study.md``."""
    lines = [
        "",
        "## Proposition 6 check (field controller, dt = 5 ms, start inside V_alpha with gamma = angle(v))",
        "",
        "| k_gamma | rate bound holds [% of samples] | max (dV/dt + 1/2 e^T Q e) | min integrated margin "
        "| max heading mismatch [rad] | V_T(0) | V_T(end) |",
        "|---|---|---|---|---|---|---|",
    ]
    for p6 in runs:
        scale = 1e-9 * max(1.0, float(np.max(np.abs(p6.bound))))
        holds = 100 * np.mean(p6.rate <= p6.bound + scale)
        lines.append(
            f"| {p6.heading_gain:g} | {holds:.1f} | {np.max(p6.rate - p6.bound):.3g} "
            f"| {np.min(p6.integral_margin):.3g} | {np.max(p6.heading_mismatch):.3g} "
            f"| {p6.V[0]:.4g} | {p6.V[-1]:.3g} |"
        )
    return "\n".join(lines) + "\n"
