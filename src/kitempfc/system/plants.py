"""Plants: the simulated kite that the controller flies (independent of its prediction model)."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _validate as v
from .._build.codegen import BufferedFunction, compile_functions
from .model import KiteParameters, dynamics, speed

__all__ = ["Plant"]


class Plant:
    """Kite plant: state ``(theta, phi, gamma)`` and tether length ``L``.

    Parameters
    ----------
    kite : KiteParameters
    substeps : int
        RK4 sub-steps per call of :meth:`step` (>= 1). Default 20.
    """

    def __init__(self, kite: KiteParameters | None = None, substeps: int = 20) -> None:
        self.kite = kite if kite is not None else KiteParameters()
        self.substeps = v.positive_int("plant substeps", substeps)
        x = ca.SX.sym("x", 4)  # theta, phi, gamma, L
        u = ca.SX.sym("u_gamma")
        wind = ca.SX.sym("wind", 2)
        z = ca.SX.sym("z")
        dt = ca.SX.sym("dt")
        E = self.kite.glide_ratio

        def rhs(xx: Any) -> Any:
            s = speed(xx[0:3], wind, E, xx[3], z)
            return ca.vertcat(dynamics(xx[0:3], u, s), z)

        h = dt / self.substeps
        xk = x
        for _ in range(self.substeps):
            k1 = rhs(xk)
            k2 = rhs(xk + h / 2 * k1)
            k3 = rhs(xk + h / 2 * k2)
            k4 = rhs(xk + h * k3)
            xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self._step = ca.Function("plant_step", [x, u, wind, z, dt], [xk])
        # Compiled (cached, see kitempfc._build.codegen; interpreted without a C compiler) and called
        # through a buffer: a plain CasADi call from Python costs 20-50 us per sample.
        (fast,), _ = compile_functions([self._step], "kmpfc_plant", mode="auto")
        self._fast = BufferedFunction(fast)

    def step(
        self, q: ArrayLike, u_gamma: float, *, wind: ArrayLike, tether_length: float, reel_rate: float, dt: float
    ) -> tuple[NDArray[np.float64], float]:
        """Advance ``(q, L)`` by ``dt`` with the inputs held; returns ``(q_next, L_next)``."""
        f = self._fast
        x_in, u_in, w_in, z_in, dt_in = f.inputs
        x_in[:3] = q
        x_in[3] = tether_length
        u_in[0] = u_gamma
        w_in[:] = wind
        z_in[0] = reel_rate
        dt_in[0] = dt
        f.eval()
        out = f.outputs[0]
        return out[:3].copy(), float(out[3])
