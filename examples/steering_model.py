"""The steering prediction model flying steering plants with a 1.0 s dead time.

The plants (written here, not derived from the controller's model): the kinematic kite of the
paper turned by the turn-rate law on an actual steering that follows the set steering through a
dead time (a buffer of whole samples), a saturation at ±0.35 and a first-order lag, integrated
with four RK4 steps a sample, with the turn-rate law's coefficients (c1 v_a/v_k, c0 v_a/v_k, c2)
and the lag T of the plant:

* ``same``: the controller's values (0.177, 0.00485, 0.240, T = 0.2 s);
* ``mild``: 0.174 (-2 %), 0.0045, 0.25, T = 0.22 s;
* ``5 %``: 0.170 (-4 %), 0.004, 0.25, T = 0.25 s.

The controller: ``MPFCConfig(horizon=10, dt=0.2, dead_time=1.0, model=SteeringModel(...))``
(``--horizon``, ``--dt``)
(the V3 values, ``bias_time_constant`` as in the column ``bias``), default SQP. The paper's
lemniscate, wind 10 m/s, tether 200 m (at 100 m the path's upper turns need a steering of 0.376,
beyond the ±0.35 the kite has: last row), 40 s from (0.8, 0, 1.5).

Columns: convergence time and RMS error after convergence (:func:`kitempfc.compute_metrics`;
``nan``: not converged), RMS and max of ``||(e_theta, e_phi)||`` over ``t >= 10`` s, the warm
steps' solve time (mean / median / p99, ms), SQP iterations, failed solves, the share of steps
with a saturated set steering.

Run: ``python examples/steering_model.py`` (about 3 min once compiled); another horizon:
``python examples/steering_model.py --horizon 20 --dt 0.1`` (its first build takes minutes).
"""

from __future__ import annotations

import argparse
import math
from collections import deque
from typing import Any

import numpy as np

import kitempfc as k
from kitempfc.ocp import SteeringModel
from kitempfc.sim.interfaces import PlantState
from kitempfc.system.plants import InputKind


class SmallSteeringPlant:
    """Kinematic kite steered through a dead time, saturation, a lag and the turn-rate law."""

    input_kind = InputKind.STEERING

    def __init__(
        self,
        kite: k.KiteParameters,
        *,
        delay_steps: int,
        gains: tuple[float, float, float] = (0.17, 0.004, 0.25),
        time_constant: float = 0.25,
        delta_max: float = 0.35,
    ) -> None:
        self.kite, self.d, self.dmax = kite, delay_steps, delta_max
        self.T = time_constant
        self.c1, self.c0, self.c2 = gains

    def reset(self, q0: Any, L0: float) -> PlantState:
        self.q, self.L, self.delta = np.array(q0, dtype=float), float(L0), 0.0
        self.buf = deque([0.0] * self.d)
        return PlantState(self.q.copy(), self.L, steering=self.delta)

    def _rhs(self, x: np.ndarray, dc: float, wind: Any, z: float) -> np.ndarray:
        th, ph, ga, de = x
        s = k.speed((th, ph, ga), (float(wind[0]), float(wind[1])), self.kite.glide_ratio, self.L, z)
        vk = self.L * s
        gdot = self.c1 * vk * de + self.c0 * vk + self.c2 * 9.81 * math.cos(th) * math.sin(ga) / max(vk, 3.0)
        return np.array([s * math.cos(ga), s * math.sin(ga) / math.cos(th), gdot, (dc - de) / self.T])

    def advance(self, u: float, *, wind: Any, reel_rate: float, dt: float) -> PlantState:
        self.buf.append(float(u))
        dc = min(max(self.buf.popleft(), -self.dmax), self.dmax)
        x, h = np.array([*self.q, self.delta]), dt / 4
        for _ in range(4):
            k1 = self._rhs(x, dc, wind, reel_rate)
            k2 = self._rhs(x + h / 2 * k1, dc, wind, reel_rate)
            k3 = self._rhs(x + h / 2 * k2, dc, wind, reel_rate)
            k4 = self._rhs(x + h * k3, dc, wind, reel_rate)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            self.L += h * reel_rate
        self.q, self.delta = x[:3].copy(), float(x[3])
        return PlantState(self.q.copy(), self.L, steering=self.delta)


PLANTS = {
    "same": ((0.179 * 0.99, 0.0049 * 0.99, 0.240), 0.2),
    "mild": ((0.174, 0.0045, 0.25), 0.22),
    "5 %": ((0.17, 0.004, 0.25), 0.25),
}


def row(
    plant_name: str,
    bias: float | None,
    delay: float = 1.0,
    tether_length: float = 200.0,
    horizon: int = 10,
    dt: float = 0.2,
) -> str:
    path = k.lemniscate(h=math.pi / 6, a=0.2)
    model = SteeringModel(bias_time_constant=bias)
    cfg = k.MPFCConfig(horizon=horizon, dt=dt, dead_time=delay, model=model)
    ctrl = k.MPFController(path, k.KiteParameters(tether_length=tether_length), cfg)
    gains, tc = PLANTS[plant_name]
    plant = SmallSteeringPlant(ctrl.kite, delay_steps=round(1.0 / dt), gains=gains, time_constant=tc)
    try:
        run = k.simulate(ctrl, [0.8, 0.0, 1.5], [k.Phase("fly", path, 40.0)], plant=plant)
    except k.StateError as exc:
        return f"{tether_length:5.0f} | {plant_name:5s} | {delay:4.1f} | {bias or '-'!s:4s} | {exc}"
    m = k.compute_metrics(run)
    e = np.hypot(run.e[:, 0], run.e[:, 1])[run.t >= 10.0]
    warm = run.solve_time[1:] * 1e3
    saturated = float(np.mean(np.abs(run.u[:, 1]) >= 0.35 - 1e-6))
    return (
        f"{tether_length:5.0f} | {plant_name:5s} | {delay:4.1f} | {bias or '-'!s:4s} | {m.converge_time:5.1f} | "
        f"{m.rms_after_convergence:9.3e} | {np.sqrt(np.mean(e**2)):9.3e} | {e.max():9.3e} | "
        f"{warm.mean():.3f} / {np.median(warm):.3f} / {np.percentile(warm, 99):.3f} | {run.iterations.mean():4.1f} | "
        f"{int(np.sum(~run.success)):3d} | {100 * saturated:4.1f} %"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=10, help="N (default 10)")
    parser.add_argument("--dt", type=float, default=0.2, help="sampling time [s] (default 0.2; 1.0 s / dt whole)")
    args = parser.parse_args()
    grid = {"horizon": args.horizon, "dt": args.dt}
    print(
        "L [m] | plant | told d [s] | bias T [s] | conv [s] | RMS conv | RMS t>=10 | max t>=10 "
        "| solve mean / median / p99 [ms] | iter | fail | saturated"
    )
    for plant_name in PLANTS:
        for bias in (None, 5.0):
            print(row(plant_name, bias, **grid), flush=True)
    print(row("mild", None, delay=0.0, **grid), flush=True)
    print(row("same", None, tether_length=100.0, **grid), flush=True)


if __name__ == "__main__":
    main()
