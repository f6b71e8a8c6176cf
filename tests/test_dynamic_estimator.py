"""The extended Kalman filter of the dynamic steering model (kitempfc.sim.dynamic_estimator).

Consistency is tested where the filter's model is exact in distribution: the truth is drawn from
the filter's own process model (its RK4 map plus the configured process noise) and measured with the
configured noise. Convergence of the wind and the speed is tested on the point-mass plant, which the
filter was not derived from.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from scipy.stats import chi2

import kitempfc as k
from kitempfc.errors import ConfigurationError
from kitempfc.ocp.dynamic_steering import DynamicSteeringModel
from kitempfc.sim.dynamic_estimator import DynamicEstimatorConfig, DynamicKalmanEstimator
from kitempfc.sim.interfaces import Measurement
from kitempfc.system.model import wrap_angle

DT = 0.2


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"model": "V3"}, "DynamicSteeringModel"),
        ({"dt": 0.0}, "estimator dt"),
        ({"dead_time": 0.3}, "whole multiple"),
        ({"sigma_q": (0.01, -0.01, 0.01)}, "sigma_q"),
        ({"process_densities": (1.0, 1.0, 1.0)}, "process_densities"),
        ({"substeps": 0}, "substeps"),
        ({"q_margin": 0.7}, "q_margin"),
    ],
)
def test_configuration_refuses_bad_values(changes: dict, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        DynamicEstimatorConfig(**changes)
    with pytest.raises(ConfigurationError, match="no field"):
        DynamicEstimatorConfig().replace(speed=1.0)


def _truth_run(est: DynamicKalmanEstimator, seed: int, samples: int, wind: float) -> dict[str, np.ndarray] | None:
    """The truth drawn from the filter's own model and noise; the filter beside it. Dead time as configured.

    ``None`` if the truth leaves the flight envelope (the model's speed below 3 m/s or the elevation
    outside 0.1-1.4 rad): the random walk of the truth is not a kite there, and the filter projects.
    """
    cfg = est.config
    rng = np.random.default_rng(seed)
    sig0 = np.array(cfg.initial_sigmas)
    dens = np.array([*cfg.process_densities, cfg.process_wind])
    x = np.array([0.6, 0.0, 1.2, 20.0, 0.0, wind]) + sig0 * rng.standard_normal(6)
    x[5] = cfg.initial_wind_speed + cfg.initial_sigmas[5] * rng.standard_normal()
    est.reset()
    pending = deque([0.0] * cfg.delay_samples)
    rows: dict[str, list] = {n: [] for n in ("x", "xe", "P", "nis")}
    command = None
    for i in range(samples):
        t = i * DT
        y, _ = est._outputs(x, np.array([0.0, 0.0, cfg.tether_length, 0.0, DT]))
        y = np.asarray(y, dtype=float).reshape(-1)
        noise = np.array([*cfg.sigma_q, cfg.sigma_kite_speed]) * rng.standard_normal(4)
        q = y[:3] + noise[:3]
        m = Measurement(t, q, cfg.tether_length, 0.0, np.array([7.0, 0.0]), math.nan, y[3] + noise[3])
        est.estimate(m, command=command)
        rows["x"].append(x.copy())
        rows["xe"].append(est.state)
        rows["P"].append(est.covariance)
        rows["nis"].append(est.last_update.nis)
        # the truth weaves about horizontal flight at 0.6 rad (a heading-hold law on the truth's own state)
        chi_ref = math.pi / 2 + 0.8 * math.sin(0.3 * t) - min(max(4.0 * (0.6 - float(x[0])), -1.2), 1.2)
        dset = min(max(0.3 * wrap_angle(chi_ref - float(x[2])), -0.3), 0.3)
        command = np.array([1.0, dset])
        pending.append(dset)
        acting = pending.popleft()
        nxt, _ = est._transition(x, np.array([acting, 0.0, cfg.tether_length, 0.0, DT]))
        x = np.asarray(nxt, dtype=float).reshape(-1) + dens * math.sqrt(DT) * rng.standard_normal(6)
        if not (x[3] > 3.0 and 0.1 < x[0] < 1.4):
            return None
    return {n: np.array(v) for n, v in rows.items()}


def test_consistency_nees_and_nis() -> None:
    """Monte Carlo NEES with the truth from the filter's own model: the run-averaged NEES at each time
    inside its 95 % chi-square interval at >= 85 % of the times and its mean within 15 % of n = 6;
    the mean NIS inside the 99 % interval of chi-square(4 m)/m."""
    cfg = DynamicEstimatorConfig(dead_time=1.0, initial_wind_speed=9.0, tether_length=300.0)
    est = DynamicKalmanEstimator(cfg)
    samples, n = 150, 6
    flights = [f for f in (_truth_run(est, seed=40 + r, samples=samples, wind=9.0) for r in range(12)) if f]
    runs = len(flights)
    assert runs >= 8  # the seeds whose truth stays a kite
    nees = np.zeros((runs, samples - 5))
    nis: list[float] = []
    for r, f in enumerate(flights):
        for i in range(5, samples):
            err = f["x"][i] - f["xe"][i]
            err[2] = wrap_angle(float(err[2]))
            nees[r, i - 5] = err @ np.linalg.solve(f["P"][i], err)
        nis.extend(f["nis"][5:])
    mean_t = nees.mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], runs * n) / runs
    inside = float(np.mean((mean_t >= lo) & (mean_t <= hi)))
    assert inside >= 0.85, f"run-averaged NEES inside its 95 % interval at {inside:.0%} of the times"
    assert abs(float(nees.mean()) - n) < 0.15 * n
    m = len(nis)
    lo4, hi4 = chi2.ppf([0.005, 0.995], 4 * m) / m
    assert lo4 <= float(np.mean(nis)) <= hi4


@pytest.mark.slow
def test_estimates_speed_wind_and_steering_of_the_point_mass() -> None:
    """Beside the point-mass V3 (not the filter's model) flown by the dynamic steering MPFC from the true
    state in a constant 9 m/s, the filter's guess 30 % high: over t >= 10 s the estimated wind is within
    1 m/s and the kite speed within 1 m/s of the truth (medians), the actual steering within 0.03."""
    model = DynamicSteeringModel()
    act = k.SteeringActuatorParameters(dead_time=1.0, limit=0.35, rate_limit=0.26, time_constant=0.0)
    plant = k.PointMassKitePlant(k.PointMassParameters(actuator=act))
    cfg = DynamicEstimatorConfig(model=model, dead_time=1.0, initial_wind_speed=11.7, tether_length=300.0)
    est = DynamicKalmanEstimator(cfg)
    path = k.lemniscate(h=0.6, a=-0.1, check_admissibility=False)
    kite = k.KiteParameters(glide_ratio=4.19, tether_length=300.0)
    mpfc_cfg = k.MPFCConfig(
        horizon=10, dt=0.2, dead_time=1.0, model=model, terminal_decrease=False, terminal_progress=False
    )
    ctrl = k.MPFController(path, kite, mpfc_cfg)
    ctrl.reset(math.pi / 2)
    rng = np.random.default_rng(7)
    state = plant.reset(path.reference(math.pi / 2), 300.0)
    wind = np.array([9.0, 0.0])
    command = None
    w_err, v_err, d_err = [], [], []
    for i in range(int(30 / 0.1)):
        t = i * 0.1
        if i % 2 == 0:
            qm = state.q + 0.005 * rng.standard_normal(3)
            vm = state.kite_speed + 0.5 * rng.standard_normal() if math.isfinite(state.kite_speed) else math.nan
            e = est.estimate(Measurement(t, qm, state.L, 1.0, wind, math.nan, vm), command=command)
            if t >= 10.0:
                w_err.append(abs(math.hypot(*e.wind) - 9.0))
                v_err.append(abs(e.kite_speed - state.kite_speed))
                d_err.append(abs(e.steering - state.steering))
            true_speed = state.kite_speed if math.isfinite(state.kite_speed) else None
            res = ctrl.step(state.q, wind=wind, tether_length=state.L, reel_rate=1.0, kite_speed=true_speed)
            command = res.u
        state = plant.advance(float(command[1]), wind=wind, reel_rate=1.0, dt=0.1)
    assert float(np.median(w_err)) < 1.0
    assert float(np.median(v_err)) < 1.0
    assert float(np.median(d_err)) < 0.03
