"""The path flown in the wind frame (:mod:`kitempfc.control.wind_frame`): accuracy, re-check, events, fallback."""

import math

import numpy as np
import pytest

import kitempfc as k
from kitempfc.control.types import StepEventKind
from kitempfc.control.wind_frame import PathFrame, WindFrameController, WindFrameOptions
from kitempfc.errors import ConfigurationError, StateError
from kitempfc.sim.components import PassThroughEstimator

H = math.pi / 6
SMALL = k.lemniscate(h=H, a=0.1)  # narrow enough to stay in Q when turned by 60 degrees
WIDE = k.lemniscate(h=H, a=0.2)  # the paper's: turned by 60 degrees it spans phi up to 1.85 rad
CFG = k.MPFCConfig(tau_speed_bound=4.0)  # no aliased optima in the ground frame's off-axis wind


def _wind(deg: float, speed: float = 10.0) -> tuple[float, float]:
    return (speed * math.cos(math.radians(deg)), speed * math.sin(math.radians(deg)))


def _fly(frame: PathFrame, deg: float, path: k.Path = SMALL, *, fallback=(), duration=12.0, reel_rate=0.0):
    inner = k.MPFController(path, config=CFG)
    ctrl = WindFrameController(inner, WindFrameOptions(frame=frame), fallback_paths=fallback)
    # the same start relative to the path in the frame flown
    phi0 = math.radians(deg) if frame is PathFrame.WIND else 0.0
    events = []
    run = k.simulate(
        ctrl,
        [0.8, phi0, 1.5],
        [k.Phase("fly", path, duration, reel_rate=reel_rate)],
        wind=lambda t: _wind(deg),
        estimator=PassThroughEstimator(),
        on_step=lambda rec: events.extend(rec.result.events),
    )
    after = run.t >= 5.0
    rms = float(np.sqrt(np.mean(np.sum(run.e[after, :2] ** 2, axis=1))))
    laps = (run.tau[-1] - run.tau[0]) / path.period
    return run, rms, laps, events


@pytest.fixture(scope="module")
def reference():
    _, rms, laps, events = _fly(PathFrame.WIND, 0.0)
    assert events == []
    return rms, laps


@pytest.mark.parametrize("deg", [30.0, 60.0])
def test_wind_frame_flies_with_the_accuracy_of_the_wind_along_the_axis(reference, deg):
    rms0, laps0 = reference
    run, rms, laps, events = _fly(PathFrame.WIND, deg)
    assert events == []
    assert rms == pytest.approx(rms0, rel=0.10)
    assert laps == pytest.approx(laps0, rel=0.02)
    assert 4e-4 < rms0 < 5e-3
    # the kite is where the turned path is: its mean azimuth is the wind direction
    assert float(np.mean(run.q[run.t >= 5.0, 1])) == pytest.approx(math.radians(deg), abs=0.05)


def test_ground_frame_does_not(reference):
    rms0, laps0 = reference
    _, rms30, laps30, events30 = _fly(PathFrame.GROUND, 30.0)
    assert events30 == []
    assert rms30 > 2.0 * rms0
    assert laps30 < 0.9 * laps0
    # at 60 degrees the path is not admissible in the ground frame (the kite's speed s <= 0 on the
    # upwind side): the re-check reports it, and the kite stalls where its speed vanishes
    _, _, laps60, events60 = _fly(PathFrame.GROUND, 60.0)
    kinds = [e.kind for e in events60]
    assert kinds == [StepEventKind.PATH_INADMISSIBLE, StepEventKind.NO_ADMISSIBLE_PATH]
    assert "Assumption 4" in events60[0].message
    assert laps60 < 0.3 * laps0


def test_wide_path_turned_by_the_wind_leaves_q_and_the_fallback_keeps_the_kite_inside():
    run, rms, _, events = _fly(PathFrame.WIND, 60.0, WIDE, fallback=(SMALL,), duration=8.0)
    kinds = [e.kind for e in events]
    assert kinds == [StepEventKind.PATH_INADMISSIBLE, StepEventKind.FALLBACK_PATH]
    assert "Assumption 3" in events[0].message and "wind frame" in events[0].message
    assert float(np.max(np.abs(run.q[:, 1]))) < math.pi / 2 - 0.05
    assert rms < 1e-2


def test_reel_rate_too_high_for_the_wind_switches_to_the_lowered_path_and_back():
    low = k.lemniscate(h=0.3, a=0.2)
    ctrl = WindFrameController(k.MPFController(WIDE), fallback_paths=(low,))
    q = [0.6, 0.0, 1.5]
    first = ctrl.step(q, wind=(10.0, 0.0), reel_rate=6.0)  # s < 0 on the upper part of h = pi/6
    assert [e.kind for e in first.events] == [StepEventKind.PATH_INADMISSIBLE, StepEventKind.FALLBACK_PATH]
    assert "not positive" in first.events[0].message
    assert ctrl.active_path is low and ctrl.path is WIDE
    again = ctrl.step(q, wind=(10.0, 0.0), reel_rate=6.0)
    assert again.events == ()  # reported once, on the change
    back = ctrl.step(q, wind=(10.0, 0.0), reel_rate=0.0)
    assert [e.kind for e in back.events] == [StepEventKind.PATH_RESTORED]
    assert ctrl.active_path is WIDE
    # a reel rate at which no path is admissible: reported, the path followed kept
    none = ctrl.step(q, wind=(10.0, 0.0), reel_rate=8.0)
    assert [e.kind for e in none.events] == [StepEventKind.PATH_INADMISSIBLE, StepEventKind.NO_ADMISSIBLE_PATH]
    assert none.success and np.all(np.isfinite(none.u))
    # a reset flies the path again and reports afresh
    ctrl.step(q, wind=(10.0, 0.0), reel_rate=6.0)
    assert ctrl.active_path is low
    ctrl.reset()
    assert ctrl.active_path is WIDE and ctrl.wind_direction is None
    after = ctrl.step(q, wind=(10.0, 0.0), reel_rate=6.0)
    assert [e.kind for e in after.events] == [StepEventKind.PATH_INADMISSIBLE, StepEventKind.FALLBACK_PATH]


def test_prediction_is_mapped_back_and_the_heading_unchanged():
    psi = math.radians(40.0)
    wrapped = WindFrameController(k.MPFController(WIDE))
    plain = k.MPFController(WIDE)
    q = np.array([0.7, psi + 0.1, 1.2])
    res = wrapped.step(q, wind=_wind(40.0))
    ref = plain.step([0.7, 0.1, 1.2], wind=(10.0, 0.0))
    assert wrapped.wind_direction == pytest.approx(psi)
    np.testing.assert_allclose(res.plan.x_pred[:, 1] - psi, ref.plan.x_pred[:, 1], atol=1e-9)
    np.testing.assert_allclose(res.plan.x_pred[:, [0, 2, 3]], ref.plan.x_pred[:, [0, 2, 3]], atol=1e-9)
    np.testing.assert_allclose(res.u, ref.u, atol=1e-9)
    np.testing.assert_allclose(res.error, ref.error, atol=1e-12)
    assert res.plan.x_pred[0, 1] == pytest.approx(q[1])


def test_direction_filter_and_ground_frame():
    ctrl = WindFrameController(k.MPFController(WIDE), WindFrameOptions(direction_time_constant=1.0))
    ctrl.step([0.7, 0.0, 1.2], wind=(10.0, 0.0))
    ctrl.step([0.7, 0.0, 1.2], wind=_wind(20.0))
    alpha = -math.expm1(-0.1 / 1.0)
    assert ctrl.wind_direction == pytest.approx(alpha * math.radians(20.0))
    ground = WindFrameController(k.MPFController(WIDE), WindFrameOptions(frame=PathFrame.GROUND))
    ground.step([0.7, 0.0, 1.2], wind=_wind(20.0))
    assert ground.wind_direction == 0.0


def test_bad_input():
    inner = k.MPFController(WIDE)
    with pytest.raises(ConfigurationError, match="frame must be a kitempfc PathFrame"):
        WindFrameOptions(frame="wind")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="speed_resolution"):
        WindFrameOptions(speed_resolution=0.0)
    with pytest.raises(ConfigurationError, match="direction_time_constant"):
        WindFrameOptions(direction_time_constant=-1.0)
    with pytest.raises(ConfigurationError, match="fallback_paths"):
        WindFrameController(inner, fallback_paths=SMALL)  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="family 'lemniscate'"):
        WindFrameController(inner, fallback_paths=(k.circle(),))
    with pytest.raises(ConfigurationError, match="MPFController"):
        WindFrameController(object())  # type: ignore[arg-type]
    ctrl = WindFrameController(inner)
    with pytest.raises(StateError, match="outside the wind frame's Q"):
        ctrl.step([0.7, -1.0, 0.0], wind=_wind(60.0))
    with pytest.raises(ConfigurationError, match="wind"):
        ctrl.step([0.7, 0.0, 0.0], wind=(math.nan, 0.0))
