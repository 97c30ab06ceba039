"""Robust-stability certificates for the FL loops: Routh-Hurwitz, Kharitonov, and their use.

The certifiers below return a proof by default (method "proof": tuning.proof, interval
arithmetic over the box, docs/certificate.md); method "search" returns the search-based
certificate this docstring describes, kept for comparison.

`routh_hurwitz` and `kharitonov` are general (any degree, coefficients in ascending powers, the
numpy.polynomial order). `certify` applies them to an HGO-FL design theta = (epsilon, L1, L2,
k_e), `certify_extended` to an EHGO-FL design (epsilon, L1, L2, L3, k_e), both through one code
path (`_certify`, the loop a parameter); `certify_design(kind, gains)` picks one by controller kind:

1. The closed loop (plant x1, x2 on the true parameters; the observer, HGO xhat1, xhat2 or EHGO
   xhat1, xhat2, sigmahat, and the FL law on the nominal ones; u unsaturated, constant yr, dyr =
   0, d = 0) is solved for its equilibrium at each (Da, b, gamma, yr) and linearized
   analytically; its characteristic polynomial is quartic (HGO) or quintic (EHGO).
2. The interval hull of its coefficients over the box x yr_range is found by search (a grid,
   then bounded local optimization of every coefficient's min and max from the best grid
   point), widened by a stated margin, and handed to Kharitonov's theorem.
3. The paper's first-order error dynamics s + k_e + dk (Section 4.3), with dk computed from the
   box (`error_gain_perturbation`), not assumed. It applies to the HGO-FL loop only: with sigma
   cancelled there is no error-gain perturbation to bound (FIRST_ORDER_EXTENDED says why).
4. A cross-check: random closed loops from the box, their roots by numpy.

Caveats, carried in every certificate: Kharitonov on the coefficient hull is sufficient, not
necessary (the coefficients are correlated through Da, b, gamma, so the hull holds polynomials
no plant produces); the hull is found by search, not bounded rigorously, so the certificate is as
good as the search (the widening margin and the sampling check are the evidence); and it is a
statement about the linearizations at frozen operating points, not a proof for the nonlinear
loop with a time-varying reference, disturbance or saturation.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import optimize

from fmus.components.problem import PARAMETER_KIND, controller_kind
from tuning.loops import (  # noqa: F401 - re-exported: the closed loops were defined here
    DEFAULT_BOX,
    NOMINAL_PLANT,
    PARAMETERS,
    EquilibriumError,
    ExtendedLoopGains,
    LoopGains,
    Vector,
    _equilibrium,
    _pairs,
    _rate_partials,
    _validated_bounds,
    closed_loop_equilibrium,
    closed_loop_jacobian,
    closed_loop_rhs,
    extended_closed_loop_equilibrium,
    extended_closed_loop_jacobian,
    extended_closed_loop_rhs,
    nominal_equilibrium,
)

if TYPE_CHECKING:
    from tuning.proof import Proof

RTOL = 1e-9  # relative tolerance under which a Routh entry or coefficient counts as zero
CAVEAT = (
    "Kharitonov's theorem on the interval hull of the coefficients is sufficient, not necessary: "
    "the coefficients are correlated through Da, b and gamma, so the hull contains polynomials no "
    "plant in the box produces. The hull was found by search (grid plus bounded local "
    "optimization, then widened), not bounded rigorously: the certificate is as good as that "
    "search, which the sampling cross-check tests but cannot prove. It concerns the "
    "linearizations at frozen operating points (constant yr, d = 0, no saturation), not the "
    "nonlinear loop under a moving reference."
)
FIRST_ORDER_EXTENDED = (
    "not applicable to the EHGO-FL loop: with sigma cancelled, the paper's first-order model "
    "e' = -(k_e + dk) e + Delta (Section 4.3) becomes e' = -k_e e - (sigma - sigmahat), since the "
    "mismatch Delta is -sigma, its dk e part included, and the FL law subtracts the estimate "
    "sigmahat. No gain perturbation dk is left to bound (dk = 0 for every plant of the box, the "
    "family the single polynomial s + k_e); what is left, the estimation error sigma - sigmahat, is "
    "a state of the observer's error dynamics, not an interval coefficient. The quintic's interval "
    "test covers it, and its nominal poles contain -k_e, so it also requires k_e > 0."
)


# ----------------------------------------------------------------------------- Routh-Hurwitz


@dataclass(frozen=True)
class RouthResult:
    """Routh-Hurwitz verdict of one polynomial.

    stable: every root in the open left half-plane (marginal is not stable).
    rhp_roots: sign changes in the first column, the number of open right-half-plane roots
        (with the epsilon rule for a zero first entry and the auxiliary polynomial for a row of
        zeros, the textbook count).
    zero_first_column: a first-column entry vanished with the rest of its row not all zero
        (then some root lies in the closed right half-plane).
    zero_row: a whole row vanished (roots symmetric about the origin, e.g. on the imaginary axis).
    """

    stable: bool
    rhp_roots: int
    zero_first_column: bool
    zero_row: bool
    first_column: tuple[float, ...]
    reason: str


def _coefficients(coeffs: Vector, what: str = "coefficients") -> np.ndarray:
    """Ascending coefficients as a 1-D float array of degree >= 1, finite; ValueError otherwise."""
    a = np.asarray(coeffs, dtype=float)
    if a.ndim != 1 or a.size < 2:
        raise ValueError(f"{what} must be a 1-D sequence a0, a1, ..., an with n >= 1, got shape {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(f"{what}[{bad[0]}] = {a[bad[0]]} is not finite")
    return a


def routh_hurwitz(coeffs: Vector, rtol: float = RTOL) -> RouthResult:
    """Routh-Hurwitz test of a0 + a1 s + ... + an s^n (ascending coefficients).

    An entry counts as zero when it is within rtol of the cancellation that produced it (or,
    for a coefficient, within rtol of the largest coefficient), so a numerically marginal
    polynomial is reported marginal, hence not stable. A negative leading coefficient is
    normalized (p and -p have the same roots); a zero one raises ValueError.
    """
    a = _coefficients(coeffs)
    if a[-1] == 0.0:
        raise ValueError("leading coefficient a_n is zero: strip it so the degree is explicit")
    d = a[::-1] * np.sign(a[-1])  # descending, leading > 0
    negligible = np.abs(d) <= rtol * np.max(np.abs(d))
    negligible[0] = False  # the leading coefficient defines the degree
    d[negligible] = 0.0
    n = d.size - 1
    width = n // 2 + 1
    rows = np.zeros((n + 1, width))
    rows[0, : d[0::2].size] = d[0::2]
    rows[1, : d[1::2].size] = d[1::2]
    zero_first = zero_row = False
    notes = []
    for k in range(1, n + 1):
        if k >= 2:
            above, prev = rows[k - 2], rows[k - 1]
            t1, t2 = above[1:], above[0] * prev[1:] / prev[0]
            new = t1 - t2
            new[np.abs(new) <= rtol * np.maximum(np.abs(t1), np.abs(t2))] = 0.0
            rows[k, :-1] = new
        power = n - k
        if not rows[k].any():
            # Row of zeros: replace it by the derivative of the auxiliary polynomial of the row
            # above, sum_j rows[k-1, j] s^(m - 2j) with m = power + 1.
            zero_row = True
            notes.append(f"row s^{power} vanished (auxiliary polynomial: roots symmetric about the origin)")
            m = power + 1
            exponents = m - 2 * np.arange(width)
            rows[k] = np.where(exponents > 0, rows[k - 1] * exponents, 0.0)
        if rows[k, 0] == 0.0:
            zero_first = True
            notes.append(f"zero first-column entry in row s^{power} (epsilon rule)")
            rows[k, 0] = rtol * max(np.max(np.abs(rows[k])), np.max(np.abs(rows[k - 1])))
    column = rows[:, 0]
    changes = int(np.count_nonzero(np.sign(column[1:]) != np.sign(column[:-1])))
    stable = not (zero_first or zero_row) and changes == 0
    if changes:
        notes.append(f"{changes} sign change(s) in the first column: right-half-plane roots")
    reason = "; ".join(notes) if notes else "first column all positive"
    return RouthResult(stable, changes, zero_first, zero_row, tuple(float(c) for c in column), reason)


# ----------------------------------------------------------------------------- Kharitonov


_PATTERNS = {"K1": "LLUU", "K2": "UULL", "K3": "LUUL", "K4": "ULLU"}  # a0, a1, a2, a3, repeating


@dataclass(frozen=True)
class PolynomialVerdict:
    """One polynomial (ascending coefficients), its numpy roots and its Routh-Hurwitz verdict."""

    name: str
    coefficients: tuple[float, ...]
    roots: tuple[complex, ...]
    routh: RouthResult

    @classmethod
    def of(cls, name: str, coefficients: Sequence[float], rtol: float = RTOL) -> PolynomialVerdict:
        c = _coefficients(coefficients)
        return cls(name, tuple(float(x) for x in c), tuple(np.roots(c[::-1])), routh_hurwitz(c, rtol))

    @property
    def stable(self) -> bool:
        return self.routh.stable

    @property
    def worst_real_part(self) -> float:
        return float(max(r.real for r in self.roots))

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "coefficients": list(self.coefficients),
            "stable": self.stable,
            "roots": _pairs(np.array(self.roots)),
            "worst_real_part": self.worst_real_part,
            "routh": self.routh.reason,
        }


@dataclass(frozen=True)
class KharitonovResult:
    """Kharitonov's verdict on an interval polynomial [lower, upper] (ascending coefficients).

    robust: the four Kharitonov polynomials are all Hurwitz, hence (the degree being invariant)
    every polynomial of the family is. sign_normalized: the family had an entirely negative
    leading interval and was multiplied by -1 (same roots) before the test.
    """

    robust: bool
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    polynomials: tuple[PolynomialVerdict, ...]
    sign_normalized: bool

    @property
    def worst_real_part(self) -> float:
        return max(p.worst_real_part for p in self.polynomials)

    def to_dict(self) -> dict:
        return {
            "robust": self.robust,
            "lower": list(self.lower),
            "upper": list(self.upper),
            "sign_normalized": self.sign_normalized,
            "worst_real_part": self.worst_real_part,
            "polynomials": [p.to_dict() for p in self.polynomials],
        }


def kharitonov(lower: Vector, upper: Vector, rtol: float = RTOL) -> KharitonovResult:
    """Robust Hurwitz stability of {sum a_i s^i : lower_i <= a_i <= upper_i} by Kharitonov's theorem.

    Coefficients ascend (a0 ... an). The theorem needs an invariant degree: a leading interval
    containing 0 raises ValueError, as does lower_i > upper_i (naming i). An entirely negative
    leading interval is accepted and the family negated (same roots; `sign_normalized`). Degrees
    1 and 2 go through the same four polynomials, which may then coincide.
    """
    lo, hi = _coefficients(lower, "lower"), _coefficients(upper, "upper")
    if lo.shape != hi.shape:
        raise ValueError(f"lower has {lo.size} coefficients, upper has {hi.size}")
    for i in np.flatnonzero(lo > hi):
        raise ValueError(f"lower bound exceeds upper bound at index {i} (a{i}): {lo[i]} > {hi[i]}")
    if lo[-1] <= 0.0 <= hi[-1]:
        raise ValueError(
            f"leading coefficient interval a{lo.size - 1} in [{lo[-1]}, {hi[-1]}] contains 0: the degree "
            "is not invariant over the family and Kharitonov's theorem does not apply"
        )
    negated = hi[-1] < 0.0
    if negated:
        lo, hi = -hi, -lo
    bounds = {"L": lo, "U": hi}
    polynomials = tuple(
        PolynomialVerdict.of(name, [bounds[pattern[i % 4]][i] for i in range(lo.size)], rtol)
        for name, pattern in _PATTERNS.items()
    )
    return KharitonovResult(
        all(p.stable for p in polynomials), tuple(map(float, lo)), tuple(map(float, hi)), polynomials, bool(negated)
    )


def characteristic_polynomial(jacobians: np.ndarray) -> np.ndarray:
    """Ascending, monic coefficients of det(sI - J) for one matrix (n, n) or a stack (..., n, n).

    The coefficient of s^(n-k) is (-1)^k times the sum of the k x k principal minors (LU
    determinants): no eigenvalues involved, so it is independent of the numpy roots it is
    checked against.
    """
    J = np.asarray(jacobians, dtype=float)
    n = J.shape[-1]
    coeffs = np.zeros(J.shape[:-2] + (n + 1,))
    coeffs[..., n] = 1.0
    for k in range(1, n + 1):
        minors = sum(np.linalg.det(J[..., idx, :][..., :, idx]) for idx in itertools.combinations(range(n), k))
        coeffs[..., n - k] = (-1) ** k * minors
    return coeffs


def error_gain_perturbation(z: Vector, plant: Vector, nominal: Vector = NOMINAL_PLANT) -> float:
    """dk of the first-order error dynamics e' = -(k_e + dk) e (paper Section 4.3), at state z.

    Derivation. With the FL law on the states and nominal parameters,
        u = x2 + b_n Da_n (1 - x1) phi_n(x2) + dyr + k_e (yr - x2),
    the plant's x2' = -x2 - b Da (1 - x1) phi(x2) + u + d gives, for e = yr - x2,
        e' = dyr - x2' = -k_e e + Delta,  Delta = b Da (1 - x1) phi(x2) - b_n Da_n (1 - x1) phi_n(x2) - d.
    Linearizing Delta in e along the operating point (x1 frozen, x2 = yr - e, so d/de = -d/dx2):
        Delta ~ Delta_0 - (1 - x1) [b Da phi'(x2) - b_n Da_n phi_n'(x2)] e,
    hence e' ~ -(k_e + dk) e + Delta_0 with
        dk = (1 - x1) [b Da phi'(x2) - b_n Da_n phi_n'(x2)],  phi'(x2) = phi(x2) gamma^2/(gamma + x2)^2,
    evaluated at the plant states (x1, x2) of z (the closed-loop equilibrium). dk = 0 for the
    nominal plant; the reduction ignores the x1 coupling and the observer, which the 4-state
    certificate keeps.
    """
    x1, x2 = z[0], z[1]
    Da, b, gamma = plant
    Da_n, b_n, g_n = nominal
    return float(b * _rate_partials(x1, x2, Da, gamma)[1] - b_n * _rate_partials(x1, x2, Da_n, g_n)[1])


# ----------------------------------------------------------------------------- the certificate


@dataclass(frozen=True)
class FirstOrderResult:
    """The paper's s + k_e + dk family with dk in [dk_min, dk_max] found over the box."""

    k_e: float
    dk_min: float
    dk_max: float
    interval: KharitonovResult

    @property
    def robust(self) -> bool:
        return self.interval.robust

    def to_dict(self) -> dict:
        return {
            "robust": self.robust,
            "k_e": self.k_e,
            "dk": [self.dk_min, self.dk_max],
            "a0": [self.k_e + self.dk_min, self.k_e + self.dk_max],
            "polynomials": [p.to_dict() for p in self.interval.polynomials],
        }


@dataclass(frozen=True)
class SamplingCheck:
    """Random closed loops from the box (plus its corners): numpy roots of their polynomials."""

    n_samples: int
    worst_real_part: float
    all_stable: bool
    n_outside_hull: int  # coefficient vectors (with dk) outside the widened hull: 0 if the search held

    def to_dict(self) -> dict:
        return {
            "n_samples": self.n_samples,
            "worst_real_part": self.worst_real_part,
            "all_stable": self.all_stable,
            "n_outside_hull": self.n_outside_hull,
        }


@dataclass(frozen=True)
class Certificate:
    """Robust-stability certificate of one design over a parameter box and a yr range.

    robust = interval certificate of the linearized loop (4 states HGO-FL, 5 EHGO-FL) AND the
    first-order one where it applies (first_order None: it does not, first_order_note says why)
    AND no sampled loop outside the hull (a sample outside it would prove the searched hull wrong
    and void the certificate).
    """

    robust: bool
    loop: str
    design: dict
    settings: dict
    operating_points: tuple[float, ...]
    hull_lower: tuple[float, ...]
    hull_upper: tuple[float, ...]
    hull_method: str
    interval: KharitonovResult
    first_order: FirstOrderResult | None
    sampling: SamplingCheck
    nominal_poles: tuple[complex, ...]
    max_equilibrium_residual: float
    n_evaluations: int
    elapsed_s: float
    hull_rigorous: bool = False
    caveat: str = CAVEAT
    first_order_note: str = ""

    def to_dict(self) -> dict:
        """Plain JSON-serializable record (floats, lists, bools, str)."""
        first = self.first_order
        return {
            "robust": self.robust,
            "loop": self.loop,
            "degree": len(self.hull_lower) - 1,
            "interval_robust": self.interval.robust,
            "first_order_robust": None if first is None else first.robust,
            "design": self.design,
            "settings": self.settings,
            "operating_points": list(self.operating_points),
            "hull": {
                "lower": list(self.hull_lower),
                "upper": list(self.hull_upper),
                "method": self.hull_method,
                "rigorous": self.hull_rigorous,
                "n_evaluations": self.n_evaluations,
            },
            "kharitonov": self.interval.to_dict(),
            "first_order": (
                {"robust": None, "applies": False, "reason": self.first_order_note}
                if first is None
                else {**first.to_dict(), "applies": True}
            ),
            "sampling": self.sampling.to_dict(),
            "nominal_poles": _pairs(np.array(self.nominal_poles)),
            "max_equilibrium_residual": self.max_equilibrium_residual,
            "elapsed_s": self.elapsed_s,
            "caveat": self.caveat,
        }


@dataclass(frozen=True)
class _Loop:
    """What the certificate needs of one closed loop: its gains, right-hand side, Jacobian and
    equilibrium (the module's functions of that loop), the degree of its characteristic
    polynomial, the design record, and whether the paper's first-order check applies."""

    label: str
    gains: LoopGains
    rhs: Callable[..., np.ndarray]
    jacobian: Callable[..., np.ndarray]
    equilibrium: Callable[..., np.ndarray]
    degree: int
    design: dict
    first_order: bool


class _LoopFeatures:
    """q = (Da, b, gamma, yr) -> (a0, ..., a_{n-1}[, dk]) of the linearized loop, counting evaluations."""

    def __init__(self, loop: _Loop):
        self.loop = loop
        self.gains = loop.gains
        self.n_evaluations = 0
        self.max_residual = 0.0

    def linearize(self, q: Vector) -> tuple[np.ndarray, np.ndarray]:
        """(equilibrium, Jacobian) at q."""
        plant, yr = tuple(q[:3]), float(q[3])
        z = self.loop.equilibrium(yr, plant, self.gains)
        self.n_evaluations += 1
        self.max_residual = max(self.max_residual, float(np.max(np.abs(self.loop.rhs(z, yr, plant, self.gains)))))
        return z, self.loop.jacobian(z, yr, plant, self.gains)

    def __call__(self, q: Vector) -> np.ndarray:
        z, J = self.linearize(q)
        coefficients = characteristic_polynomial(J)[:-1]
        if not self.loop.first_order:
            return coefficients
        return np.append(coefficients, error_gain_perturbation(z, q[:3], self.gains.nominal))


def _search_hull(
    features: Callable[[np.ndarray], np.ndarray], bounds: np.ndarray, grid: np.ndarray, margin: float
) -> tuple[np.ndarray, np.ndarray]:
    """Interval hull of features over the box `bounds` (rows lo, hi) by search, then widened.

    Every grid point is evaluated; then, for each feature's min and max, L-BFGS-B (bounded, on
    the box scaled to [0, 1]) starts from the best grid point. Every point evaluated on the way
    updates every feature's extremes. Each interval is widened by margin times its width on
    each side. Not a rigorous bound (see CAVEAT).
    """
    values = np.array([features(q) for q in grid])
    lo, hi = values.min(axis=0), values.max(axis=0)
    free = bounds[:, 1] > bounds[:, 0]
    span = np.where(free, bounds[:, 1] - bounds[:, 0], 1.0)
    scale = np.maximum(np.abs(values).max(axis=0), 1e-300)

    def objective(t: np.ndarray, i: int, sign: float) -> float:
        q = bounds[:, 0].copy()
        q[free] += t * span[free]
        v = features(np.clip(q, bounds[:, 0], bounds[:, 1]))
        np.minimum(lo, v, out=lo)
        np.maximum(hi, v, out=hi)
        return sign * v[i] / scale[i]

    for i, sign in itertools.product(range(values.shape[1]), (1.0, -1.0)):
        start = grid[np.argmin(sign * values[:, i])]
        optimize.minimize(
            objective,
            ((start - bounds[:, 0]) / span)[free],
            args=(i, sign),
            method="L-BFGS-B",
            bounds=[(0.0, 1.0)] * int(free.sum()),
            options={"eps": 1e-7, "maxiter": 50},
        )
    pad = margin * (hi - lo)
    return lo - pad, hi + pad


def _axis(bounds: tuple[float, float], n: int) -> np.ndarray:
    """n equally spaced values over [lo, hi] including the ends (the midpoint for n = 1)."""
    lo, hi = bounds
    return np.array([0.5 * (lo + hi)]) if n == 1 or lo == hi else np.linspace(lo, hi, n)


def certify(
    epsilon: float,
    L1: float,
    L2: float,
    k_e: float,
    scaling: str = "paper",
    box: Mapping[str, tuple[float, float]] = DEFAULT_BOX,
    yr_range: tuple[float, float] = (3.5, 4.5),
    n_operating_points: int = 5,
    n_grid: int = 5,
    margin: float = 0.05,
    n_samples: int = 500,
    seed: int = 0,
    rtol: float = RTOL,
    method: str = "proof",
    **proof_options: Any,
) -> Certificate | Proof:
    """Robust-stability certificate of the HGO-FL design (epsilon, L1, L2, k_e) over box x yr_range.

    method "proof" (the default): tuning.proof.prove, interval arithmetic with subdivision, a
    verdict proof / counterexample / undecided (`proof_options`: its max_boxes, margin_...; the
    search's options are then unused). method "search": the search-based certificate below. The
    hull is searched on a grid of n_grid values per plant parameter times n_operating_points
    values of yr, then refined by bounded local search over (Da, b, gamma, yr) continuously, and
    widened by `margin` (a fraction of each interval's width, each side). The cross-check draws
    n_samples uniform points (seeded) plus the 16 corners of the box x yr_range.
    """
    if _method(method) == "proof":
        return _prove("fl", {"epsilon": epsilon, "L1": L1, "L2": L2, "k_e": k_e}, scaling, box, yr_range, proof_options)
    start = time.perf_counter()
    gains = LoopGains.from_design(epsilon, L1, L2, k_e, scaling)
    design = {"epsilon": epsilon, "L1": L1, "L2": L2, "k_e": k_e}
    loop = _Loop(
        "HGO-FL",
        gains,
        closed_loop_rhs,
        closed_loop_jacobian,
        closed_loop_equilibrium,
        4,
        {**{k: float(v) for k, v in design.items()}, "scaling": scaling, "l1": gains.l1, "l2": gains.l2},
        first_order=True,
    )
    return _certify(loop, start, box, yr_range, n_operating_points, n_grid, margin, n_samples, seed, rtol)


def certify_extended(
    epsilon: float,
    L1: float,
    L2: float,
    L3: float,
    k_e: float,
    scaling: str = "paper",
    method: str = "proof",
    **options: Any,
) -> Certificate | Proof:
    """Robust-stability certificate of the EHGO-FL design (epsilon, L1, L2, L3, k_e): the quintic
    of the loop linearized with the extended observer, by the same proof, or (method "search")
    the same search, Kharitonov test and cross-check as `certify`, whose keyword options (box,
    yr_range, n_grid, ... or the proof's) it takes. The first-order check does not apply
    (FIRST_ORDER_EXTENDED), and the search's record says so."""
    if _method(method) == "proof":
        design = {"epsilon": epsilon, "L1": L1, "L2": L2, "L3": L3, "k_e": k_e}
        box, yr_range = options.pop("box", DEFAULT_BOX), options.pop("yr_range", (3.5, 4.5))
        return _prove("ehgo", design, scaling, box, yr_range, options)
    start = time.perf_counter()
    gains = ExtendedLoopGains.from_extended_design(epsilon, L1, L2, L3, k_e, scaling)
    design = {"epsilon": epsilon, "L1": L1, "L2": L2, "L3": L3, "k_e": k_e}
    loop = _Loop(
        "EHGO-FL",
        gains,
        extended_closed_loop_rhs,
        extended_closed_loop_jacobian,
        extended_closed_loop_equilibrium,
        5,
        {
            **{k: float(v) for k, v in design.items()},
            "scaling": scaling,
            "l1": gains.l1,
            "l2": gains.l2,
            "l3": gains.l3,
        },
        first_order=False,
    )
    return _certify(loop, start, **options)


METHODS = ("proof", "search")


def _method(method: str) -> str:
    """`method` checked: ValueError naming it unless it is one of METHODS."""
    if method not in METHODS:
        raise ValueError(f"method = {method!r} must be one of {', '.join(METHODS)}")
    return method


def _prove(
    kind: str,
    design: Mapping[str, float],
    scaling: str,
    box: Mapping[str, tuple[float, float]],
    yr_range: tuple[float, float],
    options: Mapping[str, Any],
) -> Proof:
    """tuning.proof.prove of the design's loop (the gains checked as the search checks them).
    Imported here, not at the top: tuning.proof builds on tuning.loops, not on this module."""
    from tuning.proof import loop_model, prove

    return prove(loop_model(kind, design, scaling), box, yr_range, **options)


_CERTIFIERS: dict[str, Callable[..., Certificate | Proof]] = {"fl": certify, "ehgo": certify_extended}


def certify_design(
    kind: str, gains: Mapping[str, float], scaling: str = "paper", **options: Any
) -> Certificate | Proof:
    """The certificate of a design of controller kind `kind` (fmus/components/problem.py) from its
    gains by name (the kind's tuned gains; extra names are ignored), by the kind's certifier
    (method "proof" unless options say "search"). ValueError for a kind that is not certified or a
    missing gain, naming it."""
    spec = controller_kind(kind)
    if not spec.certified or kind not in _CERTIFIERS:
        raise ValueError(f"controller kind {kind!r} ({spec.label}) has no robust-stability certificate")
    missing = [name for name in spec.gains if name not in gains]
    if missing:
        raise ValueError(f"{spec.label} design lacks gain(s) {', '.join(missing)}")
    return _CERTIFIERS[kind](*(float(gains[name]) for name in spec.gains), scaling=scaling, **options)


def _certify(
    loop: _Loop,
    start: float,
    box: Mapping[str, tuple[float, float]] = DEFAULT_BOX,
    yr_range: tuple[float, float] = (3.5, 4.5),
    n_operating_points: int = 5,
    n_grid: int = 5,
    margin: float = 0.05,
    n_samples: int = 500,
    seed: int = 0,
    rtol: float = RTOL,
) -> Certificate:
    """The certificate of `loop` (see `certify` for the options); `start` is when it began."""
    bounds = _validated_bounds(box, yr_range)
    if n_operating_points < 1 or n_grid < 1 or n_samples < 0 or margin < 0:
        raise ValueError("n_operating_points and n_grid must be >= 1, n_samples and margin >= 0")
    n, k_e = loop.degree, loop.gains.k_e
    features = _LoopFeatures(loop)
    axes = [_axis(tuple(row), n_grid) for row in bounds[:3]] + [_axis(tuple(bounds[3]), n_operating_points)]
    grid = np.array(list(itertools.product(*axes)))
    lo, hi = _search_hull(features, bounds, grid, margin)
    hull_lo, hull_hi = np.append(lo[:n], 1.0), np.append(hi[:n], 1.0)  # monic
    interval = kharitonov(hull_lo, hull_hi, rtol)
    first = (
        FirstOrderResult(k_e, float(lo[n]), float(hi[n]), kharitonov([k_e + lo[n], 1.0], [k_e + hi[n], 1.0], rtol))
        if loop.first_order
        else None
    )

    rng = np.random.default_rng(seed)
    corners = np.array(list(itertools.product(*bounds)))
    samples = np.vstack([corners, bounds[:, 0] + rng.random((n_samples, 4)) * (bounds[:, 1] - bounds[:, 0])])
    sampled = np.array([features(q) for q in samples])
    worst = max(float(np.max(np.roots(np.append(1.0, c[::-1])).real)) for c in sampled[:, :n])
    outside = int(np.count_nonzero(np.any((sampled < lo) | (sampled > hi), axis=1)))
    sampling = SamplingCheck(len(samples), worst, worst < 0.0, outside)

    mid_yr = 0.5 * (bounds[3, 0] + bounds[3, 1])
    nominal_poles = tuple(np.linalg.eigvals(features.linearize(loop.gains.nominal + (mid_yr,))[1]))
    grid_text = "x".join(str(a.size) for a in axes[:3])
    method = (
        f"grid {grid_text} (Da, b, gamma) x {axes[3].size} operating points (yr) + bounded local search "
        f"(L-BFGS-B over Da, b, gamma, yr from the best grid point of each bound), widened by "
        f"{100 * margin:g}% of each interval's width on each side; not a rigorous bound"
    )
    settings = {
        "box": {p: list(map(float, bounds[i])) for i, p in enumerate(PARAMETERS)},
        "yr_range": list(map(float, bounds[3])),
        "n_operating_points": int(n_operating_points),
        "n_grid": int(n_grid),
        "margin": float(margin),
        "n_samples": int(n_samples),
        "seed": int(seed),
        "rtol": float(rtol),
        "nominal": dict(zip(PARAMETERS, loop.gains.nominal, strict=True)),
    }
    return Certificate(
        robust=bool(interval.robust and (first is None or first.robust) and outside == 0),
        loop=loop.label,
        design=loop.design,
        settings=settings,
        operating_points=tuple(map(float, axes[3])),
        hull_lower=tuple(map(float, hull_lo)),
        hull_upper=tuple(map(float, hull_hi)),
        hull_method=method,
        interval=interval,
        first_order=first,
        sampling=sampling,
        nominal_poles=nominal_poles,
        max_equilibrium_residual=features.max_residual,
        n_evaluations=features.n_evaluations,
        elapsed_s=time.perf_counter() - start,
        first_order_note="" if loop.first_order else FIRST_ORDER_EXTENDED,
    )


def not_certified_reason(kind: str, gains: Iterable[str] = ()) -> str:
    """Why a design of controller kind `kind` (for PARAMETER_KIND: of the FMU parameters `gains`)
    gets no certificate (the record's and report's text)."""
    loops = " and ".join(controller_kind(k).label for k in _CERTIFIERS)
    if kind == PARAMETER_KIND:
        return (
            f"not applicable: the tuned gains ({', '.join(gains)}) are not a design the certificate models "
            f"(the Kharitonov certificate is of the {loops} loops' gains)"
        )
    return f"the Kharitonov certificate is of the {loops} loops, not of a {controller_kind(kind).label}"
