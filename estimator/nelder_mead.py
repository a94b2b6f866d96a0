"""The paper's baseline: Nelder-Mead on the negative log posterior over (X, Y, Z, alpha, beta, gamma).

Tolerances are set so that noise-free angles give the true pose to far better than 0.1 mm and
0.01 degree, and so that it agrees with the LM solver to 1e-6 m / 1e-6 rad (measured in
tests/test_estimator.py).  The simplex starts at x0 with steps of `step` (default 2 cm and
2 degrees), not scipy's 5 % of each coordinate, which is useless for a coordinate near 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .objective import Objective
from .rotations import euler_to_matrix

DEFAULT_STEP = np.array([0.02, 0.02, 0.02, np.radians(2.0), np.radians(2.0), np.radians(2.0)])
XATOL = 1e-10     # simplex size, mixed m / rad
FATOL = 1e-15     # nats: the rotation curvature at sigma = 2.5 deg is only ~0.3 nats / rad^2
MAXFEV = 20000


@dataclass
class SolveResult:
    position: np.ndarray
    rotation: np.ndarray   # 3x3 world_from_node
    nll: float
    iterations: int
    fevals: int
    converged: bool
    solver: str
    message: str = ""


def pose_vector_to_rt(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return x[:3], euler_to_matrix(x[3], x[4], x[5])


def solve_nelder_mead(obj: Objective, x0: np.ndarray, *, step=DEFAULT_STEP, xatol=XATOL,
                      fatol=FATOL, maxfev=MAXFEV, adaptive: bool = False) -> SolveResult:
    """x0 = (X, Y, Z, alpha, beta, gamma)."""
    from scipy.optimize import minimize    # here: scipy.optimize is ~0.1 s of start-up

    x0 = np.asarray(x0, float)
    simplex = np.vstack([x0, x0 + np.diag(np.asarray(step, float))])

    def f(x):
        return obj.nll(x[:3], euler_to_matrix(x[3], x[4], x[5]))

    res = minimize(f, x0, method="Nelder-Mead",
                   options=dict(initial_simplex=simplex, xatol=xatol, fatol=fatol,
                                maxiter=maxfev, maxfev=maxfev, adaptive=adaptive))
    p, r = pose_vector_to_rt(res.x)
    return SolveResult(p.copy(), r, float(res.fun), int(res.nit), int(res.nfev),
                       bool(res.success), "nelder-mead", str(res.message))
