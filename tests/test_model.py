"""Kite model: Appendix formula, finite differences, consistency with eq. (1), input checks."""

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import kitempfc as k
from kitempfc.system.model import check_state, dynamics, speed, wind_components, wrap_angle

thetas = st.floats(0.0, 1.5)
phis = st.floats(-1.5, 1.5)
gammas = st.floats(-math.pi, math.pi)


def appendix_speed(theta, phi, gamma, v, E, L):
    """The Appendix formula of the paper, written out literally (wind along x)."""
    a = np.array([math.cos(gamma), math.sin(gamma), -E])
    b = np.array([-math.sin(theta) * math.cos(phi), -math.sin(phi), -math.cos(theta) * math.cos(phi)])
    return v / L * float(a @ b)


@settings(max_examples=200, deadline=None)
@given(thetas, phis, gammas, st.floats(0.0, 30.0), st.floats(1.0, 10.0), st.floats(10.0, 500.0))
def test_speed_matches_appendix(theta, phi, gamma, v, E, L):
    s = speed((theta, phi, gamma), (v, 0.0), E, L, 0.0)
    assert s == pytest.approx(appendix_speed(theta, phi, gamma, v, E, L), rel=1e-12, abs=1e-12)


def test_wind_components_rotate_with_direction():
    # wind along y seen at phi = pi/2 is like wind along x at phi = 0
    a = wind_components(0.3, math.pi / 2 - 1e-12, (0.0, 7.0))
    b = wind_components(0.3, 0.0, (7.0, 0.0))
    np.testing.assert_allclose(a, b, atol=1e-9)
    # total magnitude is preserved
    w = np.array(wind_components(0.4, 0.7, (3.0, -4.0)))
    assert np.linalg.norm(w) == pytest.approx(5.0)


def test_reel_rate_reduces_speed():
    s0 = speed((0.5, 0.1, 0.3), (10.0, 0.0), 5.0, 100.0, 0.0)
    s1 = speed((0.5, 0.1, 0.3), (10.0, 0.0), 5.0, 100.0, 0.5)
    assert s0 - s1 == pytest.approx(5.0 * 0.5 / 100.0)


def test_dynamics_against_finite_differences():
    """The symbolic Jacobian agrees with central finite differences of the numeric model."""
    q = ca.SX.sym("q", 3)
    u = ca.SX.sym("u")
    s = speed(q, (10.0, 0.0), 5.0, 100.0, 0.0)
    f = ca.Function("f", [q, u], [dynamics(q, u, s)])
    J = ca.Function("J", [q, u], [ca.jacobian(dynamics(q, u, s), q)])
    rng = np.random.default_rng(1)
    for _ in range(20):
        q0 = np.array([rng.uniform(0.05, 1.4), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3)])
        u0 = rng.uniform(-5, 5)
        num = np.zeros((3, 3))
        h = 1e-6
        for i in range(3):
            d = np.zeros(3)
            d[i] = h
            fp = dynamics(q0 + d, u0, speed(q0 + d, (10.0, 0.0), 5.0, 100.0))
            fm = dynamics(q0 - d, u0, speed(q0 - d, (10.0, 0.0), 5.0, 100.0))
            num[:, i] = (fp - fm) / (2 * h)
        np.testing.assert_allclose(np.array(J(q0, u0)), num, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(np.array(f(q0, u0)).ravel(), dynamics(q0, u0, speed(q0, (10.0, 0.0), 5.0, 100.0)))


@settings(max_examples=100, deadline=None)
@given(thetas, phis, gammas, st.floats(0.01, 1.0))
def test_heading_consistent_with_eq1(theta, phi, gamma, s):
    """gamma = atan2(phi_dot cos(theta), theta_dot) (eq. 1) and |S(theta) q_dot| = s."""
    qd = dynamics((theta, phi, gamma), 0.0, s)
    assert wrap_angle(math.atan2(qd[1] * math.cos(theta), qd[0]) - gamma) == pytest.approx(0.0, abs=1e-9)
    assert math.hypot(qd[0], qd[1] * math.cos(theta)) == pytest.approx(s, rel=1e-12)


@given(st.floats(-100.0, 100.0))
def test_wrap_angle_range(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)


@pytest.mark.parametrize(
    ("q", "match"),
    [
        ((math.nan, 0.0, 0.0), "theta = nan is not finite"),
        ((0.3, math.inf, 0.0), "phi = inf is not finite"),
        ((-0.1, 0.0, 0.0), "elevation theta = -0.1 rad is outside Q"),
        ((math.pi / 2, 0.0, 0.0), "allowed 0 <= theta < pi/2"),
        ((0.3, 1.6, 0.0), "azimuth phi = 1.6 rad is outside Q"),
        ((0.3, 0.0), "must have 3 entries"),
    ],
)
def test_check_state_rejects(q, match):
    with pytest.raises(k.StateError, match=match):
        check_state(q)


def test_kite_parameters_validated():
    with pytest.raises(k.ConfigurationError, match=r"tether_length L must be > 0 \(in m\), got -5"):
        k.KiteParameters(tether_length=-5)
    with pytest.raises(k.ConfigurationError, match="glide_ratio"):
        k.KiteParameters(glide_ratio=0)
    with pytest.raises(ValueError):  # errors are ValueErrors too
        k.KiteParameters(glide_ratio=math.nan)
    assert k.KiteParameters(glide_ratio="4.5").glide_ratio == 4.5  # converted once, at construction


def test_wind_models():
    np.testing.assert_allclose(k.ConstantWind(10.0)(3.0), [10.0, 0.0])
    np.testing.assert_allclose(k.ConstantWind(2.0, math.pi / 2)(0.0), [0.0, 2.0], atol=1e-12)
    g1, g2 = k.GustyWind(seed=3), k.GustyWind(seed=3)
    np.testing.assert_array_equal(g1(1.7), g2(1.7))
    samples = np.array([g1(t) for t in np.linspace(0, 600, 6001)])
    assert samples[:, 0].mean() == pytest.approx(10.0, abs=0.5)
    assert 0.3 < samples[:, 0].std() < 2.5
    with pytest.raises(k.ConfigurationError, match="wind speed must be >= 0"):
        k.ConstantWind(-1.0)


def test_check_state_copies():
    q = np.array([0.5, 0.1, 7.0])
    out = check_state(q)
    out[2] = 0.0
    assert q[2] == 7.0


def test_scalar_fast_path_matches_numpy():
    """Python floats take the math path; it gives the numpy result."""
    q = (0.5, 0.1, 0.3)
    s_math = speed(q, (10.0, 2.0), 5.0, 100.0, 0.5)
    s_np = speed(np.array(q)[:, None], np.array([10.0, 2.0]), 5.0, 100.0, 0.5)
    assert type(s_math) is float
    assert s_math == pytest.approx(float(s_np[0]), rel=1e-15)
    np.testing.assert_allclose(dynamics(q, 1.0, 0.3), dynamics(np.array(q), 1.0, 0.3), rtol=1e-15)
