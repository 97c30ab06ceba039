"""The tuning objective J(theta), evaluated by co-simulating the FMUs (Algorithm 1, step 2).

    J = w_itae * int t|e| dt + w_estimation * int ||x - xhat|| dt + w_effort * int u^2 dt

with e = yr - y on the measured output (docs/model.md). The gains go to the FMUs as parameters; the
instances are reset between runs; nothing in the scoring path bypasses the FMUs. Every term
integrates a non-negative quantity, so the J of the samples recorded so far only grows during a
run: a run whose partial J already exceeds the bound the optimizer gives (`prune_bounds`)
cannot change the optimizer's course and is stopped early ("pruned"), told its partial J.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields

import numpy as np

from analysis.metrics import estimation_distance, tracking_metrics
from fmus.components.problem import Roles, SearchSpace
from orchestrator.cosim.algorithm import DIVERGED, PRUNED
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.instances import compiled_core
from orchestrator.cosim.master import CoSimulation
from orchestrator.cosim.observers import Watch
from orchestrator.cosim.result import RunStatus, Stop
from orchestrator.cosim.system import Experiment, SystemDescription
from orchestrator.requirements import Requirement, aggregate, lower_bounds, score, violation

TERMS = ("itae", "estimation", "effort")
DEFAULT_WEIGHTS = {"itae": 1.0, "estimation": 1.0, "effort": 1e-3}
AGGREGATES = ("worst", "mean")
# Simulated seconds between the pruning monitor's looks at a run. A look in Python returned from
# the stepping loop and integrated the new samples (about 60 us, with native FMUs about a second of
# the tuning run's stepping), so looking every second cost a third of each evaluation. The
# compiled core's looks (a Watch) cost a few microseconds, but looking more often would change
# the pruned runs' partial J in the tune's history, so the interval stays.
PRUNE_CHECK_S = 5.0


def cost_terms(samples: np.ndarray, roles: Roles) -> dict[str, float]:
    """The three integrals of J over the samples (trapezoid rule), each separately, on the
    columns the roles name (the estimation term 0 without estimates).

    The arithmetic is numpy.trapezoid's (same results to the bit): in the compiled core where it
    was built and the samples are a table of float64 columns (a run's recording), else written
    out once in numpy for the three integrands stacked as the rows of one array. The pruning
    monitor's looks in Python call this (the Python loop's, a monitor with requirements); the
    compiled core's looks compute the same trapezoids themselves."""
    columns = _columns(samples.dtype, roles) if samples.flags.c_contiguous else None
    if columns is not None and compiled_core() is not None:
        rows = samples.view(np.float64).reshape(len(samples), samples.dtype.itemsize // 8)
        itae, estimation, effort = compiled_core().cost_integrals(rows, columns)
        return {"itae": itae, "estimation": estimation, "effort": effort}
    t = samples["time"]
    if len(t) < 2:
        return dict.fromkeys(TERMS, 0.0)
    distance = estimation_distance(samples, roles)
    integrands = np.empty((3, len(t)))
    np.multiply(t, np.abs(samples[roles.reference] - samples[roles.output]), out=integrands[0])
    integrands[1] = 0.0 if distance is None else distance
    np.square(samples[roles.input], out=integrands[2])
    itae, estimation, effort = _trapezoid(integrands, t[1:] - t[:-1]).tolist()
    return {"itae": itae, "estimation": 0.0 if distance is None else estimation, "effort": effort}


@functools.lru_cache(maxsize=64)
def _columns(dtype: np.dtype, roles: Roles) -> np.ndarray | None:
    """The positions of time, the reference, output and input, then each (state, estimate) pair,
    in rows of this structured dtype, for the compiled core's integrals; None unless the dtype
    is packed float64 columns (a run's recording) holding them all."""
    names = dtype.names or ()
    fields: Mapping[str, tuple] = dtype.fields or {}
    if dtype.itemsize != 8 * len(names) or any(fields[n][0] != np.float64 for n in names):
        return None
    wanted = ["time", roles.reference, roles.output, roles.input, *(n for pair in roles.estimates for n in pair)]
    if not set(wanted) <= set(names):
        return None
    return np.array([fields[n][1] // 8 for n in wanted], dtype=np.int64)


def _trapezoid(y: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """The trapezoid rule along y's last axis (a row per integrand), numpy.trapezoid's arithmetic."""
    return (dt * (y[..., 1:] + y[..., :-1]) / 2.0).sum(axis=-1)


@dataclass
class Evaluation:
    """One candidate's score: J (inf for a failed run, a lower bound for a pruned one)."""

    theta: list[float]
    J: float
    terms: dict[str, float]
    status: str  # "ok", "pruned" or "failed"
    reason: str = ""
    simulated_s: float = 0.0  # simulated time actually run, over all scenarios
    wall_time_s: float = 0.0
    violation: float = 0.0  # total normalized violation of the requirements (a lower bound if pruned)
    values: dict[str, float] = field(default_factory=dict)  # the required metrics, worst or mean over scenarios
    stepping_time_s: float = 0.0  # the steps alone, over all scenarios (what wall_time_s is set beside)

    @property
    def score(self) -> float:
        """What the optimizer is told: J, or Deb's scalar with requirements (orchestrator.requirements)."""
        return score(self.J, self.violation)

    def to_dict(self) -> dict:
        """The journal's form (iterations.jsonl, checkpoint.json): every field by name (its values
        shared, not copied: dataclasses.asdict's deep copy was a third of a checkpoint's cost)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict) -> Evaluation:
        """An evaluation read back from the journal; a key an earlier version did not write
        (violation, values) takes its default."""
        return cls(**{f.name: data[f.name] for f in fields(cls) if f.name in data})


@dataclass
class ObjectiveSpec:
    """Everything a worker process needs to build the same objective (picklable)."""

    system: SystemDescription
    gains: dict[str, str]
    weights: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    experiment: Experiment | None = None
    scenarios: list[dict[str, float]] = field(default_factory=list)  # plant parameter sets; [] = as configured
    aggregate: str = "worst"
    fixed: dict[str, object] = field(default_factory=dict)  # other "component.parameter" values
    requirements: tuple[Requirement, ...] = ()  # upper limits on per-run metrics (orchestrator.requirements)
    space: SearchSpace | None = None  # maps the searched vector to the gains; None: theta is the gains in order
    stepper: str | None = None  # the master's stepper (orchestrator.cosim.algorithm.STEPPERS); None: the default
    metrics: tuple[str, ...] = ()  # more metrics recorded in each evaluation's values (a multi-objective tune's)


class Objective:
    """J(theta) through a CoSimulation loaded once; call `evaluate` for each candidate."""

    def __init__(self, spec: ObjectiveSpec):
        if spec.aggregate not in AGGREGATES:
            raise ConfigError(f"aggregate {spec.aggregate!r} must be one of {', '.join(AGGREGATES)}")
        unknown = set(spec.weights) - set(TERMS)
        if unknown:
            raise ConfigError(f"unknown weight {sorted(unknown)[0]!r} (terms: {', '.join(TERMS)})")
        self.spec = spec
        self.names = list(spec.gains)
        self.experiment = spec.experiment or spec.system.experiment
        self.weights = {term: float(spec.weights.get(term, 0.0)) for term in TERMS}
        if spec.system.roles is None:
            raise ConfigError(f"{spec.system.source}: no [signals] table: J reads the reference, output and control")
        self.roles = spec.system.roles
        self.scenarios = [scenario_parameters(s) for s in spec.scenarios] or [{}]
        self.cosim = CoSimulation(spec.system, stepper=spec.stepper)
        for k, scenario in enumerate(self.scenarios if spec.scenarios else []):  # every name, before any run
            try:
                self.cosim.check_parameters(spec.system.with_parameters(scenario).parameters)
            except ConfigError as error:
                raise ConfigError(f"tune.scenarios[{k}]: {error}") from None
        # One check of every name and value, and of the FMUs' initialization, before any run
        # (raises ConfigError).
        self.cosim.check_initialization({**spec.fixed, **self.scenarios[0]}, self.experiment)
        self.monitor_every = max(1, round(PRUNE_CHECK_S / self.experiment.output_interval))
        self.watch = self._watch()

    def weighted(self, terms: dict[str, float]) -> float:
        """J of the three terms: w_itae itae + w_estimation estimation + w_effort effort, added left
        to right (the compiled core's watch adds them in this order too)."""
        w = self.weights
        return w["itae"] * terms["itae"] + w["estimation"] * terms["estimation"] + w["effort"] * terms["effort"]

    def _watch(self) -> Watch | None:
        """The pruning look the compiled core can make itself, without a call back into Python per
        look: where the score is J alone (no required metric to bound) and the recording's columns
        hold J's integrands; its prior and bound are each run's (PruningMonitor)."""
        recorded, full = self.cosim.recorder.dtype, self.cosim.recorder.column_index
        columns = _columns(recorded, self.roles)
        if self.spec.requirements or self.spec.metrics or columns is None or compiled_core() is None:
            return None
        weights = (self.weights["itae"], self.weights["estimation"], self.weights["effort"])
        worst = self.spec.aggregate == "worst"
        output = int(full[(recorded.names or ()).index(self.roles.output)])
        columns = full[columns].astype(np.int64)  # the full rows' positions of the recorded columns
        return Watch(output, self.roles.divergence, columns, weights, worst, 0.0, len(self.scenarios), math.inf)

    def evaluate(self, theta, bound: float = math.inf) -> Evaluation:
        """Score theta; stop early once its score provably exceeds `bound` (status "pruned").

        The score is J, or with requirements Deb's scalar (orchestrator.requirements.score). A
        run is pruned once a lower bound of the score exceeds the bound: the partial J (J only
        grows), or the violation implied by the monotone metrics so far (they only grow too).
        A pruned evaluation holds those lower bounds, so its score is >= the bound and <= the
        score the full run would have had."""
        started = time.perf_counter()
        theta = [float(v) for v in theta]
        gains = (
            self.spec.space.gains(theta) if self.spec.space is not None else dict(zip(self.names, theta, strict=True))
        )
        parameters = {**self.spec.fixed, **{self.spec.gains[n]: v for n, v in gains.items()}}
        n = len(self.scenarios)
        required = [r.metric for r in self.spec.requirements]
        required += [m for m in self.spec.metrics if m not in required]
        scores: list[float] = []
        done_metrics: list[dict[str, float]] = []  # the required metrics of each finished scenario
        totals, simulated, stepped = dict.fromkeys(TERMS, 0.0), 0.0, 0.0

        def lower(partial_J: float, partial_metrics: dict[str, float]) -> tuple[float, float]:
            """Lower bounds of the design's J and violation, given the finished scenarios and
            the current one's figures so far (the unseen scenarios add >= 0 to every figure)."""
            if self.spec.aggregate == "worst":
                J = max([partial_J, *scores])
                values = {m: max([v, *(d[m] for d in done_metrics)]) for m, v in partial_metrics.items()}
            else:
                J = (sum(scores) + partial_J) / n
                values = {m: (v + sum(d[m] for d in done_metrics)) / n for m, v in partial_metrics.items()}
            return J, violation(values, [r for r in self.spec.requirements if r.metric in values])

        for scenario in self.scenarios:
            monitor = PruningMonitor(self, lower, bound, required, scores)
            try:
                result = self.cosim.run(
                    {**parameters, **scenario}, self.experiment, monitor=monitor, monitor_every=self.monitor_every
                )
            except ConfigError as error:  # a candidate outside a declared range: refused, scored inf
                return Evaluation(
                    theta,
                    math.inf,
                    dict.fromkeys(TERMS, math.inf),
                    "failed",
                    str(error),
                    simulated,
                    time.perf_counter() - started,
                    stepping_time_s=stepped,
                )
            simulated += result["time"][-1] - self.experiment.start if len(result.samples) else 0.0
            stepped += result.stepping_time_s
            terms = cost_terms(result.samples, self.roles) if monitor.integrals is None else monitor.terms()
            wall = time.perf_counter() - started
            if result.status in (RunStatus.FAILED, RunStatus.DIVERGED):
                reason = result.describe()
                failed = dict.fromkeys(TERMS, math.inf)
                return Evaluation(theta, math.inf, failed, "failed", reason, simulated, wall, stepping_time_s=stepped)
            J_scenario = self.weighted(terms)
            if result.status is RunStatus.STOPPED:
                J, excess = lower(J_scenario, lower_bounds(result.samples, required, self.roles))
                J = J if excess > 0 else max(J, bound)
                return Evaluation(
                    theta, J, terms, "pruned", result.message, simulated, wall, excess, stepping_time_s=stepped
                )
            if self.spec.aggregate == "mean":
                totals = {term: totals[term] + terms[term] / n for term in TERMS}
            elif not scores or J_scenario > max(scores):
                totals = terms  # worst case: the terms of the worst scenario
            scores.append(J_scenario)
            if required:
                values = tracking_metrics(result.samples, self.roles).as_dict()
                done_metrics.append({m: values[m] for m in required})
        J = max(scores) if self.spec.aggregate == "worst" else sum(scores) / n
        values = aggregate(done_metrics, required, self.spec.aggregate) if required else {}
        excess = violation(values, self.spec.requirements)
        wall = time.perf_counter() - started
        return Evaluation(theta, J, totals, "ok", "", simulated, wall, excess, values, stepped)

    def close(self) -> None:
        self.cosim.close()

    def __enter__(self) -> Objective:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class PruningMonitor:
    """A run's monitor: it stops the run once |output| leaves the roles' divergence bound
    (diverged), or once the lower bounds of the score, given the samples so far and the finished
    scenarios' `scores`, exceed `bound` (pruned). Where the objective has a Watch the compiled
    core makes the same looks itself (`watch`; the same rows, arithmetic and verdicts) and
    `stopped` gives its verdict's Stop; the Python loop calls the monitor."""

    def __init__(self, objective: Objective, lower: Callable, bound: float, required: list[str], scores: list[float]):
        self.objective, self.lower, self.bound, self.required = objective, lower, bound, required
        self.seen_row, self.seen_J = 0, 0.0  # each look adds the new rows' share: it costs O(new rows)
        self.integrals: tuple[float, float, float] | None = None  # the compiled core's, after a watched run
        template = objective.watch
        self.watch = None
        if template is not None:
            prior = (max(scores) if scores else -math.inf) if template.worst else sum(scores)
            self.watch = template._replace(prior=prior, bound=bound)

    def __call__(self, samples: np.ndarray) -> Stop | None:
        roles = self.objective.roles
        new = samples[max(self.seen_row - 1, 0) :]  # from the last row already counted
        if np.max(np.abs(new[roles.output])) > roles.divergence:
            return self.stopped(DIVERGED, 0.0)
        self.seen_row, self.seen_J = len(samples), self.seen_J + self.objective.weighted(cost_terms(new, roles))
        J, excess = self.lower(self.seen_J, lower_bounds(samples, self.required, roles))  # trapezoid pieces add up
        if score(J, excess) > self.bound if excess > 0 else self.bound < J:
            return self.stopped(PRUNED, J, excess)
        return None

    def terms(self) -> dict[str, float]:
        """J's terms over the run, from the compiled core's integrals (cost_terms' to the bit)."""
        return dict(zip(TERMS, self.integrals or (), strict=True))

    def stopped(self, code: int, J: float, excess: float = 0.0) -> Stop:
        """The Stop of a look's verdict: DIVERGED, or PRUNED at the lower bound J (and violation)."""
        if code == DIVERGED:
            roles = self.objective.roles
            return Stop(f"|{roles.output}| > {roles.divergence:g}", RunStatus.DIVERGED)
        what = f"violation {excess:.6g}" if excess > 0 else f"partial J {J:.6g}"
        return Stop(f"pruned: {what} puts the score above the bound {self.bound:.6g}")


def scenario_parameters(scenario: dict[str, float]) -> dict[str, object]:
    """A scenario's values by "component.parameter" (a bare name is the plant's: Da -> plant.Da)."""
    return {key if "." in key else f"plant.{key}": value for key, value in scenario.items()}


def box_vertices(box: dict[str, tuple[float, float]]) -> list[dict[str, float]]:
    """The 2^k corners of a parameter box, e.g. of Da, b, gamma."""
    corners: list[dict[str, float]] = [{}]
    for name, (low, high) in box.items():
        corners = [{**c, name: v} for c in corners for v in (low, high)]
    return corners
