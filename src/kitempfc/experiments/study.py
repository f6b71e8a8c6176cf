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
  figures of :mod:`kitempfc.experiments.field_study`;
* ``campaign/`` -- the runs as a campaign results store (:mod:`kitempfc.campaign`).

The runs are a campaign (:func:`study_spec`: one zipped case per initial state),
executed by :func:`kitempfc.campaign.runner.run_campaign` on ``--jobs`` worker
processes; ``--from-campaign DIR`` summarises a campaign run before, e.g. with
``kitempfc campaign examples/campaigns/terminal_study.toml`` (that file is
``--write-spec``'s output for the default options). Runs are deterministic for
a given ``--seed`` (the grid is jittered by it).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._cli_args import OVERWRITE_HELP, duration_arg, int_arg, positive_float_arg
from ..analysis.metrics import DEFAULT_DWELL, DEFAULT_TOL
from ..analysis.report import ResultsDir
from ..campaign.runner import run_campaign
from ..campaign.spec import CampaignSpec, parse_spec
from ..campaign.store import manifest, read_results
from ..campaign.tomlwrite import dumps
from ..errors import ConfigurationError, KiteMPFCError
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
    "study_rows",
    "study_spec",
    "study_spec_data",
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


# -------------------------------------------------------- the campaign
#: The MPC solvers the study can use (``--solver``) and the campaign's controller kind of each.
SOLVERS: dict[str, str] = {"ipopt": "mpfc-ipopt", "sqp": "mpfc", "rti": "mpfc-rti"}
#: The metrics the study keeps (the columns its rows are made of, see :func:`study_rows`).
STUDY_METRICS = (
    "converge_time",
    "stalled",
    "aliasing",
    "progress_ratio",
    "failures",
    "infeasible_steps",
    "rms_after_convergence",
    "iae",
    "iae_heading",
    "position_error_final",
    "solve_mean",
    "solve_p95",
    "solve_max",
    "distance0",
    "heading_error0",
)
#: Header of the shipped spec ``examples/campaigns/terminal_study.toml``.
SPEC_HEADER = """The terminal-constraint study (kitempfc study, docs/field.md) as a campaign: 100 initial states
(the 5x4x5 grid of kitempfc.experiments.study.initial_states, seed 0), 20 s nominal runs, IPOPT, N = 10.
Written by: python -m kitempfc.experiments.study --write-spec examples/campaigns/terminal_study.toml
Run:        kitempfc campaign examples/campaigns/terminal_study.toml --out results/terminal-study --workers 2
Summary:    kitempfc study --from-campaign results/terminal-study --out results/study"""


def study_spec_data(
    *,
    grid: tuple[int, int, int] = (5, 4, 5),
    seed: int = 0,
    spread: float = 1.0,
    duration: float = 20.0,
    horizon: int = 10,
    solver: str = "ipopt",
    controllers: tuple[str, ...] = CONTROLLERS,
    tol: float = THRESHOLD,
    dwell: float = DEFAULT_DWELL,
) -> dict[str, Any]:
    """The study as campaign-spec data: one zipped case per initial state, one controller entry per ``controllers``."""
    if solver not in SOLVERS:
        raise ConfigurationError(f"unknown solver {solver!r}; choose from {tuple(SOLVERS)}")
    q0s = initial_states(grid, seed, lemniscate(), spread=spread)
    entries: dict[str, dict[str, Any]] = {
        "terminal": {"name": "terminal", "kind": SOLVERS[solver], "config": {"horizon": horizon}},
        "penalty-only": {
            "name": "penalty-only",
            "kind": SOLVERS[solver],
            "config": {"horizon": horizon, "terminal_decrease": False, "terminal_progress": False},
        },
        "vector-field": {"name": "vector-field", "kind": "field", "config": {"horizon": horizon}},
    }
    order = {"terminal": 0, "penalty-only": 1, "vector-field": 2}  # expensive MPC runs first
    return {
        "name": "terminal-study",
        "description": f"terminal constraints (6d), (6e) on/off and the field controller; grid "
        f"{'x'.join(map(str, grid))}, seed {seed}, spread {spread:g}, N = {horizon}, solver {solver}",
        "samples": 1,
        "duration": float(duration),
        "output": "results/terminal-study",
        "metrics": list(STUDY_METRICS),
        "convergence": {"tol": float(tol), "dwell": float(dwell)},
        "controllers": [entries[c] for c in sorted(controllers, key=lambda n: order[n])],
        "setup": {"scenario": "nominal"},
        "vary": {
            name: {"kind": "list", "values": [float(x) for x in q0s[:, i]]}
            for i, name in enumerate(("theta0", "phi0", "gamma0"))
        },
    }


def study_spec(**kwargs: Any) -> CampaignSpec:
    """The study's :class:`~kitempfc.campaign.spec.CampaignSpec` (keywords of :func:`study_spec_data`)."""
    data = study_spec_data(**kwargs)
    return parse_spec(data, source=dumps(data, header=SPEC_HEADER))


def _count(x: Any) -> int:
    """A count metric as an int; -1 where it is not defined (a failed or crashed run)."""
    return int(x) if x is not None and math.isfinite(x) else -1


def study_rows(table: Any) -> list[dict[str, Any]]:
    """The study's rows (one per initial state and controller) from a campaign's results table.

    ``run`` is the initial state's case number; ``left_Q`` is 1 for a run whose plant left Q
    or that failed (its metrics are ``nan``, its counts ``-1``); ``note`` the run's error text.
    """
    cols = table.to_pydict()
    n = table.num_rows
    rows = []
    for i in range(n):

        def m(name: str, i: int = i) -> float:
            value = cols[f"m_{name}"][i]
            return math.nan if value is None else float(value)

        bad = cols["status"][i] != "ok" or m("crashed") == 1.0
        rows.append(
            {
                "run": int(cols["condition"][i].rpartition("case=")[2]),
                "controller": cols["controller"][i],
                "theta0": cols["p_theta0"][i],
                "phi0": cols["p_phi0"][i],
                "gamma0": cols["p_gamma0"][i],
                "distance0": m("distance0"),
                "heading_error0": m("heading_error0"),
                "left_Q": int(bad),
                "t_conv": m("converge_time"),
                "stalled": max(_count(m("stalled")), 0),
                "aliasing": max(_count(m("aliasing")), 0),
                "progress_ratio": m("progress_ratio"),
                "failed_steps": _count(m("failures")),
                "infeasible_steps": _count(m("infeasible_steps")),
                "fallback_steps": _count(m("fallback_steps")),
                "rms_after": m("rms_after_convergence"),
                "iae": m("iae"),
                "iae_heading": m("iae_heading"),
                "final_error": m("position_error_final"),
                "solve_mean": m("solve_mean"),
                "solve_p95": m("solve_p95"),
                "solve_max": m("solve_max"),
                "wall": float(cols["wall_time"][i]),
                "note": cols["error"][i][:120],
            }
        )
    order = {c: k for k, c in enumerate(CONTROLLERS)}
    rows.sort(key=lambda r: (r["run"], order.get(r["controller"], len(order))))
    return rows


# --------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the study's command-line options to ``parser``."""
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
    parser.add_argument(
        "--jobs",
        type=int_arg(1, 256),
        default=2,
        help="worker processes of the campaign (default 2; 1: in this process)",
    )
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
    parser.add_argument(
        "--from-campaign",
        default=None,
        metavar="CAMPAIGN_DIR",
        help="summarise the runs of this campaign directory (e.g. of examples/campaigns/terminal_study.toml) "
        "instead of running them",
    )
    parser.add_argument(
        "--write-spec",
        default=None,
        metavar="FILE",
        help="write the study's campaign spec (with the options given) as TOML to FILE and stop",
    )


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
    """Run the study with parsed ``args`` (see :func:`add_arguments`); returns the exit status.

    The closed-loop runs are the campaign of :func:`study_spec`, run by
    :func:`~kitempfc.campaign.runner.run_campaign` into ``DIR/campaign`` (a Parquet store);
    with ``--from-campaign CAMPAIGN_DIR`` the runs of a campaign already run (e.g.
    ``kitempfc campaign examples/campaigns/terminal_study.toml``) are summarised instead.
    """
    if getattr(args, "write_spec", None):
        return _write_spec(args)
    if args.quick:
        args.grid = "2x2x2"
        args.duration = min(args.duration, 5.0)
        args.prop6_duration = min(args.prop6_duration, 0.5)
        args.map_points = min(args.map_points, 60)
    options = _checked(args)
    target = ResultsDir(args.out, overwrite=bool(getattr(args, "overwrite", False)), command="study")
    spec = study_spec(**options)
    source = getattr(args, "from_campaign", None)
    if source is not None:
        _describe_campaign(args, source)
    path = lemniscate()
    t0 = time.perf_counter()
    with target.staging() as tmp:
        out = str(tmp)
        if source is None:
            run_campaign(spec, tmp / "campaign", workers=args.jobs, progress=not args.no_progress)
            table = read_results(tmp / "campaign")
        else:
            table = read_results(source)
        rows = study_rows(table)
        if not rows:
            raise ConfigurationError(f"--from-campaign {source!r} holds no runs yet")
        summary, paired = summarize(rows, args.duration)
        write_outputs(out, rows, summary, paired, args)
        plot_distributions(out, rows, args.duration)
        plot_field_existence(os.path.join(out, "field_existence.png"), path, n=args.map_points)
        p6_runs = [proposition6_run(path=path, duration=args.prop6_duration, heading_gain=k) for k in (0.0, 40.0)]
        plot_proposition6(os.path.join(out, "proposition6.png"), p6_runs)
        elapsed = time.perf_counter() - t0
        with open(os.path.join(out, "study.md"), "a") as fh:
            fh.write(proposition6_markdown(p6_runs))
            if source is None:
                fh.write(f"\nWall time {elapsed:.0f} s with {args.jobs} worker(s); runs in campaign/ (Parquet).\n")
            else:
                fh.write(f"\nRuns read from the campaign in {source} (spec hash {spec.spec_hash[:12]}).\n")
    return 0


def _checked(args: argparse.Namespace) -> dict[str, Any]:
    """The keywords of :func:`study_spec` from the command-line options, checked."""
    grid = _parse_grid(args.grid)
    if not args.duration > 0 or not args.threshold > 0 or not args.prop6_duration > 0:
        raise ConfigurationError(
            f"--duration, --threshold and --prop6-duration must be > 0, got {args.duration!r}, "
            f"{args.threshold!r} and {args.prop6_duration!r}"
        )
    if not (math.isfinite(args.dwell) and args.dwell >= 0):
        raise ConfigurationError(f"--dwell must be a finite number of seconds >= 0, got {args.dwell!r}")
    if args.jobs < 1 or args.map_points < 2 or args.horizon < 1:
        raise ConfigurationError("--jobs and --horizon must be >= 1 and --map-points >= 2")
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in names if c not in CONTROLLERS]
    if bad or not names:
        raise ConfigurationError(f"unknown controller(s) {bad}; choose from {CONTROLLERS}")
    if not (math.isfinite(args.spread) and args.spread > 0):
        raise ConfigurationError(f"--spread must be a finite number > 0, got {args.spread!r}")
    return dict(
        grid=grid,
        seed=args.seed,
        spread=args.spread,
        duration=args.duration,
        horizon=args.horizon,
        solver=args.solver,
        controllers=tuple(dict.fromkeys(names)),
        tol=args.threshold,
        dwell=float(args.dwell),
    )


def _describe_campaign(args: argparse.Namespace, source: str) -> None:
    """Take the duration and the grid description of the campaign in ``source`` (for the tables and the caps)."""
    try:
        info = manifest(source)
    except KiteMPFCError as exc:
        raise ConfigurationError(f"--from-campaign {source!r}: {exc}") from None
    data = info.get("spec", {})
    if not isinstance(data, dict) or "duration" not in data:
        raise ConfigurationError(f"--from-campaign {source!r}: its campaign.json records no spec duration")
    args.duration = float(data["duration"])
    conv = data.get("convergence", {})
    args.threshold = float(conv.get("tol", args.threshold))
    args.dwell = float(conv.get("dwell", args.dwell))
    kinds = {c.get("kind") for c in data.get("controllers", []) if isinstance(c, dict)}
    solver = next((k for k, kind in SOLVERS.items() if kind in kinds), args.solver)
    args.solver = solver
    args.campaign_description = f"{data.get('name', '?')}: {data.get('description', '')}"


def _write_spec(args: argparse.Namespace) -> int:
    """Write the study's spec (the options given) as TOML to ``args.write_spec``."""
    spec = study_spec(**_checked(args))
    FsPath(args.write_spec).write_text(spec.source, encoding="utf-8")
    print(f"wrote {args.write_spec} (spec hash {spec.spec_hash[:12]})")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m kitempfc.experiments.study``)."""
    ap = argparse.ArgumentParser(prog="kitempfc study", description=__doc__.split("\n")[0])
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
