"""Plugin preflight: before a command sets up any data, every plugin class its recipes will build
(predictors and the predictors nested in them, channels, controllers: every ``class_path`` that names
one) is checked against its written contract, so a plugin problem is one line, exit status 2, in
seconds, and no tracked run is opened.

Two levels of check, both run once per plugin and cached:

- the class's contract (:func:`swarmcast.core.contracts.contract_problems`: missing methods such as a
  message predictor's ``decode``, declared keys that are not keys), run on every class;
- the checks a command passes in ``built_checks`` per kind (the commands pass
  :func:`swarmcast.testing.check_channel` for channels: a channel built from its recipe's ``init_args``
  must give a scenario the same outputs whatever shares its two-scenario batch and whatever the global
  torch RNG holds); an ``AssertionError`` there is the contract problem.

The cache is one JSON file, ``preflight.json`` in ``$SWARMCAST_CACHE_DIR`` (default
``$XDG_CACHE_HOME/swarmcast``, i.e. ``~/.cache/swarmcast``). A pass is keyed by the class's import path,
its distribution's version and the sha256 of the source files of the class and its bases in the same
package (plus the ``init_args`` for a built check), so editing or upgrading a plugin checks it again.
The file is replaced atomically; an unreadable or corrupt one is ignored and rewritten; failures are
never cached.

Example:
    >>> import tempfile
    >>> from swarmcast.core.preflight import plugin_uses, preflight
    >>> recipe = {"model": {"predictor": {"class_path": "swarmcast.core.contracts.Predictor"}},
    ...           "trainer": {"logger": {"class_path": "lightning.pytorch.loggers.CSVLogger"}}}
    >>> [(kind, cls.__name__, where) for kind, cls, _, where in plugin_uses(recipe)]
    [('predictors', 'Predictor', 'model.predictor')]
    >>> preflight(recipe, where="recipe.yaml", cache=Path(tempfile.mkdtemp()) / "preflight.json")
"""

from __future__ import annotations

import hashlib
import importlib.metadata as metadata
import inspect
import json
import os
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from swarmcast.core.config import ConfigError
from swarmcast.core.contracts import Channel, Controller, Predictor, contract_problems
from swarmcast.core.files import atomic_write_text
from swarmcast.core.recipes import resolve_recipe
from swarmcast.core.registry import KINDS, Kind, PluginError, check_spec, registry

#: ``check(cls, init_args)``: raises ``AssertionError`` naming the rule the built plugin breaks.
BuiltCheck = Callable[[type, dict[str, Any]], None]
PluginUse = tuple[Kind, type, dict[str, Any], str]  # (kind, class, init_args, where in the recipe)
CACHE_FORMAT = 1
_BASES: tuple[tuple[type, Kind], ...] = ((Predictor, "predictors"), (Controller, "controllers"),
                                         (Channel, "channels"))


def cache_path() -> Path:
    """``$SWARMCAST_CACHE_DIR/preflight.json`` (default ``$XDG_CACHE_HOME/swarmcast``, ``~/.cache/swarmcast``)."""
    folder = os.environ.get("SWARMCAST_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "swarmcast")
    return Path(folder) / "preflight.json"


def _plugin_class(class_path: Any) -> tuple[Kind, type] | None:
    """The plugin kind and class a ``class_path`` names, or None for anything else (a logger, a callback,
    a path that does not import: its builder reports that). A broken registered plugin is a PluginError."""
    if isinstance(class_path, str) and "." not in class_path and ":" not in class_path:
        kind = next((k for k in KINDS if class_path in registry(k)), None)
        if kind is None:
            return None
        cls: Any = registry(kind).get(class_path)
    elif isinstance(class_path, str):
        try:
            cls = check_spec({"class_path": class_path}, None)  # a dotted path: imported, no base asked
        except PluginError:
            return None
    else:
        cls = class_path
    if not isinstance(cls, type):
        return None
    return next(((kind, cls) for base, kind in _BASES if issubclass(cls, base)), None)


def plugin_uses(config: Any, where: str = "", folder: Path | None = None) -> Iterator[PluginUse]:
    """Every plugin a recipe (a mapping, a jsonargparse Namespace, lists of them) names, nested specs and
    the training recipes a sweep's cells point to (``*.yaml`` values, beside ``folder`` or the cwd) included."""
    seen: set[Path] = set()

    def walk(node: Any, at: str, base: Path | None) -> Iterator[PluginUse]:
        if hasattr(node, "as_dict") and not isinstance(node, dict):
            node = node.as_dict()
        if isinstance(node, dict):
            if "class_path" in node:
                try:
                    found = _plugin_class(node["class_path"])
                except PluginError as err:
                    raise PluginError(f"{at}.class_path: {err}") from err
                if found is not None:
                    yield found[0], found[1], dict(node.get("init_args") or {}), at
            for key, value in node.items():
                yield from walk(value, f"{at}.{key}" if at and not at.endswith(" ") else f"{at}{key}", base)
        elif isinstance(node, list | tuple):
            for n, value in enumerate(node):
                yield from walk(value, f"{at}[{n}]", base)
        elif isinstance(node, str) and node.endswith((".yaml", ".yml")):
            path = Path(node) if Path(node).is_file() or base is None else base / node
            if path.is_file() and path.resolve() not in seen:
                seen.add(path.resolve())
                try:
                    recipe = resolve_recipe(path)[0]
                except ConfigError:
                    return  # not a recipe, or a broken one: whoever reads it reports that
                yield from walk(recipe, f"{node}: ", path.parent)

    yield from walk(config, where, folder)


def _version(cls: type) -> str:
    value = f"{cls.__module__}:{cls.__qualname__}"
    for kind in KINDS:
        for record in registry(kind).records():
            if record.value == value:
                return f"{record.distribution}=={record.version}"
    top = cls.__module__.split(".")[0]
    dists = metadata.packages_distributions().get(top, [])
    return ", ".join(f"{d}=={metadata.version(d)}" for d in sorted(dists)) or "unversioned"


def cache_key(cls: type, init_args: Mapping[str, Any] | None = None) -> str | None:
    """``path|version|source sha256`` (``|args sha256`` for a built check); None if the source is unknown."""
    digest = hashlib.sha256()
    top = cls.__module__.split(".")[0]
    try:
        for klass in cls.__mro__:
            if klass.__module__.split(".")[0] == top:
                digest.update(Path(inspect.getsourcefile(klass) or "").read_bytes())
    except (OSError, TypeError):
        return None  # a class typed into a session: checked every time
    key = f"{cls.__module__}.{cls.__qualname__}|{_version(cls)}|{digest.hexdigest()}"
    if init_args is None:
        return key
    return f"{key}|{hashlib.sha256(json.dumps(init_args, sort_keys=True, default=repr).encode()).hexdigest()}"


def _read_cache(path: Path) -> dict[str, str]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}  # absent, unreadable or corrupt: checked again and rewritten
    passed = data.get("passed") if isinstance(data, dict) and data.get("format") == CACHE_FORMAT else None
    return {k: v for k, v in passed.items() if isinstance(v, str)} if isinstance(passed, dict) else {}


def _problem(kind: Kind, cls: type, where: str, problem: str) -> PluginError:
    line = " ".join(problem.split())
    return PluginError(f"{where}: {kind[:-1]} plugin {cls.__name__} ({_version(cls)}) breaks its contract: {line}")


def _check(use: PluginUse, passed: dict[str, str], built_checks: Mapping[str, BuiltCheck], where: str) -> None:
    kind, cls, init_args, at = use
    at = f"{where}: {at}" if at else where
    key = cache_key(cls)
    if key is None or key not in passed:
        problems = contract_problems(cls)
        if problems:
            raise _problem(kind, cls, at, "; ".join(problems))
        if key is not None:
            passed[key] = "contract"
    check = built_checks.get(kind)
    built_key = cache_key(cls, init_args)
    if check is None or (built_key is not None and built_key in passed):
        return
    try:
        check(cls, init_args)
    except AssertionError as err:
        raise _problem(kind, cls, at, str(err)) from err
    if built_key is not None:
        passed[built_key] = "built"


def preflight(*recipes: Any, where: str | None = None, built_checks: Mapping[str, BuiltCheck] | None = None,
              cache: Path | None = None) -> None:
    """Check every plugin the ``recipes`` (paths of recipe files, or parsed configs) will build; raise one
    :class:`PluginError` (``where``: what names the recipe in the message) for the first that breaks its contract."""
    cache = cache or cache_path()
    known = _read_cache(cache)
    passed = dict(known)
    try:
        for recipe in recipes:
            if isinstance(recipe, str | os.PathLike):
                path = Path(recipe)
                config, origin, folder = resolve_recipe(path)[0], where or str(path), path.parent
            else:
                config, origin, folder = recipe, where or "config", None
            for use in plugin_uses(config, folder=folder):
                _check(use, passed, built_checks or {}, origin)
    finally:
        if passed != known:
            try:
                atomic_write_text(cache, json.dumps({"format": CACHE_FORMAT, "passed": passed}, indent=1))
            except OSError:
                pass  # a read-only cache folder: the checks run again next time
