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

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as val
from ..errors import ConfigurationError, StateError
from ..system.model import KiteParameters, speed
from ..system.paths import Path, path_error
from .field_algebra import _boundary_candidates, _lambda0_candidates, _multipliers, _mv, _quad, _scale, _Scaled
from .field_data import FieldProblem, FieldResult, field_problem, metric

__all__ = [
    "CASES",
    "FieldProblem",
    "FieldResult",
    "convergence_field",
    "field_heading",
    "field_problem",
    "metric",
    "solve_field_problem",
]

#: Labels of the active case of a solution ("none" where no solution exists).
CASES = ("lambda=0", "lambda>0", "on-path", "none")


FloatArray = NDArray[np.float64]


# ------------------------------------------------------------------- solving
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
    wt, case_idx, found, mu_best, s_req = _best_candidate(sc)

    # on the path: w = (s/||m||_S, 0)
    ms = np.sqrt(np.einsum("ki,kij,kj->k", m, pb.S.reshape(-1, 3, 3), m))
    s_abs = np.sqrt(sc.s2)
    w_on = np.stack([s_abs / np.maximum(ms, 1e-300), np.zeros(K)], axis=1)
    wt = np.where(on_path[:, None], w_on, wt)
    found = found | on_path
    s_req = np.where(on_path, 0.0, s_req)

    lam, mu = _multipliers(sc, np.nan_to_num(wt))
    mu = np.where(case_idx == 0, mu_best, mu)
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


def _best_candidate(sc: _Scaled) -> tuple[FloatArray, NDArray[np.int64], NDArray[np.bool_], FloatArray, FloatArray]:
    """The candidate of least objective: scaled ``w``, case (0: lambda = 0, 1: lambda > 0), whether one
    exists, its ``mu`` (case 0) and the required speed."""
    K = sc.B.shape[0]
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
    found = np.isfinite(J[np.arange(K), best])
    mu_best = np.stack(cand_mu, axis=1)[np.arange(K), best]
    return W[np.arange(K), best], np.asarray(cand_case)[best], found, mu_best, s_req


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
    qa, ta, shape = _states(q, tau)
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


def _states(q: ArrayLike, tau: ArrayLike) -> tuple[FloatArray, FloatArray, tuple[int, ...]]:
    """``q`` and ``tau`` as float arrays, checked (finite, inside Q), and their broadcast leading shape."""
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
    return qa, ta, shape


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
