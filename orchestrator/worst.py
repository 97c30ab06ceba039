"""The worst plant in a campaign's box: `orchestrator campaign --worst METRIC`.

Random draws and the box's vertices are samples; the worst case of a nonlinear loop need not be
among them. As the falsification tools do (S-TaLiRo, Breach), an optimizer of tuning.METHODS
searches the campaign's ranges, per controller, for the point that maximizes a metric (or, with
`margin`, that has the least normalized margin to the campaign's requirements). Every run is a
campaign run (orchestrator.runs.Worker on the campaign's tasks), so the worst point gives the
same row when a later campaign runs it as a case. Each controller's search is journaled as a tune
is (orchestrator.tune's checkpoint and iterations.jsonl, in OUT/worst/CONTROLLER/), so a killed
search resumes with --resume to the same point.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from analysis.metrics import METRIC_NAMES
from analysis.traces import trace_folder
from orchestrator.campaign import CampaignSettings, _check_against_the_fmus, draw, tasks_for
from orchestrator.checks import whole_number
from orchestrator.context import RunContext
from orchestrator.cosim.errors import ConfigError
from orchestrator.interrupt import deferred_interrupts
from orchestrator.objective import box_vertices
from orchestrator.outputs import read_json, write_json
from orchestrator.pool import check_workers, worker_pool
from orchestrator.requirements import INFEASIBLE, Requirement
from orchestrator.resume import FolderLock, check_resume
from orchestrator.runs import CampaignTask, Worker, run_pool_batch, start_worker
from orchestrator.store import StoredRun
from orchestrator.tune import CHECKPOINT, _checkpoint, read_checkpoint
from tuning.optimizer import METHODS

MARGIN = "margin"  # --worst margin: the least normalized margin to the campaign's requirements
WORST_JSON, CASES_FILE, FOLDER, BASELINE = "worst.json", "worst_cases.toml", "worst", "baseline.json"


@dataclass(frozen=True)
class WorstSettings:
    """What the search maximizes and with which optimizer and budget (the seed is the campaign's)."""

    metric: str
    optimizer: str = "igwo"
    population: int = 10
    iterations: int = 10
    falsify: bool = False  # stop a controller's search once a run breaks a requirement (or fails)

    def __post_init__(self) -> None:
        if self.metric not in (*METRIC_NAMES, MARGIN):
            raise ConfigError(f"--worst {self.metric!r}: unknown metric (metrics: {', '.join(METRIC_NAMES)}, {MARGIN})")
        if self.optimizer not in METHODS:
            raise ConfigError(f"--optimizer {self.optimizer!r} must be one of {', '.join(METHODS)}")
        whole_number(self.population, "--population", 4)
        whole_number(self.iterations, "--iterations", 1)

    def check(self, campaign: CampaignSettings) -> None:
        """Refuse (ConfigError) a search the campaign cannot give: nothing ranged, a margin or a
        falsification without requirements, sensor noise (a search needs one value per point)."""
        if not campaign.ranges:
            raise ConfigError("--worst: the campaign has no ranges to search (give [campaign.ranges])")
        if campaign.noise_std:
            raise ConfigError(
                f"--worst: campaign.noise_std = {campaign.noise_std:g}: the search needs a loop without sensor noise "
                "(one value per point)"
            )
        if (self.metric == MARGIN or self.falsify) and not campaign.requirements:
            flag = f"--worst {MARGIN}" if self.metric == MARGIN else "--falsify"
            raise ConfigError(f"{flag}: the campaign has no requirements ([campaign.requirements] or a --tune's)")


@dataclass(frozen=True)
class Point:
    """One evaluated point of the box: its values, the run's status and tracking metrics, the searched
    value (the metric, or the margin) and the score told to the optimizer (lower: worse plant)."""

    draws: dict[str, float]
    status: str
    metrics: dict[str, Any]
    value: float | None
    score: float
    falsified: bool  # the run failed or broke a requirement

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Point:
        return cls(**data)


def _point(row: StoredRun, draws: dict[str, float], metric: str, requirements: tuple[Requirement, ...]) -> Point:
    """The Point of a campaign row: a failed run is the worst a plant can be (score -1e100)."""
    metrics = {m: row.metrics.get(m) for m in METRIC_NAMES}  # not the run's cost: the same on every machine
    if row.status != "ok":
        return Point(draws, row.status, metrics, None, -INFEASIBLE, True)
    values = {m: math.nan if (v := metrics[m]) is None else float(v) for m in METRIC_NAMES}
    broken = any(r.excess(values[r.metric]) > 0 for r in requirements)
    if metric == MARGIN:
        value = min((r.limit - values[r.metric]) / (abs(r.limit) or 1.0) for r in requirements)
        score = value
    else:
        value = values[metric]
        score = -value
    if math.isnan(value):  # undefined for this run: not a candidate for the worst
        return Point(draws, "ok", metrics, None, math.inf, broken)
    return Point(draws, "ok", metrics, value, score, broken)


class _Runs:
    """The campaign's worker code for the whole search: one Worker here, or a local pool of them;
    rows come back in the order of the tasks."""

    def __init__(self, context: RunContext, workers: int, kinds: tuple[str, ...]):
        self.stack = ExitStack()
        self.workers = workers
        if workers <= 1:
            worker = Worker(context, kinds)
            self.stack.callback(worker.close)
            self.map: Callable = lambda batches: map(worker.run_batch, batches)
        else:
            pool = self.stack.enter_context(worker_pool(workers, start_worker, context, kinds))
            self.map = lambda batches: pool.map(run_pool_batch, batches)

    def __call__(self, tasks: list[CampaignTask]) -> list[StoredRun]:
        size = max(1, math.ceil(len(tasks) / self.workers))
        batches = [tasks[i : i + size] for i in range(0, len(tasks), size)]
        return [finished.row for runs in self.map(batches) for finished in runs]

    def close(self) -> None:
        self.stack.close()


@dataclass
class _Search:
    """One controller's search: its folder, what it compares and how it scores."""

    campaign: CampaignSettings
    worst: WorstSettings
    controller: Any  # a ControllerSpec
    folder: Path
    runs: _Runs
    stream: Any

    def comparable(self) -> dict:
        """What defines this search's result (resume refuses any other)."""
        return {
            **asdict(self.worst),
            "campaign": self.campaign.comparable(),
            "requirements": self.campaign.requirements,
            "controller": self.controller.name,
        }

    def evaluate(self, points: list[dict[str, float]]) -> list[Point]:
        """The campaign's rows of this controller at `points`, as Points."""
        name = self.controller.name
        tasks = [t for t in tasks_for(self.campaign, points, set()) if t.controller.name == name]
        requirements = tuple(Requirement(m, limit) for m, limit in self.campaign.requirements.items())
        rows = self.runs(tasks)
        return [_point(row, p, self.worst.metric, requirements) for row, p in zip(rows, points, strict=True)]

    def baseline(self, resume: bool) -> dict[str, list[Point]]:
        """The vertices' and the campaign's draws' Points, read back on --resume when stored."""
        path = self.folder / BASELINE
        if resume and path.exists():
            stored = read_json(path)
            check_resume(stored["settings"], self.comparable(), path, "worst-plant search")
            return {k: [Point.from_dict(p) for p in stored[k]] for k in ("vertices", "draws")}
        vertices = box_vertices(self.campaign.ranges)
        draws = draw(self.campaign)
        points = self.evaluate([*vertices, *draws])
        found = {"vertices": points[: len(vertices)], "draws": points[len(vertices) :]}
        write_json(
            path,
            {"settings": self.comparable(), **{k: [p.to_dict() for p in v] for k, v in found.items()}},
            exact=True,
        )
        return found

    def run(self, resume: bool) -> dict:
        """Search (or go on searching) this controller's box; return its record for worst.json."""
        from tuning import make_optimizer
        from tuning.optimizer import Optimizer, record_state

        self.folder.mkdir(parents=True, exist_ok=True)
        names = list(self.campaign.ranges)
        bounds = [self.campaign.ranges[n] for n in names]
        log: list[list[Point]] = []
        elapsed = 0.0
        if resume and (self.folder / CHECKPOINT).exists():
            checkpoint = read_checkpoint(self.folder, truncate=True)
            check_resume(checkpoint["settings"], self.comparable(), self.folder / CHECKPOINT, "worst-plant search")
            optimizer = Optimizer.from_state(checkpoint["optimizer"])
            log = [[Point.from_dict(p) for p in iteration] for iteration in checkpoint["evaluations"]]
            elapsed = checkpoint["wall_time_s"]
            self.say(f"resuming at iteration {optimizer.nit + 1} of {self.worst.iterations} ({optimizer.nit} done)")
        else:
            optimizer = make_optimizer(
                self.worst.optimizer, bounds, self.worst.population, self.worst.iterations, self.campaign.seed
            )
        started = time.perf_counter()
        with deferred_interrupts() as interrupt:  # Ctrl-C once the baseline or an iteration is stored
            found = self.baseline(resume)
            beside = _worst([*found["vertices"], *found["draws"]])
            self.say(
                f"{len(found['vertices'])} vertices and {len(found['draws'])} draws, worst "
                + ("none" if beside is None else _value_text(beside, self.worst.metric))
            )
            falsified = any(p.falsified for p in (*found["vertices"], *found["draws"], *_flat(log)))
            interrupt.check()
            while not optimizer.done and not (self.worst.falsify and falsified):
                asked = [dict(zip(names, map(float, x), strict=True)) for x in optimizer.ask()]
                points = self.evaluate(asked)
                optimizer.tell(np.array([p.score for p in points]))
                log.append(points)
                falsified = falsified or any(p.falsified for p in points)
                wall = elapsed + time.perf_counter() - started
                state = optimizer.get_state(history=False)
                # The tune's journal: it reads the settings' comparable() and each evaluation's to_dict().
                _checkpoint(self.folder, self, state, record_state(optimizer.history[-1]), points, wall)  # type: ignore[arg-type]
                self.progress(optimizer.nit, _worst(_flat(log)), len(_flat(log)))
                interrupt.check()
        search = _flat(log)
        everything = {"search": search, "vertex": found["vertices"], "draw": found["draws"]}  # a tie: the search
        by = {source: _worst(points) for source, points in everything.items()}
        worst, source = min(((p, s) for s, p in by.items() if p is not None), key=lambda found: found[0].score)
        return {
            "worst": {**worst.to_dict(), "found_by": source},
            "search": _record(by["search"]),
            "vertices": _record(by["vertex"]),
            "draws": _record(by["draw"]),
            "runs": {"vertices": len(found["vertices"]), "draws": len(found["draws"]), "search": len(search)},
            "iterations": optimizer.nit,
            "falsified": falsified,
            "stopped": "falsified" if optimizer.nit < self.worst.iterations else "budget",
        }

    def say(self, text: str) -> None:
        print(f"worst plant, {self.controller.name}: {text}", file=self.stream, flush=True)

    def progress(self, iteration: int, worst: Point | None, evaluations: int) -> None:
        value = "none yet" if worst is None else _value_text(worst, self.worst.metric)
        self.say(f"iteration {iteration}/{self.worst.iterations}, worst {value}, {evaluations} search runs")


def _flat(log: list[list[Point]]) -> list[Point]:
    return [p for iteration in log for p in iteration]


def _worst(points: list[Point]) -> Point | None:
    """The worst of the points (the lowest score; the first of equals), None when there are none."""
    return min(points, key=lambda p: p.score) if points else None


def _record(point: Point | None) -> dict | None:
    return None if point is None else point.to_dict()


def _value_text(point: Point | dict, metric: str) -> str:
    """`max_abs_e 0.0123`, `margin -0.2`, `a failed run`, or `settling_time undefined`."""
    record = point.to_dict() if isinstance(point, Point) else point
    if record["status"] != "ok":
        return "a failed run"
    return f"{metric} {'undefined' if record['value'] is None else format(record['value'], '.6g')}"


def run_worst(
    campaign: CampaignSettings,
    worst: WorstSettings,
    out_dir: Path,
    fmu_dir: Path | None = None,
    workers: int = 1,
    resume: bool = False,
    stream=None,
    header: str | None = None,
    stepper: str | None = None,
) -> dict:
    """Search every controller's worst plant into out_dir (worst.json, worst_cases.toml and the
    journals in worst/); return worst.json's content. The folder is locked while it runs."""
    out_dir, stream = Path(out_dir), stream if stream is not None else sys.stderr
    worst.check(campaign)
    check_workers(workers, "--workers")
    if not resume and ((out_dir / WORST_JSON).exists() or (out_dir / FOLDER).exists()):
        raise ConfigError(
            f"{out_dir} already holds a worst-plant search; pass --resume to continue it or choose another --out"
        )
    if resume and not (out_dir / FOLDER).exists():
        raise ConfigError(f"--resume: {out_dir / FOLDER} does not exist (no worst-plant search to continue)")
    _check_against_the_fmus(campaign, draw(campaign)[:1] or [{}], fmu_dir, stepper)
    out_dir.mkdir(parents=True, exist_ok=True)
    with FolderLock(out_dir, "worst-plant search") as lock:
        lock.acquire()
        if header:
            print(header, file=stream, flush=True)
        runs = _Runs(RunContext.of(fmu_dir, stepper, campaign.study), workers, campaign.kinds)  # their FMU sets only
        try:
            controllers = {
                c.name: _Search(campaign, worst, c, out_dir / FOLDER / trace_folder(c.name), runs, stream).run(resume)
                for c in campaign.controllers
            }
        finally:
            runs.close()
        record = {
            "metric": worst.metric,
            "settings": {**asdict(worst), "seed": campaign.seed, "ranges": campaign.ranges},
            "requirements": campaign.requirements,
            "controllers": controllers,
        }
        write_json(out_dir / WORST_JSON, record)
        write_cases(out_dir / CASES_FILE, record)
    return record


def write_cases(path: Path, record: dict) -> Path:
    """The worst points as a [campaign] cases file: `campaign --cases FILE` runs them, and each
    inline table can be copied into a tune's [tune] scenarios."""
    lines = [
        f"# The worst plants of `orchestrator campaign --worst {record['metric']}`, one case per controller.",
        "# Run them with `orchestrator campaign ... --cases THIS_FILE`; a case is also a [tune] scenarios entry.",
        "[campaign]",
        'sampler = "cases"',
        "cases = [",
    ]
    for name, entry in record["controllers"].items():
        values = ", ".join(f"{_toml_key(k)} = {float(v)!r}" for k, v in entry["worst"]["draws"].items())
        lines.append(f"  {{{values}}},  # {name}: {_value_text(entry['worst'], record['metric'])}")
    lines.append("]")
    from fmus.files import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return path


def _toml_key(name: str) -> str:
    return '"' + name.replace("\\", "\\\\").replace('"', '\\"') + '"'


_BY = {"search": "the search", "vertex": "a vertex", "draw": "a draw"}


def summary_lines(record: dict) -> list[str]:
    """The CLI summary of worst.json: per controller the worst point, its value, the worst vertex
    and draw beside it, and whether a requirement was falsified."""
    metric, lines = record["metric"], []
    for name, entry in record["controllers"].items():
        point = entry["worst"]
        at = ", ".join(f"{k} = {v:.6g}" for k, v in point["draws"].items())
        beside = "; ".join(
            f"the {what}' worst {'none' if entry[key] is None else _value_text(entry[key], metric)}"
            for what, key in (("vertices", "vertices"), ("draws", "draws"))
        )
        verdict = "a requirement is broken (falsified)" if entry["falsified"] else "every requirement met"
        if not record["requirements"]:
            verdict = "no requirements"
        lines.append(
            f"{name}: worst {_value_text(point, metric)} at {at} (found by {_BY[point['found_by']]}, "
            f"{entry['runs']['search']} search runs); {beside}; {verdict}"
        )
    return lines
