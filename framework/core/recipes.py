"""Recipes: YAML files that may inherit from others through ``__base__`` (``docs/recipes.md``).

One resolver for every command: :func:`load_recipe` follows the ``__base__`` chain (a path relative to
the recipe, or a list of them, merged in order), guards against cycles (the error names the chain),
and deep-merges the layers: mappings merge key by key, other values are replaced, and a component
whose ``class_path`` changes starts from the new layer's ``init_args`` (the base's belong to another
class, so none of them is carried over). ``swarmcast fit|test`` hands the merged mapping to
jsonargparse as a single config file, so the Lightning CLI, closed-loop evaluation and
``swarmcast reproduce`` all see the same recipe.

Paths (``docs/recipes.md``, "Paths"): every field named in :data:`PATH_FIELDS`, at any depth, is
resolved by :func:`resolve_paths` in the layer that wrote it, before the layers merge: a relative
path is relative to *that* recipe file (a field inherited through ``__base__`` to the base file),
``${cwd}/...`` is relative to the current folder, and an absolute path (or a URL) is kept. A
resolved path is written relative to the current folder when it lies inside it, else absolute.
Command-line values and dataclass defaults are not in a file: they stay relative to the current folder.

Example:
    >>> from swarmcast.core.recipes import deep_merge
    >>> deep_merge({"a": {"b": 1, "c": 2}}, {"a": {"c": 3}})
    {'a': {'b': 1, 'c': 3}}
    >>> deep_merge({"p": {"class_path": "A", "init_args": {"x": 1}}}, {"p": {"class_path": "B"}})
    {'p': {'class_path': 'B'}}
    >>> import os
    >>> here = os.path.join(os.getcwd(), "pkg", "recipes")
    >>> resolve_paths({"data": {"dataset": "../data/d"}, "output_dir": "${cwd}/runs/x"}, here)
    {'data': {'dataset': 'pkg/data/d'}, 'output_dir': 'runs/x'}
    >>> resolve_paths({"dataset": "/srv/d", "ckpt_path": "last"}, here)
    {'dataset': '/srv/d', 'ckpt_path': 'last'}
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from swarmcast.core.config import ConfigError, load_yaml

#: Keys of a recipe that are directives, not configuration.
DIRECTIVES = ("__base__", "__task__")

#: The recipe fields (at any depth) that hold a path: simulate ``output_dir`` and ``tracking.runs_dir``;
#: training ``data.dataset``, a ModelCheckpoint's ``dirpath``, ``model.init_from`` (a path or
#: ``{child: path}``), ``ckpt_path``, ``trainer.default_root_dir``, a logger's ``save_dir``;
#: closed-loop ``model.recipe|checkpoint|output_dir``; sweep ``dataset``, ``output_dir``, ``runs_dir``
#: and its cells', rows' and defaults' ``recipe`` and ``checkpoint``.
PATH_FIELDS = frozenset({"dataset", "output_dir", "runs_dir", "recipe", "dirpath", "checkpoint", "init_from",
                         "ckpt_path", "default_root_dir", "save_dir"})

#: The one placeholder a path may start with: the current working folder (outputs meant for where
#: the command runs, e.g. ``${cwd}/runs/checkpoints/tiny/vae``).
CWD = "${cwd}"

#: ``ckpt_path`` values Lightning reads as words, not paths.
_CKPT_WORDS = ("best", "last", "hpc", "registry")


def shown_path(target: str | Path) -> str:
    """``target`` relative to the current folder when it lies inside it, else absolute (normalised,
    symlinks kept)."""
    absolute = os.path.normpath(os.path.abspath(target))
    relative = os.path.relpath(absolute, os.getcwd())
    return absolute if relative == os.pardir or relative.startswith(os.pardir + os.sep) else relative


def resolve_path(value: str, folder: str | Path, where: str = "path") -> str:
    """One path field of a recipe in ``folder``: relative to ``folder``, ``${cwd}/...`` relative to the
    current folder, absolute paths and URLs (``scheme://``) unchanged."""
    if value == CWD or value.startswith(CWD + "/"):
        return shown_path(value[len(CWD):].lstrip("/") or ".")
    if "${" in value:
        raise ConfigError(f"{where}: {value!r}: the only placeholder a recipe path may hold is {CWD} at its start "
                          f"(the current folder), e.g. {CWD}/runs; see docs/recipes.md, Paths")
    if not value or "://" in value or os.path.isabs(value) or value.startswith("~"):
        return value
    return shown_path(os.path.join(folder, value))


def _map_paths(data: Any, change: Callable[[str, str], str], where: str = "") -> Any:
    """A copy of ``data`` with ``change(value, field)`` applied to every :data:`PATH_FIELDS` string
    (``init_from``'s ``{child: path}`` values too; ``ckpt_path``'s words such as ``last`` are kept;
    ``tags`` mappings are labels, never paths)."""
    if isinstance(data, list):
        return [_map_paths(v, change, f"{where}[{n}]") for n, v in enumerate(data)]
    if not isinstance(data, dict):
        return data
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{where}.{key}" if where else str(key)
        if key in PATH_FIELDS and isinstance(value, str):
            words = key == "ckpt_path" and (value in _CKPT_WORDS or value.startswith("registry:"))
            out[key] = value if words else change(value, name)
        elif key == "init_from" and isinstance(value, dict):
            out[key] = {k: change(v, f"{name}.{k}") if isinstance(v, str) else v for k, v in value.items()}
        elif key == "tags":
            out[key] = copy.deepcopy(value)
        else:
            out[key] = _map_paths(value, change, name)
    return out


def resolve_paths(data: Any, folder: str | Path) -> Any:
    """A copy of one recipe layer with every path field resolved by :func:`resolve_path` against
    ``folder`` (the folder of the file that wrote it)."""
    return _map_paths(data, lambda value, field: resolve_path(value, folder, field))


def portable_paths(data: Any) -> Any:
    """A resolved recipe made ready to be written to a file anywhere (``swarmcast reproduce``'s derived
    recipes): a path relative to the current folder becomes ``${cwd}/...``, so loading the file
    again names the same folders.

    >>> portable_paths({"data": {"dataset": "datasets/tiny"}, "output_dir": "/srv/x", "seed": 1})
    {'data': {'dataset': '${cwd}/datasets/tiny'}, 'output_dir': '/srv/x', 'seed': 1}
    """
    def change(value: str, field: str) -> str:
        if not value or "://" in value or os.path.isabs(value) or value.startswith(("~", CWD)):
            return value
        return f"{CWD}/{value}"
    return _map_paths(data, change)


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
    try:
        data = resolve_paths(data, path.parent)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    if base is not None:
        for base_path in _bases(base, path):
            below, base_task = _layers(base_path, [*chain, resolved])
            layers += below
            task = task or base_task
    layers.append(data)
    return layers, task


def resolve_recipe(path: str | Path) -> tuple[dict[str, Any], str | None]:
    """``(merged mapping, __task__ or None)`` of the recipe at ``path``, its paths resolved layer by layer
    (:func:`resolve_paths`; ``ConfigError`` if bad)."""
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
