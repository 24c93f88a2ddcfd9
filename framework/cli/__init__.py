"""The ``swarmcast`` command (``swarmcast.cli.main``); importing it stays light."""

from swarmcast.cli.main import main

__all__ = ["main"]
