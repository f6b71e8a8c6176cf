"""Identification on the shipped sample and on synthetic cycles with known parameters; the identify command."""

import dataclasses
import json
import math

import numpy as np
import pytest

from kitempfc.cli import main
from kitempfc.data import load_flight, sample_path
from kitempfc.data.identify import IdentifyConfig, identify, split_cycles
from kitempfc.data.laws import delayed, kite_wind, measured_turn_rate, paper_speed, turn_rate
from kitempfc.errors import ConfigurationError


@pytest.fixture(scope="module")
def flight():
    return load_flight(sample_path())


def _with_speed(flight, E, alpha):
    """The sample's cycles with the kite speed replaced by the paper's law."""
    return dataclasses.replace(
        flight, cycles=tuple(dataclasses.replace(c, kite_speed=paper_speed(c, E, alpha)) for c in flight.cycles)
    )


def _with_heading(flight, c1, c0, c2, delay):
    """The sample's cycles with the heading integrated from the turn-rate law (set steering)."""
    out = []
    for c in flight.cycles:
        shift = round(delay / c.dt)
        gamma = np.empty(c.n)
        gamma[0] = c.gamma[0]
        for k in range(c.n - 1):  # explicit Euler, the gravity term on the integrated heading
            steer = c.steering_set[k - shift] if k >= shift else 0.0
            grav = 9.80665 * math.cos(c.theta[k]) * math.sin(gamma[k]) / c.kite_speed[k]
            rate = c1 * c.airspeed[k] * steer + c0 * c.airspeed[k] + c2 * grav
            gamma[k + 1] = gamma[k] + rate * (c.t[k + 1] - c.t[k])
        out.append(dataclasses.replace(c, gamma=np.angle(np.exp(1j * gamma))))
    return dataclasses.replace(flight, cycles=tuple(out))


def test_identify_recovers_known_parameters(flight):
    res = identify(_with_speed(flight, 3.0, 0.2), IdentifyConfig(bootstrap=5))
    p = res.law("speed_paper").params
    assert p["glide_ratio"].value == pytest.approx(3.0, rel=1e-4)
    assert p["shear_exponent"].value == pytest.approx(0.2, abs=1e-4)
    assert res.law("speed_paper").test.r2 == pytest.approx(1.0)
    res = identify(_with_heading(flight, 0.2, 0.01, 0.25, 1.0), IdentifyConfig(bootstrap=5))
    t = res.law("turn_rate_set").params
    assert t["dead_time"].value == pytest.approx(1.0, abs=0.11)  # Euler steps read by central differences: +dt/2
    assert t["gain"].value == pytest.approx(0.2, rel=0.05)
    assert t["gravity"].value == pytest.approx(0.25, rel=0.1)
    assert res.law("turn_rate_set").test.r2 > 0.95


def test_identify_on_the_sample_is_reproducible_and_scored(flight):
    cfg = IdentifyConfig(bootstrap=20)
    a, b = identify(flight, cfg), identify(flight, cfg)
    assert a.fit_cycles == (1,) and a.test_cycles == (2,)
    assert a.headline() == b.headline()
    head = a.headline()
    for key in ("glide_ratio", "shear_exponent", "turn_rate_gain", "steering_dead_time"):
        lo, hi = head[key]["interval"]
        assert lo <= hi and math.isfinite(head[key]["value"])
    actual = a.law("turn_rate_actual")
    assert actual.test.r2 > 0.8 and 0.1 < actual.params["gain"].value < 0.3
    assert 0.5 <= a.law("turn_rate_set").params["dead_time"].value <= 1.5
    assert 0.5 <= a.steering_lag_s <= 1.5
    c = flight.cycle(2)
    assert a.law("speed_kite_wind", "retraction").predict(c).shape == (c.n,)
    with pytest.raises(ConfigurationError, match="no fit of law 'x'"):
        a.law("x")


def test_laws_helpers(flight):
    c = flight.cycles[0]
    np.testing.assert_array_equal(delayed(np.arange(4.0), 1)[1:], [0.0, 1.0, 2.0])
    assert np.isnan(delayed(np.arange(4.0), -1)[-1])
    w = kite_wind(c)
    assert np.nanmedian(w[c.traction]) > 0
    r = measured_turn_rate(c)
    assert r.shape == (c.n,) and np.all(np.isfinite(r))
    with pytest.raises(ConfigurationError, match="steering must be 'actual' or 'set'"):
        turn_rate(c, 0.1, steering="left")  # type: ignore[arg-type]


def test_split_and_config_errors(flight):
    assert split_cycles(flight, IdentifyConfig(fit_cycles=(2,))) == ((2,), (1,))
    with pytest.raises(ConfigurationError, match="both fit and test"):
        split_cycles(flight, IdentifyConfig(fit_cycles=(1, 2), test_cycles=(2,)))
    with pytest.raises(ConfigurationError, match=r"cycle\(s\) \[9\] are not in the data"):
        split_cycles(flight, IdentifyConfig(fit_cycles=(9,)))
    with pytest.raises(ConfigurationError, match="at least 2 cycles"):
        split_cycles(flight.select([1]), IdentifyConfig())
    with pytest.raises(ConfigurationError, match="min_dead_time must be <= max_dead_time"):
        IdentifyConfig(min_dead_time=2.0, max_dead_time=1.0)
    with pytest.raises(ConfigurationError, match="bootstrap must be an integer >= 1"):
        IdentifyConfig(bootstrap=0)


def test_identify_command_on_the_sample(tmp_path, capsys):
    out = tmp_path / "id"
    assert main(["identify", "sample", "--out", str(out), "--bootstrap", "10"]) == 0
    doc = json.loads((out / "identification.json").read_text())
    for key in ("glide_ratio", "shear_exponent", "turn_rate_gain", "steering_dead_time"):
        assert set(doc[key]) >= {"value", "interval"} and len(doc[key]["interval"]) == 2
    assert doc["cycles"] == {"fit": [1], "test": [2]}
    assert doc["scores"]["turn_rate_actual"]["traction"]["test"]["r2"] > 0.8
    assert doc["command"] == f"kitempfc identify sample --out {out} --bootstrap 10"
    assert doc["mapping_check"]["traction"]["course_error_deg"] < 0.01
    assert doc["data_quality"]["1"]["wind_update_interval_s"] == pytest.approx(1.0, abs=0.05)
    for name in ("speed_fit.png", "turn_rate_fit.png", "delay_scan.png"):
        assert (out / name).stat().st_size > 0
    assert "turn_rate_gain" in capsys.readouterr().out
    assert main(["identify", "sample", "--out", str(out), "--fit-cycles", "1-x", "--no-plots"]) == 2
    assert "--fit-cycles must be cycle numbers" in capsys.readouterr().err
    assert main(["identify", str(tmp_path / "none"), "--out", str(tmp_path / "id2")]) == 2
    assert "does not exist" in capsys.readouterr().err
    # the output policy of every command: earlier results are replaced only with --overwrite
    assert main(["identify", "sample", "--out", str(out), "--bootstrap", "10", "--no-plots"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["identify", "sample", "--out", str(out), "--bootstrap", "10", "--no-plots", "--overwrite"]) == 0
    assert (out / "identification.json").is_file() and not (out / "speed_fit.png").exists()
