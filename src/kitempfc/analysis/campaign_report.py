"""``kitempfc campaign-report DIR``: tables and figures of a campaign's statistics.

(pyarrow, SciPy and matplotlib are imported when the command runs, not when the command
line is built.)

Writes to ``--out`` (default ``DIR/report``), under the output-directory policy of
:class:`~kitempfc.analysis.report.ResultsDir`:

* ``campaign_summary.csv`` / ``.md``: per controller and condition, the median (rates:
  the mean) of every metric with its bootstrap interval (:func:`~.campaign_stats.summarise`);
* ``campaign_comparisons.csv`` / ``.md``: the paired comparisons
  (:func:`~.campaign_stats.compare_all`);
* ``campaign_distributions.png``: per metric, the distribution of the values per
  controller (box plots, all conditions);
* ``campaign_differences.png``: per metric, the paired differences of every compared pair.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path as FsPath
from typing import TYPE_CHECKING

import numpy as np

from .._cli_args import OVERWRITE_HELP, int_arg

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .campaign_data import CampaignData
    from .campaign_stats import PairedComparison

__all__ = ["OUTPUT_FILES", "add_arguments", "paired_differences", "plot_differences", "plot_distributions", "run"]

#: Files written by ``kitempfc campaign-report``.
OUTPUT_FILES: tuple[str, ...] = (
    "campaign_summary.csv",
    "campaign_summary.md",
    "campaign_comparisons.csv",
    "campaign_comparisons.md",
    "campaign_distributions.png",
    "campaign_differences.png",
)


def paired_differences(data: CampaignData, a: str, b: str, metric: str) -> np.ndarray:
    """The defined differences ``a - b`` of ``metric`` over the paired runs of all conditions (as in ``compare``)."""
    from .campaign_stats import paired_samples

    return paired_samples(data, a, b, metric).differences()


def _grid(n: int) -> tuple[int, int]:
    cols = min(3, max(1, n))
    return math.ceil(n / cols), cols


def plot_distributions(data: CampaignData, metrics: Sequence[str] | None = None) -> Figure:
    """Box plots of every metric per controller (all conditions; NaN values left out, their count in the label)."""
    import matplotlib.pyplot as plt

    from .campaign_stats import metric_label

    chosen = list(metrics) if metrics is not None else list(data.metrics)
    rows, cols = _grid(len(chosen))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    ctrls = data.controllers
    labels = data.strings("controller")
    for ax, metric in zip(axes.flat, chosen, strict=False):
        x = data.floats(metric)
        groups = [x[np.array([c == ctrl for c in labels])] for ctrl in ctrls]
        finite = [g[np.isfinite(g)] for g in groups]
        ax.boxplot([f if f.size else [np.nan] for f in finite], showmeans=False)
        ax.set_xticks(range(1, len(ctrls) + 1))
        ax.set_xticklabels([f"{c}\n({g.size - f.size} NaN)" for c, g, f in zip(ctrls, groups, finite, strict=True)])
        ax.set_title(metric_label(metric), fontsize=9)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(chosen) :]:
        ax.set_visible(False)
    fig.suptitle(f"campaign {data.name}: distributions per controller ({data.runs} runs)")
    fig.tight_layout()
    return fig


def plot_differences(
    data: CampaignData, comparisons: Sequence[PairedComparison], metrics: Sequence[str] | None = None
) -> Figure:
    """Box plots of the paired differences A − B per metric and compared pair (pooled conditions)."""
    import matplotlib.pyplot as plt

    from .campaign_stats import metric_label

    chosen = list(metrics) if metrics is not None else list(data.metrics)
    pairs = list(dict.fromkeys((c.a, c.b) for c in comparisons if c.condition is None))
    rows, cols = _grid(len(chosen))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, metric in zip(axes.flat, chosen, strict=False):
        diffs = [paired_differences(data, a, b, metric) for a, b in pairs]
        ax.boxplot([d if d.size else [np.nan] for d in diffs])
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xticks(range(1, len(pairs) + 1))
        ax.set_xticklabels([f"{a} − {b}\n(n={d.size})" for (a, b), d in zip(pairs, diffs, strict=True)], fontsize=8)
        ax.set_title(metric_label(metric), fontsize=9)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(chosen) :]:
        ax.set_visible(False)
    fig.suptitle(f"campaign {data.name}: paired differences (same condition, seed and parameters)")
    fig.tight_layout()
    return fig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``kitempfc campaign-report`` to ``parser``."""
    parser.add_argument("directory", metavar="DIR", help="campaign directory (with campaign.json and runs/*.parquet)")
    parser.add_argument("--out", default=None, metavar="OUTDIR", help="output directory (default: DIR/report)")
    parser.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    parser.add_argument("--baseline", default=None, metavar="CONTROLLER", help="compare every controller with this one")
    parser.add_argument(
        "--resamples", type=int_arg(100, 1_000_000), default=2000, metavar="N", help="bootstrap resamples (2000)"
    )
    parser.add_argument("--seed", type=int_arg(0, 2**32 - 1), default=0, help="bootstrap seed (default 0)")
    parser.add_argument("--bca", action="store_true", help="BCa intervals instead of percentile intervals")
    parser.add_argument("--no-plots", action="store_true", help="do not write the figures")


def run(args: argparse.Namespace) -> int:
    """Run ``kitempfc campaign-report`` with parsed ``args``; returns the exit status."""
    from ..errors import KiteMPFCError
    from . import plotting
    from .report import ResultsDir

    try:
        from .campaign_data import load_campaign
    except ImportError as exc:
        raise KiteMPFCError(
            f"kitempfc campaign-report needs pyarrow, a campaign extra: pip install 'kitempfc[campaign]' ({exc})"
        ) from exc
    from .campaign_stats import (
        FAILED,
        BootstrapMethod,
        StatsConfig,
        compare_all,
        comparisons_csv,
        comparisons_markdown,
        pairing_key_columns,
        summaries_csv,
        summaries_markdown,
        summarise,
    )

    out = args.out if args.out is not None else str(FsPath(args.directory) / "report")
    target = ResultsDir(out, overwrite=bool(args.overwrite), command="campaign-report")
    data = load_campaign(args.directory)
    cfg = StatsConfig(
        resamples=args.resamples,
        seed=args.seed,
        method=BootstrapMethod.BCA if args.bca else BootstrapMethod.PERCENTILE,
    )
    cells = summarise(data, cfg)
    comparisons = compare_all(data, cfg, baseline=args.baseline) if len(data.controllers) > 1 else ()
    head = (
        f"# Campaign {data.name}\n\n{data.runs} of {data.planned_runs} planned runs, spec {data.spec_hash}, "
        f"kitempfc {data.version}; pairing key: {', '.join(pairing_key_columns(data))}; "
        f"bootstrap: {cfg.resamples} resamples, {cfg.method.value}, seed {cfg.seed}.\n\n"
    )
    summary_md = head + "## Estimates\n\n" + summaries_markdown(cells, cfg)
    comparisons_md = head + "## Paired comparisons\n\n" + comparisons_markdown(comparisons, cfg)
    with target.staging() as tmp:
        (tmp / "campaign_summary.csv").write_text(summaries_csv(cells))
        (tmp / "campaign_summary.md").write_text(summary_md)
        (tmp / "campaign_comparisons.csv").write_text(comparisons_csv(comparisons))
        (tmp / "campaign_comparisons.md").write_text(comparisons_md)
        if not args.no_plots and data.metrics:
            plotting.save(plot_distributions(data), tmp / "campaign_distributions.png")
            if comparisons:
                plotting.save(plot_differences(data, comparisons), tmp / "campaign_differences.png")
    print(summary_md, end="")
    if comparisons:
        print(comparisons_markdown([c for c in comparisons if c.condition is None and c.metric != FAILED], cfg), end="")
    print(f"tables and figures written to {FsPath(out)}/")
    return 0
