"""One ``swarmcast fit`` per checkpoint folder: an exclusive lock held for the life of the process.

Two fits writing one ``ModelCheckpoint`` folder would both report ``best.ckpt`` while it holds only
one of them. :func:`lock_checkpoint_folder` takes an ``flock`` on ``<folder>/.swarmcast-fit.lock``
(the file holds the holder's pid) and keeps it until the process ends; the kernel releases it when the
process dies however it dies, so a lock file left by a dead process is simply taken over. A second
fit into a held folder is refused with a :class:`FolderBusy` naming the folder and the holder.

Example:
    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> lock_checkpoint_folder(folder) == lock_checkpoint_folder(folder)  # held once per process
    True
    >>> (folder / LOCK_NAME).read_text().strip() == str(os.getpid())
    True
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import os
from pathlib import Path

from swarmcast.core.config import ConfigError

LOCK_NAME = ".swarmcast-fit.lock"
_HELD: dict[Path, int] = {}  # folder -> open descriptor of its lock file (held until exit)


class FolderBusy(ConfigError):
    """Another live process holds the checkpoint folder."""


def _holder(path: Path) -> str:
    with contextlib.suppress(OSError):
        pid = path.read_text().strip()
        if pid.isdigit():
            return f"pid {pid}"
    return "another process"


RANK_VARIABLES = ("RANK", "LOCAL_RANK", "NODE_RANK", "SLURM_PROCID")  # set in the other ranks of a multi-process fit


def first_rank() -> bool:
    """Whether this process is rank 0 of its fit (the other ranks of one fit share its folder)."""
    return all(os.environ.get(name, "0") in ("", "0") for name in RANK_VARIABLES)


def lock_checkpoint_folder(folder: str | Path, where: str = "fit") -> Path:
    """Hold ``folder`` (created if needed) for this process; returns its lock file. Raises
    :class:`FolderBusy` if another live process holds it."""
    folder = Path(folder).resolve()
    if folder in _HELD:
        return folder / LOCK_NAME
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise FolderBusy(f"{where}: checkpoint folder {folder} is in use by another swarmcast fit "
                             f"({_holder(path)}); wait for it to end, or give this run another "
                             "ModelCheckpoint dirpath") from None
        try:  # the file we locked must still be the one at the path (a holder may have removed it)
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _HELD[folder] = fd
    return path


def release_checkpoint_folders() -> None:
    """Remove this process's lock files and release them (at exit; the kernel releases them anyway)."""
    for folder, fd in list(_HELD.items()):
        with contextlib.suppress(OSError):
            os.unlink(folder / LOCK_NAME)  # while still held: a waiting process then locks a new file
        with contextlib.suppress(OSError):
            os.close(fd)
        del _HELD[folder]


atexit.register(release_checkpoint_folders)
