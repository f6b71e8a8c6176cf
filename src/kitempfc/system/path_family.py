r"""The symbolic side of a reference path: :class:`PathFamily` (expressions in ``tau`` and named
parameters, with the heading of Assumption 1) and :class:`PathSample` (a path evaluated at some ``tau``).

:mod:`kitempfc.system.paths` builds :class:`~kitempfc.system.paths.Path` on them and re-exports both.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .. import _validate as v
from ..errors import ConfigurationError

__all__ = ["PathFamily", "PathSample"]


Expr = Callable[[Any, Mapping[str, Any]], Any]


class PathFamily:
    r"""Symbolic description of a family of paths (expressions + parameter names).

    Parameters
    ----------
    theta, phi : callable ``(tau, p) -> expression``
        Elevation and azimuth of the path. ``tau`` is a CasADi scalar symbol and
        ``p`` a mapping from parameter name to CasADi symbol. Use ``casadi``
        functions (``ca.sin``, ...) so the expressions are differentiable.
    parameter_names : sequence of str
        Names of the path parameters, in the order of the parameter vector.
    period : float
        Period of the path in ``tau`` (> 0). The paper requires periodic paths.
    name : str
        Family name used in messages and plots.
    """

    def __init__(
        self,
        theta: Expr,
        phi: Expr,
        parameter_names: tuple[str, ...] = (),
        *,
        period: float = 2 * math.pi,
        name: str = "path",
    ) -> None:
        if not isinstance(name, str):
            raise ConfigurationError(f"path family name must be a str, got {name!r} ({type(name).__name__})")
        self.name = name
        self.period = v.positive("path period", period)
        if isinstance(parameter_names, str) or not isinstance(parameter_names, (tuple, list)):
            raise ConfigurationError(
                f"path parameter_names must be a tuple of str, got {parameter_names!r} "
                f"({type(parameter_names).__name__})"
            )
        if not all(isinstance(n, str) for n in parameter_names):
            raise ConfigurationError(f"path parameter names must be str, got {parameter_names!r}")
        self.parameter_names = tuple(parameter_names)
        for which, fn in (("theta", theta), ("phi", phi)):
            if not callable(fn):
                raise ConfigurationError(
                    f"path {name!r}: {which} must be a callable (tau, p) -> CasADi expression, got {fn!r}"
                )
        if len(set(self.parameter_names)) != len(self.parameter_names):
            raise ConfigurationError(f"path parameter names must be unique, got {self.parameter_names}")
        tau = ca.SX.sym("tau")
        p = ca.SX.sym("p", len(self.parameter_names))
        pmap = {n: p[i] for i, n in enumerate(self.parameter_names)}
        try:
            th = ca.SX(theta(tau, pmap))
            ph = ca.SX(phi(tau, pmap))
        except Exception as exc:  # user expression failed on symbols
            raise ConfigurationError(
                f"path {self.name!r}: theta/phi expressions must accept a CasADi symbol tau and a "
                f"mapping of parameter symbols and use casadi functions (ca.sin, ...): {exc}"
            ) from exc
        if th.shape != (1, 1) or ph.shape != (1, 1):
            raise ConfigurationError(f"path {self.name!r}: theta and phi must be scalar expressions")
        for label, expr in (("theta", th), ("phi", ph)):
            if expr.is_constant() and not math.isfinite(float(ca.evalf(expr))):
                raise ConfigurationError(
                    f"path {self.name!r}: the {label} expression evaluates to {float(ca.evalf(expr))} for a "
                    "symbolic tau; write it with casadi functions (ca.sin, ca.cos, ...), not math/numpy ones"
                )
        dth = ca.jacobian(th, tau)
        dph = ca.jacobian(ph, tau)
        gamma = ca.atan2(dph * ca.cos(th), dth)
        dgamma = ca.jacobian(gamma, tau)
        q = ca.vertcat(th, ph, gamma)
        m = ca.vertcat(dth, dph, dgamma)
        #: CasADi function ``(tau, p) -> q_ref`` with ``gamma_ref`` in (-pi, pi].
        fname = "path_" + re.sub(r"[^A-Za-z0-9]+", "_", self.name).strip("_")
        self.reference = ca.Function(f"{fname}_qref", [tau, p], [q], ["tau", "p"], ["q_ref"])
        #: CasADi function ``(tau, p) -> m = d q_ref / d tau``.
        self.tangent = ca.Function(f"{fname}_m", [tau, p], [m], ["tau", "p"], ["m"])

    @property
    def n_parameters(self) -> int:
        """Length of the path-parameter vector."""
        return len(self.parameter_names)

    def __repr__(self) -> str:
        return f"PathFamily({self.name!r}, parameters={self.parameter_names}, period={self.period:g})"


@dataclass(frozen=True)
class PathSample:
    """Path evaluated at an array of ``tau`` values.

    Attributes
    ----------
    tau : ndarray, shape (K,)
    q : ndarray, shape (K, 3)
        ``(theta_ref, phi_ref, gamma_ref)`` with a continuous heading.
    m : ndarray, shape (K, 3)
        Tangent ``d q_ref / d tau``.
    """

    tau: NDArray[np.float64]
    q: NDArray[np.float64]
    m: NDArray[np.float64]
