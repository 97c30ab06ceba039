"""Multi-objective optimizers behind one ask/tell interface: MOGWO, MOGWO-CD (the default) and pymoo's NSGA-II.

`ask()` gives the candidates to evaluate, `tell(objectives, violation)` takes back their objective
vectors (rows, every objective minimized; inf for a failed run) and total normalized violations
(0: feasible). Each method spends `population` evaluations per iteration. Both are seeded and
deterministic, so a tune resumes by replaying its journal into a fresh optimizer.

MOGWO (Mirjalili, Saremi, Mirjalili & Coelho 2016): the GWO move of tuning.gwo, with alpha, beta
and delta drawn for each wolf from an external archive of non-dominated designs by roulette over
the archive's grid cells (sparse cells preferred, `leader_pressure`); when the archive overflows,
members of crowded cells are removed (`deletion_pressure`). Dominance is Deb's constrained one
(tuning.pareto), so feasible designs come first.

MOGWO-CD (`mogwo-cd`, the default): MOGWO with the archive of MOPSO-CD (Raquel & Naval 2005) and
local leaders. Alpha is drawn by NSGA-II's crowded binary tournament (Deb et al. 2002: of two
random archive members, the one of larger crowding distance, so the front's extremes and sparse
stretches lead more often); beta and delta are alpha's two nearest archive members in objective
space (scaled to the archive's range); an overflowing archive loses its most crowded member, never
an extreme. Why: with three leaders drawn apart, the move's mean of three lands between distant
front members, in decision space off the front; on the paper's three-objective problem MOGWO's
late iterations added few non-dominated designs and its front had about half as many as
NSGA-II's, the hypervolume lost where itae trades against effort (docs/tuning.md).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from tuning.optimizer import _as_generator, _validate_bounds, _validate_count
from tuning.pareto import Grid, crowding_distance, non_dominated

__all__ = ["MOGWO", "CrowdingMOGWO", "MULTI_METHODS", "NSGA2", "MultiObjectiveOptimizer", "make_multi_optimizer"]

FAILED = 1e30  # what NSGA-II is told for a failed run's objectives and violation (pymoo needs finite values)


class MultiObjectiveOptimizer(ABC):
    """A population method that minimizes several objectives within box bounds, by ask/tell."""

    name: ClassVar[str] = ""
    min_population: ClassVar[int] = 4

    def __init__(self, bounds: Any, objectives: int, population: int = 30, iterations: int = 50, seed: Any = None):
        self.low, self.high = _validate_bounds(bounds)
        self.dim, self.objectives = self.low.size, int(objectives)
        self.population = _validate_count("population", population, self.min_population, self.name)
        self.iterations = _validate_count("iterations", iterations, 1, self.name)
        self.seed = seed
        self.nit = self.nfev = 0
        self._asked: np.ndarray | None = None

    @property
    def done(self) -> bool:
        return self.nit >= self.iterations

    def ask(self) -> np.ndarray:
        """The candidates to evaluate now; the same until they are told."""
        if self._asked is None:
            if self.done:
                raise RuntimeError(f"{self.name}: the budget of {self.iterations} iterations is spent")
            self._asked = np.clip(np.asarray(self._propose(), dtype=float), self.low, self.high)
        return self._asked.copy()

    def tell(self, objectives: np.ndarray, violation: np.ndarray) -> None:
        """Take the objective rows and violations of the asked candidates, in order."""
        if self._asked is None:
            raise RuntimeError(f"{self.name}: tell() without a pending ask()")
        F = np.asarray(objectives, dtype=float).reshape(len(self._asked), self.objectives)
        v = np.asarray(violation, dtype=float).reshape(len(self._asked))
        candidates, self._asked = self._asked, None
        self._observe(candidates, np.where(np.isnan(F), math.inf, F), np.where(np.isnan(v), math.inf, v))
        self.nit += 1
        self.nfev += len(candidates)

    @abstractmethod
    def _propose(self) -> np.ndarray: ...

    @abstractmethod
    def _observe(self, candidates: np.ndarray, objectives: np.ndarray, violation: np.ndarray) -> None: ...


class MOGWO(MultiObjectiveOptimizer):
    """Multi-objective GWO with an external archive and grid-based leader selection (module docstring)."""

    name = "mogwo"

    def __init__(
        self,
        bounds: Any,
        objectives: int,
        population: int = 30,
        iterations: int = 50,
        seed: Any = None,
        archive_size: int = 100,
        divisions: int = 10,
        leader_pressure: float = 4.0,
        deletion_pressure: float = 2.0,
    ):
        super().__init__(bounds, objectives, population, iterations, seed)
        self.rng = _as_generator(seed)
        self.archive_size, self.divisions = archive_size, divisions
        self.leader_pressure, self.deletion_pressure = leader_pressure, deletion_pressure
        self.wolves = np.empty((0, self.dim))
        self.archive_x = np.empty((0, self.dim))
        self.archive_f = np.empty((0, self.objectives))
        self.archive_v = np.empty(0)

    def _propose(self) -> np.ndarray:
        if self.nit == 0 or not len(self.archive_x):
            return self.low + self.rng.random((self.population, self.dim)) * (self.high - self.low)
        a = 2.0 - 2.0 * (self.nit - 1) / self.iterations  # as tuning.gwo: 2 at the first move
        pick = self._picker()
        moved = np.empty((self.population, self.dim))
        for w, wolf in enumerate(self.wolves):
            chosen = np.zeros(len(self.archive_x), dtype=bool)
            steps = []
            for _ in range(3):  # alpha, beta, delta: distinct archive members while there are enough
                k = pick(chosen)
                chosen[k] = True
                leader = self.archive_x[k]
                r1, r2 = self.rng.random(self.dim), self.rng.random(self.dim)
                steps.append(leader - (2.0 * a * r1 - a) * np.abs(2.0 * r2 * leader - wolf))
            moved[w] = np.mean(steps, axis=0)
        return moved

    def _picker(self) -> Callable[[np.ndarray], int]:
        """A leader drawer over the current archive: given the members already chosen for this
        wolf, the next leader's index (here by roulette over the grid's cells)."""
        grid = self._grid()
        return lambda chosen: grid.select(self.rng, self.leader_pressure, exclude=chosen)

    def _grid(self) -> Grid:
        return Grid(self.archive_f, self.divisions)

    def _surplus(self) -> int:
        """The archive member to remove when it overflows: one of a crowded grid cell."""
        return self._grid().crowded(self.rng, self.deletion_pressure)

    def _observe(self, candidates: np.ndarray, objectives: np.ndarray, violation: np.ndarray) -> None:
        self.wolves = candidates.copy()
        X = np.vstack([self.archive_x, candidates])
        F = np.vstack([self.archive_f, objectives])
        v = np.concatenate([self.archive_v, violation])
        keep = non_dominated(F, v)
        _, first = np.unique(X[keep], axis=0, return_index=True)  # a point once, at its first place
        index = np.flatnonzero(keep)[np.sort(first)]
        self.archive_x, self.archive_f, self.archive_v = X[index], F[index], v[index]
        while len(self.archive_x) > self.archive_size:
            k = self._surplus()
            self.archive_x, self.archive_f, self.archive_v = (
                np.delete(self.archive_x, k, axis=0),
                np.delete(self.archive_f, k, axis=0),
                np.delete(self.archive_v, k),
            )


class CrowdingMOGWO(MOGWO):
    """MOGWO with MOPSO-CD's archive and local leaders (module docstring): alpha by a crowded
    binary tournament, beta and delta alpha's nearest archive neighbours in objective space, and
    the least crowded member kept when the archive overflows (its extremes never removed)."""

    name = "mogwo-cd"

    def _picker(self) -> Callable[[np.ndarray], int]:
        F = self.archive_f
        distance = crowding_distance(F)
        span = F.max(axis=0) - F.min(axis=0)
        scaled = (F - F.min(axis=0)) / np.where(span > 0, span, 1.0)
        alpha = 0

        def pick(chosen: np.ndarray) -> int:
            nonlocal alpha
            if not chosen.any():  # alpha: the less crowded of two members drawn at random
                i, j = self.rng.integers(len(F), size=2)
                alpha = int(i if distance[i] >= distance[j] else j)
                return alpha
            if chosen.all():  # an archive of fewer than three: the leaders repeat alpha
                return alpha
            gap = np.where(chosen, math.inf, np.linalg.norm(scaled - scaled[alpha], axis=1))
            return int(np.argmin(gap))  # the nearest member not yet chosen (the first on a tie)

        return pick

    def _surplus(self) -> int:
        return int(np.argmin(crowding_distance(self.archive_f)))


class NSGA2(MultiObjectiveOptimizer):
    """pymoo's NSGA-II (Deb et al. 2002) driven by ask/tell, the violation as its one constraint
    (G = violation <= 0); a failed run is told FAILED for every objective and the violation."""

    name = "nsga2"

    def __init__(self, bounds: Any, objectives: int, population: int = 30, iterations: int = 50, seed: Any = None):
        from pymoo.algorithms.moo.nsga2 import NSGA2 as PymooNSGA2
        from pymoo.core.problem import Problem

        super().__init__(bounds, objectives, population, iterations, seed)
        self.problem = Problem(n_var=self.dim, n_obj=self.objectives, n_ieq_constr=1, xl=self.low, xu=self.high)
        self.algorithm = PymooNSGA2(pop_size=self.population)
        self.algorithm.setup(self.problem, seed=seed, termination=("n_gen", self.iterations + 1))
        self._pop: Any = None

    def _propose(self) -> np.ndarray:
        self._pop = self.algorithm.ask()
        return self._pop.get("X")

    def _observe(self, candidates: np.ndarray, objectives: np.ndarray, violation: np.ndarray) -> None:
        from pymoo.core.evaluator import Evaluator
        from pymoo.problems.static import StaticProblem

        failed = ~np.isfinite(violation) | ~np.all(np.isfinite(objectives), axis=1)
        F = np.where(failed[:, None], FAILED, objectives)
        G = np.where(failed, FAILED, violation)[:, None]
        Evaluator().eval(StaticProblem(self.problem, F=F, G=G), self._pop)
        self.algorithm.tell(infills=self._pop)


MULTI_METHODS: dict[str, type[MultiObjectiveOptimizer]] = {"mogwo-cd": CrowdingMOGWO, "mogwo": MOGWO, "nsga2": NSGA2}


def make_multi_optimizer(
    method: str, bounds: Any, objectives: int, population: int = 30, iterations: int = 50, seed: Any = None
) -> MultiObjectiveOptimizer:
    """A new multi-objective optimizer of `method` (a name of MULTI_METHODS); ValueError for another name."""
    if method not in MULTI_METHODS:
        raise ValueError(f"unknown multi-objective method {method!r}; known: {', '.join(MULTI_METHODS)}")
    return MULTI_METHODS[method](bounds, objectives, population, iterations, seed)
