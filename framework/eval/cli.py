"""``swarmcast test --config <eval recipe>``: a ``LightningCLI`` over :class:`ClosedLoopEval` and its
``ScenarioDataModule`` (recipes marked ``__task__: closed_loop``).

Example:
    >>> from swarmcast.eval.cli import ClosedLoopCLI
    >>> ClosedLoopCLI.__mro__[1].__name__
    'SwarmcastLightningCLI'
"""

from __future__ import annotations

from pathlib import Path

from swarmcast.core.lightning_cli import SwarmcastLightningCLI, default_logger
from swarmcast.eval.task import ClosedLoopEval, ScenarioDataModule


class ClosedLoopCLI(SwarmcastLightningCLI):
    """``swarmcast test --config <eval recipe>``: :class:`ClosedLoopEval` over a ``ScenarioDataModule``."""

    def __init__(self, args: list[str] | None = None, runs_dir: str = "runs") -> None:
        super().__init__(
            ClosedLoopEval, ScenarioDataModule, args=args, save_config_callback=None,
            trainer_defaults={"logger": default_logger(runs_dir, experiment="swarmcast-eval"),
                              "default_root_dir": str(Path(runs_dir) / "lightning"), "enable_checkpointing": False},
            parser_kwargs={"prog": "swarmcast"}, auto_configure_optimizers=False,
        )

