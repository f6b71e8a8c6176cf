r"""Bring your own kite: the dynamic steering model identified from a logged flight (``kitempfc identify-model``).

A log (:class:`ControlLog`) is the simulator's CSV of any plant (:meth:`SimulationResult.write_csv
<kitempfc.sim.results.SimulationResult.write_csv>`: the state, the reel rate, the wind at the kite,
the command, the kite speed and the actual steering) or a phase of a cycle of the flight-data loader
(:class:`~kitempfc.data.flight.FlightCycle`, the wind at the kite estimated from the Pitot tube). From it
:func:`identify_model` fits what the controller predicts with (:class:`IdentifiedModel`):

* **the input chain**: the dead time ``d`` of the set steering and the lag ``T_delta`` of the actual
  steering behind it, by a grid search of ``d`` (the log's steps) and ``T_delta`` (0.05 s steps) on the
  RMS error of the lagged, delayed set steering against the actual one; the range ``delta_max`` and the
  rate limit as the largest ``|delta|`` and the 99.9th percentile of ``|d delta / dt|`` where the log
  shows them (the delayed set steering asked for more in at least 1 % of the samples), else those of
  the starting model (a controller that stayed inside the bounds does not reveal them);
* **the turn and speed laws** of :class:`~kitempfc.ocp.dynamic_steering.DynamicSteeringModel`
  (``c_1, c_0, c_2, ell, k_g, k_t``, and the glide ratio ``E`` unless it is given) by least squares on
  the error of 1 s predictions of the position and course from the logged states, driven by the logged
  actual steering and wind (an output-error fit: what the controller needs is the prediction over its
  dead time, not the derivatives).

:class:`IdentifiedModel` is written and read as JSON and gives the controller's problem
(:meth:`IdentifiedModel.config`) and kite (:meth:`IdentifiedModel.kite`). Scores: the 1 s position
error of the predictions with the starting model and with the fitted one [mrad].
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from ..errors import ConfigurationError, DataError
from ..ocp import MPFCConfig
from ..ocp.dynamic_steering import GRAVITY, DynamicSteeringModel
from ..system.model import KiteParameters, wind_components, wrap_angle

__all__ = ["ControlLog", "IdentifiedModel", "add_arguments", "identify_model", "run"]

FloatArray = NDArray[np.float64]
#: The dynamic model's fields the output-error fit sets.
FITTED = ("turn_gain", "turn_offset", "gravity_gain", "speed_length", "gravity_speed_gain", "turn_drag")
_SCALE = np.array([0.02, 0.002, 0.1, 5.0, 0.2, 0.05, 0.5])
_LOW = np.array([0.02, -0.05, -2.0, 3.0, 0.0, 0.0, 1.0])
_HIGH = np.array([0.6, 0.05, 2.0, 300.0, 3.0, 1.0, 12.0])


@dataclass(frozen=True)
class ControlLog:
    """The samples of a logged flight an identification needs (equally spaced, SI units, NaN where missing).

    Attributes
    ----------
    t : (n,) time [s]
    q : (n, 3) ``(theta, phi, gamma)`` [rad]
    L : (n,) tether length [m]
    z : (n,) reel rate [m/s]
    wind : (n, 2) horizontal wind ``(v_x, v_y)`` at the kite [m/s]
    kite_speed : (n,) kite speed over the ground [m/s]
    steering_set : (n,) the set steering commanded [-]
    steering : (n,) the actual steering [-]
    source : where the log came from
    """

    t: FloatArray
    q: FloatArray
    L: FloatArray
    z: FloatArray
    wind: FloatArray
    kite_speed: FloatArray
    steering_set: FloatArray
    steering: FloatArray
    source: str = ""

    def __post_init__(self) -> None:
        n = self.t.size
        if n < 50:
            raise DataError(f"a log needs at least 50 samples to identify a model from, got {n} ({self.source})")
        shapes: dict[str, tuple[int, ...]] = {"q": (n, 3), "wind": (n, 2)}
        for name in ("L", "z", "kite_speed", "steering_set", "steering"):
            shapes[name] = (n,)
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise DataError(f"log column {name} has shape {getattr(self, name).shape}, expected {shape}")
        steps = np.diff(self.t)
        if not (np.all(np.isfinite(steps)) and np.all(steps > 0) and np.ptp(steps) < 1e-6 * max(steps[0], 1e-9)):
            raise DataError(f"the log's times must be equally spaced and increasing ({self.source})")
        for name in ("q", "L", "z", "wind", "kite_speed", "steering_set"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise DataError(f"log column {name} has non-finite values ({self.source}); needed for the fit")

    @property
    def dt(self) -> float:
        """Sample time [s]."""
        return float(self.t[1] - self.t[0])

    @classmethod
    def from_csv(cls, path: str | FsPath) -> ControlLog:
        """The simulator's CSV (:meth:`SimulationResult.write_csv`); the command ``u_gamma`` is the set steering.

        Needs the columns ``t, theta, phi, gamma, L, z, wind_x, wind_y, u_gamma, kite_speed`` (and
        ``steering``, the actual steering, when the plant reports it).
        """
        p = FsPath(path)
        try:
            with open(p, newline="", encoding="utf-8") as fh:
                rows = list(csv.DictReader(fh))
        except OSError as exc:
            raise DataError(f"cannot read the log {str(p)!r}: {exc}") from exc
        if not rows:
            raise DataError(f"the log {str(p)!r} has no rows")
        need = ("t", "theta", "phi", "gamma", "L", "z", "wind_x", "wind_y", "u_gamma", "kite_speed")
        missing = [c for c in need if c not in rows[0]]
        if missing:
            raise DataError(
                f"the log {str(p)!r} lacks the column(s) {missing}: it must be a simulator CSV of a plant that "
                "reports the kite speed, flown by a controller commanding the set steering"
            )

        def col(name: str) -> FloatArray:
            try:
                return np.array([float(r[name]) if r.get(name, "") != "" else math.nan for r in rows])
            except ValueError as exc:
                raise DataError(f"log column {name} of {str(p)!r} is not numeric: {exc}") from exc

        q = np.column_stack([col("theta"), col("phi"), col("gamma")])
        steering = col("steering") if "steering" in rows[0] else np.full(len(rows), math.nan)
        # the plant's outputs are after each step: shift them to the start of the next row
        vk = np.r_[col("kite_speed")[0], col("kite_speed")[:-1]]
        steering = np.r_[steering[0], steering[:-1]]
        wind = np.column_stack([col("wind_x"), col("wind_y")])
        return cls(col("t"), q, col("L"), col("z"), wind, vk, col("u_gamma"), steering, source=str(p))

    @classmethod
    def from_cycle(cls, cycle: Any, phase: str = "traction") -> ControlLog:
        """A phase of a cycle of the flight-data loader; the wind at the kite from the Pitot airspeed and the
        kite's velocity (:func:`kitempfc.data.laws.kite_wind`), the longest stretch of valid samples."""
        from ..data.laws import kite_wind

        mask = np.asarray(getattr(cycle, phase), dtype=bool)
        wind = np.asarray(kite_wind(cycle), dtype=float)
        cols = [cycle.q, wind, cycle.kite_speed, cycle.steering_set, cycle.tether_length, cycle.reel_rate]
        ok = mask & np.all(
            np.isfinite(np.column_stack([np.asarray(c, dtype=float).reshape(mask.size, -1) for c in cols])), axis=1
        )
        idx = _longest_run(ok)
        if idx.size < 50:
            raise DataError(f"cycle {cycle.cycle_id}: fewer than 50 valid {phase} samples in a row")
        sl = slice(int(idx[0]), int(idx[-1]) + 1)
        return cls(
            t=np.asarray(cycle.t[sl], dtype=float),
            q=np.asarray(cycle.q[sl], dtype=float),
            L=np.asarray(cycle.tether_length[sl], dtype=float),
            z=np.asarray(cycle.reel_rate[sl], dtype=float),
            wind=wind[sl],
            kite_speed=np.asarray(cycle.kite_speed[sl], dtype=float),
            steering_set=np.asarray(cycle.steering_set[sl], dtype=float),
            steering=np.asarray(cycle.steering_actual[sl], dtype=float),
            source=f"{cycle.source} ({phase})",
        )


def _longest_run(ok: NDArray[np.bool_]) -> NDArray[np.intp]:
    """Indices of the longest run of True in ``ok``."""
    best, start, out = 0, None, np.zeros(0, dtype=np.intp)
    for i, flag in enumerate([*ok.tolist(), False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            if i - start > best:
                best, out = i - start, np.arange(start, i)
            start = None
    return out


@dataclass(frozen=True)
class IdentifiedModel:
    """The controller's model of a kite, identified from a log (JSON: :meth:`to_json`, :meth:`from_json`).

    Attributes
    ----------
    model : DynamicSteeringModel
    dead_time : float
        Dead time [s] of the set steering.
    glide_ratio : float
        ``E`` [-] of the speed law.
    scores : dict
        ``position_error_start_mrad``, ``position_error_mrad``: RMS position error of the 1 s predictions with
        the starting and the fitted model; ``steering_rmse``: RMS error of the input chain's fit [-].
    source : str
    """

    model: DynamicSteeringModel
    dead_time: float
    glide_ratio: float
    scores: dict[str, float] = dataclasses.field(default_factory=dict, compare=False)
    source: str = ""

    def config(self, base: MPFCConfig) -> MPFCConfig:
        """``base`` predicting with this model; the dead time rounded to ``base.dt`` (at most the horizon),
        enough RK4 steps per sample for the identified lag (:meth:`DynamicSteeringModel.check_config`)."""
        d = min(round(self.dead_time / base.dt), base.horizon)
        steps = max(base.rk4_steps, math.ceil(base.dt / (2.0 * self.model.time_constant) - 1e-9))
        return base.replace(model=self.model, dead_time=d * base.dt, rk4_steps=steps)

    def kite(self, tether_length: float) -> KiteParameters:
        """The controller's kite: the identified glide ratio at ``tether_length`` [m]."""
        return KiteParameters(glide_ratio=self.glide_ratio, tether_length=tether_length)

    def to_json(self) -> str:
        """The model as JSON text."""
        data = {
            "model": {f.name: getattr(self.model, f.name) for f in dataclasses.fields(self.model)},
            "dead_time": self.dead_time,
            "glide_ratio": self.glide_ratio,
            "scores": self.scores,
            "source": self.source,
        }
        return json.dumps(data, indent=2, default=lambda x: "inf" if x == math.inf else x)

    @classmethod
    def from_json(cls, text: str) -> IdentifiedModel:
        """Read :meth:`to_json`'s text (the model's fields validated again)."""
        try:
            data = json.loads(text)
            fields = {k: (math.inf if v == "inf" else v) for k, v in dict(data["model"]).items()}
            model = DynamicSteeringModel(**fields)
            return cls(
                model=model,
                dead_time=float(data["dead_time"]),
                glide_ratio=float(data["glide_ratio"]),
                scores={k: float(v) for k, v in dict(data.get("scores", {})).items()},
                source=str(data.get("source", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigurationError(f"not an identified model (kitempfc identify-model's JSON): {exc}") from exc


# ------------------------------------------------------------------------------------------ the fit
def _lagged(dset: FloatArray, dt: float, d: int, T: float) -> FloatArray:
    """The set steering delayed by ``d`` samples and lagged with ``T`` [s] (exact for a held input)."""
    shifted = np.r_[np.full(d, dset[0]), dset[: dset.size - d]] if d else dset
    a = 1.0 if T <= 0 else -math.expm1(-dt / T)
    out = np.empty_like(shifted)
    x = float(shifted[0])
    for i, u in enumerate(shifted):
        out[i] = x
        x += a * (float(u) - x)
    return out


def _input_chain(log: ControlLog, max_dead_time: float = 2.0) -> tuple[int, float, float]:
    """``(d samples, T [s], rmse)`` of the delayed, lagged set steering against the actual steering."""
    actual = log.steering
    ok = np.isfinite(actual)
    if ok.sum() < 50:
        raise DataError(f"the log has no actual steering to fit the dead time and lag on ({log.source})")
    best = (0, 0.0, math.inf)
    for d in range(round(max_dead_time / log.dt) + 1):
        for T in np.arange(0.0, 1.0001, 0.05):
            err = _lagged(log.steering_set, log.dt, d, float(T))[ok] - actual[ok]
            rmse = float(np.sqrt(np.mean(err * err)))
            if rmse < best[2] - 1e-12:
                best = (d, float(T), rmse)
    return best


#: Share of the samples in which the delayed set steering must exceed what the actual steering reached
#: for the log to show a bound (a saturation or a rate limit).
_BOUND_SHARE = 0.01


def _actuator_bounds(log: ControlLog, steer: FloatArray, d: int, base: DynamicSteeringModel) -> tuple[float, float]:
    """``(delta_max, rate_max)`` the log shows: the largest actual steering [-] and its rate [1/s] where the
    set steering, delayed, asked for more in at least 1 % of the samples; otherwise (a log whose
    controller stayed inside the bounds) ``base``'s, but at least what the log reached."""
    dt = log.dt
    wanted = _lagged(log.steering_set, dt, d, 0.0)
    reached = float(np.max(np.abs(steer)))
    saturated = np.mean(np.abs(wanted) > 1.05 * reached) >= _BOUND_SHARE
    delta_max = min(max(reached if saturated else max(base.delta_max, reached), 0.01), 1.0)
    rate = float(np.percentile(np.abs(np.diff(steer)) / dt, 99.9))
    limited = np.mean(np.abs(np.diff(wanted)) / dt > 1.1 * rate) >= _BOUND_SHARE
    rate_max = max(rate if limited else max(base.rate_max, rate), 1e-3)
    return float(delta_max), float(rate_max)


def _predict(log: ControlLog, steer: FloatArray, k0: int, n: int, p: FloatArray) -> tuple[FloatArray, float]:
    """The model's state after ``n`` steps from the logged state at ``k0`` and its course."""
    c1, c0, c2, ell, kg, kt, E = p
    q, w, L, z = log.q, log.wind, log.L, log.z
    th, ph = float(q[k0, 0]), float(q[k0, 1])
    wn, we, _ = wind_components(th, ph, (float(w[k0, 0]), float(w[k0, 1])))
    vk = float(log.kite_speed[k0])
    a_n, a_e = vk * math.cos(q[k0, 2]) - wn, vk * math.sin(q[k0, 2]) - we
    x = np.array([th, ph, math.atan2(a_e, a_n), math.hypot(a_n, a_e)])
    dt = log.dt

    def rhs(xx: FloatArray, i: int, delta: float) -> FloatArray:
        theta, phi, chi, u = xx
        w_n, w_e, w_r = wind_components(theta, phi, (float(w[i, 0]), float(w[i, 1])))
        W = w_r - z[i]
        va = math.sqrt(u * u + W * W)
        chid = c1 * va * delta + c0 * va + c2 * GRAVITY * math.cos(theta) * math.sin(chi) / max(u, 3.0)
        ud = (E * W - u) * va / ell - kg * GRAVITY * math.cos(theta) * math.cos(chi) - kt * (u * chid) ** 2 / va
        return np.array(
            [(w_n + u * math.cos(chi)) / L[i], (w_e + u * math.sin(chi)) / (L[i] * math.cos(theta)), chid, ud]
        )

    for j in range(n):
        i = k0 + j
        delta = 0.5 * (float(steer[i]) + float(steer[i + 1]))
        k1 = rhs(x, i, delta)
        k2 = rhs(x + dt / 2 * k1, i, delta)
        k3 = rhs(x + dt / 2 * k2, i, delta)
        k4 = rhs(x + dt * k3, i, delta)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[3] = max(x[3], 0.5)
    i = k0 + n
    wn, we, _ = wind_components(float(x[0]), float(x[1]), (float(w[i, 0]), float(w[i, 1])))
    gamma = math.atan2(we + x[3] * math.sin(x[2]), wn + x[3] * math.cos(x[2]))
    return x, gamma


def _residuals(p: FloatArray, log: ControlLog, steer: FloatArray, starts: FloatArray, n: int) -> FloatArray:
    out = np.empty(3 * starts.size)
    q = log.q
    for j, k0 in enumerate(starts):
        x, gamma = _predict(log, steer, int(k0), n, p)
        i = int(k0) + n
        out[3 * j] = x[0] - q[i, 0]
        out[3 * j + 1] = (x[1] - q[i, 1]) * math.cos(q[i, 0])
        out[3 * j + 2] = 0.05 * wrap_angle(gamma - q[i, 2])  # 1 rad of course weighs as 50 mrad of position
    return out


def _position_rms(r: FloatArray) -> float:
    rr = r.reshape(-1, 3)[:, :2]
    return 1e3 * float(np.sqrt(np.mean(np.sum(rr * rr, axis=1))))


def identify_model(
    log: ControlLog,
    *,
    start: DynamicSteeringModel | None = None,
    glide_ratio: float | None = None,
    horizon: float = 1.0,
    windows: int = 200,
) -> IdentifiedModel:
    """Fit the dynamic steering model, its dead time and lag to ``log`` (see the module docstring).

    Parameters
    ----------
    log : ControlLog
    start : DynamicSteeringModel, optional
        The starting point of the fit (default: the V3's); its soft speed floor and steering-rate
        cost are kept.
    glide_ratio : float, optional
        ``E`` [-] when known (default: fitted with the speed law, starting at 4.19).
    horizon : float
        Length [s] of the predictions the fit scores (> 0). Default 1 s.
    windows : int
        Number of prediction windows, spread over the log (>= 10). Default 200.
    """
    base = start if start is not None else DynamicSteeringModel()
    dt = log.dt
    n = max(1, round(horizon / dt))
    d, T, rmse = _input_chain(log)
    steer = log.steering if np.all(np.isfinite(log.steering)) else _lagged(log.steering_set, dt, d, T)
    last = log.t.size - n - 2
    if last < 10:
        raise DataError(f"the log is shorter than the prediction horizon {horizon} s ({log.source})")
    starts = np.unique(np.linspace(5, last, max(10, int(windows))).astype(int))
    E0 = 4.19 if glide_ratio is None else float(glide_ratio)
    p0 = np.array([*(getattr(base, f) for f in FITTED), E0])
    free = np.ones(7, dtype=bool)
    if glide_ratio is not None:
        free[6] = False

    def res(pf: FloatArray) -> FloatArray:
        p = p0.copy()
        p[free] = pf
        return _residuals(p, log, steer, starts, n)

    r0 = _residuals(p0, log, steer, starts, n)
    fit = least_squares(res, p0[free], x_scale=_SCALE[free], bounds=(_LOW[free], _HIGH[free]), max_nfev=200, xtol=1e-6)
    p = p0.copy()
    p[free] = fit.x
    delta_max, rate_max = _actuator_bounds(log, steer, d, base)
    model = dataclasses.replace(
        base,
        **{f: float(x) for f, x in zip(FITTED, p[:6], strict=True)},
        time_constant=max(T, 0.01),
        delta_max=delta_max,
        rate_max=rate_max,
    )
    scores = {
        "position_error_start_mrad": _position_rms(r0),
        "position_error_mrad": _position_rms(fit.fun),
        "steering_rmse": rmse,
        "windows": float(starts.size),
    }
    return IdentifiedModel(model=model, dead_time=d * dt, glide_ratio=float(p[6]), scores=scores, source=log.source)


# -------------------------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command's options."""
    parser.add_argument(
        "log", help="a simulator CSV (kitempfc run ... --out DIR: DIR/<scenario>.csv) or a flight-data cycle CSV"
    )
    parser.add_argument("--out", required=True, metavar="MODEL.json", help="where to write the identified model")
    parser.add_argument(
        "--glide-ratio", type=float, default=None, help="the glide ratio E when known (default: fitted)"
    )
    parser.add_argument("--phase", default="traction", help="the phase of a flight-data cycle (default traction)")
    parser.add_argument(
        "--windows", type=int, default=200, help="number of 1 s prediction windows fitted (>= 10, default 200)"
    )


def run(args: argparse.Namespace) -> int:
    """Identify the model of ``args.log`` and write it to ``args.out``; returns the exit status."""
    path = FsPath(args.log)
    with open(path, encoding="utf-8", errors="replace") as fh:
        header = fh.readline()
    if "theta" in header.split(","):
        log = ControlLog.from_csv(path)
    else:
        from ..data.loader import load_cycle

        log = ControlLog.from_cycle(load_cycle(path), args.phase)
    if args.windows < 10:
        raise ConfigurationError(f"--windows must be >= 10, got {args.windows}")
    ident = identify_model(log, glide_ratio=args.glide_ratio, windows=args.windows)
    FsPath(args.out).write_text(ident.to_json() + "\n", encoding="utf-8")
    s = ident.scores
    print(
        f"{args.out}: dead time {ident.dead_time:g} s, lag {ident.model.time_constant:g} s, rate "
        f"{ident.model.rate_max:.3g} /s, range {ident.model.delta_max:.3g}, c1 {ident.model.turn_gain:.4g} rad/m, "
        f"E {ident.glide_ratio:.3g}; 1 s position error {s['position_error_start_mrad']:.2f} -> "
        f"{s['position_error_mrad']:.2f} mrad"
    )
    return 0
