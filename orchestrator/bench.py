"""`orchestrator bench`: the master's cost beside its floor and a monolithic integration.

All figures are measured in one process, interleaved run by run, and reported as medians, so
that a drift of the shared machine's speed hits every figure alike:

- cosim: the four-FMU paper loop through the master's Python loop (Gauss-Seidel, step 0.001);
- compiled: the same runs through the master's compiled stepping core, on the same instances;
- floor: the same FMI calls (one set, one step, one get per component per step) on the same
  instances and buffers, issued bare in a loop with no master logic;
- monolithic: the same equations as one pure-Python RK4;
- fresh load vs reset: the setup cost of a run on newly loaded FMUs vs on reset instances;
- native: cosim, floor, fresh load and reset again on the native (C) FMUs of build/native, in the
  same interleaved runs, the restore of their FMU states saved after initialization (what the
  master does for a run that repeats the settings; pythonfmu FMUs cannot save states), and
  native_speedup = pythonfmu cosim / native cosim;
- tuning: the paper's budget (30 wolves x 50 iterations, 20 s horizon) through the FMUs on all
  cores, beside the naive way (a fresh load of the four FMUs per evaluation, serial, no pruning)
  timed on the first candidates of the same tune and scaled to the budget;
- optimizers: our GWO against mealpy's and niapy's on shifted functions, equal evaluations;
- certificate: Table 2's robust-stability proof (tuning.proof) beside the search certificate.
"""

from __future__ import annotations

import io
import json
import math
import platform
import statistics
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.cosim.master import CoSimulation, compiled_stepper_available
from orchestrator.reference import rk4_monolithic
from orchestrator.systems import builtin_system

TARGETS = {
    "native_speedup": 2.0,
    "python_loop_over_compiled": 1.0,
    "monolithic_over_compiled_native": 10.0,
    "native_tune_paper_budget_s": 2.0,  # issue 29's goals: a run costs what its steps cost
    "cli_tune_paper_budget_s": 4.0,
    "native_campaign_runs_per_s_2": 83.0,
    "native_campaign_10000_s": 120.0,
    "native_fresh_load_ms": 25.0,
    "native_reset_ms": 0.1,
    "run_overhead_ratio": 1.3,
    "master_over_floor": 1.15,
    "cosim_over_monolithic": 7.0,
    "tune_paper_budget_s": 90.0,
    "tune_speedup_vs_naive": 6.0,
    "campaign_parallel_efficiency": 0.9,
    "campaign_dask_over_pool": 0.8,
    "certificate_proof_s": 10.0,
}


def _floor_loop(cosim: CoSimulation, n_steps: int, h: float) -> float:
    """Seconds for n_steps of the bare FMI calls the master issues, with the same copies of the
    outputs into the inputs (without them the plant runs open loop, diverges at t = 2.28 s and
    every later step is a refusal): the master's own plan, its Python loop's calls."""
    calls = cosim.plan.calls()
    started = time.perf_counter()
    for k in range(n_steps):
        t = k * h
        for set_real, get_real, do_step, handle, in_vr, in_val, n_in, out_vr, out_val, n_out, transfers, _ in calls:
            for position, source, index in transfers:
                in_val[position] = source[index]
            if n_in:
                set_real(handle, in_vr, n_in, in_val)
            do_step(handle, t, h, 1)
            get_real(handle, out_vr, n_out, out_val)
    return time.perf_counter() - started


def _sample(cosim: CoSimulation, system, settings: list, experiment, samples: dict, prefix: str) -> None:
    """One co-simulation, floor, reset and fresh load on `cosim`, into samples[prefix + figure]."""
    n_steps = experiment.n_steps
    result = cosim.run(experiment=experiment, stepper="python")
    if not result.ok:
        raise RuntimeError(f"bench run failed: {result.describe()}")
    samples[prefix + "cosim"].append(result.wall_time_s / n_steps)
    if compiled_stepper_available():  # the same run through the compiled core, on the same instances
        samples[prefix + "compiled"].append(cosim.run(experiment=experiment, stepper="compiled").wall_time_s / n_steps)
    cosim.initialize(settings, experiment)
    samples[prefix + "floor"].append(_floor_loop(cosim, n_steps, experiment.step) / n_steps)
    started = time.perf_counter()
    cosim.initialize(settings, experiment, compiled_stepper_available())  # as a run with the compiled core
    samples[prefix + "reset"].append(time.perf_counter() - started)
    if all(c.can_save for c in cosim.components.values()):
        for _ in range(2):  # the second start repeats the first: it saves the states
            cosim.start(settings, experiment)
        started = time.perf_counter()
        cosim.start(settings, experiment)
        samples[prefix + "restore"].append(time.perf_counter() - started)
    started = time.perf_counter()
    fresh = CoSimulation(system)
    fresh.initialize(fresh.check_parameters(system.parameters), experiment)
    samples[prefix + "fresh_load"].append(time.perf_counter() - started)
    fresh.close()


def run_bench(fmu_dir: Path | None = None, repeats: int = 5, stop: float = 4.0, native_dir: Path | None = None) -> dict:
    """Measure every figure `repeats` times, interleaved; return medians, ratios and a table.
    The native FMUs in native_dir (default build/native, built when missing) are measured
    beside the pythonfmu ones in fmu_dir."""
    from fmus import native_build
    from fmus.build import ensure_built

    if fmu_dir is None:
        fmu_dir = Path("build/fmus")
    if not all(native_build.is_native(Path(fmu_dir) / f"{name}.fmu", name) for name in native_build.FMU_NAMES):
        ensure_built(fmu_dir)  # pythonfmu FMUs; a folder of native FMUs is never overwritten with them
    native_build.ensure_built(native_dir or native_build.DEFAULT_OUT)
    systems = {
        "": builtin_system("fl", fmu_dir=fmu_dir),
        "native_": builtin_system("fl", fmu_dir=Path(native_dir or native_build.DEFAULT_OUT)),
    }
    experiment = replace(systems[""].experiment, stop=stop, step=0.001, output_interval=0.01)
    n_steps = experiment.n_steps
    figures = ("cosim", "compiled", "floor", "fresh_load", "reset", "restore")
    samples: dict[str, list[float]] = {prefix + figure: [] for prefix in systems for figure in figures}
    samples["monolithic"] = []
    cosims = {prefix: CoSimulation(system, stepper="python") for prefix, system in systems.items()}
    try:
        settings = {prefix: cosim.check_parameters(systems[prefix].parameters) for prefix, cosim in cosims.items()}
        for cosim in cosims.values():
            cosim.run(experiment=experiment)  # warm-up
        for _ in range(repeats):
            for prefix, cosim in cosims.items():
                _sample(cosim, systems[prefix], settings[prefix], experiment, samples, prefix)
            started = time.perf_counter()
            rk4_monolithic(experiment.step, n_steps)
            samples["monolithic"].append((time.perf_counter() - started) / n_steps)
    finally:
        for cosim in cosims.values():
            cosim.close()
    median = {name: statistics.median(values) for name, values in samples.items() if values}
    report = {
        "cosim_us_per_step": median["cosim"] * 1e6,
        "floor_us_per_step": median["floor"] * 1e6,
        "monolithic_us_per_step": median["monolithic"] * 1e6,
        "fresh_load_ms": median["fresh_load"] * 1e3,
        "reset_ms": median["reset"] * 1e3,
        "master_over_floor": median["cosim"] / median["floor"],
        "cosim_over_monolithic": median["cosim"] / median["monolithic"],
        "fresh_over_reset": median["fresh_load"] / median["reset"],
        "native_cosim_us_per_step": median["native_cosim"] * 1e6,
        "native_floor_us_per_step": median["native_floor"] * 1e6,
        "native_fresh_load_ms": median["native_fresh_load"] * 1e3,
        "native_reset_ms": median["native_reset"] * 1e3,
        "native_restore_ms": median["native_restore"] * 1e3,
        "native_speedup": median["cosim"] / median["native_cosim"],
        **(
            {
                "compiled_pythonfmu_us_per_step": median["compiled"] * 1e6,
                "compiled_cosim_us_per_step": median["native_compiled"] * 1e6,
                "python_loop_over_compiled": median["cosim"] / median["compiled"],
                "monolithic_over_compiled_native": median["monolithic"] / median["native_compiled"],
            }
            if "compiled" in median
            else {}
        ),
        "repeats": repeats,
        "steps_per_run": n_steps,
        "machine": f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}, "
        f"{_cores()} cores",
        "targets": TARGETS,
    }
    report["table"] = _table(report)
    return report


def run_tune_bench(
    fmu_dir: Path, iterations: int = 50, naive_evaluations: int = 20, stepper: str | None = None
) -> dict:
    """The paper's budget through `orchestrator tune` (all cores) and the naive way beside it.

    With iterations < 50 the tune's wall time is scaled to 50 iterations (an overestimate: later
    iterations prune more)."""
    import os
    import tempfile

    from orchestrator.tune import Progress, TuneSettings, objective_spec, read_checkpoint, run_tune

    workers = len(os.sched_getaffinity(0))
    settings = TuneSettings(workers=workers, iterations=iterations)
    with tempfile.TemporaryDirectory(prefix="cstr_bench_tune_") as tmp:
        started = time.perf_counter()
        result = run_tune(
            settings, Path(tmp) / "tune", fmu_dir=fmu_dir, progress=Progress(settings, io.StringIO()), stepper=stepper
        )
        total = time.perf_counter() - started
        flat = [e for iteration in read_checkpoint(Path(tmp) / "tune")["evaluations"] for e in iteration]
    scale = 50 / iterations
    tune_s = result.wall_time_s * scale
    spec = objective_spec(settings, fmu_dir)
    sample = flat[:: max(1, len(flat) // naive_evaluations)][:naive_evaluations]  # designs from the whole tune
    naive = []
    for evaluation in sample:
        started = time.perf_counter()
        naive_evaluate(spec, evaluation["theta"])
        naive.append(time.perf_counter() - started)
    naive_s = statistics.mean(naive) * settings.population * 50
    return {
        "tune_paper_budget_s": tune_s,
        "tune_evaluations_per_s": settings.population * 50 / tune_s,
        "tune_total_s": total * scale,
        "tune_workers": workers,
        "tune_iterations_measured": iterations,
        "tune_naive_paper_budget_s": naive_s,
        "tune_naive_s_per_evaluation": statistics.mean(naive),
        "tune_speedup_vs_naive": naive_s / tune_s,
        "tune_runs_pruned": result.pruning.runs_pruned,
        "tune_best_J": result.fun,
    }


def run_native_bench(fmu_dir: Path, native_dir: Path, campaign_runs: int = 500, stepper: str | None = None) -> dict:
    """The paper's tune budget (30 x 50, all cores) and a campaign of `campaign_runs` HGO-FL runs
    (20 s at step 0.001, 2 workers) on the native FMUs with the compiled stepping core, and how
    far their results are from the pythonfmu FMUs' (the same seeded tune; the same first runs)."""
    import os
    import tempfile

    from analysis.metrics import METRIC_NAMES
    from orchestrator.campaign import CampaignSettings, run_campaign
    from orchestrator.controllers import DEFAULT_CONTROLLERS
    from orchestrator.tune import Progress, TuneSettings, run_tune

    workers = len(os.sched_getaffinity(0))
    settings = TuneSettings(workers=workers)
    with tempfile.TemporaryDirectory(prefix="cstr_bench_native_") as tmp:
        native = run_tune(
            settings,
            Path(tmp) / "native",
            fmu_dir=native_dir,
            progress=Progress(settings, io.StringIO()),
            stepper=stepper,
        )
        python = run_tune(
            settings, Path(tmp) / "python", fmu_dir=fmu_dir, progress=Progress(settings, io.StringIO()), stepper=stepper
        )
        campaign = CampaignSettings(runs=campaign_runs, controllers=DEFAULT_CONTROLLERS[:1])
        started = time.perf_counter()
        run_campaign(
            campaign, Path(tmp) / "c_native", fmu_dir=native_dir, workers=2, stream=io.StringIO(), stepper=stepper
        )
        rate = campaign_runs / (time.perf_counter() - started)
        few = replace(campaign, runs=10)
        summaries = [
            run_campaign(few, Path(tmp) / f"c_{kind}", fmu_dir=folder, workers=2, stream=io.StringIO(), stepper=stepper)
            for kind, folder in (("native_few", native_dir), ("python_few", fmu_dir))
        ]
    name = DEFAULT_CONTROLLERS[0].name
    native_metrics, python_metrics = (s["controllers"][name]["metrics"] for s in summaries)
    differences = [
        abs(native_metrics[m]["mean"] - python_metrics[m]["mean"]) / max(abs(python_metrics[m]["mean"]), 1e-300)
        for m in METRIC_NAMES
        if m in python_metrics
    ]
    return {
        "native_tune_paper_budget_s": native.wall_time_s,
        "native_tune_same_design": native.best == python.best,
        "native_tune_J_relative_difference": abs(native.fun - python.fun) / python.fun,
        "native_campaign_runs_per_s_2": rate,
        "native_campaign_runs": campaign_runs,
        "native_campaign_metrics_max_relative_difference": max(differences),
    }


def run_overhead_bench(
    native_dir: Path,
    repeats: int = 3,
    campaign_runs: int = 500,
    long: bool = False,
    wolves: int = 30,
    iterations: int = 50,
    stepper: str | None = None,
) -> dict:
    """What surrounds the steps (issue 29), on the native FMUs with 2 workers, each figure beside
    the pure stepping time of the same runs (the compiled core's, read from the runs' records),
    medians of `repeats` interleaved rounds: the tune of `wolves` x `iterations` (the paper's 30 x
    50) through run_tune and through the whole `orchestrator tune` command, a campaign of
    `campaign_runs` through run_campaign, and with `long` a campaign of 10,000 runs once.
    run_overhead_ratio_*: a run's wall time in its worker over its stepping time."""
    import subprocess
    import sys
    import tempfile

    from orchestrator.tune import Progress, TuneSettings, read_checkpoint, run_tune

    settings = TuneSettings(workers=2, population=wolves, iterations=iterations)
    budget = ["--wolves", str(wolves), "--iterations", str(iterations), "--workers", "2"]
    samples: dict[str, list[float]] = {}

    def add(**figures: float) -> None:
        for name, value in figures.items():
            samples.setdefault(name, []).append(value)

    with tempfile.TemporaryDirectory(prefix="cstr_bench_overhead_") as tmp:
        for k in range(repeats):
            out = Path(tmp) / f"tune{k}"
            progress = Progress(settings, io.StringIO())
            tuned = run_tune(settings, out, fmu_dir=native_dir, progress=progress, figures=False, stepper=stepper)
            wall, stepping = _tune_costs(read_checkpoint(out))
            add(tune_s=tuned.wall_time_s, tune_stepping_s=stepping / 2, tune_run_ratio=wall / stepping)
            command = [sys.executable, "-m", "orchestrator.cli", "tune", "--fmu-dir", str(native_dir), *budget]
            command += ["--no-figures", "--out", str(Path(tmp) / f"cli{k}")] + (
                ["--stepper", stepper] if stepper else []
            )
            started = time.perf_counter()
            subprocess.run(command, check=True, capture_output=True)
            add(
                cli_s=time.perf_counter() - started,
                cli_stepping_s=_tune_costs(read_checkpoint(Path(tmp) / f"cli{k}"))[1] / 2,
            )
            rate, stepping_rate, ratio = _campaign_costs(native_dir, Path(tmp) / f"campaign{k}", campaign_runs, stepper)
            add(campaign_rate=rate, campaign_stepping_rate=stepping_rate, campaign_run_ratio=ratio)
        if long:
            started = time.perf_counter()
            _, stepping_rate, _ = _campaign_costs(native_dir, Path(tmp) / "campaign_long", 10_000, stepper)
            add(long_s=time.perf_counter() - started, long_stepping_s=10_000 / stepping_rate)
    median = {name: statistics.median(values) for name, values in samples.items()}
    report = {
        "native_tune_paper_budget_s": median["tune_s"],
        "native_tune_stepping_s": median["tune_stepping_s"],
        "cli_tune_paper_budget_s": median["cli_s"],
        "cli_tune_stepping_s": median["cli_stepping_s"],
        "native_campaign_runs_per_s_2": median["campaign_rate"],
        "native_campaign_stepping_runs_per_s_2": median["campaign_stepping_rate"],
        "native_campaign_runs": campaign_runs,
        "run_overhead_ratio_tune": median["tune_run_ratio"],
        "run_overhead_ratio_campaign": median["campaign_run_ratio"],
        "overhead_repeats": repeats,
        "overhead_tune_budget": f"{wolves} x {iterations}",
    }
    if long:
        report |= {
            "native_campaign_10000_s": median["long_s"],
            "native_campaign_10000_stepping_s": median["long_stepping_s"],
        }
    return report


def _tune_costs(checkpoint: dict) -> tuple[float, float]:
    """The wall and the stepping seconds of a tune's runs, summed over its journal."""
    flat = [e for iteration in checkpoint["evaluations"] for e in iteration]
    return sum(e["wall_time_s"] for e in flat), sum(e.get("stepping_time_s", 0.0) for e in flat)


def _campaign_costs(native_dir: Path, out: Path, runs: int, stepper: str | None) -> tuple[float, float, float]:
    """A campaign of `runs` HGO-FL runs (20 s at step 0.001) on 2 workers through run_campaign: its
    runs per second, the rate its stepping alone would allow on 2 workers, and a run's wall time
    in its worker over its stepping time (from runs.csv)."""
    import csv

    from orchestrator.campaign import CampaignSettings, run_campaign
    from orchestrator.controllers import DEFAULT_CONTROLLERS

    settings = CampaignSettings(runs=runs, controllers=DEFAULT_CONTROLLERS[:1])
    started = time.perf_counter()
    run_campaign(settings, out, fmu_dir=native_dir, workers=2, stream=io.StringIO(), stepper=stepper)
    rate = runs / (time.perf_counter() - started)
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    wall, stepping = (sum(float(row[key]) for row in rows) for key in ("wall_time_s", "stepping_time_s"))
    return rate, 2 * runs / stepping, wall / stepping


def naive_evaluate(spec, theta) -> float:
    """J of one design the naive way: extract and instantiate the four FMUs afresh with fmpy's
    high-level API, step them Gauss-Seidel with its list-based getReal/setReal calls, free them;
    no pruning. The baseline `orchestrator tune` is measured against."""
    import shutil
    import tempfile

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from orchestrator.objective import TERMS, cost_terms

    system = spec.system.with_parameters(
        {**spec.fixed, **{spec.gains[n]: v for n, v in zip(spec.gains, theta, strict=True)}}
    )
    experiment = spec.experiment
    tmp = tempfile.mkdtemp(prefix="cstr_naive_")
    fmus, names = {}, {}
    try:
        for name, path in system.components.items():
            md = read_model_description(str(path))
            fmu = FMU2Slave(
                guid=md.guid,
                unzipDirectory=extract(str(path), unzipdir=f"{tmp}/{name}"),
                modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName=name,
            )
            fmu.instantiate()
            fmu.setupExperiment(startTime=experiment.start)
            refs = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
            for key, value in system.parameters.get(name, {}).items():
                vr, kind = refs[key]
                getattr(fmu, f"set{kind}")([vr], [value])
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            fmus[name], names[name] = fmu, refs
        order = ["signals", "controller", "plant", "observer"]
        outputs = {
            "signals": ["yr", "dyr", "d"],
            "controller": ["u"],
            "plant": ["y", "x1", "x2"],
            "observer": ["xhat1", "xhat2"],
        }
        values = {f"{c}.{o}": fmus[c].getReal([names[c][o][0]])[0] for c in order for o in outputs[c]}

        def exchange(c):
            for connection in system.connections:
                if connection.dst == c:
                    fmus[c].setReal([names[c][connection.input][0]], [values[f"{connection.src}.{connection.output}"]])

        def read(c):
            for o, value in zip(outputs[c], fmus[c].getReal([names[c][o][0] for o in outputs[c]]), strict=True):
                values[f"{c}.{o}"] = value

        for c in order:  # consistent initial outputs, as the master does
            exchange(c)
            read(c)
        rows = [[experiment.start, *values.values()]]
        for k in range(experiment.n_steps):
            t = experiment.start + k * experiment.step
            for c in order:
                exchange(c)
                fmus[c].doStep(t, experiment.step)
                read(c)
            if (k + 1) % experiment.record_every == 0:
                rows.append([t + experiment.step, *values.values()])
        samples = np.array(rows).view([(n, float) for n in ["time", *values]]).reshape(len(rows))
        terms = cost_terms(samples, system.roles)
        return sum(spec.weights.get(term, 0.0) * terms[term] for term in TERMS)
    finally:
        for fmu in fmus.values():
            fmu.terminate()
            fmu.fmi2FreeInstance(fmu.component)
        shutil.rmtree(tmp, ignore_errors=True)


def run_campaign_bench(fmu_dir: Path, runs: int = 30, stepper: str | None = None) -> dict:
    """Campaign throughput (runs/s, start-up included) of `runs` HGO-FL runs at step 0.001 on 1
    and 2 local workers and on a local Dask cluster of 2 single-threaded worker processes."""
    import tempfile

    from distributed import LocalCluster

    from orchestrator.campaign import CampaignSettings, run_campaign
    from orchestrator.controllers import DEFAULT_CONTROLLERS

    settings = CampaignSettings(runs=runs, controllers=DEFAULT_CONTROLLERS[:1])
    rates: dict[int | str, float] = {}
    with tempfile.TemporaryDirectory(prefix="cstr_bench_campaign_") as tmp:
        for workers in (1, 2):
            started = time.perf_counter()
            run_campaign(
                settings,
                Path(tmp) / f"w{workers}",
                fmu_dir=fmu_dir,
                workers=workers,
                stream=io.StringIO(),
                stepper=stepper,
            )
            rates[workers] = runs / (time.perf_counter() - started)
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            started = time.perf_counter()
            run_campaign(
                replace(settings, batch=2),
                Path(tmp) / "dask",
                fmu_dir=fmu_dir,
                scheduler=cluster.scheduler_address,
                stream=io.StringIO(),
                stepper=stepper,
            )
            rates["dask"] = runs / (time.perf_counter() - started)
    return {
        "campaign_runs_per_s_1": rates[1],
        "campaign_runs_per_s_2": rates[2],
        "campaign_dask_runs_per_s": rates["dask"],
        "campaign_parallel_efficiency": rates[2] / (2 * rates[1]),
        "campaign_dask_over_pool": rates["dask"] / rates[2],
        "campaign_runs": runs,
    }


def run_optimizer_bench(
    native_dir: Path | None = None, seeds: int = 21, tune_seeds: int = 5, stepper: str | None = None
) -> dict:
    """Our GWO methods against mealpy's and niapy's GWO, equal budgets: median best on the shifted
    functions in 4 and 10 dimensions (`seeds` seeds, paired Wilcoxon p-values), and, with the
    native FMUs in `native_dir`, the median J of the paper's tune (30 x 50) over `tune_seeds` seeds:
    `orchestrator tune` with each of our methods against the libraries driving the same objective.

    mealpy and niapy come with the test extras; without them the rows are skipped with a note
    naming the install command."""
    import importlib

    from tuning.benchmarks import LIBRARIES, compare_gwo

    missing = []
    for name in LIBRARIES:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if missing:
        note = f"bench: GWO comparison skipped: {' and '.join(missing)} not installed (pip install -e '.[test]')"
        return {"gwo_comparison_skipped": note}

    report = compare_gwo(seeds=seeds)
    runners = [*report["methods"], *LIBRARIES]
    rows = {
        f"{name} {dim}d": {who: entry[who] for who in runners}
        | {"wilcoxon_p": entry["wilcoxon_p"], "at_least_as_good": entry["at_least_as_good"]}
        for dim, cells in report["cells"].items()
        for name, entry in cells.items()
    }
    result = {
        "gwo_comparison": rows,
        "gwo_comparison_settings": {k: report[k] for k in ("dims", "population", "iterations", "evaluations")}
        | {"seeds": len(report["seeds"]), "methods": report["methods"]},
    }
    if native_dir is not None:
        result.update(run_tune_comparison(native_dir, report["methods"], tune_seeds, stepper))
    return result


def run_tune_comparison(native_dir: Path, methods: list[str], seeds: int = 5, stepper: str | None = None) -> dict:
    """Median J of the paper's tune (30 x 50, all cores) with each of our `methods` and of mealpy's
    and niapy's GWO on the same objective (the same FMUs, step and weights; serial, unpruned),
    seeds 0..seeds-1, on the native FMUs."""
    import tempfile

    from orchestrator.objective import Objective
    from orchestrator.tune import Progress, TuneSettings, objective_spec, run_tune
    from tuning.benchmarks import LIBRARIES, paired_wilcoxon

    runs: dict[str, list[float]] = {who: [] for who in [*methods, *LIBRARIES]}
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="cstr_bench_compare_") as tmp:
        for seed in range(seeds):
            for method in methods:
                settings = TuneSettings(optimizer=method, seed=seed, workers=_cores())
                out = Path(tmp) / f"{method}_{seed}"
                tuned = run_tune(
                    settings, out, fmu_dir=native_dir, progress=Progress(settings, io.StringIO()), stepper=stepper
                )
                runs[method].append(tuned.fun)
            settings = TuneSettings(seed=seed)
            with Objective(objective_spec(settings, native_dir, stepper)) as objective:
                bounds = list(settings.bounds.values())
                for name, run in LIBRARIES.items():
                    budget = (settings.population, settings.iterations, seed)
                    runs[name].append(run(lambda theta: objective.evaluate(theta).J, bounds, *budget)[0])
    return {
        "tune_comparison": {who: statistics.median(values) for who, values in runs.items()},
        "tune_comparison_runs": runs,
        "tune_comparison_wilcoxon_p": {
            m: {lib: paired_wilcoxon(runs[m], runs[lib]) for lib in LIBRARIES} for m in methods
        },
        "tune_comparison_seeds": seeds,
        "tune_comparison_default": TuneSettings().optimizer,
        "tune_comparison_s": time.perf_counter() - started,
    }


def run_certificate_bench() -> dict:
    """The robust-stability certificate of Table 2's design, on one core: the proof (tuning.proof,
    the default) beside the search-based certificate (method "search"), each timed once."""
    from fmus.components.problem import TABLE2
    from tuning.robust import certify_design

    started = time.perf_counter()
    proof = certify_design("fl", TABLE2)
    proof_s = time.perf_counter() - started
    started = time.perf_counter()
    search = certify_design("fl", TABLE2, method="search")
    return {
        "certificate_proof_s": proof_s,
        "certificate_search_s": time.perf_counter() - started,
        "certificate_proof_verdict": proof.to_dict()["verdict"],
        "certificate_proof_margin": proof.to_dict()["margin"],
        "certificate_proof_boxes": proof.to_dict()["n_boxes"],
        "certificate_search_robust": search.robust,
    }


def _cores() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def extra_table(r: dict) -> str:
    """Lines for the tuning and optimizer rows, when measured."""
    return "\n".join([*_run_lines(r), *_overhead_lines(r), *_comparison_lines(r)])


def _run_lines(r: dict) -> list[str]:
    """The tune's, the campaign's and the native FMUs' rows."""
    lines = []
    if "tune_paper_budget_s" in r:
        lines += [
            f"  paper's tune budget (30 x 50, {r['tune_workers']} workers)  {r['tune_paper_budget_s']:.1f} s "
            f"({r['tune_evaluations_per_s']:.1f} evaluations/s; target < {TARGETS['tune_paper_budget_s']:g} s)"
            + (
                ""
                if r["tune_iterations_measured"] == 50
                else f", scaled from {r['tune_iterations_measured']} iterations"
            ),
            f"  naive way (fresh load per evaluation, serial)  {r['tune_naive_paper_budget_s']:.0f} s "
            f"({r['tune_naive_s_per_evaluation'] * 1e3:.0f} ms per evaluation)",
            f"  tune speed-up over the naive way  {r['tune_speedup_vs_naive']:.1f}x "
            f"(target >= {TARGETS['tune_speedup_vs_naive']:g})",
        ]
    if "campaign_runs_per_s_1" in r:
        lines += [
            f"  campaign, {r['campaign_runs']} runs at step 0.001: {r['campaign_runs_per_s_1']:.2f} runs/s on 1 "
            f"worker, {r['campaign_runs_per_s_2']:.2f} on 2 (efficiency {r['campaign_parallel_efficiency']:.2f}, "
            f"target >= {TARGETS['campaign_parallel_efficiency']}), {r['campaign_dask_runs_per_s']:.2f} on a "
            f"local Dask cluster ({r['campaign_dask_over_pool']:.2f} of the pool, target >= "
            f"{TARGETS['campaign_dask_over_pool']})"
        ]
    if "native_tune_same_design" in r:
        lines += [
            f"  native FMUs, compiled core: the paper's tune budget  {r['native_tune_paper_budget_s']:.1f} s "
            f"(target < {TARGETS['native_tune_paper_budget_s']:g} s); the pythonfmu tune's design: "
            f"{'the same' if r['native_tune_same_design'] else 'another'}, J within "
            f"{r['native_tune_J_relative_difference']:.1e}",
            f"  native FMUs, compiled core: campaign of {r['native_campaign_runs']} runs on 2 workers  "
            f"{r['native_campaign_runs_per_s_2']:.1f} runs/s (target >= {TARGETS['native_campaign_runs_per_s_2']:g}); "
            f"metrics within {r['native_campaign_metrics_max_relative_difference']:.1e} of the pythonfmu runs",
        ]
    return lines


def _overhead_lines(r: dict) -> list[str]:
    """The overhead rows (issue 29's figures beside their stepping) and the certificate's."""
    lines = []
    if "run_overhead_ratio_tune" in r:
        lines += [
            f"  overhead (native FMUs, 2 workers, medians of {r['overhead_repeats']} rounds), each beside the "
            f"stepping of the same runs:",
            f"    tune {r['overhead_tune_budget']}  {r['native_tune_paper_budget_s']:.2f} s (stepping "
            f"{r['native_tune_stepping_s']:.2f} s; target < {TARGETS['native_tune_paper_budget_s']:g} s); through the "
            f"CLI {r['cli_tune_paper_budget_s']:.2f} s (stepping {r['cli_tune_stepping_s']:.2f} s; target < "
            f"{TARGETS['cli_tune_paper_budget_s']:g} s)",
            f"    campaign of {r['native_campaign_runs']} runs  {r['native_campaign_runs_per_s_2']:.1f} runs/s "
            f"(stepping alone {r['native_campaign_stepping_runs_per_s_2']:.1f}; target >= "
            f"{TARGETS['native_campaign_runs_per_s_2']:g})"
            + (
                f"; 10,000 runs {r['native_campaign_10000_s']:.0f} s (stepping "
                f"{r['native_campaign_10000_stepping_s']:.0f} s; target < {TARGETS['native_campaign_10000_s']:g} s)"
                if "native_campaign_10000_s" in r
                else ""
            ),
            f"    a run's wall / its stepping: tune {r['run_overhead_ratio_tune']:.2f}, campaign "
            f"{r['run_overhead_ratio_campaign']:.2f} (target <= {TARGETS['run_overhead_ratio']:g})",
        ]
    if "certificate_proof_s" in r:
        lines.append(
            f"  Table 2's certificate: proof {r['certificate_proof_s']:.1f} s ({r['certificate_proof_verdict']}, "
            f"{r['certificate_proof_boxes']} sub-boxes, margin {r['certificate_proof_margin']:.3g}; target <= "
            f"{TARGETS['certificate_proof_s']:g} s), search {r['certificate_search_s']:.1f} s (not rigorous)"
        )
    return lines


def _comparison_lines(r: dict) -> list[str]:
    """The long rows and the optimizer comparisons: fronts, multi-fidelity, GWO against libraries."""
    lines = []
    if "front_comparison" in r:
        front = r["front_comparison"]
        medians, p = front["median"], front["wilcoxon_p_against_last"]
        first, last = next(iter(medians)), list(medians)[-1]
        lines.append(
            f"  the paper's front (itae, effort, peak |u|; 30 x 50), median hypervolume over "
            f"{len(front['hypervolume'][last])} seeds: "
            + ", ".join(
                f"{m} {v:.6g}" + (f" (paired Wilcoxon p {p[m]:.2g})" if m in p else "") for m, v in medians.items()
            )
            + f"; {first} at least {last}'s median: {'yes' if medians[first] >= medians[last] else 'NO'}"
        )
    if "fidelity_tunes" in r:
        lines.append(
            f"  EHGO-FL tune with fidelity 0.02-0.005-0.002 against step 0.002: J at step 0.001 "
            f"{r['fidelity_J_relative_difference']:+.2%}, cost {r['fidelity_cost_share_steps']:.2f} of its steps, "
            f"{r['fidelity_cost_share_wall']:.2f} of its evaluations' wall time (goal: within 1 % at <= 1/3)"
        )
    if "fidelity_horizon_J_relative_difference" in r:
        lines.append(
            f"  EHGO-FL tune scoring 3 s then 20 s (step 0.002, a tenth promoted) against step 0.002: J at step "
            f"0.001 {r['fidelity_horizon_J_relative_difference']:+.2%}, cost "
            f"{r['fidelity_horizon_cost_share_steps']:.2f} of its steps, {r['fidelity_horizon_cost_share_wall']:.2f} "
            f"of its evaluations' wall time"
        )
    if "gwo_comparison_skipped" in r:
        lines.append("  " + r["gwo_comparison_skipped"])
    if "gwo_comparison" in r:
        settings = r["gwo_comparison_settings"]
        ours = settings["methods"]
        lines.append(
            f"  GWO median best on shifted functions, {settings['evaluations']} evaluations, {settings['seeds']} "
            f"seeds ({' / '.join(ours)} / mealpy OriginalGWO / niapy; Wilcoxon p of {ours[-1]} vs each):"
        )
        for name, row in r["gwo_comparison"].items():
            medians = " / ".join(f"{row[who]:.4g}" for who in [*ours, "mealpy", "niapy"])
            p = row["wilcoxon_p"][ours[-1]]
            verdict = "at least as good as both" if all(row["at_least_as_good"][ours[-1]].values()) else "NOT"
            lines.append(f"    {name:<14} {medians}  (p {p['mealpy']:.2g}, {p['niapy']:.2g}; {ours[-1]} {verdict})")
    if "tune_comparison" in r:
        medians = r["tune_comparison"]
        lines.append(
            f"  the paper's tune (30 x 50, native FMUs), median J over {r['tune_comparison_seeds']} seeds: "
            + ", ".join(f"{who} {value:.8g}" for who, value in medians.items())
        )
        default = r["tune_comparison_default"]
        if default in medians:
            low = medians[default] <= min(medians["mealpy"], medians["niapy"])
            lines.append(f"    the default ({default}) at least as low as both libraries: {'yes' if low else 'NO'}")
    return lines


def _table(r: dict) -> str:
    rows = [
        ("co-simulation, 4 FMUs (master, Python loop)", f"{r['cosim_us_per_step']:.1f} us/step"),
        ("FMI-call floor (bare calls)", f"{r['floor_us_per_step']:.1f} us/step"),
        ("monolithic pure-Python RK4", f"{r['monolithic_us_per_step']:.1f} us/step"),
        ("master / floor", f"{r['master_over_floor']:.3f} (target <= {TARGETS['master_over_floor']})"),
        (
            "co-simulation / monolithic",
            f"{r['cosim_over_monolithic']:.2f} (target <= {TARGETS['cosim_over_monolithic']})",
        ),
        *(
            [
                ("the same, compiled stepping core", f"{r['compiled_pythonfmu_us_per_step']:.1f} us/step"),
                ("Python loop / compiled core", f"{r['python_loop_over_compiled']:.3f} (target > 1)"),
            ]
            if "python_loop_over_compiled" in r
            else [("compiled stepping core", "not built")]
        ),
        ("fresh load of 4 FMUs per run", f"{r['fresh_load_ms']:.2f} ms"),
        ("reset + parameters per run", f"{r['reset_ms']:.3f} ms"),
        ("fresh / reset", f"{r['fresh_over_reset']:.0f}x"),
        ("native FMUs: co-simulation (master)", f"{r['native_cosim_us_per_step']:.1f} us/step"),
        ("native FMUs: FMI-call floor", f"{r['native_floor_us_per_step']:.1f} us/step"),
        (
            "native FMUs: fresh load / reset / state restore",
            f"{r['native_fresh_load_ms']:.2f} ms / {r['native_reset_ms']:.3f} ms / {r['native_restore_ms']:.3f} ms "
            f"(targets <= {TARGETS['native_fresh_load_ms']:g} ms, <= {TARGETS['native_reset_ms']:g} ms)",
        ),
        (
            "native speed-up (pythonfmu / native co-sim)",
            f"{r['native_speedup']:.1f}x (target >= {TARGETS['native_speedup']:g})",
        ),
        *(
            [
                ("native FMUs: compiled stepping core", f"{r['compiled_cosim_us_per_step']:.2f} us/step"),
                (
                    "monolithic RK4 / native compiled co-sim",
                    f"{r['monolithic_over_compiled_native']:.1f}x "
                    f"(target >= {TARGETS['monolithic_over_compiled_native']:g})",
                ),
            ]
            if "compiled_cosim_us_per_step" in r
            else []
        ),
    ]
    width = max(len(name) for name, _ in rows)
    lines = [
        f"orchestrator bench: medians of {r['repeats']} interleaved runs of {r['steps_per_run']} steps "
        f"(step 0.001) on {r['machine']}"
    ]
    lines += [f"  {name:<{width}}  {value}" for name, value in rows]
    return "\n".join(lines)


HORIZON_TUNE = "fidelity 3 s -> 20 s at 0.002"  # a shorter horizon first: the EHGO's observer substeps at any step


def run_fidelity_bench(native_dir: Path, seed: int = 0, stepper: str | None = None) -> dict:
    """Issue 28's multi-fidelity done-when: the EHGO-FL tune (30 x 50, serial, native FMUs) at its
    tuning step 0.002 against the same tune scoring at 0.02 -> 0.005 -> 0.002 (a quarter promoted
    each time) and against one scoring 3 s of the horizon first, at step 0.002, then the best tenth
    over the whole 20 s (HORIZON_TUNE): the best design's J at step 0.001 and the cost
    (communication steps and the evaluations' wall time) of each."""
    import tempfile

    from orchestrator.tune import Progress, TuneSettings, run_tune

    tunes: dict[str, dict[str, Any]] = {
        "step 0.002": {},
        "fidelity 0.02-0.005-0.002": {"fidelity": (0.02, 0.005, 0.002), "promote": 0.25},
        HORIZON_TUNE: {"fidelity": (0.002, 0.002), "fidelity_stops": (3.0, 20.0), "promote": 0.1},
    }
    rows = {}
    with tempfile.TemporaryDirectory(prefix="cstr_bench_fidelity_") as tmp:
        for label, changes in tunes.items():
            settings = TuneSettings(controller="ehgo", seed=seed, workers=1, **changes)
            out = Path(tmp) / label.replace(" ", "_")
            tuned = run_tune(
                settings, out, fmu_dir=native_dir, progress=Progress(settings, io.StringIO()), figures=False,
                stepper=stepper,
            )  # fmt: skip
            flat = [json.loads(line)["evaluations"] for line in (out / "iterations.jsonl").read_text().splitlines()]
            runs = [e for iteration in flat for e in iteration]
            stages = [s for e in runs for s in e.get("stages", [[settings.step, e["J"], e["simulated_s"], 0.0]])]
            rows[label] = {
                "J_at_0.001": tuned.fine_step.J if tuned.fine_step else math.nan,
                "steps": sum(round(s[2] / s[0]) for s in stages),
                "evaluation_wall_s": sum(e["wall_time_s"] for e in runs),
                "wall_time_s": tuned.wall_time_s,
            }
    base, fid, horizon = rows["step 0.002"], rows["fidelity 0.02-0.005-0.002"], rows[HORIZON_TUNE]
    return {
        "fidelity_tunes": rows,
        "fidelity_J_relative_difference": fid["J_at_0.001"] / base["J_at_0.001"] - 1.0,
        "fidelity_cost_share_steps": fid["steps"] / base["steps"],
        "fidelity_cost_share_wall": fid["evaluation_wall_s"] / base["evaluation_wall_s"],
        "fidelity_horizon_J_relative_difference": horizon["J_at_0.001"] / base["J_at_0.001"] - 1.0,
        "fidelity_horizon_cost_share_steps": horizon["steps"] / base["steps"],
        "fidelity_horizon_cost_share_wall": horizon["evaluation_wall_s"] / base["evaluation_wall_s"],
    }


def run_front_bench(native_dir: Path, seeds: int = 5) -> dict:
    """Issue 28's front done-when: MOGWO-CD's (the default) and MOGWO's hypervolume against
    NSGA-II's on the paper's problem (three objectives itae, effort, peak_abs_u; 30 x 50 each,
    serial, native FMUs), seeds 0..seeds-1, paired (one reference point per seed), with each one's
    paired Wilcoxon p against NSGA-II."""
    from orchestrator.front import compare_methods
    from orchestrator.tune import TuneSettings

    started = time.perf_counter()
    settings = TuneSettings(objectives=("itae", "effort", "peak_abs_u"))
    report = compare_methods(settings, native_dir, range(seeds))
    return {"front_comparison": report, "front_comparison_s": time.perf_counter() - started}
