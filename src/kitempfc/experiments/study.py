r"""Study: what do the terminal constraints (6d), (6e) buy?

``kitempfc study [--out DIR] [--quick] ...`` runs, from a grid of initial
states ``(theta, phi, gamma)`` around the lemniscate, the nominal closed loop
of

* ``terminal``: :class:`~kitempfc.control.mpfc.MPFController` with
  ``MPFCConfig()`` (terminal penalty and constraints (6d), (6e));
* ``penalty-only``: ``MPFCConfig(terminal_decrease=False, terminal_progress=False)``;
* ``vector-field``: the explicit field controller
  :class:`~kitempfc.control.field_controller.FieldController` (baseline),

and records, per run, the metrics of :func:`kitempfc.analysis.metrics.compute_metrics`
(the one definition of convergence, ``docs/metrics.md``): the convergence time
(position error ``||(e_theta, e_phi)||`` below ``--threshold`` = 0.01 rad from
then to the end, for at least ``--dwell`` = 2 s; ``nan`` if not converged or if
the run is flagged stalled or aliasing), the progress flags, failed solves, the
RMS position error after convergence, and solve times. It writes

* ``study_runs.csv`` -- one row per (initial state, controller);
* ``study_summary.csv`` and ``study.md`` -- summary tables, the paired
  comparison and the verdict on the paper's claim;
* ``study_distributions.png`` -- distributions of the convergence time;
* ``field_existence.png`` and ``proposition6.png`` -- the convergence-field
  figures of :mod:`kitempfc.experiments.field_study`.

Runs are deterministic for a given ``--seed`` (the grid is jittered by it).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import signal
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from ..analysis.metrics import DEFAULT_DWELL, DEFAULT_TOL, compute_metrics
from ..analysis.report import ResultsDir
from ..control.field_controller import FieldController
from ..errors import ConfigurationError, KiteMPFCError
from ..ocp import MPFCConfig
from ..sim.simulate import Phase, simulate
from ..solvers import IpoptOptions, RTIOptions, SolverOptions, SQPOptions
from ..system.model import wrap_angle
from ..system.paths import Path, lemniscate
from .field_study import plot_field_existence, plot_proposition6, proposition6_markdown, proposition6_run
from .study_summary import CONTROLLERS, plot_distributions, summarize, verdict, write_outputs

__all__ = [
    "CONTROLLERS",
    "THRESHOLD",
    "add_arguments",
    "initial_states",
    "run",
    "run_one",
    "summarize",
    "verdict",
]

#: Default convergence threshold [rad] (the metrics' tolerance).
THRESHOLD = DEFAULT_TOL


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


def _failed_row(row: dict[str, Any], exc: KiteMPFCError, wall: float) -> dict[str, Any]:
    nan = math.nan
    row.update(left_Q=1, t_conv=nan, stalled=0, aliasing=0, progress_ratio=nan)
    row.update(failed_steps=-1, infeasible_steps=-1, fallback_steps=-1)
    row.update(rms_after=nan, iae=nan, iae_heading=nan, final_error=nan)
    row.update(solve_mean=nan, solve_p95=nan, solve_max=nan, wall=wall, note=str(exc)[:120])
    return row


def run_one(task: tuple[Any, ...]) -> dict[str, Any]:
    """Simulate one (initial state, controller) pair; returns a row of metrics.

    ``task = (index, q0, controller, duration, threshold[, horizon[, solver[, dwell]]])``.
    ``t_conv`` and ``rms_after`` are :func:`~kitempfc.analysis.metrics.compute_metrics`'s
    ``converge_time`` and ``rms_after_convergence`` (``nan``: not converged).
    """
    idx, q0, name, duration, threshold = task[:5]
    horizon = int(task[5]) if len(task) > 5 else 10
    solver = str(task[6]) if len(task) > 6 else "ipopt"
    dwell = float(task[7]) if len(task) > 7 else DEFAULT_DWELL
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
        return _failed_row(row, exc, time.perf_counter() - t0)
    m = compute_metrics(res, tol=threshold, dwell=dwell)
    pe = np.hypot(res.e[:, 0], res.e[:, 1])
    row.update(
        left_Q=0,
        t_conv=m.converge_time,
        stalled=int(m.stalled),
        aliasing=int(m.aliasing),
        progress_ratio=m.progress_ratio,
        failed_steps=m.failures,
        infeasible_steps=int(sum(1 for st in res.status if "nfeasible" in st)),
        fallback_steps=int(sum(1 for f in res.fallback if f)),
        rms_after=m.rms_after_convergence,
        iae=float(np.sum(pe) * res.dt),
        iae_heading=float(np.sum(np.abs(res.e[:, 2])) * res.dt),
        final_error=m.position_error_final,
        solve_mean=m.solve_mean,
        solve_p95=float(np.percentile(res.solve_time, 95)),
        solve_max=m.solve_max,
        wall=time.perf_counter() - t0,
        note="",
    )
    return row


# --------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the study's command-line options to ``parser``."""
    from ..cli import OVERWRITE_HELP, duration_arg, int_arg, positive_float_arg

    parser.add_argument("--out", default="results/study", help="output directory (default results/study)")
    parser.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    parser.add_argument("--quick", action="store_true", help="small grid (2x2x2) and 5 s runs, for smoke tests")
    parser.add_argument("--grid", default="5x4x5", help="initial-state grid theta x phi x gamma (default 5x4x5)")
    parser.add_argument("--duration", type=duration_arg, default=20.0, help="run length [s] (default 20)")
    parser.add_argument(
        "--threshold",
        type=positive_float_arg,
        default=THRESHOLD,
        help="convergence threshold [rad] (0.01)",
    )
    parser.add_argument(
        "--dwell",
        type=float,
        default=DEFAULT_DWELL,
        help=f"time [s] the error must stay below the threshold before the run ends ({DEFAULT_DWELL:g})",
    )
    parser.add_argument("--seed", type=int_arg(0, 2**32 - 1), default=0, help="seed of the grid jitter (0)")
    parser.add_argument("--jobs", type=int_arg(1, 256), default=2, help="worker processes (default 2)")
    parser.add_argument("--horizon", type=int_arg(1, 1000), default=10, help="MPC horizon N (default 10, the paper's)")
    parser.add_argument(
        "--solver",
        default="ipopt",
        choices=tuple(SOLVERS),
        help="NLP back end of the MPC (default ipopt, the paper's solver; sqp = the library's default)",
    )
    parser.add_argument(
        "--spread", type=positive_float_arg, default=1.0, help="scale of the initial-state box (default 1)"
    )
    parser.add_argument(
        "--controllers",
        default=",".join(CONTROLLERS),
        help=f"comma-separated subset of {','.join(CONTROLLERS)}",
    )
    parser.add_argument(
        "--prop6-duration",
        type=duration_arg,
        default=3.0,
        help="length of the Proposition 6 runs [s] (default 3)",
    )
    parser.add_argument(
        "--map-points",
        type=int_arg(2, 4000),
        default=200,
        help="grid points per axis of the field map (200)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


#: Upper bound of the number of initial states of ``--grid``.
MAX_GRID_RUNS = 100_000


def _parse_grid(text: str) -> tuple[int, int, int]:
    try:
        parts = tuple(int(x) for x in text.lower().split("x"))
    except ValueError:
        parts = ()
    if len(parts) != 3 or min(parts) < 1 or math.prod(parts) > MAX_GRID_RUNS:
        raise ConfigurationError(
            f"--grid must look like 6x5x5 (three integers >= 1, at most {MAX_GRID_RUNS} points), got {text!r}"
        )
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
        raise ConfigurationError(
            f"--duration, --threshold and --prop6-duration must be > 0, got {args.duration!r}, "
            f"{args.threshold!r} and {args.prop6_duration!r}"
        )
    if not (math.isfinite(args.dwell) and args.dwell >= 0):
        raise ConfigurationError(f"--dwell must be a finite number of seconds >= 0, got {args.dwell!r}")
    dwell = float(args.dwell)
    if args.jobs < 1 or args.map_points < 2 or args.horizon < 1:
        raise ConfigurationError("--jobs and --horizon must be >= 1 and --map-points >= 2")
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in names if c not in CONTROLLERS]
    if bad or not names:
        raise ConfigurationError(f"unknown controller(s) {bad}; choose from {CONTROLLERS}")
    if not (math.isfinite(args.spread) and args.spread > 0):
        raise ConfigurationError(f"--spread must be a finite number > 0, got {args.spread!r}")
    target = ResultsDir(args.out, overwrite=bool(getattr(args, "overwrite", False)), command="study")
    path = lemniscate()
    q0s = initial_states(grid, args.seed, path, spread=args.spread)
    # expensive MPC runs first so that the two workers stay balanced
    order = {"terminal": 0, "penalty-only": 1, "vector-field": 2}
    tasks = [
        (i, tuple(q), c, float(args.duration), float(args.threshold), int(args.horizon), str(args.solver), dwell)
        for c in sorted(names, key=lambda n: order[n])
        for i, q in enumerate(q0s)
    ]
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(tasks), desc="study runs", disable=args.no_progress)
    if args.jobs > 1:
        # the workers ignore SIGINT: the parent handles it (and ends the pool)
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(args.jobs, initializer=signal.signal, initargs=(signal.SIGINT, signal.SIG_IGN)) as pool:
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
    with target.staging() as tmp:
        out = str(tmp)
        write_outputs(out, rows, summary, paired, args)
        plot_distributions(out, rows, args.duration)
        plot_field_existence(os.path.join(out, "field_existence.png"), path, n=args.map_points)
        p6_runs = [proposition6_run(path=path, duration=args.prop6_duration, heading_gain=k) for k in (0.0, 40.0)]
        plot_proposition6(os.path.join(out, "proposition6.png"), p6_runs)
        elapsed = time.perf_counter() - t0
        with open(os.path.join(out, "study.md"), "a") as fh:
            fh.write(proposition6_markdown(p6_runs))
            fh.write(f"\nWall time {elapsed:.0f} s with {args.jobs} worker(s).\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m kitempfc.experiments.study``)."""
    ap = argparse.ArgumentParser(prog="kitempfc study", description=__doc__.split("\n")[0])
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
