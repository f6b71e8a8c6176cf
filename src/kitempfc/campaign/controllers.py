"""Registry of the controllers a campaign compares, and the per-process cache of built controllers.

A spec's ``[[controllers]]`` entry names a registered ``kind`` and gives its options:
``config`` (fields of :class:`~kitempfc.ocp.MPFCConfig`, applied to the scenario's
problem), ``solver`` (fields of the kind's solver options) and ``options`` (further
keywords of the factory). Registered kinds:

================= ==================================================================
kind              controller
================= ==================================================================
mpfc              :class:`~kitempfc.control.mpfc.MPFController`, converged SQP (``SQPOptions``)
mpfc-rti          the same with the real-time iteration (``RTIOptions(sqp=SQPOptions(...))``)
mpfc-ipopt        the same with IPOPT (``IpoptOptions``)
mpfc-no-terminal  ``mpfc`` with the terminal constraints (6d), (6e) off
                  (``terminal_decrease = terminal_progress = False``; terminal penalty kept)
field             :class:`~kitempfc.control.field_controller.FieldController` (options:
                  ``heading_gain``, ``progress_gain``, ``steering``)
================= ==================================================================

The ``mpfc*`` kinds take ``options.fallback = "field"`` (the vector-field controller as the
fallback policy). More kinds register with :func:`register_controller` (the
time-parametrised tracking NMPC and the classical guidance law register theirs here).

Building a controller builds (or loads from the compile cache) its solver code, so
:func:`cached_controller` keeps the built controllers of a process keyed by their frozen
configuration; the runner resets a controller before every run
(:func:`~kitempfc.sim.simulate.simulate` does), so a run does not depend on the runs
before it in the same process.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..errors import ConfigurationError
from ..ocp import MPFCConfig
from ..system.model import KiteParameters
from ..system.paths import Path
from ._parse import Options

if TYPE_CHECKING:
    from ..control.types import ClosedLoopController

__all__ = [
    "ControllerSetup",
    "ControllerSpec",
    "cached_controller",
    "controller_names",
    "limited_backend",
    "register_controller",
]


@dataclass(frozen=True)
class ControllerSpec:
    """A controller to compare: ``label`` (the results' ``controller`` column), registered ``kind``, options.

    ``config``: fields of :class:`~kitempfc.ocp.MPFCConfig`; ``solver``: fields of the
    kind's solver options; ``options``: further keywords of the controller's factory. In a
    realistic spec (:mod:`kitempfc.campaign.realistic`) ``kind`` is ``"realistic"`` and
    ``options`` are the :class:`~kitempfc.sim.realistic.RealisticSetup` fields the entry changes.
    """

    label: str
    kind: str
    config: Options = ()
    solver: Options = ()
    options: Options = ()


@dataclass(frozen=True)
class ControllerSetup:
    """What a controller factory is built for: the first path, the kite and the scenario's problem."""

    path: Path
    kite: KiteParameters
    config: MPFCConfig


#: ``factory(spec, setup) -> controller``
ControllerFactory = Callable[[ControllerSpec, ControllerSetup], "ClosedLoopController"]

_REGISTRY: dict[str, ControllerFactory] = {}


def register_controller(name: str, factory: ControllerFactory) -> None:
    """Register ``factory`` as the controller kind ``name`` (replacing an earlier one of that name)."""
    if not isinstance(name, str) or not name:
        raise ConfigurationError(f"controller name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ConfigurationError(f"controller factory for {name!r} must be callable, got {factory!r}")
    _REGISTRY[name] = factory


def controller_names() -> tuple[str, ...]:
    """The registered controller kinds, sorted."""
    return tuple(sorted(_REGISTRY))


def _construct(key: str, cls: Any, options: Mapping[str, Any], **fixed: Any) -> Any:
    allowed = [f.name for f in dataclasses.fields(cls) if f.init and f.name not in fixed]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigurationError(f"{key}: unknown {cls.__name__} field(s) {unknown}; allowed: {', '.join(allowed)}")
    try:
        return cls(**fixed, **dict(options))
    except ConfigurationError as exc:
        raise ConfigurationError(f"{key}: {exc}") from None
    except TypeError as exc:
        raise ConfigurationError(f"{key}: {exc}") from None


def problem(spec: ControllerSpec, base: MPFCConfig, **fixed: Any) -> MPFCConfig:
    """The scenario's problem with the spec's ``config`` fields (and ``fixed``) replaced."""
    changes = {**dict(spec.config), **fixed}
    allowed = {f.name for f in dataclasses.fields(MPFCConfig)}
    unknown = sorted(set(changes) - allowed)
    if unknown:
        raise ConfigurationError(
            f"controllers[{spec.label}].config: unknown MPFCConfig field(s) {unknown}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )
    try:
        return dataclasses.replace(base, **changes)
    except (ConfigurationError, TypeError) as exc:
        raise ConfigurationError(f"controllers[{spec.label}].config: {exc}") from None


def _fallback(spec: ControllerSpec, setup: ControllerSetup, config: MPFCConfig) -> Any:
    opts = dict(spec.options)
    unknown = sorted(set(opts) - {"fallback"})
    if unknown:
        raise ConfigurationError(f"controllers[{spec.label}].options: unknown option(s) {unknown}; allowed: fallback")
    choice = opts.get("fallback", "none")
    if choice == "none":
        return None
    if choice == "field":
        from ..control.field_controller import FieldController

        return FieldController(setup.path, setup.kite, config)
    raise ConfigurationError(f"controllers[{spec.label}].options.fallback must be 'none' or 'field', got {choice!r}")


def _mpfc(solver: str, terminal: bool = True) -> ControllerFactory:
    def make(spec: ControllerSpec, setup: ControllerSetup) -> ClosedLoopController:
        from ..control.mpfc import MPFController
        from ..solvers import IpoptOptions, RTIOptions, SQPOptions

        fixed = {} if terminal else {"terminal_decrease": False, "terminal_progress": False}
        config = problem(spec, setup.config, **fixed)
        key = f"controllers[{spec.label}].solver"
        options: Any
        if solver == "sqp":
            options = _construct(key, SQPOptions, dict(spec.solver))
        elif solver == "rti":
            options = RTIOptions(sqp=_construct(key, SQPOptions, dict(spec.solver)))
        else:
            options = _construct(key, IpoptOptions, dict(spec.solver))
        return MPFController(setup.path, setup.kite, config, solver=options, fallback=_fallback(spec, setup, config))

    return make


def _field(spec: ControllerSpec, setup: ControllerSetup) -> ClosedLoopController:
    from ..control.field_controller import FieldController

    if spec.solver:
        raise ConfigurationError(f"controllers[{spec.label}].solver: the field controller solves no NLP")
    opts = dict(spec.options)
    allowed = ("heading_gain", "progress_gain", "steering", "window")
    unknown = sorted(set(opts) - set(allowed))
    if unknown:
        raise ConfigurationError(
            f"controllers[{spec.label}].options: unknown option(s) {unknown}; allowed: {', '.join(allowed)}"
        )
    try:
        return FieldController(setup.path, setup.kite, problem(spec, setup.config), **opts)
    except (ConfigurationError, TypeError) as exc:
        raise ConfigurationError(f"controllers[{spec.label}].options: {exc}") from None


register_controller("mpfc", _mpfc("sqp"))
register_controller("mpfc-rti", _mpfc("rti"))
register_controller("mpfc-ipopt", _mpfc("ipopt"))
register_controller("mpfc-no-terminal", _mpfc("sqp", terminal=False))
register_controller("field", _field)


def _tracking(spec: ControllerSpec, setup: ControllerSetup) -> ClosedLoopController:
    from ..control.tracking import TrackingController, TrackingOptions
    from ..solvers import SQPOptions

    options = _construct(f"controllers[{spec.label}].options", TrackingOptions, dict(spec.options))
    solver = _construct(f"controllers[{spec.label}].solver", SQPOptions, dict(spec.solver))
    try:
        return TrackingController(setup.path, setup.kite, problem(spec, setup.config), options=options, solver=solver)
    except (ConfigurationError, TypeError) as exc:
        raise ConfigurationError(f"controllers[{spec.label}]: {exc}") from None


def _guidance(spec: ControllerSpec, setup: ControllerSetup) -> ClosedLoopController:
    from ..control.guidance import GuidanceController, GuidanceOptions

    if spec.solver:
        raise ConfigurationError(f"controllers[{spec.label}].solver: the guidance law solves no NLP")
    options = _construct(f"controllers[{spec.label}].options", GuidanceOptions, dict(spec.options))
    try:
        return GuidanceController(setup.path, setup.kite, problem(spec, setup.config), options=options)
    except (ConfigurationError, TypeError) as exc:
        raise ConfigurationError(f"controllers[{spec.label}]: {exc}") from None


# the baselines: time-parametrised tracking (docs/baselines.md) and the target-point guidance law
register_controller("tracking-nmpc", _tracking)
register_controller("guidance", _guidance)


# ------------------------------------------------------- per-process cache
#: Built controllers kept per process (least recently used dropped beyond this).
CACHE_SIZE = 16
_CACHE: OrderedDict[Any, Any] = OrderedDict()


def build_controller(spec: ControllerSpec, setup: ControllerSetup) -> ClosedLoopController:
    """A new controller of ``spec`` for ``setup`` (no cache)."""
    factory = _REGISTRY.get(spec.kind)
    if factory is None:
        raise ConfigurationError(
            f"controller kind {spec.kind!r} is not registered; allowed: {', '.join(controller_names())}"
        )
    return factory(spec, setup)


def cached_controller(spec: ControllerSpec, setup: ControllerSetup, path_key: Any) -> ClosedLoopController:
    """The controller of ``spec`` for ``setup``, built once per process and configuration.

    ``path_key`` identifies ``setup.path`` (paths are not hashable by value).
    """
    key = (spec, setup.kite, setup.config, path_key)
    ctrl = _CACHE.get(key)
    if ctrl is None:
        ctrl = build_controller(spec, setup)
        _CACHE[key] = ctrl
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return ctrl


_LIMITED: dict[int, tuple[Any, Any]] = {}


def limited_backend(controller: Any) -> Any:
    """The one-iteration SQP back end on ``controller``'s OCP (built once per controller object)."""
    from ..solvers import SQPOptions, make_backend

    if not isinstance(getattr(controller, "solver_options", None), SQPOptions):
        raise ConfigurationError(
            "faults.solver_rate needs a controller with the converged SQP (kinds mpfc, mpfc-no-terminal); "
            f"got {type(controller).__name__} with {getattr(controller, 'solver_options', None)!r}"
        )
    entry = _LIMITED.get(id(controller))
    if entry is not None and entry[0] is controller:
        return entry[1]
    options = controller.solver_options.replace(
        max_iter=1, cold_max_iter=1, fallback="none", second_stage="none", cold_solver="ipopt"
    )
    backend = make_backend(controller.ocp, options)
    _LIMITED[id(controller)] = (controller, backend)
    return backend


def clear_cache() -> None:
    """Forget the built controllers of this process."""
    _CACHE.clear()
    _LIMITED.clear()
