"""The exported C controller as a solver back end (``MPFController(..., solver=CSolverOptions())``).

:class:`CBackend` builds (or finds in the compile cache) the native shared library of the export
of the controller's configuration (:func:`~kitempfc.embedded.build.native_library`) and calls its
raw NLP solve ``mpfc_solve`` through :mod:`ctypes` on a workspace it owns (one ``mpfc_t``, no
allocation per solve). The controller keeps building the guesses, the multi-start, the fallback
chain and the :class:`~kitempfc.control.types.StepResult`, so a closed loop with this back end is
the closed loop with :class:`~kitempfc.solvers.sqp.options.SQPOptions`, with the Gauss–Newton
iterations in the exported C. A solve the C does not converge (iteration limit, stall, QP
failure) is repeated by the Python SQP back end from the same guess (``fallback=CFallback.PYTHON_SQP``,
the default: exact-Hessian stage, then IPOPT, the statuses prefixed ``"python-sqp:"``), so the
iterates and inputs are those of the Python SQP.
"""

from __future__ import annotations

import ctypes
import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigurationError, SolverError
from ..ocp import OCP
from ..solvers.base import BackendResult, warm_duals
from ..solvers.registry import register_backend
from ..solvers.sqp.backend import SQPBackend
from ..solvers.sqp.options import SQPOptions
from .build import NativeLibrary, native_library
from .export import check_exportable

__all__ = ["CBackend", "CFallback", "CSolverOptions", "SolveInfo"]

#: Status codes of the C library (mpfc.h), by value.
C_STATUS = {
    0: "converged",
    1: "max-iter",
    2: "qp-failed",
    3: "deadline",
    -1: "bad-state",
    -2: "bad-parameter",
    -3: "bad-argument",
    -4: "not-prepared",
}


class CFallback(enum.Enum):
    """What :class:`CBackend` does with a solve the C library did not converge."""

    PYTHON_SQP = "python-sqp"  #: repeat it with the Python SQP back end (exact-Hessian stage, IPOPT)
    NONE = "none"  #: report it as failed (the controller's fallback chain applies)


@dataclass(frozen=True)
class CSolverOptions:
    """Options of the C back end.

    Parameters
    ----------
    sqp : SQPOptions
        Tolerance, iteration limits, stall test, line search, hot start and the options of the
        Python fallback (``hessian`` must be ``"gauss-newton"``).
    fallback : CFallback
        Default :attr:`CFallback.PYTHON_SQP`.
    """

    sqp: SQPOptions = field(default_factory=SQPOptions)
    fallback: CFallback = CFallback.PYTHON_SQP

    def __post_init__(self) -> None:
        if not isinstance(self.sqp, SQPOptions):
            raise ConfigurationError(f"CSolverOptions.sqp must be an SQPOptions, got {type(self.sqp).__name__}")
        if self.sqp.hessian != "gauss-newton":
            raise ConfigurationError(
                f"the C back end runs the Gauss-Newton SQP: CSolverOptions.sqp.hessian must be 'gauss-newton', "
                f"got {self.sqp.hessian!r}"
            )
        if not isinstance(self.fallback, CFallback):
            raise ConfigurationError(
                f"CSolverOptions.fallback must be a CFallback ({', '.join(m.name for m in CFallback)}), "
                f"got {self.fallback!r}"
            )


class _Options(ctypes.Structure):
    _fields_ = [
        ("tol", ctypes.c_double),
        ("max_iter", ctypes.c_int),
        ("cold_max_iter", ctypes.c_int),
        ("stall_iter", ctypes.c_int),
        ("stall_kkt", ctypes.c_double),
        ("stall_check", ctypes.c_int),
        ("line_search", ctypes.c_int),
        ("hot_start", ctypes.c_int),
        ("qp_max_iter", ctypes.c_int),
        ("deadline", ctypes.c_double),
        ("clock", ctypes.c_void_p),
        ("clock_data", ctypes.c_void_p),
    ]


class SolveInfo(ctypes.Structure):
    """``mpfc_solve_info``: status, iterations, QPs, hot starts accepted, KKT residual, cost."""

    _fields_ = [
        ("status", ctypes.c_int),
        ("iterations", ctypes.c_int),
        ("qp_solves", ctypes.c_int),
        ("qp_hot_accepted", ctypes.c_int),
        ("kkt", ctypes.c_double),
        ("cost", ctypes.c_double),
    ]


_DP = ctypes.POINTER(ctypes.c_double)


class CLibrary:
    """One controller workspace in a loaded ``libmpfc.so`` (ABI checked at load)."""

    def __init__(self, lib_path: str, options: SQPOptions, n_w: int, n_g: int) -> None:
        self.lib = lib = ctypes.CDLL(lib_path)
        lib.mpfc_sizeof.restype, lib.mpfc_sizeof.argtypes = ctypes.c_size_t, [ctypes.c_int]
        sizes = (int(lib.mpfc_sizeof(0)), int(lib.mpfc_sizeof(1)))
        expected = (ctypes.sizeof(_Options), ctypes.sizeof(SolveInfo))
        if sizes != expected:
            raise SolverError(f"the C library {lib_path} has struct sizes {sizes}, the ctypes mirrors {expected}")
        lib.mpfc_workspace_size.restype = ctypes.c_size_t
        self.workspace_bytes = int(lib.mpfc_workspace_size())
        self._mem = np.zeros(self.workspace_bytes // 8 + 2)  # 8-byte aligned storage of one mpfc_t
        self.handle = ctypes.c_void_p(self._mem.ctypes.data)
        opt = _Options(
            tol=options.tol,
            max_iter=options.max_iter,
            cold_max_iter=options.cold_gn_iter,
            stall_iter=options.stall_iter,
            stall_kkt=options.stall_kkt,
            stall_check=0,
            line_search=int(options.line_search),
            hot_start=int(options.qp_hot_start),
            qp_max_iter=200,
            deadline=0.0,
        )
        lib.mpfc_init.restype, lib.mpfc_init.argtypes = ctypes.c_int, [ctypes.c_void_p, ctypes.POINTER(_Options)]
        code = lib.mpfc_init(self.handle, ctypes.byref(opt))
        if code != 0:
            raise SolverError(f"mpfc_init failed with status {code} ({C_STATUS.get(code, '?')})")
        lib.mpfc_solve.restype = ctypes.c_int
        lib.mpfc_solve.argtypes = [
            ctypes.c_void_p,
            _DP,
            _DP,
            _DP,
            _DP,
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_int,
            ctypes.POINTER(SolveInfo),
        ]
        lib.mpfc_reset.restype, lib.mpfc_reset.argtypes = None, [ctypes.c_void_p]
        self.info = SolveInfo()
        # the iterate fields of mpfc_t: after mpfc_init, w, lam_g, lam_x follow opt, p, tau and the flags
        self._offsets = self._locate(n_w, n_g)

    def _locate(self, n_w: int, n_g: int) -> tuple[int, int, int]:
        """Byte offsets of ``w``, ``lam_g``, ``lam_x`` in ``mpfc_t`` (exported by the library)."""
        lib = self.lib
        lib.mpfc_iterate_offset.restype, lib.mpfc_iterate_offset.argtypes = ctypes.c_size_t, [ctypes.c_int]
        return int(lib.mpfc_iterate_offset(0)), int(lib.mpfc_iterate_offset(1)), int(lib.mpfc_iterate_offset(2))

    def view(self, which: int, size: int) -> NDArray[np.float64]:
        """The iterate array ``which`` (0 w, 1 lam_g, 2 lam_x) of the workspace, as a numpy view."""
        start = self._offsets[which] // 8
        return self._mem[start : start + size]


def _ptr(a: NDArray[np.float64] | None) -> Any:
    return None if a is None else a.ctypes.data_as(_DP)


class CBackend:
    """Back end running the exported C library's Gauss–Newton SQP (``solver=CSolverOptions()``).

    Attributes
    ----------
    library : NativeLibrary
        The shared library (path, cache key, built now or cached).
    workspace_bytes : int
        ``sizeof(mpfc_t)``: the C controller's whole workspace.
    n_python : int
        Solves repeated by the Python SQP (:attr:`CFallback.PYTHON_SQP`).
    last_info : SolveInfo
        The C library's report of the last solve.
    """

    name = "c"

    def __init__(self, ocp: OCP, options: CSolverOptions | None = None) -> None:
        self.ocp = ocp
        self.options = options if options is not None else CSolverOptions()
        if not isinstance(self.options, CSolverOptions):
            raise ConfigurationError(f"CBackend needs CSolverOptions, got {type(self.options).__name__}")
        check_exportable(ocp.config)
        self.library: NativeLibrary = native_library(ocp.family, ocp.config, options=self.options.sqp)
        self._c = CLibrary(str(self.library.path), self.options.sqp, ocp.n_w, ocp.n_g)
        self.workspace_bytes = self._c.workspace_bytes
        self._w = self._c.view(0, ocp.n_w)
        self._lam_g = self._c.view(1, ocp.n_g)
        self._lam_x = self._c.view(2, ocp.n_w)
        self._python: SQPBackend | None = None
        self.n_python = 0
        self.last_info = self._c.info
        self._use_duals = bool(ocp.config.warm_start)
        self._p = np.zeros(ocp.layout.size)
        self._w0 = np.zeros(ocp.n_w)
        self._lx = np.zeros(ocp.n_w)
        self._lg = np.zeros(ocp.n_g)

    def python_backend(self) -> SQPBackend:
        """The Python SQP back end used for the solves the C does not converge (built on first use)."""
        if self._python is None:
            self._python = SQPBackend(self.ocp, self.options.sqp)
        return self._python

    def reset(self) -> None:
        """Forget the last QP's working set (and the Python fallback's state)."""
        self._c.lib.mpfc_reset(self._c.handle)
        if self._python is not None:
            self._python.reset()

    def uses_guess(self, p: NDArray[np.float64]) -> bool:
        """Always: every C solve starts from the guess it is given."""
        return True

    def statistics(self) -> dict[str, Any]:
        """Solves handed to the Python SQP and the size of the C workspace."""
        return {"python_sqp_solves": self.n_python, "workspace_bytes": self.workspace_bytes}

    def build_all(self) -> None:
        """Build the Python SQP the C hands its unconverged solves to, and its IPOPT fallback."""
        self.python_backend().build_fallback()

    def phase_times(self) -> None:
        """One phase."""
        return None

    def solve(
        self,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        lam_x0: NDArray[np.float64] | None,
        lam_g0: NDArray[np.float64] | None,
    ) -> BackendResult:
        opts = self.options.sqp
        duals = warm_duals(lam_x0, lam_g0, enabled=self._use_duals)
        warm = duals is not None
        cold_sqp = opts.cold_solver == "sqp" and opts.second_stage == "exact"
        max_iter = opts.max_iter if warm else (opts.cold_gn_iter if cold_sqp else opts.cold_max_iter)
        # as SQPBackend: with a second stage to go to, a warm run far from converged hands over early
        stall = warm and opts.second_stage == "exact" and self.options.fallback is CFallback.PYTHON_SQP
        np.copyto(self._w0, w0)
        np.copyto(self._p, p)
        lx = lg = None
        if duals is not None:
            np.copyto(self._lx, duals[0])
            np.copyto(self._lg, duals[1])
            lx, lg = self._lx, self._lg
        info = self._c.info
        code = self._c.lib.mpfc_solve(
            self._c.handle,
            _ptr(self._w0),
            _ptr(self._p),
            _ptr(lx),
            _ptr(lg),
            max_iter,
            int(stall),
            0,
            ctypes.byref(info),
        )
        if code == 0:
            return BackendResult(
                w=self._w.copy(),
                lam_x=self._lam_x.copy(),
                lam_g=self._lam_g.copy(),
                cost=float(info.cost),
                success=True,
                status="Solve_Succeeded",
                iterations=int(info.iterations),
            )
        reason = C_STATUS.get(code, f"status {code}")
        if code < 0:
            raise SolverError(f"mpfc_solve refused its arguments: {reason}")
        if self.options.fallback is CFallback.NONE:
            return BackendResult(
                w=self._w.copy(),
                lam_x=self._lam_x.copy(),
                lam_g=self._lam_g.copy(),
                cost=float(info.cost) if math.isfinite(info.cost) else math.nan,
                success=False,
                status=f"c-{reason}",
                iterations=int(info.iterations),
            )
        self.n_python += 1
        res = self.python_backend().solve(w0, p, lam_x0, lam_g0)
        return BackendResult(
            w=res.w,
            lam_x=res.lam_x,
            lam_g=res.lam_g,
            cost=res.cost,
            success=res.success,
            status=f"python-sqp:{res.status}",
            iterations=res.iterations,
        )


register_backend(CSolverOptions, CBackend)
