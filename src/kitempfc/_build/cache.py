"""On-disk cache of compiled shared objects: location, layout, safety checks, info, clear, prune.

The checks themselves are in :mod:`kitempfc._build.cache_checks`; the location, the sizes and the
maintenance (:func:`prune`, :func:`info`, :func:`clear`) in :mod:`kitempfc._build.cache_store`,
re-exported here. This module builds, installs and obtains an entry (:func:`obtain`).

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
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..errors import CacheWarning
from .cache_checks import (
    CHECKSUM_SUFFIX,
    _checksum_path,
    entry_problem,
    location_problem,
    sha256_file,
)
from .cache_store import (
    _BUILD_PREFIX,
    _IN_USE,
    _STALE_PREFIX,
    DEFAULT_MAX_BYTES,
    ENV_DIR,
    ENV_MAX_BYTES,
    CacheInfo,
    ClearResult,
    PruneResult,
    cache_dir,
    clear,
    default_max_bytes,
    info,
    prune,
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


_DIR_MODE = 0o700
_SO_MODE = 0o700
_FILE_MODE = 0o600

_PRIVATE_ROOT: Path | None = None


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
