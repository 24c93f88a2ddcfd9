"""SIGTERM as an exception: a terminated command unwinds like an interrupted one, so its tracking
runs close as ``KILLED`` (not ``RUNNING`` forever) and every atomic write in flight is abandoned whole.

Example:
    >>> import signal
    >>> from swarmcast.core.signals import Terminated, terminate_as_exception
    >>> previous = terminate_as_exception()
    >>> try:
    ...     signal.raise_signal(signal.SIGTERM)
    ... except Terminated as err:
    ...     print(err)
    terminated by SIGTERM
    >>> _ = signal.signal(signal.SIGTERM, previous)
"""

from __future__ import annotations

import signal
import threading
from typing import Any


class Terminated(BaseException):
    """Raised in the main thread when the process receives SIGTERM (not an ``Exception``: it must
    not be swallowed by ``except Exception`` handlers on its way out)."""


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated(f"terminated by {signal.Signals(signum).name}")


def terminate_as_exception() -> Any:
    """Make SIGTERM raise :class:`Terminated` (main thread only); returns the previous handler."""
    if threading.current_thread() is not threading.main_thread():
        return signal.getsignal(signal.SIGTERM)
    return signal.signal(signal.SIGTERM, _raise_terminated)


def lightning_interrupted(trainer: Any) -> bool:
    """Whether a Lightning ``SystemExit`` came from its Ctrl-C handling (which finalises the
    loggers, then exits 1): the trainer then reports ``interrupted``. Callers turn that back into
    :class:`KeyboardInterrupt`, so every command ends a Ctrl-C the same way."""
    return bool(getattr(trainer, "interrupted", False))


def was_interrupted(error: BaseException | None) -> bool:
    """Whether ``error`` is a user's or the system's stop (Ctrl-C, SIGTERM) rather than a failure."""
    return isinstance(error, KeyboardInterrupt | Terminated)


def stop_behind(error: BaseException) -> BaseException | None:
    """The stop (Ctrl-C, SIGTERM) that ``error`` was raised while unwinding from (its ``__context__``
    or ``__cause__`` chain), ``None`` if it is a failure of its own: a cleanup that fails during a
    stop (a store still locked, a teardown) must not turn the stop into a traceback.

    >>> try:
    ...     try:
    ...         raise KeyboardInterrupt
    ...     except KeyboardInterrupt:
    ...         raise RuntimeError("database is locked")
    ... except RuntimeError as err:
    ...     type(stop_behind(err)).__name__, stop_behind(RuntimeError("x"))
    ('KeyboardInterrupt', None)
    """
    seen: set[int] = set()
    cause: BaseException | None = error
    while cause is not None and id(cause) not in seen:
        if was_interrupted(cause):
            return cause
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return None
