"""``kitempfc identify DATA --out OUT``: fit the speed and turn-rate laws to flight data, with intervals and scores.

Writes ``OUT/identification.json`` (the headline values ``glide_ratio``, ``shear_exponent``,
``turn_rate_gain``, ``steering_dead_time``, every law's parameters and scores per phase, the fit and
test cycles, the mapping check and the data-quality report) and, unless ``--no-plots``, the
figures ``speed_fit.png``, ``turn_rate_fit.png`` and ``delay_scan.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from .._cli_args import OVERWRITE_HELP, int_arg
from ..analysis.report import ResultsDir
from ..data import Flight, check_mapping, load_flight, sample_path
from ..data.identify import Identification, IdentifyConfig, identify
from ..data.laws import measured_turn_rate
from ..errors import ConfigurationError

__all__ = ["add_arguments", "report", "run"]


def _cycles(text: str | None, option: str) -> tuple[int, ...] | None:
    """Parse ``1,2,5-8`` into cycle numbers."""
    if text is None:
        return None
    out: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError(part)
                out.extend(range(lo, hi + 1))
            else:
                out.append(int(part))
    except ValueError:
        raise ConfigurationError(f"{option} must be cycle numbers like '1,2,5-8', got {text!r}") from None
    if not out:
        raise ConfigurationError(f"{option} must name at least one cycle, got {text!r}")
    return tuple(out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``kitempfc identify`` to ``parser``."""
    parser.add_argument(
        "data",
        nargs="+",
        metavar="DATA",
        help="a directory of cycle files (20191008_NNNN.csv[.gz]), cycle files, or 'sample' (the shipped sample)",
    )
    parser.add_argument("--out", default="results/identify", metavar="DIR", help="output directory")
    parser.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    parser.add_argument(
        "--fit-cycles",
        default=None,
        metavar="LIST",
        help="cycles to fit on, e.g. 1-10 (default: first half)",
    )
    parser.add_argument("--test-cycles", default=None, metavar="LIST", help="cycles to score on (default: the others)")
    parser.add_argument(
        "--bootstrap", type=int_arg(1, 100_000), default=200, metavar="N", help="bootstrap replicates (default 200)"
    )
    parser.add_argument(
        "--block", type=float, default=30.0, metavar="S", help="bootstrap block length [s] (default 30)"
    )
    parser.add_argument("--seed", type=int_arg(0, 2**32 - 1), default=0, help="bootstrap seed (default 0)")
    parser.add_argument(
        "--min-delay", type=float, default=-1.0, metavar="S", help="dead-time scan start [s] (default -1)"
    )
    parser.add_argument("--max-delay", type=float, default=3.0, metavar="S", help="dead-time scan to [s] (3)")
    parser.add_argument("--no-plots", action="store_true", help="do not write the figures")


def _load(paths: list[str]) -> Flight:
    if paths == ["sample"]:
        return load_flight(sample_path())
    if len(paths) == 1:
        return load_flight(paths[0])
    return load_flight(paths)


def _clean(x: Any) -> Any:
    """NaN / inf to None, recursively, for strict JSON."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def report(flight: Flight, res: Identification, *, command: str) -> dict[str, Any]:
    """The JSON document of an identification run."""
    doc: dict[str, Any] = dict(res.headline())
    doc["cycles"] = {"fit": list(res.fit_cycles), "test": list(res.test_cycles)}
    doc["scores"] = {
        law: {ph: {"fit": lf.fit.to_dict(), "test": lf.test.to_dict()} for ph, lf in by_phase.items()}
        for law, by_phase in res.fits.items()
    }
    doc["laws"] = {law: {ph: lf.to_dict() for ph, lf in by_phase.items()} for law, by_phase in res.fits.items()}
    doc["steering_lag_s"] = {
        "value": res.steering_lag_s,
        "meaning": "shift of the set steering that best matches the actual steering (fit cycles)",
    }
    doc["mapping_check"] = {ph: check_mapping(flight.cycles, ph).to_dict() for ph in ("traction", "all")}
    doc["data_quality"] = {str(c.cycle_id): c.quality.to_dict() for c in flight.cycles}
    cfg = res.config
    doc["config"] = {
        "bootstrap": cfg.bootstrap,
        "block_s": cfg.block_s,
        "seed": cfg.seed,
        "min_dead_time": cfg.min_dead_time,
        "max_dead_time": cfg.max_dead_time,
        "reference_height_m": cfg.reference_height,
        "kite_wind_window_s": cfg.kite_wind_window_s,
        "fit_cycles_given": cfg.fit_cycles is not None,
    }
    doc["sources"] = sorted(FsPath(c.source).name for c in flight.cycles)
    doc["command"] = command
    cleaned: dict[str, Any] = _clean(doc)
    return cleaned


def _plots(flight: Flight, res: Identification, out: FsPath) -> list[FsPath]:
    from ..analysis.plotting import subplots

    test = flight.cycle(res.test_cycles[0])
    written = []

    fig, axes = subplots(2, 1, figsize=(10, 6), sharex=True)
    for ax, phase in zip(axes, ("traction", "retraction"), strict=True):
        m = test.mask(phase)
        ax.plot(test.t[m], test.kite_speed[m], "k.", ms=2, label="measured")
        for law in ("speed_paper", "speed_kite_wind", "speed_kite_wind_gravity"):
            lf = res.law(law, phase)
            y = np.where(m, lf.predict(test), np.nan)
            ax.plot(test.t, y, lw=1, label=f"{law} (test R² {lf.test.r2:.2f})")
        ax.set_ylabel(f"v_k [m/s], {phase}")
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel(f"t [s], cycle {test.cycle_id} (a test cycle)")
    fig.tight_layout()
    p = out / "speed_fit.png"
    fig.savefig(p, dpi=110)
    written.append(p)

    fig, ax = subplots(figsize=(10, 4))
    m = test.traction
    ax.plot(test.t[m], measured_turn_rate(test)[m], "k.", ms=2, label="measured")
    for law in ("turn_rate_actual", "turn_rate_set"):
        lf = res.law(law)
        ax.plot(
            test.t,
            np.where(m, lf.predict(test), np.nan),
            lw=1,
            label=f"{law} (d = {lf.params['dead_time'].value:g} s, test R² {lf.test.r2:.2f})",
        )
    ax.set_xlabel(f"t [s], cycle {test.cycle_id} (a test cycle), traction")
    ax.set_ylabel("turn rate [rad/s]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out / "turn_rate_fit.png"
    fig.savefig(p, dpi=110)
    written.append(p)

    fig, ax = subplots(figsize=(6, 4))
    for law in ("turn_rate_actual", "turn_rate_set"):
        for phase, style in (("traction", "-"), ("retraction", ":")):
            scan = np.array(res.law(law, phase).delay_scan)
            ax.plot(scan[:, 0], scan[:, 1], style, label=f"{law}, {phase}")
    ax.set_xlabel("dead time d [s]")
    ax.set_ylabel("in-sample R² (fit cycles)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p = out / "delay_scan.png"
    fig.savefig(p, dpi=110)
    written.append(p)
    return written


def run(args: argparse.Namespace) -> int:
    """Run ``kitempfc identify`` with parsed ``args`` (see :func:`add_arguments`); returns the exit status."""
    t0 = time.perf_counter()
    cfg = IdentifyConfig(
        fit_cycles=_cycles(args.fit_cycles, "--fit-cycles"),
        test_cycles=_cycles(args.test_cycles, "--test-cycles"),
        min_dead_time=args.min_delay,
        max_dead_time=args.max_delay,
        bootstrap=args.bootstrap,
        block_s=args.block,
        seed=args.seed,
    )
    target = ResultsDir(args.out, overwrite=bool(getattr(args, "overwrite", False)), command="identify")
    flight = _load(list(args.data))
    res = identify(flight, cfg)
    parts = ["kitempfc identify", *args.data, "--out", str(args.out)]
    for opt, val, default in (
        ("--fit-cycles", args.fit_cycles, None),
        ("--test-cycles", args.test_cycles, None),
        ("--bootstrap", args.bootstrap, 200),
        ("--block", args.block, 30.0),
        ("--seed", args.seed, 0),
        ("--min-delay", args.min_delay, -1.0),
        ("--max-delay", args.max_delay, 3.0),
    ):
        if val != default:
            parts += [opt, str(val)]
    doc = report(flight, res, command=" ".join(parts))
    with target.staging() as staging:
        (staging / "identification.json").write_text(json.dumps(doc, indent=2) + "\n")
        figures = [] if args.no_plots else _plots(flight, res, staging)
    out = target.path
    print(f"cycles: fit {list(res.fit_cycles)}, test {list(res.test_cycles)}")
    for key in ("glide_ratio", "shear_exponent", "turn_rate_gain", "steering_dead_time"):
        e = doc[key]
        lo, hi = e["interval"]
        print(f"{key:17s} {e['value']:9.4g}  [{lo:.4g}, {hi:.4g}] {e['unit']}")
    print(f"{'law':24s} {'phase':10s} {'fit R2':>7s} {'test R2':>8s} {'test RMSE':>10s}")
    for law, by_phase in res.fits.items():
        for ph, lf in by_phase.items():
            print(f"{law:24s} {ph:10s} {lf.fit.r2:7.3f} {lf.test.r2:8.3f} {lf.test.rmse:10.4g}")
    print(f"wrote {out / 'identification.json'}" + (f" and {len(figures)} figures" if figures else ""))
    print(f"elapsed {time.perf_counter() - t0:.1f} s")
    return 0
