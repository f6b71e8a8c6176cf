"""The shared input checks of kitempfc._validate: seeds and the replace() of the frozen configurations."""

from __future__ import annotations

import numpy as np
import pytest

import kitempfc as k
from kitempfc import _validate as v
from kitempfc.errors import ConfigurationError


def test_seed_accepts_whole_numbers_and_numpy_integers() -> None:
    assert v.seed("seed", 0) == 0
    seed = v.seed("seed", np.int64(7))
    assert seed == 7 and type(seed) is int


@pytest.mark.parametrize("bad", [-1, True, 1.0, "3", None])
def test_seed_refuses_what_is_not_a_whole_number_at_least_zero(bad: object) -> None:
    with pytest.raises(ConfigurationError, match=r"wind seed must be an integer >= 0, got"):
        v.seed("wind seed", bad)


@pytest.mark.parametrize(
    ("config", "noun"),
    [
        (k.MPFCConfig(), "field"),
        (k.TrackingOptions(), "field"),
        (k.GuidanceOptions(), "field"),
        (k.RealisticSetup(), "field"),
        (k.KalmanEstimatorConfig(), "field"),
        (k.SQPOptions(), "option"),
        (k.RTIOptions(), "option"),
        (k.IpoptOptions(), "option"),
    ],
)
def test_replace_names_the_class_the_unknown_and_the_allowed_fields(config: object, noun: str) -> None:
    name = type(config).__name__
    with pytest.raises(ConfigurationError, match=rf"{name} has no {noun}\(s\) \['bogus'\]; {noun}s: "):
        config.replace(bogus=1)  # type: ignore[attr-defined]
    assert config.replace() == config  # type: ignore[attr-defined]
