r"""Geometric reference paths ``q_ref(tau)`` (paper §2.2).

A :class:`Path` is built from two expressions :math:`\vartheta_{ref}(\tau, p)`
and :math:`\varphi_{ref}(\tau, p)` in the path parameter :math:`\tau` and a
small vector of named path parameters ``p`` (for the lemniscate: ``h`` and
``a``). The heading follows from Assumption 1,

.. math:: \gamma_{ref} = \operatorname{atan2}(\partial_\tau\varphi_{ref}\cos\vartheta_{ref},
          \partial_\tau\vartheta_{ref}),

and the tangent is :math:`m(\tau) = \partial_\tau q_{ref}(\tau)`.

Paths that share their expressions but differ in parameter values share one
:class:`PathFamily`; a controller built for a family can switch between its
members at run time without rebuilding its NLP (the pumping cycle does this).

Heading conventions: the numeric :meth:`Path.reference` returns a *continuous*
``gamma_ref`` (unwrapped along the path, so a loop path gains 2*pi per period);
the symbolic ``reference`` used inside the NLP returns ``atan2`` in
``(-pi, pi]``, which is only ever used through the wrapped heading error
(:func:`path_error`), so the branch cut never matters.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from .. import _validate as v
from ..errors import ConfigurationError, PathAssumptionError
from .model import PHI_MAX, THETA_MAX, KiteParameters, speed, wrap_angle
from .path_family import PathFamily, PathSample

__all__ = [
    "Path",
    "PathFamily",
    "PathSample",
    "circle",
    "lemniscate",
    "path_error",
]


#: Number of grid points per period used to check the assumptions.
CHECK_POINTS = 4000


class Path:
    """A reference path: a :class:`PathFamily` and values for its parameters.

    On construction the path is checked against the paper's assumptions:

    * Assumption 1 holds by construction (``gamma_ref`` is computed from it);
    * Assumption 2 (regular): ``||d(theta, phi)/d tau|| > 0`` for all ``tau``;
    * Assumption 3 (compact range in Q): ``0 <= theta_ref < pi/2`` and
      ``|phi_ref| < pi/2``, and the path is periodic;
    * Assumption 4 (input admissibility): flown at the nominal speed ``s`` of
      ``kite`` in ``wind``, the required turn rate ``|d gamma_ref/dt|`` stays
      within ``u_gamma_max`` and the speed is positive.

    A violation raises :class:`~kitempfc.errors.PathAssumptionError` naming
    the assumption and the ``tau`` where it fails.

    Parameters
    ----------
    family : PathFamily
    parameters : mapping name -> value, optional
        Values of all parameters of ``family``.
    kite : KiteParameters, optional
        Kite used for the Assumption 4 check (default :class:`KiteParameters`).
    wind : (float, float)
        Wind vector [m/s] for the Assumption 4 check. Default ``(10, 0)``.
    u_gamma_max : float
        Steering limit :math:`u_\\gamma^{max}` [rad/s] for the Assumption 4 check, > 0.
        Default 20 (the paper's eq. 12, :attr:`kitempfc.MPFCConfig.u_gamma_max`).
    check_admissibility : bool
        Set ``False`` to skip Assumption 4 (e.g. for a path only plotted).
    """

    def __init__(
        self,
        family: PathFamily,
        parameters: Mapping[str, float] | None = None,
        *,
        kite: KiteParameters | None = None,
        wind: tuple[float, float] = (10.0, 0.0),
        u_gamma_max: float = 20.0,
        check_admissibility: bool = True,
    ) -> None:
        if not isinstance(family, PathFamily):
            raise ConfigurationError(f"family must be a kitempfc PathFamily, got {family!r} ({type(family).__name__})")
        if parameters is not None and not isinstance(parameters, Mapping):
            raise ConfigurationError(
                f"path parameters must be a mapping name -> value (e.g. {{'h': 0.5}}), got {parameters!r} "
                f"({type(parameters).__name__})"
            )
        if kite is not None and not isinstance(kite, KiteParameters):
            raise ConfigurationError(f"kite must be a kitempfc.KiteParameters, got {kite!r} ({type(kite).__name__})")
        if not isinstance(check_admissibility, (bool, np.bool_)):
            raise ConfigurationError(f"check_admissibility must be True or False, got {check_admissibility!r}")
        self.family = family
        params = dict(parameters or {})
        unknown = set(params) - set(family.parameter_names)
        missing = set(family.parameter_names) - set(params)
        if unknown or missing:
            raise ConfigurationError(
                f"path {family.name!r} takes parameters {family.parameter_names}; "
                f"unknown: {sorted(unknown)}, missing: {sorted(missing)}"
            )
        self.parameters = {n: v.finite(f"path parameter {n}", params[n]) for n in family.parameter_names}
        self.parameter_vector = np.array([self.parameters[n] for n in family.parameter_names], dtype=float)
        self.kite = kite if kite is not None else KiteParameters()
        wv = v.vector("path wind (v_x, v_y) [m/s]", wind, 2)
        self.wind = (float(wv[0]), float(wv[1]))
        self.u_gamma_max = v.positive("u_gamma_max", u_gamma_max, unit="rad/s")
        self._check_regular_and_inside()
        self._build_unwrapping()
        if check_admissibility:
            self.check_admissibility(self.kite, self.wind, u_gamma_max=self.u_gamma_max)

    # ------------------------------------------------------------------ basic
    @property
    def name(self) -> str:
        """Name of the path family."""
        return self.family.name

    @property
    def period(self) -> float:
        """Period of the path in ``tau``."""
        return self.family.period

    def with_parameters(self, **values: float) -> Path:
        """Return a path of the same family with some parameters changed."""
        params = dict(self.parameters)
        for key, val in values.items():
            if key not in params:
                raise ConfigurationError(f"path {self.name!r} has no parameter {key!r}; it has {tuple(params)}")
            params[key] = val
        return Path(self.family, params, kite=self.kite, wind=self.wind, u_gamma_max=self.u_gamma_max)

    def __repr__(self) -> str:
        ps = ", ".join(f"{k}={val:.6g}" for k, val in self.parameters.items())
        return f"Path({self.name!r}, {ps})"

    # ------------------------------------------------------------ evaluation
    def _raw(self, tau: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        t = np.atleast_1d(np.asarray(tau, dtype=float)).reshape(1, -1)
        q = np.array(self.family.reference(t, self.parameter_vector), dtype=float).reshape(3, -1)
        m = np.array(self.family.tangent(t, self.parameter_vector), dtype=float).reshape(3, -1)
        return q.T, m.T

    def reference(self, tau: ArrayLike) -> NDArray[np.float64]:
        """``q_ref(tau)``, shape ``(3,)`` for scalar ``tau`` or ``(K, 3)``.

        The heading is continuous in ``tau`` (unwrapped along the path).
        """
        return self.sample(tau).q if np.ndim(tau) else self.sample(tau).q[0]

    def tangent(self, tau: ArrayLike) -> NDArray[np.float64]:
        """``m(tau) = d q_ref / d tau``, shape ``(3,)`` or ``(K, 3)``."""
        return self.sample(tau).m if np.ndim(tau) else self.sample(tau).m[0]

    def sample(self, tau: ArrayLike) -> PathSample:
        """Evaluate reference and tangent at an array of ``tau``."""
        t = np.atleast_1d(np.asarray(tau, dtype=float)).reshape(-1)
        q, m = self._raw(t)
        q[:, 2] = q[:, 2] + 2 * np.pi * self._heading_offset(t)
        return PathSample(tau=t, q=q, m=m)

    def grid(self, points: int = 1000) -> PathSample:
        """One period sampled at ``points`` equally spaced ``tau`` values."""
        return self.sample(np.linspace(0.0, self.period, v.positive_int("points", points), endpoint=False))

    # -------------------------------------------------------------- geometry
    def closest_tau(
        self,
        q: ArrayLike,
        *,
        weights: ArrayLike = (1.0, 1.0, 0.0),
        points: int = 720,
    ) -> float:
        """Path parameter ``tau* in [0, period)`` that minimises ``||e(q, tau)||_W``.

        ``e`` uses the wrapped heading difference. With ``weights`` equal to the
        diagonal of ``Q_f`` this is the set ``H(q)`` of the paper (§4.1); the
        default ``(1, 1, 0)`` gives the geometrically closest point. A grid of
        ``points`` values is searched and the best one refined by a bounded
        scalar minimisation.
        """
        w = v.vector("weights", weights, 3)
        qv = np.asarray(q, dtype=float).reshape(3)
        grid = np.linspace(0.0, self.period, points, endpoint=False)

        def cost(t: NDArray[np.float64]) -> NDArray[np.float64]:
            e = path_error(qv, self.sample(t).q)
            return np.asarray(np.sum(w * e**2, axis=-1))

        c = cost(grid)
        k = int(np.argmin(c))
        dt = self.period / points
        res = minimize_scalar(
            lambda t: float(cost(np.array([t]))[0]),
            bounds=(grid[k] - dt, grid[k] + dt),
            method="bounded",
            options={"xatol": 1e-10},
        )
        t_best = float(res.x) if res.fun <= c[k] else float(grid[k])
        return t_best % self.period

    def distance(self, q: ArrayLike, *, points: int = 720) -> float:
        """Geometric distance ``min_tau ||(theta, phi) - (theta_ref, phi_ref)(tau)||`` [rad]."""
        qv = np.asarray(q, dtype=float).reshape(3)
        t = self.closest_tau(qv, points=points)
        return float(np.hypot(*(qv[:2] - self.sample(np.array([t])).q[0, :2])))

    # ------------------------------------------------------------ assumptions
    def _check_grid(self) -> NDArray[np.float64]:
        return np.linspace(0.0, self.period, CHECK_POINTS + 1)

    def _check_regular_and_inside(self) -> None:
        t = self._check_grid()
        q, m = self._raw(t)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(m[:, :2]))):
            k = int(np.argmax(~np.all(np.isfinite(np.hstack([q, m[:, :2]])), axis=1)))
            raise PathAssumptionError(
                f"path {self.name!r}: q_ref is not finite at tau = {t[k]:.6g}",
                assumption=3,
                tau=float(t[k]),
            )
        speed_tau = np.hypot(m[:, 0], m[:, 1])
        scale = max(float(np.max(speed_tau)), 1e-300)
        k = int(np.argmin(speed_tau))
        if speed_tau[k] <= 1e-6 * scale or speed_tau[k] == 0.0:
            raise PathAssumptionError(
                f"path {self.name!r} violates Assumption 2 (regular curve): "
                f"||d(theta_ref, phi_ref)/d tau|| = {speed_tau[k]:.3g} at tau = {t[k]:.6g}; "
                "it must stay > 0 so that the heading gamma_ref is defined",
                assumption=2,
                tau=float(t[k]),
            )
        theta, phi = q[:, 0], q[:, 1]
        bad = (theta < 0.0) | (theta >= THETA_MAX)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise PathAssumptionError(
                f"path {self.name!r} violates Assumption 3 (range inside Q): theta_ref = {theta[k]:.6g} rad "
                f"at tau = {t[k]:.6g}; allowed 0 <= theta < pi/2",
                assumption=3,
                tau=float(t[k]),
            )
        bad = np.abs(phi) >= PHI_MAX
        if np.any(bad):
            k = int(np.argmax(bad))
            raise PathAssumptionError(
                f"path {self.name!r} violates Assumption 3 (range inside Q): phi_ref = {phi[k]:.6g} rad "
                f"at tau = {t[k]:.6g}; allowed -pi/2 < phi < pi/2",
                assumption=3,
                tau=float(t[k]),
            )
        gap = float(np.max(np.abs(q[-1, :2] - q[0, :2])))
        if gap > 1e-8 * max(1.0, float(np.max(np.abs(q[:, :2])))):
            raise PathAssumptionError(
                f"path {self.name!r} is not periodic with period {self.period:.6g}: "
                f"(theta, phi) differ by {gap:.3g} rad between tau = 0 and tau = period",
                assumption=3,
                tau=float(self.period),
            )

    def _build_unwrapping(self) -> None:
        """Locate the jumps of atan2 along one period to make gamma_ref continuous."""
        n = CHECK_POINTS
        t = np.linspace(0.0, self.period, n + 1)
        q, _ = self._raw(t)
        jumps = np.diff(q[:, 2])
        idx = np.nonzero(np.abs(jumps) > np.pi)[0]
        locs: list[float] = []
        steps: list[int] = []
        for i in idx:
            lo, hi = t[i], t[i + 1]
            g_lo = q[i, 2]
            for _ in range(60):  # bisection on the branch cut
                mid = 0.5 * (lo + hi)
                g_mid = self._raw(np.array([mid]))[0][0, 2]
                if abs(g_mid - g_lo) > np.pi:
                    hi = mid
                else:
                    lo = mid
            locs.append(hi)
            steps.append(-int(np.sign(jumps[i])))
        self._jump_tau = np.array(locs)
        self._jump_step = np.array(steps, dtype=int)
        #: Winding number: gamma_ref(tau + period) = gamma_ref(tau) + 2*pi*winding.
        self.winding = int(np.sum(self._jump_step)) + round((q[-1, 2] - q[0, 2]) / (2 * np.pi))

    def _heading_offset(self, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        cycles = np.floor(tau / self.period)
        local = tau - cycles * self.period
        k = np.zeros_like(tau)
        for loc, step in zip(self._jump_tau, self._jump_step, strict=True):
            k += step * (local >= loc)
        return np.asarray(k + self.winding * cycles)

    def check_admissibility(
        self,
        kite: KiteParameters,
        wind: tuple[float, float] = (10.0, 0.0),
        reel_rate: float = 0.0,
        tether_length: float | None = None,
        *,
        u_gamma_max: float | None = None,
    ) -> None:
        """Check Assumption 4 for ``kite`` flying the path in ``wind`` with turn rates up to ``u_gamma_max``.

        The path is flown on the reference (zero error) at the model speed
        ``s(q_ref(tau))``; the virtual point then moves at
        ``tau_dot = s / ||(theta', phi' cos theta)||`` and the required turn
        rate is ``gamma_ref'(tau) * tau_dot``.

        Raises
        ------
        PathAssumptionError
            If the speed is not positive or the turn rate exceeds
            ``u_gamma_max`` [rad/s] (default: the path's) somewhere.
        """
        if not isinstance(kite, KiteParameters):
            raise ConfigurationError(f"kite must be a kitempfc.KiteParameters, got {kite!r} ({type(kite).__name__})")
        limit = self.u_gamma_max if u_gamma_max is None else v.positive("u_gamma_max", u_gamma_max)
        length = kite.tether_length if tether_length is None else v.positive("tether_length", tether_length, unit="m")
        wv = v.vector("wind (v_x, v_y) [m/s]", wind, 2)
        z = v.finite("reel_rate", reel_rate, unit="m/s")
        t = self._check_grid()
        q, m = self._raw(t)
        s = speed(q.T, wv, kite.glide_ratio, length, z)
        k = int(np.argmin(s))
        if not s[k] > 0.0:
            raise PathAssumptionError(
                f"path {self.name!r} violates Assumption 4 (input admissibility): the kite speed "
                f"s = {s[k]:.3g} rad/s at tau = {t[k]:.6g} is not positive in wind {wind} m/s",
                assumption=4,
                tau=float(t[k]),
            )
        metric_speed = np.hypot(m[:, 0], m[:, 1] * np.cos(q[:, 0]))
        rate = np.abs(m[:, 2]) * s / metric_speed
        k = int(np.argmax(rate))
        if rate[k] > limit:
            raise PathAssumptionError(
                f"path {self.name!r} violates Assumption 4 (input admissibility): at tau = {t[k]:.6g} "
                f"the required turn rate is {rate[k]:.4g} rad/s, more than u_gamma_max = "
                f"{limit:g} rad/s at the nominal speed {s[k]:.3g} rad/s",
                assumption=4,
                tau=float(t[k]),
            )


def path_error(q: ArrayLike, q_ref: ArrayLike) -> NDArray[np.float64]:
    """Path-following error ``e = q - q_ref`` with the heading part wrapped.

    Broadcasts over leading dimensions (``q`` and ``q_ref`` of shape ``(..., 3)``).
    """
    qa = np.asarray(q, dtype=float)
    qr = np.asarray(q_ref, dtype=float)
    e = qa - qr
    e[..., 2] = wrap_angle(e[..., 2])
    return e


# --------------------------------------------------------------------- library
_LEMNISCATE = PathFamily(
    lambda tau, p: p["h"] + p["a"] * ca.sin(2 * tau),
    lambda tau, p: 4 * p["a"] * ca.cos(tau),
    ("h", "a"),
    name="lemniscate",
)

_CIRCLE = PathFamily(
    lambda tau, p: p["theta0"] + p["radius"] * ca.sin(tau),
    lambda tau, p: p["phi0"] + p["radius"] * ca.cos(tau) / ca.cos(p["theta0"]),
    ("theta0", "phi0", "radius"),
    name="circle",
)


def lemniscate(h: float = math.pi / 6, a: float = 0.2, **kwargs: Any) -> Path:
    r"""Lemniscate of eq. (13): ``theta = h + a sin(2 tau)``, ``phi = 4 a cos(tau)``.

    Parameters
    ----------
    h : float
        Mean elevation [rad]. Paper: pi/6 (reel-out), pi/4 (reel-in).
    a : float
        Size parameter [rad]. Paper: 0.2.
    **kwargs
        Passed to :class:`Path` (``kite``, ``wind``, ``u_gamma_max``, ``check_admissibility``).
    """
    return Path(_LEMNISCATE, {"h": h, "a": a}, **kwargs)


def circle(theta0: float = 0.5, phi0: float = 0.0, radius: float = 0.2, **kwargs: Any) -> Path:
    """An (approximately round) loop around ``(theta0, phi0)``; its heading passes +-pi.

    ``theta = theta0 + r sin(tau)``, ``phi = phi0 + r cos(tau) / cos(theta0)``.
    Flown counter-clockwise in the (phi, theta) plane, so ``gamma_ref`` gains
    ``-2 pi`` per period.
    """
    return Path(_CIRCLE, {"theta0": theta0, "phi0": phi0, "radius": radius}, **kwargs)
