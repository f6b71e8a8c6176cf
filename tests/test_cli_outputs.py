"""Command line: argument checks before any work, the output-directory policy, signals, the compiler warning."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import pytest

from kitempfc._build import cache_store, codegen
from kitempfc.analysis import report
from kitempfc.cli import main
from kitempfc.errors import PerformanceWarning
from kitempfc.sim.scenarios import SCENARIOS, Scenario
from kitempfc.sim.simulate import SimulationResult

SRC = Path(__file__).resolve().parents[1] / "src"


def _one_error_line(err: str) -> str:
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("kitempfc: error: "), err
    assert "Traceback" not in err
    return err


@pytest.fixture(scope="module")
def short_result() -> SimulationResult:
    return SCENARIOS["no-terminal"].run(duration=2.0)


class _Runs:
    """Stand-in for Scenario.run: records the calls, returns ``result`` or runs ``action``."""

    def __init__(self, result: SimulationResult | None, action: Callable[[int], None] | None = None) -> None:
        self.calls: list[str] = []
        self.result = result
        self.action = action

    def __call__(self, *args: object, **kwargs: object) -> SimulationResult:
        name = str(getattr(args[0], "name", args[0])) if args else "?"
        self.calls.append(name)
        if self.action is not None:
            self.action(len(self.calls))
        if self.result is None:
            raise AssertionError(f"{name} was run")
        return self.result

    def patch(self, monkeypatch: pytest.MonkeyPatch) -> _Runs:
        def run(sc: Scenario, **kwargs: object) -> SimulationResult:
            return self(sc, **kwargs)

        monkeypatch.setattr(Scenario, "run", run)
        return self


@pytest.fixture
def no_runs(monkeypatch: pytest.MonkeyPatch) -> _Runs:
    return _Runs(None).patch(monkeypatch)


@pytest.fixture
def fake_runs(monkeypatch: pytest.MonkeyPatch, short_result: SimulationResult) -> _Runs:
    return _Runs(short_result).patch(monkeypatch)


# ------------------------------------------------------------------ durations
@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e12", "100001", "-1", "0", "abc", ""])
def test_bad_duration_is_refused_before_any_work(
    value: str, tmp_path: Path, no_runs: _Runs, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "nominal", f"--duration={value}", "--out", str(tmp_path / "out"), "--no-progress"])
    assert exc.value.code == 2
    err = _one_error_line(capsys.readouterr().err)
    assert f"argument --duration: must be a finite number of seconds, 0 < S <= 100000; got {value!r}" in err
    assert no_runs.calls == [] and not (tmp_path / "out").exists()


def test_duration_shorter_than_a_sample_is_refused(
    tmp_path: Path, no_runs: _Runs, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["run", "nominal", "--duration", "0.05", "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert "--duration must be at least one sample of scenario nominal, dt = 0.1 s; got 0.05" in err
    assert no_runs.calls == []


def test_bench_and_study_numbers_are_checked(no_runs: _Runs, capsys: pytest.CaptureFixture[str]) -> None:
    for argv, expected in (
        (["bench", "--duration", "nan"], "argument --duration: must be a finite number of seconds"),
        (["bench", "--reps", "0"], "argument --reps: must be a whole number, 1 <= n <= 1000; got '0'"),
        (["study", "--seed", "-1"], "argument --seed: must be a whole number, 0 <= n <= 4294967295; got '-1'"),
        (["study", "--spread", "inf"], "argument --spread: must be a finite number > 0; got 'inf'"),
        (["study", "--map-points", "1e9"], "argument --map-points: must be a whole number, 2 <= n <= 4000"),
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        assert expected in _one_error_line(capsys.readouterr().err)


# ------------------------------------------------------------------ --out checks
def _unusable_outs(tmp_path: Path) -> list[tuple[str, str]]:
    plain = tmp_path / "plain-file"
    plain.write_text("x")
    return [
        (str(plain), "exists and is not a directory"),
        (str(plain / "sub"), f"cannot be created: {plain} is not a directory"),
        (str(plain / "a" / "b"), f"cannot be created: {plain} is not a directory"),
        ("", "is empty"),
        ("bad\0name", "contains a NUL character"),
        (str(tmp_path / ("x" * 300)), "cannot be used: [Errno 36] File name too long"),
    ]


@pytest.mark.parametrize("command", ["run", "reproduce", "bench", "study"])
def test_unusable_out_is_refused_before_any_work(
    command: str, tmp_path: Path, no_runs: _Runs, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from kitempfc.experiments import bench, study

    monkeypatch.setattr(bench, "_bench_one", no_runs)
    monkeypatch.setattr(study, "initial_states", no_runs)
    before = sorted(os.listdir(tmp_path))
    prefix = {"run": ["run", "nominal"], "reproduce": ["reproduce"], "bench": ["bench"], "study": ["study"]}[command]
    for out, why in _unusable_outs(tmp_path):
        before = sorted(os.listdir(tmp_path))
        assert main([*prefix, "--out", out, "--no-progress"] if command != "bench" else [*prefix, "--out", out]) == 2
        err = _one_error_line(capsys.readouterr().err)
        assert why in err and "allowed: a new directory" in err
        assert sorted(os.listdir(tmp_path)) == before
    assert no_runs.calls == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes regardless of the permission bits")
def test_read_only_out_is_refused(tmp_path: Path, no_runs: _Runs, capsys: pytest.CaptureFixture[str]) -> None:
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    try:
        assert main(["run", "nominal", "--out", str(ro), "--no-progress"]) == 2
        assert "is a directory you cannot write to" in _one_error_line(capsys.readouterr().err)
        assert main(["run", "nominal", "--out", str(ro / "new"), "--no-progress"]) == 2
        assert f"cannot be created: {ro} is not writable" in _one_error_line(capsys.readouterr().err)
    finally:
        ro.chmod(0o755)
    assert no_runs.calls == []


def test_not_writable_by_access_rules_is_refused(
    tmp_path: Path, no_runs: _Runs, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The check follows ``os.access`` (so it also holds as root, where permission bits do not stop writes)."""
    monkeypatch.setattr(report.os, "access", lambda path, mode: False)
    assert main(["run", "nominal", "--out", str(tmp_path), "--no-progress"]) == 2
    assert "is a directory you cannot write to" in _one_error_line(capsys.readouterr().err)
    assert main(["run", "nominal", "--out", str(tmp_path / "new"), "--no-progress"]) == 2
    assert f"cannot be created: {tmp_path} is not writable" in _one_error_line(capsys.readouterr().err)
    assert no_runs.calls == []


def test_os_error_while_writing_is_one_line(
    tmp_path: Path, fake_runs: _Runs, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def full(*args: object, **kwargs: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device", "summary.csv")

    monkeypatch.setattr(report, "write_summary", full)
    out = tmp_path / "out"
    assert main(["run", "nominal", "--out", str(out), "--no-progress", "--no-plots"]) == 2
    assert _one_error_line(capsys.readouterr().err) == "kitempfc: error: No space left on device: summary.csv\n"
    assert os.listdir(tmp_path) == []  # neither the output nor its staging directory


# ------------------------------------------------------------------ the output-directory policy
def test_second_run_into_a_results_directory_needs_overwrite(
    tmp_path: Path, fake_runs: _Runs, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "res"
    assert main(["run", "nominal", "--out", str(out), "--no-progress"]) == 0
    first = sorted(os.listdir(out))
    assert first == [
        report.MANIFEST,
        "nominal.csv",
        "nominal_flight.png",
        "nominal_states.png",
        "summary.csv",
        "summary.md",
    ]
    manifest = json.loads((out / report.MANIFEST).read_text())
    assert manifest == {"command": "run nominal", "files": first[1:]}
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()

    assert main(["run", "pumping-cycle", "--out", str(out), "--no-progress", "--no-plots"]) == 2
    err = _one_error_line(capsys.readouterr().err)
    assert f"--out {str(out)!r} already holds kitempfc results (.kitempfc-results, nominal.csv, " in err
    assert "and --overwrite is not given" in err
    assert sorted(os.listdir(out)) == sorted([*first, "notes.txt"])  # untouched
    assert fake_runs.calls == ["nominal"]  # refused before the run

    assert main(["run", "pumping-cycle", "--out", str(out), "--no-progress", "--no-plots", "--overwrite"]) == 0
    # the old results are gone (no stale PNGs beside the new CSV), the user's file stays
    assert sorted(os.listdir(out)) == [report.MANIFEST, "notes.txt", "pumping-cycle.csv", "summary.csv", "summary.md"]
    assert len((out / "summary.csv").read_text().splitlines()) == 2  # header and this run's row only
    assert (out / "notes.txt").read_text() == "mine"


def test_results_written_before_the_manifest_are_recognised(
    tmp_path: Path, no_runs: _Runs, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "old"
    out.mkdir()
    (out / "summary.csv").write_text("old")
    (out / "fig2_flight.png").write_text("old")
    assert main(["reproduce", "--out", str(out), "--no-progress"]) == 2
    assert "already holds kitempfc results (fig2_flight.png, summary.csv)" in _one_error_line(capsys.readouterr().err)


def test_directory_without_results_is_written_into(
    tmp_path: Path, fake_runs: _Runs, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "work"
    out.mkdir()
    (out / "study").mkdir()  # e.g. the default output of 'kitempfc study'
    (out / "README").write_text("mine")
    assert main(["run", "no-terminal", "--out", str(out), "--no-progress", "--no-plots"]) == 0
    assert sorted(os.listdir(out)) == [
        report.MANIFEST,
        "README",
        "no-terminal.csv",
        "study",
        "summary.csv",
        *["summary.md"],
    ]
    assert "time series:" in capsys.readouterr().out


def test_bench_out_follows_the_policy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    from kitempfc.errors import ConfigurationError
    from kitempfc.experiments import bench

    out = tmp_path / "bench"
    out.mkdir()
    (out / "bench.json").write_text("{}")
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    with pytest.raises(ConfigurationError, match=r"already holds kitempfc results \(bench.json\)"):
        bench.run(parser.parse_args(["--quick", "--out", str(out)]))


# ------------------------------------------------------------------ interrupts
def test_interrupted_reproduce_leaves_no_results(
    tmp_path: Path, short_result: SimulationResult, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def second_is_interrupted(n: int) -> None:
        if n == 2:
            raise KeyboardInterrupt

    runs = _Runs(short_result, second_is_interrupted).patch(monkeypatch)
    out = tmp_path / "results"
    assert main(["reproduce", "--out", str(out), "--no-progress"]) == 130
    assert capsys.readouterr().err == "kitempfc: interrupted (SIGINT); no partial results were written\n"
    assert runs.calls == ["nominal", "sampled-speed"]
    assert os.listdir(tmp_path) == []  # no results directory, no staging directory

    # over earlier results with --overwrite: an interrupted run keeps the earlier results whole
    runs.action = None
    assert main(["reproduce", "--out", str(out), "--no-progress", "--scenarios", "nominal"]) == 0
    earlier = {n: (out / n).read_bytes() for n in os.listdir(out)}
    runs.calls.clear()
    runs.action = second_is_interrupted
    assert main(["reproduce", "--out", str(out), "--no-progress", "--overwrite"]) == 130
    assert {n: (out / n).read_bytes() for n in os.listdir(out)} == earlier


def _wait_for(predicate: Callable[[], bool], timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize(
    ("sig", "status", "word"), [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")]
)
def test_signal_during_a_compile_leaves_nothing_behind(tmp_path: Path, sig: int, status: int, word: str) -> None:
    """The command ends with one line; the compile cache keeps no build directory, no output is written."""
    slow_cc = tmp_path / "slowcc"
    slow_cc.write_text("#!/bin/sh\nexec sleep 120\n")
    slow_cc.chmod(0o755)
    root = tmp_path / "cache"
    env = {**os.environ, "KITEMPFC_CC": str(slow_cc), "KITEMPFC_CACHE_DIR": str(root), "PYTHONPATH": str(SRC)}
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "kitempfc.cli", "run", "nominal", "--duration", "1", "--out", str(out)]
    proc = subprocess.Popen([*cmd, "--no-progress"], env=env, stderr=subprocess.PIPE, text=True)
    try:
        # the state to wait for: a build directory holding its generated source (the compiler then runs)
        building = _wait_for(lambda: root.is_dir() and any(p.suffix == ".c" for p in root.glob(".build-*/*")), 120)
        assert building, "the compile did not start"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == status, err
    assert err.endswith(f"kitempfc: {word} ({signal.Signals(sig).name}); no partial results were written\n"), err
    assert "Traceback" not in err
    assert not [n for n in os.listdir(root) if n.startswith(".build-")]
    assert not out.exists() and not list(tmp_path.glob(".out*"))


# ------------------------------------------------------------------ compile cache: abandoned builds
def _tiny(scale: float) -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function("kmpfc_tiny_cli", [x], [scale * ca.sin(x)])


@pytest.mark.skipif(codegen.find_compiler() is None, reason="needs a C compiler")
def test_abandoned_build_directory_is_swept_by_the_next_build(tmp_path: Path) -> None:
    """A build killed outright (SIGKILL, power loss) leaves .build-*; a later build removes it after a grace period."""
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    old = root / ".build-0123456789abcdef0123-dead"
    old.mkdir()
    (old / "kmpfc_x.c").write_text("int f(void) { return 0; }\n")
    then = time.time() - cache_store._BUILD_GRACE_S - 60
    os.utime(old, (then, then))
    young = root / ".build-0123456789abcdef0123-busy"  # a build in progress in another process
    young.mkdir()
    (young / "kmpfc_y.c").write_text("int g(void) { return 0; }\n")
    (_f,), rep = codegen.compile_functions([_tiny(1.5)], "kmpfc_tiny_cli", directory=root)
    assert rep.mode == "compiled"
    assert not old.exists()
    assert young.exists()
    assert sorted(os.listdir(root)) == sorted([rep.key, young.name])


# ------------------------------------------------------------------ no compiler
@pytest.mark.parametrize("how", ["KITEMPFC_CC=none", "empty PATH"])
def test_no_compiler_warns_once_per_process(
    how: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    if how == "KITEMPFC_CC=none":
        monkeypatch.setenv("KITEMPFC_CC", "none")
        why = "compilation disabled by KITEMPFC_CC=none"
    else:
        monkeypatch.delenv("KITEMPFC_CC", raising=False)
        monkeypatch.delenv("CC", raising=False)
        monkeypatch.setenv("PATH", "")
        why = "no gcc, cc or clang on PATH"
    monkeypatch.setattr(codegen, "_WARNED_INTERPRETED", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for scale in (1.0, 2.0, 3.0):
            (_f,), rep = codegen.compile_functions([_tiny(scale)], "kmpfc_tiny_cli", directory=tmp_path)
            assert rep.mode == "interpreted"
    perf = [w for w in caught if issubclass(w.category, PerformanceWarning)]
    assert len(perf) == 1
    text = str(perf[0].message)
    assert text.startswith(f"no C compiler found ({why}): the solvers' functions run interpreted")
    assert "install a C compiler (e.g. gcc) or set CC or KITEMPFC_CC to one" in text
    assert issubclass(PerformanceWarning, UserWarning)

    monkeypatch.setenv("KITEMPFC_CACHE_DIR", str(tmp_path / "c"))
    assert main(["cache", "info"]) == 0
    out = capsys.readouterr().out
    assert f"C compiler:      none ({why}; the solvers run interpreted, install gcc or set CC)\n" in out


@pytest.mark.skipif(codegen.find_compiler() is None, reason="needs a C compiler")
def test_cache_info_names_the_compiler(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("KITEMPFC_CACHE_DIR", str(tmp_path / "c"))
    assert main(["cache", "info"]) == 0
    assert f"C compiler:      {codegen.find_compiler()}\n" in capsys.readouterr().out
