"""Reference paths: Assumption 1 by construction, refusal of Assumptions 2-4 violations, heading wrap."""

import math

import casadi as ca
import numpy as np
import pytest

import kitempfc as k
from kitempfc.system.paths import Path, PathFamily, path_error


def test_lemniscate_matches_eq13():
    p = k.lemniscate(h=0.5, a=0.2)
    tau = np.linspace(0, 2 * np.pi, 17)
    q = p.reference(tau)
    np.testing.assert_allclose(q[:, 0], 0.5 + 0.2 * np.sin(2 * tau), atol=1e-14)
    np.testing.assert_allclose(q[:, 1], 0.8 * np.cos(tau), atol=1e-14)
    m = p.tangent(tau)
    np.testing.assert_allclose(m[:, 0], 0.4 * np.cos(2 * tau), atol=1e-14)
    np.testing.assert_allclose(m[:, 1], -0.8 * np.sin(tau), atol=1e-14)


@pytest.mark.parametrize("path", [k.lemniscate(), k.lemniscate(math.pi / 4), k.circle()])
def test_assumption1_heading(path):
    """gamma_ref = atan2(phi' cos(theta), theta') and d gamma_ref/d tau matches finite differences."""
    tau = np.linspace(0.01, 2 * np.pi, 400)
    q = path.reference(tau)
    m = path.tangent(tau)
    expected = np.arctan2(m[:, 1] * np.cos(q[:, 0]), m[:, 0])
    np.testing.assert_allclose(np.sin(q[:, 2] - expected), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.cos(q[:, 2] - expected), 1.0, atol=1e-12)
    h = 1e-6
    fd = (path.reference(tau + h)[:, 2] - path.reference(tau - h)[:, 2]) / (2 * h)
    np.testing.assert_allclose(m[:, 2], fd, rtol=1e-5, atol=1e-5)


def test_circle_heading_is_continuous_through_pi():
    c = k.circle()
    tau = np.linspace(0.0, 4 * np.pi, 4001)
    g = c.reference(tau)[:, 2]
    assert np.max(np.abs(np.diff(g))) < 0.01  # no 2*pi jumps
    assert c.winding == -1
    assert g[-1] - g[0] == pytest.approx(-4 * np.pi, abs=1e-6)
    m = c.tangent(tau)
    raw = np.arctan2(m[:, 1] * np.cos(c.reference(tau)[:, 0]), m[:, 0])
    assert np.max(np.abs(np.diff(raw))) > 6.0  # the raw atan2 does jump


def test_path_error_wraps_heading():
    e = path_error([0.5, 0.0, math.pi - 0.05], [0.5, 0.0, -math.pi + 0.05])
    assert e[2] == pytest.approx(-0.1)


def test_assumption2_refused():
    # theta = h + a sin(tau)^3, phi = a cos(tau)^3 ... stands still at tau = 0? use a cusp path
    fam = PathFamily(lambda t, p: 0.5 + 0.1 * ca.sin(t) ** 3, lambda t, p: 0.3 * ca.cos(t) ** 3, name="astroid")
    with pytest.raises(k.PathAssumptionError, match="Assumption 2") as err:
        Path(fam)
    assert err.value.assumption == 2
    assert min(abs(err.value.tau - c) for c in (0, math.pi / 2, math.pi, 3 * math.pi / 2, 2 * math.pi)) < 1e-3


def test_assumption3_refused_and_names_tau():
    with pytest.raises(k.PathAssumptionError, match=r"Assumption 3.*theta_ref = -0\.") as err:
        k.lemniscate(h=0.1, a=0.2)
    assert err.value.assumption == 3
    assert 0 < err.value.tau < 2 * math.pi
    assert 0.1 + 0.2 * math.sin(2 * err.value.tau) < 0
    with pytest.raises(k.PathAssumptionError, match="phi_ref"):
        k.lemniscate(h=0.5, a=0.45)


def test_non_periodic_refused():
    fam = PathFamily(lambda t, p: 0.5 + 0.01 * t, lambda t, p: 0.2 * ca.cos(t), name="drift")
    with pytest.raises(k.PathAssumptionError, match="not periodic"):
        Path(fam)


def test_assumption4_refused():
    # a tiny, fast-turning circle needs more than the turn-rate limit
    with pytest.raises(k.PathAssumptionError, match="Assumption 4") as err:
        k.circle(radius=0.01, u_gamma_max=20.0)
    assert err.value.assumption == 4
    assert "required turn rate" in str(err.value)
    # the same path is fine for a kite that can turn fast enough, or without the check
    k.circle(radius=0.01, u_gamma_max=100.0)
    k.circle(radius=0.01, check_admissibility=False)
    # no wind: the kite cannot fly
    with pytest.raises(k.PathAssumptionError, match="speed"):
        k.lemniscate(wind=(0.0, 0.0))


def test_with_parameters_shares_family():
    a = k.lemniscate()
    b = a.with_parameters(h=math.pi / 4)
    assert b.family is a.family
    assert b.parameters["h"] == pytest.approx(math.pi / 4)
    with pytest.raises(k.ConfigurationError, match="no parameter 'x'"):
        a.with_parameters(x=1.0)


def test_closest_tau_and_distance():
    p = k.lemniscate()
    tau = 1.0
    q = p.reference(tau).copy()
    assert p.closest_tau(q) == pytest.approx(tau, abs=1e-6)
    # offset along the normal: distance equals the offset
    m = p.tangent(tau)
    n = np.array([-m[1], m[0]]) / np.hypot(m[0], m[1])
    q2 = q.copy()
    q2[:2] += 0.01 * n
    assert p.distance(q2) == pytest.approx(0.01, rel=1e-3)


def test_user_path_with_bad_expression():
    with pytest.raises(k.ConfigurationError, match="casadi functions"):
        PathFamily(lambda t, p: math.sin(t), lambda t, p: t, name="bad")
    with pytest.raises(k.ConfigurationError, match="missing"):
        Path(k.lemniscate().family, {"h": 0.5})
