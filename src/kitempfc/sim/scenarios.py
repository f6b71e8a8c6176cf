"""The paper's simulation scenarios (§5), named, seeded and reproducible.

All four start from the same off-path initial state :data:`INITIAL_STATE`
and use the project's default kite (E = 5, L = 100 m) in a constant 10 m/s
wind along x (the paper gives no values; see ``docs/conventions.md``).

============== ==================================================================
name           what
============== ==================================================================
nominal        full speed model in the prediction, no plant-model mismatch, 30 s
sampled-speed  (2a) speed sampled at the horizon start and held, 30 s
pumping-cycle  (2b) two cycles of reel-out (40 s, z = +0.5 m/s, h = pi/6) and
               reel-in (20 s, z = -1 m/s, h = pi/4), a = 0.2; tether length
               and speed sampled at the horizon start and held; 120 s
no-terminal    (3) terminal constraints (6d), (6e) off, terminal penalty kept, 30 s
flight-replay  (extension) the fitted path of a real flight cycle on a plant with the laws
               identified from flight data (:mod:`kitempfc.data.replay`)
realistic-*    (extension) the point-mass V3 through sensors, a Kalman filter and a steering
               actuator: ``realistic-figure8``, ``realistic-pumping`` (:mod:`kitempfc.sim.realistic_scenarios`)
============== ==================================================================

The extensions are registered (:func:`register_scenario`) by the modules that define them.

The reel-in phase is half as long as the reel-out phase so that the tether
returns to its initial length (100 m -> 120 m -> 100 m) every cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, KeysView, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .. import _validate as v
from ..control.mpfc import MPFController
from ..errors import ConfigurationError
from ..ocp import MPFCConfig
from ..solvers import SolverOptions, SQPOptions
from ..system.model import KiteParameters
from ..system.paths import lemniscate
from ..system.wind import ConstantWind, WindModel
from .simulate import Phase, SimulationResult, simulate

__all__ = [
    "EXTENSION_DOCS",
    "EXTENSION_SCENARIOS",
    "INITIAL_STATE",
    "SCENARIOS",
    "Scenario",
    "get_scenario",
    "register_scenario",
    "run_scenario",
    "scenario_names",
]

#: Initial kite state ``(theta, phi, gamma)`` of every scenario: 0.25 rad above
#: the crossing of the lemniscate, heading east (off the path in position and heading).
INITIAL_STATE: tuple[float, float, float] = (0.8, 0.0, 1.5)

REEL_OUT_H = math.pi / 6
REEL_IN_H = math.pi / 4
SIZE_A = 0.2
REEL_OUT_RATE = 0.5
REEL_IN_RATE = -1.0
REEL_OUT_TIME = 40.0
REEL_IN_TIME = 20.0


@dataclass(frozen=True)
class Scenario:
    """A named, reproducible closed-loop experiment.

    Attributes
    ----------
    name : str
    description : str
    config : MPFCConfig
        The control problem.
    phases : tuple of Phase
        Path / reel schedule (repeated if ``duration`` is longer).
    duration : float
        Default simulated time [s].
    q0 : tuple
        Initial state ``(theta, phi, gamma)``.
    seed : int
        Seed of every random element (wind turbulence when used).
    kite : KiteParameters
    wind : WindModel
    paper : str
        Where the scenario appears in the paper.
    solver : SQPOptions, RTIOptions or IpoptOptions
        How the controller solves it (default :class:`~kitempfc.solvers.SQPOptions` ()).
    """

    name: str
    description: str
    config: MPFCConfig
    phases: tuple[Phase, ...]
    duration: float
    q0: tuple[float, float, float] = INITIAL_STATE
    seed: int = 0
    kite: KiteParameters = field(default_factory=KiteParameters)
    wind: WindModel = field(default_factory=ConstantWind)
    paper: str = ""
    solver: SolverOptions = field(default_factory=SQPOptions)

    def run(
        self,
        *,
        duration: float | None = None,
        config: MPFCConfig | None = None,
        solver: SolverOptions | None = None,
        progress: Callable[[int, int], None] | None = None,
    ) -> SimulationResult:
        """Simulate the scenario; ``config`` replaces the scenario's problem, ``solver`` its solver options."""
        cfg = config if config is not None else self.config
        options = solver if solver is not None else self.solver
        dur = self.duration if duration is None else v.positive("duration", duration, unit="s")
        return self._simulate(cfg, options, dur, progress)

    def _simulate(
        self,
        cfg: MPFCConfig,
        options: SolverOptions,
        dur: float,
        progress: Callable[[int, int], None] | None,
    ) -> SimulationResult:
        """The run itself, with the arguments of :meth:`run` resolved (scenarios with their own plant override it)."""
        controller = MPFController(self.phases[0].path, self.kite, cfg, solver=options)
        return simulate(
            controller,
            np.asarray(self.q0),
            self.phases,
            wind=self.wind,
            tether_length=self.kite.tether_length,
            duration=dur,
            name=self.name,
            meta={
                "scenario": self.name,
                "seed": self.seed,
                "q0": list(self.q0),
                "config": repr(cfg),
                "solver": repr(options),
                "paper": self.paper,
            },
            progress=progress,
        )


def _build() -> dict[str, Scenario]:
    out_path = lemniscate(REEL_OUT_H, SIZE_A)
    in_path = lemniscate(REEL_IN_H, SIZE_A)
    nominal_phase = (Phase("nominal", out_path, 30.0, 0.0),)
    pumping = (
        Phase("reel-out", out_path, REEL_OUT_TIME, REEL_OUT_RATE),
        Phase("reel-in", in_path, REEL_IN_TIME, REEL_IN_RATE),
    )
    base = MPFCConfig()
    scenarios = [
        Scenario(
            "nominal",
            "Lemniscate h=pi/6, a=0.2; full speed model in the prediction (no plant-model mismatch).",
            base,
            nominal_phase,
            30.0,
            paper="§5 scenario (1), Figs. 2-4 first 30 s",
        ),
        Scenario(
            "sampled-speed",
            "As nominal, but the prediction holds the speed sampled at the horizon start (2a).",
            base.replace(prediction="sampled-speed"),
            nominal_phase,
            30.0,
            paper="§5 scenario (2a), Fig. 4",
        ),
        Scenario(
            "pumping-cycle",
            "Two pumping cycles: reel-out 40 s at +0.5 m/s on h=pi/6, reel-in 20 s at -1 m/s on h=pi/4; "
            "tether length and speed sampled at the horizon start and held (2b).",
            base.replace(prediction="sampled-speed"),
            pumping,
            2 * (REEL_OUT_TIME + REEL_IN_TIME),
            paper="§5 scenario (2b), Figs. 2-4 after 30 s",
        ),
        Scenario(
            "no-terminal",
            "As nominal, without the terminal constraints (6d), (6e); terminal penalty kept (3).",
            base.replace(terminal_decrease=False, terminal_progress=False),
            nominal_phase,
            30.0,
            paper="§5 scenario (3), Fig. 4",
        ),
    ]
    return {s.name: s for s in scenarios}


class _Registry(Mapping[str, Scenario]):
    """Named scenarios. Iteration (and so ``kitempfc list`` and ``reproduce``) gives the paper's
    scenarios; the extensions (:meth:`register`) are found by name and built at their first
    look-up."""

    def __init__(self, eager: dict[str, Scenario]) -> None:
        self._built = dict(eager)
        self._lazy: dict[str, Callable[[], Scenario]] = {}
        self._order = list(eager)

    def register(self, name: str, build: Callable[[], Scenario]) -> None:
        """Make ``name`` an extension built by ``build()`` at its next look-up."""
        self._lazy[name] = build
        self._built.pop(name, None)

    def __getitem__(self, name: str) -> Scenario:
        if name not in self._built and name in self._lazy:
            self._built[name] = self._lazy[name]()
        return self._built[name]

    def __contains__(self, name: object) -> bool:
        return name in self._order or name in self._lazy

    def __iter__(self) -> Iterator[str]:
        return iter(self._order)

    def __len__(self) -> int:
        return len(self._order)


_REGISTRY = _Registry(_build())
_EXTENSION_DOCS: dict[str, str] = {}

#: The registry of named scenarios: iterates the paper's; the extensions (:func:`register_scenario`;
#: ``flight-replay`` loads the shipped flight data at its first look-up) are found by name.
SCENARIOS: Mapping[str, Scenario] = _REGISTRY
#: Where each extension scenario is documented (a read-only view of the registrations).
EXTENSION_DOCS: Mapping[str, str] = MappingProxyType(_EXTENSION_DOCS)
#: Names of the scenarios beyond the paper's, looked up by name (``get_scenario``, ``kitempfc run``),
#: in the order of their registration (a live view).
EXTENSION_SCENARIOS: KeysView[str] = EXTENSION_DOCS.keys()


def register_scenario(name: str, build: Callable[[], Scenario], *, docs: str) -> None:
    """Register the extension scenario ``name``, made by ``build()`` at its first look-up.

    The modules that define extensions register them when imported (:mod:`kitempfc` imports
    them); an extension is found by name but is not among the paper's scenarios that
    :data:`SCENARIOS` iterates. Registering a name again replaces the earlier scenario.

    Parameters
    ----------
    name : str
        The scenario's name, not one of the paper's.
    build : callable
        ``build() -> Scenario``, called at the first look-up.
    docs : str
        Where the scenario is documented (a path such as ``docs/robustness.md``, shown by ``kitempfc list``).
    """
    if not isinstance(name, str) or not name:
        raise ConfigurationError(f"scenario name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and name not in _EXTENSION_DOCS:
        raise ConfigurationError(f"scenario name {name!r} is one of the paper's; allowed: any other name")
    if not callable(build):
        raise ConfigurationError(f"scenario builder for {name!r} must be callable () -> Scenario, got {build!r}")
    if not isinstance(docs, str) or not docs:
        raise ConfigurationError(f"docs of scenario {name!r} must be a non-empty string, got {docs!r}")
    _REGISTRY.register(name, build)
    _EXTENSION_DOCS[name] = docs


def scenario_names() -> tuple[str, ...]:
    """Names of the registered scenarios, in the paper's order."""
    return tuple(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """Look up a scenario; unknown names raise an error listing the valid ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        valid = ", ".join([*SCENARIOS, *EXTENSION_SCENARIOS])
        raise ConfigurationError(f"unknown scenario {name!r}; valid scenarios: {valid}") from None


def run_scenario(
    name: str,
    *,
    duration: float | None = None,
    config: MPFCConfig | None = None,
    solver: SolverOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimulationResult:
    """Run the named scenario (see :class:`Scenario.run`)."""
    return get_scenario(name).run(duration=duration, config=config, solver=solver, progress=progress)
