"""Analysis of runs: metrics, figures, reports."""
