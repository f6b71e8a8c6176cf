"""Convergence vector field of problem (11): closed form vs NLP, Proposition 8 corrections, field controller."""

from __future__ import annotations

import importlib.util
import math
import pathlib
import sys
import time

import numpy as np
import pytest

import kitempfc as k
from kitempfc.control.field import (
    convergence_field,
    field_problem,
    metric,
    solve_field_problem,
)
from kitempfc.control.field_controller import FieldController
from kitempfc.errors import ConfigurationError, StateError
from kitempfc.experiments.field_check import printed_proposition8, reference_solution
from kitempfc.sim.simulate import Phase, simulate
from kitempfc.system.model import dynamics, speed
from kitempfc.system.paths import path_error

Q = (1000.0, 1000.0, 3.0)
QF = (500.0, 500.0, 150.0)
WIND = np.array([10.0, 0.0])
ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def path():
    return k.lemniscate()


@pytest.fixture(scope="module")
def verify_module():
    spec = importlib.util.spec_from_file_location("verify_field", ROOT / "benchmarks" / "verify_field.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["verify_field"] = mod  # dataclasses look the module up
    spec.loader.exec_module(mod)
    return mod


def _problem(path, q, tau, s=None):
    q = np.asarray(q, dtype=float)
    smp = path.sample(np.atleast_1d(tau))
    e = path_error(q, smp.q[0])
    sp = float(speed(q, WIND, 5.0, 100.0, 0.0)) if s is None else s
    return field_problem(e, smp.m[0], q[0], sp, Q, QF)


# ------------------------------------------------------------------ the data
def test_metric_gives_model_speed():
    rng = np.random.default_rng(3)
    q = np.stack([rng.uniform(0, 1.5, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-np.pi, np.pi, 50)])
    s = rng.uniform(0.1, 1.0, 50)
    qd = dynamics(q, np.zeros(50), s)
    S = metric(q[0])
    np.testing.assert_allclose(np.einsum("ki,kij,kj->k", qd.T, S, qd.T), s**2, rtol=1e-13)
    # the paper's S = diag(1, 1, 0) does not give the speed away from theta = 0
    assert np.max(np.abs(qd[0] ** 2 + qd[1] ** 2 - s**2)) > 0.1


def test_problem_data_definitions(path):
    pb = _problem(path, [0.6, 0.5, 1.0], 0.4)
    e, m = pb.e, pb.m
    Qf = np.array(QF)
    np.testing.assert_allclose(pb.h, [m @ (Qf * m), e @ (Qf * m)], rtol=1e-14)
    np.testing.assert_allclose(pb.g, [m @ (Qf * e), e @ (Qf * e)], rtol=1e-14)
    np.testing.assert_allclose(pb.P, pb.F.T @ np.diag(Qf) @ pb.F, rtol=1e-14)
    np.testing.assert_allclose(pb.H, pb.F.T @ metric(0.6) @ pb.F, rtol=1e-14)
    assert pb.c == pytest.approx(0.5 * e @ (np.array(Q) * e))


# ------------------------------------------------------- closed form vs NLP
@pytest.mark.slow
def test_closed_form_matches_ipopt_on_a_sample(verify_module):
    """The checks of benchmarks/verify_field.py on a small sample (120 points, 4 IPOPT starts)."""
    reports = verify_module.verify(points=120, seed=7, starts=4, progress=False, jobs=1)
    fails = [f for r in reports for f in r.failures]
    assert fails == []
    by = {r.name: r for r in reports}
    assert by["uniform"].exists > 10 and by["near"].exists == by["near"].n
    assert by["uniform"].cases.get("lambda>0", 0) > 0 and by["near"].cases.get("lambda=0", 0) > 0
    compared = sum(r.compared for r in reports)
    assert compared >= 0.9 * sum(r.exists for r in reports)
    assert max(r.max_dw for r in reports) < 1e-6 and max(r.max_dJ for r in reports) < 1e-6
    assert max(r.max_kkt for r in reports) < 1e-8
    assert by["on-path"].max_parallel < 1e-12


def test_kkt_and_cases_on_a_grid(path):
    th, ph = np.meshgrid(np.linspace(0.2, 0.9, 40), np.linspace(-1.0, 1.0, 40), indexing="ij")
    q = np.stack([th, ph, np.full_like(th, 1.0)], axis=-1)
    r = convergence_field(q, 0.5, path)
    assert r.v.shape == (40, 40, 3) and r.case.shape == (40, 40)
    ex = r.exists
    assert 0 < ex.sum() < ex.size
    assert np.nanmax(r.kkt_residual[ex]) < 1e-8
    assert np.all(np.isnan(r.v[~ex])) and np.all(r.case[~ex] == "none")
    # existence condition: s >= required speed
    np.testing.assert_array_equal(ex, r.speed >= r.required_speed)
    # the multiplier of (11b) is > 0 exactly in the "lambda>0" case
    assert np.all(r.lam[r.case == "lambda>0"] > 0) and np.all(r.lam[r.case == "lambda=0"] == 0)
    # (11b) holds: e^T Qf v <= -1/2 ||e||_Q^2
    e = r.error[ex]
    lhs = np.sum(np.array(QF) * e * r.v[ex], axis=1)
    assert np.all(lhs <= -0.5 * np.sum(np.array(Q) * e * e, axis=1) + 1e-9)


def test_existence_threshold_is_the_required_speed(path):
    q, tau = [0.75, 0.2, 2.0], 1.0
    base = _problem(path, q, tau)
    r = solve_field_problem(base, QF)
    s_req = float(r.required_speed)
    assert s_req > 0
    for factor, expected in ((1.001, True), (0.999, False)):
        pb = _problem(path, q, tau, s=factor * s_req)
        out = solve_field_problem(pb, QF)
        ref = reference_solution(pb, starts=8)
        assert bool(out.exists) is expected
        assert bool(ref.feasible[0]) is expected
        if expected:
            assert float(out.objective) == pytest.approx(float(ref.objective[0]), rel=1e-6)


def test_on_path_field_is_the_tangent(path):
    tau = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    smp = path.sample(tau)
    r = convergence_field(smp.q, tau, path)
    assert np.all(r.case == "on-path")
    s = r.speed
    ms = np.sqrt(smp.m[:, 0] ** 2 + np.cos(smp.q[:, 0]) ** 2 * smp.m[:, 1] ** 2)
    np.testing.assert_allclose(r.v, (s / ms)[:, None] * smp.m, rtol=1e-12)
    np.testing.assert_allclose(r.w[:, 1], 0.0)
    np.testing.assert_allclose(np.cos(r.heading - smp.q[:, 2]), 1.0, atol=1e-12)
    assert np.max(r.kkt_residual) < 1e-12


def test_heading_error_is_wrapped(path):
    q = np.array([0.6, 0.3, 1.0])
    r1 = convergence_field(q, 0.7, path)
    r2 = convergence_field(q + np.array([0, 0, 2 * np.pi]), 0.7, path)
    np.testing.assert_allclose(r1.w, r2.w, rtol=1e-12)
    assert abs(r1.error[2]) <= np.pi


def test_grid_200x200_is_fast(path):
    th, ph = np.meshgrid(np.linspace(0.1, 1.2, 200), np.linspace(-1.2, 1.2, 200), indexing="ij")
    q = np.stack([th, ph, np.zeros_like(th)], axis=-1)
    t0 = time.perf_counter()
    r = convergence_field(q, 0.3, path)
    assert time.perf_counter() - t0 < 10.0
    assert r.exists.shape == (200, 200)


def test_input_errors(path):
    with pytest.raises(StateError):
        convergence_field([1.6, 0.0, 0.0], 0.0, path)
    with pytest.raises(StateError):
        convergence_field([0.5, np.nan, 0.0], 0.0, path)
    with pytest.raises(StateError):
        convergence_field([0.5, 0.0], 0.0, path)
    with pytest.raises(ConfigurationError):
        convergence_field([0.5, 0.0, 0.0], 0.0, path, Q_f=(500, 0, 150))
    with pytest.raises(ConfigurationError):
        convergence_field([0.5, 0.0, 0.0], np.inf, path)
    with pytest.raises(ConfigurationError):
        convergence_field([0.5, 0.0, 0.0], 0.0, "lemniscate")


# --------------------------------------------------- printed Proposition 8
def _case_point(path, case):
    rng = np.random.default_rng(11)
    for _ in range(500):
        q = np.array([rng.uniform(0.3, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(-np.pi, np.pi)])
        tau = rng.uniform(0, 2 * np.pi)
        r = convergence_field(q, tau, path)
        if r.case == case:
            return _problem(path, q, tau), r
    raise AssertionError(f"no {case} point found")


def test_corrected_lambda_positive_formulas(path):
    pb, r = _case_point(path, "lambda>0")
    c = printed_proposition8(pb, Q)
    mu = float(r.mu)
    sigma = float(c["l"]) * mu + float(c["c"])
    lam_ok = (float(c["b2_ok"]) * mu**2 + float(c["b1_ok"]) * mu + float(c["b0_ok"])) / sigma
    w_ok = (c["alpha1_ok"] * mu + c["alpha0_ok"]) / sigma
    assert lam_ok == pytest.approx(float(r.lam), rel=1e-8)
    np.testing.assert_allclose(w_ok, r.w, rtol=1e-8)
    # mu is a root of the corrected quadratic
    quad = np.polyval(c["lambda_quadratic"], mu) / np.max(np.abs(c["lambda_quadratic"]) * np.array([mu**2, abs(mu), 1]))
    assert abs(quad) < 1e-9
    # the printed b1, b2 and alpha1 do not reproduce the solution
    lam_printed = (float(c["b2"]) * mu**2 + float(c["b1"]) * mu + float(c["b0"])) / sigma
    w_printed = (c["alpha1"] * mu + c["alpha0"]) / sigma
    assert abs(lam_printed - float(r.lam)) > 1e-3 * abs(float(r.lam))
    assert np.linalg.norm(w_printed - r.w) > 1e-3 * np.linalg.norm(r.w)


def test_lambda_zero_is_a_quartic(path):
    pb, r = _case_point(path, "lambda=0")
    c = printed_proposition8(pb, Q)
    mu = float(r.mu)
    powers = np.array([mu**4, abs(mu) ** 3, mu**2, abs(mu), 1.0])
    assert abs(np.polyval(c["quartic"], mu)) < 1e-9 * np.sum(np.abs(c["quartic"]) * powers)
    assert c["quartic"][0] != 0.0  # genuinely degree 4, not the printed quadratic P0
    # w = (beta1 mu + beta0) / sigma(mu) with sigma = det(P + I + 2 mu H) (these parts of Prop. 8 are right)
    A = pb.P + np.eye(2) + 2 * mu * pb.H
    np.testing.assert_allclose(np.linalg.solve(A, pb.h), r.w, rtol=1e-9)


# -------------------------------------------------------- field controller
def test_field_controller_follows_the_path(path):
    ctrl = FieldController(path)
    res = simulate(ctrl, [0.45, -0.3, 2.0], [Phase("nominal", path, 15.0)])
    pe = np.hypot(res.e[:, 0], res.e[:, 1])
    assert pe[0] > 0.05
    assert np.max(pe[-30:]) < 0.02
    assert np.all(np.isfinite(res.u))
    assert np.all(res.u[:, 0] >= 0) and np.all(np.abs(res.u[:, 1]) <= ctrl.config.u_gamma_max)


def test_field_controller_inputs_bounded_everywhere(path):
    ctrl = FieldController(path)
    rng = np.random.default_rng(5)
    for _ in range(40):
        q = np.array([rng.uniform(0, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-10, 10)])
        u = np.asarray(ctrl(q, rng.uniform(-5, 20), path=path, wind=WIND, tether_length=100.0, reel_rate=0.0))
        assert u.shape == (2,) and np.all(np.isfinite(u))
        assert u[0] >= 0 and abs(u[1]) <= ctrl.config.u_gamma_max


def test_field_controller_as_mpc_fallback(path):
    cfg = k.MPFCConfig()
    field = FieldController(path, config=cfg)
    mpc = k.MPFController(path, config=cfg, solver=k.IpoptOptions(max_iter=1), fallback=field)  # every solve fails
    q = np.array([0.5, 0.4, 1.0])
    res = mpc.step(q)
    assert not res.success and res.fallback == "vector-field"
    expected = field(q, res.tau, path=path, wind=WIND, tether_length=100.0, reel_rate=0.0)
    np.testing.assert_allclose(res.u, np.clip(expected, [0, -20], [np.inf, 20]))


# ------------------------------------------------------------ Proposition 6
def test_proposition6_pointwise_and_along_a_run():
    from kitempfc.experiments.field_study import proposition6_run

    run = proposition6_run(duration=0.4, heading_gain=40.0)
    assert np.all(run.exists)
    scale = 1e-9 * np.max(np.abs(run.bound))
    # the field itself satisfies (11b): e^T Qf v <= -1/2 ||e||_Q^2
    assert np.all(run.field_rate <= run.bound + scale)
    # at the start gamma = angle(v) and the rate bound is met with equality or better
    assert run.heading_mismatch[0] < 1e-10
    assert run.rate[0] <= run.bound[0] + scale
    # with heading feedback the bound holds along the run and V_T decreases
    assert np.all(run.rate <= run.bound + scale)
    assert run.V[-1] < 0.5 * run.V[0]
    assert np.min(run.integral_margin) > -1e-3 * run.V[0]


def test_proposition6_paper_law_loses_heading_consistency():
    """u_gamma = e3 v alone does not keep gamma = angle(v): the rate bound fails after a while."""
    from kitempfc.experiments.field_study import proposition6_run

    run = proposition6_run(duration=0.4, heading_gain=0.0)
    assert run.rate[0] <= run.bound[0] + 1e-9 * abs(run.bound[0])
    assert np.max(run.heading_mismatch) > 0.02
    assert np.max(run.rate - run.bound) > 0.01
    assert math.isfinite(run.V[-1])
