r"""Study: what do the terminal constraints (6d), (6e) buy? (issue 3)

``kitempfc study [--out DIR] [--quick] ...`` runs, from a grid of initial
states ``(theta, phi, gamma)`` around the lemniscate, the nominal closed loop
of

* ``terminal``: :class:`~kitempfc.control.mpfc.MPFController` with
  ``MPFCConfig()`` (terminal penalty and constraints (6d), (6e));
* ``penalty-only``: ``MPFCConfig(terminal_decrease=False, terminal_progress=False)``;
* ``vector-field``: the explicit field controller
  :class:`~kitempfc.control.field_controller.FieldController` (baseline),

and records, per run: the convergence time (first time after which the
position error ``||(e_theta, e_phi)||`` stays below ``--threshold`` = 0.01
rad until the end), failed solves, the RMS position error after convergence,
and solve times. It writes

* ``study_runs.csv`` -- one row per (initial state, controller);
* ``study_summary.csv`` and ``study.md`` -- summary tables, the paired
  comparison and the verdict on the paper's claim;
* ``study_distributions.png`` -- distributions of the convergence time;
* ``field_existence.png`` -- the set ``S`` where the field of problem (11)
  exists and the level set ``V_alpha`` in the ``(phi, theta)`` plane;
* ``proposition6.png`` -- ``V_T`` and the bound of Proposition 6 along a run
  of the field controller.

Runs are deterministic for a given ``--seed`` (the grid is jittered by it).
"""

from __future__ import annotations

import argparse
import csv
import math
import multiprocessing
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from ..control.field import convergence_field
from ..control.field_controller import FieldController
from ..errors import ConfigurationError, KiteMPFCError
from ..ocp import MPFCConfig
from ..sim.simulate import Phase, simulate
from ..solvers import IpoptOptions, RTIOptions, SolverOptions, SQPOptions
from ..system.model import KiteParameters, dynamics, wrap_angle
from ..system.paths import Path, lemniscate, path_error
from ..system.plants import Plant

__all__ = [
    "CONTROLLERS",
    "Proposition6Run",
    "add_arguments",
    "consistent_heading",
    "convergence_time",
    "existence_map",
    "initial_states",
    "plot_field_existence",
    "plot_proposition6",
    "proposition6_run",
    "run",
    "run_one",
    "summarize",
]

#: Controllers compared by the study.
CONTROLLERS = ("terminal", "penalty-only", "vector-field")
THRESHOLD = 0.01


# ------------------------------------------------------------------ metrics
def convergence_time(t: NDArray[np.float64], pos_err: NDArray[np.float64], threshold: float = THRESHOLD) -> float:
    """First time after which ``pos_err`` stays below ``threshold`` until the end (``inf`` if never)."""
    above = np.nonzero(~(pos_err < threshold))[0]
    if above.size == 0:
        return float(t[0])
    k = int(above[-1]) + 1
    return float(t[k]) if k < t.size else math.inf


def initial_states(
    grid: tuple[int, int, int] = (5, 4, 5), seed: int = 0, path: Path | None = None, spread: float = 1.0
) -> NDArray[np.float64]:
    """Grid of initial states ``(theta, phi, gamma)`` around the lemniscate, jittered by ``seed``.

    ``theta`` spans ``[h - 1.5 a s, h + 1.5 a s]``, ``phi`` ``[-5 a s, 5 a s]``
    (``s = spread``; ``s = 1``: the lemniscate's box enlarged by 25-50 %),
    ``gamma`` ``[-pi, pi)``. Each node is moved by up to a quarter of the
    spacing (uniform, seeded); states are clipped into Q.
    """
    pth = path if path is not None else lemniscate()
    h, a = pth.parameters.get("h", math.pi / 6), pth.parameters.get("a", 0.2)
    nt, nph, ng = grid
    th = np.linspace(h - 1.5 * a * spread, h + 1.5 * a * spread, nt)
    ph = np.linspace(-5 * a * spread, 5 * a * spread, nph)
    ga = np.linspace(-math.pi, math.pi, ng, endpoint=False)
    T, P, G = np.meshgrid(th, ph, ga, indexing="ij")
    q = np.stack([T.ravel(), P.ravel(), G.ravel()], axis=1)
    rng = np.random.default_rng(seed)
    spacing = np.array(
        [
            (th[1] - th[0]) if nt > 1 else 0.1,
            (ph[1] - ph[0]) if nph > 1 else 0.1,
            2 * math.pi / ng,
        ]
    )
    q += rng.uniform(-0.25, 0.25, size=q.shape) * spacing
    q[:, 0] = np.clip(q[:, 0], 0.02, math.pi / 2 - 0.05)
    q[:, 1] = np.clip(q[:, 1], -math.pi / 2 + 0.05, math.pi / 2 - 0.05)
    q[:, 2] = wrap_angle(q[:, 2])
    return q


# ------------------------------------------------------------------ workers
_WORKER: dict[str, Any] = {}


#: The MPC solvers the study can use (``--solver``).
SOLVERS: dict[str, SolverOptions] = {"ipopt": IpoptOptions(), "sqp": SQPOptions(), "rti": RTIOptions()}


def _controller(name: str, horizon: int = 10, solver: str = "ipopt") -> Any:
    key = f"{name}/N={horizon}/{solver}"
    if key not in _WORKER:
        from ..control.mpfc import MPFController

        if solver not in SOLVERS:
            raise ConfigurationError(f"unknown solver {solver!r}; choose from {tuple(SOLVERS)}")
        options = SOLVERS[solver]
        path = lemniscate()
        base = MPFCConfig(horizon=horizon)
        if name == "terminal":
            _WORKER[key] = MPFController(path, config=base, solver=options)
        elif name == "penalty-only":
            _WORKER[key] = MPFController(
                path, config=base.replace(terminal_decrease=False, terminal_progress=False), solver=options
            )
        elif name == "vector-field":
            _WORKER[key] = FieldController(path, config=base)
        else:
            raise ConfigurationError(f"unknown controller {name!r}; choose from {CONTROLLERS}")
        _WORKER["path"] = path
    return _WORKER[key]


def run_one(task: tuple[Any, ...]) -> dict[str, Any]:
    """Simulate one (initial state, controller) pair; returns a row of metrics.

    ``task = (index, q0, controller, duration, threshold[, horizon[, solver]])``.
    """
    idx, q0, name, duration, threshold = task[:5]
    horizon = int(task[5]) if len(task) > 5 else 10
    solver = str(task[6]) if len(task) > 6 else "ipopt"
    ctrl = _controller(name, horizon, solver)
    path: Path = _WORKER["path"]
    q0a = np.asarray(q0, dtype=float)
    row: dict[str, Any] = {
        "run": idx,
        "controller": name,
        "theta0": q0a[0],
        "phi0": q0a[1],
        "gamma0": q0a[2],
        "distance0": path.distance(q0a),
    }
    tau0 = path.closest_tau(q0a)
    row["heading_error0"] = float(abs(wrap_angle(q0a[2] - path.sample(np.array([tau0])).q[0, 2])))
    t0 = time.perf_counter()
    try:
        res = simulate(ctrl, q0a, [Phase("nominal", path, duration)])
    except KiteMPFCError as exc:
        row.update(
            left_Q=1,
            t_conv=math.inf,
            failed_steps=-1,
            infeasible_steps=-1,
            fallback_steps=-1,
            rms_after=math.nan,
            iae=math.nan,
            iae_heading=math.nan,
            final_error=math.nan,
            solve_mean=math.nan,
            solve_p95=math.nan,
            solve_max=math.nan,
            wall=time.perf_counter() - t0,
            note=str(exc)[:120],
        )
        return row
    pe = np.hypot(res.e[:, 0], res.e[:, 1])
    tc = convergence_time(res.t, pe, threshold)
    after = pe[res.t >= tc] if math.isfinite(tc) else np.array([])
    row.update(
        left_Q=0,
        t_conv=tc,
        failed_steps=int(np.sum(~res.success)),
        infeasible_steps=int(sum(1 for st in res.status if "nfeasible" in st)),
        fallback_steps=int(sum(1 for f in res.fallback if f)),
        rms_after=float(np.sqrt(np.mean(after**2))) if after.size else math.nan,
        iae=float(np.sum(pe) * res.dt),
        iae_heading=float(np.sum(np.abs(res.e[:, 2])) * res.dt),
        final_error=float(pe[-1]),
        solve_mean=float(np.mean(res.solve_time)),
        solve_p95=float(np.percentile(res.solve_time, 95)),
        solve_max=float(np.max(res.solve_time)),
        wall=time.perf_counter() - t0,
        note="",
    )
    return row


# ------------------------------------------------------------------ summary
def _fmt(x: float, nd: int = 2) -> str:
    if isinstance(x, float) and math.isinf(x):
        return "never"
    if isinstance(x, float) and math.isnan(x):
        return "-"
    return f"{x:.{nd}f}"


def summarize(rows: list[dict[str, Any]], duration: float) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Per-controller summary rows and the paired comparison terminal vs penalty-only."""
    summary = []
    for name in CONTROLLERS:
        r = [x for x in rows if x["controller"] == name]
        if not r:
            continue
        tc = np.array([x["t_conv"] for x in r], dtype=float)
        conv = np.isfinite(tc)
        rms = np.array([x["rms_after"] for x in r], dtype=float)
        fs = np.array([max(x["failed_steps"], 0) for x in r])
        inf_steps = np.array([max(x.get("infeasible_steps", 0), 0) for x in r])
        sm = np.array([x["solve_mean"] for x in r], dtype=float)
        sp = np.array([x["solve_p95"] for x in r], dtype=float)
        summary.append(
            {
                "controller": name,
                "runs": len(r),
                "converged": int(conv.sum()),
                "left_Q": int(sum(x["left_Q"] for x in r)),
                "t_conv_median": float(np.median(tc[conv])) if conv.any() else math.nan,
                "t_conv_mean": float(np.mean(tc[conv])) if conv.any() else math.nan,
                "t_conv_p90": float(np.percentile(tc[conv], 90)) if conv.any() else math.nan,
                "t_conv_max": float(np.max(tc[conv])) if conv.any() else math.nan,
                "runs_with_failed_steps": int(np.sum(fs > 0)),
                "failed_steps_total": int(fs.sum()),
                "infeasible_steps_total": int(inf_steps.sum()),
                "rms_after_median": float(np.nanmedian(rms)) if np.isfinite(rms).any() else math.nan,
                "iae_median": float(np.nanmedian([x["iae"] for x in r])),
                "iae_heading_median": float(np.nanmedian([x["iae_heading"] for x in r])),
                "solve_mean_ms": 1e3 * float(np.nanmean(sm)),
                "solve_p95_ms": 1e3 * float(np.nanmedian(sp)),
                "solve_max_ms": 1e3 * float(np.nanmax([x["solve_max"] for x in r])),
            }
        )
    # paired comparison (same initial state)
    by = {(x["run"], x["controller"]): x for x in rows}
    runs = sorted({x["run"] for x in rows})
    pairs = [
        (by[(i, "terminal")], by[(i, "penalty-only")])
        for i in runs
        if (i, "terminal") in by and (i, "penalty-only") in by
    ]
    cap = duration  # non-converged runs count as the run length for the paired difference
    a = np.array([min(p[0]["t_conv"], cap) for p in pairs])
    b = np.array([min(p[1]["t_conv"], cap) for p in pairs])
    d = a - b
    paired: dict[str, Any] = {"pairs": len(pairs)}
    if pairs:
        dt = 0.1
        paired.update(
            faster=int(np.sum(d < -dt / 2)),
            slower=int(np.sum(d > dt / 2)),
            equal=int(np.sum(np.abs(d) <= dt / 2)),
            median_diff=float(np.median(d)),
            mean_diff=float(np.mean(d)),
            median_ratio=float(np.median(a / np.maximum(b, dt))),
            only_terminal_converged=int(
                sum(1 for p in pairs if math.isfinite(p[0]["t_conv"]) and not math.isfinite(p[1]["t_conv"]))
            ),
            only_penalty_converged=int(
                sum(1 for p in pairs if math.isfinite(p[1]["t_conv"]) and not math.isfinite(p[0]["t_conv"]))
            ),
        )
        ia = np.array([p[0].get("iae", math.nan) for p in pairs], dtype=float)
        ib = np.array([p[1].get("iae", math.nan) for p in pairs], dtype=float)
        ok = np.isfinite(ia) & np.isfinite(ib) & (ib > 0)
        if ok.any():
            rel = (ia[ok] - ib[ok]) / ib[ok]
            paired.update(
                iae_lower=int(np.sum(rel < -0.01)),
                iae_higher=int(np.sum(rel > 0.01)),
                iae_median_rel=float(np.median(rel)),
                iae_max_rel=float(np.max(np.abs(rel))),
            )
        # where: split by initial heading error and distance (medians)
        he = np.array([p[0]["heading_error0"] for p in pairs])
        dist = np.array([p[0]["distance0"] for p in pairs])
        groups = {}
        for lab, mask in (
            ("heading error < pi/2", he < math.pi / 2),
            ("heading error >= pi/2", he >= math.pi / 2),
            (f"distance < {np.median(dist):.2f} rad", dist < np.median(dist)),
            (f"distance >= {np.median(dist):.2f} rad", dist >= np.median(dist)),
        ):
            if mask.any():
                groups[lab] = {
                    "n": int(mask.sum()),
                    "median_diff": float(np.median(d[mask])),
                    "faster": int(np.sum(d[mask] < -dt / 2)),
                    "slower": int(np.sum(d[mask] > dt / 2)),
                }
        paired["groups"] = groups
        # Wilcoxon signed-rank test (scipy) for the paired differences
        try:
            from scipy.stats import wilcoxon

            nz = d[np.abs(d) > 1e-12]
            paired["wilcoxon_p"] = float(wilcoxon(nz).pvalue) if nz.size >= 10 else math.nan
        except (ImportError, ValueError):
            paired["wilcoxon_p"] = math.nan
    return summary, paired


def _pstr(p: float) -> str:
    return f"{p:.4f}" if math.isfinite(p) else "n/a (fewer than 10 non-zero differences)"


def verdict(paired: dict[str, Any], summary: list[dict[str, Any]]) -> str:
    """Plain-language verdict on "terminal constraints significantly improve the convergence rates"."""
    if not paired.get("pairs"):
        return "No paired runs; no verdict."
    md = paired["median_diff"]
    p = paired.get("wilcoxon_p", math.nan)
    sig = math.isfinite(p) and p < 0.05
    if sig and paired["faster"] > paired["slower"]:
        head = "The claim holds in this study: the terminal constraints speed up convergence"
    elif sig and paired["slower"] > paired["faster"]:
        head = "The claim does not hold in this study: the terminal constraints slow convergence"
    else:
        head = "The claim is not supported by this study: no significant difference in convergence time"
    return (
        f"{head} (median paired difference terminal - penalty-only = {md:+.2f} s, mean {paired['mean_diff']:+.2f} s, "
        f"{paired['faster']} faster / {paired['slower']} slower / {paired['equal']} equal within one sample, "
        f"Wilcoxon p = {_pstr(p)})."
    )


def _write_outputs(
    out: str,
    rows: list[dict[str, Any]],
    summary: list[dict[str, Any]],
    paired: dict[str, Any],
    args: argparse.Namespace,
) -> None:
    keys = list(rows[0].keys())
    with open(os.path.join(out, "study_runs.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    with open(os.path.join(out, "study_summary.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(summary[0].keys()))
        w.writeheader()
        for r in summary:
            w.writerow(r)
    lines = [
        "# Terminal constraints study",
        "",
        f"{len({r['run'] for r in rows})} initial states (grid {args.grid}, seed {args.seed}), "
        f"horizon N = {args.horizon}, MPC solver {args.solver!r}, box spread {args.spread:g}, "
        f"{args.duration:g} s nominal closed-loop runs on the default lemniscate, wind (10, 0) m/s. "
        f"Converged = position error ||(e_theta, e_phi)|| below {args.threshold:g} rad from some time to the end. "
        "Medians over runs unless stated; IAE = integral of the error over the run.",
        "",
        "| controller | runs | converged | left Q | t_conv median [s] | mean | p90 | max "
        "| runs with failed solves | failed solves | of which infeasible | RMS after conv. [rad] "
        "| IAE pos. [rad s] | IAE heading [rad s] | solve mean [ms] | per-run p95 (median) [ms] | max [ms] |",
        "|" + "---|" * 17,
    ]
    for s in summary:
        lines.append(
            f"| {s['controller']} | {s['runs']} | {s['converged']} | {s['left_Q']} | {_fmt(s['t_conv_median'])} "
            f"| {_fmt(s['t_conv_mean'])} | {_fmt(s['t_conv_p90'])} | {_fmt(s['t_conv_max'])} "
            f"| {s['runs_with_failed_steps']} | {s['failed_steps_total']} | {s['infeasible_steps_total']} "
            f"| {_fmt(s['rms_after_median'], 5)} | {_fmt(s['iae_median'], 3)} | {_fmt(s['iae_heading_median'], 3)} "
            f"| {_fmt(s['solve_mean_ms'], 1)} | {_fmt(s['solve_p95_ms'], 1)} | {_fmt(s['solve_max_ms'], 0)} |"
        )
    lines += ["", "## Paired comparison: terminal vs penalty-only (same initial state)", ""]
    if paired.get("pairs"):
        lines += [
            f"- pairs: {paired['pairs']}; terminal faster: {paired['faster']}, slower: {paired['slower']}, "
            f"equal (within 0.05 s): {paired['equal']}",
            f"- median difference {paired['median_diff']:+.2f} s, mean {paired['mean_diff']:+.2f} s, "
            f"median ratio {paired['median_ratio']:.2f} (non-converged runs counted as {args.duration:g} s)",
            f"- converged only with terminal constraints: {paired['only_terminal_converged']}, "
            f"only without: {paired['only_penalty_converged']}",
            f"- Wilcoxon signed-rank p = {_pstr(paired.get('wilcoxon_p', math.nan))}",
            f"- integrated position error (IAE): terminal lower by > 1 % in {paired.get('iae_lower', 0)} pairs, "
            f"higher in {paired.get('iae_higher', 0)}; median relative difference "
            f"{100 * paired.get('iae_median_rel', math.nan):+.2f} %, largest |difference| "
            f"{100 * paired.get('iae_max_rel', math.nan):.1f} %",
            "",
            "| initial states | n | median diff [s] | terminal faster | terminal slower |",
            "|---|---|---|---|---|",
        ]
        for lab, g in paired["groups"].items():
            lines.append(f"| {lab} | {g['n']} | {g['median_diff']:+.2f} | {g['faster']} | {g['slower']} |")
    lines += ["", "## Verdict", "", verdict(paired, summary), ""]
    with open(os.path.join(out, "study.md"), "w") as fh:
        fh.write("\n".join(lines))


def _plot_distributions(out: str, rows: list[dict[str, Any]], duration: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    colors = {"terminal": "C0", "penalty-only": "C1", "vector-field": "C2"}
    for name in CONTROLLERS:
        tc = np.array([r["t_conv"] for r in rows if r["controller"] == name], dtype=float)
        if tc.size == 0:
            continue
        x = np.concatenate([[0.0], np.sort(np.where(np.isfinite(tc), tc, np.inf))])
        y = np.arange(x.size) / (x.size - 1)
        style = {"terminal": "-", "penalty-only": "--", "vector-field": ":"}[name]
        axes[0].step(np.minimum(x, duration * 1.05), y, where="post", label=name, color=colors[name], ls=style, lw=1.6)
        axes[1].hist(tc[np.isfinite(tc)], bins=40, range=(0, duration), alpha=0.5, label=name, color=colors[name])
    axes[0].set(xlabel="convergence time [s]", ylabel="fraction of runs converged", xlim=(0, duration * 1.05))
    axes[0].set_title("ECDF of the convergence time")
    axes[0].legend()
    axes[1].set(xlabel="convergence time [s]", ylabel="runs")
    axes[1].set_title("histogram (converged runs)")
    axes[1].legend()
    by = {(r["run"], r["controller"]): r for r in rows}
    a, b, he = [], [], []
    for i in sorted({r["run"] for r in rows}):
        if (i, "terminal") in by and (i, "penalty-only") in by:
            a.append(min(by[(i, "terminal")]["t_conv"], duration))
            b.append(min(by[(i, "penalty-only")]["t_conv"], duration))
            he.append(by[(i, "terminal")]["heading_error0"])
    if a:
        sc = axes[2].scatter(b, a, c=he, cmap="viridis", s=14, vmin=0, vmax=math.pi)
        lim = 1.08 * max(max(a), max(b), 0.5)
        axes[2].plot([0, lim], [0, lim], "k--", lw=0.8)
        axes[2].set(xlim=(0, lim), ylim=(0, lim))
        fig.colorbar(sc, ax=axes[2], label="initial heading error [rad]")
    axes[2].set(xlabel="t_conv penalty-only [s]", ylabel="t_conv terminal [s]")
    axes[2].set_title("paired (same initial state; capped at run length)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "study_distributions.png"), dpi=120)
    plt.close(fig)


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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pth = path if path is not None else lemniscate()
    em = existence_map(pth, tau, gamma, n=n, half_width=half_width)
    fig, ax = plt.subplots(figsize=(6.5, 5.2))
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
    plt.close(fig)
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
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
    plt.close(fig)


# --------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the study's command-line options to ``parser``."""
    parser.add_argument("--out", default="results/study", help="output directory (default results/study)")
    parser.add_argument("--quick", action="store_true", help="small grid (2x2x2) and 5 s runs, for smoke tests")
    parser.add_argument("--grid", default="5x4x5", help="initial-state grid theta x phi x gamma (default 5x4x5)")
    parser.add_argument("--duration", type=float, default=20.0, help="run length [s] (default 20)")
    parser.add_argument("--threshold", type=float, default=THRESHOLD, help="convergence threshold [rad] (0.01)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the grid jitter (default 0)")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--horizon", type=int, default=10, help="MPC horizon N (default 10, the paper's)")
    parser.add_argument(
        "--solver",
        default="ipopt",
        choices=tuple(SOLVERS),
        help="NLP back end of the MPC (default ipopt, the paper's solver; sqp = the library's default)",
    )
    parser.add_argument("--spread", type=float, default=1.0, help="scale of the initial-state box (default 1)")
    parser.add_argument(
        "--controllers",
        default=",".join(CONTROLLERS),
        help=f"comma-separated subset of {','.join(CONTROLLERS)}",
    )
    parser.add_argument(
        "--prop6-duration", type=float, default=3.0, help="length of the Proposition 6 runs [s] (default 3)"
    )
    parser.add_argument("--map-points", type=int, default=200, help="grid points per axis of the field map (200)")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def _parse_grid(text: str) -> tuple[int, int, int]:
    try:
        parts = tuple(int(x) for x in text.lower().split("x"))
    except ValueError:
        parts = ()
    if len(parts) != 3 or min(parts) < 1:
        raise ConfigurationError(f"--grid must look like 6x5x5 (three integers >= 1), got {text!r}")
    return (parts[0], parts[1], parts[2])


def run(args: argparse.Namespace) -> int:
    """Run the study with parsed ``args`` (see :func:`add_arguments`); returns the exit status."""
    if args.quick:
        args.grid = "2x2x2"
        args.duration = min(args.duration, 5.0)
        args.prop6_duration = min(args.prop6_duration, 0.5)
        args.map_points = min(args.map_points, 60)
    grid = _parse_grid(args.grid)
    if not args.duration > 0 or not args.threshold > 0 or not args.prop6_duration > 0:
        raise ConfigurationError("--duration, --threshold and --prop6-duration must be > 0")
    if args.jobs < 1 or args.map_points < 2 or args.horizon < 1:
        raise ConfigurationError("--jobs and --horizon must be >= 1 and --map-points >= 2")
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in names if c not in CONTROLLERS]
    if bad or not names:
        raise ConfigurationError(f"unknown controller(s) {bad}; choose from {CONTROLLERS}")
    os.makedirs(args.out, exist_ok=True)
    path = lemniscate()
    if not args.spread > 0:
        raise ConfigurationError("--spread must be > 0")
    q0s = initial_states(grid, args.seed, path, spread=args.spread)
    # expensive MPC runs first so that the two workers stay balanced
    order = {"terminal": 0, "penalty-only": 1, "vector-field": 2}
    tasks = [
        (i, tuple(q), c, float(args.duration), float(args.threshold), int(args.horizon), str(args.solver))
        for c in sorted(names, key=lambda n: order[n])
        for i, q in enumerate(q0s)
    ]
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(tasks), desc="study runs", disable=args.no_progress)
    if args.jobs > 1:
        with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
            for r in pool.imap_unordered(run_one, tasks):
                rows.append(r)
                bar.update()
    else:
        for tk in tasks:
            rows.append(run_one(tk))
            bar.update()
    bar.close()
    rows.sort(key=lambda r: (r["run"], order[r["controller"]]))
    summary, paired = summarize(rows, args.duration)
    _write_outputs(args.out, rows, summary, paired, args)
    _plot_distributions(args.out, rows, args.duration)
    plot_field_existence(os.path.join(args.out, "field_existence.png"), path, n=args.map_points)
    p6_runs = [proposition6_run(path=path, duration=args.prop6_duration, heading_gain=k) for k in (0.0, 40.0)]
    plot_proposition6(os.path.join(args.out, "proposition6.png"), p6_runs)
    elapsed = time.perf_counter() - t0
    with open(os.path.join(args.out, "study.md"), "a") as fh:
        fh.write(
            "\n## Proposition 6 check (field controller, dt = 5 ms, start inside V_alpha with gamma = angle(v))\n\n"
        )
        fh.write(
            "| k_gamma | rate bound holds [% of samples] | max (dV/dt + 1/2 e^T Q e) | min integrated margin "
            "| max heading mismatch [rad] | V_T(0) | V_T(end) |\n|---|---|---|---|---|---|---|\n"
        )
        for p6 in p6_runs:
            scale = 1e-9 * max(1.0, float(np.max(np.abs(p6.bound))))
            holds = 100 * np.mean(p6.rate <= p6.bound + scale)
            fh.write(
                f"| {p6.heading_gain:g} | {holds:.1f} | {np.max(p6.rate - p6.bound):.3g} "
                f"| {np.min(p6.integral_margin):.3g} | {np.max(p6.heading_mismatch):.3g} "
                f"| {p6.V[0]:.4g} | {p6.V[-1]:.3g} |\n"
            )
        fh.write(f"\nWall time {elapsed:.0f} s with {args.jobs} worker(s).\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m kitempfc.experiments.study``)."""
    ap = argparse.ArgumentParser(prog="kitempfc study", description=__doc__.split("\n")[0])
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
