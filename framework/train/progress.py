"""``StageProgress``: one progress bar for a whole ``fit`` (all epochs) or ``test``, and one result line.

Used by the ``swarmcast fit|test`` commands unless ``--verbose``: Lightning's own bar (one per
epoch, plus validation bars) and its metrics table are replaced by a single bar and a line such as
``fit eg: 3 epochs, val/ade 0.395 m, best runs/checkpoints/small/eg/best.ckpt``.

Example:
    >>> from swarmcast.train.progress import StageProgress
    >>> StageProgress("eg").name
    'eg'
"""

from __future__ import annotations

import math
from typing import Any

import lightning as L

from swarmcast.core.output import HookBar, result_line


def _metric(trainer: L.Trainer, name: str) -> float:
    value = trainer.callback_metrics.get(name)
    return float(value) if value is not None else math.nan


class StageProgress(L.Callback):
    """A single bar over every training batch of every epoch (or every test batch), and a result line."""

    def __init__(self, name: str = "") -> None:
        self.name = name
        self._bar = HookBar()

    def _open(self, total: int | None, desc: str) -> None:
        self._bar.open(total or 0, desc, unit="batch")

    def _close(self) -> None:
        self._bar.close()

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.is_global_zero:
            per_epoch = trainer.num_training_batches
            total = None if per_epoch == math.inf else int(per_epoch) * int(trainer.max_epochs or 1)
            self._open(total, f"fit {self.name}")

    def on_train_batch_end(self, trainer: L.Trainer, *args: Any) -> None:
        self._bar.update(1)

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._close()
        if trainer.is_global_zero:

            best = getattr(trainer.checkpoint_callback, "best_model_path", "") or "no checkpoint"
            loss, ade = _metric(trainer, "val/loss"), _metric(trainer, "val/ade")
            result_line(f"fit {self.name}: {trainer.current_epoch} epochs, val/loss {loss:.4g}, val/ade {ade:.3f} m, "
                        f"best {best}")

    def on_test_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.is_global_zero:
            total = sum(int(n) for n in trainer.num_test_batches if n != math.inf) or None
            self._open(total, f"test {self.name}")

    def on_test_batch_end(self, trainer: L.Trainer, *args: Any) -> None:
        self._bar.update(1)

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._close()
        if trainer.is_global_zero:

            first, last = _metric(trainer, "test/error_step_1"), _metric(trainer, "test/error_step_16")
            result_line(f"test {self.name}: ADE {_metric(trainer, 'test/ade'):.3f} m (step 1 {first:.3f}, step 16 "
                        f"{last:.3f})")
