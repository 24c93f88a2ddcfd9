"""What code computed a result: a digest of the framework's, first-party and used plugins' sources.

Caches that skip work (a trained row's ``recipe.json`` stamp, a closed-loop cell's hash) include
:func:`code_fingerprint`, so a result computed by other code is recomputed instead of silently
reused. The digest covers:

- every ``*.py`` file of the ``swarmcast`` and ``swarmcast_plugins`` packages but those that cannot
  change a result (:data:`NOT_RESULT_CODE`: command line, tracking store, stop handling, output,
  checkpoint writing, table formatting): its path and its syntax tree without docstrings (so editing
  a comment, a docstring or a docstring example does not invalidate results; any change to what
  computes them does),
- the versions of torch, tensordict and torchrl,
- for each plugin a result uses that is not first-party (``code_fingerprint(plugins)``: its class
  or its ``class_path``, a short name or a dotted path): its top-level package's source, hashed the
  same way, and ``dist==version`` of the distributions that ship it. Installing, upgrading or
  editing a plugin a result does not use leaves the result valid; editing one it uses (even a class
  reached only through a dotted ``class_path``) does not.

Docs, tests and recipes are not code here (recipes are hashed by content where they are used).
A dataset records the fingerprint in its manifest but is not rebuilt when it differs (simulating
can take hours); ``swarmcast reproduce`` names the difference in one line.

Example:
    >>> from swarmcast.core.fingerprint import code_fingerprint
    >>> digest = code_fingerprint()
    >>> len(digest), digest == code_fingerprint(), digest == code_fingerprint([None])
    (16, True, True)
"""

from __future__ import annotations

import ast
import functools
import hashlib
from collections.abc import Iterable
from importlib import import_module
from importlib.metadata import PackageNotFoundError, packages_distributions, version
from importlib.util import find_spec
from pathlib import Path
from typing import Any

from swarmcast.core.registry import KINDS, registry

#: Packages whose source files are hashed byte for byte.
SOURCE_PACKAGES = ("swarmcast", "swarmcast_plugins")
#: Modules that cannot change a number they do not print: the command line, the tracking store and
#: its retries, stop handling, console output, checkpoint file writing and the table/frontier
#: formatting (a table is rebuilt from stored records on every call). Editing them keeps every cached
#: dataset, trained row and closed-loop cell valid. Paths relative to their package.
NOT_RESULT_CODE = ("swarmcast/cli/", "swarmcast/core/store.py", "swarmcast/core/tracking.py",
                   "swarmcast/core/signals.py", "swarmcast/core/output.py", "swarmcast/train/checkpoint_io.py",
                   "swarmcast/experiments/tables.py", "swarmcast/experiments/frontier.py",
                   "swarmcast/experiments/stats.py", "swarmcast/experiments/claims.py")
#: Libraries whose version is part of the digest (numbers may change with them).
LIBRARIES = ("torch", "tensordict", "torchrl")


def code_fingerprint(plugins: Iterable[type | str | None] = ()) -> str:
    """16 hex digits identifying the code a result depends on (stable across processes and machines).

    ``plugins``: the plugin classes (or their ``class_path``: a short plugin name or a dotted path;
    ``None``, a role's default, adds nothing) a result is computed with. The framework and the
    first-party plugins are always covered; each other plugin adds its top-level package's source
    and its ``dist==version``, so installing a distribution a result does not use leaves it valid.
    """
    return _fingerprint(tuple(sorted({top for plugin in plugins for top in _top_levels(plugin)})))


@functools.cache
def _framework_digest() -> Any:
    """The running digest of the framework's and first-party plugins' sources and the libraries'
    versions: hashed once per process, copied for each set of other plugins."""
    digest = hashlib.sha256()
    for package in SOURCE_PACKAGES:
        root = Path(import_module(package).__file__ or "").parent
        _hash_tree(digest, package, root, skip=NOT_RESULT_CODE)
    for name in LIBRARIES:
        try:
            digest.update(f"{name}=={version(name)}\0".encode())
        except PackageNotFoundError:
            digest.update(f"{name}==none\0".encode())
    return digest


@functools.lru_cache(maxsize=64)
def _fingerprint(tops: tuple[str, ...]) -> str:
    digest = _framework_digest().copy()
    for top in tops:
        digest.update(f"plugin:{top}\0{_package_digest(top)}\0".encode())
    return digest.hexdigest()[:16]


def _clear() -> None:
    """Forget every cached digest (after editing sources in a test, or installing a distribution)."""
    _fingerprint.cache_clear()
    _framework_digest.cache_clear()
    _package_digest.cache_clear()
    _distributions.cache_clear()


code_fingerprint.cache_clear = _clear  # type: ignore[attr-defined]


def _top_levels(plugin: type | str | None) -> list[str]:
    """The top-level packages whose code ``plugin`` runs (none for the framework's own)."""
    if plugin is None or plugin == "":
        return []
    if isinstance(plugin, type):
        names = [plugin.__module__]
    elif "." in plugin or ":" in plugin:
        names = [plugin.replace(":", ".")]
    else:  # a short plugin name: the modules its entry points name (read from metadata, not imported)
        names = [record.value.replace(":", ".") for kind in KINDS for record in registry(kind).records()
                 if record.name == plugin]
    tops = {name.split(".")[0] for name in names}
    return sorted(tops - set(SOURCE_PACKAGES))


@functools.cache
def _package_digest(top: str) -> str:
    """The source of the top-level package (or module) ``top`` and its distributions' versions."""
    digest = hashlib.sha256()
    try:
        spec = find_spec(top)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.submodule_search_locations:
        for location in sorted(spec.submodule_search_locations):
            _hash_tree(digest, top, Path(location))
    elif spec is not None and spec.origin and spec.origin.endswith(".py"):
        digest.update(_code_of(Path(spec.origin).read_text(encoding="utf-8")).encode())
    else:  # __main__, a built-in or an unimportable name: only its name (and version below)
        digest.update(f"{top}: no source\0".encode())
    for dist in _distributions().get(top, []):
        try:
            digest.update(f"{dist}=={version(dist)}\0".encode())
        except PackageNotFoundError:
            pass
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def _distributions() -> dict[str, list[str]]:
    return {top: sorted(set(dists)) for top, dists in packages_distributions().items()}


def _hash_tree(digest: Any, package: str, root: Path, skip: tuple[str, ...] = ()) -> None:
    for path in sorted(root.rglob("*.py")):
        name = f"{package}/{path.relative_to(root).as_posix()}"
        if name.startswith(skip):
            continue
        digest.update(f"{name}\0".encode())
        try:
            digest.update(_code_of(path.read_text(encoding="utf-8")).encode())
        except (SyntaxError, UnicodeDecodeError, OSError) as exc:  # still a digest of what is there
            raw = path.read_bytes().hex() if path.is_file() else ""
            digest.update(f"unparsed {type(exc).__name__}: {raw}".encode())


def _code_of(source: str) -> str:
    """The syntax tree of ``source`` without docstrings or comments, as text (positions dropped)."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False)
