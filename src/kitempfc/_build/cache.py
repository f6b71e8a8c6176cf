"""On-disk cache of compiled shared objects: location, layout, safety checks, info, clear, prune.

The checks themselves are in :mod:`kitempfc._build.cache_checks`.

Location
    ``$KITEMPFC_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/kitempfc``, else
    ``~/.cache/kitempfc`` (:func:`cache_dir`). Missing directories are created
    with mode 0700.

Layout
    One *entry* per shared object: ``<cache>/<key>/<name>.so`` (mode 0700) and
    ``<cache>/<key>/<name>.so.sha256`` (mode 0600, the file's SHA-256 in
    ``sha256sum`` format), where ``<key>`` is 20 hex digits of a hash of the
    generated code, the compiler, its flags, the CasADi version and the name.
    An entry is built in a private directory ``<cache>/.build-*`` (mode 0700),
    its checksum written there, and the directory renamed into place, so other
    processes see either no entry or a complete one.

Checks
    A shared object is loaded only if the cache directory and every directory
    above it are safe (the cache directory owned by the current user and not
    writable by group or others; the directories above owned by the user or by
    root and, if writable by group or others, sticky; symbolic links on the way
    owned by the user or by root), the entry directory and the shared object and
    its checksum file are owned by the current user, are not group- or
    world-writable and are a real directory / regular files (no symbolic links),
    and the SHA-256 of the shared object matches the checksum file. An entry
    failing a check is never loaded: it is rebuilt in a new private directory
    that then replaces it, with a :class:`~kitempfc.errors.CacheWarning` naming
    the path and the failed check. If the cache directory itself fails, the code
    is built in a private temporary directory of this process (removed at exit)
    instead, with a warning. Since only the user (or root) can change a directory
    that passes the checks, the file cannot be swapped between check and load.

Bound
    After each build, :func:`prune` removes least-recently-used entries (by the
    entry directory's modification time, updated on every load) until this
    user's entries take at most ``$KITEMPFC_CACHE_MAX_BYTES`` bytes (a whole
    number, optionally with a ``K``, ``M`` or ``G`` suffix, binary; default
    :data:`DEFAULT_MAX_BYTES`, 512 MiB). Entries loaded by the running process
    are never removed; entries of other users are never touched.

Commands
    ``kitempfc cache info`` (:func:`info`) and ``kitempfc cache clear`` (:func:`clear`).
"""

from __future__ import annotations

import atexit
import hashlib
import os
import re
import shutil
import stat
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..errors import CacheWarning, ConfigurationError
from .cache_checks import (
    CHECKSUM_SUFFIX,
    _checksum_path,
    _own_problem,
    entry_problem,
    location_problem,
    sha256_file,
)

__all__ = [
    "CHECKSUM_SUFFIX",
    "DEFAULT_MAX_BYTES",
    "ENV_DIR",
    "ENV_MAX_BYTES",
    "CacheInfo",
    "CacheWarning",
    "ClearResult",
    "Obtained",
    "PruneResult",
    "cache_dir",
    "clear",
    "default_max_bytes",
    "entry_problem",
    "info",
    "location_problem",
    "obtain",
    "prune",
    "sha256_file",
]

#: Environment variable naming the cache directory.
ENV_DIR = "KITEMPFC_CACHE_DIR"
#: Environment variable bounding the size of this user's entries.
ENV_MAX_BYTES = "KITEMPFC_CACHE_MAX_BYTES"
#: Default size bound of the cache: 512 MiB.
DEFAULT_MAX_BYTES = 512 * 1024**2
#: Number of hex digits of an entry's key (the entry directory's name).
KEY_LENGTH = 20

_DIR_MODE = 0o700
_SO_MODE = 0o700
_FILE_MODE = 0o600
_KEY_RE = re.compile(rf"[0-9a-f]{{{KEY_LENGTH}}}")
_BUILD_PREFIX = ".build-"
_STALE_PREFIX = ".stale-"
#: Age after which a leftover build directory counts as abandoned (a build in progress is younger).
_BUILD_GRACE_S = 3600.0
_SIZE_RE = re.compile(r"(\d+)\s*([kmg]?)(?:i?b)?", re.IGNORECASE)
_SIZE_UNITS = {"": 1, "k": 1024, "m": 1024**2, "g": 1024**3}

#: Entry directories loaded by this process (resolved paths): never pruned.
_IN_USE: set[str] = set()
_PRIVATE_ROOT: Path | None = None


def cache_dir() -> Path:
    """Directory of the compiled-function cache (not created here)."""
    env = os.environ.get(ENV_DIR)
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "kitempfc"


def default_max_bytes() -> int:
    """Size bound of the cache: ``$KITEMPFC_CACHE_MAX_BYTES`` if set, else :data:`DEFAULT_MAX_BYTES`."""
    text = os.environ.get(ENV_MAX_BYTES, "").strip()
    if not text:
        return DEFAULT_MAX_BYTES
    m = _SIZE_RE.fullmatch(text)
    if m is None:
        raise ConfigurationError(
            f"{ENV_MAX_BYTES}={text!r} is not a size: expected a non-negative whole number of bytes, "
            "optionally followed by K, M or G (binary, 1K = 1024), e.g. 536870912 or 512M"
        )
    return int(m.group(1)) * _SIZE_UNITS[m.group(2).lower()]


def _prepare_root(root: Path) -> str | None:
    """Create the missing directories of ``root`` with mode 0700; why it is unsafe, or ``None``."""
    problem = location_problem(root)
    if problem is not None:
        return problem
    path = Path(os.path.abspath(root))
    missing = [p for p in (path, *path.parents) if not os.path.lexists(p)]
    for p in reversed(missing):
        try:
            os.mkdir(p, _DIR_MODE)
        except FileExistsError:
            continue  # created meanwhile by another process: inspected below
        except OSError as exc:
            return f"{p} cannot be created: {exc}"
        os.chmod(p, _DIR_MODE)  # the umask may have removed bits
    return location_problem(root)


def _write_atomic(path: Path, text: str, mode: int) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same directory and a rename."""
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _remove(path: Path) -> None:
    """Remove a file, link or directory tree (without following links)."""
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path)
    else:
        path.unlink()


def _install(tmp: Path, entry: Path, filename: str) -> Path:
    """Rename the built directory ``tmp`` to ``entry``, replacing a refused entry; the directory to load from."""
    for _ in range(3):
        try:
            os.rename(tmp, entry)
            return entry
        except FileNotFoundError:
            raise
        except OSError:
            pass  # ``entry`` exists
        if entry_problem(entry, filename)[0] == "ok":  # another process installed a verified build meanwhile
            shutil.rmtree(tmp, ignore_errors=True)
            return entry
        aside = Path(tempfile.mkdtemp(prefix=_STALE_PREFIX, dir=entry.parent))
        try:
            os.rename(entry, aside / entry.name)
        except FileNotFoundError:
            pass
        except OSError:
            shutil.rmtree(aside, ignore_errors=True)
            break
        shutil.rmtree(aside, ignore_errors=True)  # what cannot be removed stays for ``clear``
    return tmp  # could not take the entry's place: load from the private build directory itself


def _build_entry(base: Path, key: str, filename: str, build: Callable[[Path], None]) -> Path:
    tmp = Path(tempfile.mkdtemp(prefix=f"{_BUILD_PREFIX}{key}-", dir=base))
    try:
        os.chmod(tmp, _DIR_MODE)
        so_path = tmp / filename
        build(so_path)
        os.chmod(so_path, _SO_MODE)
        _write_atomic(_checksum_path(so_path), f"{sha256_file(so_path)}  {filename}\n", _FILE_MODE)
        return _install(tmp, base / key, filename)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _private_root() -> Path:
    """A temporary directory of this process (mode 0700, removed at exit) for builds outside an unsafe cache."""
    global _PRIVATE_ROOT
    if _PRIVATE_ROOT is None or not _PRIVATE_ROOT.is_dir():
        _PRIVATE_ROOT = Path(tempfile.mkdtemp(prefix="kitempfc-cache-"))
        atexit.register(shutil.rmtree, _PRIVATE_ROOT, True)
    problem = location_problem(_PRIVATE_ROOT)
    if problem is not None:
        raise OSError(f"no safe directory to build in: {problem}")
    return _PRIVATE_ROOT


def _use(entry: Path) -> None:
    """Mark ``entry`` as recently used (for the LRU bound) and in use by this process (never pruned)."""
    _IN_USE.add(os.path.realpath(entry))
    try:
        os.utime(entry)
    except OSError:
        pass


@dataclass(frozen=True)
class Obtained:
    """A verified shared object, from :func:`obtain`.

    Attributes
    ----------
    path : Path
        The shared object to load.
    built : bool
        Built now (``False``: found in the cache and verified).
    refused : str
        Why a cached entry or the cache directory was refused, "" if nothing was.
    """

    path: Path
    built: bool
    refused: str = ""


def obtain(root: Path, key: str, filename: str, build: Callable[[Path], None]) -> Obtained:
    """The shared object ``root/key/filename``, verified from the cache or built by ``build(path)``.

    ``build`` writes the shared object to the path it is given (in a private
    directory) or raises. An entry failing a check is rebuilt and replaced, an
    unsafe ``root`` is bypassed for a private temporary directory; both with a
    :class:`~kitempfc.errors.CacheWarning`. After a build in ``root`` the cache is
    pruned to :func:`default_max_bytes`. Build errors (``OSError``,
    ``RuntimeError``, ...) propagate.
    """
    max_bytes = default_max_bytes()  # a malformed bound fails before any work
    root_problem = _prepare_root(root)
    if root_problem is not None:
        base = _private_root()
        warnings.warn(
            f"compile cache {root} is not used: {root_problem}; building {filename} in the private "
            f"temporary directory {base} instead",
            CacheWarning,
            stacklevel=3,
        )
        state, _ = entry_problem(base / key, filename)
        if state == "ok":
            _use(base / key)
            return Obtained(base / key / filename, built=False, refused=root_problem)
        entry = _build_entry(base, key, filename, build)
        _use(entry)
        return Obtained(entry / filename, built=True, refused=root_problem)
    entry = root / key
    state, why = entry_problem(entry, filename)
    if state == "ok":
        _use(entry)
        return Obtained(entry / filename, built=False)
    if state == "refused":
        warnings.warn(
            f"compile cache entry {entry} is not loaded: {why}; rebuilding {filename} privately",
            CacheWarning,
            stacklevel=3,
        )
    entry = _build_entry(root, key, filename, build)
    _use(entry)
    try:
        prune(max_bytes, directory=root)
    except OSError:
        pass  # pruning is housekeeping: never fail a build for it
    return Obtained(entry / filename, built=True, refused=why)


def _tree_size(path: Path) -> int:
    """Bytes of the regular files under ``path`` (links not followed)."""
    try:
        st = os.lstat(path)
    except OSError:
        return 0
    if not stat.S_ISDIR(st.st_mode):
        return st.st_size if stat.S_ISREG(st.st_mode) else 0
    total = 0
    for dirpath, _dirs, files in os.walk(path):
        for f in files:
            try:
                fst = os.lstat(os.path.join(dirpath, f))
            except OSError:
                continue
            if stat.S_ISREG(fst.st_mode):
                total += fst.st_size
    return total


@dataclass(frozen=True)
class _Child:
    path: Path
    st: os.stat_result
    kind: str  # "entry", "build" or "stale"


def _children(root: Path) -> list[_Child]:
    """The cache's own items in ``root``: entries (key-named) and build / stale directories; nothing else."""
    out: list[_Child] = []
    try:
        names = sorted(os.listdir(root))
    except FileNotFoundError:
        return out
    for name in names:
        if _KEY_RE.fullmatch(name):
            kind = "entry"
        elif name.startswith(_BUILD_PREFIX):
            kind = "build"
        elif name.startswith(_STALE_PREFIX):
            kind = "stale"
        else:
            continue
        try:
            st = os.lstat(root / name)
        except FileNotFoundError:
            continue
        out.append(_Child(root / name, st, kind))
    return out


@dataclass(frozen=True)
class PruneResult:
    """What :func:`prune` did: removed entries, bytes freed, bytes of this user's entries left."""

    removed: tuple[Path, ...]
    freed_bytes: int
    remaining_bytes: int


def prune(max_bytes: int | None = None, *, directory: Path | None = None) -> PruneResult:
    """Remove least-recently-used entries until this user's entries take at most ``max_bytes``.

    Parameters
    ----------
    max_bytes : int, optional
        Bound in bytes (default :func:`default_max_bytes`); ``0`` keeps only the entries in use.
    directory : Path, optional
        Cache directory (default :func:`cache_dir`).

    Entries in use by this process, entries of other users and anything not made
    by the cache are kept; abandoned build directories are removed. Nothing is
    removed from a cache directory that fails the safety checks.
    """
    if max_bytes is None:
        max_bytes = default_max_bytes()
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 0:
        raise ConfigurationError(f"max_bytes must be a non-negative whole number of bytes, got {max_bytes!r}")
    root = directory if directory is not None else cache_dir()
    if not os.path.isdir(root) or location_problem(root) is not None:
        return PruneResult((), 0, 0)
    uid, now = os.getuid(), time.time()
    removed: list[Path] = []
    freed = 0
    entries: list[tuple[float, int, Path]] = []
    for child in _children(root):
        if child.st.st_uid != uid or os.path.realpath(child.path) in _IN_USE:
            continue
        if child.kind == "entry":
            if stat.S_ISDIR(child.st.st_mode):
                entries.append((child.st.st_mtime, _tree_size(child.path), child.path))
        elif child.kind == "stale" or now - child.st.st_mtime > _BUILD_GRACE_S:
            size = _tree_size(child.path)
            _remove(child.path)
            freed += size
    in_use = sum(
        _tree_size(Path(p)) for p in _IN_USE if Path(p).parent == Path(os.path.realpath(root)) and os.path.isdir(p)
    )
    total = in_use + sum(size for _, size, _ in entries)
    for _mtime, size, path in sorted(entries):
        if total <= max_bytes:
            break
        _remove(path)
        removed.append(path)
        total -= size
        freed += size
    return PruneResult(tuple(removed), freed, total)


@dataclass(frozen=True)
class CacheInfo:
    """State of the cache, from :func:`info`.

    Attributes
    ----------
    directory : Path
    exists : bool
    entries : int
        Entries owned by the current user.
    total_bytes : int
        Their size (with the user's build directories).
    failing : int
        The user's entries that fail a check (they would be rebuilt, not loaded).
    foreign : int
        Entries owned by other users (never loaded, never removed).
    problem : str
        Why the location fails the safety checks, "" if it passes.
    max_bytes : int
        The size bound.
    """

    directory: Path
    exists: bool
    entries: int
    total_bytes: int
    failing: int
    foreign: int
    problem: str
    max_bytes: int

    @property
    def safe(self) -> bool:
        """The location passes the safety checks."""
        return not self.problem


def info(directory: Path | None = None) -> CacheInfo:
    """Inspect the cache without changing it (``kitempfc cache info``)."""
    root = directory if directory is not None else cache_dir()
    uid = os.getuid()
    entries = failing = foreign = total = 0
    for child in _children(root):
        if child.st.st_uid != uid:
            foreign += child.kind == "entry"
            continue
        total += _tree_size(child.path)
        if child.kind != "entry":
            continue
        entries += 1
        if _own_problem(child.path, child.st, "directory") is not None:
            failing += 1
            continue
        try:
            shared = [n for n in os.listdir(child.path) if n.endswith(".so")]
        except OSError:
            failing += 1
            continue
        if not shared or any(entry_problem(child.path, n)[0] != "ok" for n in shared):
            failing += 1
    return CacheInfo(
        directory=root,
        exists=os.path.isdir(root),
        entries=entries,
        total_bytes=total,
        failing=failing,
        foreign=foreign,
        problem=location_problem(root) or "",
        max_bytes=default_max_bytes(),
    )


@dataclass(frozen=True)
class ClearResult:
    """What :func:`clear` did: entries removed, bytes freed, and what it refused to remove (path, why)."""

    directory: Path
    removed: int
    freed_bytes: int
    refused: tuple[tuple[Path, str], ...]


def clear(directory: Path | None = None) -> ClearResult:
    """Remove the current user's entries and build directories (``kitempfc cache clear``).

    Items owned by other users are not removed but listed in ``refused``;
    files in the directory that the cache did not make are left alone.
    """
    root = directory if directory is not None else cache_dir()
    if os.path.lexists(root) and not os.path.isdir(root):
        raise ConfigurationError(f"compile cache {root} is not a directory; nothing was removed")
    uid = os.getuid()
    removed = freed = 0
    refused: list[tuple[Path, str]] = []
    for child in _children(root):
        if child.st.st_uid != uid:
            refused.append(
                (child.path, f"owned by uid {child.st.st_uid}, not by the current user (uid {uid}); remove it as that user")
            )
            continue
        size = _tree_size(child.path)
        try:
            _remove(child.path)
        except OSError as exc:
            refused.append((child.path, f"cannot be removed: {exc}"))
            continue
        _IN_USE.discard(os.path.realpath(child.path))
        removed += child.kind == "entry"
        freed += size
    return ClearResult(root, removed, freed, tuple(refused))
