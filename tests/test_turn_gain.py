"""The dynamic steering controller's online turn-gain estimate: its configuration, its off switch and,
in the realistic loop, an estimate near the true gain when the controller is told one 20 % off."""

import numpy as np
import pytest

import kitempfc as k
from kitempfc.errors import ConfigurationError
from kitempfc.ocp import DynamicSteeringModel
from kitempfc.sim.realistic import RealisticSetup, build_loop, fly


def _fly(setup: RealisticSetup) -> tuple[float, k.SimulationResult]:
    """The run of ``setup`` and the controller's turn-gain estimate at its end [rad/m]."""
    loop = build_loop(setup)
    run = fly(loop)
    return loop.controller.controller.model_parameters["turn_gain"], run


def test_the_memory_is_checked_and_zero_keeps_the_told_gain():
    with pytest.raises(ConfigurationError, match="turn_gain_adaptation must be >= 0"):
        DynamicSteeringModel(turn_gain_adaptation=-1.0)
    with pytest.raises(ConfigurationError, match="turn_gain_memory must be in"):
        RealisticSetup(turn_gain_memory=5000.0)
    model = DynamicSteeringModel(turn_gain=0.2)
    tracker = model.tracker(k.MPFCConfig(model=model, terminal_decrease=False, terminal_progress=False))
    assert tracker.parameters()["turn_gain"] == 0.2


@pytest.mark.parametrize(("error", "low", "high"), [(0.2, 0.74, 0.92), (-0.2, 1.10, 1.36)])
def test_a_gain_told_20_percent_off_is_estimated_near_the_truth(error, low, high):
    # the truth is 1 / (1 + error) of the told gain: 0.83 and 1.25; the point mass's best gain of the
    # model's class is about 0.97 of the identified one, so the bands are about +-10 % around it
    setup = RealisticSetup(turn_gain_error=error, duration=25.0)
    told = (1.0 + error) * DynamicSteeringModel().turn_gain
    gain, run = _fly(setup)
    assert low <= gain / told <= high
    sampled = run.sampled
    assert np.all(np.isfinite(run.u[sampled])) and np.all(np.abs(run.u[sampled, 1]) <= 0.35 + 1e-9)
    assert float(np.min(run.q[:, 0])) > 0.3  # in the air, the commands within the actuator's range
    fixed, _ = _fly(setup.replace(turn_gain_memory=0.0, duration=2.0))
    assert fixed == pytest.approx(told, rel=1e-12)
