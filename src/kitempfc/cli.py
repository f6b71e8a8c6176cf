"""Command-line interface: ``kitempfc run | reproduce | list | bench | study | cache``."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path as FsPath

from tqdm import tqdm

from .errors import KiteMPFCError
from .sim.scenarios import SCENARIOS, get_scenario, scenario_names

__all__ = ["build_parser", "main"]


def _progress(enabled: bool) -> Callable[[str, int], Callable[[int, int], None]] | None:
    if not enabled:
        return None

    def factory(name: str, total: int) -> Callable[[int, int], None]:
        # delay: the bar appears only for runs longer than a few seconds
        bar = tqdm(total=total, desc=name, unit="step", delay=2.0, leave=False, file=sys.stderr)

        def update(k: int, n: int) -> None:
            bar.update(k - bar.n)
            if k >= n:
                bar.close()

        return update

    return factory


def _cmd_list(args: argparse.Namespace) -> int:
    for name, sc in SCENARIOS.items():
        print(f"{name:15s} {sc.duration:6.0f} s  {sc.description}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from .analysis.metrics import compute_metrics
    from .analysis.report import write_summary

    sc = get_scenario(args.scenario)
    duration = args.duration if args.duration is not None else sc.duration
    factory = _progress(not args.no_progress)
    cb = factory(sc.name, round(duration / sc.config.dt)) if factory else None
    res = sc.run(duration=duration, progress=cb)
    out = FsPath(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res.write_csv(out / f"{sc.name}.csv")
    m = compute_metrics(res)
    write_summary([m], out)
    if not args.no_plots:
        from .analysis import plotting

        plotting.save(plotting.plot_flight(res), out / f"{sc.name}_flight.png")
        plotting.save(plotting.plot_states(res), out / f"{sc.name}_states.png")
    print((out / "summary.md").read_text(), end="")
    print(f"time series: {out / (sc.name + '.csv')}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .analysis.report import reproduce

    out = FsPath(args.out)
    reproduce(out, names=args.scenarios or None, progress_factory=_progress(not args.no_progress))
    print((out / "summary.md").read_text(), end="")
    print(f"figures and tables written to {out}/")
    return 0


def _delegate(module: str) -> tuple[Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]:
    mod = importlib.import_module(f"kitempfc.{module}")
    return mod.add_arguments, mod.run


def _unavailable(name: str, module: str, exc: ImportError) -> Callable[[argparse.Namespace], int]:
    """Command function reporting that ``module`` (the implementation of command ``name``) failed to import."""

    def run(args: argparse.Namespace) -> int:
        print(
            f"kitempfc: error: the {name} command is unavailable: importing kitempfc.{module} failed: {exc}",
            file=sys.stderr,
        )
        return 2

    return run


def _size(n: int) -> str:
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if value < 1024 or unit == "GiB":
            return f"{n} B" if unit == "B" else f"{value:.1f} {unit} ({n} bytes)"
        value /= 1024
    return f"{n} B"  # pragma: no cover


def _cmd_cache_info(args: argparse.Namespace) -> int:
    from ._build import cache

    st = cache.info()
    bound_source = f"from {cache.ENV_MAX_BYTES}" if os.environ.get(cache.ENV_MAX_BYTES, "").strip() else "default"
    print(f"cache directory: {st.directory}{'' if st.exists else ' (does not exist yet)'}")
    print(f"entries:         {st.entries}")
    print(f"total size:      {_size(st.total_bytes)}")
    print(f"size bound:      {_size(st.max_bytes)}, {bound_source}")
    if st.failing:
        print(f"failing checks:  {st.failing} entries (never loaded; removed by pruning or 'cache clear')")
    if st.foreign:
        print(f"other users':    {st.foreign} entries (never loaded, not removed by 'cache clear')")
    if st.safe:
        print("safety checks:   passed")
    else:
        print(f"safety checks:   FAILED: {st.problem} (code is built in a private temporary directory instead)")
    return 0


def _cmd_cache_clear(args: argparse.Namespace) -> int:
    from ._build import cache

    res = cache.clear()
    print(f"removed {res.removed} entries ({_size(res.freed_bytes)}) from {res.directory}")
    for path, why in res.refused:
        print(f"kitempfc: error: not removing {path}: {why}", file=sys.stderr)
    return 2 if res.refused else 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``kitempfc`` command."""
    parser = argparse.ArgumentParser(
        prog="kitempfc",
        description="Model predictive path-following control of kites (Diwale, Faulwasser, Jones, IFAC 2017).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("list", help="list the named scenarios")
    p.set_defaults(func=_cmd_list)

    p = sub.add_parser("run", help="run one scenario and write its time series and metrics")
    p.add_argument("scenario", metavar="SCENARIO", help=f"scenario name, one of: {', '.join(scenario_names())}")
    p.add_argument(
        "--duration", type=float, default=None, metavar="S", help="simulated time in seconds (default: the scenario's)"
    )
    p.add_argument("--out", default="results", metavar="DIR", help="output directory (default: results)")
    p.add_argument("--no-progress", action="store_true", help="do not show a progress bar")
    p.add_argument("--no-plots", action="store_true", help="do not write SCENARIO_flight.png and SCENARIO_states.png")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "reproduce",
        help="run all four paper scenarios; write fig2_flight.png, fig3_states.png, fig4_errors.png, "
        "summary.csv, summary.md and one CSV per run",
    )
    p.add_argument("--out", default="results", metavar="DIR", help="output directory (default: results)")
    p.add_argument("--scenarios", nargs="*", metavar="SCENARIO", help="only these scenarios (default: all four)")
    p.add_argument("--no-progress", action="store_true", help="do not show progress bars")
    p.set_defaults(func=_cmd_reproduce)

    for name, module, help_text in (
        ("bench", "experiments.bench", "solver benchmark: configurations side by side (table, JSON, Markdown)"),
        ("study", "experiments.study", "terminal-constraint study and convergence-field figures"),
        ("identify", "experiments.identify", "fit the speed and turn-rate laws to flight data (JSON, figures)"),
    ):
        p = sub.add_parser(name, help=help_text)
        try:
            add_arguments, run = _delegate(module)
        except ImportError as exc:  # the command stays listed and reports the failure when run
            p.set_defaults(func=_unavailable(name, module, exc), unavailable=True)
            continue
        add_arguments(p)
        p.set_defaults(func=run)

    p = sub.add_parser("cache", help="show or clear the compile cache of the generated C code")
    cache_sub = p.add_subparsers(dest="cache_command", required=True, metavar="ACTION")
    q = cache_sub.add_parser(
        "info", help="print the cache directory, number of entries, total size and whether it passes the safety checks"
    )
    q.set_defaults(func=_cmd_cache_info)
    q = cache_sub.add_parser("clear", help="remove your entries from the cache (other users' entries are kept)")
    q.set_defaults(func=_cmd_cache_clear)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``kitempfc`` command; returns the exit status."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and not getattr(args, "unavailable", False):
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if getattr(args, "scenario", None) is not None and args.command == "run" and args.scenario not in SCENARIOS:
        parser.error(f"unknown scenario {args.scenario!r}; valid scenarios: {', '.join(scenario_names())}")
    if args.command == "reproduce" and args.scenarios:
        bad = [s for s in args.scenarios if s not in SCENARIOS]
        if bad:
            parser.error(f"unknown scenario(s) {', '.join(bad)}; valid scenarios: {', '.join(scenario_names())}")
    try:
        return int(args.func(args))
    except KiteMPFCError as exc:
        print(f"kitempfc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
