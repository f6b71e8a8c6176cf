r"""The real path: the paper's lemniscate fitted to the figures of eight of a traction phase.

The curve is :math:`\vartheta = h + a\sin 2\tau`, :math:`\varphi = \varphi_0 + b\cos\tau`; the
paper's :func:`kitempfc.system.paths.lemniscate` has :math:`\varphi_0 = 0` and :math:`b = 4a`,
here :math:`\varphi_0` and the ratio :math:`b/a` are free (an extension). The fit minimises
:math:`\sum_i d_i^2`, :math:`d_i^2 = (\vartheta_i - \vartheta(\tau_i))^2 +
\cos^2\vartheta_i\,(\varphi_i - \varphi(\tau_i))^2` (the squared small angle on the sphere), by
alternating the closest :math:`\tau_i` of every sample (a grid search refined by a parabola)
and the linear least-squares fit of :math:`(h, a)` and :math:`(\varphi_0, b)` for those
:math:`\tau_i`, from two starts (both signs of :math:`a`). The parameters :math:`(a, b)`,
:math:`(-a, b)`, :math:`(a, -b)` describe one and the same set of points (:math:`\tau \to -\tau`,
:math:`\tau \to \tau + \pi`; only the direction of travel differs), so the fit reports
:math:`a, b \ge 0`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from .loader import Flight, FlightCycle

__all__ = [
    "PATH_FIT_COLUMNS",
    "LemniscateFit",
    "closest_distance",
    "fit_cycle",
    "fit_flight",
    "fit_lemniscate",
    "write_path_csv",
]

#: Columns of ``path_fit.csv``.
PATH_FIT_COLUMNS: tuple[str, ...] = (
    "cycle",
    "h_rad",
    "a_rad",
    "b_rad",
    "phi0_rad",
    "b_over_a",
    "dist_median_rad",
    "dist_p90_rad",
    "dist_median_m",
    "dist_p90_m",
    "n",
)
_GRID = 1440


@dataclass(frozen=True)
class LemniscateFit:
    """Fitted :math:`h, a, b, \\varphi_0` [rad] and the distance of the samples to the curve (median, p90; rad, m)."""

    cycle: int
    h: float
    a: float
    b: float
    phi0: float
    dist_median_rad: float
    dist_p90_rad: float
    dist_median_m: float
    dist_p90_m: float
    n: int

    def row(self) -> tuple[object, ...]:
        """The values in the order of :data:`PATH_FIT_COLUMNS`."""
        ratio = self.b / self.a if self.a != 0 else float("nan")
        return (
            self.cycle,
            self.h,
            self.a,
            self.b,
            self.phi0,
            ratio,
            self.dist_median_rad,
            self.dist_p90_rad,
            self.dist_median_m,
            self.dist_p90_m,
            self.n,
        )


def _curve(p: Sequence[float], tau: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    h, a, b, phi0 = p
    return h + a * np.sin(2 * tau), phi0 + b * np.cos(tau)


def closest_distance(
    theta: NDArray[np.float64], phi: NDArray[np.float64], p: Sequence[float]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Closest curve parameter :math:`\\tau_i` and distance :math:`d_i` [rad] of each sample to the curve ``p``."""
    grid = np.linspace(0.0, 2 * np.pi, _GRID, endpoint=False)
    ct = np.cos(theta)[:, None]
    cth, cph = _curve(p, grid)

    def d2(tau: NDArray[np.float64]) -> NDArray[np.float64]:
        th, ph = _curve(p, tau)
        return np.asarray((theta[:, None] - th) ** 2 + ct**2 * (phi[:, None] - ph) ** 2, dtype=float)

    D = (theta[:, None] - cth[None, :]) ** 2 + ct**2 * (phi[:, None] - cph[None, :]) ** 2
    k = np.argmin(D, axis=1)
    step = grid[1]
    t0 = grid[k]
    y = d2(np.stack([t0 - step, t0, t0 + step], axis=1))
    den = y[:, 0] - 2 * y[:, 1] + y[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(den > 0, 0.5 * (y[:, 0] - y[:, 2]) / den, 0.0)
    tau = t0 + np.clip(shift, -1.0, 1.0) * step
    dist = np.sqrt(np.maximum(d2(tau[:, None])[:, 0], 0.0))
    return tau, dist


def _fit(theta: NDArray[np.float64], phi: NDArray[np.float64], p0: Sequence[float], iterations: int) -> list[float]:
    p = list(p0)
    w = np.cos(theta)
    for _ in range(iterations):
        tau, _ = closest_distance(theta, phi, p)
        A = np.column_stack([np.ones_like(tau), np.sin(2 * tau)])
        (h, a), *_ = np.linalg.lstsq(A, theta, rcond=None)
        B = np.column_stack([w, w * np.cos(tau)])
        (phi0, b), *_ = np.linalg.lstsq(B, w * phi, rcond=None)
        new = [float(h), float(a), float(b), float(phi0)]
        if max(abs(x - y) for x, y in zip(new, p, strict=True)) < 1e-7:
            return new
        p = new
    return p


def fit_lemniscate(
    theta: NDArray[np.float64],
    phi: NDArray[np.float64],
    *,
    tether_length: NDArray[np.float64] | None = None,
    cycle: int = 0,
    iterations: int = 50,
) -> LemniscateFit:
    """Fit the lemniscate to samples ``(theta, phi)`` [rad]; distances in m with ``tether_length`` [m] (else NaN)."""
    v.positive_int("iterations", iterations)
    theta = np.asarray(theta, dtype=float)
    phi = np.asarray(phi, dtype=float)
    if theta.shape != phi.shape or theta.ndim != 1:
        raise ConfigurationError(f"theta and phi must be 1-D of one length, got shapes {theta.shape}, {phi.shape}")
    ok = np.isfinite(theta) & np.isfinite(phi)
    if int(ok.sum()) < 8:
        raise ConfigurationError(f"fitting a lemniscate needs >= 8 finite samples, got {int(ok.sum())}")
    th, ph = theta[ok], phi[ok]
    lo_t, hi_t = np.percentile(th, [5, 95])
    lo_p, hi_p = np.percentile(ph, [5, 95])
    candidates = []
    for sign in (1.0, -1.0):
        p0 = [float(np.median(th)), sign * (hi_t - lo_t) / 2, (hi_p - lo_p) / 2, float(np.median(ph))]
        p = _fit(th, ph, p0, iterations)
        candidates.append((float(np.sum(closest_distance(th, ph, p)[1] ** 2)), p))
    p = min(candidates, key=lambda c: c[0])[1]
    p = [p[0], abs(p[1]), abs(p[2]), p[3]]  # the same point set for either sign (module docstring)
    _, dist = closest_distance(th, ph, p)
    med, p90 = (float(x) for x in np.percentile(dist, [50, 90]))
    if tether_length is not None:
        dm = dist * np.asarray(tether_length, dtype=float)[ok]
        med_m, p90_m = (float(x) for x in np.percentile(dm, [50, 90]))
    else:
        med_m = p90_m = float("nan")
    return LemniscateFit(cycle, p[0], p[1], p[2], p[3], med, p90, med_m, p90_m, int(th.size))


def fit_cycle(cycle: FlightCycle, *, iterations: int = 50) -> LemniscateFit:
    """The lemniscate fitted to the traction samples of ``cycle``."""
    m = cycle.traction
    return fit_lemniscate(
        cycle.theta[m], cycle.phi[m], tether_length=cycle.tether_length[m], cycle=cycle.cycle_id, iterations=iterations
    )


def fit_flight(flight: Flight, *, iterations: int = 50) -> list[LemniscateFit]:
    """:func:`fit_cycle` on every cycle of ``flight``."""
    return [fit_cycle(c, iterations=iterations) for c in flight.cycles]


def write_path_csv(fits: Sequence[LemniscateFit], path: str) -> None:
    """Write the fits to ``path`` with the header :data:`PATH_FIT_COLUMNS`."""
    lines = [",".join(PATH_FIT_COLUMNS)]
    for f in fits:
        lines.append(",".join(f"{x:.6g}" if isinstance(x, float) else str(x) for x in f.row()))
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
