"""Bring your own kite: the dynamic steering model identified from logs (kitempfc.experiments.identify_model).

Two plants give the logs: the library's point-mass V3 and a kite written here (an air-relative kite
whose course follows the wing through a sideslip lag, with its own turn and speed laws and its own
actuator), which the library's model was not derived from. Each is identified from a flight of the
nominal controller and then flown with its identified model.
"""

from __future__ import annotations

import math
from pathlib import Path as FsPath

import numpy as np
import pytest

import kitempfc as k
from kitempfc.analysis.metrics import distance_series
from kitempfc.cli import main
from kitempfc.errors import ConfigurationError, DataError
from kitempfc.experiments.identify_model import ControlLog, IdentifiedModel, identify_model
from kitempfc.ocp.dynamic_steering import GRAVITY, DynamicSteeringModel
from kitempfc.sim.interfaces import PlantState
from kitempfc.system.model import wind_components
from kitempfc.system.plants import InputKind

PATH = k.lemniscate(h=0.6, a=-0.1, check_admissibility=False)
TAU0 = math.pi / 2


class SlipKite:
    """A kite written for the test: wing heading ``psi`` turned by the steering, the course following it
    through a sideslip lag, the air-relative speed relaxing to ``E W`` with gravity; an actuator with a dead
    time, a lag and a rate limit. Input: the set steering."""

    input_kind = InputKind.STEERING

    def __init__(self, *, gain: float = 0.15, E: float = 5.0, ell: float = 40.0, kg: float = 0.9) -> None:
        self.gain, self.E, self.ell, self.kg = gain, E, ell, kg
        self.dead, self.lag, self.rate = 0.6, 0.15, 0.4
        self.slip = 0.15  # time constant [s] of the course behind the wing

    def reset(self, q0: np.ndarray, L0: float) -> PlantState:
        th, ph, ga = (float(x) for x in q0)
        _, _, w_r = wind_components(th, ph, (10.0, 0.0))
        u = self.E * (w_r - 1.0)
        self.x = np.array([th, ph, ga, ga, u])  # theta, phi, chi (course of the air-relative velocity), psi, u
        self.L, self.delta, self.buffer = float(L0), 0.0, []
        return self._state(np.array([10.0, 0.0]))

    def _state(self, wind: np.ndarray) -> PlantState:
        th, ph, chi, _, u = self.x
        w_n, w_e, _ = wind_components(th, ph, (float(wind[0]), float(wind[1])))
        v_n, v_e = w_n + u * math.cos(chi), w_e + u * math.sin(chi)
        q = np.array([th, ph, math.atan2(v_e, v_n)])
        return PlantState(q, self.L, kite_speed=math.hypot(v_n, v_e), steering=self.delta)

    def advance(self, u_cmd: float, *, wind: np.ndarray, reel_rate: float, dt: float) -> PlantState:
        self.buffer.append(float(u_cmd))
        d = round(self.dead / dt)
        target = self.buffer.pop(0) if len(self.buffer) > d else 0.0
        step = (target - self.delta) * -math.expm1(-dt / self.lag)
        self.delta += min(max(step, -self.rate * dt), self.rate * dt)
        h = dt / 5
        for _ in range(5):
            th, ph, chi, psi, u = self.x
            w_n, w_e, w_r = wind_components(th, ph, (float(wind[0]), float(wind[1])))
            W = w_r - reel_rate
            va = math.hypot(u, W)
            psi_dot = self.gain * va * self.delta
            chi_dot = math.sin(psi - chi) / self.slip + 0.3 * GRAVITY * math.cos(th) * math.sin(chi) / max(u, 3.0)
            u_dot = (self.E * W - u) * va / self.ell - self.kg * GRAVITY * math.cos(th) * math.cos(chi)
            v_n, v_e = w_n + u * math.cos(chi), w_e + u * math.sin(chi)
            self.x = self.x + h * np.array([v_n / self.L, v_e / (self.L * math.cos(th)), chi_dot, psi_dot, u_dot])
            self.x[4] = max(self.x[4], 1.0)
        self.L += reel_rate * dt
        return self._state(wind)


def _fly(plant, model: DynamicSteeringModel, E: float, dead_time: float, duration: float) -> k.SimulationResult:
    cfg = k.MPFCConfig(
        horizon=10, dt=0.2, dead_time=dead_time, model=model, terminal_decrease=False, terminal_progress=False
    )
    ctrl = k.MPFController(PATH, k.KiteParameters(glide_ratio=E, tether_length=300.0), cfg)
    q0 = PATH.reference(TAU0) + np.array([0.02, 0.0, 0.0])
    return k.simulate(
        ctrl, q0, [k.Phase("fly", PATH, duration, 1.0)], wind=k.ConstantWind(10.0), plant=plant, dt=0.1, tau0=TAU0
    )


def _rms(res: k.SimulationResult, after: float = 10.0) -> float:
    d = distance_series(res)
    return float(np.sqrt(np.mean(d[res.t >= after] ** 2)))


def test_log_and_model_files_are_checked(tmp_path: FsPath) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("t,theta\n0,0.5\n")
    with pytest.raises(DataError, match="lacks the column"):
        ControlLog.from_csv(bad)
    with pytest.raises(ConfigurationError, match="not an identified model"):
        IdentifiedModel.from_json('{"model": {"turn_gain": 0.1}}')
    with pytest.raises(ConfigurationError, match="turn_gain c1 must be > 0"):
        IdentifiedModel.from_json('{"model": {"turn_gain": -1}, "dead_time": 1, "glide_ratio": 4}')


@pytest.fixture(scope="module")
def slip_log(tmp_path_factory: pytest.TempPathFactory) -> FsPath:
    res = _fly(SlipKite(), DynamicSteeringModel(), 4.19, 1.0, 40.0)  # the nominal V3 model on another kite
    path = tmp_path_factory.mktemp("slip") / "slip.csv"
    res.write_csv(path)
    return path


@pytest.mark.slow
def test_identifies_a_kite_written_here_and_flies_it(slip_log: FsPath, tmp_path: FsPath) -> None:
    out = tmp_path / "model.json"
    assert main(["identify-model", str(slip_log), "--out", str(out), "--windows", "80"]) == 0
    ident = IdentifiedModel.from_json(out.read_text())
    assert ident.dead_time == pytest.approx(0.6)  # the kite's dead time, in whole log steps
    # the log's controller planned within the V3's 0.26 /s and +-0.35, inside this kite's 0.4 /s and +-1:
    # the log shows neither bound: the starting model's are kept, or what the log reached if more
    assert 0.26 <= ident.model.rate_max <= 0.4 * 1.02
    assert ident.model.delta_max == pytest.approx(0.35)
    assert ident.scores["position_error_mrad"] < ident.scores["position_error_start_mrad"]
    assert ident.model.turn_gain == pytest.approx(0.15, rel=0.25)
    truth = DynamicSteeringModel(turn_gain=0.15, speed_length=40.0, gravity_speed_gain=0.9, time_constant=0.15)
    flown = _rms(_fly(SlipKite(), ident.model, ident.glide_ratio, 0.6, 25.0))
    reference = _rms(_fly(SlipKite(), truth, 5.0, 0.6, 25.0))
    nominal = _rms(_fly(SlipKite(), DynamicSteeringModel(), 4.19, 1.0, 25.0))
    assert flown <= 1.5 * reference, (flown, reference)
    assert flown < nominal, (flown, nominal)


@pytest.mark.slow
def test_identifies_the_point_mass_from_its_log(tmp_path: FsPath) -> None:
    act = k.SteeringActuatorParameters(dead_time=1.0, limit=0.35, rate_limit=0.26, time_constant=0.0)
    res = _fly(k.PointMassKitePlant(k.PointMassParameters(actuator=act)), DynamicSteeringModel(), 4.19, 1.0, 40.0)
    res.write_csv(tmp_path / "pm.csv")
    ident = identify_model(ControlLog.from_csv(tmp_path / "pm.csv"), windows=60)
    assert ident.dead_time == pytest.approx(1.0)
    assert ident.model.turn_gain == pytest.approx(0.179, rel=0.15)  # the V3's yaw law, recovered
    assert ident.glide_ratio == pytest.approx(4.19, rel=0.25)
    cfg = ident.config(k.MPFCConfig(horizon=10, dt=0.2))
    assert cfg.model is ident.model and cfg.dead_time == pytest.approx(1.0)
    # the lag of the lag-free, rate-limited actuator is short: enough RK4 steps to resolve it
    assert cfg.rk4_steps == math.ceil(0.2 / (2 * ident.model.time_constant) - 1e-9)
    with pytest.raises(ConfigurationError, match=r"T_delta = 0.05 s is shorter than half the integrator step"):
        k.MPFCConfig(dt=0.2, model=DynamicSteeringModel(time_constant=0.05))


def test_actuator_bounds_only_where_the_log_shows_them() -> None:
    from kitempfc.experiments.identify_model import _actuator_bounds

    t = np.arange(0.0, 60.0, 0.1)
    wanted = 0.5 * np.sin(0.5 * t)  # asks for up to 0.5
    sat = np.clip(wanted, -0.3, 0.3)  # an actuator of range 0.3, no delay

    def log(actual: np.ndarray, wanted: np.ndarray = wanted) -> ControlLog:
        n = t.size
        return ControlLog(
            t=t, q=np.tile([0.5, 0.0, 0.0], (n, 1)), L=np.full(n, 300.0), z=np.zeros(n),
            wind=np.tile([10.0, 0.0], (n, 1)), kite_speed=np.full(n, 25.0), steering_set=wanted, steering=actual,
        )  # fmt: skip

    base = DynamicSteeringModel()
    delta_max, rate_max = _actuator_bounds(log(sat), sat, 0, base)
    assert delta_max == pytest.approx(0.3)  # saturated: the range it reached
    assert rate_max == pytest.approx(base.rate_max)  # 0.25 /s asked, 0.26 /s assumed: no rate limit seen
    slow = np.empty_like(wanted)  # a rate limit of 0.1 /s
    x = 0.0
    for i, w in enumerate(wanted):
        slow[i] = x
        x += float(np.clip(w - x, -0.01, 0.01))
    delta_max, rate_max = _actuator_bounds(log(slow), slow, 0, base)
    assert rate_max == pytest.approx(0.1, rel=0.02)
    inside = 0.2 * np.sin(0.5 * t)
    assert _actuator_bounds(log(inside, inside), inside, 0, base) == (base.delta_max, base.rate_max)
