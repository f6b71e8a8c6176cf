"""The time-parametrised tracking NMPC: schedule, reference rate, bad options, closed loops."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

import kitempfc as k
from kitempfc.analysis.metrics import geometric_distance
from kitempfc.control.tracking import TrackingController, TrackingOptions, reference_rate
from kitempfc.errors import ConfigurationError
from kitempfc.sim.components import PassThroughEstimator
from kitempfc.system.model import speed
from kitempfc.system.wind import ConstantWind
from test_seams import LaggedTurnKite

PATH = k.lemniscate()
Q0 = [0.8, 0.0, 1.5]
IPOPT = k.IpoptOptions(compile="never")  # builds in a fraction of a second: for the short tests


def _arc(t: float, path: k.Path = PATH) -> float:
    q, m = path.reference(t), path.tangent(t)
    return math.hypot(m[0], m[1] * math.cos(q[0]))


# ------------------------------------------------------------ reference rate
def test_reference_rate_keeps_the_lap_time_of_the_speed_law() -> None:
    rr = reference_rate(PATH)
    P = 2 * math.pi
    length = quad(_arc, 0.0, P, limit=200)[0]

    def dt_dtau(t: float) -> float:
        return _arc(t) / float(speed(tuple(PATH.reference(t)), (10.0, 0.0), 5.0, 100.0, 0.0))

    lap = quad(dt_dtau, 0.0, P, limit=200)[0]
    assert rr.path_length == pytest.approx(length, rel=1e-6)
    assert rr.lap_time == pytest.approx(lap, rel=1e-6)
    assert rr.omega_ref == pytest.approx(P / lap, rel=1e-6)
    assert rr.mean_speed == pytest.approx(length / lap, rel=1e-6)
    # a stronger wind flies the path faster: the rate scales with the speed law (linear in v_w at z = 0)
    assert reference_rate(PATH, wind=(13.0, 0.0)).omega_ref == pytest.approx(1.3 * rr.omega_ref, rel=1e-9)
    given = reference_rate(PATH, reference_speed=0.3)
    assert given.omega_ref == pytest.approx(P * 0.3 / length, rel=1e-6) and given.mean_speed == 0.3


def test_reference_rate_refuses_a_path_the_kite_cannot_fly() -> None:
    with pytest.raises(ConfigurationError, match="speed law is not positive"):
        reference_rate(PATH, wind=(0.0, 0.0))
    with pytest.raises(ConfigurationError, match="reference_speed must be > 0"):
        reference_rate(PATH, reference_speed=-1.0)


# ------------------------------------------------------------------ schedule
def test_reference_point_advances_exactly_at_omega_ref() -> None:
    ctrl = TrackingController(PATH, solver=IPOPT)
    omega = reference_rate(PATH).omega_ref
    assert ctrl.omega_ref == omega
    assert not ctrl.config.terminal_decrease and not ctrl.config.terminal_progress
    run = k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 3.0)])
    tau0 = PATH.closest_tau(Q0, weights=ctrl.config.Q_f)
    steps = np.arange(run.t.size)
    assert run.tau == pytest.approx(tau0 + omega * 0.1 * steps, abs=1e-12)
    assert np.all(run.u[:, 0] == omega)
    assert run.success.all() and np.all(np.abs(run.u[:, 1]) <= 20.0)
    # the plan's virtual-point input is pinned by its bounds
    res = ctrl.step(run.q[-1])
    assert res.plan.u_pred[:, 0] == pytest.approx(np.full(10, omega), abs=1e-9)
    assert np.diff(res.plan.x_pred[:, 3]) == pytest.approx(np.full(10, 0.1 * omega), abs=1e-9)


def test_given_rate_reset_and_path_switch() -> None:
    ctrl = TrackingController(PATH, solver=IPOPT, omega_ref=0.5)
    ctrl.reset(tau=1.0)
    assert ctrl.step(Q0).tau == 1.0
    assert ctrl.step(Q0).tau == pytest.approx(1.05, abs=1e-15)
    # a derived rate changes with the path; the schedule continues from the current phase
    derived = TrackingController(PATH, solver=IPOPT)
    derived.reset(tau=0.0)
    for _ in range(3):
        derived.step(Q0)
    high = k.lemniscate(h=math.pi / 4)
    tau_now = derived.tau
    derived.set_path(high)
    assert derived.omega_ref == pytest.approx(reference_rate(high).omega_ref, rel=1e-12)
    assert derived.omega_ref < reference_rate(PATH).omega_ref  # higher elevation: slower kite
    assert derived.step([0.9, 0.0, 1.5]).tau == pytest.approx(tau_now, abs=1e-12)
    with pytest.raises(ConfigurationError, match="family"):
        derived.set_path(k.circle())


def test_failed_solves_fall_back_to_finite_commands() -> None:
    ctrl = TrackingController(PATH, solver=k.IpoptOptions(compile="never", max_iter=1))
    results = [ctrl.step([0.8, 0.0 + 0.01 * i, 1.5]) for i in range(3)]
    assert not any(r.success for r in results)
    assert all(r.fallback in ("shifted-plan", "straight") for r in results)
    assert results[0].fallback == "straight" and results[0].u[1] == 0.0
    for r in results:
        assert np.all(np.isfinite(r.u)) and r.u[0] == ctrl.omega_ref and abs(r.u[1]) <= 20.0


# ----------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"omega_ref": 0.0}, "omega_ref must be > 0"),
        ({"omega_ref": -0.5}, "omega_ref must be > 0"),
        ({"omega_ref": math.nan}, "omega_ref must be finite"),
        ({"omega_ref": "fast"}, "omega_ref must be a real number"),
        ({"reference_speed": 0.0}, "reference_speed must be > 0"),
        ({"omega_ref": 0.6, "reference_speed": 0.3}, "at most one"),
        ({"horizon": 5}, "no field"),
    ],
)
def test_bad_options_are_refused(fields: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        TrackingController(PATH, solver=IPOPT, **fields)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ConfigurationError, match="dead_time must be 0"):
        TrackingController(PATH, config=k.MPFCConfig(dead_time=0.1), solver=IPOPT)
    with pytest.raises(ConfigurationError, match="SQPOptions or IpoptOptions"):
        TrackingController(PATH, solver=k.RTIOptions())
    with pytest.raises(ConfigurationError, match="exceeds the configured u_tau_max"):
        TrackingController(PATH, config=k.MPFCConfig(u_tau_max=0.1), solver=IPOPT)
    with pytest.raises(ConfigurationError, match="config must be"):
        TrackingController(PATH, config={"horizon": 5})  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="path must be"):
        TrackingController("lemniscate")  # type: ignore[arg-type]
    ctrl = TrackingController(PATH, solver=IPOPT)
    with pytest.raises(k.StateError):
        ctrl.step([0.5, 1.7, 0.0])
    with pytest.raises(ConfigurationError, match="tether_length"):
        ctrl.step(Q0, tether_length=-1.0)
    assert TrackingOptions(omega_ref=0.6) == TrackingOptions(omega_ref="0.6")  # type: ignore[arg-type]
    assert hash(TrackingOptions()) == hash(TrackingOptions())


# ---------------------------------------------------------------- closed loop
def _fly(ctrl: TrackingController, **kw: object) -> tuple[np.ndarray, np.ndarray, k.SimulationResult]:
    ctrl.reset()
    run = k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 30.0)], **kw)  # type: ignore[arg-type]
    return np.hypot(run.e[:, 0], run.e[:, 1]), geometric_distance(run.q, PATH), run


def _rms(x: np.ndarray, mask: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x[mask] ** 2)))


@pytest.fixture(scope="module")
def sqp_tracking() -> TrackingController:
    return TrackingController(PATH)  # the default back end (compiled SQP)


@pytest.mark.slow
def test_nominal_flight_settles_on_a_bounded_orbit(sqp_tracking: TrackingController) -> None:
    pos, dist, run = _fly(sqp_tracking)
    late, lap2, last = run.t >= 10.0, (run.t >= 10.0) & (run.t < 20.0), run.t >= 20.0
    assert run.success.all()
    # the constant-rate schedule is not the speed law's: kite and point drift apart within a lap
    assert _rms(pos, late) < 0.055 and pos[late].max() < 0.095  # measured 0.045, 0.079 rad
    assert _rms(dist, late) < 0.025 and dist[late].max() < 0.05  # measured 0.019, 0.041 rad
    assert _rms(pos, last) < 1.2 * _rms(pos, lap2)  # no drift from lap to lap
    assert pos[0] > 0.2 and pos[run.t >= 2.0].max() < 0.1  # from 0.25 rad off to the orbit within 2 s
    res = sqp_tracking.step(run.q[-1])  # the compiled SQP honours the pinned rate too
    assert res.success and res.plan.u_pred[:, 0] == pytest.approx(np.full(10, sqp_tracking.omega_ref), abs=1e-9)


@pytest.mark.slow
def test_flies_a_lagged_turn_plant_and_a_wind_mismatch(sqp_tracking: TrackingController) -> None:
    pos, dist, run = _fly(sqp_tracking, plant=LaggedTurnKite(lag=0.05))
    late = run.t >= 10.0
    assert run.success.all()
    assert _rms(pos, late) < 0.065 and _rms(dist, late) < 0.027  # measured 0.052, 0.021 rad
    pos, dist, run = _fly(
        sqp_tracking, wind=ConstantWind(13.0), estimator=PassThroughEstimator(wind=ConstantWind(10.0))
    )
    assert run.success.all()
    assert _rms(pos, late) < 0.085 and _rms(dist, late) < 0.042  # measured 0.067, 0.034 rad
