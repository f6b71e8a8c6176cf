"""Validation of what a controller step is given: the measured state, the wind, the tether and the model's measurements.

The checks raise the documented errors (:class:`~kitempfc.errors.StateError`,
:class:`~kitempfc.errors.ConfigurationError`, ...); the common case (three or two finite floats) is
checked with scalar comparisons, which cost less than the array checks on every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from ..ocp import PredictionModel
from ..system.model import PHI_MAX, THETA_MAX, KiteParameters, check_state, speed, wrap_angle

__all__ = ["Measurement", "measure", "measured_state", "model_measurements", "tether_and_reel"]


def measured_state(q: ArrayLike, name: str) -> tuple[float, float, float]:
    """Validated ``(theta, phi, gamma)`` as floats; the rules and errors of :func:`~kitempfc.system.model.check_state`.

    Three floats (a list, tuple or 1-D array) inside Q are checked with scalar
    comparisons; anything else goes through ``check_state``, which raises the
    documented :class:`~kitempfc.errors.StateError` (or converts other array shapes).
    """
    qa: Any = q
    tq = type(qa)
    if (tq is np.ndarray and qa.shape == (3,)) or ((tq is tuple or tq is list) and len(qa) == 3):
        try:
            th, ph, ga = float(qa[0]), float(qa[1]), float(qa[2])
        except (TypeError, ValueError):
            th = ph = ga = math.nan
        if 0.0 <= th < THETA_MAX and -PHI_MAX < ph < PHI_MAX and math.isfinite(ga):
            return th, ph, ga
    qv = check_state(q, name=name)
    return float(qv[0]), float(qv[1]), float(qv[2])


def tether_and_reel(kite: KiteParameters, tether_length: float | None, reel_rate: float) -> tuple[float, float]:
    """The step's tether length ``L`` [m] (> 0; default ``kite.tether_length``) and reel rate ``z`` [m/s] (finite)."""
    L = kite.tether_length if tether_length is None else v.positive("tether_length", tether_length, unit="m")
    z = v.finite("reel_rate", reel_rate, unit="m/s")
    return L, z


@dataclass(frozen=True)
class Measurement:
    """The validated inputs of one step: ``q`` (3,) [rad], wind (2,) [m/s], ``L`` [m], ``z`` [m/s], ``s`` [rad/s]."""

    q: NDArray[np.float64]
    wind: NDArray[np.float64]
    L: float
    z: float
    s: float


def measure(
    kite: KiteParameters,
    q: ArrayLike,
    wind: ArrayLike,
    tether_length: float | None,
    reel_rate: float,
    speed_estimate: float | None,
) -> Measurement:
    """Validate a step's inputs (heading wrapped); the speed is ``speed_estimate`` or the speed law at ``q``."""
    th, ph, ga = measured_state(q, "measured state q")
    ga = wrap_angle(ga)
    wa: Any = wind
    tw = type(wa)
    if ((tw is tuple or tw is list) and len(wa) == 2) or (tw is np.ndarray and wa.shape == (2,)):
        try:
            wx, wy = float(wa[0]), float(wa[1])
        except (TypeError, ValueError):
            wx = wy = math.nan
        if not (math.isfinite(wx) and math.isfinite(wy)):
            wx, wy = (float(c) for c in v.vector("wind", wind, 2))  # raises the documented error
    else:
        wx, wy = (float(c) for c in v.vector("wind", wind, 2))
    L, z = tether_and_reel(kite, tether_length, reel_rate)
    if speed_estimate is None:
        s0 = speed((th, ph, ga), (wx, wy), kite.glide_ratio, L, z)
    else:
        s0 = v.finite("speed_estimate", speed_estimate, unit="rad/s")
    return Measurement(np.array([th, ph, ga]), np.array([wx, wy]), L, z, s0)


def model_measurements(model: PredictionModel, steering: float | None, kite_speed: float | None) -> tuple[float, float]:
    """The measured actual steering [-] and kite speed [m/s] for ``model`` (NaN: not given).

    Raises :class:`~kitempfc.errors.ConfigurationError` for a measurement the model has no state for.
    """
    measured_steering = math.nan
    if steering is not None:
        if "delta" not in model.extra_states:
            raise ConfigurationError(
                "steering (the measured actual steering) is only used by a prediction model with the actual "
                "steering as a state (MPFCConfig(model=SteeringModel(...))); this controller's model is "
                f"{type(model).__name__}"
            )
        measured_steering = v.finite("steering (actual steering delta)", steering)
    measured_speed = math.nan
    if kite_speed is not None:
        if "u" not in model.extra_states:
            raise ConfigurationError(
                "kite_speed (the measured kite speed) is only used by a prediction model with the speed as a "
                "state (MPFCConfig(model=DynamicSteeringModel(...))); this controller's model is "
                f"{type(model).__name__}"
            )
        measured_speed = v.positive("kite_speed", kite_speed, unit="m/s")
    return measured_steering, measured_speed
