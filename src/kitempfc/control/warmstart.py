"""Initial guesses of the MPFC solves: the shifted previous plan (warm start) and the cold-start guesses.

* **Warm start.** The previous primal and dual solution shifted by the number of samples
  since it was computed, the last stage repeated (its state propagated with the last
  input); the predicted headings are moved by whole turns onto the branch of the
  measured heading.
* **Cold start.** ``nominal-rate``: straight-flight rollout, virtual point at the rate
  ``s / ||(theta', phi' cos theta)||`` at which it keeps pace with a kite on the path;
  ``zero-rate``: the same rollout with the virtual point standing still; ``reference``:
  the kite guessed on the path ahead of the virtual point. See ``docs/ocp.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .._build.codegen import BufferedFunction
from ..ocp import OCP
from ..system.paths import Path

__all__ = ["InitialGuess", "Plan", "WarmStart"]

_TWO_PI = 2.0 * math.pi
FloatArray = NDArray[np.float64]


@dataclass
class Plan:
    """The last accepted solution: trajectories, multipliers and its age in samples."""

    X: FloatArray
    U: FloatArray
    lam_x: FloatArray
    lam_g: FloatArray
    age: int = 0
    w: FloatArray | None = None  # the flat iterate X, U came from


@dataclass(frozen=True)
class InitialGuess:
    """Primal guess ``w`` and the multipliers to start from (``None`` for a cold start)."""

    w: FloatArray
    lam_x: FloatArray | None
    lam_g: FloatArray | None


class WarmStart:
    """Builds the initial guesses of one controller's OCP.

    Parameters
    ----------
    ocp : OCP
    f_discrete : BufferedFunction
        The OCP's one-interval integrator ``F(x, u, p)`` (buffered).
    """

    def __init__(self, ocp: OCP, f_discrete: BufferedFunction) -> None:
        self.ocp = ocp
        self._fd = f_discrete
        N = ocp.config.horizon
        NX = self._nx = ocp.nx
        X = np.minimum(np.arange(N + 1) + 1, N)
        U = np.minimum(np.arange(N) + 1, N - 1)
        src = np.empty(ocp.n_w, dtype=np.int64)
        src[ocp.x_index] = ocp.x_index[X]
        src[ocp.u_index] = ocp.u_index[U]
        self._shift_w = src  # w_new = w[src]: stage k <- k+1, last stage repeated
        blocks = (NX * X[:, None] + np.arange(NX)[None, :]).reshape(-1)
        self._shift_g = np.concatenate([blocks, np.arange(NX * (N + 1), ocp.n_g)])
        self._heading_idx = ocp.x_index[:, 2]
        self._x0_idx = ocp.x_index[0]
        self._xN_idx = ocp.x_index[N]
        self._xN1_idx = ocp.x_index[N - 1]
        self._uN1_idx = ocp.u_index[N - 1]
        self._h0 = int(ocp.x_index[0, 2])

    def shifted(self, plan: Plan, x0: FloatArray, p: FloatArray) -> InitialGuess:
        """The plan shifted by ``plan.age + 1`` samples, starting at the measured ``x0``."""
        if plan.age == 0:
            return self._shift_one(plan, x0, p)
        ocp, N = self.ocp, self.ocp.config.horizon
        shift = plan.age + 1
        idx_x = np.minimum(np.arange(N + 1) + shift, N)
        idx_u = np.minimum(np.arange(N) + shift, N - 1)
        X = plan.X[idx_x].copy()
        U = plan.U[idx_u].copy()
        for k in range(N + 1 - shift, N + 1):  # propagate the repeated tail
            if k >= 1:
                X[k] = self._fd(X[k - 1], U[min(k - 1, N - 1)], p)[0]
        # keep the heading guess on the same branch as the measurement
        X[:, 2] -= 2 * np.pi * np.round((X[0, 2] - x0[2]) / (2 * np.pi))
        X[0] = x0
        lam_x = self._shift_stagewise(plan.lam_x, shift)
        lam_g = self._shift_constraints(plan.lam_g, shift)
        return InitialGuess(ocp.pack(X, U), lam_x, lam_g)

    def _shift_one(self, plan: Plan, x0: FloatArray, p: FloatArray) -> InitialGuess:
        """The usual one-stage shift on the flat vectors (same numbers as the general case, less overhead)."""
        w_prev = plan.w if plan.w is not None else self.ocp.pack(plan.X, plan.U)
        w = w_prev[self._shift_w]
        fd = self._fd
        fin = fd.inputs
        fin[0][:] = w[self._xN1_idx]
        fin[1][:] = w[self._uN1_idx]
        fin[2][:] = p
        fd.eval()
        w[self._xN_idx] = fd.outputs[0]
        turns = round((float(w[self._h0]) - float(x0[2])) / _TWO_PI)  # round half to even, as np.round
        if turns:
            w[self._heading_idx] -= _TWO_PI * turns
        w[self._x0_idx] = x0
        lam_x = plan.lam_x[self._shift_w]
        lam_x[self._x0_idx] = 0.0  # x_0 has no bounds
        return InitialGuess(w, lam_x, plan.lam_g[self._shift_g])

    def cold(self, kind: str, x0: FloatArray, p: FloatArray, path: Path, u_nominal: float) -> FloatArray:
        """The cold-start guess ``kind`` (see the module docstring); ``u_nominal`` the nominal rate [1/s]."""
        ocp = self.ocp
        cfg = ocp.config
        N, dt = cfg.horizon, cfg.dt
        X = np.empty((N + 1, ocp.nx))
        X[0] = x0
        if kind == "reference":  # the kite on the path ahead; the model fills its own states and inputs
            taus = x0[3] + u_nominal * dt * np.arange(N + 1)
            ref = path.sample(taus).q
            X[1:, :3] = ref[1:]
            X[1:, 2] += 2 * np.pi * np.round((x0[2] - ref[0, 2]) / (2 * np.pi))
            X[:, 3] = taus
            U = np.column_stack([np.full(N, u_nominal), cfg.model.reference_inputs(X, x0, dt)])
        else:
            u_tau = u_nominal if kind == "nominal-rate" else 0.0
            U = np.tile(np.array([u_tau, 0.0]), (N, 1))
            for k in range(N):
                X[k + 1] = self._fd(X[k], U[k], p)[0]
        X[:, 0] = np.clip(X[:, 0], 0.0, ocp.ubw[ocp.x_index[-1, 0]])
        lim = ocp.ubw[ocp.x_index[-1, 1]]
        X[:, 1] = np.clip(X[:, 1], -lim, lim)
        umax = cfg.model.input_bound(cfg)
        U[:, 1] = np.clip(U[:, 1], -umax, umax)
        return ocp.pack(X, U)

    def _shift_stagewise(self, lam_x: FloatArray, shift: int) -> FloatArray:
        N = self.ocp.config.horizon
        X, U = self.ocp.unpack(lam_x)
        X = X[np.minimum(np.arange(N + 1) + shift, N)]
        U = U[np.minimum(np.arange(N) + shift, N - 1)]
        X[0] = 0.0  # x_0 has no bounds
        return self.ocp.pack(X, U)

    def _shift_constraints(self, lam_g: FloatArray, shift: int) -> FloatArray:
        N, NX = self.ocp.config.horizon, self._nx
        blocks = lam_g[: NX * (N + 1)].reshape(N + 1, NX)
        blocks = blocks[np.minimum(np.arange(N + 1) + shift, N)]
        return np.concatenate([blocks.reshape(-1), lam_g[NX * (N + 1) :]])
