"""Recipes: YAML files that may inherit from others through ``__base__`` (``docs/recipes.md``).

One resolver for every command: :func:`load_recipe` follows the ``__base__`` chain (a path relative to
the recipe, or a list of them, merged in order), guards against cycles (the error names the chain),
and deep-merges the layers: mappings merge key by key, other values are replaced, and a component
whose ``class_path`` changes starts from the new layer's ``init_args`` (the base's belong to another
class, so none of them is carried over). ``swarmcast fit|test`` hands the merged mapping to
jsonargparse as a single config file, so the Lightning CLI, closed-loop evaluation and
``swarmcast reproduce`` all see the same recipe.

Example:
    >>> from swarmcast.core.recipes import deep_merge
    >>> deep_merge({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}})
    {'a': {'b': 1, 'c': 3}}
    >>> deep_merge({"p": {"class_path": "A", "init_args": {"x": 1}}}, {"p": {"class_path": "B"}})
    {'p': {'class_path': 'B'}}
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from swarmcast.core.config import ConfigError, load_yaml

#: Keys of a recipe that are directives, not configuration.
DIRECTIVES = ("__base__", "__task__")


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``override`` merged into a copy of ``base`` (mappings recursively, other values replaced; a
    changed ``class_path`` drops the base's ``init_args``)."""
    out = copy.deepcopy(base)
    if "class_path" in override and "class_path" in out and override["class_path"] != out["class_path"]:
        out.pop("init_args", None)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _bases(value: Any, path: Path) -> list[Path]:
    """The recipes ``__base__`` names (a path or a non-empty list of paths); a bad entry is named."""
    if isinstance(value, str) and value:
        return [path.parent / value]
    if not isinstance(value, list):
        raise ConfigError(f"{path}: __base__ must be a path (relative to this recipe) or a list of paths, "
                          f"got {value!r}")
    if not value:
        raise ConfigError(f"{path}: __base__ is an empty list; name at least one recipe or remove __base__")
    for n, entry in enumerate(value):
        if not isinstance(entry, str) or not entry:
            raise ConfigError(f"{path}: __base__[{n}] must be a path (relative to this recipe), got {entry!r}")
    return [path.parent / v for v in value]


def _layers(path: Path, chain: list[Path]) -> tuple[list[dict[str, Any]], str | None]:
    """Layers of ``path`` (bases first) and the ``__task__`` marker found on the way."""
    resolved = path.resolve()
    if resolved in chain:
        names = " -> ".join(str(p) for p in [*chain, resolved])
        raise ConfigError(f"recipe __base__ cycle: {names}; remove one of these __base__ entries")
    if not path.is_file():
        where = f" (named as __base__ by {chain[-1]})" if chain else ""
        raise ConfigError(f"recipe {path} does not exist{where}")
    data = load_yaml(path)
    if not data:
        where = f" (named as __base__ by {chain[-1]})" if chain else ""
        raise ConfigError(f"recipe {path} is empty{where}; write its sections (e.g. copy recipes/tiny/simulate.yaml "
                          "or a training recipe such as recipes/tiny/vae.yaml) or point to another recipe")
    layers: list[dict[str, Any]] = []
    task = data.pop("__task__", None)
    base = data.pop("__base__", None)
    if base is not None:
        for base_path in _bases(base, path):
            below, base_task = _layers(base_path, [*chain, resolved])
            layers += below
            task = task or base_task
    layers.append(data)
    return layers, task


def resolve_recipe(path: str | Path) -> tuple[dict[str, Any], str | None]:
    """``(merged mapping, __task__ or None)`` of the recipe at ``path`` (``ConfigError`` if bad)."""
    layers, task = _layers(Path(path), [])
    merged: dict[str, Any] = {}
    for layer in layers:
        merged = deep_merge(merged, layer)
    return merged, None if task is None else str(task)


def load_recipe(path: str | Path) -> dict[str, Any]:
    """The recipe at ``path`` with its ``__base__`` chain merged (``ConfigError`` if missing or bad)."""
    return resolve_recipe(path)[0]


def recipe_task(path: str | Path) -> str | None:
    """The recipe's ``__task__`` marker (from it or its bases), e.g. ``"closed_loop"``."""
    return resolve_recipe(path)[1]


def checkpoint_dir(recipe: dict[str, Any]) -> Path | None:
    """The ``dirpath`` of the recipe's first ``ModelCheckpoint`` callback (where ``best.ckpt`` goes)."""
    for callback in (recipe.get("trainer") or {}).get("callbacks") or []:
        if isinstance(callback, dict) and str(callback.get("class_path", "")).endswith("ModelCheckpoint"):
            dirpath = (callback.get("init_args") or {}).get("dirpath")
            if dirpath:
                return Path(dirpath)
    return None
