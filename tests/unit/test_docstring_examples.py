"""Every docstring example of ``swarmcast`` (``framework/``) and ``swarmcast_plugins`` (``plugins/``)
runs, imported by its import name.

pytest's ``--doctest-modules`` derives a module's name from its folder, which would import
``framework/qp/solve.py`` a second time as ``framework.qp.solve`` beside the installed
``swarmcast.qp.solve``. This file runs the same examples through :mod:`doctest` on the modules the
installed packages map to, so bare ``pytest`` runs them too (one test per module).
"""

from __future__ import annotations

import doctest
import importlib
import io
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGE_DIRS = {"swarmcast": REPO / "framework", "swarmcast_plugins": REPO / "plugins"}
#: pytest's default for doctests (``doctest_optionflags``), kept so the examples read the same.
OPTIONS = doctest.ELLIPSIS


def _module_names() -> list[str]:
    names = []
    for package, folder in PACKAGE_DIRS.items():
        for path in sorted(folder.rglob("*.py")):
            if path.name == "__main__.py":  # running it is the program, not an example (pytest skips it too)
                continue
            rel = path.relative_to(folder).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            names.append(".".join((package, *parts)))
    return names


MODULES = _module_names()


def test_the_examples_are_read_from_the_installed_folders():
    import swarmcast
    import swarmcast_plugins

    assert Path(swarmcast.__file__).parent == PACKAGE_DIRS["swarmcast"]
    assert Path(swarmcast_plugins.__file__).parent == PACKAGE_DIRS["swarmcast_plugins"]
    assert len(MODULES) > 60


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str):
    module = importlib.import_module(name)
    examples = [test for test in doctest.DocTestFinder().find(module, name) if test.examples]
    report = io.StringIO()
    runner = doctest.DocTestRunner(optionflags=OPTIONS)
    for test in examples:
        runner.run(test, out=report.write)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} examples failed\n{report.getvalue()}"
