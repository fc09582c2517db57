"""Ctrl-C and SIGTERM that third-party code cannot swallow.

Python delivers a signal as an exception wherever the main thread happens to be. Some libraries guard
optional imports with ``except BaseException`` (trimesh does, while ``reconstruct`` imports it), so a
Ctrl-C or SIGTERM that lands there is lost and the run goes on to write its outputs and exit 0.

:func:`install` (the CLI, for every task but ``train``, whose signals Lightning handles) replaces the
SIGINT and SIGTERM handlers with one that also *records* the signal before raising
``KeyboardInterrupt`` / :class:`~ems_lightning.errors.Terminated`. :func:`raise_if_interrupted`
raises it again: the atomic writes call it just before they move a finished file or folder into place,
and the CLI before it exits 0, so a swallowed signal still ends the run with nothing committed after it
and exit code 130 / 143.
"""

from __future__ import annotations

import signal
import threading

from ..errors import Terminated

__all__ = ["install", "raise_if_interrupted", "reset"]

_received: type[KeyboardInterrupt] | None = None


def _record_and_raise(signum, frame) -> None:
    global _received
    _received = Terminated if signum == signal.SIGTERM else KeyboardInterrupt
    raise _received


def install() -> None:
    """Record-and-raise handlers for SIGINT and SIGTERM (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        return
    signal.signal(signal.SIGINT, _record_and_raise)
    signal.signal(signal.SIGTERM, _record_and_raise)


def raise_if_interrupted() -> None:
    """Raise the ``KeyboardInterrupt`` / ``Terminated`` of a signal received since :func:`install`, if any."""
    if _received is not None:
        raise _received


def reset() -> None:
    """Forget a received signal (a new run in the same process, e.g. the tests)."""
    global _received
    _received = None
