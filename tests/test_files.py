"""Files a user opens are valid: strict JSON everywhere, checkpoints that restore exactly, and the
README and docs/ pages with no dead link and no command the CLI would refuse."""

import json
import math
import re
import shlex
from pathlib import Path

import pytest

from orchestrator.outputs import read_json, write_json
from orchestrator.tune import TuneSettings, read_checkpoint, run_tune


def strict_load(text: str):
    """json.loads that refuses NaN, Infinity and -Infinity, as JSON.parse in a browser does."""

    def refuse(token):
        raise ValueError(f"not JSON: {token}")

    return json.loads(text, parse_constant=refuse)


def test_non_finite_numbers_are_null_or_tagged_and_restored(tmp_path):
    data = {"J": math.inf, "terms": [math.nan, -math.inf, 1.5], "nested": {"x": float("nan")}}
    plain = strict_load(write_json(tmp_path / "a.json", data).read_text())
    assert plain == {"J": None, "terms": [None, None, 1.5], "nested": {"x": None}}
    exact = write_json(tmp_path / "b.json", data, exact=True)
    strict_load(exact.read_text())
    restored = read_json(exact)
    assert restored["J"] == math.inf and restored["terms"][1] == -math.inf and math.isnan(restored["terms"][0])
    assert not list(tmp_path.glob("*.part"))


def test_a_tune_whose_runs_all_fail_writes_strict_json_and_a_restorable_checkpoint(fmu_dir, tmp_path):
    # u = 1e308 overflows the plant in its first step: every candidate scores J = inf.
    settings = TuneSettings(
        population=4,
        iterations=2,
        stop=1.0,
        step=0.02,
        output_interval=0.02,
        seed=1,
        workers=1,
        fixed={"controller.u_min": 1e308, "controller.u_max": 1e308},
    )
    result = run_tune(settings, tmp_path / "t", fmu_dir=fmu_dir)
    assert result.fun == math.inf and result.failed_runs == 8
    for path in (tmp_path / "t").rglob("*.json"):
        strict_load(path.read_text())
    assert strict_load((tmp_path / "t" / "tune.json").read_text())["J"] is None
    checkpoint = read_checkpoint(tmp_path / "t")
    assert all(e["J"] == math.inf and "non-finite" in e["reason"] for it in checkpoint["evaluations"] for e in it)
    assert not list((tmp_path / "t").glob("*.part"))


def _cli(*args, cwd):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd, capture_output=True, text=True)


def test_report_on_a_campaign_without_runs_says_so_in_one_line(tmp_path):
    from orchestrator.store import ResultStore

    (tmp_path / "c").mkdir()
    store = ResultStore(tmp_path / "c" / "campaign.sqlite")
    store.begin("abc", {"runs": 2}, resume=False)
    store.close()
    run = _cli("report", "c", cwd=tmp_path)
    assert run.returncode == 2 and "nothing to report" in run.stderr, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and not (tmp_path / "c" / "report.html").exists()


def test_a_campaign_that_cannot_reach_its_scheduler_leaves_nothing_that_blocks_a_retry(fmu_dir, tmp_path):
    args = (
        "campaign",
        "--fmu-dir",
        str(fmu_dir),
        "--runs",
        "2",
        "--scheduler",
        "tcp://127.0.0.1:1",
        "--worker-wait",
        "2",
        "--out",
        "d",
    )
    run = _cli(*args, cwd=tmp_path)
    assert run.returncode == 1 and "cannot connect within 2 s" in run.stderr, run.stderr  # RunError
    assert len(run.stderr.strip().splitlines()) == 1 and not (tmp_path / "d").exists()
    # A store left by an attempt that never ran a run blocks no retry.
    from orchestrator.store import ResultStore

    (tmp_path / "e").mkdir()
    store = ResultStore(tmp_path / "e" / "campaign.sqlite")
    store.begin("other", {"runs": 9}, resume=False)
    store.close()
    store = ResultStore(tmp_path / "e" / "campaign.sqlite")
    store.begin("abc", {"runs": 2}, resume=False)  # no "already holds a campaign"
    store.close()


def test_the_repository_stands_on_its_own():
    """No pointer to files outside a clone; the model and the paper's errata are inside it."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    for path in [root / "README.md", *root.glob("docs/*.md"), *root.glob("*/*.py"), *root.glob("*/*/*.py")]:
        if ".venv" in path.parts or path.name == "test_files.py":
            continue
        text = path.read_text()
        assert "../shared" not in text and "DESIGN.md" not in text, path
    model = (root / "docs" / "model.md").read_text()
    readme = (root / "README.md").read_text()
    assert "Robust Output Feedback Linearization Control of Nonlinear CSTR" in readme and "docs/model.md" in readme
    for fact in ("dx2/dt   = -x2 - b*Da*(1 - x1)*phi(x2) + u + d(t)", "Table 2", "Kharitonov", "Section 5.2"):
        assert fact in model, fact
    assert "*.ssp" in (root / ".gitignore").read_text().split()


ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.M | re.S)


def _prose(text: str) -> str:
    """The page without its fenced blocks (whose `# comments` are no headings, `[x](y)` no links)."""
    return FENCE.sub("", text)


def _anchors(text: str) -> set[str]:
    """The #anchors GitHub gives a page's headings: lower case, punctuation dropped, spaces to '-'."""
    headings = re.findall(r"^#+ (.+)$", _prose(text), re.M)
    return {re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-") for heading in headings}


@pytest.mark.parametrize("page", PAGES, ids=lambda page: page.name)
def test_every_relative_link_resolves_to_a_file_and_its_anchor(page):
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", _prose(page.read_text())):
        if re.match(r"[a-z]+:", target):
            continue  # a web address
        path, _, anchor = target.partition("#")
        linked = (page.parent / path).resolve() if path else page
        if not linked.is_file() or (anchor and anchor not in _anchors(linked.read_text())):
            broken.append(target)
    assert broken == [], f"{page.relative_to(ROOT)}: dead links {broken}"


@pytest.mark.parametrize("page", PAGES, ids=lambda page: page.name)
def test_every_orchestrator_command_a_page_shows_parses(page):
    """Each `orchestrator ...` (or `.venv/bin/orchestrator ...`) in a fenced block, up to a `&&`,
    `|`, `)` or `# comment`, is accepted by the CLI's own argparse parser."""
    from orchestrator.cli import _parser

    commands = [
        shlex.split(command)
        for block in FENCE.findall(page.read_text())
        for command in re.findall(r"(?:^|[\s(/])orchestrator ([^&|;)#\n]*)", block)
    ]
    for argv in commands:
        try:
            _parser().parse_args(argv)
        except SystemExit:
            pytest.fail(f"{page.relative_to(ROOT)}: `orchestrator {shlex.join(argv)}` does not parse")
    if page.name == "README.md":
        assert len(commands) >= 4  # the Quickstart's build, simulate, tune and campaign


def test_the_readme_fits_on_a_screen_and_reaches_every_page():
    """README: at most 200 lines, the Quickstart's block first under its heading, the two figures
    small PNGs in docs/, and every page of docs/ linked from it."""
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    assert readme.split("## Quickstart\n\n", 1)[1].startswith("```\npython3 -m venv .venv && ")
    for figure in ("docs/loop.png", "docs/result.png"):
        assert f"]({figure})" in readme and (ROOT / figure).stat().st_size < 100_000, figure
    linked = {(ROOT / target).resolve() for target in re.findall(r"\]\((docs/[^)#\s]+)", readme)}
    assert set((ROOT / "docs").glob("*.md")) <= linked
