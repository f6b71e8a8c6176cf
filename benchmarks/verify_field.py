"""Verify the closed-form solution of problem (11) against a general NLP solver.

At random points ``(q, tau)`` the closed form (:func:`kitempfc.control.field.convergence_field`)
is compared with

* IPOPT (CasADi) solving (11) directly from several starting points on the
  ellipse ``w^T H w = s^2`` (:func:`kitempfc.experiments.field_check.reference_solution`);
* a brute-force scan of the feasible part of the ellipse
  (:func:`kitempfc.experiments.field_check.ellipse_scan`), an upper bound of the minimum that
  does not depend on any solver.

Checks (tolerances relative to ``max(1, |.|)``):

1. where the field exists, ``w*`` and the objective agree with the best IPOPT
   solution to 1e-6 (if IPOPT only reaches a worse local minimum, the
   closed-form value must not exceed the brute-force scan);
2. IPOPT never finds a feasible point where the closed form says none exists,
   and never a better one where it does;
3. the scaled KKT residual of the closed form is below 1e-8;
4. on the path (``e = 0``) ``v`` is parallel to the tangent ``m`` (and points
   forward).

Sampling, per stratum: ``uniform`` in ``Q x [0, 2 pi)`` (the whole state space), ``near``
the path (position error ~0.05 rad, heading ~0.3 rad) and ``on-path``.

Usage::

    PYTHONPATH=src python benchmarks/verify_field.py --points 10000 --seed 0

Exit status 0 if all checks pass, 1 otherwise.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from kitempfc.control.field import convergence_field, field_problem
from kitempfc.experiments.field_check import ellipse_scan, reference_solution
from kitempfc.system.model import KiteParameters, speed
from kitempfc.system.paths import Path, lemniscate, path_error

Q_DEFAULT = (1000.0, 1000.0, 3.0)
QF_DEFAULT = (500.0, 500.0, 150.0)
WIND = (10.0, 0.0)
TOL_AGREE = 1e-6
TOL_KKT = 1e-8
TOL_PARALLEL = 1e-12
STRATA = ("uniform", "near", "on-path")
SHARES = (0.6, 0.3, 0.1)


@dataclass
class StratumReport:
    """Counters and worst deviations of one stratum."""

    name: str
    n: int = 0
    exists: int = 0
    cases: dict[str, int] = field(default_factory=dict)
    compared: int = 0
    max_dw: float = 0.0
    max_dJ: float = 0.0
    max_kkt: float = 0.0
    nlp_local: int = 0
    nlp_missed: int = 0
    max_parallel: float = 0.0
    failures: list[str] = field(default_factory=list)


def sample_points(
    path: Path, n: int, rng: np.random.Generator
) -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Random ``(q, tau)`` per stratum (shares 60/30/10 %)."""
    counts = [round(n * s) for s in SHARES]
    counts[0] = n - counts[1] - counts[2]
    out: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    eps = 1e-3
    k = counts[0]
    q = np.stack(
        [
            rng.uniform(0.0, math.pi / 2 - eps, k),
            rng.uniform(-math.pi / 2 + eps, math.pi / 2 - eps, k),
            rng.uniform(-math.pi, math.pi, k),
        ],
        axis=1,
    )
    out["uniform"] = (q, rng.uniform(0.0, 2 * math.pi, k))
    k = counts[1]
    t0 = rng.uniform(0.0, 2 * math.pi, k)
    q = path.sample(t0).q + rng.normal(size=(k, 3)) * np.array([0.05, 0.05, 0.3])
    q[:, 0] = np.clip(q[:, 0], 0.0, math.pi / 2 - eps)
    out["near"] = (q, np.mod(t0 + rng.normal(scale=0.2, size=k), 2 * math.pi))
    k = counts[2]
    t0 = rng.uniform(0.0, 2 * math.pi, k)
    out["on-path"] = (path.sample(t0).q, t0)
    return out


def _reference_chunk(args: tuple[Any, ...]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    e, m, theta, s, starts = args
    sub = field_problem(e, m, theta, s, Q_DEFAULT, QF_DEFAULT)
    ref = reference_solution(sub, starts=starts)
    return ref.w, ref.objective, ref.feasible


def verify(
    points: int = 10000, seed: int = 0, starts: int = 8, progress: bool = True, jobs: int = 1
) -> list[StratumReport]:
    """Run all checks; returns one report per stratum (``jobs`` worker processes for IPOPT)."""
    rng = np.random.default_rng(seed)
    kite = KiteParameters()
    path = lemniscate()
    reports = []
    for name, (q, tau) in sample_points(path, points, rng).items():
        rep = StratumReport(name=name, n=len(tau))
        if rep.n == 0:
            reports.append(rep)
            continue
        res = convergence_field(q, tau, path, kite=kite, wind=WIND, Q=Q_DEFAULT, Q_f=QF_DEFAULT)
        smp = path.sample(tau)
        e = path_error(q, smp.q)
        s = speed(q.T, np.asarray(WIND), kite.glide_ratio, kite.tether_length, 0.0)
        pb = field_problem(e, smp.m, q[:, 0], s, Q_DEFAULT, QF_DEFAULT)
        scan = ellipse_scan(pb)
        ref_w = np.full((rep.n, 2), np.nan)
        ref_J = np.full(rep.n, np.nan)
        ref_ok = np.zeros(rep.n, dtype=bool)
        slices = [slice(i0, min(i0 + 25, rep.n)) for i0 in range(0, rep.n, 25)]
        tasks = [(e[sl], smp.m[sl], q[sl, 0], s[sl], starts) for sl in slices]
        bar = tqdm(total=len(tasks), desc=f"IPOPT {name}", disable=not progress, leave=False)
        if jobs > 1:
            with multiprocessing.get_context("spawn").Pool(jobs) as pool:
                results = []
                for r in pool.imap(_reference_chunk, tasks):
                    results.append(r)
                    bar.update()
        else:
            results = []
            for t in tasks:
                results.append(_reference_chunk(t))
                bar.update()
        bar.close()
        for sl, (rw, rJ, rok) in zip(slices, results, strict=True):
            ref_w[sl], ref_J[sl], ref_ok[sl] = rw, rJ, rok
        for lab in np.unique(res.case):
            rep.cases[str(lab)] = int(np.sum(res.case == lab))
        ex = np.asarray(res.exists)
        rep.exists = int(np.sum(ex))
        for i in range(rep.n):
            tag = f"{name}[{i}] q={np.round(q[i], 4).tolist()} tau={tau[i]:.4f}"
            if not ex[i]:
                if ref_ok[i]:
                    rep.failures.append(f"{tag}: closed form says no solution, IPOPT found J={ref_J[i]:.6g}")
                if np.isfinite(scan[i]):
                    rep.failures.append(f"{tag}: closed form says no solution, the scan found a feasible point")
                continue
            kkt = float(res.kkt_residual[i])
            rep.max_kkt = max(rep.max_kkt, kkt)
            if not kkt < TOL_KKT:
                rep.failures.append(f"{tag}: KKT residual {kkt:.3g}")
            J = float(res.objective[i])
            scale = max(1.0, abs(J))
            if np.isfinite(scan[i]) and scan[i] + TOL_AGREE * scale < J:
                rep.failures.append(f"{tag}: closed form J={J:.10g} worse than the scan {scan[i]:.10g}")
            if not ref_ok[i]:
                rep.nlp_missed += 1
                continue
            dJ = (J - ref_J[i]) / scale
            dw = float(np.linalg.norm(res.w[i] - ref_w[i])) / max(1.0, float(np.linalg.norm(res.w[i])))
            if dJ > TOL_AGREE:
                rep.failures.append(f"{tag}: IPOPT found a better point: J={ref_J[i]:.10g} < {J:.10g}")
            elif dJ < -TOL_AGREE:
                rep.nlp_local += 1  # IPOPT stuck in a worse local minimum from all starts
            else:
                rep.compared += 1
                rep.max_dJ = max(rep.max_dJ, abs(dJ))
                rep.max_dw = max(rep.max_dw, dw)
                if dw > TOL_AGREE:
                    rep.failures.append(f"{tag}: same objective but w differs by {dw:.3g} (tie?)")
        if name == "on-path":
            v, m = res.v, res.tangent
            cross = np.linalg.norm(np.cross(v, m), axis=1) / (np.linalg.norm(v, axis=1) * np.linalg.norm(m, axis=1))
            rep.max_parallel = float(np.max(cross))
            if rep.max_parallel > TOL_PARALLEL or np.any(np.sum(v * m, axis=1) <= 0):
                rep.failures.append(f"on-path: v not parallel to m (max sine {rep.max_parallel:.3g})")
            if np.any(res.case != "on-path"):
                rep.failures.append("on-path: some points not classified as on-path")
        reports.append(rep)
    return reports


def format_table(reports: list[StratumReport]) -> str:
    """Markdown table of the reports."""
    head = (
        "| stratum | points | exists | lambda=0 | lambda>0 | on-path | compared with IPOPT | max rel. dw "
        "| max rel. dJ | max KKT residual | IPOPT local only | IPOPT no feasible | max sin(v, m) | failures |"
    )
    sep = "|" + "---|" * 14
    rows = [head, sep]
    for r in reports:
        rows.append(
            f"| {r.name} | {r.n} | {r.exists} | {r.cases.get('lambda=0', 0)} | {r.cases.get('lambda>0', 0)} "
            f"| {r.cases.get('on-path', 0)} | {r.compared} | {r.max_dw:.1e} | {r.max_dJ:.1e} | {r.max_kkt:.1e} "
            f"| {r.nlp_local} | {r.nlp_missed} | {r.max_parallel:.1e} | {len(r.failures)} |"
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=10000, help="number of random points (default 10000)")
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    ap.add_argument("--starts", type=int, default=8, help="IPOPT starting points per point (default 8)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes for the IPOPT solves (default 2)")
    ap.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = ap.parse_args(argv)
    if args.points < 1 or args.starts < 1 or args.jobs < 1:
        ap.error("--points, --starts and --jobs must be >= 1")
    t0 = time.perf_counter()
    reports = verify(args.points, args.seed, args.starts, progress=not args.no_progress, jobs=args.jobs)
    elapsed = time.perf_counter() - t0
    out: Any = sys.stdout
    print(
        f"Problem (11): closed form vs IPOPT ({args.starts} starts) and ellipse scan; "
        f"{args.points} points, seed {args.seed}, {elapsed:.1f} s",
        file=out,
    )
    print(format_table(reports), file=out)
    failures = [f for r in reports for f in r.failures]
    for f in failures[:20]:
        print("FAIL:", f, file=out)
    print("PASS" if not failures else f"FAILED: {len(failures)} check(s)", file=out)
    return 0 if not failures else 1


if __name__ == "__main__":
    raise SystemExit(main())
