r"""Least-squares identification of the speed and turn-rate laws (:mod:`kitempfc.data.laws`) from flight data.

Every law is fitted on the samples of one phase (traction or retraction) of the *fit* cycles and
scored (R², RMSE) on those and, separately, on the *test* cycles. Intervals are 95 % percentile
intervals of a moving-block bootstrap: the samples of the fit cycles are cut into blocks of
``block_s`` seconds, which are resampled with replacement (``bootstrap`` times, seeded) and the
whole fit, including the dead-time scan, is repeated. Blocks keep the strong correlation of
neighbouring 10 Hz samples, which the least-squares covariance ignores; its standard error is
reported beside (``std_error``) for comparison.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from ..errors import ConfigurationError
from ..system.model import wind_components
from .identification import PHASES, Estimate, Identification, IdentifyConfig, LawFit, Score
from .laws import (
    SteeringSource,
    delayed,
    kite_wind,
    kite_wind_speed,
    measured_turn_rate,
    paper_speed,
    turn_rate,
    turn_rate_regressors,
)
from .loader import G0, Flight, FlightCycle

__all__ = [
    "PHASES",
    "Estimate",
    "Identification",
    "IdentifyConfig",
    "LawFit",
    "Score",
    "identify",
    "score",
    "split_cycles",
    "steering_lag",
]

_MIN_KITE_SPEED = 3.0  # [m/s] below it the gravity regressor 1/v_k of the turn-rate law is left out


def score(y: NDArray[np.float64], yhat: NDArray[np.float64]) -> Score:
    """R² and RMSE of ``yhat`` against ``y`` over the samples where both are finite."""
    ok = np.isfinite(y) & np.isfinite(yhat)
    n = int(ok.sum())
    if n == 0:
        return Score(math.nan, math.nan, 0)
    r = y[ok] - yhat[ok]
    sst = float(np.sum((y[ok] - y[ok].mean()) ** 2))
    sse = float(np.sum(r**2))
    return Score(1.0 - sse / sst if sst > 0 else math.nan, math.sqrt(sse / n), n)


def split_cycles(flight: Flight, config: IdentifyConfig) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Fit and test cycle numbers (see :class:`IdentifyConfig`); raises if they overlap, are absent or empty."""
    ids = flight.cycle_ids
    if config.fit_cycles is None and config.test_cycles is None:
        if len(ids) < 2:
            raise ConfigurationError(
                f"cross-validation needs at least 2 cycles, got {len(ids)} ({list(ids)}); give more data"
            )
        half = (len(ids) + 1) // 2
        return ids[:half], ids[half:]
    fit = tuple(config.fit_cycles) if config.fit_cycles is not None else ()
    test = tuple(config.test_cycles) if config.test_cycles is not None else ()
    if config.fit_cycles is None:
        fit = tuple(i for i in ids if i not in test)
    if config.test_cycles is None:
        test = tuple(i for i in ids if i not in fit)
    absent = sorted(set(fit + test) - set(ids))
    if absent:
        raise ConfigurationError(f"cycle(s) {absent} are not in the data; cycles loaded: {list(ids)}")
    both = sorted(set(fit) & set(test))
    if both:
        raise ConfigurationError(f"cycle(s) {both} are both fit and test cycles; the two sets must be disjoint")
    if not fit or not test:
        raise ConfigurationError(f"need at least one fit and one test cycle, got fit {list(fit)}, test {list(test)}")
    return fit, test


def steering_lag(cycles: Sequence[FlightCycle], *, max_lag_s: float = 3.0) -> float:
    """Dead time [s] from the set to the actual steering: the shift minimising their squared difference."""
    dt = cycles[0].dt
    best, best_sse = 0.0, math.inf
    for k in range(round(max_lag_s / dt) + 1):
        sse = 0.0
        for c in cycles:
            d = delayed(c.steering_set, k) - c.steering_actual
            sse += float(np.nansum(d**2)) / max(1, int(np.isfinite(d).sum()))
        if sse < best_sse:
            best, best_sse = k * dt, sse
    return best


# ---------------------------------------------------------------------------------------------------- fitting core


@dataclass(frozen=True)
class _Data:
    """Stacked samples of one phase of some cycles, with bootstrap block labels."""

    cycles: tuple[FlightCycle, ...]
    masks: tuple[NDArray[np.bool_], ...]
    blocks: NDArray[np.int64]


def _stack(cycles: Sequence[FlightCycle], phase: str, block_s: float) -> _Data:
    masks, blocks = [], []
    offset = 0
    for c in cycles:
        m = c.mask(phase)
        b = np.floor(c.t / block_s).astype(np.int64) + offset
        offset = int(b.max()) + 1
        masks.append(m)
        blocks.append(b[m])
    return _Data(tuple(cycles), tuple(masks), np.concatenate(blocks) if blocks else np.zeros(0, dtype=np.int64))


def _cat(data: _Data, f: Callable[[FlightCycle], NDArray[np.float64]]) -> NDArray[np.float64]:
    return np.concatenate([f(c)[m] for c, m in zip(data.cycles, data.masks, strict=True)])


def _bootstrap_weights(blocks: NDArray[np.int64], n_boot: int, seed: int) -> list[NDArray[np.float64]]:
    labels, inverse = np.unique(blocks, return_inverse=True)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_boot):
        counts = np.bincount(rng.integers(0, labels.size, labels.size), minlength=labels.size)
        out.append(counts[inverse].astype(float))
    return out


def _interval(samples: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(samples, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return (math.nan, math.nan)
    lo, hi = np.percentile(a, [2.5, 97.5])
    return (float(lo), float(hi))


def _wls(X: NDArray[np.float64], y: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    sw = np.sqrt(w)
    beta, *_ = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)
    return np.asarray(beta, dtype=float)


def _ols_std(X: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.float64]:
    n, p = X.shape
    sigma2 = float(r @ r) / max(1, n - p)
    cov = sigma2 * np.linalg.pinv(X.T @ X)
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


def _scores(
    fit_data: _Data,
    test_data: _Data,
    y_of: Callable[[FlightCycle], NDArray[np.float64]],
    predict: Callable[[FlightCycle], NDArray[np.float64]],
) -> tuple[Score, Score, dict[int, Score]]:
    fit = score(_cat(fit_data, y_of), _cat(fit_data, predict))
    test = score(_cat(test_data, y_of), _cat(test_data, predict))
    by_cycle = {
        c.cycle_id: score(y_of(c)[m], predict(c)[m]) for c, m in zip(test_data.cycles, test_data.masks, strict=True)
    }
    return fit, test, by_cycle


def _speed_y(c: FlightCycle) -> NDArray[np.float64]:
    return c.kite_speed


def _fit_paper(fit: _Data, test: _Data, phase: str, cfg: IdentifyConfig) -> LawFit:
    """Glide ratio E and shear exponent alpha of the paper's law (nonlinear least squares on v_k)."""
    y = _cat(fit, _speed_y)
    h_ref = cfg.reference_height
    # v_k = scale(alpha) * (w_N cos + w_E sin + E w_r)[ground wind] - E z: precompute the pieces
    a = _cat(fit, lambda c: _tangential_ground(c))
    b = _cat(fit, lambda c: _radial_ground(c))
    z = _cat(fit, lambda c: c.reel_rate)
    lh = _cat(fit, lambda c: np.log(np.maximum(c.height, h_ref) / h_ref))

    def residual(p: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
        E, alpha = p
        scale = np.exp(alpha * lh)
        return np.sqrt(w) * (scale * (a + E * b) - E * z - y)

    def solve(w: NDArray[np.float64], x0: NDArray[np.float64]) -> Any:
        return least_squares(residual, x0, args=(w,), bounds=([0.01, 0.0], [100.0, 1.0]), method="trf")

    ones = np.ones_like(y)
    res = solve(ones, np.array([5.0, 0.15]))
    J = res.jac
    std = _ols_std(J, res.fun)
    boots = [solve(w, res.x).x for w in _bootstrap_weights(fit.blocks, cfg.bootstrap, cfg.seed)]
    E, alpha = (float(x) for x in res.x)

    def predict(c: FlightCycle) -> NDArray[np.float64]:
        return paper_speed(c, E, alpha, reference_height=h_ref)

    fs, ts, tb = _scores(fit, test, _speed_y, predict)
    bE = [float(p[0]) for p in boots]
    ba = [float(p[1]) for p in boots]
    params = {
        "glide_ratio": Estimate(E, _interval(bE), float(std[0]), "-"),
        "shear_exponent": Estimate(alpha, _interval(ba), float(std[1]), "-"),
    }
    spread = len(boots) > 2 and float(np.std(bE)) > 0 and float(np.std(ba)) > 0
    corr = float(np.corrcoef(bE, ba)[0, 1]) if spread else math.nan
    extra = {"bootstrap_correlation_glide_ratio_shear_exponent": corr}
    return LawFit("speed_paper", phase, "kite speed v_k [m/s]", params, fs, ts, tb, (), extra, predict)


def _tangential_ground(c: FlightCycle) -> NDArray[np.float64]:
    w_n, w_e, _ = wind_components(c.theta, c.phi, (c.wind[:, 0], c.wind[:, 1]))
    return np.asarray(w_n * np.cos(c.gamma) + w_e * np.sin(c.gamma), dtype=float)


def _radial_ground(c: FlightCycle) -> NDArray[np.float64]:
    _, _, w_r = wind_components(c.theta, c.phi, (c.wind[:, 0], c.wind[:, 1]))
    return np.asarray(w_r, dtype=float)


def _fit_kite_wind(fit: _Data, test: _Data, phase: str, cfg: IdentifyConfig, *, gravity: bool) -> LawFit:
    """Glide ratio E (and gravity coefficient c_g) of the paper's law with the wind at the kite (linear LS)."""
    window = cfg.kite_wind_window_s
    winds: dict[int, tuple[FlightCycle, NDArray[np.float64]]] = {}

    def wind_of(c: FlightCycle) -> NDArray[np.float64]:
        hit = winds.get(id(c))
        if hit is None or hit[0] is not c:
            hit = winds[id(c)] = (c, kite_wind(c, window_s=window))
        return hit[1]

    def pieces(c: FlightCycle) -> NDArray[np.float64]:
        w = wind_of(c)
        w_n, w_e, w_r = wind_components(c.theta, c.phi, (w, 0.0 * w))
        tang = w_n * np.cos(c.gamma) + w_e * np.sin(c.gamma)
        grav = -G0 * np.cos(c.theta) * np.cos(c.gamma)
        return np.column_stack([tang, w_r - c.reel_rate, grav])

    P = np.concatenate([pieces(c)[m] for c, m in zip(fit.cycles, fit.masks, strict=True)])
    y = _cat(fit, _speed_y) - P[:, 0]
    X = P[:, 1:3] if gravity else P[:, 1:2]
    ok = np.all(np.isfinite(X), axis=1) & np.isfinite(y)
    X, y, blocks = X[ok], y[ok], fit.blocks[ok]
    beta = _wls(X, y, np.ones_like(y))
    std = _ols_std(X, y - X @ beta)
    boots = [_wls(X, y, w) for w in _bootstrap_weights(blocks, cfg.bootstrap, cfg.seed)]
    E = float(beta[0])
    cg = float(beta[1]) if gravity else 0.0

    def predict(c: FlightCycle) -> NDArray[np.float64]:
        return kite_wind_speed(c, E, cg, wind=wind_of(c))

    fs, ts, tb = _scores(fit, test, _speed_y, predict)
    params = {"glide_ratio": Estimate(E, _interval([float(b[0]) for b in boots]), float(std[0]), "-")}
    if gravity:
        params["gravity"] = Estimate(cg, _interval([float(b[1]) for b in boots]), float(std[1]), "s")
    name = "speed_kite_wind_gravity" if gravity else "speed_kite_wind"
    return LawFit(name, phase, "kite speed v_k [m/s]", params, fs, ts, tb, (), {}, predict)


def _fit_turn(fit: _Data, test: _Data, phase: str, cfg: IdentifyConfig, steering: SteeringSource) -> LawFit:
    """Turn-rate law with a dead-time scan: linear LS per delay, the delay of the smallest residual."""
    dt = fit.cycles[0].dt
    delays = [k * dt for k in range(round(cfg.min_dead_time / dt), round(cfg.max_dead_time / dt) + 1)]
    y_all = _cat(fit, measured_turn_rate)
    ok_speed = _cat(fit, lambda c: c.kite_speed) > _MIN_KITE_SPEED
    designs = [
        np.concatenate(
            [
                turn_rate_regressors(c, dead_time=d, steering=steering)[m]
                for c, m in zip(fit.cycles, fit.masks, strict=True)
            ]
        )
        for d in delays
    ]
    # one common sample set for every delay, so the residuals compare
    ok = ok_speed & np.isfinite(y_all)
    for X in designs:
        ok &= np.all(np.isfinite(X), axis=1)
    y = y_all[ok]
    Xs = [X[ok] for X in designs]
    blocks = fit.blocks[ok]

    def best(w: NDArray[np.float64]) -> tuple[int, NDArray[np.float64], list[float]]:
        sse, betas = [], []
        for X in Xs:
            b = _wls(X, y, w)
            r = y - X @ b
            sse.append(float(np.sum(w * r * r)))
            betas.append(b)
        k = int(np.argmin(sse))
        return k, betas[k], sse

    ones = np.ones_like(y)
    k, beta, sse = best(ones)
    sst = float(np.sum((y - y.mean()) ** 2))
    scan = tuple((round(d, 6), 1.0 - s / sst) for d, s in zip(delays, sse, strict=True))
    std = _ols_std(Xs[k], y - Xs[k] @ beta)
    boots = []
    for w in _bootstrap_weights(blocks, cfg.bootstrap, cfg.seed):
        kb, bb, _ = best(w)
        boots.append((delays[kb], *bb))
    delay = round(delays[k], 6)
    c1, c0, c2 = (float(x) for x in beta)

    def predict(c: FlightCycle) -> NDArray[np.float64]:
        out = turn_rate(c, c1, c0, c2, dead_time=delay, steering=steering)
        return np.where(c.kite_speed > _MIN_KITE_SPEED, out, np.nan)

    fs, ts, tb = _scores(fit, test, measured_turn_rate, predict)
    col = list(zip(*boots, strict=True))
    params = {
        "gain": Estimate(c1, _interval(col[1]), float(std[0]), "rad/m"),
        "offset": Estimate(c0, _interval(col[2]), float(std[1]), "rad/m"),
        "gravity": Estimate(c2, _interval(col[3]), float(std[2]), "-"),
        "dead_time": Estimate(delay, _interval(col[0]), math.nan, "s"),
    }
    extra = {"samples_fitted": float(y.size)}
    return LawFit(
        f"turn_rate_{steering}", phase, "turn rate d(gamma)/dt [rad/s]", params, fs, ts, tb, scan, extra, predict
    )


def identify(flight: Flight, config: IdentifyConfig | None = None) -> Identification:
    """Fit every law on traction and retraction of the fit cycles and score it on the test cycles."""
    cfg = config or IdentifyConfig()
    fit_ids, test_ids = split_cycles(flight, cfg)
    fit_cycles = flight.select(fit_ids).cycles
    test_cycles = flight.select(test_ids).cycles
    fits: dict[str, dict[str, LawFit]] = {}
    for phase in PHASES:
        fd = _stack(fit_cycles, phase, cfg.block_s)
        td = _stack(test_cycles, phase, cfg.block_s)
        if fd.blocks.size == 0 or sum(int(m.sum()) for m in td.masks) == 0:
            raise ConfigurationError(f"no {phase} samples in the fit cycles {fit_ids} or the test cycles {test_ids}")
        laws = [
            _fit_paper(fd, td, phase, cfg),
            _fit_kite_wind(fd, td, phase, cfg, gravity=False),
            _fit_kite_wind(fd, td, phase, cfg, gravity=True),
            _fit_turn(fd, td, phase, cfg, "actual"),
            _fit_turn(fd, td, phase, cfg, "set"),
        ]
        for lf in laws:
            fits.setdefault(lf.law, {})[phase] = lf
    return Identification(fits, fit_ids, test_ids, steering_lag(fit_cycles), cfg)
