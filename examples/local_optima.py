"""Local optima of the MPFC OCP at a cold start: single guesses versus the multi-start default.

Run: ``python examples/local_optima.py [--states 60] [--seed 0]``. Prints, for each cold-start
configuration, how many of the random states it solved, how often the virtual point stalled
(u_tau ~ 0 over the whole horizon) and how often it reached the least cost found by any of them.
"""

from __future__ import annotations

import argparse

import numpy as np

import kitempfc as k

CONFIGS = (("nominal-rate",), ("zero-rate",), ("reference",), ("nominal-rate", "zero-rate", "reference"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--states", type=int, default=60, help="number of random initial states")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random states")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    states = [
        np.array([rng.uniform(0.3, 0.8), rng.uniform(-0.7, 0.7), rng.uniform(-3.0, 3.0)]) for _ in range(args.states)
    ]
    path = k.lemniscate()
    costs = {}
    rows = []
    for cs in CONFIGS:
        ctrl = k.MPFController(path, config=k.MPFCConfig(cold_start=cs))
        c, stalled, failed = [], 0, 0
        for q in states:
            ctrl.reset()
            r = ctrl.step(q)
            failed += not r.success
            stalled += bool(r.success and r.u_pred[:, 0].max() < 1e-3)
            c.append(r.cost if r.success else np.inf)
        costs[cs] = np.array(c)
        rows.append((cs, failed, stalled))
    best = np.min(np.vstack(list(costs.values())), axis=0)
    print(f"{'cold_start':45s} {'failed':>6s} {'stalled':>7s} {'least cost':>10s}")
    for cs, failed, stalled in rows:
        hits = int(np.sum(costs[cs] <= best + 1e-6))
        print(f"{'+'.join(cs):45s} {failed:6d} {stalled:7d} {hits:7d}/{len(states)}")


if __name__ == "__main__":
    main()
