"""`orchestrator tune`: reparameterize the FMUs, score the runs, and certify the best design.

Each iteration asks the optimizer for a population, scores it through the FMUs (in worker
processes that each load the FMUs once and reset between runs: pythonfmu runs under the host's
GIL, so processes, not threads), tells the scores back and checkpoints. `--resume` continues
from the last finished iteration and ends where an uninterrupted tune with the same seed ends.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from fmus.components.problem import (
    CONTROLLER_KINDS,
    PARAMETER_KIND,
    PLANT_BOX,
    REFERENCE,
    SPACES,
    ControllerKind,
    SearchSpace,
    controller_kind,
    interval,
    parameter_kind,
    search_space,
)
from orchestrator.checks import non_negative, whole_number
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.system import SystemDescription, check_experiment, check_seed, read_settings_table
from orchestrator.interrupt import deferred_interrupts
from orchestrator.objective import (
    DEFAULT_WEIGHTS,
    TERMS,
    Evaluation,
    Objective,
    ObjectiveSpec,
    box_vertices,
    scenario_parameters,
)
from orchestrator.outputs import dumps, loads, write_json, write_run
from orchestrator.pool import check_workers, chunk_size, import_in_background, worker_pool
from orchestrator.requirements import Requirement, requirements_from_table
from orchestrator.resume import FolderLock, check_resume
from orchestrator.study import (
    Study,
    certificate_scope,
    check_parameters,
    check_roles_for,
    kind_of_gains,
    load_study,
)
from orchestrator.systems import builtin_system
from tuning.optimizer import METHODS, OptimizeResult

OPTIMIZERS = tuple(METHODS)  # tuning.METHODS: gwo (the paper's), igwo (the default), pso, ga
ROBUST = ("nominal", "worst", "mean")
_KEYS = {
    "controller",
    "optimizer",
    "population",
    "iterations",
    "seed",
    "workers",
    "step",
    "stop",
    "output_interval",
    "prune",
    "robust",
    "scenarios",
    "bounds",
    "weights",
    "fixed",
    "fine_step",
    "requirements",
    "space",
    "epsilon",
    "samples",
    "noise_std",
    "noise_seeds",
    "gains",
    "objectives",
    "choose",
    "fidelity",
    "fidelity_stops",
    "promote",
}
CHECKPOINT, ITERATIONS = "checkpoint.json", "iterations.jsonl"  # the tune's journal in its folder
_NOT_COMPARED = {"workers"}  # settings that may change between an interrupted tune and its resume
# Keys added by issue 28 (orchestrator.front, orchestrator.fidelity): left out of tune.json and the checkpoint at their
# defaults, so that a single-objective tune writes the records it wrote before.
_LATER_DEFAULTS: dict[str, Any] = {
    "objectives": (),
    "choose": "knee",
    "fidelity": (),
    "fidelity_stops": (),
    "promote": 0.25,
}


@dataclass(frozen=True)
class TuneSettings:
    """What a tune does; the defaults are the paper's budget (30 wolves, 50 iterations, 20 s)."""

    controller: str = "fl"
    optimizer: str = ""  # "": igwo (mogwo-cd with objectives); "gwo" is the paper's Algorithm 1 (docs/tuning.md)
    population: int = 30
    iterations: int = 50
    seed: int = 0
    workers: int = 1
    step: float | None = None  # None: the kind's tuning step (0.02 for fl, pid: ranks designs as 0.001 does)
    stop: float = 20.0
    output_interval: float = 0.02
    prune: bool = True
    robust: str = "nominal"  # score the nominal plant, or the worst / mean over `scenarios`
    scenarios: (
        tuple | str
    ) = ()  # plant parameter sets for robust scoring; () the box vertices; "sample": `samples` draws;
    # an entry may be a tune.json path instead of a table: the worst plant its certificate names
    bounds: dict = field(default_factory=dict)
    weights: dict = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    fixed: dict = field(default_factory=dict)  # other "component.parameter" values, e.g. observer.scaling
    fine_step: float = 0.001  # the best design is re-simulated at this step
    requirements: dict = field(default_factory=dict)  # metric -> upper limit (orchestrator.requirements)
    space: str = "paper"  # what is searched (fmus.components.problem.search_space)
    epsilon: float | None = None  # the effective space's epsilon (default Table 2's)
    samples: int = 8  # plant scenarios drawn from the box with scenarios = "sample"
    noise_std: float = 0.0  # sensor noise on y in every scenario (the plant FMU's noise_std)
    noise_seeds: tuple = ()  # with noise: each plant scenario once per seed (default: seed 0 only)
    study: str | None = None  # the study file whose loop is tuned (None: the built-in study of `controller`)
    gains: dict = field(default_factory=dict)  # a study's [tune.gains]: "component.parameter" -> [low, high]
    objectives: tuple = ()  # two or three J terms or metrics: a multi-objective tune (orchestrator.front)
    choose: str = "knee"  # the front's chosen design: the knee, or the least of one objective
    fidelity: tuple = ()  # steps, coarse to fine: successive halving over them (orchestrator.fidelity)
    promote: float = 0.25  # with fidelity: the share of a step's designs scored again at the next
    fidelity_stops: tuple = ()  # with fidelity: each level's horizon (default: stop for every level)

    def __post_init__(self) -> None:
        """Refuse a bad value naming its key, and store the normalized ones (`_checked`): the
        one place a tune's settings are validated. Valid settings pass unchanged (`replace`)."""
        for name, value in _checked(self).items():
            object.__setattr__(self, name, value)  # a frozen dataclass sets its fields this way

    @classmethod
    def from_toml(cls, path: Path, **overrides) -> TuneSettings:
        """Read the [tune] table of a TOML file; command-line values override it."""
        table = read_settings_table(
            path, "tune", _KEYS - {"gains"}, tables=("bounds", "weights", "fixed", "requirements")
        )
        return cls._from_table(path, table, overrides)

    @classmethod
    def from_study(cls, study: Study, **overrides) -> TuneSettings:
        """The tune a study's [tune] table describes (its horizon by default the study's, a list of
        scenarios scored worst-case unless `robust` says otherwise); command-line values override it."""
        table: dict[str, Any] = dict(study.tune)
        unknown = sorted(set(table) - _KEYS)
        if unknown:
            raise ConfigError(f"{study.source}: unknown key tune.{unknown[0]} (known: {', '.join(sorted(_KEYS))})")
        for key in ("bounds", "weights", "fixed", "requirements", "gains"):
            if not isinstance(table.get(key, {}), dict):
                raise ConfigError(f"{study.source}: tune.{key} = {table[key]!r} must be a table ([tune.{key}])")
        check_roles_for(
            study, "tune", table.get("weights"), {**table.get("requirements", {}), **overrides.get("requirements", {})}
        )
        gains = table.get("gains")
        if isinstance(gains, dict):
            check_parameters(study.system, list(gains), f"{study.source}: tune.gains")
        table.setdefault("stop", study.system.experiment.stop)
        if isinstance(table.get("scenarios"), list):
            table.setdefault("robust", "worst")
        return cls._from_table(Path(study.source), {**table, "study": study.source}, overrides)

    @classmethod
    def _from_table(cls, path: Path, table: dict, overrides: dict) -> TuneSettings:
        for key in ("noise_seeds", "objectives", "fidelity", "fidelity_stops"):
            if isinstance(table.get(key), list):
                table[key] = tuple(table[key])
        if isinstance(table.get("scenarios"), list):  # a tune.json entry: relative to the file's folder
            base = Path(path).parent
            table["scenarios"] = tuple(str(base / s) if isinstance(s, str) else s for s in table["scenarios"])
        if isinstance(table.get("requirements"), dict) and "requirements" in overrides:  # --require adds to the table
            overrides["requirements"] = {**table["requirements"], **overrides["requirements"]}
        try:
            return cls(**{**table, **overrides})
        except TypeError as error:
            raise ConfigError(f"{path}: {error}") from None
        except ConfigError as error:
            raise error.in_file(path) from None

    def comparable(self) -> dict:
        """The settings a checkpoint must share with a resume (JSON-shaped)."""
        data = {k: v for k, v in self.record().items() if k not in _NOT_COMPARED}
        for key in ("study", "gains"):  # a built-in study's checkpoints stay as they were
            if not data[key]:
                data.pop(key)
        return json.loads(json.dumps(data))

    def record(self) -> dict:
        """tune.json's `settings`: every field, but the later keys at their defaults (_LATER_DEFAULTS)."""
        return {k: v for k, v in asdict(self).items() if k not in _LATER_DEFAULTS or v != _LATER_DEFAULTS[k]}

    @property
    def kind(self) -> ControllerKind:
        """The kind of the tuned design: a design kind, or the parameters kind of [tune.gains]
        (searched linearly in their ranges); ValueError for an unknown controller."""
        return _kind(self.controller, self.gains)

    @property
    def scaling(self) -> str:
        """The observer's gain scaling the tuned designs run with (`fixed`, else the kind's default)."""
        return str(self.kind.setting("scaling", self.fixed) or "paper")

    def search_space(self) -> SearchSpace:
        """The space searched, with this tune's bounds."""
        return search_space(self.kind, self.space, self.bounds, self.epsilon, self.scaling)

    def requirement_list(self) -> tuple[Requirement, ...]:
        return tuple(Requirement(metric, limit) for metric, limit in self.requirements.items())

    def plant_scenarios(self) -> list[dict[str, float]]:
        """The plant parameter sets a design is scored on ([]: the nominal plant only): the box
        vertices, the given list, or `samples` Latin-hypercube draws of the box from the seed;
        with sensor noise each of them (or the nominal plant) once per noise seed."""
        plants = self._plants()
        if not self.noise_std:
            return plants
        return [
            {**plant, "noise_std": float(self.noise_std), "noise_seed": seed}
            for plant in plants or [{}]
            for seed in self.noise_seeds or (0,)
        ]

    def _plants(self) -> list[dict[str, float]]:
        if self.robust == "nominal":
            return []
        if not self.scenarios:
            return box_vertices(PLANT_BOX)
        if self.scenarios == "sample":
            from scipy.stats import qmc

            low, high = np.array(list(PLANT_BOX.values())).T
            unit = qmc.LatinHypercube(d=len(PLANT_BOX), seed=self.seed).random(self.samples)
            return [dict(zip(PLANT_BOX, map(float, row), strict=True)) for row in qmc.scale(unit, low, high)]
        plants = []
        for k, entry in enumerate(self.scenarios):
            for scenario in _scenarios_of(entry, f"tune.scenarios[{k}]"):
                bare = set(scenario) - {key for key in scenario if "." in key} if isinstance(scenario, dict) else None
                if bare is None or bare - set(PLANT_BOX):
                    raise ConfigError(
                        f"tune.scenarios[{k}] must be a table of component.parameter (or {', '.join(PLANT_BOX)}) "
                        "values, a tune.json path or a cases file's path"
                    )
                plants.append(dict(scenario))
        return plants


def _scenarios_of(entry: object, where: str) -> list:
    """The plants one [tune] scenarios entry names: a table is one; a cases file's path (a .toml,
    such as `campaign --worst`'s worst_cases.toml) its cases; a tune.json's path the worst plant
    its certificate names."""
    if not isinstance(entry, str):
        return [entry]
    if entry.endswith(".toml"):
        from orchestrator.cases import read_cases

        return list(read_cases(Path(entry), where))
    return [_worst_plant_of(entry, where)]


def _worst_plant_of(path: str, where: str) -> dict[str, float]:
    """The worst plant a tune.json's certificate names (tuning.proof's record), as a scenario:
    the plant's parameters and the reference's base level; ConfigError naming `where` when the
    file has none (a search certificate, or a design that is not certified)."""
    from orchestrator.controllers import read_tune_json
    from tuning.proof import worst_plant_case

    case = worst_plant_case(read_tune_json(path, where).get("certificate") or {})
    if case is None:
        raise ConfigError(f"{where} = {path!r}: its certificate names no worst plant (a proof's record does)")
    return case


def _kind(controller: str, gains: dict) -> ControllerKind:
    if controller == PARAMETER_KIND:
        return parameter_kind(gains, {p: (float(low), float(high)) for p, (low, high) in gains.items()})
    return controller_kind(controller, "tune.controller")


def _checked(s: TuneSettings) -> dict[str, Any]:
    """The tune's settings checked in the order of their keys, each refusal naming its key, and
    the values derived from them: the controller a study's gains are, the tuning step the kind
    defaults to, the whole search box, the requirements, seeds and weights in their stored form."""
    controller, bounds = s.controller, s.bounds
    if s.gains:  # a study's gains by FMU parameter: the design kind they are (or PARAMETER_KIND), its bounds
        controller, gain_bounds = kind_of_gains(s.gains)
        bounds = {**gain_bounds, **bounds}
    elif controller == PARAMETER_KIND:
        raise ConfigError(f"{PARAMETER_KIND!r}: give the parameters tuned in [tune.gains]", "tune.controller")
    if controller != PARAMETER_KIND:
        _one_of("controller", controller, tuple(CONTROLLER_KINDS))
    kind = _kind(controller, s.gains)
    fidelity: tuple[float, ...] = ()
    fidelity_stops: tuple[float, ...] = ()
    if s.fidelity or s.fidelity_stops or s.promote != _LATER_DEFAULTS["promote"]:  # successive halving
        from orchestrator.fidelity import check_fidelity, check_fidelity_stops

        fidelity = check_fidelity(s.fidelity, s.promote, s.step, s.stop, bool(s.objectives), bool(s.fidelity_stops))
        fidelity_stops = check_fidelity_stops(s.fidelity_stops, fidelity, s.stop)
    step = (fidelity[0] if fidelity else kind.tuning_step) if s.step is None else s.step
    # The horizon and the steps, each at least one whole step; a step given is never replaced
    # by a default (a step of 0 is refused, not tuned at 0.02).
    check_experiment("tune", stop=s.stop, step=step, output_interval=step)
    check_experiment("tune", {"step": "fine_step"}, stop=s.stop, step=s.fine_step, output_interval=s.fine_step)
    objectives: tuple[str, ...] = ()
    optimizer = "igwo" if s.optimizer == "" else s.optimizer  # only the default is replaced: [] is refused
    if s.objectives or s.choose != "knee":
        from orchestrator.front_settings import check_objectives

        objectives, optimizer = check_objectives(s.objectives, s.choose, s.optimizer)
    else:
        _one_of("optimizer", optimizer, OPTIMIZERS)
    check_workers(s.workers, "tune.workers")
    whole_number(s.population, "tune.population", 4)
    whole_number(s.iterations, "tune.iterations", 1)
    check_seed(s.seed, "tune.seed")
    _one_of("robust", s.robust, ROBUST)
    _one_of("space", s.space, SPACES)
    _check_epsilon(s.space, s.epsilon)
    return {
        "controller": controller,
        "optimizer": optimizer,
        "objectives": objectives,
        "fidelity": fidelity,
        "fidelity_stops": fidelity_stops,
        "step": step,
        "bounds": _search_box(kind, controller, s.space, bounds, s.epsilon, s.scaling),
        "requirements": {r.metric: r.limit for r in requirements_from_table(s.requirements, "tune.requirements")},
        "noise_seeds": _noise(s.samples, s.noise_std, s.noise_seeds, s.scenarios),
        "weights": _weights(s.weights),
    }


def _one_of(key: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{value!r} must be one of {', '.join(choices)}", f"tune.{key}")


def _check_epsilon(space: str, epsilon: object) -> None:
    """The effective space's epsilon: a finite number > 0, and only for that space."""
    if epsilon is None:
        return
    if space != "effective":
        raise ConfigError("tune.epsilon applies to tune.space = 'effective' (the paper's space searches it)")
    if isinstance(epsilon, bool) or not isinstance(epsilon, (int, float)) or not epsilon > 0:
        raise ConfigError(f"{epsilon!r} must be a number > 0", "tune.epsilon")
    if not math.isfinite(epsilon):
        raise ConfigError(f"{epsilon!r} must be finite", "tune.epsilon")


def _search_box(kind: ControllerKind, controller: str, space: str, given: dict, epsilon, scaling: str) -> dict:
    """The whole box searched: the bounds given (each a gain of the space, a checked [low, high])
    over the space's defaults."""
    try:
        names = search_space(kind, space, epsilon=epsilon, scaling=scaling).names
    except ValueError as error:
        raise ConfigError(f"tune.{error}") from None
    bounds = {}
    for name, pair in given.items():
        if name not in names:
            raise ConfigError(
                f"tune.bounds.{name}: not a gain searched in the {space} space of the {controller} "
                f"design (searched: {', '.join(names)})"
            )
        bounds[name] = interval(pair, f"tune.bounds.{name}", ConfigError)
    if space == "paper" and {**kind.bounds, **bounds}.get("epsilon", (1.0,))[0] <= 0:
        raise ConfigError(f"tune.bounds.epsilon: the lower bound {bounds['epsilon'][0]!r} must be > 0")
    return dict(search_space(kind, space, bounds, epsilon, scaling).bounds)


def _noise(samples: object, noise_std: object, noise_seeds: object, scenarios: object) -> tuple:
    """Check the scenario keys (samples, noise, a scenarios string); the noise seeds as a tuple."""
    whole_number(samples, "tune.samples", 1)
    non_negative(noise_std, "tune.noise_std")
    seeds = tuple(noise_seeds) if isinstance(noise_seeds, (list, tuple)) else None
    if seeds is None or not all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in seeds):
        raise ConfigError(f"{noise_seeds!r} must be a list of whole numbers >= 0", "tune.noise_seeds")
    if seeds and not noise_std:
        raise ConfigError("tune.noise_seeds: give tune.noise_std > 0 too (without noise the seeds change nothing)")
    if isinstance(scenarios, str) and scenarios != "sample":
        raise ConfigError(f'tune.scenarios = {scenarios!r} must be a list of plant tables or "sample"')
    return seeds


def _weights(weights: dict) -> dict[str, float]:
    """Every term's weight, 0 for a term not given; a negative weight would reward its term, nan
    or inf make every J alike: J would mean nothing."""
    for term, weight in weights.items():
        if term not in TERMS:
            raise ConfigError(f"tune.weights.{term}: unknown term (terms: {', '.join(TERMS)})")
        non_negative(weight, f"tune.weights.{term}")
    return {t: float(weights.get(t, 0.0)) for t in TERMS}


@dataclass(frozen=True)
class Pruning:
    """The runs a tune stopped early (their partial J past the optimizer's bound) and what that saved."""

    runs_pruned: int = 0
    share_pruned: float = 0.0
    simulated_time_saved_s: float = 0.0
    wall_time_saved_s_estimate: float = 0.0
    enabled: bool = True


@dataclass(frozen=True)
class FineRun:
    """The best design re-simulated at the fine step (tune.json's `fine_step`)."""

    step: float
    status: str
    message: str
    J: float
    terms: dict[str, float]
    metrics: dict | None
    folder: str
    fmu_guids: dict[str, str]


@dataclass(frozen=True)
class RequirementRecord:
    """One requirement on the best design: its limit, the design's value (worst or mean over the
    scenarios) at the tuning and at the fine step, and whether the fine-step value meets it."""

    limit: float
    tuning_step: float
    fine_step: float
    met: bool


@dataclass(frozen=True)
class SpaceRecord:
    """The space searched: its name, variables, box, the log-scaled ones and the best point in it."""

    name: str
    variables: list[str]
    bounds: dict[str, list[float]]
    log_scaled: list[str]
    best: dict[str, float]


@dataclass(frozen=True)
class ObserverGains:
    """The design's effective observer injection gains under its scaling (l3: the extended
    observer's, None for the HGO)."""

    scaling: str
    l1: float
    l2: float
    l3: float | None = None

    def to_dict(self) -> dict:
        """tune.json's `observer`: the gains the observer has (no l3 for the HGO)."""
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass(frozen=True)
class AtBound:
    """A searched variable within 1 % of a bound of its box."""

    name: str
    value: float
    bound: str  # "lower" or "upper"
    limit: float


def _record(value: Any) -> dict:
    """A part of TuneResult in tune.json's form: a record as a dict of its fields, None as {}."""
    return {} if value is None else asdict(value)


@dataclass
class TuneResult(OptimizeResult):
    """A finished tune: the optimizer's result (x, fun, nfev, nit, ...; as python-control's
    optimal-control result extends scipy's) and what the tune adds: the best design by name,
    its J terms, the run counts, the pruning figures, the certificate and the fine-step re-run.
    `to_dict()` is tune.json."""

    best: dict[str, float] = field(default_factory=dict)  # the design's gains by name
    terms: dict[str, float] = field(default_factory=dict)  # its J's terms by name
    wall_time_s: float = 0.0
    failed_runs: int = 0
    pruning: Pruning = field(default_factory=Pruning)
    certificate: dict = field(default_factory=dict)  # tuning.robust's record (its to_dict())
    fine_step: FineRun | None = None
    settings: TuneSettings | None = None
    J: float = math.nan  # the best design's J (`fun` is its score: with requirements, Deb's scalar)
    violation: float = 0.0  # its total normalized violation at the tuning step
    requirements: dict[str, RequirementRecord] = field(default_factory=dict)  # by metric
    feasible: bool = True  # every requirement met at the fine step
    space: SpaceRecord | None = None
    observer: ObserverGains | None = None  # None: not an HGO-FL design
    poles: list[list[float]] = field(default_factory=list)  # at the nominal equilibrium, [re, im]
    at_bounds: list[AtBound] = field(default_factory=list)

    @property
    def evaluations_per_s(self) -> float | None:
        return self.nfev / self.wall_time_s if self.wall_time_s > 0 else None

    @property
    def fmu_guids(self) -> dict[str, str]:
        return self.fine_step.fmu_guids if self.fine_step else {}

    def to_dict(self) -> dict:
        """tune.json's content (its keys are the file format: kept as they were)."""
        return {
            "best": self.best,
            "J": float(self.J),
            "terms": self.terms,
            "evaluations": self.nfev,
            "iterations": self.nit,
            "wall_time_s": self.wall_time_s,
            "evaluations_per_s": self.evaluations_per_s,
            "failed_runs": self.failed_runs,
            "pruning": _record(self.pruning),
            "certificate": self.certificate,
            "fine_step": _record(self.fine_step),
            "settings": self.settings.record() if self.settings else {},
            "fmu_guids": self.fmu_guids,
            "violation": self.violation,
            "requirements": {metric: _record(r) for metric, r in self.requirements.items()},
            "feasible": self.feasible,
            "space": _record(self.space),
            "observer": self.observer.to_dict() if self.observer else {},
            "poles": self.poles,
            "at_bounds": [_record(entry) for entry in self.at_bounds],
        }


# --- evaluation in worker processes -------------------------------------------------------

_worker: Objective | None = None


def _start_worker(spec: ObjectiveSpec) -> None:
    global _worker
    _worker = Objective(spec)


def _evaluate(task: tuple[list[float], float]) -> Evaluation:
    theta, bound = task
    assert _worker is not None, "the pool's initializer loads the objective"
    return _worker.evaluate(theta, bound)


class Evaluator:
    """Scores a population serially or in a pool of spawned processes, each with its FMUs."""

    def __init__(self, spec: ObjectiveSpec, workers: int):
        self.pool, self.workers = None, workers
        if workers > 1:
            self.pool = worker_pool(workers, _start_worker, spec)
        else:
            _start_worker(spec)

    def submit(self, population: np.ndarray, bounds: np.ndarray) -> Callable[[], list[Evaluation]]:
        """Start scoring a population; the returned function waits for and returns its scores.
        (The pool works while the caller writes its checkpoint; serially, it scores on the call.)"""
        tasks = list(zip(population.tolist(), bounds.tolist(), strict=True))
        if self.pool is None:
            return lambda: [_evaluate(task) for task in tasks]
        return self.pool.map_async(_evaluate, tasks, chunksize=chunk_size(len(tasks), self.workers)).get

    def close(self) -> None:
        global _worker
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None
        elif _worker is not None:
            _worker.close()
            _worker = None


def tune_system(settings: TuneSettings, fmu_dir: Path | None) -> SystemDescription:
    """The loop a tune scores: its study's, or the built-in study's of its controller kind."""
    if settings.study is not None:
        return load_study(settings.study, fmu_dir).system
    return builtin_system(settings.controller, fmu_dir=fmu_dir)


def objective_spec(settings: TuneSettings, fmu_dir: Path | None, stepper: str | None = None) -> ObjectiveSpec:
    """What every evaluation of the tune needs, in this process or a worker's: the loop of the
    FMUs in fmu_dir, the tuning experiment, the scenarios, and the master's stepper."""
    system = tune_system(settings, fmu_dir)
    step = settings.step or settings.kind.tuning_step  # set by __post_init__
    experiment = replace(
        system.experiment, step=step, stop=settings.stop, output_interval=max(settings.output_interval, step)
    )
    return ObjectiveSpec(
        system=system,
        gains=dict(settings.kind.gains),
        weights=settings.weights,
        experiment=experiment,
        scenarios=settings.plant_scenarios(),
        aggregate="mean" if settings.robust == "mean" else "worst",
        fixed=dict(settings.fixed),
        requirements=settings.requirement_list(),
        space=settings.search_space(),
        stepper=stepper,
    )


# --- the tune -------------------------------------------------------------------------------


class Progress:
    """One line per iteration: a bar, iteration, best J, evaluations, rate, pruned runs, ETA."""

    def __init__(self, settings: TuneSettings, stream=None, header: str | None = None):
        self.settings, self.header = settings, header
        self.stream = stream if stream is not None else sys.stderr  # sys.stderr when called, not when imported
        self.first, self.started = 0, time.perf_counter()

    def begin(self, done_iterations: int) -> None:
        """Called once the settings, the folder and the FMUs have been checked: the header (so
        that a refusal is the only line a refused tune prints) and, on --resume, where it goes on."""
        if self.header:
            print(self.header, file=self.stream, flush=True)
        if done_iterations:
            print(
                f"resuming at iteration {done_iterations + 1} of {self.settings.iterations} ({done_iterations} done)",
                file=self.stream,
                flush=True,
            )
        self.first, self.started = done_iterations, time.perf_counter()

    def __call__(
        self, iteration: int, best: float, evaluations: int, new_evaluations: int, pruned: int, violation: float = 0.0
    ) -> None:
        elapsed = time.perf_counter() - self.started
        rate = new_evaluations / elapsed if elapsed > 0 else 0.0
        infeasible = f" (infeasible: violation {violation:.3g})" if violation > 0 else ""
        self.line(
            iteration,
            f"best J {best:.6g}{infeasible}  evaluations {evaluations}  {rate:.1f}/s  pruned {pruned}",
            elapsed,
        )

    def line(self, iteration: int, what: str, elapsed: float | None = None) -> None:
        """Print one line: the bar, the optimizer's iteration, `what` and the ETA (a front's tune
        says its own `what`: orchestrator.front)."""
        elapsed = time.perf_counter() - self.started if elapsed is None else elapsed
        total, width = self.settings.iterations, 20
        filled = round(width * iteration / total)
        eta = (total - iteration) * elapsed / max(1, iteration - self.first)
        print(
            f"[{'#' * filled}{'.' * (width - filled)}] {self.settings.optimizer} iteration {iteration}/{total}  "
            f"{what}  eta {eta:.0f} s",
            file=self.stream,
            flush=True,
        )


def run_tune(
    settings: TuneSettings,
    out_dir: Path,
    fmu_dir: Path | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    figures: bool = True,
    stepper: str | None = None,
    driver: Callable[..., TuneResult] | None = None,
) -> TuneResult:
    """Tune, checkpointing every iteration into out_dir; write tune.json, convergence.csv,
    the best design's fine-step run and (unless figures is False) the figures. Returns the
    TuneResult that tune.json holds. Every run, in a worker or here, steps with `stepper` (None:
    the default). The folder is locked from before anything in it is read for --resume or
    written until the tune ends (orchestrator.resume.FolderLock). `driver` replaces the tune's
    loop (orchestrator.front's for a front), with the same arguments."""
    with FolderLock(out_dir, "tune") as lock:
        spec = objective_spec(settings, fmu_dir, stepper)
        return (driver or _run_tune)(settings, Path(out_dir), spec, resume, progress, lock, figures)


def _run_tune(
    settings: TuneSettings,
    out_dir: Path,
    spec: ObjectiveSpec,
    resume: bool,
    progress: Progress | None,
    lock: FolderLock,
    figures: bool,
) -> TuneResult:
    if settings.objectives:
        raise ConfigError("tune.objectives: a front's tune is run_tune(..., driver=orchestrator.front.run_front)")
    from tuning import make_optimizer
    from tuning.optimizer import record_state

    out_dir = Path(out_dir)
    checkpoint_path = out_dir / CHECKPOINT
    space = settings.search_space()
    bounds = space.optimizer_bounds()
    optimizer = make_optimizer(settings.optimizer, bounds, settings.population, settings.iterations, settings.seed)
    log: list[list[Evaluation]] = []
    elapsed_before = 0.0
    checkpoint = open_journal(settings, out_dir, lock, resume)
    if checkpoint is not None:
        try:
            optimizer = type(optimizer).from_state(checkpoint["optimizer"])
        except (KeyError, TypeError, ValueError, IndexError) as error:
            raise ConfigError(
                f"--resume: {checkpoint_path}: the optimizer's state is damaged ({type(error).__name__}: {error})"
            ) from None
        log = [[_evaluation_type(settings).from_dict(e) for e in iteration] for iteration in checkpoint["evaluations"]]
        elapsed_before = checkpoint["wall_time_s"]
    start_journal(settings, spec, space, out_dir, lock, resume)
    progress = progress or Progress(settings)
    progress.begin(optimizer.nit)
    started = time.perf_counter()
    evaluator = _evaluator(settings, spec)
    preload = _preload_certificate(settings)
    new_evaluations = 0
    found = _by_theta(e for iteration in log for e in iteration)  # the evaluation of every point scored

    def submit() -> Callable[[], list[Evaluation]] | None:
        if optimizer.done:
            return None
        population = optimizer.ask()
        prune = optimizer.prune_bounds() if settings.prune else np.full(len(population), math.inf)
        return evaluator.submit(population, prune)

    try:
        with deferred_interrupts() as interrupt:  # Ctrl-C after a checkpoint, never inside a run (interrupt.py)
            scores = submit()
            while scores is not None:
                evaluations = scores()
                optimizer.tell(np.array([e.score for e in evaluations]))
                log.append(evaluations)
                found.update(_by_theta(evaluations))
                new_evaluations += len(evaluations)
                state = optimizer.get_state(history=False)  # before the next ask: a resume asks the same again
                scores = submit()  # the workers score the next iteration while this one is written
                wall = elapsed_before + time.perf_counter() - started
                _checkpoint(out_dir, settings, state, record_state(optimizer.history[-1]), evaluations, wall)
                best = found[tuple(np.asarray(optimizer.best_x).tolist())]
                pruned = sum(e.status == "pruned" for it in log for e in it)
                progress(optimizer.nit, best.J, optimizer.nfev, new_evaluations, pruned, best.violation)
                interrupt.check()
    finally:
        evaluator.close()
        if preload is not None:
            preload.join()  # not left importing while the interpreter exits
    wall_time = elapsed_before + time.perf_counter() - started
    return _finish(settings, spec, optimizer, log, wall_time, out_dir, figures)


def open_journal(settings: TuneSettings, out_dir: Path, lock: FolderLock, resume: bool) -> dict | None:
    """With --resume the checkpoint read back (read_checkpoint; the folder locked first, the
    settings compared); else None, refused when the folder already holds a tune."""
    checkpoint_path = out_dir / CHECKPOINT
    if not resume:
        if checkpoint_path.exists() or (out_dir / "tune.json").exists():
            raise ConfigError(f"{out_dir} already holds a tune; pass --resume to continue it or choose another --out")
        return None
    if not checkpoint_path.exists():
        raise ConfigError(f"--resume: {checkpoint_path} does not exist")
    lock.acquire()  # before the journal is read (and truncated)
    checkpoint = read_checkpoint(out_dir, truncate=True)
    check_resume(checkpoint["settings"], settings.comparable(), checkpoint_path, "tune")
    return checkpoint


def start_journal(
    settings: TuneSettings, spec: ObjectiveSpec, space: SearchSpace, out_dir: Path, lock: FolderLock, resume: bool
) -> None:
    """Check the settings against the FMUs, then make and lock the folder (a journal without a
    checkpoint, of a tune killed in its first iteration, removed)."""
    _check_against_the_fmus(settings, spec, space)
    out_dir.mkdir(parents=True, exist_ok=True)
    lock.acquire()
    if not resume:
        (out_dir / ITERATIONS).unlink(missing_ok=True)


CERTIFICATE_MODULES = ("tuning.robust", "tuning.sampled")  # scipy.optimize among them: over a second to import


def _preload_certificate(settings: TuneSettings) -> threading.Thread | None:
    """Import the certificate's modules in a thread while the workers score (the tune's process
    mostly waits for them then), so the certificate of the best design does not wait for them
    at the end; None for a design that is not certified."""
    if not settings.kind.certified:
        return None
    return import_in_background(CERTIFICATE_MODULES, "certificate-preload")


def _evaluator(settings: TuneSettings, spec: ObjectiveSpec) -> Evaluator:
    """The tune's evaluator: one step, or successive halving over `fidelity`'s steps."""
    if not settings.fidelity:
        return Evaluator(spec, settings.workers)
    from orchestrator.fidelity import StagedEvaluator

    stops = settings.fidelity_stops
    return StagedEvaluator(spec, settings.fidelity, settings.promote, settings.workers, stops)  # type: ignore[return-value]


def _evaluation_type(settings: TuneSettings) -> type[Evaluation]:
    """The journal's evaluations: with fidelity they carry the steps they reached."""
    if not settings.fidelity:
        return Evaluation
    from orchestrator.fidelity import StagedEvaluation

    return StagedEvaluation


def _check_against_the_fmus(settings: TuneSettings, spec: ObjectiveSpec, space: SearchSpace) -> None:
    """Refuse bad names or values before any worker starts: the objective's checks, every gain's
    bounds inside its declared range, and the observer's substeps at every corner of the box."""
    with Objective(spec) as objective:
        for name, (low, high) in space.gain_bounds().items():
            where = f"tune.bounds.{name}" if space.name == "paper" else f"tune.bounds (the {space.name} box's {name})"
            if spec.gains[name] in settings.gains:  # a study's gain: named as its key
                where = f'tune.gains."{spec.gains[name]}"'
            objective.cosim.check_interval(spec.gains[name], low, high, where)
        for corner in box_vertices(space.gain_bounds()):  # the substeps grow toward a corner of the box
            design = ", ".join(f"{name} = {value:g}" for name, value in corner.items())
            objective.cosim.check_substeps(
                {**spec.fixed, **{spec.gains[n]: v for n, v in corner.items()}},
                objective.experiment,
                f"tune.bounds: at the corner {design}, ",
            )


def _by_theta(evaluations: Iterable[Evaluation]) -> dict[tuple, Evaluation]:
    """Evaluations by the point scored: the optimizer reports its best as a point."""
    return {tuple(e.theta): e for e in evaluations}


def _checkpoint(
    out_dir: Path, settings: TuneSettings, state: dict, record: list, evaluations: list[Evaluation], wall: float
) -> None:
    """Journal a finished iteration: its record and evaluations appended to iterations.jsonl,
    then checkpoint.json (the optimizer's state without its history, and how many journal lines
    it covers) replaced atomically. Each iteration writes only its own data, so the cost does not
    grow with the tune (rewriting every evaluation each time cost more than the native FMUs' runs)."""
    with open(out_dir / ITERATIONS, "a") as journal:
        journal.write(dumps({"record": record, "evaluations": [e.to_dict() for e in evaluations]}, exact=True) + "\n")
    write_json(
        out_dir / CHECKPOINT,
        {"settings": settings.comparable(), "optimizer": state, "iterations": state["nit"], "wall_time_s": wall},
        exact=True,
    )


def read_checkpoint(out_dir: Path, truncate: bool = False) -> dict:
    """The checkpoint of the tune in out_dir, its history and evaluations read back from the
    journal: {"settings", "optimizer" (a get_state()), "evaluations" (per iteration), "wall_time_s"}.
    Journal lines past the checkpoint (an iteration written when the process was killed before
    its checkpoint) are ignored, and with `truncate` removed, so that the resumed tune appends
    after the last checkpointed iteration."""
    path = Path(out_dir) / CHECKPOINT
    checkpoint = _journal_entry(path, path.read_text(), {"settings", "optimizer", "wall_time_s"})
    for key in ("settings", "optimizer"):
        if not isinstance(checkpoint[key], dict):
            raise ConfigError(
                f"--resume: {path}: {key} = {checkpoint[key]!r} is not an object: the tune cannot be resumed"
            )
    if "evaluations" in checkpoint:  # a checkpoint of an earlier version: everything in one file
        return checkpoint
    # What is read back is checked against the settings stored beside it: a count out of range
    # would drop (or invent) iterations on resume.
    count, planned = checkpoint.get("iterations"), (checkpoint.get("settings") or {}).get("iterations")
    if (
        isinstance(count, bool)
        or not isinstance(count, int)
        or not isinstance(planned, int)
        or not 0 <= count <= planned
    ):
        raise ConfigError(
            f"--resume: {path}: iterations = {count!r} must be a whole number from 0 to settings.iterations = "
            f"{planned!r}"
        )
    nit = (checkpoint.get("optimizer") or {}).get("nit")
    if nit != count:
        raise ConfigError(f"--resume: {path}: iterations = {count!r} but optimizer.nit = {nit!r}: they must agree")
    journal = Path(out_dir) / ITERATIONS
    lines = journal.read_text().splitlines(keepends=True) if journal.exists() else []
    cut = next((k for k, line in enumerate(lines[:count]) if not line.endswith("\n")), None)
    if cut is not None:
        raise ConfigError(
            f"--resume: {journal} ends inside line {cut + 1} (it was cut short); {path} expects {count} whole lines"
        )
    if len(lines) < count:
        raise ConfigError(f"--resume: {journal} holds {len(lines)} iterations, {path} expects {count}")
    entries = [
        _journal_entry(journal, line, {"record", "evaluations"}, f" line {k + 1}")
        for k, line in enumerate(lines[:count])
    ]
    if truncate and len(lines) > count:
        journal.write_text("".join(lines[:count]))
    checkpoint["optimizer"]["history"] = [entry["record"] for entry in entries]
    checkpoint["evaluations"] = [entry["evaluations"] for entry in entries]
    return checkpoint


def _journal_entry(path: Path, text: str, keys: set[str], where: str = "") -> dict:
    """One object of the tune's journal (the checkpoint, or a line of iterations.jsonl), with
    `keys`, else ConfigError naming the file and line: a damaged journal cannot be resumed."""
    try:
        entry = loads(text)
    except json.JSONDecodeError as error:
        raise ConfigError(f"--resume: {path}{where} is not JSON ({error}): the tune cannot be resumed") from None
    missing = sorted(keys - set(entry)) if isinstance(entry, dict) else None
    if missing or missing is None:
        raise ConfigError(
            f"--resume: {path}{where} is not a tune's checkpoint entry"
            + (f" (it lacks {missing[0]!r})" if missing else "")
            + ": the tune cannot be resumed"
        )
    return entry


def _finish(settings, spec, optimizer, log, wall_time, out_dir: Path, figures: bool) -> TuneResult:
    """Write the results of a finished tune."""
    space = spec.space
    best = space.gains(optimizer.best_x)
    flat = [e for iteration in log for e in iteration]
    found = _by_theta(flat)
    best_eval = found[tuple(optimizer.best_x.tolist())]
    pruning = _pruning_figures(flat, spec, settings.prune and not settings.fidelity)
    fine = _fine_run(settings, spec, best, out_dir / "best", figures)
    certificate = _certificate(settings, best, spec.system)
    base = optimizer.result()
    requirements = _requirements_record(settings, spec, best, best_eval)
    result = TuneResult(
        **{f.name: getattr(base, f.name) for f in fields(OptimizeResult)},
        best=best,
        terms=best_eval.terms if best_eval.status == "ok" else dict.fromkeys(TERMS, math.inf),
        wall_time_s=wall_time,
        failed_runs=sum(e.status == "failed" for e in flat),
        pruning=pruning,
        certificate=certificate,
        fine_step=fine,
        settings=settings,
        J=float(best_eval.J),
        violation=float(best_eval.violation),
        requirements=requirements,
        feasible=all(r.met for r in requirements.values()),
        space=_space_record(space, optimizer.best_x),
        **_where(settings, space, best, optimizer.best_x),
    )
    _write_convergence(out_dir, optimizer, space, found, bool(settings.requirements))
    record = result.to_dict()
    if settings.fidelity:  # how many evaluations each step got, and their cost
        from orchestrator.fidelity import fidelity_record

        record["fidelity"] = fidelity_record(flat, settings.fidelity, settings.promote, settings.fidelity_stops)
    write_json(out_dir / "tune.json", record)
    _write_evaluations(out_dir / "evaluations.csv", log, space, list(settings.requirements))
    if figures:
        from analysis.plots import plot_convergence

        plot_convergence(
            out_dir / "convergence.csv", out_dir, list(space.names), bounds=dict(space.bounds), log=space.log
        )
    return result


def _requirements_record(
    settings: TuneSettings, spec: ObjectiveSpec, best: dict, best_eval: Evaluation
) -> dict[str, RequirementRecord]:
    """Per requirement: its limit, the best design's worst (or mean) value over the scenarios at
    the tuning step and re-simulated at the fine step, and whether the fine-step value meets it."""
    if not settings.requirements:
        return {}
    fine = _fine_values(settings, spec, best)
    tuning = best_eval.values or {}
    return {
        metric: RequirementRecord(limit, tuning.get(metric, math.nan), fine[metric], bool(fine[metric] <= limit))
        for metric, limit in settings.requirements.items()
    }


def _fine_values(settings: TuneSettings, spec: ObjectiveSpec, best: dict) -> dict[str, float]:
    """The required metrics of the design re-simulated at the fine step (every step recorded, so
    that a peak between tuning samples counts) on each scenario of the tune, worst or mean."""
    from analysis.metrics import METRIC_NAMES, tracking_metrics
    from orchestrator.cosim.master import CoSimulation
    from orchestrator.requirements import aggregate

    experiment = replace(
        spec.experiment or spec.system.experiment, step=settings.fine_step, output_interval=settings.fine_step
    )
    parameters = {**spec.fixed, **{spec.gains[n]: v for n, v in best.items()}}
    per_scenario = []
    with CoSimulation(spec.system, stepper=spec.stepper) as cosim:
        for scenario in spec.scenarios or [{}]:
            result = cosim.run({**parameters, **scenario_parameters(scenario)}, experiment)
            ok = result.ok and len(result.samples) > 1
            per_scenario.append(
                tracking_metrics(result.samples, cosim.roles).as_dict() if ok else dict.fromkeys(METRIC_NAMES, math.nan)
            )
    return aggregate(per_scenario, list(settings.requirements), spec.aggregate)


def _space_record(space: SearchSpace, x) -> SpaceRecord:
    return SpaceRecord(
        name=space.name,
        variables=list(space.names),
        bounds={n: list(space.bounds[n]) for n in space.names},
        log_scaled=sorted(space.log),
        best=space.natural(x),
    )


def _where(settings: TuneSettings, space: SearchSpace, best: dict, x) -> dict:
    """Where the design sits: the observer's effective gains and the closed-loop poles at the
    nominal equilibrium (of the kind's own loop: HGO-FL, or EHGO-FL with l3), and the searched
    variables within 1 % of a bound."""
    at_bounds = []
    for name, value, (low, high) in zip(space.names, x, space.optimizer_bounds(), strict=True):
        for side, limit in (("lower", low), ("upper", high)):
            if abs(float(value) - limit) <= 0.01 * (high - low):
                natural = space.bounds[name][0 if side == "lower" else 1]
                at_bounds.append(AtBound(name, space.natural(x)[name], side, natural))
    if not settings.kind.certified:
        return {"observer": None, "poles": [], "at_bounds": at_bounds}
    from tuning.proof import check_point, loop_model

    model = loop_model(settings.controller, best, settings.scaling)  # the kind's own loop (EHGO-FL: with l3)
    poles = sorted(
        check_point(model, (*model.gains.nominal, float(REFERENCE["yr_offset"]))).roots, key=lambda p: (p.real, p.imag)
    )
    return {
        "observer": ObserverGains(
            settings.scaling, **{k: v for k, v in model.design.items() if k in ("l1", "l2", "l3")}
        ),
        "poles": [[float(p.real), float(p.imag)] for p in poles],
        "at_bounds": at_bounds,
    }


def _pruning_figures(flat: list[Evaluation], spec: ObjectiveSpec, enabled: bool) -> Pruning:
    experiment = spec.experiment or spec.system.experiment
    horizon = (experiment.stop - experiment.start) * max(1, len(spec.scenarios))
    full = [e for e in flat if e.status == "ok" and e.simulated_s > 0]
    wall_per_simulated_s = sum(e.wall_time_s for e in full) / sum(e.simulated_s for e in full) if full else 0.0
    pruned = [e for e in flat if e.status == "pruned"]
    saved = sum(horizon - e.simulated_s for e in pruned)
    return Pruning(
        runs_pruned=len(pruned),
        share_pruned=len(pruned) / len(flat) if flat else 0.0,
        simulated_time_saved_s=saved,
        wall_time_saved_s_estimate=saved * wall_per_simulated_s,
        enabled=enabled,
    )


def _fine_run(settings: TuneSettings, spec: ObjectiveSpec, best: dict, out_dir: Path, figures: bool) -> FineRun:
    """Re-simulate the best design at the fine step; write its result (and figures)."""
    from orchestrator.cosim.master import CoSimulation
    from orchestrator.objective import cost_terms

    system = spec.system.with_parameters({**spec.fixed, **{spec.gains[n]: v for n, v in best.items()}})
    system = replace(
        system, experiment=replace(system.experiment, step=settings.fine_step, stop=settings.stop, output_interval=0.01)
    )
    with CoSimulation(system, stepper=spec.stepper) as cosim:
        result = cosim.run()
    summary, metrics, _ = write_run(out_dir, result, system, figures=figures)
    terms = cost_terms(result.samples, cosim.roles) if result.ok else dict.fromkeys(TERMS, math.inf)
    return FineRun(
        step=settings.fine_step,
        status=result.status,
        message=result.message,
        J=sum(settings.weights[t] * terms[t] for t in TERMS),
        terms=terms,
        metrics=summary.get("metrics"),
        folder=str(out_dir),
        fmu_guids=result.guids,
    )


def _certificate(settings: TuneSettings, best: dict, system: SystemDescription | None = None) -> dict:
    """The certificate of the design (tuning.proof's, with the sampled loop's max_stable_step and
    its verdict at the tuning and fine steps: tuning.sampled), and for a study whose loop (`system`)
    is not the paper's (another plant FMU) its scope: the design model only."""
    from tuning.robust import certify_design, not_certified_reason

    if not settings.kind.certified:
        return {"robust": None, "reason": not_certified_reason(settings.controller, settings.gains)}
    from tuning.sampled import sampled_record

    record = certify_design(settings.controller, best, scaling=settings.scaling).to_dict()
    steps = [float(settings.step or settings.kind.tuning_step), float(settings.fine_step)]
    record["sampled"] = sampled_record(settings.controller, best, settings.scaling, steps)
    scope = certificate_scope(system, settings.controller) if settings.study and system else None
    return record if scope is None else {**record, "scope": scope}


def _write_convergence(out_dir: Path, optimizer, space: SearchSpace, found: dict, violations: bool) -> None:
    """Per iteration the best design's J (never the infeasible encoding; with requirements its
    violation too) and its searched values."""
    with open(out_dir / "convergence.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["iteration", "best_J", *(["best_violation"] if violations else []), *space.names])
        for k, record in enumerate(optimizer.history, start=1):
            best = found[tuple(record.best_x.tolist())]
            writer.writerow(
                [
                    k,
                    repr(float(best.J)),
                    *([repr(float(best.violation))] if violations else []),
                    *[repr(v) for v in space.natural(record.best_x).values()],
                ]
            )


def _write_evaluations(path: Path, log: list[list[Evaluation]], space: SearchSpace, required: list[str]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            [
                "iteration",
                *space.names,
                "J",
                *TERMS,
                "violation",
                *required,
                "status",
                "reason",
                "simulated_s",
                "wall_time_s",
            ]
        )
        for k, iteration in enumerate(log, start=1):
            for e in iteration:
                values = e.values or {}
                writer.writerow(
                    [
                        k,
                        *space.natural(e.theta).values(),
                        e.J,
                        *[e.terms[t] for t in TERMS],
                        e.violation,
                        *[values.get(m, "") for m in required],
                        e.status,
                        e.reason,
                        e.simulated_s,
                        e.wall_time_s,
                    ]
                )
