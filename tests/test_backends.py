"""Solver back ends: agreement of the converged ones, RTI behaviour, compiled-code cache, fallbacks."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

import kitempfc as k
from kitempfc._build.codegen import BufferedFunction, compile_functions
from kitempfc.errors import ConfigurationError
from kitempfc.ocp import OCP
from kitempfc.sim.simulate import Phase, simulate
from kitempfc.solvers import BACKENDS, IpoptBackend, RTIBackend, SQPBackend, make_backend

Q0 = (0.8, 0.0, 1.5)


def _warm_problems(config: k.MPFCConfig, steps: tuple[int, ...]) -> list[tuple]:
    """(w0, p, lam_x0, lam_g0) the controller hands to the back end at the given steps (IPOPT closed loop)."""
    ctrl = k.MPFController(k.lemniscate(), config=config, solver=k.IpoptOptions())
    seen: list[tuple] = []
    solve = ctrl.backend.solve

    def spy(w0, p, lam_x0, lam_g0):
        if lam_x0 is not None:
            seen.append((w0.copy(), p.copy(), lam_x0.copy(), lam_g0.copy()))
        return solve(w0, p, lam_x0, lam_g0)

    ctrl.backend.solve = spy
    simulate(ctrl, Q0, [Phase("nominal", k.lemniscate(), 0.1 * (max(steps) + 2))])
    return [seen[i] for i in steps]


@pytest.fixture(scope="module")
def nominal_problems() -> list[tuple]:
    return _warm_problems(k.MPFCConfig(), (30, 60, 90))


def _tight_ipopt(ocp: OCP) -> IpoptBackend:
    opts = k.IpoptOptions(tol=1e-12, max_iter=500, extra={"nlp_scaling_method": "none", "bound_relax_factor": 0.0})
    return IpoptBackend(ocp, opts)


@pytest.mark.parametrize("prediction", ["full", "sampled-speed"])
def test_sqp_agrees_with_ipopt_to_1e6(prediction: str) -> None:
    """Same NLP, same initial guess near a local solution: the converged back ends agree to 1e-6.

    The guess is a converged IPOPT solution of a closed-loop step, perturbed by 1e-3, so that
    both solvers are in the basin of the same local minimum (the NLP has several, see
    ``docs/performance.md``)."""
    cfg = k.MPFCConfig(prediction=prediction)
    ocp = OCP(cfg, k.lemniscate().family)
    sqp = SQPBackend(ocp, k.SQPOptions(tol=1e-11, fallback="none"))
    ref = _tight_ipopt(ocp)
    rng = np.random.default_rng(1)
    for w0, p, lx, lg in _warm_problems(cfg, (30, 60, 90)):
        sol = ref.solve(w0, p, lx, lg)
        guess = sol.w + 1e-3 * rng.standard_normal(sol.w.size)
        guess[ocp.x_index[0]] = p[ocp.layout.x0]
        a = sqp.solve(guess, p, sol.lam_x, sol.lam_g)
        b = ref.solve(guess, p, sol.lam_x, sol.lam_g)
        assert a.status == "Solve_Succeeded" and b.success, (a.status, b.status)  # SQP converged, no fallback
        assert np.max(np.abs(a.w - b.w)) <= 1e-6
        assert abs(a.cost - b.cost) <= 1e-9 * max(1.0, abs(b.cost))


@pytest.mark.parametrize("prediction", ["full", "sampled-speed"])
def test_sqp_and_ipopt_solutions_are_the_same_kkt_points(prediction: str, nominal_problems: list[tuple]) -> None:
    """With (6d), (6e) the NLP has several nearby local minima, and from the same guess the
    active-set SQP and the interior-point IPOPT may end on different ones (docs/performance.md).
    Each solution is a KKT point of the other solver: warm started there, it stays within 1e-6."""
    cfg = k.MPFCConfig(prediction=prediction)
    ocp = OCP(cfg, k.lemniscate().family)
    sqp = SQPBackend(ocp, k.SQPOptions(tol=1e-11, fallback="none"))
    ref = _tight_ipopt(ocp)
    problems = nominal_problems if prediction == "full" else _warm_problems(cfg, (30, 60))
    for w0, p, lx, lg in problems:
        a = sqp.solve(w0, p, lx, lg)
        b = ref.solve(w0, p, lx, lg)
        assert a.status == "Solve_Succeeded" and b.success, (a.status, b.status)
        b_from_a = ref.solve(a.w, p, a.lam_x, a.lam_g)
        a_from_b = sqp.solve(b.w, p, b.lam_x, b.lam_g)
        assert b_from_a.success and a_from_b.status == "Solve_Succeeded"
        assert np.max(np.abs(b_from_a.w - a.w)) <= 1e-6
        assert np.max(np.abs(a_from_b.w - b.w)) <= 1e-6


def test_sqp_gauss_newton_terminal_and_exact_hessians_agree(nominal_problems: list[tuple]) -> None:
    w0, p, lx, lg = nominal_problems[1]
    base = SQPBackend(OCP(k.MPFCConfig(), k.lemniscate().family), k.SQPOptions(tol=1e-11))
    ref = base.solve(w0, p, lx, lg)
    guess = ref.w + 1e-3 * np.random.default_rng(2).standard_normal(ref.w.size)
    guess[base.ocp.x_index[0]] = p[base.ocp.layout.x0]
    for hessian in ("gauss-newton-terminal", "exact"):
        opts = k.SQPOptions(tol=1e-11, hessian=hessian, compile="never", fallback="none")
        be = SQPBackend(OCP(k.MPFCConfig(), k.lemniscate().family), opts)
        res = be.solve(guess, p, ref.lam_x, ref.lam_g)
        assert res.success, (hessian, res.status)
        assert np.max(np.abs(res.w - ref.w)) <= 1e-6


def test_exact_hessian_second_stage_replaces_the_ipopt_fallback(nominal_problems: list[tuple]) -> None:
    """A warm-started Gauss-Newton SQP that runs out of iterations is restarted with the exact
    Hessian before IPOPT; it converges to the same KKT point as the unrestricted SQP."""
    fam = k.lemniscate().family
    w0, p, lx, lg = nominal_problems[2]
    ref = SQPBackend(OCP(k.MPFCConfig(), fam), k.SQPOptions(tol=1e-10, fallback="none"))
    a = ref.solve(w0, p, lx, lg)
    assert a.status == "Solve_Succeeded" and a.iterations > 1
    opts = k.SQPOptions(tol=1e-10, max_iter=1)  # Gauss-Newton cannot converge in one iteration
    be = SQPBackend(OCP(k.MPFCConfig(), fam), opts)
    b = be.solve(w0, p, lx, lg)
    assert b.status == "exact-hessian:Solve_Succeeded" and b.success
    assert be.n_second_stage == 1 and be.n_fallbacks == 0
    assert np.max(np.abs(a.w - b.w)) <= 1e-6
    off = SQPBackend(OCP(k.MPFCConfig(), fam), opts.replace(second_stage="none"))
    c = off.solve(w0, p, lx, lg)
    assert c.status.startswith("ipopt-fallback:") and off.n_second_stage == 0 and off.n_fallbacks == 1


def test_qp_meets_terminal_rows_to_the_kkt_tolerance(nominal_problems: list[tuple]) -> None:
    """DAQP checks feasibility on normalised rows; with its default tolerance the SQP stalled at a
    primal infeasibility ~1e-5 of the terminal rows (norms ~1e2). The QP must meet every row of the
    linearisation to far below the KKT tolerance."""
    be = SQPBackend(OCP(k.MPFCConfig(), k.lemniscate().family), k.SQPOptions(fallback="none"))
    ws = be.workspace
    for w0, p, lx, lg in nominal_problems:
        ws.w[:], ws.p[:], ws.lam_x[:], ws.lam_g[:] = w0, p, lx, lg
        ws.prep.eval()
        ws.qp.eval()
        r = ws.A @ ws.qp_x
        assert np.all(r >= ws.lbA - 1e-7) and np.all(r <= ws.ubA + 1e-7)


def test_fast_state_validation_matches_check_state() -> None:
    """The controller's scalar validation of the measured state accepts and rejects as check_state."""
    from kitempfc.control.step_inputs import measured_state as _measured_state
    from kitempfc.system.model import check_state, wrap_angle

    good = [(0.6, 0.2, 0.3), [0.0, -1.5, 40.0], np.array([0.6, 0.2, -7.0]), np.array([[0.6], [0.2], [0.3]])]
    for q in good:
        np.testing.assert_array_equal(_measured_state(q, "q"), check_state(q, name="q"))
    bad = [(math.nan, 0.2, 0.3), (0.6, 0.2, math.inf), (np.pi / 2, 0.0, 0.0), (0.6, -np.pi / 2, 0.0), (0.6, 0.2), "abc"]
    for q in bad:
        with pytest.raises(k.StateError) as fast:
            _measured_state(q, "q")
        with pytest.raises(k.StateError) as ref:
            check_state(q, name="q")
        assert str(fast.value) == str(ref.value)
    for a in (-math.pi, math.pi, 3 * math.pi, -3 * math.pi, 0.0, 1e-17, -1e3, 7.5, -2.2):
        assert wrap_angle(a) == wrap_angle(np.array([a]))[0]  # scalar fast path == numpy path


@pytest.mark.filterwarnings("ignore::kitempfc.errors.PerformanceWarning")
def test_interpreted_fallback_matches_compiled(nominal_problems: list[tuple], monkeypatch: pytest.MonkeyPatch) -> None:
    w0, p, lx, lg = nominal_problems[0]
    fam = k.lemniscate().family
    compiled = SQPBackend(OCP(k.MPFCConfig(), fam))
    monkeypatch.setenv("KITEMPFC_CC", "none")  # no compiler: compile="auto" must fall back
    interpreted = SQPBackend(OCP(k.MPFCConfig(), fam))
    assert interpreted.compile_report.mode == "interpreted"
    assert "no C compiler" in interpreted.compile_report.reason
    a = compiled.solve(w0, p, lx, lg)
    b = interpreted.solve(w0, p, lx, lg)
    assert a.success and b.success
    assert np.max(np.abs(a.w - b.w)) <= 1e-9
    with pytest.raises(ConfigurationError, match="no C compiler"):
        SQPBackend(OCP(k.MPFCConfig(), fam), k.SQPOptions(compile="always"))


@pytest.mark.slow
def test_compiled_sqp_loop_gives_the_python_loops_iterates(monkeypatch: pytest.MonkeyPatch) -> None:
    """The C loop (kitempfc.solvers.sqp.cloop) runs the same algorithm: same closed loop, step for step.

    With the hot-started QP (default) the QP solutions equal DAQP's up to rounding; without it
    the C loop calls CasADi's generated DAQP code, the Python loop the DAQP plug-in, and the runs
    are identical.
    """
    runs = {}
    for name, opts in {
        "python": {"c_loop": False},
        "c": {"qp_hot_start": False},
        "c-hot": {},
    }.items():
        ctrl = k.MPFController(k.lemniscate(), solver=k.SQPOptions(**opts))
        assert (ctrl.backend.workspace.loop is None) == (name == "python"), ctrl.backend.workspace.loop_reason
        runs[name] = simulate(ctrl, Q0, [Phase("nominal", k.lemniscate(), 3.0)])
        if name == "c-hot":
            attempts, accepted = ctrl.backend.workspace.loop.hot_start_stats()
            assert attempts > 100 and accepted > 0.3 * attempts  # the active set often carries over (3 s transient)
    a, b, h = runs["python"], runs["c"], runs["c-hot"]
    assert np.array_equal(a.iterations, b.iterations)
    assert a.status == b.status
    assert np.max(np.abs(a.u - b.u)) <= 1e-12
    assert np.max(np.abs(a.q - b.q)) <= 1e-12
    assert np.mean(h.iterations == a.iterations) >= 0.99
    assert np.max(np.abs(h.u - a.u)) <= 1e-8
    # without compilation there is no C loop, and the reason says why
    monkeypatch.setenv("KITEMPFC_CC", "none")
    interp = SQPBackend(OCP(k.MPFCConfig(), k.lemniscate().family))
    assert interp.workspace.loop is None
    assert "not compiled" in interp.workspace.loop_reason


def test_a_rerun_with_the_same_controller_repeats_the_closed_loop_exactly() -> None:
    """No solver state leaks from one run into the next (hot-started QP, convexification weight)."""
    ctrl = k.MPFController(k.lemniscate())
    phases = [Phase("out", k.lemniscate(math.pi / 6), 3.0), Phase("in", k.lemniscate(math.pi / 4), 3.0)]
    a = simulate(ctrl, Q0, phases)
    b = simulate(ctrl, Q0, phases)  # simulate() resets the controller; the back end keeps its buffers
    assert a.status == b.status
    assert np.array_equal(a.iterations, b.iterations)
    assert np.array_equal(a.u, b.u)
    assert any(st.startswith("exact-hessian") for st in a.status[1:])  # the path switch used the exact stage


@pytest.mark.slow
def test_a_failing_c_loop_build_keeps_the_compiled_sqp(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    """If the loop / DAQP part does not build, only the loop falls back to Python."""
    import kitempfc.solvers.sqp.compiled as compiled_mod

    monkeypatch.setenv("KITEMPFC_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiled_mod, "daqp_build_flags", lambda: ("-I/nonexistent", "/nonexistent/libdaqpstat.a"))
    ws = compiled_mod.build_sqp(OCP(k.MPFCConfig(), k.lemniscate().family), "gauss-newton")
    assert ws.loop is None
    assert "building the C loop failed" in ws.loop_reason
    assert ws.report.mode == "compiled"


@pytest.mark.slow
def test_compiled_sqp_loops_release_their_memory_slots() -> None:
    """More loops than the generated QP's memory slots (64), created and dropped in turn."""
    import gc

    from kitempfc.solvers.sqp.cloop import CompiledLoop

    ws = SQPBackend(OCP(k.MPFCConfig(), k.lemniscate().family)).workspace
    loop = ws.loop
    assert loop is not None
    args = (loop._so_path, loop._prefix, loop.buffers)
    for _ in range(70):
        extra = CompiledLoop(*args)
        assert extra.ok, extra.reason
        del extra
        gc.collect()
    for _ in range(2):  # fill the free slots (other loops of this process may hold some), then free them
        alive = [CompiledLoop(*args) for _ in range(64)]
        n_ok = sum(x.ok for x in alive)
        assert 0 < n_ok <= 63  # ws.loop holds one slot
        assert [x.ok for x in alive] == [True] * n_ok + [False] * (64 - n_ok)
        assert "CASADI_MAX_NUM_THREADS" in alive[-1].reason
        del alive
        gc.collect()


@pytest.mark.slow
def test_cold_solver_sqp_finds_the_ipopt_cold_start_minimum_without_ipopt() -> None:
    """Default cold_solver="sqp": from the scenarios' initial state the plan of cold_solver="ipopt", no IPOPT."""
    path = k.lemniscate()
    ctrl_ip = k.MPFController(path, solver=k.SQPOptions(cold_solver="ipopt"))
    ref = ctrl_ip.step(Q0)
    assert ref.status.startswith("ipopt-fallback")  # the cold guesses handed to IPOPT
    ctrl = k.MPFController(path)
    assert ctrl.backend.options.cold_solver == "sqp"
    res = ctrl.step(Q0)
    assert res.success and ctrl.backend.n_fallbacks == 0
    assert res.plan.cost == pytest.approx(ref.plan.cost, rel=1e-7)
    assert np.max(np.abs(res.plan.u_pred - ref.plan.u_pred)) <= 1e-4


def test_solver_is_chosen_by_its_option_object() -> None:
    fam = k.lemniscate().family
    ocp = OCP(k.MPFCConfig(), fam)
    assert isinstance(make_backend(ocp), SQPBackend)  # the default
    assert isinstance(make_backend(ocp, k.IpoptOptions(max_iter=5)), IpoptBackend)
    assert isinstance(make_backend(ocp, k.RTIOptions()), RTIBackend)
    assert {k.SQPOptions, k.RTIOptions, k.IpoptOptions} <= set(BACKENDS)
    with pytest.raises(ConfigurationError, match="not by name"):
        make_backend(ocp, "ipopt")
    with pytest.raises(ConfigurationError, match="must be an instance of one of SQPOptions"):
        k.MPFController(k.lemniscate(), solver={"tol": 1e-6})  # type: ignore[arg-type]
    # the IPOPT fallback reuses the SQP's transcription and is built on first need only
    sqp = make_backend(ocp, k.SQPOptions())
    assert isinstance(sqp, SQPBackend) and sqp._ipopt is None
    fb = sqp.build_fallback()  # for real-time use: built before the run, not inside a solve
    assert isinstance(fb, IpoptBackend) and sqp.build_fallback() is fb and fb.ocp is sqp.ocp


def test_problem_and_solver_options_are_frozen_and_hashable() -> None:
    cfgs = {k.MPFCConfig(), k.MPFCConfig(dt="0.1"), k.MPFCConfig(horizon=5)}
    assert len(cfgs) == 2  # "0.1" is converted once, at construction
    assert k.MPFCConfig(dt="0.1").horizon_time == pytest.approx(1.0)
    assert len({k.SQPOptions(), k.SQPOptions(tol=1e-6), k.RTIOptions(), k.IpoptOptions(extra={"a": 1})}) == 3
    assert k.IpoptOptions(extra={"b": 1, "a": "x"}).extra == (("a", "x"), ("b", 1))
    with pytest.raises(ConfigurationError, match=r"without the 'ipopt\.' prefix"):
        k.IpoptOptions(extra={"ipopt.tol": 1e-3})
    with pytest.raises(ConfigurationError, match="cannot create NLP solver"):
        IpoptBackend(OCP(k.MPFCConfig(), k.lemniscate().family), k.IpoptOptions(extra={"bogus_option": 1}))
    with pytest.raises(ConfigurationError, match="terminal_decrease must be True or False"):
        k.MPFCConfig(terminal_decrease="false")  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match="has no field"):
        k.MPFCConfig().replace(solver="ipopt")


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"hessian": "newton"}, "hessian must be one of"),
        ({"tol": -1.0}, "tol must be"),
        ({"max_iter": 0}, "max_iter must be"),
        ({"compile": "sometimes"}, "compile must be one of"),
        ({"fallback": "scipy"}, "fallback must be"),
        ({"second_stage": "newton"}, "second_stage must be"),
        ({"second_max_iter": 0}, "second_max_iter must be"),
        ({"cold_solver": "fatrop"}, "cold_solver must be 'ipopt' or 'sqp'"),
        ({"c_loop": "yes"}, "c_loop must be True or False"),
        ({"qp_hot_start": 1}, "qp_hot_start must be True or False"),
    ],
)
def test_sqp_option_errors(options: dict, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        k.SQPOptions(**options)


def test_sqp_option_replace_refuses_unknown_names() -> None:
    with pytest.raises(ConfigurationError, match=r"has no option\(s\) \['bogus'\]"):
        k.SQPOptions().replace(bogus=1)


def test_rti_respects_bounds_and_tracks_the_path() -> None:
    path = k.lemniscate()
    cfg = k.MPFCConfig(u_gamma_max=3.0)  # a tight steering bound that the transient hits
    ctrl = k.MPFController(path, config=cfg, solver=k.RTIOptions())
    assert isinstance(ctrl.backend, RTIBackend)
    lb, ub = ctrl.ocp.lbw[ctrl.ocp.u_index], ctrl.ocp.ubw[ctrl.ocp.u_index]
    plans = []
    res = simulate(ctrl, Q0, [Phase("nominal", path, 15.0)], on_step=lambda rec: plans.append(rec.result.plan.u_pred))
    assert len(plans) == res.t.size
    assert res.success.all()
    assert set(res.status[1:]) == {"rti"}
    assert np.all(res.u[:, 0] >= 0.0) and np.all(np.abs(res.u[:, 1]) <= cfg.u_gamma_max)
    assert np.isclose(np.max(np.abs(res.u[:, 1])), cfg.u_gamma_max)  # the bound is active somewhere
    for U in plans:
        assert np.all(lb <= U) and np.all(ub >= U)  # the plans too, exactly
    late = res.t >= 8.0
    rms = np.sqrt(np.mean(np.sum(res.e[late] ** 2, axis=1)))
    assert rms < 0.01
    fb = ctrl.backend.feedback_time
    assert np.isfinite(fb) and fb > 0


def test_rti_rejects_exact_hessian() -> None:
    with pytest.raises(ConfigurationError, match="gauss-newton"):
        k.RTIOptions(k.SQPOptions(hessian="exact"))


def _tiny(c: float) -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function("kmpfc_tiny", [x], [ca.sin(x) * c])


def test_compiled_cache_builds_reuses_and_rebuilds(tmp_path) -> None:
    (_f1,), r1 = compile_functions([_tiny(2.0)], "kmpfc_tiny", directory=tmp_path)
    assert r1.mode == "compiled" and r1.path.startswith(str(tmp_path))
    (f2,), r2 = compile_functions([_tiny(2.0)], "kmpfc_tiny", directory=tmp_path)
    assert r2.mode == "cached" and r2.key == r1.key
    np.testing.assert_allclose(np.asarray(f2([0.3, 0.4])).ravel(), 2.0 * np.sin([0.3, 0.4]), rtol=1e-14)
    # the problem changes -> the generated code, hence the key, changes -> rebuilt
    (f3,), r3 = compile_functions([_tiny(3.0)], "kmpfc_tiny", directory=tmp_path)
    assert r3.mode == "compiled" and r3.key != r1.key
    np.testing.assert_allclose(np.asarray(f3([0.3, 0.4])).ravel(), 3.0 * np.sin([0.3, 0.4]), rtol=1e-14)
    # a removed shared object is rebuilt
    (tmp_path / r1.key / "kmpfc_tiny.so").unlink()
    _, r4 = compile_functions([_tiny(2.0)], "kmpfc_tiny", directory=tmp_path)
    assert r4.mode == "compiled"
    # compilation off
    (_f5,), r5 = compile_functions([_tiny(2.0)], "kmpfc_tiny", mode="never", directory=tmp_path)
    assert r5.mode == "interpreted"
    with pytest.raises(ConfigurationError, match="compile mode"):
        compile_functions([_tiny(2.0)], "kmpfc_tiny", mode="maybe", directory=tmp_path)  # type: ignore[arg-type]


def test_broken_compiler_falls_back(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = tmp_path / "fakecc"
    fake.write_text("#!/bin/sh\necho 'fake compiler failure' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("KITEMPFC_CC", str(fake))
    (f,), rep = compile_functions([_tiny(5.0)], "kmpfc_tiny", directory=tmp_path / "cache")
    assert rep.mode == "interpreted" and "fake compiler failure" in rep.reason
    np.testing.assert_allclose(np.asarray(f([0.1, 0.2])).ravel(), 5.0 * np.sin([0.1, 0.2]), rtol=1e-14)
    with pytest.raises(ConfigurationError, match="failed"):
        compile_functions([_tiny(5.0)], "kmpfc_tiny", mode="always", directory=tmp_path / "cache")


def test_buffered_function_matches_plain_call() -> None:
    x = ca.SX.sym("x", 3)
    y = ca.SX.sym("y")
    f = ca.Function("f", [x, y], [ca.vertcat(x * y, ca.sum1(x)), ca.dot(x, x)])
    bf = BufferedFunction(f)
    out = bf([1.0, 2.0, 3.0], 2.0)
    np.testing.assert_allclose(out[0], [2.0, 4.0, 6.0, 6.0])
    np.testing.assert_allclose(out[1], [14.0])
    with pytest.raises(ConfigurationError, match="contiguous float64"):
        BufferedFunction(f, [np.zeros(2)])


@pytest.mark.slow
def test_bench_quick_smoke(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    import argparse
    import json

    from kitempfc.experiments import bench

    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--quick", "--out", str(tmp_path)])
    assert bench.run(args) == 0
    data = json.loads((tmp_path / "bench.json").read_text())
    rows = {r["config"]: r for r in data["rows"]}
    assert set(rows) == {"plain", "ipopt", "sqp", "sqp-pyloop", "sqp-coldipopt", "rti"}
    assert all(rows[c]["success_rate"] == 1.0 for c in ("ipopt", "sqp", "sqp-pyloop", "sqp-coldipopt", "rti"))
    assert rows["sqp"]["iterations"] == rows["sqp-pyloop"]["iterations"]  # same iterates, other loop
    assert rows["plain"]["success_rate"] >= 0.9  # IPOPT with default options, cold: an occasional failure
    assert rows["sqp"]["ratio_median"] > 1.0 and rows["rti"]["feedback"]["median"] > 0
    assert data["floor"]["per_iteration_us"] > 0
    assert "| nominal | sqp |" in (tmp_path / "bench.md").read_text()
    assert "| nominal | rti |" in capsys.readouterr().out
    with pytest.raises(ConfigurationError, match="unknown bench configuration"):
        bench.run(parser.parse_args(["--quick", "--configs", "nope", "--out", str(tmp_path)]))
