"""Local optima of the MPFC OCP at a cold start: single guesses versus the multi-start default.

Run: ``python examples/local_optima.py [--states 60] [--seed 0]``. Prints, for each cold-start
configuration, how many of the random states it solved, how often the virtual point stalled
(u_tau ~ 0 over the whole horizon), how often it reached the least cost found by any of them,
how often it found a higher one than the default multi-start, and the median time of the cold
step. The last row is the multi-start with ``solver=SQPOptions(cold_solver="ipopt")`` (the cold
guesses finished by IPOPT instead of the exact-Hessian SQP, see ``docs/performance.md``).
"""

from __future__ import annotations

import argparse

import numpy as np

import kitempfc as k

MULTI = ("nominal-rate", "zero-rate", "reference")
CONFIGS: tuple[tuple[str, k.MPFCConfig, k.SQPOptions], ...] = (
    ("nominal-rate", k.MPFCConfig(cold_start=("nominal-rate",)), k.SQPOptions()),
    ("zero-rate", k.MPFCConfig(cold_start=("zero-rate",)), k.SQPOptions()),
    ("reference", k.MPFCConfig(cold_start=("reference",)), k.SQPOptions()),
    ("+".join(MULTI) + " (default)", k.MPFCConfig(cold_start=MULTI), k.SQPOptions()),
    ("+".join(MULTI) + ", cold_solver=ipopt", k.MPFCConfig(cold_start=MULTI), k.SQPOptions(cold_solver="ipopt")),
)
DEFAULT = 3  # index of the default configuration in CONFIGS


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
    costs = []
    rows = []
    for label, config, solver in CONFIGS:
        ctrl = k.MPFController(path, config=config, solver=solver)
        c, stalled, failed, times = [], 0, 0, []
        for q in states:
            ctrl.reset()
            r = ctrl.step(q)
            failed += not r.success
            stalled += bool(r.success and r.plan.u_pred[:, 0].max() < 1e-3)
            c.append(r.plan.cost if r.success else np.inf)
            times.append(r.solve_time)
        costs.append(np.array(c))
        rows.append((label, failed, stalled, float(np.median(times))))
    best = np.min(np.vstack(costs), axis=0)
    ref = costs[DEFAULT]
    head = f"{'failed':>6s} {'stalled':>7s} {'least cost':>10s} {'above default':>13s} {'median ms':>9s}"
    print(f"{'cold_start':62s} {head}")
    for (label, failed, stalled, t_med), cost in zip(rows, costs, strict=True):
        hits = int(np.sum(cost <= best + 1e-6))
        worse = int(np.sum(cost > ref + 1e-6 * (1 + np.abs(ref))))
        print(f"{label:62s} {failed:6d} {stalled:7d} {hits:7d}/{len(states)} {worse:13d} {1e3 * t_med:9.1f}")


if __name__ == "__main__":
    main()
