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
from dataclasses import dataclass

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


class WindAdaptiveWinch:
    """Reel-out speed scaled with the estimated wind (see the module docstring).

    The settings are fixed at construction (read-only attributes); the low-passed wind is the
    winch's state between :meth:`reset` calls.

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

    __slots__ = ("_full", "_low", "_min_tether_length", "_reel_in", "_t", "_time_constant", "_w")

    def __init__(
        self,
        low: float = 8.0,
        full: float = 10.0,
        time_constant: float = 5.0,
        reel_in: float = 0.0,
        min_tether_length: float = 0.0,
    ) -> None:
        self._low = v.nonnegative("winch low", low, unit="m/s")
        self._full = v.finite("winch full", full, unit="m/s")
        if not self._full > self._low:
            raise ConfigurationError(f"winch full must be > low = {self._low:g} m/s, got {full!r}")
        self._time_constant = v.nonnegative("winch time_constant", time_constant, unit="s")
        self._reel_in = v.nonnegative("winch reel_in", reel_in, unit="m/s")
        self._min_tether_length = v.nonnegative("winch min_tether_length", min_tether_length, unit="m")
        self.reset()

    @property
    def low(self) -> float:
        """Wind [m/s] at and below which reel-out stops."""
        return self._low

    @property
    def full(self) -> float:
        """Wind [m/s] from which the scheduled reel-out is reeled."""
        return self._full

    @property
    def time_constant(self) -> float:
        """Low-pass time constant [s]."""
        return self._time_constant

    @property
    def reel_in(self) -> float:
        """Largest weak-wind reel-in speed [m/s]."""
        return self._reel_in

    @property
    def min_tether_length(self) -> float:
        """Shortest tether [m] reeled to."""
        return self._min_tether_length

    def __repr__(self) -> str:
        return (
            f"WindAdaptiveWinch(low={self._low!r}, full={self._full!r}, time_constant={self._time_constant!r}, "
            f"reel_in={self._reel_in!r}, min_tether_length={self._min_tether_length!r})"
        )

    def reset(self) -> None:
        """Forget the filtered wind."""
        self._w = math.nan
        self._t = math.nan

    @property
    def wind(self) -> float:
        """The low-passed estimated wind speed [m/s] (NaN before the first estimate)."""
        return self._w

    def reel_rate(self, t: float, scheduled: float, estimate: Estimate | None) -> float:
        """The reel rate [m/s] at ``t`` [s]: ``scheduled`` scaled in reel-out, unchanged otherwise."""
        if estimate is not None:
            w = math.hypot(float(estimate.wind[0]), float(estimate.wind[1]))
            if math.isfinite(w):
                if math.isnan(self._w) or self._time_constant == 0.0:
                    self._w = w
                elif t > self._t:
                    alpha = -math.expm1(-(t - self._t) / self._time_constant)
                    self._w += alpha * (w - self._w)
                self._t = t
        if scheduled <= 0.0 or math.isnan(self._w):
            return scheduled
        share = (self._w - self._low) / (self._full - self._low)
        if share >= 0.0:
            return scheduled * min(share, 1.0)
        long_enough = estimate is not None and self._min_tether_length < estimate.L  # False for a NaN length
        if self._reel_in == 0.0 or not long_enough:
            return 0.0
        return self._reel_in * max(share, -1.0)
