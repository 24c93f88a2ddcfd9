"""Files written whole or not at all: a temporary sibling, then one atomic rename.

Every file swarmcast writes for a user (manifests, stamps, summaries, tables, reports, plots) goes
through these helpers, so a kill at any moment leaves either the old file or the new one, never a
half-written one. The temporary name starts with a dot and carries the process id, so two
processes writing the same file never share a temporary, and the last rename wins.

Example:
    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> _ = atomic_write_text(folder / "summary.json", '{"ok": true}')
    >>> (folder / "summary.json").read_text()
    '{"ok": true}'
    >>> sorted(p.name for p in folder.iterdir())  # no temporary left behind
    ['summary.json']
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import io
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch


def process_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (another user's counts as alive).

    >>> process_alive(os.getpid())
    True
    """
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def temporary_sibling(path: str | Path) -> Path:
    """A hidden name next to ``path`` with the same suffix (so writers that infer the format from
    it, like ``savefig``, still do): ``dir/.name.tmp<pid>.ext``."""
    path = Path(path)
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


@contextlib.contextmanager
def atomic_target(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path`` in one rename, on an
    exception it is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_sibling(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    with atomic_target(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def atomic_save_figure(figure: Any, path: str | Path, **savefig_kwargs: Any) -> Path:
    """``figure.savefig(path, **savefig_kwargs)`` atomically; returns ``path``."""
    with atomic_target(path) as tmp:
        figure.savefig(tmp, **savefig_kwargs)
    return Path(path)


def atomic_torch_save(obj: Any, path: str | Path, durable: bool = False) -> Path:
    """``torch.save(obj, path)`` atomically; returns ``path``. ``durable``: the new bytes are flushed
    to disk (``fsync``) before the rename, so a full disk fails the write instead of the rename
    and a crash right after it cannot leave an empty file under the old name (checkpoints)."""

    if not durable:
        with atomic_target(path) as tmp:
            torch.save(obj, tmp)
        return Path(path)
    buffer = io.BytesIO()  # serialised first: a full disk is then the OSError (ENOSPC) of a plain write
    torch.save(obj, buffer)
    with atomic_target(path) as tmp, open(tmp, "wb") as handle:
        handle.write(buffer.getbuffer())
        handle.flush()
        os.fsync(handle.fileno())
    return Path(path)


def set_aside(path: str | Path, tag: str = "damaged") -> Path:
    """Rename ``path`` (a file or folder) to ``<name>.<tag>-<UTC time>`` beside it, never deleting
    anything (a second one in the same second gets ``-1``, ``-2``, ...); returns the new path.

    >>> import tempfile
    >>> folder = Path(tempfile.mkdtemp()) / "checkpoints"
    >>> folder.mkdir()
    >>> moved = set_aside(folder, "bak")
    >>> moved.name.startswith("checkpoints.bak-"), folder.exists(), moved.is_dir()
    (True, False, True)
    """

    path = Path(path)
    when = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S")
    target = path.with_name(f"{path.name}.{tag}-{when}")
    n = 1
    while target.exists():
        target, n = path.with_name(f"{path.name}.{tag}-{when}-{n}"), n + 1
    path.rename(target)
    return target


def folder_digest(folder: str | Path, exclude: tuple[str, ...] = ()) -> str:
    """sha256 over every file below ``folder`` (relative name and bytes, in sorted order), except the
    names in ``exclude``: two folders have the same digest iff they hold the same files.

    Example:
        >>> import tempfile, pathlib
        >>> a = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (a / "x.bin").write_bytes(b"123")
        >>> before = folder_digest(a)
        >>> _ = (a / "x.bin").write_bytes(b"12")  # truncated
        >>> folder_digest(a) == before
        False
    """
    folder = Path(folder)
    digest = hashlib.sha256()
    for file in sorted(p for p in folder.rglob("*") if p.is_file() and p.name not in exclude):
        digest.update(file.relative_to(folder).as_posix().encode() + b"\0")
        with open(file, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
        digest.update(b"\0")
    return digest.hexdigest()
