"""Command-line interface: ``kitempfc run | reproduce | list | bench | study | cache``.

Errors are one line on stderr, ``kitempfc: error: ...``, with exit status 2: bad
arguments (argparse's own errors included, see :class:`_Parser`), a
:class:`~kitempfc.errors.KiteMPFCError` and an ``OSError`` (e.g. on writing the
results). SIGINT ends a command with one line and status 130, SIGTERM with status
143; results are written through :class:`kitempfc.analysis.report.ResultsDir`, so
an interrupted command leaves its output directory as it was.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path as FsPath
from types import FrameType
from typing import Any, NoReturn

from tqdm import tqdm

from ._cli_args import MAX_DURATION_S, OVERWRITE_HELP, duration_arg, int_arg, positive_float_arg
from ._termination import REQUESTED as _TERMINATION
from ._termination import Terminated as _Terminated
from ._termination import check as check_termination
from .errors import KiteMPFCError
from .sim.scenarios import EXTENSION_DOCS, EXTENSION_SCENARIOS, SCENARIOS, get_scenario, scenario_names

__all__ = ["MAX_DURATION_S", "build_parser", "duration_arg", "int_arg", "main", "positive_float_arg"]

#: Exit statuses.
EXIT_ERROR = 2
EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM
#: What SIGINT / SIGTERM leave behind, unless the command sets ``interrupt_note`` in its defaults.
NO_PARTIAL_RESULTS = "no partial results were written"


def _one_line(text: str) -> str:
    """``text`` with line breaks and other unprintable characters escaped."""
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)


def _error(message: str) -> int:
    print(f"kitempfc: error: {_one_line(message)}", file=sys.stderr)
    return EXIT_ERROR


class _Parser(argparse.ArgumentParser):
    """Argument parser whose errors are one line, ``kitempfc: error: MESSAGE (see 'PROG --help')``, status 2.

    argparse's own format (the usage, then ``PROG: error: MESSAGE``) is replaced so that
    every error of the command has the same one-line form.
    """

    def _get_values(self, action: argparse.Action, arg_strings: list[str]) -> Any:
        # argparse before Python 3.12 drops "--" given as an option's value ("--duration=--")
        # and hands the option an empty list; treat it as the value it is
        if action.nargs is None and arg_strings == ["--"]:
            value = self._get_value(action, "--")
            self._check_value(action, value)
            return value
        return super()._get_values(action, arg_strings)

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_ERROR, f"kitempfc: error: {_one_line(message)} (see '{self.prog} --help')\n")


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        _TERMINATION.set()
        raise _Terminated

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)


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
    for name in EXTENSION_SCENARIOS:  # built on first use (they may load data); not part of reproduce
        print(f"{name:15s}          (extension, not in reproduce) see {EXTENSION_DOCS[name]}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from .analysis.metrics import compute_metrics
    from .analysis.report import ResultsDir, write_summary
    from .errors import ConfigurationError

    sc = get_scenario(args.scenario)
    duration = args.duration if args.duration is not None else sc.duration
    if duration < sc.config.dt:
        raise ConfigurationError(
            f"--duration must be at least one sample of scenario {sc.name}, dt = {sc.config.dt:g} s; got {duration:g}"
        )
    target = ResultsDir(args.out, overwrite=args.overwrite, command=f"run {sc.name}")  # checked before the run
    factory = _progress(not args.no_progress)
    cb = factory(sc.name, round(duration / sc.config.dt)) if factory else None
    res = sc.run(duration=duration, progress=cb)
    with target.staging() as tmp:
        res.write_csv(tmp / f"{sc.name}.csv")
        write_summary([compute_metrics(res)], tmp)
        if not args.no_plots:
            from .analysis import plotting

            plotting.save(plotting.plot_flight(res), tmp / f"{sc.name}_flight.png")
            plotting.save(plotting.plot_states(res), tmp / f"{sc.name}_states.png")
    out = FsPath(args.out)
    print((out / "summary.md").read_text(), end="")
    print(f"time series: {out / (sc.name + '.csv')}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .analysis.report import reproduce

    reproduce(
        args.out,
        names=args.scenarios or None,
        progress_factory=_progress(not args.no_progress),
        overwrite=args.overwrite,
    )
    out = FsPath(args.out)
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
    from ._build.codegen import compiler_status

    st = cache.info()
    compiler, why = compiler_status()
    bound_source = f"from {cache.ENV_MAX_BYTES}" if os.environ.get(cache.ENV_MAX_BYTES, "").strip() else "default"
    print(f"cache directory: {st.directory}{'' if st.exists else ' (does not exist yet)'}")
    print(f"entries:         {st.entries}")
    print(f"total size:      {_size(st.total_bytes)}")
    print(f"size bound:      {_size(st.max_bytes)}, {bound_source}")
    if st.failing:
        print(f"failing checks:  {st.failing} entries (never loaded; removed by pruning or 'cache clear')")
    if st.foreign:
        print(f"other users':    {st.foreign} entries (never loaded, not removed by 'cache clear')")
    if compiler is not None:
        print(f"C compiler:      {compiler}")
    else:
        print(f"C compiler:      none ({why}; the solvers run interpreted, install gcc or set CC)")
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
    parser = _Parser(
        prog="kitempfc",
        description="Model predictive path-following control of kites (Diwale, Faulwasser, Jones, IFAC 2017).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("list", help="list the named scenarios")
    p.set_defaults(func=_cmd_list)

    p = sub.add_parser("run", help="run one scenario and write its time series and metrics")
    p.add_argument("scenario", metavar="SCENARIO", help=f"scenario name, one of: {', '.join(scenario_names())}")
    p.add_argument(
        "--duration",
        type=duration_arg,
        default=None,
        metavar="S",
        help=f"simulated time in seconds, at most {MAX_DURATION_S:g} (default: the scenario's)",
    )
    p.add_argument("--out", default="results", metavar="DIR", help="output directory (default: results)")
    p.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    p.add_argument("--no-progress", action="store_true", help="do not show a progress bar")
    p.add_argument("--no-plots", action="store_true", help="do not write SCENARIO_flight.png and SCENARIO_states.png")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "reproduce",
        help="run all four paper scenarios; write fig2_flight.png, fig3_states.png, fig4_errors.png, "
        "summary.csv, summary.md and one CSV per run",
    )
    p.add_argument("--out", default="results", metavar="DIR", help="output directory (default: results)")
    p.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    p.add_argument("--scenarios", nargs="*", metavar="SCENARIO", help="only these scenarios (default: all four)")
    p.add_argument("--no-progress", action="store_true", help="do not show progress bars")
    p.set_defaults(func=_cmd_reproduce)

    for name, module, help_text in (
        ("bench", "experiments.bench", "solver benchmark: configurations side by side (table, JSON, Markdown)"),
        ("study", "experiments.study", "terminal-constraint study and convergence-field figures"),
        ("identify", "experiments.identify", "fit the speed and turn-rate laws to flight data (JSON, figures)"),
        ("identify-model", "experiments.identify_model", "fit the dynamic steering model to a logged flight (JSON)"),
        ("validate", "experiments.validate", "prediction benchmark of the kite models on flight data (CSV, figure)"),
        ("campaign-report", "analysis.campaign_report", "statistics of a campaign: tables (Markdown, CSV), figures"),
        ("report", "analysis.report_command", "interactive HTML report of a run or campaign directory (report.html)"),
        ("export-c", "embedded.cli", "write the controller of a scenario's problem as a self-contained C99 library"),
        ("campaign", "campaign.cli", "run a campaign of seeded runs from a TOML spec into a Parquet store"),
        ("robustness", "experiments.robustness", "realistic loop, one factor at a time, many seeds (CSV, Markdown)"),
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
    """Entry point of the ``kitempfc`` command; returns the exit status.

    Argument errors raise ``SystemExit(2)`` after printing one line (argparse's convention).
    """
    # what an interrupted command leaves behind (a command may say otherwise: ``interrupt_note``)
    note = NO_PARTIAL_RESULTS
    _TERMINATION.clear()
    try:
        with _sigterm_raises():
            parser = build_parser()
            args, extra = parser.parse_known_args(argv)
            note = getattr(args, "interrupt_note", NO_PARTIAL_RESULTS)
            if extra and not getattr(args, "unavailable", False):
                parser.error(f"unrecognized arguments: {' '.join(extra)}")
            if getattr(args, "scenario", None) is not None and args.command == "run" and args.scenario not in SCENARIOS:
                valid = ", ".join([*scenario_names(), *EXTENSION_SCENARIOS])
                parser.error(f"unknown scenario {args.scenario!r}; valid scenarios: {valid}")
            if args.command == "reproduce" and args.scenarios:
                bad = ", ".join(repr(s) for s in args.scenarios if s not in SCENARIOS)
                if bad:
                    parser.error(f"unknown scenario(s) {bad}; valid scenarios: {', '.join(scenario_names())}")
            status = int(args.func(args))
            check_termination()  # a SIGTERM whose exception was lost on the way
            return status
    except KiteMPFCError as exc:
        return _error(str(exc))
    except OSError as exc:
        return _error(str(exc) if exc.filename is None else f"{exc.strerror or exc}: {exc.filename}")
    except KeyboardInterrupt:
        print(f"kitempfc: interrupted (SIGINT); {note}", file=sys.stderr)
        return EXIT_SIGINT
    except _Terminated:
        print(f"kitempfc: terminated (SIGTERM); {note}", file=sys.stderr)
        return EXIT_SIGTERM


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
