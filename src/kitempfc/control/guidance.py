r"""Classical kite guidance: a target point on the path ahead and a heading loop with turn-rate feed-forward.

The law used on real soft kites, in the structure of Jehle & Schmehl (C. Jehle, R. Schmehl,
"Applied tracking control for kite power systems", *J. Guidance, Control, and Dynamics*
37(4), 2014): the path is projected onto the unit sphere, a target point is taken on it ahead
of the kite, the desired flight direction is the great-circle bearing to the target in the
kite's local tangent plane, and a course controller turns the kite towards it, with a turn-rate
feed-forward from the path's curvature; the inner loop acts on the direction of the kite's
velocity on the sphere (the "velocity angle" of Fagiano, Zgraggen, Morari & Khammash,
"Automatic crosswind flight of tethered wings for airborne wind energy: modeling, control
design, and experimental results", *IEEE Trans. Control Systems Technology* 22(4), 2014),
which in this library's model is the heading ``gamma`` itself, steered by ``u_gamma = gamma_dot``.
The steering-law inversion of those papers (yaw rate from steering input) is not needed: the
model's input is the heading rate. The look-ahead on the path (instead of fixed attractor
points) and the PD loop on the wrapped error are this module's choices within that structure.

Per controller sample, with the measured ``q = (theta, phi, gamma)``:

1. **Closest point** ``tau_c``: the local minimiser of
   ``(theta - theta_ref)^2 + cos^2(theta) (phi - phi_ref)^2`` near the previous ``tau_c``
   (a window of ``window = (back, ahead)`` in ``tau``, so that it does not jump at the crossing
   of a figure of eight); at the first sample the global minimiser
   (:meth:`~kitempfc.system.paths.Path.closest_tau`).
2. **Target point** ``tau_t``: the path point at arc length ``d`` (``look_ahead`` [rad] on the
   unit sphere) ahead of ``tau_c``, ``int_{tau_c}^{tau_t} ||m||_S dtau = d`` with
   ``||m||_S = ||(theta', phi' cos theta)||``.
3. **Desired heading**: the initial bearing of the great circle from the kite to the target,

   .. math::

      \gamma_d = \operatorname{atan2}\bigl(\cos\theta_t \sin(\phi_t-\phi),\;
      \cos\theta\sin\theta_t - \sin\theta\cos\theta_t\cos(\phi_t-\phi)\bigr)

   (``gamma = 0`` towards the zenith, ``+pi/2`` towards increasing ``phi``: the heading
   convention of ``docs/conventions.md``), and the wrapped error
   ``e_gamma = wrap(gamma_d - gamma)`` in ``(-pi, pi]``.
4. **Heading loop** (PD on the wrapped error, feed-forward at the target):

   .. math::

      u_\gamma = \operatorname{sat}_{u_\gamma^{max}}\Bigl(\kappa(\tau_t)\, s
      + k_p\, e_\gamma + k_d\, \frac{\operatorname{wrap}(e_{\gamma,k} - e_{\gamma,k-1})}{\delta}\Bigr),
      \qquad \kappa = \frac{\gamma_{ref}'(\tau)}{\|m(\tau)\|_S},

   ``kappa`` the geodesic curvature of the path [1/rad] (turn of the path heading per arc
   length) and ``s`` the model speed at the kite [rad/s]: the turn rate a kite on the path at
   the target needs. The derivative term is zero at the first sample after a reset.

The virtual-point component of the command is the rate of the closest point,
``u_tau = max(0, m_S . v / ||m||_S^2)`` with ``v = s (cos gamma, sin gamma)`` the kite's velocity
on the sphere, so the simulator logs ``tau`` between samples; it never reaches the kite.
Commands are always finite; a non-finite intermediate value (e.g. a zero speed) gives
``u_gamma = 0`` for the sample (status ``"hold"``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as val
from .._build.codegen import BufferedFunction
from ..errors import ConfigurationError
from ..ocp import MPFCConfig
from ..system.model import KiteParameters, check_state, speed, wrap_angle
from ..system.paths import Path, path_error
from .interface import HeadingRateCommand, checked_options, controller_setup, require_path
from .types import StepResult

__all__ = ["GuidanceController", "GuidanceInput", "GuidanceOptions", "great_circle_bearing"]

#: Grid points of the local closest-point search and of the look-ahead integration.
_SEARCH_POINTS = 41
_ARC_POINTS = 33


class _Geometry:
    """``q_ref`` and ``m`` of a path at ``n`` parameter values in one buffered CasADi call.

    The heading is the raw ``atan2`` of the family (only wrapped differences are used), which makes it
    several times cheaper than :meth:`Path.sample` per call.
    """

    def __init__(self, path: Path) -> None:
        fam = path.family
        tau = ca.SX.sym("tau")
        p = ca.SX.sym("p", fam.n_parameters)
        self._f = ca.Function("guidance_geometry", [tau, p], [fam.reference(tau, p), fam.tangent(tau, p)])
        self._path = path
        self._p = path.parameter_vector.copy()
        self._maps: dict[int, BufferedFunction] = {}

    def sample(self, taus: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(q_ref, m)``, each of shape ``(n, 3)``, at the ``n`` values ``taus``."""
        n = int(taus.size)
        if self._p.size == 0:  # no parameters to share: the path's own evaluation
            smp = self._path.sample(taus)
            return smp.q, smp.m
        bf = self._maps.get(n)
        if bf is None:
            bf = BufferedFunction(self._f.map(f"guidance_geometry_{n}", "serial", n, [1], []))
            bf.inputs[1][:] = self._p
            self._maps[n] = bf
        bf.inputs[0][:] = taus
        bf.eval()
        return bf.outputs[0].reshape(n, 3).copy(), bf.outputs[1].reshape(n, 3).copy()


def great_circle_bearing(theta: float, phi: float, theta_t: float, phi_t: float) -> float:
    """Initial bearing [rad] of the great circle from ``(theta, phi)`` to ``(theta_t, phi_t)``.

    Elevation ``theta`` plays the latitude, azimuth ``phi`` the longitude; the result is a heading
    in the library's convention (``0`` towards the zenith, ``+pi/2`` towards increasing ``phi``),
    in ``(-pi, pi]``.
    """
    dphi = phi_t - phi
    y = math.cos(theta_t) * math.sin(dphi)
    x = math.cos(theta) * math.sin(theta_t) - math.sin(theta) * math.cos(theta_t) * math.cos(dphi)
    return math.atan2(y, x)


def _window(value: Any) -> tuple[float, float]:
    try:
        back, ahead = value
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"window must be a pair (back, ahead) of numbers > 0, got {value!r}") from exc
    return (val.positive("window[0] (back)", back), val.positive("window[1] (ahead)", ahead))


def _flag(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigurationError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


@dataclass(frozen=True)
class GuidanceOptions:
    """Gains and geometry of the guidance law (frozen, validated, hashable; see the module docstring).

    Parameters
    ----------
    look_ahead : float
        Arc length ``d`` [rad] on the unit sphere from the closest point to the target, > 0 and
        below a quarter of a great circle (``pi/2``). Default 0.05 rad (5 m at L = 100 m).
    heading_gain : float
        Proportional gain ``k_p`` [1/s] of the heading loop, > 0. Default 4.
    heading_damping : float
        Derivative gain ``k_d`` [-] on the wrapped heading error, >= 0. Default 0.3.
    feedforward : bool
        Add the turn-rate feed-forward ``kappa(tau_t) s``. Default True.
    window : (float, float)
        Search window ``(back, ahead)`` in ``tau`` around the previous closest point, each > 0.
        Default ``(0.3, 0.6)``.
    """

    look_ahead: float = 0.05
    heading_gain: float = 4.0
    heading_damping: float = 0.3
    feedforward: bool = True
    window: tuple[float, float] = (0.3, 0.6)

    def __post_init__(self) -> None:
        d = val.positive("look_ahead", self.look_ahead, unit="rad")
        if not d < math.pi / 2:
            raise ConfigurationError(
                f"look_ahead must be < pi/2 rad (a quarter of a great circle), got {self.look_ahead!r}"
            )
        object.__setattr__(self, "look_ahead", d)
        object.__setattr__(self, "heading_gain", val.positive("heading_gain k_p", self.heading_gain, unit="1/s"))
        object.__setattr__(self, "heading_damping", val.nonnegative("heading_damping k_d", self.heading_damping))
        object.__setattr__(self, "feedforward", _flag("feedforward", self.feedforward))
        object.__setattr__(self, "window", _window(self.window))

    def replace(self, **changes: Any) -> GuidanceOptions:
        """Return a copy with some fields changed (validated again)."""
        return val.replace_fields(self, changes)


@dataclass(frozen=True)
class GuidanceInput:
    """One evaluation of the guidance law, with its intermediate values.

    Attributes
    ----------
    u : ndarray (2,)
        ``(u_tau [1/s], u_gamma [rad/s])``, finite, ``u_tau >= 0``, ``|u_gamma| <= u_gamma_max``.
    tau_closest, tau_target : float
        Closest point and target point on the path [-].
    heading_target : float
        Desired heading ``gamma_d`` [rad].
    heading_error : float
        ``wrap(gamma_d - gamma)`` [rad].
    feedforward : float
        Turn-rate feed-forward ``kappa(tau_t) s`` [rad/s] (0 when off).
    speed : float
        Model speed ``s`` at the kite [rad/s].
    saturated : bool
        Whether ``u_gamma`` was clipped at ``u_gamma_max``.
    mode : str
        ``"guidance"``, or ``"hold"`` when a non-finite value forced ``u_gamma = 0``.
    """

    u: NDArray[np.float64]
    tau_closest: float
    tau_target: float
    heading_target: float
    heading_error: float
    feedforward: float
    speed: float
    saturated: bool
    mode: str


class GuidanceController(HeadingRateCommand):
    """Target-point guidance with a PD heading loop and turn-rate feed-forward (module docstring).

    Parameters
    ----------
    path : Path
        Reference path.
    kite : KiteParameters, optional
        Kite of the speed law used by the feed-forward (default :class:`KiteParameters`).
    config : MPFCConfig, optional
        Supplies the sampling time ``dt`` [s], ``u_gamma_max`` [rad/s] and ``u_tau_max`` (default:
        the paper's values); its weights and horizon are not used.
    options : GuidanceOptions, optional
        Gains and geometry (default :class:`GuidanceOptions` ()).
    **fields
        Fields of :class:`GuidanceOptions` given directly (``look_ahead=0.15``); they override
        ``options``.

    Attributes
    ----------
    name : str
        ``"guidance"``.
    """

    name = "guidance"

    def __init__(
        self,
        path: Path,
        kite: KiteParameters | None = None,
        config: MPFCConfig | None = None,
        *,
        options: GuidanceOptions | None = None,
        **fields: Any,
    ) -> None:
        self.kite, self.config = controller_setup(path, kite, config)
        opts = checked_options(options, GuidanceOptions)
        self.options = opts.replace(**fields) if fields else opts
        self._path = path
        self._geometry = _Geometry(path)
        self._tau: float | None = None
        self._last_error: float | None = None

    # ------------------------------------------------------------- interface
    @property
    def tau(self) -> float | None:
        """Closest point of the last sample (``None`` before the first step)."""
        return self._tau

    def set_path(self, path: Path) -> None:
        """Switch to another path (any family); the closest point is searched globally at the next step."""
        require_path(path)
        if path is not self._path:
            self._path = path
            self._geometry = _Geometry(path)
            self._tau = None

    def reset(self, tau: float | None = None) -> None:
        """Forget the closest point and the heading-error history; optionally set ``tau``."""
        self._tau = None if tau is None else val.finite("tau", tau)
        self._last_error = None

    # ------------------------------------------------------------------ law
    def closest(self, q: ArrayLike, tau: float | None = None) -> float:
        """Closest path point to ``q``: near ``tau`` (local window) or, without ``tau``, over the whole path."""
        qv = check_state(q, name="state q")
        if tau is not None:
            tau = val.finite("tau", tau)
        pth = self._path
        cos2 = math.cos(float(qv[0])) ** 2
        weights = np.array([1.0, cos2, 0.0])
        if tau is None:
            return pth.closest_tau(qv, weights=weights)
        back, ahead = self.options.window
        lo, hi = tau - back, tau + ahead
        grid = np.linspace(lo, hi, _SEARCH_POINTS)
        geo = self._geometry
        q_ref, m_ref = geo.sample(grid)
        err = path_error(qv, q_ref)
        i = int(np.argmin(np.sum(weights * err**2, axis=1)))
        t, e, m = float(grid[i]), err[i], m_ref[i]
        for it in range(8):  # Gauss-Newton on the weighted distance, from the best grid point
            if it:
                q1, m1 = geo.sample(np.array([t]))
                e, m = path_error(qv, q1[0]), m1[0]
            den = float(m[0] ** 2 + cos2 * m[1] ** 2)
            if not den > 0:
                break
            step = float(np.clip((e[0] * m[0] + cos2 * e[1] * m[1]) / den, -0.1, 0.1))
            t = min(max(t + step, lo), hi)
            if abs(step) < 1e-9:
                break
        return t

    def target(self, tau_c: float) -> float:
        """The path point at arc length ``look_ahead`` [rad] ahead of ``tau_c``."""
        tau_c = val.finite("tau_c", tau_c)
        d = self.options.look_ahead
        rate0 = self._arc_rate(np.array([tau_c]))[0]
        span = 2.0 * d / max(rate0, 1e-9)
        for _ in range(8):  # widen the grid until it covers the look-ahead
            grid = np.linspace(tau_c, tau_c + span, _ARC_POINTS)
            rate = self._arc_rate(grid)
            arc = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(grid))])
            if arc[-1] >= d:
                return float(np.interp(d, arc, grid))
            span *= 2.0
        return float(tau_c + span)  # pragma: no cover - a regular path covers d within 2^8 spans

    def control(
        self,
        q: ArrayLike,
        tau_c: float,
        *,
        wind: ArrayLike = (10.0, 0.0),
        tether_length: float | None = None,
        reel_rate: float = 0.0,
        last_error: float | None = None,
    ) -> GuidanceInput:
        """The guidance law at ``q`` with closest point ``tau_c`` (``last_error``: previous ``e_gamma``)."""
        qv = check_state(q, name="state q")
        tau_c = val.finite("tau_c", tau_c)
        wv = val.vector("wind", wind, 2)
        L = val.positive("tether_length", self.kite.tether_length if tether_length is None else tether_length, unit="m")
        z = val.finite("reel_rate", reel_rate, unit="m/s")
        if last_error is not None:
            last_error = val.finite("last_error", last_error, unit="rad")
        opts, cfg = self.options, self.config
        th, ph, ga = float(qv[0]), float(qv[1]), float(wrap_angle(float(qv[2])))
        s = float(speed((th, ph, ga), (float(wv[0]), float(wv[1])), self.kite.glide_ratio, L, z))
        tau_t = self.target(tau_c)
        q_ref, m_ref = self._geometry.sample(np.array([tau_c, tau_t]))
        q_t, m_t = q_ref[1], m_ref[1]
        gamma_d = great_circle_bearing(th, ph, float(q_t[0]), float(q_t[1]))
        e_gamma = float(wrap_angle(gamma_d - ga))
        ff = 0.0
        if opts.feedforward:
            ms_t = math.hypot(float(m_t[0]), float(m_t[1]) * math.cos(float(q_t[0])))
            ff = float(m_t[2]) / max(ms_t, 1e-12) * s
        de = 0.0 if last_error is None else float(wrap_angle(e_gamma - last_error)) / cfg.dt
        u_gamma = ff + opts.heading_gain * e_gamma + opts.heading_damping * de
        m_c = m_ref[0]
        mc_s = (float(m_c[0]), float(m_c[1]) * math.cos(float(q_ref[0, 0])))
        den = mc_s[0] ** 2 + mc_s[1] ** 2
        u_tau = s * (mc_s[0] * math.cos(ga) + mc_s[1] * math.sin(ga)) / den if den > 0 else 0.0
        mode = "guidance"
        if not (math.isfinite(u_gamma) and math.isfinite(gamma_d)):
            u_gamma, mode = 0.0, "hold"
        gmax = cfg.u_gamma_max
        saturated = abs(u_gamma) > gmax
        u_gamma = min(max(u_gamma, -gmax), gmax)
        u_tau = min(max(u_tau, 0.0), cfg.u_tau_max) if math.isfinite(u_tau) else 0.0
        return GuidanceInput(
            u=np.array([u_tau, u_gamma]),
            tau_closest=float(tau_c),
            tau_target=tau_t,
            heading_target=gamma_d,
            heading_error=e_gamma,
            feedforward=ff,
            speed=s,
            saturated=saturated,
            mode=mode,
        )

    def step(
        self,
        q: ArrayLike,
        *,
        wind: ArrayLike = (10.0, 0.0),
        tether_length: float | None = None,
        reel_rate: float = 0.0,
        speed_estimate: float | None = None,
    ) -> StepResult:
        """One sample of the closed loop (same interface as :meth:`MPFController.step`).

        ``speed_estimate`` is accepted for interface compatibility and ignored (the feed-forward
        uses the model speed at ``q``).
        """
        qv = check_state(q, name="measured state q")
        qv[2] = wrap_angle(float(qv[2]))
        t0 = time.perf_counter()
        tau_c = self.closest(qv, self._tau)
        gi = self.control(
            qv, tau_c, wind=wind, tether_length=tether_length, reel_rate=reel_rate, last_error=self._last_error
        )
        elapsed = time.perf_counter() - t0
        self._tau = tau_c
        self._last_error = gi.heading_error
        e = path_error(qv, self._geometry.sample(np.array([tau_c]))[0][0])
        return StepResult(
            u=gi.u,
            tau=tau_c,
            error=e,
            success=True,
            status=gi.mode,
            iterations=0,
            solve_time=elapsed,
        )

    # ------------------------------------------------------------- internals
    def _arc_rate(self, taus: NDArray[np.float64]) -> NDArray[np.float64]:
        q_ref, m_ref = self._geometry.sample(taus)
        return np.asarray(np.hypot(m_ref[:, 0], m_ref[:, 1] * np.cos(q_ref[:, 0])), dtype=float)
