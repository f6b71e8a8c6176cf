"""The buffers of the condensed SQP: chained :class:`BufferedFunction` objects and named views.

The outputs of one stage *are* the inputs of the next (``prep`` → ``qp`` → ``expand``; ``merit``
shares ``p`` with ``prep``; RTI's ``feedback`` writes the QP vectors and ``m_update`` the ``m``
that ``expand`` reads), so an SQP iteration copies nothing between its compiled calls. The
arrays are bound once and must only be written into, never rebound (the compiled C loop holds
pointers to them).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..._build.codegen import BufferedFunction, CompileReport
from ...ocp import OCP
from .cloop import CompiledLoop, LoopBuffers
from .functions import SQPFunctions
from .options import Hessian

__all__ = ["SQPWorkspace"]

Vec = NDArray[np.float64]


class SQPWorkspace:
    """The compiled functions of the condensed SQP of one OCP on preallocated, chained buffers.

    Parameters
    ----------
    ocp : OCP
        The OCP (SX graph) the functions were built for.
    hessian : {"gauss-newton", "gauss-newton-terminal", "exact"}
    functions : SQPFunctions
        The (compiled or interpreted) functions.
    report : CompileReport
        How they were obtained.

    Attributes
    ----------
    prep, qp, expand, merit : BufferedFunction
    feedback, m_update : BufferedFunction or None
        RTI feedback phase (functions built with sensitivities).
    w, p, lam_g, lam_x : ndarray
        The iterate and the parameters (inputs of ``prep``).
    H, A : ndarray
        Condensed Hessian (``n_u x n_u``) and QP rows (``n_A x n_u``), views into the ``prep`` outputs.
    g, lbA, ubA, lbU, ubU, m, kkt, f, gf, viol : ndarray
        Further ``prep`` outputs: QP gradient and bounds, the constant part of the primal step,
        KKT residual (three parts and their maximum), objective, its gradient, l1 infeasibility.
    qp_x, qp_cost, qp_lam_a, qp_lam_x : ndarray
        QP outputs (the ``du`` of the step, its cost, row and bound multipliers).
    w_new, lam_g_new, lam_x_new, ls_data : ndarray
        Full step (``expand`` outputs) and its line-search data ``(max |lambda|, gf'dz)``.
    w_trial, merit_f, merit_viol : ndarray
        Trial point of the backtracking and its merit terms.
    w_old, lam_g_old, lam_x_old : ndarray
        The iterate before a step (for backtracking).
    best_w, best_lam_x, best_lam_g : ndarray
        Where the C loop stores its best near-converged iterate.
    loop : CompiledLoop or None
        The compiled Gauss–Newton loop on these buffers, if built; :attr:`loop_reason` says why not.
    """

    def __init__(self, ocp: OCP, hessian: Hessian, functions: SQPFunctions, report: CompileReport) -> None:
        self.ocp, self.hessian, self.functions, self.report = ocp, hessian, functions, report
        self.n_w, self.n_g, self.n_u, self.n_A = functions.n_w, functions.n_g, functions.n_u, functions.n_A
        self.b_rows = np.asarray(functions.b_rows, dtype=np.int64)
        self.t_rows = np.asarray(functions.t_rows, dtype=np.int64)
        self._chain(functions)
        self._name_views(functions)
        self.w_old, self.lam_g_old, self.lam_x_old = np.zeros(self.n_w), np.zeros(self.n_g), np.zeros(self.n_w)
        self.best_w, self.best_lam_x, self.best_lam_g = np.zeros(self.n_w), np.zeros(self.n_w), np.zeros(self.n_g)
        self.loop: CompiledLoop | None = None
        #: Why :attr:`loop` is ``None`` ("" if it is built).
        self.loop_reason = ""

    def _chain(self, fns: SQPFunctions) -> None:
        """Bind the functions so that the outputs of one are the inputs of the next."""
        self.prep = BufferedFunction(fns.prep)
        po = self.prep.outputs
        qp_f = fns.qp
        qp_in: list[Vec | None] = [None] * qp_f.n_in()
        for qname, oname in (("h", "H"), ("g", "g"), ("a", "A"), ("lba", "lbA"), ("uba", "ubA")):
            qp_in[qp_f.index_in(qname)] = po[fns.prep_index(oname)]
        qp_in[qp_f.index_in("lbx")] = po[fns.prep_index("lbU")]
        qp_in[qp_f.index_in("ubx")] = po[fns.prep_index("ubU")]
        self.qp = BufferedFunction(qp_f, qp_in)
        qo = self.qp.outputs
        self.qp_x, self.qp_cost = qo[qp_f.index_out("x")], qo[qp_f.index_out("cost")]
        self.qp_lam_a, self.qp_lam_x = qo[qp_f.index_out("lam_a")], qo[qp_f.index_out("lam_x")]
        self.merit = BufferedFunction(fns.merit, [None, self.prep.inputs[1]])  # shares p with prep
        ex_in = [po[fns.prep_index(nm)] for nm in ("M", "m", "HM", "hm", "Jt", "Ablk")]
        self.expand = BufferedFunction(
            fns.expand, [self.prep.inputs[0], *ex_in, self.qp_x, self.qp_lam_a, self.qp_lam_x, po[fns.prep_index("gf")]]
        )
        self.feedback: BufferedFunction | None = None
        self.m_update: BufferedFunction | None = None
        if fns.feedback is not None and fns.m_update is not None:
            # inputs p, p_prep, g0, lb0, ub0 allocated here; D is the prep output; results go to the QP
            self.feedback = BufferedFunction(
                fns.feedback,
                [None, None, None, None, None, po[fns.prep_index("dqp_dp")]],
                [po[fns.prep_index(nm)] for nm in ("g", "lbA", "ubA")],
            )
            # shares p and p_prep with the feedback; writes m (an input of expand) in place
            fb_in = self.feedback.inputs
            self.m_update = BufferedFunction(
                fns.m_update, [fb_in[0], fb_in[1], None, po[fns.prep_index("dm_dp")]], [po[fns.prep_index("m")]]
            )

    def _name_views(self, fns: SQPFunctions) -> None:
        po = self.prep.outputs

        def out(name: str) -> Vec:
            return po[fns.prep_index(name)]

        self.w, self.p, self.lam_g, self.lam_x = self.prep.inputs
        self.H = out("H").reshape(self.n_u, self.n_u)  # symmetric: order irrelevant
        self.A = out("A").reshape(self.n_u, self.n_A).T  # column-major storage -> row view
        self.g, self.lbA, self.ubA, self.lbU, self.ubU = (out(nm) for nm in ("g", "lbA", "ubA", "lbU", "ubU"))
        self.m, self.kkt, self.f, self.gf, self.viol = (out(nm) for nm in ("m", "kkt", "f", "gf", "viol"))
        self.w_new, self.lam_g_new, self.lam_x_new, self.ls_data = self.expand.outputs
        self.w_trial = self.merit.inputs[0]
        self.merit_f, self.merit_viol = self.merit.outputs

    def clear_outputs(self) -> None:
        """Zero the QP's outputs and the best iterate (their state when built)."""
        for out in self.qp.outputs:
            out.fill(0.0)
        for arr in (self.best_w, self.best_lam_x, self.best_lam_g):
            arr.fill(0.0)

    def loop_buffers(self) -> LoopBuffers:
        """The arrays and positions the C loop works on."""
        fns, qp_f = self.functions, self.functions.qp
        positions = {"n_w": self.n_w, "n_g": self.n_g, "n_u": self.n_u, "n_a": self.n_A}
        positions |= {f"prep_{nm}": fns.prep_index(nm) for nm in ("kkt", "f", "viol")}
        positions |= {f"qp_{nm}": qp_f.index_in(nm) for nm in ("h", "g", "a", "lba", "uba", "lbx", "ubx")}
        positions |= {f"qp_{nm}": qp_f.index_out(nm) for nm in ("x", "cost", "lam_a", "lam_x")}
        bfs = {"prep": self.prep, "qp": self.qp, "expand": self.expand, "merit": self.merit}
        return LoopBuffers(
            functions={key: (bf.inputs, bf.outputs) for key, bf in bfs.items()},
            best=(self.best_w, self.best_lam_x, self.best_lam_g),
            positions=positions,
        )
