"""Property-based fuzzing of the library's promises (hypothesis, deterministic).

* ``MPFController.step`` over valid, near-boundary and invalid measurements, for every
  back end, on fresh and warm controllers: either a library error
  (:class:`~kitempfc.errors.KiteMPFCError`) or a :class:`StepResult` whose applied input is
  finite and within the bounds and whose ``success``/``status``/``fallback`` agree.
* The constructors of the configuration, kite, paths, phases, winds and loop components
  over bad values (wrong types, NaN, inf, negative, strings): only library errors.

The number of examples is small by default; ``KITEMPFC_FUZZ_EXAMPLES=N`` sets it for a deep
run (see ``docs/reliability.md``)::

    KITEMPFC_FUZZ_EXAMPLES=10000 python -m pytest -q tests/test_fuzz.py
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import kitempfc as k
from kitempfc.sim import components as comp
from kitempfc.sim.simulate import Phase, simulate
from kitempfc.system.paths import Path

STEP_EXAMPLES = int(os.environ.get("KITEMPFC_FUZZ_EXAMPLES", "40"))
CONSTRUCTOR_EXAMPLES = max(int(os.environ.get("KITEMPFC_FUZZ_EXAMPLES", "150")), 150)


def _settings(n: int) -> settings:
    return settings(
        derandomize=True,
        max_examples=n,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )


PATH = k.lemniscate()
HALF_PI = math.pi / 2
Q0 = (0.4, 0.3, 0.0)
SOLVERS = {"sqp": k.SQPOptions(), "rti": k.RTIOptions(), "ipopt": k.IpoptOptions()}

# ---------------------------------------------------------------------- step()
_huge = st.sampled_from([1e6, 1e12, 1e100, 1e300, 1.7e308])
_any_float = st.floats(allow_nan=True, allow_infinity=True)
_theta = st.one_of(
    st.floats(0.0, HALF_PI, exclude_max=True),
    st.sampled_from([0.0, 5e-324, 1e-12, HALF_PI - 1e-6, HALF_PI - 1e-9, HALF_PI - 1e-12, math.nextafter(HALF_PI, 0)]),
    _any_float,  # mostly outside Q: a StateError
)
_phi = st.one_of(
    st.floats(-HALF_PI, HALF_PI, exclude_min=True, exclude_max=True),
    st.sampled_from([s * x for s in (1, -1) for x in (HALF_PI - 1e-6, HALF_PI - 1e-12, math.nextafter(HALF_PI, 0))]),
    _any_float,
)
_gamma = st.one_of(st.floats(-10.0, 10.0), st.floats(-1e300, 1e300), _huge, _any_float)
_wind_component = st.one_of(
    st.floats(-40.0, 40.0), st.just(0.0), _huge, _huge.map(lambda x: -x), st.floats(-1e8, 1e8), _any_float
)
_tether = st.one_of(
    st.floats(10.0, 2000.0), st.sampled_from([1e-12, 1e-9, 1e-3, 1.0, 1e6, 1e12, 1e300]), st.just(None), _any_float
)
_reel = st.one_of(st.floats(-10.0, 10.0), st.just(0.0), st.floats(-1e6, 1e6), _any_float)

_step = st.fixed_dictionaries(
    {
        "q": st.tuples(_theta, _phi, _gamma),
        "wind": st.tuples(_wind_component, _wind_component),
        "tether_length": _tether,
        "reel_rate": _reel,
    }
)


@pytest.fixture(scope="module", params=list(SOLVERS))
def controller(request: pytest.FixtureRequest) -> k.MPFController:
    return k.MPFController(PATH, solver=SOLVERS[request.param])


def check_step_result(res: k.StepResult, config: k.MPFCConfig) -> None:
    """The promises of one step's result."""
    u = res.u
    assert isinstance(u, np.ndarray) and u.shape == (2,), u
    assert np.all(np.isfinite(u)), res
    assert 0.0 <= u[0] <= config.u_tau_max, res
    assert -config.u_gamma_max <= u[1] <= config.u_gamma_max, res
    assert isinstance(res.success, bool) and isinstance(res.status, str) and res.status
    assert isinstance(res.fallback, str)
    assert (res.fallback == "") == res.success, (res.success, res.fallback, res.status)
    if not res.success:
        assert res.fallback in {"shifted-plan", "nominal-rate"}, res.fallback
    assert math.isfinite(res.tau)


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no numpy overflow anywhere in a step
@_settings(STEP_EXAMPLES)
@given(steps=st.lists(_step, min_size=1, max_size=3), fresh=st.booleans())
def test_step_is_safe(controller: k.MPFController, steps: list[dict[str, Any]], fresh: bool) -> None:
    if fresh:
        controller.reset()
    for kwargs in steps:
        try:
            res = controller.step(**kwargs)
        except k.KiteMPFCError:
            continue
        check_step_result(res, controller.config)


# --------------------------------------------------------------- constructors
class _Opaque:
    """An object of no relevant type."""

    def __repr__(self) -> str:
        return "<opaque>"


_bad = st.one_of(
    st.sampled_from(
        [None, "abc", "", "1e309", "nan", b"x", True, False, [], {}, (), (1.0,), (1.0, 2.0, 3.0, 4.0), _Opaque()]
    ),
    st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, -1e-300, 1e308, 10**20, -(10**20), 0.5, 3]),
    st.lists(st.one_of(_any_float, st.text(max_size=3), st.none()), max_size=4),
    _any_float,
    st.integers(-(10**30), 10**30),
    st.text(max_size=5),
)

_FIELDS: dict[str, tuple[Callable[..., Any], tuple[str, ...]]] = {
    "MPFCConfig": (
        k.MPFCConfig,
        (
            "horizon",
            "dt",
            "Q",
            "Q_f",
            "R",
            "u_gamma_max",
            "u_tau_max",
            "terminal_penalty",
            "terminal_decrease",
            "terminal_progress",
            "prediction",
            "rk4_steps",
            "state_margin",
            "graph",
            "warm_start",
            "cold_start",
        ),
    ),
    "KiteParameters": (k.KiteParameters, ("glide_ratio", "tether_length")),
    "lemniscate": (k.lemniscate, ("h", "a", "kite", "wind", "u_gamma_max", "check_admissibility")),
    "circle": (k.circle, ("theta0", "phi0", "radius", "kite", "wind", "u_gamma_max")),
    "Path": (
        lambda **kw: Path(**{"family": PATH.family, "parameters": PATH.parameters, **kw}),
        ("family", "parameters", "kite", "wind", "u_gamma_max", "check_admissibility"),
    ),
    "Phase": (
        lambda **kw: Phase(**{"name": "p", "path": PATH, "duration": 1.0, **kw}),
        ("name", "path", "duration", "reel_rate"),
    ),
    "ConstantWind": (k.ConstantWind, ("speed", "direction")),
    "GustyWind": (k.GustyWind, ("speed", "direction", "intensity", "seed", "modes")),
    "GaussianNoiseSensor": (comp.GaussianNoiseSensor, ("sigma_q", "sigma_L", "sigma_wind", "seed")),
    "PassThroughEstimator": (comp.PassThroughEstimator, ("wind",)),
    "DelayActuator": (comp.DelayActuator, ("samples", "initial")),
    "DelayActuator.of_duration": (
        lambda **kw: comp.DelayActuator.of_duration(**{"dead_time": 0.1, "dt": 0.05, **kw}),
        ("dead_time", "dt", "initial"),
    ),
    "RateLimitActuator": (
        lambda **kw: comp.RateLimitActuator(**{"max_rate": 1.0, **kw}),
        ("max_rate", "limit", "initial"),
    ),
    "ActuatorChain": (comp.ActuatorChain, ("stages",)),
    "MPFController": (lambda **kw: k.MPFController(**{"path": PATH, **kw}), ("path", "kite", "config", "fallback")),
    "simulate": (
        lambda **kw: simulate(**{"controller": _NoStep(), "q0": Q0, "phases": [Phase("p", PATH, 1.0)], **kw}),
        ("controller", "q0", "phases", "wind", "plant", "sensor", "estimator", "actuator"),
    ),
}


class _NoStep:
    """A controller that refuses to be stepped: ``simulate`` must reject bad arguments before the loop."""

    config = k.MPFCConfig()
    kite = k.KiteParameters()

    def reset(self, tau: float | None = None) -> None:
        pass

    def set_path(self, path: Path) -> None:
        pass

    def step(self, q: Any, **kwargs: Any) -> k.StepResult:
        raise _ReachedLoopError


class _ReachedLoopError(Exception):
    """``simulate`` accepted its arguments and reached the loop."""


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy overflow while checking absurd paths
@_settings(CONSTRUCTOR_EXAMPLES)
@given(
    target=st.sampled_from(sorted(_FIELDS)),
    data=st.data(),
)
def test_constructors_raise_only_library_errors(target: str, data: st.DataObject) -> None:
    build, fields = _FIELDS[target]
    names = data.draw(st.lists(st.sampled_from(fields), min_size=1, max_size=2, unique=True), label="fields")
    kwargs = {n: data.draw(_bad, label=n) for n in names}
    with contextlib.suppress(k.KiteMPFCError, _ReachedLoopError):
        build(**kwargs)
