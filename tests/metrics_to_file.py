"""A test helper: the Lightning callback that writes a run's logged metrics to a YAML file.

The CLI tests name it by class path (``--trainer.callbacks+=metrics_to_file.MetricsToFile``) with
tests/ on the child's ``PYTHONPATH``, to compare runs (one process against several DDP ranks).

Example:
    >>> from metrics_to_file import MetricsToFile
    >>> MetricsToFile("val.yaml").path
    'val.yaml'
"""

from __future__ import annotations

from typing import Any

import lightning as L
import yaml


class MetricsToFile(L.Callback):
    """After each validation/test run (not the sanity check), write the logged metrics to ``path`` as
    YAML on rank 0."""

    def __init__(self, path: str) -> None:
        self.path = path

    def _write(self, trainer: Any) -> None:
        if trainer.is_global_zero and not trainer.sanity_checking:
            metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
            with open(self.path, "w", encoding="utf-8") as out:
                yaml.safe_dump(metrics, out)

    def on_validation_end(self, trainer: Any, pl_module: Any) -> None:
        self._write(trainer)

    def on_test_end(self, trainer: Any, pl_module: Any) -> None:
        self._write(trainer)
