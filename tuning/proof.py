"""A robust-stability certificate that is a proof: interval arithmetic over the plant box.

`prove(loop, ...)` decides whether the linearized closed loop (HGO-FL quartic or EHGO-FL quintic,
the loops of tuning.robust) is Hurwitz at every plant (Da, b, gamma) of the box and every constant
reference yr of the range. Every quantity is enclosed with python-flint's arb balls (rigorous
outward-rounded midpoint-radius intervals, exp included), over sub-boxes that are bisected where
the enclosure is too wide to decide:

1. The operating equilibrium. The EHGO-FL loop's is explicit (sigmahat integrates the innovation,
   so x2 = xhat2 = yr). The HGO-FL loop's reduces to one scalar equation F(e) = 0 in e = x2 - yr
   (the other states follow from e explicitly; `_hgo_residual`); a parametric interval Newton step
   N(X) = m - F(m, Q) / F'(X, Q) contained in X proves that for every plant of the sub-box Q there
   is exactly one equilibrium with e in X (Moore's theorem), and encloses it.
2. The Jacobian's entries at that equilibrium, in the coordinates (x, x - xhat[, sigmahat]), then
   its characteristic polynomial (principal minors by Laplace expansion, no division), in the
   mean-value form f(c) + f'(Q)(Q - c) by forward differentiation (`Dual`), give an interval
   polynomial that holds every plant's polynomial of the sub-box.
3. Kharitonov's four polynomials of that interval polynomial, each tested by the Routh array in
   ball arithmetic (every first-column entry provably > 0), prove the sub-box Hurwitz.

Verdicts: "proof" (every sub-box proven: rigorous), "counterexample" (a box point, the centre of
a sub-box or a corner of the box, whose linearization has a root with real part >= 0 by numpy, or
with no closed-loop equilibrium on the operating branch; reported with its roots or the reason),
or "undecided" (the budget ran out; the smallest sub-box that was not decided is reported). The
guaranteed margin is an upper bound on the largest real part over the box (Kharitonov on the
shifted polynomials p(s - sigma) of every proven sub-box); next to it the sampled estimate, the
largest real part numpy finds at the points the search evaluated, and the worst plant, where
that is reached.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from flint import arb, arb_poly

from fmus.components.problem import controller_kind
from tuning import loops

Interval = arb  # a rigorous enclosure (midpoint-radius ball)
NAMES = ("Da", "b", "gamma", "yr")  # the order of a point / sub-box


def iv(lo: float, hi: float | None = None) -> arb:
    """The ball that holds [lo, hi] (a point when hi is None): midpoint and a radius rounded up
    (arb's union of the two ends would be up to 4 times wider)."""
    if hi is None or hi == lo:
        return arb(lo)
    mid = 0.5 * (lo + hi)
    radius = max(hi - mid, mid - lo)  # exact (Sterbenz), or rounded: the margin below covers it
    return arb(mid, radius * (1.0 + 2.0**-40) + 5e-324)


def _logistic_log(log_rate: arb) -> arb:
    """1 / (1 + exp(-w)): the conversion Da*phi / (1 + Da*phi) with w = log(Da*phi), monotone."""
    return 1 / (1 + (-log_rate).exp())


def _exponent(x2: arb, gamma: arb) -> arb:
    """gamma*x2 / (gamma + x2) written with each variable once (x2 > 0): 1 / (1/x2 + 1/gamma)."""
    return 1 / (1 / x2 + 1 / gamma)


def _conversion(x2: arb, Da: arb, gamma: arb) -> arb:
    """x1 at equilibrium: Da*phi(x2) / (1 + Da*phi(x2)), the reaction's conversion."""
    return _logistic_log(Da.log() + _exponent(x2, gamma))


def _squared_factor(x2: arb, gamma: arb) -> arb:
    """(gamma / (gamma + x2))^2, the chain factor of phi'(x2) / phi(x2)."""
    f = 1 / (1 + x2 / gamma)
    return f * f


# ----------------------------------------------------------------------------- Hurwitz in balls


def hurwitz(coefficients: Sequence[arb]) -> bool:
    """True when every polynomial a0 + a1 s + ... (ascending balls, a_n > 0) is Hurwitz: the Routh
    array's first column provably positive. False means not proven (not that it is unstable)."""
    d = list(reversed(coefficients))
    if not all(c > 0 for c in d):  # necessary, and the Routh divisions need it
        return False
    rows = [d[0::2], d[1::2]]
    while len(rows) < len(d):
        above, prev = rows[-2], rows[-1]
        if not prev[0] > 0:
            return False
        new = [
            above[j + 1] - above[0] * (prev[j + 1] if j + 1 < len(prev) else 0) / prev[0] for j in range(len(above) - 1)
        ]
        rows.append(new or [arb(0)])
    return all(r[0] > 0 for r in rows)


_PATTERNS = ("LLUU", "UULL", "LUUL", "ULLU")  # Kharitonov's four, a0 a1 a2 a3 repeating


def kharitonov_proven(coefficients: Sequence[arb]) -> bool:
    """Kharitonov's theorem on the interval polynomial the balls enclose (ascending, leading > 0):
    True when its four vertex polynomials are proven Hurwitz, hence every member is."""
    if not coefficients[-1] > 0:
        return False
    bounds = {"L": [c.lower() for c in coefficients], "U": [c.upper() for c in coefficients]}
    return all(hurwitz([bounds[pattern[i % 4]][i] for i in range(len(coefficients))]) for pattern in _PATTERNS)


def shifted(coefficients: Sequence[arb], sigma: float) -> list[arb]:
    """Ascending coefficients of p(s - sigma): its roots are p's moved right by sigma, so p(s - sigma)
    Hurwitz means every root of p has real part < -sigma."""
    p = arb_poly(list(coefficients))(arb_poly([arb(-sigma), arb(1)]))
    return list(p.coeffs())


# ----------------------------------------------------------------------------- the loops


@dataclass(frozen=True)
class LoopModel:
    """One closed loop for the proof: its label, gains, numpy point model (tuning.robust) and its
    enclosure over a sub-box.

    enclose(box, guess) -> (characteristic polynomial balls, x2 enclosure) or None when the
    equilibrium could not be enclosed on that sub-box (then it is bisected); box is four balls
    (Da, b, gamma, yr), guess the point equilibrium's e = x2 - yr at its centre."""

    label: str
    gains: loops.LoopGains
    jacobian: Callable[..., np.ndarray]
    equilibrium: Callable[..., np.ndarray]
    enclose: Callable[[Sequence[arb], float], tuple[list[arb], arb] | None]
    design: dict
    step: float | None = None  # the sampled-data loop at this communication step (tuning.sampled)
    roots: Callable[..., tuple[complex, ...]] | None = None  # (z, q) -> the point's roots; None: eig(J)


def _nominal(gains: loops.LoopGains) -> tuple[arb, arb, arb]:
    return tuple(arb(v) for v in gains.nominal)  # type: ignore[return-value]


def _hgo_residual(e: Any, box: Sequence[Any], gains: loops.LoopGains) -> tuple[Any, Any]:
    """(F(e), F'(e)) of the HGO-FL loop's equilibrium equation in e = x2 - yr.

    At an equilibrium the observer's dxhat2/dt = 0 gives xhat2 = yr + l2 e / K, K = k_e + l2, its
    dxhat1/dt = 0 gives xhat1, the plant's dx1/dt = 0 gives x1 = h(x2) (the conversion), and its
    dx2/dt = 0 with u of the FL law leaves F(e) = -k_e (1 + l2) e / K + b_n g(xhat2) (1 - l1 k_e e / K)
    - b h(x2) = 0, g the nominal model's conversion (see docs/certificate.md for the algebra)."""
    Da, b, gamma, yr = box
    Da_n, b_n, g_n = _nominal(gains)
    k, l1, l2 = arb(gains.k_e), arb(gains.l1), arb(gains.l2)
    K = k + l2
    x2, xh2 = yr + e, yr + l2 * e / K
    g, h = _conversion(xh2, Da_n, g_n), _conversion(x2, Da, gamma)
    shrink = 1 - l1 * k * e / K  # 1 - l1 (x2 - xhat2)
    F = -k * (1 + l2) * e / K + b_n * g * shrink - b * h
    dg = g * (1 - g) * _squared_factor(xh2, g_n)
    dh = h * (1 - h) * _squared_factor(x2, gamma)
    dF = -k * (1 + l2) / K + b_n * dg * (l2 / K) * shrink - b_n * g * l1 * k / K - b * dh
    return F, dF


def _interval_newton(guess: float, box: Sequence[arb], gains: loops.LoopGains) -> arb | None:
    """The enclosure of the unique root of F in a window around `guess` for every plant of `box`,
    or None. Epsilon-inflation: X = guess +- w, widened until N(X) lies inside X, then tightened."""
    width = 1e-9 + 1e-6 * abs(guess)
    X = iv(guess - width, guess + width)
    for _ in range(30):
        F, _ = _hgo_residual(arb(X.mid()), box, gains)
        _, dF = _hgo_residual(X, box, gains)
        if dF.contains(0):
            return None
        N = X.mid() - F / dF
        if N.lower() > X.lower() and N.upper() < X.upper():
            for _ in range(8):  # N(X) is in X; further steps tighten it while they gain
                F, _ = _hgo_residual(arb(N.mid()), box, gains)
                _, dF = _hgo_residual(N, box, gains)
                tighter = (N.mid() - F / dF).intersection(N)
                if not tighter.rad() < 0.9 * N.rad():
                    return tighter
                N = tighter
            return N
        X = X.union(N)
        X = iv(float(X.lower()) - float(X.rad()), float(X.upper()) + float(X.rad()))
    return None


class Dual:
    """A ball with its gradient over the four sub-box variables (Da, b, gamma, yr), both enclosed
    over the sub-box: forward differentiation for the mean-value form f(Q) in f(c) + f'(Q)(Q - c),
    whose excess width shrinks with the square of the sub-box's, where the plain enclosure's only
    shrinks with it."""

    __slots__ = ("v", "g")

    def __init__(self, v: arb, g: Iterable[arb]):
        self.v, self.g = v, tuple(g)

    @staticmethod
    def _split(other: Dual | arb | int) -> tuple[arb, tuple[arb, ...] | None]:
        return (other.v, other.g) if isinstance(other, Dual) else (arb(other), None)

    def __add__(self, other: Dual | arb | int) -> Dual:
        v, g = self._split(other)
        return Dual(self.v + v, self.g if g is None else (a + b for a, b in zip(self.g, g, strict=True)))

    __radd__ = __add__

    def __neg__(self) -> Dual:
        return Dual(-self.v, (-a for a in self.g))

    def __sub__(self, other: Dual | arb | int) -> Dual:
        return self + (-other)

    def __rsub__(self, other: arb | int) -> Dual:
        return (-self) + other

    def __mul__(self, other: Dual | arb | int) -> Dual:
        v, g = self._split(other)
        if g is None:
            return Dual(self.v * v, (a * v for a in self.g))
        return Dual(self.v * v, (a * v + self.v * b for a, b in zip(self.g, g, strict=True)))

    __rmul__ = __mul__

    def __truediv__(self, other: Dual | arb | int) -> Dual:
        v, g = self._split(other)
        q = self.v / v
        if g is None:
            return Dual(q, (a / v for a in self.g))
        return Dual(q, ((a - q * b) / v for a, b in zip(self.g, g, strict=True)))

    def __rtruediv__(self, other: arb | int) -> Dual:
        q = arb(other) / self.v
        return Dual(q, (-q * a / self.v for a in self.g))

    def exp(self) -> Dual:
        v = self.v.exp()
        return Dual(v, (a * v for a in self.g))

    def log(self) -> Dual:
        return Dual(self.v.log(), (a / self.v for a in self.g))


def _seeded(box: Sequence[arb]) -> list[Dual]:
    """The sub-box's variables as Duals: variable i has gradient e_i."""
    return [Dual(x, (arb(1) if j == i else arb(0) for j in range(len(box)))) for i, x in enumerate(box)]


def _mean_value(centre: Sequence[arb], dual: Sequence, box: Sequence[arb], natural: Sequence[arb]) -> list[arb]:
    """f(Q) enclosed by f(c) + f'(Q) (Q - c), intersected with the natural enclosure f(Q)."""
    out = []
    for fc, d, plain in zip(centre, dual, natural, strict=True):
        if not isinstance(d, Dual):  # a constant (the monic leading coefficient)
            out.append(plain)
            continue
        value = fc + sum((gi * (x - x.mid()) for gi, x in zip(d.g, box, strict=True)), arb(0))
        out.append(value.intersection(plain) if value.overlaps(plain) else value)
    return out


def _hgo_entries(e, box, gains: loops.LoopGains) -> tuple:
    """(r1, r2, n1, n2, b): the HGO-FL loop's Jacobian entries at the equilibrium with e = x2 - yr
    (balls or Duals). r = Da (1 - x1) phi with 1 - x1 = 1 / (1 + Da phi), so dr/dx1 = -Da phi and
    dr/dx2 = x1 (gamma/(gamma + x2))^2; likewise the nominal copy at xhat2, whose 1 - xhat1 is
    (1 - l1 (x2 - xhat2)) / (1 + Da_n phi_n)."""
    Da, b, gamma, yr = box
    Da_n, b_n, g_n = _nominal(gains)
    k, l1, l2 = arb(gains.k_e), arb(gains.l1), arb(gains.l2)
    K = k + l2
    x2, xh2 = yr + e, yr + e * (l2 / K)
    r1 = -(Da.log() + _exponent(x2, gamma)).exp()
    r2 = _conversion(x2, Da, gamma) * _squared_factor(x2, gamma)
    n1 = -(Da_n.log() + _exponent(xh2, g_n)).exp()
    n2 = _conversion(xh2, Da_n, g_n) * (1 - e * (l1 * k / K)) * _squared_factor(xh2, g_n)
    return r1, r2, n1, n2, b


def _ehgo_entries(e, box, gains: loops.LoopGains) -> tuple:
    """(r1, r2, n1, n2, b) of the EHGO-FL loop: its equilibrium is explicit, x2 = xhat2 = yr and
    x1, xhat1 the plant's and the nominal model's conversion at yr (e is not used)."""
    Da, b, gamma, yr = box
    Da_n, _, g_n = _nominal(gains)
    r1 = -(Da.log() + _exponent(yr, gamma)).exp()
    r2 = _conversion(yr, Da, gamma) * _squared_factor(yr, gamma)
    n1 = -(Da_n.log() + _exponent(yr, g_n)).exp()
    n2 = _conversion(yr, Da_n, g_n) * _squared_factor(yr, g_n)
    return r1, r2, n1, n2, b


def _enclose(
    box: Sequence[arb],
    guess: float,
    gains: loops.LoopGains,
    extended: bool,
    matrix: Callable[..., list[list]] | None = None,
    transform: Callable[[list], list] | None = None,
) -> tuple[list[arb], arb] | None:
    """The loop's characteristic polynomial over a sub-box (mean-value form) and the enclosure of
    x2; None when the HGO-FL loop's equilibrium could not be enclosed there. `matrix` builds the
    matrix from the Jacobian entries (default `_error_coordinates`; tuning.sampled's for the
    sampled loop), `transform` maps the polynomial enclosed to the one tested Hurwitz."""
    l3 = arb(gains.l3) if isinstance(gains, loops.ExtendedLoopGains) and extended else None
    entries: Callable[..., tuple] = _ehgo_entries if extended else _hgo_entries
    centre = [arb(x.mid()) for x in box]
    X: Any = None  # e = x2 - yr over the sub-box, at its centre, and as a Dual (the HGO-FL loop's)
    Xc: Any = None
    de: Any = None
    x2 = box[3]
    if not extended:
        X, Xc = _interval_newton(guess, box, gains), _interval_newton(guess, centre, gains)
        if X is None or Xc is None:
            return None
        F, dF = _hgo_residual(X, _seeded(box), gains)  # F's gradient in q and F_e, over (X, Q)
        de = Dual(X, (-gi / dF.v for gi in F.g))  # the implicit function's de/dq = -F_q / F_e
        x2 = box[3] + X

    def polynomial(e: Any, q: Sequence) -> list:
        r1, r2, n1, n2, b = entries(e, q, gains)
        return _charpoly((matrix or _error_coordinates)(r1, r2, n1, n2, b, gains, l3))

    natural = polynomial(X, box)
    enclosed = _mean_value(polynomial(Xc, centre), polynomial(de, _seeded(box)), box, natural)
    return (enclosed if transform is None else transform(enclosed)), x2


def _error_coordinates(r1, r2, n1, n2, b, gains: loops.LoopGains, l3: arb | None = None) -> list[list]:
    """The loop's Jacobian (tuning.loops.closed_loop_jacobian, or the extended one with l3) in the
    coordinates (x, x - xhat[, sigmahat]): an exact integer similarity, so the same characteristic
    polynomial, but the plant-model mismatch (r - n, b r - b_n n) is all the coupling between the
    controlled plant and the observer's error, and the large gains meet only the exact entries and
    the narrow nominal ones. Enclosing the polynomial from it is far tighter than from z."""
    Da_n, b_n, g_n = _nominal(gains)
    k, l1, l2 = arb(gains.k_e), arb(gains.l1), arb(gains.l2)
    one = arb(1)
    m1, m2 = b_n * n1 - b * r1, b_n * n2 - b * r2  # the mismatch in the energy balance's partials
    rows = [
        [-one + r1, r2, 0, 0],
        [m1, m2 - k, -b_n * n1, k - one - b_n * n2],
        [r1 - n1, r2 - n2, -one + n1, n2 - l1],
        [m1, m2, -b_n * n1, -one - l2 - b_n * n2],
    ]
    if l3 is None:
        return rows
    rows = [row + [arb(-1) if i in (1, 3) else 0] for i, row in enumerate(rows)]
    return [*rows, [0, 0, 0, l3, 0]]


def _charpoly(J: Sequence[Sequence[arb | int]]) -> list[arb]:
    """Ascending coefficients of det(sI - J), enclosed: the coefficient of s^(n-k) is (-1)^k times
    the sum of J's k x k principal minors, each by Laplace expansion (no division: arb's own
    charpoly and det divide, and their enclosures of an interval matrix are orders wider)."""
    n = len(J)
    memo: dict[tuple[tuple[int, ...], tuple[int, ...]], arb] = {}

    def minor(rows: tuple[int, ...], cols: tuple[int, ...]) -> arb:
        if len(rows) == 1:
            entry = J[rows[0]][cols[0]]
            return arb(entry) if isinstance(entry, int) else entry
        key = (rows, cols)
        if key not in memo:
            total, head, rest = arb(0), rows[0], rows[1:]
            for position, col in enumerate(cols):
                entry = J[head][col]
                if isinstance(entry, int) and entry == 0:
                    continue
                term = entry * minor(rest, cols[:position] + cols[position + 1 :])
                total = total - term if position % 2 else total + term
            memo[key] = total
        return memo[key]

    coefficients = [arb(1)]
    for k in range(1, n + 1):
        total = arb(0)
        for idx in itertools.combinations(range(n), k):
            total = minor(idx, idx) + total
        coefficients.append(-total if k % 2 else total)
    return coefficients[::-1]


def loop_model(kind: str, gains: Mapping[str, float], scaling: str = "paper") -> LoopModel:
    """The proof's model of the loop of controller kind `kind` (a certified kind: HGO-FL, or EHGO-FL
    with the gain L3) with `gains` (by name; checked by tuning.loops' LoopGains). Its sampled-data
    loop at a step: tuning.sampled.sampled_model(loop_model(...), step)."""
    spec = controller_kind(kind)
    if not spec.certified:
        raise ValueError(f"controller kind {kind!r} ({spec.label}) has no proof: it is not a certified kind")
    extended = "L3" in spec.gains
    names = ("epsilon", "L1", "L2", "L3", "k_e") if extended else ("epsilon", "L1", "L2", "k_e")
    values = [float(gains[n]) for n in names]
    g: loops.LoopGains = (
        loops.ExtendedLoopGains.from_extended_design(values[0], values[1], values[2], values[3], values[4], scaling)
        if extended
        else loops.LoopGains.from_design(values[0], values[1], values[2], values[3], scaling)
    )
    effective = {"l1": g.l1, "l2": g.l2, **({"l3": g.l3} if isinstance(g, loops.ExtendedLoopGains) else {})}
    return LoopModel(
        spec.label,
        g,
        loops.extended_closed_loop_jacobian if extended else loops.closed_loop_jacobian,
        loops.extended_closed_loop_equilibrium if extended else loops.closed_loop_equilibrium,
        lambda box, guess: _enclose(box, guess, g, extended),
        {**dict(zip(names, values, strict=True)), "scaling": scaling, **effective},
    )


# ----------------------------------------------------------------------------- the search


@dataclass(frozen=True)
class PointCheck:
    """One plant point by numpy: the equilibrium's e = x2 - yr and the linearization's roots, or
    why there is no equilibrium on the operating branch."""

    point: tuple[float, float, float, float]
    roots: tuple[complex, ...] = ()
    e: float = 0.0
    reason: str = ""

    @property
    def max_real_part(self) -> float:
        return max(r.real for r in self.roots) if self.roots else math.inf

    def to_dict(self) -> dict:
        return {
            **dict(zip(NAMES, self.point, strict=True)),
            "max_real_part": self.max_real_part if self.roots else None,
            "roots": loops._pairs(np.array(self.roots)),
            **({"reason": self.reason} if self.reason else {}),
        }


def check_point(model: LoopModel, point: Sequence[float] | np.ndarray) -> PointCheck:
    """The loop at one plant point (Da, b, gamma, yr) by numpy: its equilibrium continued from the
    nominal one (tuning.robust), then the Jacobian's eigenvalues."""
    q = tuple(float(v) for v in point)
    try:
        z = model.equilibrium(q[3], q[:3], model.gains)
    except loops.EquilibriumError as error:
        return PointCheck(q, reason=str(error))  # type: ignore[arg-type]
    if model.roots is not None:
        roots = model.roots(z, q)
    else:
        roots = tuple(complex(r) for r in np.linalg.eigvals(model.jacobian(z, q[3], q[:3], model.gains)))
    return PointCheck(q, roots, float(z[1] - q[3]))  # type: ignore[arg-type]


@dataclass
class Proof:
    """The verdict of `prove` and its evidence (see the module docstring)."""

    verdict: str
    loop: str
    design: dict
    settings: dict
    margin: float | None = None  # every root's real part <= margin over the box (a proof only)
    sampled_max_real_part: float = math.nan
    worst_plant: dict = field(default_factory=dict)
    counterexample: dict | None = None
    undecided_box: dict | None = None
    n_boxes: int = 0
    n_proven: int = 0
    smallest_box: dict = field(default_factory=dict)
    x2_enclosure: tuple[float, float] = (math.nan, math.nan)
    nominal_poles: tuple[complex, ...] = ()
    elapsed_s: float = 0.0

    @property
    def robust(self) -> bool:
        return self.verdict == "proof"

    def ended(self, verdict: str, worst: PointCheck, start: float, **fields) -> Proof:
        """This record with its verdict, the least stable point checked and the time since `start`."""
        for name, value in fields.items():
            setattr(self, name, value)
        self.verdict = verdict
        self.sampled_max_real_part = worst.max_real_part
        self.worst_plant = worst.to_dict()
        self.elapsed_s = time.perf_counter() - start
        return self

    def to_dict(self) -> dict:
        """The JSON record (tune.json's `certificate`, the report's)."""
        return {
            "robust": self.robust,
            "rigorous": self.robust,
            "method": "proof",
            "verdict": self.verdict,
            "loop": self.loop,
            "degree": 4 if self.loop.startswith("HGO-FL") else 5,
            "design": self.design,
            "settings": self.settings,
            "margin": self.margin,
            "sampled_max_real_part": self.sampled_max_real_part,
            "worst_plant": self.worst_plant,
            "counterexample": self.counterexample,
            "undecided_box": self.undecided_box,
            "n_boxes": self.n_boxes,
            "n_proven": self.n_proven,
            "smallest_box": self.smallest_box,
            "x2_enclosure": list(self.x2_enclosure),
            "nominal_poles": loops._pairs(np.array(self.nominal_poles)),
            "elapsed_s": self.elapsed_s,
            "method_text": METHOD_TEXT,
        }


METHOD_TEXT = (
    "interval arithmetic (python-flint arb balls) over sub-boxes of Da x b x gamma x yr, bisected "
    "until decided: the equilibrium enclosed by a parametric interval Newton step (HGO-FL) or "
    "explicit (EHGO-FL), the characteristic polynomial enclosed, Kharitonov's four polynomials "
    "proven Hurwitz by the Routh array in ball arithmetic. A statement about the linearizations at "
    "constant yr, d = 0, no saturation, at the operating equilibrium (the unique one in the x2 "
    "enclosure of each sub-box), not about the nonlinear loop under a moving reference."
)


def _box_record(box: np.ndarray) -> dict:
    return {name: [float(lo), float(hi)] for name, (lo, hi) in zip(NAMES, box, strict=True)}


def prove(
    model: LoopModel,
    box: Mapping[str, tuple[float, float]] = loops.DEFAULT_BOX,
    yr_range: tuple[float, float] = (3.5, 4.5),
    max_boxes: int = 20000,
    margin_fraction: float = 0.25,
    margin_depth: int = 2,
    margin_steps: int = 5,
) -> Proof:
    """Prove `model` Hurwitz over box x yr_range, or find a counterexample, or say where it is
    undecided after max_boxes sub-boxes (see the module docstring).

    The guaranteed margin: a sub-box is first proven for p(s - sigma) with sigma = margin_fraction
    times the slowest decay rate found at the nominal plant and the corners; a sub-box that
    cannot be, once bisected margin_depth times per axis (or past half the budget), is accepted
    when p itself is proven, with the sigma that margin_steps bisections prove there. The margin
    is the least sigma, negated: an upper bound on every root's real part over the box."""
    start = time.perf_counter()
    bounds = loops._validated_bounds(box, yr_range)
    if max_boxes < 1:
        raise ValueError(f"max_boxes = {max_boxes} must be >= 1")
    span = np.where(bounds[:, 1] > bounds[:, 0], bounds[:, 1] - bounds[:, 0], 1.0)
    settings = {
        "box": {p: list(map(float, bounds[i])) for i, p in enumerate(loops.PARAMETERS)},
        "yr_range": list(map(float, bounds[3])),
        **{"max_boxes": int(max_boxes), "margin_fraction": float(margin_fraction)},
        **{"margin_depth": int(margin_depth), "margin_steps": int(margin_steps)},
        "nominal": dict(zip(loops.PARAMETERS, model.gains.nominal, strict=True)),
        "step": model.step,  # the sampled loop's communication step; None: the continuous loop
    }
    mid_yr = 0.5 * (bounds[3, 0] + bounds[3, 1])
    nominal = check_point(model, (*model.gains.nominal, mid_yr))
    record = Proof("undecided", model.label, model.design, settings, nominal_poles=nominal.roots)
    corners = [np.array(c) for c in np.array(np.meshgrid(*bounds, indexing="ij")).reshape(4, -1).T]
    worst = _worst_point(model, [np.array(nominal.point), *corners], nominal)
    if worst.max_real_part >= 0.0:
        return record.ended("counterexample", worst, start, counterexample=worst.to_dict())

    target = margin_fraction * -worst.max_real_part  # the shift each sub-box is first tried at
    margins: list[float] = []  # per proven sub-box: every root's real part < -sigma there
    x2_lo, x2_hi = math.inf, -math.inf
    stack = [bounds.copy()]
    smallest = bounds.copy()
    n = 0
    while stack:
        sub = stack.pop()
        n += 1
        check = check_point(model, sub.mean(axis=1))
        worst = check if check.max_real_part > worst.max_real_part else worst
        if check.max_real_part >= 0.0:
            return record.ended("counterexample", worst, start, counterexample=check.to_dict(), n_boxes=n)
        relative = (sub[:, 1] - sub[:, 0]) / span
        enclosed = model.enclose([iv(lo, hi) for lo, hi in sub], check.e)
        leaf = relative.max() <= 2.0**-margin_depth or n + len(stack) >= max_boxes // 2  # no finer box tries sigma
        sigma = None if enclosed is None else _sub_box_margin(enclosed[0], target, leaf, margin_steps)
        if sigma is not None and enclosed is not None:
            margins.append(sigma)
            x2_lo, x2_hi = min(x2_lo, float(enclosed[1].lower())), max(x2_hi, float(enclosed[1].upper()))
            continue
        if n + len(stack) >= max_boxes or relative.max() < 1e-9:
            counts = {"n_boxes": n, "n_proven": len(margins)}
            box_record = _box_record(sub)
            return record.ended("undecided", worst, start, undecided_box=box_record, smallest_box=box_record, **counts)
        if relative.max() < ((smallest[:, 1] - smallest[:, 0]) / span).max():
            smallest = sub
        stack += _halves(sub, int(np.argmax(relative)))

    counts = {"n_boxes": n, "n_proven": len(margins)}
    enclosure = {"smallest_box": _box_record(smallest), "x2_enclosure": (x2_lo, x2_hi)}
    return record.ended("proof", worst, start, margin=-min(margins), **counts, **enclosure)


def _worst_point(model: LoopModel, points: list[np.ndarray], worst: PointCheck) -> PointCheck:
    """The least stable of `points` and `worst`, or the first unstable point (a counterexample)."""
    for point in points:
        check = check_point(model, point)
        worst = check if check.max_real_part > worst.max_real_part else worst
        if check.max_real_part >= 0.0:
            return check
    return worst


def _sub_box_margin(coefficients: list[arb], target: float, leaf: bool, steps: int) -> float | None:
    """The sigma proven for one sub-box's enclosed coefficients: the target shift if it is
    proven (0 when no margin is asked), else on a leaf box the one bisection proves there when p
    itself is proven; None when the sub-box must be split."""
    if target > 0 and kharitonov_proven(shifted(coefficients, target)):
        return target
    if target <= 0 and kharitonov_proven(coefficients):  # no margin asked (the sampled loop's)
        return 0.0
    if leaf and kharitonov_proven(coefficients):
        return _leaf_margin(coefficients, target, steps)
    return None


def _halves(box: np.ndarray, axis: int) -> list[np.ndarray]:
    """The two halves of `box` along `axis`, the upper first (the lower is decided first)."""
    middle = 0.5 * (box[axis, 0] + box[axis, 1])
    low, high = box.copy(), box.copy()
    low[axis, 1], high[axis, 0] = middle, middle
    return [high, low]


def _leaf_margin(coefficients: list[arb], target: float, steps: int) -> float:
    """The largest sigma in [0, target) that bisection (`steps` halvings) proves for one sub-box's
    polynomial: p(s - sigma) Hurwitz, every root's real part < -sigma (p itself is proven)."""
    proven, high = 0.0, target
    for _ in range(steps):
        sigma = 0.5 * (proven + high)
        if kharitonov_proven(shifted(coefficients, sigma)):
            proven = sigma
        else:
            high = sigma
    return proven


def worst_plant_case(certificate: Mapping) -> dict[str, float] | None:
    """The certificate record's worst plant (the box point with the least margin, `worst_plant`)
    as a campaign case: the plant's parameters and the reference's base level ("component.parameter"
    = value), or None when the record has none (a search certificate, or not applicable)."""
    worst = certificate.get("worst_plant") or {}
    if not all(isinstance(worst.get(n), (int, float)) for n in NAMES):
        return None
    return {
        "plant.Da": float(worst["Da"]),
        "plant.b": float(worst["b"]),
        "plant.gamma": float(worst["gamma"]),
        "signals.yr_offset": float(worst["yr"]),
    }
