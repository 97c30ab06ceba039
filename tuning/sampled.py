"""The sampled-data loop the master runs at communication step h, and its proof of Schur stability.

The discrete-time linearization is of the FMUs' own integrators, as they run (not an exact
discretization): the plant's RK4 with its substeps (CSTRPlant's default nsub = 1), the HGO's plan
(`equations.observer_plan`: RK4 substeps, or ETDRK4 whose linear part is the injection, with the
FMU's own coefficients), the EHGO's RK4 substeps (`extended_observer_substeps`). Linearizing a
Runge-Kutta or exponential integrator at an equilibrium gives the same scheme applied to the
linearized vector field, and the continuous equilibrium is a fixed point of each scheme, so the
map's Jacobian at the closed loop's equilibrium is built from the continuous Jacobian's entries.
Every transferred value is held over the step (zero-order hold), in the master's Gauss-Seidel
order for these loops (signals, controller, plant, observer): u_k from xhat_k, the plant steps
with u_k, the observer with u_k and the plant's new output y = x2_{k+1}.

The map is written Phi = I + h Delta, Delta computed without the cancellation of Phi - I, so that
its characteristic polynomial is as well conditioned as the continuous one's; Phi is Schur stable
iff every eigenvalue lambda of Delta has |1 + h lambda| < 1, iff the polynomial
q(w) = sum_i a_i (2 w / h)^i (1 - w)^(n - i) is Hurwitz (the bilinear map mu = (1 + w)/(1 - w)).
The proof of tuning.proof runs on it unchanged; a point's "roots" are the equivalent continuous
rates log(mu) / h, negative real part iff |mu| < 1.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from typing import Any

import numpy as np
from flint import arb, arb_poly

from fmus.components.equations import extended_observer_substeps, observer_plan
from fmus.components.problem import CONTROLLER_KINDS, EHGO_DESIGN
from tuning import loops
from tuning.proof import LoopModel, Proof, _ehgo_entries, _enclose, _hgo_entries, _nominal, loop_model, prove

Matrix = list[list[Any]]  # entries: arb, Dual, int


def _mm(A: Matrix, B: Matrix) -> Matrix:
    """A B for small matrices of balls, Duals or ints."""
    out = []
    for row in A:
        new = []
        for j in range(len(B[0])):
            acc: Any = row[0] * B[0][j]
            for k in range(1, len(B)):
                acc = acc + row[k] * B[k][j]
            new.append(acc)
        out.append(new)
    return out


def _add(*terms: tuple[Any, Matrix]) -> Matrix:
    """sum of c * M over (c, M)."""
    c0, M0 = terms[0]
    out = [[c0 * x for x in row] for row in M0]
    for c, M in terms[1:]:
        out = [[a + c * b for a, b in zip(ra, rb, strict=True)] for ra, rb in zip(out, M, strict=True)]
    return out


def _eye(n: int) -> Matrix:
    """The identity, of exact ints."""
    return [[1 if i == j else 0 for j in range(n)] for i in range(n)]


def _zeros(n: int, m: int) -> Matrix:
    """The zero matrix, of exact ints."""
    return [[0] * m for _ in range(n)]


def _triangular(m: tuple[float, float, float]) -> Matrix:
    """An upper triangular 2 x 2 from equations' (m11, m12, m22)."""
    return [[arb(m[0]), arb(m[1])], [0, arb(m[2])]]


def _rk4(A: Matrix, B: Matrix, h: float, n: int) -> tuple[Matrix, Matrix]:
    """(Dz, Gw) of n RK4 substeps of z' = A z + B w, w held: z(h) = z + h (Dz z + Gw w).
    One substep is z + dt S (A z + B w), S = I + M/2 + M^2/6 + M^3/24, M = dt A."""
    size, dt = len(A), arb(h) / n
    M = _add((dt, A))
    M2 = _mm(M, M)
    S = _add((1, _eye(size)), (arb(1) / 2, M), (arb(1) / 6, M2), (arb(1) / 24, _mm(M2, M)))
    SA, SB = _mm(S, A), _mm(S, B)
    Dz, Gw = _zeros(size, size), _zeros(size, len(B[0]))
    for _ in range(n):
        Dz, Gw = (
            _add((1, Dz), (arb(1) / n, _mm(SA, _add((1, _eye(size)), (arb(h), Dz))))),
            _add((1, Gw), (arb(h) / n, _mm(SA, Gw)), (arb(1) / n, SB)),
        )
    return Dz, Gw


def _etdrk4(Nz: Matrix, Nw: Matrix, coefficients: tuple, h: float, n: int) -> tuple[Matrix, Matrix]:
    """(Dz, Gw) of n ETDRK4 substeps (equations.etdrk4_observer) over the step h of z' = L z + Nz z
    + Nw w, the linear part L the FMU's, integrated by its coefficients E2, Q2, E, F1, F2, F3 (of
    the substep h / n): z(h) = z + h (Dz z + Gw w)."""
    E2, Q2, E, F1, F2, F3 = (_triangular(m) for m in coefficients)
    E_I = _add((1, E), (-1, _eye(2)))
    Dz, Gw = _zeros(2, 2), _zeros(2, 2)

    def N(z: tuple[Matrix, Matrix]) -> tuple[Matrix, Matrix]:
        return _mm(Nz, z[0]), _add((1, _mm(Nz, z[1])), (1, Nw))

    def affine(*terms: tuple[Any, Matrix, tuple[Matrix, Matrix]]) -> tuple[Matrix, Matrix]:
        """sum of c * K z over (c, K, z), z affine (its z0 and w parts)."""
        return tuple(_add(*((c, _mm(K, z[part])) for c, K, z in terms)) for part in (0, 1))  # type: ignore[return-value]

    for _ in range(n):
        z = (_add((1, _eye(2)), (arb(h), Dz)), _add((arb(h), Gw)))
        nu = N(z)
        a = affine((1, E2, z), (1, Q2, nu))
        na = N(a)
        b = affine((1, E2, z), (1, Q2, na))
        nb = N(b)
        c = affine((1, E2, a), (2, Q2, nb), (-1, Q2, nu))
        nc = N(c)
        step = affine((1, E_I, z), (1, F1, nu), (2, F2, na), (2, F2, nb), (1, F3, nc))
        Dz, Gw = _add((1, Dz), (1 / arb(h), step[0])), _add((1, Gw), (1 / arb(h), step[1]))
    return Dz, Gw


def delta_matrix(r1, r2, n1, n2, b, gains: loops.LoopGains, l3: Any = None, *, h: float) -> Matrix:
    """Delta = (Phi - I) / h of the sampled loop at step h in the coordinates (x, x - xhat[,
    sigmahat]) (an exact similarity, as tuning.proof's continuous matrix), from the continuous
    Jacobian's entries (balls or Duals; see the module docstring for the schemes and the order)."""
    _, b_n, _ = _nominal(gains)
    k, l1, l2 = arb(gains.k_e), arb(gains.l1), arb(gains.l2)
    one = arb(1)
    plant_A = [[-one + r1, r2], [-(b * r1), -one - b * r2]]
    Pd, Pg = _rk4(plant_A, [[0], [1]], h, 1)
    Ku = [[b_n * n1, one + b_n * n2 - k] + ([-one] if l3 is not None else [])]
    if l3 is None:
        n, coefficients = observer_plan(h, gains.l1, gains.l2, 0)
        A = [[-one + n1, n2 - l1], [-(b_n * n1), -one - b_n * n2 - l2]]
        B = [[l1, 0], [l2, 1]]
        if coefficients is None:
            Od, Ow = _rk4(A, B, h, n)
        else:
            Od, Ow = _etdrk4([[n1, n2], [-(b_n * n1), -(b_n * n2)]], B, coefficients, h, n)
    else:
        n = extended_observer_substeps(h, gains.l1, gains.l2, float(l3.mid()), 0)
        A = [[-one + n1, n2 - l1, 0], [-(b_n * n1), -one - b_n * n2 - l2, one], [0, -l3, 0]]
        Od, Ow = _rk4(A, [[l1, 0], [l2, 1], [l3, 0]], h, n)
    Oy, Ou = [[row[0]] for row in Ow], [[row[1]] for row in Ow]
    C = [[0, 1]]
    top = [ra + rb for ra, rb in zip(Pd, _mm(Pg, Ku), strict=True)]
    bottom_x = _mm(_mm(Oy, C), _add((1, _eye(2)), (arb(h), Pd)))
    bottom_o = _add((1, Od), (arb(h), _mm(_mm(Oy, C), _mm(Pg, Ku))), (1, _mm(Ou, Ku)))
    D = top + [ra + rb for ra, rb in zip(bottom_x, bottom_o, strict=True)]
    size = len(D)
    T = _eye(size)
    T[2][0], T[3][1], T[2][2], T[3][3] = 1, 1, -1, -1  # (x, xhat) -> (x, x - xhat); T = T^-1
    return _mm(_mm(T, D), T)


def bilinear(coefficients: Sequence[arb], h: float) -> list[arb]:
    """q(w) = sum_i a_i (2 w / h)^i (1 - w)^(n - i) (ascending), its leading coefficient made
    positive: q Hurwitz iff every root lambda of sum a_i lambda^i has |1 + h lambda| < 1."""
    n = len(coefficients) - 1
    scale = arb(2) / arb(h)
    q = arb_poly([0])
    for i, a in enumerate(coefficients):
        q += arb_poly([0] * i + [a * scale**i]) * arb_poly([1, -1]) ** (n - i)
    out = list(q.coeffs())
    out += [arb(0)] * (n + 1 - len(out))
    return [-c for c in out] if out[-1] < 0 else out


def _entries(model: LoopModel) -> Callable[..., tuple]:
    return _ehgo_entries if isinstance(model.gains, loops.ExtendedLoopGains) else _hgo_entries


def _l3(model: LoopModel) -> arb | None:
    return arb(model.gains.l3) if isinstance(model.gains, loops.ExtendedLoopGains) else None


def multipliers(model: LoopModel, z: Sequence[float] | np.ndarray, q: Sequence[float], h: float) -> np.ndarray:
    """The eigenvalues mu of the sampled loop's Phi at one plant point, its equilibrium z (numpy)."""
    r1, r2, n1, n2, b = _entries(model)(arb(float(z[1] - q[3])), [arb(float(v)) for v in q], model.gains)
    D = delta_matrix(r1, r2, n1, n2, b, model.gains, _l3(model), h=h)
    return 1.0 + h * np.linalg.eigvals(np.array([[float(arb(x).mid()) for x in row] for row in D]))


def _rates(model: LoopModel, h: float, z: np.ndarray, q: tuple) -> tuple[complex, ...]:
    """The equivalent continuous rates log(mu) / h (-inf for mu = 0)."""
    mu = multipliers(model, z, q, h)
    return tuple(complex(np.log(m) / h) if m != 0 else complex(-math.inf) for m in mu.astype(complex))


def sampled_model(model: LoopModel, h: float) -> LoopModel:
    """`model`'s loop sampled at step h (see the module docstring), for tuning.proof.prove."""
    if not (h > 0 and math.isfinite(h)):
        raise ValueError(f"step = {h!r} must be finite and > 0")
    extended = isinstance(model.gains, loops.ExtendedLoopGains)
    return dataclasses.replace(
        model,
        label=f"{model.label} sampled",
        enclose=lambda box, guess: _enclose(
            box, guess, model.gains, extended, partial(delta_matrix, h=h), partial(bilinear, h=h)
        ),
        step=h,
        roots=partial(_rates, model, h),
    )


def spectral_radius(kind: str, gains: Mapping[str, float], h: float, scaling: str = "paper", point=None) -> float:
    """max |mu| of the sampled loop at step h at one plant point (default: nominal, yr = 4)."""
    model = loop_model(kind, gains, scaling)
    q = tuple(point) if point is not None else (*model.gains.nominal, 4.0)
    try:
        z = model.equilibrium(q[3], q[:3], model.gains)
    except loops.EquilibriumError:
        return math.inf
    return float(np.max(np.abs(multipliers(model, z, q, h))))


def max_stable_step(
    kind: str, gains: Mapping[str, float], scaling: str = "paper", point=None, low: float = 1e-4, high: float = 0.1
) -> float:
    """The largest step below which the sampled loop at one plant point (default nominal) is Schur
    stable at every step: a log-spaced scan of [low, high] for the first unstable step, then
    bisection (40 halvings) between it and the last stable one. `high` when none is unstable."""
    steps = np.geomspace(low, high, 64)
    stable = [spectral_radius(kind, gains, float(h), scaling, point) < 1.0 for h in steps]
    if not stable[0]:
        return 0.0
    if all(stable):
        return high
    first = stable.index(False)
    lo, hi = float(steps[first - 1]), float(steps[first])
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if spectral_radius(kind, gains, mid, scaling, point) < 1.0 else (lo, mid)
    return lo


def certify_sampled(
    kind: str, gains: Mapping[str, float], step: float, scaling: str = "paper", **options: Any
) -> Proof:
    """The proof (tuning.proof.prove) of the sampled loop at `step` over the box: Schur stable at
    every plant, or a counterexample (a point with |mu| >= 1), or undecided. No margin is sought."""
    return prove(sampled_model(loop_model(kind, gains, scaling), step), margin_fraction=0.0, **options)


# The FMUs' start values of the certified kinds' gains (fmus/components/slaves.py): Table 2's
# observer and k_e, and the extended observer's L3 of EHGO_DESIGN.
FMU_DEFAULTS: Mapping[str, float] = EHGO_DESIGN


def design_of(kind: str, parameters: Mapping[str, Mapping[str, object]]) -> tuple[dict[str, float], str] | None:
    """(gains, scaling) of the certified kind `kind` as a system's parameters set them (component ->
    parameter -> value), the FMUs' start values where they do not; None for a kind not certified."""
    spec = CONTROLLER_KINDS.get(kind)
    if spec is None or not spec.certified:
        return None
    gains = {}
    for name, path in spec.gains.items():
        component, parameter = path.split(".", 1)
        gains[name] = float(parameters.get(component, {}).get(parameter, FMU_DEFAULTS[name]))  # type: ignore[arg-type]
    return gains, str(parameters.get("observer", {}).get("scaling", "paper"))


def step_warning(kind: str, gains: Mapping[str, float], step: float, scaling: str = "paper") -> str | None:
    """One line when the sampled loop of the `kind` design `gains` is not Schur stable at the
    nominal plant at `step` (above max_stable_step), else None."""
    limit = max_stable_step(kind, gains, scaling)
    if step <= limit:
        return None
    label = CONTROLLER_KINDS[kind].label
    return (
        f"warning: step {step:g} is above max_stable_step {limit:.4g} of this {label} design (the loop the master "
        f"runs, sampled at the step, is unstable at the nominal plant there: docs/certificate.md)"
    )


# The loops the sampled model is of: (controller, observer, plant) FMU models -> controller kind.
LOOPS = {
    ("FLController", "HighGainObserver", "CSTRPlant"): "fl",
    ("FLController", "ExtendedHighGainObserver", "CSTRPlant"): "ehgo",
}


def warn_for_system(system: Any) -> None:
    """Print `step_warning` to stderr for a system (orchestrator.cosim.system.SystemDescription)
    that is one of the certified loops (LOOPS), for the design its parameters set, at its step."""
    components = system.components
    stems = tuple(str(components[n].stem) if n in components else "" for n in ("controller", "observer", "plant"))
    kind = LOOPS.get((stems[0], stems[1], stems[2]))
    parameters = system.parameters
    if parameters.get("plant", {}).get("nsub", 1) != 1 or parameters.get("observer", {}).get("nsub", 0) != 0:
        return  # integrators other than the FMUs' defaults, which the sampled model is of: no verdict
    try:
        design = design_of(kind, parameters) if kind else None
        line = step_warning(kind, design[0], system.experiment.step, design[1]) if kind and design else None
    except (ValueError, TypeError):  # a gain the FMUs refuse (epsilon <= 0, not a number): theirs to say
        return
    if line:
        print(line, file=sys.stderr)


def sampled_record(kind: str, gains: Mapping[str, float], scaling: str, steps: Sequence[float]) -> dict:
    """tune.json's `sampled` entry: max_stable_step at the nominal plant, per step of `steps` the
    nominal spectral radius and whether it is below 1 (the box's proof: certify_sampled), and the
    warning line for the first step (the tune's) when it is above max_stable_step."""
    return {
        "warning": step_warning(kind, gains, steps[0], scaling),
        "max_stable_step_nominal": max_stable_step(kind, gains, scaling),
        "steps": {
            f"{h:g}": {"spectral_radius_nominal": (r := spectral_radius(kind, gains, h, scaling)), "stable": r < 1.0}
            for h in steps
        },
        "integrators": "the FMUs' own (plant RK4, observer RK4 or ETDRK4 as planned), ZOH, Gauss-Seidel",
    }


def max_stable_step_box(
    kind: str, gains: Mapping[str, float], scaling: str = "paper", low: float = 1e-3, halvings: int = 5, **options: Any
) -> float:
    """The largest step the box proof certifies (`certify_sampled`), by bisection between `low`
    (which must be proven, else 0.0 is returned) and the nominal max_stable_step (an upper bound:
    the nominal plant is in the box); `halvings` proofs after the two ends. A lower bound of the
    true box limit, within (high - low) / 2^halvings."""
    high = max_stable_step(kind, gains, scaling)
    if certify_sampled(kind, gains, low, scaling, **options).verdict != "proof":
        return 0.0
    if certify_sampled(kind, gains, high * (1 - 1e-9), scaling, **options).verdict == "proof":
        return high * (1 - 1e-9)
    for _ in range(halvings):
        mid = 0.5 * (low + high)
        low, high = (
            (mid, high) if certify_sampled(kind, gains, mid, scaling, **options).verdict == "proof" else (low, mid)
        )
    return low
