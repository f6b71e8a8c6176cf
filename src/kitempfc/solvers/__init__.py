"""NLP solver back ends of the MPFC problem: the contract, the registry and the solvers."""

from .base import Backend, BackendResult
from .ipopt import IpoptBackend
from .registry import BACKENDS, auto_backend, make_backend
from .sqp import CondensedQP, RTIBackend, SQPBackend, SQPOptions

__all__ = [
    "BACKENDS",
    "Backend",
    "BackendResult",
    "CondensedQP",
    "IpoptBackend",
    "RTIBackend",
    "SQPBackend",
    "SQPOptions",
    "auto_backend",
    "make_backend",
]
