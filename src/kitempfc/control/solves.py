"""What the predictive controllers make of their back ends' solves.

A failed solve without an iterate (:func:`failed_result`), the one-line status of an exception
raised by a back end (:func:`brief`), the report of NLP parameters that are not finite
(:func:`nonfinite_parameters`) and the choice among the solves of a cold start
(:func:`least_cost`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from ..ocp import OCP, ParameterLayout
from ..solvers import BackendResult

__all__ = ["brief", "failed_result", "least_cost", "nonfinite_parameters"]

#: Longest exception message kept in a step's status.
_STATUS_MESSAGE_CHARS = 160


def brief(exc: BaseException) -> str:
    """``"<type>: <message>"`` on one line, shortened for a status string."""
    first = " ".join(str(exc).split())  # one line
    if len(first) > _STATUS_MESSAGE_CHARS:
        first = first[: _STATUS_MESSAGE_CHARS - 3] + "..."
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def failed_result(ocp: OCP, status: str) -> BackendResult:
    """A failed solve of ``ocp`` without an iterate (``w`` all NaN, zero multipliers)."""
    return BackendResult(
        w=np.full(ocp.n_w, math.nan),
        lam_x=np.zeros(ocp.n_w),
        lam_g=np.zeros(ocp.n_g),
        cost=math.nan,
        success=False,
        status=status,
        iterations=0,
    )


def nonfinite_parameters(layout: ParameterLayout, p: NDArray[np.float64]) -> str:
    """The entries of the NLP parameters ``p`` that are not finite, by name and value."""
    parts = {
        "x0 (theta, phi, gamma, tau)": p[layout.x0],
        "wind": p[layout.wind],
        "glide ratio": p[layout.glide_ratio],
        "tether length": p[layout.tether_length],
        "reel rate": p[layout.reel_rate],
        "sampled speed": p[layout.sampled_speed],
        "path parameters": p[layout.path],
    }
    if layout.tau_bound is not None:
        parts["tau bound"] = p[layout.tau_bound : layout.tau_bound + 1]
    parts.update({n.replace("_", " "): p[i : i + 1] for n, i in layout.model.items()})
    return ", ".join(f"{n} = {np.round(val, 6).tolist()}" for n, val in parts.items() if not np.isfinite(val).all())


def least_cost(solves: Iterable[BackendResult]) -> BackendResult | None:
    """The converged solve of least cost among ``solves`` (else the first), with the iterations of all.

    ``None`` if there is no solve. The solves are taken in order, one after the other.
    """
    best: BackendResult | None = None
    first: BackendResult | None = None
    iterations = 0
    for sol in solves:
        iterations += max(sol.iterations, 0)
        first = first or sol
        if sol.success and (best is None or sol.cost < best.cost):
            best = sol
    chosen = best if best is not None else first
    return None if chosen is None else dataclasses.replace(chosen, iterations=iterations)
