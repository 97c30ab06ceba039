"""`orchestrator campaign --worst METRIC`: the worst plant of the box, searched per controller.

On the paper's loop (native FMUs, one design, 3 s) the search is checked against a dense grid of
the box, against the box's vertices and the campaign's draws, for a resume after kill -9 and for
its case file; on a plant written here whose disturbance peaks inside its parameter's range, the
worst point must be found inside the box, not at a vertex.
"""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from test_study import build_foreign_fmu, refused
from waiting import DEADLINE_S, signal_when

from orchestrator.campaign import CampaignSettings, run_campaign
from orchestrator.cosim.errors import ConfigError

METRIC = "max_abs_e_after_2s"
TABLE2 = '[[campaign.controllers]]\nname = "HGO-FL (Table 2)"\nkind = "fl"\n'
CONFIG = f"[campaign]\nruns = 4\nstop = 2.5\nrequirements = {{{METRIC} = 0.05}}\n{TABLE2}"
SEARCH = ["--worst", METRIC, "--population", "6", "--iterations", "8", "--workers", "1", "--no-report"]
GRID = 5  # points per range: 125 runs over Da, b, gamma
TOLERANCE = 0.01  # the search's worst within 1 % of the grid's worst


def cli(*args: str, cwd: Path, fmu_dir: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", "campaign", "--fmu-dir", str(fmu_dir), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
    )


def main(*args: str, cwd: Path, fmu_dir: Path) -> int:
    """The CLI's main in this process (no interpreter start-up), run in `cwd`."""
    from orchestrator.cli import main as cli_main

    with contextlib.chdir(cwd):
        return cli_main(["campaign", "--fmu-dir", str(fmu_dir), *args])


def _worst(folder: Path) -> dict:
    return json.loads((folder / "worst.json").read_text())


@pytest.fixture(scope="module")
def searched(native_dir, tmp_path_factory) -> Path:
    """The folder of a whole search on the paper's loop (Table 2, the default box, 3 s)."""
    folder = tmp_path_factory.mktemp("worst")
    (folder / "c.toml").write_text(CONFIG)
    run = cli("--config", "c.toml", *SEARCH, "--out", "whole", cwd=folder, fmu_dir=native_dir)
    assert run.returncode == 0, run.stderr
    (folder / "whole.out").write_text(run.stdout)
    return folder


def _grid_values(native_dir: Path, folder: Path, ranges: dict, points: int, metric: str, **settings) -> list[float]:
    """The metric of a campaign over a grid of the box (points per range), run as cases."""
    axes = [[low + (high - low) * k / (points - 1) for k in range(points)] for low, high in ranges.values()]
    cases = tuple(dict(zip(ranges, values, strict=True)) for values in itertools.product(*axes))
    campaign = CampaignSettings(**settings, ranges=ranges, sampler="cases", cases=cases, runs=len(cases))
    run_campaign(campaign, folder, fmu_dir=native_dir, stream=io.StringIO())
    values = _column(folder / "runs.csv", metric)
    assert len(values) == len(cases) and all(values), values  # no run failed
    return [float(v) for v in values]


def _column(path: Path, metric: str) -> list[str]:
    """One column of a runs.csv, in run order, as written."""
    rows = sorted(csv.DictReader(path.open()), key=lambda r: int(r["run"]))
    return [r[metric] for r in rows]


def test_the_search_is_as_bad_as_a_dense_grid_every_vertex_and_every_draw(native_dir, searched, tmp_path):
    """Table 2 on the paper's box: the search's own worst max |e| after 2 s is within 1 % of the
    worst of a 5 x 5 x 5 grid (measured: 0.0919 at Da 0.08, b 8.49, gamma 22 against the grid's
    0.0927 at the vertex Da 0.08, b 8.5, gamma 22), and the
    reported worst is at least as bad as every grid point, vertex and draw; the CLI's summary
    line says so."""
    record = _worst(searched / "whole")["controllers"]["HGO-FL (Table 2)"]
    box = CampaignSettings().ranges
    grid = _grid_values(native_dir, tmp_path / "grid", box, GRID, METRIC, stop=2.5, controllers=_table2())
    assert record["search"]["value"] >= max(grid) * (1 - TOLERANCE), (record["search"], max(grid))
    assert record["worst"]["value"] >= max(grid) - 1e-12
    assert record["runs"] == {"vertices": 8, "draws": 4, "search": 48}
    assert record["worst"]["value"] >= max(record[k]["value"] for k in ("vertices", "draws", "search"))
    assert record["falsified"] and record["iterations"] == 8 and record["stopped"] == "budget"  # no --falsify
    (line,) = [line for line in (searched / "whole.out").read_text().splitlines() if line.startswith("HGO-FL")]
    worst = f"worst {METRIC} {record['worst']['value']:.6g} at plant.Da = 0.08, plant.b = 8.5, plant.gamma = 22"
    assert line.startswith(f"HGO-FL (Table 2): {worst} (found by a vertex, 48 search runs)"), line
    assert f"the draws' worst {METRIC} {record['draws']['value']:.6g}" in line and "(falsified)" in line, line


def _table2() -> tuple:
    from orchestrator.controllers import DEFAULT_CONTROLLERS

    return tuple(c for c in DEFAULT_CONTROLLERS if c.name == "HGO-FL (Table 2)")


@pytest.fixture(scope="module")
def replayed(native_dir, searched) -> str:
    """`campaign --cases whole/worst_cases.toml` into searched/cases; its stderr."""
    cases = ["--cases", "whole/worst_cases.toml", "--no-report", "--workers", "1"]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main("--config", "c.toml", *cases, "--out", "cases", cwd=searched, fmu_dir=native_dir) == 0
    return err.getvalue()


def test_the_case_file_feeds_a_cases_campaign_that_gives_the_same_row(searched, replayed):
    """worst_cases.toml through `campaign --cases`: one run at the worst point, whose metric is
    the search's value to the last bit (the same worker code made both rows)."""
    record = _worst(searched / "whole")["controllers"]["HGO-FL (Table 2)"]
    assert "1 cases draw of" in replayed, replayed
    assert _column(searched / "cases" / "runs.csv", METRIC) == [repr(record["worst"]["value"])]


def test_the_report_shows_the_searched_worst_beside_the_vertices_and_draws(searched, replayed):
    """A campaign folder's report, with a worst.json beside the campaign, gets the search's table
    (the section alone: drawing a whole report costs seconds)."""
    from analysis.report import _Report, load_campaign

    folder = searched / "reported"
    folder.mkdir()
    for name in ("worst.json", "summary.json", "runs.csv"):  # a campaign's files and a search's
        source = searched / ("whole" if name == "worst.json" else "cases") / name
        (folder / name).write_text(source.read_text())
    html = "\n".join(_Report(load_campaign(folder)).searched_worst())
    record = _worst(folder)["controllers"]["HGO-FL (Table 2)"]
    assert "The searched worst plant" in html and "worst (vertex)" in html, html
    assert all(f"<td>{k}</td>" in html for k in ("search", "vertices", "draws")), html
    assert "plant.gamma = 22" in html and "igwo, 6 points x 8 iterations" in html, html
    assert record["search"]["value"] < record["worst"]["value"]


def test_a_killed_search_resumes_to_the_same_point(native_dir, searched):
    """kill -9 once two iterations are checkpointed; --resume scores only the rest and writes the
    worst.json of the uninterrupted search."""
    checkpoint = searched / "cut" / "worst" / "HGO_FL__Table_2_" / "checkpoint.json"

    def stored() -> int:
        try:
            return json.loads(checkpoint.read_text())["iterations"]
        except (OSError, ValueError, KeyError):  # not written yet, or being replaced
            return 0

    command = [sys.executable, "-m", "orchestrator.cli", "campaign", "--fmu-dir", str(native_dir), "--config", "c.toml"]
    process = subprocess.Popen(
        [*command, *SEARCH, "--out", "cut"], cwd=searched, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    at = signal_when(process, lambda: stored() >= 2 and stored(), signal.SIGKILL, "two checkpointed iterations")
    process.communicate(timeout=DEADLINE_S)
    assert process.returncode == -signal.SIGKILL and not (searched / "cut" / "worst.json").exists()
    resumed = cli("--config", "c.toml", *SEARCH, "--out", "cut", "--resume", cwd=searched, fmu_dir=native_dir)
    assert resumed.returncode == 0, resumed.stderr
    assert f"resuming at iteration {at + 1} of 8" in resumed.stderr, resumed.stderr
    assert f"iteration {at}/8" not in resumed.stderr  # nothing scored twice
    assert _worst(searched / "cut") == _worst(searched / "whole")
    again = cli("--config", "c.toml", *SEARCH, "--out", "cut", cwd=searched, fmu_dir=native_dir)
    refused(again, "already holds a worst-plant search", "--resume")


def test_falsify_stops_once_a_requirement_is_broken(native_dir, searched, capsys):
    """`--worst margin --falsify`: Table 2's vertex that breaks max |e| after 2 s <= 0.05 has a
    negative margin, (0.05 - its max |e| after 2 s) / 0.05, and ends the search before its first
    iteration."""
    flags = ["--worst", "margin", *SEARCH[2:], "--falsify", "--out", "falsify"]
    assert main("--config", "c.toml", *flags, cwd=searched, fmu_dir=native_dir) == 0
    record = _worst(searched / "falsify")["controllers"]["HGO-FL (Table 2)"]
    assert record["stopped"] == "falsified" and record["iterations"] == 0 and record["runs"]["search"] == 0
    worst = record["worst"]
    assert worst["found_by"] == "vertex" and worst["value"] < 0
    assert worst["value"] == (0.05 - worst["metrics"][METRIC]) / 0.05
    assert worst["metrics"][METRIC] == _worst(searched / "whole")["controllers"]["HGO-FL (Table 2)"]["worst"]["value"]
    assert "worst margin -0.85" in capsys.readouterr().out


BUMP = '''
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class Bump(Fmi2Slave):
    """A first-order plant pushed down by a disturbance whose size peaks at p = 0.3, inside p's range."""

    author = "another tool"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.p, self.a, self.force, self.pos = 0.5, 1.0, 0.0, 0.0
        for name in ("p", "a"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
        self.register_variable(Real("force", causality=Fmi2Causality.input))
        self.register_variable(Real("pos", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        push = 2.0 * math.exp(-(((self.p - 0.3) / 0.2) ** 2))
        self.pos += step_size * (self.force - self.a * self.pos - push)
        return math.isfinite(self.pos)
'''

BUMP_LOOP = """connections = ["signals.yr -> controller.yr", "plant.pos -> controller.y", "controller.u -> plant.force"]

[components]
signals = "Signals"
controller = "PIDController"
plant = "Bump.fmu"

[experiment]
stop = 3.0
step = 0.005
output_interval = 0.01

[signals]
reference = "signals.yr"
output = "plant.pos"
input = "controller.u"

[tune]
controller = "pid"

[campaign]
runs = 3
ranges = {"plant.p" = [0.0, 1.0]}
"""


def test_the_worst_point_inside_the_box_is_found_not_a_vertex(native_dir, tmp_path):
    """A plant whose disturbance peaks at p = 0.3: the PID's RMSE is worst there (a grid of 11
    points: 0.5909 at 0.3 against 0.5761 and 0.5747 at the vertices), and the search finds p
    within 0.05 of 0.3 and the grid's worst within 0.1 %, worse than both vertices."""
    build_foreign_fmu(tmp_path, "Bump", BUMP, {"p": (0.0, 1.0)})
    (tmp_path / "loop.toml").write_text(BUMP_LOOP)
    args = ["--study", "loop.toml", "--worst", "rmse", "--population", "6", "--iterations", "5", "--workers", "1"]
    run = cli(*args, "--out", "w", cwd=tmp_path, fmu_dir=native_dir)
    assert run.returncode == 0, run.stderr
    (record,) = _worst(tmp_path / "w")["controllers"].values()
    from orchestrator.study import load_study

    study = load_study(tmp_path / "loop.toml", native_dir)
    grid = _grid_values(native_dir, tmp_path / "grid", {"plant.p": (0.0, 1.0)}, 11, "rmse", **_study_settings(study))
    assert max(grid) == grid[3] and grid[3] > max(grid[0], grid[-1]) * 1.02  # p = 0.3: the grid's worst
    assert abs(record["worst"]["draws"]["plant.p"] - 0.3) < 0.05, record["worst"]
    assert record["worst"]["found_by"] == "search" and record["worst"]["value"] >= max(grid) * (1 - 1e-3)
    assert record["worst"]["value"] > record["vertices"]["value"]


def _study_settings(study) -> dict:
    settings = CampaignSettings.from_study(study)
    return {"stop": settings.stop, "step": settings.step, "controllers": settings.controllers, "study": settings.study}


@pytest.mark.parametrize(
    ("flags", "config", "words"),
    [
        (["--worst", "nonsense"], CONFIG, ["--worst 'nonsense'", "unknown metric"]),
        (["--worst", METRIC], "[campaign]\nranges = {}\n", ["no ranges"]),
        (["--worst", "margin"], "[campaign]\nstop = 3.0\n", ["--worst margin", "no requirements"]),
        (["--falsify"], CONFIG, ["--falsify applies only with --worst"]),
        (["--worst", METRIC, "--optimizer", "simplex"], CONFIG, ["--optimizer 'simplex'", "igwo"]),
        (["--cases", "c.toml"], "[campaign]\nruns = 2\n", ["--cases", "c.toml", "unknown key campaign.runs"]),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(native_dir, tmp_path, capsys, flags, config, words):
    (tmp_path / "c.toml").write_text(config)
    assert main("--config", "c.toml", *flags, "--out", "never", cwd=tmp_path, fmu_dir=native_dir) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and all(w in err for w in words), err
    assert not (tmp_path / "never").exists()


def test_the_case_file_is_a_tune_scenarios_entry(searched, tmp_path):
    """worst_cases.toml's path in [tune] scenarios (relative to the tune's config): its cases are
    the tune's plants, beside a table given inline; a file without cases is one line naming the key."""
    from orchestrator.tune import TuneSettings

    cases = searched / "whole" / "worst_cases.toml"
    (tmp_path / "cases.toml").write_text(cases.read_text())
    (tmp_path / "t.toml").write_text('[tune]\nrobust = "worst"\nscenarios = ["cases.toml", {Da = 0.07}]\n')
    plants = TuneSettings.from_toml(tmp_path / "t.toml").plant_scenarios()
    worst = _worst(searched / "whole")["controllers"]["HGO-FL (Table 2)"]["worst"]["draws"]
    assert plants == [worst, {"Da": 0.07}]
    (tmp_path / "cases.toml").write_text("[campaign]\n")
    with pytest.raises(ConfigError, match=r"tune\.scenarios\[0\]: .*cases.toml: campaign.cases must be a non-empty"):
        TuneSettings.from_toml(tmp_path / "t.toml").plant_scenarios()
