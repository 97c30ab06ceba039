"""Tuning against requirements (Deb's rules through one score), and where a tuned design sits."""

import csv
import json
import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from analysis.metrics import tracking_metrics
from fmus.components.equations import observer_gains
from fmus.components.problem import CONTROLLER_KINDS, NOMINAL, PLANT_BOX, SCALING_POWERS, search_space
from orchestrator.cosim.errors import ConfigError
from orchestrator.cosim.master import CoSimulation
from orchestrator.objective import Objective
from orchestrator.requirements import (
    INFEASIBLE,
    Requirement,
    parse_require,
    requirements_from_table,
    score,
    violation,
)
from orchestrator.store import COST_METRICS
from orchestrator.tune import TuneSettings, objective_spec, run_tune
from tuning import minimize
from tuning.optimizer import METHODS

TABLE2 = [0.1, 10.0, 199.82, 10.0]
TWO_VERTICES = ({"Da": 0.06, "b": 7.5, "gamma": 18.0}, {"Da": 0.08, "b": 8.5, "gamma": 22.0})
# Small budgets, 5 s horizons: Table 2's peak |u| is about 41 and its error after 2 s about 0.1.
SMALL = dict(population=6, iterations=3, stop=5.0, step=0.02, output_interval=0.02, seed=3)
REQUIRED = {"peak_abs_u": 45.0, "max_abs_e_after_2s": 0.05}


# --- the requirement records and the score ---------------------------------------------------


@pytest.mark.parametrize(
    "table, words",
    [
        ({"peak": 60}, ["tune.requirements.peak", "unknown metric", "peak_abs_u"]),
        ({"peak_abs_u": math.inf}, ["tune.requirements.peak_abs_u", "finite"]),
        ({"peak_abs_u": math.nan}, ["tune.requirements.peak_abs_u", "finite"]),
        ({"peak_abs_u": "60"}, ["tune.requirements.peak_abs_u", "finite number"]),
        ({"peak_abs_u": True}, ["tune.requirements.peak_abs_u"]),
        (60, ["tune.requirements must be a table"]),
    ],
)
def test_bad_requirements_are_refused_naming_the_key(table, words):
    with pytest.raises(ConfigError) as error:
        TuneSettings(requirements=table)
    assert all(w in str(error.value) for w in words), str(error.value)


@pytest.mark.parametrize(
    "flag, words",
    [
        ("peak_abs_u=60", ["--require 'peak_abs_u=60'", "NAME<=VALUE"]),
        ("peak<=60", ["unknown metric 'peak'"]),
        ("peak_abs_u<=lots", ["'lots' is not a number"]),
        ("peak_abs_u<=inf", ["finite"]),
    ],
)
def test_bad_require_flags_are_refused_naming_the_flag(flag, words):
    with pytest.raises(ConfigError) as error:
        parse_require(flag)
    assert all(w in str(error.value) for w in words), str(error.value)


def test_a_flag_reads_name_and_limit():
    assert parse_require("peak_abs_u<=60") == ("peak_abs_u", 60.0)
    assert parse_require(" max_abs_e_after_2s <= 2e-2 ") == ("max_abs_e_after_2s", 0.02)


def test_the_score_orders_designs_by_debs_rules():
    requirements = requirements_from_table({"peak_abs_u": 60.0, "overshoot": 0.0}, "t")
    assert violation({"peak_abs_u": 60.0, "overshoot": 0.0}, requirements) == 0.0
    assert violation({"peak_abs_u": 90.0, "overshoot": 0.25}, requirements) == pytest.approx(0.5 + 0.25)
    assert math.isinf(Requirement("rmse_after_2s", 1.0).excess(math.nan))  # undefined: violated
    feasible = [score(J, 0.0) for J in (1.0, 5.0, 1e6)]
    infeasible = [score(J, v) for J, v in ((0.1, 1e-9), (0.1, 0.5), (1e-3, 3.0))]
    # Feasible designs by J, any feasible one before any infeasible one, those by their violation
    # (whatever their J), and a failed run last.
    ordered = [*feasible, *infeasible, score(math.inf, 0.0)]
    assert ordered == sorted(ordered) and len(set(ordered)) == len(ordered)
    assert infeasible[0] >= INFEASIBLE > max(feasible)


def _history(method, fun):
    result = minimize(fun, [(-5.0, 5.0)] * 3, method=method, population=8, iterations=6, seed=11)
    return [(r.population.tolist(), r.best_x.tolist()) for r in result.history]


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_optimizer_uses_scores_only_by_comparison(method):
    """The encoding relies on it: an optimizer that only compares scores (GWO's leaders, PSO's
    personal and global bests, GA's tournaments and elites) follows the same path under any
    strictly increasing transform of the scores, such as the infeasible encoding above a level."""

    def f(x):
        return float(np.sum((np.asarray(x) - 1.3) ** 2))  # a shifted sphere

    def encoded(x):
        value = f(x)
        return value if value < 20.0 else INFEASIBLE * (1.0 + value)

    assert _history(method, f) == _history(method, encoded)


# --- the objective on the real FMUs ------------------------------------------------------------


@pytest.fixture(scope="module")
def settings():
    return TuneSettings(**SMALL, robust="worst", scenarios=TWO_VERTICES, requirements=REQUIRED)


def _independent_metrics(spec, theta, scenario, step=None):
    """A plain co-simulation of one scenario, scored by analysis.metrics."""
    experiment = spec.experiment if step is None else replace(spec.experiment, step=step, output_interval=step)
    gains = {spec.gains[n]: v for n, v in zip(spec.gains, theta, strict=True)}
    with CoSimulation(spec.system) as cosim:
        result = cosim.run({**gains, **{f"plant.{k}": v for k, v in scenario.items()}}, experiment)
    return tracking_metrics(result.samples, cosim.roles).as_dict()


def test_an_evaluation_holds_the_worst_required_metrics_and_their_violation(fmu_dir, settings):
    spec = objective_spec(settings, fmu_dir)
    with Objective(spec) as objective:
        evaluation = objective.evaluate(TABLE2)
    per_scenario = [_independent_metrics(spec, TABLE2, s) for s in TWO_VERTICES]
    worst = {m: max(p[m] for p in per_scenario) for m in REQUIRED}
    assert evaluation.status == "ok" and evaluation.values == pytest.approx(worst, rel=1e-12)
    expected = sum(max(0.0, (worst[m] - limit) / limit) for m, limit in REQUIRED.items())
    assert expected > 0 and evaluation.violation == pytest.approx(expected, rel=1e-12)
    assert evaluation.score == INFEASIBLE * (1.0 + evaluation.violation)
    mean = objective_spec(replace(settings, robust="mean"), fmu_dir)
    with Objective(mean) as objective:
        averaged = objective.evaluate(TABLE2)
    assert averaged.values == pytest.approx({m: np.mean([p[m] for p in per_scenario]) for m in REQUIRED}, rel=1e-12)


def test_a_run_already_violating_a_monotone_limit_is_pruned_with_a_lower_bound(fmu_dir, settings):
    """peak |u| only grows: once it is past its limit the score is at least INFEASIBLE * (1 + its
    excess), so a run whose bound is below that stops at the monitor's first look (5 s of 10)."""
    strict = replace(settings, stop=10.0, requirements={"peak_abs_u": 1.0}, scenarios=TWO_VERTICES[:1])
    spec = objective_spec(strict, fmu_dir)
    with Objective(spec) as objective:
        full = objective.evaluate(TABLE2)
        assert full.violation > 30  # peak |u| about 40 against 1
        bound = INFEASIBLE * 2.0
        pruned = objective.evaluate(TABLE2, bound=bound)
        assert pruned.status == "pruned" and pruned.simulated_s < 6.0
        assert bound < pruned.score <= full.score and 0 < pruned.violation <= full.violation
        below = objective.evaluate(TABLE2, bound=0.5 * full.J)  # a feasible-level bound: stops at once too
        assert below.status == "pruned" and below.score >= 0.5 * full.J
        assert objective.evaluate(TABLE2, bound=full.score * 1.01).status == "ok"  # cannot prove it above


def test_sampled_scenarios_are_seeded_draws_inside_the_box():
    a = TuneSettings(robust="worst", scenarios="sample", samples=5, seed=2).plant_scenarios()
    b = TuneSettings(robust="worst", scenarios="sample", samples=5, seed=2).plant_scenarios()
    c = TuneSettings(robust="worst", scenarios="sample", samples=5, seed=3).plant_scenarios()
    assert a == b != c and len(a) == 5 and len({s["Da"] for s in a}) == 5
    assert all(PLANT_BOX[k][0] <= v <= PLANT_BOX[k][1] for s in a for k, v in s.items())
    with pytest.raises(ConfigError, match="tune.scenarios"):
        TuneSettings(scenarios="vertices")
    with pytest.raises(ConfigError, match="tune.samples"):
        TuneSettings(scenarios="sample", samples=0)


# --- tunes with requirements ------------------------------------------------------------------


def test_pruning_stays_exact_with_requirements(fmu_dir, tmp_path, settings):
    pruned = run_tune(replace(settings, prune=True), tmp_path / "p", fmu_dir=fmu_dir, figures=False)
    full = run_tune(replace(settings, prune=False), tmp_path / "f", fmu_dir=fmu_dir, figures=False)
    assert pruned.pruning.runs_pruned > 0 and full.pruning.runs_pruned == 0
    assert pruned.best == full.best and pruned.fun == full.fun
    assert (tmp_path / "p" / "convergence.csv").read_text() == (tmp_path / "f" / "convergence.csv").read_text()
    with open(tmp_path / "f" / "evaluations.csv") as f:
        rows = list(csv.DictReader(f))
    scored = [(float(r["J"]), float(r["violation"])) for r in rows]
    assert any(v > 0 for _, v in scored) and any(v == 0 for _, v in scored)  # both kinds were met
    # The best is the feasible design of least J (Deb's rules), and tune.json reports its J, not its score.
    best_J = min(J for J, v in scored if v == 0)
    assert full.J == best_J == full.fun and full.violation == 0
    with open(tmp_path / "f" / "convergence.csv") as f:
        convergence = list(csv.DictReader(f))
    assert all(float(r["best_J"]) < 1e6 for r in convergence) and "best_violation" in convergence[0]


def test_a_tune_with_requirements_resumes_to_the_same_end(fmu_dir, tmp_path, settings):
    """Stopped after two iterations and resumed, it ends where the uninterrupted tune ends: the
    journal carries J and the violation of every run, and the encoding rebuilds from them."""
    from test_tune import Stop, StopAfterTwo

    whole = run_tune(settings, tmp_path / "whole", fmu_dir=fmu_dir, figures=False)
    with pytest.raises(Stop):
        run_tune(settings, tmp_path / "cut", fmu_dir=fmu_dir, progress=StopAfterTwo(settings), figures=False)
    resumed = run_tune(settings, tmp_path / "cut", fmu_dir=fmu_dir, resume=True, figures=False)
    assert resumed.best == whole.best and resumed.fun == whole.fun and resumed.requirements == whole.requirements
    for name in ("convergence.csv", "evaluations.csv"):
        assert _results(tmp_path / "cut" / name) == _results(tmp_path / "whole" / name), name


def _results(path):
    """The rows of a CSV without the wall times (measurements; every other column is a result)."""
    with open(path) as f:
        return [{k: v for k, v in row.items() if k not in COST_METRICS} for row in csv.DictReader(f)]


def test_tune_json_reports_requirements_at_both_steps_and_where_the_design_sits(fmu_dir, tmp_path, settings):
    result = run_tune(settings, tmp_path / "t", fmu_dir=fmu_dir, figures=False)
    stored = json.loads((tmp_path / "t" / "tune.json").read_text())
    theta = [stored["best"][n] for n in ("epsilon", "L1", "L2", "k_e")]
    spec = objective_spec(settings, fmu_dir)
    fine = [_independent_metrics(spec, theta, s, step=0.001) for s in TWO_VERTICES]
    for metric, limit in REQUIRED.items():
        record = stored["requirements"][metric]
        assert record["limit"] == limit
        assert record["fine_step"] == pytest.approx(max(p[metric] for p in fine), rel=1e-9)
        assert record["met"] is (record["fine_step"] <= limit)
    assert stored["feasible"] is all(r["met"] for r in stored["requirements"].values()) is result.feasible
    l1, l2 = observer_gains(*theta[:3])
    assert stored["observer"] == {"scaling": "paper", "l1": pytest.approx(l1), "l2": pytest.approx(l2)}
    # The poles against an independent linearization: central differences of the loop's
    # right-hand side at the nominal equilibrium, eigenvalues by numpy.
    from tuning.robust import LoopGains, closed_loop_rhs, nominal_equilibrium

    gains = LoopGains.from_design(*theta)
    z0, h = nominal_equilibrium(4.0, gains), 1e-6
    plant = (NOMINAL["Da"], NOMINAL["b"], NOMINAL["gamma"])
    jacobian = np.column_stack(
        [
            (closed_loop_rhs(z0 + h * e, 4.0, plant, gains) - closed_loop_rhs(z0 - h * e, 4.0, plant, gains)) / (2 * h)
            for e in np.eye(4)
        ]
    )
    expected = sorted(np.linalg.eigvals(jacobian), key=lambda p: (p.real, p.imag))
    poles = [complex(re, im) for re, im in stored["poles"]]
    assert np.allclose(poles, expected, rtol=1e-5, atol=1e-6)


def test_gains_at_a_bound_are_reported(native_dir, tmp_path):
    """A box too narrow for L1: the best design ends at a bound of it, and tune.json says which.
    (An observer gain, not k_e: the small tune's best k_e leaves narrow boxes above 1 inside, and
    a box below 1 gives designs whose proof takes 7,000-20,000 sub-boxes, up to a minute.)"""
    narrow = TuneSettings(**{**SMALL, "iterations": 2, "bounds": {"L1": (20.0, 25.0)}})
    result = run_tune(narrow, tmp_path / "n", fmu_dir=native_dir, figures=False)
    value = result.best["L1"]
    expected = [side for side, limit in (("lower", 20.0), ("upper", 25.0)) if abs(value - limit) <= 0.01 * 5.0]
    assert expected, value  # a faster observer is better here: it sits on the upper bound
    assert [(e.name, e.bound) for e in result.at_bounds if e.name == "L1"] == [("L1", expected[0])]
    written = json.loads((tmp_path / "n" / "tune.json").read_text())
    assert {"name": "L1", "bound": expected[0]}.items() <= next(
        e for e in written["at_bounds"] if e["name"] == "L1"
    ).items()


def test_no_feasible_design_records_the_least_violating_one(fmu_dir, tmp_path, settings):
    impossible = replace(settings, requirements={"peak_abs_u": 1.0, "max_abs_e_after_2s": 10.0}, iterations=2)
    result = run_tune(impossible, tmp_path / "i", fmu_dir=fmu_dir, figures=False)
    assert not result.feasible and result.violation > 0
    with open(tmp_path / "i" / "evaluations.csv") as f:
        violations = [float(r["violation"]) for r in csv.DictReader(f) if r["status"] == "ok"]
    assert result.violation == min(violations)
    from orchestrator.cli import requirements_verdict

    line = requirements_verdict(result, impossible)
    assert "no feasible design" in line and "least violated is peak_abs_u" in line


# --- the effective space ------------------------------------------------------------------------


@pytest.mark.parametrize("scaling", sorted(SCALING_POWERS))
def test_the_effective_space_maps_to_the_papers_gains(scaling):
    space = search_space(CONTROLLER_KINDS["fl"], "effective", {"k_e": (1.0, 5.0)}, epsilon=0.2, scaling=scaling)
    assert space.names == ("l1", "l2", "k_e") and space.log == {"l1", "l2"}  # k_e spans less than a decade
    x = [2.0, np.log10(300.0), 3.0]  # the optimizer's coordinates: log10 for l1, l2
    gains = space.gains(x)
    assert gains["epsilon"] == 0.2 and gains["k_e"] == 3.0
    assert observer_gains(gains["epsilon"], gains["L1"], gains["L2"], scaling) == pytest.approx((100.0, 300.0))
    assert space.optimizer_bounds() == [(0.0, 4.0), (0.0, 4.0), (1.0, 5.0)]


def test_an_effective_tune_from_the_command_line(fmu_dir, tmp_path):
    """--space effective with --require: tune.json's best is the paper's equivalent of the
    searched (l1, l2, k_e), its observer gains are the searched ones, and the last lines say
    where the design sits and whether it meets the requirement."""
    (tmp_path / "t.toml").write_text(
        "[tune]\npopulation = 6\niterations = 2\nstop = 5.0\nepsilon = 0.25\n[tune.requirements]\npeak_abs_u = 80\n"
    )
    run = subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", "tune", "--fmu-dir", str(fmu_dir), "--config", "t.toml"]
        + ["--space", "effective", "--require", "max_abs_e_after_2s<=0.5", "--workers", "1", "--no-figures"]
        + ["--out", "o"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    stored = json.loads((tmp_path / "o" / "tune.json").read_text())
    assert set(stored["requirements"]) == {"peak_abs_u", "max_abs_e_after_2s"}  # the flag adds to the table
    assert stored["space"]["name"] == "effective" and stored["best"]["epsilon"] == 0.25
    searched = stored["space"]["best"]
    assert stored["observer"]["l1"] == pytest.approx(searched["l1"]) and stored["observer"]["l2"] == pytest.approx(
        searched["l2"]
    )
    lines = run.stdout.splitlines()
    assert any(line.startswith("searched l1 = ") and "closed-loop poles" in line for line in lines), run.stdout
    assert any(line.startswith("requirements met at step 0.001") for line in lines) is stored["feasible"]
    header = (tmp_path / "o" / "convergence.csv").read_text().splitlines()[0]
    assert header == "iteration,best_J,best_violation,l1,l2,k_e"


def test_bad_space_settings_are_refused_naming_the_key():
    with pytest.raises(ConfigError, match="tune.space"):
        TuneSettings(space="log")
    with pytest.raises(ConfigError, match="tune.epsilon applies to tune.space = 'effective'"):
        TuneSettings(epsilon=0.2)
    with pytest.raises(ConfigError, match="tune.bounds.L1: not a gain searched in the effective space"):
        TuneSettings(space="effective", bounds={"L1": (1.0, 2.0)})
    with pytest.raises(ConfigError, match="effective"):
        TuneSettings(space="effective", controller="pid")
    with pytest.raises(ConfigError, match="tune.epsilon"):
        TuneSettings(space="effective", epsilon=0.0)


def test_cli_bad_require_is_one_line_exit_2_nothing_written(fmu_dir, tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", "tune", "--fmu-dir", str(fmu_dir), "--require", "iae<3"]
        + ["--out", "o"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and run.stderr.strip().splitlines() == [
        "orchestrator tune: error: --require 'iae<3' must read NAME<=VALUE, e.g. peak_abs_u<=60"
    ]
    assert not (tmp_path / "o").exists()


# --- requirements in a campaign -----------------------------------------------------------------


def test_a_campaign_reports_the_share_of_runs_meeting_each_requirement(fmu_dir, tmp_path):
    from orchestrator.campaign import CampaignSettings, run_campaign
    from orchestrator.controllers import DEFAULT_CONTROLLERS

    limits = {"peak_abs_u": 35.0, "max_abs_e_after_2s": 0.12}
    settings = CampaignSettings(runs=3, stop=3.0, sampler="lhs", controllers=DEFAULT_CONTROLLERS, requirements=limits)
    summary = run_campaign(settings, tmp_path / "c", fmu_dir=fmu_dir, workers=1)
    with open(tmp_path / "c" / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    for metric, limit in limits.items():
        assert summary["requirements"][metric]["limit"] == limit
        for name, share in summary["requirements"][metric]["share_met"].items():
            mine = [r for r in rows if r["controller"] == name]
            met = [r["status"] == "ok" and float(r[metric]) <= limit for r in mine]
            assert share == sum(met) / len(mine), (metric, name)
    shares = summary["requirements"]["peak_abs_u"]["share_met"]
    assert shares["PID"] == 1.0 and shares["HGO-FL (Table 2)"] == 0.0  # peak |u| about 32 and 41
    # The requirements are no setting of the runs: the same campaign id as without them.
    assert settings.campaign_id == CampaignSettings(runs=3, stop=3.0, sampler="lhs").campaign_id
    with pytest.raises(ConfigError, match="campaign.requirements.peak: unknown metric"):
        CampaignSettings(requirements={"peak": 1.0})


def test_the_report_draws_the_limits_and_tabulates_the_shares(tmp_path):
    """On a synthetic PID campaign (tests/test_report.py's; no design to certify, so it is quick)."""
    from test_report import PID, make_campaign

    from analysis.metrics import share_interval
    from analysis.report import write_report

    rows = make_campaign(tmp_path, [PID], runs=4, failed={(PID["name"], 1)}, traces=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    limit = float(np.median([r["rmse"] for r in rows if r["status"] == "ok"]))
    summary["requirements"] = {"rmse": {"limit": limit, "share_met": {}}}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    page = write_report(tmp_path).read_text()
    met = sum(r["status"] == "ok" and r["rmse"] <= limit for r in rows)
    low, high = share_interval(met, len(rows))
    cell = f"{met / len(rows):.1%} ({low:.1%}-{high:.1%})".replace("%-", "-")
    assert f"<tr><td>RMSE &lt;= {limit:g}</td><td>{cell}</td></tr>" in page
    assert "a dashed red line is a requirement&#x27;s limit" in page


def test_a_campaign_with_tunes_takes_their_requirements(tmp_path):
    from orchestrator.cli import tune_requirements

    for name, limits in (("a", {"peak_abs_u": 60.0}), ("b", {"peak_abs_u": 50.0, "iae": 1.0})):
        (tmp_path / f"{name}.json").write_text(
            json.dumps({"requirements": {m: {"limit": v, "met": True} for m, v in limits.items()}})
        )
    (tmp_path / "old.json").write_text(json.dumps({"best": {}}))  # a tune without requirements
    paths = [tmp_path / n for n in ("old.json", "a.json", "b.json", "missing.json")]
    assert tune_requirements(paths) == {"peak_abs_u": 60.0, "iae": 1.0}


def test_sensor_noise_scores_each_plant_once_per_seed(fmu_dir):
    """tune.noise_std with tune.noise_seeds: every plant scenario runs once per seed with that
    noise on y, and the design's figures are the worst over all of them."""
    noisy = TuneSettings(**SMALL, robust="worst", scenarios=TWO_VERTICES[:1], noise_std=0.05, noise_seeds=[1, 2])
    scenarios = noisy.plant_scenarios()
    assert scenarios == [{**TWO_VERTICES[0], "noise_std": 0.05, "noise_seed": k} for k in (1, 2)]
    assert TuneSettings(noise_std=0.05).plant_scenarios() == [{"noise_std": 0.05, "noise_seed": 0}]
    spec = objective_spec(replace(noisy, requirements={"max_abs_e_after_2s": 1.0}), fmu_dir)
    with Objective(spec) as objective:
        evaluation = objective.evaluate(TABLE2)
    per_seed = [_independent_metrics(spec, TABLE2, s)["max_abs_e_after_2s"] for s in scenarios]
    quiet = _independent_metrics(spec, TABLE2, TWO_VERTICES[0])["max_abs_e_after_2s"]
    assert per_seed[0] != per_seed[1] and min(per_seed) > quiet  # the noise reached y, a seed each
    assert evaluation.values["max_abs_e_after_2s"] == pytest.approx(max(per_seed), rel=1e-12)
    with pytest.raises(ConfigError, match="tune.noise_seeds"):
        TuneSettings(noise_seeds=[1])
    with pytest.raises(ConfigError, match="tune.noise_std"):
        TuneSettings(noise_std=-1.0)
