"""The ``realistic-figure8`` and ``realistic-pumping`` scenarios: :class:`~kitempfc.sim.realistic.RealisticSetup` runs
registered as extension scenarios (``kitempfc run realistic-figure8``; ``docs/robustness.md``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from ..ocp import MPFCConfig
from ..solvers import SolverOptions
from .realistic import (
    PUMPING_TIMES,
    RealisticSetup,
    Schedule,
    controller_config,
    phases_of,
    run_setup,
)
from .scenarios import Scenario, register_scenario
from .simulate import SimulationResult

__all__ = ["RealisticScenario", "realistic_scenarios"]


@dataclass(frozen=True)
class RealisticScenario(Scenario):
    """A :class:`~kitempfc.sim.scenarios.Scenario` that flies a :class:`RealisticSetup`."""

    setup: RealisticSetup = field(default_factory=RealisticSetup)

    def _simulate(
        self,
        cfg: MPFCConfig,
        options: SolverOptions,
        dur: float,
        progress: Callable[[int, int], None] | None,
    ) -> SimulationResult:
        """Fly the set-up for ``dur`` seconds with the problem ``cfg`` (called by :meth:`Scenario.run`)."""
        return run_setup(
            self.setup.replace(duration=dur), config=cfg, solver=options, progress=progress, name=self.name
        )


def _scenario(name: str, description: str, setup: RealisticSetup) -> RealisticScenario:
    return RealisticScenario(
        name,
        description,
        controller_config(setup),
        phases_of(setup),
        setup.duration,
        seed=setup.seed,
        paper="extension: realistic flight (docs/robustness.md)",
        setup=setup,
    )


def realistic_scenarios() -> dict[str, RealisticScenario]:
    """The ``realistic-figure8`` and ``realistic-pumping`` scenarios."""
    eight = RealisticSetup()
    pumping = eight.replace(schedule=Schedule.PUMPING, duration=2 * sum(PUMPING_TIMES))
    return {
        "realistic-figure8": _scenario(
            "realistic-figure8",
            "Point-mass V3 on lemniscate(0.60, 0.08), L = 300 m, reel-out 1 m/s, 1 s steering dead time, TI 10 %, "
            "noise 0.005 rad, wind unknown (guess 30 % off), 120 s.",
            eight,
        ),
        "realistic-pumping": _scenario(
            "realistic-pumping",
            "As realistic-figure8 over two pumping cycles: reel-out 40 s, transition 5 s, depowered reel-in 20 s "
            "at 2 m/s, transition 5 s; tether force, power and energy per cycle.",
            pumping,
        ),
    }


def _named(name: str) -> Callable[[], Scenario]:
    def build() -> Scenario:
        return realistic_scenarios()[name]

    return build


register_scenario("realistic-figure8", _named("realistic-figure8"), docs="docs/robustness.md")
register_scenario("realistic-pumping", _named("realistic-pumping"), docs="docs/robustness.md")
