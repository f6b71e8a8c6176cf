"""Flight-data loader: hand-checked rows of the shipped sample, phases, the quality report and the errors."""

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from kitempfc.data import (
    G0,
    REQUIRED_COLUMNS,
    FlightPhase,
    check_mapping,
    load_cycle,
    load_flight,
    sample_path,
)
from kitempfc.errors import DataError, KiteMPFCError

SAMPLE = sample_path()
CYCLE1 = SAMPLE / "20191008_0001.csv.gz"
CYCLE2 = SAMPLE / "20191008_0002.csv.gz"


def _raw_rows(path: Path) -> list[str]:
    return gzip.decompress(path.read_bytes()).decode().splitlines()


def test_sample_ships_with_attribution_and_licence():
    names = {p.name for p in SAMPLE.iterdir()}
    assert {"20191008_0001.csv.gz", "20191008_0002.csv.gz", "SOURCE.md", "LICENSE.md"} <= names
    source = (SAMPLE / "SOURCE.md").read_text()
    assert "awegroup/Flightdata08102019" in source and "Schelbergen" in source and "CC BY 4.0" in source
    assert "Attribution 4.0 International" in (SAMPLE / "LICENSE.md").read_text()
    assert sum(p.stat().st_size for p in SAMPLE.iterdir()) < 300_000
    assert _raw_rows(CYCLE1)[0].split(",") == list(REQUIRED_COLUMNS)


def test_row_in_traction_mapped_by_hand():
    """Cycle 1, file line 500 (index 498), copied from the raw CSV."""
    assert _raw_rows(CYCLE1)[499] == (
        "1570531635.1,20.9599990844727,15.3,-5.2,-9.7,272.2,4.9,1.20624,349.205,4.71759,218.354,-4.17531,"
        "170.649,0.663284,0.0139157,277.159,0.943223,1.38294982910156,22.004571914672898,0.7350212335586551,"
        "22.0,2,3"
    )
    c = load_cycle(CYCLE1)
    k = 498
    assert c.cycle_id == 1
    assert c.t[k] == pytest.approx(1570531635.1 - 1570531585.3, abs=1e-6)
    assert c.theta[k] == 0.663284
    assert c.phi[k] == 0.0139157
    assert c.gamma[k] == pytest.approx(-0.943223, abs=1e-12)  # wrap(-kite_course)
    assert c.tether_length[k] == 277.159 and c.reel_rate[k] == 1.20624
    assert c.airspeed[k] == 20.9599990844727
    assert c.steering_actual[k] == pytest.approx(0.0138294982910156)
    assert c.steering_set[k] == pytest.approx(0.007350212335586551)
    assert c.depower_actual[k] == pytest.approx(0.22004571914672898)
    assert c.tether_force[k] == pytest.approx(349.205 * 9.80665)
    assert c.phase[k] == FlightPhase.TRACTION and c.phase_index[k] == 2 and c.pattern_section[k] == 3
    assert c.traction[k] and not c.retraction[k]
    # azimuth: from downwind (est_upwind_direction + pi, radians), clockwise seen from above,
    # which is the bearing of the logged position (east, north)
    bearing = math.atan2(218.354, -4.17531)
    assert math.remainder(4.71759 + math.pi + 0.0139157 - bearing, 2 * math.pi) == pytest.approx(0.0, abs=1e-4)
    assert math.atan2(170.649, math.hypot(218.354, -4.17531)) == pytest.approx(0.663284, abs=1e-5)
    # ground wind 4.9 m/s from 272.2 deg; library x downwind of 4.71759 rad, y 90 deg clockwise
    rel = math.radians(272.2) - 4.71759
    np.testing.assert_allclose(c.wind[k], [4.9 * math.cos(rel), 4.9 * math.sin(rel)], rtol=1e-12)
    assert c.wind[k, 0] > 4.8 and c.wind[k, 1] > 0  # wind from slightly north of west: blows towards +phi
    # kite_0 velocity NED (15.3, -5.2, -9.7) on the local north (zenith) / east (+phi) directions
    st, ct, sb, cb = math.sin(0.663284), math.cos(0.663284), math.sin(bearing), math.cos(bearing)
    v_east, v_north, v_up = -5.2, 15.3, 9.7
    vn = -st * sb * v_east - st * cb * v_north + ct * v_up
    ve = cb * v_east - sb * v_north
    assert vn > 0 and ve < 0  # climbing, towards decreasing phi: gamma in (-pi/2, 0)
    assert c.theta_dot[k] == pytest.approx(vn / 277.159, rel=1e-4)
    assert c.phi_dot[k] == pytest.approx(ve / (277.159 * ct), rel=1e-4)
    assert c.kite_speed[k] == pytest.approx(math.hypot(vn, ve), rel=1e-4)
    assert c.angular_speed[k] == pytest.approx(math.hypot(vn, ve) / 277.159, rel=1e-4)
    assert math.atan2(ve, vn) == pytest.approx(c.gamma[k], abs=1e-4)  # kite_course is the kite_0 velocity's
    # theta_dot = s cos(gamma), phi_dot cos(theta) = s sin(gamma) in sign, from the logged angles alone
    assert c.theta[k + 1] - c.theta[k - 1] > 0
    assert c.phi[k + 1] - c.phi[k - 1] < 0


def test_row_in_retraction_and_first_row_mapped_by_hand():
    rows = _raw_rows(CYCLE2)
    assert rows[1].startswith("1570531719.1,")
    assert rows[1099] == (
        "1570531828.9,16.7099990844727,-2.1,-7.3,-0.9,272.6,8.6,-3.777730000000001,97.14,4.67957,171.128,6.84323,"
        "259.235,0.986969,-0.00712555,310.7,6.01799,-6.673492431640621,29.9990730285645,-6.19772481918335,30.0,4,-1"
    )
    c = load_cycle(CYCLE2)
    k = 1098
    assert c.cycle_id == 2
    assert c.t[k] == pytest.approx(1570531828.9 - 1570531719.1, abs=1e-6)
    assert c.gamma[k] == pytest.approx(2 * math.pi - 6.01799)  # -6.01799 wrapped to (-pi, pi]
    assert c.phi[k] == -0.00712555 and c.reel_rate[k] == -3.777730000000001
    assert c.steering_actual[k] == pytest.approx(-0.06673492431640621)
    assert c.tether_force[k] == pytest.approx(97.14 * G0)
    assert c.phase[k] == FlightPhase.RETRACTION and c.retraction[k]
    rel = math.radians(272.6) - 4.67957
    np.testing.assert_allclose(c.wind[k], [8.6 * math.cos(rel), 8.6 * math.sin(rel)], rtol=1e-12)

    c1 = load_cycle(CYCLE1)
    assert c1.t[0] == 0.0 and c1.t0_unix == 1570531585.3
    assert c1.gamma[0] == pytest.approx(-1.40329, abs=1e-12) and c1.phi[0] == 0.298654
    assert c1.phase[0] == FlightPhase.TRANSITION and c1.phase_index[0] == 0
    bearing = math.atan2(42.614, -13.6803)
    assert math.remainder(4.72435 + math.pi + 0.298654 - bearing, 2 * math.pi) == pytest.approx(0.0, abs=1e-4)


def test_phases_follow_the_data_sets_phase_column():
    c = load_cycle(CYCLE1)
    assert set(np.unique(c.phase_index).tolist()) == {0, 1, 2, 3, 4, 5}
    np.testing.assert_array_equal(c.traction, np.isin(c.phase_index, [1, 2]))
    np.testing.assert_array_equal(c.retraction, c.phase_index == 4)
    np.testing.assert_array_equal(c.transition, np.isin(c.phase_index, [0, 3, 5]))
    np.testing.assert_array_equal(c.mask("traction"), c.traction)
    assert c.mask("all").all()
    with pytest.raises(DataError, match="unknown flight phase 'landing'"):
        c.mask("landing")
    assert c.reel_rate[c.traction].mean() > 0 > c.reel_rate[c.retraction].mean()


def test_flight_loads_the_sample_directory_and_arrays_are_read_only():
    f = load_flight(sample_path())
    assert f.cycle_ids == (1, 2) and len(f) == 2
    assert f.cycle(2).cycle_id == 2 and f.select([2]).cycle_ids == (2,)
    with pytest.raises(DataError, match="cycle 7 is not in this flight"):
        f.cycle(7)
    c = f.cycles[0]
    assert c.q.shape == (c.n, 3) and c.wind.shape == (c.n, 2)
    assert np.all(np.abs(c.gamma) <= math.pi)
    with pytest.raises(ValueError):
        c.theta[0] = 0.0
    assert load_flight([CYCLE2, CYCLE1]).cycle_ids == (1, 2)


def test_quality_report_of_the_sample():
    q = load_cycle(CYCLE1).quality
    assert q.n_samples == 1339 and q.gaps == () and q.nan_counts == {}
    assert q.sample_interval == pytest.approx(0.1, abs=1e-6)
    assert q.duration == pytest.approx(133.8, abs=1e-6)
    assert q.wind_update_interval == pytest.approx(1.0, abs=0.05)  # the ground anemometer: 1 Hz
    assert q.wind_direction_update_interval == pytest.approx(1.0, abs=0.05)
    assert q.to_dict()["n_samples"] == 1339


def test_mapping_check_on_the_sample():
    m = check_mapping(load_flight(sample_path()).cycles)
    assert m.course_error_deg < 0.01
    assert m.direction_error_median_deg < 5.0
    assert m.theta_sign_agreement_clear > 0.99 and m.phi_sign_agreement_clear > 0.99


def _write(tmp_path: Path, name: str, header: list[str], rows: list[list[str]]) -> Path:
    p = tmp_path / name
    p.write_text("\n".join(",".join(r) for r in [header, *rows]) + "\n")
    return p


def _sample_rows(n: int) -> tuple[list[str], list[list[str]]]:
    lines = _raw_rows(CYCLE1)
    return lines[0].split(","), [line.split(",") for line in lines[1 : n + 1]]


def test_missing_columns_are_named(tmp_path):
    header, rows = _sample_rows(5)
    drop = {header.index("kite_course"), header.index("phase")}
    p = _write(
        tmp_path,
        "x_0003.csv",
        [h for i, h in enumerate(header) if i not in drop],
        [[v for i, v in enumerate(r) if i not in drop] for r in rows],
    )
    with pytest.raises(DataError, match=r"x_0003.csv: missing required column\(s\) kite_course, phase") as exc:
        load_cycle(p)
    assert isinstance(exc.value, KiteMPFCError) and isinstance(exc.value, ValueError)


def test_bad_values_gaps_and_names(tmp_path):
    header, rows = _sample_rows(6)
    i = header.index("kite_elevation")
    bad = [list(r) for r in rows]
    bad[2][i] = "nan"
    with pytest.raises(DataError, match=r"NaN or empty values in required column\(s\) kite_elevation \(1\)"):
        load_cycle(_write(tmp_path, "a_0001.csv", header, bad))
    bad[2][i] = "high"
    with pytest.raises(DataError, match=r"column 'kite_elevation', row 4: 'high' is not a number"):
        load_cycle(_write(tmp_path, "b_0001.csv", header, bad))
    back = [list(r) for r in rows]
    back[3][0] = back[1][0]
    with pytest.raises(DataError, match="time must increase strictly"):
        load_cycle(_write(tmp_path, "c_0001.csv", header, back))
    gap = [r for k, r in enumerate(rows) if k != 3]
    q = load_cycle(_write(tmp_path, "d_0001.csv", header, gap)).quality
    assert len(q.gaps) == 1 and q.gaps[0] == pytest.approx((0.4, 0.2), abs=1e-6)
    with pytest.raises(DataError, match="cannot take the cycle number"):
        load_cycle(_write(tmp_path, "cycle.csv", header, rows))
    assert load_cycle(tmp_path / "cycle.csv", cycle_id=9).cycle_id == 9
    with pytest.raises(DataError, match="does not exist"):
        load_flight(tmp_path / "nothing")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match="no cycle files"):
        load_flight(empty)
