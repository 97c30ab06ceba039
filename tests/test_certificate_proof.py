"""The certificate that is a proof (tuning.proof), checked against independent computations:
numpy eigenvalues of the linearized loop (tuning.robust's float model) on dense grids of the box."""

import itertools
import json

import numpy as np
import pytest

from fmus.components.problem import EHGO_TUNED, NOMINAL, TABLE2
from tuning import proof
from tuning.robust import DEFAULT_BOX, certify, certify_design

BOUNDS = [DEFAULT_BOX["Da"], DEFAULT_BOX["b"], DEFAULT_BOX["gamma"], (3.5, 4.5)]


@pytest.fixture(scope="module")
def table2():
    return certify(**TABLE2)  # the default method: the proof


@pytest.fixture(scope="module")
def ehgo():
    return certify_design("ehgo", EHGO_TUNED)


def grid(n: int) -> list[tuple[float, ...]]:
    return list(itertools.product(*(np.linspace(lo, hi, n) for lo, hi in BOUNDS)))


def test_table2_is_proven_within_10_s_with_the_stated_margin(table2):
    """docs/certificate.md: Table 2's proof, rigorous, every root's real part <= -0.50 over the box
    (sampled estimate -2.02), in at most 10 s on one core."""
    record = table2.to_dict()
    assert json.loads(json.dumps(record)) == record
    assert record["verdict"] == "proof" and record["rigorous"] is True and record["robust"] is True
    assert record["margin"] <= -0.50 and round(record["sampled_max_real_part"], 2) == -2.02
    assert record["margin"] > record["sampled_max_real_part"]  # a bound cannot beat what is found
    assert record["elapsed_s"] <= 10.0
    worst = record["worst_plant"]
    assert worst["max_real_part"] == record["sampled_max_real_part"] and len(worst["roots"]) == 4


@pytest.mark.parametrize("which", ["table2", "ehgo"])
def test_numpy_on_a_dense_grid_never_contradicts_the_proof(which, table2, ehgo):
    """Every plant of a 7^4 grid (the corners included): its numpy roots' real parts are below the
    guaranteed margin."""
    certificate = {"table2": table2, "ehgo": ehgo}[which]
    model = proof.loop_model("fl" if which == "table2" else "ehgo", TABLE2 if which == "table2" else EHGO_TUNED)
    worst = max(proof.check_point(model, q).max_real_part for q in grid(7))
    assert certificate.verdict == "proof"
    assert worst <= certificate.margin < 0.0


def test_the_tuned_ehgo_design_is_proven(ehgo):
    """docs/certificate.md: the tuned EHGO-FL design, 5 states, margin <= -0.50, sampled -2.13."""
    record = ehgo.to_dict()
    assert record["loop"] == "EHGO-FL" and record["degree"] == 5 and record["verdict"] == "proof"
    assert record["margin"] <= -0.50 and round(record["sampled_max_real_part"], 2) == -2.13
    assert len(record["nominal_poles"]) == 5


TUNED_FL = dict(epsilon=0.127, L1=50.0, L2=10.0, k_e=14.8)  # README's paper-space tune (rounded)


def test_the_tuned_hgo_fl_design_is_proven():
    """docs/certificate.md: the tuned HGO-FL design, margin <= -0.53, sampled -2.12."""
    record = certify(**TUNED_FL).to_dict()
    assert record["verdict"] == "proof" and record["margin"] <= -0.53
    assert round(record["sampled_max_real_part"], 2) == -2.12


def test_a_design_failing_in_one_corner_is_refused_there():
    """Stable at the nominal plant (numpy), but at the corner Da = 0.06, b = 7.5, yr = 4.5 the loop
    has no equilibrium on the operating branch: the verdict is a counterexample at that corner."""
    design = dict(epsilon=1.0, L1=-0.7, L2=3.0, k_e=10.0)
    model = proof.loop_model("fl", design)
    assert proof.check_point(model, (*NOMINAL.values(), 4.0)).max_real_part < 0.0
    verdict = certify(**design)
    assert verdict.verdict == "counterexample" and not verdict.robust
    point = verdict.counterexample
    assert (point["Da"], point["b"], point["yr"]) == (0.06, 7.5, 4.5)
    again = proof.check_point(model, [point[n] for n in proof.NAMES])
    assert again.max_real_part >= 0.0  # numpy at the reported point agrees (no equilibrium: inf)


def test_a_small_k_e_gets_a_verdict_not_an_exception():
    """k_e = 0.05 (the issue's design): no equilibrium in part of the box is a counterexample with
    the point and the reason, where the search-based certificate raised EquilibriumError."""
    verdict = certify(**dict(TABLE2, k_e=0.05)).to_dict()
    assert verdict["verdict"] == "counterexample" and verdict["robust"] is False
    assert "no closed-loop equilibrium" in verdict["counterexample"]["reason"]
    assert set(proof.NAMES) <= set(verdict["counterexample"])


def test_an_unstable_design_is_refused_with_its_roots():
    """k_e = -1: the tracking pole at +1, found at the nominal plant, with the roots."""
    verdict = certify(**dict(TABLE2, k_e=-1.0))
    assert verdict.verdict == "counterexample"
    assert max(re for re, _ in verdict.counterexample["roots"]) == pytest.approx(1.0, abs=1e-6)


def test_a_tiny_budget_is_undecided_with_the_sub_box():
    verdict = certify(**TABLE2, max_boxes=3)
    assert verdict.verdict == "undecided" and not verdict.robust
    box = verdict.undecided_box
    assert set(box) == set(proof.NAMES) and all(lo <= hi for lo, hi in box.values())


def test_the_search_method_stays_available():
    search = certify(**TABLE2, method="search", n_operating_points=1, n_grid=2, n_samples=5)
    assert search.to_dict()["hull"]["rigorous"] is False
    with pytest.raises(ValueError, match="method"):
        certify(**TABLE2, method="nope")


def test_the_enclosure_holds_the_float_polynomial_at_a_point():
    """A degenerate sub-box: the enclosed coefficients hold tuning.robust's (principal minors)."""
    from flint import arb

    from tuning.robust import characteristic_polynomial, closed_loop_equilibrium, closed_loop_jacobian

    model = proof.loop_model("fl", TABLE2)
    q = (0.065, 7.7, 19.0, 3.8)
    enclosed, _ = model.enclose([arb(v) for v in q], proof.check_point(model, q).e)
    z = closed_loop_equilibrium(q[3], q[:3], model.gains)
    expected = characteristic_polynomial(closed_loop_jacobian(z, q[3], q[:3], model.gains))
    for ball, value in zip(enclosed, expected, strict=True):
        assert abs(float(ball.mid()) - value) <= float(ball.rad()) + 1e-9 * abs(value)


@pytest.mark.parametrize("controller, design", [("ehgo", EHGO_TUNED), ("fl", TABLE2)])
def test_the_tunes_poles_and_observer_are_the_kinds_own_loop(controller, design):
    """tune.json's `poles` and `observer` (orchestrator.tune._where): an EHGO-FL tune's are the
    quintic's at the nominal equilibrium, with l3, checked against numpy on the extended Jacobian
    built here from tuning.robust (an HGO-FL tune's stay the quartic's)."""
    from orchestrator.tune import TuneSettings, _where
    from tuning.robust import (
        ExtendedLoopGains,
        LoopGains,
        closed_loop_equilibrium,
        closed_loop_jacobian,
        extended_closed_loop_equilibrium,
        extended_closed_loop_jacobian,
    )

    settings = TuneSettings(controller=controller)
    space = settings.search_space()
    where = _where(settings, space, dict(design), [design[n] for n in space.names])
    plant, yr = tuple(NOMINAL.values()), 4.0
    if controller == "ehgo":
        gains = ExtendedLoopGains.from_extended_design(*(design[n] for n in ("epsilon", "L1", "L2", "L3", "k_e")))
        z = extended_closed_loop_equilibrium(yr, plant, gains)
        J = extended_closed_loop_jacobian(z, yr, plant, gains)
        assert where["observer"].l3 == pytest.approx(gains.l3)
    else:
        gains = LoopGains.from_design(*(design[n] for n in ("epsilon", "L1", "L2", "k_e")))
        J = closed_loop_jacobian(closed_loop_equilibrium(yr, plant, gains), yr, plant, gains)
        assert where["observer"].l3 is None and "l3" not in where["observer"].to_dict()
    expected = sorted(np.linalg.eigvals(J), key=lambda p: (p.real, p.imag))
    assert len(where["poles"]) == len(expected) == (5 if controller == "ehgo" else 4)
    np.testing.assert_allclose([complex(*p) for p in where["poles"]], expected, rtol=1e-9)
    assert min(abs(complex(*p) + design["k_e"]) for p in where["poles"]) < 1e-6  # the tracking pole -k_e


def test_the_worst_plant_becomes_a_campaign_case(table2, tmp_path):
    """tune.json's certificate names its worst plant; a campaign of that tune with the cases
    sampler and no cases of its own runs it (Da, b, gamma and the reference's base level)."""
    from orchestrator.campaign import CampaignSettings, draw
    from orchestrator.controllers import ControllerSpec

    record = table2.to_dict()
    path = tmp_path / "tune.json"
    path.write_text(json.dumps({"settings": {"controller": "fl"}, "best": dict(TABLE2), "certificate": record}))
    spec = ControllerSpec.from_dict({"tune": str(path)}, base=tmp_path, index=0)
    settings = CampaignSettings(sampler="cases", controllers=(spec,), ranges={})
    worst = record["worst_plant"]
    assert draw(settings) == [
        {
            "plant.Da": worst["Da"],
            "plant.b": worst["b"],
            "plant.gamma": worst["gamma"],
            "signals.yr_offset": worst["yr"],
        }
    ]
    assert (worst["Da"], worst["b"], worst["gamma"], worst["yr"]) == (0.06, 8.5, 18.0, 3.5)  # a corner, as stated


def test_a_tune_adds_the_worst_plant_as_a_scenario(table2, fmu_dir, tmp_path):
    """[tune] scenarios takes a tune.json path beside plant tables: the worst plant its
    certificate names is scored (the path relative to the config's folder); a tune.json without
    one, or a missing file, is refused in one line naming the entry, exit 2, nothing written."""
    import subprocess
    import sys

    from orchestrator.tune import TuneSettings

    (tmp_path / "designs").mkdir()
    path = tmp_path / "designs" / "tune.json"
    path.write_text(
        json.dumps({"settings": {"controller": "fl"}, "best": dict(TABLE2), "certificate": table2.to_dict()})
    )
    (tmp_path / "t.toml").write_text(
        '[tune]\nstop = 0.5\nrobust = "worst"\nscenarios = [{Da = 0.08}, "designs/tune.json"]\n'
    )
    settings = TuneSettings.from_toml(tmp_path / "t.toml")
    assert settings.robust == "worst" and settings.plant_scenarios() == [
        {"Da": 0.08},
        {"plant.Da": 0.06, "plant.b": 8.5, "plant.gamma": 18.0, "signals.yr_offset": 3.5},
    ]
    run = subprocess.run(
        [sys.executable, "-m", "orchestrator.cli", "tune", "--config", "t.toml", "--fmu-dir", str(fmu_dir)]
        + ["--wolves", "4", "--iterations", "1", "--workers", "1", "--no-figures", "--out", "t"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    record = json.loads((tmp_path / "t" / "tune.json").read_text())
    assert (tmp_path / record["settings"]["scenarios"][1]).resolve() == path.resolve()  # from the config's folder
    for text, words in (
        (
            json.dumps({"settings": {"controller": "fl"}, "best": dict(TABLE2), "certificate": {}}),
            "names no worst plant",
        ),
        (None, "not found"),
    ):
        if text is None:
            path.unlink()
        else:
            path.write_text(text)
        run = subprocess.run(
            [sys.executable, "-m", "orchestrator.cli", "tune", "--config", "t.toml", "--fmu-dir", str(fmu_dir)]
            + ["--out", "never"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
        )
        assert run.returncode == 2 and "tune.scenarios[1]" in run.stderr and words in run.stderr, run.stderr
        assert len(run.stderr.strip().splitlines()) == 1 and not (tmp_path / "never").exists()


def test_the_bench_times_the_proof_beside_the_search():
    """orchestrator bench's certificate entry: Table 2's proof within its 10 s target, beside the
    search certificate, and its line in the bench's table."""
    from orchestrator.bench import TARGETS, extra_table, run_certificate_bench

    report = run_certificate_bench()
    assert report["certificate_proof_verdict"] == "proof" and report["certificate_search_robust"] is True
    assert 0 < report["certificate_proof_s"] <= TARGETS["certificate_proof_s"] == 10.0
    assert report["certificate_search_s"] > 0 and report["certificate_proof_margin"] <= -0.5
    assert "Table 2's certificate: proof" in extra_table(report)
