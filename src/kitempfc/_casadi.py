"""CasADi-specific helpers kept in one place (solver creation, error mapping)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import casadi as ca

from .errors import ConfigurationError, SolverError

__all__ = ["SUCCESS_STATUSES", "daqp_build_flags", "make_nlpsol"]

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
