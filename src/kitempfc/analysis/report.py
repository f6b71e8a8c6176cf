"""Reproduction of the paper's §5: run all scenarios, write figures and summary tables."""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from pathlib import Path as FsPath

from ..errors import ConfigurationError
from ..sim.scenarios import get_scenario, scenario_names
from ..sim.simulate import SimulationResult
from .metrics import RunMetrics, compute_metrics

__all__ = ["SUMMARY_COLUMNS", "reproduce", "write_summary"]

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
    out: FsPath,
    *,
    names: Sequence[str] | None = None,
    progress_factory: Callable[[str, int], Callable[[int, int], None]] | None = None,
) -> dict[str, SimulationResult]:
    """Run the scenarios, write figures 2-4, the summary and each run's CSV to ``out``."""
    from . import plotting  # matplotlib only when figures are drawn

    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, SimulationResult] = {}
    for name in names or scenario_names():
        sc = get_scenario(name)
        steps = round(sc.duration / sc.config.dt)
        cb = progress_factory(name, steps) if progress_factory else None
        res = sc.run(progress=cb)
        res.write_csv(out / f"{name}.csv")
        results[name] = res
    metrics = [compute_metrics(r) for r in results.values()]
    write_summary(metrics, out)
    flight = results.get("pumping-cycle") or next(iter(results.values()))
    plotting.save(plotting.plot_flight(flight), out / "fig2_flight.png")
    plotting.save(plotting.plot_states(flight), out / "fig3_states.png")
    plotting.save(plotting.plot_errors(results), out / "fig4_errors.png")
    return results
