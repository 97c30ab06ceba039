"""The `orchestrator` command as a user runs it: files written, errors one line, exit codes."""

import csv
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fmus import native_build

REQUIRED = [
    "time",
    "plant.x1",
    "plant.x2",
    "plant.y",
    "observer.xhat1",
    "observer.xhat2",
    "controller.u",
    "signals.yr",
    "signals.d",
]


def orchestrator(*args, cwd):
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd, capture_output=True, text=True)


def test_simulate_writes_results_figures_and_metrics(fmu_dir, tmp_path):
    run = orchestrator("simulate", "--fmu-dir", str(fmu_dir), "--stop", "5", "--out", "out", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    out = tmp_path / "out"
    with open(out / "result.csv") as f:
        rows = list(csv.reader(f))
    assert all(column in rows[0] for column in REQUIRED)
    assert len(rows) == 1 + 501 and float(rows[-1][0]) == 5.0
    assert {p.name for p in out.glob("*.png")} == {"states.png", "control.png", "tracking.png"}
    metrics = json.loads((out / "metrics.json").read_text())["metrics"]
    assert metrics["max_abs_e_after_2s"] < 0.05 and metrics["rmse"] > metrics["rmse_after_2s"]
    for word in ("rmse", "mae", "max_abs_e_after_2s", "iae", "itae", "ise", "control_energy", "estimation_error"):
        assert word in run.stdout
    # --no-figures: the same result files, no PNG
    bare = orchestrator(
        "simulate", "--fmu-dir", str(fmu_dir), "--stop", "5", "--no-figures", "--out", "bare", cwd=tmp_path
    )
    assert bare.returncode == 0 and "png" not in bare.stdout, bare.stderr
    assert not list((tmp_path / "bare").glob("*.png"))
    assert (tmp_path / "bare" / "result.csv").read_bytes() == (out / "result.csv").read_bytes()
    assert json.loads((tmp_path / "bare" / "metrics.json").read_text())["metrics"] == metrics


def test_verify_reports_the_error_against_solve_ivp(fmu_dir, tmp_path):
    run = orchestrator("simulate", "--fmu-dir", str(fmu_dir), "--stop", "3", "--verify", "--out", "v", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    verification = json.loads((tmp_path / "v" / "metrics.json").read_text())["verification"]
    assert verification["max_abs_y_error"] < 1e-3 and 1.6 < verification["error_ratio"] < 2.6
    assert "solve_ivp" in run.stdout


@pytest.mark.parametrize(
    "args, words",
    [
        (["--set", "observer.epsilo=0.1"], ["observer", "epsilo"]),
        (["--set", "epsilon=0.1"], ["--set", "component.parameter=value"]),
        (["--step", "0.0007"], ["whole number of steps"]),
        (["--config", "missing.toml"], ["missing.toml"]),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(fmu_dir, tmp_path, args, words):
    run = orchestrator("simulate", "--fmu-dir", str(fmu_dir), *args, "--out", "never", cwd=tmp_path)
    assert run.returncode == 2
    assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr
    assert all(w in run.stderr for w in words), run.stderr
    assert not (tmp_path / "never").exists()


def test_unknown_config_key_is_named(fmu_dir, tmp_path):
    (tmp_path / "loop.toml").write_text('[components]\nplant = "CSTRPlant"\n[experiment]\nstep_size = 0.01\n')
    run = orchestrator("simulate", "--fmu-dir", str(fmu_dir), "--config", "loop.toml", "--out", "o", cwd=tmp_path)
    assert run.returncode == 2 and "loop.toml" in run.stderr and "step_size" in run.stderr


def test_a_failed_run_is_data_exit_1(fmu_dir, tmp_path):
    # Valid values whose run diverges: u = 1e308 overflows the plant's state in its first step.
    run = orchestrator(
        "simulate",
        "--fmu-dir",
        str(fmu_dir),
        "--set",
        "controller.u_min=1e308",
        "--set",
        "controller.u_max=1e308",
        "--out",
        "f",
        cwd=tmp_path,
    )
    assert run.returncode == 1, run.stderr
    summary = json.loads((tmp_path / "f" / "metrics.json").read_text())
    assert summary["status"] == "failed" and summary["failure_component"] == "plant"
    for text in (summary["message"], run.stderr):
        assert "CSTRPlant 'plant'" in text and "became non-finite" in text, text
    assert (tmp_path / "f" / "result.csv").exists()


BAD_VALUES = [
    ({"observer.epsilon": "0"}, ["observer", "epsilon = 0.0", "must be > 0"]),
    ({"observer.epsilon": "-1"}, ["observer.epsilon = -1.0", "outside its range [0, inf)"]),
    ({"plant.Da": "nan"}, ["plant.Da = nan", "finite"]),
    ({"plant.Da": "-1"}, ["plant.Da = -1.0", "outside its range [0, inf)"]),
    ({"controller.u_min": "5", "controller.u_max": "1"}, ["controller", "u_min = 5.0 > u_max = 1.0", "u_min <= u_max"]),
]


def _refused_before_anything(run, tmp_path, out, words):
    assert run.returncode == 2, (run.returncode, run.stderr)
    assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr, run.stderr
    assert all(w in run.stderr for w in words), run.stderr
    assert not (tmp_path / out).exists()


@pytest.mark.parametrize("command", ["simulate", "tune", "export-ssp", "export-fmu"])
@pytest.mark.parametrize("values, words", BAD_VALUES)
def test_bad_values_are_refused_before_anything_runs_or_is_written(fmu_dir, tmp_path, command, values, words):
    if command == "tune":  # a tune takes fixed values from its config
        if "observer.epsilon" in values:
            pytest.skip("epsilon is a tuned gain: tune.bounds.epsilon is checked (tests/test_tune.py)")
        (tmp_path / "t.toml").write_text(
            "[tune]\nfixed = {" + ", ".join(f'"{k}" = {v}' for k, v in values.items()) + "}\n"
        )
        args = ["--config", "t.toml"]
    else:
        args = [a for k, v in values.items() for a in ("--set", f"{k}={v}")]
    out = {"export-ssp": "never.ssp", "export-fmu": "never.fmu"}.get(command, "never")
    budget = ["--wolves", "4", "--iterations", "1", "--workers", "1"] if command == "tune" else []
    run = orchestrator(command, "--fmu-dir", str(fmu_dir), *args, *budget, "--out", out, cwd=tmp_path)
    _refused_before_anything(run, tmp_path, out, words)


@pytest.mark.parametrize(
    "table, words",
    [
        (
            '[[campaign.controllers]]\nname = "x"\ngains = {epsilon = 0.0}\n',
            ["observer", "epsilon = 0.0", "must be > 0"],
        ),
        ('[[campaign.controllers]]\nname = "x"\ngains = {L2 = -5.0}\n', ["observer.L2 = -5.0", "outside its range"]),
        (
            'ranges = {"plant.Da" = [-0.01, 0.08]}\n',
            ["campaign.ranges.plant.Da", "-0.01", "outside its range [0, inf)"],
        ),
    ],
)
def test_a_campaign_with_bad_values_is_refused_when_read(fmu_dir, tmp_path, table, words):
    (tmp_path / "c.toml").write_text("[campaign]\nruns = 2\n" + table)
    run = orchestrator(
        "campaign", "--fmu-dir", str(fmu_dir), "--config", "c.toml", "--workers", "1", "--out", "never", cwd=tmp_path
    )
    _refused_before_anything(run, tmp_path, "never", words)


def test_build_and_bench_json(native_dir, tmp_path):
    # build/native holds the suite's native FMUs but Signals: the bench builds the missing one only
    (tmp_path / "build" / "native").mkdir(parents=True)
    for path in native_dir.glob("*.fmu"):
        if path.name != "Signals.fmu":
            shutil.copy2(path, tmp_path / "build" / "native")
    kept = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "build" / "native").glob("*.fmu")}
    run = orchestrator("build", "--out", "fmus", cwd=tmp_path)
    assert run.returncode == 0 and len(list((tmp_path / "fmus").glob("*.fmu"))) == 6
    run = orchestrator(
        "bench",
        "--json",
        "--repeats",
        "1",
        "--stop",
        "0.2",
        "--fmu-dir",
        "fmus",
        "--tune-iterations",
        "1",
        "--naive-evaluations",
        "2",
        "--skip",
        "optimizers",
        "--skip",
        "campaign",
        "--skip",
        "native",  # two paper-budget tunes and 500 runs: the bench's, not the suite's (tests/test_native.py)
        "--skip",
        "certificate",  # the proof's time: tests/test_certificate_proof.py
        "--skip",
        "overhead",  # paper-budget tunes and campaigns again: tests/test_overhead.py runs a small one
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    for key in (
        "cosim_us_per_step",
        "floor_us_per_step",
        "monolithic_us_per_step",
        "fresh_load_ms",
        "reset_ms",
        "tune_paper_budget_s",
        "tune_speedup_vs_naive",
        "native_cosim_us_per_step",
        "native_floor_us_per_step",
        "native_fresh_load_ms",
        "native_reset_ms",
        "native_restore_ms",
        "native_speedup",
    ):
        assert report[key] > 0, key
    native = tmp_path / "build" / "native"
    assert native_build.is_native(native / "Signals.fmu", "Signals")  # built when missing
    assert {p.name: p.stat().st_mtime_ns for p in native.glob("*.fmu") if p.name in kept} == kept  # the rest kept


def test_bench_without_the_test_extras_skips_the_gwo_rows_and_prints_json(fmu_dir, native_dir, tmp_path):
    # The main install has no mealpy or niapy: shadow both with packages that fail to import.
    for name in ("mealpy", "niapy"):
        (tmp_path / "shadow" / name).mkdir(parents=True)
        (tmp_path / "shadow" / name / "__init__.py").write_text(
            f"raise ModuleNotFoundError({'No module named ' + name!r}, name={name!r})\n"
        )
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator.cli",
            "bench",
            "--json",
            "--repeats",
            "1",
            "--stop",
            "0.2",
            "--fmu-dir",
            str(fmu_dir),
            "--native-dir",
            str(native_dir),  # built once for the suite (test_build_and_bench_json builds them when missing)
            "--skip",
            "tune",
            "--skip",
            "campaign",
            "--skip",
            "native",
            "--skip",
            "certificate",
            "--skip",
            "overhead",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(tmp_path / "shadow")},
    )
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout, parse_constant=lambda token: pytest.fail(f"not JSON: {token}"))
    assert report["cosim_us_per_step"] > 0 and "gwo_comparison" not in report
    assert "pip install -e '.[test]'" in report["gwo_comparison_skipped"]
    assert "Traceback" not in run.stderr and "mealpy and niapy not installed" in run.stderr


def test_smaller_things_a_user_noticed(fmu_dir, tmp_path):
    help_text = orchestrator("export-fmu", "--help", cwd=tmp_path).stdout
    assert "--algorithm" not in help_text and "--output-interval" not in help_text
    assert "campaign folder" in orchestrator("report", "--help", cwd=tmp_path).stdout
    bench_help = orchestrator("bench", "--help", cwd=tmp_path).stdout
    assert "repeatable" in bench_help and "folder of the FMUs" in bench_help
    assert "at least 4" in orchestrator("tune", "--help", cwd=tmp_path).stdout
    run = orchestrator("tune", "--fmu-dir", str(fmu_dir), "--wolves", "0", "--out", "t", cwd=tmp_path)
    assert (
        run.returncode == 2 and run.stderr.strip() == "orchestrator tune: error: --wolves 0 must be a whole number >= 4"
    )
    # simulate in a folder without FMUs builds them there and says so in one line.
    run = orchestrator("simulate", "--stop", "0.1", "--out", "s", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "orchestrator: building CSTRPlant, HighGainObserver" in run.stderr and "build/fmus" in run.stderr


def test_missing_or_stale_fmus_in_the_default_folder_are_built_first(fmu_dir, tmp_path):
    """README: without --fmu-dir, FMUs missing or stale in build/fmus are built before the run;
    the current ones are left as they are."""
    import shutil

    from fmpy import read_model_description

    build = tmp_path / "build" / "fmus"
    build.mkdir(parents=True)
    for name in ("CSTRPlant", "HighGainObserver", "FLController", "PIDController"):
        shutil.copy(fmu_dir / f"{name}.fmu", build)
    shutil.copy(fmu_dir / "Signals.fmu", build / "FLController.fmu")  # stale: another FMU's GUID; Signals missing
    kept = (build / "CSTRPlant.fmu").stat().st_mtime_ns
    run = orchestrator("simulate", "--stop", "0.1", "--out", "out", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    for name in ("Signals", "FLController"):
        rebuilt = read_model_description(str(build / f"{name}.fmu"), validate=False)
        assert rebuilt.guid == read_model_description(str(fmu_dir / f"{name}.fmu"), validate=False).guid, name
    assert (build / "CSTRPlant.fmu").stat().st_mtime_ns == kept


def test_report_command_writes_the_report_again(native_dir, tmp_path):
    """`orchestrator report DIR` rewrites DIR/report.html from the stored campaign; a folder
    without a campaign is one line and exit 2. Two of the three default designs (the third's
    figures and certificate were a quarter of the two reports' CPU; tests/test_report.py draws
    every kind)."""
    designs = "".join(
        f'[[campaign.controllers]]\nname = "{n}"\nkind = "{k}"\n'
        for n, k in (("HGO-FL (Table 2)", "fl"), ("PID", "pid"))
    )
    (tmp_path / "c.toml").write_text("[campaign]\nruns = 2\nstop = 1.0\n" + designs)
    campaign = orchestrator(
        "campaign", "--config", "c.toml", "--fmu-dir", str(native_dir), "--workers", "1", "--out", "c", cwd=tmp_path
    )
    assert campaign.returncode == 0, campaign.stderr
    first = (tmp_path / "c" / "report.html").read_text()
    (tmp_path / "c" / "report.html").unlink()
    report = orchestrator("report", "c", cwd=tmp_path)
    assert report.returncode == 0 and "report.html" in report.stdout, report.stderr
    again = (tmp_path / "c" / "report.html").read_text()

    def undated(page):
        return re.sub(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d", "", page)

    assert undated(again) == undated(first) and "HGO-FL (Table 2)" in again and "PID" in again
    missing = orchestrator("report", "nowhere", cwd=tmp_path)
    assert missing.returncode == 2 and "nowhere" in missing.stderr and "campaign.sqlite" in missing.stderr
    assert len(missing.stderr.strip().splitlines()) == 1


def test_simulate_of_a_loop_with_other_names_reads_its_roles(fmu_dir, tmp_path):
    """A system whose plant instance is `reactor` (as an FMU from another tool names it): its
    [signals] roles name reactor.y, so the metrics read that; a role naming a variable the FMU
    lacks is refused in one line naming the key and value, exit 2, and nothing is written."""
    from orchestrator import systems

    text = (Path(systems.__file__).parent / "paper_loop.toml").read_text()
    text = text.replace("plant.", "reactor.").replace("plant =", "reactor =")
    (tmp_path / "loop.toml").write_text(text)
    run = orchestrator(
        "simulate", "--fmu-dir", str(fmu_dir), "--config", "loop.toml", "--stop", "3", "--out", "o", cwd=tmp_path
    )
    assert run.returncode == 0, run.stderr
    assert "e = signals.yr - reactor.y" in run.stdout
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["metrics"]["max_abs_e_after_2s"] < 0.1
    (tmp_path / "bad.toml").write_text(text.replace('output = "reactor.y"', 'output = "reactor.T"'))
    run = orchestrator("simulate", "--fmu-dir", str(fmu_dir), "--study", "bad.toml", "--out", "never", cwd=tmp_path)
    assert run.returncode == 2, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr
    assert all(w in run.stderr for w in ("bad.toml", "signals.output", "'T'")), run.stderr
    assert not (tmp_path / "never").exists()


def _with_guid(source: Path, target: Path, guid: str) -> None:
    """A copy of the FMU at source whose modelDescription.xml carries another GUID (other sources)."""
    import zipfile

    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as new:
        for entry in old.infolist():
            data = old.read(entry)
            if entry.filename == "modelDescription.xml":
                data = re.sub(rb'guid="[^"]*"', f'guid="{guid}"'.encode(), data, count=1)
            new.writestr(entry, data)


@pytest.mark.parametrize("kind", ["pythonfmu", "native"])
def test_fmus_of_other_sources_in_a_named_folder_get_a_warning_with_the_build_that_renews_them(
    fmu_dir, native_dir, tmp_path, kind
):
    source = {"pythonfmu": fmu_dir, "native": native_dir}[kind]
    folder = tmp_path / "fmus"
    shutil.copytree(source, folder)
    _with_guid(source / "Signals.fmu", folder / "Signals.fmu", "00000000-0000-0000-0000-000000000000")
    run = orchestrator("simulate", "--fmu-dir", "fmus", "--stop", "0.1", "--no-figures", "--out", "o", cwd=tmp_path)
    build = {"pythonfmu": "orchestrator build --out", "native": "orchestrator build --native --out"}[kind]
    assert f"warning: Signals in fmus were built from other sources than these; `{build} fmus`" in run.stderr
