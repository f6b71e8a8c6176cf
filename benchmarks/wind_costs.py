"""Costs of the turbulent wind fields and their effect on the closed loop (the tables of docs/wind.md).

    python benchmarks/wind_costs.py            # everything (about a minute on a 2-core machine)
    python benchmarks/wind_costs.py --quick    # generation and sampling only
    python benchmarks/wind_costs.py --pyconturb-grid 4 8   # PyConTurb also on an 8 x 8 grid (minutes)

Prints Markdown tables: the Mann box generation time (hipersim) for runs of 120 s and
600 s, the cost of one sample, a PyConTurb run of the same length for comparison, and
the closed-loop path error on the lemniscate in turbulence of 5, 10 and 20 % with the
controller told the wind at the kite, or a 6 m ground anemometer updated at 1 Hz, and
the closed-loop error with a latency of the attitude measurement.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import kitempfc as k
from kitempfc.sim.sensors import Channel, GroundAnemometer, Latency, SampleHold, SensorChain, TrueOutputs
from kitempfc.system.wind import kite_position
from kitempfc.system.windfield import MannTurbulence, PowerLawProfile, mann_box


def generation(durations: tuple[float, ...]) -> list[str]:
    rows = [
        "| run length [s] | box (nx, ny, nz) | period [s] | generation [s] | memory [MB] |",
        "|---|---|---|---|---|",
    ]
    for d in durations:
        mann_box.cache_clear()
        f = MannTurbulence(duration=d, seed=1)
        b = f.box()
        rows.append(f"| {d:.0f} | {f.shape} | {f.period:.0f} | {b.generation_time:.2f} | {b.uvw.nbytes / 1e6:.0f} |")
    return rows


def sampling(n: int = 20_000) -> list[str]:
    f = MannTurbulence(seed=1)
    f.box()
    rng = np.random.default_rng(0)
    q = np.column_stack([rng.uniform(0.3, 0.8, n), rng.uniform(-0.8, 0.8, n)])
    pos = [kite_position(a, b, 100.0) for a, b in q]
    start = time.perf_counter()
    for i, p in enumerate(pos):
        f.velocity(0.1 * i, p)
    per = (time.perf_counter() - start) / n
    prof = PowerLawProfile()
    start = time.perf_counter()
    for i, p in enumerate(pos):
        prof.velocity(0.1 * i, p)
    per_prof = (time.perf_counter() - start) / n
    return [
        "| field | one velocity(t, position) [µs] |",
        "|---|---|",
        f"| PowerLawProfile | {per_prof * 1e6:.1f} |",
        f"| MannTurbulence (trilinear in the box) | {per * 1e6:.1f} |",
    ]


def pyconturb_cost(grids: tuple[int, ...], duration: float = 120.0) -> list[str]:
    """PyConTurb (Kaimal spectra, IEC coherence) on n x n y-z grids at 10 Hz, for comparison."""
    from pyconturb import gen_spat_grid, gen_turb

    rows = ["| PyConTurb grid (y x z) | points | time steps | generation [s] |", "|---|---|---|---|"]
    for n in grids:
        y = np.linspace(-90.0, 90.0, n)
        z = np.linspace(10.0, 180.0, n)
        spat = gen_spat_grid(y, z)
        nt = round(duration * 10)
        start = time.perf_counter()
        gen_turb(spat, T=duration, nt=nt, u_ref=10.0, z_ref=50.0, turb_class="B", seed=1)
        rows.append(f"| {n} x {n} | {n * n} | {nt} | {time.perf_counter() - start:.2f} |")
    return rows


def closed_loop(duration: float = 30.0) -> list[str]:
    path = k.lemniscate()
    ctrl = k.MPFController(path)
    rows = [
        "| TI | controller told | RMS error after 5 s [rad] | max [rad] | mean wind at the kite [m/s] | failures |",
        "|---|---|---|---|---|---|",
    ]
    for ti in (0.0, 0.05, 0.1, 0.2):
        field = MannTurbulence(intensity=ti, seed=3, duration=duration)
        ground = SensorChain((SampleHold(1.0, Channel.WIND),), TrueOutputs(anemometer=GroundAnemometer(field, 6.0)))
        for label, sensor in (("wind at the kite", None), ("6 m anemometer, 1 Hz", ground)):
            res = k.simulate(ctrl, (0.8, 0.0, 1.5), [k.Phase("fly", path, duration)], wind=field, sensor=sensor)
            e = np.linalg.norm(res.e[:, :2], axis=1)[res.t >= 5.0]
            rows.append(
                f"| {ti:.2f} | {label} | {math.sqrt(float(np.mean(e**2))):.1e} | {e.max():.1e} | "
                f"{np.linalg.norm(res.wind, axis=1).mean():.2f} | {int((~res.success).sum())} |"
            )
    return rows


def latency(duration: float = 30.0) -> list[str]:
    """A measurement latency of the attitude, uncompensated and with the dead-time compensation of the OCP."""
    path = k.lemniscate()
    rows = [
        "| attitude latency [s] | controller | RMS error after 5 s [rad] | max [rad] |",
        "|---|---|---|---|",
    ]
    for d in (0.1, 0.2):
        for label, cfg in (("default", k.MPFCConfig()), (f"MPFCConfig(dead_time={d})", k.MPFCConfig(dead_time=d))):
            sensor = SensorChain((Latency(d, Channel.Q),))
            res = k.simulate(
                k.MPFController(path, config=cfg), (0.8, 0.0, 1.5), [k.Phase("fly", path, duration)], sensor=sensor
            )
            e = np.linalg.norm(res.e[:, :2], axis=1)[res.t >= 5.0]
            rows.append(f"| {d} | {label} | {math.sqrt(float(np.mean(e**2))):.1e} | {e.max():.1e} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="generation and sampling only")
    ap.add_argument(
        "--pyconturb-grid", type=int, nargs="+", default=[4], help="PyConTurb grids n x n to time (default 4)"
    )
    args = ap.parse_args()
    print("\n".join(generation((120.0, 600.0))), end="\n\n")
    print("\n".join(sampling()), end="\n\n")
    if not args.quick:
        print("\n".join(pyconturb_cost(tuple(args.pyconturb_grid))), end="\n\n")
        print("\n".join(closed_loop()), end="\n\n")
        print("\n".join(latency()))


if __name__ == "__main__":
    main()
