"""Safety checks of the compile cache: who owns the cache and its entries, their modes, their checksums.

A cache location or entry that fails a check is never loaded (see :mod:`kitempfc._build.cache`).
"""

from __future__ import annotations

import hashlib
import os
import re
import stat
from pathlib import Path

__all__ = ["CHECKSUM_SUFFIX", "entry_problem", "location_problem", "sha256_file"]

#: Suffix of the checksum file next to each shared object.
CHECKSUM_SUFFIX = ".sha256"


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of the regular file ``path`` (a symbolic link is not followed)."""
    h = hashlib.sha256()
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    with os.fdopen(fd, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _mode(st: os.stat_result) -> str:
    return f"{stat.S_IMODE(st.st_mode):04o}"


def _own_problem(path: Path, st: os.stat_result, kind: str) -> str | None:
    """Why ``path`` (its ``lstat``) is not a ``kind`` ("directory"/"file") of ours, safe from others."""
    uid = os.getuid()
    if stat.S_ISLNK(st.st_mode):
        return f"{path} is a symbolic link (allowed: a real {kind})"
    if kind == "directory" and not stat.S_ISDIR(st.st_mode):
        return f"{path} is not a directory"
    if kind == "file" and not stat.S_ISREG(st.st_mode):
        return f"{path} is not a regular file"
    if st.st_uid != uid:
        return f"{path} is owned by uid {st.st_uid}, not by the current user (uid {uid})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"{path} has mode {_mode(st)}, writable by group or others (allowed: no write permission for them)"
    return None


def location_problem(root: Path) -> str | None:
    """Why the cache directory ``root`` is not safe to load code from, or ``None`` if it is.

    Every existing component of the path is inspected without following links:
    a symbolic link must be owned by the current user or root (its target is then
    inspected the same way); a directory above the cache directory must be owned by
    the user or root and, if group- or world-writable, have the sticky bit; the cache
    directory itself must be a directory owned by the user and not writable by group
    or others. Components that do not exist yet are fine (they are created with mode 0700).
    """
    uid = os.getuid()
    parts = list(Path(os.path.abspath(root)).parts)
    i, hops = 0, 0
    while i < len(parts):
        cur = Path(*parts[: i + 1])
        try:
            st = os.lstat(cur)
        except FileNotFoundError:
            return None
        except OSError as exc:
            return f"{cur} cannot be inspected: {exc}"
        if stat.S_ISLNK(st.st_mode):
            if st.st_uid not in (uid, 0):
                return f"{cur} is a symbolic link owned by uid {st.st_uid}, neither by the current user (uid {uid}) nor by root"
            hops += 1
            if hops > 40:
                return f"{cur}: too many levels of symbolic links"
            target = os.path.normpath(os.path.join(cur.parent, os.readlink(cur)))
            parts = list(Path(target).parts) + parts[i + 1 :]
            i = 0
            continue
        if i == len(parts) - 1:
            problem = _own_problem(cur, st, "directory")
            if problem is not None:
                return problem
        else:
            if not stat.S_ISDIR(st.st_mode):
                return f"{cur} is not a directory"
            if st.st_uid not in (uid, 0):
                return f"{cur} is owned by uid {st.st_uid}, neither by the current user (uid {uid}) nor by root"
            if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not st.st_mode & stat.S_ISVTX:
                return (
                    f"{cur} has mode {_mode(st)}, writable by group or others without the sticky bit "
                    "(allowed: not writable by them, or sticky like /tmp)"
                )
        i += 1
    return None


def _checksum_path(so_path: Path) -> Path:
    return so_path.with_name(so_path.name + CHECKSUM_SUFFIX)


def entry_problem(entry: Path, filename: str) -> tuple[str, str]:
    """State of the shared object ``entry/filename``: ``("ok", "")``, ``("missing", "")`` or ``("refused", why)``.

    "missing": neither the entry directory nor the shared object exists (a plain
    cache miss). "refused": something exists but fails a check (see the module
    documentation); it must not be loaded.
    """
    try:
        st = os.lstat(entry)
    except FileNotFoundError:
        return "missing", ""
    problem = _own_problem(entry, st, "directory")
    if problem is not None:
        return "refused", problem
    so_path = entry / filename
    sum_path = _checksum_path(so_path)
    try:
        st = os.lstat(so_path)
    except FileNotFoundError:
        return "missing", ""
    problem = _own_problem(so_path, st, "file")
    if problem is not None:
        return "refused", problem
    try:
        st = os.lstat(sum_path)
    except FileNotFoundError:
        return "refused", f"{so_path} has no checksum file {sum_path.name}"
    problem = _own_problem(sum_path, st, "file")
    if problem is not None:
        return "refused", problem
    try:
        fields = sum_path.read_text().split()
        actual = sha256_file(so_path)
    except (OSError, UnicodeDecodeError) as exc:
        return "refused", f"{so_path} or its checksum file cannot be read: {exc}"
    expected = fields[0].lower() if fields else ""
    if not re.fullmatch(r"[0-9a-f]{64}", expected):
        return "refused", f"the checksum file {sum_path} holds no SHA-256 (64 hex digits)"
    if actual != expected:
        return "refused", f"the SHA-256 of {so_path} ({actual[:16]}...) differs from its checksum file ({expected[:16]}...)"
    return "ok", ""
