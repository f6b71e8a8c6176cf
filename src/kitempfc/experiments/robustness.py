"""``kitempfc robustness``: the realistic closed loop with one factor varied at a time, many seeds per cell.

Around the ``realistic-figure8`` set-up (:class:`~kitempfc.sim.realistic.RealisticSetup` defaults:
point-mass V3, 1 s steering dead time, TI 10 %, noise 0.005 rad, 10 m/s unknown to the controller)
each cell changes one factor: the steering dead time (also on the kinematic plant and on the
steered kinematic kite), the wind speed (unknown, and with the filter's initial guess exact), the
turbulence intensity, the measurement noise and the wind direction (the wind-frame MPFC, and the
path left in the ground frame). Each cell is flown with ``--seeds`` seeds (``RealisticSetup.seed``
= 0, 1, ...; turbulence box and sensor noise from the seed); per cell the table reports the
converged count, the medians of the RMS and maximum geometric distance to the path after
convergence [rad] and [m], the RMS distance after a fixed 20 s transient (defined for every run),
crashes, commands that are not finite or outside the bounds, the aliasing and stalled flags,
solver failures, fallback uses and the median of the mean solve time.

The sweep is a campaign (:mod:`kitempfc.campaign`): :func:`robustness_spec` is one realistic spec
whose zipped ``list`` variations are the distinct set-ups of the cells (over the RealisticSetup
fields that differ between them; cells with the same set-up share their runs) crossed with a
``grid`` over ``seed``. :func:`~kitempfc.campaign.runner.run_campaign` flies it into a Parquet
store (``--campaign``, default ``OUT/campaign``; ``--resume`` continues it, ``--scheduler`` runs
it on a Dask cluster) and the tables are computed from its rows (:func:`run_rows`, with the
campaign's robustness metrics, :mod:`kitempfc.campaign.metrics`). Output (``ResultsDir`` policy of
:mod:`kitempfc.analysis.report`): ``robustness.csv`` (one row per cell), ``robustness_runs.csv``
(one row per cell and seed) and ``robustness.md``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from ..campaign.execute import RealisticRun, describe
from ..campaign.metrics import TRANSIENT
from ..campaign.plan import plan_runs
from ..campaign.realistic import plain_value
from ..campaign.spec import CampaignSpec, parse_spec
from ..campaign.store import MANIFEST as CAMPAIGN_MANIFEST
from ..campaign.tomlwrite import dumps
from ..errors import ConfigurationError
from ..sim.realistic import (
    CONTROLLER_DT,
    HEADING_RATE_SETUP,
    ControllerVariant,
    PlantKind,
    RealisticSetup,
)

__all__ = [
    "CELL_COLUMNS",
    "RUN_COLUMNS",
    "TRANSIENT",
    "Cell",
    "add_arguments",
    "cells",
    "robustness_spec",
    "robustness_spec_data",
    "run",
    "run_rows",
    "summarize",
]

#: Factors of the table, in order (``--factors`` selects some).
FACTORS = (
    "base",
    "rate-limit",
    "dead-time",
    "dead-time-error",
    "turn-gain-error",
    "turn-gain-memory",
    "glide-ratio-error",
    "kinematic-delay",
    "wind",
    "wind-known",
    "turbulence",
    "noise",
    "direction",
    "direction-ground",
    "steered",
)
#: The controllers of the table: the actuator-aware default and the u_gamma MPFC (``--controllers``).
CONTROLLERS = ("dynamic", "heading-rate")


@dataclass(frozen=True)
class Cell:
    """One row of the table: a factor, its value (as printed) and the set-up flown (seed 0)."""

    factor: str
    value: str
    setup: RealisticSetup


def _factor_cells(f: str, base: RealisticSetup, dynamic: bool) -> list[Cell]:
    """The cells of factor ``f`` around ``base`` (the set-up of one controller)."""
    if f == "base":
        return [Cell(f, "realistic-figure8", base)]
    if f == "rate-limit":  # the other actuator: the V3's rate limit for the u_gamma MPFC, none for the other
        rate = math.inf if dynamic else 0.26
        return [Cell(f, f"{rate:g} /s", base.replace(steering_rate_limit=rate))]
    if f == "dead-time":
        return [Cell(f, f"{d:g} s", base.replace(dead_time=d)) for d in (0.0, 0.3, 0.5, 1.0)]
    if f in ("dead-time-error", "turn-gain-error", "glide-ratio-error"):
        name = f.replace("-", "_")
        return [Cell(f, f"{e:+.0%}", base.replace(**{name: e})) for e in (-0.2, 0.2)]
    if f == "turn-gain-memory":  # the dynamic steering controller without its online turn-gain estimate
        return [Cell(f, "0 s", base.replace(turn_gain_memory=0.0))] if dynamic else []
    if f == "steered":  # the kinematic kite through the turn-rate law and the steering actuator
        st = base.replace(plant=PlantKind.STEERED_KINEMATIC)
        return [Cell(f, f"{d:g} s", st.replace(dead_time=d)) for d in (0.0, 1.0)]
    if f == "kinematic-delay":  # the u_gamma MPFC on its own model class
        if dynamic:
            return []
        kin = base.replace(plant=PlantKind.KINEMATIC)
        return [Cell(f, f"{d:g} s", kin.replace(dead_time=d)) for d in (0.0, 0.1, 0.3, 0.5, 1.0)]
    if f == "wind":
        winds = (6.0, 7.0, 8.0, 10.0, 13.0) if dynamic else (7.0, 10.0, 13.0)
        return [Cell(f, f"{w:g} m/s", base.replace(wind_speed=w)) for w in winds]
    if f == "wind-known":
        return [Cell(f, f"{w:g} m/s", base.replace(wind_speed=w, wind_guess_error=0.0)) for w in (7.0, 10.0, 13.0)]
    if f == "turbulence":
        return [Cell(f, f"{ti:.0%}", base.replace(turbulence_intensity=ti)) for ti in (0.05, 0.10, 0.20)]
    if f == "noise":
        return [Cell(f, f"{s:g} rad", base.replace(noise_sigma=s)) for s in (0.005, 0.02)]
    if f == "direction":  # the u_gamma MPFC in the wind frame
        if dynamic:
            return []
        wf = base.replace(controller=ControllerVariant.WIND_FRAME)
        return [Cell(f, f"{d:g} deg", wf.replace(wind_direction=math.radians(d))) for d in (0.0, 30.0, 60.0)]
    # the path in the ground frame
    return [Cell(f, f"{d:g} deg", base.replace(wind_direction=math.radians(d))) for d in (30.0, 60.0)]


def cells(
    duration: float, factors: Sequence[str] = FACTORS, controllers: Sequence[str] = CONTROLLERS
) -> tuple[Cell, ...]:
    """The cells of the table for runs of ``duration`` [s], for the chosen ``factors`` and ``controllers``.

    ``dynamic``: around the realistic default (:class:`RealisticSetup`, the actuator-aware MPFC);
    ``heading-rate``: around :data:`~kitempfc.sim.realistic.HEADING_RATE_SETUP` (the u_gamma MPFC).
    """
    unknown = [f for f in factors if f not in FACTORS]
    if unknown or not factors:
        raise ConfigurationError(f"unknown factor(s) {unknown}; allowed: {', '.join(FACTORS)}")
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        raise ConfigurationError(f"unknown controller(s) {bad}; allowed: {', '.join(CONTROLLERS)}")
    out: list[Cell] = []
    for f in factors:
        for c in controllers:
            base = (RealisticSetup() if c == "dynamic" else HEADING_RATE_SETUP).replace(duration=duration)
            out += _factor_cells(f, base, c == "dynamic")
    return tuple(out)


# ------------------------------------------------------------------ the campaign
#: Header of the shipped spec ``examples/campaigns/robustness.toml``.
SPEC_HEADER = """The robustness sweep (kitempfc robustness, docs/robustness.md) as a campaign:
every factor, 20 seeds, 120 s.
Written by: kitempfc robustness --write-spec examples/campaigns/robustness.toml
Run:        kitempfc robustness --out results/robustness --workers 2
   or:      kitempfc campaign examples/campaigns/robustness.toml --out results/robustness/campaign --workers 2
            and then kitempfc robustness --out results/robustness --resume (the tables from its rows)"""


def _distinct(cell_list: Sequence[Cell]) -> list[RealisticSetup]:
    """The distinct set-ups of ``cell_list``, in the order of their first cell."""
    return list(dict.fromkeys(c.setup for c in cell_list))


def robustness_spec_data(cell_list: Sequence[Cell], seeds: int) -> dict[str, Any]:
    """The sweep as campaign-spec data: one zipped case per distinct set-up, crossed with the seeds ``0..seeds-1``.

    The fields equal in every set-up and not at their default go into ``[realistic]`` (the run
    length as ``duration``), those that differ into ``list`` variations named after them.
    """
    if not cell_list:
        raise ConfigurationError("the sweep needs at least one cell")
    setups = _distinct(cell_list)
    durations = {s.duration for s in setups}
    if len(durations) != 1:
        raise ConfigurationError(f"the cells of one sweep must have one duration, got {sorted(durations)}")
    default = RealisticSetup()
    base: dict[str, Any] = {}
    vary: dict[str, Any] = {}
    for f in dataclasses.fields(RealisticSetup):
        if f.name in ("seed", "duration") or not f.init:
            continue
        values = [plain_value(f.name, f.name, getattr(s, f.name)) for s in setups]
        if len(set(values)) > 1:
            vary[f.name] = {"kind": "list", "values": values}
        elif getattr(setups[0], f.name) != getattr(default, f.name):
            base[f.name] = values[0]
    vary["seed"] = {"kind": "grid", "values": list(range(seeds))}
    factors = ", ".join(dict.fromkeys(c.factor for c in cell_list))
    return {
        "name": "robustness",
        "description": (
            f"the realistic loop, one factor at a time ({factors}): {len(cell_list)} cells, "
            f"{len(setups)} distinct set-ups, seeds 0..{seeds - 1}"
        ),
        "duration": float(durations.pop()),
        "output": "results/robustness/campaign",
        "realistic": base,
        "vary": vary,
    }


def robustness_spec(cell_list: Sequence[Cell], seeds: int) -> CampaignSpec:
    """The sweep of ``cell_list`` with ``seeds`` seeds per cell as a realistic campaign spec."""
    data = robustness_spec_data(cell_list, seeds)
    return parse_spec(data, source=dumps(data, header=SPEC_HEADER))


#: Columns of the per-run table after ``cell, factor, value, seed``: (column, campaign metric).
_RUN_METRICS = (
    ("crashed", "crashed"),
    ("converged", "converged"),
    ("converge_time", "converge_time"),
    ("rms_dist", "rms_distance_after_convergence"),
    ("rms_dist_m", "rms_distance_after_convergence_m"),
    ("max_dist", "max_distance_after_convergence"),
    ("max_dist_m", "max_distance_after_convergence_m"),
    ("rms_dist_t20", "rms_distance_t20"),
    ("bad_commands", "bad_commands"),
    ("aliasing", "aliasing"),
    ("stalled", "stalled"),
    ("failures", "failures"),
    ("fallbacks", "fallback_steps"),
    ("solve_mean_ms", "solve_mean"),
    ("solve_p99_ms", "solve_p99"),
    ("wind_estimated_final", "wind_estimated_final"),
    ("sign_changes_per_s", "command_sign_changes_per_s"),
    ("variation_per_s", "command_variation_per_s"),
    ("at_bound_share", "command_at_bound_share"),
    ("fallback_path_share", "fallback_path_share"),
)
_COUNTS = frozenset({"crashed", "converged", "bad_commands", "aliasing", "stalled", "failures", "fallbacks"})
#: Columns of the per-run table ``robustness_runs.csv``.
RUN_COLUMNS = ("cell", "factor", "value", "seed", "refused", *(c for c, _ in _RUN_METRICS), "error", "wall")
#: How the error of a run whose controller refused the path begins.
REFUSED = "PathAssumptionError"


def run_rows(spec: CampaignSpec, cell_list: Sequence[Cell], rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The per-run table from the campaign's results ``rows`` (dicts of the store's columns), sorted by cell and seed.

    A run is matched to every cell whose set-up it flew. A run that ended early (the plant left Q,
    or the loop refused a state and the run was recorded as failed) is a crash: ``crashed = 1``,
    ``converged = 0`` and its error; the other columns are empty. A run whose controller refused the
    set-up's path before flight (:class:`~kitempfc.errors.PathAssumptionError`) is ``refused = 1``
    instead, not a crash.
    """
    planned = plan_runs(spec)
    of_setup: dict[RealisticSetup, list[int]] = {}
    for i, c in enumerate(cell_list):
        of_setup.setdefault(c.setup, []).append(i)
    out: list[dict[str, Any]] = []
    for r in rows:
        description = describe(spec, planned[int(r["run_id"])])
        if not isinstance(description, RealisticRun):
            raise ConfigurationError(f"the campaign of {spec.name!r} is not a realistic one")
        setup = description.setup
        for i in of_setup.get(setup.replace(seed=0), []):
            row: dict[str, Any] = {"cell": i, "factor": cell_list[i].factor, "value": cell_list[i].value}
            row["seed"] = setup.seed
            if str(r["error"]).startswith(REFUSED):
                row.update(refused=1, crashed=0, converged=0, error=r["error"], wall=r["wall_time"])
            elif r["status"] == "failed" or r["error"]:
                row.update(crashed=1, converged=0, error=r["error"], wall=r["wall_time"])
            else:
                for column, metric in _RUN_METRICS:
                    x = float(r[f"m_{metric}"]) if f"m_{metric}" in r else math.nan  # a store of an older version
                    row[column] = int(x) if column in _COUNTS else 1e3 * x if column.startswith("solve_") else x
                row.update(refused=0, error="", wall=r["wall_time"])
            out.append(row)
    out.sort(key=lambda x: (x["cell"], x["seed"]))
    return out


#: Columns of the per-cell table.
CELL_COLUMNS = (
    "factor",
    "value",
    "plant",
    "controller",
    "runs",
    "converged",
    "rms_dist_rad",
    "rms_dist_m",
    "max_dist_rad",
    "max_dist_m",
    "rms_dist_t20_rad",
    "rms_dist_t20_p90_rad",
    "refused",
    "crashes",
    "bad_commands",
    "aliasing",
    "stalled",
    "failures",
    "fallbacks",
    "solve_mean_ms",
    "solve_p99_ms",
    "sign_changes_per_s",
    "at_bound_share",
    "fallback_path_runs",
)


def _median(rows: list[dict[str, Any]], key: str, q: float = 50.0) -> float:
    vals = np.array([r.get(key, math.nan) for r in rows], dtype=float)
    vals = vals[np.isfinite(vals)]
    return float(np.percentile(vals, q)) if vals.size else math.nan


def summarize(cell_list: Sequence[Cell], rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per cell (medians over its runs; counts summed)."""
    out = []
    for i, cell in enumerate(cell_list):
        mine = [r for r in rows if r["cell"] == i]
        out.append(
            {
                "factor": cell.factor,
                "value": cell.value,
                "plant": cell.setup.plant.name.lower(),
                "controller": cell.setup.controller.name.lower(),
                "runs": len(mine),
                "converged": sum(int(r.get("converged", 0)) for r in mine),
                "rms_dist_rad": _median(mine, "rms_dist"),
                "rms_dist_m": _median(mine, "rms_dist_m"),
                "max_dist_rad": _median(mine, "max_dist"),
                "max_dist_m": _median(mine, "max_dist_m"),
                "rms_dist_t20_rad": _median(mine, "rms_dist_t20"),
                "rms_dist_t20_p90_rad": _median(mine, "rms_dist_t20", 90.0),
                "refused": sum(int(r.get("refused", 0)) for r in mine),
                "crashes": sum(int(r.get("crashed", 0)) for r in mine),
                "bad_commands": sum(int(r.get("bad_commands", 0)) for r in mine),
                "aliasing": sum(int(r.get("aliasing", 0)) for r in mine),
                "stalled": sum(int(r.get("stalled", 0)) for r in mine),
                "failures": sum(int(r.get("failures", 0)) for r in mine),
                "fallbacks": sum(int(r.get("fallbacks", 0)) for r in mine),
                "solve_mean_ms": _median(mine, "solve_mean_ms"),
                "solve_p99_ms": _median(mine, "solve_p99_ms"),
                "sign_changes_per_s": _median(mine, "sign_changes_per_s"),
                "at_bound_share": _median(mine, "at_bound_share"),
                "fallback_path_runs": sum(1 for r in mine if float(r.get("fallback_path_share", 0.0) or 0.0) > 0),
            }
        )
    return out


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        if math.isnan(x):
            return "-"
        return f"{x:.2e}" if abs(x) < 0.1 else f"{x:.2f}"
    return str(x)


def write_tables(out: FsPath, cell_rows: list[dict[str, Any]], runs: list[dict[str, Any]], header: str) -> None:
    """``robustness.csv``, ``robustness_runs.csv`` and ``robustness.md`` in ``out``."""
    with open(out / "robustness.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CELL_COLUMNS)
        w.writeheader()
        w.writerows(cell_rows)
    with open(out / "robustness_runs.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=RUN_COLUMNS, restval="")
        w.writeheader()
        w.writerows(runs)
    lines = [header, "", "| " + " | ".join(CELL_COLUMNS) + " |", "|" + "---|" * len(CELL_COLUMNS)]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in CELL_COLUMNS) + " |" for r in cell_rows]
    (out / "robustness.md").write_text("\n".join(lines) + "\n")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    from .._cli_args import OVERWRITE_HELP, duration_arg, int_arg

    parser.set_defaults(
        interrupt_note="the completed runs are stored in the campaign directory; run again with --resume for the others"
    )
    parser.add_argument("--out", default="results/robustness", metavar="DIR", help="output directory")
    parser.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    parser.add_argument("--seeds", type=int_arg(1, 1000), default=20, help="seeds per cell (default 20)")
    parser.add_argument("--duration", type=duration_arg, default=120.0, metavar="S", help="run length [s] (120)")
    parser.add_argument("--workers", type=int_arg(1, 64), default=1, help="worker processes (default 1)")
    parser.add_argument(
        "--factors",
        default=",".join(FACTORS),
        help=f"comma-separated factors to vary (default all: {','.join(FACTORS)})",
    )
    parser.add_argument(
        "--controllers",
        default=",".join(CONTROLLERS),
        help=f"comma-separated controllers (default both: {','.join(CONTROLLERS)})",
    )
    parser.add_argument("--quick", action="store_true", help="2 seeds, 20 s runs (a smoke run)")
    parser.add_argument(
        "--campaign", default=None, metavar="CDIR", help="the campaign's Parquet store (default: DIR/campaign)"
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue the campaign in CDIR (same options) and write the tables again"
    )
    parser.add_argument(
        "--scheduler", default=None, metavar="ADDRESS", help="run on the Dask cluster at ADDRESS (tcp://HOST:PORT)"
    )
    parser.add_argument(
        "--write-spec", default=None, metavar="FILE", help="write the sweep's campaign spec as TOML to FILE and stop"
    )
    parser.add_argument("--no-progress", action="store_true", help="do not show a progress bar")


def run(args: argparse.Namespace) -> int:
    """Run the sweep with the parsed ``args`` as a campaign; returns the exit status."""
    from .._termination import check as check_termination
    from ..analysis.report import ResultsDir
    from ..campaign.runner import run_campaign
    from ..campaign.store import read_results

    seeds = 2 if args.quick else int(args.seeds)
    duration = min(float(args.duration), 20.0) if args.quick else float(args.duration)
    if duration < 2 * CONTROLLER_DT:
        raise ConfigurationError(f"--duration must be at least {2 * CONTROLLER_DT:g} s, got {duration:g}")
    factors = [f.strip() for f in str(args.factors).split(",") if f.strip()]
    controllers = [c.strip() for c in str(args.controllers).split(",") if c.strip()]
    cell_list = cells(duration, factors, controllers)
    spec = robustness_spec(cell_list, seeds)
    if args.write_spec:
        FsPath(args.write_spec).write_text(spec.source, encoding="utf-8")
        print(f"wrote {args.write_spec} (spec hash {spec.spec_hash[:12]})")
        return 0
    target = ResultsDir(args.out, overwrite=bool(args.overwrite or args.resume), command="robustness")
    store = FsPath(args.campaign) if args.campaign else FsPath(args.out) / "campaign"
    if not args.resume and (store / CAMPAIGN_MANIFEST).exists():
        raise ConfigurationError(
            f"--campaign {str(store)!r} already holds a campaign (an earlier sweep); allowed: --resume to continue "
            "it with the same options, or another --campaign"
        )
    t0 = time.perf_counter()
    res = run_campaign(
        spec,
        store,
        workers=int(args.workers),
        scheduler=args.scheduler,
        resume=bool(args.resume),
        progress=not args.no_progress,
        on_outcome=lambda _outcome: check_termination(),  # SIGTERM ends the sweep after the current run
    )
    rows = run_rows(spec, cell_list, read_results(store).to_pylist())
    summary = summarize(cell_list, rows)
    wall = time.perf_counter() - t0
    header = (
        f"# Robustness sweep\n\n`kitempfc robustness --seeds {seeds} --duration {duration:g} --workers {args.workers} "
        f"--factors {','.join(factors)} --controllers {','.join(controllers)}`: "
        f"{len(rows)} runs of {len(cell_list)} cells, flown as {res.planned} campaign runs "
        f"(cells with the same set-up share them; {res.executed} flown now) in {wall:.0f} s; the campaign "
        f"(spec hash {spec.spec_hash[:12]}) is in `{store}`. Distances [rad] and [m] are medians over the seeds; "
        f"counts are sums."
    )
    with target.staging() as tmp:
        write_tables(tmp, summary, rows, header)
    print((FsPath(args.out) / "robustness.md").read_text(), end="")
    return 0
