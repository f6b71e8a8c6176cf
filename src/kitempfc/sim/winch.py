r"""The winch: what the reel rate is at each simulator step (:class:`~kitempfc.sim.interfaces.Winch`).

The phases of a run schedule a reel rate (:attr:`~kitempfc.sim.results.Phase.reel_rate`). A winch
turns it into the reel rate the plant, the sensor and the estimator see:

* :class:`ScheduledWinch` (the default) is the speed-controlled winch of the paper: the schedule.
* :class:`WindAdaptiveWinch` is a supervisor as real pumping systems have one: in a reel-out phase it
  scales the scheduled reel-out speed with the wind the estimator reports, down to standing still in
  weak wind (the kite then keeps its airspeed instead of paying it out as tether speed) and, in
  weaker wind still, to reeling in at up to ``reel_in`` (the tether speed adds to the apparent wind
  and keeps the kite in the air), down to the tether length ``min_tether_length``; reel-in phases
  keep their schedule.

.. math::

   z = z_{sched}\,\mathrm{clip}(s, 0, 1)\ (s \ge 0),\quad
   z = z_{in}\max(s, -1)\ (s < 0,\ L > L_{min}),\quad
   s = \frac{\bar w - w_{low}}{w_{full} - w_{low}}\quad (z_{sched} > 0),\qquad
   \dot{\bar w} = (|w_{est}| - \bar w)/T,

with :math:`\bar w` the estimated wind speed low-passed with the time constant ``T``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from .. import _validate as v
from ..errors import ConfigurationError
from .interfaces import Estimate

__all__ = ["ScheduledWinch", "WindAdaptiveWinch"]


@dataclass(frozen=True)
class ScheduledWinch:
    """The reel rate of the schedule, unchanged (the default winch of :func:`~kitempfc.sim.simulate.simulate`)."""

    def reset(self) -> None:
        """Nothing to reset."""

    def reel_rate(self, t: float, scheduled: float, estimate: Estimate | None) -> float:
        """``scheduled`` [m/s]."""
        return scheduled


@dataclass(frozen=True)
class WindAdaptiveWinch:
    """Reel-out speed scaled with the estimated wind (see the module docstring).

    Parameters
    ----------
    low : float
        Estimated wind speed [m/s] (>= 0) at and below which the winch stands still in reel-out.
    full : float
        Estimated wind speed [m/s] (> ``low``) from which the scheduled reel-out speed is reeled.
    time_constant : float
        Time constant ``T`` [s] (>= 0) of the low pass of the estimated wind speed (0: none).
    reel_in : float
        Largest reel-in speed ``z_in`` [m/s] (>= 0) of a reel-out phase in wind below ``low``, reached
        ``full - low`` below ``low`` (0: stand still). Default 0.
    min_tether_length : float
        Tether length ``L_min`` [m] (>= 0) below which it does not reel in. Default 0.
    """

    low: float = 8.0
    full: float = 10.0
    time_constant: float = 5.0
    reel_in: float = 0.0
    min_tether_length: float = 0.0
    _run: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        low = v.nonnegative("winch low", self.low, unit="m/s")
        full = v.finite("winch full", self.full, unit="m/s")
        if not full > low:
            raise ConfigurationError(f"winch full must be > low = {low:g} m/s, got {self.full!r}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "full", full)
        object.__setattr__(self, "time_constant", v.nonnegative("winch time_constant", self.time_constant, unit="s"))
        object.__setattr__(self, "reel_in", v.nonnegative("winch reel_in", self.reel_in, unit="m/s"))
        length = v.nonnegative("winch min_tether_length", self.min_tether_length, unit="m")
        object.__setattr__(self, "min_tether_length", length)
        self.reset()

    def reset(self) -> None:
        """Forget the filtered wind."""
        self._run.clear()
        self._run.update(w=math.nan, t=math.nan)

    @property
    def wind(self) -> float:
        """The low-passed estimated wind speed [m/s] (NaN before the first estimate)."""
        return float(self._run["w"])

    def reel_rate(self, t: float, scheduled: float, estimate: Estimate | None) -> float:
        """The reel rate [m/s] at ``t`` [s]: ``scheduled`` scaled in reel-out, unchanged otherwise."""
        run = self._run
        if estimate is not None:
            w = math.hypot(float(estimate.wind[0]), float(estimate.wind[1]))
            if math.isfinite(w):
                last, t_last = run["w"], run["t"]
                if math.isnan(last) or self.time_constant == 0.0:
                    run["w"] = w
                elif t > t_last:
                    alpha = -math.expm1(-(t - t_last) / self.time_constant)
                    run["w"] = last + alpha * (w - last)
                run["t"] = t
        if scheduled <= 0.0 or math.isnan(run["w"]):
            return scheduled
        share = (run["w"] - self.low) / (self.full - self.low)
        if share >= 0.0:
            return scheduled * min(share, 1.0)
        long_enough = estimate is not None and self.min_tether_length < estimate.L  # False for a NaN length
        if self.reel_in == 0.0 or not long_enough:
            return 0.0
        return self.reel_in * max(share, -1.0)
