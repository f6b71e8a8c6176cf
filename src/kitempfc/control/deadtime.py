"""The dead-time predictor of the MPFC (see :mod:`kitempfc.control.mpfc`, *Dead-time compensation*).

With a dead time of ``d`` samples the command of step ``k`` reaches the kite at step ``k + d``.
:class:`DeadTimePredictor` keeps the ``d`` commands ``(u_tau, u_1)`` still on their way, predicts
the state at which the next command takes effect (the measured augmented state propagated through
them with the prediction model) and passes each new command on, returning the one the kite
receives now.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

from ..ocp import ParameterLayout
from ..ocp.models import ModelTracker, StepInputs
from ..system.model import PHI_MAX, THETA_MAX, speed, wrap_angle
from .ocp_functions import OCPFunctions

__all__ = ["DeadTimePredictor"]

FloatArray = NDArray[np.float64]


class DeadTimePredictor:
    """The pending commands of a dead time of ``delay`` samples (> 0) and the state they lead to.

    Parameters
    ----------
    delay : int
        The dead time ``d`` in samples.
    functions : OCPFunctions
        The OCP's buffered functions (its integrator propagates the state).
    layout : ParameterLayout
        Where the start state and the sampled speed are in the NLP parameters.
    tracker : ModelTracker
        The prediction model's tracker (its own speed of a state, if it has one).
    """

    def __init__(self, delay: int, functions: OCPFunctions, layout: ParameterLayout, tracker: ModelTracker) -> None:
        self.delay = delay
        self._fns = functions
        self._layout = layout
        self._tracker = tracker
        self.pending: deque[tuple[float, float]] | None = None  # the last d commands (u_tau, u_1)

    def reset(self) -> None:
        """Forget the pending commands (the next :meth:`start` sets them)."""
        self.pending = None

    def start(self, command: tuple[float, float]) -> None:
        """Take ``command`` as pending in each of the ``delay`` samples (after a reset)."""
        self.pending = deque([command] * self.delay)

    def predict(
        self, xm: FloatArray, p: FloatArray, m: StepInputs, own_speed: bool, glide_ratio: float
    ) -> tuple[FloatArray, FloatArray, float]:
        """The state when the next command takes effect: ``xm`` propagated through the pending inputs.

        Returns the predicted ``(theta, phi, gamma, tau)`` (heading wrapped), the NLP parameters
        starting there and the speed [rad/s] used by the solve (recomputed at the predicted
        state when ``own_speed``, with the kite's ``glide_ratio`` [-] in the speed law).
        """
        assert self.pending is not None, "start() sets the pending commands"
        x = self._fns.rollout(xm, self.pending, p)
        x[2] = wrap_angle(float(x[2]))
        s = m.speed
        th, ph = float(x[0]), float(x[1])
        if own_speed and 0.0 <= th < THETA_MAX and abs(ph) < PHI_MAX and math.isfinite(float(x[2])):
            own = self._tracker.angular_speed(x, m)
            if own is not None:
                s = own
            else:
                wind = (float(m.wind[0]), float(m.wind[1]))
                s = speed((th, ph, float(x[2])), wind, glide_ratio, m.tether_length, m.reel_rate)
        lay = self._layout
        p = p.copy()
        p[lay.x0] = x
        p[lay.sampled_speed] = s
        return x, p, s

    def send(self, command: tuple[float, float]) -> tuple[float, float]:
        """Queue ``command``; returns the command the kite receives now (queued ``delay`` samples ago)."""
        assert self.pending is not None, "start() sets the pending commands"
        self.pending.append(command)
        return self.pending.popleft()
