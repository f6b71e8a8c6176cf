r"""Structure-exploiting SQP and real-time-iteration (RTI) back ends.

Both back ends solve the multiple-shooting NLP of :class:`~kitempfc.ocp.transcription.OCP` by
sequential quadratic programming on its **condensed** QP: the linearised dynamics are
eliminated symbolically, so the QP has only the ``N*nu`` input steps as variables, the bounded
state entries and the terminal constraints (6d), (6e) as dense rows, and the input bounds as
simple bounds; it is solved by DAQP (dual active set, in the CasADi wheel).

Modules:

* :mod:`~kitempfc.solvers.sqp.functions`: the CasADi functions (``prep``: linearisation,
  Hessian, condensing, KKT residual; ``qp``; ``expand``: dual recovery and primal update;
  ``merit``; RTI's ``feedback`` and ``m_update``), built symbolically;
* :mod:`~kitempfc.solvers.sqp.compiled`: compiling and loading them (C, cached on disk, with an
  interpreted fallback), with the C loop for the Gauss–Newton Hessian: :func:`build_sqp`;
* :mod:`~kitempfc.solvers.sqp.workspace`: :class:`SQPWorkspace`, the functions on chained
  numpy buffers (the outputs of one stage *are* the inputs of the next) with named views;
* :mod:`~kitempfc.solvers.sqp.iteration`: the SQP iterations and the line search (Python), or
  the compiled loop (:mod:`~kitempfc.solvers.sqp.cloop`, ``cloop.c``): one foreign call per
  solve, the same iterates;
* :mod:`~kitempfc.solvers.sqp.convexify`: positive definiteness of the exact Hessian;
* :mod:`~kitempfc.solvers.sqp.backend`, :mod:`~kitempfc.solvers.sqp.rti`: the back ends.

:class:`SQPBackend` (``solver=SQPOptions()``) iterates from the warm start until the KKT
residual (stationarity, primal feasibility, complementarity, infinity norms) is below ``tol``,
with a non-monotone Armijo line search on the l1 merit function. The default Hessian is
Gauss–Newton; the exact Hessian of the Lagrangian (made positive definite by
:class:`~kitempfc.solvers.sqp.convexify.Convexifier`) and Gauss–Newton plus the curvature of
the terminal constraints are options. If a warm-started Gauss–Newton SQP does not converge in
``max_iter`` iterations, the exact-Hessian SQP is run from the same guess (``second_stage``),
then IPOPT (warm started from the best iterate), so the result is a converged KKT point
whenever one is found.

:class:`RTIBackend` (``solver=RTIOptions()``) is the real-time iteration of Diehl et al.: one
SQP iteration per sample with a Gauss–Newton Hessian, split into a *preparation* phase
(linearise and condense at the shifted previous solution, before the measurement is known)
and a *feedback* phase (insert the new parameters through the precomputed first-order
sensitivity of the QP data and solve the small QP). It returns an approximation of the NLP
solution, not a converged one; see ``docs/performance.md``.
"""

from .backend import SQPBackend
from .compiled import build_sqp
from .functions import SQPFunctions, build_sqp_functions, gauss_newton_residual
from .options import RTIOptions, SQPOptions
from .rti import RTIBackend
from .workspace import SQPWorkspace

__all__ = [
    "RTIBackend",
    "RTIOptions",
    "SQPBackend",
    "SQPFunctions",
    "SQPOptions",
    "SQPWorkspace",
    "build_sqp",
    "build_sqp_functions",
    "gauss_newton_residual",
]
