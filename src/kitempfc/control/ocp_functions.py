"""Numerical evaluation of an OCP's small functions for a controller's steps.

A plain CasADi call from Python costs 20-50 us of argument conversion; :class:`OCPFunctions`
evaluates the integrator, the path error, the model's output and the terminal constraints of
one :class:`~kitempfc.ocp.transcription.OCP` on preallocated buffers
(:class:`~kitempfc.ocp.transcription.OCP`'s ``f_discrete``, ``f_error``, ``f_output``,
``f_terminal``; see :mod:`kitempfc._build.codegen`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
from numpy.typing import NDArray

from .._build.codegen import BufferedFunction
from ..ocp import OCP
from ..system.model import wrap_angle

__all__ = ["OCPFunctions"]

FloatArray = NDArray[np.float64]


class OCPFunctions:
    """The buffered functions of ``ocp`` a controller evaluates every step.

    Attributes
    ----------
    discrete : BufferedFunction
        The one-interval integrator ``F(x, u, p) -> x_next`` (shared with the warm start).
    """

    def __init__(self, ocp: OCP) -> None:
        self._terminal = BufferedFunction(ocp.f_terminal)
        self._error = BufferedFunction(ocp.f_error)
        self.discrete = BufferedFunction(ocp.f_discrete)
        self._output = BufferedFunction(ocp.f_output)
        self._output_is_state = ocp.config.model.output_is_state

    def error(self, x: FloatArray, p: FloatArray) -> FloatArray:
        """The path error ``e`` (3,) [rad] of the augmented state ``x`` with the parameters ``p`` (a copy)."""
        fe = self._error
        fe.inputs[0][:] = x
        fe.inputs[1][:] = p
        fe.eval()
        return fe.outputs[0].copy()

    def terminal(self, X: FloatArray, U: FloatArray, p: FloatArray) -> tuple[float, float]:
        """Left-hand sides of (6d) and (6e) at the predicted ``x_N = X[-1]``, ``u_{N-1} = U[-1]``."""
        ft = self._terminal
        ti = ft.inputs
        ti[0][:] = X[-1]
        ti[1][:] = U[-1]
        ti[2][:] = p
        ft.eval()
        return float(ft.outputs[0][0]), float(ft.outputs[1][0])

    def output(self, x: FloatArray, p: FloatArray) -> FloatArray:
        """The kite state ``(theta, phi, gamma)`` [rad] of the augmented state ``x`` (the model's output)."""
        if self._output_is_state:
            return x[:3].copy()
        fo = self._output
        fo.inputs[0][:] = x
        fo.inputs[1][:] = p
        fo.eval()
        q = fo.outputs[0].copy()
        q[2] = wrap_angle(float(q[2]))
        return q

    def advance_with(self, p: FloatArray) -> Callable[[FloatArray, tuple[float, float]], FloatArray]:
        """The one-sample map ``(x, u) -> x_next`` with the parameters ``p``.

        Its result is the integrator's output buffer, overwritten by the next evaluation.
        """
        fd = self.discrete

        def advance(x: FloatArray, u: tuple[float, float]) -> FloatArray:
            fd.inputs[0][:] = x
            fd.inputs[1][:] = u
            fd.inputs[2][:] = p
            fd.eval()
            return fd.outputs[0]

        return advance

    def rollout(self, x: FloatArray, inputs: Iterable[tuple[float, float]], p: FloatArray) -> FloatArray:
        """``x`` propagated through ``inputs``, one sample each, with the parameters ``p`` (``x`` itself if none)."""
        fd = self.discrete
        fin = fd.inputs
        for u in inputs:
            fin[0][:] = x
            fin[1][:] = u
            fin[2][:] = p
            fd.eval()
            x = fd.outputs[0].copy()
        return x
