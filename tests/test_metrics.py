"""Metrics: the convergence rule with its dwell, the progress flags, the summary tables.

Closed-loop cases that the error-only rule called converged:

* wind 60 degrees off the path axis: the virtual point jumps three path periods per sample;
* calm wind: the kite cannot move (s = 0) and the virtual point stands still next to it.
"""

import csv
import math
import subprocess
import sys

import numpy as np
import pytest

import kitempfc as k
from kitempfc.analysis.metrics import (
    ALIAS_RATIO,
    DEFAULT_DWELL,
    STALL_RATIO,
    compute_metrics,
    path_arc_length,
    position_error,
    progress_check,
    time_to_converge,
)
from kitempfc.analysis.report import write_summary
from kitempfc.errors import ConfigurationError
from kitempfc.sim.simulate import Phase, SimulationResult

DT = 0.1


# ----------------------------------------------------------------- convergence rule
def test_known_convergence_time_is_returned_exactly():
    t = 5.0 + np.arange(100) * DT  # a phase starting at 5 s: times are relative to its start
    err = np.full(100, 0.05)
    err[10:20] = 0.001  # a dip below the tolerance that does not last
    err[37:] = 0.002  # below from sample 37 to the end
    assert time_to_converge(t, err, 0.01) == t[37] - t[0]
    assert time_to_converge(t, err, 0.01) == pytest.approx(3.7, abs=1e-12)
    # an error exactly at the tolerance is not below it; a nan is never below it
    err[37] = 0.01
    assert time_to_converge(t, err, 0.01) == pytest.approx(3.8, abs=1e-12)
    err[60] = math.nan
    assert time_to_converge(t, err, 0.01) == pytest.approx(6.1, abs=1e-12)


def test_below_tolerance_only_in_the_last_second_is_not_converged():
    t = np.arange(300) * DT
    err = np.full(300, 0.05)
    err[-10:] = 0.001  # the last second: t = 29.0 ... 29.9 s
    assert DEFAULT_DWELL == 2.0
    assert math.isnan(time_to_converge(t, err))
    assert time_to_converge(t, err, dwell=0.9) == pytest.approx(29.0)
    assert math.isnan(time_to_converge(t, err, dwell=0.95))
    # held exactly for the dwell: converged
    err[-21:] = 0.001
    assert time_to_converge(t, err, dwell=2.0) == pytest.approx(27.9)


@pytest.mark.parametrize("dwell", [-1.0, math.nan, math.inf, "two"])
def test_dwell_is_validated(dwell):
    t = np.arange(10) * DT
    with pytest.raises(ConfigurationError, match=r"dwell must be a finite number of seconds >= 0.*got") as info:
        time_to_converge(t, np.zeros(10), dwell=dwell)
    assert repr(dwell) in str(info.value)


def test_tolerance_and_lengths_are_validated():
    t = np.arange(10) * DT
    with pytest.raises(ConfigurationError, match=r"tol must be a finite number > 0 \(in rad\), got 0.0"):
        time_to_converge(t, np.zeros(10), tol=0.0)
    with pytest.raises(ConfigurationError, match="same length, got 10 and 9"):
        time_to_converge(t, np.zeros(9))


# ------------------------------------------------------------ progress, synthetically
def _synthetic(path, tau, s, *, err=0.001, name="synthetic"):
    """A SimulationResult whose kite sits ``err`` off ``q_ref(tau)``, flying at speed ``s``."""
    n = tau.size
    ref = path.sample(tau).q
    q = ref + np.array([err, 0.0, 0.0])
    e = q - ref
    u = np.column_stack([np.append(np.diff(tau) / DT, 0.0), np.zeros(n)])
    return SimulationResult(
        t=np.arange(n) * DT,
        q=q,
        tau=tau,
        u=u,
        e=e,
        L=np.full(n, 100.0),
        z=np.zeros(n),
        s=np.broadcast_to(np.asarray(s, dtype=float), (n,)).copy(),
        phase=np.zeros(n, dtype=np.int64),
        success=np.ones(n, dtype=bool),
        iterations=np.ones(n, dtype=np.int64),
        solve_time=np.full(n, 1e-3),
        status=("ok",) * n,
        fallback=("",) * n,
        terminal_6d=np.zeros(n),
        terminal_6e=np.zeros(n),
        phases=(Phase("p", path, n * DT),),
        wall_time=1.0,
        name=name,
    )


@pytest.fixture(scope="module")
def circle():
    return k.circle(theta0=0.5, radius=0.15)


def test_arc_length_against_a_polyline(circle):
    tau = np.linspace(0.0, circle.period, 200001)
    q = circle.sample(tau).q
    mid = 0.5 * (q[1:, 0] + q[:-1, 0])
    chords = np.hypot(np.diff(q[:, 0]), np.diff(q[:, 1]) * np.cos(mid))
    lap = float(np.sum(chords))
    half = float(np.sum(chords[: tau.size // 2]))  # tau from 0 to period / 2
    S = path_arc_length(circle, np.array([0.0, circle.period, 2.5 * circle.period, -circle.period]))
    assert S[0] == 0.0
    assert S[1] == pytest.approx(lap, rel=1e-6)
    assert S[2] == pytest.approx(2 * lap + half, rel=1e-6)
    assert S[3] == pytest.approx(-lap, rel=1e-6)
    assert half != pytest.approx(lap / 2, rel=1e-3)  # the metric speed varies along the circle


def test_flags_on_synthetic_runs(circle):
    n = 200
    lap = float(path_arc_length(circle, np.array([circle.period]))[0])
    rate = circle.period / 9.9  # 1/s: one lap over the flag window (the second half, 9.9 s)
    speed = rate * lap / circle.period  # the kite's mean speed when it keeps pace with the virtual point
    follow = _synthetic(circle, rate * DT * np.arange(n), speed)
    p = progress_check(follow)
    assert p.ratio == pytest.approx(1.0, abs=1e-6)
    assert not p.stalled and not p.aliasing
    assert p.window == pytest.approx(9.9)
    m = compute_metrics(follow)
    assert m.converge_time == 0.0 and m.rms_after_convergence == pytest.approx(0.001)

    # three periods per sample on top of the kite's pace
    jump = _synthetic(circle, (rate * DT + 3 * circle.period) * np.arange(n), speed)
    p = progress_check(jump)
    assert p.aliasing and not p.stalled
    assert p.ratio == pytest.approx(1.0 + 3 * lap / (speed * DT), rel=0.01)
    m = compute_metrics(jump)
    assert m.aliasing and math.isnan(m.converge_time) and math.isnan(m.rms_after_convergence)

    # the kite flies, the virtual point stands still (its error stays small only in this fake series)
    still = _synthetic(circle, np.full(n, 1.0), speed)
    p = progress_check(still)
    assert p.stalled and p.ratio == 0.0
    # neither moves
    parked = _synthetic(circle, np.full(n, 1.0), 0.0)
    p = progress_check(parked)
    assert p.stalled and not p.aliasing and math.isnan(p.ratio)
    assert p.path_progress == 0.0 and p.kite_travel == 0.0

    # on either side of the thresholds: the kite's speed sets the ratio
    tau = rate * DT * np.arange(n)
    for ratio, stalled, aliasing in (
        (0.98 * STALL_RATIO, True, False),
        (1.02 * STALL_RATIO, False, False),
        (0.98 * ALIAS_RATIO, False, False),
        (1.02 * ALIAS_RATIO, False, True),
    ):
        p = progress_check(_synthetic(circle, tau, speed / ratio))
        assert p.ratio == pytest.approx(ratio, rel=1e-6)
        assert (p.stalled, p.aliasing) == (stalled, aliasing)
    with pytest.raises(ConfigurationError, match="stall_ratio must be < alias_ratio"):
        progress_check(follow, stall_ratio=2.0, alias_ratio=1.5)


# ---------------------------------------------------------------- closed loops
@pytest.fixture(scope="module")
def scenario():
    return k.get_scenario("nominal")


@pytest.fixture(scope="module")
def oblique_wind(scenario):
    ctrl = k.MPFController(scenario.phases[0].path, scenario.kite, scenario.config)
    wind = k.ConstantWind(speed=10.0, direction=math.radians(60.0))
    return k.simulate(ctrl, scenario.q0, scenario.phases, wind=wind, duration=60.0)


def test_wind_60_degrees_off_axis_is_aliasing_not_converged(oblique_wind):
    # The optimum the warm start locks into laps the path a whole number of periods per sample;
    # which number (one or three have been seen) depends on the machine's rounding, so only the
    # aliasing itself is asserted: at least one period per sample, in whole periods.
    res = oblique_wind
    half = res.t >= 30.0
    u_tau = np.median(res.u[half, 0])
    assert u_tau >= 2 * math.pi / DT - 0.5  # 62.8 1/s: one period per sample
    jumps = np.diff(res.tau[half])
    periods = np.round(jumps / (2 * math.pi))
    assert np.median(periods) >= 1
    assert np.median(np.abs(jumps - 2 * math.pi * periods)) < 0.05
    m = compute_metrics(res)
    assert m.aliasing and not m.stalled
    prog = progress_check(res)
    assert prog.path_progress > 100 * ALIAS_RATIO * prog.kite_travel
    assert math.isnan(m.converge_time)
    assert math.isnan(m.rms_after_convergence) and math.isnan(m.max_after_convergence)
    # the flag alone suffices: without a dwell it is still not converged
    assert math.isnan(compute_metrics(res, dwell=0.0).converge_time)


@pytest.fixture(scope="module")
def calm(scenario):
    path = scenario.phases[0].path
    ctrl = k.MPFController(path, scenario.kite, scenario.config)
    q0 = path.reference(1.0) + np.array([0.004, 0.003, 1.0])  # on the path, heading 1 rad off
    return k.simulate(ctrl, q0, scenario.phases, wind=k.ConstantWind(speed=0.0), duration=30.0)


def test_parked_kite_in_calm_wind_is_stalled_not_converged(calm):
    res = calm
    assert np.all(res.s == 0.0)  # no wind, no reeling: the kite cannot move
    assert np.all(res.q[:, :2] == res.q[0, :2])  # position unchanged; only the heading turns
    pos = position_error(res)
    assert time_to_converge(res.t, pos) == pytest.approx(0.2)  # the error alone says "converged at 0.2 s"
    m = compute_metrics(res)
    # the virtual point has slid to the kite's projection onto the path and stays there
    assert pos[-1] == pytest.approx(m.distance_final, rel=0.01)
    assert pos[-1] == pytest.approx(3.2e-3, abs=1e-4)
    assert m.stalled and not m.aliasing
    assert m.path_progress == pytest.approx(0.0, abs=1e-9) and m.kite_travel == 0.0
    assert math.isnan(m.progress_ratio)
    assert math.isnan(m.converge_time) and math.isnan(m.rms_after_convergence)


def test_run_ending_right_after_convergence_is_not_converged(scenario):
    # the nominal loop converges at 0.8 s; a 1.5 s run holds the tolerance for 0.6 s only
    res = scenario.run(duration=1.5)
    assert math.isnan(compute_metrics(res).converge_time)
    assert math.isnan(compute_metrics(res, dwell=0.65).converge_time)
    m = compute_metrics(res, dwell=0.6)
    assert m.converge_time == pytest.approx(0.8)
    with pytest.raises(ConfigurationError, match=r"dwell .* got -0.5"):
        compute_metrics(res, dwell=-0.5)


def test_summary_shows_flags_and_not_converged(calm, tmp_path):
    m = compute_metrics(calm)
    write_summary([m], tmp_path)
    with open(tmp_path / "summary.csv") as fh:
        row = next(csv.DictReader(fh))
    assert row["stalled"] == "1" and row["aliasing"] == "0"
    assert row["converge_time"] == "nan" and row["dwell"] == "2.0"
    md = (tmp_path / "summary.md").read_text()
    header, _, line = md.splitlines()[:3]
    keys = [c.strip() for c in header.strip("|").split("|")]
    vals = [c.strip() for c in line.strip("|").split("|")]
    cells = dict(zip(keys, vals, strict=True))
    assert cells["stalled"] == "**yes**" and cells["aliasing"] == "no"
    assert cells["converge [s]"] == "never"
    assert cells["virtual point / kite travel"] == "-"
    assert "for at least 2 s" in md


def test_metrics_report_and_study_do_not_import_matplotlib():
    code = (
        "import sys, kitempfc, kitempfc.analysis.metrics, kitempfc.analysis.report, kitempfc.experiments.study\n"
        "import kitempfc.experiments.field_study, kitempfc.experiments.study_summary\n"
        "sys.exit(int('matplotlib' in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_import_kitempfc_loads_neither_matplotlib_nor_tqdm():
    code = "import sys, kitempfc\nprint(sorted(m for m in ('matplotlib', 'tqdm') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.strip() == "[]"


def test_plotting_never_switches_the_matplotlib_back_end(tmp_path):
    code = (
        "import matplotlib\nmatplotlib.use('svg')\nimport kitempfc as k\nfrom kitempfc.analysis import plotting\n"
        "res = k.run_scenario('nominal', duration=1.0)\n"
        f"plotting.save(plotting.plot_flight(res), {str(tmp_path / 'f.png')!r})\n"
        "import sys\nprint(matplotlib.get_backend(), 'matplotlib.pyplot' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.split() == ["svg", "False"]
    assert (tmp_path / "f.png").stat().st_size > 1000


# ----------------------------------------------------------------- metres, crash, power and energy
def test_metres_crash_and_energy_from_a_hand_made_run():
    import dataclasses

    path = k.lemniscate()
    res = k.simulate(k.MPFController(path), (0.8, 0.0, 1.5), [Phase("out", path, 3.0), Phase("in", path, 2.0)])
    n = res.t.size
    power = np.where(res.phase == 0, 2000.0, -500.0)  # W: 3 s reel-out at 2 kW, 2 s reel-in at -0.5 kW
    force = np.full(n, 4000.0)
    q = res.q.copy()
    q[7, 0] = 0.04  # one sample below the crash elevation
    made = dataclasses.replace(res, tether_force=force, power=power, q=q)
    m = compute_metrics(made)
    assert m.tether_force_mean == 4000.0
    assert m.energy == pytest.approx((3.0 * 2000.0 - 2.0 * 500.0), rel=1e-12)
    assert m.energy_per_cycle == pytest.approx(m.energy, rel=1e-12)  # one whole cycle of 5 s
    assert m.power_mean == pytest.approx(m.energy / 5.0, rel=1e-12)
    assert m.crashed and m.min_elevation == pytest.approx(0.04)
    plain = compute_metrics(res)
    assert not plain.crashed and math.isnan(plain.energy) and math.isnan(plain.tether_force_mean)


def test_errors_in_metres_are_the_radian_errors_times_the_tether_length():
    path = k.lemniscate()
    res = k.simulate(k.MPFController(path), (0.8, 0.0, 1.5), [Phase("fly", path, 12.0)], tether_length=300.0)
    m = compute_metrics(res)
    assert 0.0 < m.converge_time < 5.0  # slower at 300 m than at the default length
    assert m.rms_after_convergence_m == pytest.approx(300.0 * m.rms_after_convergence, rel=1e-12)
    assert m.max_after_convergence_m == pytest.approx(300.0 * m.max_after_convergence, rel=1e-12)
    assert 0 < m.rms_distance_after_convergence <= m.rms_after_convergence * (1 + 1e-9)
    assert m.rms_distance_after_convergence_m == pytest.approx(300.0 * m.rms_distance_after_convergence, rel=1e-12)


def test_distance_metrics_need_no_reference_point():
    import dataclasses

    path = k.lemniscate()
    res = k.simulate(k.MPFController(path), (0.8, 0.0, 1.5), [Phase("fly", path, 12.0)])
    m = compute_metrics(res)
    assert m.distance_converge_time <= m.converge_time + 1e-9  # the distance is at most the error
    # a reference point that stands still: the error never converges, the distance metrics do not change
    frozen = dataclasses.replace(res, tau=np.zeros_like(res.tau), e=res.e * 0 + 0.5)
    f = compute_metrics(frozen)
    assert math.isnan(f.converge_time)
    assert f.distance_converge_time == m.distance_converge_time
    assert f.rms_distance_late == m.rms_distance_late
    late = res.t >= 6.0 - 1e-9
    from kitempfc.analysis.metrics import distance_series

    assert m.rms_distance_late == pytest.approx(float(np.sqrt(np.mean(distance_series(res)[late] ** 2))), rel=1e-12)
