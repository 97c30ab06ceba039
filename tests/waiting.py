"""Event-driven waits for the tests that stop a process mid-way.

Poll a condition (a file, a database row, a process state) against a generous overall deadline
instead of sleeping a fixed time: a loaded machine is slow, not wrong. A signal is sent to a
process frozen by SIGSTOP, so that the test knows what was stored when it landed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable

DEADLINE_S = 300.0  # only a hung process takes this long


def wait_until(
    predicate: Callable[[], object],
    what: str,
    timeout: float = DEADLINE_S,
    interval: float = 0.02,
    details: Callable[[], str] = lambda: "",
):
    """Poll predicate() until it returns something true, and return that; fail naming `what`."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}\n{details()}")
        time.sleep(interval)


def signal_when(process: subprocess.Popen, predicate: Callable[[], object], signum: int, what: str) -> object:
    """Once predicate() holds while `process` runs, freeze it, evaluate predicate() again (what
    it has stored when the signal lands), send `signum` and let it go on. Returns that value."""

    def ready():
        assert process.poll() is None, f"the process ended (status {process.returncode}) before {what}"
        return predicate()

    wait_until(ready, what)
    os.kill(process.pid, signal.SIGSTOP)
    try:
        value = predicate()
        os.kill(process.pid, signum)
    finally:
        if signum != signal.SIGKILL:
            os.kill(process.pid, signal.SIGCONT)
    return value
