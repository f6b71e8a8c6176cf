"""The compiled C loop: its hot-started QP against DAQP (CasADi's generated code) on random strictly convex QPs.

Both run in the compiled shared object of the SQP (built with ``-Wall -Wextra -Werror``), on the
QP buffers of an :class:`~kitempfc.solvers.sqp.workspace.SQPWorkspace` of the loop's size (the
default configuration: 20 inputs, 22 rows), through ``CompiledLoop.solve_qp``: mode 0 is DAQP,
1 the hot start alone with the working set in the QP's multiplier outputs, 2 what an SQP
iteration does (the hot start, DAQP if it rejects).
"""

from __future__ import annotations

import numpy as np
import pytest

import kitempfc as k
from kitempfc.ocp import OCP
from kitempfc.solvers.sqp.cloop import CompiledLoop
from kitempfc.solvers.sqp.compiled import build_sqp
from kitempfc.solvers.sqp.workspace import SQPWorkspace

Vec = np.ndarray


@pytest.fixture(scope="module")
def workspace() -> SQPWorkspace:
    ws = build_sqp(OCP(k.MPFCConfig(), k.lemniscate().family), "gauss-newton")
    if ws.loop is None:
        pytest.skip(f"no compiled loop: {ws.loop_reason}")
    return ws


def _random_qp(rng: np.random.Generator, n: int, m: int) -> dict[str, Vec]:
    """A strictly convex QP with box bounds on rows and variables, feasible at a random point."""
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    H = (Q * rng.uniform(0.1, 10.0, n)) @ Q.T
    A = rng.standard_normal((m, n))
    x_f = rng.normal(0.0, 0.5, n)
    r = A @ x_f
    lbA, ubA = r - rng.uniform(0.0, 1.0, m), r + rng.uniform(0.0, 1.0, m)
    lbA[rng.random(m) < 0.2] = -np.inf  # some one-sided rows
    lbU, ubU = x_f - rng.uniform(0.2, 1.5, n), x_f + rng.uniform(0.2, 1.5, n)
    g = 2.0 * rng.standard_normal(n)
    return {"H": 0.5 * (H + H.T), "g": g, "A": A, "lbA": lbA, "ubA": ubA, "lbU": lbU, "ubU": ubU, "x_f": x_f}


def _perturbed(rng: np.random.Generator, qp: dict[str, Vec], eps: float) -> dict[str, Vec]:
    """A nearby QP (the next QP of an SQP run): the vectors moved by ``eps``, the matrices kept.

    The rows move with a feasible point that stays inside the variable bounds, so the QP stays feasible.
    """
    out = dict(qp)
    out["g"] = qp["g"] + eps * rng.standard_normal(qp["g"].size)
    dx = np.clip(0.1 * eps * rng.standard_normal(qp["g"].size), -0.15, 0.15)
    shift = qp["A"] @ dx
    out["lbA"], out["ubA"], out["x_f"] = qp["lbA"] + shift, qp["ubA"] + shift, qp["x_f"] + dx
    return out


def _load(ws: SQPWorkspace, qp: dict[str, Vec]) -> None:
    ws.H[:] = qp["H"]
    ws.A[:] = qp["A"]  # row view of the column-major buffer
    for name in ("g", "lbA", "ubA", "lbU", "ubU"):
        getattr(ws, name)[:] = qp[name]


def _solution(ws: SQPWorkspace) -> tuple[Vec, Vec, Vec, float]:
    return ws.qp_x.copy(), ws.qp_lam_a.copy(), ws.qp_lam_x.copy(), float(ws.qp_cost[0])


def _set_working_set(ws: SQPWorkspace, lam_a: Vec, lam_x: Vec) -> None:
    ws.qp_lam_a[:] = lam_a
    ws.qp_lam_x[:] = lam_x


def _daqp(loop: CompiledLoop, ws: SQPWorkspace) -> tuple[Vec, Vec, Vec, float]:
    assert loop.solve_qp(0) == 1  # a feasible strictly convex QP: DAQP succeeds
    sol = _solution(ws)
    assert np.isfinite(sol[3])
    return sol


def test_hot_started_qp_equals_daqp_or_falls_back(workspace: SQPWorkspace) -> None:
    ws = workspace
    loop = ws.loop
    assert loop is not None
    n, m = ws.n_u, ws.n_A
    assert (n, m) == (20, 22)
    rng = np.random.default_rng(20240611)
    accepted = rejected = own_accepted = 0
    trials = 300
    for trial in range(trials):
        qp1 = _random_qp(rng, n, m)
        _load(ws, qp1)
        _, la1, lx1, _ = _daqp(loop, ws)
        qp2 = _perturbed(rng, qp1, float(10.0 ** rng.uniform(-4, 0)))
        _load(ws, qp2)
        x_ref, la_ref, lx_ref, cost_ref = _daqp(loop, ws)
        # the hot start from the QP's own active set reproduces DAQP's solution
        _set_working_set(ws, la_ref, lx_ref)
        own_accepted += loop.solve_qp(1)
        # from the previous QP's working set: DAQP's solution and active set, or a rejection
        _set_working_set(ws, la1, lx1)
        hot = loop.solve_qp(1)
        x, la, lx, cost = _solution(ws)
        if hot:
            accepted += 1
            assert np.max(np.abs(x - x_ref)) <= 1e-9, trial
            assert np.array_equal(np.sign(la), np.sign(la_ref)), trial
            assert np.array_equal(np.sign(lx), np.sign(lx_ref)), trial
            np.testing.assert_allclose(la, la_ref, rtol=1e-6, atol=1e-9)
            np.testing.assert_allclose(lx, lx_ref, rtol=1e-6, atol=1e-9)
            assert cost == pytest.approx(cost_ref, rel=1e-9, abs=1e-12)
        else:
            rejected += 1
            # what an SQP iteration does: the rejected hot start leaves the QP to DAQP
            _set_working_set(ws, la1, lx1)
            assert loop.solve_qp(2) == 1
            x, la, lx, cost = _solution(ws)
            assert np.array_equal(x, x_ref) and np.array_equal(la, la_ref) and np.array_equal(lx, lx_ref), trial
        # an arbitrary working set: mostly rejected, and never a wrong answer
        _set_working_set(ws, rng.choice([-1.0, 0.0, 1.0], m, p=[0.1, 0.8, 0.1]), rng.choice([-1.0, 0.0, 1.0], n))
        if loop.solve_qp(1):
            assert np.max(np.abs(ws.qp_x - x_ref)) <= 1e-9, trial
            assert np.array_equal(np.sign(ws.qp_lam_a), np.sign(la_ref)), trial
    assert own_accepted >= 0.95 * trials
    assert accepted >= 20 and rejected >= 20, (accepted, rejected)


def test_loop_refuses_a_struct_layout_other_than_the_compiled_one(
    workspace: SQPWorkspace, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The ctypes mirrors of the C structs are checked against their compiled sizes at load."""
    import ctypes

    from kitempfc.solvers.sqp import cloop

    class Longer(ctypes.Structure):
        _fields_ = [*cloop.LoopOptions._fields_, ("extra", ctypes.c_double)]

    loop = workspace.loop
    assert loop is not None
    monkeypatch.setattr(cloop, "_STRUCTS", (cloop.LoopSetup, Longer, cloop.LoopOutcome))
    with pytest.raises(cloop.LoopABIError, match="struct sizes"):
        CompiledLoop(loop._so_path, loop._prefix, loop.buffers)
