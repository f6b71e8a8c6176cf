"""Closed-loop simulation: an independent plant, a reel schedule, a path schedule.

The plant integrates the full kite model (with the 1/cos(theta) on phi_dot)
and the tether length ``L_dot = z`` with classical RK4 and ``substeps``
sub-steps per sampling interval, independently of the controller's prediction
model. Inputs, wind and reel rate are held constant over each sampling
interval (zero-order hold).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as v
from ..control.types import ClosedLoopController, StepResult
from ..errors import ConfigurationError, StateError
from ..system.model import check_state, speed
from ..system.paths import Path, path_error
from ..system.plants import Plant
from ..system.wind import ConstantWind, WindModel

__all__ = ["Phase", "SimulationResult", "simulate"]


@dataclass(frozen=True)
class Phase:
    """One phase of a flight: a path flown for ``duration`` s at reel rate ``reel_rate``.

    Parameters
    ----------
    name : str
        Label (e.g. ``"reel-out"``).
    path : Path
    duration : float
        [s], > 0.
    reel_rate : float
        Tether reel rate ``z`` [m/s]; positive = reel-out.
    """

    name: str
    path: Path
    duration: float
    reel_rate: float = 0.0

    def __post_init__(self) -> None:
        v.positive(f"phase {self.name!r} duration", self.duration, unit="s")
        v.finite(f"phase {self.name!r} reel_rate", self.reel_rate, unit="m/s")


@dataclass(frozen=True)
class SimulationResult:
    """Time series of a closed-loop run (one row per sampling instant).

    Attributes
    ----------
    t : (K,) time [s] at the start of each sample
    q : (K, 3) kite state ``(theta, phi, gamma)`` (heading unwrapped, continuous)
    tau : (K,) virtual-point parameter
    u : (K, 2) applied ``(u_tau, u_gamma)``
    e : (K, 3) path error ``q - q_ref(tau)`` (heading wrapped)
    L : (K,) tether length [m]
    z : (K,) reel rate [m/s]
    s : (K,) kite speed [rad/s]
    phase : (K,) index of the active phase
    success, iterations, solve_time, status, fallback : per-step solver statistics
    terminal_6d, terminal_6e : terminal-constraint values of each solve
    phases : the phase schedule
    wall_time : total wall time of the run [s]
    name : label of the run
    meta : free-form metadata (scenario, seed, configuration)
    """

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    tau: NDArray[np.float64]
    u: NDArray[np.float64]
    e: NDArray[np.float64]
    L: NDArray[np.float64]
    z: NDArray[np.float64]
    s: NDArray[np.float64]
    phase: NDArray[np.int64]
    success: NDArray[np.bool_]
    iterations: NDArray[np.int64]
    solve_time: NDArray[np.float64]
    status: tuple[str, ...]
    fallback: tuple[str, ...]
    terminal_6d: NDArray[np.float64]
    terminal_6e: NDArray[np.float64]
    phases: tuple[Phase, ...]
    wall_time: float
    name: str = "run"
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def dt(self) -> float:
        """Sampling time [s]."""
        return float(self.t[1] - self.t[0]) if self.t.size > 1 else math.nan

    def phase_starts(self) -> NDArray[np.int64]:
        """Sample indices at which a new phase starts (including 0)."""
        return np.concatenate([[0], np.nonzero(np.diff(self.phase) != 0)[0] + 1]).astype(np.int64)

    def to_table(self) -> dict[str, NDArray[Any]]:
        """Columns for CSV export."""
        return {
            "t": self.t,
            "theta": self.q[:, 0],
            "phi": self.q[:, 1],
            "gamma": self.q[:, 2],
            "tau": self.tau,
            "u_tau": self.u[:, 0],
            "u_gamma": self.u[:, 1],
            "e_theta": self.e[:, 0],
            "e_phi": self.e[:, 1],
            "e_gamma": self.e[:, 2],
            "L": self.L,
            "z": self.z,
            "s": self.s,
            "phase": self.phase,
            "success": self.success.astype(int),
            "iterations": self.iterations,
            "solve_time": self.solve_time,
            "terminal_6d": self.terminal_6d,
            "terminal_6e": self.terminal_6e,
        }

    def write_csv(self, path: str | Any) -> None:
        """Write the time series as CSV (one header line)."""
        cols = self.to_table()
        names = list(cols)
        data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names])
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")


def simulate(
    controller: ClosedLoopController,
    q0: ArrayLike,
    phases: Sequence[Phase],
    *,
    wind: WindModel | None = None,
    plant: Plant | None = None,
    tether_length: float | None = None,
    duration: float | None = None,
    name: str = "run",
    meta: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimulationResult:
    """Run the closed loop of ``controller`` and an independent :class:`Plant`.

    Parameters
    ----------
    controller : ClosedLoopController
        An :class:`~kitempfc.control.mpfc.MPFController`, a
        :class:`~kitempfc.control.field_controller.FieldController` or anything with
        the same ``config.dt``, ``kite``, ``reset``, ``set_path`` and ``step``.
        Reset before the run; its sampling time is the simulation's.
    q0 : array_like (3,)
        Initial kite state, inside Q.
    phases : sequence of Phase
        Path and reel-rate schedule, repeated cyclically if ``duration`` exceeds it.
        All paths must belong to the controller's path family. A phase change
        takes effect at the first sample at or after its start time.
    wind : WindModel, optional
        Wind acting on the plant and given to the controller. Default 10 m/s along x.
    plant : Plant, optional
        Default: :class:`Plant` with the controller's kite.
    tether_length : float, optional
        Initial tether length [m]; default the kite's.
    duration : float, optional
        Simulated time [s]; default one pass through ``phases``.
    progress : callable ``(k, K)``, optional
        Called after each sample (for progress bars).
    """
    if not phases:
        raise ConfigurationError("phases must contain at least one Phase")
    q = check_state(q0, name="initial state q0").copy()
    wind_model: WindModel = wind if wind is not None else ConstantWind()
    plant = plant if plant is not None else Plant(controller.kite)
    L = v.positive("tether_length", controller.kite.tether_length if tether_length is None else tether_length, unit="m")
    dt = controller.config.dt
    cycle = float(sum(ph.duration for ph in phases))
    total = cycle if duration is None else v.positive("duration", duration, unit="s")
    n = round(total / dt)
    if n < 1:
        raise ConfigurationError(f"duration {total} s is shorter than one sample dt = {dt} s")
    ends = np.cumsum([ph.duration for ph in phases])
    # phase of every sample, vectorised (the same arithmetic as per sample: t = k dt, t mod cycle)
    t_all: NDArray[np.float64] = np.arange(n, dtype=np.float64) * dt
    phase_idx = np.minimum(np.searchsorted(ends, t_all % cycle + 1e-9 * dt, side="right"), len(phases) - 1)

    controller.reset()
    # preallocated logs (one row per sample); the loop writes scalars into them
    q_log = np.empty((n, 3))
    tau_log = np.empty(n)
    u_log = np.empty((n, 2))
    e_log = np.empty((n, 3))
    L_log = np.empty(n)
    z_log = np.empty(n)
    s_log = np.empty(n)
    success_log = np.empty(n, dtype=bool)
    iter_log = np.empty(n, dtype=np.int64)
    time_log = np.empty(n)
    c6d_log = np.empty(n)
    c6e_log = np.empty(n)
    status: list[str] = []
    fallback: list[str] = []
    E = controller.kite.glide_ratio
    step = controller.step
    plant_step = plant.step
    half_pi = math.pi / 2
    active = -1
    start = time.perf_counter()
    for k in range(n):
        t = k * dt
        idx = int(phase_idx[k])
        ph = phases[idx]
        if idx != active:
            controller.set_path(ph.path)
            active = idx
        wv = np.asarray(wind_model(t), dtype=float)
        z = ph.reel_rate
        res: StepResult = step(q, wind=wv, tether_length=L, reel_rate=z)
        th, phi, ga = float(q[0]), float(q[1]), float(q[2])
        q_log[k] = q
        tau_log[k] = res.tau
        u_log[k] = res.u
        e_log[k] = res.error
        L_log[k] = L
        z_log[k] = z
        s_log[k] = speed((th, phi, ga), (float(wv[0]), float(wv[1])), E, L, z)
        success_log[k] = res.success
        iter_log[k] = res.iterations
        time_log[k] = res.solve_time
        status.append(res.status)
        fallback.append(res.fallback)
        c6d_log[k] = res.terminal_6d
        c6e_log[k] = res.terminal_6e
        q, L = plant_step(q, float(res.u[1]), wind=wv, tether_length=L, reel_rate=z, dt=dt)
        th, phi, ga = float(q[0]), float(q[1]), float(q[2])
        if not (math.isfinite(ga) and 0.0 <= th < half_pi and abs(phi) < half_pi and L > 0):
            raise StateError(
                f"the plant left the state space Q at t = {t + dt:.3f} s (q = {q}, L = {L:.3f} m); the run is stopped"
            )
        if progress is not None:
            progress(k + 1, n)
    wall = time.perf_counter() - start
    return SimulationResult(
        t=t_all,
        q=q_log,
        tau=tau_log,
        u=u_log,
        e=e_log,
        L=L_log,
        z=z_log,
        s=s_log,
        phase=phase_idx.astype(np.int64),
        success=success_log,
        iterations=iter_log,
        solve_time=time_log,
        status=tuple(status),
        fallback=tuple(fallback),
        terminal_6d=c6d_log,
        terminal_6e=c6e_log,
        phases=tuple(phases),
        wall_time=wall,
        name=name,
        meta=dict(meta or {}),
    )


def path_reference_error(result: SimulationResult, path_of_sample: Callable[[int], Path]) -> NDArray[np.float64]:
    """Recompute ``e`` from the recorded ``q`` and ``tau`` (checks / plotting)."""
    out = np.empty_like(result.q)
    for k in range(result.t.size):
        out[k] = path_error(result.q[k], path_of_sample(k).reference(result.tau[k]))
    return out
