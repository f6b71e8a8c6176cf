"""The path supervisor (:class:`~kitempfc.control.wind_frame.WindFrameController` in the ground frame):
a custom check, fallbacks as a function of the path, a refused nominal path, the restore delay, and the
dynamic steering controller flying a wider figure of eight when its told turn authority is too small."""

import math

import numpy as np
import pytest

import kitempfc as k
from kitempfc.analysis.metrics import distance_series
from kitempfc.campaign.metrics import run_metrics
from kitempfc.control.types import StepEventKind
from kitempfc.control.wind_frame import ModelPathCheck, PathFrame, WindFrameController, WindFrameOptions
from kitempfc.errors import ConfigurationError, PathAssumptionError
from kitempfc.sim.realistic import FALLBACK_WIDTHS, RealisticSetup, build_loop, fallback_paths, run_setup

WIDE = k.lemniscate(h=math.pi / 6, a=0.2)
LOW = k.lemniscate(h=0.3, a=0.2)
GROUND = WindFrameOptions(frame=PathFrame.GROUND)
Q = [0.6, 0.0, 1.5]


def test_the_nominal_path_is_restored_only_after_it_has_passed_for_restore_after():
    ctrl = WindFrameController(
        k.MPFController(WIDE), WindFrameOptions(frame=PathFrame.GROUND, restore_after=0.3), fallback_paths=(LOW,)
    )
    first = ctrl.step(Q, wind=(10.0, 0.0), reel_rate=6.0)  # s < 0 on the upper part of h = pi/6
    assert [e.kind for e in first.events] == [StepEventKind.PATH_INADMISSIBLE, StepEventKind.FALLBACK_PATH]
    assert first.path is LOW  # in the ground frame the step says which path it followed
    held = [ctrl.step(Q, wind=(10.0, 0.0), reel_rate=0.0) for _ in range(2)]
    assert [r.events for r in held] == [(), ()] and ctrl.active_path is LOW
    back = ctrl.step(Q, wind=(10.0, 0.0), reel_rate=0.0)  # the third step in a row it passes: 0.3 s
    assert [e.kind for e in back.events] == [StepEventKind.PATH_RESTORED]
    assert ctrl.active_path is WIDE and back.path is None
    # a failing step in between starts the count again
    ctrl.step(Q, wind=(10.0, 0.0), reel_rate=6.0)
    ctrl.step(Q, wind=(10.0, 0.0), reel_rate=0.0)
    ctrl.step(Q, wind=(10.0, 0.0), reel_rate=6.0)
    ctrl.step(Q, wind=(10.0, 0.0), reel_rate=0.0)
    assert ctrl.active_path is LOW


def test_a_custom_check_and_the_fallbacks_of_each_nominal_path():
    asked = []

    def weak(path, wind, reel_rate, tether_length):
        if math.hypot(*wind) < 8.0 and path is not LOW:
            raise PathAssumptionError(f"{path!r} needs 8 m/s, got {math.hypot(*wind):g}", assumption=4, tau=0.0)

    def fallbacks(nominal):
        asked.append(nominal)
        return (LOW,)

    ctrl = WindFrameController(k.MPFController(WIDE), GROUND, fallback_paths=fallbacks, check=weak)
    assert asked == []  # built on demand
    strong = ctrl.step(Q, wind=(10.0, 0.0))
    assert strong.events == () and strong.path is None
    res = ctrl.step(Q, wind=(7.0, 0.0))
    assert [e.kind for e in res.events] == [StepEventKind.PATH_INADMISSIBLE, StepEventKind.FALLBACK_PATH]
    assert "needs 8 m/s, got 7" in res.events[0].message
    assert res.path is LOW and asked == [WIDE]
    assert ctrl.fallback_paths == (LOW,)
    with pytest.raises(ConfigurationError, match="check must be a PathCheck"):
        WindFrameController(k.MPFController(WIDE), check=3)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="path must be a Path of the controller's family"):
        WindFrameController(k.MPFController(WIDE), path=k.circle())


def test_a_path_the_controller_refuses_is_flown_on_its_fallback():
    steep = k.lemniscate(a=0.02, u_gamma_max=1e6)  # admissible for its own (huge) bound only
    ctrl = WindFrameController(k.MPFController(WIDE), GROUND, fallback_paths=(LOW,))
    ctrl.set_path(steep)
    assert ctrl.path is steep and ctrl.active_path is LOW
    plain = WindFrameController(k.MPFController(WIDE), GROUND)
    with pytest.raises(PathAssumptionError):
        plain.set_path(steep)  # no fallback: the controller's refusal is raised


def test_fallbacks_of_the_realistic_figure_of_eight_are_wider_and_pass_with_a_told_gain_20_percent_low():
    loop = build_loop(RealisticSetup(turn_gain_error=-0.2, duration=10.0))
    nominal = loop.phases[0].path
    wider = fallback_paths(nominal)
    assert [p.parameters["a"] / nominal.parameters["a"] for p in wider] == pytest.approx(FALLBACK_WIDTHS)
    assert all(p.parameters["h"] == nominal.parameters["h"] for p in wider)
    check = ModelPathCheck(loop.config.model, loop.controller.kite, loop.config)
    with pytest.raises(PathAssumptionError, match=r"beyond delta_max = 0\.35"):
        check(nominal, nominal.wind, 0.0, 300.0)
    check(wider[0], nominal.wind, 0.0, 300.0)
    assert loop.controller.path is nominal and loop.controller.active_path.parameters == wider[0].parameters
    # with the true gain the nominal path is flown
    base = build_loop(RealisticSetup(duration=10.0))
    assert base.controller.active_path is base.phases[0].path


def test_the_dynamic_controller_flies_the_fallback_instead_of_refusing_the_set_up():
    run = run_setup(RealisticSetup(turn_gain_error=-0.2, duration=10.0))
    assert run.fallback_path.shape == run.t.shape and np.all(run.fallback_path == 0)
    assert run.fallback_paths[0].parameters["a"] == pytest.approx(FALLBACK_WIDTHS[0] * -0.10)
    assert run.events[0][0] == 0.0 and run.events[0][1].kind is StepEventKind.PATH_INADMISSIBLE
    # distances are to the path flown: near the wider path, far from the nominal one at the lobes
    d = distance_series(run)
    assert float(np.max(d[run.t >= 5.0])) < 0.05
    m = run_metrics(run, u_gamma_max=0.35)
    assert m["fallback_path_share"] == 1.0
    assert np.all(np.isfinite(run.u[run.sampled])) and np.all(np.abs(run.u[run.sampled, 1]) <= 0.35 + 1e-9)
