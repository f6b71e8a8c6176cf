r"""Kinematic kite model on the sphere (paper §2.1 and Appendix).

Conventions (see ``docs/conventions.md``)
-----------------------------------------
* State ``q = (theta, phi, gamma)``: elevation :math:`\vartheta` [rad], azimuth
  :math:`\varphi` [rad], heading :math:`\gamma` [rad]. ``gamma = 0`` points to
  the zenith (local north), ``gamma = +pi/2`` to local east (increasing azimuth).
* Dynamics

  .. math::

     \dot\vartheta = s\cos\gamma,\qquad
     \dot\varphi = \frac{s\sin\gamma}{\cos\vartheta},\qquad
     \dot\gamma = u_\gamma,

  which is the form implied by eq. (1) and the Appendix of the paper. The
  paper's eq. (2) omits the :math:`1/\cos\vartheta`; we use the consistent form.
* Speed (angular, rad/s)

  .. math::

     s = \frac{w_N\cos\gamma + w_E\sin\gamma + E\,(w_r - z)}{L},

  with the wind components along local north, local east and radially outward
  at the kite. For a horizontal wind ``v_w = (v_x, v_y)``

  .. math::

     w_N = -\sin\vartheta\,(v_x\cos\varphi + v_y\sin\varphi),\quad
     w_E = -v_x\sin\varphi + v_y\cos\varphi,\quad
     w_r = \cos\vartheta\,(v_x\cos\varphi + v_y\sin\varphi).

  For ``v_w = (v, 0)`` and ``z = 0`` this is exactly the Appendix formula.

Every function here accepts either numbers / numpy arrays (vectorised,
element-wise) or CasADi symbols, so the same definition builds the NLP and
evaluates the plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import StateError

__all__ = [
    "PHI_MAX",
    "THETA_MAX",
    "KiteParameters",
    "check_state",
    "dynamics",
    "speed",
    "wind_components",
    "wrap_angle",
]

#: Upper bound of the elevation in Q (open): theta < pi/2.
THETA_MAX = math.pi / 2
#: Bound of the azimuth in Q (open): |phi| < pi/2.
PHI_MAX = math.pi / 2


@dataclass(frozen=True)
class KiteParameters:
    """Physical parameters of the kite model.

    The paper gives no values; the defaults are this project's documented
    assumptions (``docs/conventions.md``).

    Parameters
    ----------
    glide_ratio : float
        Aerodynamic glide ratio :math:`E` [-], > 0. Default 5.
    tether_length : float
        Nominal tether length :math:`L` [m], > 0. Default 100 m.

    The steering limit :math:`u_\\gamma^{max}` is a bound of the control problem
    (:attr:`kitempfc.MPFCConfig.u_gamma_max`), not a parameter of the prediction model.
    Numbers given as strings or numpy scalars are converted once, at construction.
    """

    glide_ratio: float = 5.0
    tether_length: float = 100.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "glide_ratio", v.positive("glide_ratio E", self.glide_ratio))
        object.__setattr__(self, "tether_length", v.positive("tether_length L", self.tether_length, unit="m"))


def _lib(*args: Any) -> Any:
    """Pick the maths module for the arguments.

    ``casadi`` if any argument is symbolic or a DM, the scalar ``math`` module
    if all are plain Python numbers (about 1 µs per model evaluation on the
    controller's per-step path), else ``numpy`` (element-wise on arrays).
    """
    scalar = True
    for a in args:
        t = type(a)
        if t is float or t is int:
            continue
        if isinstance(a, (ca.SX, ca.MX, ca.DM)):
            return ca
        scalar = False
    return math if scalar else np


def wind_components(theta: Any, phi: Any, wind: Any) -> tuple[Any, Any, Any]:
    """Wind components ``(w_N, w_E, w_r)`` [m/s] at the kite.

    Parameters
    ----------
    theta, phi : float, array or CasADi expression
        Elevation and azimuth [rad].
    wind : sequence of two
        Horizontal wind vector ``(v_x, v_y)`` [m/s] in the ground frame whose x
        axis points downwind of the ground station at ``phi = 0``.
    """
    vx, vy = wind[0], wind[1]
    xp = _lib(theta, phi, vx, vy)
    along = vx * xp.cos(phi) + vy * xp.sin(phi)
    w_n = -xp.sin(theta) * along
    w_e = -vx * xp.sin(phi) + vy * xp.cos(phi)
    w_r = xp.cos(theta) * along
    return w_n, w_e, w_r


def speed(q: Any, wind: Any, glide_ratio: Any, tether_length: Any, reel_rate: Any = 0.0) -> Any:
    """Angular speed ``s`` [rad/s] of the kite on the sphere.

    Parameters
    ----------
    q : sequence ``(theta, phi, gamma)``
        Kite state; entries may be arrays (element-wise) or CasADi expressions.
    wind : sequence ``(v_x, v_y)``
        Horizontal wind [m/s].
    glide_ratio : float
        :math:`E` [-].
    tether_length : float
        :math:`L` [m].
    reel_rate : float
        :math:`z = \\dot L` [m/s], positive for reel-out.
    """
    theta, phi, gamma = q[0], q[1], q[2]
    xp = _lib(theta, phi, gamma, wind[0], wind[1], glide_ratio, tether_length, reel_rate)
    w_n, w_e, w_r = wind_components(theta, phi, wind)
    return (w_n * xp.cos(gamma) + w_e * xp.sin(gamma) + glide_ratio * (w_r - reel_rate)) / tether_length


def dynamics(q: Any, u_gamma: Any, s: Any) -> Any:
    """Right-hand side ``q_dot`` of the kite model for a given speed ``s``.

    Returns a CasADi column (3x1) for symbolic input, else a numpy array of
    shape ``(3, ...)``.
    """
    theta, gamma = q[0], q[2]
    xp = _lib(q[0], q[1], gamma, u_gamma, s)
    theta_dot = s * xp.cos(gamma)
    phi_dot = s * xp.sin(gamma) / xp.cos(theta)
    if xp is ca:
        return ca.vertcat(theta_dot, phi_dot, u_gamma)
    if xp is math:
        return np.array([theta_dot, phi_dot, float(u_gamma)])
    return np.array([theta_dot, phi_dot, np.broadcast_to(u_gamma, np.shape(theta_dot))])


def wrap_angle(angle: Any) -> Any:
    """Wrap an angle (or angle difference) to ``(-pi, pi]``.

    Smooth (``atan2(sin, cos)``) for CasADi input, exact for numbers.
    """
    xp = _lib(angle)
    if xp is ca:
        return ca.atan2(ca.sin(angle), ca.cos(angle))
    if xp is math:  # one Python number: float arithmetic, same result as np.mod
        w = (angle + math.pi) % (2 * math.pi) - math.pi
        return math.pi if w == -math.pi else float(w)
    wrapped = np.mod(np.asarray(angle, dtype=float) + np.pi, 2 * np.pi) - np.pi
    wrapped = np.where(wrapped == -np.pi, np.pi, wrapped)
    return wrapped if np.ndim(angle) else float(wrapped)


def check_state(q: Any, *, name: str = "state q") -> NDArray[np.float64]:
    """Validate a kite state and return it as a float array ``(theta, phi, gamma)``.

    Rules: three finite numbers; ``0 <= theta < pi/2`` and ``-pi/2 < phi < pi/2``
    (the state space Q of the Appendix). The heading may be any finite angle;
    it is interpreted modulo 2*pi.

    Raises
    ------
    StateError
        Naming the offending entry, its value and the allowed range.
    """
    try:
        arr = np.array(q, dtype=float).reshape(-1)  # a copy: callers' arrays are never modified
    except (TypeError, ValueError) as exc:
        raise StateError(f"{name} must be three real numbers (theta, phi, gamma), got {q!r}") from exc
    if arr.size != 3:
        raise StateError(f"{name} must have 3 entries (theta, phi, gamma), got {arr.size}")
    labels = ("theta", "phi", "gamma")
    for label, value in zip(labels, arr, strict=True):
        if not math.isfinite(value):
            raise StateError(f"{name}: {label} = {value} is not finite; a finite value is required")
    theta, phi = arr[0], arr[1]
    if not 0.0 <= theta < THETA_MAX:
        raise StateError(f"{name}: elevation theta = {theta:.6g} rad is outside Q; allowed 0 <= theta < pi/2")
    if not -PHI_MAX < phi < PHI_MAX:
        raise StateError(f"{name}: azimuth phi = {phi:.6g} rad is outside Q; allowed -pi/2 < phi < pi/2")
    return arr
