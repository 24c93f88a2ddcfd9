"""What every ``LightningCLI`` of swarmcast shares (``swarmcast fit|validate|test|predict`` of a training
recipe, ``swarmcast test`` of a closed-loop recipe): plugins preloaded so short ``class_path`` names
resolve, every predictor built through :func:`swarmcast.core.registry.instantiate` (jsonargparse's
instantiator hook), a Ctrl-C ended like every other command, and recipes' ``__base__`` chains merged
before jsonargparse reads them.

Example:
    >>> from swarmcast.core.lightning_cli import run_name
    >>> run_name("recipes/small/seed1/eg.yaml")
    'small/seed1/eg'
"""

from __future__ import annotations

import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import yaml
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from swarmcast.core.contracts import Predictor
from swarmcast.core.output import is_verbose, quiet_libraries
from swarmcast.core.recipes import resolve_recipe
from swarmcast.core.registry import check_spec, instantiate, registry
from swarmcast.core.signals import lightning_interrupted
from swarmcast.core.tracking import logger_spec


def default_logger(runs_dir: str = "runs", experiment: str = "swarmcast-train", run_name: str | None = None) -> dict:
    """The default logger spec: the chosen tracker's (``--tracker`` / ``SWARMCAST_TRACKER``; MLflow on
    the embedded sqlite store unless W&B is chosen)."""
    return logger_spec(runs_dir, experiment, run_name)


def preload_plugins() -> None:
    """Import every registered predictor so jsonargparse resolves short class names."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        registry("predictors").load_all(warn=False)


def build_predictor_hook(class_type: type, *args: Any, **kwargs: Any) -> Any:
    """jsonargparse's instantiator for every :class:`~swarmcast.core.contracts.Predictor` (nested ones
    too): the registry builds it, so a rejected value is one error naming ``model.predictor``."""
    if args:
        raise TypeError(f"{class_type.__name__} takes keyword arguments only, got positional {args!r}")
    return instantiate({"class_path": class_type, "init_args": kwargs}, "predictors", where="model.predictor")


def config_get(node: Any, key: str) -> Any:
    """``node[key]`` for dicts and jsonargparse Namespaces alike (None when absent)."""
    if node is None:
        return None
    try:
        return node[key] if key in node else None
    except (TypeError, KeyError):
        return getattr(node, key, None)


def run_name(recipe: str | None) -> str | None:
    """The tracking run name of a recipe: its path from the recipes folder, e.g. ``small/eg`` or
    ``small/seed1/eg`` (a derived recipe under ``runs/recipes/``)."""
    if not recipe:
        return None
    parts = Path(recipe).with_suffix("").parts
    anchor = max((i for i, part in enumerate(parts) if part == "recipes"), default=None)
    return "/".join(parts[anchor + 1:]) if anchor is not None else Path(recipe).stem


class SwarmcastLightningCLI(LightningCLI):
    """The base of our LightningCLIs: plugins preloaded, predictors built by the registry, and a Ctrl-C
    (which Lightning ends with ``SystemExit(1)``) raised as :class:`KeyboardInterrupt`, so the command
    ends it like every other (exit 130, one line)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        preload_plugins()
        super().__init__(*args, **kwargs)

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        with warnings.catch_warnings():  # deprecated in jsonargparse 4.49 in favour of a per-call argument
            warnings.simplefilter("ignore")
            parser.add_instantiator(build_predictor_hook, Predictor, subclasses=True)

    def _run_subcommand(self, subcommand: str) -> None:
        try:
            super()._run_subcommand(subcommand)
        except SystemExit:
            if lightning_interrupted(getattr(self, "trainer", None)):
                raise KeyboardInterrupt from None
            raise


def merged_config_args(argv: list[str], scratch: Path | None = None) -> tuple[list[str], str | None]:
    """Replace every ``--config X`` by one file holding X with its ``__base__`` chain merged and its
    paths resolved (:func:`swarmcast.core.recipes.resolve_recipe`: relative to the file that wrote
    them, ``${cwd}/`` to the current folder), so the temporary file's own folder never matters;
    the other arguments (command-line overrides) pass as typed, relative to the current folder.
    Returns ``(argv, __task__)``."""
    out: list[str] = []
    task: str | None = None
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--config" and i + 1 < len(argv):
            value, i = argv[i + 1], i + 2
        elif arg.startswith("--config="):
            value, i = arg.split("=", 1)[1], i + 1
        else:
            out.append(arg)
            i += 1
            continue
        path = Path(value)
        if not path.is_file():
            out += ["--config", value]  # jsonargparse reports the missing file
            continue
        merged, found = resolve_recipe(path)
        check_predictor_spec(merged, path)
        task = task or found
        folder = Path(tempfile.mkdtemp(prefix="swarmcast-config-", dir=scratch))
        target = folder / path.name
        target.write_text(yaml.safe_dump(merged, sort_keys=False))
        out += ["--config", str(target)]
    return out, task


def check_predictor_spec(recipe: dict[str, Any], path: Path) -> None:
    """Check the recipe's ``model.predictor`` against the registry without building it, so a mistyped
    ``class_path`` or argument gets the close name and names the recipe and field (:class:`PluginError`),
    as ``swarmcast simulate`` does, instead of jsonargparse's usage text. Specs in other forms
    (jsonargparse extras) are left to jsonargparse; values are checked when the registry builds it."""
    model = recipe.get("model")
    spec = model.get("predictor") if isinstance(model, dict) else None
    if not isinstance(spec, dict) or "class_path" not in spec or not set(spec) <= {"class_path", "init_args"}:
        return
    preload_plugins()
    check_spec(spec, "predictors", where=f"{path}: model.predictor")


def first_config(argv: list[str]) -> str | None:
    """The first ``--config`` value of a command line (the recipe that names the run)."""
    for n, arg in enumerate(argv):
        if arg == "--config" and n + 1 < len(argv):
            return argv[n + 1]
        if arg.startswith("--config="):
            return arg.split("=", 1)[1]
    return None


def lightning_args(argv: list[str] | None = None) -> tuple[list[str], str | None, str | None]:
    """``(argv for LightningCLI, the recipe's __task__, the recipe path)``: ``__base__`` chains merged,
    libraries quieted, and ``--verbose false`` for test/validate unless verbose (one result line)."""

    # We pass the merged argv ourselves (``__base__`` chains), which LightningCLI warns about.
    warnings.filterwarnings("ignore", message=".*LightningCLI's args parameter.*")
    quiet_libraries()
    raw = list(argv if argv is not None else sys.argv[1:])
    recipe = first_config(raw)
    args, task = merged_config_args(raw)
    if not is_verbose() and args and args[0] in ("test", "validate") and not any(
            a == "--verbose" or a.startswith("--verbose=") for a in args):
        args += ["--verbose", "false"]  # StageProgress prints a one-line result instead of the metrics table
    return args, task, recipe
