"""The dynamic steering prediction model (kitempfc.ocp.dynamic_steering) and the controller that predicts with it."""

from __future__ import annotations

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

import kitempfc as k
from kitempfc.analysis.metrics import distance_series
from kitempfc.errors import ConfigurationError, PathAssumptionError
from kitempfc.ocp.dynamic_steering import COEFFICIENTS, GRAVITY, DynamicSteeringModel, air_relative, ground_course
from kitempfc.system.plants import InputKind

PATH = k.lemniscate(h=0.6, a=-0.1, check_admissibility=False)
KITE = k.KiteParameters(glide_ratio=4.19, tether_length=300.0)
WIND = np.array([10.0, 1.0])


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("turn_gain", 0.0, "turn_gain c1 must be > 0"),
        ("time_constant", -1.0, "time_constant T_delta must be > 0"),
        ("delta_max", 1.5, "delta_max must be at most 1"),
        ("rate_max", 0.0, "rate_max must be a number > 0"),
        ("speed_length", math.nan, "speed_length ell"),
        ("gravity_speed_gain", -0.1, "gravity_speed_gain k_g"),
        ("speed_floor", -1.0, "speed_floor"),
        ("steering_rate_weight", "x", "steering_rate_weight"),
    ],
)
def test_the_model_refuses_bad_values(field: str, value: object, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        DynamicSteeringModel(**{field: value})  # type: ignore[arg-type]


def test_transcription_sizes_and_parameters() -> None:
    model = DynamicSteeringModel(speed_floor=12.0, steering_rate_weight=0.5)
    ocp = k.OCP(k.MPFCConfig(horizon=6, dt=0.2, model=model), PATH.family)
    assert (ocp.nx, ocp.nu) == (6, 2)
    assert model.state_names == ("theta", "phi", "chi", "tau", "delta", "u")
    tuning = {"delta_max", "rate_max", "speed_floor", "speed_floor_weight", "steering_rate_weight"}
    assert set(ocp.layout.model) == {"steering_prev", "turn_bias", *COEFFICIENTS, *tuning}
    # the range and the rate are parameters of rows of their own: the box is the whole range
    np.testing.assert_array_equal(ocp.ubw[ocp.u_index[:, 1]], 1.0)
    assert ocp.stage_rows["steering-rate"] == ocp.n_g - 6  # one rate row per stage, the last rows
    assert ocp.stage_rows["steering-range"] == ocp.n_g - 12
    other = k.OCP(
        k.MPFCConfig(horizon=6, dt=0.2, model=replace(model, delta_max=0.5, rate_max=0.4, speed_floor=8.0)), PATH.family
    )
    for name in ("lbg", "ubg", "lbw", "ubw"):  # one compiled solver for both
        np.testing.assert_array_equal(getattr(other, name), getattr(ocp, name))
    assert other.layout.model == ocp.layout.model
    x = np.array([0.6, 0.2, 1.1, 0.3, 0.1, 24.0])
    p = other.parameters(x, WIND, 4.19, 300.0, 0.0, 0.0, PATH.parameter_vector, model={"steering_prev": 0.1})
    U = [[0.5, 0.3]] * 6
    W = np.concatenate([np.concatenate([x, u]) for u in U] + [x])
    g = np.asarray(ca.Function("g", [other.w, other.p], [other.g])(W, p)).reshape(-1)
    rows = slice(other.stage_rows["steering-range"], other.n_g)
    np.testing.assert_allclose(g[rows], [0.3 / 0.5] * 6 + [0.2 / 0.4] + [0.0] * 5)
    assert ocp.model_residual.numel() == 6 + 6  # the speed floor on x_1..x_N, the rate cost on u_0..u_5
    without = k.OCP(
        k.MPFCConfig(horizon=6, dt=0.2, model=DynamicSteeringModel(rate_max=math.inf, steering_rate_weight=0.0)),
        PATH.family,
    )
    assert "steering-rate" not in without.stage_rows and "steering_prev" not in without.layout.model
    assert "speed_floor" in without.layout.model and "steering_rate_weight" not in without.layout.model


def test_the_right_hand_side_is_the_documented_one() -> None:
    model = DynamicSteeringModel()
    ocp = k.OCP(k.MPFCConfig(horizon=4, dt=0.2, model=model), PATH.family)
    x = np.array([0.6, 0.2, 1.1, 0.3, 0.1, 24.0])
    L, z, E = 300.0, 1.0, 4.19
    p = ocp.parameters(x, WIND, E, L, z, 0.0, PATH.parameter_vector)
    xdot = np.asarray(ocp.f_ode(x, [0.7, -0.2], p)).reshape(-1)
    w_n, w_e, w_r = k.wind_components(0.6, 0.2, (10.0, 1.0))
    W = w_r - z
    va = math.hypot(24.0, W)
    chi_dot = 0.179 * va * 0.1 + 0.0049 * va + 0.25 * GRAVITY * math.cos(0.6) * math.sin(1.1) / 24.0
    u_dot = (E * W - 24.0) * va / 24.0 - 1.1 * GRAVITY * math.cos(0.6) * math.cos(1.1) - 0.08 * (24 * chi_dot) ** 2 / va
    v_n, v_e = w_n + 24.0 * math.cos(1.1), w_e + 24.0 * math.sin(1.1)
    expected = [v_n / L, v_e / (L * math.cos(0.6)), chi_dot, 0.7, (-0.2 - 0.1) / 0.2, u_dot]
    np.testing.assert_allclose(xdot, expected, rtol=1e-12)
    # the output is the course over the ground
    q = np.asarray(ocp.f_output(x, p)).reshape(-1)
    assert q[2] == pytest.approx(math.atan2(v_e, v_n), rel=1e-12)
    gamma, vk = ground_course(1.1, 24.0, w_n, w_e)
    assert gamma == pytest.approx(q[2]) and vk == pytest.approx(math.hypot(v_n, v_e))
    chi, u = air_relative(q, vk, (w_n, w_e))
    assert (chi, u) == (pytest.approx(1.1), pytest.approx(24.0))


def test_massless_without_gravity_and_crosswind_is_the_papers_speed() -> None:
    # with the wind along the course (no crosswind), no gravity and no turn drag, u = E W is a rest point
    # and the ground speed is the paper's law w_N cos gamma + w_E sin gamma + E (w_r - z)
    model = DynamicSteeringModel(gravity_speed_gain=0.0, turn_drag=0.0, gravity_gain=0.0, turn_offset=0.0)
    ocp = k.OCP(k.MPFCConfig(horizon=4, dt=0.2, model=model), PATH.family)
    theta, phi = 0.5, 0.0
    wind = np.array([10.0, 0.0])
    _, w_e, w_r = k.wind_components(theta, phi, (10.0, 0.0))
    assert w_e == pytest.approx(0.0, abs=1e-12)
    E, z, L = 4.0, 0.0, 200.0
    u = E * (w_r - z)
    x = np.array([theta, phi, 0.0, 0.0, 0.0, u])  # heading to the zenith: the tangential wind along it
    p = ocp.parameters(x, wind, E, L, z, 0.0, PATH.parameter_vector)
    xdot = np.asarray(ocp.f_ode(x, [0.0, 0.0], p)).reshape(-1)
    assert xdot[5] == pytest.approx(0.0, abs=1e-12)
    s = k.speed((theta, phi, 0.0), (10.0, 0.0), E, L, z)
    assert xdot[0] == pytest.approx(s, rel=1e-12)


def test_the_path_check_uses_the_steering_authority() -> None:
    model = DynamicSteeringModel()
    cfg = k.MPFCConfig(horizon=4, dt=0.2, model=model)
    tau, delta = model.required_steering(PATH, (10.0, 0.0), 300.0, 1.0, 4.19)
    assert tau.shape == delta.shape and np.all(np.isfinite(delta))
    assert 0.2 < np.max(np.abs(delta)) < 0.35
    model.check_path(PATH, KITE, cfg)  # admissible
    tight = k.lemniscate(h=0.6, a=-0.05, check_admissibility=False)
    with pytest.raises(PathAssumptionError, match=r"needs the steering .* beyond delta_max = 0.35"):
        model.check_path(tight, KITE, cfg)
    with pytest.raises(PathAssumptionError, match="dynamic steering model"):
        k.MPFController(tight, KITE, cfg)


@pytest.fixture(scope="module")
def controller() -> k.MPFController:
    model = DynamicSteeringModel()
    cfg = k.MPFCConfig(horizon=10, dt=0.2, dead_time=1.0, model=model, terminal_decrease=False, terminal_progress=False)
    return k.MPFController(PATH, KITE, cfg)


def test_commands_are_set_steerings_in_range_and_rate(controller: k.MPFController) -> None:
    ctrl = controller
    assert ctrl.command_kind is InputKind.STEERING and ctrl.command_bound == 0.35
    ctrl.reset(math.pi / 2)
    q0 = PATH.reference(math.pi / 2) + np.array([0.03, 0.0, 0.0])
    last = 0.0
    for _ in range(5):
        res = ctrl.step(q0, wind=WIND, tether_length=300.0, reel_rate=1.0, kite_speed=25.0)
        assert res.plan is not None and res.plan.x_pred.shape == (11, 6)
        assert abs(res.u[1]) <= 0.35 + 1e-12 and res.u[0] >= 0.0
        assert abs(res.u[1] - last) <= 0.26 * 0.2 + 1e-6  # the rate bound, against the last command
        steps = np.diff(np.concatenate([[res.u[1]], res.plan.u_pred[1:, 1]]))
        assert np.all(np.abs(steps) <= 0.26 * 0.2 + 1e-6)
        last = float(res.u[1])
    # the measured kite speed sets the air-relative speed of the plan's start (after the dead time)
    ctrl.reset(math.pi / 2)
    w_n, w_e, _ = k.wind_components(q0[0], q0[1], (10.0, 1.0))
    _, u_start = air_relative(q0, 25.0, (float(w_n), float(w_e)))
    res = ctrl.step(q0, wind=WIND, tether_length=300.0, reel_rate=1.0, kite_speed=25.0, steering=0.1)
    assert ctrl.model_parameters["steering_prev"] == pytest.approx(float(res.u[1]))
    assert abs(res.plan.x_pred[0, 5] - u_start) < 15.0  # propagated 1 s: changed, but of that size
    with pytest.raises(ConfigurationError, match="kite_speed must be > 0"):
        ctrl.step(q0, wind=WIND, kite_speed=-1.0)


def test_the_papers_controller_refuses_a_kite_speed() -> None:
    with pytest.raises(ConfigurationError, match=r"kite_speed .* only used by a prediction model with the speed"):
        k.MPFController(k.lemniscate()).step([0.6, 0.0, 1.0], kite_speed=20.0)


@pytest.mark.slow
def test_flies_the_point_mass_through_the_v3_actuator() -> None:
    # the point-mass plant (not the model) with the V3's dead time, range and rate limit, true state
    act = k.SteeringActuatorParameters(dead_time=1.0, limit=0.35, rate_limit=0.26, time_constant=0.0)
    plant = k.PointMassKitePlant(k.PointMassParameters(actuator=act))
    model = DynamicSteeringModel()
    cfg = k.MPFCConfig(horizon=10, dt=0.2, dead_time=1.0, model=model, terminal_decrease=False, terminal_progress=False)
    ctrl = k.MPFController(PATH, KITE, cfg)
    tau0 = math.pi / 2
    q0 = PATH.reference(tau0) + np.array([0.02, 0.0, 0.0])
    res = k.simulate(
        ctrl, q0, [k.Phase("fly", PATH, 40.0, 1.0)], wind=k.ConstantWind(10.0), plant=plant, dt=0.1, tau0=tau0
    )
    assert np.all(np.abs(res.u[:, 1]) <= 0.35 + 1e-12)
    assert np.max(np.abs(np.diff(res.steering))) <= 0.26 * 0.1 + 1e-9
    d = distance_series(res)
    assert float(np.sqrt(np.mean(d[res.t >= 15.0] ** 2))) < 0.02  # the actuator-blind u_gamma MPFC loses the path
    assert float(np.min(res.q[:, 0])) > 0.3
