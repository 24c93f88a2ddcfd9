"""swarmcast: control-aware trajectory prediction for DMPC drone swarms.

Import the parts you need (``swarmcast.sim.env``, ``swarmcast.qp``, ...); this package module itself
stays light so that ``swarmcast --help`` imports neither lightning nor mlflow.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
