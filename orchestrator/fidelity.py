"""Multi-fidelity scoring for a tune (`[tune] fidelity = [0.02, 0.005, 0.001]`): successive halving over steps.

A level is a step and, with `fidelity_stops = [3.0, 20.0]`, a horizon: a coarse level may
simulate a shorter time (at the same step or a coarser one), the last level the tune's whole stop.

Every candidate of an iteration is scored at the first (coarsest) step; the best `promote` share
of them (at least one; by Deb's rules, failed runs never) is scored again at the next step, the
best share of those at the next, and so on. The optimizer is told a score that ranks a design
scored at a finer step before any scored only at a coarser one, and designs of one step by their
score there: the designs it compares at the end (its leaders) are compared at the finest step.
Runs are never pruned (a bound from one step does not bound another's J). tune.json's `fidelity`
says how many evaluations each step got and what they cost.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.system import check_experiment
from orchestrator.objective import Evaluation, Objective, ObjectiveSpec
from orchestrator.pool import chunk_size, worker_pool

FIDELITY_TIER = 1e200  # above any score a design of the finest step is told (J, or Deb's 1e100 x (1 + violation))


def check_fidelity(
    steps: object, promote: object, step: object, stop: float, objectives: bool, stops: bool = False
) -> tuple[float, ...]:
    """The steps (two or more, strictly decreasing, or with `stops` (tune.fidelity_stops given)
    non-increasing, each a whole step of the horizon) as a tuple; ConfigError naming the key
    otherwise (also for a `step` other than the first, or a front)."""
    if objectives:
        raise ConfigError("tune.fidelity applies to a single-objective tune (not with tune.objectives)")
    values = tuple(steps) if isinstance(steps, (list, tuple)) else None
    if values is None or len(values) < 2 or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in values):
        raise ConfigError(f"{steps!r} must be a list of two or more steps, coarse to fine", "tune.fidelity")
    for k, value in enumerate(values):
        check_experiment("tune", {"step": f"fidelity[{k}]"}, stop=stop, step=value, output_interval=value)
    if any(fine > coarse or (fine == coarse and not stops) for coarse, fine in zip(values, values[1:], strict=False)):
        what = "no coarser than" if stops else "finer than"
        raise ConfigError(f"{list(values)!r}: each step must be {what} the one before", "tune.fidelity")
    if step is not None and step != values[0]:
        raise ConfigError(f"{step!r}: with tune.fidelity the tuning step is its first, {values[0]!r}", "tune.step")
    if isinstance(promote, bool) or not isinstance(promote, (int, float)) or not 0 < promote <= 1:
        raise ConfigError(f"{promote!r} must be a share in (0, 1]", "tune.promote")
    return tuple(float(v) for v in values)


def check_fidelity_stops(stops: object, steps: tuple[float, ...], stop: float) -> tuple[float, ...]:
    """Each fidelity level's horizon (`tune.fidelity_stops`, one per step, non-decreasing, the last
    the tune's stop; each a whole number of its level's steps) as a tuple, () when not given; a
    level must differ from the one before in its step or its horizon. ConfigError naming the key
    otherwise."""
    if stops == ():
        return ()
    values = tuple(stops) if isinstance(stops, (list, tuple)) else None
    if (
        values is None
        or len(values) != len(steps)
        or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in values)
    ):
        raise ConfigError(
            f"{stops!r} must be a list of {len(steps)} horizons, one per fidelity step", "tune.fidelity_stops"
        )
    for k, (value, step) in enumerate(zip(values, steps, strict=True)):
        if 0 < value < step:
            raise ConfigError(f"{value!r} is shorter than its level's step {step:g}", f"tune.fidelity_stops[{k}]")
        check_experiment("tune", {"stop": f"fidelity_stops[{k}]"}, stop=value, step=step, output_interval=step)
    if values[-1] != stop or any(b < a for a, b in zip(values, values[1:], strict=False)):
        raise ConfigError(
            f"{list(values)!r}: each horizon must be no shorter than the one before, the last the tune's stop "
            f"({stop:g})",
            "tune.fidelity_stops",
        )
    levels = list(zip(steps, values, strict=True))
    if any(a == b for a, b in zip(levels, levels[1:], strict=False)):
        raise ConfigError(f"{list(values)!r}: a level repeats the step and horizon before it", "tune.fidelity_stops")
    return tuple(float(v) for v in values)


@dataclass
class StagedEvaluation(Evaluation):
    """A candidate's evaluation at the finest step it reached (J, terms, ... are that step's), its
    `tier` (0: the finest step of the tune), its rank among the iteration's designs of that tier,
    and per step reached [step, J, simulated_s, wall_time_s]."""

    step: float = 0.0
    tier: int = 0
    rank: int = 0
    stages: list = field(default_factory=list)

    @property
    def score(self) -> float:
        """The evaluation's score at its step for the finest step's designs; above all of them,
        by tier and then rank, for the others (inf stays inf)."""
        base = super().score
        if self.tier == 0 or not math.isfinite(base):
            return base
        return FIDELITY_TIER * (self.tier + (self.rank + 1) / 1e6)  # ranks < 1e6: the order kept


_objectives: dict[int, Objective] = {}  # this process's objective of each level


def _start(specs: list[ObjectiveSpec]) -> None:
    for level, spec in enumerate(specs):
        _objectives[level] = Objective(spec)


def _evaluate(task: tuple[int, list[float]]) -> Evaluation:
    level, theta = task
    return _objectives[level].evaluate(theta)


def _order(evaluations: Sequence[Evaluation]) -> list[int]:
    """Indices of the evaluations by score (Deb's rules), failed runs left out."""
    scored = [i for i, e in enumerate(evaluations) if math.isfinite(e.score)]
    return sorted(scored, key=lambda i: evaluations[i].score)


class StagedEvaluator:
    """orchestrator.tune.Evaluator's interface (submit, close) over one objective per step."""

    def __init__(
        self, spec: ObjectiveSpec, steps: tuple[float, ...], promote: float, workers: int, stops: tuple[float, ...] = ()
    ):
        base = spec.experiment or spec.system.experiment
        self.steps, self.promote, self.workers = steps, promote, workers
        horizons = stops or (base.stop,) * len(steps)  # a level: a step and a horizon
        specs = [
            replace(spec, experiment=replace(base, step=s, stop=h, output_interval=max(base.output_interval, s)))
            for s, h in zip(steps, horizons, strict=True)
        ]
        self.pool = worker_pool(workers, _start, specs) if workers > 1 else None
        if self.pool is None:
            _start(specs)

    def _map(self, tasks: list[tuple[int, list[float]]]) -> list[Evaluation]:
        if self.pool is None:
            return [_evaluate(task) for task in tasks]
        return self.pool.map_async(_evaluate, tasks, chunksize=chunk_size(len(tasks), self.workers)).get()

    def submit(self, population: np.ndarray, bounds: np.ndarray) -> Callable[[], list[Evaluation]]:
        """Score a population level by level (the bounds are ignored: no pruning); on the call."""
        return lambda: list(self.score(population.tolist()))

    def score(self, population: list[list[float]]) -> list[StagedEvaluation]:
        """Successive halving over the steps (module docstring)."""
        levels = len(self.steps)
        current = list(range(len(population)))
        stages: list[list] = [[] for _ in population]
        last: dict[int, tuple[int, Evaluation]] = {}
        for level, step in enumerate(self.steps):
            results = self._map([(level, population[i]) for i in current])
            for i, e in zip(current, results, strict=True):
                stages[i].append([step, e.J, e.simulated_s, e.wall_time_s])
                last[i] = (level, e)
            ranked = [current[k] for k in _order(results)]
            current = ranked[: max(1, math.ceil(self.promote * len(current)))] if level + 1 < levels else []
            if not current:
                break
        out: list[StagedEvaluation] = []
        for i in range(len(population)):
            level, e = last[i]
            out.append(
                StagedEvaluation(
                    **{**e.__dict__, "wall_time_s": sum(s[3] for s in stages[i])},
                    step=self.steps[level],
                    tier=levels - 1 - level,
                    stages=stages[i],
                )
            )
        for tier in {e.tier for e in out}:  # the rank within its tier, by score there
            members = [e for e in out if e.tier == tier]
            for rank, k in enumerate(_order(members)):
                members[k].rank = rank
        return out

    def close(self) -> None:
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None
        for objective in _objectives.values():
            objective.close()
        _objectives.clear()


def fidelity_record(flat: list[Evaluation], steps: tuple[float, ...], promote: float, stops: tuple = ()) -> dict:
    """tune.json's `fidelity`: the steps (and `stops`, the levels' horizons, when given), the
    promoted share, and per level the evaluations it got, their simulated time, communication steps
    and wall time (their cost). A design's k-th stage is its k-th level."""
    per_step = [{"step": s, "evaluations": 0, "simulated_s": 0.0, "steps": 0, "wall_time_s": 0.0} for s in steps]
    for entry, horizon in zip(per_step, stops, strict=False):
        entry["stop"] = horizon
    for e in flat:
        for entry, (step, _, simulated, wall) in zip(per_step, getattr(e, "stages", []), strict=False):
            entry["evaluations"] += 1
            entry["simulated_s"] += simulated
            entry["steps"] += round(simulated / step)
            entry["wall_time_s"] += wall
    record: dict = {"steps": list(steps), "promote": promote, "per_step": per_step}
    if stops:
        record["stops"] = list(stops)
    return record
