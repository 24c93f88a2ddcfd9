"""The sweep records the tables read: ``<runs_dir>/sweeps.jsonl`` (one line per finished sweep, written by
:func:`swarmcast.experiments.sweeps.write_record`) and the record files its lines point to.

A record file that exists but does not parse (truncated, hand-edited, not JSON), or an index line that
does not, is *damaged*, not "never run": :func:`read_index` returns it beside the good records, named by
its file (and line), so ``swarmcast tables`` can say so; a record whose sweep has nothing readable left
raises :class:`RecordError` (one line, exit 2). A record file that is gone is *missing* and only noted.

Example:
    >>> import json, tempfile
    >>> from pathlib import Path
    >>> runs = Path(tempfile.mkdtemp())
    >>> record = runs / "record.json"
    >>> _ = record.write_text('{"sweep": "s", "cel')  # cut short
    >>> _ = (runs / "sweeps.jsonl").write_text(json.dumps({"sweep": "s", "record": str(record)}) + "\\n")
    >>> good, bad = read_index(runs)
    >>> good, bad[0].describe().startswith(f"{record} is damaged (invalid JSON")
    ([], True)
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from swarmcast.core.config import ConfigError

RECORD_INDEX = "sweeps.jsonl"


class RecordError(ConfigError):
    """A sweep's only records are damaged: the message names each file; rerun the sweep to rewrite them."""


@dataclasses.dataclass
class Unreadable:
    """An index line or record file the tables could not read."""

    path: str
    why: str
    sweep: str | None = None  # None: a damaged index line (its sweep is unknown)
    preset: str | None = None
    missing: bool = False

    def describe(self) -> str:
        return f"{self.path} is {'missing' if self.missing else 'damaged'} ({self.why})"


def _why(err: Exception) -> str:
    if isinstance(err, json.JSONDecodeError):
        return f"invalid JSON: {err.msg} at line {err.lineno} column {err.colno}"
    return " ".join(f"{type(err).__name__}: {err}".split())


def read_index(runs_dir: str | Path) -> tuple[list[dict[str, Any]], list[Unreadable]]:
    """``(every readable finished record, latest last; every damaged or missing one)``."""
    index = Path(runs_dir) / RECORD_INDEX
    if not index.is_file():
        return [], []
    records, unreadable = [], []
    for n, line in enumerate(index.read_text(errors="replace").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
            path = Path(entry["record"])
        except (ValueError, KeyError, TypeError) as err:
            unreadable.append(Unreadable(f"{index} line {n}", _why(err)))
            continue
        sweep, preset = entry.get("sweep"), entry.get("preset")
        try:
            record = json.loads(path.read_text())
            if not isinstance(record, dict) or not isinstance(record.get("cells"), list):
                raise ValueError("not a sweep record: no list of cells")
        except FileNotFoundError:
            unreadable.append(Unreadable(str(path), "its sweep's output folder was moved or deleted", sweep, preset,
                                         missing=True))
            continue
        except (ValueError, OSError) as err:
            unreadable.append(Unreadable(str(path), _why(err), sweep, preset))
            continue
        record["_path"] = str(path)
        records.append(record)
    return records, unreadable


def load_records(runs_dir: str | Path) -> list[dict[str, Any]]:
    """Every readable finished sweep record indexed in ``<runs_dir>/sweeps.jsonl`` (latest last)."""
    return read_index(runs_dir)[0]


def unreadable_records(runs_dir: str | Path, preset: str | None, sweeps: list[str] | None) -> list[Unreadable]:
    """The damaged or missing records of ``sweeps`` (all when None) of ``preset``, and damaged index lines."""
    return [u for u in read_index(runs_dir)[1] if u.sweep is None or (
        (sweeps is None or u.sweep in sweeps) and (preset is None or u.preset in (None, preset)))]


def unreadable_notes(runs_dir: str | Path, preset: str | None, sweeps: list[str] | None) -> list[str]:
    """One ``Not read: ...`` line per damaged or missing record (for the tables' header)."""
    return [f"Not read: {u.describe()}" for u in unreadable_records(runs_dir, preset, sweeps)]


def refuse_if_damaged(runs_dir: str | Path, preset: str | None, sweeps: list[str] | None, what: str) -> None:
    """:class:`RecordError` if ``what`` (e.g. ``sweep 'table1'``) has no readable record but damaged ones."""
    damaged = [u for u in unreadable_records(runs_dir, preset, sweeps) if not u.missing]
    if damaged:
        raise RecordError(f"no readable record of {what}: {'; '.join(u.describe() for u in damaged)}; rerun the "
                          "sweep (`swarmcast sweep --config ...`) to write it again")
