"""What the estimator takes in (one node's angles in one cycle) and what it gives back.

`Measurement.angles` is the paper's matrix M, vectorised in the model's order: index
[photodiode, station, rotor], rotor 0 = horizontal (azimuth), 1 = vertical (elevation), NaN
where the angle is missing (occluded, out of view, dropped).  Photodiodes in the node's order
(config.Node.photodiodes), stations in the order of the MeasurementModel's station list.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def seen(angles: np.ndarray) -> np.ndarray:
    """(..., P, S) bool from (..., P, S, 2) angles: the photodiode has an angle of that station
    (either rotor).  Two slices, not numpy's any() over the 2-long rotor axis (~25x slower)."""
    a = np.asarray(angles)
    return ~(np.isnan(a[..., 0]) & np.isnan(a[..., 1]))


def any_photodiode(mask: np.ndarray) -> np.ndarray:
    """(N, S) from (N, P, S) bool: true where any photodiode is; reduced over a contiguous
    last axis (numpy's any() over the middle one is ~8x slower)."""
    return np.ascontiguousarray(np.swapaxes(mask, 1, 2)).any(axis=2)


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


@dataclass
class PoseBatch:
    """N poses of one node as columns: what estimate_batch computes, before it is made into
    PoseEstimate objects (estimates()).  The stream stages (the motion correction, the jump
    test, the pose table) work on these; a row without a solution has NaN position,
    rotation and scores, and n_angles, iterations 0 where unknown."""

    node: str
    cycle: np.ndarray                 # (N,) int
    t_s: np.ndarray                   # (N,)
    status: np.ndarray                # (N,) object
    position: np.ndarray              # (N, 3)
    rotation: np.ndarray              # (N, 3, 3) world_from_node
    quat_wxyz: np.ndarray             # (N, 4)
    euler: np.ndarray                 # (N, 3)
    nll: np.ndarray                   # (N,)
    n_angles: np.ndarray              # (N,) int
    iterations: np.ndarray            # (N,) int
    rms_residual_rad: np.ndarray      # (N,)
    expected_rms_rad: np.ndarray      # (N,)
    covariance: np.ndarray            # (N, 6, 6), NaN where none
    euler_covariance: np.ndarray      # (N, 6, 6), NaN where none
    singular_values: np.ndarray       # (N, 6), NaN where none
    note: list                        # (N,) str
    alternatives: list                # (N,) lists of dicts
    solver: str = "lm"

    def __len__(self) -> int:
        return len(self.cycle)

    @property
    def ok(self) -> np.ndarray:
        return self.status == "ok"

    @property
    def solved(self) -> np.ndarray:
        """(N,) a pose to report (ok or not)."""
        return np.isfinite(self.position).all(axis=1)

    def estimates(self) -> list["PoseEstimate"]:
        """The same poses as PoseEstimate objects (the single-measurement API's type)."""
        out = []
        solved = self.solved
        cov_ok = np.isfinite(self.covariance).all(axis=(1, 2))
        for i in range(len(self)):
            if not solved[i]:
                out.append(PoseEstimate(self.node, int(self.cycle[i]), float(self.t_s[i]),
                                        self.status[i], n_angles=int(self.n_angles[i]),
                                        solver=self.solver))
                continue
            it = int(self.iterations[i])
            out.append(PoseEstimate(
                self.node, int(self.cycle[i]), float(self.t_s[i]), self.status[i],
                self.position[i].copy(), self.quat_wxyz[i].copy(), self.euler[i].copy(),
                nll=float(self.nll[i]), n_angles=int(self.n_angles[i]), iterations=it,
                fevals=it + 1, covariance=self.covariance[i].copy() if cov_ok[i] else None,
                euler_covariance=self.euler_covariance[i].copy() if cov_ok[i] else None,
                solver=self.solver, note=self.note[i],
                rms_residual_rad=float(self.rms_residual_rad[i]),
                expected_rms_rad=float(self.expected_rms_rad[i]),
                singular_values=self.singular_values[i].copy(),
                alternatives=self.alternatives[i]))
        return out

    @staticmethod
    def of(estimates: list["PoseEstimate"], node: str, solver: str = "") -> "PoseBatch":
        """Columns of a list of PoseEstimate objects (the single-measurement path's)."""
        from .rotations import quat_to_matrix
        n = len(estimates)

        def col(f, shape, fill=np.nan):
            a = np.full((n,) + shape, fill, float)
            for i, e in enumerate(estimates):
                v = getattr(e, f)
                if v is not None and np.shape(v) == shape:
                    a[i] = v
            return a

        quat = col("quat_wxyz", (4,))
        rot = np.full((n, 3, 3), np.nan)
        good = np.isfinite(quat).all(axis=1)
        if good.any():
            rot[good] = quat_to_matrix(quat[good])
        return PoseBatch(
            node, np.array([e.cycle for e in estimates], np.int64).reshape(n),
            np.array([e.t_s for e in estimates], float).reshape(n),
            np.array([e.status for e in estimates], dtype=object).reshape(n),
            col("position", (3,)), rot, quat, col("euler", (3,)), col("nll", ()),
            np.array([e.n_angles for e in estimates], int).reshape(n),
            np.array([e.iterations for e in estimates], int).reshape(n),
            col("rms_residual_rad", ()), col("expected_rms_rad", ()),
            col("covariance", (6, 6)), col("euler_covariance", (6, 6)),
            col("singular_values", (6,)), [e.note for e in estimates],
            [e.alternatives for e in estimates], solver or (estimates[0].solver if n else ""))
