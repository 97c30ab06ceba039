"""Issue 30's data faults, as a user meets them on the command line: a folder two campaigns or
tunes share, a tune.json missing a gain, meaningless tune settings, horizons of no whole step,
tampered stores, observer designs whose substeps have no bound, and worker counts. Each is
refused in one line (exit 2, no traceback) before anything is written.

Most commands run in this process (orchestrator.cli.main, as the console script runs it): every
refusal here comes before a run, and a fresh interpreter per case would cost most of the time."""

import fcntl
import json
import shutil
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from test_tune import Stop, StopAfterTwo
from waiting import DEADLINE_S, wait_until

from orchestrator.campaign import CampaignSettings, run_campaign
from orchestrator.cli import main
from orchestrator.controllers import ControllerSpec
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.substeps import MAX_SUBSTEPS
from orchestrator.resume import FolderLock
from orchestrator.store import ResultStore
from orchestrator.tune import TuneSettings, read_checkpoint, run_tune

QUICK_CAMPAIGN = "[campaign]\nruns = 2\nstop = 0.5\noutput_interval = 0.01\n"
QUICK_TUNE = "[tune]\npopulation = 4\niterations = 3\nstop = 0.5\nfine_step = 0.01\n"
TABLE2 = {"epsilon": 0.1, "L1": 10.0, "L2": 199.82, "k_e": 10.0}


@pytest.fixture
def cli(capsys, monkeypatch, tmp_path):
    """Run `orchestrator ARGS` in tmp_path in this process; (exit status, stderr)."""
    monkeypatch.chdir(tmp_path)

    def run(*args):
        capsys.readouterr()
        code = main([str(a) for a in args])
        return code, capsys.readouterr().err

    return run


def _locked(path: Path) -> bool:
    """Whether another process holds the flock on `path` (this process cannot take it)."""
    if not path.exists():
        return False
    with open(path) as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
        return False


def refused(result, words, status=2):
    """One line naming `words`, the exit status, no traceback."""
    code, stderr = result
    assert code == status, (code, stderr)
    assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr, stderr
    assert all(w in stderr for w in words), stderr


@pytest.fixture(scope="module")
def stores(fmu_dir, tmp_path_factory):
    """A small finished campaign (folder c) and a tune stopped after two of its three iterations
    (folder t), written by the suite, to tamper with copies of."""
    folder = tmp_path_factory.mktemp("stores")
    (folder / "c.toml").write_text(QUICK_CAMPAIGN)
    (folder / "t.toml").write_text(QUICK_TUNE)
    run_campaign(CampaignSettings.from_toml(folder / "c.toml"), folder / "c", fmu_dir=fmu_dir)
    settings = TuneSettings.from_toml(folder / "t.toml")
    with pytest.raises(Stop):
        run_tune(settings, folder / "t", fmu_dir=fmu_dir, progress=StopAfterTwo(settings), figures=False)
    return folder


# --- 1. one folder, one campaign or tune at a time ---------------------------------------------


@pytest.mark.parametrize("command", ["campaign", "tune"])
def test_a_second_campaign_or_tune_into_a_folder_in_use_is_refused_and_a_killed_one_frees_it(
    fmu_dir, tmp_path, cli, command
):
    """The first (a long one, in its own process) holds the folder's lock; the second, with other
    settings, is refused in one line and writes nothing (the store keeps the first's campaign
    alone; the tune's journal is not cut); once the first is killed the folder is free again."""
    long = {
        "campaign": "[campaign]\nruns = 400\nstop = 0.5\noutput_interval = 0.01\n",
        "tune": "[tune]\npopulation = 4\niterations = 400\nstop = 2.0\nfine_step = 0.01\n",
    }[command]
    (tmp_path / "long.toml").write_text(long)
    (tmp_path / "other.toml").write_text(long + "seed = 2\n")
    fmu = ["--fmu-dir", str(fmu_dir)]
    first = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", command, *fmu, "--config", "long.toml", "--workers", "1"]
        + ["--out", "X"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    out = tmp_path / "X"
    try:
        stored = out / ("campaign.sqlite" if command == "campaign" else "checkpoint.json")

        def started():
            assert first.poll() is None, f"the first {command} ended (status {first.returncode})"
            return stored.exists() and _locked(out / ".lock")

        wait_until(started, f"the first {command} to hold the folder and store something")
        journal = out / "iterations.jsonl"
        before = journal.read_text() if command == "tune" else ""
        resume = ["--resume"] if command == "tune" else []  # a tune's resume would read (and cut) the journal
        second = cli(command, *fmu, "--config", "other.toml", "--workers", "1", *resume, "--out", "X")
        assert first.poll() is None, "the first ended before the second was refused: the test proves nothing"
        refused(second, ["X is in use by another campaign or tune", "X/.lock", "another --out"])
        if command == "campaign":
            with sqlite3.connect(stored) as db:
                assert db.execute("SELECT COUNT(DISTINCT campaign) FROM runs").fetchone()[0] <= 1
                assert "seed" in db.execute("SELECT value FROM campaign WHERE key = 'settings'").fetchone()[0]
                assert '"seed": 2' not in db.execute("SELECT value FROM campaign WHERE key = 'settings'").fetchone()[0]
        else:
            assert journal.read_text().startswith(before)
    finally:
        first.kill()
        first.wait(timeout=DEADLINE_S)
    assert first.returncode == -signal.SIGKILL
    with FolderLock(out, command) as lock:  # killed, the first holds nothing
        lock.acquire()


# --- 2. a tune.json is read by one reader, which wants every gain ------------------------------


def _tune_json(path, best, **settings):
    content = {"best": best, "J": 1.0, "settings": {"controller": "fl", "optimizer": "igwo", **settings}}
    path.write_text(json.dumps(content))
    return path


@pytest.mark.parametrize("command", ["campaign", "export-ssp", "export-fmu", "controllers"])
def test_a_tune_json_missing_a_gain_is_refused_wherever_it_is_read(fmu_dir, tmp_path, cli, command):
    _tune_json(tmp_path / "it.json", {k: v for k, v in TABLE2.items() if k != "k_e"})
    (tmp_path / "c.toml").write_text(QUICK_CAMPAIGN)
    fmu = ["--fmu-dir", fmu_dir]
    if command == "controllers":  # a campaign config's controller table names the tune.json
        (tmp_path / "c.toml").write_text(QUICK_CAMPAIGN + '[[campaign.controllers]]\nname = "x"\ntune = "it.json"\n')
        run = cli("campaign", *fmu, "--config", "c.toml", "--workers", "1", "--out", "never")
    elif command == "campaign":
        run = cli("campaign", *fmu, "--config", "c.toml", "--tune", "it.json", "--workers", "1", "--out", "never")
    else:
        run = cli(command, *fmu, "--tune", "it.json", "--out", "never")
    refused(run, ["it.json", "best.k_e is missing", "a fl design has epsilon, L1, L2, k_e"])
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize(
    "content, words",
    [
        ({"best": {**TABLE2, "k_e": None}, "settings": {}}, ["best.k_e = None", "finite number"]),
        ({"best": [1, 2], "settings": {}}, ["best = [1, 2] must be an object"]),
        ({"best": TABLE2, "settings": {"controller": "mpc"}}, ["settings.controller = 'mpc'", "must be one of"]),
        ([TABLE2], ["must hold a JSON object"]),
    ],
)
def test_a_tune_json_of_the_wrong_shape_is_refused(fmu_dir, tmp_path, cli, content, words):
    (tmp_path / "it.json").write_text(json.dumps(content))
    refused(cli("export-ssp", "--fmu-dir", fmu_dir, "--tune", "it.json", "--out", "x.ssp"), ["it.json", *words])
    assert not (tmp_path / "x.ssp").exists()


def test_a_tuned_design_keeps_the_gain_scaling_it_was_tuned_with(tmp_path):
    """A tune with observer.scaling = khalil gives a design of khalil gains: run with the paper
    scaling they would be another design under the tuned name."""
    _tune_json(tmp_path / "k.json", TABLE2, fixed={"observer.scaling": "khalil"})
    _tune_json(tmp_path / "p.json", TABLE2)
    assert ControllerSpec.from_dict({"tune": "k.json"}, tmp_path, 0).parameters()["observer.scaling"] == "khalil"
    assert ControllerSpec.from_dict({"tune": "p.json"}, tmp_path, 0).parameters()["observer.scaling"] == "paper"
    spec = ControllerSpec.from_dict({"tune": "k.json", "scaling": "paper"}, tmp_path, 0)
    assert spec.parameters()["observer.scaling"] == "paper"  # a controller table's own choice stands


def test_a_whole_tune_json_is_taken(fmu_dir, tmp_path, cli):
    _tune_json(tmp_path / "it.json", TABLE2)
    code, stderr = cli("export-ssp", "--fmu-dir", fmu_dir, "--tune", "it.json", "--out", "x.ssp")
    assert code == 0 and (tmp_path / "x.ssp").exists(), stderr


# --- 3, 4. tune settings that make J meaningless; horizons of no whole step ------------------------


@pytest.mark.parametrize(
    "setting, words",
    [
        ("weights = {itae = -1}", ["tune.weights.itae = -1", "finite number >= 0"]),
        ("weights = {effort = nan}", ["tune.weights.effort = nan"]),
        ("weights = {itae = inf}", ["tune.weights.itae = inf"]),
        ('weights = {itae = "abc"}', ["tune.weights.itae = 'abc'"]),
        ("step = 0.0", ["tune.step = 0.0", "must be > 0"]),
        ("fine_step = -0.001", ["tune.fine_step = -0.001", "must be > 0"]),
        ("step = 1e9", ["tune.step = 1000000000.0", "longer than the horizon", "one whole step"]),
    ],
)
def test_tune_settings_that_make_the_result_meaningless_are_refused(fmu_dir, tmp_path, cli, setting, words):
    (tmp_path / "t.toml").write_text(f"[tune]\n{setting}\n")
    refused(cli("tune", "--fmu-dir", fmu_dir, "--config", "t.toml", "--out", "never"), ["t.toml", *words])
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize(
    "command, args, words",
    [
        ("simulate", ["--stop", "1e-10"], ["experiment.step = 0.001", "longer than the horizon 1e-10"]),
        ("simulate", ["--step", "1e9"], ["experiment.step = 1000000000.0", "longer than the horizon 20.0"]),
        ("tune", ["--step", "1e9"], ["--step 1000000000.0", "longer than the horizon"]),
        ("tune", ["--step", "0"], ["--step 0.0 must be > 0"]),
        ("tune", ["--step", "-0.02"], ["--step -0.02 must be > 0"]),
        ("campaign", ["--config", "step.toml"], ["step.toml", "campaign.step = 1000000000.0", "longer than"]),
        ("campaign", ["--config", "stop.toml"], ["stop.toml", "campaign.step = 0.001", "horizon 1e-10"]),
    ],
)
def test_a_horizon_of_no_whole_step_is_refused(fmu_dir, tmp_path, cli, command, args, words):
    (tmp_path / "step.toml").write_text("[campaign]\nstep = 1e9\n")
    (tmp_path / "stop.toml").write_text("[campaign]\nstop = 1e-10\n")
    refused(cli(command, "--fmu-dir", fmu_dir, *args, "--out", "never"), words)
    assert not (tmp_path / "never").exists()


# --- 5. stores changed outside the suite ---------------------------------------------------------


def _copy(stores, tmp_path, name):
    shutil.copytree(stores / name, tmp_path / name)
    shutil.copy(stores / f"{name}.toml", tmp_path / f"{name}.toml")
    return tmp_path / name


FIRST_ROW = "WHERE rowid = (SELECT MIN(rowid) FROM runs)"


@pytest.mark.parametrize(
    "change, words",
    [
        (f"UPDATE runs SET run = 99 {FIRST_ROW}", ["run 99: run must be a whole number from 0 to 1"]),
        (
            f"UPDATE runs SET rmse = NULL {FIRST_ROW}",
            ["rmse = None must be a number (the row is marked ok, and the controller's other finished runs have one)"],
        ),
        (f"UPDATE runs SET peak_abs_u = 'abc' {FIRST_ROW}", ["peak_abs_u = 'abc' must be a number"]),
    ],
)
def test_a_tampered_campaign_store_is_refused_on_resume(fmu_dir, stores, tmp_path, cli, change, words):
    folder = _copy(stores, tmp_path, "c")
    with sqlite3.connect(folder / "campaign.sqlite") as db:
        db.execute(change)
    summary = (folder / "summary.json").read_text()
    run = cli("campaign", "--fmu-dir", fmu_dir, "--config", "c.toml", "--workers", "1", "--resume", "--out", "c")
    refused(run, ["c/campaign.sqlite: the row of controller", *words])
    assert (folder / "summary.json").read_text() == summary  # nothing rewritten


@pytest.mark.parametrize(
    "change, words",
    [
        (f"UPDATE runs SET controller = 'ghost' {FIRST_ROW}", ["'ghost'", "not a controller of this campaign"]),
        (f"UPDATE runs SET status = 'great' {FIRST_ROW}", ["status = 'great' must be one of ok, failed"]),
        (f"UPDATE runs SET run = -1 {FIRST_ROW}", ["run -1"]),
        (f"UPDATE runs SET run = 'x' {FIRST_ROW}", ["run 'x'"]),
        ("", []),  # what the suite wrote passes (a 0.5 s horizon leaves the after-2 s metrics NULL)
        ("UPDATE runs SET estimation_rmse = NULL", []),  # a column NULL in every row: undefined, or added later
    ],
)
def test_the_store_checks_its_rows_against_the_settings(stores, tmp_path, change, words):
    folder = _copy(stores, tmp_path, "c")
    settings = CampaignSettings.from_toml(tmp_path / "c.toml")
    store = ResultStore(folder / "campaign.sqlite")
    try:
        if change:
            with store.db:
                store.db.execute(change)
        check = (settings.campaign_id, [c.name for c in settings.controllers], settings.runs)
        if not words:
            store.check_rows(*check)
            return
        with pytest.raises(ConfigError) as refusal:
            store.check_rows(*check)
        assert all(w in str(refusal.value) for w in words), refusal.value
    finally:
        store.close()


@pytest.mark.parametrize(
    "iterations, words",
    [
        (-1, ["iterations = -1 must be a whole number from 0 to settings.iterations = 3"]),
        (1, ["iterations = 1 but optimizer.nit = 2"]),
    ],
)
def test_a_checkpoint_with_its_iterations_out_of_range_is_refused(fmu_dir, stores, tmp_path, cli, iterations, words):
    folder = _copy(stores, tmp_path, "t")
    checkpoint = folder / "checkpoint.json"
    checkpoint.write_text(json.dumps({**json.loads(checkpoint.read_text()), "iterations": iterations}))
    journal = (folder / "iterations.jsonl").read_text()
    run = cli("tune", "--fmu-dir", fmu_dir, "--config", "t.toml", "--workers", "1", "--resume", "--out", "t")
    refused(run, ["t/checkpoint.json", *words])
    assert (folder / "iterations.jsonl").read_text() == journal and not (folder / "tune.json").exists()


@pytest.mark.parametrize("iterations", [4, "2", 2.0, True, None])
def test_a_checkpoint_count_of_another_type_or_past_the_settings_is_refused(stores, tmp_path, iterations):
    folder = _copy(stores, tmp_path, "t")
    checkpoint = folder / "checkpoint.json"
    checkpoint.write_text(json.dumps({**json.loads(checkpoint.read_text()), "iterations": iterations}))
    with pytest.raises(ConfigError, match=f"iterations = {iterations!r} must be a whole number"):
        read_checkpoint(folder)
    assert len(read_checkpoint(stores / "t")["evaluations"]) == 2  # the untouched one reads


# --- 6. observer substeps are bounded -------------------------------------------------------------


@pytest.mark.parametrize("kind", ["fl", "ehgo"])
def test_an_observer_design_with_unbounded_substeps_is_refused_with_the_figure(fmu_dir, tmp_path, cli, kind):
    run = cli(
        "simulate",
        "--fmu-dir",
        fmu_dir,
        "--controller",
        kind,
        "--set",
        "observer.L1=1e300",
        "--stop",
        "0.01",
        "--out",
        "never",
    )
    refused(
        run,
        [
            "component observer",
            "1.58e+147 observer substeps per communication step of 0.001",
            f"limit of {MAX_SUBSTEPS}",
        ],
    )
    assert not (tmp_path / "never").exists()


def test_a_tune_json_or_tune_bounds_with_unbounded_substeps_are_refused(fmu_dir, tmp_path, cli):
    _tune_json(tmp_path / "it.json", {**TABLE2, "L1": 1e300})
    (tmp_path / "c.toml").write_text(QUICK_CAMPAIGN)
    run = cli(
        "campaign", "--fmu-dir", fmu_dir, "--config", "c.toml", "--tune", "it.json", "--workers", "1", "--out", "never"
    )
    refused(run, ["component observer", "observer substeps", f"limit of {MAX_SUBSTEPS}"])
    (tmp_path / "t.toml").write_text("[tune]\nbounds = {L1 = [1.0, 1e300]}\n")
    run = cli("tune", "--fmu-dir", fmu_dir, "--config", "t.toml", "--workers", "1", "--out", "never")
    refused(run, ["tune.bounds: at the corner epsilon = 0.02, L1 = 1e+300", "observer substeps", f"{MAX_SUBSTEPS}"])
    assert not (tmp_path / "never").exists()


# --- 9. one rule for the local workers ----------------------------------------------------------------


@pytest.mark.parametrize(
    "command, workers",
    [("tune", "100000"), ("tune", "0"), ("campaign", "0"), ("campaign", "-1"), ("campaign", "100000")],
)
def test_worker_counts_outside_the_stated_limit_are_refused(fmu_dir, tmp_path, cli, command, workers):
    refused(
        cli(command, "--fmu-dir", fmu_dir, "--workers", workers, "--out", "never"),
        [f"--workers {workers} must be a whole number from 1 to", "4 per core"],
    )
    assert not (tmp_path / "never").exists()
