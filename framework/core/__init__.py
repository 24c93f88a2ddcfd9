"""Core: keys, plugin contracts, the registry, strict config loading, recipes and tracking.

Nothing here imports a simulator, a solver or a plugin; every other sub-package builds on it.
"""
