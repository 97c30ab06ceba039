"""The closed loops the certificates are of: the HGO-FL and EHGO-FL loops at constant yr, their
right-hand sides, analytic Jacobians and equilibria (tuning.robust's search certificate and
tuning.proof's proof both use them; tuning.robust re-exports every name here)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from fmus.components.equations import (
    arrhenius,
    extended_observer_gains,
    extended_observer_rhs,
    fl_control,
    observer_gains,
    observer_rhs,
    plant_rhs,
)
from fmus.components.problem import NOMINAL, PLANT_BOX

Vector = Sequence[float] | np.ndarray  # a coefficient or state vector: a list, a tuple or an array
PARAMETERS = ("Da", "b", "gamma")  # the order of a plant parameter vector
NOMINAL_PLANT: tuple[float, float, float] = (float(NOMINAL["Da"]), float(NOMINAL["b"]), float(NOMINAL["gamma"]))
DEFAULT_BOX = PLANT_BOX


class EquilibriumError(RuntimeError):
    """The closed-loop equilibrium could not be found at some plant parameters and yr."""


def _pairs(roots: np.ndarray) -> list[list[float]]:
    """Roots as JSON-friendly [re, im] pairs."""
    return [[float(r.real), float(r.imag)] for r in roots]


def _validated_bounds(box: Mapping[str, tuple[float, float]], yr_range: tuple[float, float]) -> np.ndarray:
    """Rows (lo, hi) for Da, b, gamma, yr; ValueError naming a missing, unknown or reversed entry."""
    unknown = set(box) - set(PARAMETERS)
    missing = set(PARAMETERS) - set(box)
    if unknown or missing:
        raise ValueError(f"box must give exactly {PARAMETERS}; unknown {sorted(unknown)}, missing {sorted(missing)}")
    rows = [tuple(map(float, box[p])) for p in PARAMETERS] + [tuple(map(float, yr_range))]
    for name, (lo, hi) in zip(PARAMETERS + ("yr",), rows, strict=True):
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"{name} range ({lo}, {hi}) must be finite with lower <= upper")
    return np.array(rows)


@dataclass(frozen=True)
class LoopGains:
    """Observer injection gains, FL gain and the nominal model the observer and controller use."""

    l1: float
    l2: float
    k_e: float
    nominal: tuple[float, float, float] = NOMINAL_PLANT

    @classmethod
    def from_design(cls, epsilon: float, L1: float, L2: float, k_e: float, scaling: str = "paper") -> LoopGains:
        """Gains of the tuned vector theta = (epsilon, L1, L2, k_e), via equations.observer_gains."""
        values = {"epsilon": epsilon, "L1": L1, "L2": L2, "k_e": k_e}
        for name, value in values.items():
            if not math.isfinite(value):
                raise ValueError(f"{name} = {value} is not finite")
        if epsilon <= 0.0:
            raise ValueError(f"epsilon = {epsilon} must be > 0")
        if scaling not in ("paper", "khalil"):
            raise ValueError(f"scaling {scaling!r} is not 'paper' or 'khalil'")
        l1, l2 = observer_gains(epsilon, L1, L2, scaling)
        return cls(float(l1), float(l2), float(k_e))


def closed_loop_rhs(z: Vector, yr: float, plant: Vector, gains: LoopGains) -> np.ndarray:
    """d/dt of z = (x1, x2, xhat1, xhat2) at constant yr (dyr = d = 0, no saturation).

    plant = (Da, b, gamma) of the true plant; built from the equations module only.
    """
    x1, x2, xh1, xh2 = z
    Da_n, b_n, g_n = gains.nominal
    u = fl_control(xh1, xh2, yr, 0.0, Da_n, b_n, g_n, gains.k_e, -math.inf, math.inf)
    return np.array(
        plant_rhs(x1, x2, u, 0.0, *plant) + observer_rhs(xh1, xh2, x2, u, Da_n, b_n, g_n, gains.l1, gains.l2)
    )


def _rate_partials(c1: float, c2: float, Da: float, gamma: float) -> tuple[float, float]:
    """(dr/dc1, dr/dc2) of the reaction term r = Da*(1 - c1)*phi(c2), phi' = phi*gamma^2/(gamma + c2)^2."""
    phi = arrhenius(c2, gamma)
    return -Da * phi, Da * (1.0 - c1) * phi * gamma * gamma / ((gamma + c2) * (gamma + c2))


def closed_loop_jacobian(z: Vector, yr: float, plant: Vector, gains: LoopGains) -> np.ndarray:
    """Analytic Jacobian of `closed_loop_rhs` with respect to z (yr does not enter it)."""
    x1, x2, xh1, xh2 = z
    Da, b, gamma = plant
    Da_n, b_n, g_n = gains.nominal
    r1, r2 = _rate_partials(x1, x2, Da, gamma)  # plant reaction term
    n1, n2 = _rate_partials(xh1, xh2, Da_n, g_n)  # its nominal copy in the observer and the FL law
    u1, u2 = b_n * n1, 1.0 + b_n * n2 - gains.k_e  # du/dxhat1, du/dxhat2
    l1, l2 = gains.l1, gains.l2
    return np.array(
        [
            [-1.0 + r1, r2, 0.0, 0.0],
            [-b * r1, -1.0 - b * r2, u1, u2],
            [0.0, l1, -1.0 + n1, n2 - l1],
            [0.0, l2, -b_n * n1 + u1, -1.0 - b_n * n2 + u2 - l2],
        ]
    )


def nominal_equilibrium(yr: float, gains: LoopGains) -> np.ndarray:
    """The equilibrium when the plant is nominal: x2 = xhat2 = yr, x1 = xhat1 = Da*phi/(1 + Da*phi)."""
    Da_n, _, g_n = gains.nominal
    rate = Da_n * arrhenius(yr, g_n)
    x1 = rate / (1.0 + rate)
    return np.array([x1, yr, x1, yr])


def closed_loop_equilibrium(
    yr: float, plant: Sequence[float], gains: LoopGains, guess: Sequence[float] | None = None, atol: float = 1e-9
) -> np.ndarray:
    """The closed-loop equilibrium at (plant, yr) continued from the nominal one (scipy root, hybr).

    With model mismatch x2 != yr; the solver starts from the nominal equilibrium, so it finds the
    branch the nominal design operates on. EquilibriumError when the residual stays above atol.
    """
    z0 = nominal_equilibrium(yr, gains) if guess is None else np.asarray(guess, dtype=float)
    return _equilibrium(closed_loop_rhs, closed_loop_jacobian, z0, yr, plant, gains, atol)


def _equilibrium(
    rhs: Callable, jacobian: Callable, z0: np.ndarray, yr: float, plant: Sequence[float], gains: LoopGains, atol: float
) -> np.ndarray:
    """The root of rhs(z, yr, plant, gains) from z0 (scipy root, hybr); EquilibriumError above atol."""
    sol = optimize.root(rhs, z0, args=(yr, plant, gains), jac=jacobian, method="hybr", tol=1e-13)
    finite = np.all(np.isfinite(sol.x))
    residual = float(np.max(np.abs(rhs(sol.x, yr, plant, gains)))) if finite else math.inf
    if not residual <= atol:
        raise EquilibriumError(
            f"no closed-loop equilibrium at Da, b, gamma = {tuple(plant)}, yr = {yr}: "
            f"residual {residual:.3g} ({sol.message})"
        )
    return sol.x


# ------------------------------------------------------------- the loop with the extended observer


@dataclass(frozen=True)
class ExtendedLoopGains(LoopGains):
    """LoopGains plus l3, the extended observer's gain on sigmahat (docs/model.md)."""

    l3: float = 0.0

    @classmethod
    def from_extended_design(
        cls, epsilon: float, L1: float, L2: float, L3: float, k_e: float, scaling: str = "paper"
    ) -> ExtendedLoopGains:
        """Gains of (epsilon, L1, L2, L3, k_e), via equations.extended_observer_gains."""
        base = LoopGains.from_design(epsilon, L1, L2, k_e, scaling)  # the same checks
        if not math.isfinite(L3):
            raise ValueError(f"L3 = {L3} is not finite")
        l3 = extended_observer_gains(epsilon, L1, L2, L3, scaling)[2]
        return cls(base.l1, base.l2, base.k_e, base.nominal, float(l3))


def extended_closed_loop_rhs(z: Vector, yr: float, plant: Vector, gains: ExtendedLoopGains) -> np.ndarray:
    """d/dt of z = (x1, x2, xhat1, xhat2, sigmahat) of the EHGO-FL loop at constant yr (dyr = d =
    0, no saturation); the FL law cancels sigmahat. Built from the equations module only."""
    x1, x2, xh1, xh2, sh = z
    Da_n, b_n, g_n = gains.nominal
    u = fl_control(xh1, xh2, yr, 0.0, Da_n, b_n, g_n, gains.k_e, -math.inf, math.inf, sh)
    observer = extended_observer_rhs(xh1, xh2, sh, x2, u, Da_n, b_n, g_n, gains.l1, gains.l2, gains.l3)
    return np.array(plant_rhs(x1, x2, u, 0.0, *plant) + observer)


def extended_closed_loop_jacobian(z: Vector, yr: float, plant: Vector, gains: ExtendedLoopGains) -> np.ndarray:
    """Analytic Jacobian of `extended_closed_loop_rhs` with respect to z. u depends on sigmahat
    with -1, which the observer's +sigmahat cancels in dxhat2/dt."""
    x1, x2, xh1, xh2, _ = z
    Da, b, gamma = plant
    Da_n, b_n, g_n = gains.nominal
    r1, r2 = _rate_partials(x1, x2, Da, gamma)
    n1, n2 = _rate_partials(xh1, xh2, Da_n, g_n)
    u1, u2 = b_n * n1, 1.0 + b_n * n2 - gains.k_e
    l1, l2, l3 = gains.l1, gains.l2, gains.l3
    return np.array(
        [
            [-1.0 + r1, r2, 0.0, 0.0, 0.0],
            [-b * r1, -1.0 - b * r2, u1, u2, -1.0],
            [0.0, l1, -1.0 + n1, n2 - l1, 0.0],
            [0.0, l2, -b_n * n1 + u1, -1.0 - b_n * n2 + u2 - l2, 0.0],
            [0.0, l3, 0.0, -l3, 0.0],
        ]
    )


def extended_closed_loop_equilibrium(
    yr: float, plant: Sequence[float], gains: ExtendedLoopGains, atol: float = 1e-9
) -> np.ndarray:
    """The EHGO-FL loop's equilibrium at (plant, yr), from the nominal one. sigmahat integrates
    the innovation, so x2 = xhat2 = yr even with model mismatch: sigmahat takes it up."""
    z0 = np.append(nominal_equilibrium(yr, gains), 0.0)
    return _equilibrium(extended_closed_loop_rhs, extended_closed_loop_jacobian, z0, yr, plant, gains, atol)
