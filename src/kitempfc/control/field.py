r"""The convergence vector field of problem (11) (paper §4.2, Proposition 8).

At a point ``(q, tau)`` of the augmented state space the paper looks for a
velocity ``v = F w`` of the kite, ``F = (m  e)``, that decreases the terminal
cost ``V_T = 1/2 ||e||_{Q_f}^2`` at least at the rate ``1/2 ||e||_Q^2`` and has
the magnitude the model allows:

.. math::

   \min_{w\in\mathbb R^2}\ \tfrac12\|Fw-m\|_{Q_f}^2+\tfrac12\|w\|^2
   \quad\text{s.t.}\quad g^Tw\le-\tfrac12\|e\|_Q^2\ \ (11b),\qquad
   w^THw=s^2\ \ (11c),

with ``g = F^T Q_f e``, ``H = F^T S F`` and, for this project's model
(``phi_dot = s sin(gamma)/cos(theta)``), the metric
``S(theta) = diag(1, cos^2 theta, 0)`` so that ``||q_dot||_S = s``.

:func:`convergence_field` solves (11) in closed form (see ``docs/field.md``):

* ``lambda = 0`` -- the stationary points of the objective on the ellipse
  ``w^T H w = s^2`` are the real roots of a *quartic* in the multiplier ``mu``
  (the printed Proposition 8 has a quadratic, which is wrong); each root is
  polished by Newton's method on the secular equation;
* ``lambda > 0`` -- (11b) active: the feasible points are the (at most two)
  intersections of the line ``g^T w = -1/2 ||e||_Q^2`` with the ellipse; the
  multipliers follow from the stationarity condition;
* ``e = 0`` -- on the path, ``w* = (s/||m||_S, 0)`` and ``v = s m/||m||_S``.

The global minimiser is the candidate with the smallest objective. The field
exists (the feasible set of (11) is non-empty) if and only if the kite is fast
enough, ``s >= s_req = 1/2 ||e||_Q^2 / ||g||_{H^{-1}}`` (``H`` regular).

All functions are vectorised over leading array dimensions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as val
from ..errors import ConfigurationError, StateError
from ..system.model import KiteParameters, speed
from ..system.paths import Path, path_error

__all__ = [
    "CASES",
    "FieldProblem",
    "FieldResult",
    "ReferenceSolution",
    "convergence_field",
    "ellipse_scan",
    "field_heading",
    "field_problem",
    "metric",
    "printed_proposition8",
    "reference_solution",
    "solve_field_problem",
]

#: Labels of the active case of a solution ("none" where no solution exists).
CASES = ("lambda=0", "lambda>0", "on-path", "none")

_ON_PATH_TOL = 1e-12  # ||e|| below this counts as e = 0 [rad]
_NEWTON_STEPS = 12

FloatArray = NDArray[np.float64]


# ----------------------------------------------------------------- data types
@dataclass(frozen=True)
class FieldProblem:
    """Data of problem (11) at one or many points (leading shape ``K``).

    Attributes
    ----------
    F : ndarray (..., 3, 2)
        ``(m  e)``.
    e : ndarray (..., 3)
        Path error (heading wrapped) [rad].
    m : ndarray (..., 3)
        Path tangent ``d q_ref / d tau`` [rad].
    S : ndarray (..., 3, 3)
        Metric ``diag(1, cos^2 theta, 0)``.
    g : ndarray (..., 2)
        ``F^T Q_f e``.
    P : ndarray (..., 2, 2)
        ``F^T Q_f F``.
    H : ndarray (..., 2, 2)
        ``F^T S F``.
    h : ndarray (..., 2)
        ``F^T Q_f m = (||m||_{Q_f}^2, e^T Q_f m)``.
    c : ndarray (...)
        ``1/2 ||e||_Q^2``: right-hand side of (11b) is ``-c``.
    s : ndarray (...)
        Model speed [rad/s].
    """

    F: FloatArray
    e: FloatArray
    m: FloatArray
    S: FloatArray
    g: FloatArray
    P: FloatArray
    H: FloatArray
    h: FloatArray
    c: FloatArray
    s: FloatArray

    def flat(self) -> FieldProblem:
        """The same data with the leading dimensions flattened into one of length ``K``."""
        return FieldProblem(
            F=self.F.reshape(-1, 3, 2),
            e=self.e.reshape(-1, 3),
            m=self.m.reshape(-1, 3),
            S=self.S.reshape(-1, 3, 3),
            g=self.g.reshape(-1, 2),
            P=self.P.reshape(-1, 2, 2),
            H=self.H.reshape(-1, 2, 2),
            h=self.h.reshape(-1, 2),
            c=self.c.reshape(-1),
            s=self.s.reshape(-1),
        )


@dataclass(frozen=True)
class FieldResult:
    """Solution of problem (11) at one point or an array of points.

    For a single point (``q`` of shape ``(3,)``) the arrays are 0-d/1-d and
    ``case`` is a ``str``; otherwise all attributes carry the leading shape.

    Attributes
    ----------
    v : ndarray (..., 3)
        Field ``v = F w*`` = desired ``(theta_dot, phi_dot, gamma_dot)``
        [rad/s]; NaN where the field does not exist.
    w : ndarray (..., 2)
        Optimal ``w*`` (NaN where it does not exist).
    case : str or ndarray of str
        ``"lambda=0"``, ``"lambda>0"``, ``"on-path"`` or ``"none"``.
    exists : bool or ndarray of bool
        Whether (11) has a solution (Proposition 8's existence condition;
        here: ``s >= required_speed``).
    mu : ndarray
        Multiplier of (11c).
    lam : ndarray
        Multiplier of (11b) (``>= 0``; 0 on the path and when inactive).
    objective : ndarray
        Value of (11a) at ``w*``.
    speed : ndarray
        Model speed ``s(q)`` [rad/s].
    required_speed : ndarray
        Smallest speed for which (11) is feasible at this ``(q, tau)`` [rad/s].
    heading : ndarray
        Heading ``gamma`` [rad] that makes the model velocity point along ``v``:
        ``atan2(cos(theta) v_phi, v_theta)`` (``+ pi`` if ``s < 0``). NaN where
        the field does not exist.
    kkt_residual : ndarray
        Max-norm of the KKT conditions of (11) at the returned point
        (stationarity, both constraints, complementarity, ``lam >= 0``).
    error : ndarray (..., 3)
        Path error ``e`` used [rad].
    tangent : ndarray (..., 3)
        Path tangent ``m`` used.
    """

    v: FloatArray
    w: FloatArray
    case: Any
    exists: Any
    mu: FloatArray
    lam: FloatArray
    objective: FloatArray
    speed: FloatArray
    required_speed: FloatArray
    heading: FloatArray
    kkt_residual: FloatArray
    error: FloatArray
    tangent: FloatArray


# ---------------------------------------------------------------- assembling
def metric(theta: ArrayLike) -> FloatArray:
    """Metric ``S(theta) = diag(1, cos^2 theta, 0)`` with ``||q_dot||_S = s``, shape ``(..., 3, 3)``.

    For the model ``theta_dot = s cos(gamma)``, ``phi_dot = s sin(gamma)/cos(theta)``
    one has ``theta_dot^2 + cos^2(theta) phi_dot^2 = s^2``. The paper's
    ``S = diag(1, 1, 0)`` is the special case ``theta = 0`` (or the model
    without ``1/cos theta``).
    """
    th = np.asarray(theta, dtype=float)
    S = np.zeros((*th.shape, 3, 3))
    S[..., 0, 0] = 1.0
    S[..., 1, 1] = np.cos(th) ** 2
    return S


def field_problem(
    e: ArrayLike, m: ArrayLike, theta: ArrayLike, s: ArrayLike, Q: ArrayLike, Q_f: ArrayLike
) -> FieldProblem:
    """Assemble the data of problem (11) from error, tangent, elevation and speed.

    Parameters
    ----------
    e, m : array_like (..., 3)
        Path error (heading already wrapped) and path tangent.
    theta : array_like (...)
        Kite elevation [rad] (enters the metric ``S``).
    s : array_like (...)
        Model speed [rad/s].
    Q, Q_f : array_like (3,)
        Diagonals of the stage and terminal weights.
    """
    ea = np.asarray(e, dtype=float)
    ma = np.asarray(m, dtype=float)
    Qd = np.asarray(Q, dtype=float).reshape(3)
    Qf = np.asarray(Q_f, dtype=float).reshape(3)
    th = np.asarray(theta, dtype=float)
    sa = np.asarray(s, dtype=float)
    ea, ma = np.broadcast_arrays(ea, ma)
    shape = ea.shape[:-1]
    th = np.broadcast_to(th, shape)
    sa = np.broadcast_to(sa, shape)
    F = np.stack([ma, ea], axis=-1)
    S = metric(th)
    FtQf = np.swapaxes(F, -1, -2) * Qf
    g = np.einsum("...ij,...j->...i", FtQf, ea)
    P = FtQf @ F
    H = np.swapaxes(F, -1, -2) @ S @ F
    h = np.einsum("...ij,...j->...i", FtQf, ma)
    c = 0.5 * np.sum(Qd * ea**2, axis=-1)
    return FieldProblem(F=F, e=ea.copy(), m=ma.copy(), S=S, g=g, P=P, H=H, h=h, c=np.asarray(c), s=sa.copy())


# ------------------------------------------------------------------- solving
def _adj(A: FloatArray) -> FloatArray:
    out = np.empty_like(A)
    out[..., 0, 0] = A[..., 1, 1]
    out[..., 1, 1] = A[..., 0, 0]
    out[..., 0, 1] = -A[..., 0, 1]
    out[..., 1, 0] = -A[..., 1, 0]
    return out


def _det(A: FloatArray) -> FloatArray:
    return np.asarray(A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0])


def _quad(x: FloatArray, M: FloatArray, y: FloatArray) -> FloatArray:
    return np.asarray(np.einsum("...i,...ij,...j->...", x, M, y))


def _mv(M: FloatArray, x: FloatArray) -> FloatArray:
    return np.asarray(np.einsum("...ij,...j->...i", M, x))


def _solve2(A: FloatArray, b: FloatArray) -> FloatArray:
    """Solve 2x2 systems by Cramer's rule (NaN where singular)."""
    d = _det(A)
    with np.errstate(divide="ignore", invalid="ignore"):
        return _mv(_adj(A), b) / d[..., None]


def _real_roots(coef: FloatArray, tol: float = 1e-3) -> FloatArray:
    """Approximately real roots of polynomials (rows of ``coef``, highest power first).

    Returns ``(K, deg)`` with NaN for missing / complex roots. Leading
    coefficients that are negligible (relative ``1e-13``) are deflated.
    """
    K, n1 = coef.shape
    deg = n1 - 1
    out = np.full((K, deg), np.nan)
    scale = np.max(np.abs(coef), axis=1)
    ok = scale > 0
    cn = np.zeros_like(coef)
    cn[ok] = coef[ok] / scale[ok, None]
    small = np.abs(cn) <= 1e-13
    lead = np.argmax(~small, axis=1)  # index of the first non-negligible coefficient
    for first in range(deg):  # effective degree deg - first
        idx = np.nonzero(ok & (lead == first))[0]
        d = deg - first
        if idx.size == 0 or d < 1:
            continue
        c = cn[idx, first:]
        comp = np.zeros((idx.size, d, d))
        comp[:, 0, :] = -c[:, 1:] / c[:, :1]
        if d > 1:
            comp[:, np.arange(1, d), np.arange(d - 1)] = 1.0
        r = np.linalg.eigvals(comp)
        real = np.abs(r.imag) <= tol * np.maximum(1.0, np.abs(r.real))
        vals = np.where(real, r.real, np.nan)
        out[idx, :d] = vals
    return out


@dataclass(frozen=True)
class _Scaled:
    """Problem (11) in the scaled variable ``wt = (w1, ||e|| w2)``."""

    B: FloatArray  # (K,2,2) objective Hessian
    h: FloatArray  # (K,2)
    H: FloatArray  # (K,2,2)
    g: FloatArray  # (K,2)
    c: FloatArray  # (K,)
    s2: FloatArray  # (K,)
    eps: FloatArray  # (K,) ||e||, 1 where on the path


def _scale(pb: FieldProblem, Qf: FloatArray) -> tuple[_Scaled, NDArray[np.bool_]]:
    e = pb.e.reshape(-1, 3)
    m = pb.m.reshape(-1, 3)
    S = pb.S.reshape(-1, 3, 3)
    eps = np.linalg.norm(e, axis=1)
    on_path = eps <= _ON_PATH_TOL
    eps_safe = np.where(on_path, 1.0, eps)
    e_hat = np.where(on_path[:, None], 0.0, e / eps_safe[:, None])
    Ft = np.stack([m, e_hat], axis=-1)
    FtQf = np.swapaxes(Ft, -1, -2) * Qf
    B = FtQf @ Ft
    B[:, 1, 1] += np.where(on_path, 1.0, 1.0 / eps_safe**2)
    B[:, 0, 0] += 1.0
    h = np.einsum("kij,kj->ki", FtQf, m)
    H = np.swapaxes(Ft, -1, -2) @ S @ Ft
    g = np.einsum("kij,kj->ki", FtQf, e)
    sc = _Scaled(B=B, h=h, H=H, g=g, c=pb.c.reshape(-1), s2=pb.s.reshape(-1) ** 2, eps=eps_safe)
    return sc, on_path


def _objective_scaled(sc: _Scaled, w: FloatArray) -> FloatArray:
    """Objective of (11) up to the constant ``1/2 ||m||_{Q_f}^2`` (added later)."""
    return 0.5 * _quad(w, sc.B, w) - np.sum(sc.h * w, axis=-1)


def _lambda0_candidates(sc: _Scaled) -> tuple[FloatArray, FloatArray]:
    """Stationary points of the objective on ``w^T H w = s^2`` (lambda = 0).

    Returns ``w`` (K, 4, 2) and the multipliers ``mu`` (K, 4); NaN where missing.
    """
    K = sc.B.shape[0]
    trH = sc.H[:, 0, 0] + sc.H[:, 1, 1]
    trB = sc.B[:, 0, 0] + sc.B[:, 1, 1]
    good = trH > 0
    kappa = np.where(good, trB / np.where(good, trH, 1.0), 0.0)  # A(x) = B + x * kappa * H, x = 2 mu / kappa
    Kmat = kappa[:, None, None] * sc.H
    adjB, adjK = _adj(sc.B), _adj(Kmat)
    k0 = _det(sc.B)
    k1 = np.einsum("kij,kji->k", adjB, Kmat)
    k2 = _det(Kmat)
    b0 = _mv(adjB, sc.h)
    b1 = _mv(adjK, sc.h)
    Hn = sc.H / np.where(good, trH, 1.0)[:, None, None]
    s2n = sc.s2 / np.where(good, trH, 1.0)
    # (b0 + x b1)^T Hn (b0 + x b1) - s2n (k0 + k1 x + k2 x^2)^2 = 0
    coef = np.stack(
        [
            -s2n * k2**2,
            -2 * s2n * k1 * k2,
            _quad(b1, Hn, b1) - s2n * (k1**2 + 2 * k0 * k2),
            2 * _quad(b0, Hn, b1) - 2 * s2n * k0 * k1,
            _quad(b0, Hn, b0) - s2n * k0**2,
        ],
        axis=1,
    )
    coef[~good] = 0.0
    x = _real_roots(coef)  # (K, 4)
    # Newton on phi(x) = w(x)^T H w(x) - s^2, w(x) = A(x)^{-1} h
    B4 = np.broadcast_to(sc.B[:, None], (K, 4, 2, 2))
    K4 = np.broadcast_to(Kmat[:, None], (K, 4, 2, 2))
    H4 = np.broadcast_to(sc.H[:, None], (K, 4, 2, 2))
    h4 = np.broadcast_to(sc.h[:, None], (K, 4, 2))
    s24 = sc.s2[:, None]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(_NEWTON_STEPS):
            A = B4 + x[..., None, None] * K4
            w = _solve2(A, h4)
            phi = _quad(w, H4, w) - s24
            dw = -_solve2(A, _mv(K4, w))
            dphi = 2 * _quad(w, H4, dw)
            step = np.where(np.abs(dphi) > 0, phi / dphi, 0.0)
            x = x - step
            if not np.any(np.abs(step) > 1e-15 * np.maximum(np.abs(x), 1.0)):
                break
        A = B4 + x[..., None, None] * K4
        w = _solve2(A, h4)
        phi = _quad(w, H4, w) - s24
        ok = np.isfinite(w).all(axis=-1) & (np.abs(phi) <= 1e-9 * np.maximum(s24, 1e-300))
    w = np.where(ok[..., None], w, np.nan)
    with np.errstate(over="ignore", invalid="ignore"):
        mu = np.where(ok, 0.5 * kappa[:, None] * x, np.nan)
    return w, mu


def _boundary_candidates(sc: _Scaled) -> tuple[FloatArray, NDArray[np.bool_], FloatArray]:
    """Intersections of the line ``g^T w = -c`` with ``w^T H w = s^2``: (K, 2, 2).

    Also returns the existence flag and the required speed.
    """
    gn2 = np.sum(sc.g**2, axis=1)
    gpos = gn2 > 0
    gns = np.where(gpos, np.sqrt(gn2), 1.0)
    w0 = -(sc.c / np.where(gpos, gn2, 1.0))[:, None] * sc.g
    n = np.stack([-sc.g[:, 1], sc.g[:, 0]], axis=1) / gns[:, None]
    a = _quad(n, sc.H, n)
    b = _quad(w0, sc.H, n)
    c0 = _quad(w0, sc.H, w0) - sc.s2
    disc = b**2 - a * c0
    scale_a = sc.H[:, 0, 0] + sc.H[:, 1, 1]
    a_ok = a > 1e-14 * np.maximum(scale_a, 1e-300)
    with np.errstate(invalid="ignore", divide="ignore"):
        # required speed: min over the line of w^T H w
        s_req2 = np.where(a_ok, _quad(w0, sc.H, w0) - b**2 / np.where(a_ok, a, 1.0), np.nan)
        exists = gpos & a_ok & (disc >= 0)
        root = np.sqrt(np.maximum(disc, 0.0))
        qq = -(b + np.where(b >= 0, 1.0, -1.0) * root)
        t1 = qq / a
        t2 = np.where(qq != 0, c0 / qq, -b / a)
        # polish t by one Newton step on the quadratic
        t = np.stack([t1, t2], axis=1)
        fq = a[:, None] * t**2 + 2 * b[:, None] * t + c0[:, None]
        dq = 2 * a[:, None] * t + 2 * b[:, None]
        t = t - np.where(dq != 0, fq / dq, 0.0)
    w = w0[:, None, :] + t[..., None] * n[:, None, :]
    w = np.where(exists[:, None, None], w, np.nan)
    s_req = np.sqrt(np.maximum(np.nan_to_num(s_req2, nan=0.0), 0.0))
    s_req = np.where(gpos, s_req, 0.0)
    return w, exists, s_req


def _multipliers(sc: _Scaled, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(lam, mu)`` from stationarity ``B w - h + lam g + 2 mu H w = 0`` (least squares)."""
    r = sc.h - _mv(sc.B, w)
    Hw2 = 2 * _mv(sc.H, w)
    M = np.stack([sc.g, Hw2], axis=-1)  # (K, 2, 2)
    sol = _solve2(M, r)
    return sol[:, 0], sol[:, 1]


def solve_field_problem(pb: FieldProblem, Q_f: ArrayLike) -> FieldResult:
    """Solve problem (11) for assembled data (see :func:`field_problem`).

    Returns a :class:`FieldResult` with leading shape ``pb.c.shape``.
    ``heading`` is computed with the elevation recovered from ``pb.S``.
    """
    Qf = np.asarray(Q_f, dtype=float).reshape(3)
    shape = pb.c.shape
    sc, on_path = _scale(pb, Qf)
    K = sc.B.shape[0]
    m = pb.m.reshape(-1, 3)

    cand_w = []
    cand_case = []
    cand_mu = []
    w_l0, mu_l0 = _lambda0_candidates(sc)  # (K, 4, 2), (K, 4)
    feas = np.sum(sc.g[:, None, :] * w_l0, axis=-1) + sc.c[:, None] <= 1e-10 * np.maximum(sc.c, 1e-300)[:, None]
    w_l0 = np.where(feas[..., None], w_l0, np.nan)
    for j in range(w_l0.shape[1]):
        cand_w.append(w_l0[:, j])
        cand_mu.append(mu_l0[:, j])
        cand_case.append(0)
    w_bd, _, s_req = _boundary_candidates(sc)
    for j in range(2):
        cand_w.append(w_bd[:, j])
        cand_mu.append(np.full(K, np.nan))
        cand_case.append(1)
    W = np.stack(cand_w, axis=1)  # (K, C, 2)
    with np.errstate(invalid="ignore"):
        J = 0.5 * np.einsum("kci,kij,kcj->kc", W, sc.B, W) - np.einsum("ki,kci->kc", sc.h, W)
    J = np.where(np.isfinite(J), J, np.inf)
    best = np.argmin(J, axis=1)
    wt = W[np.arange(K), best]
    case_idx = np.asarray(cand_case)[best]
    found = np.isfinite(J[np.arange(K), best])

    # on the path: w = (s/||m||_S, 0)
    ms = np.sqrt(np.einsum("ki,kij,kj->k", m, pb.S.reshape(-1, 3, 3), m))
    s_abs = np.sqrt(sc.s2)
    w_on = np.stack([s_abs / np.maximum(ms, 1e-300), np.zeros(K)], axis=1)
    wt = np.where(on_path[:, None], w_on, wt)
    found = found | on_path
    s_req = np.where(on_path, 0.0, s_req)

    lam, mu = _multipliers(sc, np.nan_to_num(wt))
    mu = np.where(case_idx == 0, np.stack(cand_mu, axis=1)[np.arange(K), best], mu)
    # on-path: g = 0, so lam is undetermined; report 0 and mu from the first row
    mu_on = (sc.h[:, 0] - sc.B[:, 0, 0] * w_on[:, 0]) / (
        2 * np.maximum(sc.H[:, 0, 0], 1e-300) * np.maximum(w_on[:, 0], 1e-300)
    )
    mu = np.where(on_path, mu_on, mu)
    lam = np.where(on_path | (case_idx == 0), 0.0, lam)
    # an active (11b) whose multiplier vanishes within round-off is the lambda = 0 case
    tiny = 1e-10 * np.maximum(1.0, np.abs(sc.h).max(axis=1)) / np.maximum(np.linalg.norm(sc.g, axis=1), 1e-300)
    zero = (case_idx == 1) & (np.abs(lam) <= tiny)
    case_idx = np.where(zero, 0, case_idx)
    lam = np.where(zero, 0.0, lam)

    cases = np.where(on_path, 2, np.where(found, case_idx, 3))
    # back to original coordinates w = (w1, wt2 / ||e||)
    w = np.stack([wt[:, 0], np.where(on_path, 0.0, wt[:, 1] / sc.eps)], axis=1)
    w = np.where(found[:, None], w, np.nan)
    mu = np.where(found, mu, np.nan)
    lam = np.where(found, lam, np.nan)
    F = pb.F.reshape(-1, 3, 2)
    v = _mv(F, np.nan_to_num(w))
    v = np.where(found[:, None], v, np.nan)
    obj = 0.5 * np.sum(Qf * (v - m) ** 2, axis=1) + 0.5 * np.sum(np.nan_to_num(w) ** 2, axis=1)
    obj = np.where(found, obj, np.nan)
    kkt = _kkt_residual(pb, w, lam, mu, Qf)
    cos_th = np.sqrt(np.maximum(pb.S.reshape(-1, 3, 3)[:, 1, 1], 0.0))
    s_raw = pb.s.reshape(-1)
    heading = _heading(v, cos_th, s_raw)
    labels = np.asarray(CASES)[cases]
    single = shape == ()
    return FieldResult(
        v=v.reshape(*shape, 3),
        w=w.reshape(*shape, 2),
        case=str(labels[0]) if single else labels.reshape(shape),
        exists=bool(found[0]) if single else found.reshape(shape),
        mu=mu.reshape(shape),
        lam=lam.reshape(shape),
        objective=obj.reshape(shape),
        speed=s_raw.reshape(shape),
        required_speed=s_req.reshape(shape),
        heading=heading.reshape(shape),
        kkt_residual=kkt.reshape(shape),
        error=pb.e.copy(),
        tangent=pb.m.copy(),
    )


def _heading(v: FloatArray, cos_th: FloatArray, s: FloatArray) -> FloatArray:
    with np.errstate(invalid="ignore"):
        gam = np.arctan2(cos_th * v[:, 1], v[:, 0])
        gam = np.where(s < 0, gam + np.pi, gam)
        return np.asarray(np.mod(gam + np.pi, 2 * np.pi) - np.pi)


def _kkt_residual(pb: FieldProblem, w: FloatArray, lam: FloatArray, mu: FloatArray, Qf: FloatArray) -> FloatArray:
    """Scaled max-norm KKT residual of (11) in the original variables.

    Each condition is divided by the magnitude of the terms it balances, so the
    residual is invariant to the scaling of the data: stationarity
    ``(P + I) w - h + lam g + 2 mu H w`` by ``1 + |(P+I)w| + |h| + |lam g| + |2 mu H w|``,
    (11c) by ``s^2``, (11b) and complementarity by ``|g||w| + c``, and ``lam >= 0``.
    """
    fp = pb.flat()
    P, H, g, h, c = fp.P, fp.H, fp.g, fp.h, fp.c
    s2 = fp.s**2
    with np.errstate(invalid="ignore", divide="ignore"):
        Bw = _mv(P, w) + w
        Hw = _mv(H, w)
        stat = Bw - h + lam[:, None] * g + 2 * mu[:, None] * Hw
        mag = (
            1.0
            + np.max(np.abs(Bw), axis=1)
            + np.max(np.abs(h), axis=1)
            + np.abs(lam) * np.max(np.abs(g), axis=1)
            + 2 * np.abs(mu) * np.max(np.abs(Hw), axis=1)
        )
        eq = (_quad(w, H, w) - s2) / np.maximum(s2, 1e-300)
        ineq = np.sum(g * w, axis=1) + c
        imag = np.linalg.norm(g, axis=1) * np.linalg.norm(w, axis=1) + c + 1e-300
        res = np.max(
            np.stack(
                [
                    np.max(np.abs(stat), axis=1) / mag,
                    np.abs(eq),
                    np.maximum(ineq, 0.0) / imag,
                    np.abs(lam * ineq) / (imag * (1.0 + np.abs(lam))),
                    np.maximum(-lam, 0.0) / (1.0 + np.abs(lam)),
                ],
                axis=1,
            ),
            axis=1,
        )
    return np.asarray(res)


# ---------------------------------------------------------------- public API
def field_heading(v: ArrayLike, theta: ArrayLike, s: ArrayLike = 1.0) -> FloatArray:
    """Heading ``gamma`` [rad] whose model velocity points along ``v``.

    ``atan2(cos(theta) v_phi, v_theta)`` (the paper's ``atan2(v_phi, v_theta)``
    ignores the ``cos theta`` of eq. (1)); ``+ pi`` where ``s < 0``.
    """
    va = np.asarray(v, dtype=float)
    th = np.asarray(theta, dtype=float)
    sa = np.broadcast_to(np.asarray(s, dtype=float), th.shape)
    out = _heading(va.reshape(-1, 3), np.cos(th).reshape(-1), sa.reshape(-1))
    return out.reshape(th.shape)


def convergence_field(
    q: ArrayLike,
    tau: ArrayLike,
    path: Path,
    *,
    kite: KiteParameters | None = None,
    wind: ArrayLike = (10.0, 0.0),
    tether_length: float | None = None,
    reel_rate: float = 0.0,
    Q: Sequence[float] = (1000.0, 1000.0, 3.0),
    Q_f: Sequence[float] = (500.0, 500.0, 150.0),
) -> FieldResult:
    r"""The convergence vector field ``v(q, tau) = F w*`` of problem (11).

    Parameters
    ----------
    q : array_like (3,) or (..., 3)
        Kite state(s) ``(theta, phi, gamma)`` [rad]; ``0 <= theta < pi/2``,
        ``|phi| < pi/2``, heading any finite angle.
    tau : float or array_like (...)
        Path parameter(s), broadcast against ``q[..., 0]``.
    path : Path
        Reference path (its sample gives ``q_ref`` and ``m``).
    kite : KiteParameters, optional
        Glide ratio and default tether length (default :class:`KiteParameters`).
    wind : array_like (2,)
        Horizontal wind [m/s].
    tether_length : float, optional
        ``L`` [m]; default ``kite.tether_length``.
    reel_rate : float
        ``z`` [m/s].
    Q, Q_f : sequence of 3 floats
        Diagonals of the stage and terminal weights (defaults: eq. 12).

    Returns
    -------
    FieldResult

    Raises
    ------
    StateError
        If a state is not finite or outside Q.
    ConfigurationError
        For invalid weights, wind, tether length or a non-finite ``tau``.

    Examples
    --------
    >>> import kitempfc as k
    >>> from kitempfc.control.field import convergence_field
    >>> r = convergence_field([0.55, 0.7, 1.5], 0.3, k.lemniscate())
    >>> r.exists, r.case
    (True, 'lambda=0')
    """
    if not isinstance(path, Path):
        raise ConfigurationError(f"path must be a kitempfc.Path, got {type(path).__name__}")
    kp = kite if kite is not None else KiteParameters()
    Qd = val.vector("Q", Q, 3)
    Qf = val.vector("Q_f", Q_f, 3)
    if np.any(Qd <= 0) or np.any(Qf <= 0):
        raise ConfigurationError(f"Q and Q_f must be positive definite (positive diagonals), got {Qd}, {Qf}")
    wv = val.vector("wind", wind, 2)
    L = val.positive("tether_length", kp.tether_length if tether_length is None else tether_length, unit="m")
    z = val.finite("reel_rate", reel_rate, unit="m/s")
    try:
        qa = np.asarray(q, dtype=float)
        ta = np.asarray(tau, dtype=float)
    except (TypeError, ValueError) as exc:
        raise StateError(f"q and tau must be real arrays: {exc}") from exc
    if qa.ndim < 1 or qa.shape[-1] != 3:
        raise StateError(f"q must have shape (3,) or (..., 3), got {qa.shape}")
    if not np.all(np.isfinite(qa)):
        raise StateError("q contains non-finite values; finite (theta, phi, gamma) are required")
    if not np.all(np.isfinite(ta)):
        raise ConfigurationError("tau contains non-finite values")
    th, ph = qa[..., 0], qa[..., 1]
    if np.any((th < 0) | (th >= math.pi / 2)) or np.any(np.abs(ph) >= math.pi / 2):
        raise StateError("q lies outside Q: 0 <= theta < pi/2 and |phi| < pi/2 are required")
    try:
        shape = np.broadcast_shapes(qa.shape[:-1], ta.shape)
    except ValueError as exc:
        raise ConfigurationError(f"tau of shape {ta.shape} does not broadcast with q of shape {qa.shape}") from exc
    qb = np.broadcast_to(qa, (*shape, 3)).reshape(-1, 3)
    tb = np.broadcast_to(ta, shape).reshape(-1)
    smp = path.sample(tb)
    e = path_error(qb, smp.q)
    s = speed(qb.T, wv, kp.glide_ratio, L, z)
    pb = field_problem(e, smp.m, qb[:, 0], s, Qd, Qf)
    res = solve_field_problem(pb, Qf)
    if shape == ():
        return _squeeze(res)
    return _reshape(res, shape)


def _reshape(r: FieldResult, shape: tuple[int, ...]) -> FieldResult:
    return FieldResult(
        v=r.v.reshape(*shape, 3),
        w=r.w.reshape(*shape, 2),
        case=np.asarray(r.case).reshape(shape),
        exists=np.asarray(r.exists).reshape(shape),
        mu=r.mu.reshape(shape),
        lam=r.lam.reshape(shape),
        objective=r.objective.reshape(shape),
        speed=r.speed.reshape(shape),
        required_speed=r.required_speed.reshape(shape),
        heading=r.heading.reshape(shape),
        kkt_residual=r.kkt_residual.reshape(shape),
        error=r.error.reshape(*shape, 3),
        tangent=r.tangent.reshape(*shape, 3),
    )


def _squeeze(r: FieldResult) -> FieldResult:
    return FieldResult(
        v=r.v.reshape(3),
        w=r.w.reshape(2),
        case=str(np.asarray(r.case).reshape(-1)[0]),
        exists=bool(np.asarray(r.exists).reshape(-1)[0]),
        mu=r.mu.reshape(()),
        lam=r.lam.reshape(()),
        objective=r.objective.reshape(()),
        speed=r.speed.reshape(()),
        required_speed=r.required_speed.reshape(()),
        heading=r.heading.reshape(()),
        kkt_residual=r.kkt_residual.reshape(()),
        error=r.error.reshape(3),
        tangent=r.tangent.reshape(3),
    )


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
