"""The optimal control problem: its configuration, its prediction models and its transcription to an NLP."""

from .config import COLD_START_GUESSES, MPFCConfig
from .dynamic_steering import DynamicSteeringModel
from .models import HeadingRateModel, PredictionModel
from .steering import SteeringModel
from .transcription import NU, NX, OCP, ParameterLayout

__all__ = [
    "COLD_START_GUESSES",
    "NU",
    "NX",
    "OCP",
    "DynamicSteeringModel",
    "HeadingRateModel",
    "MPFCConfig",
    "ParameterLayout",
    "PredictionModel",
    "SteeringModel",
]
