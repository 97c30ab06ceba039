"""Studies of loops this project did not write for the paper: a CSTR with a coolant jacket (its
own variable names, a third state, a pythonfmu FMU written here as another tool would export it)
driven by our high-gain observer and FL controller FMUs.

The loop is checked against an independent integration written here (solve_ivp of the plant's
three states, the observer and the FL law), and the tune and campaign run on it through the real
CLI. The native FMUs stand in for our components (the same samples as the pythonfmu ones).
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from pythonfmu import FmuBuilder
from scipy.integrate import solve_ivp

from fmus.components.problem import DISTURBANCE, NOMINAL, REFERENCE, TABLE2

TAU_J = 0.1  # s: the jacket's time constant (the design model has none)
TAU_J_RANGE = (0.001, 1.0)  # what the jacket FMU declares for tau_j

JACKET = '''
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class JacketCSTR(Fmi2Slave):
    """A CSTR whose heat input passes through a coolant jacket: dTj/dt = (Tc - Tj) / tau_j."""

    author = "another tool"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.Da, self.b, self.gamma, self.tau_j = 0.07, 8.0, 20.0, TAU_J
        self.Tc, self.d = 0.0, 0.0
        self.CA, self.T, self.Tj = 0.0, 0.0, 0.0
        for name in ("Da", "b", "gamma", "tau_j"):
            self.register_variable(
                Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
            )
        for name in ("Tc", "d"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("T", "CA", "Tj"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def rhs(self, CA, T, Tj):
        r = self.Da * (1.0 - CA) * math.exp(self.gamma * T / (self.gamma + T))
        return -CA + r, -T - self.b * r + Tj + self.d, (self.Tc - Tj) / self.tau_j

    def do_step(self, current_time, step_size):
        self.CA, self.T, self.Tj = x = rk4(self.rhs, (self.CA, self.T, self.Tj), step_size / 10, 10)
        return all(math.isfinite(v) for v in x)
'''.replace("TAU_J", repr(TAU_J))

# What both plant scripts end with: their integrator (RK4, the inputs held over the step) and the
# work-around for pythonfmu 0.7.0 dropping a reference to the script's globals per instantiation.
SCRIPT_END = """

def rk4(rhs, x, h, n):
    for _ in range(n):
        k1 = rhs(*x)
        k2 = rhs(*(a + h / 2 * k for a, k in zip(x, k1)))
        k3 = rhs(*(a + h / 2 * k for a, k in zip(x, k2)))
        k4 = rhs(*(a + h * k for a, k in zip(x, k3)))
        x = tuple(a + h / 6 * (p + 2 * q + 2 * r + s) for a, p, q, r, s in zip(x, k1, k2, k3, k4))
    return x


_PYTHONFMU_DICT_REFS = [globals()] * 100_000  # see fmus/build.py
"""

LOOP = """connections = [
  "signals.yr -> controller.yr",
  "signals.dyr -> controller.dyr",
  "signals.d -> plant.d",
  "observer.xhat1 -> controller.xhat1",
  "observer.xhat2 -> controller.xhat2",
  "controller.u -> plant.Tc",
  "controller.u -> observer.u",
  "plant.T -> observer.y",
]

[components]
signals = "Signals"
controller = "FLController"
plant = "JacketCSTR.fmu"
observer = "HighGainObserver"

[experiment]
stop = 20.0
step = 0.001
output_interval = 0.01

[signals]
reference = "signals.yr"
output = "plant.T"
input = "controller.u"
estimates = {"plant.CA" = "observer.xhat1", "plant.T" = "observer.xhat2"}

[tune]
population = 4
iterations = 3
stop = 10.0
scenarios = [{"plant.tau_j" = 0.05}, {"plant.tau_j" = 0.15}]

[tune.gains]
"observer.epsilon" = [0.02, 0.5]
"observer.L1" = [1.0, 50.0]
"observer.L2" = [10.0, 400.0]
"controller.k_e" = [0.5, 30.0]
"""


def orchestrator(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd, capture_output=True, text=True)


def refused(run: subprocess.CompletedProcess, *words: str) -> None:
    """One line naming `words`, exit 2, no traceback."""
    assert run.returncode == 2, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr, run.stderr
    assert all(w in run.stderr for w in words), run.stderr


def build_foreign_fmu(folder: Path, name: str, script: str, ranges: dict[str, tuple[float, float]]) -> Path:
    """folder/name.fmu from a pythonfmu script, as another tool exports one (no shim), with what
    pythonfmu 0.7.0 leaves out of its model description and an exporter writes: the declared
    min/max of `ranges`, and outputs that depend on no input (states: no direct feedthrough)."""
    (folder / "src").mkdir()
    source = folder / "src" / f"{name.lower()}.py"
    source.write_text(script + SCRIPT_END)
    raw = FmuBuilder.build_FMU(source, dest=folder / "raw")
    with zipfile.ZipFile(raw) as archive:
        entries = {info.filename: archive.read(info) for info in archive.infolist() if not info.is_dir()}
    xml = entries["modelDescription.xml"].decode()
    for variable, (low, high) in ranges.items():
        xml, n = re.subn(rf'(name="{variable}"[^>]*>\s*<Real)', rf'\1 min="{low}" max="{high}"', xml, count=1)
        assert n == 1, xml
    xml, n = re.subn(r'<Unknown index="(\d+)"/>', r'<Unknown index="\1" dependencies=""/>', xml)
    assert n, xml
    entries["modelDescription.xml"] = xml.encode()
    with zipfile.ZipFile(folder / f"{name}.fmu", "w", zipfile.ZIP_DEFLATED) as target:
        for entry, data in entries.items():
            target.writestr(entry, data)
    return folder / f"{name}.fmu"


@pytest.fixture(scope="module")
def jacket_dir(tmp_path_factory) -> Path:
    """A folder with JacketCSTR.fmu (tau_j declared in TAU_J_RANGE) and the study loop.toml."""
    folder = tmp_path_factory.mktemp("jacket")
    build_foreign_fmu(folder, "JacketCSTR", JACKET, {"tau_j": TAU_J_RANGE})
    (folder / "loop.toml").write_text(LOOP)
    return folder


def independent_loop(times: np.ndarray, tau_j: float = TAU_J, plant_Da: float = NOMINAL["Da"]) -> dict[str, np.ndarray]:
    """The jacket loop in one solve_ivp: CA, T, Tj (Damkoehler number plant_Da), the observer's
    xhat1, xhat2 (Table 2, paper scaling, nominal model) and the FL law on the estimates, all in
    continuous time."""
    Da, b, gamma = NOMINAL["Da"], NOMINAL["b"], NOMINAL["gamma"]
    l1, l2 = TABLE2["L1"] / TABLE2["epsilon"], TABLE2["L2"] / TABLE2["epsilon"]

    def control(t, xh1, xh2):
        yr = REFERENCE["yr_offset"] + REFERENCE["yr_amplitude"] * math.sin(REFERENCE["yr_omega"] * t)
        dyr = REFERENCE["yr_amplitude"] * REFERENCE["yr_omega"] * math.cos(REFERENCE["yr_omega"] * t)
        # the FL law of eqs. 26-28 (docs/model.md), written out: v = dyr + k_e e cancels the model
        r = Da * (1.0 - xh1) * math.exp(gamma * xh2 / (gamma + xh2))
        return dyr + TABLE2["k_e"] * (yr - xh2) + xh2 + b * r

    def rhs(t, s):
        CA, T, Tj, xh1, xh2 = s
        u = control(t, xh1, xh2)
        d = DISTURBANCE["d_amplitude"] * math.sin(DISTURBANCE["d_omega"] * t)
        r = plant_Da * (1.0 - CA) * math.exp(gamma * T / (gamma + T))
        rh = Da * (1.0 - xh1) * math.exp(gamma * xh2 / (gamma + xh2))
        return (
            -CA + r,
            -T - b * r + Tj + d,
            (u - Tj) / tau_j,
            -xh1 + rh + l1 * (T - xh2),
            -xh2 - b * rh + u + l2 * (T - xh2),
        )

    solution = solve_ivp(rhs, (times[0], times[-1]), [0.0] * 5, t_eval=times, rtol=1e-10, atol=1e-12, max_step=0.01)
    assert solution.success, solution.message
    CA, T, Tj, xh1, xh2 = solution.y
    return {"plant.CA": CA, "plant.T": T, "observer.xhat1": xh1, "observer.xhat2": xh2}


def _columns(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        rows = list(csv.reader(f))
    data = np.array(rows[1:], dtype=float)
    return {name: data[:, k] for k, name in enumerate(rows[0])}


def test_simulate_a_study_of_another_plant_agrees_with_an_independent_integration(native_dir, jacket_dir):
    """`simulate --study` on the jacket plant: its roles give the metrics (e = yr - plant.T),
    and the co-simulation at step 0.001 follows the continuous loop: max |x - x_ref| after 1 s
    below 1e-3 for T, its estimate and CA (0.025 % of the reference level 4; the master's
    zero-order hold of u and y over a step moves them by O(step); measured 1.6e-4, 2.6e-4 and
    4.8e-5, while the same loop integrated with tau_j = 0.2 instead of 0.1 is 0.19 off in T)."""
    run = orchestrator(
        "simulate", "--fmu-dir", str(native_dir), "--study", "loop.toml", "--stop", "5", "--out", "sim", cwd=jacket_dir
    )
    assert run.returncode == 0, run.stderr
    assert "e = signals.yr - plant.T" in run.stdout
    metrics = json.loads((jacket_dir / "sim" / "metrics.json").read_text())["metrics"]
    samples = _columns(jacket_dir / "sim" / "result.csv")
    reference = independent_loop(samples["time"])
    late = samples["time"] >= 1.0
    for name, tolerance in (("plant.T", 1e-3), ("observer.xhat2", 1e-3), ("plant.CA", 1e-3)):
        error = np.max(np.abs(samples[name] - reference[name])[late])
        assert error < tolerance, (name, error)
    e = samples["signals.yr"] - samples["plant.T"]
    assert metrics["max_abs_e_after_2s"] == pytest.approx(np.max(np.abs(e[samples["time"] >= 2.0])), rel=1e-6)
    assert metrics["estimation_error"] > 0  # plant.CA and plant.T against the estimates
    assert {p.name for p in (jacket_dir / "sim").glob("*.png")} == {"states.png", "control.png", "tracking.png"}


@pytest.mark.parametrize(
    "old, new, words",
    [
        ('output = "plant.T"', 'output = "plant.x1"', ["signals.output = 'plant.x1'", "no variable 'x1'"]),
        ('output = "plant.T"', 'output = "plant.Tc"', ["signals.output = 'plant.Tc'", "an input", "controller.u"]),
        ('input = "controller.u"', 'input = "plant.tau_j"', ["signals.input = 'plant.tau_j'", "a parameter"]),
        ('"plant.CA" = "observer.xhat1"', '"plant.x1" = "observer.xhat1"', ["plant.x1", "no variable 'x1'"]),
    ],
)
def test_a_role_naming_a_missing_variable_or_one_of_the_wrong_causality_is_refused(
    native_dir, jacket_dir, tmp_path, old, new, words
):
    (tmp_path / "bad.toml").write_text(
        LOOP.replace(old, new).replace("JacketCSTR.fmu", str(jacket_dir / "JacketCSTR.fmu"))
    )
    run = orchestrator("simulate", "--fmu-dir", str(native_dir), "--study", "bad.toml", "--out", "never", cwd=tmp_path)
    refused(run, "bad.toml", *words)
    assert not (tmp_path / "never").exists()


@pytest.fixture(scope="module")
def tuned(native_dir, jacket_dir) -> dict:
    """`tune --study` of the jacket loop on a small budget (4 wolves x 3 iterations, 10 s), worst
    case over two jacket time constants; its tune.json."""
    run = orchestrator(
        "tune", "--study", "loop.toml", "--fmu-dir", str(native_dir), "--workers", "1", "--out", "tune", cwd=jacket_dir
    )
    assert run.returncode == 0, run.stderr
    assert "design model only" in run.stdout
    return json.loads((jacket_dir / "tune" / "tune.json").read_text())


def test_tune_a_study_beats_table_2_on_its_plant_and_certifies_the_design_model_only(native_dir, jacket_dir, tuned):
    """The tuned gains score a lower J than the paper's Table 2 design on the same objective (the
    jacket plant, worst over tau_j = 0.05 and 0.15, step 0.02); the certificate is the design
    model's (the CSTR of eqs. 4-5 with the HGO-FL law), and tune.json says so in words."""
    from orchestrator.objective import Objective
    from orchestrator.study import load_study
    from orchestrator.tune import TuneSettings, objective_spec

    settings = TuneSettings.from_study(load_study(jacket_dir / "loop.toml", native_dir))
    assert settings.controller == "fl" and settings.robust == "worst" and len(settings.plant_scenarios()) == 2
    with Objective(objective_spec(settings, native_dir)) as objective:
        table2 = objective.evaluate([TABLE2[g] for g in ("epsilon", "L1", "L2", "k_e")])
        best = objective.evaluate([tuned["best"][g] for g in ("epsilon", "L1", "L2", "k_e")])
    assert table2.status == best.status == "ok"
    assert pytest.approx(tuned["J"], rel=1e-12) == best.J and best.J < 0.95 * table2.J, (best.J, table2.J)
    certificate = tuned["certificate"]
    assert certificate["robust"] in (True, False)  # certified on the design model
    assert "design model only" in certificate["scope"] and "JacketCSTR" in certificate["scope"]
    assert tuned["settings"]["study"].endswith("loop.toml") and tuned["settings"]["gains"]["controller.k_e"] == [
        0.5,
        30,
    ]


@pytest.mark.parametrize(
    "old, new, words",
    [
        (
            '"controller.k_e" = [0.5, 30.0]',
            '"controller.k_x" = [0.5, 30.0]',
            ['tune.gains."controller.k_x"', "no variable 'k_x'"],
        ),
        ('"controller.k_e" = [0.5, 30.0]', '"controller.u" = [0.5, 30.0]', ['tune.gains."controller.u"', "an output"]),
        (
            '"controller.k_e" = [0.5, 30.0]',
            '"controller.k_e" = [-1.0, 30.0]',
            ['tune.gains."controller.k_e" = [-1, 30]', "outside its range"],
        ),
        ('{"plant.tau_j" = 0.05}', '{"plant.tau" = 0.05}', ["tune.scenarios[0]", "'tau'"]),
        ('{"plant.tau_j" = 0.15}', '{"plant.tau_j" = 5.0}', ["tune.scenarios[1]", "plant.tau_j = 5.0", "[0.001, 1]"]),
        ("iterations = 3", "iterations = 3\nrequirements = {peak_u = 60}", ["tune.requirements", "peak_u"]),
    ],
)
def test_bad_tune_tables_are_refused_before_anything_is_written(native_dir, jacket_dir, tmp_path, old, new, words):
    text = LOOP.replace(old, new).replace("JacketCSTR.fmu", str(jacket_dir / "JacketCSTR.fmu"))
    (tmp_path / "bad.toml").write_text(text)
    run = orchestrator("tune", "--study", "bad.toml", "--fmu-dir", str(native_dir), "--out", "never", cwd=tmp_path)
    refused(run, *words)
    assert not (tmp_path / "never").exists()


CAMPAIGN = """
[campaign]
runs = 2
sampler = "lhs"
seed = 3
stop = 3.0
ranges = {"plant.tau_j" = [0.05, 0.15], "plant.Da" = [0.065, 0.075]}

[[campaign.controllers]]
name = "mine"
parameters = {"observer.epsilon" = 0.1, "controller.k_e" = 10.0}
"""


def _rows(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def test_campaign_a_study_over_its_plants_parameters_agrees_with_an_independent_integration(
    native_dir, jacket_dir, tuned
):
    """`campaign --study` draws the jacket's own tau_j (and Da); with --tune twice (one tune
    file, so one optimizer and study) the designs are IGWO-loop and IGWO-loop-2, beside the
    study kind's named design (Table 2). Each Table 2 run's RMSE agrees with the independent
    integration of the loop at its draw within 1e-3 relative (the zero-order hold's O(step) over
    the 3 s run, start-up included); the report certifies the design model only, in words."""
    (jacket_dir / "campaign.toml").write_text(LOOP + CAMPAIGN)
    tune = str(jacket_dir / "tune" / "tune.json")
    run = orchestrator(
        "campaign", "--study", "campaign.toml", "--fmu-dir", str(native_dir), "--tune", tune, "--tune", tune,
        "--workers", "1", "--out", "camp", "--traces-csv", cwd=jacket_dir,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    rows = _rows(jacket_dir / "camp" / "runs.csv")
    assert sorted({r["controller"] for r in rows}) == ["HGO-FL (Table 2)", "IGWO-loop", "IGWO-loop-2"]
    assert all(r["status"] == "ok" for r in rows) and len(rows) == 6
    assert float(next(r for r in rows if r["controller"] == "IGWO-loop-2")["k_e"]) == tuned["best"]["k_e"]
    taus = []
    for row in (r for r in rows if r["controller"] == "HGO-FL (Table 2)"):
        draws = json.loads(row["draws"])
        taus.append(draws["plant.tau_j"])
        assert 0.05 <= draws["plant.tau_j"] <= 0.15
        times = np.linspace(0.0, 3.0, 301)
        reference = independent_loop(times, draws["plant.tau_j"], draws["plant.Da"])
        yr = REFERENCE["yr_offset"] + REFERENCE["yr_amplitude"] * np.sin(REFERENCE["yr_omega"] * times)
        rmse = float(np.sqrt(np.mean((yr - reference["plant.T"]) ** 2)))
        assert float(row["rmse"]) == pytest.approx(rmse, rel=1e-3)
    assert len(set(taus)) == 2
    trace = (jacket_dir / "camp" / "traces" / "IGWO_loop_2" / "run0.csv").read_text().splitlines()[0]
    assert trace == "time,signals.yr,plant.T,controller.u,plant.CA,plant.T,observer.xhat1,observer.xhat2"
    report = (jacket_dir / "camp" / "report.html").read_text()
    assert "certifies the design model only" in report and "JacketCSTR" in report
    # Issue 27 on this plant: each share's exact interval (0 of 2 failed: [0, 1 - 0.025^(1/2)]),
    # each row's stepping time and real-time factor, and the sensitivity record of the jacket's own
    # tau_j, which with 2 runs a controller says why it gives no rank correlation.
    summary = json.loads((jacket_dir / "camp" / "summary.json").read_text())
    for entry in summary["controllers"].values():
        assert entry["failed_share_ci"] == pytest.approx([0.0, 1 - 0.025**0.5], abs=1e-12)
    for row in rows:
        assert float(row["real_time_factor"]) == pytest.approx(3.0 / float(row["stepping_time_s"]), rel=1e-6)
    found = json.loads((jacket_dir / "camp" / "sensitivity.json").read_text())
    assert found["method"] == "rank_correlation" and set(found["parameters"]) == {"plant.tau_j", "plant.Da"}
    assert found["controllers"]["IGWO-loop"]["rmse"] == {"error": "2 runs gave a value; rank correlations need 3"}
    assert 'id="sensitivity"' in report and "n/a: 2 runs gave a value" in report


def test_a_study_design_by_fmu_parameters_takes_the_rest_from_its_kind(jacket_dir):
    """[[campaign.controllers]] name + parameters: the gains given by FMU parameter, the others
    the study kind's named design (Table 2 for the HGO-FL)."""
    from orchestrator.campaign import CampaignSettings
    from orchestrator.study import load_study

    (jacket_dir / "design.toml").write_text(LOOP + CAMPAIGN.replace('epsilon" = 0.1', 'epsilon" = 0.2'))
    (mine,) = CampaignSettings.from_study(load_study(jacket_dir / "design.toml")).controllers
    assert mine.name == "mine" and mine.kind == "fl"
    assert mine.parameters() == {
        "observer.epsilon": 0.2,
        "observer.L1": TABLE2["L1"],
        "observer.L2": TABLE2["L2"],
        "controller.k_e": 10.0,
        "observer.scaling": "paper",
    }


def test_tune_labels_name_the_design_and_stay_unique(tmp_path):
    """An EHGO-FL or PID tune of the built-in studies is not labelled -HGO; repeats get -2, -3."""
    from fmus.components.problem import CONTROLLER_KINDS
    from orchestrator.controllers import tune_labels

    paths = []
    for k, kind in enumerate(("fl", "ehgo", "pid", "pid", "pid")):
        best = dict(CONTROLLER_KINDS[kind].design)
        path = tmp_path / f"t{k}.json"
        path.write_text(json.dumps({"best": best, "settings": {"controller": kind, "optimizer": "igwo"}}))
        paths.append(path)
    assert tune_labels(paths) == ["IGWO-HGO", "IGWO-EHGO", "IGWO-PID", "IGWO-PID-2", "IGWO-PID-3"]


@pytest.mark.parametrize(
    "old, new, words",
    [
        (
            '"plant.tau_j" = [0.05, 0.15]',
            '"plant.tau_j" = [0.0, 0.15]',
            ["campaign.ranges.plant.tau_j = [0, 0.15]", "[0.001, 1]"],
        ),
        ('"plant.tau_j" = [0.05, 0.15]', '"plant.tau" = [0.05, 0.15]', ["campaign.ranges.plant.tau", "'tau'"]),
        ("seed = 3", "seed = 3\nrequirements = {peak_u = 60}", ["campaign.requirements", "peak_u"]),
        ('"controller.k_e" = 10.0', '"controller.k_x" = 10.0', ['campaign.controllers[0].parameters."controller.k_x"']),
    ],
)
def test_bad_campaign_tables_are_refused_before_anything_is_written(native_dir, jacket_dir, tmp_path, old, new, words):
    text = (LOOP + CAMPAIGN).replace(old, new).replace("JacketCSTR.fmu", str(jacket_dir / "JacketCSTR.fmu"))
    (tmp_path / "bad.toml").write_text(text)
    run = orchestrator("campaign", "--study", "bad.toml", "--fmu-dir", str(native_dir), "--out", "never", cwd=tmp_path)
    refused(run, "bad.toml", *words)
    assert not (tmp_path / "never").exists()


# --- a loop that is not a CSTR: a second-order plant under our PID --------------------------------

OSCILLATOR = '''
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class Oscillator(Fmi2Slave):
    """A damped second-order plant: pos'' = K force - 2 zeta omega pos' - omega^2 pos."""

    author = "another tool"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.K, self.zeta, self.omega = 1.0, 0.7, 2.0
        self.force, self.pos, self.vel = 0.0, 0.0, 0.0
        for name in ("K", "zeta", "omega"):
            self.register_variable(
                Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
            )
        self.register_variable(Real("force", causality=Fmi2Causality.input))
        for name in ("pos", "vel"):
            self.register_variable(Real(name, causality=Fmi2Causality.output))

    def rhs(self, pos, vel):
        return vel, self.K * self.force - 2.0 * self.zeta * self.omega * vel - self.omega**2 * pos

    def do_step(self, current_time, step_size):
        self.pos, self.vel = x = rk4(self.rhs, (self.pos, self.vel), step_size / 4, 4)
        return all(math.isfinite(v) for v in x)
'''

PID_LOOP = """connections = [
  "signals.yr -> controller.yr",
  "plant.pos -> controller.y",
  "controller.u -> plant.force",
]

[components]
signals = "Signals"
controller = "PIDController"
plant = "Oscillator.fmu"

[experiment]
stop = 10.0
step = 0.001
output_interval = 0.01

[signals]
reference = "signals.yr"
output = "plant.pos"
input = "controller.u"
transient = 3.0

[tune]
population = 4
iterations = 3
scenarios = [{"plant.zeta" = 0.5}, {"plant.zeta" = 0.9}]
weights = {itae = 1.0, effort = 0.001}

[tune.gains]
"controller.Kp" = [0.5, 10.0]
"controller.Ki" = [0.0, 10.0]
"controller.Kd" = [0.0, 2.0]

[campaign]
runs = 2
sampler = "lhs"
stop = 3.0
ranges = {"plant.zeta" = [0.5, 0.9], "plant.omega" = [1.8, 2.2]}
"""


@pytest.fixture(scope="module")
def oscillator_dir(tmp_path_factory) -> Path:
    """A folder with Oscillator.fmu (zeta declared in [0.05, 2]) and the PID study loop.toml."""
    folder = tmp_path_factory.mktemp("oscillator")
    build_foreign_fmu(folder, "Oscillator", OSCILLATOR, {"zeta": (0.05, 2.0)})
    (folder / "loop.toml").write_text(PID_LOOP)
    return folder


def independent_pid_loop(times: np.ndarray, Kp: float, Ki: float, Kd: float, zeta: float = 0.7, omega: float = 2.0):
    """The PID loop in one solve_ivp: pos, vel, the integral of e and the filtered e (Tf = 0.01,
    as the PID FMU's default), u = Kp e + Ki int e + Kd (e - e_f) / Tf on e = yr - pos."""
    K, Tf = 1.0, 0.01

    def rhs(t, s):
        pos, vel, z, ef = s
        e = REFERENCE["yr_offset"] + REFERENCE["yr_amplitude"] * math.sin(REFERENCE["yr_omega"] * t) - pos
        u = Kp * e + Ki * z + Kd * (e - ef) / Tf
        return vel, K * u - 2.0 * zeta * omega * vel - omega**2 * pos, e, (e - ef) / Tf

    start = [0.0, 0.0, 0.0, REFERENCE["yr_offset"]]  # the FMU starts e_f at e(0): no derivative kick
    solution = solve_ivp(rhs, (times[0], times[-1]), start, t_eval=times, rtol=1e-10, atol=1e-12, max_step=0.005)
    assert solution.success, solution.message
    return {"plant.pos": solution.y[0]}


def test_a_pid_study_of_a_non_cstr_plant_simulates_tunes_and_campaigns(native_dir, oscillator_dir):
    """simulate: the co-simulation follows the continuous PID loop (max |pos - pos_ref| after
    1 s below 1e-2, 0.25 % of the reference level; measured 6.3e-3: the PID FMU integrates e by
    forward Euler and holds u over each step of 0.001); tune: the tuned PID beats the PID
    baseline (Kp 8, Ki 20, Kd 0) on the worst of two dampings by more than half (measured J 7.8
    against 55.8), and the certificate says "not applicable" and why; campaign: the plant's own
    zeta and omega drawn, each run's RMSE the independent loop's at its draw within 1 %."""
    from fmus.components.problem import PID_BASELINE
    from orchestrator.campaign import CampaignSettings, run_campaign
    from orchestrator.controllers import ControllerSpec
    from orchestrator.objective import Objective
    from orchestrator.study import load_study
    from orchestrator.tune import TuneSettings, objective_spec

    fmus = ["--fmu-dir", str(native_dir)]
    run = orchestrator("simulate", *fmus, "--study", "loop.toml", "--stop", "5", "--out", "sim", cwd=oscillator_dir)
    assert run.returncode == 0, run.stderr
    samples = _columns(oscillator_dir / "sim" / "result.csv")
    reference = independent_pid_loop(samples["time"], PID_BASELINE["Kp"], PID_BASELINE["Ki"], PID_BASELINE["Kd"])
    late = samples["time"] >= 1.0
    assert np.max(np.abs(samples["plant.pos"] - reference["plant.pos"])[late]) < 1e-2
    metrics = json.loads((oscillator_dir / "sim" / "metrics.json").read_text())["metrics"]
    assert metrics["estimation_error"] is None  # no estimates role: not a number
    assert {p.name for p in (oscillator_dir / "sim").glob("*.png")} == {"control.png", "tracking.png"}

    run = orchestrator("tune", *fmus, "--study", "loop.toml", "--workers", "1", "--out", "tune", cwd=oscillator_dir)
    assert run.returncode == 0, run.stderr
    tuned = json.loads((oscillator_dir / "tune" / "tune.json").read_text())
    assert tuned["certificate"]["robust"] is None and "not of a PID" in tuned["certificate"]["reason"]
    assert "not applicable" in run.stdout
    settings = TuneSettings.from_study(load_study(oscillator_dir / "loop.toml", native_dir))
    with Objective(objective_spec(settings, native_dir)) as objective:
        baseline = objective.evaluate([PID_BASELINE[g] for g in ("Kp", "Ki", "Kd")])
        best = objective.evaluate([tuned["best"][g] for g in ("Kp", "Ki", "Kd")])
    assert best.status == baseline.status == "ok" and best.J < 0.5 * baseline.J, (best.J, baseline.J)

    # The campaign through run_campaign, in this process: the command line's (and its report's
    # CPU) is the jacket study's test.
    study = load_study(oscillator_dir / "loop.toml", native_dir)
    tuned_pid = ControllerSpec.from_dict({"name": "tuned", "tune": "tune/tune.json"}, oscillator_dir, 0)
    settings = CampaignSettings.from_study(study)
    settings = CampaignSettings.from_study(study, controllers=(tuned_pid, *settings.controllers))
    run_campaign(settings, oscillator_dir / "camp", fmu_dir=native_dir, stream=io.StringIO())
    rows = _rows(oscillator_dir / "camp" / "runs.csv")
    assert sorted({r["controller"] for r in rows}) == ["PID", "tuned"] and all(r["status"] == "ok" for r in rows)
    times = np.linspace(0.0, 3.0, 301)
    yr = REFERENCE["yr_offset"] + REFERENCE["yr_amplitude"] * np.sin(REFERENCE["yr_omega"] * times)
    for row in rows:
        draws = json.loads(row["draws"])
        gains = [float(row[g]) for g in ("Kp", "Ki", "Kd")]
        reference = independent_pid_loop(times, *gains, zeta=draws["plant.zeta"], omega=draws["plant.omega"])
        rmse = float(np.sqrt(np.mean((yr - reference["plant.pos"]) ** 2)))
        assert float(row["rmse"]) == pytest.approx(rmse, rel=1e-2), row["controller"]
    summary = json.loads((oscillator_dir / "camp" / "summary.json").read_text())
    assert "estimation_error" not in summary["controllers"]["PID"]["metrics"]  # left out: no estimates role


def test_a_weight_or_requirement_on_a_role_the_study_lacks_is_refused(native_dir, oscillator_dir, tmp_path):
    for old, new, words in (
        ("effort = 0.001}", "effort = 0.001, estimation = 1.0}", ["tune.weights.estimation = 1.0", "estimates"]),
        ("iterations = 3", "iterations = 3\nrequirements = {estimation_rmse = 0.1}", ["estimation_rmse", "estimates"]),
    ):
        text = PID_LOOP.replace(old, new).replace("Oscillator.fmu", str(oscillator_dir / "Oscillator.fmu"))
        (tmp_path / "bad.toml").write_text(text)
        run = orchestrator("tune", "--study", "bad.toml", "--fmu-dir", str(native_dir), "--out", "never", cwd=tmp_path)
        refused(run, "bad.toml", *words)
        assert not (tmp_path / "never").exists()


# --- gains that are no design kind's: any FMU parameters, searched in a plain space ---------------

PI_GAINS = """
[parameters]              # the start point: a slow PI, Kd fixed at 0
controller = {Kp = 1.0, Ki = 0.5, Kd = 0.0}
"""


def _pi_study(folder: Path, gains: str) -> Path:
    """The oscillator's PID study tuning `gains` (a [tune.gains] body) from the start point PI_GAINS."""
    head, rest = PID_LOOP.split("[tune.gains]\n")
    text = head + "[tune.gains]\n" + gains + "\n" + rest[rest.index("[campaign]") :] + PI_GAINS
    path = folder / "pi.toml"
    path.write_text(text.replace("Oscillator.fmu", str(folder.parent / "Oscillator.fmu")))
    return path


def test_a_study_tunes_any_fmu_parameters_and_campaigns_the_tuned_design(native_dir, oscillator_dir):
    """[tune.gains] with only the PID's Kp and Ki (Kd fixed by the study) is no design kind's gain
    set: it is searched linearly in its ranges, tune.json names the gains by component.parameter
    and its certificate says "not applicable" and why; the tuned design scores a lower J than the
    study's start point on the same objective (worst over two dampings); `campaign --tune` runs
    it, each run's RMSE the independent PID loop's at its draw and the tuned gains within 1 %."""
    from orchestrator.objective import Objective
    from orchestrator.study import load_study
    from orchestrator.tune import TuneSettings, objective_spec

    (oscillator_dir / "pi").mkdir()
    study = _pi_study(oscillator_dir / "pi", '"controller.Kp" = [0.5, 10.0]\n"controller.Ki" = [0.0, 10.0]\n')
    fmus = ["--fmu-dir", str(native_dir)]
    run = orchestrator("tune", *fmus, "--study", str(study), "--workers", "1", "--out", "tune", cwd=study.parent)
    assert run.returncode == 0, run.stderr
    assert "not applicable" in run.stdout
    assert (study.parent / "tune" / "gains.png").stat().st_size > 0  # its columns named controller.Kp, ...
    refused(orchestrator("export-fmu", "--tune", "tune/tune.json", "--out", "x.fmu", cwd=study.parent), "--study")
    tuned = json.loads((study.parent / "tune" / "tune.json").read_text())
    assert list(tuned["best"]) == ["controller.Kp", "controller.Ki"] and tuned["settings"]["controller"] == "parameters"
    assert tuned["space"]["log_scaled"] == [] and tuned["space"]["bounds"]["controller.Ki"] == [0.0, 10.0]
    certificate = tuned["certificate"]
    assert certificate["robust"] is None and certificate["reason"].startswith("not applicable")
    assert "controller.Kp, controller.Ki" in certificate["reason"]
    settings = TuneSettings.from_study(load_study(study, native_dir))
    with Objective(objective_spec(settings, native_dir)) as objective:
        start = objective.evaluate([1.0, 0.5])
        best = objective.evaluate(list(tuned["best"].values()))
    assert start.status == best.status == "ok"
    assert pytest.approx(tuned["J"], rel=1e-12) == best.J and best.J < 0.5 * start.J, (best.J, start.J)

    run = orchestrator(
        "campaign", *fmus, "--study", str(study), "--tune", "tune/tune.json", "--workers", "1", "--no-report",
        "--out", "camp", cwd=study.parent,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    rows = _rows(study.parent / "camp" / "runs.csv")
    assert {r["controller"] for r in rows} == {"IGWO-pi"} and len(rows) == 2
    times = np.linspace(0.0, 3.0, 301)
    yr = REFERENCE["yr_offset"] + REFERENCE["yr_amplitude"] * np.sin(REFERENCE["yr_omega"] * times)
    for row in rows:
        draws = json.loads(row["draws"])
        gains = tuned["best"]["controller.Kp"], tuned["best"]["controller.Ki"], 0.0
        reference = independent_pid_loop(times, *gains, zeta=draws["plant.zeta"], omega=draws["plant.omega"])
        assert float(row["rmse"]) == pytest.approx(
            float(np.sqrt(np.mean((yr - reference["plant.pos"]) ** 2))), rel=1e-2
        )


@pytest.mark.parametrize(
    "gains, words",
    [
        (
            '"controller.Kp" = [0.5, 10.0]\n"controller.Kx" = [0.0, 1.0]\n',
            ['tune.gains."controller.Kx"', "no variable 'Kx'"],
        ),
        (
            '"controller.Kp" = [0.5, 10.0]\n"plant.zeta" = [0.01, 1.0]\n',
            ['tune.gains."plant.zeta" = [0.01, 1]', "outside its range", "[0.05, 2]"],
        ),
    ],
)
def test_gains_naming_an_unknown_parameter_or_a_range_outside_the_declared_one_are_refused(
    native_dir, oscillator_dir, tmp_path, gains, words
):
    (tmp_path / "study").mkdir()
    (tmp_path / "Oscillator.fmu").symlink_to(oscillator_dir / "Oscillator.fmu")
    study = _pi_study(tmp_path / "study", gains)
    run = orchestrator("tune", "--study", str(study), "--fmu-dir", str(native_dir), "--out", "never", cwd=tmp_path)
    refused(run, *words)
    assert not (tmp_path / "never").exists()


def test_export_fmu_of_a_study_exposes_its_roles_and_follows_the_master(native_dir, jacket_dir, tmp_path):
    """`export-fmu --study` of the jacket loop: the container's outputs are the study's roles,
    named as their variables (the output T, the input u, the reference yr, the estimates, the
    true state CA; plant.T once; the disturbance d the reference's component feeds the plant),
    described by role; fmpy.simulate_fmu of it follows the master's Gauss-Seidel samples to first
    order in the step (the container's coupling is neither master mode: orchestrator.interop.container)."""
    import fmpy

    from orchestrator.cosim.master import CoSimulation
    from orchestrator.cosim.system import Experiment
    from orchestrator.study import load_study

    out = tmp_path / "Jacket.fmu"
    run = orchestrator(
        "export-fmu", "--study", "loop.toml", "--fmu-dir", str(native_dir), "--out", str(out), cwd=jacket_dir
    )
    assert run.returncode == 0, run.stderr
    md = fmpy.read_model_description(str(out))
    outputs = {v.name: v.description for v in md.modelVariables if v.causality == "output"}
    sources = {"T": "plant.T", "u": "controller.u", "yr": "signals.yr", "xhat1": "observer.xhat1"}
    sources.update({"xhat2": "observer.xhat2", "CA": "plant.CA", "d": "signals.d"})
    assert list(outputs) == list(sources)
    assert outputs["T"] == "measured plant output (plant.T)" and outputs["CA"] == "plant.CA, the true state (plant.CA)"
    assert outputs["xhat1"] == "observer estimate of CA (observer.xhat1)" and outputs["d"] == "disturbance (signals.d)"
    container = fmpy.simulate_fmu(str(out), stop_time=3.0, output_interval=0.01, output=list(sources))
    with CoSimulation(load_study(jacket_dir / "loop.toml", native_dir).system) as cosim:
        master = cosim.run({}, Experiment(0.0, 3.0, 0.001, 0.01, "gauss-seidel")).samples
    assert np.allclose(container["time"], master["time"], rtol=0, atol=1e-9)
    differences = {name: float(np.max(np.abs(container[name] - master[source]))) for name, source in sources.items()}
    # Measured: T 7.6e-3, u 3.7e-2, xhat1 1.9e-3, xhat2 1.7e-2, CA 1.2e-3 (the paper loop's
    # container: y 4.7e-3, u 1.1e-2, xhat2 2.2e-2); the bounds twice that; yr and d are of time.
    bounds = {"T": 0.015, "u": 0.075, "xhat1": 0.004, "xhat2": 0.035, "CA": 0.0025, "yr": 0.0, "d": 0.0}
    assert all(differences[name] <= bound for name, bound in bounds.items()), differences


def _tune_study(native_dir: Path, folder: Path, name: str, text: str) -> None:
    """`tune --study NAME.toml` of `text` in folder on one worker, no figures, into folder/NAME."""
    (folder / f"{name}.toml").write_text(text)
    run = orchestrator(
        "tune", "--study", f"{name}.toml", "--fmu-dir", str(native_dir), "--workers", "1", "--no-figures",
        "--out", name, cwd=folder,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr


def test_a_front_and_a_shorter_horizon_first_tune_a_study_of_another_plant(native_dir, jacket_dir):
    """Issue 28's tunes on a plant this project did not write (the jacket loop, output plant.T):
    a two-objective front whose feasible designs none dominates (checked pairwise here), one
    chosen; and fidelity_stops scoring every candidate over 1 s and the promoted half over the
    whole 4 s, each level's runs and simulated time as the budget and the two scenarios give."""
    short = LOOP.replace("stop = 10.0", "stop = 4.0")  # the tune's horizon (the experiment's is 20 s)
    # k_e from 5: a softer design's certificate takes thousands of the proof's sub-boxes (10-30 s)
    text = short.replace("[tune]\n", '[tune]\nobjectives = ["itae", "effort"]\n')
    text = text.replace('"controller.k_e" = [0.5, 30.0]', '"controller.k_e" = [5.0, 30.0]')
    _tune_study(native_dir, jacket_dir, "front", text)
    rows = [r for r in _rows(jacket_dir / "front" / "front.csv") if r["feasible"] == "1"]
    points = np.array([[float(r["itae"]), float(r["effort"])] for r in rows])
    assert len(points) >= 2 and sum(r["chosen"] == "1" for r in rows) == 1
    for p in points:
        assert not np.any(np.all(points <= p, axis=1) & np.any(points < p, axis=1)), p
    text = short.replace("[tune]\n", "[tune]\nfidelity = [0.02, 0.02]\nfidelity_stops = [1.0, 4.0]\npromote = 0.5\n")
    _tune_study(native_dir, jacket_dir, "fidelity", text)
    levels = json.loads((jacket_dir / "fidelity" / "tune.json").read_text())["fidelity"]["per_step"]
    # 4 wolves x 3 iterations, half promoted, each design over the 2 scenarios of tau_j
    assert [(lv["stop"], lv["evaluations"], lv["simulated_s"]) for lv in levels] == [(1.0, 12, 24.0), (4.0, 6, 48.0)]
    run = orchestrator(
        "tune", "--study", "fidelity.toml", "--fmu-dir", str(native_dir), "--workers", "2", "--no-figures",
        "--out", "fidelity2", cwd=jacket_dir,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    serial, pooled = (_rows(jacket_dir / d / "evaluations.csv") for d in ("fidelity", "fidelity2"))
    for row in (*serial, *pooled):
        row.pop("wall_time_s")  # a measurement; every other column is a result
    assert serial == pooled  # two workers, each taking its chunk of a level's runs, change nothing


@pytest.mark.parametrize("aggregate", ["worst", "mean"])
def test_the_compiled_cores_looks_prune_and_stop_runs_of_another_plant_as_the_python_monitor(
    native_dir, jacket_dir, tmp_path, aggregate
):
    """The compiled core makes the pruning monitor's looks itself (issue 29): on the jacket loop,
    recording some outputs in another order, over two scenarios, its evaluations are the Python
    loop's and monitor's to the bit (J, terms, status, reason, simulated time): unpruned, pruned in
    the first scenario, pruned in the second by the first's score, and stopped as diverged."""
    from dataclasses import replace

    from orchestrator.objective import Objective, ObjectiveSpec
    from orchestrator.study import load_study

    record = 'record = ["plant.T", "controller.u", "signals.yr", "observer.xhat2", "plant.CA", "observer.xhat1"]\n'
    (tmp_path / "loop.toml").write_text(record + LOOP.replace("JacketCSTR.fmu", str(jacket_dir / "JacketCSTR.fmu")))
    system = load_study(tmp_path / "loop.toml", native_dir).system
    gains = {"epsilon": "observer.epsilon", "L1": "observer.L1", "L2": "observer.L2", "k_e": "controller.k_e"}
    experiment = replace(system.experiment, stop=2.0, step=0.005, output_interval=0.01)
    scenarios = [{"plant.tau_j": 0.05}, {"plant.tau_j": 0.15}]
    designs = [[0.1, 10.0, 100.0, 5.0], [0.05, 20.0, 200.0, 2.0], [0.2, 5.0, 50.0, 10.0]]

    def evaluations(stepper: str, divergence: float = math.inf) -> list[dict]:
        loop = replace(system, roles=replace(system.roles, divergence=divergence))
        spec = ObjectiveSpec(
            loop, gains, experiment=experiment, scenarios=scenarios, aggregate=aggregate, stepper=stepper
        )
        with Objective(replace(spec, scenarios=scenarios[:1])) as first:
            first_J = first.evaluate(designs[0]).J  # the first scenario's score of design 0
        with Objective(spec) as objective:
            assert objective.watch is not None  # the compiled core looks; the Python loop calls the monitor
            objective.monitor_every = 30  # a look every 0.3 s of the 2 s
            full = [objective.evaluate(theta) for theta in designs]
            bounds = [0.2 * full[0].J, 0.95 * full[1].J, full[2].J * 2, 0.999 * first_J]
            pruning = zip([*designs, designs[0]], bounds, strict=True)
            runs = [*full, *(objective.evaluate(theta, bound) for theta, bound in pruning)]
        return [{k: v for k, v in e.to_dict().items() if k not in ("wall_time_s", "stepping_time_s")} for e in runs]

    compiled, python = evaluations("compiled"), evaluations("python")
    assert compiled == python
    assert [e["status"] for e in compiled[:6]] == ["ok", "ok", "ok", "pruned", "pruned", "ok"], compiled
    assert compiled[3]["simulated_s"] < 2.0 < compiled[4]["simulated_s"] < 4.0  # the first scenario, the second
    assert compiled[5]["J"] == compiled[2]["J"] and compiled[5]["terms"] == compiled[2]["terms"]
    if aggregate == "worst":  # the first scenario passed the bound after its last look: the second's first look
        assert compiled[6]["status"] == "pruned" and compiled[6]["simulated_s"] == pytest.approx(2.0 + 0.29)
    compiled, python = evaluations("compiled", 3.5), evaluations("python", 3.5)  # |plant.T| passes 3.5 (yr about 4)
    assert compiled == python
    assert compiled[0]["status"] == "failed" and "|plant.T| > 3.5" in compiled[0]["reason"], compiled[0]
