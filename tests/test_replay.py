"""The flight replay: steering map, identified-law plant and the replay of the shipped sample."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from kitempfc.data import load_flight, sample_path
from kitempfc.data.loader import G0
from kitempfc.data.replay import (
    IdentifiedLawPlant,
    ReplayModel,
    ReplayResult,
    SteeringMap,
    TurnLaw,
    plan_replay,
    replay_cycle,
    sample_replay_model,
)
from kitempfc.errors import ConfigurationError, KiteMPFCError
from kitempfc.sim.scenarios import (
    EXTENSION_DOCS,
    EXTENSION_SCENARIOS,
    SCENARIOS,
    get_scenario,
    register_scenario,
    scenario_names,
)

LAW = TurnLaw(gain=0.15, offset=0.003, gravity=0.3, dead_time=1.0)
MODEL = ReplayModel(2.5, 0.24, LAW, 0.35, 1.0, fit_cycles=(1,))


def test_steering_map_inverts_the_turn_law_when_not_saturated() -> None:
    smap = SteeringMap(LAW, 0.35, 1.0)
    for u, th, ga, vk in [(0.3, 0.6, 1.0, 20.0), (-0.5, 0.7, -2.0, 25.0), (0.0, 0.5, 0.3, 15.0)]:
        delta, sat = smap(u, th, ga, vk)
        assert not sat and abs(delta) < 0.35
        assert LAW.rate(delta, smap.airspeed(vk), th, ga, vk) == pytest.approx(u, abs=1e-12)
    # by hand: (u - c0 va - c2 g cos(th) sin(ga) / vk) / (c1 va)
    delta, _ = smap(0.3, 0.6, 1.0, 20.0)
    expected = (0.3 - 0.003 * 20.0 - 0.3 * G0 * math.cos(0.6) * math.sin(1.0) / 20.0) / (0.15 * 20.0)
    assert delta == pytest.approx(expected, rel=1e-12)


def test_steering_map_saturates_at_the_range() -> None:
    smap = SteeringMap(LAW, 0.35, 1.0)
    delta, sat = smap(5.0, 0.6, 0.0, 20.0)
    assert sat and delta == 0.35
    delta, sat = smap(-5.0, 0.6, 0.0, 20.0)
    assert sat and delta == -0.35


def test_plant_turns_at_the_law_rate_of_the_delayed_set_steering() -> None:
    plant = IdentifiedLawPlant(MODEL, wind_height=150.0)
    wind = np.array([12.0, 0.0])
    plant.reset(np.array([0.6, 0.1, 1.2]), 250.0)
    dt = 0.1
    commands = [0.0] * 3 + [0.4] * 5 + [-0.3] * 20
    for u in commands:
        plant.advance(u, wind=wind, reel_rate=1.0, dt=dt)
    log = plant.log()
    n = round(LAW.dead_time / dt)
    # the steering the kite turns with is the one demanded n steps earlier
    np.testing.assert_array_equal(log.applied[n:], log.demanded[:-n])
    # before that: the buffer holds the steering for straight flight at the initial state
    assert np.all(log.applied[:n] == log.applied[0])
    assert not np.any(log.saturated)
    # the first demand of 0.4 rad/s, applied n steps later: the rate the law gives there, at that state
    k = 3 + n
    plant2 = IdentifiedLawPlant(MODEL, wind_height=150.0)
    plant2.reset(np.array([0.6, 0.1, 1.2]), 250.0)
    state = None
    for u in commands[:k]:
        state = plant2.advance(u, wind=wind, reel_rate=1.0, dt=dt)
    assert state is not None
    x = np.array([*state.q, state.L])
    vk = plant2.kite_speed(x, wind, 1.0)
    expected = LAW.rate(log.demanded[3], vk, x[0], x[2], vk)
    assert log.turn_rate[k] == pytest.approx(expected, rel=1e-12)
    # with no dead time and no saturation, map and plant cancel: the heading rate is the command
    direct = ReplayModel(2.5, 0.24, TurnLaw(0.15, 0.003, 0.3, 0.0), 0.35, 1.0)
    plant3 = IdentifiedLawPlant(direct, wind_height=150.0)
    plant3.reset(np.array([0.6, 0.1, 1.2]), 250.0)
    plant3.advance(0.25, wind=wind, reel_rate=1.0, dt=dt)
    assert plant3.log().turn_rate[0] == pytest.approx(0.25, rel=1e-12)


def test_plant_refuses_a_step_that_does_not_divide_the_dead_time() -> None:
    plant = IdentifiedLawPlant(MODEL, wind_height=150.0)
    plant.reset(np.array([0.6, 0.1, 1.2]), 250.0)
    with pytest.raises(ConfigurationError, match="whole multiple") as exc:
        plant.advance(0.0, wind=np.array([10.0, 0.0]), reel_rate=0.0, dt=0.3)
    assert isinstance(exc.value, KiteMPFCError)


def test_turn_law_and_model_refuse_bad_values() -> None:
    with pytest.raises(ConfigurationError, match="gain"):
        TurnLaw(0.0, 0.0, 0.0, 1.0)
    with pytest.raises(ConfigurationError, match="steering_limit"):
        ReplayModel(2.5, 0.24, LAW, 1.5, 1.0)


@cache
def _sample_model() -> ReplayModel:
    return sample_replay_model(load_flight(sample_path()), [1])


def test_model_from_the_sample() -> None:
    m = _sample_model()
    assert m.fit_cycles == (1,)
    assert m.turn.dead_time == pytest.approx(1.0)
    assert 0.2 < m.steering_limit <= 0.6
    assert 0.5 < m.airspeed_ratio < 2.0


def test_plan_refuses_a_horizon_shorter_than_the_dead_time() -> None:
    cycle = load_flight(sample_path()).cycle(2)
    with pytest.raises(ConfigurationError, match="must exceed the dead time"):
        plan_replay(cycle, _sample_model(), horizon=5, dt=0.2)


def test_flight_replay_is_registered_lazily() -> None:
    assert "flight-replay" in SCENARIOS and "flight-replay" in EXTENSION_SCENARIOS
    assert "flight-replay" not in scenario_names()  # the paper's scenarios only
    sc = get_scenario("flight-replay")
    assert sc.config.dead_time == pytest.approx(1.0)
    assert sc.config.horizon * sc.config.dt > sc.config.dead_time
    assert EXTENSION_DOCS["flight-replay"] == "docs/flight-data.md"


def test_register_scenario_refuses_the_papers_names_and_bad_builders() -> None:
    with pytest.raises(ConfigurationError, match="one of the paper's"):
        register_scenario("nominal", lambda: SCENARIOS["nominal"], docs="docs/x.md")
    with pytest.raises(ConfigurationError, match="must be callable"):
        register_scenario("another", "not callable", docs="docs/x.md")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="non-empty string"):
        register_scenario("", lambda: SCENARIOS["nominal"], docs="docs/x.md")
    assert "another" not in EXTENSION_SCENARIOS


#: Bound on the replay's median distance to the path after convergence [rad]: the real kite's median
#: distance to the same path on the sample's cycle 2 is about 15 mrad; the replay must not be worse.
REPLAY_MEDIAN_BOUND = 0.015
#: Bound on its 90th percentile [rad] (the real kite: about 34 mrad).
REPLAY_P90_BOUND = 0.035


@pytest.mark.slow
def test_replay_of_the_sample() -> None:
    r = replay_cycle(load_flight(sample_path()).cycle(2), _sample_model())
    assert isinstance(r, ReplayResult)
    res = r.simulation
    assert np.all(np.isfinite(res.q)) and np.all(np.isfinite(r.sim_distance))
    assert np.all(np.abs(res.u[:, 1]) <= r.config.u_gamma_max + 1e-9)
    assert np.all(np.abs(r.steering.demanded) <= r.model.steering_limit + 1e-12)
    assert np.all(np.abs(r.steering.applied) <= r.model.steering_limit + 1e-12)
    assert r.failures == 0
    for x in (r.sim.median_rad, r.sim.p90_rad, r.sim.rms_rad, r.real.median_rad):
        assert math.isfinite(x)
    assert r.sim.median_rad < REPLAY_MEDIAN_BOUND
    assert r.sim.p90_rad < REPLAY_P90_BOUND
    assert r.real.median_rad == pytest.approx(r.fit.dist_median_rad, rel=1e-6)


def test_flight_replay_scenario_runs_briefly() -> None:
    res = get_scenario("flight-replay").run(duration=4.0)
    assert np.all(np.isfinite(res.q))
    assert np.all(np.abs(res.u[:, 1]) <= get_scenario("flight-replay").config.u_gamma_max + 1e-9)
