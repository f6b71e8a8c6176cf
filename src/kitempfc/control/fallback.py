"""The explicit fallback policy of a predictive controller, asked for the command of a failed step.

A policy (:class:`~kitempfc.control.types.FallbackPolicy`) returns ``(u_tau, u_gamma)``; for a
prediction model whose command is not the heading rate, its ``u_gamma`` [rad/s] is turned into the
model's command by the model's tracker. A policy that raises or returns anything but two finite
numbers gives no command, and the step's status says why.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from ..ocp import NU
from ..ocp.models import ModelTracker, StepInputs
from ..system.model import KiteParameters, speed
from ..system.paths import Path
from ..system.plants import InputKind
from .solves import brief
from .types import FallbackPolicy

__all__ = ["policy_input"]


def policy_input(
    policy: FallbackPolicy,
    inputs: StepInputs,
    *,
    path: Path,
    kite: KiteParameters,
    tracker: ModelTracker,
    command_kind: InputKind,
) -> tuple[NDArray[np.float64] | None, str, str]:
    """The policy's input ``(u_tau [1/s], u_1)`` at ``inputs``, its name and, if it gave none, why.

    Returns ``(u, name, "")``, or ``(None, name, note)`` with the note for the step's status.
    """
    name = str(getattr(policy, "name", "policy"))
    q, wind, L, z = inputs.q, inputs.wind, inputs.tether_length, inputs.reel_rate
    try:
        raw = policy(q.copy(), inputs.tau, path=path, wind=wind.copy(), tether_length=L, reel_rate=z)
        u = np.asarray(raw, dtype=float).reshape(-1)
    except Exception as exc:  # a failing policy must not end the step: the chain goes on
        return None, name, f"fallback policy {name!r} raised {brief(exc)}"
    if u.size != NU or not np.all(np.isfinite(u)):
        return None, name, f"fallback policy {name!r} returned {raw!r}, not two finite numbers"
    if command_kind is not InputKind.HEADING_RATE:  # the policy's heading rate, as the model's command
        at_q = dataclasses.replace(inputs, speed=speed(q, wind, kite.glide_ratio, L, z))
        u = np.array([u[0], tracker.from_heading_rate(float(u[1]), at_q)])
    return u, name, ""
