"""Registry of the solver back ends: name -> factory ``(ocp) -> Backend``."""

from __future__ import annotations

from collections.abc import Callable

from ..errors import ConfigurationError
from ..ocp import OCP
from .base import Backend
from .ipopt import IpoptBackend
from .sqp.backend import SQPBackend
from .sqp.rti import RTIBackend

__all__ = ["BACKENDS", "auto_backend", "make_backend"]


def auto_backend(ocp: OCP) -> Backend:
    """The default back end (``solver="auto"``).

    :class:`SQPBackend` (converged, fast), unless ``solver_options`` contains
    IPOPT options (``"ipopt.*"`` keys), which select :class:`IpoptBackend`.
    """
    opts = ocp.config.solver_options or {}
    if any(str(k).startswith("ipopt.") for k in opts):
        return IpoptBackend(ocp)
    return SQPBackend(ocp)


#: Registry: solver name -> factory ``(ocp) -> Backend``.
BACKENDS: dict[str, Callable[[OCP], Backend]] = {
    "auto": auto_backend,
    "ipopt": IpoptBackend,
    "sqp": SQPBackend,
    "rti": RTIBackend,
}


def make_backend(ocp: OCP) -> Backend:
    """Create the back end named by ``ocp.config.solver``."""
    name = ocp.config.solver
    try:
        factory = BACKENDS[name]
    except KeyError:
        raise ConfigurationError(f"unknown solver {name!r}; available: {', '.join(sorted(BACKENDS))}") from None
    return factory(ocp)
