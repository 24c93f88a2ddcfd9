"""What code computed a result: a digest of the framework's and first-party plugins' sources.

Caches that skip work (a trained row's ``recipe.json`` stamp, a closed-loop cell's hash) include
:func:`code_fingerprint`, so a result computed by other code is recomputed instead of silently
reused. The digest covers:

- every ``*.py`` file of the ``swarmcast`` and ``swarmcast_plugins`` packages but those that cannot
  change a result (:data:`NOT_RESULT_CODE`: command line, tracking store, stop handling, output,
  checkpoint writing, table formatting): its path and its syntax tree without docstrings (so editing
  a comment, a docstring or a docstring example does not invalidate results; any change to what
  computes them does),
- ``dist==version`` of every distribution that registers a plugin (third-party code changes are
  seen through its version), and the versions of torch, tensordict and torchrl.

Docs, tests and recipes are not code here (recipes are hashed by content where they are used).
A dataset records the fingerprint in its manifest but is not rebuilt when it differs (simulating
can take hours); ``swarmcast reproduce`` names the difference in one line.

Example:
    >>> from swarmcast.core.fingerprint import code_fingerprint
    >>> digest = code_fingerprint()
    >>> len(digest), digest == code_fingerprint()
    (16, True)
"""

from __future__ import annotations

import ast
import functools
import hashlib
from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from swarmcast.core.registry import plugin_versions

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


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """16 hex digits identifying the code in this process (stable across processes and machines)."""

    digest = hashlib.sha256()
    for package in SOURCE_PACKAGES:
        root = Path(import_module(package).__file__ or "").parent
        for path in sorted(root.rglob("*.py")):
            name = f"{package}/{path.relative_to(root).as_posix()}"
            if name.startswith(NOT_RESULT_CODE):
                continue
            digest.update(f"{name}\0".encode())
            digest.update(_code_of(path.read_text(encoding="utf-8")).encode())
    for name in LIBRARIES:
        try:
            digest.update(f"{name}=={version(name)}\0".encode())
        except PackageNotFoundError:
            digest.update(f"{name}==none\0".encode())
    for name, pin in plugin_versions().items():
        digest.update(f"{name}:{pin}\0".encode())
    return digest.hexdigest()[:16]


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
