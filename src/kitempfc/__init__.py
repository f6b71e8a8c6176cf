"""kitempfc: model predictive path-following control of kites for airborne wind energy."""

from .controller import MPFController, StepResult
from .errors import ConfigurationError, KiteMPFCError, PathAssumptionError, SolverError, StateError
from .field import FieldResult, convergence_field
from .field_controller import FieldController
from .metrics import RunMetrics, compute_metrics
from .model import KiteParameters, check_state, dynamics, speed, wind_components, wrap_angle
from .paths import Path, PathFamily, circle, lemniscate, path_error
from .problem import OCP, MPFCConfig
from .scenarios import Scenario, get_scenario, run_scenario, scenario_names
from .simulate import Phase, Plant, SimulationResult, simulate
from .wind import ConstantWind, GustyWind

__version__ = "0.1.0"

__all__ = [
    "OCP",
    "ConfigurationError",
    "ConstantWind",
    "FieldController",
    "FieldResult",
    "GustyWind",
    "KiteMPFCError",
    "KiteParameters",
    "MPFCConfig",
    "MPFController",
    "Path",
    "PathAssumptionError",
    "PathFamily",
    "RunMetrics",
    "Scenario",
    "Phase",
    "Plant",
    "SimulationResult",
    "SolverError",
    "StateError",
    "StepResult",
    "__version__",
    "check_state",
    "circle",
    "compute_metrics",
    "convergence_field",
    "dynamics",
    "get_scenario",
    "lemniscate",
    "path_error",
    "run_scenario",
    "scenario_names",
    "simulate",
    "speed",
    "wind_components",
    "wrap_angle",
]
