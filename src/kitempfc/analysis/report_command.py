"""``kitempfc report RUN_OR_CAMPAIGN_DIR``: the interactive HTML page (:mod:`kitempfc.analysis.interactive`).

Kept apart from the page's code so that building the command line does not import plotly,
pyarrow or SciPy.
"""

from __future__ import annotations

import argparse

from .._cli_args import int_arg

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``kitempfc report`` to ``parser``."""
    parser.add_argument("directory", metavar="RUN_OR_CAMPAIGN_DIR", help="output of 'kitempfc run', or a campaign")
    parser.add_argument("--out", default=None, metavar="FILE", help="the HTML file (default: DIR/report.html)")
    parser.add_argument("--overwrite", action="store_true", help="replace FILE if it exists")
    parser.add_argument(
        "--frames", type=int_arg(2, 2000), default=200, metavar="N", help="animation frames per flight (200)"
    )
    parser.add_argument("--max-series", type=int_arg(1, 1000), default=4, metavar="N", help="flights shown (4)")
    parser.add_argument("--seed", type=int_arg(0, 2**32 - 1), default=0, help="bootstrap seed (default 0)")


def run(args: argparse.Namespace) -> int:
    """Run ``kitempfc report`` with parsed ``args``; returns the exit status."""
    from ..errors import KiteMPFCError

    try:
        from .campaign_stats import StatsConfig
        from .interactive import write_report
        from .interactive_figures import ReportConfig
    except ImportError as exc:
        raise KiteMPFCError(
            f"kitempfc report needs pyarrow and plotly, the campaign extras: pip install 'kitempfc[campaign]' ({exc})"
        ) from exc

    cfg = ReportConfig(frames=args.frames, max_series=args.max_series)
    path = write_report(
        args.directory, args.out, overwrite=args.overwrite, config=cfg, stats=StatsConfig(seed=args.seed)
    )
    print(f"report written to {path} ({path.stat().st_size / 1e6:.1f} MB, self-contained; open it in a browser)")
    return 0
