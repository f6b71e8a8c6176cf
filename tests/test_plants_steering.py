"""The steering actuator, the steering map and the steered kinematic kite (kitempfc.system.steering)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import kitempfc as k
from kitempfc.errors import ConfigurationError
from kitempfc.sim.simulate import Phase, simulate
from kitempfc.system.plants import InputKind
from kitempfc.system.steering import (
    V3_TURN_LAW,
    SteeringActuator,
    SteeringActuatorParameters,
    SteeringKiteParameters,
    SteeringKitePlant,
    SteeringMap,
    TurnLaw,
)
from kitempfc.system.wind import ConstantWind


def _actuator(**kw: float) -> SteeringActuator:
    base = {"dead_time": 0.0, "time_constant": 0.0, "limit": 1.0, "rate_limit": math.inf}
    base.update(kw)
    a = SteeringActuator(SteeringActuatorParameters(**base))
    a.reset(0.0)
    return a


def _step_response(a: SteeringActuator, t_step: float, value: float, dt: float, steps: int) -> np.ndarray:
    out = []
    for i in range(steps):
        t = i * dt
        out.append(a.advance(value if t >= t_step - 1e-12 else 0.0, dt)[-1])
    return np.array(out)


@pytest.mark.parametrize(("dead_time", "dt"), [(1.0, 0.1), (0.25, 0.1), (0.5, 0.05)])
def test_dead_time_is_exact(dead_time: float, dt: float) -> None:
    a = _actuator(dead_time=dead_time)
    out = []
    for i in range(60):
        out.append(a.advance(0.3 if i >= 3 else 0.0, dt, 8))
    nodes = np.array(out)  # per step, the actual steering at 9 instants
    t = np.arange(60)[:, None] * dt + np.linspace(0.0, dt, 9)[None, :]
    t_on = 3 * dt + dead_time
    expected = np.where(t >= t_on - 1e-9, 0.3, 0.0)
    np.testing.assert_array_equal(nodes, expected)


def test_lag_follows_the_exponential() -> None:
    a = _actuator(dead_time=0.2, time_constant=0.4)
    y = _step_response(a, 0.0, 0.5, 0.1, 30)
    t_end = (np.arange(30) + 1) * 0.1
    expected = np.where(t_end > 0.2, 0.5 * (1 - np.exp(-(t_end - 0.2) / 0.4)), 0.0)
    np.testing.assert_allclose(y, expected, atol=1e-12)


def test_saturation_and_rate_limit() -> None:
    a = _actuator(limit=0.35, rate_limit=0.25)
    y = _step_response(a, 0.0, 0.9, 0.1, 20)
    t_end = (np.arange(20) + 1) * 0.1
    np.testing.assert_allclose(y, np.minimum(0.25 * t_end, 0.35), atol=1e-12)  # ramps at 0.25/s to the limit
    # rate limit and lag together: linear until the error is r*T, then exponential
    b = _actuator(time_constant=0.5, rate_limit=0.2)
    yb = _step_response(b, 0.0, 0.3, 0.1, 40)
    t1 = (0.3 - 0.1) / 0.2  # error 0.3 falls at 0.2/s to r T = 0.1 after 1 s
    t_end = (np.arange(40) + 1) * 0.1
    exp = np.where(t_end <= t1, 0.2 * t_end, 0.3 - 0.1 * np.exp(-(t_end - t1) / 0.5))
    np.testing.assert_allclose(yb, exp, atol=1e-12)
    assert np.max(np.abs(np.diff(np.concatenate([[0.0], yb])))) <= 0.2 * 0.1 + 1e-12


def test_actuator_parameters_refuse_bad_values() -> None:
    with pytest.raises(ConfigurationError, match="dead_time"):
        SteeringActuatorParameters(dead_time=-0.1)
    with pytest.raises(ConfigurationError, match="limit"):
        SteeringActuatorParameters(limit=1.5)
    with pytest.raises(ConfigurationError, match="rate_limit"):
        SteeringActuatorParameters(rate_limit=0.0)
    with pytest.raises(ConfigurationError, match="delta_set"):
        _actuator().advance(math.nan, 0.1)
    with pytest.raises(ConfigurationError, match="steering_loss"):
        SteeringKiteParameters(steering_loss=3.0)  # E(0.35) = E0 (1 - 1.05) < 0
    with pytest.raises(ConfigurationError, match="limit"):
        SteeringMap(V3_TURN_LAW, 0.0)
    with pytest.raises(ConfigurationError, match="gain"):
        TurnLaw(0.0, 0.0, 0.0, 0.0)
    assert hash(SteeringKiteParameters()) == hash(SteeringKiteParameters())


def _ideal_plant(**kw: object) -> SteeringKitePlant:
    params = SteeringKiteParameters(actuator=SteeringActuatorParameters.ideal(), **kw)  # type: ignore[arg-type]
    return SteeringKitePlant(params, steering_map=SteeringMap(params.turn, 1.0), substeps=4)


@pytest.mark.parametrize("loss", [0.0, 0.5])
def test_map_and_plant_cancel_without_delay_or_saturation(loss: float) -> None:
    plant = _ideal_plant(steering_loss=loss)
    assert plant.input_kind is InputKind.HEADING_RATE
    dt = 1e-4
    for u in (-0.8, 0.0, 0.3, 1.2):
        plant.reset(np.array([0.5, 0.2, 1.0]), 150.0)
        st = plant.advance(u, wind=np.array([9.0, 1.0]), reel_rate=0.5, dt=dt)
        assert (st.q[2] - 1.0) / dt == pytest.approx(u, abs=2e-3)


def test_steering_plant_reports_outputs_and_the_turn_law() -> None:
    params = SteeringKiteParameters(actuator=SteeringActuatorParameters.ideal())
    plant = SteeringKitePlant(params)
    assert plant.input_kind is InputKind.STEERING
    plant.reset(np.array([0.4, 0.0, math.pi / 2]), 200.0)
    st = plant.advance(0.2, wind=np.array([10.0, 0.0]), reel_rate=1.0, dt=1e-4)
    # at phi = 0 heading east: w_N = -sin(theta) 10, w_E = 0, w_r = cos(theta) 10
    w_r = 10 * math.cos(0.4)
    vk = 2.19 * (w_r - 1.0)
    va = math.sqrt((2.19 * (w_r - 1.0)) ** 2 + (10 * math.sin(0.4)) ** 2 + (w_r - 1.0) ** 2)
    assert st.kite_speed == pytest.approx(vk, rel=1e-3)
    assert st.airspeed == pytest.approx(va, rel=1e-3)
    assert st.steering == pytest.approx(0.2)
    rate = V3_TURN_LAW.rate(0.2, va, 0.4, math.pi / 2, vk)
    assert (st.q[2] - math.pi / 2) / 1e-4 == pytest.approx(rate, rel=2e-3)
    assert math.isnan(st.tether_force) and math.isnan(st.power)


def test_steering_loss_lowers_the_speed() -> None:
    speeds = []
    ideal = SteeringActuatorParameters(dead_time=0.0, time_constant=0.0, limit=0.5, rate_limit=math.inf)
    for loss in (0.0, 1.0):
        p = SteeringKiteParameters(steering_loss=loss, actuator=ideal)
        plant = SteeringKitePlant(p)
        plant.reset(np.array([0.4, 0.0, 0.0]), 200.0)
        speeds.append(plant.advance(0.3, wind=np.array([10.0, 0.0]), reel_rate=0.0, dt=1e-3).kite_speed)
    w_r = 10 * math.cos(0.4)
    w_n = -10 * math.sin(0.4)
    assert speeds[0] - speeds[1] == pytest.approx(2.19 * 0.3 * w_r, rel=1e-2)  # E0 k |delta| w_r
    assert speeds[1] == pytest.approx(w_n + 2.19 * 0.7 * w_r, rel=1e-2)


@pytest.mark.slow
def test_mpfc_flies_the_steering_plant() -> None:
    kite = k.KiteParameters(glide_ratio=2.19, tether_length=200.0)
    from kitempfc.data.replay import fitted_lemniscate

    path = fitted_lemniscate(0.45, 0.15, 0.7, kite=kite, wind=(10.0, 0.0), u_gamma_max=1.5, check_admissibility=False)
    ctrl = k.MPFController(path, kite, k.MPFCConfig(dead_time=0.5, u_gamma_max=1.5))
    act = SteeringActuatorParameters(dead_time=0.5, rate_limit=2.0)
    plant = SteeringKitePlant(SteeringKiteParameters(actuator=act), steering_map=SteeringMap(V3_TURN_LAW, 0.35))
    res = simulate(
        ctrl,
        [0.5, 0.0, 1.6],
        [Phase("fly", path, 30.0)],
        wind=ConstantWind(10.0, 0.0),
        plant=plant,
        tether_length=200.0,
        dt=0.1,
    )
    assert res.t[-1] == pytest.approx(29.9)
    m = k.compute_metrics(res)
    assert m.failures == 0
    assert m.converge_time < 5.0
    assert m.rms_after_convergence < 3e-3
    assert np.nanmax(np.abs(res.steering)) <= 0.35 + 1e-12
    assert np.all(np.isfinite(res.kite_speed)) and np.all(res.airspeed > 0)


def test_plants_refuse_wrong_components() -> None:
    from kitempfc.system.pointmass import PointMassKitePlant, PointMassParameters

    with pytest.raises(ConfigurationError, match="SteeringKiteParameters"):
        SteeringKitePlant(PointMassParameters())  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="SteeringMap"):
        SteeringKitePlant(steering_map=V3_TURN_LAW)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="SteeringMap"):
        PointMassKitePlant(steering_map=0.35)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="substeps"):
        SteeringKitePlant(substeps=0)
    plant = SteeringKitePlant()
    plant.reset(np.array([0.4, 0.0, 0.0]), 200.0)
    with pytest.raises(ConfigurationError, match="delta_set"):
        plant.advance(math.inf, wind=np.array([10.0, 0.0]), reel_rate=0.0, dt=0.1)
