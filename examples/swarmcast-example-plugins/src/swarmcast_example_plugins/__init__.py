"""Example swarmcast plugins: ``DampedVelocity`` (predictor) and ``RangeLimited`` (channel).

swarmcast finds them through this distribution's entry points (``pyproject.toml``); importing
this package is only needed to use the classes directly.
"""

from swarmcast_example_plugins.damped_velocity import DampedVelocity
from swarmcast_example_plugins.range_limited import RangeLimited

__all__ = ["DampedVelocity", "RangeLimited"]
