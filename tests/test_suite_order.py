"""The suite's own order (tests/conftest.py, pytest_collection_modifyitems): every test that needs
the native FMUs comes before the others, so that pytest-xdist's second worker, which starts from
the second half of that order, never waits for the native build the first worker runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def test_a_test_that_asks_for_the_native_fmus_by_a_parameter_comes_before_the_others():
    """test_overhead's [native_dir] case gets its folder from request.getfixturevalue (its
    fixturenames do not list native_dir): it must still be ordered among the native tests."""
    files = [str(TESTS / "test_layout.py"), str(TESTS / "test_overhead.py")]  # collected in this order
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", *files],
        cwd=TESTS.parent,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    order = [line for line in run.stdout.splitlines() if "::" in line]
    by_parameter = order.index(next(n for n in order if n.endswith("_calls_do[native_dir]")))
    first_other = order.index(next(n for n in order if n.startswith("tests/test_layout.py::")))
    assert by_parameter < first_other, order
