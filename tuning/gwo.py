"""Grey Wolf Optimizer (Mirjalili, Mirjalili & Lewis 2014), with a correct leader hierarchy.

Each move, for every wolf X and each leader L in (alpha, beta, delta), with fresh uniform r1, r2
per leader and per dimension:

    A = 2 a r1 - a,   C = 2 r2,   X_L = L - A |C L - X|,   X' = clip((X_alpha + X_beta + X_delta) / 3)

`a` decreases linearly from 2 towards 0: a = 2 - 2 t / T with t the 0-based index of the move
and T = `iterations`, as in the authors' MATLAB code, where iteration l (0-based) evaluates the
pack, then moves it with a = 2 - 2 l / T; so the first move uses a = 2 and the last evaluated one
a = 4 / T (the move after the final evaluation is never made).

The wolves move from where they are (no greedy selection). Alpha, beta and delta are the best
three distinct points found so far. A better point pushes the leaders down: a new alpha makes the
old alpha the beta and the old beta the delta. The reference code and several libraries (niapy,
for one) let a new alpha overwrite the old one, which is then lost; this one keeps it.
"""

from __future__ import annotations

import numpy as np

from tuning.optimizer import Optimizer

__all__ = ["GreyWolfOptimizer", "best_three"]


def best_three(points: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The three best distinct points of `points` (in order; the earliest wins a tie).

    Put the incumbent leaders first and the new candidates after: a candidate then displaces a
    leader only by a strictly better score, and a displaced leader moves down the ranks. A point
    equal to one already chosen is skipped, so that two leaders never coincide. Fewer than three
    distinct points: the last one is repeated.
    """
    order = np.argsort(scores, kind="stable")
    chosen: list[int] = []
    for i in order:
        if not any(np.array_equal(points[i], points[j]) for j in chosen):
            chosen.append(int(i))
            if len(chosen) == 3:
                break
    chosen += chosen[-1:] * (3 - len(chosen))
    return points[chosen].copy(), scores[chosen].copy()


class GreyWolfOptimizer(Optimizer):
    """GWO: the pack moves towards its three best-so-far leaders; see the module docstring.

    Pruning: the leaders are best-so-far and a candidate joins them only with a score strictly
    below delta's, so the current delta score bounds every candidate.
    """

    name = "gwo"
    min_population = 4  # three leaders and at least one wolf to move
    _state_fields = ("wolves", "leaders_x", "leaders_f")

    def __init__(self, bounds, population: int = 30, iterations: int = 50, seed=None) -> None:
        super().__init__(bounds, population, iterations, seed)
        self.wolves: np.ndarray | None = None  # positions last evaluated, (population, dim)
        self.leaders_x: np.ndarray | None = None  # alpha, beta, delta, (3, dim)
        self.leaders_f: np.ndarray | None = None  # their scores, (3,)

    @property
    def a(self) -> float:
        """The coefficient of the next move: 2 - 2 t / T."""
        return 2.0 - 2.0 * self.move / self.iterations

    def _propose(self) -> np.ndarray:
        assert self.leaders_x is not None and self.wolves is not None, "moves follow the first scores"
        a = self.a
        r1 = self.rng.random((3, self.population, self.dim))
        r2 = self.rng.random((3, self.population, self.dim))
        leaders = self.leaders_x[:, None, :]
        steps = leaders - (2.0 * a * r1 - a) * np.abs(2.0 * r2 * leaders - self.wolves[None, :, :])
        return steps.mean(axis=0)

    def _observe(self, candidates: np.ndarray, scores: np.ndarray) -> None:
        self.wolves = candidates.copy()
        if self.leaders_x is None:
            self.leaders_x, self.leaders_f = best_three(candidates, scores)
        else:
            self.leaders_x, self.leaders_f = best_three(
                np.vstack([self.leaders_x, candidates]), np.concatenate([self.leaders_f, scores])
            )

    def _prune_bounds(self) -> np.ndarray:
        assert self.leaders_f is not None, "bounds follow the first scores"
        return np.full(self.population, self.leaders_f[2])
