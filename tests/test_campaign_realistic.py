"""Realistic runs in a campaign (kitempfc.campaign.realistic) and the robustness sweep as a campaign."""

from __future__ import annotations

import dataclasses
import enum
import math
import tomllib
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import pytest

from kitempfc.analysis.metrics import compute_metrics, distance_series
from kitempfc.campaign import load_spec, parse_spec, plan_runs, read_results, run_campaign
from kitempfc.campaign.execute import RealisticRun, describe
from kitempfc.campaign.realistic import field_names, plain_value, setup_value
from kitempfc.errors import ConfigurationError
from kitempfc.experiments.robustness import cells, robustness_spec, run_rows
from kitempfc.sim.realistic import (
    U_GAMMA_MAX,
    ControllerVariant,
    PlantKind,
    RealisticSetup,
    evaluated,
    run_setup,
)

EXAMPLES = FsPath(__file__).resolve().parent.parent / "examples" / "campaigns"


def _spec(**extra: Any) -> dict[str, Any]:
    return {"name": "r", "duration": 6.0, "realistic": {}, **extra}


def _setups_of(spec: Any) -> list[RealisticSetup]:
    out = []
    for run in plan_runs(spec):
        d = describe(spec, run)
        assert isinstance(d, RealisticRun)
        out.append(d.setup)
    return out


def _setups(spec_data: dict[str, Any]) -> list[RealisticSetup]:
    return _setups_of(parse_spec(spec_data))


# ------------------------------------------------------------------ the generic mapping
def test_every_field_maps_from_its_toml_value() -> None:
    default = RealisticSetup()
    table = {f.name: plain_value(f.name, f.name, getattr(default, f.name)) for f in dataclasses.fields(default)}
    assert set(table) == set(field_names())
    assert all(isinstance(x, (str, int, float, bool)) for x in table.values())  # TOML values, enums by name
    data = {"name": "r", "realistic": table}
    assert _setups(data) == [default]
    assert table["steering_rate_limit"] == 0.26
    assert tomllib.loads("x = inf")["x"] == math.inf  # TOML writes the field's "none" as inf
    inf = _setups({"name": "r", "realistic": {**table, "steering_rate_limit": math.inf}})
    assert inf == [default.replace(steering_rate_limit=math.inf)]


def test_every_enum_member_by_name() -> None:
    for f in dataclasses.fields(RealisticSetup):
        kind = type(getattr(RealisticSetup(), f.name))
        if issubclass(kind, enum.Enum):
            for member in kind:
                assert setup_value(f"realistic.{f.name}", f.name, member.name) is member


def test_table_overrides_and_seeds() -> None:
    data = _spec(
        realistic={
            "plant": "KINEMATIC",
            "controller": "HEADING_RATE",
            "dead_time": 0,
            "steering_rate_limit": math.inf,
        },
        controllers=[{"name": "ground"}, {"name": "wind", "realistic": {"controller": "WIND_FRAME"}}],
        vary={"noise_sigma": {"kind": "grid", "values": [0.005, 0.02]}},
        samples=2,
    )
    setups = _setups(data)
    assert len(setups) == 8
    assert all(s.plant is PlantKind.KINEMATIC and s.dead_time == 0.0 and s.duration == 6.0 for s in setups)
    assert [s.controller for s in setups] == [ControllerVariant.HEADING_RATE] * 4 + [ControllerVariant.WIND_FRAME] * 4
    assert [s.noise_sigma for s in setups[:4]] == [0.005, 0.005, 0.02, 0.02]
    # the set-up's seed is the point's: another for each sample, the same for both controllers (paired runs)
    assert len({s.seed for s in setups[:4]}) == 4 and [s.seed for s in setups[:4]] == [s.seed for s in setups[4:]]
    # a seed given (or varied) is the set-up's seed
    fixed = _setups(_spec(vary={"seed": {"kind": "grid", "values": [0, 1, 2]}}))
    assert [s.seed for s in fixed] == [0, 1, 2]
    # 2 for 2.0 and reordered keys: the same campaign
    a = parse_spec(_spec(realistic={"dead_time": 1, "plant": "POINT_MASS"}))
    b = parse_spec(_spec(realistic={"plant": "POINT_MASS", "dead_time": 1.0}))
    assert a.spec_hash == b.spec_hash and a.normalised()["realistic"] == {"dead_time": 1.0, "plant": "POINT_MASS"}
    assert "setup" not in a.normalised()
    assert {"converged", "rms_distance_t20", "max_distance_after_convergence_m", "bad_commands"} <= set(
        a.metric_columns
    )


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"realistic": {"plant": "POINTMASS"}}, r"realistic.plant = 'POINTMASS'.*PlantKind member: KINEMATIC"),
        ({"realistic": {"dead_time": "1 s"}}, r"realistic.dead_time = '1 s'.*allowed: a number"),
        ({"realistic": {"seed": 1.5}}, r"realistic.seed = 1.5.*a whole number"),
        ({"realistic": {"plant": True}}, r"realistic.plant = True"),
        ({"realistic": {"speed": 3.0}}, r"realistic.speed: 'speed' is not a field of RealisticSetup; allowed: plant"),
        ({"realistic": {"dead_time": 5.0}}, r"^realistic: dead_time must be in \[0, 2\] s, got 5.0"),
        ({"realistic": {"controller": "DYNAMIC_STEERING", "plant": "KINEMATIC"}}, r"DYNAMIC_STEERING"),
        ({"realistic": 3}, r"realistic must be a table"),
        ({"realistic": {"duration": 5.0}}, r"duration and realistic.duration"),
        ({"setup": {"scenario": "nominal"}}, r"setup: a spec with \[realistic\]"),
        (
            {"controllers": [{"name": "a", "kind": "mpfc"}]},
            r"controllers\[0\].kind: unknown key.*allowed in controllers",
        ),
        (
            {"controllers": [{"name": "a", "realistic": {"controller": "WINDFRAME"}}]},
            r"controllers\[0\].realistic.controller = 'WINDFRAME'.*WIND_FRAME",
        ),
        (
            {"controllers": [{"name": "a", "realistic": {"wind_direction": 2.0}}]},
            r"with controllers\[a\].realistic: wind_direction must be in",
        ),
        ({"vary": {"wind_speed": {"kind": "grid", "target": "wind.speed", "values": [7.0]}}}, r"'realistic.<field>'"),
        ({"vary": {"gusts": {"kind": "grid", "values": [7.0]}}}, r"vary.gusts.target is needed"),
        ({"vary": {"plant": {"kind": "uniform", "low": 0.0, "high": 1.0}}}, r"vary.plant: kind 'uniform' draws"),
        ({"vary": {"dead_time": {"kind": "seed"}}}, r"vary.dead_time: kind 'seed' draws whole numbers"),
        (
            {"vary": {"plant": {"kind": "list", "values": ["KINEMATIC", "KITE"]}}},
            r"vary.plant.values\[1\] = 'KITE'.*PlantKind",
        ),
    ],
)
def test_realistic_spec_errors(change: dict[str, Any], match: str) -> None:
    data = _spec()
    for key, value in change.items():
        data[key] = value
    with pytest.raises(ConfigurationError, match=match):
        parse_spec(data)


def test_a_scenario_spec_refuses_realistic_targets() -> None:
    data = {
        "name": "s",
        "controllers": [{"name": "mpfc"}],
        "vary": {"x": {"kind": "grid", "target": "realistic.dead_time", "values": [0.0]}},
    }
    with pytest.raises(ConfigurationError, match=r"needs a \[realistic\] table"):
        parse_spec(data)


def test_a_bad_combination_is_refused_before_any_run(tmp_path: FsPath) -> None:
    # each value is fine alone; the second case reels out faster than half the wind
    data = _spec(
        realistic={"reel_out_speed": 2.0},
        vary={"wind_speed": {"kind": "list", "values": [10.0, 3.0]}},
    )
    spec = parse_spec(data)
    with pytest.raises(ConfigurationError, match=r"run 1 \(controller 'realistic', case=1\): reel_out_speed must be <"):
        run_campaign(spec, tmp_path / "c")
    assert read_results(tmp_path / "c").num_rows == 0


# ------------------------------------------------------------------ the shipped specs
def test_hand_written_example_spec() -> None:
    spec = load_spec(EXAMPLES / "realistic.toml")
    runs = plan_runs(spec)
    assert [c.label for c in spec.controllers] == ["ground-frame", "wind-frame"] and len(runs) == 32
    setups = _setups_of(spec)
    assert {s.controller for s in setups[:16]} == {ControllerVariant.HEADING_RATE}
    assert {s.controller for s in setups[16:]} == {ControllerVariant.WIND_FRAME}
    assert sorted({s.wind_direction for s in setups}) == [0.0, math.radians(30.0)]
    assert all(s.plant is PlantKind.POINT_MASS and s.dead_time == 1.0 and s.duration == 60.0 for s in setups)
    assert [s.seed for s in setups[:16]] == [s.seed for s in setups[16:]]


def test_shipped_robustness_spec_is_the_sweep() -> None:
    cell_list = cells(120.0)
    spec = robustness_spec(cell_list, 20)
    shipped = load_spec(EXAMPLES / "robustness.toml")
    assert shipped.spec_hash == spec.spec_hash
    setups = set(_setups_of(shipped))
    assert setups == {c.setup.replace(seed=s) for c in cell_list for s in range(20)}
    assert len(plan_runs(shipped)) == 20 * len({c.setup for c in cell_list})  # cells with one set-up share runs


def test_run_rows_from_campaign_rows() -> None:
    # base and dead time 1 s are one set-up: one run per seed serves both cells
    chosen = [
        c
        for c in cells(6.0, ("base", "dead-time"), ("heading-rate",))
        if c.value in ("realistic-figure8", "1 s", "0 s")
    ]
    spec = robustness_spec(chosen, 2)
    planned = plan_runs(spec)
    assert len(planned) == 4
    metrics = dict.fromkeys((f"m_{m}" for m in spec.metric_columns), 0.5)
    rows = [
        {"run_id": r.run_id, "status": "ok", "error": "", "wall_time": 1.0, **metrics, "m_failures": 2.0}
        for r in planned
    ]
    rows[1].update(error="StateError: the plant left the state space Q", m_crashed=1.0)
    rows[2].update(status="failed", error="StateError: refused")
    out = run_rows(spec, chosen, rows)
    assert [(r["cell"], r["seed"]) for r in out] == [(i, s) for i in range(3) for s in range(2)]
    by = {(r["cell"], r["seed"]): r for r in out}
    for cell in (0, 2):  # the two cells of the one set-up have the same rows
        assert {k: v for k, v in by[(cell, 0)].items() if k not in ("cell", "value", "factor")} == {
            k: v for k, v in by[(0, 0)].items() if k not in ("cell", "value", "factor")
        }
    ok = next(r for r in out if r["error"] == "")
    assert ok["failures"] == 2 and isinstance(ok["failures"], int) and ok["solve_mean_ms"] == 500.0
    ended = [r for r in out if r["error"]]
    assert {r["error"] for r in ended} == {rows[1]["error"], rows[2]["error"]}
    assert all(r["crashed"] == 1 and r["converged"] == 0 and "rms_dist_t20" not in r for r in ended)


# ------------------------------------------------------------------ flights
def _direct(setup: RealisticSetup) -> dict[str, Any]:
    """The per-run numbers of ``setup`` flown by run_setup and evaluated in its frame, computed here."""
    res = evaluated(run_setup(setup))
    m = compute_metrics(res)
    d = distance_series(res)
    conv = bool(np.isfinite(m.converge_time))
    after = res.t >= m.converge_time - 1e-9
    u = res.u[res.sampled]
    inside = np.isfinite(u).all(axis=1) & (u[:, 0] >= -1e-9) & (np.abs(u[:, 1]) <= U_GAMMA_MAX + 1e-9)
    return {
        "crashed": int(m.crashed),
        # converged: by the rule and for at least the second half of the run
        "converged": int(conv and m.converge_time <= 0.5 * setup.duration + 1e-9),
        "converge_time": m.converge_time,
        "rms_dist": m.rms_distance_after_convergence,
        "rms_dist_m": m.rms_distance_after_convergence_m,
        "max_dist": float(np.max(d[after])) if conv else math.nan,
        "max_dist_m": float(np.max(d[after] * res.L[after])) if conv else math.nan,
        "rms_dist_t20": float(np.sqrt(np.mean(d[res.t >= min(20.0, 0.5 * setup.duration)] ** 2))),
        "bad_commands": int(np.sum(~inside)),
        "aliasing": int(m.aliasing),
        "stalled": int(m.stalled),
        "failures": m.failures,
        "fallbacks": int(sum(1 for f, s in zip(res.fallback, res.sampled, strict=True) if s and f)),
        "wind_estimated_final": float(np.hypot(*res.wind_estimated[-1])),
    }


@pytest.mark.slow
def test_robustness_cells_as_a_campaign_reproduce_run_setup(tmp_path: FsPath) -> None:
    # a point-mass cell that converges within 6 s and a wind-frame cell (judged in the wind frame)
    chosen = [
        c
        for c in cells(6.0, ("dead-time", "direction"), ("heading-rate",))
        if (c.factor, c.value) in {("dead-time", "0 s"), ("direction", "30 deg")}
    ]
    spec = robustness_spec(chosen, 2)
    run_campaign(spec, tmp_path / "c", workers=1)
    rows = run_rows(spec, chosen, read_results(tmp_path / "c").to_pylist())
    assert [(r["cell"], r["seed"]) for r in rows] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert any(math.isfinite(r["converge_time"]) for r in rows)
    for r in rows:
        expected = _direct(chosen[r["cell"]].setup.replace(seed=r["seed"]))
        for key, x in expected.items():
            same = r[key] == x or (math.isnan(r[key]) and math.isnan(x))
            assert same and type(r[key]) is type(x), (r["cell"], r["seed"], key, r[key], x)
        assert r["error"] == "" and r["solve_mean_ms"] > 0


@pytest.mark.slow
def test_realistic_runs_with_faults_and_series(tmp_path: FsPath) -> None:
    data = _spec(
        duration=3.0,
        realistic={"plant": "STEERED_KINEMATIC", "dead_time": 0.0},
        faults={"nan_rate": 0.2},
        series=True,
    )
    spec = parse_spec(data)
    run_campaign(spec, tmp_path / "c")
    row = read_results(tmp_path / "c").to_pylist()[0]
    assert row["status"] == "ok" and row["error"] == "" and row["m_crashed"] == 0.0
    assert row["m_faults_nan"] > 0 and row["m_bad_commands"] == 0.0
    assert math.isfinite(row["m_rms_distance_t20"]) and math.isfinite(row["m_wind_estimated_final"])


@pytest.mark.slow
def test_a_dynamic_steering_cell_flies_as_run_setup_does(tmp_path: FsPath) -> None:
    # the campaign flies the whole set-up: in weak wind its winch stops reeling out as run_setup's does
    chosen = [c for c in cells(6.0, ("wind",), ("dynamic",)) if c.value == "6 m/s"]
    spec = robustness_spec(chosen, 1)
    run_campaign(spec, tmp_path / "c", workers=1)
    row = read_results(tmp_path / "c").to_pylist()[0]
    direct = run_setup(chosen[0].setup.replace(seed=0))
    assert direct.z[-1] < direct.z[0] == 1.0  # the winch stopped reeling out
    d = distance_series(direct)
    assert row["m_rms_distance_t20"] == float(np.sqrt(np.mean(d[direct.t >= 3.0] ** 2)))
