"""Shared fixtures: the FMUs are built once per test run, for real, and shared by pytest-xdist's workers."""

import contextlib
import fcntl
import hashlib
import os
import sys
import threading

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


def _build_native(tmp_path_factory):
    """The native FMUs in the run's shared folder, built there by the first worker to get here."""
    from fmus import native_build
    from fmus.build import FMU_NAMES

    digest = hashlib.sha256("".join(native_build.source_digest(name) for name in FMU_NAMES).encode()).hexdigest()
    with _shared_folder(tmp_path_factory, f"native-{digest[:16]}") as (out, needed):
        if needed:
            build = native_build.build_all(out)
            assert set(build.platforms) >= {"linux64", "win64"}, build.summary()
    return out


def _needs_native(item) -> bool:
    return "native_dir" in getattr(item, "fixturenames", ()) or item.get_closest_marker("native_build") is not None


def pytest_collection_modifyitems(session, config, items):
    """The tests that need native FMUs (or build them) run last, so that the native build, started
    in the background at the first test, overlaps the others: on a new machine zig first compiles
    its Windows runtime, minutes on one core."""
    items.sort(key=_needs_native)  # stable: otherwise in file order


@pytest.fixture(scope="session", autouse=True)
def _native_in_background(request, tmp_path_factory):
    """Start building the native FMUs in a thread when any collected test needs them (the
    compilers are subprocesses, so the tests go on meanwhile); native_dir waits for it."""
    if not any(_needs_native(item) for item in request.session.items):
        yield None
        return
    failure: list[BaseException] = []

    def build():
        try:
            _build_native(tmp_path_factory)
        except BaseException as error:  # native_dir builds again and reports it
            failure.append(error)

    thread = threading.Thread(target=build, name="native FMU build", daemon=True)
    thread.start()
    yield thread


@pytest.fixture(scope="session")
def native_dir(tmp_path_factory, _native_in_background):
    """The native FMUs, built once per test run (linux64 and the zig-built win64 at least)."""
    if _native_in_background is not None:
        _native_in_background.join()
    return _build_native(tmp_path_factory)


_exit_status = {"code": 0}


def pytest_sessionfinish(session, exitstatus):
    _exit_status["code"] = int(exitstatus)


def pytest_unconfigure(config):
    """End the test process without interpreter finalization, after pytest has reported:
    pythonfmu 0.7.0 libraries loaded in-process have rarely aborted a process at shutdown with
    heap corruption (see orchestrator.cli.console); the exit status must stay pytest's."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(_exit_status["code"])
