"""Registry of the solver back ends: the type of a solver option object -> its back end.

A controller is given a typed option object (``solver=SQPOptions(...)``,
``RTIOptions(...)``, ``IpoptOptions(...)``); :func:`make_backend` builds the back end
registered for its type. A solver defined elsewhere registers its option class and a factory
``(ocp, options) -> Backend`` with :func:`register_backend` when its module is imported (the C back
end of :mod:`kitempfc.embedded.backend` does).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, Protocol

from ..errors import ConfigurationError
from ..ocp import OCP
from .base import Backend
from .ipopt import IpoptBackend, IpoptOptions
from .sqp.backend import SQPBackend
from .sqp.options import RTIOptions, SQPOptions
from .sqp.rti import RTIBackend

__all__ = ["BACKENDS", "SolverOptions", "make_backend", "register_backend"]


class SolverOptions(Protocol):
    """A solver option object: a frozen dataclass whose type has a back end registered in :data:`BACKENDS`.

    The library's are :class:`SQPOptions`, :class:`RTIOptions`, :class:`IpoptOptions` and
    :class:`~kitempfc.embedded.backend.CSolverOptions`.
    """

    __dataclass_fields__: ClassVar[dict[str, Any]]


#: Registry: option type -> factory ``(ocp, options) -> Backend``.
BACKENDS: dict[type, Callable[[OCP, Any], Backend]] = {
    SQPOptions: SQPBackend,
    RTIOptions: RTIBackend,
    IpoptOptions: IpoptBackend,
}


def register_backend(options_type: type, factory: Callable[[OCP, Any], Backend]) -> None:
    """Register ``factory(ocp, options)`` as the back end for option objects of ``options_type``."""
    if not isinstance(options_type, type):
        raise ConfigurationError(f"options_type must be a class, got {options_type!r}")
    if not callable(factory):
        raise ConfigurationError(f"factory must be callable (ocp, options) -> Backend, got {factory!r}")
    BACKENDS[options_type] = factory


def make_backend(ocp: OCP, options: Any = None) -> Backend:
    """Create the back end for the solver option object ``options`` (default :class:`SQPOptions`)."""
    opts = SQPOptions() if options is None else options
    factory = BACKENDS.get(type(opts))
    if factory is None:
        known = ", ".join(t.__name__ for t in BACKENDS)
        hint = " (solvers are chosen by option object, not by name)" if isinstance(opts, str) else ""
        raise ConfigurationError(f"solver must be an instance of one of {known}{hint}; got {opts!r}")
    return factory(ocp, opts)
