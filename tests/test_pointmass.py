"""The dynamic point-mass kite on a reeling tether (kitempfc.system.pointmass) and the V3 parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

import kitempfc as k
from kitempfc.errors import ConfigurationError
from kitempfc.sim.simulate import Phase, simulate
from kitempfc.system.model import speed
from kitempfc.system.plants import InputKind
from kitempfc.system.pointmass import DepowerRule, PointMassKitePlant, PointMassParameters, quasi_steady
from kitempfc.system.steering import SteeringActuatorParameters, SteeringMap, TurnLaw
from kitempfc.system.v3 import V3_CD_POWERED, V3_CL_POWERED, V3_TETHER_LINEAR_MASS, tether_drag_share
from kitempfc.system.wind import ConstantWind

WIND = np.array([9.0, 0.0])


def _light(mass: float) -> PointMassParameters:
    """A kite of ``mass`` without tether mass and drag, flying straight (no yaw offset), no gravity."""
    return PointMassParameters(
        kite_mass=mass,
        kcu_mass=0.0,
        tether_linear_mass=0.0,
        tether_diameter=0.0,
        gravity=0.0,
        side_force=0.0,
        turn=TurnLaw(0.179, 0.0, 0.0, 0.0),
        actuator=SteeringActuatorParameters.ideal(),
    )


def _fly(params: PointMassParameters, q0: list[float], z: float, steps: int, substeps: int) -> list:
    plant = PointMassKitePlant(params, substeps=substeps)
    plant.reset(np.array(q0), 200.0)
    return [plant.advance(0.0, wind=WIND, reel_rate=z, dt=0.1) for _ in range(steps)]


def test_v3_parameters_from_the_data_set() -> None:
    p = PointMassParameters()
    assert p.kite_mass + p.kcu_mass == pytest.approx(36.2)  # 11 + 3.2 + 19.2 + 2.8 kg
    assert p.area == 19.75
    assert pytest.approx(724 * math.pi * 0.005**2) == V3_TETHER_LINEAR_MASS
    # identified C_L = 0.579, C_D = 0.136 with the tether (traction, mean L 284 m); the tether share taken out
    assert V3_CL_POWERED == 0.579
    assert V3_CD_POWERED + tether_drag_share(284.0) == pytest.approx(0.136, rel=1e-12)
    assert tether_drag_share(284.0) == pytest.approx(1.1 * 0.01 * 284 / (4 * 19.75))
    assert p.coefficients(-1.0) == (p.cl_depowered, p.cd_depowered)
    assert p.coefficients(0.5) == (p.cl_powered, p.cd_powered)
    assert PointMassParameters(depower=DepowerRule.POWERED).coefficients(-1.0) == (p.cl_powered, p.cd_powered)
    slow = PointMassParameters(depower_reel_rate=1.5)  # a slow reel-in flies powered, the pumping's depowers
    assert slow.coefficients(-1.0) == (p.cl_powered, p.cd_powered)
    assert slow.coefficients(-2.0) == (p.cl_depowered, p.cd_depowered)
    with pytest.raises(ConfigurationError, match="depower_reel_rate"):
        PointMassParameters(depower_reel_rate=-1.0)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("kite_mass", -1.0, "kite_mass"),
        ("cl_powered", 0.0, "cl_powered"),
        ("cd_depowered", -0.1, "cd_depowered"),
        ("area", 0.0, "area"),
        ("air_density", math.nan, "air_density"),
        ("tether_linear_mass", -0.01, "tether_linear_mass"),
        ("steering_loss", 5.0, "steering_loss"),
        ("depower", "reel", "DepowerRule"),
    ],
)
def test_refuses_meaningless_parameters(field: str, value: object, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        PointMassParameters(**{field: value})  # type: ignore[arg-type]


def test_refuses_zero_total_mass_and_unflyable_start() -> None:
    with pytest.raises(ConfigurationError, match="kcu_mass"):
        PointMassParameters(kite_mass=0.0, kcu_mass=0.0)
    plant = PointMassKitePlant()
    plant.reset(np.array([0.5, 0.0, 0.0]), 200.0)
    with pytest.raises(ConfigurationError, match="quasi-steady"):
        plant.advance(0.0, wind=np.array([2.0, 0.0]), reel_rate=3.0, dt=0.1)  # reeling out faster than the wind


@pytest.mark.parametrize(("mass", "tol"), [(4.0, 0.05), (1.0, 0.015)])
def test_massless_limit_is_the_paper_speed_law_and_quasi_steady_force(mass: float, tol: float) -> None:
    """Heading north on phi = 0 (no crosswind): v_k -> the kinematic law, E = C_L/C_D; F_t -> 1/2 rho A C_R v_a^2."""
    p = _light(mass)
    states = _fly(p, [0.3, 0.0, 0.0], 1.0, 20, 40)
    E = p.cl_powered / p.cd_powered
    cr = math.hypot(p.cl_powered, p.cd_powered)
    for st in states[5:]:
        assert abs(st.q[1]) < 1e-9 and abs(st.q[2]) < 1e-9  # stays on the meridian, heading north
        vk_law = float(speed(st.q, WIND, E, st.L, 1.0)) * st.L
        w_r = 9.0 * math.cos(st.q[0])
        va = (w_r - 1.0) * math.hypot(1.0, E)
        force = 0.5 * p.air_density * p.area * cr * va**2
        assert st.kite_speed == pytest.approx(vk_law, rel=tol)
        assert st.airspeed == pytest.approx(va, rel=tol)
        assert st.tether_force == pytest.approx(force, rel=tol)


def test_massless_limit_error_shrinks_with_the_mass() -> None:
    errs = {}
    for mass in (4.0, 1.0):
        states = _fly(_light(mass), [0.3, 0.0, 0.0], 1.0, 20, 40)
        E = _light(mass).cl_powered / _light(mass).cd_powered
        errs[mass] = max(abs(st.kite_speed / (float(speed(st.q, WIND, E, st.L, 1.0)) * st.L) - 1) for st in states[5:])
    assert errs[1.0] < errs[4.0] / 2  # the lag of the speed behind the quasi-steady value scales with m


def test_crosswind_flight_matches_the_quasi_steady_state() -> None:
    """Flying east across the wind: the velocity follows the massless equilibrium of the wing heading."""
    p = _light(1.0)
    plant = PointMassKitePlant(p, substeps=40)
    plant.reset(np.array([0.4, -0.3, 1.4]), 200.0)
    for _ in range(10):
        st = plant.advance(0.0, wind=WIND, reel_rate=0.5, dt=0.1)
    qs = quasi_steady(p, st.q, st.L, WIND, 0.5)
    assert st.kite_speed == pytest.approx(qs.kite_speed, rel=0.01)
    assert st.tether_force == pytest.approx(qs.tether_force, rel=0.01)
    assert plant.state[5] == pytest.approx(qs.wing_heading, abs=0.01)
    # the paper's law neglects the crosswind: it differs from the equilibrium by O(w_perp^2 / (E W))
    E = p.cl_powered / p.cd_powered
    law = float(speed(st.q, WIND, E, st.L, 0.5)) * st.L
    assert abs(law - qs.kite_speed) < 0.02 * qs.kite_speed


def test_power_sign_and_heavy_kite_outputs() -> None:
    plant = PointMassKitePlant()
    assert plant.input_kind is InputKind.STEERING
    plant.reset(np.array([0.4, 0.0, 1.5]), 250.0)
    out = plant.advance(0.0, wind=WIND, reel_rate=1.5, dt=0.1)
    assert out.tether_force > 1000 and out.power == pytest.approx(out.tether_force * 1.5)  # reel-out: power > 0
    plant.reset(np.array([0.6, 0.0, 0.0]), 250.0)
    back = plant.advance(0.0, wind=WIND, reel_rate=-2.0, dt=0.1)
    assert back.tether_force > 0 and back.power < 0  # reel-in against the (depowered) pull costs energy
    assert back.tether_force < out.tether_force
    # gravity: the heavy kite pulls less than the massless equilibrium at the same state when climbing
    qs = quasi_steady(plant.parameters, out.q, out.L, WIND, 1.5)
    assert out.tether_force < qs.tether_force


def test_cost_per_step() -> None:
    import time

    plant = PointMassKitePlant()
    plant.reset(np.array([0.4, 0.0, 1.5]), 250.0)
    t0 = time.process_time()
    for i in range(200):
        plant.advance(0.1 * math.sin(0.1 * i), wind=WIND, reel_rate=1.0, dt=0.1)
    per_step = (time.process_time() - t0) / 200
    bound = 5e-4 if plant.compile_report.mode != "interpreted" else 5e-3
    assert per_step < bound  # CPU time (docs/plants.md has the measured cost)


@pytest.mark.slow
def test_mpfc_flies_the_point_mass_kite() -> None:
    from kitempfc.data.replay import fitted_lemniscate

    params = PointMassParameters(actuator=SteeringActuatorParameters(dead_time=0.5, rate_limit=2.0))
    E = params.cl_powered / (params.cd_powered + tether_drag_share(200.0))
    kite = k.KiteParameters(glide_ratio=E, tether_length=200.0)
    path = fitted_lemniscate(0.45, 0.15, 0.7, kite=kite, wind=(10.0, 0.0), u_gamma_max=1.5, check_admissibility=False)
    ctrl = k.MPFController(path, kite, k.MPFCConfig(dead_time=0.5, u_gamma_max=1.5))
    plant = PointMassKitePlant(params, steering_map=SteeringMap(TurnLaw(0.179, 0.0049, 0.0, 0.0), 0.35))
    res = simulate(
        ctrl,
        [0.5, 0.0, 1.6],
        [Phase("fly", path, 30.0)],
        wind=ConstantWind(10.0, 0.0),
        plant=plant,
        tether_length=200.0,
        dt=0.1,
    )
    assert res.t[-1] == pytest.approx(29.9)  # 30 s without leaving Q
    assert np.all(res.tether_force > 0) and np.all(np.isfinite(res.power))
    m = k.compute_metrics(res)
    assert m.failures == 0
    assert float(np.median(res.kite_speed)) > 15.0
