"""Campaign execution: determinism (in process, local pool, Dask), the store, resume after SIGKILL, failures, faults."""

from __future__ import annotations

import contextlib
import copy
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from kitempfc.campaign import (
    load_spec,
    parse_spec,
    plan_runs,
    read_results,
    read_series,
    register_controller,
    run_campaign,
)
from kitempfc.campaign.metrics import TIMING_METRICS
from kitempfc.cli import main
from kitempfc.control.types import StepResult
from kitempfc.errors import ConfigurationError, DataError
from kitempfc.system.plants import InputKind

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "examples" / "campaigns" / "smoke.toml"

TINY = {
    "name": "tiny",
    "duration": 2.0,
    "samples": 2,
    "series": True,
    "convergence": {"dwell": 0.5},
    "controllers": [{"name": "mpfc"}, {"name": "vf", "kind": "field"}],
    "setup": {"scenario": "nominal", "sensor": {"name": "gaussian", "sigma_q": 0.001}},
    "vary": {
        "theta0": {"kind": "uniform", "low": 0.45, "high": 0.65},
        "wind_speed": {"kind": "grid", "values": [8.0, 12.0]},
    },
    "metrics": ["converge_time", "position_error_final", "iterations_mean", "min_theta", "solve_mean", "iae"],
}


def _deterministic_columns(table):
    return [c for c in table.column_names if not (c.startswith("m_") and c[2:] in TIMING_METRICS)] + []


def _same(a, b):
    """The two tables agree bit for bit in every column but the wall times (NaN equal to NaN)."""
    cols = [c for c in _deterministic_columns(a) if c != "wall_time"]
    assert cols == [c for c in _deterministic_columns(b) if c != "wall_time"]
    for c in cols:
        x, y = a.column(c).to_numpy(zero_copy_only=False), b.column(c).to_numpy(zero_copy_only=False)
        if x.dtype.kind == "f":
            np.testing.assert_array_equal(x, y, err_msg=c)
        else:
            assert list(x) == list(y), c


@pytest.fixture(scope="module")
def tiny_local(tmp_path_factory):
    spec = parse_spec(TINY)
    out = tmp_path_factory.mktemp("tiny") / "local"
    res = run_campaign(spec, out, flush_every=3)
    return spec, out, res


def test_store_layout_schema_and_series(tiny_local):
    spec, out, res = tiny_local
    assert (res.planned, res.executed, res.failed, res.already_done) == (8, 8, 0, 0)
    manifest = json.loads((out / "campaign.json").read_text())
    assert manifest["spec_hash"] == spec.spec_hash and manifest["planned_runs"] == 8
    assert manifest["spec"]["duration"] == 2.0 and manifest["version"]
    parts = sorted(p.name for p in (out / "runs").iterdir())
    assert parts == ["part-000000000-3.parquet", "part-000000003-3.parquet", "part-000000006-2.parquet"]
    t = read_results(out)
    head = ["spec_hash", "run_id", "controller", "condition", "p_theta0", "p_wind_speed", "seed", "status", "error"]
    assert t.column_names[: len(head)] == head
    assert t.column_names[len(head) : len(head) + 2] == ["wall_time", "version"]
    assert [c for c in t.column_names if c.startswith("m_")] == [f"m_{m}" for m in spec.metric_columns]
    assert str(t.schema.field("run_id").type) == "int64" and str(t.schema.field("m_iae").type) == "double"
    assert t.column("run_id").to_pylist() == list(range(8))
    assert t.column("controller").to_pylist() == ["mpfc"] * 4 + ["vf"] * 4
    assert t.column("condition").to_pylist()[:4] == ["wind_speed=8", "wind_speed=8", "wind_speed=12", "wind_speed=12"]
    assert set(t.column("status").to_pylist()) == {"ok"} and set(t.column("error").to_pylist()) == {""}
    # MPFC converges from these states within the 2 s; the solver ran 7-12 iterations on average
    conv = np.array(t.column("m_converge_time").to_pylist()[:4])
    assert np.all(np.isfinite(conv)) and np.all(conv < 1.5)
    assert np.all(np.array(t.column("m_iterations_mean").to_pylist()[:4]) > 3)
    assert t.column("m_nonfinite_commands").to_pylist() == [0.0] * 8
    assert t.column("m_out_of_bound_commands").to_pylist() == [0.0] * 8
    assert t.column("m_crashed").to_pylist() == [0.0] * 8
    s = read_series(out, 5)
    assert s.num_rows == 20 and s.column_names[:11] == list(
        ("t", "theta", "phi", "gamma", "tau", "u_tau", "u_gamma", "e_theta", "e_phi", "e_gamma", "L")
    )
    assert s.column("theta").to_pylist()[0] == pytest.approx(t.column("p_theta0").to_pylist()[5])
    with pytest.raises(DataError, match="no time series of run 99"):
        read_series(out, 99)


def test_same_spec_twice_gives_the_same_numbers(tiny_local, tmp_path):
    _, out, _ = tiny_local
    run_campaign(parse_spec(copy.deepcopy(TINY)), tmp_path / "again")
    _same(read_results(out), read_results(tmp_path / "again"))


@pytest.mark.slow
def test_local_pool_and_dask_cluster_give_identical_results(tiny_local, tmp_path):
    from dask.distributed import LocalCluster

    spec, out, _ = tiny_local
    run_campaign(spec, tmp_path / "pool", workers=2)
    with LocalCluster(
        n_workers=2, processes=True, host="127.0.0.1", threads_per_worker=1, dashboard_address=None
    ) as cluster:
        run_campaign(spec, tmp_path / "dask", scheduler=cluster.scheduler_address)
    reference = read_results(out)
    _same(reference, read_results(tmp_path / "pool"))
    _same(reference, read_results(tmp_path / "dask"))


def test_directory_rules(tiny_local, tmp_path):
    spec, out, _ = tiny_local
    with pytest.raises(ConfigurationError, match="already holds a campaign; add --resume"):
        run_campaign(spec, out)
    other = parse_spec({**TINY, "duration": 1.0})
    with pytest.raises(ConfigurationError, match="holds another campaign"):
        run_campaign(other, out, resume=True)
    with pytest.raises(ConfigurationError, match="holds another campaign"):
        run_campaign(other, out)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x.txt").write_text("x")
    with pytest.raises(ConfigurationError, match="not empty and holds no campaign"):
        run_campaign(spec, tmp_path / "junk")
    with pytest.raises(ConfigurationError, match=r"--resume: .* not a directory"):
        run_campaign(spec, tmp_path / "nothing", resume=True)
    with pytest.raises(ConfigurationError, match="--workers"):
        run_campaign(spec, tmp_path / "w", workers=0)
    # resuming a complete campaign runs nothing
    res = run_campaign(spec, out, resume=True)
    assert (res.already_done, res.executed) == (8, 0)


def test_resume_runs_exactly_the_missing_runs(tiny_local, tmp_path):
    spec, out, _ = tiny_local
    import shutil

    part = tmp_path / "c"
    shutil.copytree(out, part)
    (part / "runs" / "part-000000003-3.parquet").unlink()
    (part / "runs" / ".tmp-deadbeef-part-000000003-3.parquet").write_bytes(b"half a file")
    res = run_campaign(spec, part, resume=True)
    assert (res.already_done, res.executed) == (5, 3)
    assert not list((part / "runs").glob(".tmp-*"))
    _same(read_results(out), read_results(part))


class _Straight:
    """A controller of the test: flies straight (u_gamma = 0), the virtual point standing still."""

    command_kind = InputKind.HEADING_RATE
    command_bound = 1.0

    def __init__(self, setup):
        self.dt = setup.config.dt
        self.kite = setup.kite

    def reset(self, tau=None):
        pass

    def set_path(self, path):
        pass

    def step(self, q, *, wind=None, tether_length=None, reel_rate=0.0):
        return StepResult(np.zeros(2), 0.0, np.zeros(3), True, "ok", 0, 0.0)


def test_failed_and_crashed_runs_are_recorded_and_do_not_stop_the_campaign(tmp_path):
    register_controller("test-straight", lambda spec, setup: _Straight(setup))
    data = {
        "name": "bad",
        "duration": 3.0,
        "controllers": [{"name": "mpfc"}, {"name": "straight", "kind": "test-straight"}],
        # theta0 = 2.0 is outside Q: the run fails; from (0.06, 0, pi) the straight flight leaves Q (a crash);
        # MPFC turns the kite round, below 0.05 rad on the way (a crash too, the run goes on)
        "vary": {
            "theta0": {"kind": "list", "values": [0.5, 2.0, 0.06]},
            "gamma0": {"kind": "list", "values": [0.0, 0.0, 3.141592653589793]},
        },
    }
    spec = parse_spec(data)
    res = run_campaign(spec, tmp_path / "bad")
    assert (res.executed, res.failed, res.crashed) == (6, 2, 2)
    t = read_results(tmp_path / "bad").to_pydict()
    assert t["status"] == ["ok", "failed", "ok"] * 2
    assert t["error"][0] == "" and t["error"][2] == ""
    assert "StateError" in t["error"][1] and "initial state" in t["error"][1]
    assert "left the state space Q" in t["error"][5]
    crashed = t["m_crashed"]
    assert crashed[0] == crashed[3] == 0.0 and math.isnan(crashed[1]) and crashed[2] == crashed[5] == 1.0
    assert t["m_min_theta"][2] <= 0.05 < t["m_min_theta"][0]
    assert math.isfinite(t["m_converge_time"][0]) and math.isnan(t["m_converge_time"][1])
    assert math.isnan(t["m_converge_time"][5]) and math.isnan(t["m_min_theta"][5])


def test_fault_campaign_applies_no_bad_command(tmp_path):
    data = {
        "name": "faults",
        "duration": 4.0,
        "samples": 2,
        "controllers": [{"name": "mpfc"}],
        "faults": {"nan_rate": 0.1, "freeze_rate": 0.05, "dropout_rate": 0.1, "solver_rate": 0.2},
        "vary": {"theta0": {"kind": "uniform", "low": 0.45, "high": 0.65}},
        "metrics": ["position_error_final", "failures", "min_theta"],
    }
    spec = parse_spec(data)
    run_campaign(spec, tmp_path / "f")
    t = read_results(tmp_path / "f").to_pydict()
    assert t["status"] == ["ok", "ok"]
    for name in ("faults_nan", "faults_frozen", "faults_dropout", "faults_solver"):
        assert sum(t[f"m_{name}"]) > 0, (name, t[f"m_{name}"])
    assert t["m_nonfinite_commands"] == [0.0, 0.0] and t["m_out_of_bound_commands"] == [0.0, 0.0]
    # a limited solve does not converge: its input comes from the fallback chain
    assert all(f >= 1 for f in t["m_fallback_steps"]) and all(f >= 1 for f in t["m_failures"])
    # stale and missing measurements cost accuracy (about half the samples of a run may be faulted) but no crash
    assert all(math.isfinite(e) and e < 0.5 for e in t["m_position_error_final"])
    assert t["m_crashed"] == [0.0, 0.0] and min(t["m_min_theta"]) > 0.05
    # the same faults again: the schedule comes from the seed
    run_campaign(spec, tmp_path / "g")
    assert read_results(tmp_path / "g").to_pydict()["m_faults_nan"] == t["m_faults_nan"]
    # without the wrapper the set-up's estimator gets the NaN: the pass-through estimator holds it itself
    unguarded = parse_spec({**data, "faults": {"nan_rate": 0.2, "guard": False}})
    run_campaign(unguarded, tmp_path / "u")
    u = read_results(tmp_path / "u").to_pydict()
    assert u["status"] == ["ok", "ok"] and sum(u["m_faults_nan"]) > 0
    assert u["m_nonfinite_commands"] == [0.0, 0.0] and u["m_crashed"] == [0.0, 0.0]


def test_solver_faults_need_the_converged_sqp(tmp_path):
    spec = parse_spec(
        {"name": "x", "duration": 1.0, "controllers": [{"name": "vf", "kind": "field"}], "faults": {"solver_rate": 0.5}}
    )
    with pytest.raises(ConfigurationError, match="solver_rate needs a controller with the converged SQP"):
        run_campaign(spec, tmp_path / "x")


def test_cli_errors_are_one_line_with_status_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[[controllers]]\nname = "mpfc"\n[vary.theta0]\nkind = "uniform"\nlow = 1\nhigh = 0\n')
    assert main(["campaign", str(bad), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("kitempfc: error: vary.theta0: uniform needs low < high") and "\n" not in err
    with pytest.raises(SystemExit) as info:
        main(["campaign", str(bad), "--workers", "0"])
    assert info.value.code == 2


def _rows(directory: Path) -> int:
    n = 0
    for p in (directory / "runs").glob("part-*.parquet"):
        with contextlib.suppress(OSError):  # a part being replaced
            n += pq.read_metadata(p).num_rows
    return n


@pytest.mark.slow
def test_resume_after_sigkill_gives_every_run_exactly_once(tmp_path):
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-m", "kitempfc.cli", "campaign", str(SMOKE), "--out", str(out), "--no-progress"]
    planned = len(plan_runs(load_spec(SMOKE)))
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "runs").is_dir() and _rows(out) >= planned // 2:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the campaign finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    done = _rows(out)
    assert 0 < done < planned
    resumed = subprocess.run([*cmd, "--resume"], env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{planned} runs planned, {done} already done, {planned - done} run now" in resumed.stdout
    ids = read_results(out).column("run_id").to_pylist()
    assert ids == list(range(planned))
    assert not list((out / "runs").glob(".tmp-*"))


def test_an_unreachable_scheduler_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    from kitempfc.campaign import runner

    monkeypatch.setattr(runner, "CONNECT_TIMEOUT", 1.0)
    with pytest.raises(
        ConfigurationError, match=r"--scheduler 'tcp://127.0.0.1:1': cannot connect to a Dask scheduler"
    ):
        run_campaign(parse_spec(TINY), tmp_path / "x", scheduler="tcp://127.0.0.1:1")
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_sigterm_keeps_the_finished_runs_and_says_so(tmp_path):
    out = tmp_path / "terminated"
    longer = tmp_path / "longer.toml"  # the smoke campaign with enough runs to be caught running
    longer.write_text(SMOKE.read_text().replace("samples = 3", "samples = 60"))
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-m", "kitempfc.cli", "campaign", str(longer), "--out", str(out), "--no-progress"]
    planned = len(plan_runs(load_spec(longer)))
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "runs").is_dir() and _rows(out) >= 1:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the campaign finished before it could be terminated"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143
    assert err.strip().splitlines()[-1] == (
        "kitempfc: terminated (SIGTERM); the completed runs are stored in the output directory; "
        "run again with --resume for the others"
    )
    assert 0 < _rows(out) < planned
