"""The SQP iterations on a :class:`~kitempfc.solvers.sqp.workspace.SQPWorkspace`.

:func:`iterate` runs them from the iterate in the workspace, in the compiled C loop
(:mod:`kitempfc.solvers.sqp.cloop`) when it is built and asked for, else in Python
(:func:`python_iterations`, with :func:`line_search`). Both are the same algorithm, operation
for operation: the KKT test, the best-iterate bookkeeping, the stall test, one QP, the
expansion of the step, and the non-monotone Armijo line search on the l1 merit function.
The Python loop also serves the exact-Hessian stage (it convexifies the Hessian before each
QP), the interpreted fallback and ``c_loop=False``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .convexify import Convexifier
from .options import SQPOptions
from .workspace import SQPWorkspace

__all__ = ["BestIterate", "IterationResult", "MeritState", "iterate", "line_search", "python_iterations"]

#: Only an iterate with a KKT residual below this helps the fallback (it is kept as the best).
NEAR_CONVERGED = 1e-2


@dataclass
class BestIterate:
    """The best near-converged iterate of a solve (KKT residual ``err``), for the IPOPT fallback."""

    w: NDArray[np.float64]
    lam_x: NDArray[np.float64]
    lam_g: NDArray[np.float64]
    err: float = math.inf

    @classmethod
    def zeros(cls, n_w: int, n_g: int) -> BestIterate:
        return cls(np.zeros(n_w), np.zeros(n_w), np.zeros(n_g))

    def store(self, err: float, w: NDArray[np.float64], lam_x: NDArray[np.float64], lam_g: NDArray[np.float64]) -> None:
        self.err = err
        np.copyto(self.w, w)
        np.copyto(self.lam_x, lam_x)
        np.copyto(self.lam_g, lam_g)


@dataclass(frozen=True)
class IterationResult:
    """``state`` (``"converged"``, ``"max-iter"``, ``"stalled"``, ``"qp-failed"``), iterations, last KKT."""

    state: str
    iterations: int
    kkt: float


@dataclass
class MeritState:
    """Penalty weight ``nu`` (never decreases within a solve) and the last merit terms ``(f, viol)``."""

    nu: float = 0.0
    history: list[tuple[float, float]] = field(default_factory=list)


def iterate(
    ws: SQPWorkspace,
    options: SQPOptions,
    max_iter: int,
    best: BestIterate,
    *,
    stall_check: bool = False,
    hot_start: bool = False,
    convexify: Convexifier | None = None,
) -> IterationResult:
    """SQP iterations from the iterate in ``ws`` (``w``, ``p``, ``lam_g``, ``lam_x``), written in place.

    ``stall_check``: return ``"stalled"`` if the KKT residual is still above ``options.stall_kkt``
    after ``options.stall_iter`` iterations. ``hot_start``: the C loop's hot-started QP.
    ``convexify``: applied to the Hessian before each QP (then the Python loop runs). On return
    the workspace holds the last iterate, linearised; ``best`` the best near-converged one.
    """
    loop = ws.loop
    if loop is None or not options.c_loop or convexify is not None:
        return python_iterations(ws, options, max_iter, best, stall_check=stall_check, convexify=convexify)
    r = loop.run(
        tol=options.tol,
        max_iter=max_iter,
        stall_check=stall_check,
        stall_iter=options.stall_iter,
        stall_kkt=options.stall_kkt,
        line_search=options.line_search,
        best_err=best.err,
        hot_start=hot_start,
    )
    # the best near-converged iterate only serves the fallback of an unconverged solve
    if r.state != "converged" and r.best_err < best.err:
        best.store(r.best_err, ws.best_w, ws.best_lam_x, ws.best_lam_g)
    return IterationResult(r.state, r.iterations, r.kkt)


def python_iterations(
    ws: SQPWorkspace,
    options: SQPOptions,
    max_iter: int,
    best: BestIterate,
    *,
    stall_check: bool = False,
    convexify: Convexifier | None = None,
) -> IterationResult:
    """The SQP iterations in Python (see :func:`iterate`)."""
    merit = MeritState()
    tol = options.tol
    kkt = ws.kkt
    prep, solve_qp, expand = ws.prep.eval, ws.qp.eval, ws.expand.eval
    err = math.inf
    prep()
    for it in range(max_iter + 1):
        err = float(kkt[3])
        if err <= tol:
            return IterationResult("converged", it, err)
        if err < best.err and err < NEAR_CONVERGED:
            best.store(err, ws.w, ws.lam_x, ws.lam_g)
        if it == max_iter or not math.isfinite(err):
            break
        if stall_check and it == options.stall_iter and err > options.stall_kkt:
            return IterationResult("stalled", it, err)
        if not qp_data_finite(ws):
            return IterationResult("qp-failed", it, err)
        if convexify is not None:
            convexify()
        ws.qp_x[0] = math.nan  # a QP that fails leaves its output as the previous QP wrote it
        solve_qp()
        if not (math.isfinite(ws.qp_cost[0]) and math.isfinite(ws.qp_x[0])):
            return IterationResult("qp-failed", it, err)
        expand()
        if options.line_search:
            line_search(ws, merit)  # leaves the accepted iterate linearised (prep evaluated)
        else:
            ws.w[:] = ws.w_new
            ws.lam_g[:] = ws.lam_g_new
            ws.lam_x[:] = ws.lam_x_new
            prep()
    return IterationResult("max-iter", max_iter, err)


def qp_data_finite(ws: SQPWorkspace) -> bool:
    """Whether the condensed QP's data are usable: finite Hessian, gradient and rows, bounds not NaN.

    Row and input bounds may be infinite (one-sided rows); nothing else may be. The C loop makes the
    same check before each QP.
    """
    return bool(
        np.isfinite(ws.H).all()
        and np.isfinite(ws.g).all()
        and np.isfinite(ws.A).all()
        and not np.isnan(ws.lbA).any()
        and not np.isnan(ws.ubA).any()
        and not np.isnan(ws.lbU).any()
        and not np.isnan(ws.ubU).any()
    )


def line_search(ws: SQPWorkspace, merit: MeritState) -> float:
    """Non-monotone Armijo backtracking on the l1 merit ``f + nu |c|_1``; returns the step length.

    ``nu`` never decreases within a solve and exceeds the largest QP multiplier. The reference
    value is the largest merit of the last five iterates (Grippo-Lampariello-Lucidi), so full
    steps that increase the merit a little (Maratos effect of the nonlinear terminal
    constraints) are still accepted and the local convergence of the full-step SQP is kept. The
    full step is tried first, by linearising there (``prep``, which an accepted step needs
    anyway, gives its merit terms): close to a solution the search costs nothing extra. A
    rejected full step is backtracked on the merit function alone, and the accepted trial point
    is linearised. On return the iterate (``ws.w``, ``ws.lam_g``, ``ws.lam_x``) is the accepted
    point and the ``prep`` outputs belong to it.
    """
    lam_max, gdz = ws.ls_data.tolist()  # computed with the step by ``expand``
    merit.nu = max(merit.nu, 1.01 * lam_max + 1e-8)
    nu = merit.nu
    v0 = float(ws.viol[0])
    hist = merit.history
    hist.append((float(ws.f[0]), v0))
    if len(hist) > 5:
        del hist[0]
    phi0 = hist[0][0] + nu * hist[0][1]
    for f, v in hist[1:]:
        phi = f + nu * v
        if phi > phi0:
            phi0 = phi
    slope = min(gdz - nu * v0, 0.0)  # directional derivative of the merit along the SQP step
    np.copyto(ws.w_old, ws.w)
    np.copyto(ws.lam_g_old, ws.lam_g)
    np.copyto(ws.lam_x_old, ws.lam_x)
    ws.w[:] = ws.w_new
    ws.lam_g[:] = ws.lam_g_new
    ws.lam_x[:] = ws.lam_x_new
    ws.prep.eval()
    # Python floats: an overflow gives inf (as in the C loop), not a numpy warning
    if float(ws.f[0]) + nu * float(ws.viol[0]) <= phi0 + 1e-4 * slope:
        return 1.0
    dz = ws.w_new - ws.w_old
    alpha = 1.0
    for _ in range(20):
        alpha *= 0.5
        np.multiply(dz, alpha, out=ws.w_trial)
        ws.w_trial += ws.w_old
        ws.merit.eval()
        if float(ws.merit_f[0]) + nu * float(ws.merit_viol[0]) <= phi0 + 1e-4 * alpha * slope:
            break
    ws.w[:] = ws.w_trial
    np.subtract(ws.lam_g_new, ws.lam_g_old, out=ws.lam_g)
    ws.lam_g *= alpha
    ws.lam_g += ws.lam_g_old
    np.subtract(ws.lam_x_new, ws.lam_x_old, out=ws.lam_x)
    ws.lam_x *= alpha
    ws.lam_x += ws.lam_x_old
    ws.prep.eval()
    return alpha
