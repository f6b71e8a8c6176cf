"""Closed-form algebra of problem (11): the candidates of its two cases and their multipliers.

Private helpers of :func:`kitempfc.control.field.solve_field_problem`, vectorised over
leading array dimensions (see ``docs/field.md`` for the derivation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .field_data import FieldProblem

FloatArray = NDArray[np.float64]

_NEWTON_STEPS = 12
_ON_PATH_TOL = 1e-12  # ||e|| below this counts as e = 0 [rad]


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
