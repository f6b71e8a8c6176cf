"""Figures equivalent to the paper's Figs. 2-4 (matplotlib, no display needed).

Figures are built as :class:`matplotlib.figure.Figure` objects, without pyplot: importing this
module or drawing a figure never changes matplotlib's back end or its global figure list, so
the functions work the same in a script, on a headless machine and in a notebook (where a
returned figure displays as usual).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ..sim.simulate import SimulationResult
from .metrics import DEFAULT_TOL, distance_series, position_error

__all__ = ["plot_errors", "plot_flight", "plot_states", "save", "subplots"]


def subplots(
    nrows: int = 1, ncols: int = 1, *, figsize: tuple[float, float], constrained_layout: bool = False, **kwargs: Any
) -> tuple[Figure, Any]:
    """A new figure and its axes, like ``pyplot.subplots`` but without pyplot's global state."""
    fig = Figure(figsize=figsize, layout="constrained" if constrained_layout else None)
    return fig, fig.subplots(nrows, ncols, **kwargs)


_PHASE_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple")


def plot_flight(result: SimulationResult, *, title: str | None = None) -> Figure:
    """Fig. 2: flight trajectory in the (phi, theta) plane with every reference path of the run."""
    fig, ax = subplots(figsize=(7.0, 4.8), constrained_layout=True)
    seen: set[tuple[str, tuple[float, ...]]] = set()
    for i, ph in enumerate(result.phases):
        key = (ph.path.name, tuple(ph.path.parameter_vector))
        if key in seen:
            continue
        seen.add(key)
        g = ph.path.grid(600).q
        closed = np.vstack([g, g[:1]])
        params = ", ".join(f"{n}={val:.3g}" for n, val in ph.path.parameters.items())
        col = _PHASE_COLORS[i % len(_PHASE_COLORS)]
        ax.plot(closed[:, 1], closed[:, 0], color=col, lw=5.0, alpha=0.18, solid_capstyle="round")
        ax.plot(closed[:, 1], closed[:, 0], "--", color=col, lw=0.9, label=f"reference, {ph.name}: {params}")
    starts = [*result.phase_starts(), result.t.size]
    labelled: set[int] = set()
    for a, b in itertools.pairwise(starts):
        idx = int(result.phase[a])
        col = _PHASE_COLORS[idx % len(_PHASE_COLORS)]
        lab = None if idx in labelled else f"flown, {result.phases[idx].name}"
        labelled.add(idx)
        sl = slice(a, min(b + 1, result.t.size))
        ax.plot(result.q[sl, 1], result.q[sl, 0], color=col, lw=0.9, label=lab)
    ax.plot(result.q[0, 1], result.q[0, 0], "ko", ms=5, label="start")
    ax.set_xlabel(r"azimuth $\varphi$ [rad]")
    ax.set_ylabel(r"elevation $\vartheta$ [rad]")
    ax.set_title(title or f"Closed-loop flight, {result.name} ({result.t[-1] + result.dt:.0f} s)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower center", ncol=2, framealpha=0.9)
    return fig


def plot_states(result: SimulationResult, *, title: str | None = None) -> Figure:
    """Fig. 3: states with their references, inputs and tether length over time."""
    fig, axes = subplots(6, 1, figsize=(8.0, 9.5), sharex=True, constrained_layout=True)
    t = result.t
    qref = np.empty_like(result.q)
    starts = [*list(result.phase_starts()), t.size]
    for a, b in itertools.pairwise(starts):
        qref[a:b] = result.phases[int(result.phase[a])].path.reference(result.tau[a:b])
    # heading: show the kite's heading on the branch of the reference's
    gam = qref[:, 2] + result.e[:, 2]
    labels = [r"$\vartheta$ [rad]", r"$\varphi$ [rad]", r"$\gamma$ [rad]"]
    for i, ax in enumerate(axes[:3]):
        ax.plot(t, result.q[:, i] if i < 2 else gam, color="tab:blue", lw=1.0, label="kite")
        ax.plot(t, qref[:, i], "--", color="tab:orange", lw=1.0, label=r"$q_{ref}(\tau)$")
        ax.set_ylabel(labels[i])
    axes[0].legend(fontsize=7, loc="upper right", ncol=2)
    axes[3].plot(t, result.u[:, 1], color="tab:green", lw=0.8)
    axes[3].set_ylabel(r"$u_\gamma$ [rad/s]")
    axes[4].plot(t, result.u[:, 0], color="tab:red", lw=0.8)
    axes[4].set_ylabel(r"$u_\tau$ [1/s]")
    axes[4].set_ylim(bottom=0.0, top=max(2.0, float(np.percentile(result.u[:, 0], 99)) * 1.2))
    axes[5].plot(t, result.L, color="0.2", lw=1.0)
    axes[5].set_ylabel("L [m]")
    axes[5].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        for a in starts[1:-1]:
            ax.axvline(t[a], color="0.6", lw=0.6, ls=":")
    axes[0].set_title(title or f"States and inputs, {result.name}")
    return fig


def plot_errors(
    results: Mapping[str, SimulationResult] | Sequence[SimulationResult], *, tol: float = DEFAULT_TOL
) -> Figure:
    """Fig. 4: path-following errors of several runs on a log scale.

    Top: position error ``||(e_theta, e_phi)||`` to the virtual point; bottom: geometric
    distance to the path. Line styles differ so that overlapping runs stay visible.
    """
    runs = list(results.values()) if isinstance(results, Mapping) else list(results)
    fig, axes = subplots(2, 1, figsize=(8.0, 6.0), sharex=True, constrained_layout=True)
    styles = ("-", "--", "-.", ":")
    widths = (1.6, 1.2, 1.0, 1.0)
    for i, r in enumerate(runs):
        kw = {"color": f"C{i}", "ls": styles[i % 4], "lw": widths[i % 4], "label": r.name}
        axes[0].semilogy(r.t, np.maximum(position_error(r), 1e-8), **kw)
        axes[1].semilogy(r.t, np.maximum(distance_series(r), 1e-8), **kw)
    axes[0].set_ylabel(r"$\|(e_\vartheta, e_\varphi)\|$ [rad]")
    axes[1].set_ylabel("distance to path [rad]")
    axes[1].set_xlabel("t [s]")
    axes[0].set_title("Path-following errors")
    for ax in axes:
        ax.axhline(tol, color="k", lw=0.6, ls="--")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8, ncol=4, loc="upper right")
    return fig


def save(fig: Figure, path: str | FsPath, *, dpi: int = 130) -> None:
    """Write ``fig`` to ``path`` and close it."""
    fig.savefig(str(path), dpi=dpi)
