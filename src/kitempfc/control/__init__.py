"""Controllers: the MPFC, its warm start, the convergence field and the field controller, shared types."""
