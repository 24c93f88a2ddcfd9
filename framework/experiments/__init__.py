"""Experiments: sweeps of closed-loop cells, the paper's tables, ``reproduce``."""
