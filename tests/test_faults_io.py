"""Faults of the machine and the file system, and hostile input, as a user meets them: one line,
exit 2 for input and 1 for faults, nothing half-written, nothing left in the temp folder."""

import contextlib
import csv
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

import orchestrator.campaign as orchestrator_campaign
import orchestrator.tune as orchestrator_tune
from orchestrator.campaign import CampaignSettings, run_campaign
from orchestrator.cli import main
from orchestrator.store import COST_METRICS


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


def cli(capsys, *args):
    """The command line in this process (cheap): exit status, stdout, stderr."""
    try:
        code = main([str(a) for a in args])
    except SystemExit as refused:  # argparse's refusals
        code = refused.code
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def table(path: Path) -> list[dict]:
    """The rows of a runs.csv without their wall times."""
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in COST_METRICS} for row in csv.DictReader(f)]


def listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


SHORT = CampaignSettings(runs=1, stop=0.5)  # one draw of 0.5 s per controller


@pytest.fixture(scope="module")
def campaign(fmu_dir, tmp_path_factory):
    """A finished campaign of SHORT (without the report, whose figures take seconds), to copy and damage."""
    folder = tmp_path_factory.mktemp("campaign")
    (folder / "short.toml").write_text("[campaign]\nstop = 0.5\n")
    run_campaign(SHORT, folder / "c", fmu_dir=fmu_dir, workers=1)
    return folder


# Where no user may create a folder: /sys refuses even root, whom a read-only mode does not stop.
UNWRITABLE = Path("/sys/cstr-cosim-test")


COMMANDS = {
    "simulate": ["simulate", "--stop", "0.5", "--out", "{out}"],
    "tune": ["tune", "--wolves", "4", "--iterations", "1", "--workers", "1", "--out", "{out}"],
    "campaign": ["campaign", "--runs", "1", "--workers", "1", "--out", "{out}"],
    "build": ["build", "--out", "{out}"],
    "export-ssp": ["export-ssp", "--out", "{out}/loop.ssp"],
    "export-fmu": ["export-fmu", "--out", "{out}/loop.fmu"],
}


@pytest.mark.parametrize("where", ["not writable", "parent is a file", "name too long"])
@pytest.mark.parametrize("command", COMMANDS)
def test_an_unwritable_output_is_one_line_exit_2_and_nothing_is_written(
    fmu_dir, tmp_path, monkeypatch, capsys, command, where
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("")
    out = {"not writable": UNWRITABLE / "o", "parent is a file": Path("afile/o"), "name too long": Path("x" * 300)}
    args = [a.format(out=out[where]) for a in COMMANDS[command]]
    code, _, err = cli(capsys, *args, *(["--fmu-dir", fmu_dir] if command != "build" else []))
    assert code == 2
    assert str(out[where])[:20] in one_line(err)
    assert listing(tmp_path) == {"afile"} and not UNWRITABLE.exists()


def test_a_campaign_path_too_long_for_sqlite_is_refused_and_leaves_no_folder(fmu_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = Path(*["y" * 99] * 6, "z")  # 625 characters: each name fits, SQLite opens no path over 512 bytes
    code, _, err = cli(capsys, "campaign", "--runs", "1", "--workers", "1", "--fmu-dir", fmu_dir, "--out", out)
    assert code == 2 and "shorter --out" in one_line(err) and "campaign.sqlite" in err
    assert listing(tmp_path) == set()


def test_a_full_disk_is_exit_1_and_says_how_to_resume(fmu_dir, campaign, tmp_path, monkeypatch, capsys):
    # A write into /dev/full fails as a full disk does (ENOSPC): the campaign's runs.csv here.
    monkeypatch.chdir(tmp_path)
    Path("c").mkdir()
    Path("c/runs.csv.part").symlink_to("/dev/full")
    args = ["campaign", "--config", campaign / "short.toml", "--runs", "1", "--workers", "1", "--fmu-dir", fmu_dir]
    code, _, err = cli(capsys, *args, "--out", "c")
    assert code == 1
    last = err.strip().splitlines()[-1]
    assert "no space left" in last and "--resume" in last and "Traceback" not in err
    assert not Path("c/runs.csv").exists() and Path("c/campaign.sqlite").exists()
    # The space is free again (the link went with the failed write): the stored runs complete the table.
    run_campaign(SHORT, Path("c"), fmu_dir=fmu_dir, workers=1, resume=True)
    assert table(Path("c/runs.csv")) == table(campaign / "c/runs.csv")


def test_a_full_disk_under_simulate_says_run_again(fmu_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    Path("o").mkdir()
    Path("o/result.csv.part").symlink_to("/dev/full")
    code, _, err = cli(capsys, "simulate", "--stop", "0.5", "--fmu-dir", fmu_dir, "--out", "o")
    assert code == 1 and "no space left" in one_line(err) and "run the command again" in err
    assert listing(tmp_path) == {"o"}


def test_a_closed_stdout_is_one_line_exit_1(fmu_dir, tmp_path):
    # `orchestrator simulate | head -1`: the reader is gone before the summary is printed.
    process = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "simulate", "--stop", "0.5", "--fmu-dir", fmu_dir, "--out", "o"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    process.stdout.close()
    err = process.stderr.read()
    assert process.wait() == 1
    assert "standard output was closed" in one_line(err)
    assert (tmp_path / "o" / "metrics.json").exists()


def _damaged(campaign: Path, tmp_path: Path, how: str) -> Path:
    folder = tmp_path / "c"
    shutil.copytree(campaign / "c", folder)
    db = folder / "campaign.sqlite"
    if how == "malformed":
        data = bytearray(db.read_bytes())
        data[100:4000] = b"\x55" * 3900
        db.write_bytes(bytes(data))
    elif how == "not a database":
        db.write_bytes(b"\x00garbage" * 20)
    else:  # a text metric
        with contextlib.closing(sqlite3.connect(db)) as connection, connection:
            connection.execute("UPDATE runs SET rmse = 'abc' WHERE run = 0")
    return folder


@pytest.mark.parametrize("how", ["malformed", "not a database", "text metric"])
def test_a_damaged_store_is_refused_on_resume_in_one_line(fmu_dir, campaign, tmp_path, capsys, how):
    folder = _damaged(campaign, tmp_path, how)
    before = {p: p.stat().st_mtime_ns for p in folder.rglob("*")}
    args = ["campaign", "--config", campaign / "short.toml", "--runs", "1", "--workers", "1", "--fmu-dir", fmu_dir]
    code, _, err = cli(capsys, *args, "--out", folder, "--resume")
    assert code == 2
    line = one_line(err)
    assert (
        "campaign.sqlite" in line
        and {"malformed": "malformed", "not a database": "not a database"}.get(how, "rmse = 'abc'") in line
    )
    assert {p: p.stat().st_mtime_ns for p in folder.rglob("*")} == before


def test_report_on_an_unreadable_store_says_so(campaign, tmp_path, capsys):
    folder = _damaged(campaign, tmp_path, "malformed")
    (folder / "runs.csv").unlink()
    code, _, err = cli(capsys, "report", folder)
    assert code == 2
    assert "campaign.sqlite could not be read (database disk image is malformed)" in one_line(err)
    assert "no runs yet" not in err


@pytest.mark.parametrize("workers", [1, 2])
def test_a_campaign_leaves_nothing_in_the_temp_folder(fmu_dir, tmp_path, monkeypatch, workers):
    # Pool workers (and the serial engine's FMUs in this process) unpacked into it and never removed.
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))  # this process's temp folder
    monkeypatch.setenv("TMPDIR", str(tmp))  # the spawned workers'
    fmus = shutil.copytree(fmu_dir, tmp_path / "fmus")  # FMUs no earlier test of this process loaded
    run_campaign(SHORT, tmp_path / "c", fmu_dir=fmus, workers=workers)
    assert list(tmp.iterdir()) == []


LOOP = """[components]
plant = "CSTRPlant"
observer = "HighGainObserver"
controller = "FLController"
signals = "Signals"
"""
BAD_SHAPES = [
    ("simulate", "experiment = 5\n" + LOOP, ["experiment = 5", "table"]),
    ("simulate", 'experiment = ["stop"]\n' + LOOP, ["experiment = ['stop']", "table"]),
    ("simulate", "fmu_dir = 5\n" + LOOP, ["fmu_dir = 5", "folder name"]),
    ("tune", "[tune]\nbounds = [1, 2]\n", ["tune.bounds = [1, 2]", "table"]),
    ("tune", "tune = [1, 2]\n", ["tune = [1, 2]", "table"]),
    ("tune", '[tune]\npopulation = "30"\n', ["tune.population = '30'"]),  # the config's key, not --wolves
    ("campaign", "campaign = [1]\n", ["campaign = [1]", "table"]),
    ("campaign", "[campaign]\nranges = [1, 2]\n", ["campaign.ranges = [1, 2]", "table"]),
    ("campaign", '[campaign]\nsampler = "cases"\ncases = [{"plant.Da" = "x"}]\n', ["campaign.cases[0]", "'x'"]),
    ("campaign", "[campaign]\ncases = 5\n", ["campaign.cases = 5", "list"]),
    ("campaign", '[campaign]\ncontrollers = "PID"\n', ["campaign.controllers = 'PID'", "list"]),
    ("campaign", "[[campaign.controllers]]\ngains = [1, 2]\n", ["campaign.controllers[0].gains = [1, 2]", "table"]),
]


@pytest.mark.parametrize("command, text, words", BAD_SHAPES)
def test_a_config_of_the_wrong_shape_is_named_in_one_line(fmu_dir, tmp_path, monkeypatch, capsys, command, text, words):
    monkeypatch.chdir(tmp_path)
    Path("bad.toml").write_text(text)
    code, _, err = cli(capsys, command, "--config", "bad.toml", "--fmu-dir", fmu_dir, "--out", "o")
    assert code == 2
    line = one_line(err)
    assert "bad.toml" in line and all(w in line for w in words), line
    assert listing(tmp_path) == {"bad.toml"}


BAD_TUNES = [
    ("[1, 2]", "holds a JSON list"),
    ('{"settings": {}}', "best = None"),
    ('{"best": [1]}', "best = [1]"),
    ('{"best": {"k_e": 3}, "settings": {"controller": "zz"}}', "settings.controller = 'zz'"),
]


@pytest.mark.parametrize("command", ["campaign", "export-ssp"])
@pytest.mark.parametrize("text, words", BAD_TUNES)
def test_a_malformed_tune_json_is_named_in_one_line(fmu_dir, tmp_path, monkeypatch, capsys, command, text, words):
    monkeypatch.chdir(tmp_path)
    Path("t.json").write_text(text)
    out = "o.ssp" if command == "export-ssp" else "o"
    code, _, err = cli(capsys, command, "--tune", "t.json", "--fmu-dir", fmu_dir, "--out", out)
    assert code == 2
    line = one_line(err)
    assert "--tune t.json" in line and words in line, line
    assert listing(tmp_path) == {"t.json"}


BAD_ARGUMENTS = [
    (["simulate", "--stop", "1e12"], ["100,000,000,000,001 samples", "do not fit in memory"]),
    (["simulate", "--set", "observer.nsub=1e12"], ["observer.nsub", "FMI Integer's range"]),
    (["campaign", "--runs", "99999999999"], ["--runs 99999999999", "at most 1,000,000"]),
    (["campaign", "--seed", "-1"], ["--seed -1", "whole number >= 0"]),
    (["tune", "--seed", "-1"], ["--seed -1", "whole number >= 0"]),
    (["campaign", "--scheduler", "nonsense"], ["--scheduler 'nonsense'", "tcp://"]),
    (["campaign", "--runs", "abc"], ["--runs", "'abc'"]),
]


@pytest.mark.parametrize("args, words", BAD_ARGUMENTS)
def test_bad_arguments_are_one_line_exit_2(fmu_dir, tmp_path, monkeypatch, capsys, args, words):
    monkeypatch.chdir(tmp_path)
    code, _, err = cli(capsys, *args, "--fmu-dir", fmu_dir, "--out", "o")
    assert code == 2
    line = one_line(err)
    assert all(w in line for w in words), line
    assert listing(tmp_path) == set()


SOURCES = [  # (settings file, the arguments, the one line that names where the refused value came from)
    ("[tune]\npopulation = 2\n", ["tune"], "t.toml: tune.population = 2 must be a whole number >= 4"),
    ("[tune]\npopulation = 2\n", ["tune", "--wolves", "0"], "--wolves 0 must be a whole number >= 4"),
    ("[tune]\nstep = 0.02\n", ["tune", "--step", "0"], "--step 0.0 must be > 0"),
    ("[tune]\nfine_step = 0.0\n", ["tune", "--step", "0.02"], "t.toml: tune.fine_step = 0.0 must be > 0"),
    ("[tune]\ncontroller = 'x'\n", ["tune"], "t.toml: tune.controller = 'x' must be one of fl, ehgo, pid"),
    ("[tune]\n", ["tune", "--optimizer", "nope"], "--optimizer 'nope' must be one of"),
    ("[campaign]\nruns = 0\n", ["campaign"], "t.toml: campaign.runs = 0 must be a whole number >= 1"),
    ("[campaign]\nruns = 0\n", ["campaign", "--runs", "3"], None),  # the flag overrides the bad value
    ("[campaign]\nsampler = 'lhs'\n", ["campaign", "--sampler", "x"], "--sampler 'x' must be one of"),
]


@pytest.mark.parametrize("text, args, line", SOURCES)
def test_a_refused_setting_is_named_by_where_its_value_came_from(tmp_path, monkeypatch, capsys, text, args, line):
    """A value from the settings file is named by the file and its key; a value given on the
    command line by its flag alone (even when the file has the same key): the settings carry
    which setting they refuse, and the command line knows which it was given."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "t.toml").write_text(text)
    if line is None:  # checked without running: the settings read, the FMUs not asked for
        from orchestrator.campaign import CampaignSettings

        assert CampaignSettings.from_toml(tmp_path / "t.toml", runs=3).runs == 3
        return
    code, _, err = cli(capsys, *args, "--config", "t.toml", "--out", "o")
    assert code == 2 and one_line(err).startswith(f"orchestrator {args[0]}: error: {line}"), err
    assert listing(tmp_path) == {"t.toml"}


@pytest.mark.parametrize(
    "args, words",
    [
        (["--repeats", "0"], ["--repeats", "'0'", ">= 1"]),
        (["--stop", "nan"], ["--stop", "'nan'", "> 0"]),
        (["--fmu-dir", "missing"], ["--fmu-dir missing", "no such folder"]),
    ],
)
def test_bench_refuses_bad_arguments_and_builds_into_no_missing_folder(tmp_path, monkeypatch, capsys, args, words):
    monkeypatch.chdir(tmp_path)
    code, _, err = cli(capsys, "bench", *args)
    assert code == 2
    line = one_line(err)
    assert all(w in line for w in words), line
    assert listing(tmp_path) == set()


def test_an_fmu_path_that_is_a_folder_is_named_so(fmu_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    shutil.copytree(fmu_dir, "fmus")
    Path("fmus/CSTRPlant.fmu").unlink()
    Path("fmus/CSTRPlant.fmu").mkdir()
    code, _, err = cli(capsys, "simulate", "--fmu-dir", "fmus", "--stop", "0.5", "--out", "o")
    assert code == 2 and "fmus/CSTRPlant.fmu is a folder, not an FMU" in one_line(err)


def test_the_cases_header_counts_the_cases(fmu_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    Path("c.toml").write_text('[campaign]\nsampler = "cases"\ncases = [{"plant.Da" = 0.07}]\nstop = 0.05\n')
    Path("o").mkdir()
    Path("o/runs.csv.part").symlink_to("/dev/full")  # stop (exit 1) before the report's figures
    code, _, err = cli(capsys, "campaign", "--config", "c.toml", "--workers", "1", "--fmu-dir", fmu_dir, "--out", "o")
    assert code == 1 and "1 cases draw of" in err.splitlines()[0]


def _checkpoint(folder: Path, iterations: int = 1, lines: list[str] | None = None, text: str | None = None) -> None:
    folder.mkdir()
    state = {
        "settings": {"iterations": 50},
        "optimizer": {"nit": iterations},
        "wall_time_s": 0.0,
        "iterations": iterations,
    }
    (folder / "checkpoint.json").write_text(text if text is not None else json.dumps(state))
    entry = json.dumps({"record": [], "evaluations": []})
    (folder / "iterations.jsonl").write_text("".join(lines if lines is not None else [entry + "\n"] * iterations))


ENTRY = json.dumps({"record": [], "evaluations": []})
DAMAGED_TUNES = [
    ({"text": '{"iterations": '}, ["checkpoint.json is not JSON"]),
    ({"text": "[1]"}, ["checkpoint.json is not a tune's checkpoint entry"]),
    ({"text": '{"x": 1}'}, ["checkpoint.json", "lacks 'optimizer'"]),
    ({"lines": ["{garbage\n"]}, ["iterations.jsonl line 1 is not JSON"]),
    ({"lines": ["[1]\n"]}, ["iterations.jsonl line 1 is not a tune's checkpoint entry"]),
    ({"iterations": 2, "lines": [ENTRY + "\n", ENTRY[:10]]}, ["ends inside line 2", "cut short"]),
]


@pytest.mark.parametrize("damage, words", DAMAGED_TUNES)
def test_a_damaged_tune_journal_is_refused_on_resume_in_one_line(fmu_dir, tmp_path, capsys, damage, words):
    _checkpoint(tmp_path / "t", **damage)
    before = {p: p.read_bytes() for p in (tmp_path / "t").iterdir()}
    code, _, err = cli(capsys, "tune", "--fmu-dir", fmu_dir, "--out", tmp_path / "t", "--resume")
    assert code == 2
    line = one_line(err)
    assert all(w in line for w in words), line
    assert {p: p.read_bytes() for p in (tmp_path / "t").iterdir()} == before


@pytest.mark.parametrize("command", ["campaign", "tune"])
def test_ctrl_c_before_anything_is_stored_says_so(fmu_dir, tmp_path, monkeypatch, capsys, command):
    # Ctrl-C while the command still checks its FMUs: nothing is stored, and no folder names a store.
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    module = orchestrator_campaign if command == "campaign" else orchestrator_tune
    monkeypatch.setattr(module, "builtin_system", interrupted)
    monkeypatch.chdir(tmp_path)
    code, _, err = cli(capsys, command, "--fmu-dir", fmu_dir, "--workers", "1", "--out", "o")
    assert code == 130
    assert "interrupted before anything was stored; nothing to resume" in one_line(err)
    assert listing(tmp_path) == set()


def test_a_full_disk_before_a_tune_checkpointed_says_run_again(fmu_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    Path("t.toml").write_text("[tune]\nstop = 0.1\n")
    Path("o").mkdir()
    Path("o/checkpoint.json.part").symlink_to("/dev/full")  # the first checkpoint fails as on a full disk
    args = ["tune", "--config", "t.toml", "--wolves", "4", "--iterations", "1", "--workers", "1", "--fmu-dir", fmu_dir]
    code, _, err = cli(capsys, *args, "--out", "o")
    assert code == 1
    last = err.strip().splitlines()[-1]
    assert "no space left" in last and "run the command again" in last and "Traceback" not in err
    assert not Path("o/checkpoint.json").exists()
