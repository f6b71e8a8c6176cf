"""The compile cache: private modes, checksums, refused entries, pruning, and ``kitempfc cache``."""

from __future__ import annotations

import os
import shutil
import stat
import sys
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from kitempfc._build import cache, cache_store
from kitempfc._build.casadi_support import compile_nlpsol_oracle
from kitempfc._build.codegen import compile_functions, find_compiler
from kitempfc.cli import main
from kitempfc.errors import CacheWarning, ConfigurationError

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="needs a C compiler")
as_root = pytest.mark.skipif(os.getuid() != 0, reason="changing a file's owner needs root")
FOREIGN_UID = 54321
X = [0.3, 0.4]


def _tiny(c: float) -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function("kmpfc_tiny", [x], [ca.sin(x) * c])


def _mode(path: Path) -> int:
    return stat.S_IMODE(os.lstat(path).st_mode)


def _value(f: ca.Function) -> np.ndarray:
    return np.asarray(f(X)).ravel()


def _planted(tmp_path: Path) -> tuple[Path, str, Path]:
    """A cache ``root`` holding the entry of ``_tiny(2.0)`` (never loaded from there), and a foreign ``.so``.

    Returns ``(root, key, foreign)``: ``foreign`` is the valid shared object of ``_tiny(7.0)``.
    """
    build = tmp_path / "build"
    (_f,), r2 = compile_functions([_tiny(2.0)], "kmpfc_tiny", directory=build)
    (_g,), r7 = compile_functions([_tiny(7.0)], "kmpfc_tiny", directory=build)
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    shutil.copytree(build / r2.key, root / r2.key)  # a fresh path: this process never loaded it
    return root, r2.key, Path(r7.path)


def _rebuilt_from(root: Path, key: str, match: str) -> None:
    """Loading ``_tiny(2.0)`` from ``root`` refuses the entry ``key`` (warning matching ``match``) and rebuilds it."""
    entry = root / key
    with pytest.warns(CacheWarning, match=match) as record:
        (f,), rep = compile_functions([_tiny(2.0)], "kmpfc_tiny", directory=root)
    assert str(entry) in str(record[0].message)
    assert rep.mode == "compiled" and rep.key == key and rep.path == str(entry / "kmpfc_tiny.so")
    assert rep.refused and rep.refused in str(record[0].message)
    np.testing.assert_allclose(_value(f), 2.0 * np.sin(X), rtol=1e-14)  # not the planted 7 sin(x)
    assert cache.entry_problem(entry, "kmpfc_tiny.so") == ("ok", "")
    assert _mode(entry) == 0o700 and _mode(entry / "kmpfc_tiny.so") == 0o700
    assert sorted(os.listdir(root)) == [key]  # no build or stale directories left over


# ---------------------------------------------------------------- happy path


def test_build_creates_private_directories_and_a_checksum_then_reloads(tmp_path: Path) -> None:
    root = tmp_path / "home" / "cache"
    old_umask = os.umask(0)  # the modes must not depend on the umask
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            (f1,), r1 = compile_functions([_tiny(2.0)], "kmpfc_tiny", directory=root)
    finally:
        os.umask(old_umask)
    entry = root / r1.key
    so = entry / "kmpfc_tiny.so"
    assert r1.mode == "compiled" and r1.path == str(so) and r1.refused == ""
    assert len(r1.key) == 20
    assert _mode(tmp_path / "home") == 0o700 and _mode(root) == 0o700 and _mode(entry) == 0o700
    assert _mode(so) == 0o700 and _mode(entry / "kmpfc_tiny.so.sha256") == 0o600
    assert sorted(os.listdir(root)) == [r1.key]
    assert sorted(os.listdir(entry)) == ["kmpfc_tiny.so", "kmpfc_tiny.so.sha256"]
    assert (entry / "kmpfc_tiny.so.sha256").read_text() == f"{cache.sha256_file(so)}  kmpfc_tiny.so\n"
    np.testing.assert_allclose(_value(f1), 2.0 * np.sin(X), rtol=1e-14)

    os.utime(entry, (1_000_000, 1_000_000))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (f2,), r2 = compile_functions([_tiny(2.0)], "kmpfc_tiny", directory=root)
    assert r2.mode == "cached" and r2.path == r1.path and r2.key == r1.key and r2.refused == ""
    assert os.stat(entry).st_mtime > 1_000_000  # touched on load: recently used
    np.testing.assert_allclose(_value(f2), 2.0 * np.sin(X), rtol=1e-14)


# ---------------------------------------------------------------- refused entries


def test_foreign_shared_object_with_the_old_checksum_is_not_loaded(tmp_path: Path) -> None:
    root, key, foreign = _planted(tmp_path)
    shutil.copyfile(foreign, root / key / "kmpfc_tiny.so")
    assert _mode(root / key / "kmpfc_tiny.so") == 0o700  # owner and mode pass: only the checksum catches it
    _rebuilt_from(root, key, "SHA-256 of .* differs from its checksum file")


def test_foreign_shared_object_without_checksum_is_not_loaded(tmp_path: Path) -> None:
    root, key, foreign = _planted(tmp_path)
    shutil.copyfile(foreign, root / key / "kmpfc_tiny.so")
    (root / key / "kmpfc_tiny.so.sha256").unlink()
    _rebuilt_from(root, key, "has no checksum file kmpfc_tiny.so.sha256")


def test_malformed_checksum_is_not_trusted(tmp_path: Path) -> None:
    root, key, _foreign = _planted(tmp_path)
    (root / key / "kmpfc_tiny.so.sha256").write_text("not a checksum\n")
    _rebuilt_from(root, key, "holds no SHA-256")


@pytest.mark.parametrize(
    ("target", "mode"), [("kmpfc_tiny.so", 0o766), ("kmpfc_tiny.so", 0o720), ("", 0o777), ("", 0o770)]
)
def test_group_or_world_writable_entry_is_not_loaded(tmp_path: Path, target: str, mode: int) -> None:
    root, key, _foreign = _planted(tmp_path)
    path = root / key / target if target else root / key
    path.chmod(mode)
    _rebuilt_from(root, key, f"{path} has mode {mode:04o}, writable by group or others")


def test_symbolic_links_are_not_followed(tmp_path: Path) -> None:
    root, key, foreign = _planted(tmp_path)
    so = root / key / "kmpfc_tiny.so"
    so.unlink()
    so.symlink_to(foreign)
    (root / key / "kmpfc_tiny.so.sha256").write_text(f"{cache.sha256_file(foreign)}  kmpfc_tiny.so\n")
    _rebuilt_from(root, key, "kmpfc_tiny.so is a symbolic link")


def test_entry_directory_that_is_a_link_is_not_followed(tmp_path: Path) -> None:
    root, key, foreign = _planted(tmp_path)
    shutil.rmtree(root / key)
    (root / key).symlink_to(foreign.parent)  # a complete, valid entry (of 7 sin(x)) elsewhere
    _rebuilt_from(root, key, f"{root / key} is a symbolic link")
    assert foreign.is_file()  # the link target is left alone


@as_root
@pytest.mark.parametrize("target", ["", "kmpfc_tiny.so", "kmpfc_tiny.so.sha256"])
def test_entry_owned_by_another_user_is_not_loaded(tmp_path: Path, target: str) -> None:
    root, key, _foreign = _planted(tmp_path)
    path = root / key / target if target else root / key
    os.chown(path, FOREIGN_UID, -1)
    _rebuilt_from(root, key, f"owned by uid {FOREIGN_UID}, not by the current user")
    assert os.lstat(root / key).st_uid == os.getuid()


def test_removed_shared_object_is_rebuilt_without_warning(tmp_path: Path) -> None:
    root, key, _foreign = _planted(tmp_path)
    (root / key / "kmpfc_tiny.so").unlink()  # an incomplete entry is a plain cache miss
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (f,), rep = compile_functions([_tiny(2.0)], "kmpfc_tiny", directory=root)
    assert rep.mode == "compiled" and rep.refused == ""
    assert cache.entry_problem(root / key, "kmpfc_tiny.so") == ("ok", "")
    np.testing.assert_allclose(_value(f), 2.0 * np.sin(X), rtol=1e-14)


# ---------------------------------------------------------------- unsafe cache directory


def _private_build(root: Path, match: str, c: float) -> None:
    """Compiling ``_tiny(c)`` (``c`` not used in other tests: the private directory lives as long as the process)."""
    before = sorted(os.listdir(root))
    with pytest.warns(CacheWarning, match=match) as record:
        (f,), rep = compile_functions([_tiny(c)], "kmpfc_tiny", directory=root)
    message = str(record[0].message)
    assert f"compile cache {root} is not used" in message and "private temporary directory" in message
    assert rep.mode == "compiled" and rep.refused
    assert not rep.path.startswith(str(root)) and rep.path.startswith(tempfile.gettempdir())
    assert _mode(Path(rep.path).parent.parent) == 0o700
    assert sorted(os.listdir(root)) == before  # nothing written to the unsafe directory
    np.testing.assert_allclose(_value(f), c * np.sin(X), rtol=1e-14)
    with pytest.warns(CacheWarning, match=match):  # later loads come from the private directory
        (_g,), again = compile_functions([_tiny(c)], "kmpfc_tiny", directory=root)
    assert again.mode == "cached" and again.path == rep.path


def test_world_writable_cache_directory_is_bypassed(tmp_path: Path) -> None:
    root = tmp_path / "shared"
    root.mkdir()
    root.chmod(0o777)
    _private_build(root, "shared has mode 0777, writable by group or others", 4.0)


def test_non_sticky_world_writable_parent_is_bypassed(tmp_path: Path) -> None:
    parent = tmp_path / "open"
    parent.mkdir()
    parent.chmod(0o777)
    root = parent / "cache"
    root.mkdir(mode=0o700)
    _private_build(root, "open has mode 0777, writable by group or others without the sticky bit", 4.5)


@as_root
def test_cache_directory_of_another_user_is_bypassed(tmp_path: Path) -> None:
    root = tmp_path / "theirs"
    root.mkdir(mode=0o700)
    os.chown(root, FOREIGN_UID, -1)
    _private_build(root, f"owned by uid {FOREIGN_UID}, not by the current user", 5.0)


def test_location_checks_follow_links_and_accept_sticky_parents(tmp_path: Path) -> None:
    assert cache.location_problem(Path(tempfile.gettempdir()) / "not-there" / "cache") is None  # /tmp is sticky
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    (tmp_path / "link").symlink_to(real)
    assert cache.location_problem(tmp_path / "link") is None
    real.chmod(0o757)
    assert cache.location_problem(tmp_path / "link") == f"{real} has mode 0757, writable by group or others " + (
        "(allowed: no write permission for them)"
    )


# ---------------------------------------------------------------- IPOPT oracle


def test_nlpsol_oracle_refuses_a_tampered_entry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    x = ca.SX.sym("x", 2)
    nlp = {"x": x, "f": (x[0] - 1) ** 2 + (x[1] + 2) ** 2, "g": x[0] + x[1]}
    opts = {"ipopt": {"print_level": 0, "sb": "yes"}, "print_time": False}
    monkeypatch.setenv("KITEMPFC_CACHE_DIR", str(tmp_path / "build"))
    _solver, first = compile_nlpsol_oracle("oracle", "ipopt", nlp, opts)
    assert first.mode == "compiled"
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    shutil.copytree(Path(first.path).parent, root / first.key)
    with open(root / first.key / Path(first.path).name, "ab") as fh:
        fh.write(b"\0")  # one byte appended: the checksum no longer matches
    monkeypatch.setenv("KITEMPFC_CACHE_DIR", str(root))
    with pytest.warns(CacheWarning, match="differs from its checksum file"):
        solver, rep = compile_nlpsol_oracle("oracle", "ipopt", nlp, opts)
    assert rep.mode == "compiled" and rep.path == str(root / first.key / Path(first.path).name)
    sol = solver(x0=[0.0, 0.0], lbg=-10.0, ubg=10.0)
    np.testing.assert_allclose(np.asarray(sol["x"]).ravel(), [1.0, -2.0], atol=1e-7)


# ---------------------------------------------------------------- size bound


def _fake_entry(root: Path, index: int, size: int, mtime: float) -> Path:
    entry = root / f"{index:020x}"
    entry.mkdir(mode=0o700, parents=True)
    so = entry / "kmpfc_fake.so"
    so.write_bytes(b"\0" * size)
    so.chmod(0o700)
    (entry / "kmpfc_fake.so.sha256").write_text(f"{cache.sha256_file(so)}  kmpfc_fake.so\n")
    os.utime(entry, (mtime, mtime))
    return entry


def _entry_bytes(size: int) -> int:
    return size + len(f"{'0' * 64}  kmpfc_fake.so\n")


def test_prune_removes_least_recently_used_entries_beyond_the_bound(tmp_path: Path) -> None:
    root = tmp_path / "cache"
    root.mkdir(mode=0o700)
    entries = [_fake_entry(root, i, 1000, 1_000_000 + 10 * i) for i in range(5)]
    os.utime(entries[1], (2_000_000, 2_000_000))  # used last: kept first
    (root / "notes.txt").write_text("not the cache's")
    (root / "mine").mkdir()
    (root / ".stale-abc").mkdir()  # a replaced entry whose removal was interrupted
    one = _entry_bytes(1000)
    res = cache.prune(2 * one + 10, directory=root)
    assert res.removed == (entries[0], entries[2], entries[3])
    assert res.freed_bytes == 3 * one and res.remaining_bytes == 2 * one
    assert sorted(os.listdir(root)) == sorted([entries[1].name, entries[4].name, "mine", "notes.txt"])
    again = cache.prune(2 * one, directory=root)
    assert again.removed == () and again.remaining_bytes == 2 * one
    assert cache.prune(0, directory=root).removed == (entries[4], entries[1])
    assert sorted(os.listdir(root)) == ["mine", "notes.txt"]


@as_root
def test_prune_keeps_entries_of_other_users(tmp_path: Path) -> None:
    root = tmp_path / "cache"
    theirs = _fake_entry(root, 1, 1000, 1_000_000)
    os.chown(theirs, FOREIGN_UID, -1)
    ours = _fake_entry(root, 2, 1000, 1_000_100)
    res = cache.prune(0, directory=root)
    assert res.removed == (ours,) and theirs.is_dir()


def test_build_prunes_to_the_bound_but_keeps_entries_in_use(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = tmp_path / "cache"
    for i in range(3):
        _fake_entry(root, i, 4096, 1_000_000 + i)
    (_f,), loaded = compile_functions([_tiny(6.0)], "kmpfc_tiny", directory=root)
    assert loaded.mode == "compiled" and len(os.listdir(root)) == 4  # far below the default bound
    os.utime(Path(loaded.path).parent, (1, 1))  # the oldest entry, but in use by this process
    monkeypatch.setenv("KITEMPFC_CACHE_MAX_BYTES", "0")
    (_g,), rep = compile_functions([_tiny(8.0)], "kmpfc_tiny", directory=root)
    assert rep.mode == "compiled"
    assert sorted(os.listdir(root)) == sorted([loaded.key, rep.key])
    assert cache.prune(directory=root).removed == ()


def test_size_bound_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("KITEMPFC_CACHE_MAX_BYTES", raising=False)
    assert cache.default_max_bytes() == cache.DEFAULT_MAX_BYTES == 512 * 1024**2
    for text, value in (("1000", 1000), ("64K", 65536), ("512M", 512 * 1024**2), ("2 GiB", 2 * 1024**3)):
        monkeypatch.setenv("KITEMPFC_CACHE_MAX_BYTES", text)
        assert cache.default_max_bytes() == value
    monkeypatch.setenv("KITEMPFC_CACHE_MAX_BYTES", "lots")
    with pytest.raises(ConfigurationError, match=r"KITEMPFC_CACHE_MAX_BYTES='lots' is not a size.*512M"):
        cache.default_max_bytes()
    with pytest.raises(ConfigurationError, match="max_bytes must be a non-negative whole number of bytes, got -1"):
        cache.prune(-1)


# ---------------------------------------------------------------- kitempfc cache


def test_cli_cache_info(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "cache"
    monkeypatch.setenv("KITEMPFC_CACHE_DIR", str(root))
    monkeypatch.setenv("KITEMPFC_CACHE_MAX_BYTES", "64M")
    assert main(["cache", "info"]) == 0
    out = capsys.readouterr().out
    assert f"cache directory: {root} (does not exist yet)\n" in out
    assert "entries:         0\n" in out and "total size:      0 B\n" in out
    assert "size bound:      64.0 MiB (67108864 bytes), from KITEMPFC_CACHE_MAX_BYTES\n" in out
    assert "safety checks:   passed\n" in out

    _fake_entry(root, 1, 1000, 1_000_000)
    _fake_entry(root, 2, 3000, 1_000_000)
    root.chmod(0o700)
    assert main(["cache", "info"]) == 0
    out = capsys.readouterr().out
    total = _entry_bytes(1000) + _entry_bytes(3000)
    assert f"cache directory: {root}\n" in out
    assert total == 4160
    assert "entries:         2\n" in out and "total size:      4.1 KiB (4160 bytes)\n" in out
    assert "failing" not in out and "safety checks:   passed\n" in out

    (root / f"{2:020x}" / "kmpfc_fake.so").chmod(0o722)
    root.chmod(0o777)
    assert main(["cache", "info"]) == 0
    out = capsys.readouterr().out
    assert "failing checks:  1 entries" in out
    assert f"safety checks:   FAILED: {root} has mode 0777, writable by group or others" in out


def test_cli_cache_clear(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "cache"
    monkeypatch.setenv("KITEMPFC_CACHE_DIR", str(root))
    (_f,), rep = compile_functions([_tiny(9.0)], "kmpfc_tiny", directory=root)
    _fake_entry(root, 1, 2000, 1_000_000)
    (root / ".build-0123-xyz").mkdir()
    (root / "keep.txt").write_text("not the cache's")
    expected = sum(cache_store._tree_size(root / n) for n in os.listdir(root) if n != "keep.txt")
    assert main(["cache", "clear"]) == 0
    captured = capsys.readouterr()
    assert captured.out == f"removed 2 entries ({expected / 1024:.1f} KiB ({expected} bytes)) from {root}\n"
    assert captured.err == ""
    assert os.listdir(root) == ["keep.txt"]
    assert main(["cache", "clear"]) == 0
    assert capsys.readouterr().out == f"removed 0 entries (0 B) from {root}\n"
    (_g,), again = compile_functions([_tiny(9.0)], "kmpfc_tiny", directory=root)
    assert again.mode == "compiled" and again.key == rep.key  # cleared: rebuilt


@as_root
def test_cli_cache_clear_refuses_other_users_entries(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "cache"
    monkeypatch.setenv("KITEMPFC_CACHE_DIR", str(root))
    theirs = _fake_entry(root, 1, 100, 1_000_000)
    os.chown(theirs, FOREIGN_UID, -1)
    _fake_entry(root, 2, 100, 1_000_000)
    assert main(["cache", "clear"]) == 2
    captured = capsys.readouterr()
    assert captured.out.startswith("removed 1 entries")
    assert captured.err == (
        f"kitempfc: error: not removing {theirs}: owned by uid {FOREIGN_UID}, not by the current user "
        f"(uid {os.getuid()}); remove it as that user\n"
    )
    assert os.listdir(root) == [theirs.name]


def test_cli_cache_clear_of_a_file_is_an_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "file"
    target.write_text("x")
    monkeypatch.setenv("KITEMPFC_CACHE_DIR", str(target))
    assert main(["cache", "clear"]) == 2
    assert (
        capsys.readouterr().err == f"kitempfc: error: compile cache {target} is not a directory; nothing was removed\n"
    )
    assert target.read_text() == "x"


def test_cli_lists_the_delegated_commands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("bench", "study", "cache"):
        assert f"    {cmd} " in out
    with pytest.raises(SystemExit) as exc:
        main(["list", "--bogus"])
    assert exc.value.code == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err


def test_cli_command_with_a_broken_module_fails_loudly(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "kitempfc.experiments.bench", None)  # importing it raises ImportError
    assert main(["bench", "--quick", "--out", "x"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("kitempfc: error: the bench command is unavailable: importing kitempfc.experiments.bench")
    assert main(["list"]) == 0  # the other commands still work


def test_the_optimisation_level_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    from kitempfc._build.codegen import CFLAGS, build_flags

    monkeypatch.delenv("KITEMPFC_OPT", raising=False)
    assert build_flags(("-I/x", "-O2", "lib.a")) == (CFLAGS, ("-I/x", "-O2", "lib.a"))
    monkeypatch.setenv("KITEMPFC_OPT", "-O0")
    before, after = build_flags(("-I/x", "-O2", "lib.a"))
    assert before[0] == "-O0" and "-O1" not in before and "-fPIC" in before
    assert after == ("-I/x", "lib.a")  # the libraries stay after the source
    monkeypatch.setenv("KITEMPFC_OPT", "-O9")
    with pytest.raises(ConfigurationError, match=r"KITEMPFC_OPT must be one of -O0, .*got '-O9'"):
        build_flags()
