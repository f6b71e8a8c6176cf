"""Anatomy of the converged SQP in closed loop: active-set reuse between QPs and tail guesses.

Run: ``PYTHONPATH=src python benchmarks/sqp_anatomy.py [--duration 30]``. Flies the ``nominal``
scenario with the default SQP and prints

* how often a QP has the same active set (signs of its multipliers) as the QP before it, and
  the most frequent numbers of active rows / active bounds (the basis of the "cheaper QP" lever
  in ``docs/performance.md``);
* the mean / median iterations per warm solve for three guesses of the new last input of the
  shifted warm start: the default (last input repeated), a feed-forward guess (u_tau at the
  nominal rate, u_gamma = gamma_ref'(tau) u_tau) and a linear extrapolation of the last two.
"""

from __future__ import annotations

import argparse
import itertools
import math
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from kitempfc.control.mpfc import MPFController
from kitempfc.control.warmstart import InitialGuess, Plan, WarmStart
from kitempfc.sim import scenarios
from kitempfc.sim.simulate import simulate
from kitempfc.solvers import SQPOptions
from kitempfc.system import model


def _active_sets(duration: float) -> None:
    sc = scenarios.get_scenario("nominal")
    ctrl = MPFController(sc.phases[0].path, sc.kite, sc.config, solver=SQPOptions(c_loop=False))
    ws = ctrl.backend.workspace  # type: ignore[attr-defined]
    la, lx = ws.qp_lam_a, ws.qp_lam_x
    patterns: list[tuple[tuple[int, ...], tuple[int, ...]]] = []
    solve = ws.qp.eval

    def spy() -> None:
        solve()
        patterns.append((tuple(np.sign(la).astype(int)), tuple(np.sign(lx).astype(int))))

    ws.qp.eval = spy
    simulate(ctrl, np.asarray(sc.q0), sc.phases, wind=sc.wind, duration=duration)
    same = sum(a == b for a, b in itertools.pairwise(patterns))
    print(f"QPs: {len(patterns)}; same active set as the QP before: {same} ({same / (len(patterns) - 1):.1%})")
    counts = Counter((sum(map(abs, a)), sum(map(abs, b))) for a, b in patterns)
    print("| active rows | active bounds | QPs |\n|---|---|---|")
    for (rows, bounds), n in counts.most_common(6):
        print(f"| {rows} | {bounds} | {n} |")


def _tail_variant(name: str, sc: scenarios.Scenario) -> Callable[..., Any]:
    base = WarmStart.shifted
    path, kite = sc.phases[0].path, sc.kite

    def shifted(self: WarmStart, plan: Plan, x0: Any, p: Any) -> InitialGuess:
        guess = base(self, plan, x0, p)
        if name == "repeat last input (default)":
            return guess
        w = guess.w
        cfg = self.ocp.config
        N = cfg.horizon
        xi, ui = self.ocp.x_index, self.ocp.u_index
        if name == "feed-forward":
            x = w[xi[N - 1]]
            m = path.sample(np.array([x[3]])).m[0]
            s = model.speed(tuple(x[:3]), (10.0, 0.0), kite.glide_ratio, kite.tether_length, 0.0)
            u_tau = s / max(math.hypot(m[0], m[1] * math.cos(x[0])), 1e-9)
            gmax = cfg.u_gamma_max
            w[ui[N - 1]] = [u_tau, min(max(m[2] * u_tau, -gmax), gmax)]
        else:  # linear extrapolation
            w[ui[N - 1]] = 2 * w[ui[N - 2]] - w[ui[N - 3]]
        fd = self._fd
        fd.inputs[0][:] = w[xi[N - 1]]
        fd.inputs[1][:] = w[ui[N - 1]]
        fd.inputs[2][:] = p
        fd.eval()
        w[xi[N]] = fd.outputs[0]
        return guess

    return shifted


def _tails(duration: float) -> None:
    sc = scenarios.get_scenario("nominal")
    print("\n| new last input of the warm start | iterations mean | median | RMS error [rad] |\n|---|---|---|---|")
    original = WarmStart.shifted
    try:
        for name in ("repeat last input (default)", "feed-forward", "linear extrapolation"):
            WarmStart.shifted = _tail_variant(name, sc)  # type: ignore[method-assign]
            res = sc.run(duration=duration)
            it = np.asarray(res.iterations[1:])
            rms = float(np.sqrt(np.mean(np.sum(res.e**2, axis=1))))
            print(f"| {name} | {it.mean():.2f} | {np.median(it):.0f} | {rms:.6f} |")
    finally:
        WarmStart.shifted = original  # type: ignore[method-assign]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=30.0, help="simulated time [s]")
    args = parser.parse_args()
    _active_sets(args.duration)
    _tails(args.duration)


if __name__ == "__main__":
    main()
