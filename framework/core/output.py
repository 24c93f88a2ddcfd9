"""Quiet, informative output: library banners off unless asked, one progress bar per stage.

swarmcast's commands print one progress bar and one result line per stage. What the libraries print
on their own — Lightning's device banners and "💡 Tip" lines, deprecation warnings of their
internals, MLflow's info logs — is filtered at the source, unless the user asks for it with
``--verbose`` (or ``SWARMCAST_VERBOSE=1``)::

    from swarmcast.core.output import quiet_libraries, stage_bar
    quiet_libraries()                      # after importing lightning; idempotent
    with stage_bar(150, "table1/EG") as bar:
        ...; bar.update(1)

Example:
    >>> from swarmcast.core.output import is_verbose, set_verbose
    >>> set_verbose(False); is_verbose()
    False
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import warnings
from collections.abc import Iterator
from typing import Any

from tqdm.auto import tqdm

VERBOSE_ENV = "SWARMCAST_VERBOSE"

#: Library messages that carry no information for a swarmcast user (regular expressions).
NOISE = (
    r".*isinstance\(treespec, LeafSpec\).*",
    r".*does not have many workers.*",
    r".*The number of training batches .* is smaller than the logging interval.*",
    r".*Checkpoint directory .* exists and is not empty.*",
    r".*LightningCLI's args parameter.*",
    r".*You defined a `validation_step` but have no `val_dataloader`.*",
    r".*Trying to infer the `batch_size`.*",
    r".*is deprecated.*",
)
LIBRARY_LOGGERS = ("lightning", "lightning.pytorch", "lightning.fabric", "pytorch_lightning", "mlflow", "alembic")
#: Loggers whose warnings are routine for us (e.g. "Experiment with name … not found. Creating it.").
CHATTY_LOGGERS = ("lightning.pytorch.loggers.mlflow",)


def set_verbose(verbose: bool) -> None:
    """Turn library output on (``True``) or off for this process and its children."""
    os.environ[VERBOSE_ENV] = "1" if verbose else "0"


def is_verbose() -> bool:
    return os.environ.get(VERBOSE_ENV, "0").lower() in ("1", "true", "yes")


def quiet_libraries() -> None:
    """Silence the libraries' banners and internal warnings (no-op when verbose). Lightning sets its
    loggers to INFO when it is imported, so call this after importing it."""
    if is_verbose():
        return
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")  # MLflow resets its loggers from this on import
    for name in LIBRARY_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    for name in CHATTY_LOGGERS:
        logging.getLogger(name).setLevel(logging.ERROR)
    for pattern in NOISE:
        warnings.filterwarnings("ignore", message=pattern)


@contextlib.contextmanager
def stage_bar(total: int, desc: str, unit: str = "step") -> Iterator[Any]:
    """One tqdm bar for one stage (dataset, a training row, a sweep cell); it stays on screen when done."""

    bar = tqdm(total=total, desc=desc, unit=unit, leave=True, dynamic_ncols=True, file=sys.stderr,
               disable=os.environ.get("SWARMCAST_NO_PROGRESS") == "1")
    try:
        yield bar
    finally:
        bar.close()


class HookBar:
    """A :func:`stage_bar` opened in one Lightning hook and closed in another (``on_*_start`` / ``on_*_end``);
    :meth:`update` and :meth:`close` do nothing while it is closed.

    >>> bar = HookBar()
    >>> bar.update(3); bar.close(); bar.is_open
    False
    """

    def __init__(self) -> None:
        self._stack: contextlib.ExitStack | None = None
        self._bar: Any = None

    @property
    def is_open(self) -> bool:
        return self._bar is not None

    def open(self, total: int, desc: str, unit: str = "step") -> None:
        self.close()
        self._stack = contextlib.ExitStack()
        self._bar = self._stack.enter_context(stage_bar(total, desc, unit=unit))

    def update(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def close(self) -> None:
        if self._stack is not None:
            self._stack.close()
        self._stack, self._bar = None, None


def result_line(text: str) -> None:
    """A stage's one-line result, on stdout."""
    print(text, flush=True)
