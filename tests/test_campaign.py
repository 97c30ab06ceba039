"""Monte Carlo campaigns on the local engine: draws, rows, resume, refusals."""

import csv
import json
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
from contextlib import closing

import numpy as np
import pyarrow.parquet as pq
import pytest
from waiting import DEADLINE_S, signal_when

from analysis.traces import PARTS, TRACES, RunTrace, TraceWriter, read_traces
from orchestrator.campaign import CampaignSettings, draw, run_campaign
from orchestrator.controllers import ControllerSpec
from orchestrator.reference import solve_reference
from orchestrator.store import COLUMNS, COST_METRICS

SHORT = dict(runs=4, stop=3.0)
REQUIRED = [
    "controller",
    "run",
    "Da",
    "b",
    "gamma",
    "status",
    "rmse",
    "mae",
    "max_abs_e",
    "rmse_after_2s",
    "max_abs_e_after_2s",
    "iae",
    "ise",
    "itae",
    "overshoot",
    "settling_time",
    "control_energy",
    "peak_abs_u",
    "wall_time_s",
    "stepping_time_s",
    "real_time_factor",
    "epsilon",
    "L1",
    "L2",
    "k_e",
    "scaling",
    "Kp",
    "Ki",
    "Kd",
]


def _rows(folder):
    db = sqlite3.connect(folder / "campaign.sqlite")
    rows = db.execute(
        "SELECT controller, run, Da, b, gamma, status, rmse, itae, control_energy FROM runs ORDER BY controller, run"
    ).fetchall()
    db.close()
    return rows


@pytest.mark.parametrize("sampler", ["random", "lhs", "sobol"])
def test_draws_fill_the_box_and_repeat_with_the_seed(sampler):
    settings = CampaignSettings(runs=16, sampler=sampler, seed=3)
    draws = draw(settings)
    assert len(draws) == 16 and draws == draw(settings) and draws != draw(CampaignSettings(runs=16, sampler=sampler))
    for name, (low, high) in settings.ranges.items():
        values = np.array([d[name] for d in draws])
        assert values.min() >= low and values.max() <= high and values.max() - values.min() > 0.5 * (high - low)
    if sampler == "lhs":  # one draw per stratum in every dimension
        for name, (low, high) in settings.ranges.items():
            strata = np.floor((np.array([d[name] for d in draws]) - low) / (high - low) * 16)
            assert sorted(strata) == list(range(16))


def test_vertices_and_cases():
    assert len(draw(CampaignSettings(sampler="vertices"))) == 8
    cases = ({"plant.Da": 0.061}, {"plant.Da": 0.079})
    assert draw(CampaignSettings(sampler="cases", cases=cases, ranges={})) == [dict(c) for c in cases]


def test_campaign_rows_metrics_and_summary(fmu_dir, tmp_path):
    settings = CampaignSettings(**SHORT)
    summary = run_campaign(settings, tmp_path / "c", fmu_dir=fmu_dir, workers=1)
    with open(tmp_path / "c" / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert set(REQUIRED) <= set(rows[0]) and len(rows) == 12  # 4 draws x the 3 default designs
    assert {r["controller"] for r in rows} == {"HGO-FL (Table 2)", "EHGO-FL (tuned)", "PID"}
    fl = [r for r in rows if r["controller"] == "HGO-FL (Table 2)"]
    pid = [r for r in rows if r["controller"] == "PID"]
    assert [r["Da"] for r in fl] == [r["Da"] for r in pid]  # every controller on the same draws
    assert float(fl[0]["epsilon"]) == 0.1 and pid[0]["epsilon"] == "" and float(pid[0]["Kp"]) == 8.0
    ehgo = [r for r in rows if r["controller"] == "EHGO-FL (tuned)"]
    assert [r["Da"] for r in ehgo] == [r["Da"] for r in fl] and fl[0]["L3"] == "" and float(ehgo[0]["L3"]) > 0
    # The extended observer cancels the disturbance the HGO-FL design leaves (after the transient).
    assert max(float(r["max_abs_e_after_2s"]) for r in ehgo) < 0.2 * min(float(r["max_abs_e_after_2s"]) for r in fl)
    # One run against the monolithic loop with the same drawn plant (independent integration).
    first = fl[0]
    times = np.linspace(0.0, 3.0, 301)
    ref = solve_reference(
        times, {"plant.Da": float(first["Da"]), "plant.b": float(first["b"]), "plant.gamma": float(first["gamma"])}
    )
    e = (4 + 0.5 * np.sin(0.5 * times)) - ref["plant.y"]
    assert float(first["rmse"]) == pytest.approx(np.sqrt(np.mean(e**2)), rel=2e-3)
    assert float(first["itae"]) == pytest.approx(np.trapezoid(times * np.abs(e), times), rel=2e-2)
    # The summary is the statistics of the stored rows.
    rmse = np.array([float(r["rmse"]) for r in fl])
    stats = summary["controllers"]["HGO-FL (Table 2)"]["metrics"]["rmse"]
    assert stats["mean"] == pytest.approx(rmse.mean()) and stats["std"] == pytest.approx(rmse.std(ddof=1))
    assert stats["p95"] == pytest.approx(np.percentile(rmse, 95))
    assert json.loads((tmp_path / "c" / "summary.json").read_text())["controllers"]["PID"]["failed"] == 0
    traces = read_traces(tmp_path / "c")  # one file, a trace per run, every TRACE_INTERVAL of the 3 s
    assert sorted(traces) == sorted((r["controller"], int(r["run"])) for r in rows)
    assert traces["PID", 3]["time"][-1] == pytest.approx(3.0) and len(traces["PID", 3]["time"]) == 61
    assert not list((tmp_path / "c").glob("traces*/"))  # no CSVs, no parts left


def test_workers_do_not_change_the_table(fmu_dir, tmp_path):
    settings = CampaignSettings(**SHORT, sampler="lhs", seed=2)
    run_campaign(settings, tmp_path / "one", fmu_dir=fmu_dir, workers=1)
    run_campaign(settings, tmp_path / "two", fmu_dir=fmu_dir, workers=2)
    assert _rows(tmp_path / "one") == _rows(tmp_path / "two")


def test_a_failing_run_is_a_row_with_its_reason(fmu_dir, tmp_path):
    # Run 0 diverges (a plant starting at x2 = 1e300); run 1 draws Da outside its range.
    cases = ({"plant.x2_0": 1e300}, {"plant.Da": -0.5})
    fl = ControllerSpec("fl", "fl", {"epsilon": 0.1, "L1": 10.0, "L2": 199.82, "k_e": 10.0}, scaling="paper")
    settings = CampaignSettings(sampler="cases", cases=cases, ranges={}, stop=2.0, controllers=(fl,))
    summary = run_campaign(settings, tmp_path / "f", fmu_dir=fmu_dir)
    assert [r[5] for r in _rows(tmp_path / "f")] == ["failed", "failed"]
    db = sqlite3.connect(tmp_path / "f" / "campaign.sqlite")
    diverged, refused = [r[0] for r in db.execute("SELECT reason FROM runs ORDER BY run")]
    # The reason is the failing instance's own message (it names the instance it came from).
    assert re.match(r"failed at t = 0 in (\w+): fmi2DoStep failed: \w+ '\1': .*became non-finite", diverged), diverged
    assert "refused before the first step" in refused and "plant.Da = -0.5" in refused and "[0, inf)" in refused
    assert summary["controllers"]["fl"]["failed_share"] == 1.0


# Two controllers x 6 runs = 12 (the default comparison has three designs; two keep the test short).
STOPPED_CAMPAIGN = (
    '[campaign]\nruns = 6\nstop = 4.0\nsampler = "sobol"\nseed = 1\n'
    '[[campaign.controllers]]\nname = "HGO-FL (Table 2)"\nkind = "fl"\n'
    '[[campaign.controllers]]\nname = "PID"\nkind = "pid"\n'
)


def _campaign_command(fmu_dir):
    return [
        sys.executable,
        "-m",
        "orchestrator.cli",
        "campaign",
        "--config",
        "c.toml",
        "--fmu-dir",
        str(fmu_dir),
        "--workers",
        "1",
        "--no-report",  # the report is tests/test_report.py's
    ]


def _table(folder):
    """Every column of every stored run, in order."""
    with closing(sqlite3.connect(folder / "campaign.sqlite")) as db:
        return [
            dict(zip(COLUMNS, row, strict=True))
            for row in db.execute(f"SELECT {', '.join(COLUMNS)} FROM runs ORDER BY controller, run").fetchall()
        ]


def _results(table):
    """The rows without what was measured (wall and stepping times, real-time factor): every other
    column is a result."""
    return [{k: v for k, v in row.items() if k not in COST_METRICS} for row in table]


@pytest.fixture(scope="module")
def whole_campaign(fmu_dir, tmp_path_factory):
    folder = tmp_path_factory.mktemp("whole_campaign")
    (folder / "c.toml").write_text(STOPPED_CAMPAIGN)
    whole = subprocess.run(_campaign_command(fmu_dir) + ["--out", "whole"], cwd=folder, capture_output=True, text=True)
    assert whole.returncode == 0, whole.stderr
    assert "report" not in whole.stdout and not (folder / "whole" / "report.html").exists()  # --no-report
    return folder / "whole"


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGINT], ids=["SIGKILL", "SIGINT"])
def test_a_stopped_campaign_resumes_to_the_same_table_without_redoing_runs(fmu_dir, tmp_path, whole_campaign, signum):
    """Killed, or Ctrl-C: the finished runs stay stored as they were (wall times included),
    --resume runs only the missing ones (counted from its progress lines) and the table equals
    the uninterrupted campaign's in every column."""
    (tmp_path / "c.toml").write_text(STOPPED_CAMPAIGN)
    database = tmp_path / "cut" / "campaign.sqlite"

    def stored():
        try:
            with closing(sqlite3.connect(f"file:{database}?mode=ro", uri=True, timeout=1)) as db:
                return db.execute("SELECT count(*) FROM runs").fetchone()[0]
        except sqlite3.OperationalError:  # not created yet, or locked for a moment
            return 0

    process = subprocess.Popen(
        _campaign_command(fmu_dir) + ["--out", "cut"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    at_signal = signal_when(process, lambda: stored() >= 2 and stored(), signum, "two stored runs")
    _, stderr = process.communicate(timeout=DEADLINE_S)
    if signum == signal.SIGINT:  # stops after the run in flight, stored, with one line
        assert process.returncode == 130 and "interrupted" in stderr and "Traceback" not in stderr, stderr
    else:
        assert process.returncode == -signal.SIGKILL
    partial = _table(tmp_path / "cut")
    assert at_signal <= len(partial) <= at_signal + 1 < 12
    resumed = subprocess.run(
        _campaign_command(fmu_dir) + ["--out", "cut", "--resume"], cwd=tmp_path, capture_output=True, text=True
    )
    assert resumed.returncode == 0, resumed.stderr
    done = [int(m) for m in re.findall(r"campaign: (\d+)/12 runs", resumed.stderr)]
    assert done == list(range(len(partial) + 1, 13)), resumed.stderr  # only the missing runs ran
    table = _table(tmp_path / "cut")
    assert [row for row in table if row in partial] == partial  # the stored runs, untouched
    assert _results(table) == _results(_table(whole_campaign))
    _assert_same_traces(tmp_path / "cut", whole_campaign)


def _trace_rows(folder) -> int:
    return pq.read_metadata(folder / TRACES).num_rows


def _assert_same_traces(folder, whole):
    """Every stored run has its trace once (no more samples in the file than the uninterrupted
    campaign's), equal to the uninterrupted campaign's to the bit, and no part is left over."""
    got, want = read_traces(folder), read_traces(whole)
    assert sorted(got) == sorted((row["controller"], row["run"]) for row in _table(folder)) == sorted(want)
    assert _trace_rows(folder) == _trace_rows(whole)
    for key, trace in want.items():
        assert list(got[key]) == list(trace) and all(np.array_equal(got[key][c], trace[c]) for c in trace), key
    assert not (folder / PARTS).exists()


NATIVE_CAMPAIGN = "[campaign]\nruns = 3\nstop = 0.5\n"  # 9 runs of 0.5 s on the native FMUs


def test_a_resume_after_a_kill_between_a_trace_part_and_its_commit_keeps_every_trace_once(native_dir, tmp_path):
    """The two windows a kill -9 can hit in analysis.traces, rebuilt from a finished campaign:
    parts written, the last one's rows not committed (killed before run 2's commit): its runs
    run again and the stale part is dropped; then parts left beside the compacted traces.parquet
    (killed while compacting). Each --resume ends with every stored run's trace once."""
    (tmp_path / "c.toml").write_text(NATIVE_CAMPAIGN)
    command = _campaign_command(native_dir)
    run = subprocess.run(command + ["--out", "whole"], cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    cut, whole = tmp_path / "cut", tmp_path / "whole"
    shutil.copytree(whole, cut)
    everything = read_traces(cut)
    with closing(sqlite3.connect(cut / "campaign.sqlite")) as db, db:
        db.execute("DELETE FROM runs WHERE run = 2")
    (cut / TRACES).unlink()
    writer = TraceWriter(cut, set(everything))
    writer.write(
        [RunTrace(*key, tuple(t), np.column_stack(list(t.values()))) for key, t in everything.items() if key[1] < 2]
    )
    writer.write([RunTrace(*key, tuple(t), np.zeros((3, len(t)))) for key, t in everything.items() if key[1] == 2])
    resumed = subprocess.run(command + ["--out", "cut", "--resume"], cwd=tmp_path, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert re.findall(r"campaign: (\d+)/9 runs", resumed.stderr) == ["7", "8", "9"]  # run 2 of the 3 designs
    assert _results(_table(cut)) == _results(_table(whole))
    _assert_same_traces(cut, whole)
    (cut / PARTS).mkdir()
    shutil.copy(cut / TRACES, cut / PARTS / "000000.parquet")
    resumed = subprocess.run(command + ["--out", "cut", "--resume"], cwd=tmp_path, capture_output=True, text=True)
    assert resumed.returncode == 0 and not re.findall(r"campaign: \d+/9 runs", resumed.stderr), resumed.stderr
    _assert_same_traces(cut, whole)
    (cut / TRACES).write_bytes((cut / TRACES).read_bytes()[:5000])  # a damaged file is refused in one line
    refused = subprocess.run(command + ["--out", "cut", "--resume"], cwd=tmp_path, capture_output=True, text=True)
    last = refused.stderr.strip().splitlines()[-1]
    assert refused.returncode == 2 and "Traceback" not in refused.stderr, refused.stderr
    assert f"{cut.name}/{TRACES}: not a readable trace file" in last and "remove it" in last, last


def test_resume_refuses_other_settings_and_a_fresh_start_refuses_a_used_folder(fmu_dir, whole_campaign):
    command = _campaign_command(fmu_dir)
    other = subprocess.run(
        command + ["--out", "whole", "--resume", "--seed", "2"],
        cwd=whole_campaign.parent,
        capture_output=True,
        text=True,
    )
    assert other.returncode == 2 and "seed was 1, now 2" in other.stderr
    again = subprocess.run(command + ["--out", "whole"], cwd=whole_campaign.parent, capture_output=True, text=True)
    assert again.returncode == 2 and "already holds a campaign" in again.stderr


@pytest.mark.parametrize(
    "text, words",
    [
        ("[campaign]\nrunz = 3\n", ["campaign.runz"]),
        ('[campaign]\nranges = {"plant.Da" = [0.08, 0.06]}\n', ["campaign.ranges.plant.Da", "low 0.08 > high 0.06"]),
        ('[campaign]\nsampler = "halton"\n', ["campaign.sampler", "halton"]),
        ('[[campaign.controllers]]\nname = "GWO"\ntune = "missing/tune.json"\n', ["controllers[0].tune", "not found"]),
        ('[[campaign.controllers]]\nname = "x"\ngains = {Kp = 1.0}\n', ["controllers[0].gains.Kp"]),
    ],
)
def test_bad_configs_are_refused_before_any_run(fmu_dir, tmp_path, text, words):
    (tmp_path / "bad.toml").write_text(text)
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator.cli",
            "campaign",
            "--config",
            "bad.toml",
            "--fmu-dir",
            str(fmu_dir),
            "--out",
            "o",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and all(w in run.stderr for w in words), run.stderr
    assert "bad.toml" in run.stderr and len(run.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_controller_gains_from_a_tune_json(tmp_path):
    (tmp_path / "tune.json").write_text(
        json.dumps({"best": {"epsilon": 0.2, "L1": 5.0, "L2": 50.0, "k_e": 12.0}, "settings": {"controller": "fl"}})
    )
    spec = ControllerSpec.from_dict({"name": "GWO-HGO", "tune": "tune.json"}, tmp_path, 0)
    assert spec.kind == "fl" and spec.gains == {"epsilon": 0.2, "L1": 5.0, "L2": 50.0, "k_e": 12.0}
    assert spec.parameters()["controller.k_e"] == 12.0


def test_store_columns_are_the_documented_ones():
    assert set(REQUIRED) <= set(COLUMNS)


def test_sensor_noise_has_a_seed_per_run_and_reaches_the_loop(fmu_dir, tmp_path):
    settings = CampaignSettings(runs=2, stop=2.0, noise_std=0.05, controllers=CampaignSettings().controllers[:1])
    draws = draw(settings)
    assert draws[0]["plant.noise_seed"] != draws[1]["plant.noise_seed"] and draws == draw(settings)
    run_campaign(settings, tmp_path / "n", fmu_dir=fmu_dir)
    quiet = run_campaign(
        CampaignSettings(runs=2, stop=2.0, controllers=settings.controllers), tmp_path / "q", fmu_dir=fmu_dir
    )
    noisy_rows, quiet_rows = _rows(tmp_path / "n"), _rows(tmp_path / "q")
    assert all(n[2:5] == q[2:5] for n, q in zip(noisy_rows, quiet_rows, strict=True))  # the same plants
    assert all(n[6] != q[6] for n, q in zip(noisy_rows, quiet_rows, strict=True))  # the noise reaches the loop
    trace = read_traces(tmp_path / "n")["HGO-FL (Table 2)", 0]
    residual = trace["plant.y"] - trace["plant.x2"]
    assert 0.03 < np.std(residual[trace["time"] > 0.5]) < 0.07  # y = x2 + noise of the stated size
    assert quiet["controllers"]["HGO-FL (Table 2)"]["failed"] == 0


def _trace(folder, controller, run):
    """A stored run's trace (traces.parquet, or the parts of a campaign not yet compacted)."""
    return read_traces(folder)[controller, run]


def test_any_component_parameter_takes_a_range_and_reaches_its_fmu(fmu_dir, tmp_path):
    """docs/campaigns.md: any component.parameter can get a range (observer start, disturbance amplitude)."""
    ranges = {"plant.Da": (0.06, 0.08), "observer.xhat1_0": (0.0, 0.3), "signals.d_amplitude": (0.1, 0.5)}
    settings = CampaignSettings(runs=3, stop=1.0, ranges=ranges, controllers=CampaignSettings().controllers[:1])
    run_campaign(settings, tmp_path / "r", fmu_dir=fmu_dir)
    with closing(sqlite3.connect(tmp_path / "r" / "campaign.sqlite")) as db:
        stored = [json.loads(d) for (d,) in db.execute("SELECT draws FROM runs ORDER BY run")]
    assert stored == draw(settings) and len({d["observer.xhat1_0"] for d in stored}) == 3
    for run, drawn in enumerate(stored):
        assert set(drawn) >= set(ranges)
        trace = _trace(tmp_path / "r", "HGO-FL (Table 2)", run)
        assert trace["observer.xhat1"][0] == pytest.approx(drawn["observer.xhat1_0"], abs=1e-8)
    y = [_trace(tmp_path / "r", "HGO-FL (Table 2)", run)["plant.y"] for run in range(3)]
    assert not np.array_equal(y[0], y[1]) and not np.array_equal(y[1], y[2])


def test_every_controller_sees_the_same_sensor_noise_in_a_run(fmu_dir, tmp_path):
    """docs/campaigns.md: noise_std gives each run a noise seed of its own, the same for every controller:
    the sampled noise y - x2 is the same sequence under the FL loop and the PID."""
    settings = CampaignSettings(runs=2, stop=1.0, noise_std=0.05)
    run_campaign(settings, tmp_path / "n", fmu_dir=fmu_dir)
    noise = {(c, run): _trace(tmp_path / "n", c, run) for c in ("HGO-FL (Table 2)", "PID") for run in (0, 1)}
    noise = {key: t["plant.y"] - t["plant.x2"] for key, t in noise.items()}
    for run in (0, 1):
        np.testing.assert_allclose(noise["HGO-FL (Table 2)", run], noise["PID", run], atol=1e-12)  # y - x2 rounded
    assert np.std(noise["PID", 0] - noise["PID", 1]) > 0.05  # another run, other noise


@pytest.mark.parametrize(
    "values, line",
    [
        ({"runs": 0}, "campaign.runs = 0 must be a whole number >= 1"),
        ({"runs": True}, "campaign.runs = True must be a whole number >= 1"),
        ({"batch": 2.0}, "campaign.batch = 2.0 must be a whole number >= 1"),
        ({"noise_std": -0.1}, "campaign.noise_std = -0.1 must be a finite number >= 0"),
        ({"noise_std": float("nan")}, "campaign.noise_std = nan must be a finite number >= 0"),
    ],
)
def test_bad_counts_and_noise_are_refused_naming_the_key(values, line):
    from orchestrator.cosim.errors import ConfigError

    with pytest.raises(ConfigError) as refused:
        CampaignSettings(**values)
    assert str(refused.value) == line


def test_writing_traces_never_imports_pandas_and_reads_back_with_the_gaps_null(tmp_path):
    """A campaign's trace writes, while it runs, must not wait for pandas (pyarrow's pa.array imports
    it: 3-5 s on a loaded machine, which held up a Dask campaign's first rows; the compaction at the
    campaign's end may); the columns built from the numpy buffers read back as written, a column a
    controller lacks read as missing."""
    script = f"""
import sys
import numpy as np
from analysis.traces import RunTrace, TraceWriter
traces = [RunTrace("A", 0, ("time", "x"), np.array([[0.0, 1.5], [0.1, -2.0]])),
          RunTrace("B <b>", 3, ("time", "y"), np.array([[0.0, 7.0]]))]
writer = TraceWriter({str(tmp_path)!r}, {{("A", 0), ("B <b>", 3)}})
writer.write(traces)
print("pandas" in sys.modules)
writer.compact()
"""
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0 and run.stdout.strip() == "False", run.stderr + run.stdout
    table = pq.read_table(tmp_path / TRACES)
    assert table.column("controller").to_pylist() == ["A", "A", "B <b>"]
    assert table.column("run").to_pylist() == [0, 0, 3]
    assert table.column("x").to_pylist() == [1.5, -2.0, None] and table.column("y").to_pylist() == [None, None, 7.0]
    assert table.column("time").to_pylist() == [0.0, 0.1, 0.0]
