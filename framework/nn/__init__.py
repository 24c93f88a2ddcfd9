"""Neural building blocks shared by the learned predictor plugins (re-exports only; their training
losses are in :mod:`swarmcast.nn.losses`)."""

from swarmcast.nn.blocks import SeqDecoder, constant_velocity_offsets, flat, unflat
from swarmcast.nn.egcn import EGCNOInteraction, EGCNOLayer, normalized_adjacency

__all__ = [
    "EGCNOInteraction",
    "EGCNOLayer",
    "SeqDecoder",
    "constant_velocity_offsets",
    "flat",
    "normalized_adjacency",
    "unflat",
]
