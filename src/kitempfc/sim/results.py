"""The record of a closed-loop run (:class:`SimulationResult`) and the schedule it flew (:class:`Phase`).

Made by :func:`kitempfc.sim.simulate.simulate`, which re-exports both; see ``docs/simulation.md``.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..control.types import StepEvent
from ..errors import ConfigurationError
from ..system.paths import Path

__all__ = ["PLANT_OUTPUTS", "Phase", "SimulationResult"]


#: The optional outputs of a :class:`~kitempfc.system.plants.PlantState`, logged per step.
PLANT_OUTPUTS = ("kite_speed", "airspeed", "tether_force", "power", "steering")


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
        if not isinstance(self.name, str):
            raise ConfigurationError(f"phase name must be a str, got {self.name!r} ({type(self.name).__name__})")
        if not isinstance(self.path, Path):
            raise ConfigurationError(
                f"phase {self.name!r} path must be a kitempfc.Path (e.g. kitempfc.lemniscate()), "
                f"got {self.path!r} ({type(self.path).__name__})"
            )
        v.positive(f"phase {self.name!r} duration", self.duration, unit="s")
        v.finite(f"phase {self.name!r} reel_rate", self.reel_rate, unit="m/s")


@dataclass(frozen=True)
class SimulationResult:
    """Time series of a closed-loop run (one row per simulator step).

    Attributes
    ----------
    t : (K,) time [s] at the start of each step
    q : (K, 3) true kite state ``(theta, phi, gamma)`` (heading unwrapped, continuous)
    tau : (K,) virtual-point parameter (between controller samples advanced at the held ``u_tau``, or ``tau_rate``)
    u : (K, 2) the controller's command ``(u_tau, u_gamma)``, held between its samples
    e : (K, 3) path error ``q - q_ref(tau)`` of the true state (heading wrapped)
    L : (K,) true tether length [m]
    z : (K,) reel rate [m/s]
    s : (K,) kite speed [rad/s] of the true state in the true wind
    phase : (K,) index of the active phase
    success, iterations, solve_time, status, fallback : solver statistics of the latest controller step
    terminal_6d, terminal_6e : terminal-constraint values of the latest solve
    phases : the phase schedule
    wall_time : total wall time of the run [s]
    name : label of the run
    meta : free-form metadata (scenario, seed, configuration)
    q_measured : (K, 3) the sensor's ``(theta, phi, gamma)`` at the latest controller sample
    q_estimated : (K, 3) the state the controller was given
    wind : (K, 2) true wind [m/s]
    wind_estimated : (K, 2) the wind the controller was given [m/s]
    e_estimated : (K, 3) the controller's own path error (of ``q_estimated``)
    u_gamma_applied : (K,) heading rate the plant received (after the actuator) [rad/s]
    sampled : (K,) whether the controller ran at this step
    kite_speed, airspeed, tether_force, power, steering : (K,) the plant's outputs after each step
        (:class:`~kitempfc.system.plants.PlantState`; NaN where the plant does not model them)
    fallback_path : (K,) index into ``fallback_paths`` of the path the controller flew instead of the
        phase's (a path supervisor's fallback; the path errors ``e`` are then those to the fallback),
        -1 where it flew the phase's path
    fallback_paths : the fallback paths flown
    events : the controller's step events with the time [s] of their step (path inadmissible, fallback
        flown, path restored)

    Statistics, ``q_measured``, ``q_estimated``, ``wind_estimated`` and ``e_estimated``
    are held between controller samples; select the sampled rows with ``sampled``
    (e.g. ``res.solve_time[res.sampled]``). The new fields default to empty
    arrays for results built by hand.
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
    q_measured: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 3)))
    q_estimated: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 3)))
    wind: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 2)))
    wind_estimated: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 2)))
    e_estimated: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 3)))
    u_gamma_applied: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    sampled: NDArray[np.bool_] = field(default_factory=lambda: np.empty(0, dtype=bool))
    kite_speed: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    airspeed: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    tether_force: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    power: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    steering: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    fallback_path: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    fallback_paths: tuple[Path, ...] = ()
    events: tuple[tuple[float, StepEvent], ...] = ()

    @property
    def dt(self) -> float:
        """Simulator step [s]."""
        return float(self.t[1] - self.t[0]) if self.t.size > 1 else math.nan

    def phase_starts(self) -> NDArray[np.int64]:
        """Sample indices at which a new phase starts (including 0)."""
        return np.concatenate([[0], np.nonzero(np.diff(self.phase) != 0)[0] + 1]).astype(np.int64)

    def to_table(self) -> dict[str, NDArray[Any]]:
        """Columns for CSV export (the loop's columns after the original ones, when present).

        The numeric columns come first; the last two, ``status`` and ``fallback``, are
        strings: the solver status of the latest controller step and the fallback that
        gave its input (``""`` when the solution was applied).
        """
        cols: dict[str, NDArray[Any]] = {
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
        if self.sampled.size == self.t.size:
            cols.update(
                {
                    "theta_measured": self.q_measured[:, 0],
                    "phi_measured": self.q_measured[:, 1],
                    "gamma_measured": self.q_measured[:, 2],
                    "theta_estimated": self.q_estimated[:, 0],
                    "phi_estimated": self.q_estimated[:, 1],
                    "gamma_estimated": self.q_estimated[:, 2],
                    "wind_x": self.wind[:, 0],
                    "wind_y": self.wind[:, 1],
                    "wind_estimated_x": self.wind_estimated[:, 0],
                    "wind_estimated_y": self.wind_estimated[:, 1],
                    "u_gamma_applied": self.u_gamma_applied,
                    "sampled": self.sampled.astype(int),
                }
            )
        n = self.t.size
        for name in PLANT_OUTPUTS:  # only the outputs the plant models
            col = getattr(self, name)
            if col.size == n and np.isfinite(col).any():
                cols[name] = col
        if self.fallback_path.size == n and np.any(self.fallback_path >= 0):
            cols["fallback_path"] = self.fallback_path
        cols["status"] = np.array(self.status if len(self.status) == n else [""] * n, dtype=object)
        cols["fallback"] = np.array(self.fallback if len(self.fallback) == n else [""] * n, dtype=object)
        return cols

    def write_csv(self, path: str | os.PathLike[str] | Any) -> None:
        """Write the time series as CSV to a file name or an open text file: one header line, one row per step.

        Numbers are written with ``%.10g``; the text columns ``status`` and ``fallback``
        (last) are quoted where needed (:mod:`csv`, RFC 4180).
        """
        cols = self.to_table()
        names = list(cols)
        text = [n for n in names if cols[n].dtype == object]
        numeric = [n for n in names if cols[n].dtype != object]
        data = np.column_stack([np.asarray(cols[n], dtype=float) for n in numeric])
        cells = np.char.mod("%.10g", data).tolist() if data.size else [[] for _ in range(self.t.size)]
        strings = [[str(x) for x in cols[n]] for n in text]

        def write(fh: Any) -> None:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(numeric + text)
            for i, row in enumerate(cells):
                writer.writerow(row + [col[i] for col in strings])

        if hasattr(path, "write"):
            write(path)
        else:
            with open(path, "w", newline="", encoding="utf-8") as fh:
                write(fh)
