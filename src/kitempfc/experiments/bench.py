"""Solver benchmark: configurations side by side, in one process (``kitempfc bench``).

Every configuration flies the same scenarios (``nominal``, ``sampled-speed``,
``pumping-cycle``, see :mod:`kitempfc.sim.scenarios`) in closed loop with the
independent plant of :func:`~kitempfc.sim.simulate.simulate`. Per configuration and
scenario the table reports the per-step solve time (mean / median / p99 / max
over every step of every repetition except the cold first step of each run,
which is reported separately), the
iterations, the closed-loop RMS path error, the ratio of the *plain*
configuration's mean and median solve time to this one's, and how many
simulated seconds the whole loop (controller + plant + logging) runs per
wall-clock second. For RTI the feedback phase and the whole step are timed
separately. A *floor* section times one evaluation of the compiled
linearisation/condensing function, one QP solve and one dual expansion.

Configurations
--------------
``plain``   the paper's setup as one would write it: CasADi MX graph, IPOPT
            with its default options (output silenced), cold start each step
            from one guess.
``ipopt``   the tuned IPOPT baseline: SX graph, primal-dual warm start, MPC options.
``sqp``     the default: condensed SQP, compiled, the Gauss–Newton loop in C, KKT tolerance 1e-6.
``sqp-pyloop``  the same with the SQP loop in Python (``c_loop=False``): same iterates.
``sqp-coldipopt`` ``sqp`` with ``cold_solver="ipopt"``: the cold-start guesses finished by IPOPT.
``rti``     real-time iteration (one Gauss–Newton SQP iteration per sample).
``c``       the exported C library (:mod:`kitempfc.embedded`) as the back end through ctypes
            (``CSolverOptions``): the Gauss–Newton SQP in C, the rest of the step in Python.
            Run on request (``--configs ... c``), as it builds the library. With ``c``
            selected, the C library is also timed *in C* over the recorded closed
            loops of the Python SQP (:mod:`kitempfc.embedded.harness`: converged SQP and RTI,
            ``clock_gettime`` and, with valgrind, callgrind instruction counts).

Timings on a shared machine are noisy: the load average is recorded before
and after, and medians are the numbers to quote.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .._build.codegen import BufferedFunction, compile_functions
from ..analysis.report import ResultsDir
from ..control.mpfc import MPFController
from ..embedded.backend import CSolverOptions
from ..embedded.harness import harness_rows
from ..errors import ConfigurationError
from ..ocp import MPFCConfig
from ..sim.interfaces import StepRecord
from ..sim.scenarios import get_scenario
from ..sim.simulate import simulate
from ..solvers import IpoptOptions, RTIOptions, SolverOptions, SQPBackend, SQPOptions
from ..system.plants import Plant

__all__ = ["add_arguments", "run"]

#: IPOPT's own defaults (made explicit: the library's IPOPT back end otherwise caps max_iter at 200).
PLAIN_IPOPT_OPTIONS = IpoptOptions(tol=1e-8, max_iter=3000, warm_start=False)
SCENARIO_NAMES = ("nominal", "sampled-speed", "pumping-cycle")


def _configs(base: MPFCConfig) -> dict[str, tuple[MPFCConfig, SolverOptions]]:
    """The benchmarked configurations: name -> (problem, solver options)."""
    plain = base.replace(graph="MX", warm_start=False, cold_start=("nominal-rate",))
    return {
        "plain": (plain, PLAIN_IPOPT_OPTIONS),
        "ipopt": (base, IpoptOptions()),
        "sqp": (base, SQPOptions()),
        "sqp-pyloop": (base, SQPOptions(c_loop=False)),
        "sqp-coldipopt": (base, SQPOptions(cold_solver="ipopt")),
        "rti": (base, RTIOptions()),
        "c": (base, CSolverOptions()),
    }


@dataclass
class _Probe:
    """Observes every controller step (``simulate``'s ``on_step``) to collect what the result arrays do not hold."""

    controller: MPFController
    feedback: list[float] = field(default_factory=list)
    preparation: list[float] = field(default_factory=list)
    plans: list[NDArray[np.float64]] = field(default_factory=list)
    reinit: int = 0

    def __post_init__(self) -> None:
        ocp = self.controller.ocp
        self._lb = ocp.lbw[ocp.u_index]
        self._ub = ocp.ubw[ocp.u_index]

    def __call__(self, record: StepRecord) -> None:
        res = record.result
        phases = self.controller.backend.phase_times()
        if phases is not None:
            if res.status == "rti":  # a real-time iteration (not a cold start or a re-initialisation)
                self.feedback.append(phases[0])
                self.preparation.append(phases[1])
            else:
                self.reinit += 1
        if res.plan is not None:
            self.plans.append(res.plan.u_pred)  # checked after the run: the probe must not add to the timed step

    @property
    def u_violation(self) -> float:
        """Largest input-bound violation of the returned plans (finite ones)."""
        worst = 0.0
        for u in self.plans:
            if np.all(np.isfinite(u)):
                worst = max(worst, float(np.max(np.maximum(self._lb - u, 0.0) + np.maximum(u - self._ub, 0.0))))
        return worst


def _stats(x: NDArray[np.float64]) -> dict[str, float]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": math.nan, "median": math.nan, "p99": math.nan, "max": math.nan}
    return {
        "mean": float(np.mean(x)),
        "median": float(np.median(x)),
        "p99": float(np.percentile(x, 99)),
        "max": float(np.max(x)),
    }


def _bench_one(
    name: str, setup: tuple[MPFCConfig, SolverOptions], scenario: str, duration: float, reps: int
) -> dict[str, Any]:
    sc = get_scenario(scenario)
    cfg, solver = setup
    cfg = cfg.replace(prediction=sc.config.prediction)
    t0 = time.perf_counter()
    ctrl = MPFController(sc.phases[0].path, sc.kite, cfg, solver=solver)
    ctrl.backend.build_all()  # as a real-time user would: no solve pays for the builds
    build = time.perf_counter() - t0
    probe = _Probe(ctrl)
    plant = Plant(sc.kite)
    solve, iters, walls, rms, rms_steady, succ, rti_steps = [], [], [], [], [], [], []
    u_applied_viol = 0.0
    for _ in range(reps):
        res = simulate(
            ctrl, np.asarray(sc.q0), sc.phases, wind=sc.wind, plant=plant, duration=duration, name=name, on_step=probe
        )
        solve.append(res.solve_time)
        rti_steps.append(res.solve_time[np.asarray(res.status) == "rti"])  # real-time iterations only
        iters.append(res.iterations)
        walls.append(res.wall_time)
        succ.append(res.success)
        e2 = np.sum(res.e**2, axis=1)
        rms.append(math.sqrt(float(np.mean(e2))))
        steady = res.t >= min(5.0, 0.5 * duration)
        rms_steady.append(math.sqrt(float(np.mean(e2[steady]))))
        u = res.u
        u_applied_viol = max(
            u_applied_viol,
            float(np.max(np.maximum(-u[:, 0], 0) + np.maximum(np.abs(u[:, 1]) - cfg.u_gamma_max, 0))),
        )
    st = np.concatenate(solve)
    warm = np.concatenate([x[1:] for x in solve])
    row: dict[str, Any] = {
        "config": name,
        "scenario": scenario,
        "duration": duration,
        "reps": reps,
        "steps": int(st.size),
        "build_s": build,
        "solve": _stats(st),
        "solve_warm": _stats(warm),
        "cold_step": float(np.mean([x[0] for x in solve])),
        "iterations": float(np.mean(np.concatenate(iters))),
        "success_rate": float(np.mean(np.concatenate(succ))),
        "rms_error": float(np.mean(rms)),
        "rms_error_after_5s": float(np.mean(rms_steady)),
        "sim_per_wall": float(duration * reps / sum(walls)),
        "wall_per_step_us": float(sum(walls) / st.size * 1e6),
        "u_violation_plan": probe.u_violation,
        "u_violation_applied": u_applied_viol,
    }
    be = ctrl.backend
    if be.phase_times() is not None:  # the real-time iteration's two phases, as the probe timed them
        row["feedback"] = _stats(np.asarray(probe.feedback))
        row["preparation"] = _stats(np.asarray(probe.preparation))
        row["rti_reinit_steps"] = probe.reinit
        row["rti_step_total"] = _stats(np.asarray(probe.feedback) + np.asarray(probe.preparation))
        row["rti_controller_step"] = _stats(np.concatenate(rti_steps))
    row.update(be.statistics())
    return row


def _timeit(f: Any, n: int) -> float:
    f()
    best = math.inf
    for _ in range(5):  # best of 5 batches: the least disturbed by other processes
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def _floor(n: int) -> dict[str, Any]:
    """Time the building blocks of one SQP iteration on a representative state."""
    sc = get_scenario("nominal")
    ctrl = MPFController(sc.phases[0].path, sc.kite, MPFCConfig(), solver=SQPOptions())
    res = simulate(ctrl, np.asarray(sc.q0), sc.phases, duration=10.0)
    be: SQPBackend = ctrl.backend  # type: ignore[assignment]
    ws = be.workspace
    # ws.w / ws.p / the multipliers hold the last (converged) solve of the run
    prep_t = _timeit(ws.prep.eval, n)
    qp_t = _timeit(ws.qp.eval, n)
    exp_t = _timeit(ws.expand.eval, n)
    # the same NLP functions without condensing: f, g, grad f, jac g (compiled the same way)
    ocp = ws.ocp
    f_plain = ca.Function(
        "kmpfc_fg", [ocp.w, ocp.p], [ocp.J, ocp.g, ca.gradient(ocp.J, ocp.w), ca.jacobian(ocp.g, ocp.w)]
    )
    (f_fast,), rep = compile_functions([f_plain], "kmpfc_fg")
    bf = BufferedFunction(f_fast)
    bf.inputs[0][:] = ws.w
    bf.inputs[1][:] = ws.p
    fg_t = _timeit(bf.eval, n)
    per_iter = prep_t + qp_t + exp_t
    it = float(np.median(res.iterations[1:]))
    return {
        "prep_us": prep_t * 1e6,
        "qp_us": qp_t * 1e6,
        "expand_us": exp_t * 1e6,
        "f_g_derivatives_us": fg_t * 1e6,
        "per_iteration_us": per_iter * 1e6,
        "median_iterations": it,
        "floor_solve_us": (it * per_iter + prep_t) * 1e6,  # it iterations + the final KKT check
        "measured_median_solve_us": float(np.median(res.solve_time[1:]) * 1e6),
        "compile": rep.mode,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``bench`` options to ``parser``."""
    from ..cli import OVERWRITE_HELP, duration_arg, int_arg

    parser.add_argument("--quick", action="store_true", help="CI smoke run: nominal only, 2 s, one repetition")
    parser.add_argument("--out", default="bench", metavar="DIR", help="write bench.json and bench.md here")
    parser.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    parser.add_argument(
        "--reps",
        type=int_arg(1, 1000),
        default=3,
        help="repetitions of each run (default 3; plain runs once)",
    )
    parser.add_argument(
        "--duration", type=duration_arg, default=None, help="simulated seconds per run (default: scenario's)"
    )
    parser.add_argument(
        "--configs",
        nargs="*",
        default=None,
        metavar="NAME",
        help="subset of: plain ipopt sqp sqp-pyloop sqp-coldipopt rti c (default: all but c, which builds "
        "the exported C library and adds the C-harness table)",
    )
    parser.add_argument(
        "--scenarios", nargs="*", default=None, metavar="SCENARIO", help=f"subset of {', '.join(SCENARIO_NAMES)}"
    )


def _fmt_us(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x * 1e6:.0f}" if x * 1e6 >= 10 else f"{x * 1e6:.1f}"


def _table(rows: list[dict[str, Any]]) -> list[str]:
    head = (
        "| scenario | config | mean µs | median µs | p99 µs | max µs | cold step µs | iter | RMS err "
        "| ratio mean | ratio median | sim s / wall s | RTI feedback mean / median µs "
        "| exact-Hessian stage / IPOPT fallbacks |"
    )
    lines = [head, "|" + "---|" * 14]
    for r in rows:
        s = r["solve_warm"]
        fb = r.get("feedback")
        fb_txt = f"{_fmt_us(fb['mean'])} / {_fmt_us(fb['median'])}" if fb else ""
        cells = [
            r["scenario"],
            r["config"],
            _fmt_us(s["mean"]),
            _fmt_us(s["median"]),
            _fmt_us(s["p99"]),
            _fmt_us(s["max"]),
            _fmt_us(r["cold_step"]),
            f"{r['iterations']:.1f}",
            f"{r['rms_error']:.4g}",
            f"{r.get('ratio_mean', math.nan):.1f}",
            f"{r.get('ratio_median', math.nan):.1f}",
            f"{r['sim_per_wall']:.0f}",
            fb_txt,
            f"{r['second_stage']} / {r['ipopt_fallbacks']}"
            if "ipopt_fallbacks" in r
            else (f"{r['python_sqp_solves']} by the Python SQP" if "python_sqp_solves" in r else ""),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _c_table(rows: list[dict[str, Any]]) -> list[str]:
    """The C-harness table and the floor estimate (see :mod:`kitempfc.embedded.harness`)."""
    head = (
        "| scenario | mode | steps | mean µs | median µs | p99 µs | max µs | unconverged | iter "
        "| instructions / step | data accesses / step | max abs du vs Python SQP |"
    )
    out = [head, "|" + "---|" * 12]
    notes = []
    for r in rows:
        fn = "mpfc_step" if r["mode"] == "sqp" else "mpfc_feedback"
        t = r["step_us"]
        cg = r.get(f"callgrind_{fn}", {})
        cells = [
            r["scenario"],
            "converged SQP (mpfc_step)" if r["mode"] == "sqp" else "RTI feedback (mpfc_feedback)",
            str(r["steps"]),
            f"{t['mean']:.1f}",
            f"{t['median']:.1f}",
            f"{t['p99']:.1f}",
            f"{t['max']:.1f}",
            str(r["unconverged"]),
            f"{r['iterations']:.2f}",
            f"{cg['Ir']:.0f}" if cg else "-",
            f"{cg['Dr'] + cg['Dw']:.0f}" if cg else "-",
            f"{r['max_du_vs_python']:.1e}" if "max_du_vs_python" in r else "",
        ]
        out.append("| " + " | ".join(cells) + " |")
        if r["mode"] == "rti":
            p, tot = r["prepare_us"], r["total_us"]
            cgp = r.get("callgrind_mpfc_prepare", {})
            ir_p = f", {cgp['Ir']:.0f} instructions" if cgp else ""
            notes.append(
                f"- {r['scenario']}: RTI preparation (mpfc_prepare) mean {p['mean']:.1f} µs, "
                f"median {p['median']:.1f} µs{ir_p}; feedback + preparation mean {tot['mean']:.1f} µs, "
                f"median {tot['median']:.1f} µs, p99 {tot['p99']:.1f} µs"
            )
        elif "callgrind_mpfc_step" in r and r["iterations"] > 0:
            fl, cs = r["floor"], r["callgrind_mpfc_step"]
            per_it = r["iterations"] + 1  # the iterations and the final linearisation
            ir_it = cs["Ir"] / per_it
            kib_it = 8 * (cs["Dr"] + cs["Dw"]) / per_it / 1024
            notes.append(
                f"- {r['scenario']}: floor estimate {fl['per_iteration_ops']:.0f} operations per Gauss-Newton "
                f"iteration (prep {fl['prep_ops']:.0f}, expand {fl['expand_ops']:.0f}, QP {fl['qp_ops']:.0f}), "
                f"{fl['per_iteration_bytes'] / 1024:.0f} KiB of arrays touched; measured {ir_it:.0f} instructions "
                f"per iteration (callgrind), ratio {ir_it / fl['per_iteration_ops']:.2f}; data accesses "
                f"{kib_it:.0f} KiB per iteration (counted as 8-byte words)"
            )
    ws = rows[0]["workspace_bytes"]
    notes.append(f"- workspace (sizeof(mpfc_t), no heap): {ws} bytes ({ws / 1024:.1f} KiB)")
    return [*out, "", *notes]


def _selection(args: argparse.Namespace, quick: bool) -> tuple[list[str], list[str]]:
    """The scenarios and the configurations to bench, checked before any run."""
    scen = list(getattr(args, "scenarios", None) or (("nominal",) if quick else SCENARIO_NAMES))
    allowed = ("plain", "ipopt", "sqp", "sqp-pyloop", "sqp-coldipopt", "rti", "c")
    # "c" builds the C library (a minute per problem) and runs the C harness: on request only
    names = list(getattr(args, "configs", None) or allowed[:-1])
    bad = [n for n in names if n not in allowed]
    if bad:
        raise ConfigurationError(f"unknown bench configuration(s) {bad}; allowed: {', '.join(allowed)}")
    for scenario in scen:
        get_scenario(scenario)  # unknown names fail before any run
    return scen, names


def _bench_scenario(
    scenario: str, names: list[str], reps: int, quick: bool, args: argparse.Namespace
) -> list[dict[str, Any]]:
    """The rows of one scenario, with the ratios to ``plain`` and RTI's error relative to SQP."""
    sc = get_scenario(scenario)
    duration = 2.0 if quick else (args.duration if getattr(args, "duration", None) else sc.duration)
    configs = _configs(sc.config)
    by: dict[str, dict[str, Any]] = {}
    rows: list[dict[str, Any]] = []
    for name in names:
        row = _bench_one(name, configs[name], scenario, duration, 1 if name == "plain" else reps)
        by[name] = row
        rows.append(row)
    if "plain" in by:
        for row in by.values():
            row["ratio_mean"] = by["plain"]["solve_warm"]["mean"] / row["solve_warm"]["mean"]
            row["ratio_median"] = by["plain"]["solve_warm"]["median"] / row["solve_warm"]["median"]
    if "rti" in by and "sqp" in by:
        by["rti"]["rms_vs_sqp"] = by["rti"]["rms_error"] / by["sqp"]["rms_error"] - 1.0
        by["rti"]["rms_after_5s_vs_sqp"] = by["rti"]["rms_error_after_5s"] / by["sqp"]["rms_error_after_5s"] - 1.0
    return rows


def _rti_line(r: dict[str, Any]) -> str:
    """The summary line of one RTI row."""
    rel = 100 * r.get("rms_vs_sqp", math.nan)
    rel5 = 100 * r.get("rms_after_5s_vs_sqp", math.nan)
    return (
        f"- {r['scenario']}: RTI back-end step (feedback + preparation) mean "
        f"{_fmt_us(r['rti_step_total']['mean'])} µs, median {_fmt_us(r['rti_step_total']['median'])} µs "
        f"(controller-level step = solve_time: mean {_fmt_us(r['rti_controller_step']['mean'])} µs, "
        f"median {_fmt_us(r['rti_controller_step']['median'])} µs, p99 "
        f"{_fmt_us(r['rti_controller_step']['p99'])} µs); "
        f"feedback mean {_fmt_us(r['feedback']['mean'])} µs, "
        f"median {_fmt_us(r['feedback']['median'])} µs; RMS error vs sqp {rel:+.1f} % "
        f"(after 5 s {rel5:+.1f} %); "
        f"max input-bound violation: plan {r['u_violation_plan']:.2g}, applied {r['u_violation_applied']:.2g}; "
        f"{r['rti_reinit_steps']} cold/re-initialisation steps (converged SQP) excluded from the RTI timings"
    )


def _extra_lines(
    rows: list[dict[str, Any]],
    floor: dict[str, Any],
    load0: tuple[float, float, float],
    load1: tuple[float, float, float],
) -> list[str]:
    """The lines below the table: RTI details, the compiled floor and the load average."""
    extra = [_rti_line(r) for r in rows if r["config"] == "rti"]
    if floor:
        extra.append(
            f"- floor (compiled, best of 5): linearise+condense {floor['prep_us']:.1f} µs, "
            f"QP (DAQP) {floor['qp_us']:.1f} µs, expand {floor['expand_us']:.1f} µs "
            f"-> {floor['per_iteration_us']:.1f} µs per SQP iteration; f, g, ∇f, ∇g alone "
            f"{floor['f_g_derivatives_us']:.1f} µs; median {floor['median_iterations']:.0f} iterations "
            f"-> floor {floor['floor_solve_us']:.0f} µs vs measured median {floor['measured_median_solve_us']:.0f} µs"
        )
    extra.append(f"- load average before {load0[0]:.2f}, after {load1[0]:.2f} ({os.cpu_count()} CPUs)")
    return extra


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; print the table, write ``bench.json`` and ``bench.md`` to ``args.out``."""
    quick = bool(getattr(args, "quick", False))
    reps = 1 if quick else max(1, int(getattr(args, "reps", 3)))
    scen, names = _selection(args, quick)
    target = ResultsDir(
        getattr(args, "out", "bench"), overwrite=bool(getattr(args, "overwrite", False)), command="bench"
    )
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for scenario in scen:
        rows += _bench_scenario(scenario, names, reps, quick, args)
    floor = _floor(200 if quick else 2000) if ("sqp" in names) else {}
    c_rows = (
        harness_rows(scen, 3 if quick else 11, 2.0 if quick else getattr(args, "duration", None))
        if "c" in names
        else []
    )
    load1 = os.getloadavg()
    meta = {
        "machine": platform.platform(),
        "python": platform.python_version(),
        "casadi": ca.CasadiMeta.version(),
        "cpus": os.cpu_count(),
        "load_before": load0,
        "load_after": load1,
        "quick": quick,
        "reps": reps,
        "wall_s": time.perf_counter() - t_start,
        "time_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
    }
    lines = _table(rows)
    extra = _extra_lines(rows, floor, load0, load1)
    c_lines = _c_table(c_rows) if c_rows else []
    print("\n".join(lines))
    print("\n".join(extra))
    if c_lines:
        print("\n".join(c_lines))
    md = ["# kitempfc solver benchmark", "", f"{meta['time_utc']} UTC, {meta['machine']}, CasADi {meta['casadi']}", ""]
    md += [*lines, "", *extra, ""]
    if c_lines:
        md += ["## The C library timed in C (recorded closed loops)", "", *c_lines, ""]
    with target.staging() as out:
        (out / "bench.json").write_text(
            json.dumps({"meta": meta, "rows": rows, "floor": floor, "c_harness": c_rows}, indent=2, default=float)
        )
        (out / "bench.md").write_text("\n".join(md))
    return 0
