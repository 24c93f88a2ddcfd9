"""The embedded MLflow store shared by concurrent processes: its schema is created once under a file
lock, experiments are created race-free, and runs whose process died are marked ``KILLED``.

MLflow creates (migrates) a fresh sqlite store's schema in the first process that opens it; two
processes doing so at once break each other's migrations (``alembic ... 0 found``), and two creating
the same experiment collide on its name. :func:`prepare_store` does both steps under an exclusive
``flock`` on ``<store>.lock`` next to the database, so any number of ``fit``/``sweep``/``simulate``
processes may start together on one ``runs/`` folder.

A run killed with SIGKILL (or by the OOM killer) cannot mark itself; every run we open carries the
host and process id (:func:`process_tags`), and opening a run in an experiment marks that
experiment's ``RUNNING`` runs of this host whose process is gone as ``KILLED``
(:func:`reap_orphans`).

Example:
    >>> from swarmcast.core.store import sqlite_path, process_tags
    >>> sqlite_path("sqlite:////tmp/runs/mlflow.db").as_posix()
    '/tmp/runs/mlflow.db'
    >>> sqlite_path("http://localhost:5000") is None
    True
    >>> sorted(process_tags())
    ['swarmcast.host', 'swarmcast.pid']
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mlflow

HOST_TAG = "swarmcast.host"
PID_TAG = "swarmcast.pid"
_READY: set[str] = set()  # stores whose schema this process has already checked


def sqlite_path(uri: str) -> Path | None:
    """The database file of an embedded ``sqlite:///`` store URI, ``None`` for any other store."""
    prefix = "sqlite:///"
    return Path(uri[len(prefix):]) if uri.startswith(prefix) else None


def process_tags() -> dict[str, str]:
    """The tags that let a later process tell whether a ``RUNNING`` run's process is still alive."""
    return {HOST_TAG: socket.gethostname(), PID_TAG: str(os.getpid())}


@contextlib.contextmanager
def store_lock(uri: str) -> Iterator[None]:
    """An exclusive lock on an embedded store (a no-op for a server store)."""
    path = sqlite_path(uri)
    if path is None:
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def prepare_store(uri: str, experiment: str | None = None, artifact_location: str | None = None) -> str | None:
    """Create the store's schema (once per process) and ``experiment`` if missing, under the store
    lock; returns the experiment id (``None`` without ``experiment``)."""

    if uri in _READY and experiment is None:
        return None
    with store_lock(uri):
        client = mlflow.tracking.MlflowClient(uri)  # opening the store creates or migrates its schema
        client.search_experiments(max_results=1)
        _READY.add(uri)
        if experiment is None:
            return None
        found = client.get_experiment_by_name(experiment)
        if found is not None:
            return found.experiment_id
        return client.create_experiment(experiment, artifact_location=artifact_location)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def reap_orphans(uri: str, experiment_id: str, keep: str | None = None) -> list[str]:
    """Mark as ``KILLED`` the ``RUNNING`` runs of ``experiment_id`` opened on this host by a process
    that no longer exists (all but ``keep``); returns their run ids."""

    client = mlflow.tracking.MlflowClient(uri)
    host = socket.gethostname()
    reaped = []
    runs: list[Any] = client.search_runs([experiment_id], filter_string="attributes.status = 'RUNNING'",
                                         max_results=1000)
    for run in runs:
        tags = run.data.tags
        pid = tags.get(PID_TAG, "")
        if run.info.run_id == keep or tags.get(HOST_TAG) != host or not pid.isdigit() or _alive(int(pid)):
            continue
        client.set_terminated(run.info.run_id, "KILLED")
        reaped.append(run.info.run_id)
    return reaped
