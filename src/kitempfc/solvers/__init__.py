"""NLP solver back ends of the MPFC problem: the contract, the option objects, the registry.

Choose a solver by passing its option object to the controller: ``solver=SQPOptions()``
(the default: condensed SQP, compiled, converged), ``solver=RTIOptions()`` (real-time
iteration), ``solver=IpoptOptions()`` (the paper's solver).
"""

from .base import Backend, BackendResult
from .ipopt import IpoptBackend, IpoptOptions
from .registry import BACKENDS, SolverOptions, make_backend, register_backend
from .sqp import RTIBackend, RTIOptions, SQPBackend, SQPOptions, SQPWorkspace

__all__ = [
    "BACKENDS",
    "Backend",
    "BackendResult",
    "IpoptBackend",
    "IpoptOptions",
    "RTIBackend",
    "RTIOptions",
    "SQPBackend",
    "SQPOptions",
    "SQPWorkspace",
    "SolverOptions",
    "make_backend",
    "register_backend",
]
