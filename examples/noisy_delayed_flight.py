"""Fly your own plant through a noisy sensor and a delaying actuator.

The plant, written here, is the kinematic kite whose turn rate follows the
commanded heading rate with a first-order lag; the library's MPFC controller
(sampling time 0.1 s) flies it with the simulator stepping every 20 ms, a
Gaussian sensor on ``(theta, phi, gamma)`` and a dead time of whole simulator
steps on the steering input. The table shows how the closed-loop path error
grows with each imperfection.

Run: ``python examples/noisy_delayed_flight.py``
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

import kitempfc as k
from kitempfc.sim.components import DelayActuator, GaussianNoiseSensor
from kitempfc.sim.interfaces import PlantState
from kitempfc.system.model import speed


class LaggedTurnKite:
    """Kinematic kite with ``gamma_dot = omega``, ``omega_dot = (u_gamma - omega) / lag`` [rad/s^2].

    State ``(theta, phi, gamma, omega, L)``, RK4 with ``substeps`` sub-steps per
    simulator step; the wind, the reel rate ``z`` and ``u_gamma`` are held over a step.
    """

    def __init__(self, glide_ratio: float = 5.0, lag: float = 0.02, substeps: int = 4) -> None:
        self.E, self.lag, self.substeps = glide_ratio, lag, substeps
        self._x = np.zeros(5)

    def reset(self, q0: NDArray[np.float64], L0: float) -> PlantState:
        self._x = np.array([q0[0], q0[1], q0[2], 0.0, L0], dtype=float)
        return PlantState(self._x[:3].copy(), float(L0))

    def _rhs(self, x: NDArray[np.float64], u: float, wind: NDArray[np.float64], z: float) -> NDArray[np.float64]:
        s = speed(x[:3], wind, self.E, x[4], z)
        return np.array([s * math.cos(x[2]), s * math.sin(x[2]) / math.cos(x[0]), x[3], (u - x[3]) / self.lag, z])

    def advance(self, u_gamma: float, *, wind: NDArray[np.float64], reel_rate: float, dt: float) -> PlantState:
        h, x = dt / self.substeps, self._x
        for _ in range(self.substeps):
            k1 = self._rhs(x, u_gamma, wind, reel_rate)
            k2 = self._rhs(x + h / 2 * k1, u_gamma, wind, reel_rate)
            k3 = self._rhs(x + h / 2 * k2, u_gamma, wind, reel_rate)
            k4 = self._rhs(x + h * k3, u_gamma, wind, reel_rate)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self._x = x
        return PlantState(x[:3].copy(), float(x[4]))


def rms_after(res: k.SimulationResult, t0: float = 10.0) -> float:
    """RMS of the true path error ``||e||`` [rad] after ``t0`` [s]."""
    late = res.t >= t0
    return math.sqrt(float(np.mean(np.sum(res.e[late] ** 2, axis=1))))


path = k.lemniscate()
controller = k.MPFController(path)
q0 = (0.8, 0.0, 1.5)
phases = [k.Phase("fly", path, 30.0)]
dt = 0.02  # simulator step [s]; the controller runs every 5 steps
sigma = 0.002  # sensor noise [rad]
delay = 2  # dead time [simulator steps] = 40 ms

runs = {
    "library plant, ideal loop": k.simulate(controller, q0, phases),
    "lagged-turn plant": k.simulate(controller, q0, phases, plant=LaggedTurnKite(), dt=dt),
    "+ noise": k.simulate(
        controller, q0, phases, plant=LaggedTurnKite(), dt=dt, sensor=GaussianNoiseSensor(sigma, seed=1)
    ),
    "+ delay": k.simulate(controller, q0, phases, plant=LaggedTurnKite(), dt=dt, actuator=DelayActuator(delay)),
    "+ noise + delay": k.simulate(
        controller,
        q0,
        phases,
        plant=LaggedTurnKite(),
        dt=dt,
        sensor=GaussianNoiseSensor(sigma, seed=1),
        actuator=DelayActuator(delay),
    ),
}
print(f"{'run':28s} {'RMS |e| after 10 s':>20s} {'max |e| after 10 s':>20s} {'solves ok':>10s}")
for label, res in runs.items():
    late = res.t >= 10.0
    print(
        f"{label:28s} {rms_after(res):20.4f} {float(np.max(np.abs(res.e[late]))):20.4f} "
        f"{float(np.mean(res.success[res.sampled])):10.0%}"
    )

both = runs["+ noise + delay"]
noise = (both.q_measured - both.q)[both.sampled]
exact = np.array_equal(both.u_gamma_applied[delay:], both.u[:-delay, 1])
print(f"measured - true state: std {np.array2string(noise.std(axis=0, ddof=1), precision=5)} rad (sigma {sigma})")
print(f"applied heading rate = command of {delay} steps ({delay * dt * 1e3:.0f} ms) earlier, exactly: {exact}")
