"""Real-coded Genetic Algorithm: the baseline of the paper's GA-HGO.

A generational GA with the common real-coded operators and pymoo's default rates:

- binary tournament selection on the parents' scores;
- SBX crossover (Deb & Agrawal 1995), distribution index eta_c = 15, applied to a pair with
  probability 0.9 and to each variable of the pair with probability 0.5;
- polynomial mutation (Deb & Goyal 1996), eta_m = 20, probability 1/dim per variable, step
  scaled by the width of the box; children are clipped to the box;
- elitism: the 2 best parents replace the 2 worst children, so the next parents keep the best
  found so far.

Each generation evaluates `population` new children, as every method here spends exactly
`population` evaluations per iteration.
"""

from __future__ import annotations

import numpy as np

from tuning.optimizer import Optimizer

__all__ = ["GeneticAlgorithm"]


class GeneticAlgorithm(Optimizer):
    """Generational real-coded GA: tournament, SBX, polynomial mutation, 2 elites; see the module.

    Pruning: none (all bounds +inf); a child's exact score decides its rank among the parents.
    """

    name = "ga"
    min_population = 4  # two elites and at least two children
    _state_fields = ("parents", "parent_scores")

    elites: int = 2
    tournament: int = 2
    crossover_rate: float = 0.9
    eta_crossover: float = 15.0
    eta_mutation: float = 20.0

    def __init__(self, bounds, population: int = 30, iterations: int = 50, seed=None) -> None:
        super().__init__(bounds, population, iterations, seed)
        self.parents: np.ndarray | None = None
        self.parent_scores: np.ndarray | None = None

    def _select(self, count: int) -> np.ndarray:
        """Indices of `count` tournament winners (the first drawn wins a tie)."""
        assert self.parent_scores is not None, "selection follows the first scores"
        entrants = self.rng.integers(0, self.population, size=(count, self.tournament))
        return entrants[np.arange(count), np.argmin(self.parent_scores[entrants], axis=1)]

    def _crossover(self, p1: np.ndarray, p2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """SBX on rows of p1, p2: two children per pair, spread around the parents by beta."""
        pairs = p1.shape[0]
        u = self.rng.random((pairs, self.dim))
        swap = self.rng.random((pairs, self.dim)) < 0.5
        mate = self.rng.random((pairs, 1)) < self.crossover_rate
        exponent = 1.0 / (self.eta_crossover + 1.0)
        beta = np.where(u <= 0.5, (2.0 * u) ** exponent, (1.0 / (2.0 * (1.0 - u))) ** exponent)
        beta = np.where(swap & mate, beta, 1.0)  # beta = 1 leaves the variable to its parent
        c1 = 0.5 * ((1.0 + beta) * p1 + (1.0 - beta) * p2)
        c2 = 0.5 * ((1.0 - beta) * p1 + (1.0 + beta) * p2)
        return c1, c2

    def _mutate(self, x: np.ndarray) -> np.ndarray:
        """Polynomial mutation of each variable with probability 1/dim."""
        u = self.rng.random(x.shape)
        hit = self.rng.random(x.shape) < 1.0 / self.dim
        exponent = 1.0 / (self.eta_mutation + 1.0)
        step = np.where(u < 0.5, (2.0 * u) ** exponent - 1.0, 1.0 - (2.0 * (1.0 - u)) ** exponent)
        return x + np.where(hit, step, 0.0) * (self.high - self.low)

    def _propose(self) -> np.ndarray:
        assert self.parents is not None, "moves follow the first scores"
        pairs = -(-self.population // 2)
        chosen = self._select(2 * pairs)
        c1, c2 = self._crossover(self.parents[chosen[:pairs]], self.parents[chosen[pairs:]])
        return self._mutate(np.vstack([c1, c2])[: self.population])

    def _observe(self, candidates: np.ndarray, scores: np.ndarray) -> None:
        if self.parents is None:  # the initial population
            self.parents, self.parent_scores = candidates.copy(), scores.copy()
            return
        assert self.parent_scores is not None
        elite = np.argsort(self.parent_scores, kind="stable")[: self.elites]
        worst = np.argsort(scores, kind="stable")[::-1][: self.elites]
        parents, parent_scores = candidates.copy(), scores.copy()
        parents[worst], parent_scores[worst] = self.parents[elite], self.parent_scores[elite]
        self.parents, self.parent_scores = parents, parent_scores

    def _prune_bounds(self) -> np.ndarray:
        return np.full(self.population, np.inf)
