"""The virtual-point bound ``u_tau max|m|_S <= c s`` (``MPFCConfig.tau_speed_bound``): validation, value, aliasing."""

import math

import numpy as np
import pytest

import kitempfc as k
from kitempfc.errors import ConfigurationError

PATH = k.lemniscate(h=math.pi / 6, a=0.2)
Q0 = [0.8, 0.0, 1.5]
#: max|m|_S / min|m|_S of PATH (the smallest c the controller accepts), from a fine grid
RATIO = 2.2035


def _wind(deg: float) -> tuple[float, float]:
    return (10.0 * math.cos(math.radians(deg)), 10.0 * math.sin(math.radians(deg)))


def _metric_speed(path: k.Path) -> np.ndarray:
    g = path.grid(20000)
    return np.hypot(g.m[:, 0], g.m[:, 1] * np.cos(g.q[:, 0]))


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "x", True])
def test_bound_must_be_a_positive_number(bad):
    with pytest.raises(ConfigurationError, match="tau_speed_bound"):
        k.MPFCConfig(tau_speed_bound=bad)


def test_default_is_off_and_leaves_the_problem_unchanged():
    cfg = k.MPFCConfig()
    assert cfg.tau_speed_bound is None
    plain = k.OCP(cfg, PATH.family)
    bounded = k.OCP(cfg.replace(tau_speed_bound=4.0), PATH.family)
    assert plain.layout.tau_bound is None and plain.n_g == 4 * 11 + 2
    assert bounded.layout.tau_bound == plain.layout.size
    assert bounded.n_g == plain.n_g + 10  # one row per stage
    assert bounded.stage_rows == {"tau-bound": plain.n_g}


def test_controller_refuses_a_bound_the_path_cannot_keep():
    ratio = float(np.max(_metric_speed(PATH)) / np.min(_metric_speed(PATH)))
    assert ratio == pytest.approx(RATIO, abs=2e-3)
    with pytest.raises(ConfigurationError, match=r"max\|m\|_S / min\|m\|_S = 2\.20"):
        k.MPFController(PATH, config=k.MPFCConfig(tau_speed_bound=2.0))
    k.MPFController(PATH, config=k.MPFCConfig(tau_speed_bound=2.3))


def test_bound_value_is_c_s_over_max_path_speed():
    ctrl = k.MPFController(PATH, config=k.MPFCConfig(tau_speed_bound=4.0))
    m_max = float(np.max(_metric_speed(PATH)))
    assert ctrl.tau_rate_bound(0.5) == pytest.approx(4.0 * 0.5 / m_max, rel=1e-4)
    assert ctrl.tau_rate_bound(-0.2) == 0.0
    assert k.MPFController(PATH).tau_rate_bound(0.5) == math.inf


def test_every_planned_rate_respects_the_bound():
    ctrl = k.MPFController(PATH, config=k.MPFCConfig(tau_speed_bound=2.5))
    res = ctrl.step(Q0, wind=_wind(60.0))
    s0 = k.speed(Q0, _wind(60.0), ctrl.kite.glide_ratio, ctrl.kite.tether_length)
    bound = ctrl.tau_rate_bound(s0)
    assert res.success
    assert np.all(res.plan.u_pred[:, 0] <= bound + 1e-7)
    assert 0.0 < bound < 5.0


@pytest.mark.slow
def test_the_bound_removes_the_aliased_optimum_in_a_wind_60_degrees_off_the_path():
    # Without the bound the warm start locks the virtual point at a whole number of path periods
    # per sample (one or three, depending on the machine's rounding: asserted is at least one).
    runs = {}
    for c in (None, 4.0):
        ctrl = k.MPFController(PATH, config=k.MPFCConfig(tau_speed_bound=c))
        runs[c] = k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 8.0)], wind=lambda t: _wind(60.0))
    plain, bounded = runs[None], runs[4.0]
    laps_plain = (plain.tau[-1] - plain.tau[0]) / PATH.period
    laps_bounded = (bounded.tau[-1] - bounded.tau[0]) / PATH.period
    assert plain.u[:, 0].max() > 60.0  # 62.8 1/s = 1 period per 0.1 s sample
    assert laps_plain > 30.0
    assert bounded.u[:, 0].max() < 1.5
    assert laps_bounded < 1.0

    def rms(run):
        return float(np.sqrt(np.mean(np.sum(run.e[run.t >= 4.0, :2] ** 2, axis=1))))

    # the aliased plan leaves a large error; with the bound the kite settles beside its virtual
    # point where its speed vanishes (the path is not admissible in this wind: docs/ocp.md)
    assert rms(plain) > 2e-2
    assert rms(bounded) < 1e-3
    # the bound never binds on the nominal case: same closed loop in the wind along the path's axis
    same = {}
    for c in (None, 4.0):
        ctrl = k.MPFController(PATH, config=k.MPFCConfig(tau_speed_bound=c))
        run = k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 10.0)], wind=lambda t: _wind(0.0))
        same[c] = float(np.sqrt(np.mean(np.sum(run.e[run.t >= 2.0, :2] ** 2, axis=1))))
    assert same[4.0] == pytest.approx(same[None], rel=1e-6)
    assert same[None] < 1e-3


@pytest.mark.slow
def test_rti_and_ipopt_solve_with_the_bound():
    cfg = k.MPFCConfig(tau_speed_bound=4.0)
    for solver in (k.RTIOptions(), k.IpoptOptions()):
        ctrl = k.MPFController(PATH, config=cfg, solver=solver)
        s0 = k.speed(Q0, _wind(0.0), ctrl.kite.glide_ratio, ctrl.kite.tether_length)
        for _ in range(3):
            res = ctrl.step(Q0, wind=_wind(0.0))
            assert res.success
            assert np.all(res.plan.u_pred[:, 0] <= ctrl.tau_rate_bound(s0) + 1e-6)
