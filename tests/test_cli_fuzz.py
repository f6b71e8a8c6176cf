"""Property-based checks of the command line: bad arguments give one error line and exit 2, never a traceback.

``main([...])`` runs in-process with the work replaced by a stub (``Scenario.run``, the
benchmark's ``_bench_one``, the study's ``initial_states``) that raises :class:`_ReachedError`:
valid arguments reach the stub, invalid ones must be refused before it, with status 2 and
exactly one line on stderr starting with ``kitempfc: error:`` (argparse's own errors
included). No simulation runs, nothing is written.

The examples are derandomized (the same on every run); their number per test is
``$KITEMPFC_FUZZ_EXAMPLES`` (default 40). A deep run::

    KITEMPFC_FUZZ_EXAMPLES=2000 python -m pytest -q tests/test_cli_fuzz.py
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kitempfc.analysis import report
from kitempfc.cli import MAX_DURATION_S, main
from kitempfc.experiments import bench, study
from kitempfc.sim.scenarios import SCENARIOS, Scenario

EXAMPLES = int(os.environ.get("KITEMPFC_FUZZ_EXAMPLES", "40"))
FUZZ = settings(
    max_examples=EXAMPLES,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


class _ReachedError(Exception):
    """The stand-in for the real work was called: the arguments passed every check."""


def _stub(*args: object, **kwargs: object) -> None:
    raise _ReachedError


@pytest.fixture(autouse=True)
def _no_real_work(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(Scenario, "run", _stub)
    monkeypatch.setattr(bench, "_bench_one", _stub)
    monkeypatch.setattr(study, "initial_states", _stub)
    monkeypatch.setenv("KITEMPFC_CACHE_DIR", str(tmp_path / "cache"))  # 'cache clear' may run: never the real one


def _invoke(argv: Sequence[str]) -> tuple[str, int, str]:
    """``("reached", 0, stderr)`` or ``("exit", status, stderr)``."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            status = main(list(argv))
        except _ReachedError:
            return "reached", 0, err.getvalue()
        except SystemExit as exc:
            status = exc.code if isinstance(exc.code, int) else 2
    return "exit", status, err.getvalue()


def _assert_refused(outcome: tuple[str, int, str], argv: Sequence[str]) -> None:
    kind, status, err = outcome
    assert kind == "exit" and status == 2, (argv, outcome)
    assert err.startswith("kitempfc: error: "), (argv, err)
    assert err.endswith("\n") and err.count("\n") == 1 and "\r" not in err, (argv, err)
    assert "Traceback" not in err, (argv, err)


def _assert_clean(outcome: tuple[str, int, str], argv: Sequence[str]) -> None:
    """Either the arguments passed (stub reached, or help / a listing printed) or one error line."""
    kind, status, err = outcome
    if kind == "reached" or (status == 0 and err == ""):
        return
    _assert_refused(outcome, argv)


@contextlib.contextmanager
def _scratch() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="kitempfc-fuzz-") as d:
        yield Path(d)


def _listing(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


# ----------------------------------------------------------------------------- numbers
def _as_float(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _as_int(text: str) -> int | None:
    try:
        return int(text)
    except ValueError:
        return None


def _duration_ok(low: float) -> Callable[[str], bool]:
    def ok(text: str) -> bool:
        x = _as_float(text)
        return x is not None and math.isfinite(x) and low <= x <= MAX_DURATION_S and x > 0

    return ok


def _positive_ok(text: str) -> bool:
    x = _as_float(text)
    return x is not None and math.isfinite(x) and x > 0


def _int_ok(low: int, high: int) -> Callable[[str], bool]:
    def ok(text: str) -> bool:
        x = _as_int(text)
        return x is not None and low <= x <= high

    return ok


#: (command prefix, flag, whether a value is valid); the other arguments are valid.
NUMERIC_FLAGS: list[tuple[tuple[str, ...], str, Callable[[str], bool]]] = [
    (("run", "nominal", "--no-progress"), "--duration", _duration_ok(SCENARIOS["nominal"].config.dt)),
    (("bench",), "--duration", _duration_ok(0.0)),
    (("bench",), "--reps", _int_ok(1, 1000)),
    (("study", "--no-progress"), "--duration", _duration_ok(0.0)),
    (("study", "--no-progress"), "--prop6-duration", _duration_ok(0.0)),
    (("study", "--no-progress"), "--threshold", _positive_ok),
    (("study", "--no-progress"), "--spread", _positive_ok),
    (("study", "--no-progress"), "--seed", _int_ok(0, 2**32 - 1)),
    (("study", "--no-progress"), "--jobs", _int_ok(1, 256)),
    (("study", "--no-progress"), "--horizon", _int_ok(1, 1000)),
    (("study", "--no-progress"), "--map-points", _int_ok(2, 4000)),
]

_floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [math.nan, math.inf, -math.inf, 1e12, 1e300, -1.0, 0.0, -0.0, 5e-324, MAX_DURATION_S, MAX_DURATION_S * (1 + 1e-15)]
)
_ints = st.integers() | st.integers(min_value=-(10**30), max_value=10**30) | st.sampled_from([0, 1, 2, -1, 2**32])
NUMBER_TEXT = st.one_of(
    _floats.map(repr),
    _floats.map(lambda x: f"{x:e}"),
    _ints.map(str),
    st.text(max_size=12),
    st.sampled_from(["", " ", "nan", "-inf", "1e5", "1_0", "0x10", "１２", "3.", ".5", "1e", "--", "-"]),
)


@FUZZ
@given(case=st.sampled_from(NUMERIC_FLAGS), value=NUMBER_TEXT)
def test_numeric_options(case: tuple[tuple[str, ...], str, Callable[[str], bool]], value: str) -> None:
    prefix, flag, ok = case
    with _scratch() as root:
        argv = [*prefix, f"{flag}={value}", "--out", str(root / "out")]
        outcome = _invoke(argv)
        if ok(value):
            assert outcome[0] == "reached", (argv, outcome)
        else:
            _assert_refused(outcome, argv)
        assert _listing(root) == []


# ----------------------------------------------------------------------------- scenario names
NAME_TEXT = st.one_of(st.text(max_size=20), st.sampled_from([*SCENARIOS, "Nominal", "nominal ", "", "-"]))


@FUZZ
@given(name=NAME_TEXT, command=st.sampled_from(["run", "reproduce", "bench"]))
def test_scenario_names(name: str, command: str) -> None:
    with _scratch() as root:
        out = ["--out", str(root / "out")]
        if command == "run":
            argv = ["run", name, "--no-progress", *out]
        elif command == "reproduce":
            argv = ["reproduce", "--no-progress", *out, "--scenarios", name]
        else:
            argv = ["bench", *out, "--scenarios", name]
        outcome = _invoke(argv)
        if name in SCENARIOS:
            assert outcome[0] == "reached", (argv, outcome)
        else:
            _assert_refused(outcome, argv)
        assert _listing(root) == []


# ----------------------------------------------------------------------------- output directories
def _make_out(root: Path, kind: str) -> tuple[str, bool, bool]:
    """An ``--out`` value of the given kind: (path, valid without --overwrite, valid with it)."""
    plain = root / "plain-file"
    plain.write_text("x")
    if kind == "new":
        return str(root / "a" / "b" / "new"), True, True
    if kind == "empty-dir":
        (root / "empty").mkdir()
        return str(root / "empty"), True, True
    if kind == "foreign-dir":
        (root / "mine").mkdir()
        (root / "mine" / "notes.txt").write_text("mine")
        return str(root / "mine"), True, True
    if kind == "results":
        (root / "res").mkdir()
        (root / "res" / "summary.csv").write_text("old")
        return str(root / "res"), False, True
    if kind == "manifest":
        (root / "res").mkdir()
        (root / "res" / report.MANIFEST).write_text("{not json")
        return str(root / "res"), False, True
    if kind == "file":
        return str(plain), False, False
    if kind == "under-file":
        return str(plain / "x"), False, False
    if kind == "deep-under-file":
        return str(plain / "x" / "y" / "z"), False, False
    if kind == "empty":
        return "", False, False
    if kind == "nul":
        return str(root / "a\0b"), False, False
    if kind == "too-long":
        return str(root / ("n" * 256)), False, False
    raise AssertionError(kind)


OUT_KINDS = [
    "new",
    "empty-dir",
    "foreign-dir",
    "results",
    "manifest",
    "file",
    "under-file",
    "deep-under-file",
    "empty",
    "nul",
    "too-long",
]
COMMANDS = {
    "run": ["run", "nominal", "--no-progress"],
    "reproduce": ["reproduce", "--no-progress"],
    "bench": ["bench"],
    "study": ["study", "--no-progress"],
}


@FUZZ
@given(kind=st.sampled_from(OUT_KINDS), command=st.sampled_from(sorted(COMMANDS)), overwrite=st.booleans())
def test_out_paths(kind: str, command: str, overwrite: bool) -> None:
    with _scratch() as root:
        out, ok_plain, ok_overwrite = _make_out(root, kind)
        before = _listing(root)
        argv = [*COMMANDS[command], "--out", out, *(["--overwrite"] if overwrite else [])]
        outcome = _invoke(argv)
        if ok_overwrite if overwrite else ok_plain:
            assert outcome[0] == "reached", (argv, outcome)
        else:
            _assert_refused(outcome, argv)
        assert _listing(root) == before  # checked, nothing created or removed


@FUZZ
@given(
    text=st.text(max_size=40) | st.sampled_from(["--", "-", ".", "..", "/", "~", " "]),
    command=st.sampled_from(sorted(COMMANDS)),
    overwrite=st.booleans(),
)
def test_random_out_text(text: str, command: str, overwrite: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    with _scratch() as root:
        (root / "plain-file").write_text("x")
        monkeypatch.chdir(root)  # relative paths land in the scratch directory
        argv = [*COMMANDS[command], f"--out={text}", *(["--overwrite"] if overwrite else [])]
        _assert_clean(_invoke(argv), argv)
        assert _listing(root) == ["plain-file"]


# ----------------------------------------------------------------------------- anything at all
TOKEN = st.one_of(
    st.text(max_size=15),
    st.sampled_from(["--out", "--duration", "--overwrite", "--scenarios", "--reps", "--grid", "--jobs", "nominal"]),
    NUMBER_TEXT,
)


@FUZZ
@given(
    command=st.sampled_from([["run"], ["reproduce"], ["bench"], ["study"], ["list"], ["cache"], ["cache", "info"], []]),
    tokens=st.lists(TOKEN, max_size=6),
)
def test_random_argument_lists(command: list[str], tokens: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
    with _scratch() as root:
        monkeypatch.chdir(root)
        argv = [*command, *tokens]
        _assert_clean(_invoke(argv), argv)
        assert all(not name.startswith(".kitempfc-partial-") for name in os.listdir(root))
