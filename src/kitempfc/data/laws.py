r"""The model's laws evaluated on flight data: kite speed and turn rate, as functions of a :class:`FlightCycle`.

Each function returns one value per sample, so an identified law can be scored on any cycle
(``kitempfc.data.identify`` fits their parameters).

Speed laws (tangential kite speed :math:`v_k = s L` [m/s]):

* :func:`paper_speed` -- the paper's law :math:`s = (w_N\cos\gamma + w_E\sin\gamma + E(w_r - z))/L`
  (:func:`kitempfc.system.model.speed`) with the ground anemometer's wind scaled to the kite's
  height by a power law :math:`v(h) = v_\mathrm{ground}(h/h_\mathrm{ref})^\alpha`;
* :func:`kite_wind_speed` -- the same law with the wind at the kite estimated from the Pitot
  airspeed and the kite velocity (:func:`kite_wind`), plus an optional gravity term
  :math:`-c_g\,g\cos\vartheta\cos\gamma` (gravity along the flight direction slows a climbing kite).

Turn-rate law (:func:`turn_rate`):

.. math::

   \dot\gamma(t) = c_1 v_a(t)\,\delta(t - d) + c_0 v_a(t) + c_2\,\frac{g\cos\vartheta\sin\gamma}{v_k},

with :math:`v_a` the Pitot airspeed [m/s], :math:`\delta` the (set or actual) steering [-]
delayed by the dead time :math:`d` [s], :math:`g` = 9.80665 m/s^2.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.model import speed
from .loader import G0, FlightCycle

__all__ = [
    "REFERENCE_HEIGHT",
    "SteeringSource",
    "delayed",
    "kite_wind",
    "kite_wind_speed",
    "measured_turn_rate",
    "paper_speed",
    "turn_rate",
    "turn_rate_regressors",
]

#: Height of the ground anemometer [m] (the data set's README: 6 m).
REFERENCE_HEIGHT = 6.0

SteeringSource = Literal["actual", "set"]


def paper_speed(
    cycle: FlightCycle, glide_ratio: float, shear_exponent: float, *, reference_height: float = REFERENCE_HEIGHT
) -> NDArray[np.float64]:
    r"""Kite speed :math:`v_k` [m/s] of the paper's law with the ground wind and a power-law profile.

    The wind at the kite is ``cycle.wind`` (ground anemometer and vane, library frame) times
    :math:`(h/h_\mathrm{ref})^\alpha`, with :math:`h` = ``cycle.height`` (at least
    ``reference_height``) and :math:`\alpha` = ``shear_exponent``.
    """
    h = np.maximum(cycle.height, reference_height)
    scale = (h / reference_height) ** shear_exponent
    wind = (cycle.wind[:, 0] * scale, cycle.wind[:, 1] * scale)
    s = speed((cycle.theta, cycle.phi, cycle.gamma), wind, glide_ratio, cycle.tether_length, cycle.reel_rate)
    return np.asarray(s * cycle.tether_length, dtype=float)


def _moving_mean(x: NDArray[np.float64], width: int) -> NDArray[np.float64]:
    """Centred moving mean over ``width`` samples, ignoring NaN (NaN where the window holds none)."""
    ok = np.isfinite(x)
    kernel = np.ones(max(1, width))
    num = np.convolve(np.where(ok, x, 0.0), kernel, mode="same")
    den = np.convolve(ok.astype(float), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.maximum(den, 1.0), np.nan)


def kite_wind(cycle: FlightCycle, *, window_s: float = 20.0) -> NDArray[np.float64]:
    r"""Wind speed at the kite [m/s] along the library's x axis, from the Pitot airspeed and the kite velocity.

    Per sample, the horizontal wind :math:`W\,e_x` that makes the apparent wind
    :math:`W e_x - v_\mathrm{kite}` as fast as the Pitot airspeed :math:`v_a` (the larger root of
    :math:`W^2 - 2W v_x + |v_\mathrm{kite}|^2 - v_a^2 = 0`, :math:`v_x` the kite velocity along
    :math:`e_x`); then a centred moving mean over ``window_s`` [s] (samples without a real root
    are left out). The estimate uses the measured kite velocity, so a speed law driven by it is
    not a prediction from outside information.
    """
    if not window_s > 0:
        raise ConfigurationError(f"window_s must be > 0 s, got {window_s!r}")
    st, ct = np.sin(cycle.theta), np.cos(cycle.theta)
    sp, cp = np.sin(cycle.phi), np.cos(cycle.phi)
    sg, cg = np.sin(cycle.gamma), np.cos(cycle.gamma)
    vn = cycle.kite_speed * cg  # along local north
    ve = cycle.kite_speed * sg  # along local east
    vr = cycle.radial_speed
    # e_x in the local frame: north -sin(theta)cos(phi), east -sin(phi), radial cos(theta)cos(phi)
    vx = -st * cp * vn - sp * ve + ct * cp * vr
    v2 = cycle.kite_speed**2 + vr**2
    disc = vx**2 - v2 + cycle.airspeed**2
    with np.errstate(invalid="ignore"):
        w = np.where(disc >= 0, vx + np.sqrt(np.maximum(disc, 0.0)), np.nan)
    return _moving_mean(w, round(window_s / cycle.dt))


def kite_wind_speed(
    cycle: FlightCycle,
    glide_ratio: float,
    gravity: float = 0.0,
    *,
    window_s: float = 20.0,
    wind: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    r"""Kite speed :math:`v_k` [m/s]: the paper's law with the wind at the kite, with a gravity term.

    :math:`v_k = w_N\cos\gamma + w_E\sin\gamma + E(w_r - z) - c_g\,g\cos\vartheta\cos\gamma`.

    ``gravity`` is :math:`c_g` [s]; ``wind`` (speed along x [m/s] per sample) defaults to
    :func:`kite_wind` with ``window_s``.
    """
    w = kite_wind(cycle, window_s=window_s) if wind is None else wind
    s = speed((cycle.theta, cycle.phi, cycle.gamma), (w, 0.0 * w), glide_ratio, cycle.tether_length, cycle.reel_rate)
    return np.asarray(s * cycle.tether_length - gravity * G0 * np.cos(cycle.theta) * np.cos(cycle.gamma), dtype=float)


def measured_turn_rate(cycle: FlightCycle) -> NDArray[np.float64]:
    r"""Measured heading rate :math:`\dot\gamma` [rad/s]: central differences of the unwrapped heading."""
    return np.asarray(np.gradient(np.unwrap(cycle.gamma), cycle.t), dtype=float)


def delayed(x: NDArray[np.float64], shift: int) -> NDArray[np.float64]:
    """``x`` delayed by ``shift`` samples (``y[i] = x[i - shift]``; negative: advanced); NaN where undefined."""
    y = np.full(x.shape, np.nan)
    if shift >= 0:
        y[shift:] = x[: x.size - shift]
    else:
        y[:shift] = x[-shift:]
    return y


def _steering(cycle: FlightCycle, steering: SteeringSource) -> NDArray[np.float64]:
    if steering == "actual":
        return cycle.steering_actual
    if steering == "set":
        return cycle.steering_set
    raise ConfigurationError(f"steering must be 'actual' or 'set', got {steering!r}")


def turn_rate_regressors(
    cycle: FlightCycle, *, dead_time: float = 0.0, steering: SteeringSource = "actual"
) -> NDArray[np.float64]:
    r"""Columns :math:`(v_a\delta(t-d),\ v_a,\ g\cos\vartheta\sin\gamma/v_k)` of the turn-rate law, shape (n, 3).

    Rows where the delayed steering is undefined (the first :math:`d/\Delta t` samples) are NaN.
    """
    shift = v.samples("dead_time", dead_time, cycle.dt, exact=False, signed=True)
    d = delayed(_steering(cycle, steering), shift)
    with np.errstate(divide="ignore", invalid="ignore"):
        grav = G0 * np.cos(cycle.theta) * np.sin(cycle.gamma) / cycle.kite_speed
    return np.column_stack([cycle.airspeed * d, cycle.airspeed, grav])


def turn_rate(
    cycle: FlightCycle,
    gain: float,
    offset: float = 0.0,
    gravity: float = 0.0,
    *,
    dead_time: float = 0.0,
    steering: SteeringSource = "actual",
) -> NDArray[np.float64]:
    r"""Heading rate :math:`\dot\gamma` [rad/s] of the turn-rate law.

    ``gain`` :math:`c_1` [rad/m], ``offset`` :math:`c_0` [rad/m], ``gravity`` :math:`c_2` [-],
    ``dead_time`` the dead time :math:`d` [s] of the ``steering`` ("actual" or "set") signal.
    """
    X = turn_rate_regressors(cycle, dead_time=dead_time, steering=steering)
    return np.asarray(X @ np.array([gain, offset, gravity]), dtype=float)
