"""``kitempfc validate DATA --params OUT/identification.json --out OUT2``: prediction benchmark on flight data.

From every measured state of the test cycles recorded in ``identification.json`` (traction and
retraction), each model of :mod:`kitempfc.data.validate` is integrated over each horizon and
compared with where the kite went. Writes ``OUT2/prediction_error.csv`` (columns
:data:`kitempfc.data.validate.CSV_COLUMNS`, one row per model, phase and horizon) and, unless
``--no-plots``, ``prediction_error.png``; and ``path_fit.csv``: the lemniscate fitted to the
traction phase of every cycle in DATA and the kite's distance to it
(:mod:`kitempfc.data.pathfit`).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from .._cli_args import OVERWRITE_HELP, positive_float_arg
from ..analysis.report import ResultsDir
from ..data.pathfit import fit_flight, write_path_csv
from ..data.validate import MODELS, ORACLE_MODELS, ValidateConfig, Validation, read_params, validate, write_csv
from .identify import _load

__all__ = ["FIGURE", "PATH_TABLE", "TABLE", "add_arguments", "plot", "run"]

TABLE = "prediction_error.csv"
PATH_TABLE = "path_fit.csv"
FIGURE = "prediction_error.png"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``kitempfc validate`` to ``parser``."""
    parser.add_argument(
        "data",
        nargs="+",
        metavar="DATA",
        help="the data the parameters were identified on: a directory of cycle files, cycle files, or 'sample'",
    )
    parser.add_argument(
        "--params", required=True, metavar="FILE", help="identification.json written by 'kitempfc identify'"
    )
    parser.add_argument("--out", default="results/validate", metavar="DIR", help="output directory")
    parser.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    parser.add_argument(
        "--horizons",
        nargs="+",
        type=positive_float_arg,
        default=[0.5, 1.0],
        metavar="S",
        help="prediction horizons [s], whole multiples of the sample interval (default: 0.5 1)",
    )
    parser.add_argument("--no-plots", action="store_true", help=f"do not write {FIGURE}")


def plot(res: Validation, path: str) -> None:
    """Bar chart of the median (bar) and 90th-percentile (tick) position error per model, phase and horizon."""
    from ..analysis.plotting import subplots

    phases = sorted({r.phase for r in res.rows}, key=["traction", "retraction"].index)
    horizons = sorted({r.horizon_s for r in res.rows})
    fig, axes = subplots(1, len(phases), figsize=(6 * len(phases), 4.5), squeeze=False)
    x = np.arange(len(MODELS))
    width = 0.8 / len(horizons)
    for ax, phase in zip(axes[0], phases, strict=True):
        for k, h in enumerate(horizons):
            rows = [res.row(m, phase, h) for m in MODELS]
            med = np.array([r.pos_err_median_rad for r in rows]) * 1e3
            p90 = np.array([r.pos_err_p90_rad for r in rows]) * 1e3
            xs = x + (k - (len(horizons) - 1) / 2) * width
            ax.bar(xs, med, width, label=f"median, {h:g} s")
            ax.plot(xs, p90, "k_", ms=10, label="90th percentile" if k == 0 else None)
        ax.set_xticks(x)
        ax.set_xticklabels([m + (" (oracle)" if m in ORACLE_MODELS else "") for m in MODELS], rotation=35, ha="right")
        ax.set_ylabel("position error [mrad]")
        ax.set_title(f"{phase}, test cycles {res.test_cycles[0]}–{res.test_cycles[-1]}", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run(args: argparse.Namespace) -> int:
    """Run ``kitempfc validate`` with parsed ``args`` (see :func:`add_arguments`); returns the exit status."""
    t0 = time.perf_counter()
    cfg = ValidateConfig(horizons_s=tuple(float(h) for h in args.horizons))
    target = ResultsDir(args.out, overwrite=bool(getattr(args, "overwrite", False)), command="validate")
    params = read_params(args.params)
    flight = _load(list(args.data))
    res = validate(flight, params, cfg)
    paths = fit_flight(flight)
    with target.staging() as out:
        write_csv(res.rows, out / TABLE)
        write_path_csv(paths, str(out / PATH_TABLE))
        if not args.no_plots:
            plot(res, str(out / FIGURE))
    print(f"cycles: test {list(res.test_cycles)} (fit {list(res.fit_cycles)})")
    print(
        f"{'model':30s} {'phase':10s} {'T [s]':>5s} {'median':>8s} {'p90':>8s} {'median':>7s} {'heading':>8s} {'n':>6s}"
    )
    print(f"{'':30s} {'':10s} {'':>5s} {'[mrad]':>8s} {'[mrad]':>8s} {'[m]':>7s} {'[rad]':>8s}")
    for r in res.rows:
        name = r.model + (" (oracle)" if r.model in ORACLE_MODELS else "")
        print(
            f"{name:30s} {r.phase:10s} {r.horizon_s:5g} {r.pos_err_median_rad * 1e3:8.2f} "
            f"{r.pos_err_p90_rad * 1e3:8.2f} {r.pos_err_median_m:7.2f} {r.heading_err_median_rad:8.3f} {r.n:6d}"
        )
    print("lemniscate fitted to each traction phase (rad; distance of the kite to it):")
    print(f"{'cycle':>5s} {'h':>7s} {'a':>7s} {'b':>7s} {'phi0':>8s} {'b/a':>5s} {'median':>8s} {'p90':>8s}")
    for f in paths:
        print(
            f"{f.cycle:5d} {f.h:7.4f} {f.a:7.4f} {f.b:7.4f} {f.phi0:8.4f} {f.b / f.a:5.2f} "
            f"{f.dist_median_rad:8.4f} {f.dist_p90_rad:8.4f}  ({f.dist_median_m:.1f} m, {f.dist_p90_m:.1f} m)"
        )
    print(f"wrote {target.path / TABLE}, {PATH_TABLE}" + ("" if args.no_plots else f" and {FIGURE}"))
    print(f"elapsed {time.perf_counter() - t0:.1f} s")
    return 0
