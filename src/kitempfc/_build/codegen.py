"""C code generation of CasADi functions, compiled with the system C compiler and cached on disk.

:func:`compile_functions` generates one C file for a set of CasADi functions,
hashes its text (together with the compiler command, the CasADi version and the
name) into a key, and loads ``<cache>/<key>/<name>.so`` with :func:`casadi.external`,
building it with the C compiler first if it is not in the cache. Any change of the
problem changes the generated code, hence the key, hence triggers a rebuild;
stale entries are no longer loaded and are eventually pruned. Shared objects are
never written inside the source tree.

The cache itself — location, layout, the checks a shared object passes before it
is loaded (owner, permissions, SHA-256 checksum file), the size bound and pruning —
is :mod:`kitempfc._build.cache`. A cached shared object that fails a check is never
loaded: it is rebuilt privately, with a :class:`~kitempfc.errors.CacheWarning`.

Without a working compiler (or with ``compile="never"``) the original
functions are returned unchanged: CasADi then evaluates them with its virtual
machine, which is slower but gives the same numbers. In ``"auto"`` mode, the
first function left interpreted for want of a compiler (or because compiling
failed) issues one :class:`~kitempfc.errors.PerformanceWarning` per process.

:class:`BufferedFunction` evaluates a CasADi function through
``Function.buffer()`` on preallocated numpy arrays, avoiding the argument
conversion of a plain ``f(x)`` call from Python.

Cache location: ``$KITEMPFC_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/kitempfc``,
else ``~/.cache/kitempfc``.

Optimisation level: ``$KITEMPFC_OPT`` (``-O0`` ... ``-O3``, ``-Os``) replaces the ``-O`` flags of every
build (:func:`build_flags`): the test suite builds at ``-O0``, about twice as fast to build, slower to
run, with the same numbers (no fast-math; the flags are part of the cache key).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigurationError, PerformanceWarning
from .cache import cache_dir, obtain

__all__ = [
    "BufferedFunction",
    "CompileReport",
    "build_flags",
    "cache_dir",
    "compile_functions",
    "compiler_status",
    "find_compiler",
]

CompileMode = Literal["auto", "always", "never"]
COMPILE_MODES = ("auto", "always", "never")
#: Flags used to build the shared objects.
CFLAGS = ("-O1", "-fPIC", "-shared")


#: The values ``$KITEMPFC_OPT`` may take.
OPT_LEVELS = ("-O0", "-O1", "-O2", "-O3", "-Os")


def build_flags(extra_flags: Sequence[str] = ()) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(before, after)``: the compiler flags of a build before the source file (:data:`CFLAGS`) and
    after it (``extra_flags``: libraries last), the ``-O`` flags of both replaced by ``$KITEMPFC_OPT``
    if it is set (one of :data:`OPT_LEVELS`)."""
    level = os.environ.get("KITEMPFC_OPT", "")
    if not level:
        return CFLAGS, tuple(extra_flags)
    if level not in OPT_LEVELS:
        raise ConfigurationError(f"KITEMPFC_OPT must be one of {', '.join(OPT_LEVELS)} (or unset), got {level!r}")

    def strip(flags: Sequence[str]) -> tuple[str, ...]:
        return tuple(f for f in flags if f not in OPT_LEVELS)

    return (level, *strip(CFLAGS)), strip(extra_flags)


def find_compiler() -> str | None:
    """The C compiler to use: ``$KITEMPFC_CC``, ``$CC``, then ``gcc``/``cc``/``clang`` on PATH.

    ``KITEMPFC_CC=none`` disables compilation (pure-CasADi fallback).
    """
    for env in ("KITEMPFC_CC", "CC"):
        value = os.environ.get(env)
        if value:
            if value.lower() in ("none", "0", "false"):
                return None
            found = shutil.which(value)
            if found:
                return found
    for cand in ("gcc", "cc", "clang"):
        found = shutil.which(cand)
        if found:
            return found
    return None


def compiler_status() -> tuple[str | None, str]:
    """``(compiler, "")`` from :func:`find_compiler`, or ``(None, why no compiler is used)``."""
    found = find_compiler()
    if found is not None:
        return found, ""
    for env in ("KITEMPFC_CC", "CC"):
        value = os.environ.get(env)
        if value:
            if value.lower() in ("none", "0", "false"):
                return None, f"compilation disabled by {env}={value}"
            return None, f"{env}={value} is not an executable on PATH, and no gcc, cc or clang is"
    return None, "no gcc, cc or clang on PATH"


_WARNED_INTERPRETED = False


def _warn_interpreted(why: str) -> None:
    """One :class:`PerformanceWarning` per process that the solvers run interpreted."""
    global _WARNED_INTERPRETED
    if _WARNED_INTERPRETED:
        return
    _WARNED_INTERPRETED = True
    warnings.warn(
        f"{why}: the solvers' functions run interpreted by CasADi's virtual machine, several times slower "
        "than compiled (same results); install a C compiler (e.g. gcc) or set CC or KITEMPFC_CC to one",
        PerformanceWarning,
        stacklevel=3,
    )


@dataclass(frozen=True)
class CompileReport:
    """How :func:`compile_functions` obtained the functions.

    Attributes
    ----------
    mode : {"compiled", "cached", "interpreted"}
        ``"compiled"``: built now; ``"cached"``: loaded from the cache;
        ``"interpreted"``: CasADi virtual machine (no compiler or compilation off/failed).
    path : str
        Shared object used ("" if interpreted).
    key : str
        Hash of the generated code ("" if no code was generated).
    reason : str
        Why the functions are interpreted, if they are.
    refused : str
        Why a cached shared object (or the cache directory) failed the safety checks
        of :mod:`kitempfc._build.cache` and was rebuilt privately, "" if nothing was refused.
    """

    mode: str
    path: str = ""
    key: str = ""
    reason: str = ""
    refused: str = ""


def _code_key(source: str, compiler: str, extra_flags: Sequence[str], name: str) -> str:
    h = hashlib.sha256()
    h.update(b"kitempfc-cache-2\0")  # entry layout: <name>.so with a <name>.so.sha256 checksum file
    h.update(name.encode() + b"\0")
    h.update(source.encode())
    h.update(compiler.encode())
    before, after = build_flags(extra_flags)
    h.update(" ".join((*before, *after)).encode())
    h.update(ca.CasadiMeta.version().encode())
    return h.hexdigest()[:20]


def _builder(compiler: str, source: str, extra_flags: Sequence[str]) -> Callable[[Path], None]:
    """What builds ``source`` into the shared object at the path it is given (``RuntimeError`` if it fails)."""
    before, after = build_flags(extra_flags)

    def build(so_path: Path) -> None:
        c_path = so_path.with_suffix(".c")
        c_path.write_text(source)
        proc = subprocess.run(
            [compiler, *before, str(c_path), "-o", str(so_path), *after, "-lm"],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        c_path.unlink()
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr[-400:])

    return build


def compile_functions(
    functions: Sequence[ca.Function],
    name: str,
    *,
    mode: CompileMode = "auto",
    directory: Path | None = None,
    extra_source: str = "",
    extra_flags: Sequence[str] = (),
    extra_functions: Sequence[ca.Function] = (),
) -> tuple[list[ca.Function], CompileReport]:
    """Compile ``functions`` into one cached shared object and load them.

    Parameters
    ----------
    functions : sequence of casadi.Function
        SX functions (or functions CasADi can generate code for).
    name : str
        Base name of the generated C file (a valid C identifier prefix).
    mode : {"auto", "always", "never"}
        ``"auto"``: compile if a C compiler is found, else fall back to the
        interpreted functions; ``"always"``: raise if compilation is impossible;
        ``"never"``: return the functions unchanged.
    directory : Path, optional
        Cache directory (default :func:`cache_dir`).
    extra_source : str
        Hand-written C code appended to the generated file (it may call the
        generated functions by name, e.g. the compiled SQP loop of :mod:`kitempfc.solvers.sqp.cloop`).
    extra_flags : sequence of str
        Further compiler arguments (include directories, libraries), part of the cache key.
    extra_functions : sequence of casadi.Function
        Functions generated into the same file for ``extra_source`` to call, but not loaded.

    Returns
    -------
    functions : list of casadi.Function
        The loaded (or original) functions, same order and names.
    report : CompileReport
    """
    if mode not in COMPILE_MODES:
        raise ConfigurationError(f"compile mode must be one of {COMPILE_MODES}, got {mode!r}")
    funcs = list(functions)
    if mode == "never":
        return funcs, CompileReport("interpreted", reason="compilation disabled (compile='never')")
    compiler, why = compiler_status()
    if compiler is None:
        if mode == "always":
            raise ConfigurationError(f"compile='always' but no C compiler was found ({why}; set CC or KITEMPFC_CC)")
        _warn_interpreted(f"no C compiler found ({why})")
        return funcs, CompileReport("interpreted", reason=f"no C compiler found ({why})")
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in [*funcs, *extra_functions]:
        cg.add(f)
    source = cg.dump() + extra_source
    key = _code_key(source, compiler, extra_flags, name)
    root = directory if directory is not None else cache_dir()
    build = _builder(compiler, source, extra_flags)
    try:
        got = obtain(root, key, f"{name}.so", build)
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        if mode == "always":
            raise ConfigurationError(f"compiling {name}.c with {compiler} failed: {exc}") from exc
        _warn_interpreted(f"compiling {name}.c with {compiler} failed")
        return funcs, CompileReport("interpreted", key=key, reason=f"compilation failed: {exc}")
    so_path = got.path
    report_mode = "compiled" if got.built else "cached"
    try:
        loaded = [ca.external(f.name(), str(so_path)) for f in funcs]
    except RuntimeError as exc:
        if mode == "always":
            raise ConfigurationError(f"loading {so_path} failed: {exc}") from exc
        return funcs, CompileReport("interpreted", key=key, reason=f"loading failed: {exc}", refused=got.refused)
    return loaded, CompileReport(report_mode, path=str(so_path), key=key, refused=got.refused)


class BufferedFunction:
    """Low-overhead evaluation of a CasADi function on preallocated numpy arrays.

    ``inputs[i]`` and ``outputs[i]`` are flat float arrays holding the
    nonzeros (column-major) of argument / result ``i``. Write into the inputs
    (``bf.inputs[i][:] = ...``), call :meth:`eval`, read the outputs. The
    arrays stay bound to the function: never rebind them, only write into them.

    Parameters
    ----------
    f : casadi.Function
    inputs, outputs : sequence of ndarray or None, optional
        Arrays to bind as inputs / outputs (shared with another buffered
        function, e.g. the outputs of a previous stage); ``None`` entries are allocated.
    """

    def __init__(
        self,
        f: ca.Function,
        inputs: Sequence[NDArray[np.float64] | None] | None = None,
        outputs: Sequence[NDArray[np.float64] | None] | None = None,
    ) -> None:
        self.function = f
        self.inputs = _buffers(f, inputs, f.n_in(), f.nnz_in, "input")
        self.outputs = _buffers(f, outputs, f.n_out(), f.nnz_out, "output")
        self._buf, self._eval = f.buffer()
        for i, arr in enumerate(self.inputs):
            self._buf.set_arg(i, memoryview(arr))  # type: ignore[call-arg, arg-type]  # SWIG: (buffer, size) in one
        for i, arr in enumerate(self.outputs):
            self._buf.set_res(i, memoryview(arr))  # type: ignore[call-arg, arg-type]

    def eval(self) -> None:
        """Evaluate on the bound arrays."""
        self._eval()

    def stats(self) -> dict[str, object]:
        """Statistics of the last evaluation (solver status for conic/nlpsol functions)."""
        return dict(self._buf.stats())

    def __call__(self, *args: NDArray[np.float64] | float) -> list[NDArray[np.float64]]:
        """Copy ``args`` (1-D arrays or scalars) into the inputs, evaluate, return copies of the outputs."""
        for dst, src in zip(self.inputs, args, strict=False):
            dst[:] = src  # 1-D arrays of the input's size, or scalars (broadcast)
        self._eval()
        return [o.copy() for o in self.outputs]


def _buffers(
    f: ca.Function,
    given: Sequence[NDArray[np.float64] | None] | None,
    count: int,
    nnz: Callable[[int], int],
    kind: str,
) -> list[NDArray[np.float64]]:
    """Arrays bound to the inputs or outputs of ``f``: the given ones (checked) or new zeros."""
    arrays = list(given) if given is not None else []
    arrays += [None] * (count - len(arrays))
    out: list[NDArray[np.float64]] = []
    for i in range(count):
        arr = arrays[i]
        if arr is None:
            arr = np.zeros(nnz(i))
        if arr.dtype != np.float64 or not arr.flags.c_contiguous or arr.size != nnz(i):
            raise ConfigurationError(f"{kind} {i} of {f.name()} must be a contiguous float64 array of size {nnz(i)}")
        out.append(arr)
    return out
