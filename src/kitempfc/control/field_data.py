"""Data of problem (11) of the convergence field (:mod:`kitempfc.control.field`): the problem at one or
many points, its assembly from the path error and tangent, and the solution record.

All functions are vectorised over leading array dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FieldProblem", "FieldResult", "field_problem", "metric"]

FloatArray = NDArray[np.float64]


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
