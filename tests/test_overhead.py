"""Issue 29: what surrounds a run's steps. The tune's fast paths give the history the plain paths
give, and `orchestrator bench` sets each overhead figure beside the stepping of the same runs."""

from __future__ import annotations

import csv
import io
from dataclasses import replace

import numpy as np
import pytest

from orchestrator import objective
from orchestrator.tune import Progress, TuneSettings, read_checkpoint, run_tune

SMALL = {"population": 6, "iterations": 2, "workers": 1, "stop": 5.0}


def _plain_cost_terms(samples, roles):
    """J's three integrals as numpy.trapezoid computes them, one integrand at a time."""
    t = samples["time"]
    if len(t) < 2:
        return dict.fromkeys(objective.TERMS, 0.0)
    distance = objective.estimation_distance(samples, roles)
    return {
        "itae": float(np.trapezoid(t * np.abs(samples[roles.reference] - samples[roles.output]), t)),
        "estimation": 0.0 if distance is None else float(np.trapezoid(distance, t)),
        "effort": float(np.trapezoid(samples[roles.input] ** 2, t)),
    }


def _small_tune(native_dir, out) -> None:
    """A 6 x 2 tune of 5 s runs on one worker, no figures (pruning happens in its second iteration)."""
    settings = TuneSettings(**SMALL)
    run_tune(settings, out, fmu_dir=native_dir, progress=Progress(settings, io.StringIO()), figures=False)


def _history(out) -> tuple[list, list]:
    """A tune's evaluations without their timings, and its evaluations.csv without wall_time_s."""
    journal = [
        {k: v for k, v in e.items() if k not in ("wall_time_s", "stepping_time_s")}
        for iteration in read_checkpoint(out)["evaluations"]
        for e in iteration
    ]
    with open(out / "evaluations.csv", newline="") as f:
        rows = [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(f)]
    return journal, rows


@pytest.fixture(scope="module")
def fast_tune(native_dir, tmp_path_factory):
    """A small tune on the native FMUs with the fast paths, once for this file."""
    out = tmp_path_factory.mktemp("overhead") / "fast"
    _small_tune(native_dir, out)
    return out


def test_the_tunes_history_with_the_one_array_integrals_is_the_plain_trapezoids(
    native_dir, fast_tune, tmp_path, monkeypatch
):
    """The objective's integrals in one array operation (pruning looks and final J) give the
    history numpy.trapezoid per integrand gives, to the bit: the same pruned runs, the same J."""
    monkeypatch.setattr(objective, "cost_terms", _plain_cost_terms)
    _small_tune(native_dir, tmp_path / "plain")
    fast, plain = _history(fast_tune), _history(tmp_path / "plain")
    assert fast == plain
    assert any(e["status"] == "pruned" for e in fast[0])  # the pruning looks were compared too


def test_the_tunes_history_with_the_compiled_initialization_is_the_python_ones(native_dir, fast_tune, tmp_path):
    """Initialization's reading and exchange of values in the compiled core (with its stepping)
    give the history the Python calls give (with the Python loop), to the bit."""
    settings = TuneSettings(**SMALL)
    progress = Progress(settings, io.StringIO())
    run_tune(settings, tmp_path / "python", fmu_dir=native_dir, progress=progress, figures=False, stepper="python")
    assert _history(fast_tune) == _history(tmp_path / "python")


def test_the_compiled_initialization_makes_the_python_calls_and_refuses_as_they_do(native_dir):
    """The same values after initialization either way, and the same failure where an FMU refuses
    the first reading of its outputs or its initial exchange (an unknown value reference)."""
    from orchestrator.cosim.master import CoSimulation
    from orchestrator.systems import builtin_system

    system = builtin_system("fl", fmu_dir=native_dir)
    with CoSimulation(system) as cosim:
        settings = cosim.check_parameters(system.parameters)
        values = []
        for compiled in (False, True, False):
            assert cosim.initialize(settings, system.experiment, compiled) is None
            values.append(cosim.plan.values.tobytes())
        assert values[0] == values[1] == values[2] and any(cosim.plan.values)
        for array, words in ((cosim.plan.out_vr, "initial fmi2GetReal failed"), (cosim.plan.in_vr, "initial exchange")):
            kept, failures = int(array[-1]), []
            for compiled in (False, True):
                array[-1] = 9999  # the last component's: the others read and exchange first
                failures.append(cosim.initialize(settings, system.experiment, compiled))
                array[-1] = kept
            assert failures[0] == failures[1] and words in failures[0].message, failures
            assert "valueReference 9999" in failures[0].message or "status Error" in failures[0].message


def test_every_evaluation_records_its_stepping_beside_its_wall_time(fast_tune):
    """The journal sets each run's stepping (the compiled core's steps, the pruning looks left
    out) beside its wall time: what the bench's run_overhead_ratio_tune divides."""
    flat = [e for iteration in read_checkpoint(fast_tune)["evaluations"] for e in iteration]
    assert all(0 < e["stepping_time_s"] < e["wall_time_s"] for e in flat)


@pytest.fixture(scope="module")
def overhead(native_dir):
    from orchestrator.bench import run_overhead_bench

    return run_overhead_bench(native_dir, repeats=1, campaign_runs=4, wolves=4, iterations=1)


def test_the_bench_sets_each_overhead_figure_beside_the_stepping_of_the_same_runs(overhead):
    from orchestrator.bench import TARGETS, extra_table

    r = overhead
    assert 0 < r["native_tune_stepping_s"] < r["native_tune_paper_budget_s"]
    assert 0 < r["cli_tune_stepping_s"] < r["cli_tune_paper_budget_s"]
    assert 0 < r["native_campaign_runs_per_s_2"] < r["native_campaign_stepping_runs_per_s_2"]
    assert r["run_overhead_ratio_tune"] > 1 and r["run_overhead_ratio_campaign"] > 1
    assert "native_campaign_10000_s" not in r  # the bench's long mode only
    assert (TARGETS["native_tune_paper_budget_s"], TARGETS["run_overhead_ratio"]) == (2.0, 1.3)
    table = extra_table(r)
    assert "tune 4 x 1" in table and "a run's wall / its stepping" in table and "target <= 1.3" in table


def test_the_compiled_integrals_are_numpys_to_the_bit():
    """J's integrals in the compiled core (the pruning looks' and the final J's) equal
    numpy.trapezoid per integrand on recordings of every length numpy's pairwise summation
    treats apart (under 8, up to 128, halves above; 8192 is numpy's buffer), with 0 to 3
    estimate pairs, values of mixed magnitudes and uneven time steps."""
    from fmus.components.problem import Roles
    from orchestrator.cosim.instances import compiled_core

    rng = np.random.default_rng(29)
    names = ["time", "y", "r", "u", "x1", "h1", "x2", "h2", "x3", "h3"]
    dtype = np.dtype([(n, np.float64) for n in names])
    for n in [*range(0, 140), 255, 256, 257, 1001, 8191, 8193, 20001]:
        table = rng.standard_normal((n, len(names))) * rng.choice([1e-3, 1.0, 1e3], size=len(names))
        table[:, 0] = np.cumsum(rng.uniform(0.001, 0.03, n))
        samples = table.view(dtype).reshape(n)
        for pairs in range(4):
            roles = Roles("r", "y", "u", tuple((f"x{k}", f"h{k}") for k in range(1, pairs + 1)))
            expected = _plain_cost_terms(samples, roles)
            columns = objective._columns(dtype, roles)
            assert compiled_core().cost_integrals(table, columns) == tuple(expected[t] for t in objective.TERMS)
            assert objective.cost_terms(samples, roles) == expected
            assert objective.cost_terms(samples[n // 3 :], roles) == _plain_cost_terms(samples[n // 3 :], roles)


def test_the_certificates_modules_are_imported_beside_the_scoring():
    """A tune of a certified kind imports the certificate's modules (scipy.optimize among them,
    over a second) in a thread while its workers score, not after the last iteration; a kind
    without a certificate starts none. In a fresh process: this one has imported them already."""
    import subprocess
    import sys

    script = """
import sys
from orchestrator import tune
from orchestrator.tune import TuneSettings
wanted = (*tune.CERTIFICATE_MODULES, "scipy.optimize")
before = [name for name in wanted if name in sys.modules]
assert tune._preload_certificate(TuneSettings(controller="pid")) is None
after_pid = [name for name in wanted if name in sys.modules]
thread = tune._preload_certificate(TuneSettings(controller="fl"))
thread.join()
print(before, after_pid, thread.name, all(name in sys.modules for name in wanted))
"""
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["[]", "[]", "certificate-preload", "True"], run.stdout


def test_a_runs_reset_and_initialization_call_the_fmi_functions_themselves(native_dir, monkeypatch):
    """A run's reset, experiment, Real parameters and initialization on FMI 2.0 FMUs make no call
    through fmpy's wrappers (a third of a native reset and initialization), and give the run
    the wrappers give; a refused call still fails the run with fmpy's message."""
    from fmpy.fmi1 import _FMU

    from orchestrator.cosim.master import CoSimulation
    from orchestrator.systems import builtin_system

    system = builtin_system("fl", fmu_dir=native_dir)
    gains = {"observer.epsilon": 0.5, "observer.L1": 50.0, "observer.L2": 10.0, "controller.k_e": 14.0}
    experiment = replace(system.experiment, stop=0.5)
    with CoSimulation(system) as cosim:
        wrapped = cosim.run(gains, experiment)  # the first run: no reset yet
        called: list[str] = []
        original = _FMU._call
        monkeypatch.setattr(_FMU, "_call", lambda self, name, *args: called.append(name) or original(self, name, *args))
        again = cosim.run(gains, experiment)
        assert called == [] and again.ok
        assert np.array_equal(again.samples, wrapped.samples)
        cosim.components["plant"]._c_setup = lambda *args: 3  # the FMU refusing its experiment
        failure = cosim.initialize([], experiment, False)  # the Python calls (the compiled core's: below)
        assert failure is not None and failure.component == "plant"
        assert "setupExperiment failed: fmi2SetupExperiment failed with status 3 (error)." in failure.message


def test_the_workers_take_the_runs_in_chunks_and_give_the_serial_history(native_dir, fast_tune, tmp_path, monkeypatch):
    """Two workers take a population in two chunks each (a hand-off per run cost a fifth of the
    paper's native tune), and the tune's history is the serial one's to the bit."""
    from orchestrator.pool import WorkerPool

    sizes: list[int] = []
    original = WorkerPool.map_async
    monkeypatch.setattr(
        WorkerPool,
        "map_async",
        lambda self, f, tasks, chunksize: sizes.append(chunksize) or original(self, f, tasks, chunksize),
    )
    settings = TuneSettings(**{**SMALL, "workers": 2})
    run_tune(settings, tmp_path / "two", fmu_dir=native_dir, progress=Progress(settings, io.StringIO()), figures=False)
    assert sizes == [2, 2]  # 6 runs, 2 workers
    assert _history(tmp_path / "two") == _history(fast_tune)


def test_a_native_initialization_writes_a_parameters_repr_only_to_refuse_it(native_dir):
    """The native FMUs check their parameters at initialization without writing each value's repr
    (up to 17 snprintf and strtod calls a value: a quarter of a reset and initialization with a
    tune's gains), so gains of 17 digits cost what short ones do; a refusal still names the value."""
    import statistics
    import time

    from orchestrator.cosim.master import CoSimulation
    from orchestrator.systems import builtin_system

    system = builtin_system("fl", fmu_dir=native_dir)
    short = {"observer.epsilon": 0.5, "observer.L1": 50.0, "observer.L2": 10.0, "controller.k_e": 14.0}
    digits = {name: value * (1 + 1 / 3) for name, value in short.items()}  # reprs of 17 digits
    with CoSimulation(system) as cosim:
        settings = [cosim.check_parameters(system.with_parameters(p).parameters) for p in (short, digits)]
        times: list[list[float]] = [[], []]
        for _ in range(300):
            for k, setting in enumerate(settings):
                started = time.perf_counter()
                assert cosim.initialize(setting, system.experiment, True) is None
                times[k].append(time.perf_counter() - started)
        short_s, digits_s = (statistics.median(t) for t in times)
        assert digits_s < 1.1 * short_s, (short_s, digits_s)
        bad = system.with_parameters({"observer.epsilon": -1 / 3}).parameters
        failure = cosim.initialize(cosim.check_parameters(bad, ranges=False), system.experiment, True)
        assert failure is not None and failure.component == "observer"
        assert f"parameter epsilon = {-1 / 3!r}" in failure.message, failure.message


@pytest.mark.parametrize("fmus", ["native_dir", "fmu_dir"])
def test_one_compiled_call_resets_and_initializes_and_refuses_as_the_python_calls_do(fmus, request):
    """A run's reset and initialization is one call of the compiled core (reset_initialize, not the
    Python side's FMI calls): the same values after it and, where an FMU refuses its experiment, a
    parameter's value reference or its initialization (a pythonfmu FMU logs the refusal and exits
    initialization with fmi2OK), the same failure, fmpy's message among it."""
    from orchestrator.cosim.master import CoSimulation
    from orchestrator.systems import builtin_system

    system = builtin_system("fl", fmu_dir=request.getfixturevalue(fmus))
    experiment = replace(system.experiment, stop=0.5)
    late = replace(experiment)
    object.__setattr__(late, "start", float("nan"))  # past the Experiment's own check: the FMUs refuse it
    with CoSimulation(system) as cosim:
        good = cosim.check_parameters(system.with_parameters({"observer.epsilon": 0.5}).parameters)
        bad = cosim.check_parameters(system.with_parameters({"observer.epsilon": -1 / 3}).parameters, ranges=False)
        plant = cosim.components["plant"]
        cases = {
            "good": (good, experiment),
            "bad": (bad, experiment),
            "vr": ([(plant, "setReal", 9999, 1.0)], experiment),
        }
        if fmus == "native_dir":
            cases["nan"] = (good, late)
        outcomes = {}
        for name, (settings, when) in cases.items():
            runs = []
            for compiled in (False, True):
                failure = cosim.initialize(settings, when, compiled)
                runs.append((failure, cosim.plan.values.tobytes() if failure is None else None))
            assert runs[0] == runs[1], (name, runs)
            outcomes[name] = runs[0][0]
        assert outcomes["good"] is None
        assert outcomes["bad"].component == "observer" and "initialization refused" in outcomes["bad"].message
        assert outcomes["vr"].component == "plant" and "valueReference 9999" in outcomes["vr"].message
        if fmus == "native_dir":  # a pythonfmu FMU logs the refusal, returns fmi2OK and refuses initialization
            assert "setReal of a parameter failed: fmi2SetReal failed with status 3 (error)." in outcomes["vr"].message
            assert "setupExperiment failed: fmi2SetupExperiment failed with status 3" in outcomes["nan"].message
        for component in cosim.components.values():  # the Python side's calls are not made
            component._c_reset = component._c_setup = component._c_enter = None
        assert cosim.initialize(good, experiment, True) is None
