"""The per-run metrics a campaign can keep (the ``m_<name>`` columns of the results).

The closed-loop metrics are :func:`kitempfc.analysis.metrics.compute_metrics`'s
(:class:`~kitempfc.analysis.metrics.RunMetrics`, ``docs/metrics.md``); the others are
defined here. All are floats (flags and counts as 0/1 and whole numbers); ``nan`` where a
metric is not defined (a failed run, a crashed run's closed-loop metrics).

Safety metrics, always kept: ``crashed`` (1 when the elevation reached
:data:`CRASH_THETA` or the plant left Q), ``fallback_steps`` (controller steps whose input
came from the fallback chain), ``nonfinite_commands`` and ``out_of_bound_commands``
(commands applied that are not finite, or with ``u_tau < 0`` or ``|u_gamma| >
u_gamma_max``; must be 0).

The robustness metrics (those of ``kitempfc robustness``, :data:`ROBUSTNESS_METRICS`, kept in every
realistic run): ``converged`` (1 when the first phase converged by the rule and stayed converged for
at least the second half of the run: the post-convergence window is at least half the phase), the
maximum geometric
distance to the path after convergence ``max_distance_after_convergence`` [rad] and ``_m`` [m],
``rms_distance_t20`` (the RMS geometric distance over ``t >= min(20 s, duration / 2)`` [rad],
defined for every run that stays in Q), ``bad_commands`` (controller samples whose command is not
finite or has ``u_tau < 0`` or ``|u_gamma| > u_gamma_max``), ``wind_estimated_final`` (the
speed [m/s] of the wind the controller is told at the end) and the smoothness of the steering
command ``u_1`` at the controller samples: ``command_sign_changes_per_s`` (changes of its sign per
second), ``command_variation_per_s`` (its total variation per second, in its unit per second) and
``command_at_bound_share`` (the share of samples at ``|u_1| >= (1 - 1e-6) u_max``);
``fallback_path_share`` (the share of steps flown on a fallback path of the controller's path
supervisor, whose distances are then to the fallback flown).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..analysis.metrics import DEFAULT_DWELL, DEFAULT_TOL, RunMetrics, compute_metrics, distance_series
from ..sim.simulate import SimulationResult
from ..system.model import wrap_angle
from ..system.paths import Path

__all__ = [
    "ALWAYS_KEPT",
    "CRASH_THETA",
    "DEFAULT_METRICS",
    "METRICS",
    "REALISTIC_KEPT",
    "ROBUSTNESS_METRICS",
    "TIMING_METRICS",
    "TRANSIENT",
    "bad_commands",
    "robustness_metrics",
    "run_metrics",
]

#: Elevation [rad] at or below which a run counts as crashed.
CRASH_THETA = 0.05

_RUN_METRICS = (
    "solve_mean",
    "solve_median",
    "solve_p99",
    "solve_max",
    "iterations_mean",
    "iterations_max",
    "failures",
    "error_final",
    "position_error_final",
    "distance_final",
    "converge_time",
    "rms_after_convergence",
    "max_after_convergence",
    "path_progress",
    "kite_travel",
    "progress_ratio",
    "stalled",
    "aliasing",
    "sim_seconds_per_wall_second",
    "distance_converge_time",
    "rms_distance_late",
    "rms_distance_after_convergence",
    "rms_after_convergence_m",
    "rms_distance_after_convergence_m",
    "max_after_convergence_m",
    "tether_force_mean",
    "power_mean",
    "energy",
    "energy_per_cycle",
)
_OWN = (
    "solve_p95",
    "iae",
    "iae_heading",
    "infeasible_steps",
    "fallback_steps",
    "min_theta",
    "crashed",
    "nonfinite_commands",
    "out_of_bound_commands",
    "distance0",
    "heading_error0",
)
#: Counts of injected faults (kept when the spec injects faults, see :mod:`kitempfc.campaign.faults`).
FAULT_METRICS = ("faults_nan", "faults_frozen", "faults_dropout", "faults_solver")
#: The robustness metrics (see the module docstring).
ROBUSTNESS_METRICS = (
    "converged",
    "max_distance_after_convergence",
    "max_distance_after_convergence_m",
    "rms_distance_t20",
    "bad_commands",
    "wind_estimated_final",
    "command_sign_changes_per_s",
    "command_variation_per_s",
    "command_at_bound_share",
    "fallback_path_share",
)
#: Every metric name.
METRICS: tuple[str, ...] = _RUN_METRICS + _OWN + FAULT_METRICS + ROBUSTNESS_METRICS
#: Metrics measured in wall time: they differ from one execution to the next.
TIMING_METRICS = frozenset(
    {"solve_mean", "solve_median", "solve_p99", "solve_max", "solve_p95", "sim_seconds_per_wall_second"}
)
#: Kept whatever the spec lists.
ALWAYS_KEPT = ("crashed", "fallback_steps", "nonfinite_commands", "out_of_bound_commands")
#: Kept in every run of a realistic spec: the robustness metrics and the others the robustness tables show.
REALISTIC_KEPT = (
    "converged",
    "converge_time",
    "rms_distance_after_convergence",
    "rms_distance_after_convergence_m",
    "max_distance_after_convergence",
    "max_distance_after_convergence_m",
    "rms_distance_t20",
    "bad_commands",
    "aliasing",
    "stalled",
    "failures",
    "solve_mean",
    "solve_p99",
    "wind_estimated_final",
    "command_sign_changes_per_s",
    "command_variation_per_s",
    "command_at_bound_share",
    "fallback_path_share",
)
#: Transient [s] left out of ``rms_distance_t20`` (half the run when that is shorter).
TRANSIENT = 20.0
#: Kept when the spec gives no ``metrics``.
DEFAULT_METRICS = (
    "converge_time",
    "rms_after_convergence",
    "max_after_convergence",
    "position_error_final",
    "failures",
    "iterations_mean",
    "solve_mean",
    "solve_max",
    "stalled",
    "aliasing",
    "min_theta",
)


@dataclass(frozen=True)
class CommandCheck:
    """Counts of commands that must not occur (see the module docstring)."""

    nonfinite: int
    out_of_bound: int


def check_commands(result: SimulationResult, u_gamma_max: float) -> CommandCheck:
    """Count the non-finite and out-of-bound commands of ``result`` (controller samples and applied inputs)."""
    rows = result.sampled if result.sampled.size == result.t.size else np.ones(result.t.size, dtype=bool)
    u = result.u[rows]
    applied = result.u_gamma_applied if result.u_gamma_applied.size == result.t.size else result.u[:, 1]
    finite = np.isfinite(u).all(axis=1)
    nonfinite = int(np.sum(~finite)) + int(np.sum(~np.isfinite(applied)))
    tol = 1e-9 * max(1.0, u_gamma_max)
    with np.errstate(invalid="ignore"):
        bad = finite & ((u[:, 0] < 0.0) | (np.abs(u[:, 1]) > u_gamma_max + tol))
    return CommandCheck(nonfinite, int(np.sum(bad)))


def initial_errors(q0: np.ndarray, path: Path) -> tuple[float, float]:
    """Geometric distance [rad] of ``q0`` from ``path`` and the heading error [rad] at its closest point."""
    tau0 = path.closest_tau(q0)
    gamma_ref = float(path.sample(np.array([tau0])).q[0, 2])
    return float(path.distance(q0)), float(abs(wrap_angle(q0[2] - gamma_ref)))


def bad_commands(u: np.ndarray, u_gamma_max: float) -> int:
    """Rows of the commands ``u`` (``(u_tau, u_gamma)`` per row) that are not finite, or with ``u_tau < 0``
    or ``|u_gamma| > u_gamma_max`` (``u_gamma_max`` [rad/s], with a tolerance of 1e-9)."""
    finite = np.isfinite(u).all(axis=1)
    inside = (u[:, 0] >= -1e-9) & (np.abs(u[:, 1]) <= u_gamma_max + 1e-9)
    return int(np.sum(~(finite & inside)))


def robustness_metrics(
    result: SimulationResult, metrics: RunMetrics, *, u_gamma_max: float, duration: float
) -> dict[str, float]:
    """The robustness metrics of a completed run (module docstring) from its :class:`RunMetrics`.

    ``u_gamma_max`` [rad/s]: the controller's command bound; ``duration`` [s]: the run's length
    (the window of ``rms_distance_t20`` starts at ``min(TRANSIENT, duration / 2)``).
    """
    d = distance_series(result)
    late = result.t >= min(TRANSIENT, 0.5 * duration)
    reached = bool(np.isfinite(metrics.converge_time))
    after = result.t >= metrics.converge_time - 1e-9 if reached else np.zeros(result.t.size, dtype=bool)
    d_conv = d[after]
    # converged: by the rule, and for at least the second half of the first phase
    first = result.phases[0].duration if result.phases else duration
    converged = reached and metrics.converge_time <= result.t[0] + 0.5 * min(first, duration) + 1e-9
    rows = result.sampled if result.sampled.size == result.t.size and result.sampled.any() else slice(None)
    u1 = result.u[rows, 1]
    u1 = u1[np.isfinite(u1)]
    span = max(duration, 1e-9)
    at_bound = float(np.mean(np.abs(u1) >= (1.0 - 1e-6) * u_gamma_max)) if u1.size else math.nan
    flown = result.fallback_path
    fallback_share = float(np.mean(flown >= 0)) if flown.size == result.t.size and flown.size else 0.0
    return {
        "converged": float(converged),
        "max_distance_after_convergence": float(np.max(d_conv)) if d_conv.size else math.nan,
        "max_distance_after_convergence_m": float(np.max(d_conv * result.L[after])) if d_conv.size else math.nan,
        "rms_distance_t20": float(np.sqrt(np.mean(d[late] ** 2))),
        "bad_commands": float(bad_commands(result.u[result.sampled], u_gamma_max)),
        "wind_estimated_final": float(np.hypot(*result.wind_estimated[-1])),
        "command_sign_changes_per_s": float(np.sum(np.diff(np.sign(u1)) != 0)) / span,
        "command_variation_per_s": float(np.sum(np.abs(np.diff(u1)))) / span,
        "command_at_bound_share": at_bound,
        "fallback_path_share": fallback_share,
    }


def run_metrics(
    result: SimulationResult,
    *,
    u_gamma_max: float,
    tol: float = DEFAULT_TOL,
    dwell: float = DEFAULT_DWELL,
    duration: float | None = None,
) -> dict[str, float]:
    """Every metric of a completed run except the fault counts and the initial errors.

    ``tol`` [rad] and ``dwell`` [s]: the convergence rule (:func:`~kitempfc.analysis.metrics.compute_metrics`);
    ``duration`` [s]: the run's length (default: the result's samples times its step).
    """
    rm = compute_metrics(result, tol=tol, dwell=dwell)
    m = rm.as_row()
    out = {name: float(m[name]) for name in _RUN_METRICS}
    rows = result.sampled if result.sampled.size == result.t.size and result.sampled.any() else slice(None)
    pos = np.hypot(result.e[:, 0], result.e[:, 1])
    dt = result.dt if result.t.size > 1 else 0.0
    fallback = np.asarray(result.fallback, dtype=object)
    status = np.asarray(result.status, dtype=object)
    min_theta = float(np.min(result.q[:, 0]))
    check = check_commands(result, u_gamma_max)
    out.update(
        solve_p95=float(np.percentile(result.solve_time[rows], 95)),
        iae=float(np.sum(pos) * dt),
        iae_heading=float(np.sum(np.abs(result.e[:, 2])) * dt),
        infeasible_steps=float(sum(1 for s in status[rows] if "nfeasible" in str(s))),
        fallback_steps=float(sum(1 for f in fallback[rows] if f)),
        min_theta=min_theta,
        crashed=float(min_theta <= CRASH_THETA),
        nonfinite_commands=float(check.nonfinite),
        out_of_bound_commands=float(check.out_of_bound),
    )
    length = duration if duration is not None else result.t.size * result.dt
    out.update(robustness_metrics(result, rm, u_gamma_max=u_gamma_max, duration=length))
    return out


def crashed_metrics() -> dict[str, float]:
    """The metrics of a run stopped because the plant left Q: crashed and not converged, the rest undefined."""
    out = dict.fromkeys(METRICS, math.nan)
    out["crashed"] = 1.0
    out["converged"] = 0.0
    return out
