"""Non-dominance, the archive grid of MOGWO, hypervolume and the chosen design of a front.

Every objective is minimized. Designs are compared by Deb's constrained dominance, as the
single-objective tune compares them (orchestrator.requirements): a feasible design (violation 0)
dominates an infeasible one, two infeasible ones compare by their violation, two feasible ones by
Pareto dominance. A design whose objectives are not all finite (a failed run) is never on a front.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Grid", "crowding_distance", "dominates", "hypervolume", "knee", "non_dominated", "reference_point"]


def dominates(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether objective vector a Pareto-dominates b: no worse in every objective, better in one."""
    return bool(np.all(a <= b) and np.any(a < b))


def non_dominated(objectives: np.ndarray, violation: np.ndarray | None = None) -> np.ndarray:
    """The mask of the rows on the front under constrained dominance: the feasible rows no other
    feasible row dominates, or, when no row is feasible, the rows of least violation that no
    other such row dominates. Rows with a non-finite objective are never on it; duplicates of a
    front row are all kept (none dominates the other)."""
    F = np.asarray(objectives, dtype=float)
    v = np.zeros(len(F)) if violation is None else np.asarray(violation, dtype=float)
    usable = np.all(np.isfinite(F), axis=1) & np.isfinite(v)
    mask = np.zeros(len(F), dtype=bool)
    if not usable.any():
        return mask
    least = 0.0 if np.any(usable & (v == 0)) else float(v[usable].min())
    candidates = np.flatnonzero(usable & (v == least))
    for i in candidates:
        others = F[candidates]
        dominated = np.all(others <= F[i], axis=1) & np.any(others < F[i], axis=1)
        mask[i] = not dominated.any()
    return mask


def reference_point(objectives: np.ndarray, margin: float = 0.1) -> np.ndarray:
    """A hypervolume reference point: the worst finite value of each objective over `objectives`
    plus `margin` of its range (plus `margin` x |value| for an objective with no range)."""
    F = np.asarray(objectives, dtype=float)
    F = F[np.all(np.isfinite(F), axis=1)]
    worst, best = F.max(axis=0), F.min(axis=0)
    spread = np.where(worst > best, worst - best, np.abs(worst) + 1.0)
    return worst + margin * spread


def hypervolume(front: np.ndarray, reference: np.ndarray) -> float:
    """The hypervolume the front's points dominate up to `reference` (pymoo's exact HV for 2-3
    objectives); points not strictly better than the reference in every objective add nothing."""
    from pymoo.indicators.hv import HV

    F = np.asarray(front, dtype=float).reshape(-1, len(reference))
    F = F[np.all(reference > F, axis=1)]
    return float(HV(ref_point=np.asarray(reference, dtype=float))(F)) if len(F) else 0.0


def crowding_distance(front: np.ndarray) -> np.ndarray:
    """NSGA-II's crowding distance of each point of a front (Deb et al. 2002): per objective, the
    gap between its two neighbours over the front's range, summed; inf at each objective's extremes
    (the first and last in a stable sort), so that trimming by it keeps them."""
    F = np.asarray(front, dtype=float)
    distance = np.zeros(len(F))
    for column in F.T:
        order = np.argsort(column, kind="stable")
        span = column[order[-1]] - column[order[0]]
        if span > 0 and len(F) > 2:
            distance[order[1:-1]] += (column[order[2:]] - column[order[:-2]]) / span
        distance[order[[0, -1]]] = math.inf
    return distance


def knee(front: np.ndarray) -> int:
    """The index of the knee of a front: the point nearest (Euclidean) to the ideal point once
    each objective is scaled to [0, 1] over the front (an objective with no range counts 0);
    the first such point on a tie."""
    F = np.asarray(front, dtype=float)
    low, high = F.min(axis=0), F.max(axis=0)
    span = np.where(high > low, high - low, 1.0)
    return int(np.argmin(np.linalg.norm((F - low) / span, axis=1)))


class Grid:
    """MOGWO's adaptive hypercube grid over an archive's objectives (Coello Coello et al. 2004,
    used by Mirjalili et al. 2016): `divisions` cells per objective over the archive's range
    inflated by `inflation`; leaders are drawn from sparse cells, crowded cells lose members."""

    def __init__(self, objectives: np.ndarray, divisions: int = 10, inflation: float = 0.1):
        F = np.asarray(objectives, dtype=float)
        low, high = F.min(axis=0), F.max(axis=0)
        pad = inflation * np.where(high > low, high - low, 1.0)
        self.low, self.high = low - pad, high + pad
        width = (self.high - self.low) / divisions
        index = np.minimum(((F - self.low) // width).astype(int), divisions - 1)
        self.cells = np.ravel_multi_index(index.T, (divisions,) * F.shape[1])

    def occupied(self) -> tuple[np.ndarray, np.ndarray]:
        """The occupied cells and how many archive members each holds."""
        return np.unique(self.cells, return_counts=True)

    def select(self, rng: np.random.Generator, pressure: float = 4.0, exclude: np.ndarray | None = None) -> int:
        """An archive member drawn by roulette over the occupied cells with weight count^-pressure
        (sparse cells preferred), then uniformly within the cell; members in `exclude` are left
        out unless nothing else is left."""
        allowed = np.ones(len(self.cells), dtype=bool) if exclude is None else ~exclude
        if not allowed.any():
            allowed[:] = True
        cells, counts = np.unique(self.cells[allowed], return_counts=True)
        weights = counts.astype(float) ** -pressure
        cell = cells[rng.choice(len(cells), p=weights / weights.sum())]
        members = np.flatnonzero(allowed & (self.cells == cell))
        return int(members[rng.integers(len(members))])

    def crowded(self, rng: np.random.Generator, pressure: float = 2.0) -> int:
        """An archive member to remove: a cell drawn with weight count^pressure, a member of it at random."""
        cells, counts = self.occupied()
        weights = counts.astype(float) ** pressure
        cell = cells[rng.choice(len(cells), p=weights / weights.sum())]
        members = np.flatnonzero(self.cells == cell)
        return int(members[rng.integers(len(members))])
