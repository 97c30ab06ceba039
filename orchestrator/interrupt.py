"""Ctrl-C between runs, never inside one.

pythonfmu runs a slave's Python in the host's interpreter and turns any exception raised there
into a failed FMI call. A KeyboardInterrupt that lands inside fmi2DoStep is swallowed that way:
the run is scored, and stored, as failed ("fmi2SetReal failed") and the loop carries on. So
where FMUs run in this process, SIGINT only raises a flag that the loops check between runs;
pool workers ignore SIGINT and leave it to their parent, which stops them.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


class DeferredInterrupt:
    """A Ctrl-C received but not acted on yet."""

    def __init__(self) -> None:
        self.pending = False

    def check(self) -> None:
        """Raise the deferred KeyboardInterrupt, at a point where no run is in flight."""
        if self.pending:
            raise KeyboardInterrupt


@contextmanager
def deferred_interrupts(enabled: bool = True) -> Iterator[DeferredInterrupt]:
    """Within the block, SIGINT sets `pending` instead of raising (main thread only)."""
    deferred = DeferredInterrupt()
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield deferred
        return

    def defer(signum, frame) -> None:
        deferred.pending = True

    previous = signal.signal(signal.SIGINT, defer)
    try:
        yield deferred
    finally:
        signal.signal(signal.SIGINT, previous)


def ignore_interrupts() -> None:
    """For a pool worker: Ctrl-C reaches the whole process group, and the parent handles it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
