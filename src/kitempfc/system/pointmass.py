r"""Dynamic point-mass kite on a straight, reeling tether (a :class:`~kitempfc.system.plants.KitePlant`).

State :math:`(\vartheta, \varphi, L, v_N, v_E, \psi)`: elevation, azimuth, tether length, the tangential
velocity along local north and east [m/s] and the wing heading :math:`\psi` [rad] (the direction the wing
points in the tangent plane, :math:`\psi = 0` to the zenith, :math:`\pi/2` east). The radial velocity is the
reel rate :math:`z` of the speed-controlled winch (prescribed), the tether is straight. With the local frame
:math:`(e_N, e_E, e_r)` of ``docs/conventions.md`` the equations of motion are

.. math::

   \dot\vartheta = v_N/L,\quad \dot\varphi = v_E/(L\cos\vartheta),\quad \dot L = z,\\
   \dot v_N = F_N/m - z v_N/L - v_E^2\tan\vartheta/L,\qquad
   \dot v_E = F_E/m - z v_E/L + v_N v_E\tan\vartheta/L,\\
   F_t = F_r + m (v_N^2 + v_E^2)/L\quad(\dot z = 0\ \text{within a step}),\\
   \dot\psi = c_1 v_a\delta + c_0 v_a + c_2\,g\cos\vartheta\sin\psi/\max(v_k, v_\mathrm{min}),

with the forces :math:`F = F_\mathrm{lift} + F_\mathrm{drag} + F_\mathrm{tether\ drag} + m g`: apparent wind
:math:`v_a = w - v`, :math:`v = v_N e_N + v_E e_E + z e_r`; lift :math:`\tfrac12\rho A C_L |v_a|^2` perpendicular
to :math:`v_a` and to the span :math:`e_r\times e_\psi`, i.e. along :math:`a_r e_\psi - a_\psi e_r` (:math:`a_\psi`,
:math:`a_r` the components of :math:`v_a` along :math:`e_\psi` and :math:`e_r`); drag
:math:`\tfrac12\rho A C_D(\delta) |v_a| v_a`; a side force :math:`\tfrac12\rho A C_Y |v_a| a_s` along the span
against the sideslip (:math:`a_s` the apparent wind along the span; it makes the velocity follow the wing); the
tether's drag lumped at the kite as
:math:`\tfrac12\rho\,(d L/4)\,C_{D,t} |v_a| v_a`; the mass :math:`m = m_\mathrm{kite} + m_\mathrm{KCU} + \tfrac12\mu L`
(half the tether's mass :math:`\mu L` lumped at the kite). Depowered :math:`C_L, C_D` apply when the reel
rate is negative (:attr:`DepowerRule.REEL_RATE`). The steering :math:`\delta` is the actual steering of a
:class:`~kitempfc.system.steering.SteeringActuator`; steering raises the drag as
:math:`C_D(\delta) = C_D/(1 - k_E|\delta|)`, i.e. :math:`E(\delta) = E(1 - k_E|\delta|)`.

The reported ``q = (theta, phi, gamma)`` has :math:`\gamma = \mathrm{atan2}(v_E, v_N)` (the heading of the
tangential velocity, continuous), ``kite_speed`` :math:`\sqrt{v_N^2 + v_E^2}`, ``airspeed`` :math:`|v_a|`,
``tether_force`` :math:`F_t` (the tension of the straight tether, which the ground load cell reads; the tether
weight is not subtracted: the half of it not lumped at the kite rests on the ground station), ``power``
:math:`F_t z` (positive when reeling out under load). Derivation, the massless limit and the numbers:
``docs/plants.md``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from .._build.codegen import BufferedFunction, CompileReport, compile_functions
from ..errors import ConfigurationError
from .model import wind_components
from .plants import PlantState
from .steering import (
    G0,
    MIN_GRAVITY_SPEED,
    V3_TURN_LAW,
    SteeringActuator,
    SteeringActuatorParameters,
    SteeringMap,
    TurnLaw,
    steering_input,
)
from .v3 import (
    V3_AIR_DENSITY,
    V3_CD_DEPOWERED,
    V3_CD_POWERED,
    V3_CL_DEPOWERED,
    V3_CL_POWERED,
    V3_KCU_MASS,
    V3_KITE_MASS,
    V3_PROJECTED_AREA,
    V3_TETHER_DIAMETER,
    V3_TETHER_DRAG_COEFFICIENT,
    V3_TETHER_LINEAR_MASS,
)

__all__ = [
    "DepowerRule",
    "PointMassKitePlant",
    "PointMassParameters",
    "PointMassRates",
    "QuasiSteady",
    "point_mass_rates",
    "quasi_steady",
]

_NP = 14  # entries of the parameter vector of the compiled step


class DepowerRule(enum.Enum):
    """When the depowered aerodynamic coefficients apply."""

    #: depowered while the tether is reeled in faster than ``depower_reel_rate`` (z < -depower_reel_rate)
    REEL_RATE = "depowered while reeling in (z < -depower_reel_rate)"
    #: always powered
    POWERED = "always powered"


@dataclass(frozen=True)
class PointMassParameters:
    r"""Parameters of the point-mass kite. Defaults: the V3 kite (:mod:`kitempfc.system.v3`).

    Parameters
    ----------
    kite_mass, kcu_mass : float
        Wing and kite control unit masses [kg] (>= 0, sum > 0).
    area : float
        Projected wing area :math:`A` [m^2] (> 0).
    cl_powered, cd_powered, cl_depowered, cd_depowered : float
        Lift and drag coefficients of the wing [-] (> 0), reel-out and reel-in.
    tether_diameter : float
        :math:`d` [m] (>= 0; 0: no tether drag).
    tether_linear_mass : float
        :math:`\mu` [kg/m] (>= 0).
    tether_drag_coefficient : float
        :math:`C_{D,t}` [-] (>= 0).
    air_density : float
        :math:`\rho` [kg/m^3] (> 0).
    gravity : float
        :math:`g` [m/s^2] (>= 0).
    depower : DepowerRule
    depower_reel_rate : float
        Reel-in speed [m/s] (>= 0) beyond which :attr:`DepowerRule.REEL_RATE` depowers the wing: a
        slower reel-in (a winch keeping the kite in the air in a lull) flies powered. Default 0.
    steering_loss : float
        :math:`k_E` [-] of :math:`C_D(\delta) = C_D/(1 - k_E|\delta|)`, with :math:`k_E\delta_\max < 1`. Default 0.
    side_force : float
        Side-force coefficient :math:`C_Y` [-] (>= 0): the force :math:`\tfrac12\rho A C_Y |v_a| a_s` along the span
        against the sideslip (:math:`a_s` the apparent wind along the span) that makes the velocity follow the wing.
        Default 1, chosen on the 1 s prediction of the shipped sample's cycle 1 (``docs/plants.md``).
    turn : TurnLaw
        Yaw law of the wing heading (its dead time is not used: the actuator has its own).
    actuator : SteeringActuatorParameters
    """

    kite_mass: float = V3_KITE_MASS
    kcu_mass: float = V3_KCU_MASS
    area: float = V3_PROJECTED_AREA
    cl_powered: float = V3_CL_POWERED
    cd_powered: float = V3_CD_POWERED
    cl_depowered: float = V3_CL_DEPOWERED
    cd_depowered: float = V3_CD_DEPOWERED
    tether_diameter: float = V3_TETHER_DIAMETER
    tether_linear_mass: float = V3_TETHER_LINEAR_MASS
    tether_drag_coefficient: float = V3_TETHER_DRAG_COEFFICIENT
    air_density: float = V3_AIR_DENSITY
    gravity: float = G0
    depower: DepowerRule = DepowerRule.REEL_RATE
    depower_reel_rate: float = 0.0
    steering_loss: float = 0.0
    side_force: float = 1.0
    turn: TurnLaw = V3_TURN_LAW
    actuator: SteeringActuatorParameters = field(default_factory=SteeringActuatorParameters)

    def __post_init__(self) -> None:
        m1 = v.nonnegative("kite_mass", self.kite_mass, unit="kg")
        m2 = v.nonnegative("kcu_mass", self.kcu_mass, unit="kg")
        if not m1 + m2 > 0:
            raise ConfigurationError("kite_mass + kcu_mass must be > 0 kg (the point mass), got 0")
        v.positive("area A", self.area, unit="m^2")
        for name in ("cl_powered", "cd_powered", "cl_depowered", "cd_depowered"):
            v.positive(name, getattr(self, name))
        v.nonnegative("tether_diameter", self.tether_diameter, unit="m")
        v.nonnegative("tether_linear_mass", self.tether_linear_mass, unit="kg/m")
        v.nonnegative("tether_drag_coefficient", self.tether_drag_coefficient)
        v.positive("air_density", self.air_density, unit="kg/m^3")
        v.nonnegative("gravity", self.gravity, unit="m/s^2")
        if not isinstance(self.depower, DepowerRule):
            raise ConfigurationError(f"depower must be a DepowerRule, got {self.depower!r}")
        v.nonnegative("depower_reel_rate", self.depower_reel_rate, unit="m/s")
        k = v.nonnegative("steering_loss k_E", self.steering_loss)
        v.nonnegative("side_force C_Y", self.side_force)
        if not isinstance(self.turn, TurnLaw):
            raise ConfigurationError(f"turn must be a TurnLaw, got {type(self.turn).__name__}")
        if not isinstance(self.actuator, SteeringActuatorParameters):
            raise ConfigurationError(f"actuator must be SteeringActuatorParameters, got {type(self.actuator).__name__}")
        if not k * self.actuator.limit < 1:
            raise ConfigurationError(
                f"steering_loss k_E = {k!r} with actuator limit {self.actuator.limit!r}: C_D/(1 - k_E |delta|) "
                "must stay finite; allowed k_E * limit < 1"
            )

    def coefficients(self, reel_rate: float) -> tuple[float, float]:
        """``(C_L, C_D)`` of the wing at reel rate ``reel_rate`` [m/s] under :attr:`depower`."""
        if self.depower is DepowerRule.REEL_RATE and reel_rate < -self.depower_reel_rate:
            return self.cl_depowered, self.cd_depowered
        return self.cl_powered, self.cd_powered

    def vector(self, reel_rate: float) -> NDArray[np.float64]:
        """The parameter vector of the compiled step at ``reel_rate``."""
        cl, cd = self.coefficients(reel_rate)
        return np.array(
            [
                self.kite_mass + self.kcu_mass,
                self.tether_linear_mass,
                self.area,
                cl,
                cd,
                self.air_density,
                self.gravity,
                self.tether_diameter,
                self.tether_drag_coefficient,
                self.steering_loss,
                self.turn.gain,
                self.turn.offset,
                self.turn.gravity,
                self.side_force,
            ]
        )


class PointMassRates(NamedTuple):
    """Right-hand side of the point mass and its outputs at one state (CasADi expressions or numpy arrays).

    ``x_dot`` the six state derivatives ``(theta, phi, L, v_N, v_E, psi)``, ``tether_force`` [N],
    ``kite_speed`` and ``airspeed`` [m/s].
    """

    x_dot: tuple[Any, ...]
    tether_force: Any
    kite_speed: Any
    airspeed: Any


def point_mass_rates(x: Any, delta: Any, wind: Any, z: Any, p: Any, xp: Any = ca) -> PointMassRates:
    """The equations of motion (module docstring) at ``x``, steering ``delta`` [-], wind ``(v_x, v_y)`` [m/s], reel
    rate ``z`` [m/s] and parameter vector ``p`` (:meth:`PointMassParameters.vector`).

    ``xp`` is the maths module: ``casadi`` (the compiled plant) or ``numpy`` (element-wise over arrays of states,
    the prediction benchmark of :mod:`kitempfc.data.validate`).
    """
    theta, phi, L, vn, ve, psi = x[0], x[1], x[2], x[3], x[4], x[5]
    m0, mu, A, cl, cd, rho, g, d, cdt, kE, c1, c0, c2, cy = (p[i] for i in range(_NP))
    m = m0 + 0.5 * mu * L
    w_n, w_e, w_r = wind_components(theta, phi, wind)
    an, ae, ar = w_n - vn, w_e - ve, w_r - z
    va = xp.sqrt(an**2 + ae**2 + ar**2)
    cpsi, spsi = xp.cos(psi), xp.sin(psi)
    a_psi = an * cpsi + ae * spsi
    a_span = an * spsi - ae * cpsi  # along the span e_s = sin(psi) e_N - cos(psi) e_E
    q = 0.5 * rho
    lift = q * A * cl * va**2 / xp.sqrt(a_psi**2 + ar**2 + 1e-12)
    cd_all = cd / (1 - kE * xp.fabs(delta)) + cdt * d * L / (4 * A)
    drag = q * A * cd_all * va
    side = q * A * cy * va * a_span
    fn = lift * ar * cpsi + drag * an + side * spsi - m * g * xp.cos(theta)
    fe = lift * ar * spsi + drag * ae - side * cpsi
    fr = -lift * a_psi + drag * ar - m * g * xp.sin(theta)
    tan = xp.tan(theta)
    vn_dot = fn / m - z * vn / L - ve**2 * tan / L
    ve_dot = fe / m - z * ve / L + vn * ve * tan / L
    vk = xp.sqrt(vn**2 + ve**2)
    psi_dot = c1 * va * delta + c0 * va + c2 * g * xp.cos(theta) * xp.sin(psi) / xp.fmax(vk, MIN_GRAVITY_SPEED)
    xdot = (vn / L, ve / (L * xp.cos(theta)), z, vn_dot, ve_dot, psi_dot)
    tension = fr + m * (vn**2 + ve**2) / L
    return PointMassRates(xdot, tension, vk, va)


def _forces(x: Any, delta: Any, wind: Any, z: Any, p: Any) -> tuple[Any, ...]:
    """``(x_dot, F_t, v_k, v_a)`` with ``x_dot`` a CasADi column."""
    r = point_mass_rates(x, delta, wind, z, p, ca)
    return ca.vertcat(*r.x_dot), r.tether_force, r.kite_speed, r.airspeed


class QuasiSteady(NamedTuple):
    """The massless equilibrium at a state: kite speed, airspeed [m/s], tether force [N], wing heading [rad]."""

    kite_speed: float
    airspeed: float
    tether_force: float
    wing_heading: float


def quasi_steady(
    parameters: PointMassParameters,
    q: Any,
    tether_length: float,
    wind: Any,
    reel_rate: float,
    steering: float = 0.0,
) -> QuasiSteady:
    r"""The massless (:math:`m \to 0`) equilibrium of the point mass flying with velocity heading ``q[2]``.

    The tangential forces vanish when the apparent wind's tangential part is :math:`-E W e_\psi` with
    :math:`W = w_r - z` and :math:`E = C_L/C_{D,\mathrm{all}}` (wing and lumped tether drag); so
    :math:`v_t = w_t + E W e_\psi`, and the wing heading :math:`\psi = \gamma + \Delta` with
    :math:`\sin\Delta = -w_\perp/(E W)` puts it along :math:`\gamma`: :math:`v_k = w_\parallel + E W\cos\Delta`,
    :math:`|v_a| = W\sqrt{1 + E^2}`, :math:`F_t = \tfrac12\rho A C_R |v_a|^2`,
    :math:`C_R = \sqrt{C_L^2 + C_{D,\mathrm{all}}^2}` (:math:`w_\parallel, w_\perp` the tangential wind along
    and across :math:`\gamma`). For :math:`w_\perp = 0` this is the paper's speed law
    :math:`v_k = w_N\cos\gamma + w_E\sin\gamma + E(w_r - z)`.
    """
    theta, phi, gamma = float(q[0]), float(q[1]), float(q[2])
    L = v.positive("tether_length", tether_length, unit="m")
    p = parameters
    cl, cd = p.coefficients(reel_rate)
    cd_all = cd / (1 - p.steering_loss * abs(steering)) + p.tether_drag_coefficient * p.tether_diameter * L / (
        4 * p.area
    )
    E = cl / cd_all
    w_n, w_e, w_r = wind_components(theta, phi, (float(wind[0]), float(wind[1])))
    W = w_r - reel_rate
    w_par = w_n * math.cos(gamma) + w_e * math.sin(gamma)
    w_perp = -w_n * math.sin(gamma) + w_e * math.cos(gamma)
    if not W > 0 or abs(w_perp) >= E * W:
        raise ConfigurationError(
            f"no quasi-steady flight at q = {(theta, phi, gamma)}: radial apparent wind W = {W:.4g} m/s, crosswind "
            f"{w_perp:.4g} m/s, E = {E:.4g}; needs W > 0 and |crosswind| < E W"
        )
    dlt = math.asin(-w_perp / (E * W))
    va = W * math.hypot(1.0, E)
    force = 0.5 * p.air_density * p.area * math.hypot(cl, cd_all) * va**2
    return QuasiSteady(w_par + E * W * math.cos(dlt), va, force, gamma + dlt)


class PointMassKitePlant:
    """The point-mass kite (module docstring), compiled; a :class:`~kitempfc.system.plants.KitePlant`.

    Without a ``steering_map`` the input is the set steering (:attr:`InputKind.STEERING`); with one it is the
    heading rate, inverted at the start of each step through the map's law with the current airspeed
    (:attr:`InputKind.HEADING_RATE`). The velocity starts, at the first :meth:`advance` after :meth:`reset`,
    at the massless equilibrium (:func:`quasi_steady`) of that step's wind and reel rate.

    Parameters
    ----------
    parameters : PointMassParameters
    steering_map : SteeringMap, optional
    substeps : int
        RK4 sub-steps per :meth:`advance` (>= 1); the velocity's time constant is about
        ``m / (rho A C_R v_a)`` (0.1 s for the V3), RK4 is stable for sub-steps below about 2.8 of it.

    Attributes
    ----------
    compile_report : CompileReport
        How the step function was obtained (compiled, cached, or interpreted without a C compiler).
    """

    def __init__(
        self,
        parameters: PointMassParameters | None = None,
        *,
        steering_map: SteeringMap | None = None,
        substeps: int = 10,
    ) -> None:
        self.parameters = parameters if parameters is not None else PointMassParameters()
        if not isinstance(self.parameters, PointMassParameters):
            raise ConfigurationError(f"parameters must be PointMassParameters, got {type(self.parameters).__name__}")
        self.steering_map, self.input_kind = steering_input(steering_map)
        self.substeps = v.positive_int("plant substeps", substeps)
        self.actuator = SteeringActuator(self.parameters.actuator)
        self._fast, self._probe, self.compile_report = _compiled(self.substeps)
        self._x = np.zeros(6)
        self._started = False
        self._gamma = 0.0
        self._airspeed = math.nan

    def reset(self, q0: NDArray[np.float64], L0: float) -> PlantState:
        """Start at ``(q0, L0)``; the velocity is set at the first :meth:`advance` (quasi-steady)."""
        q = np.asarray(q0, dtype=float).reshape(3)
        L = v.positive("tether length L0", L0, unit="m")
        self._x = np.array([q[0], q[1], L, 0.0, 0.0, q[2]])
        self._gamma = float(q[2])
        self._started = False
        self._airspeed = math.nan
        self.actuator.reset(0.0)
        return PlantState(q.copy(), L, steering=0.0)

    def _start(self, wind: NDArray[np.float64], z: float) -> None:
        x = self._x
        qs = quasi_steady(self.parameters, (x[0], x[1], self._gamma), float(x[2]), wind, z)
        x[3] = qs.kite_speed * math.cos(self._gamma)
        x[4] = qs.kite_speed * math.sin(self._gamma)
        x[5] = qs.wing_heading
        self._airspeed = qs.airspeed
        self._started = True

    def _eval_probe(self, wind: NDArray[np.float64], z: float) -> tuple[float, float]:
        f = self._probe
        f.inputs[0][:] = self._x
        f.inputs[1][:] = wind
        f.inputs[2][0] = z
        f.inputs[3][:] = self.parameters.vector(z)
        f.eval()
        return float(f.outputs[0][0]), float(f.outputs[0][1])

    def advance(self, u: float, *, wind: NDArray[np.float64], reel_rate: float, dt: float) -> PlantState:
        """One step of ``dt`` [s] with the set steering (or, with a steering map, the heading rate) ``u`` held."""
        w = np.asarray(wind, dtype=float)
        z = float(reel_rate)
        if not self._started:
            self._start(w, z)
        if self.steering_map is None:
            delta_set = float(u)
        else:
            vk, va = self._eval_probe(w, z)
            delta_set, _ = self.steering_map(float(u), float(self._x[0]), float(self._x[5]), vk, va)
        deltas = self.actuator.advance(delta_set, dt, 2 * self.substeps)
        f = self._fast
        f.inputs[0][:] = self._x
        f.inputs[1][:] = deltas
        f.inputs[2][:] = w
        f.inputs[3][0] = z
        f.inputs[4][0] = dt
        f.inputs[5][:] = self.parameters.vector(z)
        f.eval()
        self._x = f.outputs[0].copy()
        vk, va, tension = (float(a) for a in f.outputs[1])
        heading = math.atan2(self._x[4], self._x[3])
        self._gamma += (heading - self._gamma + math.pi) % (2 * math.pi) - math.pi
        q = np.array([self._x[0], self._x[1], self._gamma])
        return PlantState(
            q,
            float(self._x[2]),
            kite_speed=vk,
            airspeed=va,
            tether_force=tension,
            power=tension * z,
            steering=float(deltas[-1]),
        )

    @property
    def state(self) -> NDArray[np.float64]:
        """The full state ``(theta, phi, L, v_N, v_E, psi)`` (a copy)."""
        return self._x.copy()


_CACHE: dict[int, tuple[BufferedFunction, BufferedFunction, CompileReport]] = {}


def _compiled(substeps: int) -> tuple[BufferedFunction, BufferedFunction, CompileReport]:
    """The compiled step (``substeps`` RK4 steps as a loop) and the probe ``(v_k, v_a)``, built once per count."""
    if substeps in _CACHE:
        cached_step, cached_probe, report = _CACHE[substeps]
        return BufferedFunction(cached_step.function), BufferedFunction(cached_probe.function), report
    x = ca.SX.sym("x", 6)
    d3 = ca.SX.sym("d", 3)  # steering at the start, middle and end of a sub-step
    wind = ca.SX.sym("wind", 2)
    z = ca.SX.sym("z")
    h = ca.SX.sym("h")
    p = ca.SX.sym("p", _NP)

    def rhs(xx: Any, d: Any) -> Any:
        return _forces(xx, d, wind, z, p)[0]

    k1 = rhs(x, d3[0])
    k2 = rhs(x + h / 2 * k1, d3[1])
    k3 = rhs(x + h / 2 * k2, d3[1])
    k4 = rhs(x + h * k3, d3[2])
    one = ca.Function("pm_rk4", [x, d3, wind, z, h, p], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    loop = one.mapaccum("pm_loop", substeps)
    xs = ca.SX.sym("x0", 6)
    deltas = ca.SX.sym("delta", 2 * substeps + 1)
    ws = ca.SX.sym("w", 2)
    zs = ca.SX.sym("zs")
    dt = ca.SX.sym("dt")
    ps = ca.SX.sym("ps", _NP)
    dmat = ca.vertcat(deltas[0 : 2 * substeps : 2].T, deltas[1 : 2 * substeps : 2].T, deltas[2::2].T)
    n = substeps
    traj = loop(xs, dmat, ca.repmat(ws, 1, n), ca.repmat(zs, 1, n), ca.repmat(dt / n, 1, n), ca.repmat(ps, 1, n))
    xn = traj[:, -1]
    _, tension, vk, va = _forces(xn, deltas[-1], ws, zs, ps)
    step = ca.Function("pointmass_step", [xs, deltas, ws, zs, dt, ps], [xn, ca.vertcat(vk, va, tension)])
    _, _, vk0, va0 = _forces(xs, 0.0, ws, zs, ps)
    probe = ca.Function("pointmass_probe", [xs, ws, zs, ps], [ca.vertcat(vk0, va0)])
    (fstep, fprobe), report = compile_functions([step, probe], f"kmpfc_pointmass_{substeps}", mode="auto")
    _CACHE[substeps] = (BufferedFunction(fstep), BufferedFunction(fprobe), report)
    return BufferedFunction(fstep), BufferedFunction(fprobe), report
