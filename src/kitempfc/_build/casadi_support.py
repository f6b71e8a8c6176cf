"""CasADi-specific helpers kept in one place (solver creation, error mapping)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import casadi as ca

from .codegen import compile_functions
from ..errors import ConfigurationError, SolverError

__all__ = ["ORACLE_FUNCTIONS", "SUCCESS_STATUSES", "compile_nlpsol_oracle", "daqp_build_flags", "make_nlpsol"]

#: Return statuses that count as a converged solve.
SUCCESS_STATUSES = frozenset(
    {"Solve_Succeeded", "Solved_To_Acceptable_Level", "SUCCESS", "Converged", "Solve_Succeeded_Feasible"}
)


def daqp_build_flags() -> tuple[str, ...] | None:
    """Compiler flags to build CasADi-generated code that calls DAQP, or ``None`` if unavailable.

    The CasADi wheel ships DAQP's headers (``casadi/include/daqp``) and a static
    library (``libdaqpstat.a``); generated code of a ``conic(..., "daqp", ...)``
    includes ``<daqp/api.h>`` and links against it.
    """
    root = Path(ca.__file__).resolve().parent
    include = root / "include"
    lib = root / "libdaqpstat.a"
    if not ((include / "daqp" / "api.h").is_file() and lib.is_file()):
        return None
    # memory slots of each generated function = compiled SQP loops alive at once in a process
    return (f"-I{include}", "-DCASADI_MAX_NUM_THREADS=64", str(lib))


def make_nlpsol(name: str, solver: str, nlp: Mapping[str, Any], options: Mapping[str, Any]) -> ca.Function:
    """Create ``ca.nlpsol`` and turn CasADi's errors into kitempfc errors.

    Unknown option names or plug-ins raise :class:`ConfigurationError` with
    CasADi's message attached; other build failures raise :class:`SolverError`.
    """
    try:
        return ca.nlpsol(name, solver, dict(nlp), dict(options))
    except RuntimeError as exc:
        msg = str(exc)
        first = next((ln.strip() for ln in msg.splitlines() if "Unknown option" in ln or "not found" in ln), "")
        if "Unknown option" in msg or "Plugin" in msg or "not found" in msg or "option" in msg.lower():
            raise ConfigurationError(
                f"cannot create NLP solver {solver!r} with options {sorted(options)}: {first or msg[-400:]}"
            ) from exc
        raise SolverError(f"building NLP solver {solver!r} failed: {msg[-400:]}") from exc


#: The oracle functions an interior-point ``nlpsol`` plug-in evaluates (CasADi's names).
ORACLE_FUNCTIONS = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l", "nlp_grad")


def compile_nlpsol_oracle(
    name: str,
    solver: str,
    nlp: Mapping[str, Any],
    options: Mapping[str, Any],
    *,
    mode: Literal["auto", "always", "never"] = "auto",
) -> tuple[ca.Function, Any]:
    """``nlpsol`` whose oracle functions (objective, constraints, derivatives) are compiled C.

    CasADi's ``nlpsol`` evaluates its oracle (``nlp_f``, ``nlp_jac_g``, ``nlp_hess_l``, ...)
    with its virtual machine. This builds the solver once, generates and compiles those
    functions with :func:`kitempfc._build.codegen.compile_functions` (cached on disk), and builds
    it again with them in its function cache (the ``cache`` option of CasADi functions), so
    the plug-in calls the compiled code: same iterates, IPOPT ~1.8× faster on the MPFC NLP.
    Returns ``(solver, CompileReport)``; without compilation, the plain solver.
    """
    first = make_nlpsol(name, solver, nlp, options)
    funcs = []
    for fname in ORACLE_FUNCTIONS:
        try:
            funcs.append(first.get_function(fname))
        except RuntimeError:  # not used by this plug-in / problem
            continue
    compiled, report = compile_functions(funcs, f"kmpfc_oracle_{solver}", mode=mode)
    if report.mode == "interpreted":
        return first, report
    opts = dict(options)
    opts["cache"] = {f.name(): g for f, g in zip(funcs, compiled, strict=True)}
    return make_nlpsol(name, solver, nlp, opts), report
