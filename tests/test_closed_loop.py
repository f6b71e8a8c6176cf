"""Closed-loop behaviour: convergence, pumping-cycle recovery, loop paths, scenarios, metrics."""

import math

import numpy as np
import pytest

import kitempfc as k
from kitempfc.analysis.metrics import compute_metrics, geometric_distance, position_error, time_to_converge
from kitempfc.sim.scenarios import INITIAL_STATE, SCENARIOS, get_scenario, run_scenario


@pytest.fixture(scope="module")
def nominal():
    return run_scenario("nominal", duration=20.0)


def test_nominal_converges_within_10s_and_stays(nominal):
    pos = position_error(nominal)
    assert pos[0] > 0.1  # starts off the path
    t_conv = time_to_converge(nominal.t, pos, 0.01)
    assert t_conv <= 10.0
    after = nominal.t >= t_conv
    assert np.max(pos[after]) < 0.01
    # the kite is on the path geometrically too, not only near the virtual point
    d = geometric_distance(nominal.q, nominal.phases[0].path)
    assert np.max(d[nominal.t >= 10.0]) < 0.01
    assert d[0] == pytest.approx(0.2477, abs=1e-3)
    assert nominal.success.all()


def test_nominal_virtual_point_progresses(nominal):
    # the virtual point moves forward at about the kite's pace: several laps would need tau to grow
    assert np.all(np.diff(nominal.tau) >= -1e-12)
    rate = (nominal.tau[-1] - nominal.tau[50]) / (nominal.t[-1] - nominal.t[50])
    assert 0.4 < rate < 0.9
    assert np.all(nominal.u[:, 0] >= 0)
    assert np.all(np.abs(nominal.u[:, 1]) <= 20.0)


def test_metrics_consistent(nominal):
    """compute_metrics against the same quantities recomputed from the time series."""
    m = compute_metrics(nominal)
    assert m.steps == 200 and m.duration == pytest.approx(20.0)
    assert m.failures == int(np.sum(~nominal.success)) == 0
    assert m.solve_p99 == pytest.approx(float(np.percentile(nominal.solve_time, 99)))
    assert m.solve_max == float(np.max(nominal.solve_time))
    # the position error from q and tau, not from the recorded e
    path = nominal.phases[0].path
    err = [k.path_error(q, path.reference(tau)) for q, tau in zip(nominal.q, nominal.tau, strict=True)]
    pos = np.array([np.hypot(e[0], e[1]) for e in err])
    np.testing.assert_allclose(pos, position_error(nominal), atol=1e-9)
    # convergence: the first sample from which every later sample is below 0.01 rad
    kc = round(m.converge_time / nominal.dt)
    assert pos[kc - 1] >= 0.01 and np.all(pos[kc:] < 0.01)
    assert 0.0 < m.converge_time <= 10.0
    tail = pos[kc:]
    assert m.rms_after_convergence == pytest.approx(float(np.sqrt(np.mean(tail**2))), rel=1e-9)
    assert m.max_after_convergence == pytest.approx(float(np.max(tail)), rel=1e-9)
    assert m.rms_after_convergence < 0.005
    assert m.position_error_final == pytest.approx(pos[-1], abs=1e-9)
    assert m.recovery_times == ()
    # progress: the virtual point covers about the kite's travel over the second half of the run
    half = nominal.t >= 10.0
    ref = path.sample(np.linspace(nominal.tau[half][0], nominal.tau[-1], 20001)).q
    covered = np.sum(np.hypot(np.diff(ref[:, 0]), np.diff(ref[:, 1]) * np.cos(0.5 * (ref[1:, 0] + ref[:-1, 0]))))
    assert m.path_progress == pytest.approx(float(covered), rel=1e-4)
    assert m.kite_travel == pytest.approx(float(np.sum(np.abs(nominal.s[half][:-1])) * nominal.dt), rel=1e-9)
    assert m.progress_ratio == pytest.approx(1.0, abs=0.01)
    assert not m.stalled and not m.aliasing


@pytest.mark.slow
def test_pumping_cycle_recovers_after_each_switch():
    """The full pumping-cycle scenario (2 cycles, 3 path switches) recovers after every switch."""
    res = run_scenario("pumping-cycle")
    m = compute_metrics(res)
    assert len(m.recovery_times) == 3
    for r in m.recovery_times:
        assert r < 5.0
    # tether: +0.5 m/s for 40 s, -1 m/s for 20 s, back to 100 m
    assert res.L[400] == pytest.approx(120.0)
    assert res.L[600] == pytest.approx(100.0)
    assert res.L.min() == pytest.approx(100.0)
    pos = position_error(res)
    for k0 in (400, 600, 1000):  # right after a switch the error jumps by about |pi/4 - pi/6|
        assert pos[k0] > 0.2
        assert pos[k0 - 1] < 0.01
    assert m.rms_after_convergence < 0.005
    assert np.all(np.abs(res.u[:, 1]) <= 20.0)


@pytest.mark.parametrize(("r_tau", "tol"), [(0.1, 0.015), (0.0, 0.003)])
def test_loop_path_heading_through_pi(r_tau, tol):
    """A circle whose heading passes +-pi is followed; heading errors are angle differences.

    With the paper's R_tau = 0.1 the kite settles on a circle about 0.01 rad off the
    reference (penalising u_tau trades progress for path error, docs/ocp.md); with
    R_tau = 0 the offset vanishes.
    """
    path = k.circle(theta0=0.5, radius=0.15)
    ctrl = k.MPFController(path, config=k.MPFCConfig(R=(r_tau, 0.01)))
    res = k.simulate(ctrl, (0.55, 0.05, 2.0), [k.Phase("loop", path, 20.0)])
    pos = position_error(res)
    assert time_to_converge(res.t, pos, tol) < 10.0
    late = res.t > 10.0
    assert np.max(np.abs(res.e[late, 2])) < 0.05
    assert np.max(geometric_distance(res.q[late], path)) < tol
    # the kite really flew loops: its unwrapped heading turned by more than 2 pi
    assert abs(res.q[-1, 2] - res.q[0, 2]) > 2 * math.pi


def test_scenarios_registry():
    assert list(SCENARIOS) == ["nominal", "sampled-speed", "pumping-cycle", "no-terminal"]
    assert not SCENARIOS["no-terminal"].config.terminal_decrease
    assert SCENARIOS["no-terminal"].config.terminal_penalty
    assert SCENARIOS["sampled-speed"].config.prediction == "sampled-speed"
    assert {s.q0 for s in SCENARIOS.values()} == {INITIAL_STATE}
    with pytest.raises(k.ConfigurationError, match="valid scenarios: nominal, sampled-speed"):
        get_scenario("nope")


def test_scenario_reproducible():
    a = run_scenario("sampled-speed", duration=3.0)
    b = run_scenario("sampled-speed", duration=3.0)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.u, b.u)


def test_simulation_csv(tmp_path, nominal):
    f = tmp_path / "run.csv"
    nominal.write_csv(f)
    data = np.genfromtxt(f, delimiter=",", names=True)
    assert data.shape == (200,)
    np.testing.assert_allclose(data["theta"], nominal.q[:, 0])
    np.testing.assert_allclose(data["u_gamma"], nominal.u[:, 1])
