"""Solver benchmark, configurations side by side (same as ``kitempfc bench``).

Usage::

    PYTHONPATH=src python benchmarks/bench_solvers.py [--quick] [--out DIR] [--reps N]
"""

from __future__ import annotations

import argparse
import sys

from kitempfc.experiments import bench


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments of :func:`kitempfc.experiments.bench.add_arguments` and run the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    bench.add_arguments(parser)
    return bench.run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
