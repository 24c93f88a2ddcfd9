"""The embedded MLflow store shared by concurrent processes: its schema is created once under a file
lock, experiments are created race-free, and runs whose process died are marked ``KILLED``.

MLflow creates (migrates) a fresh sqlite store's schema in the first process that opens it; two
processes doing so at once break each other's migrations (``alembic ... 0 found``), and two creating
the same experiment collide on its name. :func:`prepare_store` does both steps under an exclusive
``flock`` on ``<store>.lock`` next to the database, so any number of ``fit``/``sweep``/``simulate``
processes may start together on one ``runs/`` folder.

Several processes write one sqlite file, so a write can meet ``database is locked``. The store is
switched to write-ahead logging (readers never block a writer, and a reader an interrupted process
left open cannot hold a writer off), every connection waits up to :data:`BUSY_TIMEOUT_S` for the
lock, and the run lifecycle writes (create, tag, terminate, reopen, log) and the reads around them
go through :class:`StoreClient`, which retries a locked call with backoff (:func:`retry_locked`)
instead of failing the command. sqlite's lock is not fair: a process the CPU runs slowly can wait
many busy timeouts while others write in a loop, hence a retry budget of several of them.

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
import logging
import os
import random
import socket
import sqlite3
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import mlflow
import sqlalchemy

from swarmcast.core.files import process_alive
from swarmcast.core.signals import was_interrupted

HOST_TAG = "swarmcast.host"
PID_TAG = "swarmcast.pid"
BUSY_TIMEOUT_S = 60.0  # how long one sqlite statement waits for another process's lock
RETRY_ENV = "SWARMCAST_STORE_RETRY_S"  # how long a locked lifecycle write is retried (default 180 s)
STOP_RETRY_S = 10.0  # the retry budget while a stop unwinds
LOCKED = ("database is locked", "database table is locked")
_READY: set[str] = set()  # stores whose schema this process has already checked
T = TypeVar("T")


def is_locked(error: BaseException | None) -> bool:
    """Whether ``error`` (or any error it was raised from) is sqlite's ``database is locked``.

    >>> is_locked(RuntimeError("x")), is_locked(sqlite3.OperationalError("database is locked"))
    (False, True)
    """
    seen: set[int] = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if any(text in str(error) for text in LOCKED):
            return True
        error = error.__cause__ or error.__context__
    return False


def retry_budget() -> float:
    """Seconds a locked lifecycle write is retried: ``SWARMCAST_STORE_RETRY_S``, else 180; at most
    :data:`STOP_RETRY_S` while a Ctrl-C or SIGTERM unwinds (its runs are reaped by the next process
    if the store still refuses, so a stop never waits minutes)."""
    try:
        budget = max(0.0, float(os.environ.get(RETRY_ENV, "180")))
    except ValueError:
        budget = 180.0
    if was_interrupted(sys.exc_info()[1]):  # called while a stop unwinds: the stop goes first
        return min(budget, STOP_RETRY_S)
    return budget


def retry_locked(write: Callable[..., T], *args: Any, budget_s: float | None = None, **kwargs: Any) -> T:
    """``write(*args, **kwargs)``, retried while the store is locked by another process (exponential
    backoff with jitter from 50 ms to 2 s, for at most ``budget_s``, default :func:`retry_budget`);
    any other error, or a lock that outlasts the budget, is raised.

    >>> calls = []
    >>> def flaky():
    ...     calls.append(1)
    ...     if len(calls) < 3:
    ...         raise sqlite3.OperationalError("database is locked")
    ...     return "written"
    >>> retry_locked(flaky), len(calls)
    ('written', 3)
    """
    deadline = time.monotonic() + (retry_budget() if budget_s is None else budget_s)
    delay = 0.05
    while True:
        try:
            return write(*args, **kwargs)
        except Exception as error:
            if not is_locked(error) or time.monotonic() + delay > deadline:
                raise
        time.sleep(delay * random.uniform(0.5, 1.5))
        delay = min(2.0, delay * 2)


#: The ``MlflowClient`` methods that write (or read back) a run's lifecycle, retried on a locked store.
RETRIED_METHODS = ("create_experiment", "create_run", "get_run", "set_tag", "set_terminated", "update_run",
                   "log_batch", "log_param", "search_runs", "search_experiments", "get_experiment_by_name")


class StoreClient(mlflow.tracking.MlflowClient):
    """An ``MlflowClient`` whose run lifecycle writes survive a store locked by another process
    (:func:`retry_locked`): every run we open, tag, close or log goes through one
    (:data:`RETRIED_METHODS`)."""


def _retrying(name: str) -> Any:
    def method(self: StoreClient, *args: Any, **kwargs: Any) -> Any:
        return retry_locked(getattr(super(StoreClient, self), name), *args, **kwargs)

    method.__name__ = name
    return method


for _name in RETRIED_METHODS:
    setattr(StoreClient, _name, _retrying(_name))


class _RetriedLockFilter(logging.Filter):
    """MLflow logs every sqlite error with its traceback before raising it; a locked write is retried
    here (and reported by its caller if it still fails), so its traceback is noise on stderr."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (is_locked(record.exc_info[1] if record.exc_info else None) or
                    any(text in record.getMessage() for text in LOCKED))


class _ClosedConnectionFilter(logging.Filter):
    """SQLAlchemy's pool logs, with a traceback, every cursor it cannot close and every connection it
    cannot reset once a stop (Ctrl-C, SIGTERM) closed the sqlite connection under them ("Cannot operate
    on a closed database"). The cursor and the transaction went with their connection: nothing is lost."""

    def filter(self, record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        return not (isinstance(error, sqlite3.ProgrammingError) and "closed database" in str(error))


def _pool_loggers() -> list[logging.Logger]:
    """The loggers SQLAlchemy's pools write through (one per pool class, named after it)."""
    classes = [getattr(sqlalchemy.pool, name) for name in dir(sqlalchemy.pool) if name.endswith("Pool")]
    return [logging.getLogger(f"{cls.__module__}.{cls.__name__}") for cls in classes if isinstance(cls, type)]


def _on_connect(dbapi_connection: Any, connection_record: Any) -> None:
    if isinstance(dbapi_connection, sqlite3.Connection):
        dbapi_connection.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")


def configure_sqlite() -> None:
    """Once per process: every new sqlite connection of any SQLAlchemy engine (MLflow's) waits up to
    :data:`BUSY_TIMEOUT_S` for a lock (MLflow's sessions then set their own 20 s, on top of which
    :class:`StoreClient` retries), and MLflow's tracebacks of locked writes are silenced, as are SQLAlchemy's
    tracebacks of cursors and connections a stop closed."""
    if sqlalchemy.event.contains(sqlalchemy.pool.Pool, "connect", _on_connect):
        return
    sqlalchemy.event.listen(sqlalchemy.pool.Pool, "connect", _on_connect)
    logging.getLogger("mlflow.store.db.utils").addFilter(_RetriedLockFilter())
    for logger in _pool_loggers():
        logger.addFilter(_ClosedConnectionFilter())


def _use_wal(path: Path) -> None:
    """Switch the database to write-ahead logging (persistent in the file; a no-op once done)."""
    try:
        with contextlib.closing(sqlite3.connect(path, timeout=BUSY_TIMEOUT_S)) as connection:
            connection.execute("PRAGMA journal_mode=WAL")
    except sqlite3.OperationalError:
        return  # a file system without shared memory (network mounts): keep the rollback journal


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

    configure_sqlite()
    if uri in _READY and experiment is None:
        return None
    with store_lock(uri):
        client = StoreClient(uri)  # opening the store creates or migrates its schema
        client.search_experiments(max_results=1)
        path = sqlite_path(uri)
        if uri not in _READY and path is not None:
            _use_wal(path)
        _READY.add(uri)
        if experiment is None:
            return None
        found = client.get_experiment_by_name(experiment)
        if found is not None:
            return found.experiment_id
        return client.create_experiment(experiment, artifact_location=artifact_location)


def reap_orphans(uri: str, experiment_id: str, keep: str | None = None) -> list[str]:
    """Mark as ``KILLED`` the ``RUNNING`` runs of ``experiment_id`` opened on this host by a process
    that no longer exists (all but ``keep``); returns their run ids."""

    client = StoreClient(uri)
    host = socket.gethostname()
    reaped = []
    runs: list[Any] = client.search_runs([experiment_id], filter_string="attributes.status = 'RUNNING'",
                                         max_results=1000)
    for run in runs:
        tags = run.data.tags
        pid = tags.get(PID_TAG, "")
        if run.info.run_id == keep or tags.get(HOST_TAG) != host or not pid.isdigit() or process_alive(int(pid)):
            continue
        try:
            client.set_terminated(run.info.run_id, "KILLED")
        except mlflow.exceptions.MlflowException:
            continue  # still locked, or just reaped by another process: the next run opened tries again
        reaped.append(run.info.run_id)
    return reaped
