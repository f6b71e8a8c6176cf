"""Experiments built on the library: the solver benchmark, the terminal-constraint study, field checks."""
