"""Worked example of docs/metrics.md: the convergence rule and the progress flags on three closed loops.

Run: ``python examples/metrics_cases.py`` (about half a minute once the solver is compiled).

* ``nominal``: the paper's nominal scenario (30 s);
* ``wind 60 deg``: the same controller and start, the wind blowing 60 degrees off the
  path's axis (60 s);
* ``calm``: no wind, the kite starts on the path with its heading 1 rad off (30 s).

For each run it prints the error-only convergence time (no dwell, no flags: the rule
the metrics used before the dwell and the flags), the reported one, the RMS error after
convergence both ways, the virtual point's median rate ``u_tau`` and path speed over the
flag window, the kite's median speed, the progress ratio and the flags.
"""

from __future__ import annotations

import math

import numpy as np

import kitempfc as k
from kitempfc.analysis.metrics import FLAG_WINDOW_START, compute_metrics, position_error, time_to_converge


def error_only(result: k.SimulationResult) -> tuple[float, float]:
    """Convergence time and RMS after it from the position error alone (no dwell, no flags)."""
    pos = position_error(result)
    tc = time_to_converge(result.t, pos, dwell=0.0)
    rms = float(np.sqrt(np.mean(pos[result.t >= tc - 1e-9] ** 2))) if math.isfinite(tc) else math.nan
    return tc, rms


def main() -> None:
    sc = k.get_scenario("nominal")
    path = sc.phases[0].path
    runs = {"nominal": sc.run()}
    ctrl = k.MPFController(path, sc.kite, sc.config)
    runs["wind 60 deg"] = k.simulate(
        ctrl, sc.q0, sc.phases, wind=k.ConstantWind(speed=10.0, direction=math.radians(60.0)), duration=60.0
    )
    q0 = path.reference(1.0) + np.array([0.004, 0.003, 1.0])
    runs["calm"] = k.simulate(ctrl, q0, sc.phases, wind=k.ConstantWind(speed=0.0), duration=30.0)

    print(
        "| run | error-only converge [s] | error-only RMS [rad] | converge [s] | RMS after conv. [rad] "
        "| u_tau median [1/s] | virtual point path speed [rad/s] | kite speed [rad/s] "
        "| virtual point / kite travel | stalled | aliasing |"
    )
    print("|" + "---|" * 11)
    for name, res in runs.items():
        tc0, rms0 = error_only(res)
        m = compute_metrics(res)
        window = res.t >= res.t[0] + FLAG_WINDOW_START * (res.t[-1] - res.t[0]) - 1e-9
        span = float(res.t[window][-1] - res.t[window][0])
        print(
            f"| {name} | {tc0:.1f} | {rms0:.2e} | {m.converge_time:.1f} | {m.rms_after_convergence:.2e} "
            f"| {np.median(res.u[window, 0]):.4g} | {m.path_progress / span:.4g} | {np.median(res.s[window]):.3g} "
            f"| {m.progress_ratio:.4g} | {m.stalled} | {m.aliasing} |"
        )


if __name__ == "__main__":
    main()
