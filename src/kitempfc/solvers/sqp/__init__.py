"""The condensed SQP and real-time-iteration back ends (see :mod:`kitempfc.solvers.sqp.condensing`)."""

from .backend import SQPBackend
from .condensing import CondensedQP, gauss_newton_residual
from .options import SQPOptions
from .rti import RTIBackend

__all__ = ["CondensedQP", "RTIBackend", "SQPBackend", "SQPOptions", "gauss_newton_residual"]
