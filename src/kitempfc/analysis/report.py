"""Reproduction of the paper's §5: run all scenarios, write figures and summary tables.

Also the output-directory policy shared by the commands that write results
(``kitempfc run``, ``reproduce``, ``bench`` and ``study``), :class:`ResultsDir`:

* ``--out DIR`` may be a new directory, an existing one without kitempfc results,
  or one holding the results of an earlier command, which are replaced only with
  ``overwrite`` (``--overwrite``); anything else (a file, a path under a file, a
  directory that cannot be written) is refused before any work.
* Results are written into a hidden staging directory and moved into ``DIR`` only
  when the command has finished, the old results (and only they) removed first:
  ``DIR`` never holds a mix of two runs, and an interrupted command leaves it as it
  was. A staging directory left by a killed process is named ``.kitempfc-partial-*``
  and is never read.
* The last file written is the manifest :data:`MANIFEST`, listing the results.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import json
import math
import os
import secrets
import shutil
import signal
import stat
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path as FsPath
from types import FrameType

from ..errors import ConfigurationError
from ..sim.scenarios import get_scenario, scenario_names
from ..sim.simulate import SimulationResult
from .metrics import RunMetrics, compute_metrics

__all__ = ["MANIFEST", "SUMMARY_COLUMNS", "ResultsDir", "reproduce", "write_summary"]

#: Columns of summary.csv / summary.md: (field, header, format).
SUMMARY_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("name", "scenario", "{}"),
    ("duration", "sim time [s]", "{:.0f}"),
    ("solve_mean", "solve mean [ms]", "ms"),
    ("solve_median", "solve median [ms]", "ms"),
    ("solve_p99", "solve p99 [ms]", "ms"),
    ("solve_max", "solve max [ms]", "ms"),
    ("iterations_mean", "iter mean", "{:.1f}"),
    ("iterations_max", "iter max", "{}"),
    ("failures", "solver failures", "{}"),
    ("converge_time", "converge [s]", "{:.1f}"),
    ("rms_after_convergence", "RMS pos err after conv. [rad]", "{:.2e}"),
    ("max_after_convergence", "max pos err after conv. [rad]", "{:.2e}"),
    ("distance_final", "final distance [rad]", "{:.2e}"),
    ("recovery_times", "recovery after switches [s]", "{}"),
    ("progress_ratio", "virtual point / kite travel", "ratio"),
    ("stalled", "stalled", "flag"),
    ("aliasing", "aliasing", "flag"),
    ("sim_seconds_per_wall_second", "sim s / wall s", "{:.0f}"),
)


def _fmt(value: object, fmt: str) -> str:
    if fmt == "ms":
        return f"{float(value) * 1e3:.2f}"  # type: ignore[arg-type]
    if fmt == "flag":
        return "**yes**" if value else "no"
    if fmt == "ratio":
        return "-" if isinstance(value, float) and math.isnan(value) else f"{value:.3g}"
    if isinstance(value, float) and math.isnan(value):
        return "never"
    return fmt.format(value)


def _recovery(times: Sequence[float]) -> str:
    return " ".join("never" if math.isnan(x) else f"{x:.2f}" for x in times)


def _rule(metrics: Sequence[RunMetrics]) -> str:
    tols = ", ".join(f"{x:g}" for x in sorted({m.tol for m in metrics}))
    dwells = ", ".join(f"{x:g}" for x in sorted({m.dwell for m in metrics}))
    return (
        f"converge: the position error stays below {tols} rad from then to the end of the phase, "
        f"for at least {dwells} s; runs flagged stalled or aliasing count as not converged "
        "(definitions: docs/metrics.md)."
    )


def write_summary(metrics: Sequence[RunMetrics], out: FsPath) -> None:
    """Write ``summary.csv`` (raw numbers, SI units, flags 0/1) and ``summary.md`` (formatted) to ``out``."""
    if not metrics:
        raise ConfigurationError("write_summary needs at least one RunMetrics, got none")
    out.mkdir(parents=True, exist_ok=True)
    rows = [m.as_row() for m in metrics]
    with open(out / "summary.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = [
        "| " + " | ".join(h for _, h, _ in SUMMARY_COLUMNS) + " |",
        "|" + "|".join("---" for _ in SUMMARY_COLUMNS) + "|",
    ]
    for m in metrics:
        vals = []
        for key, _, fmt in SUMMARY_COLUMNS:
            if key == "recovery_times":
                vals.append(_recovery(m.recovery_times) or "-")
            else:
                vals.append(_fmt(getattr(m, key), fmt))
        lines.append("| " + " | ".join(vals) + " |")
    lines += ["", _rule(metrics)]
    (out / "summary.md").write_text("\n".join(lines) + "\n")


def reproduce(
    out: str | os.PathLike[str],
    *,
    names: Sequence[str] | None = None,
    progress_factory: Callable[[str, int], Callable[[int, int], None]] | None = None,
    overwrite: bool = False,
) -> dict[str, SimulationResult]:
    """Run the scenarios, write figures 2-4, the summary and each run's CSV to ``out``.

    ``out`` follows the policy of :class:`ResultsDir`: it is checked before the
    first run (earlier results in it are replaced only with ``overwrite=True``) and
    the results appear in it only once all of them are written.
    """
    from . import plotting  # matplotlib only when figures are drawn

    chosen = list(names or scenario_names())
    scenarios = [get_scenario(name) for name in chosen]  # unknown names fail before any run
    target = ResultsDir(out, overwrite=overwrite)
    results: dict[str, SimulationResult] = {}
    for sc in scenarios:
        steps = round(sc.duration / sc.config.dt)
        cb = progress_factory(sc.name, steps) if progress_factory else None
        results[sc.name] = sc.run(progress=cb)
    with target.staging() as tmp:
        for name, res in results.items():
            res.write_csv(tmp / f"{name}.csv")
        metrics = [compute_metrics(r) for r in results.values()]
        write_summary(metrics, tmp)
        flight = results.get("pumping-cycle") or next(iter(results.values()))
        plotting.save(plotting.plot_flight(flight), tmp / "fig2_flight.png")
        plotting.save(plotting.plot_states(flight), tmp / "fig3_states.png")
        plotting.save(plotting.plot_errors(results), tmp / "fig4_errors.png")
    return results


# ----------------------------------------------------------------- output directories
#: Manifest of a results directory: JSON ``{"command": ..., "files": [...]}``, written last.
MANIFEST = ".kitempfc-results"
_PARTIAL = ".kitempfc-partial-"
_OLD = ".kitempfc-old-"
_FIXED_RESULT_NAMES = frozenset(
    {
        "summary.csv",
        "summary.md",
        "fig2_flight.png",
        "fig3_states.png",
        "fig4_errors.png",
        "bench.json",
        "bench.md",
        "study_runs.csv",
        "study_summary.csv",
        "study.md",
        "study_distributions.png",
        "field_existence.png",
        "proposition6.png",
        "identification.json",
        "prediction_error.csv",
        "prediction_error.png",
        "path_fit.csv",
    }
)


def _known_result_names() -> frozenset[str]:
    """Names of the files the commands write (also recognises directories written before the manifest)."""
    per_scenario = {f"{n}{suffix}" for n in scenario_names() for suffix in (".csv", "_flight.png", "_states.png")}
    return _FIXED_RESULT_NAMES | per_scenario


def _refuse(option: str, text: str, rule: str) -> ConfigurationError:
    return ConfigurationError(
        f"{option} {text!r} {rule}; allowed: a new directory, an existing one without kitempfc results, "
        "or one with kitempfc results together with --overwrite"
    )


def _previous_results(directory: FsPath) -> list[str]:
    """Names in ``directory`` that are results of an earlier command (manifest, the files it lists, known names)."""
    names = set(os.listdir(directory))
    listed: set[str] = set()
    if MANIFEST in names:
        listed.add(MANIFEST)
        try:
            data = json.loads((directory / MANIFEST).read_text())
            files = data.get("files", []) if isinstance(data, dict) else []
            listed |= {f for f in files if isinstance(f, str) and os.path.basename(f) == f and f not in ("", ".", "..")}
        except (OSError, ValueError):
            pass  # an unreadable manifest still marks the directory as holding results
    known = _known_result_names()
    return sorted(n for n in names if n in listed or n in known)


class ResultsDir:
    """An output directory of a command, under the policy in this module's docstring.

    The constructor checks ``out`` (raising :class:`~kitempfc.errors.ConfigurationError`
    with the path, the rule and what is allowed) and changes nothing; call it before
    any work. :meth:`staging` gives the directory to write the results into.

    Parameters
    ----------
    out : str or os.PathLike
        The output directory.
    overwrite : bool
        Replace the results of an earlier command found in ``out``.
    option : str
        Name of the option in messages.
    command : str
        Recorded in the manifest.
    """

    def __init__(
        self, out: str | os.PathLike[str], *, overwrite: bool = False, option: str = "--out", command: str = ""
    ) -> None:
        self.text = os.fspath(out)
        self.option = option
        self.overwrite = overwrite
        self.command = command
        if not self.text:
            raise _refuse(option, self.text, "is empty")
        if "\0" in self.text:
            raise _refuse(option, self.text, "contains a NUL character")
        self.path = FsPath(os.path.abspath(self.text))
        self._check()

    def _check(self) -> list[str]:
        """Refuse an unusable ``out``; return the earlier results it holds (to be replaced)."""
        try:
            try:
                st: os.stat_result | None = os.stat(self.path)
            except (FileNotFoundError, NotADirectoryError):
                st = None  # missing, or under a file: found on the way up
            if st is not None and stat.S_ISDIR(st.st_mode):
                if not os.access(self.path, os.W_OK | os.X_OK):
                    raise _refuse(self.option, self.text, "is a directory you cannot write to")
                previous = _previous_results(self.path)
                if previous and not self.overwrite:
                    shown = ", ".join(previous[:4]) + (", ..." if len(previous) > 4 else "")
                    raise _refuse(
                        self.option, self.text, f"already holds kitempfc results ({shown}) and --overwrite is not given"
                    )
                return previous
            if st is not None or os.path.lexists(self.path):
                raise _refuse(self.option, self.text, "exists and is not a directory")
            ancestor = self.path.parent
            while not os.path.lexists(ancestor) and ancestor != ancestor.parent:
                ancestor = ancestor.parent
            if not os.path.isdir(ancestor):
                raise _refuse(self.option, self.text, f"cannot be created: {ancestor} is not a directory")
            if not os.access(ancestor, os.W_OK | os.X_OK):
                raise _refuse(self.option, self.text, f"cannot be created: {ancestor} is not writable")
            for part in self.path.relative_to(ancestor).parts:
                if len(os.fsencode(part)) > os.pathconf(ancestor, "PC_NAME_MAX"):
                    raise OSError(errno.ENAMETOOLONG, os.strerror(errno.ENAMETOOLONG), part)
            return []
        except ConfigurationError:
            raise
        except (OSError, ValueError) as exc:  # a name too long, an unencodable name, an unreadable directory
            raise _refuse(self.option, self.text, f"cannot be used: {exc}") from exc

    @contextlib.contextmanager
    def staging(self) -> Iterator[FsPath]:
        """A fresh hidden directory to write the results into, moved into place when the block completes.

        If the block raises (including ``KeyboardInterrupt``), the staging directory
        is removed and ``out`` is left as it was.
        """
        self._check()  # the directory may have changed since the constructor
        existing = self.path
        while not os.path.isdir(existing) and existing != existing.parent:
            existing = existing.parent
        if existing == self.path:
            parent, prefix = self.path, _PARTIAL
        else:
            parent, prefix = self.path.parent, f".{self.path.name}{_PARTIAL}"
        try:
            parent.mkdir(parents=True, exist_ok=True)
            tmp = parent / f"{prefix}{secrets.token_hex(4)}"
            tmp.mkdir()
            try:
                yield tmp
                with _signals_deferred():
                    self._commit(tmp)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
        except BaseException:
            # remove the parent directories made for the output, if still empty
            made = parent
            while made != existing and not os.path.isdir(self.path):
                try:
                    os.rmdir(made)
                except OSError:
                    break
                made = made.parent
            raise

    def _commit(self, tmp: FsPath) -> None:
        files = sorted(os.listdir(tmp))
        manifest = json.dumps({"command": self.command, "files": files}, indent=1) + "\n"
        (tmp / MANIFEST).write_text(manifest)
        if not os.path.lexists(self.path):
            try:
                os.rename(tmp, self.path)
                return
            except OSError:
                if not os.path.isdir(self.path):
                    raise
        previous = self._check()  # refuses results that appeared meanwhile unless overwrite
        old = self.path / f"{_OLD}{secrets.token_hex(4)}"
        if previous:
            old.mkdir()
            for name in previous:
                os.rename(self.path / name, old / name)
        for name in [*files, MANIFEST]:  # the manifest last
            os.replace(tmp / name, self.path / name)
        os.rmdir(tmp)
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM while the block runs (the main thread only), then deliver them."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[signal.Signals] = []

    def hold(signum: int, frame: FrameType | None) -> None:
        caught.append(signal.Signals(signum))

    saved = {sig: signal.signal(sig, hold) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        for sig in caught:
            signal.raise_signal(sig)
