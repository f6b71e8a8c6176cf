r"""Structure-exploiting SQP and real-time-iteration (RTI) back ends.

Both back ends solve the multiple-shooting NLP of :class:`~kitempfc.ocp.transcription.OCP`
by sequential quadratic programming on its **condensed** QP:

* The linearised dynamics ``dx_{k+1} = A_k dx_k + B_k du_k - g_{k+1}`` with
  ``dx_0 = x̂_0 - x_0`` are eliminated symbolically, so every primal step is
  ``dz = M du + m`` and the QP has only the ``N*nu = 20`` input steps as
  variables, the state bounds and the terminal constraints (6d), (6e) as
  ``nA = 22`` dense rows, and the input bounds as simple bounds.
* Linearisation, Hessian and condensing form **one** CasADi SX function
  (``prep``), the dual recovery (the dynamics multipliers by the backward
  recursion ``λ_N = -r_N``, ``λ_k = A_kᵀ λ_{k+1} - r_k``) another (``expand``);
  both are C code compiled with the system compiler and cached on disk
  (:mod:`kitempfc._build.codegen`), with an interpreted fallback.
* The dense QP is solved by DAQP (dual active set, in the CasADi wheel).
* All three are evaluated through ``Function.buffer()`` on preallocated numpy
  arrays that are chained (the outputs of one stage *are* the inputs of the
  next), so a Python-level SQP iteration costs a few microseconds of overhead.
* The Gauss–Newton SQP loop itself is compiled too (:mod:`kitempfc.solvers.sqp.cloop`,
  with CasADi's generated DAQP code): one foreign call per solve, the same
  iterates as the Python loop.

:class:`SQPBackend` (``solver="sqp"``) iterates from the warm start until the
KKT residual (stationarity, primal feasibility, complementarity, infinity
norms) is below ``tol``, with a non-monotone Armijo line search on the l1
merit function. The default Hessian is Gauss–Newton; the exact Hessian of the
Lagrangian (made positive definite by :meth:`CondensedQP.convexify`) and
Gauss–Newton plus the curvature of the terminal constraints are options. If
a warm-started Gauss–Newton SQP does not converge in ``max_iter`` iterations, the
exact-Hessian SQP is run from the same guess (``second_stage``), then IPOPT
(warm started from the best iterate), so the result is a converged KKT point
whenever one is found.

:class:`RTIBackend` (``solver="rti"``) is the real-time iteration of Diehl et
al.: one SQP iteration per sample with a Gauss–Newton Hessian, split into a
*preparation* phase (linearise and condense at the shifted previous solution,
before the measurement is known) and a *feedback* phase (insert the new
parameters through the precomputed first-order sensitivity of the QP data and
solve the small QP). It returns an approximation of the NLP solution, not a
converged one; see ``docs/performance.md``.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

from ..._build.casadi_support import daqp_build_flags
from ..._build.codegen import BufferedFunction, CompileMode, CompileReport, compile_functions
from ...errors import ConfigurationError
from ...ocp import NU, NX, OCP
from .cloop import CompiledLoop, loop_source
from .options import Hessian

__all__ = ["CondensedQP", "gauss_newton_residual"]

_BIG = 1e20  # stand-in for infinite bounds in the complementarity measure (the QP gets the true inf)


def _sx_ocp(ocp: OCP) -> OCP:
    """The same OCP with an SX graph (needed for code generation and condensing)."""
    if ocp.config.graph == "SX":
        return ocp
    return OCP(ocp.config.replace(graph="SX"), ocp.family)


def gauss_newton_residual(ocp: OCP) -> Any:
    r"""Residual ``r(w, p)`` with ``J = 1/2 |r|^2`` (SX), for the Gauss–Newton Hessian ``J_rᵀ J_r``."""
    cfg = ocp.config
    N = cfg.horizon
    w, p = ocp.w, ocp.p
    sq = ca.DM(np.sqrt(cfg.dt * np.asarray(cfg.Q)))
    sr = ca.DM(np.sqrt(2.0 * cfg.dt * np.asarray(cfg.R)))
    parts = []
    for k in range(N):
        e = ocp.f_error(w[ocp.x_index[k]], p)[0]
        parts += [sq * e, sr * w[ocp.u_index[k]]]
    if cfg.terminal_penalty:
        parts.append(ca.DM(np.sqrt(np.asarray(cfg.Q_f))) * ocp.f_error(w[ocp.x_index[N]], p)[0])
    return ca.vertcat(*parts)


def _is_positive_definite(H: NDArray[np.float64]) -> bool:
    """Whether the symmetric ``H`` has a Cholesky factor (LAPACK ``dpotrf``: ~4 µs, numpy's ~16 µs)."""
    _, info = lapack.dpotrf(H, lower=False, clean=False)
    return bool(info == 0)


def _dense(x: Any) -> Any:
    return ca.densify(x)


class CondensedQP:
    """Symbolic condensing of the SQP subproblem of an :class:`OCP`, compiled.

    Parameters
    ----------
    ocp : OCP
    hessian : {"gauss-newton", "gauss-newton-terminal", "exact"}
    regularization : float
    sensitivities : bool
        Also output the derivative of the QP vector data with respect to ``p``
        (for the RTI feedback phase).
    compile : {"auto", "always", "never"}
    c_loop : bool
        Compile the Gauss–Newton SQP loop as well (:mod:`kitempfc.solvers.sqp.cloop`; only for
        ``hessian="gauss-newton"``, when the functions are compiled and DAQP's headers
        ship with CasADi). Default on.

    Attributes
    ----------
    prep : BufferedFunction
        Inputs ``(w, p, lam_g, lam_x)``; outputs ``(H, g, A, lbA, ubA, lbU, ubU,
        M, m, HM, hm, Jt, Ablk, f, kkt, gf, viol[, d(g, lbA)/dp, dm/dp])`` (dense, column-major).
    qp : BufferedFunction
        DAQP ``conic`` whose ``h, g, a, lba, uba, lbx, ubx`` are the prep outputs.
    expand : BufferedFunction
        Inputs ``(w, M, m, HM, hm, Jt, Ablk, du, lam_A, lam_U, gf)`` (prep and QP outputs);
        outputs ``(w_new, lam_g, lam_x, (max |lambda|, gf'dz))``.
    report : CompileReport
    loop : CompiledLoop or None
        The compiled Gauss–Newton SQP loop, if built (see ``c_loop``).
    """

    def __init__(
        self,
        ocp: OCP,
        hessian: Hessian = "exact",
        *,
        regularization: float = 1e-10,
        sensitivities: bool = False,
        compile: CompileMode = "auto",
        c_loop: bool = True,
        qp_primal_tol: float = 1e-10,
    ) -> None:
        ocp = _sx_ocp(ocp)
        self.ocp = ocp
        self.hessian = hessian
        cfg = ocp.config
        N = cfg.horizon
        n_w, n_g = ocp.n_w, ocp.n_g
        w, p, g, J = ocp.w, ocp.p, ocp.g, ocp.J
        lam_g = ca.SX.sym("lam_g", n_g)
        lam_x = ca.SX.sym("lam_x", n_w)
        n_dyn = NX * (N + 1)
        if n_g < n_dyn:  # pragma: no cover - structural invariant of OCP
            raise ConfigurationError("OCP has fewer constraint rows than dynamics rows")

        Jg = ca.jacobian(g, w)
        gf = ca.gradient(J, w)
        # --- dynamics blocks: g_{k+1} = x_{k+1} - F(x_k, u_k)  ->  A_k = -dg/dx_k, B_k = -dg/du_k
        A_blocks, B_blocks = [], []
        for k in range(N):
            rows = list(range(NX * (k + 1), NX * (k + 2)))
            A_blocks.append(-Jg[rows, list(ocp.x_index[k])])
            B_blocks.append(-Jg[rows, list(ocp.u_index[k])])
        n_u = N * NU
        du = ca.SX.sym("du", n_u)
        dx = -g[0:NX]
        dz_parts = []
        for k in range(N):
            duk = du[NU * k : NU * (k + 1)]
            dz_parts += [dx, duk]
            dx = ca.mtimes(A_blocks[k], dx) + ca.mtimes(B_blocks[k], duk) - g[NX * (k + 1) : NX * (k + 2)]
        dz_parts.append(dx)
        dz = ca.vertcat(*dz_parts)  # stage-wise, same order as w
        M = _dense(ca.jacobian(dz, du))
        m = _dense(ca.substitute(dz, du, ca.DM.zeros(n_u)))

        if hessian == "exact":
            H = ca.hessian(J + ca.dot(lam_g, g), w)[0]
        else:
            Jr = ca.jacobian(gauss_newton_residual(ocp), w)
            H = ca.mtimes(Jr.T, Jr)
            if hessian == "gauss-newton-terminal" and n_g > n_dyn:
                # exact curvature of the terminal constraints (6d), (6e): Gauss-Newton alone diverges
                # near KKT points where (6d) is active with a large multiplier
                H = H + ca.hessian(ca.dot(lam_g[n_dyn:], g[n_dyn:]), w)[0]
        HM = _dense(ca.mtimes(H, M))
        hm = _dense(ca.mtimes(H, m) + gf)
        Hc = ca.mtimes(M.T, HM)
        Hc = 0.5 * (Hc + Hc.T) + regularization * ca.DM.eye(n_u)
        gc = ca.mtimes(M.T, hm)

        # --- rows: bounded state entries, then the non-dynamics constraints
        u_idx = ocp.u_index.reshape(-1)
        x_idx = ocp.x_index.reshape(-1)
        lbw, ubw = ocp.lbw, ocp.ubw
        b_rows = [int(i) for i in x_idx if math.isfinite(lbw[i]) or math.isfinite(ubw[i])]
        t_rows = list(range(n_dyn, n_g))
        self.n_bound_rows = len(b_rows)
        self.n_terminal_rows = len(t_rows)
        lb_b = ca.DM(lbw[b_rows])
        ub_b = ca.DM(ubw[b_rows])
        A_rows = [M[b_rows, :]]
        lbA = [lb_b - w[b_rows] - m[b_rows]]
        ubA = [ub_b - w[b_rows] - m[b_rows]]
        if t_rows:
            Jt = _dense(Jg[t_rows, :])
            gt = g[t_rows]
            A_rows.append(ca.mtimes(Jt, M))
            lbA.append(ca.DM(ocp.lbg[t_rows]) - gt - ca.mtimes(Jt, m))
            ubA.append(ca.DM(ocp.ubg[t_rows]) - gt - ca.mtimes(Jt, m))
        else:
            Jt = ca.SX(0, n_w)
        Ac = _dense(ca.vertcat(*A_rows))
        lbA_e = _dense(ca.vertcat(*lbA))
        ubA_e = _dense(ca.vertcat(*ubA))
        lbU = _dense(ca.DM(lbw[u_idx]) - w[u_idx])
        ubU = _dense(ca.DM(ubw[u_idx]) - w[u_idx])
        Ablk = _dense(ca.horzcat(*A_blocks))

        # --- KKT residual at (w, lam_g, lam_x), CasADi sign convention L = f + lam_g'g + lam_x'w
        stat = ca.mmax(ca.fabs(gf + ca.mtimes(Jg.T, lam_g) + lam_x))
        lbg_c = ca.DM(np.clip(ocp.lbg, -_BIG, _BIG))
        ubg_c = ca.DM(np.clip(ocp.ubg, -_BIG, _BIG))
        lbw_c = ca.DM(np.clip(lbw, -_BIG, _BIG))
        ubw_c = ca.DM(np.clip(ubw, -_BIG, _BIG))
        prim = ca.fmax(
            ca.mmax(ca.fmax(ca.fmax(lbg_c - g, g - ubg_c), 0)),
            ca.mmax(ca.fmax(ca.fmax(lbw_c - w, w - ubw_c), 0)),
        )
        # complementarity: positive multipliers pair with the upper bound, negative with the lower
        ineq = [i for i in range(n_g) if ocp.lbg[i] != ocp.ubg[i]]
        comp_g = (
            ca.SX(0.0)
            if not ineq
            else ca.mmax(
                ca.fabs(
                    ca.fmax(lam_g[ineq], 0) * ca.fmin(ubg_c[ineq] - g[ineq], _BIG)
                    + ca.fmin(lam_g[ineq], 0) * ca.fmin(g[ineq] - lbg_c[ineq], _BIG)
                )
            )
        )
        bounded = [i for i in range(n_w) if math.isfinite(lbw[i]) or math.isfinite(ubw[i])]
        comp_x = (
            ca.SX(0.0)
            if not bounded
            else ca.mmax(
                ca.fabs(
                    ca.fmax(lam_x[bounded], 0) * (ubw_c[bounded] - w[bounded])
                    + ca.fmin(lam_x[bounded], 0) * (w[bounded] - lbw_c[bounded])
                )
            )
        )
        kkt = ca.vertcat(stat, prim, ca.fmax(comp_g, comp_x))
        kkt = ca.vertcat(kkt, ca.mmax(kkt))  # the three parts and their maximum
        # l1 infeasibility (for the exact-penalty merit function of the line search)
        viol = ca.sum1(ca.fmax(ca.fmax(lbg_c - g, g - ubg_c), 0)) + ca.sum1(ca.fmax(ca.fmax(lbw_c - w, w - ubw_c), 0))

        outs = [_dense(Hc), _dense(gc), Ac, lbA_e, ubA_e, lbU, ubU, M, m, HM, hm, _dense(Jt), Ablk]
        outs += [J, kkt, _dense(gf), viol]
        names = ["H", "g", "A", "lbA", "ubA", "lbU", "ubU", "M", "m", "HM", "hm", "Jt", "Ablk"]
        names += ["f", "kkt", "gf", "viol"]
        if sensitivities:
            # Tangential predictor of the QP vectors in p with the QP *matrices* frozen (A_k, B_k, M,
            # H as prepared): dm/dp by the linear recursion of the defects, then
            # d(g)/dp = M'(H dm/dp + d(grad f)/dp), d(lbA)/dp = -(d(rows)/dp); ubA - lbA does not
            # depend on p, so one stacked matrix serves both bounds. No second derivatives of the model.
            n_p = ocp.layout.size
            Jgp = ca.jacobian(g, p)
            dxp = -Jgp[0:NX, :]
            dm_parts = []
            for k in range(N):
                dm_parts += [dxp, ca.SX.zeros(NU, n_p)]
                dxp = ca.mtimes(A_blocks[k], dxp) - Jgp[NX * (k + 1) : NX * (k + 2), :]
            dm_parts.append(dxp)
            dm_dp = ca.vertcat(*dm_parts)
            dgc_dp = ca.mtimes(M.T, ca.mtimes(H, dm_dp) + ca.jacobian(gf, p))
            d_rows = [-dm_dp[b_rows, :]]
            if t_rows:
                d_rows.append(-(Jgp[t_rows, :] + ca.mtimes(Jt, dm_dp)))
            outs += [_dense(ca.vertcat(dgc_dp, *d_rows)), _dense(dm_dp)]
            names += ["dqp_dp", "dm_dp"]
        tag = {"exact": "ex", "gauss-newton": "gn", "gauss-newton-terminal": "gt"}[hessian]
        prep_f = ca.Function(f"kmpfc_prep_{tag}", [w, p, lam_g, lam_x], outs, ["w", "p", "lam_g", "lam_x"], names)

        # --- dual recovery and primal update
        n_A = self.n_bound_rows + self.n_terminal_rows
        s_w = ca.SX.sym("w", n_w)
        s_M = ca.SX.sym("M", n_w, n_u)
        s_m = ca.SX.sym("m", n_w)
        s_HM = ca.SX.sym("HM", n_w, n_u)
        s_hm = ca.SX.sym("hm", n_w)
        s_Jt = ca.SX.sym("Jt", len(t_rows), n_w)
        s_A = ca.SX.sym("Ablk", NX, NX * N)
        s_du = ca.SX.sym("du", n_u)
        s_lA = ca.SX.sym("lam_A", n_A)
        s_lU = ca.SX.sym("lam_U", n_u)
        lx = ca.SX.zeros(n_w)
        for j, i in enumerate(u_idx):
            lx[int(i)] = s_lU[j]
        for j, i in enumerate(b_rows):
            lx[i] = s_lA[j]
        lt = s_lA[self.n_bound_rows :]
        r = ca.mtimes(s_HM, s_du) + s_hm + lx
        if t_rows:
            r = r + ca.mtimes(s_Jt.T, lt)
        lam: list[Any] = [None] * (N + 1)
        lam[N] = -r[list(ocp.x_index[N])]
        for k in range(N - 1, -1, -1):
            Ak = s_A[:, NX * k : NX * (k + 1)]
            lam[k] = ca.mtimes(Ak.T, lam[k + 1]) - r[list(ocp.x_index[k])]
        lam_g_new = ca.vertcat(*lam, lt)
        w_new = s_w + ca.mtimes(s_M, s_du) + s_m
        # line-search data of the full step, in the same call: largest multiplier and gf'dz. The merit
        # terms at w_new come from the next ``prep`` (which the accepted step needs anyway); ``merit``
        # only evaluates the backtracking trial points.
        merit_f = ca.Function(f"kmpfc_merit_{tag}", [w, p], [J, viol], ["w", "p"], ["f", "viol"])
        s_gf = ca.SX.sym("gf", n_w)
        lam_max = ca.fmax(ca.mmax(ca.fabs(lam_g_new)), ca.mmax(ca.fabs(lx)))
        ls_data = ca.vertcat(lam_max, ca.dot(s_gf, w_new - s_w))
        expand_f = ca.Function(
            f"kmpfc_expand_{tag}",
            [s_w, s_M, s_m, s_HM, s_hm, s_Jt, s_A, s_du, s_lA, s_lU, s_gf],
            [w_new, lam_g_new, lx, ls_data],
        )
        funcs = [prep_f, expand_f, merit_f]
        if sensitivities:
            # RTI feedback: QP vector data at p from the data prepared at p_prep (first order),
            # the heading difference wrapped to the prepared branch
            n_p = ocp.layout.size
            s_p, s_pp = ca.SX.sym("p", n_p), ca.SX.sym("p_prep", n_p)
            s_g0, s_lb0, s_ub0 = ca.SX.sym("g0", n_u), ca.SX.sym("lb0", n_A), ca.SX.sym("ub0", n_A)
            s_D = ca.SX.sym("D", n_u + n_A, n_p)
            dp = s_p - s_pp
            ih = ocp.layout.x0.start + 2
            dp[ih] = dp[ih] - 2 * math.pi * ca.floor(dp[ih] / (2 * math.pi) + 0.5)
            d = ca.mtimes(s_D, dp)
            fb_f = ca.Function(
                f"kmpfc_feedback_{tag}",
                [s_p, s_pp, s_g0, s_lb0, s_ub0, s_D],
                [s_g0 + d[:n_u], s_lb0 + d[n_u:], s_ub0 + d[n_u:]],
            )
            # after the feedback: m at p, for the expansion of the full step
            s_m0, s_Dm = ca.SX.sym("m0", n_w), ca.SX.sym("Dm", n_w, n_p)
            mu_f = ca.Function(f"kmpfc_mupdate_{tag}", [s_p, s_pp, s_m0, s_Dm], [s_m0 + ca.mtimes(s_Dm, dp)])
            funcs += [fb_f, mu_f]
        qp_f = ca.conic(
            "kmpfc_qp",
            "daqp",
            {"h": ca.Sparsity.dense(n_u, n_u), "a": ca.Sparsity.dense(n_A, n_u)},
            # DAQP checks primal feasibility on *normalised* rows (see SQPOptions.qp_primal_tol)
            {"error_on_fail": False, "daqp": {"primal_tol": qp_primal_tol}},
        )
        # The Gauss-Newton SQP loop itself is compiled too (kitempfc.solvers.sqp.cloop), together with the
        # generated DAQP QP it calls, when the CasADi wheel provides DAQP's headers and library.
        daqp_flags = daqp_build_flags() if (hessian == "gauss-newton" and c_loop) else None
        loop_prefix = f"kmpfc_loop_{tag}"
        base_name = f"kmpfc_{tag}{'_s' if sensitivities else ''}"
        loaded: list[ca.Function] | None = None
        loop_build_error = ""
        if daqp_flags is not None and compile != "never":
            extra = loop_source(loop_prefix, prep_f.name(), qp_f.name(), expand_f.name(), merit_f.name())
            loaded, rep = compile_functions(
                funcs,
                base_name + "_l",
                mode="auto",
                extra_source=extra,
                # -O2 for this shared object only: prep runs 8 times per solve and is ~14 % faster;
                # the build takes about twice as long (~9 s), once per configuration
                extra_flags=(*daqp_flags, "-O2"),
                # the generated QP is called by the C loop only; Python keeps the plug-in (same numbers)
                extra_functions=[qp_f],
            )
            if rep.mode == "interpreted":
                # no compiler, or the loop / DAQP part did not build (e.g. another CasADi version):
                # compile the SQP functions alone, so that only the loop falls back to Python
                loop_build_error = rep.reason
                loaded = None
            else:
                self.report = rep
        if loaded is None:
            daqp_flags = None
            loaded, self.report = compile_functions(funcs, base_name, mode=compile)
        funcs = loaded
        prep_f, expand_f, merit_f = funcs[:3]
        self._fb_function = funcs[3] if sensitivities else None
        self._mu_function = funcs[4] if sensitivities else None
        loop_compiled = daqp_flags is not None and self.report.mode != "interpreted"

        self.n_u, self.n_A, self.n_w, self.n_g = n_u, n_A, n_w, n_g
        self.prep = BufferedFunction(prep_f)
        self.o = {nm: i for i, nm in enumerate(names)}
        po = self.prep.outputs
        qp_in: list[NDArray[np.float64] | None] = [None] * qp_f.n_in()
        for qname, oname in (("h", "H"), ("g", "g"), ("a", "A"), ("lba", "lbA"), ("uba", "ubA")):
            qp_in[qp_f.index_in(qname)] = po[self.o[oname]]
        qp_in[qp_f.index_in("lbx")] = po[self.o["lbU"]]
        qp_in[qp_f.index_in("ubx")] = po[self.o["ubU"]]
        self.qp = BufferedFunction(qp_f, qp_in)
        qo = self.qp.outputs
        self.qp_x = qo[qp_f.index_out("x")]
        self.qp_cost = qo[qp_f.index_out("cost")]
        self.merit = BufferedFunction(merit_f, [None, self.prep.inputs[1]])  # shares p with prep
        self.expand = BufferedFunction(
            expand_f,
            [
                self.prep.inputs[0],
                po[self.o["M"]],
                po[self.o["m"]],
                po[self.o["HM"]],
                po[self.o["hm"]],
                po[self.o["Jt"]],
                po[self.o["Ablk"]],
                self.qp_x,
                qo[qp_f.index_out("lam_a")],
                qo[qp_f.index_out("lam_x")],
                po[self.o["gf"]],
            ],
        )
        # views used in the loops
        pi = self.prep.inputs
        self.w, self.p, self.lam_g, self.lam_x = pi[0], pi[1], pi[2], pi[3]
        self.H = po[self.o["H"]].reshape(n_u, n_u)  # symmetric: order irrelevant
        self.kkt = po[self.o["kkt"]]
        self.A = po[self.o["A"]].reshape(n_u, n_A).T  # column-major storage -> row view
        self.lbA = po[self.o["lbA"]]
        self.ubA = po[self.o["ubA"]]
        self.gvec = po[self.o["g"]]
        self.b_rows = np.asarray(b_rows, dtype=np.int64)
        self.fb: BufferedFunction | None = None
        self.m_update: BufferedFunction | None = None
        if self._fb_function is not None and self._mu_function is not None:
            # inputs p, p_prep, g0, lb0, ub0 allocated here; D is the prep output; results go to the QP
            self.fb = BufferedFunction(
                self._fb_function,
                [None, None, None, None, None, po[self.o["dqp_dp"]]],
                [self.gvec, self.lbA, self.ubA],
            )
            # shares p and p_prep with the feedback; writes m (an input of expand) in place
            self.m_update = BufferedFunction(
                self._mu_function,
                [self.fb.inputs[0], self.fb.inputs[1], None, po[self.o["dm_dp"]]],
                [po[self.o["m"]]],
            )
        self.n_rho_tries = 0
        self._rho_k = 0
        self.last_convexify = ""
        self.t_rows = np.asarray(t_rows, dtype=np.int64)
        self.f = po[self.o["f"]]
        self.gf = po[self.o["gf"]]
        self.viol = po[self.o["viol"]]
        self.w_trial = self.merit.inputs[0]
        self.merit_f, self.merit_viol = self.merit.outputs
        eo = self.expand.outputs
        self.w_new, self.lam_g_new, self.lam_x_new = eo[0], eo[1], eo[2]
        self.ls_data = eo[3]  # (max |lambda_QP|, gf'dz) of the full step
        self.w_old = np.zeros(n_w)  # the iterate before a step (for backtracking)
        self.lam_g_old = np.zeros(n_g)
        self.lam_x_old = np.zeros(n_w)
        self.best_w = np.zeros(n_w)
        self.best_lam_x = np.zeros(n_w)
        self.best_lam_g = np.zeros(n_g)
        self.loop: CompiledLoop | None = None
        #: Why :attr:`loop` is ``None`` ("" if it is built).
        self.loop_reason = ""
        if not loop_compiled:
            if not (hessian == "gauss-newton" and c_loop):
                self.loop_reason = "not requested (c_loop=False or a Hessian other than Gauss-Newton)"
            elif self.report.mode == "interpreted":
                self.loop_reason = f"functions not compiled: {self.report.reason}"
            elif loop_build_error:
                self.loop_reason = f"building the C loop failed ({loop_build_error}); SQP functions compiled without it"
            else:
                self.loop_reason = "DAQP headers/library not found in the CasADi wheel"
        else:
            qp_bf = self.qp
            self.loop = CompiledLoop(
                self.report.path,
                loop_prefix,
                {
                    "prep": (self.prep.inputs, self.prep.outputs),
                    "qp": (qp_bf.inputs, qp_bf.outputs),
                    "expand": (self.expand.inputs, self.expand.outputs),
                    "merit": (self.merit.inputs, self.merit.outputs),
                },
                (self.best_w, self.best_lam_x, self.best_lam_g),
                (
                    n_w,
                    n_g,
                    self.o["kkt"],
                    self.o["f"],
                    self.o["viol"],
                    *(qp_f.index_in(nm) for nm in ("h", "g", "a", "lba", "uba", "lbx", "ubx")),
                    *(qp_f.index_out(nm) for nm in ("x", "cost", "lam_a", "lam_x")),
                    n_u,
                    n_A,
                ),
            )
            if not self.loop.ok:
                self.loop_reason = self.loop.reason
                self.loop = None

    @property
    def compile_report(self) -> CompileReport:
        """How the SQP functions were obtained (compiled, cached or interpreted)."""
        return self.report

    def reset_convexify(self) -> None:
        """Forget the augmented-Lagrangian weight remembered between iterations (call per solve)."""
        self._rho_k = 0

    def convexify(self) -> bool:
        """Make the condensed Hessian positive definite in place; return whether it was changed.

        The exact Hessian of the Lagrangian is typically indefinite in the full
        input space even at a strict local minimum, where only the *reduced*
        Hessian (on the null space of the active constraints) is positive
        definite: the terminal constraints (6d), (6e) are bilinear. First, for
        every row whose current multiplier is nonzero (predicted active), the
        augmented-Lagrangian term ``rho/2 (a_i' du - b_i)^2`` is added
        (``H += rho a_i a_i'``, ``g -= rho b_i a_i``, ``b_i`` the active bound):
        it vanishes with its gradient on the constraint, so the QP solution and
        multipliers are unchanged when the prediction is right, and by Debreu's
        lemma it makes ``H`` positive definite for ``rho`` large enough. If that
        fails, eigenvalues are clipped to ``1e-6 * max|eig|``.
        """
        H = self.H
        if _is_positive_definite(H):
            return False
        lam_rows = np.concatenate([self.lam_x[self.b_rows], self.lam_g[self.t_rows]])
        active = np.nonzero(np.abs(lam_rows) > 1e-5 * float(np.max(np.abs(lam_rows))))[0]
        if active.size:
            A = self.A[active]
            b = np.where(lam_rows[active] > 0, self.ubA[active], self.lbA[active])
            scale = max(1.0, float(np.max(np.abs(np.diag(H)))))
            rho0 = 10.0 * scale / max(float(np.max(np.sum(A * A, axis=1))), 1e-12)
            H0 = H.copy()
            AtA = A.T @ A
            # start one factor below the multiple of rho0 that worked last time (consecutive
            # iterations need similar rho), so that usually one factorisation suffices
            for k in range(max(self._rho_k - 1, 0), 6):
                rho = rho0 * 100.0**k
                Ht = H0 + rho * AtA
                if not _is_positive_definite(Ht):
                    self.n_rho_tries += 1
                    continue
                self._rho_k = k
                H[:] = Ht
                self.gvec -= rho * (A.T @ b)
                self.last_convexify = "augmented"
                return True
        lam, V = np.linalg.eigh(H)
        floor = 1e-6 * max(1.0, float(np.max(np.abs(lam))))
        H[:] = (V * np.maximum(lam, floor)) @ V.T
        self.last_convexify = "clipped"
        return True
