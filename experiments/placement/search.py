"""The search over layouts: CMA-ES (`cma`) or scipy's differential evolution, in the unit cube
of experiments.placement.layout, started from the guideline, every generation fanned out
through experiments.fanout in chunks (one per worker; results in input order).

Reproducible: for a fixed seed the same layouts are asked and scored whatever the number of
workers, since a layout's score does not depend on the chunk it is scored in
(twin/coverage.py) and the optimiser only sees the scores in input order.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..fanout import fan_out, n_workers, on_every_worker
from .layout import decode, encode, guideline, n_params
from .objective import evaluate_chunk, evaluator_for, warm
from .problem import Problem


@dataclass
class History:
    scores: list[float] = field(default_factory=list)      # every layout, in evaluation order
    best_x: np.ndarray | None = None
    best: dict | None = None
    seconds: float = 0.0                                     # wall time of the evaluations

    @property
    def evaluated(self) -> int:
        return len(self.scores)


def _chunks(X: np.ndarray, k: int) -> list[np.ndarray]:
    return [c for c in np.array_split(X, max(1, min(k, len(X)))) if len(c)]


class _Scorer:
    """Scores generations through the fan-out and keeps the history."""

    def __init__(self, problem: Problem, client, progress=None):
        self.problem, self.client, self.progress = problem, client, progress
        self.workers = n_workers(client)
        self.h = History()

    def __call__(self, X: np.ndarray) -> list[dict]:
        X = np.atleast_2d(np.asarray(X, float))
        t0 = time.perf_counter()
        parts = fan_out(evaluate_chunk, [(self.problem, c) for c in _chunks(X, self.workers)],
                        client=self.client)
        self.h.seconds += time.perf_counter() - t0
        res = [m for part in parts for m in part]
        for x, m in zip(X, res):
            self.h.scores.append(m["score"])
            if self.h.best is None or m["score"] > self.h.best["score"]:
                self.h.best, self.h.best_x = m, x.copy()
        if self.progress is not None:
            self.progress(len(X))
        return res


def run_search(problem: Problem, *, client=None, seed: int = 0, budget: int = 2000,
               optimiser: str | None = None, progress=None) -> History:
    """Search up to `budget` layouts (whole generations only); progress(k) after each."""
    optimiser = optimiser or problem.search.optimiser
    on_every_worker(client, warm, problem)
    ev = evaluator_for(problem)
    x0 = encode(problem, guideline(problem, ev.templates))
    pop = problem.search.population
    score = _Scorer(problem, client, progress)
    generations = max(1, budget // pop)
    if optimiser == "cmaes":
        import cma
        es = cma.CMAEvolutionStrategy(list(x0), problem.search.sigma0,
                                      {"bounds": [0.0, 1.0], "popsize": pop,
                                       "seed": int(seed) + 1,     # cma: seed 0 = from the clock
                                       "verbose": -9, "CMA_stds": None})
        for _ in range(generations):
            X = np.asarray(es.ask())
            es.tell(list(X), [-m["score"] for m in score(X)])
    elif optimiser == "de":
        from scipy.optimize import differential_evolution
        d = n_params(problem)
        per = max(1, int(np.ceil(pop / d)))       # scipy's popsize multiplies the dimension
        gens = max(0, budget // (per * d) - 1)    # the initial population is one generation

        def f(xt):                                # vectorised: xt (d, S)
            return np.array([-m["score"] for m in score(np.asarray(xt).T)])
        init = np.random.default_rng(seed).random((per * d, d))
        init[0] = x0
        differential_evolution(f, [(0.0, 1.0)] * d, popsize=per, maxiter=gens, init=init,
                               seed=seed, vectorized=True, updating="deferred", polish=False,
                               tol=0.0, atol=0.0)
    else:
        raise ValueError(f"unknown optimiser {optimiser!r}")
    return score.h


def best_stations(problem: Problem, h: History):
    ev = evaluator_for(problem)
    return decode(problem, h.best_x, ev.templates)[0]
