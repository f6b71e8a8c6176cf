r"""The CasADi functions of the condensed SQP, built symbolically (no compilation here).

The linearised dynamics ``dx_{k+1} = A_k dx_k + B_k du_k - g_{k+1}`` with
``dx_0 = x̂_0 - x_0`` are eliminated symbolically, so every primal step is
``dz = M du + m`` and the QP has only the ``N*nu`` input steps as variables, the
bounded state entries and the terminal constraints (6d), (6e) as ``n_A`` dense rows,
and the input bounds as simple bounds.

:func:`build_sqp_functions` returns them as :class:`SQPFunctions`:

* ``prep``: linearisation, Hessian, condensing, KKT residual and merit terms at
  ``(w, p, lam_g, lam_x)`` (one SX function);
* ``qp``: DAQP ``conic`` on the condensed data;
* ``expand``: the dual recovery (``λ_N = -r_N``, ``λ_k = A_kᵀ λ_{k+1} - r_k``) and the
  primal update, with the line-search data of the full step;
* ``merit``: objective and l1 infeasibility at a trial point;
* with ``sensitivities``: ``feedback`` and ``m_update`` for the RTI feedback phase.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ...errors import ConfigurationError
from ...ocp import OCP
from .options import Hessian

__all__ = ["PREP_OUTPUTS", "SQPFunctions", "build_sqp_functions", "gauss_newton_residual", "sx_ocp"]

_BIG = 1e20  # stand-in for infinite bounds in the complementarity measure (the QP gets the true inf)

#: Output names of ``prep`` (then ``dqp_dp``, ``dm_dp`` with sensitivities), in order.
PREP_OUTPUTS = ("H", "g", "A", "lbA", "ubA", "lbU", "ubU", "M", "m", "HM", "hm", "Jt", "Ablk", "f", "kkt", "gf", "viol")
_TAGS = {"exact": "ex", "gauss-newton": "gn", "gauss-newton-terminal": "gt"}


@dataclass(frozen=True)
class SQPFunctions:
    """The named CasADi functions of the condensed SQP and their dimensions.

    Attributes
    ----------
    prep, qp, expand, merit : casadi.Function
    feedback, m_update : casadi.Function or None
        RTI feedback phase (``sensitivities=True`` only).
    prep_outputs : tuple of str
        Output names of ``prep``, in order.
    tag : str
        Short name of the Hessian (part of the generated function names).
    n_w, n_g, n_u, n_A : int
        Primal and constraint sizes of the NLP, QP variables and QP rows.
    b_rows, t_rows : tuple of int
        Indices in ``w`` of the bounded state entries (the first QP rows) and in ``g`` of the
        terminal constraints (the remaining QP rows).
    """

    prep: ca.Function
    qp: ca.Function
    expand: ca.Function
    merit: ca.Function
    feedback: ca.Function | None
    m_update: ca.Function | None
    prep_outputs: tuple[str, ...]
    tag: str
    n_w: int
    n_g: int
    n_u: int
    n_A: int
    b_rows: tuple[int, ...]
    t_rows: tuple[int, ...]

    def prep_index(self, name: str) -> int:
        """Index of the ``prep`` output ``name``."""
        return self.prep_outputs.index(name)


def sx_ocp(ocp: OCP) -> OCP:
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
    if ocp.model_residual.numel() > 0:  # the prediction model's own terms
        parts.append(ocp.model_residual)
    return ca.vertcat(*parts)


@dataclass(frozen=True)
class _Condensing:
    """Symbolic pieces shared by the builders (SX expressions in ``ocp.w``, ``ocp.p``)."""

    ocp: OCP
    Jg: Any  # d g / d w
    gf: Any  # grad f
    A_blocks: list[Any]
    M: Any
    m: Any
    n_u: int
    n_dyn: int
    b_rows: list[int]
    t_rows: list[int]


def _condense(ocp: OCP) -> _Condensing:
    """Dynamics blocks ``A_k = -dg/dx_k``, ``B_k = -dg/du_k`` and the elimination ``dz = M du + m``."""
    N = ocp.config.horizon
    NX, NU = ocp.nx, ocp.nu
    g, w = ocp.g, ocp.w
    n_dyn = NX * (N + 1)
    if ocp.n_g < n_dyn:  # pragma: no cover - structural invariant of OCP
        raise ConfigurationError(f"the OCP has {ocp.n_g} constraint rows, fewer than its {n_dyn} dynamics rows")
    Jg = ca.jacobian(g, w)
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
    lbw, ubw = ocp.lbw, ocp.ubw
    x_idx = ocp.x_index.reshape(-1)
    return _Condensing(
        ocp=ocp,
        Jg=Jg,
        gf=ca.gradient(ocp.J, w),
        A_blocks=A_blocks,
        M=ca.densify(ca.jacobian(dz, du)),
        m=ca.densify(ca.substitute(dz, du, ca.DM.zeros(n_u))),
        n_u=n_u,
        n_dyn=n_dyn,
        b_rows=[int(i) for i in x_idx if math.isfinite(lbw[i]) or math.isfinite(ubw[i])],
        t_rows=list(range(n_dyn, ocp.n_g)),
    )


def _hessian(c: _Condensing, hessian: Hessian, lam_g: Any) -> Any:
    """Hessian of the NLP in ``w``: Gauss–Newton, plus the terminal curvature, or exact."""
    ocp = c.ocp
    w, g = ocp.w, ocp.g
    if hessian == "exact":
        return ca.hessian(ocp.J + ca.dot(lam_g, g), w)[0]
    Jr = ca.jacobian(gauss_newton_residual(ocp), w)
    H = ca.mtimes(Jr.T, Jr)
    if hessian == "gauss-newton-terminal" and c.t_rows:
        # exact curvature of the terminal constraints (6d), (6e): Gauss-Newton alone diverges
        # near KKT points where (6d) is active with a large multiplier
        H = H + ca.hessian(ca.dot(lam_g[c.n_dyn :], g[c.n_dyn :]), w)[0]
    return H


def _rows(c: _Condensing) -> tuple[Any, Any, Any, Any, Any, Any]:
    """QP rows (bounded state entries, then the terminal constraints): ``A, lbA, ubA, lbU, ubU, Jt``."""
    ocp, M, m, w = c.ocp, c.M, c.m, c.ocp.w
    lbw, ubw, b = ocp.lbw, ocp.ubw, c.b_rows
    A_rows = [M[b, :]]
    lbA = [ca.DM(lbw[b]) - w[b] - m[b]]
    ubA = [ca.DM(ubw[b]) - w[b] - m[b]]
    if c.t_rows:
        Jt = ca.densify(c.Jg[c.t_rows, :])
        gt = ocp.g[c.t_rows]
        A_rows.append(ca.mtimes(Jt, M))
        lbA.append(ca.DM(ocp.lbg[c.t_rows]) - gt - ca.mtimes(Jt, m))
        ubA.append(ca.DM(ocp.ubg[c.t_rows]) - gt - ca.mtimes(Jt, m))
    else:
        Jt = ca.SX(0, ocp.n_w)
    u_idx = ocp.u_index.reshape(-1)
    lbU = ca.densify(ca.DM(lbw[u_idx]) - w[u_idx])
    ubU = ca.densify(ca.DM(ubw[u_idx]) - w[u_idx])
    dense = ca.densify
    return dense(ca.vertcat(*A_rows)), dense(ca.vertcat(*lbA)), dense(ca.vertcat(*ubA)), lbU, ubU, dense(Jt)


def _kkt_and_violation(c: _Condensing, lam_g: Any, lam_x: Any) -> tuple[Any, Any]:
    """KKT residual (stationarity, primal, complementarity, their max) and the l1 infeasibility.

    CasADi's sign convention ``L = f + lam_g'g + lam_x'w``; positive multipliers pair with the
    upper bound, negative with the lower.
    """
    ocp = c.ocp
    w, g, n_w, n_g, lbw, ubw = ocp.w, ocp.g, ocp.n_w, ocp.n_g, ocp.lbw, ocp.ubw
    stat = ca.mmax(ca.fabs(c.gf + ca.mtimes(c.Jg.T, lam_g) + lam_x))
    lbg_c, ubg_c = ca.DM(np.clip(ocp.lbg, -_BIG, _BIG)), ca.DM(np.clip(ocp.ubg, -_BIG, _BIG))
    lbw_c, ubw_c = ca.DM(np.clip(lbw, -_BIG, _BIG)), ca.DM(np.clip(ubw, -_BIG, _BIG))

    def outside() -> tuple[Any, Any]:  # g, w outside their bounds: new nodes per use (shared ones reorder the C)
        return ca.fmax(ca.fmax(lbg_c - g, g - ubg_c), 0), ca.fmax(ca.fmax(lbw_c - w, w - ubw_c), 0)

    g_out, w_out = outside()
    prim = ca.fmax(ca.mmax(g_out), ca.mmax(w_out))
    ineq = [i for i in range(n_g) if ocp.lbg[i] != ocp.ubg[i]]
    comp_g = ca.SX(0.0)
    if ineq:
        up = ca.fmax(lam_g[ineq], 0) * ca.fmin(ubg_c[ineq] - g[ineq], _BIG)
        comp_g = ca.mmax(ca.fabs(up + ca.fmin(lam_g[ineq], 0) * ca.fmin(g[ineq] - lbg_c[ineq], _BIG)))
    bounded = [i for i in range(n_w) if math.isfinite(lbw[i]) or math.isfinite(ubw[i])]
    comp_x = ca.SX(0.0)
    if bounded:
        up = ca.fmax(lam_x[bounded], 0) * (ubw_c[bounded] - w[bounded])
        comp_x = ca.mmax(ca.fabs(up + ca.fmin(lam_x[bounded], 0) * (w[bounded] - lbw_c[bounded])))
    kkt = ca.vertcat(stat, prim, ca.fmax(comp_g, comp_x))
    kkt = ca.vertcat(kkt, ca.mmax(kkt))  # the three parts and their maximum
    # l1 infeasibility (for the exact-penalty merit function of the line search)
    g_out, w_out = outside()
    return kkt, ca.sum1(g_out) + ca.sum1(w_out)


def _sensitivities(c: _Condensing, H: Any) -> tuple[Any, Any]:
    """``d(g, lbA)/dp`` (stacked) and ``dm/dp``: the tangential predictor of the QP vectors.

    The QP *matrices* are frozen (A_k, B_k, M, H as prepared): dm/dp by the linear recursion of
    the defects, then d(g)/dp = M'(H dm/dp + d(grad f)/dp), d(lbA)/dp = -(d(rows)/dp); ubA - lbA
    does not depend on p, so one stacked matrix serves both bounds. No second derivatives of
    the model.
    """
    ocp = c.ocp
    N, n_p = ocp.config.horizon, ocp.layout.size
    NX, NU = ocp.nx, ocp.nu
    Jgp = ca.jacobian(ocp.g, ocp.p)
    dxp = -Jgp[0:NX, :]
    dm_parts = []
    for k in range(N):
        dm_parts += [dxp, ca.SX.zeros(NU, n_p)]
        dxp = ca.mtimes(c.A_blocks[k], dxp) - Jgp[NX * (k + 1) : NX * (k + 2), :]
    dm_parts.append(dxp)
    dm_dp = ca.vertcat(*dm_parts)
    dgc_dp = ca.mtimes(c.M.T, ca.mtimes(H, dm_dp) + ca.jacobian(c.gf, ocp.p))
    d_rows = [-dm_dp[c.b_rows, :]]
    if c.t_rows:
        Jt = ca.densify(c.Jg[c.t_rows, :])
        d_rows.append(-(Jgp[c.t_rows, :] + ca.mtimes(Jt, dm_dp)))
    return ca.densify(ca.vertcat(dgc_dp, *d_rows)), ca.densify(dm_dp)


def _prep_function(
    c: _Condensing, hessian: Hessian, regularization: float, sensitivities: bool, tag: str
) -> tuple[ca.Function, tuple[str, ...], Any]:
    """``prep``, its output names, and the l1 infeasibility expression (for ``merit``)."""
    ocp = c.ocp
    w, p = ocp.w, ocp.p
    lam_g = ca.SX.sym("lam_g", ocp.n_g)
    lam_x = ca.SX.sym("lam_x", ocp.n_w)
    H = _hessian(c, hessian, lam_g)
    HM = ca.densify(ca.mtimes(H, c.M))
    hm = ca.densify(ca.mtimes(H, c.m) + c.gf)
    Hc = ca.mtimes(c.M.T, HM)
    Hc = 0.5 * (Hc + Hc.T) + regularization * ca.DM.eye(c.n_u)
    gc = ca.mtimes(c.M.T, hm)
    A, lbA, ubA, lbU, ubU, Jt = _rows(c)
    kkt, viol = _kkt_and_violation(c, lam_g, lam_x)
    Ablk = ca.densify(ca.horzcat(*c.A_blocks))
    outs = [ca.densify(Hc), ca.densify(gc), A, lbA, ubA, lbU, ubU, c.M, c.m, HM, hm, Jt, Ablk]
    outs += [ocp.J, kkt, ca.densify(c.gf), viol]
    names: tuple[str, ...] = PREP_OUTPUTS
    if sensitivities:
        outs += list(_sensitivities(c, H))
        names = (*names, "dqp_dp", "dm_dp")
    f = ca.Function(f"kmpfc_prep_{tag}", [w, p, lam_g, lam_x], outs, ["w", "p", "lam_g", "lam_x"], list(names))
    return f, names, viol


def _expand_function(c: _Condensing, tag: str) -> ca.Function:
    """Dual recovery by the backward recursion, the primal update, and the line-search data."""
    ocp = c.ocp
    N, n_w, n_u, n_b = ocp.config.horizon, ocp.n_w, c.n_u, len(c.b_rows)
    NX = ocp.nx
    s_w, s_M, s_m = ca.SX.sym("w", n_w), ca.SX.sym("M", n_w, n_u), ca.SX.sym("m", n_w)
    s_HM, s_hm = ca.SX.sym("HM", n_w, n_u), ca.SX.sym("hm", n_w)
    s_Jt, s_A = ca.SX.sym("Jt", len(c.t_rows), n_w), ca.SX.sym("Ablk", NX, NX * N)
    s_du, s_lA, s_lU = ca.SX.sym("du", n_u), ca.SX.sym("lam_A", n_b + len(c.t_rows)), ca.SX.sym("lam_U", n_u)
    s_gf = ca.SX.sym("gf", n_w)
    lx = ca.SX.zeros(n_w)
    for j, i in enumerate(ocp.u_index.reshape(-1)):
        lx[int(i)] = s_lU[j]
    for j, i in enumerate(c.b_rows):
        lx[i] = s_lA[j]
    lt = s_lA[n_b:]
    r = ca.mtimes(s_HM, s_du) + s_hm + lx
    if c.t_rows:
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
    lam_max = ca.fmax(ca.mmax(ca.fabs(lam_g_new)), ca.mmax(ca.fabs(lx)))
    ls_data = ca.vertcat(lam_max, ca.dot(s_gf, w_new - s_w))
    return ca.Function(
        f"kmpfc_expand_{tag}",
        [s_w, s_M, s_m, s_HM, s_hm, s_Jt, s_A, s_du, s_lA, s_lU, s_gf],
        [w_new, lam_g_new, lx, ls_data],
    )


def _feedback_functions(ocp: OCP, n_u: int, n_A: int, tag: str) -> tuple[ca.Function, ca.Function]:
    """RTI feedback: the QP vectors at ``p`` from those prepared at ``p_prep`` (first order), and ``m``.

    The heading difference is wrapped to the prepared branch.
    """
    n_p, n_w = ocp.layout.size, ocp.n_w
    s_p, s_pp = ca.SX.sym("p", n_p), ca.SX.sym("p_prep", n_p)
    s_g0, s_lb0, s_ub0 = ca.SX.sym("g0", n_u), ca.SX.sym("lb0", n_A), ca.SX.sym("ub0", n_A)
    s_D = ca.SX.sym("D", n_u + n_A, n_p)
    dp = s_p - s_pp
    ih = ocp.layout.x0.start + 2
    dp[ih] = dp[ih] - 2 * math.pi * ca.floor(dp[ih] / (2 * math.pi) + 0.5)
    d = ca.mtimes(s_D, dp)
    fb = ca.Function(
        f"kmpfc_feedback_{tag}",
        [s_p, s_pp, s_g0, s_lb0, s_ub0, s_D],
        [s_g0 + d[:n_u], s_lb0 + d[n_u:], s_ub0 + d[n_u:]],
    )
    # after the feedback: m at p, for the expansion of the full step
    s_m0, s_Dm = ca.SX.sym("m0", n_w), ca.SX.sym("Dm", n_w, n_p)
    mu = ca.Function(f"kmpfc_mupdate_{tag}", [s_p, s_pp, s_m0, s_Dm], [s_m0 + ca.mtimes(s_Dm, dp)])
    return fb, mu


def build_sqp_functions(
    ocp: OCP,
    hessian: Hessian,
    *,
    regularization: float = 1e-10,
    sensitivities: bool = False,
    qp_primal_tol: float = 1e-10,
) -> SQPFunctions:
    """Build the CasADi functions of the condensed SQP of ``ocp`` (SX graph; converted if needed).

    Parameters
    ----------
    ocp : OCP
    hessian : {"gauss-newton", "gauss-newton-terminal", "exact"}
    regularization : float
        Multiple of the identity added to the condensed Hessian.
    sensitivities : bool
        Also output the derivative of the QP vector data with respect to ``p`` and build the
        RTI ``feedback`` / ``m_update`` functions.
    qp_primal_tol : float
        DAQP's primal feasibility tolerance (on normalised rows, see ``SQPOptions.qp_primal_tol``).
    """
    if hessian not in _TAGS:
        raise ConfigurationError(f"hessian must be one of {tuple(_TAGS)}, got {hessian!r}")
    ocp = sx_ocp(ocp)
    tag = _TAGS[hessian]
    c = _condense(ocp)
    prep, names, viol = _prep_function(c, hessian, regularization, sensitivities, tag)
    n_A = len(c.b_rows) + len(c.t_rows)
    fb, mu = _feedback_functions(ocp, c.n_u, n_A, tag) if sensitivities else (None, None)
    qp = ca.conic(
        "kmpfc_qp",
        "daqp",
        {"h": ca.Sparsity.dense(c.n_u, c.n_u), "a": ca.Sparsity.dense(n_A, c.n_u)},
        # DAQP checks primal feasibility on *normalised* rows (see SQPOptions.qp_primal_tol)
        {"error_on_fail": False, "daqp": {"primal_tol": qp_primal_tol}},
    )
    merit = ca.Function(f"kmpfc_merit_{tag}", [ocp.w, ocp.p], [ocp.J, viol], ["w", "p"], ["f", "viol"])
    return SQPFunctions(
        prep=prep,
        qp=qp,
        expand=_expand_function(c, tag),
        merit=merit,
        feedback=fb,
        m_update=mu,
        prep_outputs=names,
        tag=tag,
        n_w=ocp.n_w,
        n_g=ocp.n_g,
        n_u=c.n_u,
        n_A=n_A,
        b_rows=tuple(c.b_rows),
        t_rows=tuple(c.t_rows),
    )
