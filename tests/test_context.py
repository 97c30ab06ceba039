"""The run context: the settings a command's workers need reach them in the open (issue 25)."""

from __future__ import annotations

import contextlib
import io
import os

from orchestrator.cli import main
from orchestrator.context import RunContext
from orchestrator.runs import Worker


def test_a_worker_takes_its_fmu_folder_and_stepper_from_its_context(native_dir, monkeypatch):
    monkeypatch.setenv("CSTR_COSIM_STEPPER", "compiled")  # a user's setting: the context's stepper wins
    worker = Worker(RunContext.of(native_dir, stepper="python"))
    try:
        assert {kind: cosim.stepper for kind, cosim in worker.sims.items()} == dict.fromkeys(worker.sims, "python")
        assert all(str(native_dir) in str(c.path) for c in worker.sims["fl"].components.values())
    finally:
        worker.close()


def test_the_cli_steers_its_workers_without_writing_the_environment(native_dir, tmp_path, monkeypatch):
    """--stepper reaches the campaign's pool workers as an argument; before, the CLI wrote
    $CSTR_COSIM_STEPPER for them to inherit."""
    monkeypatch.delenv("CSTR_COSIM_STEPPER", raising=False)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c.toml").write_text("[campaign]\nstop = 0.5\n")
    before = dict(os.environ)
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        code = main(
            ["campaign", "--fmu-dir", str(native_dir), "--config", "c.toml", "--runs", "2", "--workers", "2",
             "--stepper", "python", "--no-report", "--out", "c"]
        )  # fmt: skip
    assert code == 0
    assert dict(os.environ) == before
