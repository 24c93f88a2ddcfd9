"""``swarmcast test --config <eval recipe>``: a ``LightningCLI`` over :class:`ClosedLoopEval` and its
``ScenarioDataModule`` (recipes marked ``__task__: closed_loop``).

Example:
    >>> from swarmcast.eval.cli import ClosedLoopCLI
    >>> ClosedLoopCLI.__mro__[1].__name__
    'SwarmcastLightningCLI'
"""

from __future__ import annotations

import difflib
import inspect
import os
from pathlib import Path

from swarmcast.core.config import ConfigError
from swarmcast.core.lightning_cli import SwarmcastLightningCLI, default_logger
from swarmcast.core.output import is_verbose
from swarmcast.core.recipes import resolve_recipe
from swarmcast.eval.task import ClosedLoopEval, ScenarioDataModule, eval_arguments


def check_recipe_keys(recipe: str | os.PathLike) -> None:
    """One :class:`ConfigError` naming the recipe, the section, the unknown key, a close name and every
    valid key, for a ``model:`` key that is no :class:`ClosedLoopEval` argument or a ``data:`` key that
    is no :class:`ScenarioDataModule` argument (instead of jsonargparse's usage text).

    >>> import tempfile
    >>> path = Path(tempfile.mkdtemp()) / "cl.yaml"
    >>> _ = path.write_text("__task__: closed_loop\\nmodel: {row: O, predictor: {class_path: Oracle}, chanels: []}\\n")
    >>> try:
    ...     check_recipe_keys(path)
    ... except ConfigError as err:
    ...     print(str(err).split(": ", 1)[1].split(";")[0])
    model: unknown key 'chanels' (did you mean 'channels'?)
    """
    merged, _ = resolve_recipe(Path(recipe))
    sections = {"model": eval_arguments(),
                "data": list(inspect.signature(ScenarioDataModule.__init__).parameters)[1:]}
    for section, valid in sections.items():
        body = merged.get(section)
        if not isinstance(body, dict) or "class_path" in body:  # a jsonargparse class spec: its own checks
            continue
        for key in body:
            if key not in valid:
                close = difflib.get_close_matches(str(key), valid, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ConfigError(f"{recipe}: {section}: unknown key {key!r}{hint}; valid keys: {', '.join(valid)}")


class ClosedLoopCLI(SwarmcastLightningCLI):
    """``swarmcast test --config <eval recipe>``: :class:`ClosedLoopEval` over a ``ScenarioDataModule``."""

    def __init__(self, args: list[str] | None = None, runs_dir: str = "runs") -> None:
        super().__init__(
            ClosedLoopEval, ScenarioDataModule, args=args, save_config_callback=None,
            trainer_defaults={"logger": default_logger(runs_dir, experiment="swarmcast-eval"),
                              "default_root_dir": str(Path(runs_dir) / "lightning"), "enable_checkpointing": False,
                              # the evaluation's own bar (one per stage) replaces Lightning's batch bar
                              "enable_progress_bar": is_verbose(), "enable_model_summary": False},
            parser_kwargs={"prog": "swarmcast"}, auto_configure_optimizers=False,
            # the scenarios fix every draw; an explicit 0 (Lightning's fallback) without its warning
            seed_everything_default=0,
        )

    def _parse_ckpt_path(self) -> None:
        """A closed-loop evaluation takes its weights from ``model.recipe`` (its checkpoint) or
        ``model.checkpoint``; Lightning's ``--ckpt_path`` would load a training checkpoint into the
        evaluation module, so it is refused, naming the field that does it."""
        subcommand = self.config.get("subcommand")
        sub = self.config.get(subcommand) if subcommand else self.config
        ckpt = sub.get("ckpt_path") if hasattr(sub, "get") else None
        if ckpt:
            raise ConfigError(f"--ckpt_path {ckpt}: a closed-loop recipe takes its weights from model.recipe or "
                              f"model.checkpoint; pass --model.checkpoint {ckpt} instead")
        super()._parse_ckpt_path()

