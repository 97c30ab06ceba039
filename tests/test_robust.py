"""Robust-stability certificates, checked against independent computations (numpy roots and
eigenvalues, finite differences of the equations module, dense sampling)."""

import itertools
import json
import math

import numpy as np
import pytest

from fmus.components.equations import arrhenius, fl_control, observer_gains, observer_rhs, plant_rhs
from fmus.components.problem import NOMINAL, TABLE2
from tuning.robust import (
    DEFAULT_BOX,
    LoopGains,
    certify,
    characteristic_polynomial,
    closed_loop_equilibrium,
    closed_loop_jacobian,
    error_gain_perturbation,
    kharitonov,
    routh_hurwitz,
)

NOM = (NOMINAL["Da"], NOMINAL["b"], NOMINAL["gamma"])


def _numpy_rhp(coeffs):
    """Number of roots with positive real part (beyond rounding) and the largest real part, by numpy.roots."""
    roots = np.roots(np.asarray(coeffs, float)[::-1])
    return int(np.count_nonzero(roots.real > 1e-9 * max(1.0, np.max(np.abs(roots))))), float(np.max(roots.real))


# ----------------------------------------------------------------------------- Routh-Hurwitz


def test_routh_agrees_with_numpy_on_random_polynomials_from_roots():
    rng = np.random.default_rng(1)
    seen = {True: 0, False: 0}
    for _ in range(400):
        degree = int(rng.integers(1, 9))
        roots = []
        while len(roots) < degree:
            re = rng.uniform(0.05, 3.0) * (1 if rng.random() < 0.25 else -1)
            if degree - len(roots) >= 2 and rng.random() < 0.5:
                im = rng.uniform(0.1, 4.0)
                roots += [complex(re, im), complex(re, -im)]
            else:
                roots.append(re)
        coeffs = np.real(np.poly(roots))[::-1] * rng.uniform(0.1, 10.0)  # ascending, arbitrary scale
        rhp, _ = _numpy_rhp(coeffs)
        result = routh_hurwitz(coeffs)
        assert result.rhp_roots == rhp, (coeffs, result)
        assert result.stable == (rhp == 0)
        assert routh_hurwitz(-coeffs).stable == result.stable  # sign of the polynomial is irrelevant
        seen[result.stable] += 1
    assert min(seen.values()) > 50  # both verdicts exercised


def test_routh_agrees_with_numpy_on_random_coefficients():
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(500):
        coeffs = rng.uniform(-0.5, 3.0, size=int(rng.integers(2, 8)))
        roots = np.roots(coeffs[::-1])
        if np.min(np.abs(roots.real)) < 1e-6:
            continue
        assert routh_hurwitz(coeffs).stable == bool(np.all(roots.real < 0)), coeffs
        assert routh_hurwitz(coeffs).rhp_roots == int(np.count_nonzero(roots.real > 0)), coeffs
        checked += 1
    assert checked > 450


def test_routh_zero_in_first_column_uses_epsilon_rule():
    coeffs = [3, 2, 2, 1, 1]  # s^4 + s^3 + 2s^2 + 2s + 3
    result = routh_hurwitz(coeffs)
    assert result.zero_first_column and not result.zero_row
    assert not result.stable
    assert result.rhp_roots == _numpy_rhp(coeffs)[0] == 2
    # Nise's textbook case s^5 + 2s^4 + 3s^3 + 6s^2 + 5s + 3: zero in row s^3, two RHP roots.
    coeffs = [3, 5, 6, 3, 2, 1]
    result = routh_hurwitz(coeffs)
    assert result.zero_first_column and not result.stable
    assert result.rhp_roots == _numpy_rhp(coeffs)[0] == 2


@pytest.mark.parametrize(
    "roots, rhp",
    [
        ([1j, -1j, 2j, -2j], 0),  # s^4 + 5s^2 + 4
        ([1j, -1j, -1], 0),  # (s^2 + 1)(s + 1)
        ([1j, -1j, 1], 1),  # (s^2 + 1)(s - 1)
        ([2j, -2j, -1, -3], 0),
        ([1, -1, -2], 1),  # roots symmetric about the origin on the real axis
    ],
)
def test_routh_row_of_zeros_is_marginal_not_stable(roots, rhp):
    coeffs = np.real(np.poly(roots))[::-1]
    result = routh_hurwitz(coeffs)
    assert result.zero_row
    assert not result.stable
    assert result.rhp_roots == rhp == _numpy_rhp(coeffs)[0]


def test_routh_marginal_cases_and_tolerance():
    assert routh_hurwitz([4, 0, 5, 0, 1]).zero_row  # exact s^4 + 5s^2 + 4
    assert not routh_hurwitz([0, 1]).stable  # s: root at 0
    assert not routh_hurwitz([0, 1, 1]).stable  # s^2 + s
    assert not routh_hurwitz([1, 0, 1]).stable  # s^2 + 1
    # A root a hair left of the axis is stable; one within the tolerance counts as marginal.
    assert routh_hurwitz(np.real(np.poly([-1e-3 + 1j, -1e-3 - 1j, -1]))[::-1]).stable
    assert not routh_hurwitz(np.real(np.poly([-1e-13 + 1j, -1e-13 - 1j, -1]))[::-1]).stable
    assert routh_hurwitz([2, 3, 1]).stable and routh_hurwitz([-2, -3, -1]).stable
    assert routh_hurwitz([1, 1, 1e-12]).stable  # a tiny leading coefficient: roots -1 and about -1e12


def test_routh_rejects_bad_input():
    with pytest.raises(ValueError, match="leading coefficient"):
        routh_hurwitz([1, 2, 0])
    with pytest.raises(ValueError, match="n >= 1"):
        routh_hurwitz([1])
    with pytest.raises(ValueError, match=r"coefficients\[1\]"):
        routh_hurwitz([1, math.nan, 1])


# ----------------------------------------------------------------------------- Kharitonov


def _sample_family(lower, upper, n_random=3000, seed=0):
    """Every vertex of the coefficient box plus uniform random members: (stable flags, max real part)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    rng = np.random.default_rng(seed)
    members = np.vstack(
        [
            np.array(list(itertools.product(*zip(lower, upper, strict=True)))),
            lower + rng.random((n_random, lower.size)) * (upper - lower),
        ]
    )
    worst = np.array([_numpy_rhp(c)[1] for c in members])
    return worst < 0, worst


def test_kharitonov_cubic_families_against_closed_form_and_sampling():
    # Around (s+1)(s+2)(s+3) = s^3 + 6s^2 + 11s + 6; a cubic is Hurwitz iff all a_i > 0 and a2*a1 > a3*a0.
    lower, upper = [5, 10, 5, 1], [7, 12, 7, 1]
    result = kharitonov(lower, upper)
    assert result.robust and 5 * 10 > 1 * 7
    stable, worst = _sample_family(lower, upper)
    assert stable.all() and result.worst_real_part < 0
    # Widened so that a0 = 9, a1 = a2 = 1 (a vertex) violates a2*a1 > a0.
    lower, upper = [1, 1, 1, 1], [9, 3, 3, 1]
    result = kharitonov(lower, upper)
    assert not result.robust
    stable, _ = _sample_family(lower, upper)
    assert not stable.all()
    # K2 = u0 + u1 s + l2 s^2 + l3 s^3 = 9 + 3s + s^2 + s^3 and K4 = u0 + l1 s + l2 s^2 + u3 s^3 = 9 + s + s^2 + s^3.
    assert [p.name for p in result.polynomials if not p.stable] == ["K2", "K4"]
    assert result.polynomials[1].coefficients == (9.0, 3.0, 1.0, 1.0)


def test_kharitonov_polynomials_follow_the_patterns():
    lower, upper = [1, 2, 3, 4, 5, 6], [11, 12, 13, 14, 15, 16]
    got = {p.name: p.coefficients for p in kharitonov(lower, upper).polynomials}
    assert got == {
        "K1": (1, 2, 13, 14, 5, 6),
        "K2": (11, 12, 3, 4, 15, 16),
        "K3": (1, 12, 13, 4, 5, 16),
        "K4": (11, 2, 3, 14, 15, 6),
    }


def test_kharitonov_random_interval_families_agree_with_sampling():
    """Robust => every sampled member stable; not robust => a vertex (some Kharitonov polynomial) is not.

    Degrees 3-7 around stable centres, every lower bound positive: no verdict is decided by a sign alone.
    """
    rng = np.random.default_rng(3)
    verdicts = []
    for _ in range(40):
        centre = np.real(np.poly(-rng.uniform(0.3, 3.0, size=int(rng.integers(3, 8)))))[::-1]
        spread = rng.uniform(0.0, 0.9) * centre * rng.random(centre.size)
        spread[-1] = 0.0
        assert np.all(centre - spread > 0)
        result = kharitonov(centre - spread, centre + spread)
        stable, _ = _sample_family(centre - spread, centre + spread, n_random=300, seed=int(rng.integers(1 << 30)))
        assert stable.all() == result.robust
        for p in result.polynomials:
            assert p.stable == (_numpy_rhp(p.coefficients)[1] < 0)
        verdicts.append(result.robust)
    assert 5 <= verdicts.count(False) <= 35


def test_kharitonov_first_and_second_order():
    result = kharitonov([1, 1], [2, 1])
    assert result.robust
    names = {p.name: p.coefficients for p in result.polynomials}
    assert names["K1"] == names["K3"] and names["K2"] == names["K4"]  # degree 1: the four coincide in pairs
    assert not kharitonov([-1, 1], [2, 1]).robust
    assert not kharitonov([0, 1], [2, 1]).robust  # a root at 0 is marginal
    assert kharitonov([1, 0.5, 1], [2, 1, 3]).robust  # second order: all coefficients positive
    assert not kharitonov([1, -0.1, 1], [2, 1, 3]).robust


def test_kharitonov_negative_leading_interval_is_normalized():
    result = kharitonov([-7, -12, -7, -1.5], [-5, -10, -5, -1])
    positive = kharitonov([5, 10, 5, 1], [7, 12, 7, 1.5])
    assert result.sign_normalized and not positive.sign_normalized
    assert result.robust == positive.robust is True
    assert result.lower == positive.lower and result.upper == positive.upper


def test_kharitonov_errors_name_the_problem():
    with pytest.raises(ValueError, match=r"leading coefficient interval a2 .* contains 0.*degree is not invariant"):
        kharitonov([1, 1, -1], [2, 2, 1])
    with pytest.raises(ValueError, match=r"contains 0"):
        kharitonov([1, 1, 0], [2, 2, 1])
    with pytest.raises(ValueError, match=r"index 1 \(a1\): 3.0 > 2.0"):
        kharitonov([1, 3, 1], [2, 2, 1])
    with pytest.raises(ValueError, match="lower has 3 coefficients, upper has 2"):
        kharitonov([1, 1, 1], [2, 2])


# ----------------------------------------------------------------------------- the closed loop


def _loop_rhs(z, yr, plant, l1, l2, k_e):
    """The closed loop written here from the equations module, independently of tuning.robust."""
    x1, x2, xh1, xh2 = z
    u = fl_control(xh1, xh2, yr, 0.0, *NOM, k_e, -math.inf, math.inf)
    return np.array([*plant_rhs(x1, x2, u, 0.0, *plant), *observer_rhs(xh1, xh2, x2, u, *NOM, l1, l2)])


def _fd_jacobian(z, yr, plant, l1, l2, k_e):
    J = np.zeros((4, 4))
    for j in range(4):
        h = 1e-6 * max(1.0, abs(z[j]))
        dz = np.zeros(4)
        dz[j] = h
        J[:, j] = (_loop_rhs(z + dz, yr, plant, l1, l2, k_e) - _loop_rhs(z - dz, yr, plant, l1, l2, k_e)) / (2 * h)
    return J


def _random_plants(n, seed):
    rng = np.random.default_rng(seed)
    lo = np.array([DEFAULT_BOX[p][0] for p in ("Da", "b", "gamma")] + [3.5])
    hi = np.array([DEFAULT_BOX[p][1] for p in ("Da", "b", "gamma")] + [4.5])
    return lo + rng.random((n, 4)) * (hi - lo)


DESIGNS = {
    "table2": dict(TABLE2, scaling="paper"),
    "section43_khalil": dict(epsilon=0.1, L1=10.0, L2=199.82, k_e=5.7, scaling="khalil"),
}


@pytest.fixture(scope="module", params=sorted(DESIGNS))
def certified(request):
    design = DESIGNS[request.param]
    gains = LoopGains.from_design(design["epsilon"], design["L1"], design["L2"], design["k_e"], design["scaling"])
    return design, gains, certify(**design, method="search")


def test_equilibrium_solves_and_moves_with_mismatch(certified):
    design, gains, _ = certified
    l1, l2 = observer_gains(design["epsilon"], design["L1"], design["L2"], design["scaling"])
    assert (gains.l1, gains.l2) == (l1, l2)
    for q in _random_plants(20, seed=4):
        z = closed_loop_equilibrium(q[3], q[:3], gains)
        assert np.max(np.abs(_loop_rhs(z, q[3], q[:3], l1, l2, design["k_e"]))) < 1e-9
        assert 0 < z[0] < 1 and abs(z[1] - q[3]) < 1.0
    z = closed_loop_equilibrium(4.0, NOM, gains)
    assert abs(z[1] - 4.0) < 1e-10 and np.allclose(z[:2], z[2:], atol=1e-10)  # nominal: x2 = yr, xhat = x
    assert abs(closed_loop_equilibrium(4.0, (0.08, 8.5, 22.0), gains)[1] - 4.0) > 1e-3  # mismatch: not yr


def test_linearization_matches_finite_differences_and_numpy_poly(certified):
    design, gains, _ = certified
    for q in _random_plants(10, seed=5):
        z = closed_loop_equilibrium(q[3], q[:3], gains)
        J = closed_loop_jacobian(z, q[3], q[:3], gains)
        J_fd = _fd_jacobian(z, q[3], q[:3], gains.l1, gains.l2, design["k_e"])
        assert np.max(np.abs(J - J_fd)) < 1e-6 * np.max(np.abs(J))
        coeffs = characteristic_polynomial(J)
        assert np.allclose(coeffs, np.poly(J)[::-1], rtol=1e-9, atol=0)
        # dk against a finite difference of the mismatch term Delta in e = yr - x2, x1 frozen.
        x1 = z[0]

        def delta(e, z=z, q=q, x1=x1):
            x2 = z[1] - e
            return q[1] * q[0] * (1 - x1) * arrhenius(x2, q[2]) - NOM[1] * NOM[0] * (1 - x1) * arrhenius(x2, NOM[2])

        dk_fd = -(delta(1e-6) - delta(-1e-6)) / 2e-6
        assert abs(error_gain_perturbation(z, q[:3]) - dk_fd) < 1e-6


def test_hull_contains_random_plants_and_sampling_agrees(certified):
    design, gains, cert = certified
    lower, upper = np.array(cert.hull_lower), np.array(cert.hull_upper)
    dk_min, dk_max = cert.first_order.dk_min, cert.first_order.dk_max
    worst = -math.inf
    for q in _random_plants(150, seed=6):
        z = closed_loop_equilibrium(q[3], q[:3], gains)
        J = _fd_jacobian(z, q[3], q[:3], gains.l1, gains.l2, design["k_e"])
        coeffs = np.poly(J)[::-1]
        assert np.all(coeffs >= lower - 1e-6 * np.abs(lower)) and np.all(coeffs <= upper + 1e-6 * np.abs(upper))
        assert dk_min <= error_gain_perturbation(z, q[:3]) <= dk_max
        worst = max(worst, float(np.max(np.linalg.eigvals(J).real)))
    assert cert.robust and cert.interval.robust and cert.first_order.robust
    assert cert.sampling.all_stable and cert.sampling.n_outside_hull == 0
    assert worst < 0 and cert.sampling.worst_real_part < 0
    assert cert.max_equilibrium_residual < 1e-9
    # The first-order interval is k_e + [dk_min, dk_max], and dk = 0 (the nominal plant) lies inside.
    assert cert.interval.lower[-1] == cert.interval.upper[-1] == 1.0
    assert dk_min < 0 < dk_max
    assert cert.first_order.interval.lower[0] == pytest.approx(design["k_e"] + dk_min)


def test_certificate_record_is_plain_json(certified):
    design, _, cert = certified
    record = cert.to_dict()
    assert json.loads(json.dumps(record)) == record
    assert record["robust"] is True and record["design"]["k_e"] == design["k_e"]
    assert len(record["hull"]["lower"]) == len(record["hull"]["upper"]) == 5
    assert "grid 5x5x5" in record["hull"]["method"] and "widened by 5%" in record["hull"]["method"]
    assert record["hull"]["rigorous"] is False and "sufficient, not necessary" in record["caveat"]
    polys = record["kharitonov"]["polynomials"]
    assert [p["name"] for p in polys] == ["K1", "K2", "K3", "K4"]
    for p in polys:
        assert len(p["roots"]) == 4 and all(len(r) == 2 for r in p["roots"]) and p["stable"] is True
    assert record["first_order"]["a0"] == [
        design["k_e"] + record["first_order"]["dk"][0],
        design["k_e"] + record["first_order"]["dk"][1],
    ]
    assert record["sampling"]["n_samples"] == 516 and record["sampling"]["all_stable"] is True
    assert record["settings"]["box"] == {k: list(v) for k, v in DEFAULT_BOX.items()}
    assert record["operating_points"] == [3.5, 3.75, 4.0, 4.25, 4.5]
    assert record["elapsed_s"] > 0.0  # recorded; how long it takes belongs in the bench


def test_table2_certificate_figures_are_the_readmes():
    """README, "Certificate": for Table 2 the worst Kharitonov root is -0.53 and dk lies in
    [-1.44, 1.25]: the searched hull [-1.32, 1.13] widened by 5 % of its width on each side."""
    record = certify(**DESIGNS["table2"], method="search").to_dict()
    assert record["robust"] is True
    worst = max(p["worst_real_part"] for p in record["kharitonov"]["polynomials"])
    assert round(worst, 2) == -0.53
    dk_min, dk_max = record["first_order"]["dk"]
    assert (round(dk_min, 2), round(dk_max, 2)) == (-1.44, 1.25)
    width = (dk_max - dk_min) / 1.1
    assert (round(dk_min + 0.05 * width, 2), round(dk_max - 0.05 * width, 2)) == (-1.32, 1.13)


@pytest.mark.parametrize(
    "design, first_order_robust",
    [
        (dict(TABLE2, k_e=-1.0), False),  # the FL tracking pole at -k_e = +1
        (dict(TABLE2, L1=-300.0), True),  # an unstable observer: invisible to the first-order model
    ],
)
def test_destabilizing_designs_are_not_robust(design, first_order_robust):
    cert = certify(**design, method="search")
    assert not cert.robust and not cert.interval.robust
    assert cert.first_order.robust is first_order_robust
    assert not cert.sampling.all_stable and cert.sampling.worst_real_part > 0
    assert max(p.real for p in cert.nominal_poles) > 0


def test_certificate_is_sufficient_not_necessary():
    """k_e = 0.5: every sampled loop is stable, yet neither the hull nor the first-order model certifies it."""
    cert = certify(**dict(TABLE2, k_e=0.5), method="search")
    assert cert.sampling.all_stable and cert.sampling.n_outside_hull == 0
    assert not cert.interval.robust and not cert.first_order.robust and not cert.robust


def test_certify_rejects_bad_settings():
    with pytest.raises(ValueError, match="epsilon"):
        certify(0.0, 10, 199.82, 10)
    with pytest.raises(ValueError, match="scaling"):
        certify(0.1, 10, 199.82, 10, scaling="nope")
    with pytest.raises(ValueError, match="missing"):
        certify(0.1, 10, 199.82, 10, box={"Da": (0.06, 0.08), "b": (7.5, 8.5)})
    with pytest.raises(ValueError, match="yr range"):
        certify(0.1, 10, 199.82, 10, yr_range=(4.5, 3.5))
