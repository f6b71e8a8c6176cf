r"""Flying the path in the frame of the wind, with the path's assumptions re-checked in the wind.

The paper's path lives in the ground frame, whose x axis points downwind at ``phi = 0``. When
the wind turns by :math:`\psi_w` the same path is flown off the wind's axis: the kite is slower
on one side, the turn rates change, and the path can violate Assumption 4 (a speed ``s <= 0``
on the upwind side). :class:`WindFrameController` wraps a path-following controller
(:class:`~kitempfc.control.types.PathFollowingController`, e.g. an
:class:`~kitempfc.control.mpfc.MPFController`) and

* with ``PathFrame.WIND`` flies the path in the frame of the (estimated mean) wind direction
  :math:`\psi_w`: the controller sees the state :math:`(\vartheta, \varphi - \psi_w, \gamma)`
  and the wind rotated by :math:`-\psi_w`; its predicted trajectory is mapped back
  (:math:`\varphi + \psi_w`). The heading is unchanged by the rotation about the vertical
  (``docs/ocp.md``, *Path in the wind frame*), and so is the path error;
* re-checks the path's assumptions each time the wind speed or direction, the tether length or
  the reel rate changes by more than a resolution (the results are cached by the rounded
  values): Assumption 4 (positive speed, turn rate within ``u_gamma_max``) in the wind relative
  to the frame flown, and, in the wind frame, Assumption 3 for the rotated path
  (``|phi_ref + psi_w| < pi/2``: a wide path turned with the wind can leave the ground frame's
  Q). Assumption 2 (a regular curve) does not depend on the wind: it holds from construction;
* when the path fails the check, reports a :class:`~kitempfc.control.types.StepEvent` in
  the step's ``events`` and flies the first of the ``fallback_paths`` (same family, e.g. the
  same lemniscate lowered) that passes; when the path passes again it is flown again.
  Without an admissible fallback the path followed is kept and the event says so.

``PathFrame.GROUND`` keeps the ground frame (the controller as it is) and only re-checks and
falls back: the path supervisor of a controller flown in the ground frame.

The check is the turn-rate check of the paper by default; ``check`` replaces it, e.g. with the
check of a prediction model's own turn authority (:class:`ModelPathCheck`: the steering the
dynamic steering model needs within its range). ``fallback_paths`` may be a function of the
nominal path, so that every path of a schedule (reel-out, reel-in) has its own fallbacks; a
nominal path the controller refuses when it is set is flown on its first admissible fallback,
and ``restore_after`` keeps a fallback until the nominal has passed the check that long (no
switching back and forth in a gusty wind at the bound).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as v
from ..errors import ConfigurationError, PathAssumptionError, StateError
from ..system.model import PHI_MAX, KiteParameters, check_state, wrap_angle
from ..system.paths import Path
from ..system.plants import InputKind
from .interface import checked_options
from .step_inputs import tether_and_reel
from .types import PathFollowingController, StepEvent, StepEventKind, StepResult

if TYPE_CHECKING:
    from ..ocp.config import MPFCConfig
    from ..ocp.models import PredictionModel

__all__ = ["ModelPathCheck", "PathCheck", "PathFrame", "WindFrameController", "WindFrameOptions"]


class PathCheck(Protocol):
    """Assumption 4 for a path in a wind: returns if the controller can fly it, else raises
    :class:`~kitempfc.errors.PathAssumptionError` saying where and why."""

    def __call__(self, path: Path, wind: tuple[float, float], reel_rate: float, tether_length: float) -> None:
        """Check ``path`` in ``wind`` [m/s] at ``reel_rate`` [m/s] and ``tether_length`` [m]."""
        ...


@dataclass(frozen=True)
class TurnRateCheck:
    """The paper's check: a positive speed and a turn rate within ``u_gamma_max`` [rad/s] for ``kite``."""

    kite: KiteParameters
    u_gamma_max: float

    def __call__(self, path: Path, wind: tuple[float, float], reel_rate: float, tether_length: float) -> None:
        path.check_admissibility(self.kite, wind, reel_rate, tether_length, u_gamma_max=self.u_gamma_max)


@dataclass(frozen=True)
class ModelPathCheck:
    """The check of a prediction model (:meth:`~kitempfc.ocp.models.PredictionModel.check_path`) for
    ``kite`` and ``config``: for the dynamic steering model, the steering within its range.

    ``tether_length`` [m] and ``reel_rate`` [m/s], if given, replace the current ones: the path is
    then checked in the wind flown at the conditions it was designed for (a winch that shortens the
    tether in a lull changes the turn rates the path needs, and is itself the answer to the lull).
    """

    model: PredictionModel
    kite: KiteParameters
    config: MPFCConfig
    tether_length: float | None = None
    reel_rate: float | None = None

    def __call__(self, path: Path, wind: tuple[float, float], reel_rate: float, tether_length: float) -> None:
        self.model.check_path(
            path,
            self.kite,
            self.config,
            wind=wind,
            reel_rate=reel_rate if self.reel_rate is None else self.reel_rate,
            tether_length=tether_length if self.tether_length is None else self.tether_length,
        )


#: Fallback paths: a fixed sequence, or the fallbacks of each nominal path.
FallbackPaths = Sequence[Path] | Callable[[Path], Sequence[Path]]


class PathFrame(enum.Enum):
    """The frame the path's ``(theta, phi)`` are given in when flown."""

    #: the frame of the (estimated mean) wind direction: x downwind
    WIND = "wind"
    #: the ground frame of the paper (the path as given); only the re-check and the fallback
    GROUND = "ground"


@dataclass(frozen=True)
class WindFrameOptions:
    r"""Options of :class:`WindFrameController`.

    Parameters
    ----------
    frame : PathFrame
        Where the path is flown. Default ``PathFrame.WIND``.
    direction_time_constant : float
        Time constant [s] (>= 0) of a first-order filter on the wind direction
        :math:`\psi_w` (wrapped differences); 0 (default): the direction of the wind given
        to each step (an estimator's mean wind).
    speed_resolution : float
        Wind speed step [m/s] (> 0) of the re-check: the check is made at the speed rounded
        to it, and repeated only when the rounded value changes. Default 0.25 m/s.
    direction_resolution : float
        Step [rad] (> 0) of the wind direction relative to the frame flown. Default 1° (0.0175).
    length_resolution : float
        Step [m] (> 0) of the tether length. Default 1 m.
    reel_rate_resolution : float
        Step [m/s] (> 0) of the reel rate. Default 0.05 m/s.
    restore_after : float
        Time [s] (>= 0) the nominal path must pass the check, at every step, before it is
        flown again instead of a fallback. Default 0: at the first step it passes.
    """

    frame: PathFrame = PathFrame.WIND
    direction_time_constant: float = 0.0
    speed_resolution: float = 0.25
    direction_resolution: float = math.radians(1.0)
    length_resolution: float = 1.0
    reel_rate_resolution: float = 0.05
    restore_after: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.frame, PathFrame):
            raise ConfigurationError(
                f"frame must be a kitempfc PathFrame ({', '.join(f.name for f in PathFrame)}), got {self.frame!r}"
            )
        put = object.__setattr__
        put(
            self,
            "direction_time_constant",
            v.nonnegative("direction_time_constant", self.direction_time_constant, unit="s"),
        )
        put(self, "speed_resolution", v.positive("speed_resolution", self.speed_resolution, unit="m/s"))
        put(self, "direction_resolution", v.positive("direction_resolution", self.direction_resolution, unit="rad"))
        put(self, "length_resolution", v.positive("length_resolution", self.length_resolution, unit="m"))
        put(self, "reel_rate_resolution", v.positive("reel_rate_resolution", self.reel_rate_resolution, unit="m/s"))
        put(self, "restore_after", v.nonnegative("restore_after", self.restore_after, unit="s"))


_Key = tuple[int, int, int, int, int]


class WindFrameController:
    """A path-following controller (e.g. an :class:`~kitempfc.control.mpfc.MPFController`) flying its path in the
    wind frame, with re-check and fallback paths.

    Parameters
    ----------
    controller : PathFollowingController
        The controller (built for the path's family); this wrapper owns it from now on.
    options : WindFrameOptions, optional
    fallback_paths : sequence of Path, or a function of the nominal path giving them
        Paths of the controller's family tried in order when the path followed fails
        Assumption 4 in the current wind (e.g. the same lemniscate at a lower elevation,
        where the kite is faster, or wider). Each must pass ``check`` in its wind.
    check : PathCheck, optional
        The admissibility check; default the paper's turn-rate check with the controller's
        ``u_gamma_max`` (:class:`TurnRateCheck`).
    path : Path, optional
        The nominal path, when the controller was built on one of its fallbacks because the
        nominal one is not admissible at the start; default the controller's path.
    """

    def __init__(
        self,
        controller: PathFollowingController,
        options: WindFrameOptions | None = None,
        *,
        fallback_paths: FallbackPaths = (),
        check: PathCheck | None = None,
        path: Path | None = None,
    ) -> None:
        if not isinstance(controller, PathFollowingController):
            raise ConfigurationError(
                "controller must be a path-following controller (the controller contract with path and "
                f"u_gamma_max, e.g. a kitempfc.MPFController), got {type(controller).__name__}"
            )
        opts = checked_options(options, WindFrameOptions)
        if check is not None and not callable(check):
            raise ConfigurationError(f"check must be a PathCheck (path, wind, reel_rate, tether_length), got {check!r}")
        if path is not None and (not isinstance(path, Path) or path.family is not controller.path.family):
            raise ConfigurationError(
                f"path must be a Path of the controller's family {controller.path.family.name!r}, got {path!r}"
            )
        self.controller = controller
        self.options = opts
        self._check: PathCheck = check if check is not None else TurnRateCheck(controller.kite, controller.u_gamma_max)
        self._fallbacks_of: dict[Path, tuple[Path, ...]] = {}  # nominal path -> its checked fallbacks
        self._make_fallbacks: Callable[[Path], Sequence[Path]]
        if callable(fallback_paths):
            self._make_fallbacks = fallback_paths
        elif isinstance(fallback_paths, Path) or not isinstance(fallback_paths, Sequence):
            raise ConfigurationError(f"fallback_paths must be a sequence of Path, got {fallback_paths!r}")
        else:
            fixed = self._checked_fallbacks(tuple(fallback_paths))
            self._make_fallbacks = lambda nominal: fixed
        self._nominal = controller.path if path is None else path
        self._admissible: dict[tuple[Path, _Key], str] = {}  # (path, rounded conditions) -> "" or why not
        self._psi: float | None = None
        self._nominal_ok: bool | None = None
        self._ok_steps = 0  # steps in a row the nominal path has passed the check
        self._stuck = False  # no admissible path at the last check
        self._phi_span: dict[Path, tuple[float, float]] = {}  # azimuth range [rad] of a path

    def _checked_fallbacks(self, paths: tuple[Path, ...]) -> tuple[Path, ...]:
        family = self.controller.path.family
        for i, fb in enumerate(paths):
            if not isinstance(fb, Path) or fb.family is not family:
                raise ConfigurationError(
                    f"fallback_paths[{i}] must be a Path of the controller's family {family.name!r}, got {fb!r}"
                )
            self._check(fb, fb.wind, 0.0, self.kite.tether_length)
        return paths

    @property
    def fallback_paths(self) -> tuple[Path, ...]:
        """The fallbacks of the nominal path, in the order they are tried."""
        return self._fallbacks(self._nominal)

    def _fallbacks(self, nominal: Path) -> tuple[Path, ...]:
        out = self._fallbacks_of.get(nominal)
        if out is None:
            out = self._fallbacks_of[nominal] = self._checked_fallbacks(tuple(self._make_fallbacks(nominal)))
        return out

    # ------------------------------------------------------------- protocol
    @property
    def dt(self) -> float:
        """The wrapped controller's sampling time [s]."""
        return self.controller.dt

    @property
    def command_bound(self) -> float:
        """The wrapped controller's command bound."""
        return self.controller.command_bound

    @property
    def u_gamma_max(self) -> float:
        """The wrapped controller's heading-rate bound [rad/s]."""
        return self.controller.u_gamma_max

    @property
    def kite(self) -> KiteParameters:
        """The wrapped controller's kite."""
        return self.controller.kite

    @property
    def command_kind(self) -> InputKind:
        """What ``u[1]`` is (the wrapped controller's)."""
        return self.controller.command_kind

    @property
    def path(self) -> Path:
        """The path to follow (the fallback, if flown, is :attr:`active_path`)."""
        return self._nominal

    @property
    def active_path(self) -> Path:
        """The path flown now: :attr:`path` or a fallback."""
        return self.controller.path

    @property
    def wind_direction(self) -> float | None:
        """The direction :math:`\\psi_w` [rad] of the frame flown (0 in the ground frame; ``None`` before a step)."""
        return self._psi

    def reset(self, tau: float | None = None) -> None:
        """Reset the controller, the wind direction and fly the path (not a fallback, if the controller
        takes it) again."""
        if self.controller.path is not self._nominal:
            self._fly(self._nominal)
        self.controller.reset(tau)
        self._psi = None
        self._nominal_ok = None
        self._ok_steps = 0
        self._stuck = False

    def set_path(self, path: Path) -> None:
        """Follow ``path`` (same family; the controller's rules); it is re-checked at the next step.

        If the controller refuses it (:class:`~kitempfc.errors.PathAssumptionError`), its first
        fallback the controller takes is flown; the error is raised only if it takes none.
        """
        if path is not self._nominal:
            self._nominal = path
            self._nominal_ok = None
            self._ok_steps = 0
        self._fly(path)

    def _fly(self, path: Path) -> None:
        """Set ``path`` on the controller, or else the first of its fallbacks the controller takes."""
        try:
            self.controller.set_path(path)
        except PathAssumptionError:
            for fb in self._fallbacks(path):
                try:
                    self.controller.set_path(fb)
                except PathAssumptionError:
                    continue
                return
            raise

    # ----------------------------------------------------------------- step
    def step(
        self,
        q: ArrayLike,
        *,
        wind: ArrayLike = (10.0, 0.0),
        tether_length: float | None = None,
        reel_rate: float = 0.0,
        speed_estimate: float | None = None,
        steering: float | None = None,
        kite_speed: float | None = None,
    ) -> StepResult:
        """The wrapped controller's step in the frame flown; arguments as :meth:`MPFController.step`.

        Raises
        ------
        StateError
            If the kite is more than 90° in azimuth from the wind direction (outside the
            wind frame's Q), besides the wrapped controller's input errors.
        """
        qv = check_state(q, name="measured state q")
        wv = v.vector("wind", wind, 2)
        L, z = tether_and_reel(self.kite, tether_length, reel_rate)
        psi = self._update_direction(wv)
        c, s = math.cos(psi), math.sin(psi)
        w_frame = np.array([c * wv[0] + s * wv[1], -s * wv[0] + c * wv[1]])
        events = self._select_path(w_frame, L, z)
        phi = float(qv[1]) - psi
        if not -PHI_MAX < phi < PHI_MAX:
            raise StateError(
                f"the kite's azimuth phi = {qv[1]:.4g} rad is {phi:.4g} rad from the wind direction psi_w = "
                f"{psi:.4g} rad: outside the wind frame's Q (allowed -pi/2 < phi - psi_w < pi/2)"
            )
        kwargs: dict[str, float] = {}
        if speed_estimate is not None:
            kwargs["speed_estimate"] = speed_estimate
        if steering is not None:
            kwargs["steering"] = steering
        if kite_speed is not None:
            kwargs["kite_speed"] = kite_speed
        res = self.controller.step(np.array([qv[0], phi, qv[2]]), wind=w_frame, tether_length=L, reel_rate=z, **kwargs)
        if self.options.frame is PathFrame.GROUND and self.controller.path is not self._nominal:
            res = dataclasses.replace(res, path=self.controller.path)
        if psi == 0.0 and not events:
            return res
        plan = res.plan
        if plan is not None:
            x_pred = plan.x_pred.copy()
            x_pred[:, 1] += psi
            plan = dataclasses.replace(plan, x_pred=x_pred)
        return dataclasses.replace(res, plan=plan, events=res.events + events)

    def _update_direction(self, wind: NDArray[np.float64]) -> float:
        """The frame's direction psi_w [rad] after this step's wind (filtered; kept if the wind is zero)."""
        if self.options.frame is PathFrame.GROUND:
            self._psi = 0.0
            return 0.0
        speed = math.hypot(float(wind[0]), float(wind[1]))
        if speed == 0.0:
            self._psi = 0.0 if self._psi is None else self._psi
            return self._psi
        target = math.atan2(float(wind[1]), float(wind[0]))
        tc = self.options.direction_time_constant
        if self._psi is None or tc == 0.0:
            self._psi = target
        else:
            alpha = -math.expm1(-self.dt / tc)
            self._psi = wrap_angle(self._psi + alpha * wrap_angle(target - self._psi))
        return self._psi

    def _key(self, w_frame: NDArray[np.float64], L: float, z: float) -> _Key:
        o = self.options
        speed = math.hypot(float(w_frame[0]), float(w_frame[1]))
        direction = math.atan2(float(w_frame[1]), float(w_frame[0])) if speed > 0 else 0.0
        psi = self._psi if self._psi is not None else 0.0
        return (
            round(psi / o.direction_resolution),
            round(speed / o.speed_resolution),
            round(direction / o.direction_resolution),
            round(L / o.length_resolution),
            round(z / o.reel_rate_resolution),
        )

    def _why_not(self, path: Path, key: _Key) -> str:
        """``""`` if ``path`` passes Assumption 4 at the rounded conditions ``key``, else the reason (cached)."""
        cached = self._admissible.get((path, key))
        if cached is not None:
            return cached
        o = self.options
        psi = key[0] * o.direction_resolution
        speed, direction = key[1] * o.speed_resolution, key[2] * o.direction_resolution
        wind = (speed * math.cos(direction), speed * math.sin(direction))
        L = max(key[3] * o.length_resolution, o.length_resolution)
        why = self._outside_q(path, psi)
        if not why:
            try:
                self._check(path, wind, key[4] * o.reel_rate_resolution, L)
            except PathAssumptionError as exc:
                why = str(exc)
        self._admissible[(path, key)] = why
        return why

    def _outside_q(self, path: Path, psi: float) -> str:
        """Why ``path`` turned by ``psi`` [rad] leaves Q (Assumption 3 in the ground frame), or ``""``."""
        if psi == 0.0:
            return ""
        span = self._phi_span.get(path)
        if span is None:
            phi = path.grid(2000).q[:, 1]
            span = self._phi_span[path] = (float(np.min(phi)), float(np.max(phi)))
        lo, hi = span[0] + psi, span[1] + psi
        if lo > -PHI_MAX and hi < PHI_MAX:
            return ""
        return (
            f"path {path!r} violates Assumption 3 (range inside Q) in the wind frame: turned by the wind direction "
            f"psi_w = {psi:.4g} rad its azimuth spans [{lo:.4g}, {hi:.4g}] rad; allowed -pi/2 < phi < pi/2"
        )

    def _select_path(self, w_frame: NDArray[np.float64], L: float, z: float) -> tuple[StepEvent, ...]:
        """Re-check the path in the wind flown; switch to a fallback or back; the events of the switch."""
        key = self._key(w_frame, L, z)
        why = self._why_not(self._nominal, key)
        ctrl = self.controller
        events: list[StepEvent] = []
        if not why:
            self._ok_steps += 1
            if ctrl.path is not self._nominal:
                if self._ok_steps * self.dt < self.options.restore_after - 1e-9:
                    return ()
                try:
                    ctrl.set_path(self._nominal)
                except PathAssumptionError:  # the controller's own check (in the path's wind) refuses it
                    return ()
                events.append(StepEvent(StepEventKind.PATH_RESTORED, f"{self._nominal!r} is admissible again"))
            self._nominal_ok = True
            self._stuck = False
            return tuple(events)
        self._ok_steps = 0
        if self._nominal_ok is not False:
            events.append(StepEvent(StepEventKind.PATH_INADMISSIBLE, why))
        self._nominal_ok = False
        for i, fb in enumerate(self._fallbacks(self._nominal)):
            if not self._why_not(fb, key):
                self._stuck = False
                if ctrl.path is not fb:
                    ctrl.set_path(fb)
                    events.append(StepEvent(StepEventKind.FALLBACK_PATH, f"flying fallback path {i}: {fb!r}"))
                return tuple(events)
        if not self._stuck:
            self._stuck = True
            active = "the path" if ctrl.path is self._nominal else f"fallback path {ctrl.path!r}"
            events.append(
                StepEvent(
                    StepEventKind.NO_ADMISSIBLE_PATH,
                    f"none of the {len(self._fallbacks(self._nominal))} fallback path(s) is admissible either; "
                    f"{active} is kept",
                )
            )
        return tuple(events)
