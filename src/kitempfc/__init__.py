"""kitempfc: model predictive path-following control of kites for airborne wind energy."""

from .errors import ConfigurationError, KiteMPFCError, PathAssumptionError, SolverError, StateError
from .model import KiteParameters, check_state, dynamics, speed, wind_components, wrap_angle
from .paths import Path, PathFamily, circle, lemniscate, path_error
from .wind import ConstantWind, GustyWind
from .problem import OCP, MPFCConfig
from .controller import MPFController, StepResult

__version__ = "0.1.0"

__all__ = [
    "ConfigurationError",
    "KiteMPFCError",
    "PathAssumptionError",
    "SolverError",
    "StateError",
    "KiteParameters",
    "check_state",
    "dynamics",
    "speed",
    "wind_components",
    "wrap_angle",
    "Path",
    "PathFamily",
    "circle",
    "lemniscate",
    "path_error",
    "ConstantWind",
    "GustyWind",
    "OCP",
    "MPFCConfig",
    "MPFController",
    "StepResult",
    "__version__",
]
