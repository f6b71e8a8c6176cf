"""The air-relative flight of a kite in the tangent plane of the sphere: its heading and speed
relative to the air from its course and speed over the ground, and back (numbers or CasADi)."""

from __future__ import annotations

import math
from typing import Any

import casadi as ca

__all__ = ["GRAVITY", "air_relative", "chi_of_course", "ground_course"]

#: Gravitational acceleration g [m/s^2].
GRAVITY = 9.81


def air_relative(q: Any, kite_speed: float, wind_ned: tuple[float, float]) -> tuple[float, float]:
    """``(chi [rad], u [m/s])`` of a kite at ``q = (theta, phi, gamma)`` flying at ``kite_speed`` [m/s]
    in the tangential wind ``wind_ned = (w_N, w_E)`` [m/s]."""
    gamma = float(q[2])
    a_n = kite_speed * math.cos(gamma) - wind_ned[0]
    a_e = kite_speed * math.sin(gamma) - wind_ned[1]
    return math.atan2(a_e, a_n), math.hypot(a_n, a_e)


def ground_course(chi: Any, u: Any, w_n: Any, w_e: Any) -> tuple[Any, Any]:
    """``(gamma [rad], v_k [m/s])``: the course and speed over the ground of the air-relative ``(chi, u)``."""
    sym = any(isinstance(a, (ca.SX, ca.MX, ca.DM)) for a in (chi, u, w_n, w_e))
    xp: Any = ca if sym else math
    v_n = w_n + u * xp.cos(chi)
    v_e = w_e + u * xp.sin(chi)
    return xp.atan2(v_e, v_n), xp.sqrt(v_n * v_n + v_e * v_e)


def chi_of_course(gamma: float, u: float, w_n: float, w_e: float) -> float:
    """The air-relative heading whose ground course is ``gamma`` at the air-relative speed ``u`` [m/s]."""
    # v_t = w_t + u e_chi must point along gamma: the component of w_t across gamma is cancelled by u
    cross = -w_n * math.sin(gamma) + w_e * math.cos(gamma)
    ratio = max(-1.0, min(1.0, -cross / max(u, 1e-9)))
    return gamma + math.asin(ratio)
