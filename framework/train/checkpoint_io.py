"""Checkpoints written whole or not at all, on the checkpoint's own file system.

Lightning's ``TorchCheckpointIO`` writes through an fsspec transaction: a temporary file in
``$TMPDIR``, then ``shutil.move`` onto the target. With ``$TMPDIR`` on another file system that
move is a copy over the old file, so a full disk (or a kill) mid-copy truncates the previous good
``best.ckpt``. :class:`AtomicCheckpointIO` writes a temporary file beside the target (same
directory, so the same file system), flushes it to disk, and replaces the target with one
``os.replace``; a failed write removes the temporary and leaves the old checkpoint as it was.
:func:`use_atomic_checkpoints` puts it under a trainer whose strategy uses the plain
``TorchCheckpointIO`` (every ``swarmcast fit``).

Example:
    >>> import tempfile, pathlib, torch
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> AtomicCheckpointIO().save_checkpoint({"w": torch.ones(2)}, folder / "best.ckpt")
    >>> torch.load(folder / "best.ckpt", weights_only=True)["w"].tolist(), sorted(p.name for p in folder.iterdir())
    ([1.0, 1.0], ['best.ckpt'])
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fsspec.implementations.local import LocalFileSystem
from lightning.fabric.utilities.cloud_io import get_filesystem
from lightning.pytorch.plugins.io import TorchCheckpointIO

from swarmcast.core.files import atomic_torch_save


class AtomicCheckpointIO(TorchCheckpointIO):
    """``TorchCheckpointIO`` whose local saves are a temporary sibling, then an atomic rename
    (remote fsspec paths keep Lightning's own transaction)."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None) -> None:
        if storage_options is not None or not isinstance(get_filesystem(path), LocalFileSystem):
            super().save_checkpoint(checkpoint, path, storage_options)
            return
        atomic_torch_save(checkpoint, Path(str(path).removeprefix("file://")), durable=True)


def use_atomic_checkpoints(trainer: Any) -> Any:
    """Make ``trainer`` write its checkpoints with :class:`AtomicCheckpointIO` when its strategy uses
    the plain ``TorchCheckpointIO`` (a recipe's own checkpoint plugin is kept); returns ``trainer``."""
    strategy = trainer.strategy
    if type(strategy.checkpoint_io) is TorchCheckpointIO:
        strategy.checkpoint_io = AtomicCheckpointIO()
    return trainer
