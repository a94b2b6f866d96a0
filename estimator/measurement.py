"""What the estimator takes in (one node's angles in one cycle) and what it gives back.

`Measurement.angles` is the paper's matrix M, vectorised in the model's order: index
[photodiode, station, rotor], rotor 0 = horizontal (azimuth), 1 = vertical (elevation), NaN
where the angle is missing (occluded, out of view, dropped).  Photodiodes in the node's order
(config.Node.photodiodes), stations in the order of the MeasurementModel's station list.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Measurement:
    node: str
    cycle: int
    t_s: float
    angles: np.ndarray                      # (n_photodiodes, n_stations, 2), rad, NaN = missing
    stations: tuple[str, ...] | None = None  # names, if the caller wants the order checked

    def __post_init__(self):
        self.angles = np.asarray(self.angles, dtype=float)
        if self.angles.ndim != 3 or self.angles.shape[2] != 2:
            raise ValueError(f"angles must be (n_photodiodes, n_stations, 2), got {self.angles.shape}")

    @property
    def present(self) -> np.ndarray:
        return ~np.isnan(self.angles)

    @property
    def n_angles(self) -> int:
        return int(self.present.sum())

    def without(self, *index: tuple[int, int, int]) -> "Measurement":
        """A copy with the given (photodiode, station, rotor) angles removed (occlusion)."""
        a = self.angles.copy()
        for i in index:
            a[tuple(i)] = np.nan
        return Measurement(self.node, self.cycle, self.t_s, a, self.stations)


@dataclass
class PoseEstimate:
    """One node's pose for one cycle.

    `status` is "ok" or why the pose could not be determined; only "ok" poses are meant to be
    used.  When not "ok", position/quat hold the best candidate found (or NaN if none): a
    diagnostic, not an answer.

    covariance: 6x6 over [x, y, z, phi_x, phi_y, phi_z], with phi a small rotation vector in
    the *world* frame, R_true = exp([phi]x) R_est (m, rad).  Laplace approximation at the
    optimum under the likelihood width sigma that was used (so with the paper's 2.5 degrees
    it is the paper's posterior width, not the physical precision; see docs/estimator.md).
    euler_covariance: the same propagated to (X, Y, Z, alpha, beta, gamma).
    """

    node: str
    cycle: int
    t_s: float
    status: str
    position: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    quat_wxyz: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    euler: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # alpha, beta, gamma
    nll: float = np.nan           # negative log posterior at the estimate (no constant term)
    n_angles: int = 0
    iterations: int = 0
    fevals: int = 0
    covariance: np.ndarray | None = None
    euler_covariance: np.ndarray | None = None
    solver: str = ""
    note: str = ""                # e.g. how an ambiguity was resolved
    rms_residual_rad: float = np.nan
    expected_rms_rad: float = np.nan   # what the declared errors give (consistency.py)
    singular_values: np.ndarray | None = None   # of the scaled data Jacobian (rank test)
    alternatives: list = field(default_factory=list)  # competing minima: dicts

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def copy(self) -> "PoseEstimate":
        """A shallow copy (copy.copy's, without the cost of its pickling protocol)."""
        new = object.__new__(PoseEstimate)
        new.__dict__.update(self.__dict__)
        return new
