"""``swarmcast plugins``: a plain text table of the installed plugins and whether they load.

Only the standard library and :mod:`swarmcast.core.registry` are imported here, so listing stays fast
and works when a heavy dependency (lightning, mlflow, torchrl) is broken; plugin classes are
imported only by :func:`list_plugins`, which has to try them to report their status.

Example:
    >>> from swarmcast.cli.plugins import format_plugin_table
    >>> from swarmcast.core.registry import PluginRecord
    >>> rec = PluginRecord("MyPredictor", "predictors", "m:MyPredictor", "swarmcast", "0.1.0", status="ok")
    >>> print(format_plugin_table([rec]))
    name         kind        distribution  version  status  error
    -----------  ----------  ------------  -------  ------  -----
    MyPredictor  predictors  swarmcast     0.1.0    ok
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Sequence

from swarmcast.core.registry import KINDS, Kind, PluginRecord, registry

COLUMNS: tuple[str, ...] = ("name", "kind", "distribution", "version", "status", "error")
_MISSING = "-"  # shown for metadata an entry point does not carry


def _row(record: PluginRecord) -> tuple[str, ...]:
    return (
        record.name,
        record.kind,
        record.distribution or _MISSING,
        record.version or _MISSING,
        record.status,
        record.error or "",
    )


def format_plugin_table(records: Iterable[PluginRecord]) -> str:
    """Records as an aligned text table; the error column is last so long messages do not
    push the other columns apart."""
    rows = [COLUMNS, *(_row(r) for r in records)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS))]
    rule = tuple("-" * w for w in widths)
    lines = [_join(row, widths) for row in (rows[0], rule, *rows[1:])]
    return "\n".join(lines)


def _join(cells: Sequence[str], widths: Sequence[int]) -> str:
    # The trailing column is not padded, and rstrip drops the gap left by an empty error cell.
    padded = [cell.ljust(width) for cell, width in zip(cells[:-1], widths[:-1], strict=True)]
    return "  ".join([*padded, cells[-1]]).rstrip()


#: Exit status of ``swarmcast plugins list`` and ``python -m swarmcast.cli.plugins`` when a listed plugin
#: is broken (status ``error``): the table is still printed whole, so CI can gate on it.
BROKEN_STATUS = 1
EXIT_HELP = f"Exit status {BROKEN_STATUS} if any listed plugin is broken (status error), else 0."


def _records(kinds: Iterable[Kind] | None) -> list[PluginRecord]:
    records: list[PluginRecord] = []
    for kind in kinds if kinds is not None else KINDS:
        # The table shows each error; a PluginLoadWarning per broken plugin would only repeat it.
        records.extend(registry(kind).load_all(warn=False))
    return records


def list_plugins(kinds: Iterable[Kind] | None = None) -> str:
    """Load every plugin of ``kinds`` (default: all) and return the table of their status."""
    return format_plugin_table(_records(kinds))


def print_plugins(kinds: Iterable[Kind] | None = None) -> int:
    """Print the table of ``kinds``; the exit status (:data:`BROKEN_STATUS` if any is broken, else 0)."""
    records = _records(kinds)
    print(format_plugin_table(records))
    return BROKEN_STATUS if any(r.status == "error" for r in records) else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Print the plugin table; the exit status of :func:`print_plugins` (useful in CI)."""
    parser = argparse.ArgumentParser(prog="swarmcast plugins", description=__doc__.splitlines()[0],
                                     epilog=EXIT_HELP)
    parser.add_argument("--kind", action="append", choices=KINDS, help="only this kind (repeatable)")
    args = parser.parse_args(argv)
    return print_plugins(args.kind)


if __name__ == "__main__":
    sys.exit(main())
