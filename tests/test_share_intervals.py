"""Every share a campaign reports carries its exact (Clopper-Pearson) interval: in summary.json,
the CLI's summary and the report. Checked against the interval's definition by beta quantiles,
not against scipy's binomtest that computes it."""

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
