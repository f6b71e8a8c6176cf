"""One error hierarchy for kitempfc.

Every error raised on purpose by the library derives from :class:`KiteMPFCError`.
Input-validation errors also derive from :class:`ValueError` so that generic
``except ValueError`` handlers keep working. :class:`CacheWarning` and
:class:`PerformanceWarning` are warnings, not errors: the library carries on (it
rebuilds the refused code privately; it evaluates the functions interpreted).
"""

from __future__ import annotations

__all__ = [
    "CacheWarning",
    "ConfigurationError",
    "DataError",
    "KiteMPFCError",
    "PathAssumptionError",
    "PerformanceWarning",
    "SolverError",
    "StateError",
]


class KiteMPFCError(Exception):
    """Base class of all errors raised by kitempfc."""


class ConfigurationError(KiteMPFCError, ValueError):
    """A configuration value breaks a rule (wrong sign, wrong shape, unknown name)."""


class StateError(KiteMPFCError, ValueError):
    """A measured or initial state is not finite or lies outside the state space Q."""


class PathAssumptionError(ConfigurationError):
    """A reference path violates one of the paper's Assumptions 1-4.

    Attributes
    ----------
    assumption : int
        Number of the violated assumption (2: regular, 3: inside Q,
        4: input admissibility).
    tau : float
        Path parameter at which the violation was found.
    """

    def __init__(self, message: str, *, assumption: int, tau: float) -> None:
        super().__init__(message)
        self.assumption = assumption
        self.tau = tau


class SolverError(KiteMPFCError, RuntimeError):
    """The optimisation back end could not be built or returned no usable iterate."""


class CacheWarning(UserWarning):
    """A compile-cache entry or the cache directory failed a safety check and was not used.

    The message names the path and the failed check; the code is rebuilt privately
    (see :mod:`kitempfc._build.cache`).
    """


class PerformanceWarning(UserWarning):
    """The library works, but much slower than it could: the solvers' functions run interpreted.

    Issued once per process when no C compiler is found (or compiling fails); the
    message says how to get the compiled code (install a C compiler, set ``CC``).
    """


class DataError(KiteMPFCError, ValueError):
    """A flight-data file cannot be read or breaks a rule of its format (missing column, unparsable value).

    The message names the file, the offending column(s) or value and what is expected.
    """
