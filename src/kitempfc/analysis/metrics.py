"""Closed-loop performance metrics (solve statistics, path errors, convergence, progress flags).

Definitions, thresholds and a worked example with numbers: ``docs/metrics.md``. In short:

* **path-following error** ``||e(t)||`` with ``e = q - q_ref(tau)`` (heading
  wrapped) and its **position part** ``||(e_theta, e_phi)||`` [rad];
* **geometric distance** ``d(t) = min_tau ||(theta, phi) - (theta_ref, phi_ref)(tau)||``,
  independent of where the virtual point is;
* **time to converge** of a phase (:func:`time_to_converge`): the time ``t_c``
  from which the position error stays below ``tol`` (default :data:`DEFAULT_TOL`)
  on every sample up to the phase's last sample, provided that this lasts at
  least ``dwell`` (default :data:`DEFAULT_DWELL`); otherwise the phase has not
  converged (``nan``);
* **recovery time** after each path switch: the time to converge of each later
  phase, measured from its start, by the same rule;
* **progress flags** (:func:`progress_check`): over the second half of every
  phase, the path length covered by the virtual point is compared with the
  distance the kite travels at its speed ``s``. *Stalled*: the virtual point
  covers at most :data:`STALL_RATIO` times the kite's travel (this includes a
  kite that does not move at all); *aliasing*: it covers more than
  :data:`ALIAS_RATIO` times the kite's travel, which no kite that stays near the
  virtual point can do. A run with either flag is reported as not converged:
  its convergence and recovery times and its errors after convergence are
  ``nan``, because a small position error means nothing when the virtual point
  does not follow the kite along the path;
* **RMS after convergence**: RMS of the position error over the samples at
  which the active phase has converged (after the first phase's convergence
  and after each recovery from a path switch; the switch transients are
  measured by the recovery times instead); ``nan`` if the first phase has not
  converged;
* **on the geometric distance alone** (for controllers whose reference point means something
  else, or nothing: tracking, guidance): its time to converge by the same rule over the first
  phase, and its RMS over the second half of the run;
* **in metres**: the same errors times the tether length ``L`` (arc length on the sphere);
  the **RMS geometric distance after convergence** in rad and m;
* **crash**: the elevation ``theta`` at or below :data:`CRASH_ELEVATION` at any sample;
* **power and energy** (plants that model the tether force, ``PlantState.tether_force``):
  mean tether force, mean mechanical power ``P = F_t z`` and the energy ``int P dt`` over
  the run and per pumping cycle (the phase schedule's period; ``nan`` for a run shorter than
  one cycle or a plant without a force model).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ConfigurationError
from ..sim.simulate import SimulationResult
from ..system.paths import Path

__all__ = [
    "ALIAS_RATIO",
    "CRASH_ELEVATION",
    "DEFAULT_DWELL",
    "DEFAULT_TOL",
    "MOTION_FLOOR",
    "STALL_RATIO",
    "Progress",
    "RunMetrics",
    "compute_metrics",
    "distance_series",
    "geometric_distance",
    "path_arc_length",
    "position_error",
    "progress_check",
    "time_to_converge",
]

#: Convergence tolerance on the position error ``||(e_theta, e_phi)||`` [rad].
DEFAULT_TOL = 0.01
#: Minimum time [s] the position error must stay below the tolerance before the
#: phase's last sample for the phase to count as converged (20 samples at dt = 0.1 s).
DEFAULT_DWELL = 2.0
#: Progress flags are evaluated over the part of each phase after this fraction of its duration.
FLAG_WINDOW_START = 0.5
#: Stalled virtual point: path length covered <= STALL_RATIO x the kite's travel.
STALL_RATIO = 0.5
#: Aliasing virtual point: path length covered > ALIAS_RATIO x the kite's travel.
ALIAS_RATIO = 2.0
#: Path lengths and travel distances [rad] below this count as no motion at all.
MOTION_FLOOR = 1e-6
#: A run crashes when the elevation ``theta`` [rad] is at or below this at any sample.
CRASH_ELEVATION = 0.05


def _check_tol(tol: float) -> float:
    try:
        val = float(tol)
    except (TypeError, ValueError):
        val = math.nan
    if not (math.isfinite(val) and val > 0.0):
        raise ConfigurationError(
            f"convergence tolerance tol must be a finite number > 0 (in rad), got {tol!r}; "
            f"the default is {DEFAULT_TOL} rad"
        )
    return val


def _check_dwell(dwell: float) -> float:
    try:
        val = float(dwell)
    except (TypeError, ValueError):
        val = math.nan
    if not (math.isfinite(val) and val >= 0.0):
        raise ConfigurationError(
            f"dwell must be a finite number of seconds >= 0 (the time the position error must stay below "
            f"the tolerance before the phase ends), got {dwell!r}; the default is {DEFAULT_DWELL} s"
        )
    return val


def _check_ratio(name: str, value: float) -> float:
    try:
        val = float(value)
    except (TypeError, ValueError):
        val = math.nan
    if not (math.isfinite(val) and val > 0.0):
        raise ConfigurationError(f"{name} must be a finite number > 0, got {value!r}")
    return val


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


def time_to_converge(t: ArrayLike, err: ArrayLike, tol: float = DEFAULT_TOL, *, dwell: float = DEFAULT_DWELL) -> float:
    """Time to converge of one phase, relative to ``t[0]``; ``nan`` if the phase has not converged.

    The phase has converged at ``t_c = t[k] - t[0]`` when ``err < tol`` on every
    sample from ``k`` to the last one (``k`` the smallest such index) and
    ``t[-1] - t[k] >= dwell``. A non-finite error counts as above the tolerance.

    Parameters
    ----------
    t : array_like (K,)
        Sample times of the phase [s], increasing.
    err : array_like (K,)
        Position error at those samples [rad].
    tol : float
        Tolerance [rad], > 0.
    dwell : float
        Minimum time [s], >= 0, between ``t_c`` and the phase's last sample.

    Raises
    ------
    ConfigurationError
        For a non-positive ``tol``, a negative or non-finite ``dwell``, or
        ``t`` and ``err`` of different lengths.
    """
    tol_v = _check_tol(tol)
    dwell_v = _check_dwell(dwell)
    ta = np.asarray(t, dtype=float).reshape(-1)
    ea = np.asarray(err, dtype=float).reshape(-1)
    if ta.shape != ea.shape:
        raise ConfigurationError(f"t and err must have the same length, got {ta.size} and {ea.size}")
    if ea.size == 0:
        return math.nan
    above = np.nonzero(~(ea < tol_v))[0]
    k = 0 if above.size == 0 else int(above[-1]) + 1
    if k >= ea.size:
        return math.nan
    held = float(ta[-1] - ta[k])
    if held < dwell_v - 1e-9 * max(1.0, abs(float(ta[-1]))):
        return math.nan
    return float(ta[k] - ta[0])


def path_arc_length(path: Path, tau: ArrayLike, *, points: int = 4000) -> NDArray[np.float64]:
    """Arc length ``S(tau)`` [rad] of ``path`` on the sphere from ``tau = 0``, for any real ``tau``.

    ``dS = |m|_S dtau`` with ``|m|_S = hypot(m_theta, m_phi cos(theta_ref))``, the
    metric in which the kite's speed ``s`` is measured. One period is integrated
    on ``points`` grid points (trapezoid rule) and extended periodically, so
    ``S(tau + period) = S(tau) + (length of one lap)``.
    """
    g = path.grid(points)
    speed = np.hypot(g.m[:, 0], g.m[:, 1] * np.cos(g.q[:, 0]))
    period = path.period
    grid_tau = np.append(g.tau, period)
    grid_speed = np.append(speed, speed[0])
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (grid_speed[1:] + grid_speed[:-1]) * np.diff(grid_tau))])
    ta = np.asarray(tau, dtype=float)
    laps = np.floor(ta / period)
    return np.asarray(laps * cum[-1] + np.interp(ta - laps * period, grid_tau, cum))


@dataclass(frozen=True)
class Progress:
    """Progress of the virtual point against the kite's travel (see :func:`progress_check`).

    Attributes
    ----------
    path_progress : float
        Signed path length [rad] covered by the virtual point over the window.
    kite_travel : float
        Distance [rad] the kite travels at its speed over the window, ``sum |s_k| dt_k``.
    ratio : float
        ``path_progress / kite_travel`` (``nan`` when the kite does not move).
    stalled, aliasing : bool
        The flags.
    window : float
        Total length [s] of the evaluation window.
    """

    path_progress: float
    kite_travel: float
    ratio: float
    stalled: bool
    aliasing: bool
    window: float


def progress_check(
    result: SimulationResult, *, stall_ratio: float = STALL_RATIO, alias_ratio: float = ALIAS_RATIO
) -> Progress:
    """Compare the virtual point's progress along the path with the kite's travel.

    The window is, in every phase, the samples from :data:`FLAG_WINDOW_START`
    (one half) of the phase's duration to its last sample. Over the window,
    ``P`` is the path length covered by ``tau`` (:func:`path_arc_length` of the
    phase's path between the window's first and last ``tau``) and ``K`` the
    kite's travel ``sum |s_k| (t_{k+1} - t_k)`` over the same intervals, both
    summed over the phases; values below :data:`MOTION_FLOOR` count as 0.

    * stalled: ``P <= stall_ratio * K`` (so also when neither moves);
    * aliasing: ``P > alias_ratio * K``.

    A kite that stays within ``tol`` of its virtual point has ``P / K`` close
    to 1 (off by the path's curvature times the distance); see ``docs/metrics.md``.
    """
    lo = _check_ratio("stall_ratio", stall_ratio)
    hi = _check_ratio("alias_ratio", alias_ratio)
    if not lo < hi:
        raise ConfigurationError(f"stall_ratio must be < alias_ratio, got {stall_ratio!r} and {alias_ratio!r}")
    starts = [*list(result.phase_starts()), result.t.size]
    progress = 0.0
    travel = 0.0
    window = 0.0
    used = False
    for a, b in itertools.pairwise(starts):
        t = result.t[a:b]
        if t.size < 2:
            continue
        i0 = int(np.searchsorted(t, t[0] + FLAG_WINDOW_START * (t[-1] - t[0]) - 1e-9, side="left"))
        i0 = min(i0, t.size - 2)
        path = result.phases[int(result.phase[a])].path
        s_tau = path_arc_length(path, np.array([result.tau[a + i0], result.tau[b - 1]]))
        progress += float(s_tau[1] - s_tau[0])
        travel += float(np.sum(np.abs(result.s[a + i0 : b - 1]) * np.diff(t[i0:])))
        window += float(t[-1] - t[i0])
        used = True
    if not used:
        return Progress(math.nan, math.nan, math.nan, stalled=False, aliasing=False, window=0.0)
    p = progress if abs(progress) >= MOTION_FLOOR else 0.0
    k = travel if travel >= MOTION_FLOOR else 0.0
    return Progress(
        path_progress=progress,
        kite_travel=travel,
        ratio=p / k if k > 0.0 else math.nan,
        stalled=p <= lo * k,
        aliasing=p > hi * k,
        window=window,
    )


@dataclass(frozen=True)
class RunMetrics:
    """Metrics of one closed-loop run (times in s, errors in rad; ``*_m`` in m, force N, power W, energy J).

    ``converge_time``, ``recovery_times`` and the errors after convergence are
    ``nan`` when the phase has not converged or the run is flagged ``stalled``
    or ``aliasing``; ``tol`` and ``dwell`` are the convergence rule's parameters.
    """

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
    path_progress: float
    kite_travel: float
    progress_ratio: float
    stalled: bool
    aliasing: bool
    sim_seconds_per_wall_second: float
    tol: float = DEFAULT_TOL
    dwell: float = DEFAULT_DWELL
    rms_distance_after_convergence: float = math.nan
    rms_after_convergence_m: float = math.nan
    rms_distance_after_convergence_m: float = math.nan
    max_after_convergence_m: float = math.nan
    min_elevation: float = math.nan
    crashed: bool = False
    tether_force_mean: float = math.nan
    power_mean: float = math.nan
    energy: float = math.nan
    energy_per_cycle: float = math.nan
    distance_converge_time: float = math.nan
    rms_distance_late: float = math.nan

    @property
    def flagged(self) -> bool:
        """``stalled`` or ``aliasing``."""
        return self.stalled or self.aliasing

    def as_row(self) -> dict[str, float | int | str]:
        """Flat dictionary for tables (recovery times joined as a string, flags as 0/1)."""
        row: dict[str, float | int | str] = asdict(self)
        row["recovery_times"] = " ".join(f"{x:.2f}" for x in self.recovery_times)
        row["stalled"] = int(self.stalled)
        row["aliasing"] = int(self.aliasing)
        row["crashed"] = int(self.crashed)
        return row


def compute_metrics(result: SimulationResult, *, tol: float = DEFAULT_TOL, dwell: float = DEFAULT_DWELL) -> RunMetrics:
    """Compute :class:`RunMetrics` for a :class:`~kitempfc.sim.simulate.SimulationResult`.

    ``tol`` [rad] and ``dwell`` [s] are the convergence rule's parameters
    (:func:`time_to_converge`); the progress flags use :func:`progress_check`.
    """
    tol_v = _check_tol(tol)
    dwell_v = _check_dwell(dwell)
    # solver statistics over the controller's samples only (held between them when dt < T_c)
    rows = result.sampled if result.sampled.size == result.t.size and result.sampled.any() else slice(None)
    st = result.solve_time[rows]
    iterations = result.iterations[rows]
    pos = position_error(result)
    full = np.linalg.norm(result.e, axis=1)
    starts = [*list(result.phase_starts()), result.t.size]
    dist = distance_series(result)
    prog = progress_check(result)
    conv_times: list[float] = []
    for a, b in itertools.pairwise(starts):
        tc = time_to_converge(result.t[a:b], pos[a:b], tol_v, dwell=dwell_v)
        conv_times.append(math.nan if prog.stalled or prog.aliasing else tc)
    t_conv = conv_times[0]
    mask = np.zeros(result.t.size, dtype=bool)
    for (a, b), tc in zip(itertools.pairwise(starts), conv_times, strict=True):
        if not math.isnan(tc):
            mask[a:b] = result.t[a:b] >= result.t[a] + tc - 1e-9
    nan = math.nan
    rms_after = max_after = rms_dist = rms_after_m = rms_dist_m = max_after_m = nan
    if not (math.isnan(t_conv) or not np.any(mask)):
        tail, tail_d, tail_L = pos[mask], dist[mask], result.L[mask]
        rms_after = float(np.sqrt(np.mean(tail**2)))
        max_after = float(np.max(tail))
        rms_dist = float(np.sqrt(np.mean(tail_d**2)))
        rms_after_m = float(np.sqrt(np.mean((tail * tail_L) ** 2)))
        rms_dist_m = float(np.sqrt(np.mean((tail_d * tail_L) ** 2)))
        max_after_m = float(np.max(tail * tail_L))
    dt = result.dt if result.t.size > 1 else 0.0
    sim_time = result.t.size * dt
    energy = _energy(result, dt)
    b0 = starts[1]
    late = result.t >= result.t[0] + 0.5 * (result.t[-1] - result.t[0]) - 1e-9
    return RunMetrics(
        name=result.name,
        duration=float(sim_time),
        steps=int(result.t.size),
        solve_mean=float(np.mean(st)),
        solve_median=float(np.median(st)),
        solve_p99=float(np.percentile(st, 99)),
        solve_max=float(np.max(st)),
        iterations_mean=float(np.mean(iterations)),
        iterations_max=int(np.max(iterations)),
        failures=int(np.sum(~result.success[rows])),
        error_final=float(full[-1]),
        position_error_final=float(pos[-1]),
        distance_final=float(dist[-1]),
        converge_time=t_conv,
        rms_after_convergence=rms_after,
        max_after_convergence=max_after,
        recovery_times=tuple(conv_times[1:]),
        path_progress=prog.path_progress,
        kite_travel=prog.kite_travel,
        progress_ratio=prog.ratio,
        stalled=prog.stalled,
        aliasing=prog.aliasing,
        sim_seconds_per_wall_second=float(sim_time / result.wall_time) if result.wall_time > 0 else math.inf,
        tol=tol_v,
        dwell=dwell_v,
        rms_distance_after_convergence=rms_dist,
        rms_after_convergence_m=rms_after_m,
        rms_distance_after_convergence_m=rms_dist_m,
        max_after_convergence_m=max_after_m,
        min_elevation=float(np.min(result.q[:, 0])),
        crashed=bool(np.any(result.q[:, 0] <= CRASH_ELEVATION)),
        tether_force_mean=energy[0],
        power_mean=energy[1],
        energy=energy[2],
        energy_per_cycle=energy[3],
        distance_converge_time=time_to_converge(result.t[:b0], dist[:b0], tol_v, dwell=dwell_v),
        rms_distance_late=float(np.sqrt(np.mean(dist[late] ** 2))),
    )


def _energy(result: SimulationResult, dt: float) -> tuple[float, float, float, float]:
    """Mean tether force [N], mean power [W], energy [J] over the run and per cycle of the phase schedule."""
    force, power = result.tether_force, result.power
    n = result.t.size
    if force.size != n or power.size != n or n == 0 or not (np.isfinite(force).all() and np.isfinite(power).all()):
        return (math.nan, math.nan, math.nan, math.nan)
    energy = float(np.sum(power) * dt)
    cycle = float(sum(ph.duration for ph in result.phases))
    cycles = math.floor(n * dt / cycle + 1e-9) if cycle > 0 else 0
    per_cycle = math.nan
    if cycles >= 1:
        m = round(cycles * cycle / dt)
        per_cycle = float(np.sum(power[:m]) * dt) / cycles
    return (float(np.mean(force)), float(np.mean(power)), energy, per_cycle)


def distance_series(result: SimulationResult) -> NDArray[np.float64]:
    """Geometric distance to the path flown for every sample of ``result``: the active phase's, or the
    fallback its controller flew instead (``result.fallback_path``)."""
    n = result.t.size
    flown = result.fallback_path if result.fallback_path.size == n else np.full(n, -1, dtype=np.int64)
    change = (np.diff(result.phase) != 0) | (np.diff(flown) != 0)
    starts = [0, *(np.flatnonzero(change) + 1).tolist(), n] if n else [0]
    dist = np.empty(n)
    for a, b in itertools.pairwise(starts):
        i = int(flown[a])
        path = result.phases[int(result.phase[a])].path if i < 0 else result.fallback_paths[i]
        dist[a:b] = geometric_distance(result.q[a:b], path)
    return dist
