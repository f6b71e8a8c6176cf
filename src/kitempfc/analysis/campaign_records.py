"""What the statistics of a campaign are made of: the metric labels, the configuration and the records.

:class:`StatsConfig` (confidence, resamples, bootstrap method, seed, the rate and higher-is-better
metrics), :class:`CellSummary` (one estimate) and :class:`PairedComparison` (one comparison);
:mod:`kitempfc.analysis.campaign_stats` computes them and re-exports every name here.
"""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass

from .. import _validate as v
from ..errors import ConfigurationError

__all__ = [
    "ALL",
    "FAILED",
    "METRIC_LABELS",
    "BootstrapMethod",
    "CellSummary",
    "PairedComparison",
    "StatsConfig",
    "metric_label",
]

#: Label of the pooled condition (all conditions together) in tables.
ALL = "(all)"
#: Pseudo-metric: the rate of runs with ``status == "failed"``.
FAILED = "failed"
#: Readable names [units] of the metrics the campaigns write; any other ``m_*`` is shown by its name.
METRIC_LABELS: dict[str, str] = {
    "m_converge_time": "convergence time [s]",
    "m_rms_after_convergence": "RMS error after convergence [rad]",
    "m_max_after_convergence": "max error after convergence [rad]",
    "m_distance_converge_time": "convergence time of the distance [s]",
    "m_rms_distance_late": "RMS distance, second half [rad]",
    "m_rms_distance_after_convergence": "RMS distance after convergence [rad]",
    "m_rms_distance_after_convergence_m": "RMS distance after convergence [m]",
    "m_failures": "solver failures [count]",
    "m_fallback_steps": "fallback use [steps]",
    "m_iterations_mean": "mean iterations",
    "m_solve_mean": "mean solve time [s]",
    "m_min_theta": "lowest elevation [rad]",
    "m_crashed": "crash rate",
    "m_stalled": "stalled rate",
    "m_aliasing": "aliasing rate",
    "m_converged": "convergence rate",
    "m_max_distance_after_convergence": "max distance after convergence [rad]",
    "m_max_distance_after_convergence_m": "max distance after convergence [m]",
    "m_rms_distance_t20": "RMS distance, t >= 20 s [rad]",
    "m_bad_commands": "bad commands [count]",
    "m_wind_estimated_final": "final estimated wind speed [m/s]",
    FAILED: "run failure rate",
}


def metric_label(metric: str) -> str:
    """Readable name of a metric column."""
    return METRIC_LABELS.get(metric, metric)


class BootstrapMethod(enum.Enum):
    """Bootstrap confidence interval (``scipy.stats.bootstrap``'s ``method``)."""

    PERCENTILE = "percentile"
    BCA = "BCa"


@dataclass(frozen=True)
class StatsConfig:
    """How the estimates and comparisons are computed.

    Parameters
    ----------
    confidence : float
        Confidence level of the intervals, ``0 < c < 1``. Default 0.95.
    resamples : int
        Bootstrap resamples, >= 100. Default 2000.
    method : BootstrapMethod
        Percentile (default) or BCa interval. BCa falls back to the percentile
        interval where it is undefined (:attr:`CellSummary.method` says which was used).
    seed : int
        Seed of the bootstrap, >= 0; every cell derives its own stream from it and its name.
    rate_metrics : tuple of str
        Metrics whose values are 0/1 and are summarised by their mean (a rate).
    higher_is_better : tuple of str
        Metrics for which the higher value wins a pair (all others: lower wins).
    """

    confidence: float = 0.95
    resamples: int = 2000
    method: BootstrapMethod = BootstrapMethod.PERCENTILE
    seed: int = 0
    rate_metrics: tuple[str, ...] = ("m_crashed", "m_stalled", "m_aliasing")
    higher_is_better: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        c = v.finite("confidence", self.confidence)
        if not 0.0 < c < 1.0:
            raise ConfigurationError(f"confidence must be strictly between 0 and 1, got {self.confidence!r}")
        if v.positive_int("resamples", self.resamples) < 100:
            raise ConfigurationError(f"resamples must be >= 100 for a usable interval, got {self.resamples!r}")
        if not isinstance(self.method, BootstrapMethod):
            allowed = ", ".join(f"BootstrapMethod.{m.name}" for m in BootstrapMethod)
            raise ConfigurationError(f"method must be a BootstrapMethod ({allowed}), got {self.method!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**63:
            raise ConfigurationError(f"seed must be a whole number 0 <= seed < 2**63, got {self.seed!r}")
        for name in ("rate_metrics", "higher_is_better"):
            value = getattr(self, name)
            if not isinstance(value, tuple) or not all(isinstance(x, str) for x in value):
                raise ConfigurationError(f"{name} must be a tuple of metric names (str), got {value!r}")

    def is_rate(self, metric: str) -> bool:
        """Whether ``metric`` is summarised by its mean (a rate)."""
        return metric == FAILED or metric in self.rate_metrics


@dataclass(frozen=True)
class CellSummary:
    """Estimate of one metric for one controller in one condition (``None``: all conditions).

    ``statistic`` is ``"median"`` or ``"rate"`` (mean of 0/1 values); ``low`` and
    ``high`` bound its bootstrap interval (NaN with fewer than 2 values); ``n`` values
    were used, ``n_undefined`` were NaN.
    """

    controller: str
    condition: str | None
    metric: str
    statistic: str
    n: int
    n_undefined: int
    value: float
    low: float
    high: float
    method: str

    def as_row(self) -> dict[str, object]:
        """Flat dictionary (condition ``None`` as :data:`ALL`)."""
        row = asdict(self)
        row["condition"] = ALL if self.condition is None else self.condition
        return row


@dataclass(frozen=True)
class PairedComparison:
    """Controller ``a`` against ``b`` on one metric over the runs they share (see the module docstring).

    ``difference`` (with ``low``, ``high``) is the median (rate metrics: mean) of
    ``a - b``; ``wins``, ``losses``, ``ties`` count the pairs from ``a``'s side;
    ``statistic`` and ``p_value`` are the Wilcoxon signed-rank test's (NaN without pairs),
    ``p_method`` its null distribution (:func:`wilcoxon_method`).
    """

    metric: str
    condition: str | None
    a: str
    b: str
    pairs: int
    undefined: int
    unpaired: int
    difference: float
    low: float
    high: float
    wins: int
    losses: int
    ties: int
    win_rate: float
    statistic: float
    p_value: float
    p_method: str

    def as_row(self) -> dict[str, object]:
        """Flat dictionary (condition ``None`` as :data:`ALL`)."""
        row = asdict(self)
        row["condition"] = ALL if self.condition is None else self.condition
        return row
