"""Follow your own path: a tilted figure-eight defined from two expressions, in a gusty wind.

Run: ``python examples/custom_path.py`` (writes custom_path.png).
"""

from __future__ import annotations

import casadi as ca

import kitempfc as k
from kitempfc.analysis import plotting
from kitempfc.analysis.metrics import compute_metrics

family = k.PathFamily(
    theta=lambda tau, p: p["h"] + p["a"] * ca.sin(2 * tau) + p["tilt"] * ca.cos(tau),
    phi=lambda tau, p: 3.5 * p["a"] * ca.cos(tau),
    parameter_names=("h", "a", "tilt"),
    name="tilted-eight",
)
path = k.Path(family, {"h": 0.55, "a": 0.18, "tilt": 0.08})  # checks Assumptions 2-4 here
kite = k.KiteParameters(glide_ratio=6.0, tether_length=150.0)
controller = k.MPFController(path, kite)
result = k.simulate(
    controller,
    (0.7, 0.1, 0.0),
    [k.Phase("fly", path, 40.0)],
    wind=k.GustyWind(speed=10.0, intensity=0.1, seed=1),
    name="tilted-eight",
)
m = compute_metrics(result)
print(
    f"converged after {m.converge_time:.1f} s; RMS error after that {m.rms_after_convergence:.2e} rad; "
    f"solve time median {m.solve_median * 1e3:.1f} ms; failures {m.failures}"
)
plotting.save(plotting.plot_flight(result), "custom_path.png")
