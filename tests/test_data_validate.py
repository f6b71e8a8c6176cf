"""Prediction benchmark on the shipped sample and on a synthetic cycle; the validate command and its refusals."""

import csv
import dataclasses
import json
import math

import numpy as np
import pytest

from kitempfc.cli import main
from kitempfc.data import load_flight, sample_path
from kitempfc.data.pathfit import PATH_FIT_COLUMNS, fit_lemniscate
from kitempfc.data.validate import (
    CSV_COLUMNS,
    MODELS,
    LawParams,
    PredictionParams,
    ValidateConfig,
    position_error,
    prediction_errors,
    read_params,
)
from kitempfc.errors import ConfigurationError, DataError


@pytest.fixture(scope="module")
def flight():
    return load_flight(sample_path())


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    out = tmp_path_factory.mktemp("val") / "id"
    assert main(["identify", "sample", "--out", str(out), "--bootstrap", "5", "--no-plots"]) == 0
    return out / "identification.json"


LAW = LawParams(glide_ratio=2.5, shear_exponent=0.2, gain=0.15, offset=0.0, gravity=0.0, dead_time=1.0)


def _synthetic(c):
    """Cycle ``c`` with (theta, phi, gamma) integrated from the kinematics: known speed, the turn-rate law, fixed L."""
    n, dt = c.n, c.dt
    L = np.full(n, 250.0)
    vk = 20.0 + 5.0 * np.sin(2 * np.pi * c.t / 8.0)
    va = np.full(n, 25.0)
    steer = 0.8 * np.sin(2 * np.pi * c.t / 9.0)
    shift = round(LAW.dead_time / dt)
    th, ph, ga = 0.5, 0.0, 0.3
    theta, phi, gamma = (np.empty(n) for _ in range(3))
    sub = 20
    for k in range(n):
        theta[k], phi[k], gamma[k] = th, ph, ga
        if k == n - 1:
            break
        d = steer[k - shift] if k >= shift else 0.0
        for j in range(sub):  # fine Euler steps, speed interpolated
            w = j / sub
            s = ((1 - w) * vk[k] + w * vk[k + 1]) / L[k]
            rate = LAW.gain * va[k] * d
            th, ph, ga = (
                th + dt / sub * s * math.cos(ga),
                ph + dt / sub * s * math.sin(ga) / math.cos(th),
                ga + dt / sub * rate,
            )
    th_dot = vk / L * np.cos(gamma)
    ph_dot = vk / L * np.sin(gamma) / np.cos(theta)
    return dataclasses.replace(
        c,
        theta=theta,
        phi=phi,
        gamma=np.angle(np.exp(1j * gamma)),
        tether_length=L,
        reel_rate=np.zeros(n),
        kite_speed=vk,
        airspeed=va,
        steering_set=steer,
        theta_dot=th_dot,
        phi_dot=ph_dot,
        phase=np.full(n, 1, dtype=c.phase.dtype),
    )


def test_position_error_is_the_angle_between_unit_vectors():
    e = position_error(np.array([0.0, 0.5]), np.array([0.0, 0.2]), np.array([0.0, 0.5]), np.array([0.1, 0.2]))
    assert e == pytest.approx([0.1, 0.0], abs=1e-12)


def test_synthetic_cycle_floor_is_exact_and_models_ordered(flight):
    c = _synthetic(flight.cycle(2))
    assert c.traction.all()
    params = PredictionParams({"traction": LAW, "retraction": LAW}, (1,), (2,))
    med = {}
    for model in MODELS:
        e, _, _ = prediction_errors([c], params, model, "traction", 1.0)
        assert e.size > 0.9 * c.n
        med[model] = float(np.median(e))
    # the kinematics integrated with the measured inputs (interpolated between 10 Hz samples)
    assert med["true-speed-floor"] < 5e-4 < med["constant-velocity"] / 10
    # the turn-rate law is exact here (up to the hold of the 10 Hz steering): the held speed is the main error
    assert med["identified-turn"] == pytest.approx(med["paper-sampled-measured-rate"], rel=0.25)
    assert med["true-speed-floor"] < med["identified-turn"] < med["constant-velocity"]
    assert med["controller-side"] < med["constant-velocity"]


def test_validate_command_on_the_sample(identified, tmp_path, capsys):
    out = tmp_path / "v"
    assert main(["validate", "sample", "--params", str(identified), "--out", str(out)]) == 0
    with (out / "prediction_error.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == CSV_COLUMNS
    keys = [(r[0], r[1], float(r[2])) for r in rows[1:]]
    assert sorted(keys) == sorted((m, p, h) for m in MODELS for p in ("traction", "retraction") for h in (0.5, 1.0))
    by = {(r[0], r[1], float(r[2])): r for r in rows[1:]}
    for key, r in by.items():
        assert int(r[-1]) > 100, key
        assert 0 < float(r[3]) <= float(r[4]), key
    floor = float(by[("true-speed-floor", "traction", 1.0)][3])
    assert floor < float(by[("controller-side", "traction", 1.0)][3]) < float(by[("paper-full", "traction", 1.0)][3])
    assert (out / "prediction_error.png").stat().st_size > 0
    with (out / "path_fit.csv").open() as fh:
        paths = list(csv.reader(fh))
    assert tuple(paths[0]) == PATH_FIT_COLUMNS and [r[0] for r in paths[1:]] == ["1", "2"]
    text = capsys.readouterr().out
    assert "controller-side" in text and "(oracle)" in text
    # same command, same numbers
    again = tmp_path / "v2"
    assert main(["validate", "sample", "--params", str(identified), "--out", str(again), "--no-plots"]) == 0
    assert (again / "prediction_error.csv").read_text() == (out / "prediction_error.csv").read_text()
    # the output policy: earlier results are replaced only with --overwrite
    assert main(["validate", "sample", "--params", str(identified), "--out", str(out), "--no-plots"]) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_validate_refuses_bad_inputs(identified, tmp_path, capsys):
    out = str(tmp_path / "v")
    assert main(["validate", "sample", "--params", str(tmp_path / "missing.json"), "--out", out]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["validate", "sample", "--params", str(identified), "--out", out, "--horizons", "-1"])
    assert "finite number > 0" in capsys.readouterr().err
    assert main(["validate", "sample", "--params", str(identified), "--out", out, "--horizons", "0.55"]) == 2
    assert "whole number" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    doc = json.loads(identified.read_text())
    doc["cycles"]["test"] = [7]
    bad.write_text(json.dumps(doc))
    assert main(["validate", "sample", "--params", str(bad), "--out", out]) == 2
    assert "[7]" in capsys.readouterr().err
    del doc["laws"]["turn_rate_set"]
    bad.write_text(json.dumps(doc))
    with pytest.raises(DataError, match="turn_rate_set"):
        read_params(bad)
    bad.write_text("{not json")
    with pytest.raises(DataError, match="not readable JSON"):
        read_params(bad)
    assert not (tmp_path / "v").exists()
    with pytest.raises(ConfigurationError, match="horizon_s"):
        ValidateConfig(horizons_s=(0.0,))


def test_path_fit_recovers_a_known_figure_eight():
    rng = np.random.default_rng(3)
    h, a, b, phi0 = 0.62, 0.09, 0.30, -0.02
    tau = np.sort(rng.uniform(0, 6 * np.pi, 900))
    theta = h + a * np.sin(2 * tau) + rng.normal(0, 1e-3, tau.size)
    phi = phi0 + b * np.cos(tau) + rng.normal(0, 1e-3, tau.size)
    fit = fit_lemniscate(theta, phi, tether_length=np.full(tau.size, 250.0), cycle=4)
    assert (fit.h, fit.a, fit.b, fit.phi0) == pytest.approx((h, a, b, phi0), abs=3e-4)
    assert fit.dist_median_rad < 1.5e-3 and fit.dist_median_m == pytest.approx(250 * fit.dist_median_rad)
    # the mirrored parameters describe the same points: the fit reports a, b >= 0
    fit2 = fit_lemniscate(theta[::-1].copy(), phi[::-1].copy())
    assert (fit2.a, fit2.b) == pytest.approx((a, b), abs=3e-4)
    with pytest.raises(ConfigurationError, match="8 finite samples"):
        fit_lemniscate(theta[:5], phi[:5])


def test_point_mass_row_predicts_from_the_past_only() -> None:
    from kitempfc.data.pointmass_predict import predict_point_mass, trailing_kite_wind
    from kitempfc.data.validate import MODELS, _starts, position_error

    assert "point-mass" in MODELS
    c = load_flight(sample_path()).cycle(2)
    w = trailing_kite_wind(c, 10.0)
    later = dataclasses.replace(c, airspeed=np.where(np.arange(c.n) > 600, 99.0, c.airspeed))
    np.testing.assert_array_equal(trailing_kite_wind(later, 10.0)[:601], w[:601])  # past samples only
    i0 = _starts(c, "traction", 10, 11)
    th, ph, _ = predict_point_mass(c, i0, 1)
    e = position_error(th, ph, c.theta[i0 + 1], c.phi[i0 + 1])
    assert 1e-4 < float(np.median(e)) < 2e-3  # 0.1 s ahead: close to the data, not identical
    th10, ph10, _ = predict_point_mass(c, i0, 10)
    assert float(np.median(position_error(th10, ph10, c.theta[i0 + 10], c.phi[i0 + 10]))) > float(np.median(e))
