r"""Loader of the Kitepower / TU Delft flight data of 8 October 2019 (per-cycle CSV files).

The data set (``awegroup/Flightdata08102019``, M. Schelbergen, R. Schmehl, B. Buchholz,
J. Breuer, J. Peschel; CC BY 4.0) holds one CSV file per pumping cycle, 10 Hz. This module maps
its columns to the library's conventions (``docs/conventions.md``; the mapping and its checks are
in ``docs/flight-data.md``):

* elevation ``theta = kite_elevation`` [rad];
* azimuth ``phi = kite_azimuth`` [rad], from the downwind direction (the x axis of the data set's
  wind reference frame, whose upwind direction is ``est_upwind_direction``), positive clockwise
  seen from above. The library's y axis therefore points 90 deg clockwise of downwind (to the
  right, looking downwind); the model on the sphere does not depend on the handedness;
* heading ``gamma = wrap(-kite_course)`` [rad] in ``(-pi, pi]``: ``kite_course`` is measured
  from the local up direction, clockwise seen from outside the sphere, which is the direction of
  decreasing ``kite_azimuth``;
* tether length ``L = kite_distance`` [m], reel rate ``z = ground_tether_reelout_speed`` [m/s]
  (positive = reel-out).

Units converted on loading: ``ground_tether_force`` is in kg (force) and becomes N
(times g0 = 9.80665 m/s^2); the steering and depower columns are in percent (steering: of the
range in one direction) and become fractions; ``ground_upwind_direction`` is in degrees,
``est_upwind_direction`` in radians (the data set's README says degrees; the values, about 4.7,
are radians).
"""

from __future__ import annotations

import csv
import gzip
import io
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path as FsPath
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from ..errors import DataError
from ..system.model import wrap_angle
from .flight import DataQuality, Flight, FlightCycle, FlightPhase

__all__ = [
    "G0",
    "REQUIRED_COLUMNS",
    "DataQuality",
    "Flight",
    "FlightCycle",
    "FlightPhase",
    "MappingCheck",
    "check_mapping",
    "load_cycle",
    "load_flight",
    "sample_path",
]

#: Standard gravity [m/s^2] (kg-force to N).
G0 = 9.80665

#: Columns the loader reads; a file lacking any of them raises :class:`~kitempfc.errors.DataError`.
REQUIRED_COLUMNS: tuple[str, ...] = (
    "time",
    "airspeed_apparent_windspeed",
    "kite_0_vx",
    "kite_0_vy",
    "kite_0_vz",
    "ground_upwind_direction",
    "ground_wind_velocity",
    "ground_tether_reelout_speed",
    "ground_tether_force",
    "est_upwind_direction",
    "kite_pos_east",
    "kite_pos_north",
    "kite_height",
    "kite_elevation",
    "kite_azimuth",
    "kite_distance",
    "kite_course",
    "kite_actual_steering",
    "kite_actual_depower",
    "kite_set_steering",
    "kite_set_depower",
    "phase",
    "pattern_section",
)

_A = TypeVar("_A", bound=np.ndarray)
_CYCLE_RE = re.compile(r"_(\d+)\.csv(?:\.gz)?$")
_GLOBS = ("*.csv", "*.csv.gz")


_PHASE_OF_INDEX = {
    0: FlightPhase.TRANSITION,
    1: FlightPhase.TRACTION,
    2: FlightPhase.TRACTION,
    3: FlightPhase.TRANSITION,
    4: FlightPhase.RETRACTION,
    5: FlightPhase.TRANSITION,
}


def sample_path() -> FsPath:
    """Directory of the trimmed sample shipped with the library (two cycles, with SOURCE.md and LICENSE.md)."""
    return FsPath(str(resources.files("kitempfc.data") / "sample"))


def _read_table(path: FsPath) -> tuple[list[str], list[list[str]]]:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"cannot read flight-data file {path}: {exc}") from exc
    if path.suffix == ".gz":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise DataError(f"{path}: not a valid gzip file: {exc}") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not UTF-8 text: {exc}") from exc
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise DataError(f"{path}: empty file, expected a header row and data rows")
    header = [h.strip() for h in rows[0]]
    body = [r for r in rows[1:] if r]
    if not body:
        raise DataError(f"{path}: no data rows after the header")
    for k, r in enumerate(body):
        if len(r) != len(header):
            raise DataError(f"{path}: row {k + 2} has {len(r)} fields, the header has {len(header)}")
    return header, body


def _column(path: FsPath, name: str, values: Sequence[str]) -> NDArray[np.float64]:
    out = np.empty(len(values))
    for k, s in enumerate(values):
        s = s.strip()
        if s == "" or s.lower() == "nan":
            out[k] = np.nan
            continue
        try:
            out[k] = float(s)
        except ValueError:
            raise DataError(f"{path}: column {name!r}, row {k + 2}: {s!r} is not a number") from None
    return out


def _update_interval(t: NDArray[np.float64], x: NDArray[np.float64]) -> float:
    changes = np.flatnonzero(np.diff(x) != 0) + 1
    if changes.size < 2:
        return math.nan
    return float(np.median(np.diff(t[changes])))


def load_cycle(path: str | FsPath, *, cycle_id: int | None = None) -> FlightCycle:
    """Read one cycle file (``.csv`` or ``.csv.gz``) of the data set and map it to the library's conventions.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    cycle_id : int, optional
        Cycle number; by default taken from the file name (``20191008_0007.csv`` is cycle 7).

    Raises
    ------
    DataError
        If the file cannot be read, lacks any of :data:`REQUIRED_COLUMNS` (all missing ones are
        named), holds a non-numeric value in a numeric column, has non-increasing time stamps,
        NaN in a required column, or an unknown ``phase`` code.
    """
    path = FsPath(path)
    cycle_id = _cycle_number(path) if cycle_id is None else cycle_id
    col, nan_counts = _read_columns(path)
    time = col["time"]
    t, dt, gaps = _time_base(path, time)
    phase_index = col["phase"].astype(int)
    unknown = sorted(set(phase_index.tolist()) - set(_PHASE_OF_INDEX))
    if unknown or np.any(col["phase"] != phase_index):
        raise DataError(f"{path}: column 'phase' must hold integers 0-5, found {unknown or 'non-integers'}")
    phase = np.array([_PHASE_OF_INDEX[int(p)] for p in phase_index], dtype=np.int8)

    theta = col["kite_elevation"]
    phi = col["kite_azimuth"]
    L = col["kite_distance"]
    ref = col["est_upwind_direction"]  # radians
    upwind = np.deg2rad(col["ground_upwind_direction"])
    wind_speed = col["ground_wind_velocity"]
    # ground wind: blows towards upwind + pi; library x is towards ref + pi, y 90 deg clockwise of x
    rel = upwind - ref
    wind = np.column_stack([wind_speed * np.cos(rel), wind_speed * np.sin(rel)])
    v_n, v_e, v_r = _sphere_velocity(col, theta, phi, ref)

    quality = DataQuality(
        n_samples=int(t.size),
        duration=float(t[-1]),
        sample_interval=dt,
        gaps=gaps,
        nan_counts=nan_counts,
        wind_update_interval=_update_interval(t, wind_speed),
        wind_direction_update_interval=_update_interval(t, upwind),
    )
    return FlightCycle(
        cycle_id=int(cycle_id),
        source=str(path),
        t0_unix=float(time[0]),
        t=_read_only(t),
        theta=_read_only(theta),
        phi=_read_only(phi),
        gamma=_read_only(np.asarray(wrap_angle(-col["kite_course"]), dtype=float)),
        tether_length=_read_only(L),
        reel_rate=_read_only(col["ground_tether_reelout_speed"]),
        theta_dot=_read_only(v_n / L),
        phi_dot=_read_only(v_e / (L * np.cos(theta))),
        kite_speed=_read_only(np.hypot(v_n, v_e)),
        radial_speed=_read_only(v_r),
        airspeed=_read_only(col["airspeed_apparent_windspeed"]),
        steering_set=_read_only(col["kite_set_steering"] / 100.0),
        steering_actual=_read_only(col["kite_actual_steering"] / 100.0),
        depower_set=_read_only(col["kite_set_depower"] / 100.0),
        depower_actual=_read_only(col["kite_actual_depower"] / 100.0),
        tether_force=_read_only(col["ground_tether_force"] * G0),
        wind_speed=_read_only(wind_speed),
        wind_upwind_direction=_read_only(upwind),
        reference_upwind_direction=_read_only(ref),
        wind=_read_only(wind),
        height=_read_only(col["kite_height"]),
        phase=_read_only(phase),
        phase_index=_read_only(phase_index.astype(np.int8)),
        pattern_section=_read_only(col["pattern_section"].astype(np.int8)),
        quality=quality,
    )


def _read_only(a: _A) -> _A:
    """``a``, made read-only."""
    a.setflags(write=False)
    return a


def _cycle_number(path: FsPath) -> int:
    """The cycle number in a file name ``..._NNNN.csv[.gz]``."""
    m = _CYCLE_RE.search(path.name)
    if m is None:
        raise DataError(
            f"{path}: cannot take the cycle number from the file name (expected '..._NNNN.csv'); pass cycle_id"
        )
    return int(m.group(1))


def _read_columns(path: FsPath) -> tuple[dict[str, NDArray[np.float64]], dict[str, int]]:
    """The :data:`REQUIRED_COLUMNS` of a cycle file as numbers, and the NaN or empty values per column."""
    header, body = _read_table(path)
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise DataError(f"{path}: missing required column(s) {', '.join(missing)}")
    index = {h: i for i, h in enumerate(header)}
    nan_counts: dict[str, int] = {}
    for h, i in index.items():
        cnt = sum(1 for r in body if r[i].strip() in ("", "nan", "NaN"))
        if cnt:
            nan_counts[h] = cnt
    col = {c: _column(path, c, [r[index[c]] for r in body]) for c in REQUIRED_COLUMNS}
    bad = [c for c in REQUIRED_COLUMNS if nan_counts.get(c)]
    if bad:
        detail = ", ".join(f"{c} ({nan_counts[c]})" for c in bad)
        raise DataError(f"{path}: NaN or empty values in required column(s) {detail}; all must be numbers")
    return col, nan_counts


def _time_base(
    path: FsPath, time: NDArray[np.float64]
) -> tuple[NDArray[np.float64], float, tuple[tuple[float, float], ...]]:
    """Time [s] from the first sample, the sample interval [s] and the gaps ``(time, length)`` [s]."""
    steps = np.diff(time)
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0])
        raise DataError(f"{path}: time must increase strictly; row {k + 3} has time {time[k + 1]!r} after {time[k]!r}")
    t = np.round(time - time[0], 6)  # the stamps are float32-like; microseconds are exact enough
    dt = round(float(np.median(np.diff(t))), 6) if steps.size else math.nan
    gap_idx = np.flatnonzero(steps > 1.5 * dt) if steps.size else np.array([], dtype=int)
    gaps = tuple((float(t[k + 1]), float(steps[k])) for k in gap_idx)
    return t, dt, gaps


def _sphere_velocity(
    col: dict[str, NDArray[np.float64]], theta: NDArray[np.float64], phi: NDArray[np.float64], ref: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The kite's velocity [m/s] towards the zenith, towards increasing ``phi`` and radially outwards.

    ``kite_0`` velocity (NED) in east/north/up, projected on the local frame of the sphere.
    """
    v_enu = np.column_stack([col["kite_0_vy"], col["kite_0_vx"], -col["kite_0_vz"]])
    bearing = ref + math.pi + phi  # clockwise from north, of the kite seen from the ground station
    st, ct = np.sin(theta), np.cos(theta)
    sb, cb = np.sin(bearing), np.cos(bearing)
    e_north = np.column_stack([-st * sb, -st * cb, ct])  # towards the zenith
    e_east = np.column_stack([cb, -sb, np.zeros_like(sb)])  # towards increasing phi (clockwise)
    e_r = np.column_stack([ct * sb, ct * cb, st])
    return np.sum(v_enu * e_north, axis=1), np.sum(v_enu * e_east, axis=1), np.sum(v_enu * e_r, axis=1)


def load_flight(source: str | FsPath | Iterable[str | FsPath]) -> Flight:
    """Load several cycles: a directory (all ``*.csv`` / ``*.csv.gz`` files with a cycle number) or a list of files.

    Cycles are sorted by cycle number. Raises :class:`~kitempfc.errors.DataError` if the
    directory holds no cycle file, a path does not exist, or two files carry the same cycle number.
    """
    if isinstance(source, (str, FsPath)):
        p = FsPath(source)
        if p.is_dir():
            files = sorted({f for g in _GLOBS for f in p.glob(g) if _CYCLE_RE.search(f.name)})
            if not files:
                raise DataError(f"{p}: no cycle files (expected names like 20191008_0001.csv or .csv.gz)")
        elif p.exists():
            files = [p]
        else:
            raise DataError(f"flight-data path {p} does not exist")
    else:
        files = [FsPath(f) for f in source]
        if not files:
            raise DataError("no flight-data files given")
    cycles = sorted((load_cycle(f) for f in files), key=lambda c: c.cycle_id)
    ids = [c.cycle_id for c in cycles]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise DataError(f"cycle number(s) {dup} appear in more than one file: {[str(f) for f in files]}")
    return Flight(tuple(cycles))


@dataclass(frozen=True)
class MappingCheck:
    """Consistency of the mapped heading with the kite's motion (see :func:`check_mapping`).

    Attributes
    ----------
    n_samples : int
        Samples checked.
    course_error_deg : float
        Largest absolute difference [deg] between ``gamma`` and the direction
        ``atan2(phi_dot cos(theta), theta_dot)`` of the ``kite_0`` velocity projected on the sphere.
    direction_error_median_deg : float
        Median absolute difference [deg] between ``gamma`` and the direction of the finite
        differences ``(d theta/dt, cos(theta) d phi/dt)`` of the logged elevation and azimuth.
    theta_sign_agreement, phi_sign_agreement : float
        Fraction of samples where ``d theta/dt`` has the sign of ``cos(gamma)`` and
        ``cos(theta) d phi/dt`` the sign of ``sin(gamma)`` (finite differences).
    theta_sign_agreement_clear, phi_sign_agreement_clear : float
        The same over the samples where the predicted component is clear of zero
        (``|cos(gamma)| > 0.1``, resp. ``|sin(gamma)| > 0.1``).
    """

    n_samples: int
    course_error_deg: float
    direction_error_median_deg: float
    theta_sign_agreement: float
    phi_sign_agreement: float
    theta_sign_agreement_clear: float
    phi_sign_agreement_clear: float

    def to_dict(self) -> dict[str, float | int]:
        """JSON-ready dictionary."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def check_mapping(cycles: Iterable[FlightCycle], phase: str | FlightPhase = "traction") -> MappingCheck:
    r"""Check the mapped heading against the motion, in sign and direction.

    :math:`\dot\vartheta = s\cos\gamma` and :math:`\dot\varphi\cos\vartheta = s\sin\gamma`.

    The derivatives are central finite differences of the logged ``kite_elevation`` and
    ``kite_azimuth`` (independent of the ``kite_0`` velocity that ``kite_course`` is computed
    from), over the samples of ``phase`` ("all" for every sample).
    """
    course, direction, ts, ps, tc, pc = [], [], [], [], [], []
    for c in cycles:
        m = c.mask(phase)
        gv = np.arctan2(c.phi_dot * np.cos(c.theta), c.theta_dot)
        course.append(np.abs(wrap_angle(gv - c.gamma))[m])
        td = np.gradient(c.theta, c.t)
        pd = np.gradient(c.phi, c.t) * np.cos(c.theta)
        direction.append(np.abs(wrap_angle(np.arctan2(pd, td) - c.gamma))[m])
        cg, sg = np.cos(c.gamma), np.sin(c.gamma)
        ts.append((np.sign(td) == np.sign(cg))[m])
        ps.append((np.sign(pd) == np.sign(sg))[m])
        tc.append((np.sign(td) == np.sign(cg))[m & (np.abs(cg) > 0.1)])
        pc.append((np.sign(pd) == np.sign(sg))[m & (np.abs(sg) > 0.1)])
    if not course or sum(a.size for a in course) == 0:
        raise DataError(f"no samples of phase {phase!r} to check")
    cat = np.concatenate
    return MappingCheck(
        n_samples=int(cat(course).size),
        course_error_deg=float(np.degrees(np.max(cat(course)))),
        direction_error_median_deg=float(np.degrees(np.median(cat(direction)))),
        theta_sign_agreement=float(np.mean(cat(ts))),
        phi_sign_agreement=float(np.mean(cat(ps))),
        theta_sign_agreement_clear=float(np.mean(cat(tc))),
        phi_sign_agreement_clear=float(np.mean(cat(pc))),
    )
