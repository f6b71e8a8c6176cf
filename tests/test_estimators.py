"""The extended Kalman filter of the kite state and the effective wind (kitempfc.sim.estimators).

The truth is the library's compiled kinematic plant (20 RK4 sub-steps; the filter predicts
with its own 4-sub-step RK4 built from the model functions) steered by the MPFC controller
from the *true* state, so that the trajectory is a flight along the lemniscate and the filter
runs beside the loop. Closed-loop runs with the filter inside the loop are marked slow.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np
import pytest
from scipy.stats import chi2

import kitempfc as k
from kitempfc.errors import ConfigurationError
from kitempfc.sim.components import DelayActuator, GaussianNoiseSensor, PassThroughEstimator
from kitempfc.sim.estimators import KalmanEstimator, KalmanEstimatorConfig, model_airspeed
from kitempfc.sim.interfaces import Estimator, Measurement, PlantState
from kitempfc.system.model import KiteParameters, check_state, speed, wrap_angle
from kitempfc.system.plants import Plant

DT = 0.1
Q0 = np.array([0.8, 0.0, 1.5])


@pytest.fixture(scope="module")
def controller() -> k.MPFController:
    return k.MPFController(k.lemniscate())


@pytest.fixture(scope="module")
def plant() -> Plant:
    return Plant()


@dataclasses.dataclass
class Flight:
    """Arrays of one open-loop filter run beside the true loop (row = sample)."""

    t: np.ndarray
    q: np.ndarray  # true state
    wind: np.ndarray  # true wind speed [m/s]
    x: np.ndarray  # filter state after the sample
    q_est: np.ndarray  # estimate handed out
    wind_est: np.ndarray  # estimate's wind vector
    P: np.ndarray
    nis: np.ndarray
    innovations: list[np.ndarray]
    channels: list[tuple[int, ...]]


def fly(
    est: KalmanEstimator,
    controller: k.MPFController,
    plant: Plant,
    *,
    wind: float,
    samples: int,
    seed: int,
    sigma: float = 0.005,
    process: bool = False,
    bias: float = 0.0,
    delay: int = 0,
    dropout: float = 0.0,
    wrap: bool = False,
    airspeed: bool = False,
) -> Flight:
    """Fly ``samples`` controller samples; the controller sees the truth, the filter the sensor.

    ``process``: the truth gets the filter's process noise (random-walk wind, heading-rate and
    position noise of the configured densities) so that the filter's model is exact in
    distribution. ``bias`` [rad/s] is added to the applied turn rate, ``delay`` samples of dead
    time to the command, ``dropout`` the probability of each entry of q being NaN; ``wrap``
    reports the heading wrapped to (-pi, pi] plus a random whole number of turns in -3..3;
    ``airspeed`` measures the model's airspeed.
    """
    cfg = est.config
    rng = np.random.default_rng(seed)
    sig = np.array(cfg.measurement_sigmas) if sigma < 0 else np.full(3, sigma)
    dens = np.array(cfg.process_densities)
    q, L, w = Q0.copy(), 100.0, float(wind)
    if process:
        w = cfg.initial_wind_speed + cfg.initial_sigma_wind * rng.standard_normal()
    est.reset()
    controller.reset()
    pending = deque([0.0] * delay)
    command = None
    rows: dict[str, list] = {k_: [] for k_ in ("t", "q", "wind", "x", "q_est", "wind_est", "P", "nis", "y", "ch")}
    for i in range(samples):
        t = i * DT
        qm = q + sig * rng.standard_normal(3)
        if dropout:
            qm[rng.random(3) < dropout] = np.nan
        if wrap:
            qm[2] = wrap_angle(float(qm[2])) + 2 * math.pi * rng.integers(-3, 4)
        a = model_airspeed(q, (w, 0.0), 5.0) + cfg.sigma_airspeed * rng.standard_normal() if airspeed else math.nan
        e = est.estimate(Measurement(t, qm, L, 0.0, np.array([w, 0.0]), a), command=command)
        up = est.last_update
        for key, val in (
            ("t", t),
            ("q", q.copy()),
            ("wind", w),
            ("x", est.state),
            ("q_est", e.q),
            ("wind_est", e.wind),
            ("P", est.covariance),
            ("nis", up.nis),
            ("y", up.innovation / np.sqrt(np.diag(up.covariance)) if up.channels else np.zeros(0)),
            ("ch", up.channels),
        ):
            rows[key].append(val)
        command = np.asarray(controller.step(q, wind=(w, 0.0), tether_length=L).u, dtype=float)
        pending.append(float(command[1]))
        applied = pending.popleft() + bias
        if process:
            applied += dens[2] / math.sqrt(DT) * rng.standard_normal()
        q, L = plant.step(q, applied, wind=np.array([w, 0.0]), tether_length=L, reel_rate=0.0, dt=DT)
        if process:
            q = q + np.array([dens[0], dens[1], 0.0]) * math.sqrt(DT) * rng.standard_normal(3)
            w += cfg.process_wind * math.sqrt(DT) * rng.standard_normal()
    return Flight(
        np.array(rows["t"]),
        np.array(rows["q"]),
        np.array(rows["wind"]),
        np.array(rows["x"]),
        np.array(rows["q_est"]),
        np.array(rows["wind_est"]),
        np.array(rows["P"]),
        np.array(rows["nis"]),
        rows["y"],
        rows["ch"],
    )


def heading_error(f: Flight) -> np.ndarray:
    return np.array([wrap_angle(float(g)) for g in f.q_est[:, 2] - f.q[:, 2]])


# ------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"dt": 0.0}, "estimator dt"),
        ({"glide_ratio": -5.0}, "glide_ratio"),
        ({"initial_wind_speed": 0.0}, "initial_wind_speed"),
        ({"sigma_q": (0.01, 0.01)}, "sigma_q"),
        ({"sigma_q": (0.01, 0.0, 0.01)}, r"sigma_q\[phi\]"),
        ({"process_wind": -1.0}, "process_wind"),
        ({"process_q": math.nan}, "process_q"),
        ({"dead_time": 0.15}, "whole multiple"),
        ({"dead_time": 101.0}, "at most 1000 samples"),
        ({"q_margin": 1.0}, "q_margin"),
        ({"estimate_turn_bias": "yes"}, "estimate_turn_bias"),
        ({"substeps": 0}, "substeps"),
        ({"tether_length": -1.0}, "tether_length"),
    ],
)
def test_config_refuses_bad_values(changes: dict, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        KalmanEstimatorConfig(**changes)


def test_config_is_frozen_hashable_and_normalised() -> None:
    a = KalmanEstimatorConfig(sigma_q=0.01, dead_time=0.2)
    b = KalmanEstimatorConfig(sigma_q=(0.01, 0.01, 0.01), dead_time=0.2)
    assert a == b and hash(a) == hash(b)
    assert a.sigma_q == (0.01, 0.01, 0.01) and a.delay_samples == 2 and a.state_dim == 4
    assert KalmanEstimatorConfig(estimate_turn_bias=True).state_dim == 5
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.dt = 0.2  # type: ignore[misc]
    assert KalmanEstimator(a) == KalmanEstimator(b)
    with pytest.raises(ConfigurationError, match="KalmanEstimatorConfig"):
        KalmanEstimator(config=0.1)  # type: ignore[arg-type]
    assert isinstance(KalmanEstimator(), Estimator)


def test_malformed_inputs_are_refused() -> None:
    est = KalmanEstimator()
    w = np.array([10.0, 0.0])
    with pytest.raises(ConfigurationError, match="3 entries"):
        est.estimate(Measurement(0.0, np.zeros(2), 100.0, 0.0, w), command=None)
    est.estimate(Measurement(0.0, Q0, 100.0, 0.0, w), command=None)
    with pytest.raises(ConfigurationError, match="two finite numbers"):
        est.estimate(Measurement(0.1, Q0, 100.0, 0.0, w), command=np.array([0.1, math.nan]))
    with pytest.raises(ConfigurationError, match=r"every dt = 0\.1 s"):
        est.estimate(Measurement(0.3, Q0, 100.0, 0.0, w), command=np.array([0.1, 0.0]))
    with pytest.raises(ConfigurationError, match="measurement L"):
        est.estimate(Measurement(0.1, Q0, "long", 0.0, w), command=None)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="measurement time"):
        est.estimate(Measurement(math.inf, Q0, 100.0, 0.0, w), command=None)


# ------------------------------------------------------------------ the model
def test_airspeed_of_the_model() -> None:
    # theta = phi = 0, wind along x: all the wind is radial, airspeed sqrt(1 + E^2) v
    assert model_airspeed((0.0, 0.0, 0.3), (10.0, 0.0), 5.0) == pytest.approx(10.0 * math.sqrt(26.0), rel=1e-12)
    # along-heading component of the apparent wind is the speed law's: w_N cos + w_E sin - L s = -E (w_r - z)
    q, wind, E, z = (0.7, 0.3, 1.1), (9.0, 2.0), 4.0, 0.5
    theta, phi, gamma = q
    along = wind[0] * math.cos(phi) + wind[1] * math.sin(phi)
    w_n, w_r = -math.sin(theta) * along, math.cos(theta) * along
    w_e = -wind[0] * math.sin(phi) + wind[1] * math.cos(phi)
    v_kite = np.array([math.cos(gamma), math.sin(gamma), 0.0]) * 100.0 * speed(q, wind, E, 100.0, z) + [0, 0, z]
    expected = float(np.linalg.norm(np.array([w_n, w_e, w_r]) - v_kite))
    assert model_airspeed(q, wind, E, z) == pytest.approx(expected, rel=1e-12)
    est = KalmanEstimator(KalmanEstimatorConfig(glide_ratio=E))
    a, _ = est._airspeed([*q, math.hypot(*wind)], [0.0, math.atan2(wind[1], wind[0]), 100.0, z, DT])
    assert float(a) == pytest.approx(expected, rel=1e-9)


def test_prediction_matches_the_plant(plant: Plant) -> None:
    est = KalmanEstimator()
    q = np.array([0.8, 0.1, 1.2])
    x_next, jac = est._transition([*q, 11.0], [0.7, 0.0, 100.0, 0.0, DT])
    q_plant, _ = plant.step(q, 0.7, wind=np.array([11.0, 0.0]), tether_length=100.0, reel_rate=0.0, dt=DT)
    np.testing.assert_allclose(np.asarray(x_next).ravel()[:3], q_plant, atol=1e-9)
    # Jacobian against central differences
    h = 1e-6
    x0 = np.array([*q, 11.0])
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = h
        plus, _ = est._transition(x0 + dx, [0.7, 0.0, 100.0, 0.0, DT])
        minus, _ = est._transition(x0 - dx, [0.7, 0.0, 100.0, 0.0, DT])
        fd = (np.asarray(plus) - np.asarray(minus)).ravel() / (2 * h)
        np.testing.assert_allclose(np.asarray(jac)[:, j], fd, atol=1e-7)


# --------------------------------------------------------------- consistency
def test_consistency_nees_nis_and_white_innovations(controller: k.MPFController, plant: Plant) -> None:
    """Monte Carlo NEES (Bar-Shalom): with the truth drawn from the filter's own noise model the
    run-averaged NEES at each time is chi-square(M n)/M; at 95 % two-sided it must lie inside at
    >= 90 % of the times (95 % expected), and its average over the run within 10 % of n = 4.
    Innovations: NIS averaged over all samples inside the 99 % chi-square interval for 3 m
    degrees of freedom (successive NIS are not quite independent), normalised innovations
    zero-mean (within 3 standard errors) with unit variance (within 15 %)."""
    est = KalmanEstimator(KalmanEstimatorConfig())
    runs, samples, n = 8, 200, 4
    nees = np.zeros((runs, samples - 1))
    nis, innov = [], []
    for r in range(runs):
        f = fly(est, controller, plant, wind=math.nan, samples=samples, seed=100 + r, process=True)
        for i in range(1, samples):
            err = np.array(
                [*(f.q[i, :2] - f.x[i, :2]), wrap_angle(float(f.q[i, 2] - f.x[i, 2])), f.wind[i] - f.x[i, 3]]
            )
            nees[r, i - 1] = err @ np.linalg.solve(f.P[i], err)
        nis.extend(f.nis[1:])
        innov.extend(f.innovations[1:])
    mean_t = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], runs * n) / runs
    inside = float(np.mean((mean_t >= lo) & (mean_t <= hi)))
    assert inside >= 0.90, f"run-averaged NEES inside its 95 % interval at {inside:.0%} of the times"
    assert abs(float(nees.mean()) - n) < 0.1 * n
    m = len(nis)
    lo3, hi3 = chi2.ppf([0.005, 0.995], 3 * m) / m
    assert lo3 <= float(np.mean(nis)) <= hi3
    y = np.array(innov)
    assert y.shape == (m, 3)
    assert np.all(np.abs(y.mean(axis=0)) < 3.0 / math.sqrt(m))
    np.testing.assert_allclose(y.var(axis=0), 1.0, atol=0.15)


@pytest.mark.parametrize("wind", [7.0, 10.0, 13.0])
def test_wind_converges_from_30_percent_off(wind: float, controller: k.MPFController, plant: Plant) -> None:
    """Guess 30 % off (below for 13 and 10 m/s, above for 7 m/s), sigma 5 mrad: within 3 % of the
    truth from t = 3 s to the end of 20 s, within 1.5 % on average over the last 10 s."""
    guess = wind * (1.3 if wind < 10 else 0.7)
    est = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=guess))
    f = fly(est, controller, plant, wind=wind, samples=200, seed=3)
    told = np.hypot(f.wind_est[:, 0], f.wind_est[:, 1])
    assert told[0] == pytest.approx(guess)
    assert np.all(np.abs(told[f.t >= 3.0] - wind) < 0.03 * wind)
    assert abs(float(np.mean(told[f.t >= 10.0])) - wind) < 0.015 * wind
    np.testing.assert_allclose(f.wind_est[:, 1], 0.0, atol=1e-12)  # the measured direction


def test_state_estimate_beats_the_measurement(controller: k.MPFController, plant: Plant) -> None:
    est = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=7.0, sigma_q=0.01))
    f = fly(est, controller, plant, wind=10.0, samples=200, seed=4, sigma=0.01)
    late = f.t >= 5.0
    err = np.column_stack([f.q_est[late, :2] - f.q[late, :2], heading_error(f)[late]])
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(rms < 0.6 * 0.01), rms


# -------------------------------------------------------- robustness, Q, wrap
def test_dropouts_are_survived(controller: k.MPFController, plant: Plant) -> None:
    est = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=7.0))
    f = fly(est, controller, plant, wind=10.0, samples=200, seed=5, dropout=0.4)
    assert np.all(np.isfinite(f.q_est)) and np.all(np.isfinite(f.wind_est)) and np.all(np.isfinite(f.P))
    # each update used exactly the finite rows, and some samples had none
    assert any(ch == () for ch in f.channels[1:]) and any(len(ch) == 3 for ch in f.channels[1:])
    assert all(y.shape == (len(ch),) for y, ch in zip(f.innovations, f.channels, strict=True))
    late = f.t >= 5.0
    assert np.max(np.abs(f.q_est[late, :2] - f.q[late, :2])) < 0.02
    assert abs(float(np.hypot(*f.wind_est[-1])) - 10.0) < 0.3
    assert est.resets == 0


def test_full_dropout_predicts_through() -> None:
    """A second of no q at all: the filter predicts with the command, the covariance grows."""
    est = KalmanEstimator()
    plant = Plant()
    q, w = Q0.copy(), np.array([10.0, 0.0])
    est.estimate(Measurement(0.0, q, 100.0, 0.0, w), command=None)
    p_before = est.covariance[0, 0]
    for i in range(1, 11):
        q, _ = plant.step(q, 0.5, wind=w, tether_length=100.0, reel_rate=0.0, dt=DT)
        e = est.estimate(Measurement(i * DT, np.full(3, np.nan), math.nan, math.nan, w), command=np.array([0.1, 0.5]))
    assert est.last_update.channels == () and math.isnan(est.last_update.nis)
    assert est.covariance[0, 0] > p_before
    np.testing.assert_allclose(e.q, q, atol=1e-6)  # exact model, exact wind: the prediction is the truth
    assert e.L == 100.0 and e.z == 0.0  # held through the dropout


def test_start_without_any_measurement() -> None:
    """Nothing measured at the first sample: the filter starts mid-Q with the initial covariance."""
    cfg = KalmanEstimatorConfig(initial_sigma_q=0.3, sigma_q=0.01)
    est = KalmanEstimator(cfg)
    e = est.estimate(Measurement(0.0, np.full(3, np.nan), math.nan, math.nan, np.full(2, np.nan)), command=None)
    np.testing.assert_allclose(e.q, [math.pi / 4, 0.0, 0.0])
    np.testing.assert_allclose(np.diag(est.covariance), [0.09, 0.09, 0.09, 9.0])
    assert e.L == 100.0 and e.z == 0.0  # the configured tether length until one is measured
    np.testing.assert_allclose(e.wind, [10.0, 0.0])
    e = est.estimate(Measurement(0.1, np.array([0.7, np.nan, 1.0]), 90.0, 0.5, np.full(2, np.nan)), command=None)
    assert e.q[0] == pytest.approx(0.7, abs=0.01) and e.q[2] == pytest.approx(1.0, abs=0.01)
    assert e.L == 90.0 and e.z == 0.5


def test_heading_wrap(controller: k.MPFController, plant: Plant) -> None:
    """The sensor reports the heading modulo 2 pi (wrapped, plus a random number of turns) while
    the kite's continuous heading crosses the branch cut at pi: the innovations stay small, the
    estimate follows the heading modulo 2 pi."""
    est = KalmanEstimator()
    f = fly(est, controller, plant, wind=10.0, samples=200, seed=6, wrap=True)
    reported = np.array([wrap_angle(float(g)) for g in f.q[:, 2]])
    assert np.sum(np.abs(np.diff(reported)) > math.pi) >= 2  # the lemniscate's heading crosses pi
    assert np.max(np.abs(heading_error(f))) < 0.03
    y = np.array(f.innovations[1:])
    assert np.max(np.abs(y[:, 2])) < 5.0  # normalised: no 2 pi jumps
    assert est.resets == 0


def test_heading_innovation_across_pi() -> None:
    est = KalmanEstimator()
    w = np.array([10.0, 0.0])
    est.estimate(Measurement(0.0, np.array([0.8, 0.0, math.pi - 0.001]), 100.0, 0.0, w), command=None)
    e = est.estimate(Measurement(0.1, np.array([0.8, 0.0, -math.pi + 0.001]), 100.0, 0.0, w), command=np.zeros(2))
    assert abs(est.last_update.innovation[2]) < 0.1
    assert abs(wrap_angle(float(e.q[2]) - math.pi)) < 0.05


@pytest.mark.parametrize("bad", [(-0.2, 0.0, 0.0), (1.7, 0.0, 0.0), (0.8, 1.6, 0.0), (0.8, -1.9, 0.0)])
def test_estimate_stays_in_q(bad: tuple[float, float, float]) -> None:
    cfg = KalmanEstimatorConfig(q_margin=0.02)
    est = KalmanEstimator(cfg)
    w = np.array([10.0, 0.0])
    for i in range(5):
        e = est.estimate(Measurement(i * DT, np.array(bad), 100.0, 0.0, w), command=None if i == 0 else np.zeros(2))
        check_state(e.q)  # the controller's own check
        assert cfg.q_margin - 1e-12 <= e.q[0] <= math.pi / 2 - cfg.q_margin + 1e-12
        assert abs(e.q[1]) <= math.pi / 2 - cfg.q_margin + 1e-12
        assert np.all(np.isfinite(est.covariance))


def test_divergence_resets_from_the_measurement() -> None:
    """A (valid but absurd) tether length of 1e-300 m makes the prediction overflow: the filter
    restarts from the next measurement, counts it and hands out finite numbers."""
    est = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=8.0))
    w = np.array([10.0, 0.0])
    est.estimate(Measurement(0.0, Q0, 100.0, 0.0, w), command=None)
    est.estimate(Measurement(0.1, Q0, 1e-300, 0.0, w), command=np.zeros(2))
    assert est.resets == 0
    q2 = np.array([0.81, 0.02, 1.4])
    e = est.estimate(Measurement(0.2, q2, 100.0, 0.0, w), command=np.array([0.1, 0.3]))
    assert est.resets == 1
    np.testing.assert_allclose(e.q, q2)
    np.testing.assert_allclose(e.wind, [8.0, 0.0])  # restarted at the initial guess
    assert np.all(np.isfinite(est.covariance))
    est.reset()
    assert est.resets == 0 and np.all(np.isnan(est.state))


def test_reset_repeats_the_run(controller: k.MPFController, plant: Plant) -> None:
    est = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=9.0))
    a = fly(est, controller, plant, wind=11.0, samples=40, seed=7)
    b = fly(est, controller, plant, wind=11.0, samples=40, seed=7)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)


# ------------------------------------------------- direction, airspeed, bias, delay
def test_wind_direction_low_pass_and_wrap() -> None:
    est = KalmanEstimator(KalmanEstimatorConfig(direction_time_constant=2.0, initial_wind_direction=0.4))
    assert est.wind_direction == pytest.approx(0.4)
    q = Q0
    est.estimate(Measurement(0.0, q, 100.0, 0.0, np.array([math.nan, math.nan])), command=None)
    assert est.wind_direction == pytest.approx(0.4)  # no measurement yet: the configured direction
    est.estimate(Measurement(0.1, q, 100.0, 0.0, np.array([10.0, 0.0])), command=np.zeros(2))
    assert est.wind_direction == pytest.approx(0.0)  # the first measured direction is taken as it is
    alpha = DT / (2.0 + DT)
    target = 0.3
    for i in range(2, 102):  # 10 s = 5 time constants
        est.estimate(
            Measurement(i * DT, q, 100.0, 0.0, 8.0 * np.array([math.cos(target), math.sin(target)])),
            command=np.zeros(2),
        )
    assert est.wind_direction == pytest.approx(target, abs=target * (1 - alpha) ** 100 * 1.5)
    # across +-pi the circular mean stays near pi (an arithmetic mean of angles would give 0)
    est.reset()
    for i in range(60):
        d = math.pi - 0.05 if i % 2 else -math.pi + 0.05
        est.estimate(
            Measurement(i * DT, q, 100.0, 0.0, np.array([math.cos(d), math.sin(d)])),
            command=None if i == 0 else np.zeros(2),
        )
    assert abs(wrap_angle(est.wind_direction - math.pi)) < 0.06


def test_airspeed_informs_the_wind(controller: k.MPFController, plant: Plant) -> None:
    cfg = KalmanEstimatorConfig(initial_wind_speed=7.0, sigma_q=0.02, sigma_airspeed=0.5)
    with_a = fly(KalmanEstimator(cfg), controller, plant, wind=10.0, samples=30, seed=8, sigma=0.02, airspeed=True)
    without = fly(KalmanEstimator(cfg), controller, plant, wind=10.0, samples=30, seed=8, sigma=0.02)
    assert all(3 in ch for ch in with_a.channels[1:])
    assert with_a.P[5, 3, 3] < 0.5 * without.P[5, 3, 3]
    assert abs(with_a.x[5, 3] - 10.0) < 0.3


def test_turn_rate_bias_is_estimated(controller: k.MPFController, plant: Plant) -> None:
    cfg = KalmanEstimatorConfig(estimate_turn_bias=True, initial_sigma_bias=0.3)
    f = fly(KalmanEstimator(cfg), controller, plant, wind=10.0, samples=200, seed=9, bias=0.2)
    assert abs(float(np.mean(f.x[f.t >= 10.0, 4])) - 0.2) < 0.02
    plain = fly(KalmanEstimator(), controller, plant, wind=10.0, samples=200, seed=9, bias=0.2)
    late = f.t >= 10.0
    assert np.sqrt(np.mean(heading_error(f)[late] ** 2)) < 0.7 * np.sqrt(np.mean(heading_error(plain)[late] ** 2))


def test_dead_time_buffer(controller: k.MPFController, plant: Plant) -> None:
    """The truth receives each command two samples late; the filter told so predicts with the
    command that acts and tracks the heading better than the one that is not told."""
    told = fly(
        KalmanEstimator(KalmanEstimatorConfig(dead_time=0.2, process_q=(0.002, 0.002, 0.002))),
        controller,
        plant,
        wind=10.0,
        samples=100,
        seed=10,
        delay=2,
    )
    blind = fly(
        KalmanEstimator(KalmanEstimatorConfig(process_q=(0.002, 0.002, 0.002))),
        controller,
        plant,
        wind=10.0,
        samples=100,
        seed=10,
        delay=2,
    )
    late = told.t >= 2.0
    e_told = np.sqrt(np.mean(heading_error(told)[late] ** 2))
    e_blind = np.sqrt(np.mean(heading_error(blind)[late] ** 2))
    assert e_told < 0.5 * e_blind, (e_told, e_blind)
    assert e_told < 0.005


# ------------------------------------------------------------ closed loop (slow)
def _rms_late(res: k.SimulationResult, t0: float = 20.0) -> float:
    late = res.t >= t0
    return math.sqrt(float(np.mean(np.sum(res.e[late, :2] ** 2, axis=1))))


@pytest.mark.slow
@pytest.mark.parametrize("wind", [7.0, 13.0])
def test_closed_loop_unknown_wind(wind: float, controller: k.MPFController) -> None:
    """Unknown wind, filter guess 10 m/s. Noise-free: the RMS path error over t >= 20 s within
    2x the known-wind run's; with sigma = 5 mrad: below half of the raw-measurement known-wind
    run's and within 12x the noise-free known-wind RMS (measured 3.1x at 13 m/s, 9.7x at 7 m/s:
    the estimation error of the state limits it, see docs/estimation.md)."""
    path = k.lemniscate()
    phases = [k.Phase("fly", path, 60.0)]
    truth = k.ConstantWind(wind)
    known = _rms_late(k.simulate(controller, Q0, phases, wind=truth))
    est = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=10.0))
    clean = k.simulate(controller, Q0, phases, wind=truth, estimator=est)
    assert _rms_late(clean) < 2.0 * known
    sensor = GaussianNoiseSensor(sigma_q=0.005, seed=1)
    noisy = k.simulate(controller, Q0, phases, wind=truth, estimator=est, sensor=sensor)
    raw = k.simulate(controller, Q0, phases, wind=truth, estimator=PassThroughEstimator(), sensor=sensor)
    assert _rms_late(noisy) < 0.5 * _rms_late(raw)
    assert _rms_late(noisy) < 12.0 * known
    told = np.hypot(noisy.wind_estimated[:, 0], noisy.wind_estimated[:, 1])
    assert np.all(np.abs(told[noisy.t >= 5.0] - wind) < 0.03 * wind)
    assert est.resets == 0


@pytest.mark.slow
def test_closed_loop_heavy_noise(controller: k.MPFController) -> None:
    """sigma = 0.02 rad: the controller on the raw measurements flies with an RMS error of about
    2e-2 rad; behind the filter (told sigma) the RMS is below 8e-3 rad."""
    path = k.lemniscate()
    phases = [k.Phase("fly", path, 60.0)]
    sensor = GaussianNoiseSensor(sigma_q=0.02, seed=1)
    raw = k.simulate(controller, Q0, phases, wind=k.ConstantWind(10.0), sensor=sensor)
    est = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=7.0, sigma_q=0.02))
    filtered = k.simulate(controller, Q0, phases, wind=k.ConstantWind(10.0), estimator=est, sensor=sensor)
    assert _rms_late(raw) > 1.5e-2
    assert _rms_late(filtered) < 8e-3


@pytest.mark.slow
@pytest.mark.parametrize("plant_e", [4.0, 6.0])
def test_closed_loop_wrong_glide_ratio(plant_e: float, controller: k.MPFController) -> None:
    """The plant's glide ratio differs from the controller's E = 5: the filter's effective wind
    absorbs it (on average w = v E_plant / E_controller to within 3 %) and the loop flies
    better than told the true wind; a faster wind random walk follows the variation of the
    effective wind along the path (docs/estimation.md) and does better still."""
    path = k.lemniscate()
    phases = [k.Phase("fly", path, 60.0)]
    plant = Plant(KiteParameters(plant_e))
    truth = k.ConstantWind(10.0)
    est = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=10.0, glide_ratio=5.0))
    res = k.simulate(controller, Q0, phases, wind=truth, estimator=est, plant=plant)
    told = np.hypot(res.wind_estimated[:, 0], res.wind_estimated[:, 1])
    assert float(np.mean(told[res.t >= 20.0])) == pytest.approx(10.0 * plant_e / 5.0, rel=0.03)
    told_truth = _rms_late(k.simulate(controller, Q0, phases, wind=truth, plant=plant))
    assert _rms_late(res) < 0.6 * told_truth
    fast = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=10.0, process_wind=2.0))
    assert _rms_late(k.simulate(controller, Q0, phases, wind=truth, estimator=fast, plant=plant)) < 0.15 * told_truth


@pytest.mark.slow
def test_closed_loop_dead_time() -> None:
    """0.2 s dead time on the steering, compensated by the controller, unknown 13 m/s wind,
    sigma = 5 mrad: the filter told the dead time flies within 4e-3 rad RMS; not told, its
    prediction uses the wrong command and the loop is more than 10x worse."""
    path = k.lemniscate()
    phases = [k.Phase("fly", path, 60.0)]
    ctrl = k.MPFController(path, config=k.MPFCConfig(dead_time=0.2))
    sensor = GaussianNoiseSensor(sigma_q=0.005, seed=1)
    actuator = DelayActuator(2)

    def rms(delay: float) -> float:
        est = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=10.0, dead_time=delay))
        res = k.simulate(ctrl, Q0, phases, wind=k.ConstantWind(13.0), estimator=est, sensor=sensor, actuator=actuator)
        return _rms_late(res)

    told = rms(0.2)
    assert told < 4e-3
    assert rms(0.0) > 10 * told


class _LaggedTurnKite:
    """A plant the filter's model lacks: ``gamma_dot = omega``, ``omega_dot = (u_gamma - omega) / lag``."""

    def __init__(self, lag: float) -> None:
        self.lag = lag
        self._x = np.zeros(5)

    def reset(self, q0: np.ndarray, L0: float) -> PlantState:
        self._x = np.array([q0[0], q0[1], q0[2], 0.0, L0], dtype=float)
        return PlantState(self._x[:3].copy(), float(L0))

    def _rhs(self, x: np.ndarray, u: float, wind: np.ndarray, z: float) -> np.ndarray:
        s = speed(x[:3], wind, 5.0, x[4], z)
        return np.array([s * math.cos(x[2]), s * math.sin(x[2]) / math.cos(x[0]), x[3], (u - x[3]) / self.lag, z])

    def advance(self, u_gamma: float, *, wind: np.ndarray, reel_rate: float, dt: float) -> PlantState:
        h, x = dt / 4, self._x
        for _ in range(4):
            k1 = self._rhs(x, u_gamma, wind, reel_rate)
            k2 = self._rhs(x + h / 2 * k1, u_gamma, wind, reel_rate)
            k3 = self._rhs(x + h / 2 * k2, u_gamma, wind, reel_rate)
            k4 = self._rhs(x + h * k3, u_gamma, wind, reel_rate)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self._x = x
        return PlantState(x[:3].copy(), float(x[4]))


@pytest.mark.slow
def test_closed_loop_lagged_turn_plant(controller: k.MPFController) -> None:
    """Turn rate lagging the command by 0.1 s (not in the filter's model), unknown 13 m/s wind,
    sigma = 5 mrad, simulator step 50 ms: the filter finds the wind to 3 % and the loop flies
    better than the controller given the true wind and the raw measurements."""
    path = k.lemniscate()
    phases = [k.Phase("fly", path, 30.0)]
    sensor = GaussianNoiseSensor(sigma_q=0.005, seed=1)
    truth = k.ConstantWind(13.0)
    plant = _LaggedTurnKite(0.1)
    raw = k.simulate(controller, Q0, phases, wind=truth, plant=plant, dt=0.05, sensor=sensor)
    est = KalmanEstimator(KalmanEstimatorConfig(initial_wind_speed=10.0, process_q=(0.002, 0.002, 0.05)))
    res = k.simulate(controller, Q0, phases, wind=truth, plant=plant, dt=0.05, sensor=sensor, estimator=est)
    told = np.hypot(res.wind_estimated[:, 0], res.wind_estimated[:, 1])
    assert np.all(np.abs(told[res.t >= 10.0] - 13.0) < 0.03 * 13.0)
    assert _rms_late(res, 10.0) < 0.8 * _rms_late(raw, 10.0)
    assert est.resets == 0
