"""Golden numbers: the README's results table, as measured, with explicit tolerances.

These pin the closed-loop behaviour of the four paper scenarios (``kitempfc reproduce``),
so that a restructuring of the solver, the simulator or the metrics that changes what the
controller does shows up here. Times are on the sample grid (dt = 0.1 s): they must match
to one sample at most. Errors are relative: the iterates are deterministic, so 2 % leaves
room only for rounding differences of the compiled code, not for a changed algorithm.
"""

import math

import pytest

import kitempfc as k

pytestmark = pytest.mark.slow

# scenario: (converge [s], RMS after conv. [rad], max after conv. [rad], recovery times [s], iterations mean)
GOLDEN = {
    "nominal": (0.8, 5.43e-4, 4.12e-3, (), 7.49),
    "sampled-speed": (0.8, 8.37e-4, 4.07e-3, (), 7.78),
    "pumping-cycle": (0.8, 8.76e-4, 8.01e-3, (1.0, 0.7, 0.9), 7.39),
    "no-terminal": (0.8, 5.47e-4, 4.12e-3, (), 2.97),
}


@pytest.fixture(scope="module")
def metrics():
    return {name: k.compute_metrics(k.run_scenario(name)) for name in GOLDEN}


@pytest.mark.parametrize("name", list(GOLDEN))
def test_readme_results_table(metrics, name):
    conv, rms, peak, recovery, iters = GOLDEN[name]
    m = metrics[name]
    assert m.failures == 0
    assert m.converge_time == pytest.approx(conv, abs=0.05)
    assert m.rms_after_convergence == pytest.approx(rms, rel=0.02)
    assert m.max_after_convergence == pytest.approx(peak, rel=0.02)
    assert len(m.recovery_times) == len(recovery)
    for got, want in zip(m.recovery_times, recovery, strict=True):
        assert got == pytest.approx(want, abs=0.05)
    assert m.iterations_mean == pytest.approx(iters, abs=0.1)
    assert math.isfinite(m.distance_final) and m.distance_final < 1e-3
