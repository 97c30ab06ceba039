"""Monte Carlo co-simulation campaigns (the paper's Section 5): draws, runs, store, summary.

Each run is a co-simulation of the FMUs: the drawn values go to the plant FMU (and to any other
component parameter given a range); the observer and controller keep their nominal model.
Every controller is run on the same draws. Runs are executed by an engine, a local process pool
or a Dask cluster, in batches; each worker loads the FMU set once and resets it between runs.
Finished runs are committed to campaign.sqlite as they come back, in groups of at most about
FLUSH_S seconds' worth, their traces to analysis.traces' file just before, so a killed campaign
loses only the runs in flight and those of the last fraction of a second, and `--resume`
completes exactly the table (and the traces) an uninterrupted campaign gives.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing
import sys
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from analysis.metrics import DEFAULT_CONFIDENCE, METRIC_NAMES
from analysis.sensitivity import saltelli_points, saltelli_runs
from analysis.traces import TraceFileError, TraceWriter, export_csv
from fmus.components.problem import CONTROLLER_KINDS, PLANT_BOX, interval, kind_named
from orchestrator.checks import level, non_negative, whole_number
from orchestrator.context import RunContext
from orchestrator.controllers import DEFAULT_CONTROLLERS, ControllerSpec
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.system import Experiment, check_experiment, check_seed, read_settings_table
from orchestrator.interrupt import deferred_interrupts
from orchestrator.pool import check_workers, import_in_background, worker_pool
from orchestrator.requirements import requirements_from_table
from orchestrator.resume import FolderLock
from orchestrator.runs import FLUSH_S, CampaignTask, FinishedRun, Worker, run_pool_batch, start_worker
from orchestrator.store import RUN_METRICS, ResultStore, StoredRun
from orchestrator.study import Study, certificate_scope, check_roles_for, load_study, study_kind
from orchestrator.systems import builtin_system

SAMPLERS = ("random", "lhs", "sobol", "vertices", "cases", "saltelli")  # saltelli: runs base samples, N(2k+2) runs
MAX_RUNS = 1_000_000  # draws per campaign: each is held in memory as a task per controller, then a row
_KEYS = {
    "runs",
    "sampler",
    "seed",
    "ranges",
    "cases",
    "controllers",
    "stop",
    "step",
    "output_interval",
    "batch",
    "noise_std",
    "requirements",
    "confidence",
}


@dataclass(frozen=True)
class CampaignSettings:
    """What a campaign runs; the defaults are the paper's Section 5.1."""

    runs: int = 30
    sampler: str = "random"
    seed: int = 0
    ranges: dict = field(default_factory=lambda: {f"plant.{k}": v for k, v in PLANT_BOX.items()})
    cases: tuple = ()
    controllers: tuple = DEFAULT_CONTROLLERS
    stop: float = 20.0
    step: float = 0.001
    output_interval: float = 0.01
    batch: int | None = None  # runs per task; None: 1 on the local pool, 2 on Dask (its per-task cost)
    noise_std: float = 0.0  # sensor noise on y; each run gets a seed of its own (seed, run)
    requirements: dict = field(default_factory=dict)  # metric -> upper limit: the report's limit lines and shares
    confidence: float = DEFAULT_CONFIDENCE  # the level of every share's exact (Clopper-Pearson) interval
    study: str | None = None  # the study file whose loop every run is (None: the built-in studies)

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise ConfigError(f"{self.sampler!r} must be one of {', '.join(SAMPLERS)}", "campaign.sampler")
        whole_number(self.runs, "campaign.runs", 1)
        if self.batch is not None:
            whole_number(self.batch, "campaign.batch", 1)
        if self.runs > MAX_RUNS:
            raise ConfigError(f"{self.runs!r}: at most {MAX_RUNS:,} (the draws are held in memory)", "campaign.runs")
        check_seed(self.seed, "campaign.seed")
        for key in ("stop", "step", "output_interval"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
                raise ConfigError(f"{value!r} must be a finite number > 0", f"campaign.{key}")
        for name, pair in self.ranges.items():
            if "." not in name:
                raise ConfigError(f"campaign.ranges.{name}: write component.parameter (e.g. plant.Da)")
            interval(pair, f"campaign.ranges.{name}", ConfigError)
        object.__setattr__(self, "ranges", {k: [float(v) for v in pair] for k, pair in self.ranges.items()})
        non_negative(self.noise_std, "campaign.noise_std")
        check_experiment("campaign", stop=self.stop, step=self.step, output_interval=self.output_interval)
        requirements = requirements_from_table(self.requirements, "campaign.requirements")
        object.__setattr__(self, "requirements", {r.metric: r.limit for r in requirements})
        level(self.confidence, "campaign.confidence")
        for k, case in enumerate(self.cases):
            if not isinstance(case, dict) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in case.values()
            ):
                raise ConfigError(f"campaign.cases[{k}] = {case!r} must be a table of component.parameter = number")
        if self.sampler == "cases" and not self.cases:
            object.__setattr__(self, "cases", _worst_plants(self.controllers))
        if self.sampler == "cases" and not self.cases:
            raise ConfigError(
                "campaign.cases: the cases sampler needs a list of cases (or a controller's tune.json whose "
                "certificate names a worst plant)"
            )
        if self.sampler == "saltelli":
            if not self.ranges:
                raise ConfigError("campaign.ranges: the saltelli sampler needs at least one range")
            if self.runs & (self.runs - 1):
                raise ConfigError(
                    f"campaign.runs = {self.runs}: the saltelli sampler takes a power of 2 base samples "
                    f"(e.g. {1 << (self.runs.bit_length() - 1)}), and runs N(2k+2) of them for k ranges"
                )
        names = [c.name for c in self.controllers]
        if len(set(names)) != len(names):
            raise ConfigError(f"campaign.controllers: two controllers share a name ({names})")
        if not self.controllers:
            raise ConfigError("campaign.controllers: at least one controller")

    @classmethod
    def from_toml(cls, path: Path, **overrides) -> CampaignSettings:
        """Read the [campaign] table of a TOML file; command-line values override it."""
        table = read_settings_table(path, "campaign", _KEYS, tables=("ranges", "requirements"))
        for key, what in (("controllers", "[[campaign.controllers]] tables"), ("cases", "tables of parameter values")):
            if not isinstance(table.get(key, []), list):
                raise ConfigError(f"{path}: campaign.{key} = {table[key]!r} must be a list of {what}")
        try:
            if "controllers" in table:
                table["controllers"] = tuple(
                    ControllerSpec.from_dict(c, Path(path).parent, i) for i, c in enumerate(table["controllers"])
                )
            if "cases" in table:
                table["cases"] = tuple(table["cases"])
            return cls(**{**table, **overrides})
        except TypeError as error:
            raise ConfigError(f"{path}: {error}") from None
        except ConfigError as error:
            raise error.in_file(path) from None

    @classmethod
    def from_study(cls, study: Study, **overrides) -> CampaignSettings:
        """The campaign a study's [campaign] table describes: its loop at its experiment's horizon
        and step (unless the table gives its own), the designs by name and "component.parameter"
        values or a tune.json (default: the study's design kind's named design); command-line
        values override it."""
        table: dict[str, Any] = dict(study.campaign)
        unknown = sorted(set(table) - _KEYS)
        if unknown:
            raise ConfigError(f"{study.source}: unknown key campaign.{unknown[0]} (known: {', '.join(sorted(_KEYS))})")
        kind = study_kind(study)
        check_roles_for(study, "campaign", requirements=table.get("requirements"))
        experiment = study.system.experiment
        try:
            for key, what in (("controllers", "[[campaign.controllers]] tables"), ("cases", "tables of values")):
                if not isinstance(table.get(key, []), list):
                    raise ConfigError(f"{table[key]!r} must be a list of {what}", f"campaign.{key}")
            if not isinstance(table.get("ranges", {}), dict):
                raise ConfigError(f"{table['ranges']!r} must be a table ([campaign.ranges])", "campaign.ranges")
            controllers = tuple(
                ControllerSpec.from_dict(c, study.base, i, kind=kind)
                for i, c in enumerate(table.pop("controllers", []))
            ) or tuple(c for c in DEFAULT_CONTROLLERS if c.kind == kind)
            table["cases"] = tuple(table.get("cases", ()))
            return cls(
                **{
                    "stop": experiment.stop,
                    "step": experiment.step,
                    "output_interval": experiment.output_interval,
                    "controllers": controllers,
                    **table,
                    "study": study.source,
                    **overrides,
                }
            )
        except TypeError as error:
            raise ConfigError(f"{study.source}: {error}") from None
        except ConfigError as error:
            raise error.in_file(study.source) from None

    @property
    def n_draws(self) -> int:
        """How many draws the sampler makes: the cases (at most runs), the box's corners, Saltelli's
        N(2k+2) for N = runs, else runs."""
        if self.sampler == "cases":
            return min(self.runs, len(self.cases))
        if self.sampler == "saltelli":
            return saltelli_runs(len(self.ranges), self.runs)
        return 2 ** len(self.ranges) if self.sampler == "vertices" else self.runs

    def comparable(self) -> dict:
        """The settings that define the table (JSON-shaped); batch size, requirements and the
        intervals' confidence do not."""
        data = json.loads(json.dumps(asdict(self)))
        data.pop("batch")
        data.pop("requirements")
        data.pop("confidence")
        if data["study"] is None:  # the built-in studies' campaigns keep their ids
            data.pop("study")
        return data

    @property
    def kinds(self) -> tuple[str, ...]:
        """The controller kinds the campaign runs: the FMU sets a worker loads."""
        return tuple(dict.fromkeys(c.kind for c in self.controllers))

    @property
    def campaign_id(self) -> str:
        return hashlib.sha256(json.dumps(self.comparable(), sort_keys=True).encode()).hexdigest()[:16]


def _worst_plants(controllers: tuple) -> tuple[dict[str, float], ...]:
    """The worst plant of each controller's tune.json certificate, as cases (tuning.proof)."""
    from orchestrator.controllers import read_tune_json
    from tuning.proof import worst_plant_case

    cases = [worst_plant_case(read_tune_json(c.tune).get("certificate") or {}) for c in controllers if c.tune]
    return tuple(case for case in cases if case)


def draw(settings: CampaignSettings) -> list[dict[str, float]]:
    """The parameter values of every run, from the sampler (scipy.stats.qmc for LHS and Sobol,
    SALib for Saltelli's scheme)."""
    names = list(settings.ranges)
    low = np.array([settings.ranges[n][0] for n in names])
    high = np.array([settings.ranges[n][1] for n in names])
    if settings.sampler == "cases":
        draws = [{str(k): float(v) for k, v in case.items()} for case in settings.cases][: settings.runs]
    else:
        if settings.sampler == "saltelli":
            points = saltelli_points(settings.ranges, settings.runs, settings.seed)
        elif settings.sampler == "vertices":
            corners: list[list[float]] = [[]]
            for lo, hi in zip(low, high, strict=True):
                corners = [c + [v] for c in corners for v in (lo, hi)]
            points = np.array(corners)
        else:
            if settings.sampler == "random":
                unit = np.random.default_rng(settings.seed).random((settings.runs, len(names)))
            else:  # scipy.stats takes seconds to import on a loaded machine: only for the samplers that need it
                from scipy.stats import qmc

                if settings.sampler == "lhs":
                    unit = qmc.LatinHypercube(d=len(names), seed=settings.seed).random(settings.runs)
                else:
                    unit = qmc.Sobol(d=len(names), scramble=True, seed=settings.seed).random(settings.runs)
            points = unit * (high - low) + low if len(names) else np.zeros((settings.runs, 0))  # qmc.scale's formula
        draws = [dict(zip(names, map(float, row), strict=True)) for row in points]
    if settings.noise_std > 0:
        for k, d in enumerate(draws):  # a noise sequence of its own per run, the same for every controller
            d.update(
                {
                    "plant.noise_std": float(settings.noise_std),
                    "plant.noise_seed": int(np.random.SeedSequence([settings.seed, k]).generate_state(1)[0] >> 1),
                }
            )
    return draws


# --- the campaign -------------------------------------------------------------------------


def tasks_for(settings: CampaignSettings, draws: list[dict], done: set) -> list[CampaignTask]:
    """The tasks still to run: every controller on every draw, less the (controller, run) pairs done."""
    experiment = Experiment(start=0.0, stop=settings.stop, step=settings.step, output_interval=settings.output_interval)
    campaign = settings.campaign_id
    return [
        CampaignTask(campaign, c, k, d, experiment)
        for c in settings.controllers
        for k, d in enumerate(draws)
        if (c.name, k) not in done
    ]


def run_campaign(
    settings: CampaignSettings,
    out_dir: Path,
    fmu_dir: Path | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    stream=None,
    worker_wait: float = 60.0,
    header: str | None = None,
    stepper: str | None = None,
    traces_csv: bool = False,
) -> dict:
    """Run (or complete) a campaign in out_dir; return its summary. On Dask, a cluster without
    workers for worker_wait seconds stops it (RunError; the stored runs stay for --resume).
    `header` is printed to `stream` once the settings have been checked against the FMUs; every
    worker steps with `stepper` (None: the default). The traces go to traces.parquet, and with
    `traces_csv` also to traces/<controller>/run<k>.csv."""
    out_dir, stream = Path(out_dir), stream if stream is not None else sys.stderr  # when called, not imported
    if not scheduler:
        check_workers(workers, "--workers")
    draws = draw(settings)
    if not draws:
        raise ConfigError("the campaign draws no runs")
    context = RunContext.of(fmu_dir, stepper, settings.study)
    scope = _check_against_the_fmus(settings, draws, fmu_dir, stepper)
    client = None
    if scheduler:  # before the folder exists: a campaign that cannot start leaves nothing behind
        from orchestrator.cluster import connect

        client = connect(scheduler, timeout=worker_wait)
    out_dir.mkdir(parents=True, exist_ok=True)
    lock = FolderLock(out_dir, "campaign")
    try:
        lock.acquire()  # before the store is opened: one campaign per folder
    except ConfigError:
        if client is not None:
            client.close()
        raise
    store, results, preload = None, None, None
    try:
        store = ResultStore(out_dir / "campaign.sqlite")
        store.begin(settings.campaign_id, settings.comparable(), resume)
        store.check_rows(settings.campaign_id, [c.name for c in settings.controllers], len(draws))
        done = store.done(settings.campaign_id)
        if header:  # once the store is open and read: a refused campaign prints only its refusal
            print(header, file=stream, flush=True)
        tasks = tasks_for(settings, draws, done)
        total = len(settings.controllers) * len(draws)
        progress = _Progress(total, len(done), stream)
        results = _results(settings, context, tasks, workers, scheduler, client, worker_wait)
        try:
            traces = TraceWriter(out_dir, done)
        except TraceFileError as error:  # a damaged traces.parquet or part: refused, not overwritten
            raise ConfigError(f"{error}; remove it to go on without the traces it held") from None
        # the traces' and the summary's modules: seconds of imports, taken while the workers start
        preload = import_in_background(("pyarrow.parquet", "scipy.stats"), "campaign-preload")
        _store_batches(results, store, traces, progress, interruptible=not scheduler)
        traces.compact()
        if traces_csv:
            export_csv(out_dir)
        summary = _write_results(settings, draws, store, out_dir, scope)
    finally:
        if preload is not None:
            preload.join()  # not left importing while the interpreter exits
        close = getattr(results, "close", None)
        if close is not None:  # a generator: its pool and FMUs go now, on every exit path
            close()
        if store is not None:
            store.close()
        lock.release()
        if client is not None:
            client.close()
    return summary


def _results(
    settings: CampaignSettings, context: RunContext, tasks: list, workers: int, scheduler, client, wait: float
):
    """The batches' results as they come, from the local pool or the Dask cluster (a generator)."""
    size = settings.batch or (2 if scheduler else 1)
    kinds = settings.kinds
    batches = [tasks[i : i + size] for i in range(0, len(tasks), size)]
    if scheduler:
        from orchestrator.cluster import run_on_dask

        assert client is not None  # connected before the folder was made
        return run_on_dask(client, scheduler, context, batches, worker_wait=wait, kinds=kinds)
    return _run_local(context, kinds, batches, workers)


def _write_results(settings: CampaignSettings, draws: list[dict], store: ResultStore, out_dir: Path, scope) -> dict:
    """runs.csv, summary.json and (when there are indices to give) sensitivity.json of the stored
    rows, read once; the summary."""
    from orchestrator.outputs import write_json

    store.export_csv(settings.campaign_id, out_dir / "runs.csv")
    stored = store.rows(settings.campaign_id)
    summary = summarize(stored, settings)
    if scope:
        summary["certificate_scope"] = scope
    write_json(out_dir / "summary.json", summary)
    found = sensitivity(stored, settings, draws)
    if found is not None:
        write_json(out_dir / "sensitivity.json", found)
    return summary


def sensitivity(rows: list[StoredRun], settings: CampaignSettings, draws: list[dict]) -> dict | None:
    """Per controller and metric, which drawn parameter drives it: Sobol indices (first-order
    and total, with their bootstrap intervals at settings.confidence) from a Saltelli design, or
    for any other sampler Spearman's rank correlations, labelled as an indicator. A metric that
    cannot be analysed holds the reason. None when nothing was drawn (no parameter varies)."""
    from analysis.sensitivity import rank_correlations, sobol_indices

    noise = {"plant.noise_std", "plant.noise_seed"}
    names = [n for n in (draws[0] if draws else {}) if n not in noise and all(n in d for d in draws)]  # cases vary
    if not names:
        return None
    sobol = settings.sampler == "saltelli"
    controllers: dict[str, dict] = {}
    for controller in settings.controllers:
        by_run = {r.run: r for r in rows if r.controller == controller.name}
        mine = [by_run.get(k) for k in range(len(draws))]
        analysed: dict[str, dict] = {}
        for metric in METRIC_NAMES:
            values = [r.metrics[metric] if r is not None and r.status == "ok" else None for r in mine]
            y = [math.nan if v is None else float(v) for v in values]
            try:
                if sobol:
                    analysed[metric] = sobol_indices(settings.ranges, y, settings.confidence, settings.seed)
                else:
                    analysed[metric] = rank_correlations({n: [d[n] for d in draws] for n in names}, y)
            except ValueError as why:
                analysed[metric] = {"error": str(why)}
        controllers[controller.name] = analysed
    return {
        "method": "sobol" if sobol else "rank_correlation",
        "label": (
            f"Sobol indices (Saltelli's scheme, {settings.runs} base samples, {len(draws)} runs; SALib), "
            f"with the half-width of each one's {settings.confidence:.0%} bootstrap interval"
            if sobol
            else f"Spearman rank correlations over the {settings.sampler} sample: an indicator of which parameter "
            "a metric follows, not Sobol indices (--sampler saltelli gives those)"
        ),
        "parameters": names,
        "confidence": settings.confidence,
        "controllers": controllers,
    }


def _store_batches(
    results: Iterator[list[FinishedRun]], store: ResultStore, traces: TraceWriter, progress, interruptible: bool
) -> None:
    """Store the runs as their batches come, grouped so that commits cost little: each flush
    writes its traces durably, then commits its rows in one transaction (see analysis.traces).
    A flush waits for more runs only while the next batch is expected (from the last interval
    between batches) before the oldest waiting run has waited FLUSH_S, so a kill loses the runs
    in flight and at most about FLUSH_S of finished ones; an engine sends an empty batch when
    nothing came for a while. The runs received are flushed on every exit but a kill; with
    `interruptible`, Ctrl-C stops between batches (see interrupt.py)."""
    pending: list[FinishedRun] = []
    arrived = oldest = time.monotonic()

    def flush() -> None:
        traces.write([run.trace for run in pending if run.trace is not None])
        store.add([run.row for run in pending])
        pending.clear()

    with deferred_interrupts(enabled=interruptible) as interrupt:
        try:
            for finished in results:
                now = time.monotonic()
                gap, arrived = now - arrived, now
                if finished:
                    oldest = oldest if pending else now
                    pending.extend(finished)
                    progress(len(finished), sum(run.row.status != "ok" for run in finished))
                if pending and now - oldest + gap >= FLUSH_S:
                    flush()
                interrupt.check()
        finally:
            if pending:
                flush()


def _check_against_the_fmus(
    settings: CampaignSettings, draws: list, fmu_dir: Path | None, stepper: str | None
) -> str | None:
    """Check every controller and drawn name against the FMUs before any run (ConfigError, a
    study's named with its file); return what a certificate covers when the study's loop is not
    the paper's (None otherwise)."""
    from orchestrator.cosim.master import CoSimulation

    scope = None  # what a certificate covers when the study's loop is not the paper's
    if settings.study is None:
        sims = {kind: builtin_system(kind, fmu_dir=fmu_dir) for kind in CONTROLLER_KINDS}
    else:
        study = load_study(settings.study, fmu_dir)
        sims = {study_kind(study): study.system}
        if kind_named(study_kind(study)).certified:
            scope = certificate_scope(study.system, study_kind(study))
    for controller in settings.controllers:
        if controller.kind not in sims:
            raise ConfigError(
                f"campaign.controllers: {controller.name} is a {controller.definition.label} design; "
                f"the loop of {settings.study} runs {', '.join(kind_named(k).label for k in sims)} designs"
            )
    experiment = check_experiment(
        "campaign", stop=settings.stop, step=settings.step, output_interval=settings.output_interval
    )
    try:
        for controller in settings.controllers:
            with CoSimulation(sims[controller.kind], stepper=stepper) as cosim:
                cosim.check_initialization(controller.parameters(), experiment)  # the gains: ranges, FMU checks
                for name, (low, high) in settings.ranges.items():  # a range must stay inside the declared one
                    cosim.check_interval(name, low, high, f"campaign.ranges.{name}")
                cosim.check_parameters(sims[controller.kind].with_parameters(dict(draws[0])).parameters, ranges=False)
    except ConfigError as error:  # a study's table: named with its file
        text = str(error)
        if settings.study is None or text.startswith(settings.study):
            raise
        raise ConfigError(f"{settings.study}: {text}") from None
    return scope


def _run_local(
    context: RunContext, kinds: tuple[str, ...], batches: list[list[CampaignTask]], workers: int
) -> Iterator[list[FinishedRun]]:
    """The batches' runs on `workers` local processes (in this one for a single worker)."""
    if workers <= 1:
        worker = Worker(context, kinds)  # loaded before the first run, as a pool worker's
        try:
            for batch in batches:
                yield worker.run_batch(batch)
        finally:
            worker.close()
        return
    with worker_pool(workers, start_worker, context, kinds) as pool:
        found = pool.imap_unordered(run_pool_batch, batches)
        while True:
            try:
                yield found.next(timeout=FLUSH_S)
            except multiprocessing.TimeoutError:
                yield []  # nothing came for a while: the runs that did can be stored
            except StopIteration:
                return


class _Progress:
    def __init__(self, total: int, done: int, stream):
        self.total, self.done, self.failed, self.stream = total, done, 0, stream
        self.first, self.started = done, time.perf_counter()

    def __call__(self, finished: int, failed: int) -> None:
        self.done += finished
        self.failed += failed
        elapsed = time.perf_counter() - self.started
        rate = (self.done - self.first) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else 0.0
        print(
            f"campaign: {self.done}/{self.total} runs, {self.failed} failed, {rate:.2f} runs/s, eta {eta:.0f} s",
            file=self.stream,
            flush=True,
        )


def summarize(rows: list[StoredRun], settings: CampaignSettings) -> dict:
    """Per controller: runs, failed share, and of each metric over the finished runs the
    statistics the report shows (analysis.metrics.metric_statistics: std is the sample std,
    NaN, written as null, for a single run). Every share comes with its exact interval at
    settings.confidence (`*_ci`: [low, high])."""
    from analysis.metrics import count_within, metric_statistics, share_interval

    controllers = {}
    for controller in settings.controllers:
        mine = [r for r in rows if r.controller == controller.name]
        ok = [r for r in mine if r.status == "ok"]
        metrics = {}
        for metric in RUN_METRICS:
            statistics = metric_statistics(r.metrics[metric] for r in ok if r.metrics[metric] is not None)
            if statistics["n"]:
                metrics[metric] = statistics
        failed = len(mine) - len(ok)
        controllers[controller.name] = {
            "runs": len(mine),
            "failed": failed,
            "failed_share": failed / len(mine) if mine else 0.0,
            "failed_share_ci": list(share_interval(failed, len(mine), settings.confidence)),
            "metrics": metrics,
        }
    requirements = {}
    for metric, limit in settings.requirements.items():
        counts = {
            c.name: count_within(
                (r.metrics[metric] if r.status == "ok" else None for r in rows if r.controller == c.name), limit
            )
            for c in settings.controllers
        }
        requirements[metric] = {
            "limit": limit,
            "share_met": {name: met / n if n else math.nan for name, (met, n) in counts.items()},
            "share_met_ci": {
                name: list(share_interval(met, n, settings.confidence)) for name, (met, n) in counts.items()
            },
        }
    return {
        "campaign_id": settings.campaign_id,
        "settings": settings.comparable(),
        "controllers": controllers,
        "requirements": requirements,
        "confidence": settings.confidence,
    }
