"""``kitempfc campaign SPEC.toml [--out DIR] [--workers N] [--scheduler ADDRESS] [--resume] [--no-progress]``."""

from __future__ import annotations

import argparse

from .._cli_args import int_arg

__all__ = ["add_arguments", "run"]


#: What an interrupted campaign leaves behind (SIGINT, SIGTERM).
INTERRUPT_NOTE = "the completed runs are stored in the output directory; run again with --resume for the others"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the campaign command's options to ``parser``."""
    # a campaign stores every finished run as it goes: say so when it is interrupted
    parser.set_defaults(interrupt_note=INTERRUPT_NOTE)
    parser.add_argument("spec", metavar="SPEC.toml", help="campaign specification (docs/campaigns.md)")
    parser.add_argument("--out", default=None, metavar="DIR", help="results directory (default: the spec's output)")
    parser.add_argument(
        "--workers", type=int_arg(1, 1024), default=1, metavar="N", help="local worker processes (default 1)"
    )
    parser.add_argument(
        "--scheduler", default=None, metavar="ADDRESS", help="run on the Dask cluster at ADDRESS (tcp://HOST:PORT)"
    )
    parser.add_argument("--resume", action="store_true", help="run the runs missing from DIR (same spec)")
    parser.add_argument("--no-progress", action="store_true", help="do not show the progress bar")


def run(args: argparse.Namespace) -> int:
    """Run the campaign of ``args``; prints one summary line; returns the exit status."""
    from .._termination import check as check_termination
    from .runner import run_campaign
    from .spec import load_spec

    spec = load_spec(args.spec)
    out = args.out if args.out is not None else spec.output
    res = run_campaign(
        spec,
        out,
        workers=args.workers,
        scheduler=args.scheduler,
        resume=args.resume,
        progress=not args.no_progress,
        on_outcome=lambda _outcome: check_termination(),  # SIGTERM ends the campaign after the current run
    )
    print(
        f"campaign {spec.name} ({res.spec_hash[:12]}): {res.planned} runs planned, {res.already_done} already done, "
        f"{res.executed} run now ({res.failed} failed, {res.crashed} crashed) in {res.wall_time:.1f} s; "
        f"results in {out}/"
    )
    return 0
