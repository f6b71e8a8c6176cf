"""Dead-time compensation of the steering input (``MPFCConfig.dead_time``): predictor, closed loop, validation."""

import math

import numpy as np
import pytest

import kitempfc as k
from kitempfc.sim.components import DelayActuator
from kitempfc.sim.interfaces import PlantState
from kitempfc.system.model import wrap_angle

SCENARIO = k.get_scenario("nominal")


def _controller(config: k.MPFCConfig, solver: k.SQPOptions = SCENARIO.solver) -> k.MPFController:
    return k.MPFController(SCENARIO.phases[0].path, SCENARIO.kite, config, solver=solver)


class ExactModelPlant:
    """The prediction model as the plant: one ``f_discrete`` interval per simulator step (``u_tau = 0``)."""

    def __init__(self, controller: k.MPFController) -> None:
        self.ctrl = controller
        self._q = np.zeros(3)
        self._L = 0.0

    def reset(self, q0, L0) -> PlantState:
        self._q, self._L = np.array(q0, dtype=float), float(L0)
        return PlantState(self._q.copy(), self._L)

    def advance(self, u_gamma, *, wind, reel_rate, dt) -> PlantState:
        ctrl = self.ctrl
        assert dt == ctrl.config.dt
        x = np.array([*self._q, 0.0])
        p = ctrl.ocp.parameters(
            x, np.asarray(wind, float), ctrl.kite.glide_ratio, self._L, reel_rate, 0.0, ctrl.path.parameter_vector
        )
        self._q = np.asarray(ctrl.ocp.f_discrete(x, [0.0, u_gamma], p)).reshape(-1)[:3]
        return PlantState(self._q.copy(), self._L)


def _run(config: k.MPFCConfig, samples: int, duration: float = 30.0, solver: k.SQPOptions = SCENARIO.solver, **kw):
    ctrl = _controller(config, solver)
    steps: list[k.StepResult] = []
    res = k.simulate(
        ctrl,
        SCENARIO.q0,
        SCENARIO.phases,
        wind=SCENARIO.wind,
        duration=duration,
        actuator=DelayActuator(samples),
        on_step=lambda rec: steps.append(rec.result),
        **kw,
    )
    return res, steps


@pytest.mark.parametrize("d", [1, 3, 10])
def test_predicted_state_is_the_true_state_when_the_command_takes_effect(d):
    config = SCENARIO.config.replace(dead_time=d * SCENARIO.config.dt)
    ctrl = _controller(config)
    steps: list[k.StepResult] = []
    res = k.simulate(
        ctrl,
        SCENARIO.q0,
        SCENARIO.phases,
        wind=SCENARIO.wind,
        duration=6.0,
        plant=ExactModelPlant(ctrl),
        actuator=DelayActuator(d),
        on_step=lambda rec: steps.append(rec.result),
    )
    n = len(steps)
    assert n == 60
    worst_q = worst_tau = 0.0
    for i in range(n - d):
        x = steps[i].plan.x_pred[0]
        dq = x[:3] - res.q[i + d]
        dq[2] = wrap_angle(float(dq[2]))
        worst_q = max(worst_q, float(np.max(np.abs(dq))))
        worst_tau = max(worst_tau, abs(float(x[3]) - steps[i + d].tau))
    assert worst_q < 1e-9
    assert worst_tau < 1e-9
    # the command reaches the kite d samples later, and the virtual point moves with its u_tau then
    np.testing.assert_array_equal(res.u_gamma_applied[d:], res.u[:-d, 1])
    for i in range(d, n):
        assert steps[i].tau_rate == steps[i - d].u[0]


def test_zero_delay_is_the_controller_without_compensation():
    res, steps = _run(SCENARIO.config, 1, duration=5.0)
    res0, steps0 = _run(SCENARIO.config.replace(dead_time=0.0), 1, duration=5.0)
    np.testing.assert_array_equal(res.q, res0.q)
    for a, b in zip(steps, steps0, strict=True):
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.plan.x_pred, b.plan.x_pred)
        assert a.tau == b.tau and a.tau_rate is None and b.tau_rate is None
    for i in range(len(steps) - 1):  # the plan starts at the measurement, tau moves with the command
        x = steps[i].plan.x_pred[0]
        np.testing.assert_allclose(x[:2], res.q[i, :2], atol=1e-9)
        assert abs(wrap_angle(float(x[2] - res.q[i, 2]))) < 1e-9 and abs(float(x[3]) - steps[i].tau) < 1e-9
        assert steps[i + 1].tau == steps[i].tau + SCENARIO.config.dt * float(steps[i].u[0])


def _late_rms(res: k.SimulationResult, t0: float = 10.0) -> float:
    late = res.t >= t0
    return math.sqrt(float(np.mean(np.sum(res.e[late, :2] ** 2, axis=1))))


@pytest.mark.slow
def test_one_sample_delay_closed_loop():
    cfg = SCENARIO.config
    base = k.compute_metrics(_run(cfg, 0)[0])
    res_off, _ = _run(cfg, 1)
    res_on, _ = _run(cfg.replace(dead_time=cfg.dt), 1)
    off, on = k.compute_metrics(res_off), k.compute_metrics(res_on)
    assert base.rms_after_convergence == pytest.approx(5.43e-4, rel=0.02)
    # without compensation the virtual point stalls and the run does not converge
    assert off.stalled and math.isnan(off.converge_time) and _late_rms(res_off) > 1e-2
    assert on.failures == 0 and not on.flagged
    assert on.converge_time == pytest.approx(0.9, abs=0.05)
    assert on.rms_after_convergence <= 2 * base.rms_after_convergence
    assert on.rms_after_convergence == pytest.approx(6.55e-4, rel=0.05)
    assert np.all(np.abs(res_on.u[:, 1]) <= cfg.u_gamma_max) and np.all(res_on.u[:, 0] >= 0)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("horizon", "dt", "converge", "rms"),
    [(10, 0.1, 1.8, 8.08e-4), (20, 0.1, 2.3, 4.70e-4), (10, 0.2, 2.4, 4.53e-4)],
)
def test_one_second_dead_time_closed_loop(horizon, dt, converge, rms):
    cfg = SCENARIO.config.replace(horizon=horizon, dt=dt, dead_time=1.0)
    # N = 20 without the compiled C loop (its Python loop takes the same iterates): half the build
    solver = SCENARIO.solver.replace(c_loop=False) if horizon == 20 else SCENARIO.solver
    res, _ = _run(cfg, cfg.delay_samples, solver=solver)
    m = k.compute_metrics(res)
    assert cfg.delay_samples == round(1.0 / dt)
    assert m.failures == 0 and not m.flagged
    assert m.converge_time == pytest.approx(converge, abs=0.05)
    assert m.rms_after_convergence <= 5e-3
    assert m.rms_after_convergence == pytest.approx(rms, rel=0.05)
    assert np.all(np.abs(res.u[:, 1]) <= cfg.u_gamma_max) and np.all(res.u[:, 0] >= 0)


def test_reset_forgets_the_pending_inputs():
    ctrl = _controller(SCENARIO.config.replace(dead_time=0.3))
    q = [0.5, 0.1, 0.3]
    first = [ctrl.step(q).u for _ in range(4)]
    ctrl.reset()
    again = [ctrl.step(q).u for _ in range(4)]
    np.testing.assert_array_equal(np.array(first), np.array(again))


def test_finer_simulator_step_interpolates_tau_with_the_delayed_rate():
    cfg = SCENARIO.config.replace(dead_time=0.2)
    res, steps = _run(cfg, 4, duration=3.0, dt=0.05)
    sampled = np.flatnonzero(res.sampled)
    for j, i in enumerate(sampled[:-1]):
        mid = res.tau[i + 1]
        assert mid == pytest.approx(steps[j].tau + 0.05 * steps[j].tau_rate, abs=1e-12)
        assert steps[j + 1].tau == pytest.approx(steps[j].tau + 0.1 * steps[j].tau_rate, abs=1e-12)


@pytest.mark.parametrize(
    ("value", "words"),
    [
        (-0.1, ["dead_time", ">= 0", "-0.1"]),
        (0.15, ["whole multiple", "0.15", "dt = 0.1", "integer d >= 0"]),
        (1.1, ["at most", "1.1", "N = 10"]),
        ("soon", ["dead_time", "soon"]),
        (math.inf, ["dead_time", "inf"]),
    ],
)
def test_input_delay_validation(value, words):
    with pytest.raises(k.ConfigurationError) as info:
        k.MPFCConfig(dead_time=value)
    for w in words:
        assert w in str(info.value)


def test_input_delay_accepts_whole_multiples():
    cfg = k.MPFCConfig(dead_time=0.3)
    assert cfg.delay_samples == 3 and cfg.dead_time == 0.3
    assert k.MPFCConfig(dead_time="1.0").delay_samples == 10
    assert k.MPFCConfig(horizon=20, dead_time=2.0).delay_samples == 20
    assert hash(cfg) == hash(k.MPFCConfig(dead_time=0.3))
    with pytest.raises(k.ConfigurationError, match="whole multiple"):
        cfg.replace(dt=0.2)
