"""I-GWO: the improved grey wolf optimizer with dimension learning-based hunting, and a final
refinement phase.

Nadimi-Shahraki, Taghian and Mirjalili, "An improved grey wolf optimizer for solving engineering
problems", Expert Systems with Applications 166 (2021) 113917. The pack holds each wolf's best
position so far (greedy selection); every move gives each wolf i two candidates:

- the GWO move towards the pack's three best wolves, X_GWO = (X1 + X2 + X3) / 3, with
  a = 2 - 2 t / T (Mirjalili et al. 2014);
- the DLH move: with radius R_i = ||X_i - X_GWO_i||, the neighbours N_i = {X_j : ||X_i - X_j|| <= R_i}
  (X_i among them), per dimension d: X_DLH_d = X_i,d + r (X_n,d - X_r,d), with X_n a random
  neighbour and X_r a random wolf, both drawn per dimension, r uniform in [0, 1].

The better of the two replaces X_i only if it improves on X_i's score. Each candidate costs an
evaluation, so to spend `population` evaluations per iteration like every method here the pack has
ceil(population / 2) wolves: the asked candidates are every wolf's GWO move, then the DLH moves of
the first population - pack wolves. The first iteration evaluates `population` uniform points; the
pack starts as the best of them.

The I-GWO phase takes the first 60 % of the iterations (its `a` runs from 2 to 0 over them). The
rest refines the best point found: an elitist (1 + population) evolution strategy around it, with
Cauchy steps (heavy-tailed, so that a step can still cross into a neighbouring basin; Yao, Liu and
Lin 1999, "Evolutionary programming made faster") scaled per coordinate, starting from the pack's
spread and adapted by Rechenberg's 1/5 success rule in the form Kern et al. (2004) give for the
(1 + 1)-ES, here with p the share of the batch that beats the best: sigma *= exp((p - 1/5) / (4/5)).
The settings are the same for every problem; the 60 % share, the Cauchy steps and the rule were
chosen among a few variants measured on shifted sphere, Rosenbrock, Rastrigin and Ackley in 4 and
10 dimensions (`tuning.benchmarks.compare_gwo`; docs/benchmark.md).

Pruning: in the I-GWO phase a candidate counts only when it beats its wolf's score, and in the
refinement only when it beats the best score, so those scores bound the candidates exactly.
"""

from __future__ import annotations

import math

import numpy as np

from tuning.gwo import best_three
from tuning.optimizer import Optimizer

__all__ = ["ImprovedGreyWolfOptimizer"]


class ImprovedGreyWolfOptimizer(Optimizer):
    """I-GWO (GWO and DLH moves, greedy selection), then a Cauchy refinement; see the module."""

    name = "igwo"
    min_population = 4  # a pack of two wolves: the leaders repeat the last one (best_three)
    _state_fields = ("wolves", "wolf_scores", "sigma")

    hunting_share: float = 0.6  # of the iterations, for the I-GWO phase
    target_success: float = 0.2  # the success rule's target share

    def __init__(self, bounds, population: int = 30, iterations: int = 50, seed=None) -> None:
        super().__init__(bounds, population, iterations, seed)
        self.pack = -(-self.population // 2)
        self.hunting = max(1, round(self.hunting_share * self.iterations))  # iterations of I-GWO
        self.wolves: np.ndarray | None = None  # each wolf's best position, (pack, dim)
        self.wolf_scores: np.ndarray | None = None  # their scores, (pack,)
        self.sigma: np.ndarray | None = None  # the refinement's step per coordinate, (dim,)

    @property
    def refining(self) -> bool:
        """True when the next candidates come from the refinement phase."""
        return self.nit >= self.hunting

    @property
    def a(self) -> float:
        """The GWO coefficient of the next move: 2 - 2 t / T over the I-GWO phase."""
        return 2.0 - 2.0 * self.move / self.hunting

    def _propose(self) -> np.ndarray:
        assert self.wolves is not None and self.best_x is not None, "moves follow the first scores"
        if self.refining:
            if self.sigma is None:  # the phase's first move: the pack's spread
                self.sigma = np.maximum(self.wolves.std(axis=0), 1e-12 * (self.high - self.low))
            return self.best_x + self.sigma * self.rng.standard_cauchy((self.population, self.dim))
        gwo = self._gwo_moves()
        return np.vstack([gwo, self._dlh_moves(gwo)])

    def _gwo_moves(self) -> np.ndarray:
        """Every wolf's GWO move towards the pack's three best (clipped: DLH's radius needs it)."""
        assert self.wolves is not None and self.wolf_scores is not None
        a, shape = self.a, (3, self.pack, self.dim)
        leaders = best_three(self.wolves, self.wolf_scores)[0][:, None, :]
        r1, r2 = self.rng.random(shape), self.rng.random(shape)
        steps = leaders - (2.0 * a * r1 - a) * np.abs(2.0 * r2 * leaders - self.wolves[None, :, :])
        return self.clip(steps.mean(axis=0))

    def _dlh_moves(self, gwo: np.ndarray) -> np.ndarray:
        """The DLH moves of the first population - pack wolves, each within its GWO move's radius."""
        assert self.wolves is not None
        hunters, dims = self.population - self.pack, np.arange(self.dim)
        radius = np.linalg.norm(self.wolves[:hunters] - gwo[:hunters], axis=1)
        distance = np.linalg.norm(self.wolves[:hunters, None, :] - self.wolves[None, :, :], axis=2)
        moves = np.empty((hunters, self.dim))
        for i in range(hunters):
            neighbours = np.flatnonzero(distance[i] <= radius[i])  # holds i itself (distance 0)
            neighbour = self.wolves[neighbours[self.rng.integers(0, neighbours.size, self.dim)], dims]
            other = self.wolves[self.rng.integers(0, self.pack, self.dim), dims]
            moves[i] = self.wolves[i] + self.rng.random(self.dim) * (neighbour - other)
        return moves

    def _observe(self, candidates: np.ndarray, scores: np.ndarray) -> None:
        if self.wolves is None:  # the initial population: the pack is its best
            best = np.argsort(scores, kind="stable")[: self.pack]
            self.wolves, self.wolf_scores = candidates[best].copy(), scores[best].copy()
            return
        assert self.wolf_scores is not None
        if self.sigma is not None:  # a refinement move; the base class keeps the best
            share = float(np.mean(scores < self.best_f))
            self.sigma = self.sigma * math.exp((share - self.target_success) / (1.0 - self.target_success))
            return
        n, hunters = self.pack, self.population - self.pack
        move, move_scores = candidates[:n].copy(), scores[:n].copy()
        dlh_better = scores[n:] <= move_scores[:hunters]  # X_GWO if f(X_GWO) < f(X_DLH), else X_DLH
        move[:hunters][dlh_better] = candidates[n:][dlh_better]
        move_scores[:hunters][dlh_better] = scores[n:][dlh_better]
        improved = move_scores < self.wolf_scores
        self.wolves[improved], self.wolf_scores[improved] = move[improved], move_scores[improved]

    def _prune_bounds(self) -> np.ndarray:
        assert self.wolf_scores is not None, "bounds follow the first scores"
        if self.refining:
            return np.full(self.population, self.best_f)
        return np.concatenate([self.wolf_scores, self.wolf_scores[: self.population - self.pack]])
