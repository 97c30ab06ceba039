"""Campaigns that answer validation questions (issue 27): every share with its exact
(Clopper-Pearson) interval, in summary.json, the CLI summary and the report, checked against the
interval's definition by beta quantiles; which parameter drives a metric (Sobol indices from a
Saltelli design, rank correlations otherwise), checked against known answers and SALib's own
analysis of the same rows."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import beta

from analysis.metrics import share_interval


def clopper_pearson(k: int, n: int, confidence: float) -> tuple[float, float]:
    """The interval by its definition: the beta quantiles at (1 - confidence) / 2 on each side."""
    alpha = 1 - confidence
    low = 0.0 if k == 0 else beta.ppf(alpha / 2, k, n - k + 1)
    high = 1.0 if k == n else beta.ppf(1 - alpha / 2, k + 1, n - k)
    return low, high


@pytest.mark.parametrize("confidence", [0.95, 0.9, 0.99])
@pytest.mark.parametrize(("k", "n"), [(0, 1), (0, 12), (12, 12), (1, 2), (28, 30), (3, 7), (500, 1000)])
def test_share_interval_is_the_exact_interval(k, n, confidence):
    low, high = share_interval(k, n, confidence)
    want = clopper_pearson(k, n, confidence)
    np.testing.assert_allclose((low, high), want, rtol=1e-9, atol=1e-12)
    assert 0.0 <= low <= k / n <= high <= 1.0


def test_the_issues_example_and_no_runs():
    low, high = share_interval(28, 30)  # "with 30 runs the exact 95 % interval on a 93 % share is about 78-99 %"
    assert round(low, 2) == 0.78 and round(high, 2) == 0.99
    assert all(math.isnan(v) for v in share_interval(0, 0))


@pytest.fixture(scope="module")
def campaign(native_dir, tmp_path_factory):
    """A 6-run campaign of the three default controllers on the native FMUs, with requirements
    that some runs meet and some do not, and a 90 % level."""
    folder = tmp_path_factory.mktemp("intervals")
    (folder / "c.toml").write_text(
        "[campaign]\nruns = 6\nstop = 3.0\nsampler = 'lhs'\nconfidence = 0.9\n"
        "[campaign.requirements]\npeak_abs_u = 35.0\nmax_abs_e_after_2s = 0.12\n"
    )
    run = subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", "campaign", "--config", "c.toml", "--fmu-dir", str(native_dir)]
        + ["--workers", "1", "--no-report", "--out", "c"],
        cwd=folder,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    return folder / "c", run.stdout


def test_summary_and_cli_give_each_share_its_interval(campaign):
    import csv

    folder, stdout = campaign
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["confidence"] == 0.9
    with open(folder / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    for name, entry in summary["controllers"].items():
        mine = [r for r in rows if r["controller"] == name]
        failed = sum(r["status"] != "ok" for r in mine)
        assert entry["failed_share_ci"] == pytest.approx(clopper_pearson(failed, len(mine), 0.9), abs=1e-12)
    cells = set()
    for metric, record in summary["requirements"].items():
        for name, (low, high) in record["share_met_ci"].items():
            mine = [r for r in rows if r["controller"] == name]
            met = sum(r["status"] == "ok" and float(r[metric]) <= record["limit"] for r in mine)
            assert record["share_met"][name] == met / len(mine)
            assert (low, high) == pytest.approx(clopper_pearson(met, len(mine), 0.9), abs=1e-12), (metric, name)
            cells.add(met)
            printed = f"{name} {met / len(mine):.0%} ({low:.0%}-{high:.0%})".replace("%-", "-")
            assert printed in stdout, (printed, stdout)
    assert len(cells) > 1, "the requirements should split the runs, else the test shows little"
    assert "exact 90% interval" in stdout


def test_the_level_is_no_setting_of_the_runs_and_a_bad_one_is_refused(native_dir, tmp_path):
    from orchestrator.campaign import CampaignSettings

    assert CampaignSettings(confidence=0.8).campaign_id == CampaignSettings().campaign_id
    for value in ("1.5", "0", "true", "'high'"):
        (tmp_path / "c.toml").write_text(f"[campaign]\nruns = 2\nconfidence = {value}\n")
        run = subprocess.run(
            [sys.executable, "-m", "orchestrator.cli", "campaign", "--config", "c.toml", "--fmu-dir", str(native_dir)]
            + ["--out", "c"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
        )
        assert run.returncode == 2 and "campaign.confidence" in run.stderr and "c.toml" in run.stderr, run.stderr
        assert len(run.stderr.strip().splitlines()) == 1 and not (tmp_path / "c").exists()


def test_the_report_shows_the_intervals_in_tables_and_as_error_bars(tmp_path):
    """On tests/test_report.py's synthetic campaign (no FMU): a 90 % level read from summary.json."""
    from test_report import PID, make_campaign

    from analysis.report import write_report

    rows = make_campaign(tmp_path, [PID], runs=5, failed={(PID["name"], 1), (PID["name"], 3)}, traces=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    limit = float(np.median([r["rmse"] for r in rows if r["status"] == "ok"]))
    summary["requirements"] = {"rmse": {"limit": limit, "share_met": {}}}
    summary["confidence"] = 0.9
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    page = write_report(tmp_path).read_text()

    def cell(k, n):
        low, high = clopper_pearson(k, n, 0.9)
        return f"{k / n:.1%} ({low:.1%}-{high:.1%})".replace("%-", "-")

    assert cell(2, 5) == "40.0% (7.6-81.1%)" and cell(2, 5) in page  # the failed share, 2 of 5
    met = sum(r["status"] == "ok" and r["rmse"] <= limit for r in rows)
    assert cell(met, 5) in page and "exact (Clopper-Pearson) 90% interval" in page
    png = tmp_path / "figures" / "requirements.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and 'src="figures/requirements.png"' in page


# --- sensitivity ----------------------------------------------------------------------------


def ishigami_indices(a: float = 7.0, b: float = 0.1) -> tuple[list[float], list[float]]:
    """The Ishigami function's first-order and total Sobol indices, analytically (Ishigami and
    Homma, 1990; Saltelli et al., Global Sensitivity Analysis: The Primer, 2008)."""
    pi = math.pi
    v1 = 0.5 * (1 + b * pi**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * pi**8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return [v1 / v, v2 / v, 0.0], [(v1 + v13) / v, v2 / v, v13 / v]


def test_sobol_indices_of_the_ishigami_function_through_the_campaigns_sampler():
    """The campaign's own draws (--sampler saltelli over [-pi, pi]^3) and analysis.sensitivity:
    the known indices, within each one's bootstrap interval and 0.05."""
    from analysis.sensitivity import sobol_indices
    from orchestrator.campaign import CampaignSettings, draw

    box = {f"plant.x{i}": [-math.pi, math.pi] for i in (1, 2, 3)}
    settings = CampaignSettings(runs=1024, sampler="saltelli", ranges=box, seed=3)
    points = np.array([[d[n] for n in box] for d in draw(settings)])
    assert points.shape == (1024 * 8, 3) == (settings.n_draws, 3)
    x1, x2, x3 = points.T
    y = np.sin(x1) + 7 * np.sin(x2) ** 2 + 0.1 * x3**4 * np.sin(x1)
    found = sobol_indices(box, y, 0.95, seed=3)
    first, total = ishigami_indices()
    for k, name in enumerate(box):
        assert abs(found["S1"][name] - first[k]) < max(0.05, found["S1_conf"][name]), (name, found)
        assert abs(found["ST"][name] - total[k]) < max(0.05, found["ST_conf"][name]), (name, found)


def _campaign(folder, native_dir, config: str, *flags: str):
    (folder / "c.toml").write_text(config)
    return subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", "campaign", "--config", "c.toml", "--fmu-dir", str(native_dir)]
        + ["--workers", "1", "--no-report", "--out", "c", *flags],
        cwd=folder,
        capture_output=True,
        text=True,
    )


SALTELLI = """[campaign]
runs = 8
sampler = "saltelli"
stop = 3.0
seed = 5
controllers = [{name = "PID", kind = "pid"}]
[campaign.ranges]
"plant.Da" = [0.06, 0.08]
"controller.u_max" = [1e5, 1e6]  # far above any control the loop asks for: it cannot matter
"""


def test_a_saltelli_campaign_gives_salibs_own_indices_and_none_to_a_parameter_that_cannot_matter(native_dir, tmp_path):
    import csv

    from SALib.analyze import sobol

    run = _campaign(tmp_path, native_dir, SALTELLI)
    assert run.returncode == 0, run.stderr
    found = json.loads((tmp_path / "c" / "sensitivity.json").read_text())
    assert found["method"] == "sobol" and found["parameters"] == ["plant.Da", "controller.u_max"]
    with open(tmp_path / "c" / "runs.csv") as f:
        rows = sorted(csv.DictReader(f), key=lambda r: int(r["run"]))
    assert len(rows) == 8 * (2 * 2 + 2) and all(r["status"] == "ok" for r in rows)
    problem = {"num_vars": 2, "names": found["parameters"], "bounds": [[0.06, 0.08], [1e5, 1e6]]}
    pid = found["controllers"]["PID"]
    for metric in ("rmse_after_2s", "max_abs_e_after_2s", "control_energy", "iae"):
        y = np.array([float(r[metric]) for r in rows])
        theirs = sobol.analyze(problem, y, calc_second_order=True, conf_level=0.95, seed=5)
        for key in ("S1", "ST", "S1_conf", "ST_conf"):
            np.testing.assert_allclose([pid[metric][key][n] for n in problem["names"]], theirs[key], rtol=1e-12)
        assert pid[metric]["ST"]["controller.u_max"] == 0.0 and pid[metric]["S1"]["controller.u_max"] == 0.0
        assert pid[metric]["ST"]["plant.Da"] > 0.3, (metric, pid[metric])
    # the same draws from the same seed: a resumed or repeated campaign is the same design
    draws = [json.loads(r["draws"]) for r in rows]
    assert {round(d["controller.u_max"]) for d in draws} != {100000}  # the range was drawn, not held


def test_the_saltelli_sampler_is_refused_without_a_power_of_2(native_dir, tmp_path):
    run = _campaign(tmp_path, native_dir, SALTELLI.replace("runs = 8", "runs = 10"))
    assert run.returncode == 2 and run.stderr.count("\n") == 1, run.stderr
    assert "campaign.runs = 10" in run.stderr and "power of 2" in run.stderr and "(e.g. 8)" in run.stderr
    assert not (tmp_path / "c").exists()


def test_any_other_sample_gets_rank_correlations_labelled_as_an_indicator(campaign):
    """The LHS campaign above: Spearman's rho of each metric with each drawn parameter, as scipy
    computes it from runs.csv."""
    import csv

    from scipy.stats import spearmanr

    folder, _ = campaign
    found = json.loads((folder / "sensitivity.json").read_text())
    assert found["method"] == "rank_correlation" and "not Sobol indices" in found["label"]
    with open(folder / "runs.csv") as f:
        rows = sorted(csv.DictReader(f), key=lambda r: int(r["run"]))
    for name, metrics in found["controllers"].items():
        mine = [r for r in rows if r["controller"] == name and r["status"] == "ok"]
        for parameter in found["parameters"]:
            x = [json.loads(r["draws"])[parameter] for r in mine]
            y = [float(r["rmse_after_2s"]) for r in mine]
            rho = spearmanr(x, y).statistic
            assert metrics["rmse_after_2s"]["spearman"][parameter] == pytest.approx(rho, abs=1e-12)


def test_the_report_shows_the_sensitivity(tmp_path):
    """A synthetic campaign (tests/test_report.py's) with a hand-written sensitivity.json."""
    from test_report import PID, make_campaign

    from analysis.report import write_report

    make_campaign(tmp_path, [PID], runs=4, traces=False)
    indices = {"S1": {"plant.Da": 0.61, "plant.b": 0.02}, "ST": {"plant.Da": 0.83, "plant.b": 0.05}}
    indices |= {"S1_conf": {"plant.Da": 0.1, "plant.b": 0.1}, "ST_conf": {"plant.Da": 0.2, "plant.b": 0.1}}
    found = {
        "method": "sobol",
        "label": "Sobol indices, hand-written",
        "parameters": ["plant.Da", "plant.b"],
        "confidence": 0.95,
        "controllers": {
            PID["name"]: {"rmse_after_2s": indices, "control_energy": {"error": "2 of 4 runs gave no value"}}
        },
    }
    (tmp_path / "sensitivity.json").write_text(json.dumps(found))
    page = write_report(tmp_path).read_text()
    assert "0.83 ± 0.2 (S1 0.61 ± 0.1)" in page and "n/a: 2 of 4 runs gave no value" in page
    assert (tmp_path / "figures" / "sensitivity.png").read_bytes()[:4] == b"\x89PNG"


# --- per-run cost ---------------------------------------------------------------------------


def test_each_row_records_its_stepping_time_and_real_time_factor(campaign):
    """The LHS campaign above (3 s at step 0.001 on the native FMUs): every ok row's steps took
    part of its wall time, and its real-time factor is the 3 simulated seconds over them; the
    summary holds both metrics' statistics."""
    import csv

    folder, _ = campaign
    with open(folder / "runs.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["status"] == "ok"]
    assert rows
    for r in rows:
        wall, stepping, factor = (float(r[k]) for k in ("wall_time_s", "stepping_time_s", "real_time_factor"))
        assert 0 < stepping < wall, r
        assert factor == pytest.approx(3.0 / stepping, rel=1e-6)
        assert factor > 10  # 3000 steps of four native FMUs in well under 0.3 s, even on a loaded machine
    summary = json.loads((folder / "summary.json").read_text())
    for entry in summary["controllers"].values():
        assert entry["metrics"]["stepping_time_s"]["n"] == entry["runs"] - entry["failed"]
        assert entry["metrics"]["real_time_factor"]["p50"] > 10
