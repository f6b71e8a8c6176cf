"""Convexification of the condensed exact Hessian (for ``hessian="exact"`` / ``"gauss-newton-terminal"``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

from .workspace import SQPWorkspace

__all__ = ["Convexifier", "is_positive_definite"]


def is_positive_definite(H: NDArray[np.float64]) -> bool:
    """Whether the symmetric ``H`` has a Cholesky factor (LAPACK ``dpotrf``, cheaper than numpy's)."""
    _, info = lapack.dpotrf(H, lower=False, clean=False)
    return bool(info == 0)


class Convexifier:
    """Makes the condensed Hessian of a workspace positive definite in place, before each QP.

    The exact Hessian of the Lagrangian is typically indefinite in the full input space even at
    a strict local minimum, where only the *reduced* Hessian (on the null space of the active
    constraints) is positive definite: the terminal constraints (6d), (6e) are bilinear. First,
    for every row whose current multiplier is nonzero (predicted active), the
    augmented-Lagrangian term ``rho/2 (a_i' du - b_i)^2`` is added (``H += rho a_i a_i'``,
    ``g -= rho b_i a_i``, ``b_i`` the active bound): it vanishes with its gradient on the
    constraint, so the QP solution and multipliers are unchanged when the prediction is right,
    and by Debreu's lemma it makes ``H`` positive definite for ``rho`` large enough. If that
    fails, eigenvalues are clipped to ``1e-6 * max|eig|``.

    The weight starts one factor below the multiple of ``rho0`` that worked in the previous
    iteration (consecutive iterations need similar weights); :meth:`reset` forgets it (call it
    at the start of every solve, so that a solve does not depend on the ones before).
    """

    def __init__(self, workspace: SQPWorkspace) -> None:
        self.workspace = workspace
        self._rho_k = 0

    def reset(self) -> None:
        """Forget the augmented-Lagrangian weight remembered between iterations."""
        self._rho_k = 0

    def __call__(self) -> bool:
        """Convexify the workspace's ``H`` (and ``g``); return whether they were changed."""
        ws = self.workspace
        H = ws.H
        if is_positive_definite(H):
            return False
        lam_rows = np.concatenate([ws.lam_x[ws.b_rows], ws.lam_g[ws.t_rows]])
        active = np.nonzero(np.abs(lam_rows) > 1e-5 * float(np.max(np.abs(lam_rows))))[0]
        if active.size and self._augment(active, lam_rows[active]):
            return True
        lam, V = np.linalg.eigh(H)
        floor = 1e-6 * max(1.0, float(np.max(np.abs(lam))))
        H[:] = (V * np.maximum(lam, floor)) @ V.T
        return True

    def _augment(self, active: NDArray[np.intp], lam_active: NDArray[np.float64]) -> bool:
        """The augmented-Lagrangian terms of the ``active`` rows, if a weight makes ``H`` definite."""
        ws = self.workspace
        H = ws.H
        A = ws.A[active]
        b = np.where(lam_active > 0, ws.ubA[active], ws.lbA[active])
        scale = max(1.0, float(np.max(np.abs(np.diag(H)))))
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged iterate: no weight, the eigenvalue floor
            rows = np.sum(A * A, axis=1)
            AtA = A.T @ A
        if not (np.all(np.isfinite(rows)) and np.all(np.isfinite(AtA))):
            return False
        rho0 = 10.0 * scale / max(float(np.max(rows)), 1e-12)
        H0 = H.copy()
        for k in range(max(self._rho_k - 1, 0), 6):
            rho = rho0 * 100.0**k
            with np.errstate(over="ignore", invalid="ignore"):
                Ht = H0 + rho * AtA
            if not (np.all(np.isfinite(Ht)) and is_positive_definite(Ht)):
                continue
            self._rho_k = k
            H[:] = Ht
            ws.g -= rho * (A.T @ b)
            return True
        return False
