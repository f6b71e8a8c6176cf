"""Closed-loop performance metrics (solve statistics, path errors, convergence).

Definitions (also in ``docs/metrics.md``):

* **path-following error** ``||e(t)||`` with ``e = q - q_ref(tau)`` (heading
  wrapped) and its **position part** ``||(e_theta, e_phi)||`` [rad];
* **geometric distance** ``d(t) = min_tau ||(theta, phi) - (theta_ref, phi_ref)(tau)||``,
  independent of where the virtual point is;
* **time to converge**: first time after which the position error stays
  below ``tol`` (default 0.01 rad) for the rest of the phase (``nan`` if never);
* **RMS after convergence**: RMS of the position error over the samples at
  which the active phase has converged (after the first phase's convergence
  and after each recovery from a path switch; the switch transients are
  measured by the recovery times instead);
* **recovery time** after each path switch: time to converge measured from
  the start of each later phase.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from ..sim.simulate import SimulationResult
from ..system.paths import Path

__all__ = [
    "RunMetrics",
    "compute_metrics",
    "distance_series",
    "geometric_distance",
    "position_error",
    "time_to_converge",
]

DEFAULT_TOL = 0.01


def position_error(result: SimulationResult) -> NDArray[np.float64]:
    """``||(e_theta, e_phi)||`` per sample [rad]."""
    return np.asarray(np.hypot(result.e[:, 0], result.e[:, 1]))


def geometric_distance(q: NDArray[np.float64], path: Path, *, points: int = 4000) -> NDArray[np.float64]:
    """Distance [rad] in the (theta, phi) plane from each row of ``q`` to the path.

    The path is sampled at ``points`` values of ``tau`` and each sample is
    projected onto the nearest chords, so the result is accurate to about
    ``(chord length)^2 * curvature / 8``.
    """
    pts = path.grid(points).q[:, :2]
    nxt = np.roll(pts, -1, axis=0)
    seg = nxt - pts
    seg_len2 = np.maximum(np.sum(seg**2, axis=1), 1e-300)
    qa = np.atleast_2d(np.asarray(q, dtype=float))[:, :2]
    out = np.empty(qa.shape[0])
    chunk = 256
    for i in range(0, qa.shape[0], chunk):
        block = qa[i : i + chunk, None, :]  # (b, 1, 2)
        rel = block - pts[None, :, :]
        t = np.clip(np.sum(rel * seg[None], axis=2) / seg_len2[None], 0.0, 1.0)
        proj = pts[None] + t[..., None] * seg[None]
        out[i : i + chunk] = np.min(np.linalg.norm(block - proj, axis=2), axis=1)
    return out


def time_to_converge(t: NDArray[np.float64], err: NDArray[np.float64], tol: float = DEFAULT_TOL) -> float:
    """First time after which ``err`` stays below ``tol``, relative to ``t[0]``; ``nan`` if never."""
    if err.size == 0:
        return math.nan
    above = np.nonzero(err >= tol)[0]
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    if last == err.size - 1:
        return math.nan
    return float(t[last + 1] - t[0])


@dataclass(frozen=True)
class RunMetrics:
    """Metrics of one closed-loop run (all times in s, errors in rad)."""

    name: str
    duration: float
    steps: int
    solve_mean: float
    solve_median: float
    solve_p99: float
    solve_max: float
    iterations_mean: float
    iterations_max: int
    failures: int
    error_final: float
    position_error_final: float
    distance_final: float
    converge_time: float
    rms_after_convergence: float
    max_after_convergence: float
    recovery_times: tuple[float, ...]
    sim_seconds_per_wall_second: float

    def as_row(self) -> dict[str, float | int | str]:
        """Flat dictionary for tables (recovery times joined as a string)."""
        row = asdict(self)
        row["recovery_times"] = " ".join(f"{x:.2f}" for x in self.recovery_times)
        return row


def compute_metrics(result: SimulationResult, *, tol: float = DEFAULT_TOL) -> RunMetrics:
    """Compute :class:`RunMetrics` for a :class:`~kitempfc.sim.simulate.SimulationResult`."""
    st = result.solve_time
    pos = position_error(result)
    full = np.linalg.norm(result.e, axis=1)
    starts = [*list(result.phase_starts()), result.t.size]
    dist = distance_series(result)
    conv_times: list[float] = []
    for a, b in itertools.pairwise(starts):
        conv_times.append(time_to_converge(result.t[a:b], pos[a:b], tol))
    t_conv = conv_times[0]
    mask = np.zeros(result.t.size, dtype=bool)
    for (a, b), tc in zip(itertools.pairwise(starts), conv_times, strict=True):
        if not math.isnan(tc):
            mask[a:b] = result.t[a:b] >= result.t[a] + tc - 1e-9
    if math.isnan(t_conv) or not np.any(mask):
        rms_after = math.nan
        max_after = math.nan
    else:
        tail = pos[mask]
        rms_after = float(np.sqrt(np.mean(tail**2)))
        max_after = float(np.max(tail))
    dt = result.dt if result.t.size > 1 else 0.0
    sim_time = result.t.size * dt
    return RunMetrics(
        name=result.name,
        duration=float(sim_time),
        steps=int(result.t.size),
        solve_mean=float(np.mean(st)),
        solve_median=float(np.median(st)),
        solve_p99=float(np.percentile(st, 99)),
        solve_max=float(np.max(st)),
        iterations_mean=float(np.mean(result.iterations)),
        iterations_max=int(np.max(result.iterations)),
        failures=int(np.sum(~result.success)),
        error_final=float(full[-1]),
        position_error_final=float(pos[-1]),
        distance_final=float(dist[-1]),
        converge_time=t_conv,
        rms_after_convergence=rms_after,
        max_after_convergence=max_after,
        recovery_times=tuple(conv_times[1:]),
        sim_seconds_per_wall_second=float(sim_time / result.wall_time) if result.wall_time > 0 else math.inf,
    )


def distance_series(result: SimulationResult) -> NDArray[np.float64]:
    """Geometric distance to the active path for every sample of ``result``."""
    starts = [*list(result.phase_starts()), result.t.size]
    dist = np.empty(result.t.size)
    for a, b in itertools.pairwise(starts):
        dist[a:b] = geometric_distance(result.q[a:b], result.phases[int(result.phase[a])].path)
    return dist
