"""The Gauss–Newton SQP loop in C (``cloop.c``, ``cloop_hotqp.c``: package data) and its ctypes binding.

:func:`~kitempfc.solvers.sqp.iteration.python_iterations` runs one SQP iteration as three
compiled calls (``prep``, the DAQP QP, ``expand``) plus a few lines of Python (convergence
test, best-iterate bookkeeping, the non-monotone line search, the copies of the iterate).
``cloop.c`` is the *same* loop in C, ``cloop_hotqp.c`` its hot-started QP.
:mod:`kitempfc.solvers.sqp.compiled` appends both to the generated code of the SQP functions
(one translation unit, one cached shared object; the names of the generated functions are
passed as ``-D`` macros, see :func:`loop_build`), and :class:`CompiledLoop` calls the loop on
the numpy buffers of the :class:`~kitempfc.solvers.sqp.workspace.SQPWorkspace`, one foreign
call per solve.

The C loop performs the same floating-point operations in the same order as the Python loop
(the functions it calls are the same generated code), so both give the same iterates;
``tests/test_backends.py`` checks that. It covers the Gauss–Newton Hessian only (no
convexification); the exact-Hessian second stage and the IPOPT fallback stay in Python.

The interface is three structs (``kmpfc_loop_setup``, ``kmpfc_loop_options``,
``kmpfc_loop_result`` in ``cloop.c``) mirrored by :class:`LoopSetup`, :class:`LoopOptions` and
:class:`LoopOutcome`; their sizes are checked against the compiled ones at load.

Memory slots: each generated function has ``CASADI_MAX_NUM_THREADS`` (64) memory slots, and a
loop checks out one of each, so at most 64 loops can be alive in a process; one more fails to
set up (:attr:`CompiledLoop.reason`) and its SQP runs the Python loop. A loop returns its
slots when it is garbage-collected. The first loop of a process takes one reference to the
generated functions that is never returned: at a reference count of zero CasADi frees the
memory of every slot but keeps them on its free list, and would hand out freed memory later.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources

import numpy as np
from numpy.typing import NDArray

from ...errors import ConfigurationError, KiteMPFCError

__all__ = ["STATES", "CompiledLoop", "LoopOptions", "LoopOutcome", "LoopResult", "LoopSetup", "loop_build"]

#: Return codes of the C loop (same meaning as the state of the Python iterations).
STATES = {0: "converged", 1: "max-iter", 2: "stalled", 3: "qp-failed"}

_PP = ctypes.POINTER(ctypes.c_void_p)
_LL = ctypes.c_longlong
_D = ctypes.c_double


class LoopSetup(ctypes.Structure):
    """``kmpfc_loop_setup``: the buffers of the four functions and the positions the loop reads."""

    _fields_ = [
        ("prep_in", _PP),
        ("prep_out", _PP),
        ("qp_in", _PP),
        ("qp_out", _PP),
        ("expand_in", _PP),
        ("expand_out", _PP),
        ("merit_in", _PP),
        ("merit_out", _PP),
        ("best_w", ctypes.c_void_p),
        ("best_lam_x", ctypes.c_void_p),
        ("best_lam_g", ctypes.c_void_p),
        *((name, _LL) for name in ("n_w", "n_g", "n_u", "n_a", "prep_kkt", "prep_f", "prep_viol")),
        *((name, _LL) for name in ("qp_h", "qp_g", "qp_a", "qp_lba", "qp_uba", "qp_lbx", "qp_ubx")),
        *((name, _LL) for name in ("qp_x", "qp_cost", "qp_lam_a", "qp_lam_x")),
    ]


class LoopOptions(ctypes.Structure):
    """``kmpfc_loop_options``: the options of one run."""

    _fields_ = [
        ("tol", _D),
        ("stall_kkt", _D),
        ("best_err", _D),
        ("max_iter", _LL),
        ("stall_iter", _LL),
        ("stall_check", _LL),
        ("line_search", _LL),
        ("hot_start", _LL),
    ]


class LoopOutcome(ctypes.Structure):
    """``kmpfc_loop_result``: the outcome of one run (hot-start counters cumulative)."""

    _fields_ = [
        ("state", _LL),
        ("iterations", _LL),
        ("kkt", _D),
        ("best_err", _D),
        ("hot_attempts", _LL),
        ("hot_accepted", _LL),
    ]


_STRUCTS = (LoopSetup, LoopOptions, LoopOutcome)


class LoopABIError(KiteMPFCError):
    """The compiled loop's structs differ from their :mod:`ctypes` mirrors."""


#: The C files of the loop (package data), in the order they are appended to the generated code.
LOOP_FILES = ("cloop_hotqp.c", "cloop.c")


def loop_source() -> str:
    """The text of the loop's C files (:data:`LOOP_FILES`), one after the other."""
    root = resources.files(__package__)
    return "".join(root.joinpath(name).read_text() for name in LOOP_FILES)


def loop_build(prefix: str, prep: str, qp: str, expand: str, merit: str) -> tuple[str, tuple[str, ...]]:
    """``(extra_source, extra_flags)`` to compile the loop with the generated functions of these names.

    The flags name the functions (``-DKMPFC_...``), turn warnings into errors, and include
    ``cloop_prelude.h`` before the generated code: it switches off the warnings CasADi's
    generated code emits; the source starts by switching them on again for the loop.
    """
    prelude = resources.files(__package__).joinpath("cloop_prelude.h")
    with resources.as_file(prelude) as path:
        prelude_path = str(path)
    # the prelude is compiled by path: its text goes into the source (the cache key) as a digest
    digest = hashlib.sha256(prelude.read_bytes()).hexdigest()[:16]
    flags = (
        "-Wall",
        "-Wextra",
        "-Werror",
        "-include",
        prelude_path,
        f"-DKMPFC_LOOP={prefix}",
        f"-DKMPFC_PREP={prep}",
        f"-DKMPFC_QP={qp}",
        f"-DKMPFC_EXPAND={expand}",
        f"-DKMPFC_MERIT={merit}",
    )
    source = f"\n/* cloop_prelude.h sha256 {digest} */\n#pragma GCC diagnostic pop\n" + loop_source()
    return source, flags


@dataclass(frozen=True)
class LoopResult:
    """Outcome of one C-loop run: ``state`` as in the Python iterations, iterations, KKT, best error."""

    state: str
    iterations: int
    kkt: float
    best_err: float


def _pointers(arrays: Sequence[NDArray[np.float64]]) -> ctypes.Array[ctypes.c_void_p]:
    arr = (ctypes.c_void_p * max(len(arrays), 1))()
    for i, a in enumerate(arrays):
        arr[i] = a.ctypes.data
    return arr


@dataclass(frozen=True)
class LoopBuffers:
    """The arrays a loop works on (they must stay alive and never be rebound).

    ``functions`` maps ``"prep"``, ``"qp"``, ``"expand"``, ``"merit"`` to the input and output
    arrays of the function, in order; ``best`` receive the best near-converged iterate;
    ``positions`` are the :class:`LoopSetup` sizes and positions by name.
    """

    functions: dict[str, tuple[Sequence[NDArray[np.float64]], Sequence[NDArray[np.float64]]]]
    best: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
    positions: dict[str, int]


class CompiledLoop:
    """ctypes binding of the C loop with symbol prefix ``prefix`` in the shared object ``so_path``.

    After construction :attr:`ok` says whether the loop is usable, :attr:`reason` why not.
    """

    def __init__(self, so_path: str, prefix: str, buffers: LoopBuffers) -> None:
        self.ok = False
        self.reason = ""
        self._handle: int | None = None
        self._so_path, self._prefix, self.buffers = so_path, prefix, buffers
        try:
            lib = ctypes.CDLL(so_path)
            new, self._free, self._run, self._solve_qp, sizeof = (
                getattr(lib, f"{prefix}_{name}") for name in ("new", "free", "run", "solve_qp", "sizeof")
            )
        except (OSError, AttributeError) as exc:
            self.reason = f"loading the compiled SQP loop from {so_path} failed: {exc}"
            return
        sizeof.restype, sizeof.argtypes = _LL, [ctypes.c_int]
        sizes = [int(sizeof(i)) for i in range(len(_STRUCTS))]
        expected = [ctypes.sizeof(s) for s in _STRUCTS]
        if sizes != expected:
            raise LoopABIError(
                f"the compiled SQP loop in {so_path} has struct sizes {sizes} (setup, options, result); "
                f"the ctypes mirrors in kitempfc.solvers.sqp.cloop have {expected}: they must be equal"
            )
        new.restype, new.argtypes = ctypes.c_void_p, [ctypes.POINTER(LoopSetup)]
        self._free.restype, self._free.argtypes = None, [ctypes.c_void_p]
        self._run.restype = ctypes.c_int
        self._run.argtypes = [ctypes.c_void_p, ctypes.POINTER(LoopOptions), ctypes.POINTER(LoopOutcome)]
        self._solve_qp.restype, self._solve_qp.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.c_int]
        self._setup = self._make_setup(buffers)
        handle = new(ctypes.byref(self._setup))
        if not handle:
            self.reason = (
                "setting up the compiled SQP loop failed (out of memory, or more than "
                "CASADI_MAX_NUM_THREADS = 64 loops alive in this process)"
            )
            return
        self._handle = int(handle)
        self.ok = True
        self._opts = LoopOptions()
        self._outcome = LoopOutcome()
        self._last_key: tuple[float, float, int, bool, int, bool] | None = None
        self._args = (ctypes.c_void_p(self._handle), ctypes.byref(self._opts), ctypes.byref(self._outcome))

    def _make_setup(self, buffers: LoopBuffers) -> LoopSetup:
        setup = LoopSetup()
        self._arrays = []  # the pointer arrays the setup points to: kept alive with the loop
        for key in ("prep", "qp", "expand", "merit"):
            for side, arrays in zip(("in", "out"), buffers.functions[key], strict=True):
                ptrs = _pointers(arrays)
                self._arrays.append(ptrs)
                setattr(setup, f"{key}_{side}", ctypes.cast(ptrs, _PP))
        setup.best_w, setup.best_lam_x, setup.best_lam_g = (a.ctypes.data for a in buffers.best)
        for name, value in buffers.positions.items():
            setattr(setup, name, value)
        return setup

    def hot_start_stats(self) -> tuple[int, int]:
        """``(attempts, accepted)`` of the hot-started QP since the loop was built (as of the last run)."""
        return int(self._outcome.hot_attempts), int(self._outcome.hot_accepted)

    def solve_qp(self, mode: int) -> int:
        """Solve the QP in the buffers: 0 DAQP, 1 the hot start alone (returns 1 if it accepted), 2 both.

        The hot start takes its working set from the QP's multiplier outputs (the last QP's).
        """
        if mode not in (0, 1, 2):
            raise ConfigurationError(
                f"solve_qp mode must be 0 (DAQP), 1 (hot start) or 2 (hot start, then DAQP), got {mode!r}"
            )
        return int(self._solve_qp(ctypes.c_void_p(self._handle), mode))

    def __del__(self, _c_void_p: type[ctypes.c_void_p] = ctypes.c_void_p) -> None:
        handle = getattr(self, "_handle", None)
        free = getattr(self, "_free", None)
        if handle and free is not None:
            self._handle = None
            # no module globals here (contextlib, ctypes): at interpreter shutdown they may be gone
            try:
                free(_c_void_p(handle))
            except Exception:
                return  # nothing to report to at shutdown; the OS frees the memory

    def run(
        self,
        *,
        tol: float,
        max_iter: int,
        stall_check: bool,
        stall_iter: int,
        stall_kkt: float,
        line_search: bool,
        best_err: float,
        hot_start: bool,
    ) -> LoopResult:
        """Run the loop from the iterate in the ``prep`` inputs (written in place)."""
        opts = self._opts
        key = (tol, stall_kkt, max_iter, stall_check, stall_iter, line_search)
        if key != self._last_key:  # the options rarely change: write them only then
            opts.tol, opts.stall_kkt, opts.max_iter, opts.stall_iter = tol, stall_kkt, max_iter, stall_iter
            opts.stall_check, opts.line_search = int(stall_check), int(line_search)
            self._last_key = key
        opts.best_err = best_err
        opts.hot_start = hot_start
        code = self._run(*self._args)
        out = self._outcome
        kkt = out.kkt
        return LoopResult(
            STATES.get(code, "qp-failed"), out.iterations, kkt if math.isfinite(kkt) else math.nan, out.best_err
        )
