"""The solver back-end contract: what a controller needs from an NLP solver, and its raw result.

A back end takes a transcribed :class:`~kitempfc.ocp.OCP` once and then solves it many
times for new parameters. Back ends are registered in :mod:`kitempfc.solvers.registry`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

__all__ = ["Backend", "BackendResult", "warm_duals"]


@dataclass(frozen=True)
class BackendResult:
    """Raw result of one NLP solve.

    Attributes
    ----------
    w : ndarray
        Primal iterate (stage-wise, see :class:`~kitempfc.ocp.transcription.OCP`).
    lam_x, lam_g : ndarray
        Multipliers of the variable bounds and of the constraints.
    cost : float
        Objective value.
    success : bool
        Converged (status in the back end's success set and a finite iterate).
    status : str
        Back-end status string.
    iterations : int
        Iterations used.
    """

    w: NDArray[np.float64]
    lam_x: NDArray[np.float64]
    lam_g: NDArray[np.float64]
    cost: float
    success: bool
    status: str
    iterations: int


def warm_duals(
    lam_x0: NDArray[np.float64] | None, lam_g0: NDArray[np.float64] | None, *, enabled: bool = True
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """``(lam_x0, lam_g0)`` if a solve starts warm from them: both given and warm starts ``enabled``
    (the back end's ``config.warm_start``); ``None`` for a cold start."""
    if enabled and lam_x0 is not None and lam_g0 is not None:
        return lam_x0, lam_g0
    return None


class Backend(Protocol):
    """What the controller needs from a solver back end."""

    name: str

    def solve(
        self,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        lam_x0: NDArray[np.float64] | None,
        lam_g0: NDArray[np.float64] | None,
    ) -> BackendResult:
        """Solve the NLP from the initial guess ``w0`` for parameters ``p``."""
        ...

    def reset(self) -> None:
        """Forget everything kept between solves, so that the next solve is that of a fresh back end."""
        ...

    def uses_guess(self, p: NDArray[np.float64]) -> bool:
        """Whether the next warm :meth:`solve` for ``p`` reads its initial guess.

        A back end that solves from an iterate of its own (the real-time iteration with a
        prepared QP) returns False, so that the caller need not build the guess.
        """
        ...

    def statistics(self) -> dict[str, Any]:
        """Counters of the back end since it was built (for benchmarks; empty if it keeps none)."""
        ...

    def build_all(self) -> None:
        """Build now what a solve would otherwise build on first use (e.g. an IPOPT fallback), as a
        real-time user does before flight."""
        ...

    def phase_times(self) -> tuple[float, float] | None:
        """``(feedback, preparation)`` [s] of the last solve of a back end that solves in two phases
        (the real-time iteration); ``None`` for one that does not."""
        ...
