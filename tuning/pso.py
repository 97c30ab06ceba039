"""Particle Swarm Optimization: the baseline of the paper's PSO-HGO.

Global-best PSO with linearly decreasing inertia (Shi & Eberhart 1998), the textbook defaults:

    v' = w v + c1 r1 (p - x) + c2 r2 (g - x),   x' = clip(x + clip(v', -vmax, vmax))

with w going from 0.9 (first move) to 0.4 (last evaluated move), c1 = c2 = 2, r1, r2 uniform per
particle and dimension, velocities starting at zero and clamped to vmax = 0.2 (high - low) per
dimension. The swarm is updated synchronously (the whole population is evaluated, then p and g
are updated), as a batch ask/tell needs. A particle that reaches a wall stops there: its position
is clipped and that velocity component zeroed.
"""

from __future__ import annotations

import numpy as np

from tuning.optimizer import Optimizer

__all__ = ["ParticleSwarmOptimizer"]


class ParticleSwarmOptimizer(Optimizer):
    """Global-best PSO, inertia 0.9 -> 0.4, c1 = c2 = 2, vmax = 0.2 of the box; see the module.

    Pruning: a particle learns from its score only if it beats its personal best, so that best
    bounds it.
    """

    name = "pso"
    min_population = 2
    _state_fields = ("positions", "velocities", "best_positions", "best_scores")

    w_start: float = 0.9
    w_end: float = 0.4
    c1: float = 2.0
    c2: float = 2.0
    vmax_fraction: float = 0.2

    def __init__(self, bounds, population: int = 30, iterations: int = 50, seed=None) -> None:
        super().__init__(bounds, population, iterations, seed)
        self.positions: np.ndarray | None = None  # last evaluated, (population, dim)
        self.velocities = np.zeros((self.population, self.dim))
        self.best_positions: np.ndarray | None = None  # personal bests p
        self.best_scores = np.full(self.population, np.inf)

    @property
    def inertia(self) -> float:
        """w of the next move, linear from w_start (move 0) to w_end (move iterations - 2)."""
        span = max(self.iterations - 2, 1)
        return self.w_start - (self.w_start - self.w_end) * min(self.move / span, 1.0)

    def _propose(self) -> np.ndarray:
        assert self.positions is not None and self.best_positions is not None, "moves follow the first scores"
        r1 = self.rng.random((self.population, self.dim))
        r2 = self.rng.random((self.population, self.dim))
        g = self.best_positions[int(np.argmin(self.best_scores))]
        vmax = self.vmax_fraction * (self.high - self.low)
        v = (
            self.inertia * self.velocities
            + self.c1 * r1 * (self.best_positions - self.positions)
            + self.c2 * r2 * (g - self.positions)
        )
        v = np.clip(v, -vmax, vmax)
        moved = self.positions + v
        inside = self.clip(moved)
        self.velocities = np.where(inside == moved, v, 0.0)
        return inside

    def _observe(self, candidates: np.ndarray, scores: np.ndarray) -> None:
        self.positions = candidates.copy()
        if self.best_positions is None:
            self.best_positions = candidates.copy()
        better = scores < self.best_scores
        self.best_positions[better] = candidates[better]
        self.best_scores = np.where(better, scores, self.best_scores)

    def _prune_bounds(self) -> np.ndarray:
        return self.best_scores
