"""The winch seam: the scheduled reel rate, and the reel rate scaled with the estimated wind."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kitempfc.errors import ConfigurationError
from kitempfc.sim.interfaces import Estimate
from kitempfc.sim.winch import ScheduledWinch, WindAdaptiveWinch


def _estimate(wind: float, L: float = 300.0) -> Estimate:
    return Estimate(q=np.array([0.6, 0.0, 0.0]), L=L, z=0.0, wind=np.array([wind, 0.0]))


def test_the_scheduled_winch_reels_the_schedule() -> None:
    w = ScheduledWinch()
    assert w.reel_rate(0.0, 1.5, _estimate(3.0)) == 1.5
    assert w.reel_rate(0.0, -2.0, None) == -2.0


def test_reel_out_scales_with_the_estimated_wind_and_reel_in_is_kept() -> None:
    w = WindAdaptiveWinch(low=7.5, full=10.0, time_constant=0.0)
    assert w.reel_rate(0.0, 1.0, None) == 1.0  # no estimate yet: the schedule
    assert w.reel_rate(0.0, 1.0, _estimate(12.0)) == 1.0
    assert w.reel_rate(0.1, 1.0, _estimate(8.75)) == pytest.approx(0.5)
    assert w.reel_rate(0.2, 1.0, _estimate(6.0)) == 0.0  # stands still without a reel-in speed
    assert w.reel_rate(0.3, -2.0, _estimate(6.0)) == -2.0  # a reel-in phase keeps its schedule


def test_the_estimated_wind_is_low_passed() -> None:
    w = WindAdaptiveWinch(low=0.0, full=10.0, time_constant=5.0)
    w.reel_rate(0.0, 1.0, _estimate(10.0))
    w.reel_rate(5.0, 1.0, _estimate(0.0))
    assert w.wind == pytest.approx(10.0 * math.exp(-1.0))
    w.reset()
    assert math.isnan(w.wind)


def test_weak_wind_reels_in_down_to_the_shortest_tether() -> None:
    w = WindAdaptiveWinch(low=7.5, full=10.0, time_constant=0.0, reel_in=1.0, min_tether_length=150.0)
    assert w.reel_rate(0.0, 1.0, _estimate(6.25)) == pytest.approx(-0.5)  # half-way below low
    assert w.reel_rate(0.1, 1.0, _estimate(3.0)) == pytest.approx(-1.0)  # at most reel_in
    assert w.reel_rate(0.2, 1.0, _estimate(3.0, L=150.0)) == 0.0  # the shortest tether reached
    assert w.reel_rate(0.3, 1.0, _estimate(3.0, L=math.nan)) == 0.0  # no length known: no reel-in


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"low": 10.0, "full": 8.0}, "winch full must be > low"),
        ({"reel_in": -1.0}, "winch reel_in"),
        ({"min_tether_length": math.nan}, "winch min_tether_length"),
        ({"time_constant": -1.0}, "winch time_constant"),
    ],
)
def test_bad_winch_settings_are_refused(kw: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigurationError, match=match):
        WindAdaptiveWinch(**kw)
