"""Faults: solver exceptions, failing fallback policies, reset, path switches, bad arguments, the CSV's text columns."""

import csv
import io
import math

import numpy as np
import pytest

import kitempfc as k
from kitempfc.sim.components import ActuatorChain, GaussianNoiseSensor
from kitempfc.sim.simulate import Phase, simulate
from kitempfc.system.paths import Path

PATH = k.lemniscate()
SOLVERS = {"sqp": k.SQPOptions(), "rti": k.RTIOptions(), "ipopt": k.IpoptOptions()}
FALLBACKS = {"shifted-plan", "nominal-rate"}


@pytest.fixture(scope="module", params=list(SOLVERS))
def ctrl(request: pytest.FixtureRequest) -> k.MPFController:
    return k.MPFController(PATH, solver=SOLVERS[request.param])


def _safe(res: k.StepResult, config: k.MPFCConfig) -> None:
    """The applied input is finite and in bounds; success and fallback agree."""
    assert res.u.shape == (2,) and np.all(np.isfinite(res.u)), res
    assert 0.0 <= res.u[0] <= config.u_tau_max and abs(res.u[1]) <= config.u_gamma_max
    assert isinstance(res.status, str) and res.status
    assert (res.fallback == "") == res.success, (res.success, res.fallback, res.status)


# ------------------------------------------------------------- the exception boundary
@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_state_at_the_elevation_bound_fails_softly(ctrl: k.MPFController) -> None:
    """theta = pi/2 - 1e-9 is inside Q; the exact-Hessian stage may not cope, the step still returns."""
    for warm in (False, True):
        ctrl.reset()
        if warm:
            ctrl.step([0.6, 0.2, 0.3])
        res = ctrl.step(
            [1.5707963257948965, 0.2356, 0.2356], wind=(16.96, 6.37), tether_length=539.93, reel_rate=-0.583
        )
        _safe(res, ctrl.config)
        # the solver itself reports the failure (finiteness guard on the QP data, no overflow
        # warnings in the line search): nothing reaches the controller's exception boundary
        assert not res.status.startswith("solver-exception"), res.status


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_tiny_tether_length_fails_softly(ctrl: k.MPFController) -> None:
    """L = 1e-9 m gives a speed of ~1e10 rad/s: the QP data the solver builds from it are not usable."""
    ctrl.reset()
    res = ctrl.step([0.8, 0.0, 1.5], tether_length=1e-9)
    _safe(res, ctrl.config)
    assert not res.success and res.fallback == "nominal-rate"
    assert not res.status.startswith("solver-exception"), res.status


def test_exceptions_of_the_back_end_become_failed_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    """Whatever the back end raises (LinAlgError from eigh, RuntimeError from CasADi) is a reported failure."""
    c = k.MPFController(PATH)
    ok = c.step([0.6, 0.2, 0.3])
    assert ok.success
    for exc in (np.linalg.LinAlgError("Eigenvalues did not converge"), RuntimeError("Ill-posed problem\n-nan")):

        def boom(*args: object, exc: Exception = exc) -> None:
            raise exc

        monkeypatch.setattr(c.backend, "solve", boom)
        res = c.step([0.6, 0.2, 0.3])
        _safe(res, c.config)
        assert res.status.startswith(f"solver-exception:{type(exc).__name__}: ")
        assert "\n" not in res.status
        assert res.fallback == "shifted-plan"  # the plan of the successful step
        monkeypatch.undo()
    res = c.step([0.6, 0.2, 0.3])  # after a solve that raised, the next one starts cold, and succeeds
    assert res.success, res.status


def test_non_finite_parameters_are_not_passed_to_the_solver(monkeypatch: pytest.MonkeyPatch) -> None:
    c = k.MPFController(PATH)
    c.step([0.6, 0.2, 0.3])
    c._tau = math.inf  # e.g. a virtual point run away
    called = []
    monkeypatch.setattr(c.backend, "solve", lambda *a: called.append(a))
    res = c.step([0.6, 0.2, 0.3])
    _safe(res, c.config)
    assert not called and res.status.startswith("non-finite NLP parameters: x0")


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_reset_forgets_the_back_end_state(ctrl: k.MPFController) -> None:
    """A step after reset() gives what a fresh controller gives, whatever was solved before."""
    q = [0.4, 0.3, 0.0]
    ctrl.reset()
    ctrl.step(q, wind=(-10.0, 0.0))
    ctrl.reset()
    after = ctrl.step(q, wind=(1e6, 0.0))
    fresh = k.MPFController(PATH, solver=ctrl.solver_options).step(q, wind=(1e6, 0.0))
    _safe(after, ctrl.config)
    assert (after.success, after.status, after.fallback) == (fresh.success, fresh.status, fresh.fallback)
    np.testing.assert_array_equal(after.u, fresh.u)
    np.testing.assert_array_equal(after.plan.x_pred, fresh.plan.x_pred)


# ------------------------------------------------------------------ fallback policy
class _Raising:
    name = "raising"

    def __call__(self, q, tau, *, path, wind, tether_length, reel_rate):
        raise ValueError("sensor offline")


class _Garbage:
    name = "garbage"

    def __call__(self, q, tau, *, path, wind, tether_length, reel_rate):
        return (math.nan, 1.0)


@pytest.mark.parametrize("policy", [_Raising(), _Garbage()])
def test_failing_fallback_policy_is_reported_and_the_chain_goes_on(policy: object) -> None:
    c = k.MPFController(PATH, solver=k.IpoptOptions(max_iter=1), fallback=policy)  # type: ignore[arg-type]
    res = c.step([0.7, 0.6, -1.0])
    _safe(res, c.config)
    assert res.fallback == "nominal-rate"
    assert f"fallback policy {policy.name!r}" in res.status  # type: ignore[attr-defined]
    run = simulate(c, [0.7, 0.6, -1.0], [Phase("fly", PATH, 0.3)])  # the run is not ended by the policy
    assert set(run.fallback) <= FALLBACKS and all("fallback policy" in s for s in run.status)


def test_fallback_must_be_callable() -> None:
    with pytest.raises(k.ConfigurationError, match="fallback must be a FallbackPolicy"):
        k.MPFController(PATH, fallback="field")  # type: ignore[arg-type]


# ---------------------------------------------------------------------- set_path
def test_set_path_checks_admissibility_like_the_constructor() -> None:
    steep = k.lemniscate(a=0.02, u_gamma_max=1e6)  # admissible for its own (huge) turn-rate bound only
    with pytest.raises(k.PathAssumptionError, match="u_gamma_max = 20"):
        k.MPFController(steep)
    c = k.MPFController(PATH)
    with pytest.raises(k.PathAssumptionError, match="u_gamma_max = 20") as info:
        c.set_path(steep)
    assert info.value.assumption == 4
    assert c.path is PATH


# ------------------------------------------------------------------ configuration
def test_horizon_has_an_upper_bound() -> None:
    assert k.MPFCConfig(horizon=100).horizon == 100
    with pytest.raises(k.ConfigurationError, match=r"horizon N must be <= 100 .* got 1000000000"):
        k.MPFCConfig(horizon=10**9)


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: Path(PATH.family, PATH.parameters, wind=None), "path wind"),
        (lambda: k.lemniscate(wind="ab"), "path wind"),
        (lambda: Path(PATH.family, 3.0), "path parameters must be a mapping"),
        (lambda: Path("lemniscate", {}), "family must be a kitempfc PathFamily"),
        (lambda: k.lemniscate(kite="x"), "kite must be a kitempfc.KiteParameters"),
        (lambda: k.MPFController(PATH, kite="x"), "kite must be a kitempfc.KiteParameters"),
        (lambda: simulate(k.MPFController(PATH), [0.4, 0.3, 0.0], phases=[None]), r"phases\[0\] must be"),
        (lambda: simulate(None, [0.4, 0.3, 0.0], [Phase("a", PATH, 1.0)]), "controller must implement"),
        (lambda: Phase("a", None, 1.0), "phase 'a' path must be a kitempfc.Path"),
        (lambda: Phase(None, PATH, 1.0), "phase name must be a str"),
        (lambda: GaussianNoiseSensor(sigma_q=None), "sigma_q must be one number or three"),
        (lambda: ActuatorChain(None), "ActuatorChain needs one or more actuators"),
        (lambda: k.GustyWind(seed="x"), "wind seed must be an integer"),
        (lambda: PATH.check_admissibility(PATH.kite, wind="x"), "wind"),
    ],
)
def test_wrong_types_give_library_errors(build, match: str) -> None:
    with pytest.raises(k.KiteMPFCError, match=match):
        build()


# --------------------------------------------------------------------------- CSV
def test_csv_has_status_and_fallback_columns(tmp_path) -> None:
    c = k.MPFController(PATH, solver=k.IpoptOptions(max_iter=1), fallback=_Raising())
    run = simulate(c, [0.7, 0.6, -1.0], [Phase("fly", PATH, 0.3)])
    f = tmp_path / "run.csv"
    run.write_csv(f)
    with open(f, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == run.t.size
    assert [r["status"] for r in rows] == list(run.status) and [r["fallback"] for r in rows] == list(run.fallback)
    assert rows[0]["u_tau"] == f"{run.u[0, 0]:.10g}" and rows[0]["success"] == "0"
    buf = io.StringIO()
    run.write_csv(buf)  # an open text file works as well
    assert buf.getvalue() == f.read_text()
    head = buf.getvalue().splitlines()[0].split(",")
    assert head[-2:] == ["status", "fallback"]
