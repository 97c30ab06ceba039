"""The tuning objective and `orchestrator tune` on the real FMUs."""

import csv
import json
import math
import re
import signal
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import spearmanr
from waiting import DEADLINE_S, signal_when

from fmus.components.problem import CONTROLLER_KINDS
from orchestrator.cosim.errors import ConfigError
from orchestrator.objective import Objective, ObjectiveSpec, box_vertices, cost_terms
from orchestrator.reference import solve_reference
from orchestrator.study import builtin_study
from orchestrator.systems import builtin_system
from orchestrator.tune import ITERATIONS, Progress, TuneSettings, objective_spec, read_checkpoint, run_tune

TABLE2 = [0.1, 10.0, 199.82, 10.0]
FL_GAINS = dict(CONTROLLER_KINDS["fl"].gains)
ROLES = builtin_study("fl").roles


@pytest.fixture(scope="module")
def objective(fmu_dir):
    system = builtin_system("fl", fmu_dir=fmu_dir)
    experiment = replace(system.experiment, step=0.001, output_interval=0.01)
    with Objective(ObjectiveSpec(system, FL_GAINS, experiment=experiment)) as o:
        yield o


def test_J_through_the_fmus_matches_the_monolithic_loop(objective):
    """Each term of J from the co-simulation against the same integrals of solve_ivp's loop."""
    evaluation = objective.evaluate(TABLE2)
    assert evaluation.status == "ok"
    times = np.linspace(0.0, 20.0, 2001)
    ref = solve_reference(times)
    e = (4 + 0.5 * np.sin(0.5 * times)) - ref["plant.y"]
    expected = {
        "itae": np.trapezoid(times * np.abs(e), times),
        "estimation": np.trapezoid(
            np.hypot(ref["plant.x1"] - ref["observer.xhat1"], ref["plant.x2"] - ref["observer.xhat2"]), times
        ),
        "effort": np.trapezoid(ref["controller.u"] ** 2, times),
    }
    # The estimation error is ~4e-3 and the co-simulation's zero-order hold moves it by ~1e-4.
    tolerance = {"itae": 0.01, "estimation": 0.05, "effort": 0.01}
    for term, value in expected.items():
        assert evaluation.terms[term] == pytest.approx(value, rel=tolerance[term]), term
    weights = objective.weights
    assert pytest.approx(sum(weights[t] * evaluation.terms[t] for t in weights)) == evaluation.J


def test_a_run_past_the_bound_is_pruned_with_a_lower_bound(objective):
    full = objective.evaluate(TABLE2)
    pruned = objective.evaluate(TABLE2, bound=0.5 * full.J)
    assert pruned.status == "pruned"
    assert 0.5 * full.J <= pruned.J <= full.J
    # Work, not seconds: it stopped at the first check (every 100 recorded rows) at which the
    # full run's partial J exceeds the bound, and simulated only that far.
    run = objective.cosim.run(
        {objective.spec.gains[n]: v for n, v in zip(FL_GAINS, TABLE2, strict=True)}, objective.experiment
    )
    checks = range(objective.monitor_every, len(run.samples) + 1, objective.monitor_every)
    first = next(n for n in checks if objective.weighted(cost_terms(run.samples[:n], objective.roles)) > 0.5 * full.J)
    assert full.simulated_s == 20.0 and first < len(run.samples)
    assert pruned.simulated_s == pytest.approx(run["time"][first - 1])


def test_a_diverging_or_refused_candidate_scores_inf_with_its_reason(objective):
    refused = objective.evaluate([0.1, 10.0, 199.82, -5.0])  # a negative tracking gain: outside [0, inf)
    assert refused.status == "failed" and math.inf == refused.J
    assert "controller.k_e = -5.0 is outside its range [0, inf)" in refused.reason
    diverged = objective.evaluate([0.1, 10.0, 199.82, 1e6])  # a tracking gain far too high for the step
    assert diverged.status == "failed" and math.inf == diverged.J and "became non-finite" in diverged.reason


def test_tuning_step_ranks_designs_like_the_fine_step(fmu_dir, objective):
    """docs/tuning.md's figures for the default tuning step (0.02) against step 0.001 on the first 6
    designs of this generator: the same order, J up to 19 % higher (measured 18.3 %), never lower by
    more than 1 % (measured -0.5 % over 40). A step-0.001 run costs 1-5 s, so the wider figures
    docs/tuning.md gives were measured once: 20 designs Spearman 0.9985 (one adjacent pair swapped),
    40 designs 0.9987, up to 28.7 % higher; step 0.005 orders all 40 exactly, within 1.8 %."""
    rng = np.random.default_rng(7)
    bounds = TuneSettings().bounds
    low, high = np.array([bounds[n] for n in FL_GAINS]).T
    designs = low + (high - low) * rng.random((6, 4))
    system = builtin_system("fl", fmu_dir=fmu_dir)
    coarse_experiment = replace(system.experiment, step=TuneSettings().step, output_interval=TuneSettings().step)
    with Objective(ObjectiveSpec(system, FL_GAINS, experiment=coarse_experiment)) as coarse:
        coarse_J = np.array([coarse.evaluate(d).J for d in designs])
    fine_J = np.array([objective.evaluate(d).J for d in designs])
    assert spearmanr(coarse_J, fine_J).statistic == pytest.approx(1.0)
    # The zero-order hold at 0.02 costs the high-gain designs up to ~20 % of J.
    assert np.all(coarse_J <= fine_J * 1.19) and np.all(coarse_J >= fine_J * 0.99)


def test_robust_worst_case_is_the_worst_vertex(fmu_dir):
    system = builtin_system("fl", fmu_dir=fmu_dir)
    experiment = replace(system.experiment, step=0.02, output_interval=0.02, stop=5.0)
    vertices = box_vertices({"Da": (0.06, 0.08), "b": (7.5, 8.5)})
    with Objective(ObjectiveSpec(system, FL_GAINS, experiment=experiment, scenarios=vertices)) as worst:
        robust = worst.evaluate(TABLE2)
    singles = []
    for vertex in vertices:
        with Objective(ObjectiveSpec(system, FL_GAINS, experiment=experiment, scenarios=[vertex])) as single:
            singles.append(single.evaluate(TABLE2).J)
    assert len(set(singles)) == 4
    assert pytest.approx(max(singles)) == robust.J


SMALL = dict(population=6, iterations=3, stop=5.0, step=0.02, output_interval=0.02, seed=3)


def _tune(tmp_path, fmu_dir, name, figures=False, **changes):
    settings = TuneSettings(**{**SMALL, **changes})
    return run_tune(settings, tmp_path / name, fmu_dir=fmu_dir, figures=figures)


def test_tune_writes_its_results(fmu_dir, tmp_path):
    result = _tune(tmp_path, fmu_dir, "t", figures=True)
    out = tmp_path / "t"
    stored = json.loads((out / "tune.json").read_text())
    assert set(stored["best"]) == {"epsilon", "L1", "L2", "k_e"}
    assert stored["evaluations"] == 18 and stored["J"] == result.fun
    assert set(stored["terms"]) == {"itae", "estimation", "effort"}
    assert isinstance(stored["certificate"]["robust"], bool)
    assert {"runs_pruned", "simulated_time_saved_s", "wall_time_saved_s_estimate"} <= set(stored["pruning"])
    rows = (out / "convergence.csv").read_text().splitlines()
    assert rows[0].split(",") == ["iteration", "best_J", "epsilon", "L1", "L2", "k_e"] and len(rows) == 4
    best_J = [float(r.split(",")[1]) for r in rows[1:]]
    assert best_J == sorted(best_J, reverse=True) and best_J[-1] == pytest.approx(stored["J"])
    for name in ("convergence.png", "gains.png", "evaluations.csv", "best/result.csv", "best/tracking.png"):
        assert (out / name).exists(), name
    # The reported best J is the score of the reported best gains, recomputed independently.
    spec = objective_spec(TuneSettings(**SMALL), fmu_dir)
    with Objective(spec) as o:
        assert pytest.approx(stored["J"], rel=1e-12) == o.evaluate(list(stored["best"].values())).J


def test_pruning_never_changes_the_leaders(fmu_dir, tmp_path):
    pruned = _tune(tmp_path, fmu_dir, "p", prune=True, iterations=4)
    full = _tune(tmp_path, fmu_dir, "f", prune=False, iterations=4)
    assert pruned.pruning.runs_pruned > 0 and full.pruning.runs_pruned == 0
    assert pruned.pruning.enabled and not full.pruning.enabled
    assert pruned.best == full.best and pruned.fun == full.fun
    assert (tmp_path / "p" / "convergence.csv").read_text() == (tmp_path / "f" / "convergence.csv").read_text()


def test_workers_do_not_change_the_result(fmu_dir, tmp_path):
    serial = _tune(tmp_path, fmu_dir, "s", workers=1)
    parallel = _tune(tmp_path, fmu_dir, "w", workers=2)
    assert serial.best == parallel.best and serial.fun == parallel.fun


STOPPED_TUNE = "[tune]\npopulation = 6\niterations = 20\nstop = 5.0\nstep = 0.02\noutput_interval = 0.02\nseed = 5\n"


def _tune_command(fmu_dir):
    return [
        sys.executable,
        "-m",
        "orchestrator.cli",
        "tune",
        "--fmu-dir",
        str(fmu_dir),
        "--config",
        "t.toml",
        "--workers",
        "1",
        "--no-figures",  # the figures are test_tune_writes_its_results'
    ]


@pytest.fixture(scope="module")
def whole_tune(fmu_dir, tmp_path_factory):
    """The uninterrupted tune the stopped ones must end like."""
    folder = tmp_path_factory.mktemp("whole_tune")
    (folder / "t.toml").write_text(STOPPED_TUNE)
    whole = subprocess.run(_tune_command(fmu_dir) + ["--out", "whole"], cwd=folder, capture_output=True, text=True)
    assert whole.returncode == 0, whole.stderr
    assert not list((folder / "whole").rglob("*.png")) and "png" not in whole.stdout  # --no-figures
    return folder / "whole"


def _csv_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGINT], ids=["SIGKILL", "SIGINT"])
def test_a_stopped_tune_resumes_without_redoing_finished_iterations(fmu_dir, tmp_path, whole_tune, signum):
    """Killed, or Ctrl-C: --resume scores only the iterations the checkpoint lacks (counted from
    its progress lines; the stored evaluations keep their own wall times) and ends exactly where
    the uninterrupted tune ends."""
    (tmp_path / "t.toml").write_text(STOPPED_TUNE)
    checkpoint = tmp_path / "cut" / "checkpoint.json"

    def iterations_stored():
        try:
            return len(read_checkpoint(checkpoint.parent)["evaluations"])
        except (OSError, ValueError):  # not written yet, or being replaced
            return 0

    process = subprocess.Popen(
        _tune_command(fmu_dir) + ["--out", "cut"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    at_signal = signal_when(
        process, lambda: iterations_stored() >= 2 and iterations_stored(), signum, "two checkpointed iterations"
    )
    _, stderr = process.communicate(timeout=DEADLINE_S)
    if signum == signal.SIGINT:  # stops after the iteration in flight, checkpointed, with one line
        assert process.returncode == 130 and "interrupted" in stderr and "Traceback" not in stderr, stderr
    else:
        assert process.returncode == -signal.SIGKILL
    assert not (tmp_path / "cut" / "tune.json").exists()
    stored = read_checkpoint(checkpoint.parent)["evaluations"]
    assert at_signal <= len(stored) <= at_signal + 1 < 20
    resumed = subprocess.run(
        _tune_command(fmu_dir) + ["--out", "cut", "--resume"], cwd=tmp_path, capture_output=True, text=True
    )
    assert resumed.returncode == 0, resumed.stderr
    assert re.search(r"^resuming at iteration \d+ of 20 \(\d+ done\)$", resumed.stderr, re.M), resumed.stderr
    assert not list((tmp_path / "cut").glob("*.part"))
    done = [int(m) for m in re.findall(r"iteration (\d+)/20", resumed.stderr)]
    assert done == list(range(len(stored) + 1, 21)), resumed.stderr  # nothing scored twice
    evaluations = _csv_rows(tmp_path / "cut" / "evaluations.csv")
    assert [float(r["wall_time_s"]) for r in evaluations[: 6 * len(stored)]] == [
        e["wall_time_s"] for iteration in stored for e in iteration
    ]  # the stored runs, not recomputed
    a, b = (json.loads((d / "tune.json").read_text()) for d in (whole_tune, tmp_path / "cut"))
    assert a["best"] == b["best"] and a["J"] == b["J"] and a["evaluations"] == b["evaluations"] == 120
    assert (whole_tune / "convergence.csv").read_text() == (tmp_path / "cut" / "convergence.csv").read_text()
    whole_evaluations = _csv_rows(whole_tune / "evaluations.csv")
    for row in (*evaluations, *whole_evaluations):
        row.pop("wall_time_s")  # a measurement; every other column is a result
    assert evaluations == whole_evaluations


def test_resume_with_other_settings_is_refused(fmu_dir, tmp_path):
    _tune(tmp_path, fmu_dir, "r", iterations=1)
    with pytest.raises(ConfigError, match="seed"):
        run_tune(TuneSettings(**{**SMALL, "iterations": 1, "seed": 4}), tmp_path / "r", fmu_dir=fmu_dir, resume=True)
    with pytest.raises(ConfigError, match="already holds a tune"):
        run_tune(TuneSettings(**{**SMALL, "iterations": 1}), tmp_path / "r", fmu_dir=fmu_dir)
    # On the command line the refusal is the only line: no header before it.
    run = subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", "tune", "--fmu-dir", str(fmu_dir), "--out", "r"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and run.stderr.strip().splitlines() == [
        "orchestrator tune: error: r already holds a tune; pass --resume to continue it or choose another --out"
    ]


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"bounds": {"k_e": (5.0, 1.0)}}, ["tune.bounds.k_e", "low 5.0 > high 1.0"]),
        ({"bounds": {"epsilon": (0.0, 0.5)}}, ["tune.bounds.epsilon", "> 0"]),
        ({"bounds": {"epsilon": (0.01, math.inf)}}, ["tune.bounds.epsilon", "finite"]),
        ({"bounds": {"Kp": (1.0, 2.0)}}, ["tune.bounds.Kp", "not a gain"]),
        ({"optimizer": "sa"}, ["tune.optimizer", "gwo, pso, ga"]),
        ({"iterations": 0}, ["tune.iterations", ">= 1"]),
        ({"weights": {"ise": 1.0}}, ["tune.weights.ise"]),
    ],
)
def test_bad_settings_are_refused_naming_the_key(changes, words):
    with pytest.raises(ConfigError) as error:
        TuneSettings(**changes)
    assert all(w in str(error.value) for w in words), str(error.value)


def test_cli_bad_config_is_one_line_exit_2(fmu_dir, tmp_path):
    (tmp_path / "bad.toml").write_text("[tune]\nwolfs = 5\n")
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator.cli",
            "tune",
            "--fmu-dir",
            str(fmu_dir),
            "--config",
            "bad.toml",
            "--out",
            "o",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and "wolfs" in run.stderr and "bad.toml" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_pid_gains_tune_through_the_same_machinery(fmu_dir, tmp_path):
    result = _tune(tmp_path, fmu_dir, "pid", controller="pid")
    assert set(result.best) == {"Kp", "Ki", "Kd"} and math.isfinite(result.fun)
    assert result.certificate["robust"] is None


def test_the_tunes_certificate_is_the_kinds():
    """tune.json's certificate of an EHGO-FL best design is the extended loop's (5 states, the
    first-order check not applicable), with the design's scaling; a PID's names the FL loops."""
    from fmus.components.problem import EHGO_DESIGN
    from orchestrator.tune import _certificate

    record = _certificate(TuneSettings(controller="ehgo", fixed={"observer.scaling": "khalil"}), dict(EHGO_DESIGN))
    assert record["loop"] == "EHGO-FL" and record["degree"] == 5 and record["design"]["scaling"] == "khalil"
    assert record["design"]["L3"] == EHGO_DESIGN["L3"] and record["method"] == "proof"
    assert isinstance(record["robust"], bool)
    pid = _certificate(TuneSettings(controller="pid"), {"Kp": 8.0, "Ki": 20.0, "Kd": 0.0})
    assert pid["robust"] is None and "HGO-FL and EHGO-FL" in pid["reason"] and "PID" in pid["reason"]


def test_cost_terms_are_integrals_of_nonnegative_quantities(objective):
    result = objective.cosim.run({"observer.epsilon": 0.2}, objective.experiment)
    partial = [cost_terms(result.samples[:k], objective.roles) for k in (10, 500, 1000, 2001)]
    for term in ("itae", "estimation", "effort"):
        values = [p[term] for p in partial]
        assert values == sorted(values) and values[0] >= 0


def test_J_matches_an_independent_naive_master(fmu_dir):
    """The bench's naive way (fmpy's high-level API, fresh loads, its own loop) scores the
    same design to the same J as the suite's master."""
    from orchestrator.bench import naive_evaluate

    spec = objective_spec(TuneSettings(stop=5.0), fmu_dir)
    with Objective(spec) as objective:
        suite = objective.evaluate(TABLE2).J
    assert naive_evaluate(spec, TABLE2) == pytest.approx(suite, rel=1e-12)


def test_bounds_that_leave_a_declared_range_are_refused_before_any_run(fmu_dir, tmp_path):
    with pytest.raises(ConfigError) as error:
        run_tune(TuneSettings(**{**SMALL, "bounds": {"k_e": (-1.0, 30.0)}}), tmp_path / "b", fmu_dir=fmu_dir)
    assert "tune.bounds.k_e = [-1, 30]: controller.k_e = -1.0 is outside its range [0, inf)" in str(error.value)
    assert not (tmp_path / "b").exists()


def test_the_objective_integrates_exactly_as_numpy_trapezoid():
    """cost_terms writes the trapezoid rule out for speed; it must agree with numpy to the bit."""
    from orchestrator.objective import _trapezoid

    rng = np.random.default_rng(3)
    for n in (2, 3, 50, 51, 1001, 20001):
        t = np.cumsum(rng.random(n))
        y = rng.normal(size=n)
        assert float(_trapezoid(y, t[1:] - t[:-1])) == float(np.trapezoid(y, t))


def test_robust_mean_and_fixed_from_a_config(fmu_dir, tmp_path):
    """docs/tuning.md's [tune] table: robust = "mean" over the given scenarios, with `fixed` parameters
    set in every run: J is the mean of the scenarios' weighted terms from plain co-simulations."""
    (tmp_path / "t.toml").write_text(
        '[tune]\nrobust = "mean"\nstop = 5.0\nstep = 0.02\noutput_interval = 0.02\n'
        "scenarios = [{Da = 0.06, b = 7.5, gamma = 18.0}, {Da = 0.08, b = 8.5, gamma = 22.0}]\n"
        'fixed = {"observer.scaling" = "khalil"}\n'
    )
    settings = TuneSettings.from_toml(tmp_path / "t.toml")
    spec = objective_spec(settings, fmu_dir)
    with Objective(spec) as o:
        J = o.evaluate(TABLE2).J
        gains = {spec.gains[n]: v for n, v in zip(FL_GAINS, TABLE2, strict=True)}
        scores = {}
        for scaling in ("khalil", "paper"):
            runs = [
                o.cosim.run(
                    {
                        **gains,
                        "observer.scaling": scaling,
                        "plant.Da": s["Da"],
                        "plant.b": s["b"],
                        "plant.gamma": s["gamma"],
                    },
                    spec.experiment,
                )
                for s in settings.scenarios
            ]
            scores[scaling] = [
                sum(settings.weights[t] * cost_terms(r.samples, ROLES)[t] for t in settings.weights) for r in runs
            ]
    assert pytest.approx(np.mean(scores["khalil"]), rel=1e-12) == J
    assert abs(J - np.mean(scores["paper"])) > 1e-3 * J  # the fixed scaling took effect
    assert scores["khalil"][0] != scores["khalil"][1]


class Stop(Exception):
    """A tune stopped by StopAfterTwo."""


class StopAfterTwo(Progress):
    """Progress that stops the tune after its second checkpointed iteration, as a kill would."""

    def __call__(self, iteration, *args):
        super().__call__(iteration, *args)
        if iteration == 2:
            raise Stop


def test_the_journal_writes_one_line_an_iteration_and_a_resume_drops_a_line_past_the_checkpoint(fmu_dir, tmp_path):
    """Each iteration appends its record to iterations.jsonl and rewrites only the small
    checkpoint.json; a line journaled after the last checkpoint (a kill between the two writes)
    is dropped on --resume, which then ends as the uninterrupted tune does."""
    whole = _tune(tmp_path, fmu_dir, "whole")
    settings = TuneSettings(**SMALL)
    with pytest.raises(Stop):
        run_tune(settings, tmp_path / "cut", fmu_dir=fmu_dir, progress=StopAfterTwo(settings), figures=False)
    journal = tmp_path / "cut" / ITERATIONS
    lines = journal.read_text().splitlines(keepends=True)
    assert len(lines) == 2 and read_checkpoint(tmp_path / "cut")["optimizer"]["nit"] == 2
    size = (tmp_path / "cut" / "checkpoint.json").stat().st_size
    assert size < 20_000  # the optimizer's state only: no evaluations, no history
    journal.write_text("".join(lines) + lines[-1])  # an iteration journaled, then killed before its checkpoint
    resumed = run_tune(settings, tmp_path / "cut", fmu_dir=fmu_dir, resume=True, figures=False)
    assert len(journal.read_text().splitlines()) == 3
    assert resumed.best == whole.best and resumed.fun == whole.fun
    assert (tmp_path / "cut" / "convergence.csv").read_text() == (tmp_path / "whole" / "convergence.csv").read_text()


IGWO_TUNE = STOPPED_TUNE.replace("iterations = 20", "iterations = 10") + 'optimizer = "igwo"\n'


def test_an_igwo_tune_killed_in_either_phase_resumes_to_the_same_history(fmu_dir, tmp_path):
    """`tune` with the I-GWO: killed after 3 iterations (of its 6 I-GWO ones) and again in its
    refinement phase, --resume ends with the history of the uninterrupted tune, which pruning
    leaves unchanged too."""
    (tmp_path / "t.toml").write_text(IGWO_TUNE)
    settings = TuneSettings.from_toml(tmp_path / "t.toml", workers=1)
    whole = run_tune(settings, tmp_path / "whole", fmu_dir=fmu_dir, figures=False)
    unpruned = run_tune(replace(settings, prune=False), tmp_path / "unpruned", fmu_dir=fmu_dir, figures=False)
    assert whole.pruning.runs_pruned > 0 and unpruned.pruning.runs_pruned == 0
    assert whole.best == unpruned.best and whole.J == unpruned.J
    assert whole.settings.optimizer == "igwo"

    def stored():
        try:
            return len(read_checkpoint(tmp_path / "cut")["evaluations"])
        except (OSError, ValueError):
            return 0

    for at, flags in ((3, []), (8, ["--resume"])):
        process = subprocess.Popen(
            _tune_command(fmu_dir) + ["--out", "cut", *flags],
            cwd=tmp_path,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        signal_when(process, lambda at=at: stored() >= at, signal.SIGKILL, f"{at} checkpointed iterations")
        process.wait(timeout=DEADLINE_S)
        assert not (tmp_path / "cut" / "tune.json").exists() and at <= stored() < 10
    resumed = subprocess.run(
        _tune_command(fmu_dir) + ["--out", "cut", "--resume"], cwd=tmp_path, capture_output=True, text=True
    )
    assert resumed.returncode == 0, resumed.stderr
    cut = json.loads((tmp_path / "cut" / "tune.json").read_text())
    assert cut["best"] == whole.best and cut["J"] == whole.J and cut["evaluations"] == 60
    history = (tmp_path / "whole" / "convergence.csv").read_text()
    assert (tmp_path / "cut" / "convergence.csv").read_text() == history
    assert (tmp_path / "unpruned" / "convergence.csv").read_text() == history


def test_tune_json_holds_the_observer_gains_the_observer_has():
    """tune.json's `observer`: scaling, l1 and l2 for the HGO, and l3 only for the extended observer."""
    from orchestrator.tune import ObserverGains

    assert ObserverGains("paper", 100.0, 1998.2).to_dict() == {"scaling": "paper", "l1": 100.0, "l2": 1998.2}
    assert ObserverGains("khalil", 1.0, 2.0, 3e4).to_dict() == {"scaling": "khalil", "l1": 1.0, "l2": 2.0, "l3": 3e4}
