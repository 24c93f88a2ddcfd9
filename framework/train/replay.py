"""``ReplayPreviousPredictions``: train the query module on the predictor's own previous predictions.

A Lightning callback for :class:`~swarmcast.train.task.PredictionTask` recipes. From epoch
``start_epoch`` on, every ``every_n_epochs`` epochs, it replays the current predictor over the
training episodes as the closed loop runs it and hands its own previous predictions to the
``("prev_pred", ·)`` inputs (:meth:`~swarmcast.data.datamodule.PredictionDataModule.replay_previous_predictions`).
Every validation epoch and the test run are replayed too, so validation (which picks the best
checkpoint) and the offline test error always measure the inputs the closed loop feeds. Training
epochs before ``start_epoch`` use the true previous plan (with the noise augmentation), the paper's
training input::

    trainer:
      callbacks:
      - class_path: swarmcast.train.replay.ReplayPreviousPredictions
        init_args: {start_epoch: 1, every_n_epochs: 1}

Example:
    >>> from swarmcast.train.replay import ReplayPreviousPredictions
    >>> ReplayPreviousPredictions(start_epoch=2).start_epoch
    2
"""

from __future__ import annotations

import functools

import lightning as L

from swarmcast.predictors.replay import replay_previous_predictions


class ReplayPreviousPredictions(L.Callback):
    """Replay the predictor's own previous predictions into the training inputs (see the module docstring)."""

    def __init__(self, start_epoch: int = 1, every_n_epochs: int = 1, on_test: bool = True) -> None:
        if start_epoch < 0 or every_n_epochs < 1:
            raise ValueError(f"start_epoch must be >= 0 and every_n_epochs >= 1, got {start_epoch}, {every_n_epochs}")
        self.start_epoch, self.every_n_epochs, self.on_test = start_epoch, every_n_epochs, on_test
        self.replays = 0

    @staticmethod
    def _replay(trainer: L.Trainer, pl_module: L.LightningModule, splits: tuple[str, ...]) -> None:
        dm = trainer.datamodule
        if not hasattr(dm, "replay_previous_predictions"):
            raise TypeError("ReplayPreviousPredictions needs a PredictionDataModule (replay_previous_predictions)")
        replay = functools.partial(replay_previous_predictions, pl_module.predictor, features=dm.features)
        dm.replay_previous_predictions(replay, splits)

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        epoch = trainer.current_epoch
        if epoch < self.start_epoch or (epoch - self.start_epoch) % self.every_n_epochs:
            return
        self._replay(trainer, pl_module, ("train",))
        self.replays += 1

    def on_validation_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not trainer.sanity_checking:
            self._replay(trainer, pl_module, ("val",))

    def on_test_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.on_test:
            self._replay(trainer, pl_module, ("test",))
