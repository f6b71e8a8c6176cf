"""Checks of the closed-form field against the printed formulas and an independent numerical solution.

:func:`printed_proposition8` evaluates the paper's printed Proposition 8 (for comparison);
:func:`reference_solution` solves problem (11) by IPOPT from several starts and
:func:`ellipse_scan` by scanning the ellipse (11c): the references of
``benchmarks/verify_field.py`` and the tests (see ``docs/field.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..control.field import FieldProblem
from ..control.field_algebra import _adj, _det
from ..errors import ConfigurationError

__all__ = ["ReferenceSolution", "ellipse_scan", "printed_proposition8", "reference_solution"]

FloatArray = NDArray[np.float64]


# ------------------------------------------------------ the printed formulas
def printed_proposition8(pb: FieldProblem, Q: ArrayLike) -> dict[str, FloatArray]:
    """Coefficients of Proposition 8 *as printed* and *as corrected*, for one point.

    Used by the tests and ``docs/field.md`` to show where the printed result
    differs. ``pb`` must describe a single point (scalar ``c``). Returns a
    dict with the printed ``b0, b1, b2, alpha0, alpha1`` and the correct
    ``b0_ok, b1_ok, b2_ok, alpha0_ok, alpha1_ok`` (so that, with
    ``sigma(mu) = l mu + c``, ``lambda(mu) = (b2 mu^2 + b1 mu + b0) / sigma``
    and ``w = (alpha1 mu + alpha0) / sigma``), and the quartic ``quartic``
    (highest power first) whose roots are the ``lambda = 0`` multipliers.
    """
    if pb.c.shape != ():
        raise ConfigurationError("printed_proposition8 expects the data of a single point")
    Qd = np.asarray(Q, dtype=float).reshape(3)
    g, P, H, h = pb.g, pb.P, pb.H, pb.h
    e2Q = float(np.sum(Qd * pb.e**2))
    I2 = np.eye(2)
    adjP, adjH = _adj(P), _adj(H)
    detP, detH = float(_det(P)), float(_det(H))
    out: dict[str, FloatArray] = {}
    out["l"] = np.asarray(-2 * g @ adjH @ g)
    out["c"] = np.asarray(-(g @ adjP @ g) - g @ g)
    out["b0"] = np.asarray(-(g @ h) - g @ adjP @ h - 0.5 * (detP + 1 + np.trace(P)) * e2Q)
    out["b1"] = np.asarray(-2 * g @ adjH @ h + (np.trace(H) + np.trace(H @ adjP)) * e2Q)
    out["b2"] = np.asarray(4 * detH * e2Q)
    out["alpha0"] = -_adj(np.outer(g, g)) @ h + 0.5 * (I2 + adjP) @ g * e2Q
    out["alpha1"] = -2 * adjH @ g * e2Q
    # corrected
    out["b0_ok"] = out["b0"]
    out["b1_ok"] = np.asarray(-2 * g @ adjH @ h - (np.trace(H) + np.trace(H @ adjP)) * e2Q)
    out["b2_ok"] = np.asarray(-2 * detH * e2Q)
    out["alpha0_ok"] = out["alpha0"]
    out["alpha1_ok"] = adjH @ g * e2Q
    k0 = detP + np.trace(P) + 1
    k1 = 2 * np.trace(H) + 2 * np.trace(H @ adjP)
    k2 = 4 * detH
    beta0 = h + adjP @ h
    beta1 = 2 * adjH @ h
    s2 = float(pb.s) ** 2
    out["quartic"] = np.array(
        [
            -s2 * k2**2,
            -2 * s2 * k1 * k2,
            beta1 @ H @ beta1 - s2 * (k1**2 + 2 * k0 * k2),
            2 * beta0 @ H @ beta1 - 2 * s2 * k0 * k1,
            beta0 @ H @ beta0 - s2 * k0**2,
        ]
    )
    a0, a1 = out["alpha0_ok"], out["alpha1_ok"]
    lc, cc = float(out["l"]), float(out["c"])
    out["lambda_quadratic"] = np.array(
        [a1 @ H @ a1 - s2 * lc**2, 2 * a1 @ H @ a0 - 2 * s2 * lc * cc, a0 @ H @ a0 - s2 * cc**2]
    )
    return out


# ------------------------------------------------------- reference solutions
@dataclass(frozen=True)
class ReferenceSolution:
    """Numerical reference solutions of problem (11) (for verification).

    Attributes
    ----------
    w : ndarray (K, 2)
        Best feasible point found (NaN if none).
    objective : ndarray (K,)
        Objective (11a) at ``w`` (NaN if none).
    feasible : ndarray (K,) of bool
        Whether a point with constraint violation below ``feas_tol`` was found.
    violation : ndarray (K,)
        Smallest constraint violation over all starts.
    """

    w: FloatArray
    objective: FloatArray
    feasible: NDArray[np.bool_]
    violation: FloatArray


_NLP_CACHE: dict[str, Any] = {}


def _nlp_solver() -> Any:
    if "ipopt" not in _NLP_CACHE:
        import casadi as ca

        w = ca.SX.sym("w", 2)
        p = ca.SX.sym("p", 14)  # P(4) h(2) H(4) g(2) c s2
        P = ca.reshape(p[0:4], 2, 2)
        h = p[4:6]
        H = ca.reshape(p[6:10], 2, 2)
        g = p[10:12]
        c, s2 = p[12], p[13]
        f = 0.5 * ca.dot(w, ca.mtimes(P, w)) + 0.5 * ca.dot(w, w) - ca.dot(h, w)
        gc = ca.vertcat(ca.dot(g, w) + c, ca.dot(w, ca.mtimes(H, w)) - s2)
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-13,
            "ipopt.constr_viol_tol": 1e-13,
            "ipopt.max_iter": 100,
            "print_time": False,
        }
        _NLP_CACHE["ipopt"] = ca.nlpsol("field11", "ipopt", {"x": w, "p": p, "f": f, "g": gc}, opts)
    return _NLP_CACHE["ipopt"]


def reference_solution(pb: FieldProblem, *, starts: int = 8, feas_tol: float = 1e-9) -> ReferenceSolution:
    """Solve (11) with IPOPT (CasADi) from ``starts`` points on the ellipse ``w^T H w = s^2``.

    An independent check of :func:`solve_field_problem`: a general NLP solver,
    no use of the closed form. The objective includes the constant
    ``1/2 ||m||_{Q_f}^2`` so it is comparable with :attr:`FieldResult.objective`.
    ``feas_tol`` is relative (to ``s^2`` for (11c) and ``|g||w| + c`` for (11b)).
    """
    solver = _nlp_solver()
    fp = pb.flat()
    P, H, g, h, c = fp.P, fp.H, fp.g, fp.h, fp.c
    s2 = fp.s**2
    K = c.size
    const = 0.5 * h[:, 0]  # h_1 = ||m||_{Q_f}^2
    w_best = np.full((K, 2), np.nan)
    J_best = np.full(K, np.nan)
    viol_best = np.full(K, np.inf)
    ang = 2 * np.pi * (np.arange(starts) + 0.5) / starts
    for k in range(K):
        lam_H, U = np.linalg.eigh(H[k])
        lam_H = np.maximum(lam_H, 1e-8 * max(float(lam_H[-1]), 1e-300))
        p = np.concatenate([P[k].T.reshape(-1), h[k], H[k].T.reshape(-1), g[k], [c[k], s2[k]]])
        for a in ang:
            w0 = U @ (math.sqrt(s2[k]) * np.array([math.cos(a), math.sin(a)]) / np.sqrt(lam_H))
            sol = solver(x0=w0, p=p, lbg=[-np.inf, 0.0], ubg=[0.0, 0.0])
            w = np.asarray(sol["x"], dtype=float).reshape(-1)
            if not np.all(np.isfinite(w)):
                continue
            eq = abs(w @ H[k] @ w - s2[k]) / max(s2[k], 1e-300)
            ineq = max(float(g[k] @ w + c[k]), 0.0) / (np.linalg.norm(g[k]) * np.linalg.norm(w) + c[k] + 1e-300)
            viol = max(eq, ineq)
            J = 0.5 * w @ P[k] @ w + 0.5 * w @ w - h[k] @ w + const[k]
            better = bool(np.isnan(J_best[k]) or J_best[k] > J)
            if viol <= feas_tol and better:
                J_best[k], w_best[k] = J, w
            viol_best[k] = min(viol_best[k], viol)
    feasible = np.isfinite(J_best)
    return ReferenceSolution(w=w_best, objective=J_best, feasible=feasible, violation=viol_best)


def ellipse_scan(pb: FieldProblem, *, samples: int = 20000) -> FloatArray:
    """Smallest objective of (11) over ``samples`` feasible points of the ellipse (brute force).

    ``w(t) = s U diag(eta)^{-1/2} (cos t, sin t)`` covers ``w^T H w = s^2`` when
    ``H`` is regular; points violating (11b) are dropped. An upper bound of the
    true minimum (``inf`` if no sample is feasible, NaN where ``H`` is singular).
    """
    fp = pb.flat()
    P, H, g, h, c = fp.P, fp.H, fp.g, fp.h, fp.c
    s = np.abs(fp.s)
    eta, U = np.linalg.eigh(H)
    regular = eta[:, 0] > 1e-10 * np.maximum(eta[:, 1], 1e-300)
    t = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    circ = np.stack([np.cos(t), np.sin(t)], axis=0)  # (2, T)
    out = np.full(c.size, np.nan)
    for k in np.nonzero(regular)[0]:
        W = s[k] * (U[k] @ (circ / np.sqrt(eta[k])[:, None]))  # (2, T)
        J = 0.5 * np.sum(W * ((P[k] + np.eye(2)) @ W), axis=0) - h[k] @ W + 0.5 * h[k, 0]
        ok = g[k] @ W + c[k] <= 0
        out[k] = float(np.min(J[ok])) if np.any(ok) else np.inf
    return out
