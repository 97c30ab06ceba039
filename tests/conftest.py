"""Shared fixtures: the FMUs are built once per test run, for real, and shared by pytest-xdist's workers."""

import contextlib
import fcntl
import hashlib
import os

import pytest

from fmus.build import build_all


@contextlib.contextmanager
def _shared_folder(tmp_path_factory, name: str):
    """A folder shared by every worker of this pytest run (pytest-xdist's workers have basetemps
    side by side), named by the sources' hash so it never serves FMUs built from other sources:
    yields (folder, whether it still needs building) with the folder locked, so one worker builds
    and the others wait for it."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    folder = root / name
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, or the process dies
        done = folder / ".built"
        yield folder, not done.exists()
        done.touch()


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """The pythonfmu FMUs, built once per test run."""
    from fmus.build import source_digest

    with _shared_folder(tmp_path_factory, f"fmus-{source_digest()[:16]}") as (out, needed):
        if needed:
            build_all(out)
    return out


@pytest.fixture(scope="session")
def native_dir(tmp_path_factory):
    """The native FMUs, built once per test run (linux64 and the zig-built win64 at least)."""
    from fmus import native_build
    from fmus.build import FMU_NAMES

    digest = hashlib.sha256("".join(native_build.source_digest(name) for name in FMU_NAMES).encode()).hexdigest()
    with _shared_folder(tmp_path_factory, f"native-{digest[:16]}") as (out, needed):
        if needed:
            build = native_build.build_all(out)
            assert set(build.platforms) >= {"linux64", "win64"}, build.summary()
    return out


def _uses_native_dir(item) -> bool:
    """Whether a test takes native_dir: as an argument, or as a parameter naming the fixture that
    the test asks for with request.getfixturevalue (tests/test_overhead.py's [native_dir] case),
    which item.fixturenames does not list: ordered among the others, such a test waited for the
    native build on the other worker (67 s on a machine where zig built its runtime)."""
    params = item.callspec.params.values() if hasattr(item, "callspec") else ()
    return "native_dir" in item.fixturenames or any(value == "native_dir" for value in params if isinstance(value, str))


def _needs_native(item) -> bool:
    """Whether a test needs the native FMUs (zig's Windows build) or builds native binaries itself."""
    return _uses_native_dir(item) or item.path.name.startswith("test_native")


def pytest_collection_modifyitems(config, items):
    """The tests that need the native FMUs first, led by one that uses them: on a new machine the
    native build waits for zig to compile its mingw-w64 runtime (about 3 minutes on one core).
    pytest-xdist's work stealing (`--dist worksteal`, pyproject's addopts) hands the first half of
    this order to one worker and the second half to the other, so one worker builds and then runs
    the native tests, while the other runs the tests that need no native FMU and takes work from
    the tail of the first worker's queue when it runs out, never a test that would wait for the
    build (unless it has nothing else left)."""
    native = [item for item in items if _uses_native_dir(item)]
    if not native:
        return
    first = native[0]
    rest = [item for item in items if item is not first]
    items[:] = [first, *(i for i in rest if _needs_native(i)), *(i for i in rest if not _needs_native(i))]


_exit_status = {"code": 0}


def pytest_sessionfinish(session, exitstatus):
    _exit_status["code"] = int(exitstatus)


def pytest_unconfigure(config):
    """End the test process without interpreter finalization, after pytest has reported:
    pythonfmu 0.7.0 libraries loaded in-process have rarely aborted a process at shutdown with
    heap corruption (fmus.compat); the exit status must stay pytest's."""
    from fmus.compat import exit_without_finalization

    exit_without_finalization(_exit_status["code"])
