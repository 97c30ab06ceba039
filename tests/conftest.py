"""Shared fixtures: the FMUs are built once per test session, for real."""

import os
import sys

import pytest

from fmus.build import build_all


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out


@pytest.fixture(scope="session")
def native_dir(tmp_path_factory):
    """The native FMUs, built once per test session (linux64 and the zig-built win64 at least)."""
    from fmus import native_build

    out = tmp_path_factory.mktemp("native")
    build = native_build.build_all(out)
    assert set(build.platforms) >= {"linux64", "win64"}, build.summary()
    return out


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
