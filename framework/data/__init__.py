"""Datasets: TensorDict memmap shards plus a manifest (see ``docs/dataset.md``)."""

from swarmcast.data.manifest import DatasetError, read_manifest
from swarmcast.data.shards import load_episodes

__all__ = ["DatasetError", "load_episodes", "read_manifest"]
