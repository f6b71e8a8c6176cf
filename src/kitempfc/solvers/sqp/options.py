"""Options of the SQP and RTI back ends."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

from ..._build.codegen import COMPILE_MODES, CompileMode
from ..._validate import replace_fields
from ...errors import ConfigurationError

__all__ = ["HESSIANS", "Hessian", "RTIOptions", "SQPOptions"]

Hessian = Literal["exact", "gauss-newton", "gauss-newton-terminal"]
HESSIANS = ("exact", "gauss-newton", "gauss-newton-terminal")


@dataclass(frozen=True)
class SQPOptions:
    """Options of the converged SQP back end (``MPFController(..., solver=SQPOptions(...))``).

    Parameters
    ----------
    hessian : {"gauss-newton", "gauss-newton-terminal", "exact"}
        Hessian of the QP. Default ``"gauss-newton"`` (positive semidefinite, no
        multipliers needed; linear convergence, ~7-8 iterations per warm-started step).
        ``"gauss-newton-terminal"`` adds the exact curvature of (6d), (6e); ``"exact"``
        is the Hessian of the Lagrangian. Both are made positive definite by
        :class:`~kitempfc.solvers.sqp.convexify.Convexifier` and are currently *slower* on this problem
        (see ``docs/performance.md``). RTI always uses Gauss–Newton.
    tol : float
        KKT tolerance (infinity norm of stationarity, primal infeasibility and
        complementarity), > 0. Default 1e-6.
    max_iter : int
        Gauss–Newton SQP iterations before the second stage / fallback, >= 1. Default 20
        (with a second stage, a run still above a KKT residual of 1e-3 after 10 hands over early).
    cold_max_iter : int
        The same for a cold start (no multipliers given) with ``cold_solver="ipopt"``,
        >= 1. Default 15.
    fallback : {"ipopt", "none"}
        What to do when the SQP does not converge.
    compile : {"auto", "always", "never"}
        C compilation of the SQP functions (see :mod:`kitempfc._build.codegen`).
    regularization : float
        Multiple of the identity added to the condensed Hessian, >= 0. Default 1e-10.
    line_search : bool
        Armijo backtracking on the l1 exact-penalty merit function (default on).
        Without it full steps are taken, which can cycle in transients.
    second_stage : {"exact", "none"}
        When a *warm-started* Gauss–Newton SQP does not converge in ``max_iter``
        iterations, ``"exact"`` (default) restarts the SQP from the same guess with the
        exact Hessian of the Lagrangian (convexified) before the ``fallback``; it
        converges superlinearly where the neglected curvature of (6d) stalls
        Gauss–Newton. Ignored when ``hessian`` is not ``"gauss-newton"`` and for cold starts.
    second_max_iter : int
        Iterations of the second stage, >= 1. Default 25.
    cold_solver : {"sqp", "ipopt"}
        How a *cold* start (first step, after ``reset()``; one solve per cold-start guess)
        is finished when Gauss–Newton alone does not converge. ``"sqp"`` (default): up to
        ``cold_gn_iter`` Gauss–Newton iterations, then up to ``cold_exact_iter``
        exact-Hessian iterations from the last Gauss–Newton iterate (from the guess if
        that fails), IPOPT only if all fail. ``"ipopt"``: ``cold_max_iter`` Gauss–Newton
        iterations, then IPOPT from the guess (also what ``"sqp"`` does without an
        exact-Hessian stage: ``second_stage="none"``, or the RTI back end's
        re-initialisation). Measured with ``python examples/local_optima.py`` (60 random
        states, seed 0): the multi-start reaches the least cost found in 56 of 60 states with
        either, IPOPT's is higher than ``"sqp"``'s in 3, and the cold step takes 8.8 instead
        of 35.0 ms (median); see ``docs/ocp.md``.
    c_loop : bool
        Run the Gauss–Newton iterations in the compiled C loop (:mod:`kitempfc.solvers.sqp.cloop`;
        default on, same iterates as the Python loop, ~1.4× faster per solve). Needs the
        functions compiled; otherwise the Python loop runs.
    qp_hot_start : bool
        In the C loop, first solve each QP with the working set of the previous QP as
        equalities and accept the result if it is primal and dual feasible (then it is the
        QP's solution); DAQP otherwise (default on). Same solutions as DAQP up to rounding.
    stall_iter, stall_kkt : int, float
        With a second stage to go to, a warm-started Gauss–Newton run whose KKT residual is
        still above ``stall_kkt`` (> 0) after ``stall_iter`` (>= 1) iterations hands over to
        it early instead of using all ``max_iter``. Defaults 10 and 1e-3 (the steps that
        Gauss–Newton finishes are far below 1e-3 by then: its linear rate is about 0.3).
    cold_gn_iter, cold_exact_iter : int
        Iterations of a cold start with ``cold_solver="sqp"``: Gauss–Newton, then exact
        Hessian (>= 1). Defaults 50 and 40.
    qp_primal_tol : float
        DAQP's primal feasibility tolerance (> 0). DAQP checks it on *normalised* rows; the
        terminal rows (6d), (6e) have norms up to ~1e2, so its default (1e-6) could leave them
        violated by ~1e-5 and stall the SQP there. Default 1e-10.
    """

    hessian: Hessian = "gauss-newton"
    tol: float = 1e-6
    max_iter: int = 20
    cold_max_iter: int = 15
    fallback: Literal["ipopt", "none"] = "ipopt"
    compile: CompileMode = "auto"
    regularization: float = 1e-10
    line_search: bool = True
    second_stage: Literal["exact", "none"] = "exact"
    second_max_iter: int = 25
    cold_solver: Literal["sqp", "ipopt"] = "sqp"
    c_loop: bool = True
    qp_hot_start: bool = True
    stall_iter: int = 10
    stall_kkt: float = 1e-3
    cold_gn_iter: int = 50
    cold_exact_iter: int = 40
    qp_primal_tol: float = 1e-10

    def __post_init__(self) -> None:
        if self.hessian not in HESSIANS:
            raise ConfigurationError(f"hessian must be one of {HESSIANS}, got {self.hessian!r}")
        if not (isinstance(self.tol, (int, float)) and math.isfinite(self.tol) and self.tol > 0):
            raise ConfigurationError(f"tol must be a finite number > 0, got {self.tol!r}")
        for name in ("max_iter", "cold_max_iter", "second_max_iter", "stall_iter", "cold_gn_iter", "cold_exact_iter"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ConfigurationError(f"{name} must be an integer >= 1, got {value!r}")
        if self.second_stage not in ("exact", "none"):
            raise ConfigurationError(f"second_stage must be 'exact' or 'none', got {self.second_stage!r}")
        for name in ("c_loop", "qp_hot_start"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigurationError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.cold_solver not in ("ipopt", "sqp"):
            raise ConfigurationError(f"cold_solver must be 'ipopt' or 'sqp', got {self.cold_solver!r}")
        if self.fallback not in ("ipopt", "none"):
            raise ConfigurationError(f"fallback must be 'ipopt' or 'none', got {self.fallback!r}")
        if self.compile not in COMPILE_MODES:
            raise ConfigurationError(f"compile must be one of {COMPILE_MODES}, got {self.compile!r}")
        if not (isinstance(self.regularization, (int, float)) and self.regularization >= 0):
            raise ConfigurationError(f"regularization must be >= 0, got {self.regularization!r}")
        for name in ("stall_kkt", "qp_primal_tol"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigurationError(f"{name} must be a finite number > 0, got {value!r}")
        if self.line_search not in (True, False) or not isinstance(self.line_search, bool):
            raise ConfigurationError(f"line_search must be True or False, got {self.line_search!r}")

    def replace(self, **changes: Any) -> SQPOptions:
        """Return a copy with some fields changed (validated again)."""
        return replace_fields(self, changes, noun="option")


@dataclass(frozen=True)
class RTIOptions:
    """Options of the real-time-iteration back end (``MPFController(..., solver=RTIOptions(...))``).

    Parameters
    ----------
    sqp : SQPOptions
        Options of the condensed QP (``regularization``, ``compile``, ``qp_primal_tol``; the
        Hessian must be Gauss–Newton) and of the converged Gauss–Newton SQP that RTI runs
        at a cold start and after a path switch (``tol``, ``max_iter``, ``cold_max_iter``,
        ``fallback``, ``line_search``, ...). That SQP has no exact-Hessian stage, so
        ``second_stage`` and ``cold_solver="sqp"`` do not apply: a cold start is finished by
        IPOPT after ``cold_max_iter`` Gauss–Newton iterations.
    """

    sqp: SQPOptions = field(default_factory=SQPOptions)

    def __post_init__(self) -> None:
        if not isinstance(self.sqp, SQPOptions):
            raise ConfigurationError(f"RTIOptions.sqp must be an SQPOptions, got {type(self.sqp).__name__}")
        if self.sqp.hessian != "gauss-newton":
            raise ConfigurationError(
                f"the real-time iteration supports hessian='gauss-newton' only, got {self.sqp.hessian!r}"
            )

    def replace(self, **changes: Any) -> RTIOptions:
        """Return a copy with some fields changed (validated again)."""
        return replace_fields(self, changes, noun="option")
