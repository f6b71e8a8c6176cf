"""Dead time on the steering input, with and without the controller's compensation.

The nominal scenario (kinematic plant = prediction model, 30 s) flown through a
:class:`~kitempfc.sim.components.DelayActuator` that delays ``u_gamma`` by a whole
number of samples. *off*: the controller ignores the dead time; *on*: it is told it
(``MPFCConfig.dead_time``) and plans from the state predicted for the time its
command takes effect. The last two rows fly the 1.0 s dead time with a horizon
``N * dt`` of 2 s instead of 1 s.

Columns: RMS of the position error after convergence and time to converge
(:func:`kitempfc.compute_metrics`; ``nan`` when the run has not converged or the
virtual point stalled), RMS of the position error ``||(e_theta, e_phi)||`` and of the
geometric distance to the path over ``t >= 10`` s, failed solves, and how the run ended.

Run: ``python examples/dead_time.py``
"""

from __future__ import annotations

import math

import numpy as np

import kitempfc as k
from kitempfc.analysis.metrics import distance_series
from kitempfc.sim.components import DelayActuator

scenario = k.get_scenario("nominal")


def run(delay: float, compensate: bool, horizon: int = 10, dt: float = 0.1) -> str:
    """One table row: the scenario with a dead time of ``delay`` [s]."""
    config = scenario.config.replace(horizon=horizon, dt=dt, dead_time=delay if compensate else 0.0)
    controller = k.MPFController(scenario.phases[0].path, scenario.kite, config, solver=scenario.solver)
    label = f"{delay:8.1f} {'on' if compensate else 'off':>5s} {horizon:4d} {dt:5.2f}"
    try:
        res = k.simulate(
            controller,
            scenario.q0,
            scenario.phases,
            wind=scenario.wind,
            duration=scenario.duration,
            actuator=DelayActuator.of_duration(delay, dt),
        )
    except k.StateError as exc:  # the plant left the state space: the run stops
        return f"{label} {'-':>12s} {'-':>9s} {'-':>12s} {'-':>12s} {'-':>8s}  {str(exc).split(' (q =')[0]}"
    m = k.compute_metrics(res)
    late = res.t >= 10.0
    rms10 = math.sqrt(float(np.mean(np.sum(res.e[late, :2] ** 2, axis=1))))
    dist10 = math.sqrt(float(np.mean(distance_series(res)[late] ** 2)))
    ending = (
        "stalled"
        if m.stalled
        else "aliasing"
        if m.aliasing
        else "converged"
        if m.converge_time >= 0
        else "not converged"
    )
    numbers = f"{m.rms_after_convergence:12.3e} {m.converge_time:9.1f} {rms10:12.3e} {dist10:12.3e} {m.failures:8d}"
    return f"{label} {numbers}  {ending}"


print(
    f"{'delay[s]':>8s} {'comp':>5s} {'N':>4s} {'dt[s]':>5s} {'RMS conv':>12s} {'conv[s]':>9s} "
    f"{'RMS e t>=10':>12s} {'RMS d t>=10':>12s} {'failures':>8s}  outcome"
)
for delay in (0.0, 0.1, 0.3, 0.5, 1.0):
    for compensate in (False, True):
        print(run(delay, compensate))
print(run(1.0, True, horizon=20, dt=0.1))
print(run(1.0, True, horizon=10, dt=0.2))
