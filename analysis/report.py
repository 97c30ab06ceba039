"""The HTML report of a Monte Carlo campaign folder, for a control engineer.

`write_report(campaign_dir)` reads campaign.sqlite (or runs.csv), summary.json, traces.parquet and the
tune.json of each tuned controller, draws the figures into campaign_dir/figures/ (see
`analysis.campaign_plots`) and writes campaign_dir/report.html: one self-contained page, no
JavaScript, figures by relative path. A partial campaign or missing inputs give a partial report
that says what is missing. Statistics are recomputed from the run rows (status "ok" only) and
checked against summary.json.
"""

from __future__ import annotations

import csv
import datetime
import html
import json
import math
import sqlite3
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property, partial
from pathlib import Path

import numpy as np

from analysis import campaign_plots as cp
from analysis.metrics import (
    DEFAULT_CONFIDENCE,
    METRIC_NAMES,
    STATISTICS,
    count_within,
    interval_text,
    metric_statistics,
    share_interval,
)
from analysis.traces import PARTS, TRACES, read_traces, trace_folder
from fmus.components.problem import CONTROLLER_KINDS, NOMINAL, PARAMETER_KIND

METRICS = (*METRIC_NAMES, "wall_time_s", "stepping_time_s", "real_time_factor")
# Led by the figures that tell controllers apart: over the whole horizon max |e| is the start-up
# error yr(0) - y(0), the same for every controller, so the dashboard shows it after 2 s.
DASHBOARD = (
    "rmse_after_2s",
    "max_abs_e_after_2s",
    "control_energy",
    "peak_abs_u",
    "estimation_error",
    "rmse",
    "wall_time_s",
)
SENSITIVE = DASHBOARD[:5]  # the sensitivity section's metrics (wall time is no property of the plant)
TEXT_COLUMNS = {"campaign", "controller", "draws", "status", "reason", "scaling"}
RANKING = ("rmse_after_2s", "max_abs_e", "rmse")  # the worst run: first of these the run has
# Section 5.2 (Figs. 12, 14): the reported error figures of the paper's best and worst strategy.
PAPER = {
    "PID": {"rmse": 0.498, "mae": 0.479, "max_abs_e": 0.799},
    "GWO-HGO": {"rmse": 0.536, "mae": 0.516, "max_abs_e": 0.827},
}
PAPER_RANGE = {m: (PAPER["PID"][m], PAPER["GWO-HGO"][m]) for m in ("rmse", "mae", "max_abs_e")}
SECTIONS = (
    ("settings", "Campaign settings"),
    ("inputs", "Inputs"),
    ("runs", "Runs and failures"),
    ("dashboard", "Summary dashboard (Fig. 14)"),
    ("paper", "Comparison with the paper's reported figures"),
    ("tracking", "Tracking (Figs. 9-11)"),
    ("errors", "Error statistics (Fig. 12)"),
    ("cost", "Computational cost (Fig. 13)"),
    ("spread", "Spread of the metrics over the draws"),
    ("sensitivity", "Sensitivity: which parameter drives each metric"),
    ("statistics", "Per-controller statistics"),
    ("worst", "Worst runs"),
    ("convergence", "Tuning convergence"),
    ("certificate", "Robust-stability certificate"),
)
CSS = """
body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{border-bottom:2px solid #444}h2{border-bottom:1px solid #bbb;margin-top:2em}h3{margin-top:1.4em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}th,td{border:1px solid #ccc;padding:.25em .6em}
th{background:#eee;text-align:left}td.n{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}img{max-width:100%;border:1px solid #ddd}figcaption{font-size:.9em;color:#555}
.warn{background:#fff4e0;border-left:4px solid #e69500;padding:.4em .8em}
.ok{color:#1a7f37;font-weight:bold}.bad{color:#b42318;font-weight:bold}code{background:#f4f4f4}
nav ol{columns:2}
"""


# ----------------------------------------------------------------------------- reading


@dataclass
class Campaign:
    """What a campaign folder holds, normalized: numeric run columns as float (NaN for NULL)."""

    folder: Path
    campaign_id: str | None
    settings: dict
    runs: list[dict]
    controllers: list[str]
    summary: dict | None
    source: str | None  # the file the runs came from
    notes: list[str] = field(default_factory=list)  # missing or inconsistent inputs, for the reader

    @cached_property
    def _by_controller(self) -> dict[str, list[dict]]:
        grouped: dict[str, list[dict]] = {}
        for r in sorted(self.runs, key=lambda r: r["run"]):
            grouped.setdefault(r["controller"], []).append(r)
        return grouped

    def runs_of(self, controller: str) -> list[dict]:
        """Rows of one controller, by run index."""
        return self._by_controller.get(controller, [])

    def ok_runs(self, controller: str) -> list[dict]:
        return [r for r in self.runs_of(controller) if r["status"] == "ok"]

    def controller_settings(self, controller: str) -> dict:
        return next((c for c in self.settings.get("controllers", []) if c.get("name") == controller), {})


def _number(value) -> float:
    """A cell as float; NULL, '' and text that is no number as NaN."""
    try:
        return float(value) if value not in (None, "") else math.nan
    except (TypeError, ValueError):
        return math.nan


def _normalize(row: Mapping) -> dict:
    """A row with numeric columns as float (NaN for NULL) and '' text (CSV's NULL) as None."""
    out = {k: ((v if v != "" else None) if k in TEXT_COLUMNS else _number(v)) for k, v in row.items()}
    run = out.get("run")
    out["run"] = int(run) if isinstance(run, float) and math.isfinite(run) else -1
    out["status"] = out.get("status") or "missing"
    out["reason"] = out.get("reason") or ""
    return out


def _read_sqlite(path: Path) -> tuple[dict, str | None, list[dict]]:
    """(settings, campaign id, run rows) from campaign.sqlite, opened read-only."""
    con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    try:
        con.row_factory = sqlite3.Row
        kv = {r["key"]: r["value"] for r in con.execute("SELECT key, value FROM campaign")}
        campaign_id = kv.get("campaign_id")
        where, args = (" WHERE campaign = ?", (campaign_id,)) if campaign_id else ("", ())
        rows = [dict(r) for r in con.execute("SELECT * FROM runs" + where, args)]
    finally:
        con.close()
    return json.loads(kv.get("settings") or "{}"), campaign_id, rows


def load_campaign(campaign_dir: Path | str) -> Campaign:
    """Read a campaign folder: campaign.sqlite (else runs.csv), summary.json; notes say what is missing."""
    folder = Path(campaign_dir)
    if not folder.is_dir():
        raise FileNotFoundError(f"campaign folder {folder} does not exist")
    notes: list[str] = []
    settings: dict = {}
    rows: list[dict] = []
    campaign_id, source = None, None
    db, runs_csv = folder / "campaign.sqlite", folder / "runs.csv"
    if db.exists():
        try:
            settings, campaign_id, rows = _read_sqlite(db)
            source = db.name
        except (sqlite3.Error, json.JSONDecodeError) as exc:
            notes.append(f"campaign.sqlite could not be read ({exc}); falling back to runs.csv.")
    else:
        notes.append("campaign.sqlite is missing; the runs come from runs.csv if it exists.")
    if source is None and runs_csv.exists():
        with open(runs_csv, newline="") as f:
            rows = list(csv.DictReader(f))
        source = runs_csv.name
    elif source is None:
        notes.append("Neither campaign.sqlite nor runs.csv is readable: there are no runs to report.")
    summary = None
    if (folder / "summary.json").exists():
        try:
            summary = json.loads((folder / "summary.json").read_text())
        except json.JSONDecodeError as exc:
            notes.append(f"summary.json is not valid JSON ({exc}).")
    else:
        notes.append(
            "summary.json is missing (a campaign still running writes it at the end); "
            "statistics are computed from the run rows."
        )
    if summary and not settings:
        settings, campaign_id = summary.get("settings") or {}, summary.get("campaign_id")
        notes.append("The settings come from summary.json (campaign.sqlite holds none).")
    if not settings:
        notes.append("No campaign settings found: the header is empty.")
    runs = [_normalize(r) for r in rows]
    names = [c.get("name") for c in settings.get("controllers", []) if c.get("name") is not None]
    extra = sorted({r["controller"] for r in runs} - set(names))
    if extra:
        notes.append(f"Runs of controllers not in the settings: {', '.join(extra)}.")
    return Campaign(folder, campaign_id, settings, runs, names + extra, summary, source, notes)


# ----------------------------------------------------------------------------- HTML pieces


class Html(str):
    """Markup that is already escaped (a table cell inserted as is)."""


def esc(value) -> str:
    return html.escape(str(value), quote=True)


def fmt(value) -> str:
    """A value as the report prints it: 4 significant digits, '—' for missing, yes/no for bools."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.4g}"
    return str(value)


def table(header: Sequence, rows: Iterable[Sequence]) -> Html:
    """An HTML table; plain cells are escaped (numbers right-aligned), Html cells inserted as is."""

    def cell(v, tag="td"):
        if isinstance(v, Html):
            return f"<{tag}>{v}</{tag}>"
        numeric = isinstance(v, (int, float, np.number)) and not isinstance(v, bool)
        return f'<{tag} class="n">{esc(fmt(v))}</{tag}>' if numeric else f"<{tag}>{esc(fmt(v))}</{tag}>"

    head = "".join(cell(h, "th") for h in header)
    body = "\n".join("<tr>" + "".join(cell(v) for v in row) + "</tr>" for row in rows)
    return Html(f"<table><thead><tr>{head}</tr></thead><tbody>\n{body}\n</tbody></table>")


def para(text: str, cls: str | None = None) -> Html:
    return Html(f'<p class="{cls}">{esc(text)}</p>' if cls else f"<p>{esc(text)}</p>")


def warn(text: str) -> Html:
    return para(text, "warn")


def _gains(gains: Mapping | None) -> str:
    return ", ".join(f"{k} = {fmt(v)}" for k, v in (gains or {}).items()) or "—"


# ----------------------------------------------------------------------------- the report


class _Report:
    """Builds the sections of one report; figures go to folder/figures."""

    def __init__(self, campaign: Campaign):
        self.c = campaign
        self.figures = campaign.folder / "figures"
        self.figures.mkdir(exist_ok=True)
        self.names = campaign.controllers
        self.palette = cp.colors(self.names)
        self.stats = {
            n: {m: metric_statistics(r[m] for r in campaign.ok_runs(n) if m in r) for m in METRICS} for n in self.names
        }
        self.traces = self._read_traces()
        self.tunes = {n: self._load_tune(n) for n in self.names}
        # The requirements (metric -> upper limit) come with summary.json ([campaign.requirements]
        # or the tune's); they are no setting of the runs.
        self.limits = {m: r["limit"] for m, r in ((campaign.summary or {}).get("requirements") or {}).items()}
        level = (campaign.summary or {}).get("confidence", DEFAULT_CONFIDENCE)  # [campaign] confidence
        self.confidence = level if isinstance(level, float) and 0 < level < 1 else DEFAULT_CONFIDENCE
        self._check_summary()

    # -- inputs

    def _read_traces(self) -> dict[str, dict[int, cp.Trace]]:
        """Each controller's traces by run, from traces.parquet; none (and a note) if it cannot be read."""
        try:
            found = read_traces(self.c.folder)
        except (OSError, ValueError) as exc:  # pyarrow's errors are these
            self.c.notes.append(f"{TRACES} could not be read ({exc}).")
            found = {}
        return {n: {run: t for (name, run), t in found.items() if name == n} for n in self.names}

    def _load_tune(self, name: str) -> tuple[Path | None, dict | None, str]:
        """(path, tune.json content, message) of a controller's tune; content None if absent."""
        given = self.c.controller_settings(name).get("tune")
        if not given:
            return None, None, f"{name}: no tune.json given (settings tune is null)."
        path = Path(given)
        candidates = [path] if path.is_absolute() else [self.c.folder / path, Path.cwd() / path]
        path = next((p for p in candidates if p.exists()), candidates[0])
        if not path.exists():
            return path, None, f"{name}: tune.json not found at {given} (looked in {', '.join(map(str, candidates))})."
        try:
            return path, json.loads(path.read_text()), f"{name}: tune.json read from {path}."
        except (OSError, json.JSONDecodeError) as exc:
            return path, None, f"{name}: tune.json at {path} could not be read ({exc})."

    def _check_summary(self) -> None:
        """Note where summary.json disagrees with the run rows (counts, means)."""
        if not self.c.summary:
            return
        entries = self.c.summary.get("controllers", {})
        for name in self.names:
            s = entries.get(name)
            if s is None:
                self.c.notes.append(f"summary.json has no entry for {name}.")
                continue
            failed, recorded, _ = self.failures(name)
            differ = [k for k, mine in (("runs", recorded), ("failed", failed)) if s.get(k) not in (None, mine)]
            for m, st in (s.get("metrics") or {}).items():
                mine, theirs = self.stats[name].get(m, {}).get("mean"), _number((st or {}).get("mean"))
                close = mine is not None and math.isclose(mine, theirs, rel_tol=1e-6, abs_tol=1e-12)
                if mine is not None and math.isfinite(theirs) and not close:
                    differ.append(f"mean {m}")
            if differ:
                self.c.notes.append(
                    f"summary.json disagrees with {self.c.source} for {name} ({', '.join(differ)}); "
                    f"the report uses {self.c.source} (summary.json may predate the last runs)."
                )

    # -- helpers

    def figure(self, draw: Callable[[Path], Path], filename: str, caption: str) -> Html:
        """Draw a figure into figures/filename and return its <figure>; a warning if drawing fails."""
        try:
            path = draw(self.figures / filename)
        except Exception as exc:  # noqa: BLE001 - a bad trace must not cost the whole report
            return warn(f"Figure {filename} could not be drawn: {type(exc).__name__}: {exc}")
        return self.figure_tag(path, caption)

    def figure_tag(self, path: Path, caption: str) -> Html:
        """<figure> of a PNG under the campaign folder, by relative path."""
        src = path.relative_to(self.c.folder).as_posix()
        return Html(
            f'<figure><img src="{esc(src)}" alt="{esc(caption)}"><figcaption>{esc(caption)}</figcaption></figure>'
        )

    def fig_name(self, kind: str, name: str) -> str:
        return f"{kind}_{self.names.index(name)}_{trace_folder(name)}.png"

    def failures(self, name: str) -> tuple[int, int, float]:
        """(failed runs, recorded runs, failed share; NaN without runs) of a controller."""
        rows = self.c.runs_of(name)
        failed = sum(r["status"] != "ok" for r in rows)
        return failed, len(rows), failed / len(rows) if rows else math.nan

    def share(self, k: int, n: int) -> str:
        """k of n runs as a share with its exact interval, e.g. "93.3% (77.9-99.2%)"; — for no runs."""
        if not n:
            return "—"
        return f"{k / n:.1%} ({interval_text(*share_interval(k, n, self.confidence), decimals=1)})"

    def level(self) -> str:
        """How the report names its intervals."""
        return f"in brackets: the exact (Clopper-Pearson) {self.confidence:.0%} interval"

    @property
    def any_ok(self) -> bool:
        return any(self.c.ok_runs(n) for n in self.names)

    def ranked(self, name: str, metric: str) -> list[dict]:
        """ok runs of a controller with a finite value of metric, in ascending order."""
        runs = (r for r in self.c.ok_runs(name) if math.isfinite(r.get(metric, math.nan)))
        return sorted(runs, key=lambda r: r[metric])

    def ranking_metric(self, name: str) -> str | None:
        return next((m for m in RANKING if self.ranked(name, m)), None)

    def median_trace(self, name: str) -> tuple[dict, cp.Trace] | None:
        """The ok run at the median of the ranking metric among those with a trace."""
        metric = self.ranking_metric(name)
        runs = [r for r in self.ranked(name, metric) if r["run"] in self.traces[name]] if metric else []
        if not runs:
            return None
        row = runs[(len(runs) - 1) // 2]
        return row, self.traces[name][row["run"]]

    def draws(self, row: dict) -> dict[str, float]:
        """The drawn parameters of a run (the draws JSON; Da, b, gamma columns if it is absent)."""
        try:
            values = json.loads(row.get("draws") or "{}")
        except json.JSONDecodeError:
            values = {}
        return values or {f"plant.{p}": row[p] for p in NOMINAL if math.isfinite(row.get(p, math.nan))}

    # -- sections

    def settings(self) -> list[Html]:
        s = self.c.settings
        known = {"runs", "sampler", "seed", "ranges", "stop", "step", "controllers"}
        rows = [
            ("campaign id", self.c.campaign_id or "—"),
            ("runs per controller (planned)", self.planned()),
            ("sampler", s.get("sampler")),
            ("seed", s.get("seed")),
            ("horizon (stop) [s]", s.get("stop")),
            ("step [s]", s.get("step")),
        ]
        rows += [(k, json.dumps(v)) for k, v in s.items() if k not in known]
        out = [table(["setting", "value"], rows), Html("<h3>Parameter ranges drawn</h3>")]
        ranges = s.get("ranges") or {}
        out.append(
            table(["parameter", "low", "high"], [(k, *map(_number, v)) for k, v in ranges.items()])
            if ranges
            else warn("The settings give no parameter ranges.")
        )
        out.append(Html("<h3>Controllers</h3>"))
        ctrl = [
            (n, c.get("kind"), _gains(c.get("gains")), c.get("tune") or "—", c.get("scaling") or "—")
            for n in self.names
            for c in [self.c.controller_settings(n)]
        ]
        out.append(table(["controller", "kind", "gains", "tune", "scaling"], ctrl) if ctrl else warn("No controllers."))
        return out

    def inputs(self) -> list[Html]:
        f = self.c.folder
        found = [
            ("campaign.sqlite", (f / "campaign.sqlite").exists()),
            ("runs.csv", (f / "runs.csv").exists()),
            ("summary.json", self.c.summary is not None),
            (TRACES, (f / TRACES).exists()),
        ]
        if (f / PARTS).is_dir():  # a campaign stopped before it compacted its traces: read from the parts
            found.append((f"{PARTS}/", True))
        rows: list[tuple[str, str]] = [
            (k, Html('<span class="ok">found</span>' if v else '<span class="bad">missing</span>')) for k, v in found
        ]
        rows += [(f"traces of {n}", f"{len(self.traces[n])} runs") for n in self.names]
        rows += [(f"tune.json of {n}", msg) for n, (_, _, msg) in self.tunes.items()]
        out = [
            para(
                f"Runs read from {self.c.source or 'nowhere'}; statistics over the runs with status ok, "
                "recomputed from the rows."
            ),
            table(["input", "state"], rows),
        ]
        if not any(self.traces.values()):
            out.append(
                warn(
                    f"No {TRACES}: the tracking figures (Figs. 9-11) and the worst runs' trajectories cannot be drawn."
                )
            )
        if not any(data for _, data, _ in self.tunes.values()):
            out.append(
                warn(
                    "No tune.json for any controller: no tuning convergence and no robust-stability "
                    "certificate in this report."
                )
            )
        out += [warn(n) for n in self.c.notes]
        return out

    def planned(self) -> int | None:
        """Runs per controller the settings draw: runs, or 2^d box vertices, or at most runs cases."""
        s = self.c.settings
        if s.get("sampler") == "vertices":
            return 2 ** len(s.get("ranges") or {})
        if s.get("sampler") == "cases" and isinstance(s.get("cases"), list):
            return min(len(s["cases"]), s.get("runs") or len(s["cases"]))
        return s.get("runs")

    def runs(self) -> list[Html]:
        planned = self.planned()
        rows, failures = [], []
        for n in self.names:
            failed, recorded, _ = self.failures(n)
            rows.append((n, recorded, planned, recorded - failed, failed, self.share(failed, recorded)))
            for r in (r for r in self.c.runs_of(n) if r["status"] != "ok"):
                tr = self.traces[n].get(r["run"])
                ends = f"to t = {fmt(float(tr['time'][-1]))} s" if tr is not None and len(tr["time"]) else "none"
                failures.append(
                    (n, r["run"], r.get("Da"), r.get("b"), r.get("gamma"), r["status"], r["reason"] or "—", ends)
                )
        out = [
            table(["controller", "runs recorded", "planned", "ok", "failed", "failed share"], rows),
            para(f"Failed share: {self.level()}, of the share over all plants the runs were drawn from."),
        ]
        if planned is not None and any(len(self.c.runs_of(n)) < planned for n in self.names):
            out.append(warn("The campaign is partial: some controllers have fewer runs recorded than planned."))
        out.append(Html("<h3>Failed runs</h3>"))
        out.append(
            table(["controller", "run", "Da", "b", "gamma", "status", "reason", "trace"], failures)
            if failures
            else para("No failed runs.")
        )
        if failures:
            out.append(para("Failed runs are excluded from every statistic and figure below."))
        return out

    def dashboard(self) -> list[Html]:
        if not self.names:
            return [warn("No controllers: nothing to show.")]
        counts = {n: self.failures(n)[:2] for n in self.names}
        share = {n: failed / runs if runs else math.nan for n, (failed, runs) in counts.items()}
        intervals = {n: share_interval(failed, runs, self.confidence) for n, (failed, runs) in counts.items()}
        return [
            self.figure(
                lambda p: cp.plot_dashboard(
                    self.stats, share, DASHBOARD, self.palette, p, limits=self.limits, failed_intervals=intervals
                ),
                "dashboard.png",
                "Mean of the key metrics over the ok runs and the failed share per controller (its error bar: "
                f"the exact {self.confidence:.0%} interval); lower is better in every panel; a bar lower than every "
                "other is outlined (a tie is not)"
                + ("; a dashed red line is a requirement's limit." if self.limits else "."),
            ),
            *self.requirements(),
        ]

    def requirements(self) -> list[Html]:
        """Per requirement, the share of each controller's runs that meet it (a failed run does not),
        with its exact interval, as a table and as error bars."""
        if not self.limits:
            return []
        counts = {
            metric: {
                n: count_within((r.get(metric) if r["status"] == "ok" else None for r in self.c.runs_of(n)), limit)
                for n in self.names
            }
            for metric, limit in self.limits.items()
        }
        rows = [
            (f"{cp.label(metric)} <= {limit:g}", *(self.share(*counts[metric][n]) for n in self.names))
            for metric, limit in self.limits.items()
        ]
        return [
            para(
                "Requirements: the share of each controller's runs that meet them (a failed run does not); "
                f"{self.level()}."
            ),
            table(["requirement", *self.names], rows),
            self.figure(
                lambda p: cp.plot_requirement_shares(self.limits, counts, self.confidence, self.palette, p),
                "requirements.png",
                f"The share of each controller's runs meeting each requirement, with its exact {self.confidence:.0%} "
                "interval: the share over all plants of the box lies in it with that confidence.",
            ),
        ]

    def paper(self) -> list[Html]:
        rows = []
        for m in ("rmse", "mae", "max_abs_e", "rmse_after_2s", "max_abs_e_after_2s"):
            ref = PAPER_RANGE.get(m) or PAPER_RANGE[m.replace("_after_2s", "")]
            cells = []
            for n in self.names:
                s = self.stats[n][m]
                if not s["n"]:
                    cells.append("—")
                    continue
                where = "below" if s["mean"] < ref[0] else "above" if s["mean"] > ref[1] else "within"
                cells.append(f"{fmt(s['mean'])} ({fmt(s['p5'])}–{fmt(s['p95'])}), {where} the paper's range")
            paper_cell = f"{fmt(ref[0])}–{fmt(ref[1])}" + ("" if m in PAPER_RANGE else " (window not stated)")
            rows.append((cp.label(m), paper_cell, *cells))
        reported = "; ".join(
            f"{k}: RMSE {v['rmse']}, MAE {v['mae']}, max |e| {v['max_abs_e']}" for k, v in PAPER.items()
        )
        return [
            para(
                f"The paper's Section 5.2 reports (Figs. 12 and 14) {reported}. These are figures to beat, not to "
                "reproduce: the paper's own numbers contradict each other. Section 5.2 gives PID the lowest RMSE, MAE "
                "and max |e| yet says GWO-HGO 'has the best error performance', and the Conclusion credits GWO-HGO-FL "
                "with PID's numbers (RMSE 0.498, MAE 0.479, max error 0.799). An RMSE of about 0.5 for a reference "
                "of amplitude 0.5 is worse than a constant output at the reference's mean would score "
                "(0.5/√2 ≈ 0.354), and from x2(0) = 0 with yr(0) = 4 the whole-horizon max |e| is at least 4, not "
                "0.8. The paper does not say over which window it measured, so the rows after the transient "
                "(t ≥ 2 s) are set beside the same figures too."
            ),
            table(["metric", "paper (PID–GWO-HGO)", *[f"{n}: mean (p5–p95)" for n in self.names]], rows),
        ]

    def tracking(self) -> list[Html]:
        medians = {n: m for n in self.names if (m := self.median_trace(n))}
        if not medians:
            return [warn("No traces of ok runs: the tracking figures cannot be drawn.")]
        overlay = {n: tr for n, (_, tr) in medians.items()}
        out = [
            self.figure(
                lambda p: cp.plot_tracking_overlay(overlay, self.palette, p),
                "tracking_overlay.png",
                "The median run of each controller: output against the reference, "
                "and the tracking error after the transient.",
            )
        ]
        for n in self.names:
            if n not in medians:
                out.append(warn(f"{n}: no trace of an ok run, no tracking figure."))
                continue
            row, median = medians[n]
            traces = [t for r in self.c.ok_runs(n) if (t := self.traces[n].get(r["run"])) is not None]
            metric = self.ranking_metric(n)
            caption = (
                f"{n}: median run (run {row['run']}, by {cp.label(metric or 'rank')}) with the min/max envelope over "
                f"{len(traces)} ok runs with traces; right, zoomed on t ≥ {cp.LATE:g} s."
            )
            out.append(
                self.figure(
                    partial(cp.plot_tracking, n, median, traces, self.palette[n]), self.fig_name("tracking", n), caption
                )
            )
        return out

    def errors(self) -> list[Html]:
        if not self.any_ok:
            return [warn("No ok runs: no error statistics.")]
        rows = [
            (
                n,
                *[
                    f"{fmt(self.stats[n][m]['mean'])} ± {fmt(self.stats[n][m]['std'])}"
                    for m in ("rmse", "mae", "max_abs_e")
                ],
            )
            for n in self.names
        ]
        band = PAPER_RANGE | {f"{m}_after_2s": PAPER_RANGE[m] for m in ("rmse", "max_abs_e")}
        return [
            self.figure(
                lambda p: cp.plot_error_statistics(self.stats, self.palette, p, band),
                "error_statistics.png",
                "Mean over the ok runs with p5–p95 bars, each metric on its own "
                "scale; the grey band is the paper's reported range (PID to GWO-HGO).",
            ),
            table(["controller", "RMSE mean ± std", "MAE mean ± std", "max |e| mean ± std"], rows),
        ]

    def cost(self) -> list[Html]:
        if not self.any_ok:
            return [warn("No ok runs: no wall times to compare.")]
        stop = _number(self.c.settings.get("stop"))
        costs = {
            m: {n: np.array([r[m] for r in self.ranked(n, m)]) for n in self.names}
            for m in ("wall_time_s", "stepping_time_s", "real_time_factor")
        }
        wall = costs["wall_time_s"]
        rows = []
        for n in self.names:
            s = self.stats[n]["wall_time_s"]
            stepping, factor = self.stats[n]["stepping_time_s"], self.stats[n]["real_time_factor"]
            rows.append(
                (
                    n,
                    s["n"],
                    s["mean"],
                    s["p50"],
                    s["p95"],
                    s["max"],
                    float(wall[n].sum()) if wall[n].size else math.nan,
                    stop / s["mean"] if s["n"] and s["mean"] > 0 else math.nan,
                    stepping["p50"],
                    factor["p50"],
                )
            )
        return [
            self.figure(
                lambda p: cp.plot_wall_time(costs, self.palette, p),
                "wall_time.png",
                "What each ok run cost: its wall time (reset, initialization, steps, metrics), the time of "
                "its steps alone and its real-time factor, simulated seconds per second of stepping "
                "(box: quartiles; dots: runs).",
            ),
            table(
                [
                    "controller",
                    "ok runs",
                    "mean [s]",
                    "p50 [s]",
                    "p95 [s]",
                    "max [s]",
                    "total [s]",
                    "simulated s per wall s",
                    "p50 stepping [s]",
                    "p50 real-time factor",
                ],
                rows,
            ),
        ]

    def sensitivity(self) -> list[Html]:
        """sensitivity.json as a figure and a table of the dashboard's metrics."""
        path = self.c.folder / "sensitivity.json"
        if not path.exists():
            return [para("No sensitivity.json: the campaign drew no parameter.")]
        try:
            found = json.loads(path.read_text())
            sobol, names = found["method"] == "sobol", list(found["parameters"])
            controllers = {n: found["controllers"][n] for n in self.names if n in found["controllers"]}
        except (ValueError, KeyError, TypeError) as exc:
            return [warn(f"sensitivity.json cannot be read ({type(exc).__name__}: {exc}).")]
        rows = []
        for n, metrics in controllers.items():
            for m in SENSITIVE:
                entry = metrics.get(m) or {"error": "not analysed"}
                if "error" in entry:
                    rows.append((n, cp.label(m), *[f"n/a: {entry['error']}"] * len(names)))
                elif sobol:
                    cells = [
                        f"{fmt(entry['ST'][p])} ± {fmt(entry['ST_conf'][p])} "
                        f"(S1 {fmt(entry['S1'][p])} ± {fmt(entry['S1_conf'][p])})"
                        for p in names
                    ]
                    rows.append((n, cp.label(m), *cells))
                else:
                    rows.append((n, cp.label(m), *[f"{fmt(entry['spearman'][p])}" for p in names]))
        return [
            para(f"{found.get('label', '')}."),
            self.figure(
                lambda p: cp.plot_sobol({**found, "controllers": controllers}, SENSITIVE, p),
                "sensitivity.png",
                "Total (and first-order) Sobol index of each metric per drawn parameter"
                if sobol
                else "Spearman's rank correlation of each metric with each drawn parameter (an indicator only)",
            ),
            table(["controller", "metric", *names], rows),
        ]

    def spread(self) -> list[Html]:
        values = {m: {n: np.array([r[m] for r in self.ranked(n, m)]) for n in self.names} for m in METRICS}
        values = {m: v for m, v in values.items() if any(a.size for a in v.values())}
        if not values:
            return [warn("No ok runs with metrics: nothing to show.")]
        out = [
            self.figure(
                lambda p: cp.plot_metric_boxes(values, self.palette, p, limits=self.limits),
                "metric_boxes.png",
                "Each metric over the ok runs: box from the 25th to the 75th percentile, whiskers 1.5 IQR, "
                "every run as a dot.",
            )
        ]
        metric = next((m for m in RANKING if m in values), None)
        params = list(self.c.settings.get("ranges") or {})
        if metric and params:
            runs = {n: self.ranked(n, metric) for n in self.names}
            draws = {
                n: {p: np.array([_number(self.draws(r).get(p)) for r in rs]) for p in params} for n, rs in runs.items()
            }
            out.append(
                self.figure(
                    lambda p: cp.plot_sensitivity(
                        metric, params, draws, {n: values[metric][n] for n in self.names}, self.palette, p
                    ),
                    "sensitivity.png",
                    f"{cp.label(metric)} of every ok run against each drawn parameter.",
                )
            )
        return out

    def statistics(self) -> list[Html]:
        out = [
            para(
                "Over the runs with status ok (finite values; n counts them). std is the sample standard "
                "deviation (ddof = 1); percentiles interpolate linearly (numpy's default)."
            )
        ]
        for n in self.names:
            failed, recorded, _ = self.failures(n)
            out.append(Html(f"<h3>{esc(n)}</h3>"))
            shares = f"failed share {self.share(failed, recorded)}; {self.level()}"
            out.append(para(f"{recorded} runs, {failed} failed ({shares})."))
            out.append(
                table(
                    ["metric", *STATISTICS, "n"],
                    [(cp.label(m), *[self.stats[n][m][k] for k in STATISTICS], self.stats[n][m]["n"]) for m in METRICS],
                )
            )
        return out

    def _draws_table(self, row: dict) -> Html:
        ranges = self.c.settings.get("ranges") or {}
        rows = []
        for k, v in self.draws(row).items():
            lo, hi = map(_number, ranges[k]) if k in ranges else (math.nan, math.nan)
            position = f"{(_number(v) - lo) / (hi - lo):.0%} of [{fmt(lo)}, {fmt(hi)}]" if hi > lo else "—"
            rows.append((k, _number(v), position))
        return table(["drawn parameter", "value", "position in its range"], rows)

    def searched_worst(self) -> list[Html]:
        """worst.json (`campaign --worst`), when the folder holds one: each controller's worst
        point of the search beside the worst vertex and draw."""
        path = self.c.folder / "worst.json"
        if not path.exists():
            return []
        try:
            found = json.loads(path.read_text())
            metric, rows = found["metric"], []
            for n, entry in found["controllers"].items():
                for what, key in (
                    ("worst", "worst"),
                    ("search", "search"),
                    ("vertices", "vertices"),
                    ("draws", "draws"),
                ):
                    point = entry[key]
                    if point is not None:
                        at = ", ".join(f"{k} = {fmt(v)}" for k, v in point["draws"].items())
                        rows.append(
                            (n, what + (f" ({point['found_by']})" if key == "worst" else ""), point["value"], at)
                        )
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            return [warn(f"worst.json cannot be read ({type(exc).__name__}: {exc}).")]
        return [
            Html("<h3>The searched worst plant</h3>"),
            para(
                f"`campaign --worst {metric}` searched the ranges per controller ({found['settings']['optimizer']}, "
                f"{found['settings']['population']} points x {found['settings']['iterations']} iterations): its worst "
                "point beside the search's own, the worst vertex and the worst of the campaign's draws."
            ),
            table(["controller", "worst of", metric, "point"], rows),
        ]

    def worst(self) -> list[Html]:
        out = [
            para(
                f"The worst run of each controller by {cp.label(RANKING[0])} (the whole-horizon max |e| is "
                "set by the initial error e(0) = yr(0) - x2(0) in every run, so the peak error after the "
                "transient ranks the runs instead), its drawn parameters and its trajectory."
            )
        ]
        for n in self.names:
            out.append(Html(f"<h3>{esc(n)}</h3>"))
            metric = self.ranking_metric(n)
            if metric is None:
                out.append(warn(f"{n}: no ok run with metrics."))
                continue
            by_run: dict[int, list[str]] = {}  # run -> the metrics it is the worst of
            for m in (metric, "max_abs_e_after_2s"):
                if self.ranked(n, m):
                    by_run.setdefault(self.ranked(n, m)[-1]["run"], []).append(f"largest {cp.label(m)}")
            columns = ("rmse_after_2s", "max_abs_e_after_2s", "rmse", "max_abs_e")
            rows = [
                (", ".join(why), k, *[r[c] for c in columns])
                for k, why in by_run.items()
                for r in self.c.ok_runs(n)
                if r["run"] == k
            ]
            rows.append(("median over the ok runs", "—", *[self.stats[n][c]["p50"] for c in columns]))
            out.append(table(["worst by", "run", *map(cp.label, columns)], rows))
            row = self.ranked(n, metric)[-1]
            out.append(para(f"Run {row['run']} (largest {cp.label(metric)}) drew:"))
            out.append(self._draws_table(row))
            tr = self.traces[n].get(row["run"])
            if tr is None:
                out.append(warn(f"No trace of run {row['run']}: its trajectory cannot be drawn."))
                continue
            title = f"{n}, worst run {row['run']} ({cp.label(metric)} = {fmt(row[metric])})"
            out.append(
                self.figure(
                    partial(cp.plot_run_detail, tr, title, self.palette[n]),
                    self.fig_name("worst", n),
                    f"{title}: output, error, control and the observer's estimates.",
                )
            )
        return out + self.searched_worst()

    def _tunes_with_data(self, out: list[Html]):
        """(controller, tune.json path, its content) for every readable tune.json; what is
        missing or unreadable is said in `out`, and each tune gets its heading there."""
        for n, (path, data, msg) in self.tunes.items():
            if data is None:
                out.append(para(msg) if path is None else warn(msg))
                continue
            out.append(Html(f"<h3>{esc(n)}</h3>"))
            yield n, path, data

    def convergence(self) -> list[Html]:
        from analysis.plots import plot_convergence

        out: list = []
        for n, path, data in self._tunes_with_data(out):
            out.append(
                table(
                    ["quantity", "value"],
                    [
                        ("tune.json", str(path)),
                        ("best gains", _gains(data.get("best"))),
                        ("J", _number(data.get("J"))),
                        ("terms", _gains(data.get("terms"))),
                        ("evaluations", data.get("evaluations")),
                        ("iterations", data.get("iterations")),
                        ("wall time [s]", _number(data.get("wall_time_s"))),
                    ],
                )
            )
            ran = self.c.controller_settings(n).get("gains") or {}
            differ = [
                k
                for k, v in (data.get("best") or {}).items()
                if k in ran and not math.isclose(_number(v), _number(ran[k]), rel_tol=1e-9)
            ]
            if differ:
                out.append(warn(f"The campaign ran {n} with other gains than tune.json's best ({', '.join(differ)})."))
            conv = path.parent / "convergence.csv"
            if not conv.exists():
                out.append(warn(f"No convergence.csv beside {path}: no convergence figures."))
                continue
            folder = self.figures / f"tune_{self.names.index(n)}_{trace_folder(n)}"
            folder.mkdir(exist_ok=True)
            try:  # genfromtxt's own column names, so that plot_convergence finds them
                columns = np.genfromtxt(conv, delimiter=",", names=True, max_rows=1, deletechars="").dtype.names or ()
                names = [c for c in columns[2:] if c != "best_violation"]  # the violation: with requirements
                bounds = (data.get("settings") or {}).get("bounds") or {}
                log = (data.get("space") or {}).get("log_scaled") or ()
                j_png, gains_png = plot_convergence(conv, folder, names, bounds=bounds, log=log)
            except Exception as exc:  # noqa: BLE001 - a malformed convergence.csv must not cost the report
                out.append(warn(f"{conv} could not be plotted: {type(exc).__name__}: {exc}"))
                continue
            out += [
                self.figure_tag(j_png, f"{n}: best J per iteration (convergence.csv)."),
                self.figure_tag(gains_png, f"{n}: the best design's gains per iteration."),
            ]
        return out

    def certificate(self) -> list[Html]:
        """Every FL design of the campaign certified from the gains it ran with (tune.json's
        certificate when it is of those gains); the Kharitonov test does not apply to a PID."""
        out = []
        for n in self.names:
            out.append(Html(f"<h3>{esc(n)}</h3>"))
            spec = self.c.controller_settings(n)
            gains = spec.get("gains") or {}
            kind = CONTROLLER_KINDS.get(spec.get("kind", "fl"))
            if kind is None or not kind.certified:
                from tuning.robust import not_certified_reason

                known = kind is not None or spec.get("kind") == PARAMETER_KIND
                reason = (
                    not_certified_reason(spec.get("kind", "fl"), gains)
                    if known
                    else f"no controller kind {spec.get('kind')!r}"
                )
                out.append(para(f"Not applicable: {reason.removeprefix('not applicable: ')}."))
                continue
            if not all(math.isfinite(_number(gains.get(k))) for k in kind.gains):
                out.append(warn(f"{n}: the campaign settings hold no complete {kind.label} gains: no certificate."))
                continue
            path, data, _ = self.tunes.get(n, (None, None, None))
            cert = (data or {}).get("certificate")
            if cert and all(
                math.isclose(_number(((data or {}).get("best") or {}).get(k)), _number(gains[k]), rel_tol=1e-9)
                for k in kind.gains
            ):
                out.append(para(f"From {path} (the gains this campaign ran)."))
            else:
                from tuning.robust import certify_design

                cert = certify_design(kind.name, gains, scaling=spec.get("scaling") or "paper").to_dict()
                out.append(
                    para("Computed for this report from the gains the campaign ran (tuning.robust.certify_design).")
                )
            scope = (self.c.summary or {}).get("certificate_scope")
            if scope:  # a study of another plant: the design model's certificate, said in words
                out.append(warn(f"This campaign's loop is not the paper's: the certificate {scope}."))
            out += _certificate(cert)
        return out


def _verdict(value) -> Html:
    if value is None:
        return Html("not applicable")
    return Html('<span class="ok">robust</span>' if value else '<span class="bad">not certified</span>')


def _interval(pair: Sequence | None) -> str:
    lo, hi = (list(pair) + [None, None])[:2] if pair else (None, None)
    return f"[{fmt(_number(lo))}, {fmt(_number(hi))}]"


def _roots(pairs: Sequence) -> str:
    """Roots as text: a real root as its value, a complex pair once as re ± im j."""
    shown = [f"{fmt(re_)} ± {fmt(im)}j" if im else fmt(re_) for re_, im in pairs if im >= 0]
    return ", ".join(shown) or "—"


def _certificate(cert: Mapping) -> list[Html]:
    """The sections of one certificate dict (tuning.robust.Certificate.to_dict(), tolerant of missing keys)."""
    if cert.get("robust") is None:
        return [para(f"Not applicable: {cert.get('reason', 'no verdict')}.")]
    if cert.get("method") == "proof":
        return _proof(cert)
    kh, first = cert.get("kharitonov") or {}, cert.get("first_order") or {}
    hull, sampling = cert.get("hull") or {}, cert.get("sampling") or {}
    polys = kh.get("polynomials") or []
    worst = kh.get("worst_real_part", max((r[0] for p in polys for r in p.get("roots", [])), default=None))
    states = cert.get("degree", 4)  # a record without it is an HGO-FL one (a tune.json of before the EHGO)
    first_rows: list[tuple[str, object]] = [
        ("first-order error dynamics (Section 4.3)", _verdict(cert.get("first_order_robust", first.get("robust")))),
    ]
    if first.get("applies", True):
        first_rows += [
            ("first-order dk interval", _interval(first.get("dk"))),
            ("first-order a0 = k_e + dk interval", _interval(first.get("a0"))),
            ("k_e", _number(first.get("k_e"))),
        ]
    else:
        first_rows.append(("why the first-order check does not apply", first.get("reason", "—")))
    out = [
        table(
            ["verdict", "value"],
            [
                ("overall", _verdict(cert.get("robust"))),
                ("loop", cert.get("loop", "HGO-FL")),
                (
                    f"{states}-state interval family (Kharitonov)",
                    _verdict(cert.get("interval_robust", kh.get("robust"))),
                ),
                ("Kharitonov roots' worst real part", _number(worst)),
                *first_rows,
                (
                    "sampling check",
                    f"{fmt(sampling.get('n_samples'))} loops, worst real part "
                    f"{fmt(_number(sampling.get('worst_real_part')))}, all stable "
                    f"{fmt(sampling.get('all_stable'))}, outside the hull "
                    f"{fmt(sampling.get('n_outside_hull'))}",
                ),
                ("nominal poles", _roots(cert.get("nominal_poles") or [])),
                ("design", _gains(cert.get("design"))),
            ],
        )
    ]
    lower, upper = hull.get("lower") or [], hull.get("upper") or []
    out.append(Html("<h4>Coefficient hull of the closed-loop characteristic polynomial (ascending powers)</h4>"))
    out.append(
        table(
            ["coefficient", "lower", "upper"],
            [(f"a{i}", lo, hi) for i, (lo, hi) in enumerate(zip(lower, upper, strict=True))],
        )
    )
    out.append(para(f"Hull method: {hull.get('method', '—')}; rigorous: {fmt(hull.get('rigorous'))}."))
    out.append(
        table(
            ["Kharitonov polynomial", "Hurwitz", "worst real part", "roots", "Routh-Hurwitz"],
            [
                (
                    p.get("name"),
                    p.get("stable"),
                    _number(p.get("worst_real_part")),
                    _roots(p.get("roots") or []),
                    p.get("routh", "—"),
                )
                for p in polys
            ],
        )
    )
    if cert.get("caveat"):
        out.append(para(f"Caveat: {cert['caveat']}"))
    return out


def _point(point: Mapping | None) -> str:
    """A plant point of a proof record as text: Da, b, gamma, yr."""
    if not point:
        return "—"
    return ", ".join(f"{k} = {fmt(_number(point.get(k)))}" for k in ("Da", "b", "gamma", "yr"))


def _proof(cert: Mapping) -> list[Html]:
    """The sections of one proof record (tuning.proof.Proof.to_dict(), tolerant of missing keys)."""
    counter, undecided = cert.get("counterexample") or {}, cert.get("undecided_box") or {}
    worst = cert.get("worst_plant") or {}
    rows: list[tuple[str, object]] = [
        ("overall", _verdict(cert.get("robust"))),
        ("verdict", cert.get("verdict", "—")),
        ("rigorous", fmt(cert.get("rigorous"))),
        ("loop", cert.get("loop", "HGO-FL")),
        ("guaranteed margin (largest real part over the box is at most)", _number(cert.get("margin"))),
        ("sampled estimate (largest real part found)", _number(cert.get("sampled_max_real_part"))),
        ("worst plant", f"{_point(worst)}: roots {_roots(worst.get('roots') or [])}"),
    ]
    if counter:
        reason = counter.get("reason") or f"roots {_roots(counter.get('roots') or [])}"
        rows.append(("counterexample", f"{_point(counter)}: {reason}"))
    if undecided:
        rows.append(("undecided sub-box", _gains({k: f"[{fmt(v[0])}, {fmt(v[1])}]" for k, v in undecided.items()})))
    rows += [
        ("sub-boxes (examined, proven)", f"{fmt(cert.get('n_boxes'))}, {fmt(cert.get('n_proven'))}"),
        ("x2 at the equilibria (enclosure)", _interval(cert.get("x2_enclosure"))),
        ("nominal poles", _roots(cert.get("nominal_poles") or [])),
        ("design", _gains(cert.get("design"))),
    ]
    sampled = cert.get("sampled") or {}
    for step, entry in sorted((sampled.get("steps") or {}).items(), key=lambda item: float(item[0])):
        radius = fmt(_number(entry.get("spectral_radius_nominal")))
        state = "stable" if entry.get("stable") else "UNSTABLE"
        rows.append((f"sampled-data loop at step {step} (nominal plant)", f"spectral radius {radius}: {state}"))
    if sampled:
        rows.append(("max_stable_step (nominal plant)", _number(sampled.get("max_stable_step_nominal"))))
    out = [table(["verdict", "value"], rows)]
    if sampled.get("warning"):
        out.append(warn(sampled["warning"]))
    out.append(para(f"Method: {cert.get('method_text', '—')}"))
    return out


def write_report(campaign_dir: Path | str) -> Path:
    """Write campaign_dir/report.html (figures in campaign_dir/figures/) and return its path."""
    campaign = load_campaign(campaign_dir)
    report = _Report(campaign)
    bodies = {key: getattr(report, key)() for key, _ in SECTIONS if key != "inputs"}
    bodies["inputs"] = report.inputs()  # last, so that it lists the notes the other sections made
    title = f"Monte Carlo campaign {campaign.campaign_id or campaign.folder.name}"
    nav = "".join(f'<li><a href="#{k}">{esc(t)}</a></li>' for k, t in SECTIONS)
    sections = "\n".join(
        f'<section id="{k}"><h2>{esc(t)}</h2>\n' + "\n".join(bodies[k]) + "\n</section>" for k, t in SECTIONS
    )
    stamp = datetime.datetime.now().isoformat(timespec="seconds")
    page = (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>'
        f"<style>{CSS}</style></head><body>\n<h1>{esc(title)}</h1>\n"
        f"<p>Folder {esc(campaign.folder.resolve())}; written {esc(stamp)} by analysis.report.</p>\n"
        f"<nav><ol>{nav}</ol></nav>\n{sections}\n</body></html>\n"
    )
    out = campaign.folder / "report.html"
    out.write_text(page, encoding="utf-8")
    return out
