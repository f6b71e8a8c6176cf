"""kitempfc: model predictive path-following control of kites for airborne wind energy."""

from .analysis.metrics import RunMetrics, compute_metrics
from .control.field import FieldResult, convergence_field
from .control.field_controller import FieldController
from .control.guidance import GuidanceController, GuidanceOptions
from .control.mpfc import MPFController
from .control.tracking import TrackingController, TrackingOptions
from .control.types import ClosedLoopController, PlanDiagnostics, StepEvent, StepEventKind, StepResult
from .control.wind_frame import PathFrame, WindFrameController, WindFrameOptions
from .data import replay as _replay
from .embedded.backend import CSolverOptions
from .embedded.export import export_c
from .errors import ConfigurationError, KiteMPFCError, PathAssumptionError, SolverError, StateError
from .ocp import OCP, DynamicSteeringModel, HeadingRateModel, MPFCConfig, PredictionModel
from .ocp.steering import AirspeedModel, SteeringModel
from .sim import realistic_scenarios as _realistic_scenarios
from .sim.components import (
    ActuatorChain,
    DelayActuator,
    FirstOrderLagActuator,
    GaussianNoiseSensor,
    IdealActuator,
    PassThroughEstimator,
    PerfectSensor,
    RateLimitActuator,
    SaturationActuator,
)
from .sim.estimator_config import KalmanEstimatorConfig
from .sim.estimators import KalmanEstimator
from .sim.interfaces import Actuator, Estimate, Estimator, KitePlant, Measurement, PlantState, Sensor, StepRecord
from .sim.realistic import ControllerVariant, PlantKind, RealisticSetup, build_loop, run_setup
from .sim.scenarios import Scenario, get_scenario, run_scenario, scenario_names
from .sim.sensors import GroundAnemometer, SensorChain, TrueOutputs
from .sim.simulate import Phase, SimulationResult, simulate
from .solvers import IpoptOptions, RTIOptions, SolverOptions, SQPOptions
from .system.model import KiteParameters, check_state, dynamics, speed, wind_components, wrap_angle
from .system.paths import Path, PathFamily, circle, lemniscate, path_error
from .system.plants import InputKind, Plant
from .system.pointmass import PointMassKitePlant, PointMassParameters
from .system.steering import SteeringActuatorParameters, SteeringKiteParameters, SteeringKitePlant, SteeringMap, TurnLaw
from .system.wind import ConstantWind, GustyWind, WindField, kite_position
from .system.windfield import (
    ExtremeDirectionChange,
    ExtremeOperatingGust,
    LogProfile,
    MannTurbulence,
    PowerLawProfile,
)

# imported for their registrations: the extension scenarios (kitempfc.sim.scenarios.register_scenario)
del _replay, _realistic_scenarios

__version__ = "0.1.0"

__all__ = [
    "OCP",
    "Actuator",
    "ActuatorChain",
    "AirspeedModel",
    "CSolverOptions",
    "ClosedLoopController",
    "ConfigurationError",
    "ConstantWind",
    "ControllerVariant",
    "DelayActuator",
    "DynamicSteeringModel",
    "Estimate",
    "Estimator",
    "ExtremeDirectionChange",
    "ExtremeOperatingGust",
    "FieldController",
    "FieldResult",
    "FirstOrderLagActuator",
    "GaussianNoiseSensor",
    "GroundAnemometer",
    "GuidanceController",
    "GuidanceOptions",
    "GustyWind",
    "HeadingRateModel",
    "IdealActuator",
    "InputKind",
    "IpoptOptions",
    "KalmanEstimator",
    "KalmanEstimatorConfig",
    "KiteMPFCError",
    "KiteParameters",
    "KitePlant",
    "LogProfile",
    "MPFCConfig",
    "MPFController",
    "MannTurbulence",
    "Measurement",
    "PassThroughEstimator",
    "Path",
    "PathAssumptionError",
    "PathFamily",
    "PathFrame",
    "PerfectSensor",
    "Phase",
    "PlanDiagnostics",
    "Plant",
    "PlantKind",
    "PlantState",
    "PointMassKitePlant",
    "PointMassParameters",
    "PowerLawProfile",
    "PredictionModel",
    "RTIOptions",
    "RateLimitActuator",
    "RealisticSetup",
    "RunMetrics",
    "SQPOptions",
    "SaturationActuator",
    "Scenario",
    "Sensor",
    "SensorChain",
    "SimulationResult",
    "SolverError",
    "SolverOptions",
    "StateError",
    "SteeringActuatorParameters",
    "SteeringKiteParameters",
    "SteeringKitePlant",
    "SteeringMap",
    "SteeringModel",
    "StepEvent",
    "StepEventKind",
    "StepRecord",
    "StepResult",
    "TrackingController",
    "TrackingOptions",
    "TrueOutputs",
    "TurnLaw",
    "WindField",
    "WindFrameController",
    "WindFrameOptions",
    "__version__",
    "build_loop",
    "check_state",
    "circle",
    "compute_metrics",
    "convergence_field",
    "dynamics",
    "export_c",
    "get_scenario",
    "kite_position",
    "lemniscate",
    "path_error",
    "run_scenario",
    "run_setup",
    "scenario_names",
    "simulate",
    "speed",
    "wind_components",
    "wrap_angle",
]
