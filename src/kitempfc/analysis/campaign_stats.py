"""Statistics of a campaign: per-cell estimates with bootstrap intervals and paired controller comparisons.

Definitions (``docs/report.md`` has the details and a worked example):

* **Cell**: the runs of one controller in one condition (or in all conditions pooled,
  condition ``None``, shown as :data:`ALL`).
* **Estimate** of a metric in a cell: the median of its finite values; for the
  0/1 metrics in :attr:`StatsConfig.rate_metrics` (e.g. ``m_crashed``) and for the run
  failures (:data:`FAILED`, ``status == "failed"``) the mean, i.e. the rate. NaN values
  (undefined, e.g. a convergence time of a run that never converged) are left out
  and counted (``n_undefined``). The confidence interval is a seeded bootstrap of that
  statistic (:func:`scipy.stats.bootstrap`, percentile or BCa).
* **Pairing key** of a run: ``(condition, seed, p_<name> for every varied parameter)``.
  Two controllers are compared on the keys both have run; each controller may have
  at most one run per key. Pairs where either value is undefined are left out and
  counted.
* **Paired comparison** of A against B: differences ``d = A - B``; the median (the
  mean for rate metrics) of ``d`` with a bootstrap interval, the Wilcoxon signed-rank
  test of ``d`` (:func:`scipy.stats.wilcoxon`, two-sided, zero differences dropped,
  exact null distribution up to 50 pairs without ties, else the normal approximation;
  ``p = 1`` when all differences are zero) and the win rate of A: ``(wins + ties / 2)
  / pairs``, where A wins a pair when its value is better (lower, except for the
  metrics in :attr:`StatsConfig.higher_is_better`).
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import warnings
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from ..errors import ConfigurationError, DataError
from .campaign_data import CampaignData
from .campaign_records import (
    ALL,
    FAILED,
    METRIC_LABELS,
    BootstrapMethod,
    CellSummary,
    PairedComparison,
    StatsConfig,
    metric_label,
)

__all__ = [
    "ALL",
    "EXACT_MAX",
    "FAILED",
    "METRIC_LABELS",
    "BootstrapMethod",
    "CellSummary",
    "PairedComparison",
    "PairedSamples",
    "StatsConfig",
    "compare",
    "compare_all",
    "comparisons_csv",
    "comparisons_markdown",
    "metric_label",
    "paired_samples",
    "pairing_key_columns",
    "summaries_csv",
    "summaries_markdown",
    "summarise",
    "summarise_cell",
    "wilcoxon_method",
]


# ----------------------------------------------------------------------- estimates
def _rng(config: StatsConfig, *key: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([config.seed, zlib.crc32("\x1f".join(key).encode())]))


def _bootstrap(
    x: NDArray[np.float64], rate: bool, config: StatsConfig, key: tuple[str, ...]
) -> tuple[float, float, float, str]:
    """``(estimate, low, high, method used)`` of the median (or mean) of ``x``."""
    if x.size == 0:
        return math.nan, math.nan, math.nan, "-"
    value = float(np.mean(x) if rate else np.median(x))
    if x.size < 2:
        return value, math.nan, math.nan, "-"
    if float(np.ptp(x)) == 0.0:
        return value, value, value, "degenerate"

    def statistic(sample: NDArray[np.float64], axis: int = -1) -> NDArray[np.float64]:
        return np.asarray(np.mean(sample, axis=axis) if rate else np.median(sample, axis=axis))

    methods = (
        [config.method] if config.method is BootstrapMethod.PERCENTILE else [config.method, BootstrapMethod.PERCENTILE]
    )
    for method in methods:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.bootstrap(
                (x,),
                statistic,
                n_resamples=config.resamples,
                confidence_level=config.confidence,
                method=method.value,
                vectorized=True,
                rng=_rng(config, *key),
            )
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if math.isfinite(lo) and math.isfinite(hi):
            return value, lo, hi, method.value
    return value, math.nan, math.nan, "-"  # pragma: no cover - the percentile interval is always finite here


def _metric_values(data: CampaignData, metric: str) -> NDArray[np.float64]:
    if metric == FAILED:
        return np.array([1.0 if s == "failed" else 0.0 for s in data.strings("status")])
    if metric not in data.metrics:
        raise ConfigurationError(
            f"metric {metric!r} is not in campaign {data.name!r}; allowed: {', '.join(data.metrics)} and {FAILED!r}"
        )
    return data.floats(metric)


def _check_label(kind: str, value: str, allowed: Sequence[str]) -> None:
    if value not in allowed:
        raise ConfigurationError(f"{kind} {value!r} is not in the campaign; allowed: {', '.join(allowed)}")


def summarise_cell(
    data: CampaignData, controller: str, condition: str | None, metric: str, config: StatsConfig | None = None
) -> CellSummary:
    """Estimate of ``metric`` over the runs of ``controller`` in ``condition`` (``None``: all conditions)."""
    cfg = config or StatsConfig()
    _check_label("controller", controller, data.controllers)
    if condition is not None:
        _check_label("condition", condition, data.conditions)
    values = _metric_values(data, metric)
    mask = np.array([c == controller for c in data.strings("controller")])
    if condition is not None:
        mask &= np.array([c == condition for c in data.strings("condition")])
    x = values[mask]
    finite = x[np.isfinite(x)]
    rate = cfg.is_rate(metric)
    key = (controller, ALL if condition is None else condition, metric)
    value, lo, hi, method = _bootstrap(finite, rate, cfg, key)
    return CellSummary(
        controller=controller,
        condition=condition,
        metric=metric,
        statistic="rate" if rate else "median",
        n=int(finite.size),
        n_undefined=int(x.size - finite.size),
        value=value,
        low=lo,
        high=hi,
        method=method,
    )


def summarise(
    data: CampaignData,
    config: StatsConfig | None = None,
    *,
    metrics: Sequence[str] | None = None,
    pooled: bool = True,
) -> tuple[CellSummary, ...]:
    """:func:`summarise_cell` for every metric (default: all ``m_*`` and :data:`FAILED`), controller and condition.

    With ``pooled`` (default) each controller also gets a cell over all conditions.
    Order: metric, then condition (pooled last), then controller.
    """
    chosen = list(metrics) if metrics is not None else [*data.metrics, FAILED]
    conditions: list[str | None] = [*data.conditions, *([None] if pooled else [])]
    return tuple(
        summarise_cell(data, ctrl, cond, metric, config)
        for metric in chosen
        for cond in conditions
        for ctrl in data.controllers
    )


# ----------------------------------------------------------------------- paired comparisons
def pairing_key_columns(data: CampaignData) -> tuple[str, ...]:
    """Columns of the pairing key: ``condition``, ``seed`` and every ``p_*``."""
    return ("condition", "seed", *data.parameters)


def _keyed(data: CampaignData, controller: str, values: NDArray[np.float64]) -> dict[tuple[str, ...], float]:
    columns = [data.values(c) for c in pairing_key_columns(data)]
    out: dict[tuple[str, ...], float] = {}
    for i, ctrl in enumerate(data.strings("controller")):
        if ctrl != controller:
            continue
        key = tuple(repr(col[i]) for col in columns)
        if key in out:
            shown = ", ".join(f"{n}={k}" for n, k in zip(pairing_key_columns(data), key, strict=True))
            raise DataError(
                f"controller {controller!r} has more than one run with the pairing key ({shown}); pairing needs "
                "at most one run per controller and (condition, seed, varied parameters)"
            )
        out[key] = float(values[i])
    return out


#: Largest number of non-zero differences for which the exact null distribution is used.
EXACT_MAX = 50


def wilcoxon_method(d: NDArray[np.float64]) -> str:
    """Null distribution of the signed-rank test of the differences ``d``: ``"exact"`` or ``"asymptotic"``.

    Exact for at most :data:`EXACT_MAX` non-zero differences without ties in ``|d|``;
    otherwise the normal approximation (with the tie correction). SciPy's default with ties
    and at most 13 pairs, a permutation test over all 2^n sign flips, takes about a second
    per comparison; the approximation is used there too (``docs/report.md``).
    """
    nz = np.abs(d[d != 0])
    return "exact" if nz.size <= EXACT_MAX and np.unique(nz).size == nz.size else "asymptotic"


@dataclass(frozen=True, eq=False)
class PairedSamples:
    """The values of two controllers on their shared pairing keys (``keys[i]``: ``a[i]``, ``b[i]``, NaN kept).

    ``unpaired`` counts the keys only one of them has.
    """

    keys: tuple[tuple[str, ...], ...]
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    unpaired: int

    def differences(self) -> NDArray[np.float64]:
        """``a - b`` over the pairs where both are defined."""
        ok = np.isfinite(self.a) & np.isfinite(self.b)
        return np.asarray(self.a[ok] - self.b[ok])


def paired_samples(data: CampaignData, a: str, b: str, metric: str, *, condition: str | None = None) -> PairedSamples:
    """Pair the runs of controllers ``a`` and ``b`` on :func:`pairing_key_columns` (in ``condition``, ``None``: all)."""
    _check_label("controller", a, data.controllers)
    _check_label("controller", b, data.controllers)
    if a == b:
        raise ConfigurationError(f"a paired comparison needs two different controllers, got {a!r} twice")
    if condition is not None:
        _check_label("condition", condition, data.conditions)
    values = _metric_values(data, metric)
    ka, kb = _keyed(data, a, values), _keyed(data, b, values)
    if condition is not None:
        cond = repr(condition)
        ka = {k: x for k, x in ka.items() if k[0] == cond}
        kb = {k: x for k, x in kb.items() if k[0] == cond}
    shared = tuple(k for k in ka if k in kb)
    return PairedSamples(
        keys=shared,
        a=np.array([ka[k] for k in shared], dtype=float),
        b=np.array([kb[k] for k in shared], dtype=float),
        unpaired=len(ka) + len(kb) - 2 * len(shared),
    )


def compare(
    data: CampaignData,
    a: str,
    b: str,
    metric: str,
    *,
    condition: str | None = None,
    config: StatsConfig | None = None,
) -> PairedComparison:
    """Compare controller ``a`` with ``b`` on ``metric`` over their paired runs (in ``condition``, ``None``: all)."""
    cfg = config or StatsConfig()
    pairs = paired_samples(data, a, b, metric, condition=condition)
    d = pairs.differences()
    unpaired = pairs.unpaired
    rate = cfg.is_rate(metric)
    diff, lo, hi, _ = _bootstrap(d, rate, cfg, (a, b, ALL if condition is None else condition, metric, "paired"))
    better = -d if metric not in cfg.higher_is_better else d
    wins, losses = int(np.sum(better > 0)), int(np.sum(better < 0))
    ties = int(d.size - wins - losses)
    if d.size == 0:
        statistic, p_value = math.nan, math.nan
        p_method = "-"
    elif wins + losses == 0:
        statistic, p_value, p_method = 0.0, 1.0, "-"
    else:
        p_method = wilcoxon_method(d)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided", method=p_method)
        statistic, p_value = float(res.statistic), float(res.pvalue)
    return PairedComparison(
        metric=metric,
        condition=condition,
        a=a,
        b=b,
        pairs=int(d.size),
        undefined=int(len(pairs.keys) - d.size),
        unpaired=unpaired,
        difference=diff,
        low=lo,
        high=hi,
        wins=wins,
        losses=losses,
        ties=ties,
        win_rate=(wins + 0.5 * ties) / d.size if d.size else math.nan,
        statistic=statistic,
        p_value=p_value,
        p_method=p_method,
    )


def compare_all(
    data: CampaignData,
    config: StatsConfig | None = None,
    *,
    baseline: str | None = None,
    metrics: Sequence[str] | None = None,
    per_condition: bool = True,
) -> tuple[PairedComparison, ...]:
    """:func:`compare` for every pair of controllers (or every controller against ``baseline``) and metric.

    Each pair is compared over all conditions pooled and, with ``per_condition``
    (default), in every condition. Order: metric, pair, condition (pooled first).
    """
    ctrls = data.controllers
    if baseline is not None:
        _check_label("baseline controller", baseline, ctrls)
        pairs = [(c, baseline) for c in ctrls if c != baseline]
    else:
        pairs = list(itertools.combinations(ctrls, 2))
    chosen = list(metrics) if metrics is not None else [*data.metrics, FAILED]
    conditions: list[str | None] = [None, *(data.conditions if per_condition else ())]
    return tuple(
        compare(data, a, b, metric, condition=cond, config=config)
        for metric in chosen
        for a, b in pairs
        for cond in conditions
    )


# ----------------------------------------------------------------------- tables
def _num(x: float, digits: int = 3) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}g}"


def _csv(rows: Sequence[dict[str, object]]) -> str:
    if not rows:
        return ""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: repr(x) if isinstance(x, float) else x for k, x in row.items()})
    return buf.getvalue()


def summaries_csv(cells: Sequence[CellSummary]) -> str:
    """CSV text, one row per cell, numbers at full precision."""
    return _csv([c.as_row() for c in cells])


def comparisons_csv(comparisons: Sequence[PairedComparison]) -> str:
    """CSV text, one row per comparison, numbers at full precision."""
    return _csv([c.as_row() for c in comparisons])


def summaries_markdown(cells: Sequence[CellSummary], config: StatsConfig | None = None) -> str:
    """Markdown: one table per metric, rows condition x controller, ``estimate [low, high]`` and counts."""
    cfg = config or StatsConfig()
    lines: list[str] = []
    for metric, group in itertools.groupby(cells, key=lambda c: c.metric):
        rows = list(group)
        lines += [
            f"### {metric_label(metric)} (`{metric}`): {rows[0].statistic}, {cfg.confidence:.0%} bootstrap interval",
            "",
            "| condition | controller | n | undefined | estimate | interval |",
            "|---|---|---|---|---|---|",
        ]
        for c in rows:
            cond = ALL if c.condition is None else c.condition
            lines.append(
                f"| {cond} | {c.controller} | {c.n} | {c.n_undefined} | {_num(c.value)} | "
                f"[{_num(c.low)}, {_num(c.high)}] |"
            )
        lines.append("")
    return "\n".join(lines)


def comparisons_markdown(comparisons: Sequence[PairedComparison], config: StatsConfig | None = None) -> str:
    """Markdown: one table per metric, one row per pair and condition."""
    cfg = config or StatsConfig()
    lines: list[str] = []
    for metric, group in itertools.groupby(comparisons, key=lambda c: c.metric):
        stat = "mean" if cfg.is_rate(metric) else "median"
        lines += [
            f"### {metric_label(metric)} (`{metric}`): paired differences A − B",
            "",
            f"| A | B | condition | pairs | undefined | {stat} A − B | {cfg.confidence:.0%} interval | "
            "A wins / loses / ties | win rate A | Wilcoxon W | p |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for c in group:
            cond = ALL if c.condition is None else c.condition
            lines.append(
                f"| {c.a} | {c.b} | {cond} | {c.pairs} | {c.undefined} | {_num(c.difference)} | "
                f"[{_num(c.low)}, {_num(c.high)}] | {c.wins} / {c.losses} / {c.ties} | {_num(c.win_rate, 2)} | "
                f"{_num(c.statistic)} | {_num(c.p_value, 2)} ({c.p_method}) |"
            )
        lines.append("")
    return "\n".join(lines)
