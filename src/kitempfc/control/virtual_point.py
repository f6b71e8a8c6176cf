"""The rates of the MPFC's virtual point: keeping pace with a kite on the path, and the bound on them.

A kite flying on the path at the angular speed ``s`` [rad/s] is kept pace with by the virtual point at
the rate ``u_tau = s / |m(tau)|_S`` [1/s], ``|m|_S = ||(theta', phi' cos theta)||`` the path speed in
the sphere's metric (:func:`nominal_rate`). With ``MPFCConfig.tau_speed_bound = c`` every stage bounds
``u_tau <= c s / max|m|_S`` (:func:`tau_rate_bound`), which needs ``c > max|m|_S / min|m|_S``
(:func:`path_speed_max`).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigurationError
from ..system.paths import Path

__all__ = ["nominal_rate", "path_speed_max", "tau_rate_bound"]


def path_speed_max(path: Path, c: float | None) -> float:
    """``max_tau |m(tau)|_S`` [rad per unit tau] of ``path`` (NaN without a bound ``c``).

    Raises :class:`~kitempfc.errors.ConfigurationError` if ``c`` is a bound the path cannot keep.
    """
    if c is None:
        return math.nan
    grid = path.grid(2000)
    metric = np.hypot(grid.m[:, 0], grid.m[:, 1] * np.cos(grid.q[:, 0]))
    m_max, m_min = float(np.max(metric)), float(np.min(metric))
    if not c > m_max / m_min:
        raise ConfigurationError(
            f"tau_speed_bound c = {c:g} is too small for path {path!r}: the bound u_tau <= c s / max|m|_S "
            f"must let the virtual point keep pace with a kite on the path, u_tau = s / |m(tau)|_S, so c must "
            f"exceed max|m|_S / min|m|_S = {m_max / m_min:.4g} ({m_max:.4g} / {m_min:.4g})"
        )
    return m_max


def tau_rate_bound(c: float | None, s: float, speed_max: float, u_tau_max: float) -> float:
    """The bound ``c * max(s, 0) / max|m|_S`` [1/s] on ``u_tau``, at most ``u_tau_max`` (``inf`` without ``c``).

    ``s`` is the kite's angular speed [rad/s], ``speed_max`` the path's ``max|m|_S``.
    """
    if c is None:
        return math.inf
    bound = c * max(s, 0.0) / speed_max
    return min(bound, u_tau_max) if math.isfinite(bound) else 0.0


def nominal_rate(path: Path, tau: float, s: float, u_tau_max: float, bound: float | None) -> float:
    """Rate ``s / ||(theta', phi' cos theta)||`` [1/s] at which the virtual point at ``tau`` keeps pace.

    At most ``u_tau_max`` and, if given, ``bound`` [1/s]; 0 if undefined.
    """
    sample = path.sample(np.array([tau]))
    m, th = sample.m[0], sample.q[0, 0]
    rate = min(max(s, 0.0) / max(math.hypot(m[0], m[1] * math.cos(th)), 1e-9), u_tau_max)
    if bound is not None:
        rate = min(rate, bound)
    return rate if math.isfinite(rate) else 0.0
