"""The realistic closed loop (kitempfc.sim.realistic) and the robustness sweep (kitempfc.experiments.robustness)."""

from __future__ import annotations

import csv
import math
from pathlib import Path as FsPath

import numpy as np
import pytest

import kitempfc as k
from kitempfc.campaign import read_results
from kitempfc.cli import main
from kitempfc.errors import ConfigurationError
from kitempfc.experiments.robustness import CELL_COLUMNS, RUN_COLUMNS, cells
from kitempfc.sim.realistic import (
    HEADING_RATE_SETUP,
    U_GAMMA_MAX,
    ControllerVariant,
    PlantKind,
    RealisticSetup,
    Schedule,
    build_loop,
    evaluated,
    in_wind_frame,
    run_setup,
    u_gamma_bound,
)
from kitempfc.sim.scenarios import EXTENSION_SCENARIOS, get_scenario
from kitempfc.sim.winch import WindAdaptiveWinch
from kitempfc.system.plants import InputKind
from kitempfc.system.pointmass import PointMassKitePlant
from kitempfc.system.windfield import MannTurbulence


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("plant", "point-mass", "PlantKind"),
        ("controller", 1, "ControllerVariant"),
        ("schedule", None, "Schedule"),
        ("dead_time", -0.1, "dead_time"),
        ("dead_time", 3.0, "dead_time"),
        ("turbulence_intensity", 0.8, "turbulence_intensity"),
        ("noise_sigma", math.nan, "noise_sigma"),
        ("wind_speed", 1.0, "wind_speed"),
        ("wind_direction", 2.0, "wind_direction"),
        ("wind_guess_error", -1.0, "wind_guess_error"),
        ("tether_length", 10.0, "tether_length"),
        ("reel_out_speed", 6.0, "reel_out_speed"),
        ("reel_in_elevation", 1.3, "reel_in_elevation"),
        ("duration", 0.0, "duration"),
        ("seed", -1, "seed"),
        ("seed", 1.5, "seed"),
    ],
)
def test_setup_refuses_bad_values(field: str, value: object, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        RealisticSetup(**{field: value})  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="no field"):
        RealisticSetup().replace(speed=3.0)


def test_setup_is_hashable_and_seeds_differ() -> None:
    a, b = RealisticSetup(seed=1), RealisticSetup(seed=1)
    assert a == b and hash(a) == hash(b)
    assert a.seeds == b.seeds and a.seeds != RealisticSetup(seed=2).seeds
    assert a.seeds[0] != a.seeds[1]  # turbulence and noise drawn apart
    assert RealisticSetup(dead_time=0.3).compensated_delay == pytest.approx(0.4)
    assert RealisticSetup(dead_time=1.0).compensated_delay == pytest.approx(1.0)


def test_steering_bound_from_the_turn_law() -> None:
    # c1 * delta_max * (U cos(h + a) - z) * sqrt(1 + E^2), rounded down to 0.1 rad/s
    assert u_gamma_bound() == U_GAMMA_MAX
    assert 1.0 < U_GAMMA_MAX < 2.0  # not the paper's 20 rad/s
    assert u_gamma_bound(7.0) < U_GAMMA_MAX < u_gamma_bound(13.0)
    with pytest.raises(ConfigurationError, match="traction"):
        u_gamma_bound(1.0)


def test_pieces_of_the_loop() -> None:
    setup = RealisticSetup(duration=30.0, seed=3)
    loop = build_loop(setup)
    assert isinstance(loop.plant, PointMassKitePlant)
    assert isinstance(loop.wind, MannTurbulence) and loop.wind.seed == setup.seeds[0]
    assert loop.config.dead_time == pytest.approx(1.0)
    assert loop.config.u_gamma_max == U_GAMMA_MAX
    # the filter starts 30 % off the true wind
    assert loop.estimator.config.initial_wind_speed == pytest.approx(13.0)
    assert [p.name for p in loop.phases] == ["reel-out"]
    pump = build_loop(setup.replace(schedule=Schedule.PUMPING))
    assert [p.reel_rate for p in pump.phases] == [1.0, 0.0, -2.0, 0.0]
    assert pump.phases[2].path.parameters["h"] == pytest.approx(0.8)  # the depowered kite reels in higher
    assert pump.phases[1].path is pump.phases[2].path and pump.phases[3].path is pump.phases[0].path
    same = build_loop(setup.replace(schedule=Schedule.PUMPING, reel_in_elevation=0.6))
    assert same.phases[2].path is same.phases[0].path
    assert loop.q0[0] > 0.55 and abs(loop.q0[1]) < 1e-9


@pytest.fixture(scope="module")
def short_runs() -> tuple[k.SimulationResult, k.SimulationResult, k.SimulationResult]:
    s = RealisticSetup(duration=15.0, seed=4)
    return run_setup(s), run_setup(s), run_setup(s.replace(seed=5))


@pytest.mark.slow
def test_short_realistic_run_stays_in_q_with_finite_commands(short_runs: tuple) -> None:
    res = short_runs[0]
    assert res.t[-1] == pytest.approx(14.9)
    assert np.all(np.isfinite(res.u))
    assert np.all(np.abs(res.u[:, 1]) <= U_GAMMA_MAX + 1e-9) and np.all(res.u[:, 0] >= 0)
    assert np.all(res.q[:, 0] > 0.05) and np.all(np.abs(res.q[:, 1]) < math.pi / 2)
    assert np.all(np.isfinite(res.tether_force)) and np.all(res.tether_force > 0)
    assert np.nanmax(np.abs(res.steering)) <= 0.35 + 1e-12
    assert isinstance(res.meta["setup"], RealisticSetup)


@pytest.mark.slow
def test_same_seed_same_numbers_other_seed_other_numbers(short_runs: tuple) -> None:
    a, b, c = short_runs
    for name in ("q", "u", "q_measured", "wind", "wind_estimated", "tether_force"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.q_measured, c.q_measured)
    assert not np.array_equal(a.wind, c.wind)


@pytest.mark.slow
def test_the_controller_never_gets_the_truth(short_runs: tuple) -> None:
    res = short_runs[0]
    s = res.sampled
    # the state it is given is the filter's, not the plant's
    err = np.abs(res.q_estimated[s] - res.q[s])
    assert np.all(np.any(err > 0, axis=1))
    assert float(np.sqrt(np.mean(err[:, :2] ** 2))) > 1e-4
    # the wind it is given starts 30 % off the true wind at the kite
    told = np.hypot(*res.wind_estimated[0])
    true = np.hypot(*res.wind[0])
    assert told == pytest.approx(13.0)
    assert abs(told - true) > 2.0


def test_kinematic_and_steered_plants_build() -> None:
    old = HEADING_RATE_SETUP
    kin = build_loop(old.replace(plant=PlantKind.KINEMATIC, dead_time=0.3, turbulence_intensity=0.0))
    assert type(kin.plant).__name__ == "Plant" and kin.wind.__class__.__name__ == "PowerLawProfile"
    steer = build_loop(old.replace(plant=PlantKind.STEERED_KINEMATIC))
    assert type(steer.plant).__name__ == "SteeringKitePlant" and steer.plant.input_kind is InputKind.HEADING_RATE
    assert RealisticSetup().controller is ControllerVariant.DYNAMIC_STEERING
    with pytest.raises(ConfigurationError, match="needs a plant with a steering actuator"):
        RealisticSetup(plant=PlantKind.KINEMATIC)
    steered = build_loop(RealisticSetup(plant=PlantKind.STEERED_KINEMATIC))
    assert steered.plant.input_kind is InputKind.STEERING  # the set steering is the command: no steering map
    wind = build_loop(old.replace(controller=ControllerVariant.WIND_FRAME, wind_direction=0.5))
    assert type(wind.controller).__name__ == "WindFrameController"
    assert wind.q0[1] == pytest.approx(0.5)  # starts on the path turned with the wind


@pytest.mark.slow
def test_wind_frame_evaluation_rotates_the_azimuth(short_runs: tuple) -> None:
    res = short_runs[0]
    turned = in_wind_frame(res, 0.3)
    assert np.allclose(turned.q[:, 1], res.q[:, 1] - 0.3) and np.array_equal(turned.q[:, 0], res.q[:, 0])
    assert np.allclose(turned.e[:, 1], res.e[:, 1] - 0.3)  # the reference is the same path at the same tau
    assert evaluated(res) is res  # a ground-frame set-up is evaluated as flown


def test_scenarios_are_registered() -> None:
    assert {"realistic-figure8", "realistic-pumping"} <= set(EXTENSION_SCENARIOS)
    sc = get_scenario("realistic-pumping")
    assert sc.duration == pytest.approx(140.0)
    assert sc.config.dt == pytest.approx(0.2) and sc.config.dead_time == pytest.approx(1.0)


def test_robustness_cells() -> None:
    cl = cells(60.0)
    factors = {c.factor for c in cl}
    assert factors == {
        "base",
        "rate-limit",
        "dead-time",
        "dead-time-error",
        "turn-gain-error",
        "turn-gain-memory",
        "glide-ratio-error",
        "kinematic-delay",
        "wind",
        "wind-known",
        "turbulence",
        "noise",
        "direction",
        "direction-ground",
        "steered",
    }
    base = [c for c in cl if c.factor == "base"]
    assert [c.setup.controller for c in base] == [ControllerVariant.DYNAMIC_STEERING, ControllerVariant.HEADING_RATE]
    assert base[1].setup == HEADING_RATE_SETUP.replace(duration=60.0)  # the earlier default, as it was
    winds = [c.setup.wind_speed for c in cl if c.factor == "wind" and c.setup.controller.name == "DYNAMIC_STEERING"]
    assert winds == [6.0, 7.0, 8.0, 10.0, 13.0]
    errs = [c.setup.turn_gain_error for c in cl if c.factor == "turn-gain-error"]
    assert errs == [-0.2, 0.2, -0.2, 0.2]
    memory = [c.setup for c in cl if c.factor == "turn-gain-memory"]
    assert [s.turn_gain_memory for s in memory] == [0.0] and memory[0].controller is ControllerVariant.DYNAMIC_STEERING
    assert RealisticSetup().turn_gain_memory == 60.0
    wf = [c for c in cl if c.factor == "direction"]
    assert [c.setup.controller for c in wf] == [ControllerVariant.WIND_FRAME] * 3
    kin = [c for c in cl if c.factor == "kinematic-delay"]
    assert [c.setup.dead_time for c in kin] == [0.0, 0.1, 0.3, 0.5, 1.0]
    assert all(c.setup.plant is PlantKind.KINEMATIC for c in kin)
    assert all(c.setup.duration == 60.0 for c in cl)
    with pytest.raises(ConfigurationError, match="factor"):
        cells(60.0, ("speed",))
    with pytest.raises(ConfigurationError, match="controller"):
        cells(60.0, ("base",), ("pid",))
    assert len(cells(60.0, ("base",), ("dynamic",))) == 1


@pytest.mark.slow
def test_robustness_quick_writes_its_table(tmp_path: object) -> None:
    out = f"{tmp_path}/rob"
    argv = ["robustness", "--quick", "--seeds", "1", "--duration", "6", "--factors", "base,noise", "--out", out]
    argv += ["--controllers", "heading-rate"]
    rc = main([*argv, "--no-progress"])
    assert rc == 0
    with open(f"{out}/robustness.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == CELL_COLUMNS
    assert [(r["factor"], r["value"]) for r in rows] == [
        ("base", "realistic-figure8"),
        ("noise", "0.005 rad"),
        ("noise", "0.02 rad"),
    ]
    for r in rows:
        assert r["runs"] == "2" and r["crashes"] == "0" and r["bad_commands"] == "0"
        assert math.isfinite(float(r["rms_dist_t20_rad"]))
    assert rows[0]["rms_dist_t20_rad"] == rows[1]["rms_dist_t20_rad"]  # the same set-up, the same runs
    with open(f"{out}/robustness_runs.csv") as fh:
        runs = list(csv.DictReader(fh))
    assert tuple(runs[0]) == RUN_COLUMNS and len(runs) == 6
    assert [(r["cell"], r["seed"]) for r in runs] == [(str(i), str(s)) for i in range(3) for s in range(2)]
    # the runs are a campaign in DIR/campaign: the base and noise 0.005 rad cells share theirs
    table = read_results(f"{out}/campaign")
    assert table.num_rows == 4 and set(table.column("status").to_pylist()) == {"ok"}
    md = (FsPath(out) / "robustness.md").read_text()
    assert "| factor | value |" in md and "realistic-figure8" in md
    assert main(["robustness", "--quick", "--out", out, "--factors", "base", "--controllers", "heading-rate"]) == 2
    assert main([*argv, "--overwrite", "--no-progress"]) == 2  # the campaign is there: --resume continues it
    before = (FsPath(out) / "robustness_runs.csv").read_text()
    assert main([*argv, "--resume", "--no-progress"]) == 0  # nothing left to fly: the tables again
    assert (FsPath(out) / "robustness_runs.csv").read_text() == before


def test_the_winch_numbers_are_fields_of_the_set_up() -> None:
    loop = build_loop(RealisticSetup(winch_low_wind=6.0, winch_full_wind=9.0, winch_reel_in=0.5, duration=10.0))
    winch = loop.winch
    assert isinstance(winch, WindAdaptiveWinch)
    assert (winch.low, winch.full, winch.reel_in) == (6.0, 9.0, 0.5)
    assert winch.min_tether_length == 150.0
    with pytest.raises(ConfigurationError, match="winch_full_wind must be > winch_low_wind = 8"):
        RealisticSetup(winch_low_wind=8.0, winch_full_wind=8.0)
    with pytest.raises(ConfigurationError, match=r"winch_reel_in must be in \[0, 1.5\] m/s"):
        RealisticSetup(winch_reel_in=2.0)
    with pytest.raises(ConfigurationError, match="winch_min_tether_length"):
        RealisticSetup(winch_min_tether_length=10.0)
