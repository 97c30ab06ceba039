"""The robust-stability certificate of the EHGO-FL loop (tuning.robust.certify_extended), checked
against independent computations: the equilibrium in closed form, numpy eigenvalues of a
central-difference Jacobian, the observer's error dynamics typed again from docs/model.md."""

import json
import math

import numpy as np
import pytest

from fmus.components.equations import arrhenius
from fmus.components.problem import CONTROLLER_KINDS, EHGO_DESIGN, NOMINAL, PLANT_BOX, TABLE2
from tuning.robust import (
    ExtendedLoopGains,
    certify,
    certify_design,
    certify_extended,
    extended_closed_loop_equilibrium,
    extended_closed_loop_rhs,
)

NOM = (NOMINAL["Da"], NOMINAL["b"], NOMINAL["gamma"])
SMALL = dict(n_operating_points=1, n_grid=2, n_samples=5, method="search")  # a quick search, for the dispatch tests


@pytest.fixture(scope="module")
def certificate():
    return certify_extended(**EHGO_DESIGN, method="search")


@pytest.fixture(scope="module")
def gains():
    return ExtendedLoopGains.from_extended_design(**EHGO_DESIGN)


def _equilibrium(yr, plant):
    """The EHGO-FL loop's equilibrium in closed form: x2 = xhat2 = yr (sigmahat integrates the
    innovation), x1 and xhat1 from their own equations on the true and the nominal model, and
    sigmahat = b_n r_n - b r, the mismatch of the energy balance (docs/model.md's sigma at d = 0)."""
    Da, b, gamma = plant
    rate, rate_n = Da * arrhenius(yr, gamma), NOM[0] * arrhenius(yr, NOM[2])
    x1, xh1 = rate / (1 + rate), rate_n / (1 + rate_n)
    return np.array([x1, yr, xh1, yr, NOM[1] * (1 - xh1) * rate_n - b * (1 - x1) * rate])


def _fd_jacobian(z, yr, plant, gains):
    step = 1e-6 * np.maximum(1.0, np.abs(z))
    columns = [
        (extended_closed_loop_rhs(z + h * e, yr, plant, gains) - extended_closed_loop_rhs(z - h * e, yr, plant, gains))
        / (2 * h)
        for h, e in zip(step, np.eye(5), strict=True)
    ]
    return np.column_stack(columns)


def _random_points(n, seed):
    rng = np.random.default_rng(seed)
    lo = np.array([PLANT_BOX[p][0] for p in ("Da", "b", "gamma")] + [3.5])
    hi = np.array([PLANT_BOX[p][1] for p in ("Da", "b", "gamma")] + [4.5])
    return lo + rng.random((n, 4)) * (hi - lo)


def test_hull_contains_the_coefficients_of_random_box_points(certificate, gains):
    lower, upper = np.array(certificate.hull_lower), np.array(certificate.hull_upper)
    assert lower.size == upper.size == 6 and lower[-1] == upper[-1] == 1.0  # a monic quintic
    worst = -math.inf
    for q in _random_points(150, seed=11):
        z = _equilibrium(q[3], q[:3])
        assert np.max(np.abs(extended_closed_loop_rhs(z, q[3], q[:3], gains))) < 1e-9
        np.testing.assert_allclose(extended_closed_loop_equilibrium(q[3], q[:3], gains), z, rtol=1e-9, atol=1e-9)
        eigenvalues = np.linalg.eigvals(_fd_jacobian(z, q[3], q[:3], gains))
        coefficients = np.real(np.poly(eigenvalues))[::-1]
        assert np.all(coefficients >= lower - 1e-6 * np.abs(lower)), (q, coefficients - lower)
        assert np.all(coefficients <= upper + 1e-6 * np.abs(upper)), (q, upper - coefficients)
        worst = max(worst, float(np.max(eigenvalues.real)))
    assert worst < 0 and certificate.sampling.worst_real_part < 0
    # The sampled loops (corners included) reach the x1 mode of tests/test_ehgo.py, -2.13.
    assert round(certificate.sampling.worst_real_part, 2) == -2.13 and worst <= -2.13


def test_the_ehgo_design_is_certified_and_its_worst_root_is_the_readmes(certificate):
    """README, "Certificate": the EHGO-FL design is robustly stable, worst Kharitonov root -0.49."""
    assert certificate.robust and certificate.interval.robust and certificate.loop == "EHGO-FL"
    assert round(certificate.interval.worst_real_part, 2) == -0.49
    for polynomial in certificate.interval.polynomials:
        assert polynomial.stable and len(polynomial.roots) == 5
        # Routh agrees with numpy's roots of the same Kharitonov polynomial.
        assert np.max(np.roots(polynomial.coefficients[::-1]).real) < 0
    assert certificate.sampling.all_stable and certificate.sampling.n_samples == 516
    assert certificate.sampling.n_outside_hull == 0 and certificate.max_equilibrium_residual < 1e-9
    assert certificate.first_order is None  # not applicable with sigma cancelled: the record says why


def test_the_ehgo_kinds_design_is_certified():
    """The ehgo kind's named design (the campaign's default EHGO-FL design) through the kind's
    front: robustly stable, with the same worst Kharitonov root -0.49 and sampled -2.13."""
    kind = CONTROLLER_KINDS["ehgo"]
    cert = certify_design("ehgo", kind.design, scaling=kind.settings["scaling"][1], method="search")
    assert cert.robust and cert.sampling.n_outside_hull == 0 and cert.loop == kind.label
    assert round(cert.interval.worst_real_part, 2) == -0.49
    assert round(cert.sampling.worst_real_part, 2) == -2.13


def test_nominal_poles_are_the_tracking_pole_the_x1_mode_and_the_observer_errors(certificate, gains):
    """At the nominal plant the loop separates: -k_e, the x1 zero dynamics a11 = -1 - Da*phi(yr),
    and the EHGO's error dynamics, the matrix typed from docs/model.md (e' = (A - L C) e with
    the extended state, sigma constant). Hence the quintic holds -k_e: its test requires k_e > 0."""
    yr = 4.0
    Da, b, gamma = NOM
    phi = arrhenius(yr, gamma)
    x1 = Da * phi / (1 + Da * phi)
    a11, a12 = -1 - Da * phi, Da * (1 - x1) * phi * gamma**2 / (gamma + yr) ** 2
    a21, a22 = b * Da * phi, -1 - b * a12
    errors = np.array([[a11, a12 - gains.l1, 0.0], [a21, a22 - gains.l2, 1.0], [0.0, -gains.l3, 0.0]])
    expected = np.sort_complex(np.concatenate([[-EHGO_DESIGN["k_e"], a11], np.linalg.eigvals(errors)]))
    np.testing.assert_allclose(np.sort_complex(np.array(certificate.nominal_poles)), expected, rtol=1e-8)


def test_the_record_says_the_first_order_check_does_not_apply(certificate):
    record = certificate.to_dict()
    assert json.loads(json.dumps(record)) == record
    assert record["loop"] == "EHGO-FL" and record["degree"] == 5 and record["robust"] is True
    assert record["first_order_robust"] is None
    first = record["first_order"]
    assert first["robust"] is None and first["applies"] is False
    assert "sigma - sigmahat" in first["reason"] and "dk = 0" in first["reason"]
    assert record["design"] == {
        **EHGO_DESIGN,
        "scaling": "paper",
        "l1": pytest.approx(100.0),
        "l2": pytest.approx(1998.2),
        "l3": pytest.approx(3.0e5),
    }
    assert len(record["hull"]["lower"]) == 6 and "grid 5x5x5" in record["hull"]["method"]
    # certify_extended's search defaults are certify's (they are written in certify and _certify).
    assert record["settings"] == certify(**TABLE2, method="search").to_dict()["settings"]
    assert [len(p["roots"]) for p in record["kharitonov"]["polynomials"]] == [5, 5, 5, 5]


@pytest.mark.parametrize(
    "change",
    [
        {"k_e": -1.0},  # the tracking pole at +1
        {"L3": -1.0e3},  # the sigma estimate runs away from the innovation
    ],
)
def test_destabilized_ehgo_designs_are_not_certified(change):
    cert = certify_extended(**{**EHGO_DESIGN, **change}, method="search")
    assert not cert.robust and not cert.interval.robust
    assert not cert.sampling.all_stable and cert.sampling.worst_real_part > 0
    assert max(p.real for p in cert.nominal_poles) > 0
    assert cert.interval.worst_real_part > 0


def test_certify_design_dispatches_by_kind():
    """One front for every certified kind: the same record as the kind's own certifier."""

    def same(a, b):
        a, b = a.to_dict(), b.to_dict()
        a.pop("elapsed_s"), b.pop("elapsed_s")
        return json.dumps(a) == json.dumps(b)

    assert same(certify_design("fl", TABLE2, **SMALL), certify(**TABLE2, **SMALL))
    extended = certify_extended(**EHGO_DESIGN, **SMALL)
    assert same(certify_design("ehgo", {**EHGO_DESIGN, "extra": 1.0}, **SMALL), extended)
    for name, kind in CONTROLLER_KINDS.items():
        if kind.certified:
            assert certify_design(name, kind.design, **SMALL).loop == kind.label
    with pytest.raises(ValueError, match="PID"):
        certify_design("pid", {"Kp": 1.0, "Ki": 1.0, "Kd": 0.0})
    with pytest.raises(ValueError, match="L3"):
        certify_design("ehgo", TABLE2)
    with pytest.raises(ValueError, match="L3 = nan"):
        certify_extended(**{**EHGO_DESIGN, "L3": math.nan})
