r"""Prediction benchmark: how well each candidate model predicts where the real kite goes.

From every measured state of a phase (every sample whose horizon lies inside the phase), each
model is integrated over a horizon :math:`T` and compared with the measured state at
:math:`t_0 + T`. The models integrate the kinematics on the sphere,

.. math::

   \dot\vartheta = \frac{v_k}{L}\cos\gamma,\qquad
   \dot\varphi\cos\vartheta = \frac{v_k}{L}\sin\gamma,\qquad \dot\gamma = u_\gamma,

and differ in the kite speed :math:`v_k` [m/s] and the heading rate :math:`u_\gamma` [rad/s]
they use (:data:`MODELS`; ``ORACLE`` rows use measurements of the future and bound what a model
of that kind can reach):

* ``paper-full-measured-rate`` (oracle) -- the paper's speed law (identified :math:`E`,
  :math:`\alpha`, the ground wind at :math:`t_0` scaled to the predicted height) along the
  prediction, fed the measured future heading rate;
* ``paper-full`` -- the same speed law with the heading rate of the identified turn-rate law
  driven by the set steering delayed by its dead time :math:`d`;
* ``paper-sampled-measured-rate`` (oracle) -- the measured :math:`v_k(t_0)` held over the
  horizon (the paper's scenario 2a), measured future heading rate;
* ``identified-turn`` -- :math:`v_k(t_0)` and :math:`v_a(t_0)` held, heading rate of the
  identified law on the set steering with its dead time;
* ``controller-side`` -- only what a controller knows at :math:`t_0`: :math:`v_k` extrapolated
  by a straight line fitted to the last ``speed_window_s`` of measured speed (its slope damped
  with time constant ``speed_damping_s``), :math:`v_a` scaled with it, and the identified
  turn-rate law on the set steering delayed by :math:`d` plus its residual at :math:`t_0`
  (from a backward difference of the measured heading) decaying with time constant
  ``residual_decay_s``;
* ``point-mass`` -- the dynamic point-mass kite of :mod:`kitempfc.system.pointmass` (V3 parameters)
  from the measured state, driven by the set steering through the identified steering actuator, the
  wind at the kite estimated from the Pitot airspeed over the last ``point_mass_wind_window_s`` and the
  reel rate at :math:`t_0` (:mod:`kitempfc.data.pointmass_predict`);
* ``constant-velocity`` -- the measured :math:`(\dot\vartheta, \dot\varphi)` at :math:`t_0`
  held (heading: the direction of that velocity at the predicted position);
* ``true-speed-floor`` (oracle) -- the measured future :math:`v_k`, :math:`L` and heading rate.

The steering that enters the turn-rate law at time :math:`t` is the set steering at
:math:`t - d`. Over a horizon :math:`T \le d` it was commanded before :math:`t_0`; for
:math:`T > d` the law also uses the set steering logged after :math:`t_0`, which in closed loop
is the steering the controller itself commands -- a known input, not a measurement of the
future. Every model other than the oracles extrapolates the tether length as
:math:`L(t_0) + z(t_0)(t - t_0)`.

Errors: the position error is the angle between the predicted and the measured unit vectors
:math:`p = (\cos\vartheta\cos\varphi, \cos\vartheta\sin\varphi, \sin\vartheta)` [rad], and that
angle times the measured :math:`L(t_0 + T)` [m]; the heading error is
:math:`\gamma_\mathrm{pred} - \gamma` wrapped to :math:`(-\pi, \pi]`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError, DataError
from .laws import REFERENCE_HEIGHT
from .loader import Flight, FlightCycle
from .prediction_models import (
    MODELS,
    ORACLE_MODELS,
    PHASES,
    LawParams,
    SpeedDynamics,
    ValidateConfig,
    fit_speed_dynamics,
    position_error,
    predict,
)

__all__ = [
    "CSV_COLUMNS",
    "MODELS",
    "ORACLE_MODELS",
    "PHASES",
    "LawParams",
    "PredictionError",
    "PredictionParams",
    "SpeedDynamics",
    "ValidateConfig",
    "Validation",
    "fit_speed_dynamics",
    "position_error",
    "predict",
    "prediction_errors",
    "read_params",
    "validate",
    "write_csv",
]

#: Columns of ``prediction_error.csv``.
CSV_COLUMNS: tuple[str, ...] = (
    "model",
    "phase",
    "horizon_s",
    "pos_err_median_rad",
    "pos_err_p90_rad",
    "pos_err_median_m",
    "pos_err_p90_m",
    "heading_err_median_rad",
    "n",
)


@dataclass(frozen=True)
class PredictionParams:
    """What :func:`validate` needs from ``identification.json``: laws per phase, cycle split, anemometer height."""

    laws: Mapping[str, LawParams]
    fit_cycles: tuple[int, ...]
    test_cycles: tuple[int, ...]
    reference_height: float = REFERENCE_HEIGHT
    source: str = ""


@dataclass(frozen=True)
class PredictionError:
    """One row of the benchmark: a model on a phase at a horizon (errors in rad, m; ``n`` predictions)."""

    model: str
    phase: str
    horizon_s: float
    pos_err_median_rad: float
    pos_err_p90_rad: float
    pos_err_median_m: float
    pos_err_p90_m: float
    heading_err_median_rad: float
    n: int

    def row(self) -> tuple[object, ...]:
        """The values in the order of :data:`CSV_COLUMNS`."""
        return tuple(getattr(self, c) for c in CSV_COLUMNS)


# ------------------------------------------------------------------------------------------------ parameters


def _value(doc: Mapping[str, Any], path: Sequence[str], source: str) -> Any:
    node: Any = doc
    for key in path:
        if not isinstance(node, Mapping) or key not in node:
            raise DataError(f"{source}: missing entry {'.'.join(path)!r}; expected the output of 'kitempfc identify'")
        node = node[key]
    return node


def _number(doc: Mapping[str, Any], path: Sequence[str], source: str) -> float:
    x = _value(doc, path, source)
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
        raise DataError(f"{source}: {'.'.join(path)} must be a finite number, got {x!r}")
    return float(x)


def _cycle_list(doc: Mapping[str, Any], key: str, source: str) -> tuple[int, ...]:
    x = _value(doc, ("cycles", key), source)
    if not isinstance(x, list) or not x or not all(isinstance(i, int) and not isinstance(i, bool) for i in x):
        raise DataError(f"{source}: cycles.{key} must be a non-empty list of cycle numbers, got {x!r}")
    return tuple(x)


def read_params(path: str | FsPath) -> PredictionParams:
    """Read the identified laws and the fit/test split from ``identification.json`` (of ``kitempfc identify``)."""
    p = FsPath(path)
    if not p.is_file():
        raise DataError(f"parameters file {str(p)!r} does not exist or is not a file; give OUT/identification.json")
    try:
        doc = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"parameters file {str(p)!r} is not readable JSON: {exc}") from None
    src = str(p)
    if not isinstance(doc, dict):
        raise DataError(f"{src}: expected a JSON object (the output of 'kitempfc identify'), got {type(doc).__name__}")
    laws = {}
    for phase in PHASES:
        sp = ("laws", "speed_paper", phase, "params")
        tr = ("laws", "turn_rate_set", phase, "params")
        laws[phase] = LawParams(
            glide_ratio=_number(doc, (*sp, "glide_ratio", "value"), src),
            shear_exponent=_number(doc, (*sp, "shear_exponent", "value"), src),
            gain=_number(doc, (*tr, "gain", "value"), src),
            offset=_number(doc, (*tr, "offset", "value"), src),
            gravity=_number(doc, (*tr, "gravity", "value"), src),
            dead_time=_number(doc, (*tr, "dead_time", "value"), src),
        )
    ref = (
        doc.get("config", {}).get("reference_height_m", REFERENCE_HEIGHT)
        if isinstance(doc.get("config"), dict)
        else REFERENCE_HEIGHT
    )
    return PredictionParams(laws, _cycle_list(doc, "fit", src), _cycle_list(doc, "test", src), float(ref), src)


# ------------------------------------------------------------------------------------------------ benchmark

_A = NDArray[np.float64]


def _wrap(x: _A) -> _A:
    return np.asarray(np.angle(np.exp(1j * x)), dtype=float)


def _starts(cycle: FlightCycle, phase: str, steps: int, back: int) -> NDArray[np.int64]:
    """Start indices with >= ``back`` samples before them and the horizon of ``steps`` samples inside ``phase``."""
    m = cycle.mask(phase)
    n = cycle.n
    ok = np.zeros(n, dtype=bool)
    idx = np.arange(back, n - steps)
    good = np.ones(idx.size, dtype=bool)
    for j in range(steps + 1):
        good &= m[idx + j]
    ok[idx[good]] = True
    return np.flatnonzero(ok).astype(np.int64)


def _steps(horizon_s: float, dt: float) -> int:
    steps = round(horizon_s / dt)
    if steps < 1 or abs(steps * dt - horizon_s) > 1e-6 * max(1.0, horizon_s):
        raise ConfigurationError(
            f"horizon {horizon_s!r} s must be a whole number (>= 1) of sample intervals of {dt:g} s"
        )
    return steps


def prediction_errors(
    cycles: Sequence[FlightCycle],
    params: PredictionParams,
    model: str,
    phase: str,
    horizon_s: float,
    config: ValidateConfig | None = None,
    speed_dynamics: SpeedDynamics | None = None,
) -> tuple[_A, _A, _A]:
    """Position error [rad], position error [m] and wrapped heading error [rad] of every prediction on ``cycles``."""
    cfg = config or ValidateConfig()
    lp = params.laws[phase]
    pos, pos_m, head = [], [], []
    for c in cycles:
        steps = _steps(horizon_s, c.dt)
        back = max(1, v.samples("dead_time", lp.dead_time, c.dt, exact=False, signed=True) + 1)
        i0 = _starts(c, phase, steps, back)
        if i0.size == 0:
            continue
        th, ph, ga = predict(
            c, i0, steps, model, lp, cfg, reference_height=params.reference_height, speed_dynamics=speed_dynamics
        )
        j = i0 + steps
        e = position_error(th, ph, c.theta[j], c.phi[j])
        ok = np.isfinite(e)
        pos.append(e[ok])
        pos_m.append((e * c.tether_length[j])[ok])
        head.append(_wrap(ga - c.gamma[j])[ok])
    cat = (np.concatenate(x) if x else np.zeros(0) for x in (pos, pos_m, head))
    a, b, h = cat
    return a, b, h


@dataclass(frozen=True)
class Validation:
    """Result of :func:`validate`: the rows, the speed dynamics fitted per phase and the cycles used."""

    rows: tuple[PredictionError, ...]
    speed_dynamics: Mapping[str, SpeedDynamics]
    fit_cycles: tuple[int, ...]
    test_cycles: tuple[int, ...]

    def row(self, model: str, phase: str, horizon_s: float) -> PredictionError:
        """The row of ``model`` on ``phase`` at ``horizon_s`` [s]."""
        for r in self.rows:
            if r.model == model and r.phase == phase and abs(r.horizon_s - horizon_s) < 1e-9:
                return r
        raise ConfigurationError(
            f"no row for model {model!r}, phase {phase!r}, horizon {horizon_s!r} s; "
            f"rows: models {list(MODELS)}, horizons {sorted({r.horizon_s for r in self.rows})}"
        )


def validate(flight: Flight, params: PredictionParams, config: ValidateConfig | None = None) -> Validation:
    """The benchmark on the test cycles of ``params``: one row per (model, phase, horizon).

    The ``controller-side`` speed dynamics are fitted on the fit cycles of ``params``, so both
    the fit and the test cycles must be in ``flight``.
    """
    cfg = config or ValidateConfig()
    absent = sorted(set(params.test_cycles + params.fit_cycles) - set(flight.cycle_ids))
    if absent:
        raise ConfigurationError(
            f"cycle(s) {absent} of {params.source or 'the parameters'} (fit {list(params.fit_cycles)}, test "
            f"{list(params.test_cycles)}) are not in the data; cycles loaded: {list(flight.cycle_ids)}; "
            "give the data the parameters were identified on"
        )
    fit = flight.select(params.fit_cycles).cycles
    cycles = flight.select(params.test_cycles).cycles
    for c in cycles:
        for h in cfg.horizons_s:
            _steps(h, c.dt)
    dyn = {phase: fit_speed_dynamics(fit, phase, cfg) for phase in cfg.phases}
    rows = []
    for model in MODELS:
        for phase in cfg.phases:
            for h in cfg.horizons_s:
                e, em, eh = prediction_errors(cycles, params, model, phase, h, cfg, dyn[phase])
                if e.size:
                    med, p90 = (float(x) for x in np.percentile(e, [50, 90]))
                    medm, p90m = (float(x) for x in np.percentile(em, [50, 90]))
                    hmed = float(np.median(np.abs(eh)))
                else:
                    med = p90 = medm = p90m = hmed = math.nan
                rows.append(PredictionError(model, phase, float(h), med, p90, medm, p90m, hmed, int(e.size)))
    return Validation(tuple(rows), dyn, params.fit_cycles, params.test_cycles)


def write_csv(rows: Sequence[PredictionError], path: str | FsPath) -> None:
    """Write the rows to ``path`` with the header :data:`CSV_COLUMNS`."""
    lines = [",".join(CSV_COLUMNS)]
    for r in rows:
        lines.append(",".join(f"{x:.6g}" if isinstance(x, float) else str(x) for x in r.row()))
    FsPath(path).write_text("\n".join(lines) + "\n")
