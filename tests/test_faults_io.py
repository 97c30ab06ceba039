"""Faults of the machine and the file system, and hostile input, as a user meets them: one line,
exit 2 for input and 1 for faults, nothing half-written, nothing left in the temp folder."""

import os
import subprocess
import sys


def orchestrator(*args, cwd, env=None):
    return subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
    )


def test_a_non_ascii_temp_folder_runs_the_pythonfmu_fmus(fmu_dir, tmp_path):
    # pythonfmu 0.7.0 used the resource URI's %C3%BC as a path and segfaulted; the shim decodes it.
    tmp = tmp_path / "tmp_ü x"
    tmp.mkdir()
    run = orchestrator(
        "simulate", "--fmu-dir", str(fmu_dir), "--stop", "0.5", "--out", "o", cwd=tmp_path, env={"TMPDIR": str(tmp)}
    )
    assert run.returncode == 0, run.stderr
    assert "co-simulation ok: 51 samples" in run.stdout
