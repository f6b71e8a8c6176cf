"""The optimal control problem: its configuration and its transcription to an NLP."""

from .config import MPFCConfig, default_solver_options
from .transcription import NU, NX, OCP, ParameterLayout

__all__ = ["NU", "NX", "OCP", "MPFCConfig", "ParameterLayout", "default_solver_options"]
