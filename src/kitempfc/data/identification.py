"""What the identification of the model's laws is set by and what it gives: :class:`IdentifyConfig`,
the fitted parameters (:class:`Estimate`), the fit and test scores (:class:`Score`), one law's fit on
one phase (:class:`LawFit`) and all of them (:class:`Identification`).

Made by :func:`kitempfc.data.identify.identify`; :mod:`kitempfc.data.identify` re-exports every name here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError
from .flight import FlightCycle
from .laws import REFERENCE_HEIGHT

__all__ = ["PHASES", "Estimate", "Identification", "IdentifyConfig", "LawFit", "Score"]


#: Phases fitted separately.
PHASES: tuple[str, ...] = ("traction", "retraction")


@dataclass(frozen=True)
class IdentifyConfig:
    """Settings of :func:`identify`.

    Parameters
    ----------
    fit_cycles, test_cycles : tuple of int, optional
        Cycle numbers to fit on and to score on. Default: the first half (rounded up) of the
        cycles, in order, for fitting, the rest for testing.
    min_dead_time, max_dead_time : float
        Range of the dead-time scan of the turn-rate law [s] (step: the sample interval).
    bootstrap : int
        Bootstrap replicates for the intervals (>= 1).
    block_s : float
        Block length of the bootstrap [s] (> 0).
    seed : int
        Seed of the bootstrap.
    reference_height : float
        Height of the ground anemometer [m].
    kite_wind_window_s : float
        Averaging window of the wind at the kite [s].
    """

    fit_cycles: tuple[int, ...] | None = None
    test_cycles: tuple[int, ...] | None = None
    min_dead_time: float = -1.0
    max_dead_time: float = 3.0
    bootstrap: int = 200
    block_s: float = 30.0
    seed: int = 0
    reference_height: float = REFERENCE_HEIGHT
    kite_wind_window_s: float = 20.0

    def __post_init__(self) -> None:
        v.positive_int("bootstrap", self.bootstrap)
        v.positive("block_s", self.block_s, unit="s")
        v.positive("reference_height", self.reference_height, unit="m")
        v.positive("kite_wind_window_s", self.kite_wind_window_s, unit="s")
        lo = v.finite("min_dead_time", self.min_dead_time, unit="s")
        hi = v.finite("max_dead_time", self.max_dead_time, unit="s")
        if not lo <= hi:
            raise ConfigurationError(f"min_dead_time must be <= max_dead_time, got {lo!r} > {hi!r}")


@dataclass(frozen=True)
class Estimate:
    """A fitted parameter: value, 95 % bootstrap interval, least-squares standard error, unit."""

    value: float
    interval: tuple[float, float]
    std_error: float
    unit: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {"value": self.value, "interval": list(self.interval), "std_error": self.std_error, "unit": self.unit}


@dataclass(frozen=True)
class Score:
    """R² [-] and RMSE (in the unit of the law's output) over ``n`` samples."""

    r2: float
    rmse: float
    n: int

    def to_dict(self) -> dict[str, float | int]:
        """JSON-ready dictionary."""
        return {"r2": self.r2, "rmse": self.rmse, "n": self.n}


@dataclass(frozen=True)
class LawFit:
    """One law fitted on one phase.

    Attributes
    ----------
    law : str
        ``speed_paper``, ``speed_kite_wind``, ``speed_kite_wind_gravity``, ``turn_rate_actual``
        or ``turn_rate_set``.
    phase : str
        ``traction`` or ``retraction``.
    output : str
        What the law predicts and its unit.
    params : dict of str to Estimate
        Fitted parameters (for the turn-rate laws including ``dead_time``).
    fit, test : Score
        Scores on the fit cycles (in-sample) and on the test cycles.
    test_by_cycle : dict of int to Score
        Scores per test cycle.
    delay_scan : tuple of (float, float)
        ``(delay [s], in-sample R²)`` of the dead-time scan (turn-rate laws only).
    extra : dict of str to float
        Further numbers of the fit (e.g. the bootstrap correlation of E and alpha).
    """

    law: str
    phase: str
    output: str
    params: dict[str, Estimate]
    fit: Score
    test: Score
    test_by_cycle: dict[int, Score]
    delay_scan: tuple[tuple[float, float], ...] = ()
    extra: dict[str, float] = field(default_factory=dict)
    _predict: Callable[[FlightCycle], NDArray[np.float64]] | None = field(default=None, repr=False, compare=False)

    def predict(self, cycle: FlightCycle) -> NDArray[np.float64]:
        """The law with the fitted parameters, evaluated on every sample of ``cycle`` (NaN where undefined)."""
        if self._predict is None:  # pragma: no cover - always set by identify()
            raise ConfigurationError(f"law {self.law!r} has no evaluator")
        return self._predict(cycle)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        d: dict[str, Any] = {
            "output": self.output,
            "params": {k: e.to_dict() for k, e in self.params.items()},
            "fit": self.fit.to_dict(),
            "test": self.test.to_dict(),
            "test_by_cycle": {str(k): s.to_dict() for k, s in self.test_by_cycle.items()},
        }
        if self.extra:
            d["extra"] = dict(self.extra)
        if self.delay_scan:
            d["delay_scan"] = [list(p) for p in self.delay_scan]
        return d


@dataclass(frozen=True)
class Identification:
    """Result of :func:`identify`: every law on every phase, the cycles used and the steering lag."""

    fits: dict[str, dict[str, LawFit]]
    fit_cycles: tuple[int, ...]
    test_cycles: tuple[int, ...]
    steering_lag_s: float
    config: IdentifyConfig

    def law(self, law: str, phase: str = "traction") -> LawFit:
        """The fit of ``law`` on ``phase``."""
        try:
            return self.fits[law][phase]
        except KeyError:
            raise ConfigurationError(
                f"no fit of law {law!r} on phase {phase!r}; laws: {sorted(self.fits)}, phases: {list(PHASES)}"
            ) from None

    def headline(self) -> dict[str, dict[str, Any]]:
        """The four headline values (traction): glide ratio, shear exponent, turn-rate gain, steering dead time."""
        paper = self.law("speed_paper")
        actual = self.law("turn_rate_actual")
        set_ = self.law("turn_rate_set")

        def entry(fit: LawFit, key: str, what: str) -> dict[str, Any]:
            d = fit.params[key].to_dict()
            d.update(law=fit.law, phase=fit.phase, parameter=key, meaning=what)
            d["interval_method"] = (
                f"95 % percentile, moving-block bootstrap ({self.config.bootstrap} replicates, "
                f"{self.config.block_s:g} s blocks of the fit cycles, seed {self.config.seed})"
            )
            return d

        return {
            "glide_ratio": entry(paper, "glide_ratio", "E of the paper's speed law, ground wind with power-law shear"),
            "shear_exponent": entry(paper, "shear_exponent", "alpha of the power-law wind profile (paper's law)"),
            "turn_rate_gain": entry(actual, "gain", "c1 of the turn-rate law with the actual steering"),
            "steering_dead_time": entry(set_, "dead_time", "dead time from the set steering to the turn rate"),
        }
