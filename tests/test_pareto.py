"""Multi-objective tuning (orchestrator.front, tuning.mogwo, tuning.pareto) and multi-fidelity
scoring (orchestrator.fidelity) on the native FMUs, against brute force."""

import csv
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from test_study import orchestrator, refused

from orchestrator.fidelity import StagedEvaluator
from orchestrator.front import compare_methods, front_spec, objective_values
from orchestrator.objective import Objective
from orchestrator.study import load_study
from orchestrator.tune import TuneSettings, objective_spec
from tuning.mogwo import CrowdingMOGWO
from tuning.pareto import crowding_distance, hypervolume, knee, non_dominated, reference_point

ROOT = Path(__file__).resolve().parents[1]
# The paper's loop with two gains searched (the others at Table 2's values): a front of
# tracking against peak control, a small share of the box on it (39 of a 15 x 15 grid).
TWO_GAINS = """
[tune]
stop = 2.0
objectives = ["itae", "peak_abs_u"]

[tune.gains]
"observer.epsilon" = [0.05, 0.5]
"controller.k_e" = [0.5, 30.0]
"""


def test_non_dominated_is_the_brute_force_front_with_feasible_designs_first():
    rng = np.random.default_rng(3)
    F = rng.random((60, 3))
    F[5] = np.inf  # a failed run
    v = np.where(rng.random(60) < 0.3, rng.random(60), 0.0)
    mask = non_dominated(F, v)
    feasible = [i for i in range(60) if v[i] == 0 and np.isfinite(F[i]).all()]
    brute = {i for i in feasible if not any(np.all(F[j] <= F[i]) and np.any(F[j] < F[i]) for j in feasible)}
    assert set(np.flatnonzero(mask)) == brute and brute
    infeasible = non_dominated(F, np.where(v == 0, 1.0, v))  # none feasible: the least violation
    assert (
        set(np.flatnonzero(infeasible)) == {int(np.argmin(np.where(np.isfinite(F).all(axis=1), v, 9)))}
        or (v[infeasible] == v[infeasible][0]).all()
    )
    assert hypervolume(np.array([[0.5, 0.5], [0.2, 0.8]]), np.array([1.0, 1.0])) == pytest.approx(0.31)
    assert knee(np.array([[0.0, 1.0], [0.3, 0.3], [1.0, 0.0]])) == 1


def test_crowding_distance_and_the_mogwo_cd_archive_keep_the_extremes():
    """NSGA-II's crowding distance against its definition on five points; MOGWO-CD told 12
    non-dominated designs with room for 5 keeps both extremes and drops the most crowded (the
    published MOGWO's grid deletion is random within crowded cells)."""
    F = np.array([[0.0, 4.0], [1.0, 2.0], [1.5, 1.5], [3.0, 0.5], [4.0, 0.0]])
    assert crowding_distance(F).tolist() == [np.inf, 1.5 / 4 + 2.5 / 4, 2.0 / 4 + 1.5 / 4, 2.5 / 4 + 1.5 / 4, np.inf]
    optimizer = CrowdingMOGWO([(0.0, 1.0), (0.0, 1.0)], 2, population=12, iterations=2, seed=0)
    optimizer.archive_size = 5
    x = optimizer.ask()[:, 0]
    optimizer.tell(np.column_stack([x, 1.0 - x]), np.zeros(12))  # a line front: f = (x0, 1 - x0)
    kept, x = np.sort(optimizer.archive_f[:, 0]), np.sort(x)
    assert len(kept) == 5 and kept[0] == x[0] and kept[-1] == x[-1]
    assert np.max(np.diff(kept)) <= np.max(np.diff(x)) * 2 + 1e-12  # spread, not a crowded clump
    leaders = optimizer.ask()  # alpha by tournament, beta and delta its nearest members: all in the box
    assert leaders.shape == (12, 2) and np.all((leaders >= 0) & (leaders <= 1))


@pytest.fixture(scope="module")
def two_gain_tune(native_dir, tmp_path_factory):
    """A MOGWO tune of the two-gain problem through the CLI (8 x 5), and its settings."""
    folder = tmp_path_factory.mktemp("front")
    loop = (ROOT / "orchestrator" / "systems" / "paper_loop.toml").read_text()
    (folder / "study.toml").write_text(loop + TWO_GAINS)
    run = orchestrator(
        "tune", "--study", "study.toml", "--fmu-dir", str(native_dir), "--wolves", "8", "--iterations", "5",
        "--workers", "1", "--out", "out", cwd=folder,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    settings = TuneSettings.from_study(load_study(folder / "study.toml", native_dir))
    return folder, settings, run


def _front(folder: Path, names) -> tuple[list[dict], np.ndarray]:
    """The rows of folder/front.csv and their objectives."""
    with open(folder / "front.csv") as f:
        rows = list(csv.DictReader(f))
    return rows, np.array([[float(r[n]) for n in names] for r in rows])


@pytest.fixture(scope="module")
def published_tune(two_gain_tune, native_dir):
    """The published MOGWO (`--optimizer mogwo`) on the two-gain problem (8 x 5), beside the default."""
    folder, settings, _ = two_gain_tune
    run = orchestrator(
        "tune", "--study", "study.toml", "--fmu-dir", str(native_dir), "--optimizer", "mogwo", "--wolves", "8",
        "--iterations", "5", "--workers", "1", "--no-figures", "--out", "published", cwd=folder,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    return folder / "published", settings


@pytest.fixture(scope="module")
def two_gain_grid(two_gain_tune, native_dir):
    """The objectives of a 25 x 25 grid over the two gains, and the objective to re-simulate with."""
    _, settings, _ = two_gain_tune
    spec = front_spec(objective_spec(settings, native_dir), settings.objectives)
    (low1, high1), (low2, high2) = settings.bounds.values()
    with Objective(spec) as objective:
        grid = np.array(
            [
                objective_values(objective.evaluate([a, b]), settings.objectives)
                for a in np.linspace(low1, high1, 25)
                for b in np.linspace(low2, high2, 25)
            ]
        )
    return grid, spec


@pytest.mark.parametrize("method", ["mogwo-cd", "mogwo"])
def test_the_front_against_a_dense_grid_and_re_simulation(method, two_gain_tune, published_tune, two_gain_grid):
    """No design of a 25 x 25 grid is better than a point of the tune's front (the default
    MOGWO-CD's, the published MOGWO's) by more than 1 % in every objective (40 evaluations find
    the front to within that: a few of its points are dominated, by 0.1-0.7 %, for every method
    and seed tried), and the front's hypervolume is at least 98 % of the grid front's (same
    reference point); every archived design re-simulated independently gives its stored
    objectives to the bit."""
    folder, settings = (two_gain_tune[0] / "out", two_gain_tune[1]) if method == "mogwo-cd" else published_tune
    assert json.loads((folder / "tune.json").read_text())["settings"]["optimizer"] == method
    rows, front = _front(folder, settings.objectives)
    assert non_dominated(front).all() and len(front) >= 5
    grid, spec = two_gain_grid
    with Objective(spec) as objective:
        again = [
            objective_values(objective.evaluate([float(r[n]) for n in settings.bounds]), settings.objectives)
            for r in rows
        ]
    assert np.array_equal(np.array(again), front)
    grid_front = grid[non_dominated(grid)]
    # how much better than a front point a grid design is in every objective (> 0: it dominates it)
    margin = max(float(np.max(np.min((p - grid_front) / np.abs(p), axis=1))) for p in front)
    assert margin <= 0.01
    reference = reference_point(np.vstack([grid, front]))
    assert hypervolume(front, reference) >= 0.98 * hypervolume(grid_front, reference)


def test_tune_json_states_the_rule_and_the_hypervolume_per_iteration(two_gain_tune):
    folder, settings, run = two_gain_tune
    tuned = json.loads((folder / "out" / "tune.json").read_text())
    rows, front = _front(folder / "out", settings.objectives)
    chosen = [r for r in rows if r["chosen"] == "1"]
    assert len(chosen) == 1 and tuned["front"]["rule"].startswith("knee")
    assert tuned["front"]["chosen"] == {n: float(chosen[0][n]) for n in settings.objectives}
    assert tuned["best"] == {n: float(chosen[0][n]) for n in settings.bounds}
    volumes = tuned["front"]["hypervolume"]
    assert len(volumes) == 5 and volumes == sorted(volumes) and volumes[0] > 0  # the front only grows
    assert tuned["settings"]["objectives"] == ["itae", "peak_abs_u"] and tuned["settings"]["optimizer"] == "mogwo-cd"
    assert (folder / "out" / "front.png").stat().st_size > 0 and (folder / "out" / "best" / "result.csv").exists()
    assert "front.csv" in run.stdout and run.stdout.startswith(
        f"chosen observer.epsilon = {tuned['best']['observer.epsilon']:.6g}"
    )


def test_a_front_tune_resumes_where_it_would_have_ended(two_gain_tune, native_dir):
    """The journal cut back to 2 of 5 iterations: --resume replays it and, on two workers, ends on
    the same front (the workers change nothing)."""
    folder, _, _ = two_gain_tune
    out = folder / "resumed"
    subprocess.run(["cp", "-r", str(folder / "out"), str(out)], check=True)
    checkpoint = json.loads((out / "checkpoint.json").read_text())
    checkpoint["iterations"] = checkpoint["optimizer"]["nit"] = 2
    (out / "checkpoint.json").write_text(json.dumps(checkpoint))
    (out / "tune.json").unlink()
    run = orchestrator(
        "tune", "--study", "study.toml", "--fmu-dir", str(native_dir), "--wolves", "8", "--iterations", "5",
        "--workers", "2", "--no-figures", "--resume", "--out", "resumed", cwd=folder,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "resuming at iteration 3 of 5" in run.stderr
    assert (out / "front.csv").read_text() == (folder / "out" / "front.csv").read_text()


def test_a_three_objective_front_reproduces_and_draws_its_projections(two_gain_tune, native_dir):
    """NSGA-II on three objectives (4 x 2): a non-dominated front whose designs re-simulate to their
    stored objectives, and front.png with a projection per pair."""
    folder, _, _ = two_gain_tune
    names = ("itae", "peak_abs_u", "effort")
    run = orchestrator(
        "tune", "--study", "study.toml", "--fmu-dir", str(native_dir), "--objectives", ",".join(names),
        "--optimizer", "nsga2", "--wolves", "4", "--iterations", "2", "--workers", "1", "--out", "three", cwd=folder,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    rows, front = _front(folder / "three", names)
    assert non_dominated(front).all() and json.loads((folder / "three" / "tune.json").read_text())[
        "objectives"
    ] == list(names)
    settings = TuneSettings.from_study(load_study(folder / "study.toml", native_dir), objectives=names)
    with Objective(front_spec(objective_spec(settings, native_dir), names)) as objective:
        again = [objective_values(objective.evaluate([float(r[n]) for n in settings.bounds]), names) for r in rows]
    assert np.array_equal(np.array(again), front)
    from PIL import Image

    width, height = Image.open(folder / "three" / "front.png").size
    assert width > 2.5 * height  # three panels side by side


def test_bad_objectives_and_fidelity_are_refused_in_one_line(tmp_path):
    for flags, words in (
        (["--objectives", "itae,speed"], ["--objectives", "'speed'"]),
        (["--objectives", "itae"], ["--objectives ['itae']", "two or three"]),
        (["--objectives", "itae,effort", "--optimizer", "gwo"], ["--optimizer", "mogwo"]),
    ):
        refused(orchestrator("tune", *flags, "--out", "x", cwd=tmp_path), *words)
    for table, words in (
        ("fidelity = [0.005, 0.02]", ["tune.fidelity", "finer"]),
        ("fidelity = [0.005, 0.005]", ["tune.fidelity", "finer"]),  # the same step twice needs horizons
        ("fidelity = [0.005, 0.005]\nfidelity_stops = [5.0]", ["tune.fidelity_stops", "2 horizons"]),
        ("fidelity = [0.005, 0.005]\nfidelity_stops = [5.0, 10.0]", ["tune.fidelity_stops", "stop (20)"]),
        ("fidelity = [0.005, 0.005]\nfidelity_stops = [20.0, 20.0]", ["tune.fidelity_stops", "repeats"]),
        ("fidelity = [0.02, 0.005]\nfidelity_stops = [0.01, 20.0]", ["tune.fidelity_stops[0]"]),
    ):
        (tmp_path / "f.toml").write_text(f"[tune]\n{table}\n")
        refused(orchestrator("tune", "--config", "f.toml", "--out", "x", cwd=tmp_path), *words)
    assert not (tmp_path / "x").exists()


def test_mogwo_hypervolume_against_nsga2_paired_over_seeds(native_dir):
    """The paper's problem, three objectives, 8 x 4 evaluations each, seeds 0-4, paired (one
    reference point per seed over the three methods): the default MOGWO-CD's median hypervolume is
    at least NSGA-II's median (the statistic; the paired Wilcoxon p is reported, not asserted, at
    this budget). The published MOGWO's is reported too (here just under NSGA-II's)."""
    settings = TuneSettings(objectives=("itae", "effort", "peak_abs_u"), population=8, iterations=4, stop=2.0)
    report = compare_methods(settings, native_dir, range(5))
    assert {m: n for m, n in report["evaluations"].items()} == dict.fromkeys(("mogwo-cd", "mogwo", "nsga2"), [32] * 5)
    assert report["median"]["mogwo-cd"] >= report["median"]["nsga2"]
    assert set(report["wilcoxon_p_against_last"]) == {"mogwo-cd", "mogwo"}


def test_successive_halving_ranks_the_designs_it_returns_as_step_0001(native_dir):
    """12 random EHGO-FL designs over 5 s, scored at 0.02 -> 0.005 -> 0.001 keeping a half: the
    designs promoted to the last step rank as step 0.001 ranks them (they are scored there), the
    returned best is the best of them at step 0.001, at under half of step 0.001's communication
    steps. (Step 0.02 misranks EHGO-FL designs, Spearman 0.50 here: the best at 0.001 need not be
    promoted; docs/tuning.md.)"""
    settings = TuneSettings(controller="ehgo", stop=5.0, fidelity=(0.02, 0.005, 0.001), promote=0.5)
    spec = objective_spec(settings, native_dir)
    low, high = np.array(settings.search_space().optimizer_bounds()).T
    designs = (low + np.random.default_rng(1).random((12, len(low))) * (high - low)).tolist()
    results = {}
    for steps, promote in ((settings.fidelity, settings.promote), ((0.001,), 1.0)):
        staged = StagedEvaluator(spec, steps, promote, workers=1)
        try:
            results[steps] = staged.score(designs)
        finally:
            staged.close()
    scored, fine = results[settings.fidelity], [e.J for e in results[(0.001,)]]
    top = [i for _, i in sorted((e.score, i) for i, e in enumerate(scored) if e.tier == 0)]
    assert len(top) == 3 and top == sorted(top, key=lambda i: fine[i])
    assert [scored[i].J for i in top] == [fine[i] for i in top]  # the same runs, to the bit
    tiers = [e.tier for e in scored]
    assert tiers.count(1) == 3 and tiers.count(2) == 6  # a half of 12 promoted, a half of those
    cost = sum(round(stage[2] / stage[0]) for e in scored for stage in e.stages)
    assert cost < len(designs) * round(5.0 / 0.001) / 2


def _pid_fidelity_tune(native_dir: Path, folder: Path, fidelity: str) -> tuple[subprocess.CompletedProcess, dict]:
    """A 4 x 2 PID tune over 2 s through the CLI with these fidelity keys, half promoted: the run
    and its tune.json."""
    (folder / "f.toml").write_text(f"[tune]\nstop = 2.0\n{fidelity}\npromote = 0.5\n")
    run = orchestrator(
        "tune", "--controller", "pid", "--config", "f.toml", "--fmu-dir", str(native_dir), "--wolves", "4",
        "--iterations", "2", "--workers", "1", "--no-figures", "--out", "t", cwd=folder,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    return run, json.loads((folder / "t" / "tune.json").read_text())


def test_a_multi_fidelity_tune_says_what_each_step_got(native_dir, tmp_path):
    """4 x 2 PID designs at 0.02, half of each iteration's promoted to 0.005: tune.json's fidelity
    counts them, and the best design's J is its J at the finest step."""
    run, tuned = _pid_fidelity_tune(native_dir, tmp_path, "fidelity = [0.02, 0.005]")
    per_step = {entry["step"]: entry for entry in tuned["fidelity"]["per_step"]}
    assert per_step[0.02]["evaluations"] == 8 and per_step[0.005]["evaluations"] == 4
    assert per_step[0.005]["steps"] == 4 * 400 and tuned["settings"]["fidelity"] == [0.02, 0.005]
    journal = [json.loads(line) for line in (tmp_path / "t" / "iterations.jsonl").read_text().splitlines()]
    finest = [e for it in journal for e in it["evaluations"] if e["step"] == 0.005]
    assert len(finest) == 4 and tuned["J"] == min(e["J"] for e in finest)
    assert f"J = {tuned['J']:.6g} at step 0.005," in run.stdout  # the finest step's J, said so


def test_a_shorter_horizon_first_scores_the_promoted_designs_over_the_whole_horizon(native_dir):
    """12 random EHGO-FL designs scored over 1 s, then the best half over the whole 5 s, both at
    step 0.002 (`fidelity_stops`): the promoted designs' J is their J over 5 s to the bit, the
    returned best is the best of them, and the cost is 12 x 500 + 6 x 2,500 communication steps."""
    settings = TuneSettings(
        controller="ehgo", stop=5.0, fidelity=(0.002, 0.002), fidelity_stops=(1.0, 5.0), promote=0.5
    )
    spec = objective_spec(settings, native_dir)
    low, high = np.array(settings.search_space().optimizer_bounds()).T
    designs = (low + np.random.default_rng(2).random((12, len(low))) * (high - low)).tolist()
    staged = StagedEvaluator(spec, settings.fidelity, settings.promote, 1, settings.fidelity_stops)
    try:
        scored = staged.score(designs)
    finally:
        staged.close()
    with Objective(spec) as objective:
        whole = [objective.evaluate(theta) for theta in designs]
    promoted = [i for i, e in enumerate(scored) if e.tier == 0]
    assert len(promoted) == 6 and [scored[i].J for i in promoted] == [whole[i].J for i in promoted]
    assert all(scored[i].simulated_s == 1.0 for i in range(12) if i not in promoted)
    best = min(range(12), key=lambda i: scored[i].score)
    assert best in promoted and min(whole[i].J for i in promoted) == scored[best].J
    assert sum(round(stage[2] / stage[0]) for e in scored for stage in e.stages) == 12 * 500 + 6 * 2500


def test_a_tune_with_fidelity_stops_says_what_each_level_got(native_dir, tmp_path):
    """4 x 2 PID designs over 1 s, then half over the whole 2 s, at step 0.005: tune.json's fidelity
    gives each level's horizon and cost, and the tune's J is its J over 2 s."""
    _, tuned = _pid_fidelity_tune(native_dir, tmp_path, "fidelity = [0.005, 0.005]\nfidelity_stops = [1.0, 2.0]")
    first, last = tuned["fidelity"]["per_step"]
    assert (first["stop"], first["evaluations"], first["steps"]) == (1.0, 8, 8 * 200)
    assert (last["stop"], last["evaluations"], last["steps"]) == (2.0, 4, 4 * 400)
    assert tuned["fidelity"]["stops"] == tuned["settings"]["fidelity_stops"] == [1.0, 2.0]
    journal = [json.loads(line) for line in (tmp_path / "t" / "iterations.jsonl").read_text().splitlines()]
    whole = [e for it in journal for e in it["evaluations"] if len(e["stages"]) == 2]
    assert len(whole) == 4 and tuned["J"] == min(e["J"] for e in whole)
