"""Cost per step of the plants and the MPFC flying them (``docs/plants.md``).

    python benchmarks/plants.py            # cost per step, the massless limit, the closed loops (40 s each)
    python benchmarks/plants.py --quick    # fewer steps, 10 s closed loops

The closed loops fly the MPFC (``MPFCConfig(dead_time=0.5, u_gamma_max=1.5)``: the dead time known; no
delay for the kinematic kite, which has none) on a fitted-lemniscate path (h = 0.45, a = 0.15, b = 0.7 rad)
at L = 200 m in 10 m/s of wind at the kite, from q0 = (0.5, 0, 1.6), on the kinematic kite (reference), the
steered kinematic kite and the point-mass kite, with the identified actuator (dead time 0.5 s, rate limit
0.26 /s) and with the rate limit raised to 2 /s; and the steered kinematic kite with the identified
actuator on the lemniscate fitted to the sample's traction phases (h = 0.69, a = 0.08, b = 0.34 rad) at
L = 285 m from q0 = (0.7, 0, 1.6), u_gamma_max = 1.2 rad/s (1.5 times the path's largest required heading
rate). The controller's model is the paper's with the plant's E (E0, or C_L / C_D of the point mass with
its tether drag at 200 m).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import kitempfc as k
from kitempfc.data.pathfit import closest_distance
from kitempfc.data.replay import fitted_lemniscate
from kitempfc.sim.simulate import Phase, simulate
from kitempfc.system.plants import Plant
from kitempfc.system.pointmass import PointMassKitePlant, PointMassParameters
from kitempfc.system.steering import (
    V3_TURN_LAW,
    SteeringActuatorParameters,
    SteeringKiteParameters,
    SteeringKitePlant,
    SteeringMap,
    TurnLaw,
)
from kitempfc.system.v3 import tether_drag_share
from kitempfc.system.wind import ConstantWind

WIND = 10.0
L0 = 200.0


def cost(plant: object, steps: int) -> float:
    """Mean CPU time of one ``advance`` of 0.1 s [us] (process time: the figure does not depend on the load)."""
    plant.reset(np.array([0.5, 0.0, 1.5]), L0)  # type: ignore[attr-defined]
    w = np.array([WIND, 0.0])
    t0 = time.process_time()
    for i in range(steps):
        plant.advance(0.05 * math.sin(0.05 * i), wind=w, reel_rate=0.5, dt=0.1)  # type: ignore[attr-defined]
    return (time.process_time() - t0) / steps * 1e6


def fly(
    name: str,
    plant: object,
    glide_ratio: float,
    duration: float,
    delay: float = 0.5,
    shape: tuple[float, float, float] = (0.45, 0.15, 0.7),
    length: float = L0,
    u_max: float = 1.5,
    q0: tuple[float, float, float] = (0.5, 0.0, 1.6),
) -> None:
    """Fly the MPFC (told the dead time ``delay`` [s]) on ``plant`` along the lemniscate ``shape`` and print a row."""
    kite = k.KiteParameters(glide_ratio=glide_ratio, tether_length=length)
    path = fitted_lemniscate(*shape, kite=kite, wind=(WIND, 0.0), u_gamma_max=u_max, check_admissibility=False)
    ctrl = k.MPFController(path, kite, k.MPFCConfig(dead_time=delay, u_gamma_max=u_max))
    try:
        res = simulate(
            ctrl,
            list(q0),
            [Phase("fly", path, duration)],
            wind=ConstantWind(WIND, 0.0),
            plant=plant,
            tether_length=length,
            dt=0.1,  # type: ignore[arg-type]
        )
    except k.KiteMPFCError as exc:
        print(f"| {name} | stopped: {exc} |")
        return
    m = k.compute_metrics(res)
    late = res.t >= 10.0
    _, err = closest_distance(res.q[late, 0], res.q[late, 1], (*shape, 0.0))
    steered = np.isfinite(res.steering).any()
    sat = float(np.mean(np.abs(res.steering) >= 0.35 - 1e-9)) if steered else math.nan
    vk = float(np.mean(res.kite_speed)) if np.isfinite(res.kite_speed).all() else math.nan
    ft = float(np.mean(res.tether_force)) if np.isfinite(res.tether_force).all() else math.nan
    conv = f"{m.converge_time:.1f}" if math.isfinite(m.converge_time) else "no"
    print(
        f"| {name} | {res.t[-1] + 0.1:.0f} | {conv} | {np.median(err) * 1e3:.1f} / {np.percentile(err, 90) * 1e3:.1f} "
        f"| {m.failures} | {sat:.2f} | {vk:.1f} | {ft:.0f} |"
    )


def massless_limit() -> None:
    """Largest relative deviation of v_k, v_a and F_t from the kinematic law / quasi-steady values, by mass."""
    from kitempfc.system.model import speed

    print(
        "\n| mass [kg] | sub-steps per 0.1 s | v_k vs speed law | v_a | F_t vs 1/2 rho A C_R v_a^2 |"
        "\n|---|---|---|---|---|"
    )
    w = np.array([9.0, 0.0])
    for mass, substeps in ((16.0, 20), (4.0, 40), (1.0, 40), (0.25, 160)):
        p = PointMassParameters(
            kite_mass=mass,
            kcu_mass=0.0,
            tether_linear_mass=0.0,
            tether_diameter=0.0,
            gravity=0.0,
            side_force=0.0,
            turn=TurnLaw(0.179, 0.0, 0.0, 0.0),
            actuator=SteeringActuatorParameters.ideal(),
        )
        plant = PointMassKitePlant(p, substeps=substeps)
        plant.reset(np.array([0.3, 0.0, 0.0]), L0)
        E, cr = p.cl_powered / p.cd_powered, math.hypot(p.cl_powered, p.cd_powered)
        dev = np.zeros(3)
        for i in range(20):
            st = plant.advance(0.0, wind=w, reel_rate=1.0, dt=0.1)
            if i < 5:
                continue
            vk = float(speed(st.q, w, E, st.L, 1.0)) * st.L
            va = (9.0 * math.cos(st.q[0]) - 1.0) * math.hypot(1.0, E)
            ft = 0.5 * p.air_density * p.area * cr * va**2
            dev = np.maximum(dev, np.abs([st.kite_speed / vk - 1, st.airspeed / va - 1, st.tether_force / ft - 1]))
        print(f"| {mass:g} | {substeps} | {dev[0]:.2%} | {dev[1]:.2%} | {dev[2]:.2%} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    steps, duration = (200, 10.0) if args.quick else (3000, 40.0)
    smap = SteeringMap(V3_TURN_LAW, 0.35)
    pm_map = SteeringMap(TurnLaw(0.179, 0.0049, 0.240, 0.0), 0.35)
    print("| plant | CPU time per 0.1 s step [us] |\n|---|---|")
    for name, plant in [
        ("Plant (kinematic, u_gamma)", Plant()),
        ("SteeringKitePlant", SteeringKitePlant()),
        ("SteeringKitePlant + map", SteeringKitePlant(steering_map=smap)),
        ("PointMassKitePlant", PointMassKitePlant()),
        ("PointMassKitePlant + map", PointMassKitePlant(steering_map=pm_map)),
    ]:
        cost(plant, 20)  # warm up
        print(f"| {name} | {cost(plant, steps):.0f} |")
    massless_limit()
    pm = PointMassParameters()
    e_pm = pm.cl_powered / (pm.cd_powered + tether_drag_share(L0))
    print(
        "\n| plant, actuator | flown [s] | converge [s] | distance to the path after 10 s median / p90 [mrad] "
        "| failures "
        "| saturated | v_k mean [m/s] | F_t mean [N] |\n|---|---|---|---|---|---|---|---|"
    )
    fly("kinematic (u_gamma, no actuator, no dead time)", Plant(k.KiteParameters(2.19, L0)), 2.19, duration, 0.0)
    real = (0.69, 0.08, 0.34)  # the lemniscate fitted to the sample's traction phases
    act = SteeringActuatorParameters(dead_time=0.5)
    fly(
        "steered kinematic on the sample's fitted path, L = 285 m, rate 0.26/s",
        SteeringKitePlant(SteeringKiteParameters(actuator=act), steering_map=smap),
        2.19,
        duration,
        shape=real,
        length=285.0,
        u_max=1.2,
        q0=(0.7, 0.0, 1.6),
    )
    for rate in (0.26, 2.0):
        act = SteeringActuatorParameters(dead_time=0.5, rate_limit=rate)
        fly(
            f"steered kinematic, rate {rate:g}/s",
            SteeringKitePlant(SteeringKiteParameters(actuator=act), steering_map=smap),
            2.19,
            duration,
        )
        fly(
            f"point mass, rate {rate:g}/s",
            PointMassKitePlant(PointMassParameters(actuator=act), steering_map=pm_map),
            e_pm,
            duration,
        )


if __name__ == "__main__":
    main()
