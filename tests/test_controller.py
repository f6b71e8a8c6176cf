"""MPFC controller: terminal constraints at the solution, named results, input validation, warm start."""

import math

import numpy as np
import pytest

import kitempfc as k
from kitempfc.system.model import speed
from kitempfc.system.plants import Plant


@pytest.fixture(scope="module")
def ctrl():
    return k.MPFController(k.lemniscate())


def test_step_result_shapes_and_bounds(ctrl):
    ctrl.reset()
    res = ctrl.step([0.6, 0.2, 0.3])
    assert res.success, res.status
    assert res.u.shape == (2,)
    assert res.plan.x_pred.shape == (11, 4)
    assert res.plan.u_pred.shape == (10, 2)
    assert res.iterations > 0
    assert res.solve_time > 0
    assert np.all(res.plan.u_pred[:, 0] >= -1e-9)
    assert np.all(np.abs(res.plan.u_pred[:, 1]) <= 20.0 + 1e-9)
    np.testing.assert_allclose(res.plan.x_pred[0, :3], [0.6, 0.2, 0.3], atol=1e-8)


def test_terminal_constraints_hold_at_solution(ctrl):
    """(6d) <= 0 and (6e) >= 0 at the returned solution, recomputed independently."""
    cfg = ctrl.config
    Q, Qf = np.diag(cfg.Q), np.diag(cfg.Q_f)
    path = ctrl.path
    for q in ([0.6, 0.2, 0.3], [0.45, -0.5, 2.5], [0.7, 0.6, -1.0]):
        ctrl.reset()
        res = ctrl.step(q)
        assert res.success, res.status
        xN, uN = res.plan.x_pred[-1], res.plan.u_pred[-1]
        e = k.path_error(xN[:3], path.reference(xN[3]))
        m = path.tangent(xN[3])
        s = speed(xN[:3], (10.0, 0.0), 5.0, 100.0, 0.0)
        qdot = k.dynamics(xN[:3], uN[1], s)
        c6d = 0.5 * e @ Q @ e + e @ Qf @ qdot
        c6e = e @ Qf @ m
        assert c6d <= 1e-6
        assert c6e >= -1e-6
        assert c6d == pytest.approx(res.plan.terminal_6d, abs=1e-8)
        assert c6e == pytest.approx(res.plan.terminal_6e, abs=1e-8)


def test_prediction_is_rk4_of_the_model(ctrl):
    ctrl.reset()
    res = ctrl.step([0.6, 0.2, 0.3])
    # integrate the first interval finely with the model: RK4 with one step is close
    x = res.plan.x_pred[0].copy()
    u = res.plan.u_pred[0]
    h = 0.1 / 200
    for _ in range(200):
        s = speed(x[:3], (10.0, 0.0), 5.0, 100.0)
        x = x + h * np.concatenate([k.dynamics(x[:3], u[1], s), [u[0]]])
    np.testing.assert_allclose(res.plan.x_pred[1], x, atol=1e-4)


def test_without_terminal_constraints_rows_absent():
    cfg = k.MPFCConfig(terminal_decrease=False, terminal_progress=False)
    c = k.MPFController(k.lemniscate(), config=cfg)
    assert c.ocp.n_g == 4 * 11
    assert c.ocp.terminal_rows == {}
    c6 = k.MPFController(k.lemniscate(), config=k.MPFCConfig(terminal_progress=False))
    assert set(c6.ocp.terminal_rows) == {"6d"}


def test_warm_start_reduces_iterations(ctrl):
    ctrl.reset()
    q = np.array([0.55, 0.3, -0.5])
    first = ctrl.step(q)
    plant = Plant()
    q2, _ = plant.step(q, first.u[1], wind=(10.0, 0.0), tether_length=100.0, reel_rate=0.0, dt=0.1)
    second = ctrl.step(q2)
    assert second.success
    assert second.iterations < first.iterations
    assert second.tau == pytest.approx(first.tau + 0.1 * first.u[0])


def test_heading_accepted_modulo_2pi(ctrl):
    ctrl.reset()
    a = ctrl.step([0.6, 0.2, 0.3])
    ctrl.reset()
    b = ctrl.step([0.6, 0.2, 0.3 + 4 * math.pi])
    np.testing.assert_allclose(a.u, b.u, atol=1e-6)


def test_sampled_speed_prediction_holds_speed():
    c = k.MPFController(k.lemniscate(), config=k.MPFCConfig(prediction="sampled-speed"))
    res = c.step([0.6, 0.2, 0.3], speed_estimate=0.3)
    for j in range(3):  # each interval is the model integrated with s = 0.3 held
        x = res.plan.x_pred[j].copy()
        u = res.plan.u_pred[j]
        h = 0.1 / 400
        for _ in range(400):
            x = x + h * np.concatenate([k.dynamics(x[:3], u[1], 0.3), [u[0]]])
        np.testing.assert_allclose(res.plan.x_pred[j + 1], x, atol=1e-3)  # one RK4 step per interval


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tether_length": -1.0}, r"tether_length must be > 0 \(in m\), got -1.0"),
        ({"tether_length": 0.0}, "tether_length must be > 0"),
        ({"wind": (1.0, math.nan)}, "wind must be finite"),
        ({"reel_rate": math.inf}, "reel_rate must be finite"),
    ],
)
def test_step_rejects_bad_inputs(ctrl, kwargs, match):
    with pytest.raises(k.ConfigurationError, match=match):
        ctrl.step([0.6, 0.2, 0.3], **kwargs)


@pytest.mark.parametrize(
    ("q", "match"),
    [
        ([math.nan, 0.2, 0.3], "theta = nan is not finite"),
        ([0.6, 0.2, math.nan], "gamma = nan is not finite"),
        ([1.7, 0.2, 0.3], "outside Q"),
        ([0.6, -2.0, 0.3], "outside Q"),
    ],
)
def test_step_rejects_bad_state(ctrl, q, match):
    with pytest.raises(k.StateError, match=match):
        ctrl.step(q)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizon": 0}, "horizon N must be an integer >= 1, got 0"),
        ({"horizon": 2.5}, "horizon N must be an integer"),
        ({"dt": 0.0}, r"sampling time dt must be > 0 \(in s\), got 0.0"),
        ({"dt": -0.1}, "sampling time dt must be > 0"),
        ({"Q": (1.0, 1.0)}, "Q must have 3 entries"),
        ({"R": (-1.0, 0.1)}, "R must be non-negative"),
        ({"prediction": "magic"}, r"prediction must be one of \('full', 'sampled-speed'\)"),
        ({"u_gamma_max": 0.0}, "u_gamma_max must be > 0"),
    ],
)
def test_config_rejects(kwargs, match):
    with pytest.raises(k.ConfigurationError, match=match):
        k.MPFCConfig(**kwargs)


def test_unknown_solver_and_option():
    with pytest.raises(k.ConfigurationError, match="solver must be an instance of one of"):
        k.MPFController(k.lemniscate(), solver="nope")  # type: ignore[arg-type]
    with pytest.raises(k.ConfigurationError, match="cannot create NLP solver"):
        k.MPFController(k.lemniscate(), solver=k.IpoptOptions(extra={"bogus": 1}))


def test_set_path_requires_same_family(ctrl):
    ctrl.set_path(k.lemniscate(h=math.pi / 4))
    with pytest.raises(k.ConfigurationError, match="family 'lemniscate'"):
        ctrl.set_path(k.circle())
    ctrl.set_path(k.lemniscate())


def test_failure_is_reported_and_input_safe():
    """A solver limited to one iteration fails; the failure is reported and the input is finite, in bounds."""
    c = k.MPFController(k.lemniscate(), solver=k.IpoptOptions(max_iter=1))
    res = c.step([0.7, 0.6, -1.0])
    assert not res.success
    assert res.status == "Maximum_Iterations_Exceeded"
    assert res.fallback == "nominal-rate"
    assert np.all(np.isfinite(res.u))
    assert res.u[0] >= 0 and abs(res.u[1]) <= 20


def test_fallback_policy_used_on_failure():
    class Policy:
        name = "test-policy"

        def __call__(self, q, tau, *, path, wind, tether_length, reel_rate):
            return (0.7, -1.5)

    c = k.MPFController(k.lemniscate(), solver=k.IpoptOptions(max_iter=1), fallback=Policy())
    res = c.step([0.7, 0.6, -1.0])
    assert res.fallback == "test-policy"
    np.testing.assert_allclose(res.u, [0.7, -1.5])


@pytest.mark.slow
def test_multi_start_never_worse_than_single_guesses():
    """The default cold start keeps the least-cost converged optimum of its three guesses."""
    rng = np.random.default_rng(0)
    states = [np.array([rng.uniform(0.3, 0.8), rng.uniform(-0.7, 0.7), rng.uniform(-3, 3)]) for _ in range(8)]
    path = k.lemniscate()
    multi = k.MPFController(path)
    singles = [k.MPFController(path, config=k.MPFCConfig(cold_start=(g,))) for g in multi.config.cold_start]
    for q in states:
        multi.reset()
        best = multi.step(q)
        assert best.success
        for c in singles:
            c.reset()
            r = c.step(q)
            if r.success:
                assert best.plan.cost <= r.plan.cost + 1e-6
    with pytest.raises(k.ConfigurationError, match="cold_start must be a non-empty tuple"):
        k.MPFCConfig(cold_start=("guess",))


def test_built_once_parameters_change_the_solution():
    """Tether length, wind and path parameters are NLP parameters: same solver, different solutions."""
    c = k.MPFController(k.lemniscate())
    backend = c.backend
    q = [0.6, 0.2, 0.3]
    sols = []
    for kwargs, path in (
        ({}, k.lemniscate()),
        ({"tether_length": 150.0}, k.lemniscate()),
        ({"wind": (8.0, 2.0)}, k.lemniscate()),
        ({}, k.lemniscate(h=math.pi / 4)),
    ):
        c.set_path(path)
        c.reset()
        r = c.step(q, **kwargs)
        assert r.success
        sols.append(r.plan.x_pred)
    assert c.backend is backend
    for other in sols[1:]:
        assert np.max(np.abs(other - sols[0])) > 1e-3
