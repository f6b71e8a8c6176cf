"""The closed loop's seams: user plant, noisy sensor, estimator, delaying actuator, simulator step, on_step, tau0."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

import kitempfc as k
from kitempfc.errors import ConfigurationError
from kitempfc.sim.components import (
    ActuatorChain,
    DelayActuator,
    GaussianNoiseSensor,
    IdealActuator,
    PassThroughEstimator,
    PerfectSensor,
    RateLimitActuator,
)
from kitempfc.sim.interfaces import Actuator, Estimator, KitePlant, PlantState, Sensor, StepRecord
from kitempfc.sim.simulate import SimulationResult
from kitempfc.system.model import speed

Q0 = (0.8, 0.0, 1.5)
PATH = k.lemniscate()
SIGMA = 0.002  # rad
DELAY = 2  # simulator steps
DT = 0.02  # s: the controller (0.1 s) runs every 5 steps


class LaggedTurnKite:
    """A user plant: the kinematic kite whose turn rate follows the command with a first-order lag.

    State ``(theta, phi, gamma, omega, L)``: ``gamma_dot = omega``, ``omega_dot = (u_gamma - omega) / lag``;
    RK4 with ``substeps`` sub-steps; ``omega`` starts at 0 and is not reported.
    """

    def __init__(self, glide_ratio: float = 5.0, lag: float = 0.02, substeps: int = 4) -> None:
        self.E, self.lag, self.substeps = glide_ratio, lag, substeps
        self._x = np.zeros(5)

    def reset(self, q0: np.ndarray, L0: float) -> PlantState:
        self._x = np.array([q0[0], q0[1], q0[2], 0.0, L0], dtype=float)
        return PlantState(self._x[:3].copy(), float(L0))

    def _rhs(self, x: np.ndarray, u: float, wind: np.ndarray, z: float) -> np.ndarray:
        s = speed(x[:3], wind, self.E, x[4], z)
        return np.array([s * math.cos(x[2]), s * math.sin(x[2]) / math.cos(x[0]), x[3], (u - x[3]) / self.lag, z])

    def advance(self, u_gamma: float, *, wind: np.ndarray, reel_rate: float, dt: float) -> PlantState:
        h, x = dt / self.substeps, self._x
        for _ in range(self.substeps):
            k1 = self._rhs(x, u_gamma, wind, reel_rate)
            k2 = self._rhs(x + h / 2 * k1, u_gamma, wind, reel_rate)
            k3 = self._rhs(x + h / 2 * k2, u_gamma, wind, reel_rate)
            k4 = self._rhs(x + h * k3, u_gamma, wind, reel_rate)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self._x = x
        return PlantState(x[:3].copy(), float(x[4]))


def _rms_after(res: SimulationResult, t0: float = 10.0) -> float:
    late = res.t >= t0
    return math.sqrt(float(np.mean(np.sum(res.e[late] ** 2, axis=1))))


def _arrays(res: SimulationResult) -> dict[str, np.ndarray]:
    skip = {"solve_time", "wall_time", "phases", "name", "meta"}  # timings differ run to run
    return {f.name: np.asarray(getattr(res, f.name)) for f in fields(res) if f.name not in skip}


@pytest.fixture(scope="module")
def ctrl() -> k.MPFController:
    return k.MPFController(PATH)


@pytest.fixture(scope="module")
def nominal(ctrl: k.MPFController) -> SimulationResult:
    return k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 30.0)])


def _noisy(ctrl: k.MPFController, seed: int, *, on_step=None) -> SimulationResult:
    return k.simulate(
        ctrl,
        Q0,
        [k.Phase("fly", PATH, 30.0)],
        plant=LaggedTurnKite(),
        sensor=GaussianNoiseSensor(sigma_q=SIGMA, seed=seed),
        actuator=DelayActuator(DELAY),
        dt=DT,
        on_step=on_step,
    )


@pytest.fixture(scope="module")
def noisy(ctrl: k.MPFController) -> SimulationResult:
    return _noisy(ctrl, seed=1)


# ----------------------------------------------------------------- defaults
def test_explicit_defaults_are_bit_identical(ctrl: k.MPFController, nominal: SimulationResult) -> None:
    seen: list[StepRecord] = []
    res = k.simulate(
        ctrl,
        Q0,
        [k.Phase("fly", PATH, 30.0)],
        plant=k.Plant(ctrl.kite),
        sensor=PerfectSensor(),
        estimator=PassThroughEstimator(),
        actuator=IdealActuator(),
        dt=ctrl.config.dt,
        tau0=None,
        on_step=seen.append,
    )
    a, b = _arrays(nominal), _arrays(res)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert len(seen) == res.t.size
    # the perfect loop: the controller saw the truth, the plant got the command
    np.testing.assert_array_equal(res.q_measured, res.q)
    np.testing.assert_array_equal(res.q_estimated, res.q)
    np.testing.assert_array_equal(res.wind_estimated, res.wind)
    np.testing.assert_array_equal(res.e_estimated, res.e)
    np.testing.assert_array_equal(res.u_gamma_applied, res.u[:, 1])
    assert res.sampled.all()


def test_components_satisfy_the_protocols() -> None:
    assert isinstance(k.Plant(), KitePlant) and isinstance(LaggedTurnKite(), KitePlant)
    assert isinstance(PerfectSensor(), Sensor) and isinstance(GaussianNoiseSensor(0.1), Sensor)
    assert isinstance(PassThroughEstimator(), Estimator)
    for a in (IdealActuator(), DelayActuator(2), RateLimitActuator(10.0), ActuatorChain((DelayActuator(1),))):
        assert isinstance(a, Actuator)


def test_configurations_are_frozen_and_hashable() -> None:
    s1, s2 = GaussianNoiseSensor(sigma_q=(0.1, 0.2, 0.3), seed=4), GaussianNoiseSensor(sigma_q=(0.1, 0.2, 0.3), seed=4)
    assert s1 == s2 and hash(s1) == hash(s2) and s1 != GaussianNoiseSensor(sigma_q=(0.1, 0.2, 0.3), seed=5)
    assert GaussianNoiseSensor(0.1).sigma_q == (0.1, 0.1, 0.1)
    assert hash(DelayActuator(3)) == hash(DelayActuator(3))
    assert len({PassThroughEstimator(), PassThroughEstimator(k.ConstantWind(8.0)), IdealActuator()}) == 3
    with pytest.raises(AttributeError):
        s1.seed = 3  # type: ignore[misc]


# ---------------------------------------------------- noisy, delayed, own plant
def test_same_seed_same_run_other_seed_other_run(ctrl: k.MPFController, noisy: SimulationResult) -> None:
    again = _noisy(ctrl, seed=1)
    a, b = _arrays(noisy), _arrays(again)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    other = _noisy(ctrl, seed=2)
    assert not np.array_equal(noisy.q_measured, other.q_measured)
    assert not np.array_equal(noisy.q, other.q)


def test_the_plant_receives_the_command_delayed_exactly(noisy: SimulationResult) -> None:
    ua, u = noisy.u_gamma_applied, noisy.u[:, 1]
    np.testing.assert_array_equal(ua[DELAY:], u[:-DELAY])
    np.testing.assert_array_equal(ua[:DELAY], 0.0)  # the documented initial buffer
    assert not np.array_equal(ua, u)


def test_measurement_noise_has_the_configured_statistics(noisy: SimulationResult) -> None:
    s = noisy.sampled
    noise = (noisy.q_measured - noisy.q)[s]  # at a sample the measurement is of that row's state
    assert noise.shape == (300, 3)
    std = noise.std(axis=0, ddof=1)
    np.testing.assert_allclose(std, SIGMA, rtol=0.12)  # 300 draws per component: std of the estimate ~4 %
    assert np.all(np.abs(noise.mean(axis=0)) < 4 * SIGMA / math.sqrt(300))
    np.testing.assert_array_equal(noisy.q_estimated, noisy.q_measured)  # pass-through estimator
    np.testing.assert_array_equal(noisy.L[s], 100.0)  # sigma_L = 0: the tether length is exact


def test_multi_rate_loop_holds_the_command(noisy: SimulationResult) -> None:
    assert noisy.t.size == 1500 and noisy.dt == pytest.approx(DT)
    assert np.array_equal(np.nonzero(noisy.sampled)[0], np.arange(0, 1500, 5))
    held = noisy.u.reshape(300, 5, 2)
    np.testing.assert_array_equal(held, np.repeat(held[:, :1], 5, axis=1))
    assert len(set(noisy.solve_time.reshape(300, 5)[:, 1:].ravel()) - set(noisy.solve_time[noisy.sampled])) == 0


def test_the_closed_loop_is_degraded_but_still_follows(nominal: SimulationResult, noisy: SimulationResult) -> None:
    rms_nominal, rms_noisy = _rms_after(nominal), _rms_after(noisy)
    assert rms_nominal < 5e-3
    assert 5 * rms_nominal < rms_noisy < 0.15  # measurably worse, still on the path
    assert noisy.success.all()


def test_on_step_sees_every_controller_step(ctrl: k.MPFController) -> None:
    seen: list[StepRecord] = []
    res = _noisy(ctrl, seed=1, on_step=seen.append)
    assert [r.k for r in seen] == list(np.nonzero(res.sampled)[0])
    assert [r.t for r in seen] == list(res.t[res.sampled])
    np.testing.assert_array_equal(np.array([r.result.u for r in seen]), res.u[res.sampled])
    np.testing.assert_array_equal(np.array([r.measurement.q for r in seen]), res.q_measured[res.sampled])
    np.testing.assert_array_equal(np.array([r.estimate.q for r in seen]), res.q_estimated[res.sampled])


# ------------------------------------------------------- time step, tau0, wind
def test_a_finer_simulator_step_changes_the_plant_integration_only(
    ctrl: k.MPFController, nominal: SimulationResult
) -> None:
    fine = k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 30.0)], dt=0.025)
    assert fine.t.size == 4 * nominal.t.size
    sampled = fine.sampled
    np.testing.assert_array_equal(fine.t[sampled], nominal.t)
    # the same zero-order-hold loop: the finer plant integration differs by the RK4 error only
    np.testing.assert_allclose(fine.q[sampled][:50], nominal.q[:50], atol=1e-6)
    np.testing.assert_allclose(fine.tau[sampled][:50], nominal.tau[:50], atol=1e-6)
    assert _rms_after(fine) < 5e-3
    # solver statistics count controller samples, not simulator steps
    m_fine, m = k.compute_metrics(fine), k.compute_metrics(nominal)
    assert m_fine.iterations_mean == pytest.approx(float(np.mean(fine.iterations[sampled])))
    assert m_fine.iterations_max == int(np.max(fine.iterations[sampled]))
    assert m_fine.failures == m.failures == 0
    assert m_fine.solve_median == pytest.approx(float(np.median(fine.solve_time[sampled])))


def test_tau0_starts_the_virtual_point_there(ctrl: k.MPFController) -> None:
    res = k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 1.0)], tau0=1.25)
    assert res.tau[0] == 1.25


def test_the_controller_can_be_told_another_wind(ctrl: k.MPFController) -> None:
    res = k.simulate(
        ctrl, Q0, [k.Phase("fly", PATH, 2.0)], estimator=PassThroughEstimator(wind=k.ConstantWind(speed=8.0))
    )
    np.testing.assert_array_equal(res.wind, np.tile([10.0, 0.0], (res.t.size, 1)))
    np.testing.assert_array_equal(res.wind_estimated, np.tile([8.0, 0.0], (res.t.size, 1)))


def test_csv_keeps_its_columns_and_adds_the_loops(tmp_path, noisy: SimulationResult) -> None:
    cols = list(noisy.to_table())
    assert cols[:19] == [
        "t", "theta", "phi", "gamma", "tau", "u_tau", "u_gamma", "e_theta", "e_phi", "e_gamma",
        "L", "z", "s", "phase", "success", "iterations", "solve_time", "terminal_6d", "terminal_6e",
    ]  # fmt: skip
    assert {"theta_measured", "gamma_estimated", "wind_estimated_x", "u_gamma_applied", "sampled"} <= set(cols)
    noisy.write_csv(tmp_path / "run.csv")
    data = np.genfromtxt(tmp_path / "run.csv", delimiter=",", names=True)
    np.testing.assert_allclose(data["u_gamma_applied"], noisy.u_gamma_applied, atol=1e-9)


# ---------------------------------------------------------------- actuators
def test_rate_limit_and_chain() -> None:
    rl = RateLimitActuator(max_rate=10.0, limit=1.5)
    assert [rl.apply(5.0, 0.1) for _ in range(3)] == [1.0, 1.5, 1.5]
    rl.reset()
    assert rl.apply(-0.5, 0.1) == -0.5
    chain = ActuatorChain((RateLimitActuator(max_rate=10.0), DelayActuator(1, initial=0.25)))
    assert [chain.apply(5.0, 0.1) for _ in range(3)] == [0.25, 1.0, 2.0]
    chain.reset()
    assert chain.apply(5.0, 0.1) == 0.25
    assert DelayActuator.of_duration(0.049, 0.02).samples == 2


# ------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: DelayActuator(-1), r"delay samples must be an integer >= 0 .*got -1"),
        (lambda: DelayActuator(1.5), r"delay samples must be an integer >= 0 .*got 1\.5"),
        (lambda: DelayActuator.of_duration(-0.1, 0.02), r"actuator dead_time must be >= 0 \(in s\), got -0\.1"),
        (lambda: GaussianNoiseSensor(sigma_q=math.nan), r"sigma_q\[theta\] must be finite \(in rad\), got nan"),
        (lambda: GaussianNoiseSensor(sigma_q=(0.1, -0.1, 0.1)), r"sigma_q\[phi\] must be >= 0 \(in rad\), got -0\.1"),
        (lambda: GaussianNoiseSensor(sigma_q=(0.1, 0.1)), r"sigma_q must be one number or three"),
        (lambda: GaussianNoiseSensor(sigma_L=math.nan), r"sigma_L must be finite \(in m\), got nan"),
        (lambda: GaussianNoiseSensor(seed=-3), r"seed must be an integer >= 0, got -3"),
        (lambda: RateLimitActuator(max_rate=0.0), r"max_rate must be > 0 \(in rad/s\^2\), got 0\.0"),
        (lambda: ActuatorChain(("not an actuator",)), r"ActuatorChain needs one or more actuators"),
        (lambda: PassThroughEstimator(wind=3.0), r"estimator wind must be a WindModel"),  # type: ignore[arg-type]
    ],
)
def test_bad_components_are_refused(make, match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        make()


def test_bad_simulator_arguments_are_refused(ctrl: k.MPFController) -> None:
    ph = [k.Phase("fly", PATH, 1.0)]
    with pytest.raises(
        ConfigurationError, match=r"controller\.dt = 0\.1 s must be a whole multiple of .* dt = 0\.03 s"
    ):
        k.simulate(ctrl, Q0, ph, dt=0.03)
    with pytest.raises(ConfigurationError, match=r"dt = 0\.2 s \(ratio 0\.5\); allowed: dt = controller\.dt / m"):
        k.simulate(ctrl, Q0, ph, dt=0.2)
    with pytest.raises(ConfigurationError, match=r"simulator step dt must be > 0 \(in s\), got -0\.1"):
        k.simulate(ctrl, Q0, ph, dt=-0.1)
    with pytest.raises(ConfigurationError, match=r"tau0 must be finite, got nan"):
        k.simulate(ctrl, Q0, ph, tau0=math.nan)
    with pytest.raises(ConfigurationError, match=r"sensor must implement reset\(\) and measure"):
        k.simulate(ctrl, Q0, ph, sensor=object())  # type: ignore[arg-type]
    with pytest.raises(ConfigurationError, match=r"plant must implement reset\(q0, L0\) and advance"):
        k.simulate(ctrl, Q0, ph, plant=object())  # type: ignore[arg-type]


class _ShearField:
    """A position-dependent wind field: ``v_x = 2 + 0.1 z`` (z the height [m])."""

    def velocity(self, t: float, position: np.ndarray) -> np.ndarray:
        return np.array([2.0 + 0.1 * position[2], 0.0, 0.0])


def test_a_wind_field_is_sampled_at_the_kite(ctrl: k.MPFController) -> None:
    res = k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 2.0)], wind=_ShearField())
    height = res.L * np.sin(res.q[:, 0])
    np.testing.assert_allclose(res.wind[:, 0], 2.0 + 0.1 * height, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(res.wind[:, 1], 0.0)


class _SteeringPlant(LaggedTurnKite):
    input_kind = k.InputKind.STEERING

    def advance(self, u_gamma: float, *, wind: np.ndarray, reel_rate: float, dt: float) -> PlantState:
        state = super().advance(u_gamma, wind=wind, reel_rate=reel_rate, dt=dt)
        return state._replace(tether_force=1000.0 + u_gamma, steering=0.5)


def test_a_plant_of_another_input_kind_is_refused(ctrl: k.MPFController) -> None:
    with pytest.raises(ConfigurationError, match=r"commands the heading rate .* takes the set steering"):
        k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 1.0)], plant=_SteeringPlant())


def test_plant_outputs_are_logged(ctrl: k.MPFController) -> None:
    class Heading(_SteeringPlant):
        input_kind = k.InputKind.HEADING_RATE

    res = k.simulate(ctrl, Q0, [k.Phase("fly", PATH, 1.0)], plant=Heading())
    np.testing.assert_array_equal(res.tether_force, 1000.0 + res.u_gamma_applied)
    np.testing.assert_array_equal(res.steering, 0.5)
    assert np.isnan(res.power).all()
    cols = res.to_table()
    assert "tether_force" in cols and "steering" in cols and "power" not in cols
