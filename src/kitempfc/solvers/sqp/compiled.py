"""Building, compiling and loading the condensed SQP in one place: :func:`build_sqp`.

The SQP functions (:mod:`kitempfc.solvers.sqp.functions`) are C code compiled with the system
compiler and cached on disk (:func:`kitempfc._build.codegen.compile_functions`), with CasADi's
interpreted functions as the fallback. For the Gauss–Newton Hessian the C loop
(:mod:`kitempfc.solvers.sqp.cloop`) and CasADi's generated DAQP QP it calls are compiled into
the same shared object (``-O2``, ``-Wall -Wextra -Werror`` with the generated part's warnings
silenced) when the CasADi wheel ships DAQP's headers and library. If that build fails, the SQP
functions are compiled without the loop, so only the loop falls back to Python.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca

from ..._build.casadi_support import daqp_build_flags
from ..._build.codegen import CompileMode, CompileReport, compile_functions
from ...ocp import OCP
from .cloop import CompiledLoop, loop_build
from .functions import SQPFunctions, build_sqp_functions, sx_ocp
from .options import Hessian
from .workspace import SQPWorkspace

__all__ = ["CompiledSQP", "build_sqp", "compile_sqp_functions"]


@dataclass(frozen=True)
class CompiledSQP:
    """The loaded SQP functions, how they were obtained, and where the C loop is.

    ``loop_path`` is the shared object holding the loop (``""`` if it was not built; then
    ``loop_reason`` says why); ``loop_prefix`` the prefix of its symbols.
    """

    functions: SQPFunctions
    report: CompileReport
    loop_path: str
    loop_prefix: str
    loop_reason: str


def compile_sqp_functions(fns: SQPFunctions, mode: CompileMode, *, with_loop: bool) -> CompiledSQP:
    """Compile and load ``fns`` (and the C loop if ``with_loop``); ``qp`` stays CasADi's DAQP plug-in."""
    funcs: list[ca.Function] = [fns.prep, fns.expand, fns.merit]
    if fns.feedback is not None and fns.m_update is not None:
        funcs += [fns.feedback, fns.m_update]
    prefix = f"kmpfc_loop_{fns.tag}"
    base = f"kmpfc_{fns.tag}{'_s' if fns.feedback is not None else ''}"
    daqp_flags = daqp_build_flags() if with_loop else None
    loop_error = ""
    if daqp_flags is not None and mode != "never":
        source, flags = loop_build(prefix, fns.prep.name(), fns.qp.name(), fns.expand.name(), fns.merit.name())
        loaded, report = compile_functions(
            funcs,
            base + "_l",
            mode="auto",
            extra_source=source,
            # -O2 for this shared object only: prep runs several times per solve and is faster; the
            # build takes about twice as long, once per configuration
            extra_flags=(*daqp_flags, "-O2", *flags),
            # the generated QP is called by the C loop only; Python keeps the plug-in (same numbers)
            extra_functions=[fns.qp],
        )
        if report.mode != "interpreted":
            return CompiledSQP(_with(fns, loaded), report, report.path, prefix, "")
        # no compiler, or the loop / DAQP part did not build (e.g. another CasADi version):
        # compile the SQP functions alone, so that only the loop falls back to Python
        loop_error = report.reason
    loaded, report = compile_functions(funcs, base, mode=mode)
    if not with_loop:
        reason = "not requested (c_loop=False or a Hessian other than Gauss-Newton)"
    elif report.mode == "interpreted":
        reason = f"functions not compiled: {report.reason}"
    elif loop_error:
        reason = f"building the C loop failed ({loop_error}); SQP functions compiled without it"
    else:
        reason = "DAQP headers/library not found in the CasADi wheel"
    return CompiledSQP(_with(fns, loaded), report, "", prefix, reason)


def _with(fns: SQPFunctions, loaded: list[ca.Function]) -> SQPFunctions:
    """``fns`` with the loaded functions in place of the symbolic ones (same order as compiled)."""
    prep, expand, merit, *rti = loaded
    feedback, m_update = (rti[0], rti[1]) if rti else (None, None)
    return replace(fns, prep=prep, expand=expand, merit=merit, feedback=feedback, m_update=m_update)


def build_sqp(
    ocp: OCP,
    hessian: Hessian = "exact",
    *,
    regularization: float = 1e-10,
    sensitivities: bool = False,
    compile: CompileMode = "auto",
    c_loop: bool = True,
    qp_primal_tol: float = 1e-10,
) -> SQPWorkspace:
    """The condensed SQP of ``ocp``: functions built, compiled, loaded, bound to a workspace.

    Parameters
    ----------
    ocp : OCP
    hessian : {"gauss-newton", "gauss-newton-terminal", "exact"}
    regularization : float
        Multiple of the identity added to the condensed Hessian.
    sensitivities : bool
        Also build the RTI feedback functions.
    compile : {"auto", "always", "never"}
    c_loop : bool
        Compile the Gauss–Newton SQP loop as well (``hessian="gauss-newton"`` only, when the
        functions are compiled and DAQP's headers ship with CasADi).
    qp_primal_tol : float
        DAQP's primal feasibility tolerance.
    """
    ocp = sx_ocp(ocp)
    fns = build_sqp_functions(
        ocp, hessian, regularization=regularization, sensitivities=sensitivities, qp_primal_tol=qp_primal_tol
    )
    compiled = compile_sqp_functions(fns, compile, with_loop=hessian == "gauss-newton" and c_loop)
    ws = SQPWorkspace(ocp, hessian, compiled.functions, compiled.report)
    ws.loop_reason = compiled.loop_reason
    if compiled.loop_path:
        loop = CompiledLoop(compiled.loop_path, compiled.loop_prefix, ws.loop_buffers())
        if loop.ok:
            ws.loop = loop
        else:
            ws.loop_reason = loop.reason
    return ws
