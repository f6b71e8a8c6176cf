"""Flight replay: the MPFC flies a real cycle's fitted lemniscate on a plant with the identified laws.

The laws (paper speed law, turn-rate law on the set steering with its dead time) are identified on
the fit cycles; each test cycle is replayed (:func:`kitempfc.data.replay.replay_cycle`) and the
simulated kite's distance to the cycle's fitted path is set beside the real kite's. Without
``--data`` the shipped sample: fit on cycle 1, replay cycle 2. With ``--data DIR`` (the full data
set) the first half of the cycles is the fit set, the second half is replayed.

Writes ``DIR/replay.csv`` (one row per replayed cycle) and ``DIR/replay_cycle<N>.png`` ((phi, theta)
plane with the fitted path, the real flight and the replay; distance over time for both).

Run: ``python examples/flight_replay.py --out results/replay [--data /path/to/Flightdata08102019]``
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path as FsPath

import numpy as np

from kitempfc.analysis import plotting
from kitempfc.data import load_flight, sample_path
from kitempfc.data.replay import ReplayResult, replay_cycle, sample_replay_model

COLUMNS = (
    "cycle",
    "sim_median_mrad",
    "sim_p90_mrad",
    "sim_rms_mrad",
    "sim_median_m",
    "sim_p90_m",
    "sim_rms_m",
    "real_median_mrad",
    "real_p90_mrad",
    "real_rms_mrad",
    "real_median_m",
    "real_p90_m",
    "real_rms_m",
    "converged",
    "converge_time_s",
    "failures",
    "saturated_fraction",
    "kite_speed_sim_mps",
    "kite_speed_real_mps",
)


def row(r: ReplayResult) -> tuple[object, ...]:
    """The values of :data:`COLUMNS` for one replay."""
    s, q = r.sim, r.real
    return (
        r.cycle,
        1e3 * s.median_rad,
        1e3 * s.p90_rad,
        1e3 * s.rms_rad,
        s.median_m,
        s.p90_m,
        s.rms_m,
        1e3 * q.median_rad,
        1e3 * q.p90_rad,
        1e3 * q.rms_rad,
        q.median_m,
        q.p90_m,
        q.rms_m,
        r.converged,
        r.converge_time,
        r.failures,
        r.saturated_fraction,
        r.extra["kite_speed_mean_sim"],
        r.extra["kite_speed_mean_real"],
    )


def figure(r: ReplayResult, path: FsPath) -> None:
    """(phi, theta) plane and distance over time, real flight beside the replay."""
    fig, (ax1, ax2) = plotting.subplots(1, 2, figsize=(12.0, 4.6), constrained_layout=True)
    g = r.path.grid(800).q
    ax1.plot(np.degrees(g[:, 1]), np.degrees(g[:, 0]), "k--", lw=1.2, label="fitted path")
    ax1.plot(np.degrees(r.real_phi), np.degrees(r.real_theta), color="tab:gray", lw=0.8, alpha=0.8, label="real kite")
    q = r.simulation.q
    ax1.plot(np.degrees(q[:, 1]), np.degrees(q[:, 0]), color="tab:blue", lw=0.9, label="replay (MPFC)")
    ax1.set_xlabel("azimuth φ [deg]")
    ax1.set_ylabel("elevation θ [deg]")
    ax1.set_title(f"cycle {r.cycle}: traction phase")
    ax1.legend(loc="best", fontsize=8)
    ax2.plot(r.real_t, 1e3 * r.real_distance, color="tab:gray", lw=0.8, label="real kite")
    ax2.plot(r.simulation.t, 1e3 * r.sim_distance, color="tab:blue", lw=0.9, label="replay (MPFC)")
    if r.converged:
        ax2.axvline(r.converge_time, color="tab:blue", ls=":", lw=0.8, label="replay converged")
    ax2.set_xlabel("time from the start of traction [s]")
    ax2.set_ylabel("distance to the fitted path [mrad]")
    ax2.legend(loc="upper right", fontsize=8)
    plotting.save(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--data", default=None, help="data set directory (default: the shipped sample)")
    args = ap.parse_args(argv)
    out = FsPath(args.out)
    out.mkdir(parents=True, exist_ok=True)
    flight = load_flight(args.data if args.data else sample_path())
    ids = list(flight.cycle_ids)
    n_fit = math.ceil(len(ids) / 2)
    fit, test = ids[:n_fit], ids[n_fit:]
    model = sample_replay_model(flight, fit)
    limit = model.steering_limit
    print(f"fit cycles {fit}, replayed {test}; dead time {model.turn.dead_time:g} s, steering range ±{limit:g}")
    lines = [",".join(COLUMNS)]
    print(
        f"{'cycle':>5s} {'sim med/p90/rms [mrad]':>24s} {'real med/p90/rms [mrad]':>24s} "
        f"{'sim med [m]':>11s} {'real med [m]':>12s} {'conv [s]':>8s} {'fail':>4s} {'sat':>5s}"
    )
    for cid in test:
        r = replay_cycle(flight.cycle(cid), model)
        values = row(r)
        lines.append(",".join(f"{x:.6g}" if isinstance(x, float) else str(x) for x in values))
        s, q = r.sim, r.real
        print(
            f"{cid:5d} {1e3 * s.median_rad:8.1f}{1e3 * s.p90_rad:8.1f}{1e3 * s.rms_rad:8.1f} "
            f"{1e3 * q.median_rad:8.1f}{1e3 * q.p90_rad:8.1f}{1e3 * q.rms_rad:8.1f} "
            f"{s.median_m:11.2f} {q.median_m:12.2f} {r.converge_time:8.1f} {r.failures:4d} {r.saturated_fraction:5.2f}"
        )
        figure(r, out / f"replay_cycle{cid}.png")
    (out / "replay.csv").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
