"""A multi-objective tune (`[tune] objectives = [...]`): the front of designs, not one J.

The optimizer (tuning.mogwo: MOGWO-CD by default, the published MOGWO, pymoo's NSGA-II) is told each design's objective
vector and its total violation of the requirements, so feasible designs come first (Deb's
constrained dominance, tuning.pareto). The front is the non-dominated set of every design
evaluated; its hypervolume is recorded per iteration against a reference point fixed by the
first iteration. A design is chosen from it by a stated rule and re-simulated at the fine step as
`best/`, as a single-objective tune's best is. The journal is the single-objective tune's
(orchestrator.tune's checkpoint.json and iterations.jsonl); a resume replays it into a fresh
optimizer of the same seed, which asks the same candidates again (checked).
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from orchestrator.cosim.errors import ConfigError
from orchestrator.front_settings import KNEE, rule_text
from orchestrator.interrupt import deferred_interrupts
from orchestrator.objective import TERMS, Evaluation, Objective, ObjectiveSpec
from orchestrator.outputs import write_json
from orchestrator.resume import FolderLock
from orchestrator.tune import (
    CHECKPOINT,
    Evaluator,
    Progress,
    TuneResult,
    TuneSettings,
    _certificate,
    _checkpoint,
    _fine_run,
    _pruning_figures,
    _requirements_record,
    _space_record,
    _where,
    _write_evaluations,
    objective_spec,
    open_journal,
    start_journal,
)
from tuning.mogwo import MultiObjectiveOptimizer, make_multi_optimizer
from tuning.pareto import hypervolume, knee, non_dominated, reference_point


def objective_values(evaluation: Evaluation, objectives: tuple[str, ...]) -> list[float]:
    """A design's objective vector: a J term from its terms (those of its worst scenario, as J's),
    a metric from its values (worst or mean over the scenarios); inf for a failed run."""
    if evaluation.status == "failed":
        return [math.inf] * len(objectives)
    values = evaluation.values or {}
    return [float(evaluation.terms[n]) if n in TERMS else float(values.get(n, math.nan)) for n in objectives]


def front_spec(spec: ObjectiveSpec, objectives: tuple[str, ...]) -> ObjectiveSpec:
    """The tune's objective with the metric objectives recorded in every evaluation's values."""
    return replace(spec, metrics=tuple(n for n in objectives if n not in TERMS))


def run_front(
    settings: TuneSettings,
    out_dir: Path,
    spec: ObjectiveSpec,
    resume: bool,
    progress: Progress | None,
    lock: FolderLock,
    figures: bool,
) -> TuneResult:
    """The loop of a tune with objectives, run_tune's `driver` (run_tune(..., driver=run_front)):
    writes tune.json, front.csv, hypervolume.csv, evaluations.csv, best/ and (unless figures is
    False) front.png; returns the TuneResult of the chosen design."""
    spec = front_spec(spec, settings.objectives)
    space = settings.search_space()
    optimizer = _new_optimizer(settings, space)
    log: list[list[Evaluation]] = []
    elapsed_before = 0.0
    checkpoint = open_journal(settings, out_dir, lock, resume)
    if checkpoint is not None:  # replayed into the fresh optimizer
        log = [[Evaluation.from_dict(e) for e in iteration] for iteration in checkpoint["evaluations"]]
        _replay(optimizer, log, settings.objectives, out_dir / CHECKPOINT)
        elapsed_before = checkpoint["wall_time_s"]
    start_journal(settings, spec, space, out_dir, lock, resume)
    progress = progress or Progress(settings)
    progress.begin(optimizer.nit)
    started = time.perf_counter()
    history = [_front_record(log[: k + 1], settings.objectives, log[0]) for k in range(len(log))]
    evaluator = Evaluator(spec, settings.workers)
    try:
        with deferred_interrupts() as interrupt:
            while not optimizer.done:
                population = optimizer.ask()
                evaluations = evaluator.submit(population, np.full(len(population), math.inf))()
                optimizer.tell(*_told(evaluations, settings.objectives))
                log.append(evaluations)
                history.append(_front_record(log, settings.objectives, log[0]))
                wall = elapsed_before + time.perf_counter() - started
                state = {"method": optimizer.name, "nit": optimizer.nit}
                _checkpoint(out_dir, settings, state, [history[-1]], evaluations, wall)
                record = history[-1]
                progress.line(
                    optimizer.nit,
                    f"front {record['front_size']} designs{'' if record['feasible'] else ' (none feasible)'}  "
                    f"hypervolume {record['hypervolume']:.6g}  evaluations {optimizer.nfev}",
                )
                interrupt.check()
    finally:
        evaluator.close()
    wall_time = elapsed_before + time.perf_counter() - started
    return _finish_front(settings, spec, optimizer, log, history, wall_time, out_dir, figures)


def _new_optimizer(settings: TuneSettings, space) -> MultiObjectiveOptimizer:
    return make_multi_optimizer(
        settings.optimizer,
        space.optimizer_bounds(),
        len(settings.objectives),
        settings.population,
        settings.iterations,
        settings.seed,
    )


def _told(evaluations: list[Evaluation], objectives: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The objective rows and violations an optimizer is told (inf for a failed run)."""
    F = np.array([objective_values(e, objectives) for e in evaluations], dtype=float)
    v = np.array([e.violation if e.status != "failed" else math.inf for e in evaluations], dtype=float)
    return F, v


def _replay(optimizer: MultiObjectiveOptimizer, log: list[list[Evaluation]], objectives, path: Path) -> None:
    """Bring a fresh optimizer to where the journal ends: ask, check it asks what was journaled, tell."""
    for k, evaluations in enumerate(log, start=1):
        asked = optimizer.ask()
        if asked.tolist() != [e.theta for e in evaluations]:
            raise ConfigError(f"--resume: {path}: iteration {k} of the journal is not what {optimizer.name} asks again")
        optimizer.tell(*_told(evaluations, objectives))


def _front_record(log: list[list[Evaluation]], objectives: tuple[str, ...], first: list[Evaluation]) -> dict:
    """An iteration's journal record: the front's size and hypervolume so far (reference point:
    the first iteration's worst finite values plus 10 % of their range)."""
    flat = [e for iteration in log for e in iteration]
    F, v = _told(flat, objectives)
    mask = non_dominated(F, v)
    reference = _reference(first, objectives)
    feasible = bool(mask.any() and v[mask][0] == 0)
    volume = hypervolume(F[mask], reference) if feasible and reference is not None else 0.0
    return {"front_size": int(mask.sum()), "hypervolume": volume, "feasible": feasible}


def _reference(first: list[Evaluation], objectives: tuple[str, ...]) -> np.ndarray | None:
    F, _ = _told(first, objectives)
    return reference_point(F) if np.all(np.isfinite(F), axis=1).any() else None


def _finish_front(
    settings: TuneSettings,
    spec: ObjectiveSpec,
    optimizer: MultiObjectiveOptimizer,
    log: list[list[Evaluation]],
    history: list[dict],
    wall_time: float,
    out_dir: Path,
    figures: bool,
) -> TuneResult:
    """Write front.csv, hypervolume.csv, evaluations.csv, tune.json and best/ (the chosen design
    at the fine step); front.png unless figures is False."""
    space, objectives = spec.space or settings.search_space(), settings.objectives
    flat = [e for iteration in log for e in iteration]
    F, v = _told(flat, objectives)
    mask = non_dominated(F, v)
    front = np.flatnonzero(mask)
    if not len(front):
        raise ConfigError("tune: every run failed: there is no front (widen nothing, check the loop)")
    column = knee(F[front]) if settings.choose == KNEE else int(np.argmin(F[front, objectives.index(settings.choose)]))
    chosen = flat[front[column]]
    best = space.gains(chosen.theta)
    fine = _fine_run(settings, spec, best, out_dir / "best", figures)
    requirements = _requirements_record(settings, spec, best, chosen)
    result = TuneResult(
        x=np.asarray(chosen.theta),
        fun=float(chosen.score),
        nfev=optimizer.nfev,
        nit=optimizer.nit,
        success=optimizer.done,
        message=f"{optimizer.nit} of {optimizer.iterations} iterations, {optimizer.nfev} evaluations",
        method=optimizer.name,
        best=best,
        terms=chosen.terms,
        wall_time_s=wall_time,
        failed_runs=sum(e.status == "failed" for e in flat),
        pruning=_pruning_figures(flat, spec, False),
        certificate=_certificate(settings, best, spec.system),
        fine_step=fine,
        settings=settings,
        J=float(chosen.J),
        violation=float(chosen.violation),
        requirements=requirements,
        feasible=all(r.met for r in requirements.values()),
        space=_space_record(space, chosen.theta),
        **_where(settings, space, best, chosen.theta),
    )
    reference = _reference(log[0], objectives)
    record = {
        **result.to_dict(),
        "objectives": list(objectives),
        "front": {
            "file": "front.csv",
            "size": len(front),
            "feasible": bool(v[front[0]] == 0),
            "hypervolume": [h["hypervolume"] for h in history],
            "hypervolume_reference": None if reference is None else reference.tolist(),
            "rule": rule_text(settings.choose, objectives),
            "chosen": dict(zip(objectives, F[front[column]].tolist(), strict=True)),
        },
    }
    write_json(out_dir / "tune.json", record)
    _write_front(out_dir / "front.csv", flat, front, front[column], space, objectives)
    _write_hypervolume(out_dir / "hypervolume.csv", history)
    _write_evaluations(out_dir / "evaluations.csv", log, space, list(settings.requirements))
    if figures:
        marks = _marks(settings, spec, flat, objectives, front[column])
        plot_front(out_dir / "front.png", F[front], list(objectives), marks)
    return result


def _write_front(path: Path, flat: list[Evaluation], front: np.ndarray, chosen: int, space, objectives) -> None:
    """front.csv: every design on the front, its gains, objectives, J, violation, feasibility."""
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow([*space.names, *objectives, "J", "violation", "feasible", "chosen"])
        for i in front:
            e = flat[i]
            values = objective_values(e, objectives)
            writer.writerow(
                [
                    *map(repr, space.natural(e.theta).values()),
                    *map(repr, values),
                    repr(float(e.J)),
                    repr(float(e.violation)),
                    int(e.violation == 0),
                    int(i == chosen),
                ]
            )


def _write_hypervolume(path: Path, history: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["iteration", "hypervolume", "front_size", "feasible"])
        for k, h in enumerate(history, start=1):
            writer.writerow([k, repr(h["hypervolume"]), h["front_size"], int(h["feasible"])])


def _marks(settings, spec: ObjectiveSpec, flat: list[Evaluation], objectives, chosen: int) -> dict[str, list[float]]:
    """The points front.png marks: the chosen design, the design of least single J among all
    evaluated (the paper's weighted J), and the kind's named design (Table 2) scored here."""
    F = [objective_values(e, objectives) for e in flat]
    single = min(range(len(flat)), key=lambda i: flat[i].score)
    marks = {"chosen": F[chosen], "least single J (the paper's weighted J)": F[single]}
    kind = settings.kind
    if kind.design and set(kind.design) >= set(spec.gains):
        with Objective(replace(spec, space=None)) as objective:
            named = objective.evaluate([float(kind.design[n]) for n in spec.gains])
        marks[kind.design_name] = objective_values(named, objectives)
    return marks


def plot_front(path: Path, front: np.ndarray, names: list[str], marks: dict[str, list[float]]) -> Path:
    """front.png: the front (two objectives) or its 2-D projections (three), with `marks`."""
    from analysis.plots import _save, plt

    pairs = [(0, 1)] if len(names) == 2 else [(0, 1), (0, 2), (1, 2)]
    fig, axes = plt.subplots(1, len(pairs), figsize=(5 * len(pairs), 4.2), squeeze=False)
    for ax, (i, j) in zip(axes[0], pairs, strict=True):
        ax.scatter(front[:, i], front[:, j], s=12, color="tab:blue", label="front")
        for (label, point), marker in zip(marks.items(), ("*", "s", "D"), strict=False):
            if all(map(math.isfinite, point)):
                ax.scatter(point[i], point[j], s=90, marker=marker, label=label, edgecolor="k")
        ax.set_xlabel(names[i])
        ax.set_ylabel(names[j])
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"the front of {len(front)} non-dominated designs")
    return _save(fig, path)


def search_front(objective: Objective, optimizer: MultiObjectiveOptimizer, objectives: tuple[str, ...]) -> np.ndarray:
    """Run `optimizer` to its budget on `objective` in this process (no journal, no files); the
    objective rows of every design evaluated, a failed run's as inf."""
    rows = []
    while not optimizer.done:
        evaluations = [objective.evaluate(theta) for theta in optimizer.ask()]
        F, v = _told(evaluations, objectives)
        optimizer.tell(F, v)
        rows.append(np.where(np.isfinite(v)[:, None], F, math.inf))
    return np.vstack(rows)


def compare_methods(
    settings: TuneSettings,
    fmu_dir: Path | None,
    seeds: range | list[int],
    methods: tuple[str, ...] = ("mogwo-cd", "mogwo", "nsga2"),
) -> dict:
    """The hypervolume of each method's front at equal budget (settings' population x iterations,
    its objectives), per seed: paired, each seed's fronts measured against one reference point
    (the worst finite values over all the methods' evaluations plus 10 % of their range). Returns
    {"hypervolume": {method: [per seed]}, "median": {method: ...}, "wilcoxon_p": the first
    method's paired Wilcoxon p against the last, "wilcoxon_p_against_last": {method: p} for each
    other method, "evaluations": {method: [per seed]}}."""
    from tuning.benchmarks import paired_wilcoxon

    spec = front_spec(objective_spec(settings, fmu_dir), settings.objectives)
    space = settings.search_space()
    volumes: dict[str, list[float]] = {m: [] for m in methods}
    counts: dict[str, list[int]] = {m: [] for m in methods}
    with Objective(spec) as objective:
        for seed in seeds:
            evaluated = {}
            for method in methods:
                optimizer = make_multi_optimizer(
                    method,
                    space.optimizer_bounds(),
                    len(settings.objectives),
                    settings.population,
                    settings.iterations,
                    seed,
                )
                evaluated[method] = search_front(objective, optimizer, settings.objectives)
                counts[method].append(len(evaluated[method]))
            reference = reference_point(np.vstack(list(evaluated.values())))
            for method, F in evaluated.items():
                volumes[method].append(hypervolume(F[non_dominated(F)], reference))
    last = methods[-1]
    against = {m: paired_wilcoxon(volumes[m], volumes[last]) for m in methods[:-1]}
    return {
        "hypervolume": volumes,
        "median": {m: float(np.median(v)) for m, v in volumes.items()},
        "wilcoxon_p": against[methods[0]],
        "wilcoxon_p_against_last": against,
        "evaluations": counts,
    }
