"""The sampled-data loop (tuning.sampled) against independent computations: finite differences of
the FMUs' own step functions composed in the master's order, iterations of that nonlinear map,
and the real native FMUs run by `orchestrator simulate` just below and above max_stable_step."""

import csv
import math
import subprocess
import sys

import numpy as np
import pytest

from fmus.components import equations as eq
from fmus.components.problem import EHGO_TUNED, TABLE2
from tuning import proof, sampled

POINT = (0.065, 7.8, 21.0, 3.9)  # a plant of the box, off its centre


def step_map(s, q, gains, h, extended):
    """One communication step of the loop as the master runs it (Gauss-Seidel: controller, plant,
    observer), from the equations the FMUs run: u held, the observer sees the plant's new y."""
    Da, b, gamma, yr = q
    Da_n, b_n, g_n = gains.nominal
    sh = s[4] if extended else 0.0
    u = eq.fl_control(s[2], s[3], yr, 0.0, Da_n, b_n, g_n, gains.k_e, -math.inf, math.inf, sh)
    x1, x2 = eq.rk4_plant(s[0], s[1], u, 0.0, Da, b, gamma, h, 1)
    if extended:
        n = eq.extended_observer_substeps(h, gains.l1, gains.l2, gains.l3, 0)
        observer = eq.rk4_extended_observer(s[2], s[3], sh, x2, u, Da_n, b_n, g_n, gains.l1, gains.l2, gains.l3, h, n)
    else:
        observer = eq.advance_observer(s[2], s[3], x2, u, Da_n, b_n, g_n, gains.l1, gains.l2, h, 0)
    return np.array([x1, x2, *observer])


@pytest.mark.parametrize("kind, design", [("fl", TABLE2), ("ehgo", EHGO_TUNED)])
@pytest.mark.parametrize("h", [0.001, 0.02, 0.0201])  # 0.0201: the HGO's ETDRK4 takes two substeps
def test_the_linearization_is_the_fmus_own_step(kind, design, h):
    model = proof.loop_model(kind, design)
    z = model.equilibrium(POINT[3], POINT[:3], model.gains)
    extended = kind == "ehgo"
    assert np.max(np.abs(step_map(z, POINT, model.gains, h, extended) - z)) < 1e-12  # a fixed point
    eps = 1e-7
    columns = [
        (
            step_map(z + eps * e, POINT, model.gains, h, extended)
            - step_map(z - eps * e, POINT, model.gains, h, extended)
        )
        / (2 * eps)
        for e in np.eye(len(z))
    ]
    expected = np.sort_complex(np.linalg.eigvals(np.array(columns).T))
    np.testing.assert_allclose(np.sort_complex(sampled.multipliers(model, z, POINT, h)), expected, atol=1e-6)


def test_max_stable_step_decays_below_and_grows_above_in_the_nonlinear_map():
    """EHGO-FL tuned: max_stable_step 0.01656 at the nominal plant (docs/certificate.md); the
    nonlinear step map from the equilibrium plus 1e-6 in x2 decays at 0.016 and grows at 0.017."""
    limit = sampled.max_stable_step("ehgo", EHGO_TUNED)
    assert round(limit, 5) == 0.01656
    model = proof.loop_model("ehgo", EHGO_TUNED)
    q = (*model.gains.nominal, 4.0)
    z = model.equilibrium(q[3], q[:3], model.gains)
    for h, grows in ((0.016, False), (0.017, True)):
        s = z + np.array([0.0, 1e-6, 0.0, 0.0, 0.0])
        for _ in range(60):
            s = step_map(s, q, model.gains, h, True)
        assert bool(np.max(np.abs(s - z)) > 1e-5) is grows, h  # 60 steps: x 0.95^60 = 0.05 or 1.33^60 = 3e7


@pytest.fixture(scope="module")
def ehgo_runs(native_dir, tmp_path_factory):
    """`orchestrator simulate --controller ehgo` with the native FMUs at 0.016 and 0.017, started at the
    nominal equilibrium with x2 off by 1e-4, constant yr = 4, no disturbance."""
    Da, gamma = 0.07, 20.0
    x1 = Da * math.exp(gamma * 4 / (gamma + 4)) / (1 + Da * math.exp(gamma * 4 / (gamma + 4)))
    sets = {
        "signals.yr_amplitude": 0,
        "signals.d_amplitude": 0,
        "plant.x1_0": x1,
        "plant.x2_0": 4.0001,
        "observer.xhat1_0": x1,
        "observer.xhat2_0": 4.0,
        **{f"observer.{n}": EHGO_TUNED[n] for n in ("epsilon", "L1", "L2", "L3")},
        "controller.k_e": EHGO_TUNED["k_e"],
    }
    runs = {}
    for h, stop in ((0.016, 3.2), (0.017, 3.4)):
        out = tmp_path_factory.mktemp(f"ehgo{h}")
        args = ["simulate", "--controller", "ehgo", "--step", str(h), "--stop", str(stop), "--output-interval", str(h)]
        args += ["--fmu-dir", str(native_dir), "--out", str(out), "--no-figures"]
        args += [f"--set={k}={v!r}" for k, v in sets.items()]
        run = subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], capture_output=True, text=True)
        with open(out / "result.csv") as f:
            rows = list(csv.DictReader(f))
        runs[h] = (run, [abs(float(r["plant.y"]) - 4.0) for r in rows])
    return runs


def test_the_real_fmus_decay_below_and_diverge_above_with_the_warning(ehgo_runs):
    below, errors_below = ehgo_runs[0.016]
    assert below.returncode == 0 and "max_stable_step" not in below.stderr
    assert errors_below[-1] < 1e-2 * max(errors_below[:5])  # the perturbation dies out
    above, errors_above = ehgo_runs[0.017]
    warnings = [line for line in above.stderr.splitlines() if "max_stable_step 0.01656" in line]
    assert len(warnings) == 1 and warnings[0].startswith("warning: step 0.017 is above")
    assert above.returncode == 1 or max(errors_above) > 1.0  # it grows until the run fails


def test_table2_is_stable_at_every_step_used_and_the_hgo_limit_is_far():
    """Table 2 (HGO-FL): stable at the nominal plant at every step up to the scan's 0.1, no
    warning at 0.02; its limit is 0.4193 (docs/certificate.md), checked by the spectral radius."""
    assert sampled.max_stable_step("fl", TABLE2) == 0.1  # the scan's end: none unstable
    assert sampled.step_warning("fl", TABLE2, 0.02) is None
    assert sampled.spectral_radius("fl", TABLE2, 0.415) < 1.0 < sampled.spectral_radius("fl", TABLE2, 0.423)


def test_table2_sampled_at_the_tuning_step_is_proven_over_a_sub_box():
    """The box proof of Table 2's loop sampled at 0.02 (Schur, rigorous), here over yr in [3.9, 4.1]
    to stay cheap; over the whole box it is a proof too (docs/certificate.md, about 11 s)."""
    verdict = sampled.certify_sampled("fl", TABLE2, 0.02, yr_range=(3.9, 4.1))
    assert verdict.verdict == "proof" and verdict.to_dict()["rigorous"] is True
    assert verdict.sampled_max_real_part < 0


def test_the_ehgo_design_at_0_02_is_refused_at_the_nominal_plant():
    """EHGO-FL tuned at step 0.02 (above 0.01656): a counterexample with |mu| > 1 (rate > 0)."""
    verdict = sampled.certify_sampled("ehgo", EHGO_TUNED, 0.02)
    assert verdict.verdict == "counterexample"
    assert verdict.counterexample["max_real_part"] > 0 and verdict.counterexample["gamma"] == 20.0


@pytest.fixture(scope="module")
def ehgo_tune_record():
    """tune.json's certificate of the EHGO-FL tuned design for a tune at step 0.02."""
    from orchestrator.tune import TuneSettings, _certificate

    return _certificate(TuneSettings(controller="ehgo", step=0.02), dict(EHGO_TUNED))


def test_the_tune_warns_in_one_line_when_its_step_is_above_max_stable_step(ehgo_tune_record):
    """A tune of the EHGO-FL design at step 0.02: tune.json's certificate carries the sampled loop's
    max_stable_step and the warning, and the tune's closing lines end with it (orchestrator.cli)."""
    from types import SimpleNamespace

    from orchestrator.cli import tune_summary
    from orchestrator.tune import TuneSettings, _certificate

    settings = TuneSettings(controller="ehgo", step=0.02)
    record = ehgo_tune_record
    sampled_record = record["sampled"]
    assert round(sampled_record["max_stable_step_nominal"], 5) == 0.01656
    assert sampled_record["steps"]["0.02"]["stable"] is False and sampled_record["steps"]["0.001"]["stable"] is True
    result = SimpleNamespace(
        best=dict(EHGO_TUNED),
        certificate=record,
        J=1.0,
        fine_step=SimpleNamespace(J=1.0),
        nfev=1,
        wall_time_s=1.0,
        evaluations_per_s=1.0,
        pruning=SimpleNamespace(runs_pruned=0, wall_time_saved_s_estimate=0.0),
        space=SimpleNamespace(name="paper"),
        observer=None,
        poles=[],
        at_bounds=[],
        requirements={},
    )
    lines = tune_summary(result, settings)
    assert lines[-1] == sampled_record["warning"] and lines[-1].startswith("warning: step 0.02 is above")
    assert sum("max_stable_step" in line for line in lines) == 1
    assert _certificate(TuneSettings(controller="ehgo"), dict(EHGO_TUNED))["sampled"]["warning"] is None  # 0.002


def test_the_report_shows_the_sampled_loop_of_a_tunes_certificate(ehgo_tune_record):
    """The campaign report's certificate section (analysis.report) of a tune.json's record: the
    nominal spectral radius per step, max_stable_step and the warning."""
    from analysis.report import _proof

    page = "".join(_proof(ehgo_tune_record))
    assert "sampled-data loop at step 0.02 (nominal plant)" in page and "UNSTABLE" in page
    assert ">0.01656</td>" in page and "warning: step 0.02 is above max_stable_step" in page


def test_the_warning_is_for_the_certified_loops_at_their_default_integrators(capsys):
    """warn_for_system: one line for the EHGO-FL loop at 0.02 with the tuned gains; none at 0.002,
    none for the PID loop, none when the observer's substeps are set (another integrator)."""
    from dataclasses import replace

    from orchestrator.systems import builtin_system

    gains = {f"observer.{n}": EHGO_TUNED[n] for n in ("epsilon", "L1", "L2", "L3")} | {"controller.k_e": 9.4696}
    ehgo = builtin_system("ehgo").with_parameters(gains)

    def warned(system, step) -> str:
        sampled.warn_for_system(replace(system, experiment=replace(system.experiment, step=step, output_interval=step)))
        return capsys.readouterr().err

    line = warned(ehgo, 0.02)
    assert line.count("\n") == 1 and "step 0.02 is above max_stable_step 0.01656" in line
    assert warned(ehgo, 0.002) == ""
    assert warned(builtin_system("pid"), 0.02) == ""
    assert warned(ehgo.with_parameters({"observer.nsub": 50}), 0.02) == ""
    assert warned(ehgo.with_parameters({"observer.epsilon": 0.0}), 0.02) == ""  # the FMU refuses it, not this
