"""What the compile cache holds and how it is kept in bounds: its location, its entries and their
sizes, :func:`prune`, :func:`info` and :func:`clear` (the layout and the checks:
:mod:`kitempfc._build.cache`, which re-exports every public name here).

Location
    ``$KITEMPFC_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/kitempfc``, else
    ``~/.cache/kitempfc`` (:func:`cache_dir`).

Bound
    :func:`prune` removes least-recently-used entries until this user's entries take at most
    :func:`default_max_bytes`; entries loaded by the running process (:data:`_IN_USE`) are
    never removed, entries of other users never touched.
"""

from __future__ import annotations

import os
import re
import shutil
import stat
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConfigurationError
from .cache_checks import _own_problem, entry_problem, location_problem

__all__ = [
    "DEFAULT_MAX_BYTES",
    "ENV_DIR",
    "ENV_MAX_BYTES",
    "KEY_LENGTH",
    "CacheInfo",
    "ClearResult",
    "PruneResult",
    "cache_dir",
    "clear",
    "default_max_bytes",
    "info",
    "prune",
]


#: Environment variable naming the cache directory.
ENV_DIR = "KITEMPFC_CACHE_DIR"


#: Environment variable bounding the size of this user's entries.
ENV_MAX_BYTES = "KITEMPFC_CACHE_MAX_BYTES"


#: Default size bound of the cache: 512 MiB.
DEFAULT_MAX_BYTES = 512 * 1024**2


#: Number of hex digits of an entry's key (the entry directory's name).
KEY_LENGTH = 20


_KEY_RE = re.compile(rf"[0-9a-f]{{{KEY_LENGTH}}}")


_BUILD_PREFIX = ".build-"


_STALE_PREFIX = ".stale-"


#: Age after which a leftover build directory counts as abandoned (a build in progress is younger).
_BUILD_GRACE_S = 3600.0


_SIZE_RE = re.compile(r"(\d+)\s*([kmg]?)(?:i?b)?", re.IGNORECASE)


_SIZE_UNITS = {"": 1, "k": 1024, "m": 1024**2, "g": 1024**3}


#: Entry directories loaded by this process (resolved paths): never pruned.
_IN_USE: set[str] = set()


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


def _remove(path: Path) -> None:
    """Remove a file, link or directory tree (without following links)."""
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path)
    else:
        path.unlink()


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
                (
                    child.path,
                    f"owned by uid {child.st.st_uid}, not by the current user (uid {uid}); remove it as that user",
                )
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
