"""Example swarmcast plugins: ``DampedVelocity`` (a probabilistic predictor, usable as a fusion prior),
``LinearCodec`` (a message predictor), ``RangeLimited`` and ``DistanceLoss`` (channels), ``WideDMPC``
(a controller: swarmcast's DMPC with a wider safety radius).

swarmcast finds them through this distribution's entry points (``pyproject.toml``); importing
this package is only needed to use the classes directly.
"""

from swarmcast_example_plugins.damped_velocity import DampedVelocity
from swarmcast_example_plugins.distance_loss import DistanceLoss
from swarmcast_example_plugins.linear_codec import LinearCodec
from swarmcast_example_plugins.range_limited import RangeLimited
from swarmcast_example_plugins.wide_dmpc import WideDMPC

__all__ = ["DampedVelocity", "DistanceLoss", "LinearCodec", "RangeLimited", "WideDMPC"]
