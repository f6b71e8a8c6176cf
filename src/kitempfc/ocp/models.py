r"""Prediction models of the MPFC: what the OCP, the warm start and the dead-time predictor ask of a model.

The OCP of eq. (6) predicts the kite with a *prediction model*. Its augmented state always starts
with ``(theta, phi, x_2, tau)`` — elevation, azimuth, a heading-like third state and the virtual
point ``tau`` as the fourth state, so that everything that reads the virtual point as ``x[3]``
works for every model — followed by the model's own states (:attr:`PredictionModel.extra_states`).
The input is ``u = (u_tau, u_1)`` with ``u_1`` what :attr:`PredictionModel.command_kind` says.

A model provides, symbolically (CasADi):

* :meth:`PredictionModel.xdot`: the right-hand side of the augmented state;
* :meth:`PredictionModel.output`: the kite state ``q = (theta, phi, gamma)`` the path error is
  taken of (for most models ``x[0:3]``);
* :meth:`PredictionModel.stage_rows`: constraints of its own on the inputs (e.g. a rate bound);

and, numerically, for the controller:

* :meth:`PredictionModel.input_bound`: the bound ``|u_1| <= b``;
* :meth:`PredictionModel.tracker`: a :class:`ModelTracker`, the controller-side state of the
  model between steps (e.g. the estimate of the actual steering), which builds the augmented state
  from an estimate and the model's NLP parameters each step.

:class:`HeadingRateModel` is the paper's model (the heading rate as input);
:class:`~kitempfc.ocp.steering.SteeringModel` the kite turned by a steering actuator.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..system.model import KiteParameters, dynamics, speed
from ..system.plants import InputKind

if TYPE_CHECKING:  # pragma: no cover - typing only
    from ..system.paths import Path

__all__ = [
    "HeadingRateModel",
    "ModelTracker",
    "ParameterView",
    "PredictionModel",
    "ProblemSettings",
    "StepInputs",
    "kinematic_speed",
]

FloatArray = NDArray[np.float64]


class ProblemSettings(Protocol):
    """What a prediction model reads of the problem it is part of (:class:`~kitempfc.ocp.config.MPFCConfig`)."""

    @property
    def dt(self) -> float:
        """Sampling time [s]."""
        ...

    @property
    def rk4_steps(self) -> int:
        """RK4 steps per shooting interval."""
        ...

    @property
    def u_gamma_max(self) -> float:
        """Heading-rate bound [rad/s]."""
        ...

    @property
    def prediction(self) -> str:
        """Speed model of the prediction: ``"full"`` or ``"sampled-speed"``."""
        ...


@dataclass(frozen=True)
class ParameterView:
    """The entries of the NLP parameter vector a model reads (CasADi expressions or numbers).

    Attributes
    ----------
    wind : (2,) horizontal wind ``(v_x, v_y)`` [m/s]
    glide_ratio : the glide ratio ``E`` [-]
    tether_length : ``L`` [m]
    reel_rate : ``z`` [m/s]
    sampled_speed : the speed ``s`` [rad/s] sampled at the horizon start
    model : the model's own parameters by name (:attr:`PredictionModel.parameter_names`)
    """

    wind: Any
    glide_ratio: Any
    tether_length: Any
    reel_rate: Any
    sampled_speed: Any
    model: Mapping[str, Any]


def kinematic_speed(x: Any, p: ParameterView, config: ProblemSettings) -> Any:
    """The paper's angular speed ``s`` [rad/s] of ``x[0:3]``: the full law, or the sampled one (``prediction``)."""
    if config.prediction == "full":
        return speed(x[0:3], p.wind, p.glide_ratio, p.tether_length, p.reel_rate)
    return p.sampled_speed


@dataclass(frozen=True)
class StepInputs:
    """What a controller step knows besides the state: the validated numbers of the step.

    Attributes
    ----------
    q : (3,) estimated ``(theta, phi, gamma)`` [rad]
    tau : virtual point [-]
    wind : (2,) [m/s]
    tether_length : [m]
    reel_rate : [m/s]
    speed : the paper's angular speed at ``q`` [rad/s] (or the caller's estimate)
    steering : the measured actual steering [-] (NaN: not measured)
    kite_speed : the measured kite speed [m/s] (NaN: not measured)
    """

    q: FloatArray
    tau: float
    wind: FloatArray
    tether_length: float
    reel_rate: float
    speed: float
    steering: float = math.nan
    kite_speed: float = math.nan


class ModelTracker(abc.ABC):
    """The controller-side state of a prediction model between steps (one per controller).

    The controller asks it, every step, for the augmented state ``x`` of a measurement, fills the
    model's NLP parameters with :meth:`parameters`, and tells it the command the kite receives
    (:meth:`commanded`). Fallbacks ask it for the command of straight flight and for the command of a
    heading rate.
    """

    def reset(self) -> None:  # noqa: B027 - a tracker without state has nothing to forget
        """Forget everything (a fresh controller)."""

    @abc.abstractmethod
    def state(self, inputs: StepInputs) -> FloatArray:
        """The augmented state ``x`` (``nx``) of the step's estimate."""

    def parameters(self) -> dict[str, float]:
        """The model's NLP parameters for the step (by :attr:`PredictionModel.parameter_names`)."""
        return {}

    def commanded(  # noqa: B027 - a tracker without state has nothing to update
        self, x: FloatArray, command: float, acting: tuple[float, float], advance: Any
    ) -> None:
        """The step's command ``u_1`` and the input ``acting`` the kite receives over the step.

        ``x`` is the step's augmented state (:meth:`state`); ``advance(x, u)`` the model's one-sample
        map with the step's parameters, which the tracker may use to propagate its own states.
        """

    def angular_speed(self, x: FloatArray, inputs: StepInputs) -> float | None:
        """The kite's angular speed [rad/s] of the augmented state ``x`` if the model has its own speed,
        else ``None`` (the controller then takes the paper's speed law)."""
        return None

    def initial_command(self) -> float:
        """The command ``u_1`` assumed pending in the dead time after a reset (default 0)."""
        return 0.0

    @abc.abstractmethod
    def straight(self, inputs: StepInputs) -> float:
        """The command ``u_1`` of straight flight (no turn) at the step's state."""

    @abc.abstractmethod
    def from_heading_rate(self, u_gamma: float, inputs: StepInputs) -> float:
        """The command ``u_1`` giving the heading rate ``u_gamma`` [rad/s] at the step's state."""


class PredictionModel(abc.ABC):
    """A prediction model of the MPFC (see the module docstring). Implementations are frozen dataclasses."""

    @property
    @abc.abstractmethod
    def command_kind(self) -> InputKind:
        """What the input ``u_1`` (and so the controller's command) is."""

    @property
    def extra_states(self) -> tuple[str, ...]:
        """Names of the states after ``(theta, phi, x_2, tau)``."""
        return ()

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the whole augmented state."""
        return ("theta", "phi", "gamma", "tau", *self.extra_states)

    @property
    def nx(self) -> int:
        """Size of the augmented state."""
        return 4 + len(self.extra_states)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """The model's own NLP parameters, in the order of the parameter vector."""
        return ()

    def parameter_defaults(self) -> dict[str, float]:
        """Values of the model's parameters when the controller sets none."""
        return dict.fromkeys(self.parameter_names, 0.0)

    @abc.abstractmethod
    def input_bound(self, config: ProblemSettings) -> float:
        """The bound ``b`` of ``|u_1| <= b``, in the unit of the command."""

    @abc.abstractmethod
    def xdot(self, x: Any, u: Any, p: ParameterView, config: ProblemSettings) -> Any:
        """Right-hand side of the augmented state (CasADi)."""

    @property
    def output_is_state(self) -> bool:
        """Whether :meth:`output` is ``x[0:3]`` (the heading is the third state)."""
        return True

    def output(self, x: Any, p: ParameterView) -> Any:
        """The kite state ``(theta, phi, gamma)`` of ``x`` (CasADi); ``x[0:3]`` unless the model says otherwise."""
        return x[0:3]

    def output_rate(self, x: Any, xdot: Any, p: ParameterView) -> Any:
        """The rate of :meth:`output` along ``xdot`` (CasADi); ``xdot[0:3]`` for the output ``x[0:3]``."""
        return xdot[0:3]

    def input_box(self, config: ProblemSettings) -> float:
        """The bound ``b`` of the variable bound ``|u_1| <= b`` compiled into the solver; by default
        :meth:`input_bound`. A model whose bound is an NLP parameter returns a wider box and bounds
        ``u_1`` in :meth:`stage_rows`."""
        return self.input_bound(config)

    def stage_rows(
        self, U: list[Any], p: ParameterView, config: ProblemSettings
    ) -> list[tuple[str, list[Any], float, float]]:
        """Constraint rows of the model on the inputs: ``(name, rows, lower, upper)``, one row per stage."""
        return []

    def residuals(self, X: list[Any], U: list[Any], p: ParameterView, config: ProblemSettings) -> list[Any]:
        """The model's own least-squares cost terms ``r`` (the objective gains ``1/2 |r|^2``; CasADi), e.g. a
        penalty on the rate of the command or on a speed below a floor. None for the paper's model."""
        return []

    def reference_inputs(self, X: FloatArray, x0: FloatArray, dt: float) -> FloatArray:
        """``u_1`` of the ``reference`` cold-start guess (the kite on the path, ``X`` its states) and fills
        the model's states of ``X`` in place."""
        return np.diff(X[:, 2]) / dt

    def check_config(self, config: ProblemSettings) -> None:
        """Check that ``config`` can carry the model (e.g. its integrator resolves the model's time
        constants); raises :class:`~kitempfc.errors.ConfigurationError` if not. The default accepts any."""
        return None

    def check_path(
        self,
        path: Path,
        kite: KiteParameters,
        config: ProblemSettings,
        *,
        wind: tuple[float, float] | None = None,
        reel_rate: float = 0.0,
        tether_length: float | None = None,
    ) -> None:
        """Check that the model can fly ``path`` (Assumption 4 with the model's turn authority).

        In ``wind`` [m/s] (default: the path's), at ``reel_rate`` [m/s] and ``tether_length`` [m]
        (default: the kite's). The default is the paper's check: a positive speed and a turn rate
        within :attr:`MPFCConfig.u_gamma_max` at the kinematic speed. Raises
        :class:`~kitempfc.errors.PathAssumptionError` if not.
        """
        path.check_admissibility(
            kite, path.wind if wind is None else wind, reel_rate, tether_length, u_gamma_max=config.u_gamma_max
        )

    @abc.abstractmethod
    def tracker(self, config: ProblemSettings) -> ModelTracker:
        """A fresh controller-side state of the model for a controller of ``config``."""


class _HeadingRateTracker(ModelTracker):
    def state(self, inputs: StepInputs) -> FloatArray:
        q = inputs.q
        return np.array([q[0], q[1], q[2], inputs.tau])

    def straight(self, inputs: StepInputs) -> float:
        return 0.0

    def from_heading_rate(self, u_gamma: float, inputs: StepInputs) -> float:
        return u_gamma


@dataclass(frozen=True)
class HeadingRateModel(PredictionModel):
    r"""The paper's kinematic kite: the input is the heading rate, :math:`\dot\gamma = u_\gamma`.

    The speed is the paper's law, full or sampled at the horizon start (:attr:`MPFCConfig.prediction`);
    the bound of the input is :attr:`MPFCConfig.u_gamma_max`.
    """

    @property
    def command_kind(self) -> InputKind:
        return InputKind.HEADING_RATE

    def input_bound(self, config: ProblemSettings) -> float:
        return config.u_gamma_max

    def xdot(self, x: Any, u: Any, p: ParameterView, config: ProblemSettings) -> Any:
        s = kinematic_speed(x, p, config)
        return ca.vertcat(dynamics(x[0:3], u[1], s), u[0])

    def tracker(self, config: ProblemSettings) -> ModelTracker:
        return _HeadingRateTracker()
