"""The virtual-point bound ``MPFCConfig.tau_speed_bound`` against the aliased optimum.

The paper's lemniscate (h = pi/6, a = 0.2) flown 30 s in the ground frame, wind 10 m/s along the
x axis and 60° off it, from 0.25 rad above the crossing, without the bound and with
``c = 4`` (``u_tau max|m|_S <= 4 s``). Columns: largest and mean ``u_tau`` [1/s], path laps
flown, RMS of the position error over ``t >= 10`` s [rad], the mean solve time [ms] and failed
solves. Then, without the bound, the cost of the warm-started (aliased) solve at t = 10 s
against a cold multi-start from the same state and virtual point.

Run: ``python examples/tau_bound.py``
"""

from __future__ import annotations

import math

import numpy as np

import kitempfc as k


def main() -> None:
    path = k.lemniscate(h=math.pi / 6, a=0.2)
    print("wind [deg] | c    | max u_tau | mean u_tau | laps  | RMS e t>=10 s | solve mean [ms] | failures")
    for deg in (0.0, 60.0):
        wind = (10.0 * math.cos(math.radians(deg)), 10.0 * math.sin(math.radians(deg)))
        for c in (None, 4.0):
            ctrl = k.MPFController(path, config=k.MPFCConfig(tau_speed_bound=c))
            run = k.simulate(ctrl, [0.8, 0.0, 1.5], [k.Phase("fly", path, 30.0)], wind=lambda t, w=wind: w)
            e = np.hypot(run.e[:, 0], run.e[:, 1])[run.t >= 10.0]
            laps = (run.tau[-1] - run.tau[0]) / path.period
            print(
                f"{deg:10.0f} | {'off' if c is None else f'{c:g}':4s} | {run.u[:, 0].max():9.4g} | "
                f"{run.u[:, 0].mean():10.4g} | {laps:5.4g} | {np.sqrt(np.mean(e**2)):13.3e} | "
                f"{1e3 * run.solve_time.mean():15.3f} | {int(np.sum(~run.success)):8d}"
            )


def warm_against_cold() -> None:
    """Cost of the aliased warm-started solve against a cold multi-start from the same state and tau."""
    path = k.lemniscate(h=math.pi / 6, a=0.2)
    wind = (10.0 * math.cos(math.radians(60.0)), 10.0 * math.sin(math.radians(60.0)))
    warm = k.MPFController(path)
    steps: list[tuple[np.ndarray, k.StepResult]] = []
    k.simulate(
        warm,
        [0.8, 0.0, 1.5],
        [k.Phase("fly", path, 10.0)],
        wind=lambda t: wind,
        on_step=lambda rec: steps.append((rec.estimate.q.copy(), rec.result)),
    )
    q, last = steps[-1]
    cold = k.MPFController(path)
    cold.reset(tau=last.tau)
    again = cold.step(q, wind=wind)
    print(
        f"60 deg, t = 10 s: warm-started cost {last.plan.cost:.4g} (u_tau {last.u[0]:.4g} 1/s), cold multi-start "
        f"from the same state and tau {again.plan.cost:.4g} (u_tau {again.u[0]:.4g} 1/s): "
        f"ratio {last.plan.cost / again.plan.cost:.3g}"
    )


if __name__ == "__main__":
    main()
    warm_against_cold()
