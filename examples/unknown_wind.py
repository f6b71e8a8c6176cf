"""Unknown wind and noisy measurements: the MPFC controller behind the extended Kalman filter.

The lemniscate of the README (60 s from q0 = (0.8, 0, 1.5), kinematic plant, E = 5,
L = 100 m) in constant wind of 7, 10 or 13 m/s, measured by a Gaussian sensor of standard
deviation ``sigma`` [rad] on ``(theta, phi, gamma)``. The controller is given, per row:

* ``known``: the true wind and the measured state (``PassThroughEstimator``);
* ``told 10``: the measured state and a fixed 10 m/s (``PassThroughEstimator(wind=...)``);
* ``ekf``: the :class:`~kitempfc.sim.estimators.KalmanEstimator`, whose wind guess starts
  at 10 m/s (7 m/s in 10 m/s wind, i.e. 30 % off) and which is never told the wind speed,
  only its direction (the ground wind measurement).

A second table flies plants whose glide ratio (4 or 6) is not the controller's E = 5 in
10 m/s; the third varies the filter's process noise at 13 m/s; the fourth adds a dead time of
0.2 s on the steering (``DelayActuator(2)``, compensated by the controller,
``MPFCConfig(dead_time=0.2)``) at 13 m/s, with the filter told the dead time or not; the
fifth flies a plant whose turn rate follows the command with a first-order lag of 0.1 s
(:class:`LaggedTurnKite`, simulator step 20 ms), a dynamic the filter's model lacks.

Columns: RMS of the position error ``||(e_theta, e_phi)||`` of the true state over
``t >= 20`` s [rad], its ratio to the ``known``, noise-free run of the first table in the same
wind (10 m/s for the second table, 13 m/s for the last three), the RMS of the estimation error
of ``(theta, phi, gamma)`` at the controller samples of ``t >= 20`` s [rad], the wind speed the
controller was given at the end [m/s] and the first time after which it stays within 3 % of
the truth [s] (``-`` for never).

Run: ``python examples/unknown_wind.py`` (about three minutes; ``docs/estimation.md`` quotes it).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

import kitempfc as k
from kitempfc.sim.components import DelayActuator, GaussianNoiseSensor, PassThroughEstimator
from kitempfc.sim.estimators import KalmanEstimator, KalmanEstimatorConfig
from kitempfc.sim.interfaces import Estimator, PlantState
from kitempfc.system.model import KiteParameters, speed
from kitempfc.system.plants import Plant

path = k.lemniscate()
controller = k.MPFController(path)
delayed_controller = k.MPFController(path, config=k.MPFCConfig(dead_time=0.2))
q0 = (0.8, 0.0, 1.5)
phases = [k.Phase("fly", path, 60.0)]
T_SETTLED = 20.0  # [s] start of the window of the RMS columns


class LaggedTurnKite:
    """Kinematic kite with ``gamma_dot = omega``, ``omega_dot = (u_gamma - omega) / lag``; RK4, 4 sub-steps."""

    def __init__(self, lag: float, glide_ratio: float = 5.0) -> None:
        self.lag, self.E = lag, glide_ratio
        self._x = np.zeros(5)

    def reset(self, q0: NDArray[np.float64], L0: float) -> PlantState:
        self._x = np.array([q0[0], q0[1], q0[2], 0.0, L0], dtype=float)
        return PlantState(self._x[:3].copy(), float(L0))

    def _rhs(self, x: NDArray[np.float64], u: float, wind: NDArray[np.float64], z: float) -> NDArray[np.float64]:
        s = speed(x[:3], wind, self.E, x[4], z)
        return np.array([s * math.cos(x[2]), s * math.sin(x[2]) / math.cos(x[0]), x[3], (u - x[3]) / self.lag, z])

    def advance(self, u_gamma: float, *, wind: NDArray[np.float64], reel_rate: float, dt: float) -> PlantState:
        h, x = dt / 4, self._x
        for _ in range(4):
            k1 = self._rhs(x, u_gamma, wind, reel_rate)
            k2 = self._rhs(x + h / 2 * k1, u_gamma, wind, reel_rate)
            k3 = self._rhs(x + h / 2 * k2, u_gamma, wind, reel_rate)
            k4 = self._rhs(x + h * k3, u_gamma, wind, reel_rate)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self._x = x
        return PlantState(x[:3].copy(), float(x[4]))


def ekf(guess: float, sigma: float, **tuning: object) -> KalmanEstimator:
    """The filter with the sensor's noise (at least 1 mrad) and a wind guess [m/s]."""
    config = KalmanEstimatorConfig(initial_wind_speed=guess, sigma_q=max(sigma, 1e-3))
    return KalmanEstimator(config.replace(**tuning))


def estimator_for(name: str, wind: float, sigma: float) -> Estimator:
    """The estimator of a row of the first table."""
    if name == "known":
        return PassThroughEstimator()
    if name == "told 10":
        return PassThroughEstimator(wind=k.ConstantWind(10.0))
    return ekf(7.0 if wind == 10.0 else 10.0, sigma)


def settle_time(t: np.ndarray, told: np.ndarray, truth: float, rel: float = 0.03) -> float:
    """First time after which ``|told - truth| <= rel * truth`` holds to the end (NaN: never)."""
    bad = np.flatnonzero(np.abs(told - truth) > rel * truth)
    if bad.size == 0:
        return float(t[0])
    return math.nan if bad[-1] == t.size - 1 else float(t[bad[-1] + 1])


def run(
    wind: float, sigma: float, estimator: Estimator, plant_e: float = 5.0, delay: int = 0, lag: float = 0.0
) -> tuple[float, float, float, float]:
    """RMS position error [rad], RMS estimation error [rad], final told wind [m/s], settle time [s]."""
    res = k.simulate(
        controller if delay == 0 else delayed_controller,
        q0,
        phases,
        wind=k.ConstantWind(wind),
        estimator=estimator,
        sensor=GaussianNoiseSensor(sigma, seed=1),
        plant=LaggedTurnKite(lag) if lag else Plant(KiteParameters(glide_ratio=plant_e)),
        actuator=DelayActuator(delay),
        dt=0.02 if lag else None,
    )
    late = res.t >= T_SETTLED
    rms = math.sqrt(float(np.mean(np.sum(res.e[late, :2] ** 2, axis=1))))
    at = late & res.sampled  # the estimate is held between controller samples
    err = res.q_estimated[at] - res.q[at]
    err[:, 2] = np.angle(np.exp(1j * err[:, 2]))
    est_rms = math.sqrt(float(np.mean(np.sum(err**2, axis=1))))
    told = np.hypot(res.wind_estimated[:, 0], res.wind_estimated[:, 1])
    return rms, est_rms, float(told[-1]), settle_time(res.t, told, wind * plant_e / 5.0)


def cells(numbers: tuple[float, float, float, float], reference: float) -> str:
    rms, est_rms, told, settle = numbers
    settle_s = "-" if math.isnan(settle) else f"{settle:.1f}"
    return f"{rms:.2e} | {rms / reference:.1f} | {est_rms:.2e} | {told:.2f} | {settle_s}"


COLUMNS = (
    "RMS e, t >= 20 s [rad] | / known, noise-free | RMS q error [rad] | wind told at 60 s [m/s] | within 3 % from [s]"
)


def main() -> None:
    """Print the three tables (Markdown)."""
    print(f"| wind [m/s] | sigma [rad] | estimator | {COLUMNS} |")
    print("|---|---|---|---|---|---|---|---|")
    references = {}
    for wind in (7.0, 10.0, 13.0):
        for sigma in (0.0, 0.005, 0.02):
            for name in ("known", "told 10", "ekf"):
                if name == "told 10" and wind == 10.0:
                    continue
                numbers = run(wind, sigma, estimator_for(name, wind, sigma))
                if name == "known" and sigma == 0.0:
                    references[wind] = numbers[0]
                print(f"| {wind:.0f} | {sigma:.3f} | {name} | {cells(numbers, references[wind])} |", flush=True)

    print("\nPlant glide ratio E_p, controller and filter E = 5, wind 10 m/s; 'within 3 %' of 10 E_p / 5.\n")
    print(f"| E_p | sigma [rad] | estimator | {COLUMNS} |")
    print("|---|---|---|---|---|---|---|---|")
    for plant_e in (4.0, 6.0):
        for sigma in (0.0, 0.005):
            rows: list[tuple[str, Estimator]] = [
                ("known (true wind)", PassThroughEstimator()),
                ("ekf", ekf(10.0, sigma)),
                ("ekf, process_wind = 2", ekf(10.0, sigma, process_wind=2.0)),
            ]
            for name, estimator in rows:
                numbers = run(10.0, sigma, estimator, plant_e)
                print(f"| {plant_e:.0f} | {sigma:.3f} | {name} | {cells(numbers, references[10.0])} |", flush=True)

    print("\nTuning at 13 m/s (guess 10 m/s): wind random walk and kinematic process noise.\n")
    print(f"| sigma [rad] | process_wind [m/s/sqrt(s)] | process_q [rad/sqrt(s)] | {COLUMNS} |")
    print("|---|---|---|---|---|---|---|---|")
    base = KalmanEstimatorConfig().process_densities
    for sigma in (0.005, 0.02):
        for process_wind, scale in ((0.02, 1.0), (0.1, 1.0), (0.5, 1.0), (0.1, 0.2), (0.1, 5.0)):
            pq = (scale * base[0], scale * base[1], scale * base[2])
            numbers = run(13.0, sigma, ekf(10.0, sigma, process_wind=process_wind, process_q=pq))
            pq_s = ", ".join(f"{d:g}" for d in pq)
            print(f"| {sigma:.3f} | {process_wind:g} | ({pq_s}) | {cells(numbers, references[13.0])} |", flush=True)

    print("\nDead time 0.2 s, compensated by the controller; 13 m/s, guess 10 m/s.\n")
    print(f"| sigma [rad] | estimator | {COLUMNS} |")
    print("|---|---|---|---|---|---|---|")
    for sigma in (0.0, 0.005):
        rows = [
            ("known", PassThroughEstimator()),
            ("ekf, dead_time = 0.2", ekf(10.0, sigma, dead_time=0.2)),
            ("ekf, not told", ekf(10.0, sigma)),
        ]
        for name, estimator in rows:
            numbers = run(13.0, sigma, estimator, delay=2)
            print(f"| {sigma:.3f} | {name} | {cells(numbers, references[13.0])} |", flush=True)

    print("\nTurn rate lagging the command by 0.1 s (first order), 13 m/s, guess 10 m/s.\n")
    print(f"| sigma [rad] | estimator | {COLUMNS} |")
    print("|---|---|---|---|---|---|---|")
    for sigma in (0.0, 0.005):
        rows = [
            ("known", PassThroughEstimator()),
            ("ekf", ekf(10.0, sigma)),
            ("ekf, process_q = (0.002, 0.002, 0.05)", ekf(10.0, sigma, process_q=(0.002, 0.002, 0.05))),
        ]
        for name, estimator in rows:
            numbers = run(13.0, sigma, estimator, lag=0.1)
            print(f"| {sigma:.3f} | {name} | {cells(numbers, references[13.0])} |", flush=True)


if __name__ == "__main__":
    main()
