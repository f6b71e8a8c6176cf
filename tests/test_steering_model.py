"""The steering prediction model (``MPFCConfig.steering``): validation, the model, the controller, closed loops.

The closed loops fly a steering plant written here, not derived from the controller's model: a
set-steering dead time through a buffer, saturation, a first-order lag with another time
constant, the turn-rate law with other coefficients, integrated with four RK4 steps a sample.
"""

import math
from collections import deque

import numpy as np
import pytest

import kitempfc as k
from kitempfc.errors import ConfigurationError
from kitempfc.ocp import SteeringModel
from kitempfc.ocp.steering import GRAVITY, AirspeedModel, steering_for_turn_rate, steering_turn_rate
from kitempfc.sim.interfaces import PlantState
from kitempfc.system.plants import InputKind

PATH = k.lemniscate(h=math.pi / 6, a=0.2)
Q0 = [0.8, 0.0, 1.5]
FAST = k.IpoptOptions(compile="never")  # unit tests: no compilation


class SmallSteeringPlant:
    """Kinematic kite steered through a dead time, saturation, a lag and the turn-rate law."""

    input_kind = InputKind.STEERING

    def __init__(self, kite, *, delay_steps, delta_max=0.35, time_constant=0.25, c1=0.17, c0=0.004, c2=0.25):
        self.kite, self.d, self.dmax, self.T = kite, delay_steps, delta_max, time_constant
        self.c1, self.c0, self.c2 = c1, c0, c2

    def reset(self, q0, L0):
        self.q, self.L, self.delta = np.array(q0, dtype=float), float(L0), 0.0
        self.buf = deque([0.0] * self.d)
        return PlantState(self.q.copy(), self.L, steering=self.delta)

    def _rhs(self, x, dc, wind, z):
        th, ph, ga, de = x
        s = k.speed((th, ph, ga), (float(wind[0]), float(wind[1])), self.kite.glide_ratio, self.L, z)
        vk = self.L * s
        gdot = self.c1 * vk * de + self.c0 * vk + self.c2 * 9.81 * math.cos(th) * math.sin(ga) / max(vk, 3.0)
        return np.array([s * math.cos(ga), s * math.sin(ga) / math.cos(th), gdot, (dc - de) / self.T])

    def advance(self, u, *, wind, reel_rate, dt):
        self.buf.append(float(u))
        dc = min(max(self.buf.popleft(), -self.dmax), self.dmax)
        x, h = np.array([*self.q, self.delta]), dt / 4
        for _ in range(4):
            k1 = self._rhs(x, dc, wind, reel_rate)
            k2 = self._rhs(x + h / 2 * k1, dc, wind, reel_rate)
            k3 = self._rhs(x + h / 2 * k2, dc, wind, reel_rate)
            k4 = self._rhs(x + h * k3, dc, wind, reel_rate)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            self.L += h * reel_rate
        self.q, self.delta = x[:3].copy(), float(x[3])
        return PlantState(self.q.copy(), self.L, steering=self.delta)


@pytest.mark.parametrize(
    ("field", "bad", "match"),
    [
        ("turn_gain", 0.0, "turn_gain c1 must be > 0"),
        ("turn_offset", math.nan, "turn_offset c0 must be finite"),
        ("time_constant", -0.1, "time_constant T_delta must be > 0"),
        ("delta_max", 1.5, "delta_max must be at most 1"),
        ("delta_max", 0.0, "delta_max must be > 0"),
        ("rate_max", 0.0, "rate_max must be a number > 0"),
        ("rate_max", "fast", "rate_max must be a number > 0"),
        ("airspeed_ratio", -1.0, "airspeed_ratio r must be > 0"),
        ("min_kite_speed", 0.0, "min_kite_speed must be > 0"),
        ("bias_time_constant", 0.0, "bias_time_constant must be > 0"),
        ("bias_time_constant", True, "bias_time_constant must be a number"),
    ],
)
def test_steering_model_validation(field, bad, match):
    with pytest.raises(ConfigurationError, match=match):
        SteeringModel(**{field: bad})


def test_config_takes_only_a_prediction_model():
    with pytest.raises(ConfigurationError, match="model must be a kitempfc PredictionModel"):
        k.MPFCConfig(model="V3")  # type: ignore[arg-type]
    cfg = k.MPFCConfig(model=SteeringModel())
    assert cfg.nx == 5 and k.MPFCConfig().nx == 4
    assert hash(cfg) == hash(k.MPFCConfig(model=SteeringModel()))


def test_transcription_sizes_and_the_turn_rate_law():
    model = SteeringModel()
    ocp = k.OCP(k.MPFCConfig(horizon=6, model=model), PATH.family)
    assert (ocp.nx, ocp.nu) == (5, 2)
    assert ocp.n_w == 7 * 6 + 5
    assert ocp.layout.x0 == slice(0, 5) and "steering_prev" not in ocp.layout.model
    np.testing.assert_array_equal(ocp.ubw[ocp.u_index[:, 1]], 0.35)
    x = np.array([0.6, 0.2, 1.1, 0.3, 0.1])
    p = ocp.parameters(x, np.array([10.0, 1.0]), 5.0, 120.0, 0.5, 0.0, PATH.parameter_vector)
    xdot = np.asarray(ocp.f_ode(x, [0.7, -0.2], p)).reshape(-1)
    s = k.speed(x[:3], (10.0, 1.0), 5.0, 120.0, 0.5)
    vk = 120.0 * s
    law = 0.179 * 0.99 * vk * 0.1 + 0.0049 * 0.99 * vk + 0.240 * GRAVITY * math.cos(0.6) * math.sin(1.1) / vk
    assert xdot[2] == pytest.approx(law, rel=1e-12)
    assert xdot[2] == pytest.approx(steering_turn_rate(model, x[:3], 0.1, s, 120.0), rel=1e-12)
    assert xdot[3] == 0.7 and xdot[4] == pytest.approx((-0.2 - 0.1) / 0.2)
    # the lag over one sample with the set steering held: RK4 against the exact exponential
    x_next = np.asarray(ocp.f_discrete(x, [0.7, -0.2], p)).reshape(-1)
    exact = 0.1 + model.lag_factor(0.1) * (-0.2 - 0.1)
    assert x_next[4] == pytest.approx(exact, abs=2e-4)
    # the inverse gives the steering of a turn rate
    d = steering_for_turn_rate(model, x[:3], law, s, 120.0)
    assert d == pytest.approx(0.1, rel=1e-9)
    assert steering_for_turn_rate(model, x[:3], 50.0, s, 120.0) == 0.35


def test_controller_commands_set_steering_in_bounds():
    cfg = k.MPFCConfig(model=SteeringModel())
    ctrl = k.MPFController(PATH, config=cfg, solver=FAST)
    assert ctrl.command_kind is InputKind.STEERING
    assert k.MPFController(PATH, solver=FAST).command_kind is InputKind.HEADING_RATE
    res = ctrl.step(Q0)
    assert res.success
    assert res.plan.x_pred.shape == (11, 5) and res.plan.u_pred.shape == (10, 2)
    assert np.all(np.abs(res.plan.u_pred[:, 1]) <= 0.35 + 1e-6)
    assert res.plan.x_pred[0, 4] == pytest.approx(0.0, abs=1e-12)  # the actual steering estimate starts at 0
    # its own estimate moves with the command through the lag
    res2 = ctrl.step(Q0)
    assert res2.plan.x_pred[0, 4] == pytest.approx(SteeringModel().lag_factor(0.1) * res.u[1], abs=1e-3)
    # a measured steering replaces the estimate
    res3 = ctrl.step(Q0, steering=0.2)
    assert res3.plan.x_pred[0, 4] == pytest.approx(0.2, abs=1e-12)
    with pytest.raises(ConfigurationError, match="steering"):
        ctrl.step(Q0, steering=math.nan)
    with pytest.raises(ConfigurationError, match="only used by a prediction model with the actual steering"):
        k.MPFController(PATH, solver=FAST).step(Q0, steering=0.1)


def test_rate_bound_on_the_set_steering():
    model = SteeringModel(rate_max=2.0)  # 0.2 a sample
    ctrl = k.MPFController(PATH, config=k.MPFCConfig(model=model), solver=FAST)
    assert ctrl.ocp.stage_rows == {"steering-rate": ctrl.ocp.n_g - 10}
    last = 0.0
    for _ in range(4):
        res = ctrl.step(Q0)
        assert res.success
        steps = np.diff(np.concatenate([[last], res.plan.u_pred[:, 1]]))
        assert np.all(np.abs(steps) <= 0.2 + 1e-6)
        if last == 0.0:
            assert res.u[1] == pytest.approx(0.2, abs=1e-6)  # the bound binds: the kite wants to turn harder
        last = float(res.u[1])
    assert last == pytest.approx(0.35, abs=1e-6)


def test_simulator_refuses_a_heading_rate_plant():
    ctrl = k.MPFController(PATH, config=k.MPFCConfig(model=SteeringModel()), solver=FAST)
    with pytest.raises(ConfigurationError, match="set steering"):
        k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 1.0)])


def _closed_loop(config, delay_steps, duration=40.0):
    # on a 200 m tether the path needs at most 0.198 of the 0.35 steering range (0.376 on 100 m);
    # the plant's law 2 % weaker in gain, other offset and gravity terms, a 10 % slower lag
    ctrl = k.MPFController(PATH, k.KiteParameters(tether_length=200.0), config)
    plant = SmallSteeringPlant(ctrl.kite, delay_steps=delay_steps, time_constant=0.22, c1=0.174, c0=0.0045, c2=0.25)
    run = k.simulate(ctrl, Q0, [k.Phase("fly", PATH, duration)], plant=plant)
    return run, k.compute_metrics(run)


@pytest.mark.slow
def test_closed_loop_with_one_second_dead_time():
    cfg = k.MPFCConfig(horizon=10, dt=0.2, dead_time=1.0, model=SteeringModel(bias_time_constant=5.0))
    run, m = _closed_loop(cfg, delay_steps=5)
    assert m.failures == 0
    assert m.converge_time < 5.0
    assert m.rms_after_convergence <= 5e-3
    assert np.all(np.abs(run.u[:, 1]) <= 0.35)
    assert 1e-4 < abs(float(np.mean(run.u[:, 1]))) < 0.35
    # the same plant, the controller not told of the dead time: no convergence
    _, m0 = _closed_loop(cfg.replace(dead_time=0.0), delay_steps=5, duration=30.0)
    assert not m0.rms_after_convergence <= 5e-3


def test_sqp_rti_and_ipopt_agree_on_the_steering_model():
    # interpreted (no compilation): the same functions the compiled back ends load
    cfg = k.MPFCConfig(model=SteeringModel(), tau_speed_bound=4.0)
    kite = k.KiteParameters(tether_length=200.0)
    q = PATH.reference(1.0) + np.array([0.005, 0.0, 0.0])
    solvers = {
        "sqp": k.SQPOptions(compile="never"),
        "rti": k.RTIOptions(sqp=k.SQPOptions(compile="never", hessian="gauss-newton")),
        "ipopt": FAST,
    }
    first = {}
    for name, solver in solvers.items():
        ctrl = k.MPFController(PATH, kite, cfg, solver=solver)
        results = [ctrl.step(q, tether_length=200.0) for _ in range(3)]
        assert all(r.success for r in results), [r.status for r in results]
        if name == "rti":
            assert results[-1].status == "rti"
        first[name] = results[0]
    np.testing.assert_allclose(first["sqp"].u, first["ipopt"].u, atol=1e-4)
    np.testing.assert_allclose(first["rti"].u, first["ipopt"].u, atol=1e-4)
    np.testing.assert_allclose(first["sqp"].plan.x_pred, first["ipopt"].plan.x_pred, atol=1e-4)
    assert 0.0 < abs(float(first["ipopt"].u[1])) < 0.35  # unsaturated


def test_turn_rate_bias_estimate_follows_the_heading_residual():
    model = SteeringModel(bias_time_constant=2.0)
    ctrl = k.MPFController(PATH, config=k.MPFCConfig(model=model), solver=FAST)
    lay = ctrl.ocp.layout
    assert lay.model["turn_bias"] == lay.size - 1
    first = ctrl.step(Q0)
    assert ctrl.model_parameters["turn_bias"] == 0.0
    # the heading the model predicts for the next sample, with the command the kite received
    x = np.array([*Q0, first.tau, 0.0])
    p = ctrl.ocp.parameters(x, np.array([10.0, 0.0]), 5.0, 100.0, 0.0, 0.0, PATH.parameter_vector)
    expected = np.asarray(ctrl.ocp.f_discrete(x, first.u, p)).reshape(-1)
    q = [float(expected[0]), float(expected[1]), float(expected[2]) + 0.01]  # turned 0.01 rad more
    second = ctrl.step(q)
    alpha = -math.expm1(-0.1 / 2.0)
    assert ctrl.model_parameters["turn_bias"] == pytest.approx(alpha * 0.01 / 0.1, rel=1e-9)
    assert second.success
    ctrl.reset()
    assert ctrl.model_parameters["turn_bias"] == 0.0
    # without the option the bias stays 0
    plain = k.MPFController(PATH, config=k.MPFCConfig(model=SteeringModel()), solver=FAST)
    plain.step(Q0)
    plain.step(q)
    assert plain.model_parameters["turn_bias"] == 0.0


def test_kinematic_airspeed_is_the_apparent_wind_of_the_model():
    model = SteeringModel(airspeed=AirspeedModel.KINEMATIC)
    ocp = k.OCP(k.MPFCConfig(horizon=4, model=model), PATH.family)
    x = np.array([0.6, 0.2, 1.1, 0.3, 0.1])
    wind, E, L, z = np.array([10.0, 1.0]), 5.0, 120.0, 0.5
    p = ocp.parameters(x, wind, E, L, z, 0.0, PATH.parameter_vector)
    rate = float(np.asarray(ocp.f_ode(x, [0.7, -0.2], p)).reshape(-1)[2])
    w_n, w_e, w_r = k.system.model.wind_components(0.6, 0.2, (10.0, 1.0))
    s = k.speed(x[:3], (10.0, 1.0), E, L, z)
    # the apparent wind: radial w_r - z, tangential v_k - w_t = E (w_r - z)
    w_t = w_n * math.cos(1.1) + w_e * math.sin(1.1)
    va = math.hypot(w_r - z, L * s - w_t)
    assert va == pytest.approx(math.sqrt(1 + E**2) * (w_r - z), rel=1e-12)
    assert rate == pytest.approx(steering_turn_rate(model, x[:3], 0.1, s, L, va), rel=1e-12)
    with pytest.raises(ConfigurationError, match="airspeed must be a kitempfc AirspeedModel"):
        SteeringModel(airspeed="kinematic")  # type: ignore[arg-type]


@pytest.mark.slow
def test_closed_loop_on_the_library_steering_plant():
    steering = pytest.importorskip("kitempfc.system.steering")
    actuator = steering.SteeringActuatorParameters(dead_time=1.0, time_constant=0.2, rate_limit=math.inf)
    plant = steering.SteeringKitePlant(steering.SteeringKiteParameters(glide_ratio=5.0, actuator=actuator))
    model = SteeringModel(airspeed=AirspeedModel.KINEMATIC)
    cfg = k.MPFCConfig(horizon=10, dt=0.2, dead_time=1.0, model=model)
    ctrl = k.MPFController(PATH, k.KiteParameters(tether_length=200.0), cfg)
    run = k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 40.0)], plant=plant)
    m = k.compute_metrics(run)
    assert m.failures == 0
    assert m.converge_time < 5.0
    assert m.rms_after_convergence <= 5e-3
