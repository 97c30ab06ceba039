"""The campaign report on a synthetic campaign folder written with the folder contract's schema."""

from __future__ import annotations

import csv
import html
import json
import re
import shutil
import sqlite3
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from analysis.metrics import tracking_metrics  # noqa: E402
from analysis.report import load_campaign, write_report  # noqa: E402
from analysis.traces import RunTrace, TraceWriter  # noqa: E402
from orchestrator.study import builtin_study  # noqa: E402

COLUMNS = [
    "campaign",
    "controller",
    "run",
    "Da",
    "b",
    "gamma",
    "draws",
    "status",
    "reason",
    "rmse",
    "mae",
    "max_abs_e",
    "rmse_after_2s",
    "mae_after_2s",
    "max_abs_e_after_2s",
    "iae",
    "ise",
    "itae",
    "overshoot",
    "settling_time",
    "control_energy",
    "peak_abs_u",
    "estimation_error",
    "estimation_rmse",
    "wall_time_s",
    "stepping_time_s",
    "real_time_factor",
    "epsilon",
    "L1",
    "L2",
    "k_e",
    "scaling",
    "L3",
    "Kp",
    "Ki",
    "Kd",
]
TRACE_COLUMNS = [
    "time",
    "signals.yr",
    "plant.y",
    "controller.u",
    "plant.x1",
    "plant.x2",
    "observer.xhat1",
    "observer.xhat2",
]
RANGES = {"plant.Da": [0.06, 0.08], "plant.b": [7.5, 8.5], "plant.gamma": [18.0, 22.0]}
FL = {
    "name": "GWO-HGO",
    "kind": "fl",
    "gains": {"epsilon": 0.1, "L1": 10.0, "L2": 199.82, "k_e": 10.0},
    "tune": "tune/tune.json",
    "scaling": "paper",
}
PID = {
    "name": "PID <baseline>",
    "kind": "pid",
    "gains": {"Kp": 2.0, "Ki": 1.0, "Kd": 0.1},
    "tune": None,
    "scaling": None,
}
FAILURE = "CVode flag -4 <convergence test failed> at t = 3.2 & step halved"
HEADINGS = [
    "Campaign settings",
    "Inputs",
    "Runs and failures",
    "Summary dashboard (Fig. 14)",
    "Comparison with the paper's reported figures",
    "Tracking (Figs. 9-11)",
    "Error statistics (Fig. 12)",
    "Computational cost (Fig. 13)",
    "Spread of the metrics over the draws",
    "Per-controller statistics",
    "Worst runs",
    "Tuning convergence",
    "Robust-stability certificate",
]


def _trace(amplitude: float, tau: float, stop: float = 20.0) -> dict[str, np.ndarray]:
    """Analytic closed-loop-like signals: a decaying transient from y = 0 plus a disturbance ripple."""
    t = np.arange(0.0, stop + 1e-9, 0.05)
    yr = 4.0 + 0.5 * np.sin(0.5 * t)
    y = yr - 4.0 * np.exp(-t / tau) - amplitude * np.sin(2.0 * t)
    x1 = 0.5 * (1.0 - np.exp(-t))
    return {
        "time": t,
        "signals.yr": yr,
        "plant.y": y,
        "controller.u": 5.0 + np.sin(t) - 3 * np.exp(-t),
        "plant.x1": x1,
        "plant.x2": y,
        "observer.xhat1": x1 + 0.1 * np.exp(-5 * t),
        "observer.xhat2": y + 0.2 * np.exp(-5 * t),
    }


def make_campaign(
    folder: Path,
    controllers: list[dict],
    runs: int = 5,
    failed: set = frozenset(),
    traces: bool = True,
    summary: bool = True,
    tune: dict | None = None,
    compact: bool = True,
) -> list[dict]:
    """Write campaign.sqlite, runs.csv, (summary.json, traces.parquet, tune/) into folder; return the rows."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(7)
    settings = {
        "runs": runs,
        "sampler": "lhs",
        "seed": 7,
        "ranges": RANGES,
        "stop": 20.0,
        "step": 0.001,
        "controllers": controllers,
    }
    rows, run_traces = [], []
    all_draws = [{p: float(rng.uniform(*r)) for p, r in RANGES.items()} for _ in range(runs)]  # shared by all
    for k, ctrl in enumerate(controllers):
        for run, draws in enumerate(all_draws):
            row = dict.fromkeys(COLUMNS)
            row.update(
                campaign="c-test",
                controller=ctrl["name"],
                run=run,
                Da=draws["plant.Da"],
                b=draws["plant.b"],
                gamma=draws["plant.gamma"],
                draws=json.dumps(draws),
                wall_time_s=float(rng.uniform(0.2, 0.6)),
                scaling=ctrl["scaling"],
                **{g: v for g, v in ctrl["gains"].items()},
            )
            trace = _trace(amplitude=0.02 + 0.03 * k + 0.01 * run, tau=0.5 + 0.2 * k)
            if (ctrl["name"], run) in failed:
                row.update(status="failed", reason=FAILURE)
                trace = {c: v[trace["time"] <= 3.2] for c, v in trace.items()}
            else:
                samples = np.rec.fromarrays([trace[c] for c in TRACE_COLUMNS], names=TRACE_COLUMNS)
                m = tracking_metrics(samples, builtin_study().roles).as_dict()
                row.update(status="ok", reason="", **{c: m[c] for c in COLUMNS if c in m})
            values = np.column_stack([trace[c] for c in TRACE_COLUMNS])
            run_traces.append(RunTrace(ctrl["name"], run, tuple(TRACE_COLUMNS), values))
            rows.append(row)
    if traces:  # as a campaign writes them
        writer = TraceWriter(folder, {(r["controller"], r["run"]) for r in rows})
        writer.write(run_traces)
        if compact:  # else as a campaign stopped before its end leaves them: in traces.parts/
            writer.compact()
    con = sqlite3.connect(folder / "campaign.sqlite")
    con.execute("CREATE TABLE campaign(key TEXT PRIMARY KEY, value TEXT)")
    con.executemany(
        "INSERT INTO campaign VALUES (?, ?)", [("settings", json.dumps(settings)), ("campaign_id", "c-test")]
    )
    con.execute(f"CREATE TABLE runs({', '.join(COLUMNS)})")
    con.executemany(
        f"INSERT INTO runs VALUES ({', '.join('?' * len(COLUMNS))})", [[r[c] for c in COLUMNS] for r in rows]
    )
    con.commit()
    con.close()
    with open(folder / "runs.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        writer.writerows([["" if r[c] is None else r[c] for c in COLUMNS] for r in rows])
    if summary:
        stats = {}
        for ctrl in controllers:
            mine = [r for r in rows if r["controller"] == ctrl["name"]]
            ok = [r for r in mine if r["status"] == "ok"]
            stats[ctrl["name"]] = {
                "runs": len(mine),
                "failed": len(mine) - len(ok),
                "failed_share": (len(mine) - len(ok)) / len(mine),
                "metrics": {"rmse": {"mean": float(np.mean([r["rmse"] for r in ok]))}},
            }
        (folder / "summary.json").write_text(
            json.dumps({"controllers": stats, "campaign_id": "c-test", "settings": settings})
        )
    if tune is not None:
        (folder / "tune").mkdir()
        (folder / "tune" / "tune.json").write_text(json.dumps(tune))
        with open(folder / "tune" / "convergence.csv", "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["iteration", "best_J", "epsilon", "L1", "L2", "k_e"])
            for i in range(1, 11):
                writer.writerow([i, 10.0 / i + 1.0, 0.1 + 0.05 / i, 10 + 2 / i, 199.82 - 5 / i, 10 - 1 / i])
    return rows


@pytest.fixture(scope="module")
def certificate() -> dict:
    """A real certificate record (small search), so the report reads Certificate.to_dict()'s keys."""
    from tuning.robust import certify

    return certify(0.1, 10.0, 199.82, 10.0, n_operating_points=1, n_grid=2, n_samples=5, method="search").to_dict()


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, certificate) -> tuple[Path, list[dict], str]:
    folder = tmp_path_factory.mktemp("campaign")
    tune = {
        "best": FL["gains"],
        "J": 1.234,
        "terms": {"itae": 1.0, "estimation": 0.2, "effort": 0.034},
        "evaluations": 300,
        "iterations": 10,
        "wall_time_s": 42.0,
        "certificate": certificate,
    }
    rows = make_campaign(folder, [FL, PID], failed={(PID["name"], 3)}, tune=tune)
    return folder, rows, write_report(folder).read_text(encoding="utf-8")


def _section(page: str, title: str) -> str:
    """The HTML of one section, from its heading to the next section."""
    start = page.index(f"<h2>{html.escape(title)}</h2>")
    end = page.find("<section", start)
    return page[start:] if end < 0 else page[start:end]


def _stats_row(values: list[float], label: str = "RMSE") -> str:
    """The statistics-table row of a metric, computed independently with numpy."""
    v = np.array(values)
    numbers = [v.mean(), v.std(ddof=1), v.min(), v.max(), *np.percentile(v, [5, 50, 95])]
    cells = "".join(f'<td class="n">{x:.4g}</td>' for x in numbers)
    return f'<tr><td>{label}</td>{cells}<td class="n">{v.size}</td></tr>'


def test_synthetic_schema_is_the_stores():
    from orchestrator.store import COLUMNS as STORED

    assert tuple(COLUMNS) == STORED


def test_report_has_every_section_and_valid_figures(campaign):
    folder, _, page = campaign
    assert (folder / "report.html").exists()
    for heading in HEADINGS:
        assert f"<h2>{html.escape(heading)}</h2>" in page, heading
    assert "<script" not in page.lower() and "could not be drawn" not in page
    sources = re.findall(r'<img src="([^"]+)"', page)
    assert len(sources) >= 10
    for src in sources:
        assert src.startswith("figures/") and "://" not in src
        png = folder / src
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", src
        assert min(plt.imread(png).shape[:2]) > 200, src
    for expected in (
        "dashboard.png",
        "error_statistics.png",
        "wall_time.png",
        "metric_boxes.png",
        "tracking_overlay.png",
        "tracking_0_GWO_HGO.png",
        "worst_1_PID__baseline_.png",
        "tune_0_GWO_HGO/convergence.png",
        "tune_0_GWO_HGO/gains.png",
    ):
        assert f"figures/{expected}" in sources, expected


def test_failures_are_counted_listed_and_excluded(campaign):
    _, rows, page = campaign
    runs = _section(page, "Runs and failures")
    assert html.escape(FAILURE) in runs and FAILURE not in page  # shown, and escaped
    assert html.escape(PID["name"]) in runs and "<baseline>" not in page
    assert "20.0%" in runs and "0.0%" in runs
    assert "to t = 3.2 s" in runs  # the failed run's partial trace
    ok = [r["rmse"] for r in rows if r["controller"] == PID["name"] and r["status"] == "ok"]
    assert len(ok) == 4
    stats = _section(page, "Per-controller statistics")
    assert _stats_row(ok) in stats.split(f"<h3>{html.escape(PID['name'])}</h3>")[1]


def test_statistics_equal_numpy_on_the_rows(campaign):
    _, rows, page = campaign
    stats = _section(page, "Per-controller statistics")
    for name, label, metric in (
        (FL["name"], "RMSE", "rmse"),
        (FL["name"], "max |e|", "max_abs_e"),
        (FL["name"], "wall time per run [s]", "wall_time_s"),
    ):
        values = [r[metric] for r in rows if r["controller"] == name and r["status"] == "ok"]
        part = stats.split(f"<h3>{name}</h3>")[1].split("<h3>")[0]
        assert _stats_row(values, html.escape(label)) in part, metric
    errors = _section(page, "Error statistics (Fig. 12)")
    fl = np.array([r["rmse"] for r in rows if r["controller"] == FL["name"]])
    assert f"{fl.mean():.4g} ± {fl.std(ddof=1):.4g}" in errors
    assert "disagrees" not in page  # summary.json matches the rows


def test_paper_comparison_worst_run_tuning_and_certificate(campaign, certificate):
    _, rows, page = campaign
    paper = _section(page, "Comparison with the paper's reported figures")
    for number in ("0.498", "0.536", "0.479", "0.516", "0.799", "0.827"):
        assert number in paper
    assert "figures to beat, not to reproduce" in paper and "contradict each other" in paper
    worst = _section(page, "Worst runs")
    fl = [r for r in rows if r["controller"] == FL["name"]]
    top = max(fl, key=lambda r: r["rmse_after_2s"])
    assert f"Run {top['run']} (largest RMSE (t ≥ 2 s)) drew:" in worst
    assert f"{top['Da']:.4g}" in worst and "plant.gamma" in worst
    settings = _section(page, "Campaign settings")
    assert "lhs" in settings and "L2 = 199.8" in settings and "Kp = 2" in settings
    conv = _section(page, "Tuning convergence")
    assert "1.234" in conv and "300" in conv and "no tune.json given" in conv
    cert = _section(page, "Robust-stability certificate")
    assert '<span class="ok">robust</span>' in cert
    assert f"{certificate['kharitonov']['worst_real_part']:.4g}" in cert
    dk = certificate["first_order"]["dk"]
    assert f"[{dk[0]:.4g}, {dk[1]:.4g}]" in cert
    assert f"{certificate['hull']['upper'][0]:.4g}" in cert
    assert "Not applicable" in cert.split(html.escape(PID["name"]))[1]  # the PID: no Kharitonov test


def test_every_fl_and_ehgo_design_is_certified_from_its_gains_without_a_tune_json(tmp_path):
    """Designs without a tune.json: the HGO-FL one gets its proof (docs/certificate.md's bound),
    the EHGO-FL one the EHGO-FL proof beside it. One campaign for both: a report draws every
    figure."""
    from fmus.components.problem import EHGO_DESIGN

    ehgo = {"name": "EHGO <design>", "kind": "ehgo", "gains": dict(EHGO_DESIGN), "tune": None, "scaling": "paper"}
    table2 = {**FL, "name": "Table 2", "tune": None}
    make_campaign(tmp_path / "c", [table2, ehgo], runs=2)
    cert = _section(write_report(tmp_path / "c").read_text(encoding="utf-8"), "Robust-stability certificate")
    hgo_part, ehgo_part = cert.split(f"<h3>{html.escape(ehgo['name'])}</h3>")
    assert "no tune.json given" not in cert
    assert "Computed for this report" in hgo_part and "<td>HGO-FL</td>" in hgo_part
    assert '<span class="ok">robust</span>' in hgo_part and "<td>proof</td>" in hgo_part  # the default method
    assert "guaranteed margin" in hgo_part and ">-0.5056</td>" in hgo_part  # docs/certificate.md bound
    assert "Computed for this report" in ehgo_part and "<td>EHGO-FL</td>" in ehgo_part
    assert "<td>proof</td>" in ehgo_part and '<span class="ok">robust</span>' in ehgo_part
    assert "L3 = 3e+04" in ehgo_part  # the design it certified


def test_runs_csv_stands_in_for_a_missing_sqlite(campaign, tmp_path):
    folder, _, _ = campaign
    copy = tmp_path / "copy"
    shutil.copytree(
        folder, copy, ignore=shutil.ignore_patterns("figures", "report.html", "campaign.sqlite", "traces.parquet")
    )
    from_db, from_csv = load_campaign(folder), load_campaign(copy)
    assert from_csv.source == "runs.csv" and any("campaign.sqlite is missing" in n for n in from_csv.notes)
    assert from_csv.settings == from_db.settings  # from summary.json
    assert from_csv.controllers == from_db.controllers
    key = lambda r: (r["controller"], r["run"])  # noqa: E731
    for a, b in zip(sorted(from_db.runs, key=key), sorted(from_csv.runs, key=key), strict=True):
        assert a.keys() == b.keys()
        for k in a:
            assert a[k] == b[k] or (isinstance(a[k], float) and np.isnan(a[k]) and np.isnan(b[k])), k


def test_missing_inputs_are_named(tmp_path):
    lone = dict(FL, name="FL only", tune="nowhere/tune.json")
    make_campaign(tmp_path, [lone], runs=3, traces=False, summary=False)
    page = write_report(tmp_path).read_text(encoding="utf-8")
    for heading in HEADINGS:
        assert f"<h2>{html.escape(heading)}</h2>" in page
    assert "No traces.parquet" in page and "No traces of ok runs" in page
    assert "tune.json not found at nowhere/tune.json" in page
    assert "No tune.json for any controller" in page
    assert "summary.json is missing" in page
    for src in re.findall(r'<img src="([^"]+)"', page):
        assert (tmp_path / src).exists()


def test_a_stopped_campaigns_traces_are_read_from_their_parts_and_said_so(tmp_path):
    """A campaign stopped before it compacted its traces has traces.parts/ and no traces.parquet:
    the report draws from the parts, lists them among its inputs, and does not say the traces
    are missing."""
    make_campaign(tmp_path, [FL], runs=2, compact=False)
    assert not (tmp_path / "traces.parquet").exists() and (tmp_path / "traces.parts").is_dir()
    page = write_report(tmp_path).read_text(encoding="utf-8")
    inputs = _section(page, "Inputs")
    assert "traces.parts/" in inputs and "No traces.parquet" not in page
    assert f"<td>traces of {html.escape(FL['name'])}</td><td>2 runs</td>" in inputs


def test_the_dashboard_leads_with_figures_that_differ_and_never_outlines_a_tie():
    from analysis.campaign_plots import unique_lowest
    from analysis.metrics import sample_std
    from analysis.report import DASHBOARD

    # max |e| over the whole horizon is yr(0) - y(0) = 4 for every controller: not a headline.
    assert "max_abs_e" not in DASHBOARD and DASHBOARD[:2] == ("rmse_after_2s", "max_abs_e_after_2s")
    assert {"control_energy", "peak_abs_u"} <= set(DASHBOARD)
    assert unique_lowest(np.array([4.0, 4.0, 4.0])) is None
    assert unique_lowest(np.array([0.0, 0.0])) is None  # nothing failed anywhere
    assert unique_lowest(np.array([0.2, 0.1, np.nan])) == 1
    assert unique_lowest(np.array([np.nan, np.nan])) is None
    # A spread of rounding noise is no spread; a real one is numpy's.
    peak = np.full(30, 31.999999999999996)
    peak[::3] = 32.0
    assert np.std(peak, ddof=1) > 0 and sample_std(peak) == 0.0
    values = np.array([0.1, 0.2, 0.4])
    assert sample_std(values) == np.std(values, ddof=1)
