"""The condensed SQP and real-time-iteration back ends (see :mod:`kitempfc.solvers.sqp.condensing`)."""

from .backend import SQPBackend
from .condensing import CondensedQP, gauss_newton_residual
from .options import RTIOptions, SQPOptions
from .rti import RTIBackend

__all__ = ["CondensedQP", "RTIBackend", "RTIOptions", "SQPBackend", "SQPOptions", "gauss_newton_residual"]
