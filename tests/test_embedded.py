"""The embedded export: C99 library, strict native build, agreement with the Python SQP, bad inputs,
the C back end, the 64-bit ARM build under qemu and the Cortex-M7 build.

The builds are shared by the module (one native export with the RTI, one export without it for the
cross builds); the tests that compile are marked slow. Cross tests skip with the reason when the
Debian tool chains are missing (``.ci/run`` installs them).
"""

from __future__ import annotations

import ctypes
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import kitempfc as k
from kitempfc.embedded import CFallback, CSolverOptions, check_exportable, export_c
from kitempfc.embedded.backend import CBackend
from kitempfc.embedded.build import make, toolchains
from kitempfc.embedded.replay import Recording, record, run_replay, write_input
from kitempfc.errors import ConfigurationError

#: The first samples of the nominal run start off the path: the Python SQP finishes them with its
#: exact-Hessian stage, which the C library does not have; the replays start after them.
START = 2
TOOLS = toolchains()


@pytest.fixture(scope="module")
def nominal_run() -> k.SimulationResult:
    return k.run_scenario("nominal")


@pytest.fixture(scope="module")
def recording(nominal_run: k.SimulationResult) -> Recording:
    return record(nominal_run, k.MPFCConfig(), k.SQPOptions(), start=START)


@pytest.fixture(scope="module")
def native(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if not (TOOLS.cc and TOOLS.make):
        pytest.skip("no C compiler or make on PATH")
    out = tmp_path_factory.mktemp("export") / "mpfc"
    export_c(out, k.lemniscate(h=math.pi / 6, a=0.2))
    make(out, ["-j2"], {"CC": TOOLS.cc})
    return out


@pytest.fixture(scope="module")
def cross_src(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export-cross") / "mpfc"
    export_c(out, k.lemniscate(h=math.pi / 6, a=0.2), rti=False)
    return out


# ----------------------------------------------------------------------------- fast checks


def test_export_refuses_other_models_and_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match=r"dead_time = 0\.1 is not supported.*allowed: its default 0\.0"):
        check_exportable(k.MPFCConfig(dead_time=0.1))
    with pytest.raises(ConfigurationError, match=r"path must be a kitempfc\.Path or PathFamily"):
        export_c(tmp_path, "lemniscate")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="hessian='gauss-newton'"):
        export_c(tmp_path, k.lemniscate(), options=k.SQPOptions(hessian="exact"))
    (tmp_path / "mpfc.h").write_text("/* an earlier export */\n")
    with pytest.raises(ConfigurationError, match="already holds an export"):
        export_c(tmp_path, k.lemniscate())


def test_c_solver_options_are_validated() -> None:
    with pytest.raises(ConfigurationError, match="must be 'gauss-newton', got 'exact'"):
        CSolverOptions(sqp=k.SQPOptions(hessian="exact"))
    with pytest.raises(ConfigurationError, match="must be a CFallback"):
        CSolverOptions(fallback="none")  # type: ignore[arg-type]
    assert CSolverOptions() == CSolverOptions() and hash(CSolverOptions()) == hash(CSolverOptions())
    assert CSolverOptions(fallback=CFallback.NONE).fallback is CFallback.NONE


def test_export_writes_the_library_and_its_configuration(tmp_path: Path) -> None:
    res = export_c(tmp_path / "x", k.lemniscate(h=0.5, a=0.25), k.MPFCConfig(horizon=8), rti=False)
    assert (res.n_w, res.n_g, res.n_v, res.n_p) == (8 * 6 + 4, 4 * 9 + 2, 16, 12)
    assert set(res.files) >= {
        "mpfc.h",
        "mpfc.c",
        "mpfc_qp.c",
        "mpfc_config.h",
        "mpfc_model_sqp.c",
        "Makefile",
        "main.c",
    }
    cfg = (tmp_path / "x" / "mpfc_config.h").read_text()
    assert "#define MPFC_N 8\n" in cfg and "#define MPFC_RTI 0\n" in cfg
    assert "#define MPFC_DEFAULT_PATH {0.5, 0.25}" in cfg
    # no heap and no mutable globals in the handwritten library
    lib = (tmp_path / "x" / "mpfc.c").read_text() + (tmp_path / "x" / "mpfc_qp.c").read_text()
    assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", lib)
    assert not re.search(r"^\s*static (?!const)[^(]*[;=]", lib, re.M)
    assert re.search(r"^\s*static (?!const)[^(]*[;=]", "static int calls = 0;\n", re.M)  # the check bites


# ------------------------------------------------------------------------ native, slow


@pytest.mark.slow
def test_native_build_is_strict_and_the_example_flies(native: Path) -> None:
    mk = (native / "Makefile").read_text()
    assert "STRICT = -std=c99 $(OPT) $(PIC) -Wall -Wextra -Werror -pedantic" in mk
    out = subprocess.run([str(native / "build" / "mpfc_example")], capture_output=True, text=True, check=True).stdout
    m = re.search(r"workspace (\d+) bytes, (\d+) of (\d+) steps not converged", out)
    assert m is not None, out
    assert int(m.group(3)) == 300 and int(m.group(2)) < 30


@pytest.mark.slow
def test_replay_agrees_with_the_python_sqp(native: Path, recording: Recording, tmp_path: Path) -> None:
    write_input(recording, tmp_path / "in.txt")
    out = run_replay(native / "build" / "mpfc_replay", tmp_path / "in.txt")
    assert out.u.shape == recording.u.shape == (300 - START - 1, 2)
    assert (out.status == 0).all()
    assert np.abs(out.u - recording.u).max() <= 1e-9
    assert 3 <= out.iterations.mean() <= 12
    assert out.hot_accepted.sum() > 0.5 * out.qp_solves.sum()


@pytest.mark.slow
def test_rti_replay_agrees_with_the_python_rti(native: Path, nominal_run: k.SimulationResult, tmp_path: Path) -> None:
    rec = record(nominal_run, k.MPFCConfig(), k.RTIOptions(), start=START)
    write_input(rec, tmp_path / "rti.txt", rti=True)
    out = run_replay(native / "build" / "mpfc_replay", tmp_path / "rti.txt")
    assert (out.status == 0).all() and (out.iterations == 1).all()
    assert np.abs(out.u - rec.u).max() <= 1e-9


@pytest.mark.slow
def test_bad_states_return_an_error_status_and_a_finite_input(
    native: Path, recording: Recording, tmp_path: Path
) -> None:
    q = recording.q[:12].copy()
    q[4] = (math.nan, 0.1, 0.0)
    q[5] = (2.0, 0.0, 0.0)  # theta outside Q
    q[6] = (0.5, -1.6, 0.0)  # phi outside Q
    q[7] = (0.5, 0.0, math.inf)
    rec = Recording(**{**recording.__dict__, "q": q})
    write_input(rec, tmp_path / "bad.txt")
    out = run_replay(native / "build" / "mpfc_replay", tmp_path / "bad.txt")
    assert out.status[4:8].tolist() == [-1, -1, -1, -1]
    assert np.isfinite(out.u).all()
    assert (out.u[:, 0] >= 0).all() and (np.abs(out.u[:, 1]) <= 20.0).all()
    assert (out.status[:4] == 0).all() and out.status[8] == 0  # the controller carries on


@pytest.mark.slow
def test_c_backend_closed_loop_is_the_python_sqp_closed_loop(nominal_run: k.SimulationResult) -> None:
    run = k.run_scenario("nominal", solver=CSolverOptions())
    assert np.abs(run.u - nominal_run.u).max() <= 1e-9
    from_python = [s for s in run.status if s.startswith("python-sqp:")]
    assert len(from_python) <= 3 and run.status.count("Solve_Succeeded") >= 297
    # non-finite parameters are refused by the library itself (the controller never passes them)
    ctrl = k.MPFController(k.lemniscate(), solver=CSolverOptions())
    backend = ctrl.backend
    assert isinstance(backend, CBackend) and 0 < backend.workspace_bytes < 200_000
    lib, handle = backend._c.lib, backend._c.handle
    p = np.full(ctrl.ocp.layout.size, math.nan)
    w = np.zeros(ctrl.ocp.n_w)
    dp = ctypes.POINTER(ctypes.c_double)
    code = lib.mpfc_solve(
        handle, w.ctypes.data_as(dp), p.ctypes.data_as(dp), None, None, 20, 0, 0, ctypes.byref(backend.last_info)
    )
    assert code == -2


# --------------------------------------------------------------------------------- cross


@pytest.mark.slow
def test_aarch64_under_qemu_agrees_with_the_python_sqp(cross_src: Path, recording: Recording, tmp_path: Path) -> None:
    if not (TOOLS.aarch64_gcc and TOOLS.qemu_aarch64):
        pytest.skip(TOOLS.missing_cross())
    make(
        cross_src,
        ["-j2", "build-aarch64/mpfc_replay"],
        {"CC": TOOLS.aarch64_gcc, "AR": "aarch64-linux-gnu-ar", "BUILD": "build-aarch64", "LDFLAGS": "-static"},
    )
    write_input(recording, tmp_path / "in.txt")
    out = run_replay(cross_src / "build-aarch64" / "mpfc_replay", tmp_path / "in.txt", prefix=(TOOLS.qemu_aarch64,))
    assert (out.status == 0).all()
    assert out.u.shape == recording.u.shape == (300 - START - 1, 2)
    assert np.abs(out.u - recording.u).max() <= 1e-9


@pytest.mark.slow
def test_cortex_m7_build_reports_code_size_and_static_ram(cross_src: Path) -> None:
    if not TOOLS.arm_none_eabi_gcc:
        pytest.skip(TOOLS.missing_cross())
    out = make(cross_src, ["-j2", "m7"])
    rows = {ln.split()[-1]: [int(x) for x in ln.split()[:3]] for ln in out.splitlines() if ln.strip()[:1].isdigit()}
    example = rows["build-m7/mpfc_example"]
    assert rows["build-m7/mpfc.o"][0] > 1000 and rows["build-m7/mpfc_model_sqp.o"][0] > 10_000
    assert example[2] > 40_000  # .bss holds the static controller (its whole workspace)


def test_export_c_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from kitempfc.cli import main

    assert main(["export-c", str(tmp_path / "m"), "--scenario", "sampled-speed", "--no-rti"]) == 0
    out = capsys.readouterr().out
    assert "64 NLP variables, 46 constraints, QP of 20 variables and 22 rows" in out and "left out" in out
    assert "#define MPFC_RTI 0" in (tmp_path / "m" / "mpfc_config.h").read_text()
    assert main(["export-c", str(tmp_path / "m"), "--no-rti"]) != 0  # an export is there already
    assert "already holds an export" in capsys.readouterr().err
