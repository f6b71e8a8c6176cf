"""Identified against true model: the dynamic steering MPFC flown with the model ``identify-model`` fits.

    python benchmarks/identify_model.py            # 60 s logs, 200 windows, 60 s flights
    python benchmarks/identify_model.py --quick    # 30 s logs, 60 windows, 25 s flights

Two plants, as in ``tests/test_identify_model.py`` (whose test kite this imports): the point-mass V3
through its actuator (1 s dead time, 0.26 /s, +-0.35), whose true model is the library's default
(fitted to it) with E = 4.19, and a kite written in the test (a sideslip lag, its own turn and speed
laws and actuator: 0.6 s dead time), whose true model has its coefficients. For each: a log of the
nominal controller (the V3 model, 1 s dead time), the model identified from it, and the RMS distance
over t >= 10 s of the MPFC flying the plant with the identified model, with the true one and with the
nominal one. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import importlib.util
import tempfile
from pathlib import Path

import numpy as np

import kitempfc as k
from kitempfc.experiments.identify_model import ControlLog, identify_model
from kitempfc.ocp.dynamic_steering import DynamicSteeringModel


def _test_module():
    path = Path(__file__).resolve().parents[1] / "tests" / "test_identify_model.py"
    spec = importlib.util.spec_from_file_location("identify_model_test_kite", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    log_s, windows, fly_s = (30.0, 60, 25.0) if args.quick else (60.0, 200, 60.0)
    t = _test_module()
    act = k.SteeringActuatorParameters(dead_time=1.0, limit=0.35, rate_limit=0.26, time_constant=0.0)

    def point_mass() -> k.PointMassKitePlant:
        return k.PointMassKitePlant(k.PointMassParameters(actuator=act))

    truth_slip = DynamicSteeringModel(turn_gain=0.15, speed_length=40.0, gravity_speed_gain=0.9, time_constant=0.15)
    plants = (
        ("point-mass V3", point_mass, (DynamicSteeringModel(), 4.19, 1.0)),
        ("test kite (sideslip)", t.SlipKite, (truth_slip, 5.0, 0.6)),
    )
    print(
        "| plant | dead time identified [s] | c1 identified [rad/m] | E identified | RMS identified [rad] "
        "| RMS true [rad] | RMS nominal [rad] | identified / true |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, make, (true_model, true_E, true_dead) in plants:
        log = t._fly(make(), DynamicSteeringModel(), 4.19, 1.0, log_s)
        with tempfile.TemporaryDirectory() as tmp:
            csv = Path(tmp) / "log.csv"
            log.write_csv(csv)
            ident = identify_model(ControlLog.from_csv(csv), windows=windows)

        def rms(cfg: k.MPFCConfig, E: float, make=make) -> str:
            ctrl = k.MPFController(t.PATH, k.KiteParameters(glide_ratio=E, tether_length=300.0), cfg)
            q0 = t.PATH.reference(t.TAU0) + np.array([0.02, 0.0, 0.0])
            phases = [k.Phase("fly", t.PATH, fly_s, 1.0)]
            try:
                res = k.simulate(ctrl, q0, phases, wind=k.ConstantWind(10.0), plant=make(), dt=0.1, tau0=t.TAU0)
            except k.StateError as exc:  # the kite left Q
                return f"crash ({str(exc).split(' (')[0].split('at ')[-1]})"
            return f"{t._rms(res):.3e}"

        base = k.MPFCConfig(horizon=10, dt=0.2, terminal_decrease=False, terminal_progress=False)
        flown = rms(ident.config(base), ident.glide_ratio)
        true = rms(base.replace(model=true_model, dead_time=true_dead), true_E)
        nominal = rms(base.replace(model=DynamicSteeringModel(), dead_time=1.0), 4.19)
        ratio = f"{float(flown) / float(true):.2f}" if "crash" not in flown + true else "-"
        print(
            f"| {name} | {ident.dead_time:g} | {ident.model.turn_gain:.4f} | {ident.glide_ratio:.3g} | {flown} "
            f"| {true} | {nominal} | {ratio} |"
        )
        print(f"<!-- {name}: {ident.model}, rk4_steps {ident.config(base).rk4_steps} -->")


if __name__ == "__main__":
    main()
