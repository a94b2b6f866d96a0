"""The measurement model C(P): a node pose -> the angles its photodiodes would measure.

It is lhtwin.geometry.measured_angles (the same function the twin uses), evaluated for every
photodiode and station at once, plus its analytic Jacobian.  Pose = node position in the world
and R = world_from_node; the Jacobian is with respect to [position (3), phi (3)], phi a
world-frame rotation increment, R' = exp([phi]x) R.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from lhtwin.config import Node, Station
from lhtwin.geometry import (Calibration, ideal_angles, measured_angles,
                             measured_angles_and_jacobian, rotor_calibration)


def _as_matrix(rotation) -> np.ndarray:
    if isinstance(rotation, Rotation):
        return rotation.as_matrix()
    return np.asarray(rotation, dtype=float)


def stacked_calibration(stations: list[Station]) -> Calibration | None:
    """One Calibration whose fields are (2, S): index [rotor][station], so that
    measured_angles on (..., S, 3) points applies each station's own corrections."""
    cals = [s.calibration for s in stations]
    if all(c.is_zero() for c in cals):
        return None
    return Calibration(**{f: np.stack([np.asarray(getattr(c, f), float) for c in cals], axis=1)
                          for f in Calibration.FIELDS})


class MeasurementModel:
    def __init__(self, node: Node, stations: list[Station], calibrated: bool = True):
        if len(node.photodiodes) < 3:
            raise ValueError("a node needs 3 or more photodiodes")
        if not stations:
            raise ValueError("no stations")
        self.node = node
        self.stations = list(stations)
        self.station_names = tuple(s.name for s in self.stations)
        self.calibrated = calibrated
        self.pd = np.asarray(node.positions, float)                  # (P, 3) node frame
        self.n_pd, self.n_st = len(self.pd), len(self.stations)
        self.st_pos = np.array([s.pose.position for s in self.stations], float)   # (S, 3)
        self.st_rot = np.array([s.pose.rotation.as_matrix() for s in self.stations])  # (S,3,3)
        self.cal = stacked_calibration(self.stations) if calibrated else None
        self._rotor_cal = rotor_calibration(self.cal) if self.cal is not None else None
        self._st_rot_t = np.ascontiguousarray(self.st_rot.transpose(0, 2, 1))
        # world -> all station frames in one product: p_s = p_w @ _m - _off, reshaped (.., S, 3)
        self._m = np.concatenate(list(self.st_rot), axis=1)                   # (3, 3S)
        self._off = np.einsum("si,sij->sj", self.st_pos, self.st_rot).reshape(-1)  # (3S,)
        centred = self.pd - self.pd.mean(axis=0)
        self.array_scale_m = float(np.sqrt((centred ** 2).sum(axis=1).mean()))

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.n_pd, self.n_st, 2)

    # ------------------------------------------------------------------ frames
    # Every function takes a batch: position (..., 3), rotation (..., 3, 3).
    def world_points(self, position, rotation) -> np.ndarray:
        """(..., P, 3) photodiode positions in the world."""
        r = _as_matrix(rotation)
        return np.asarray(position, float)[..., None, :] + self.pd @ np.swapaxes(r, -1, -2)

    def station_points(self, p_world: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., S, 3) in every station's frame."""
        p = p_world @ self._m - self._off
        return p.reshape(p.shape[:-1] + (self.n_st, 3))

    def angle_model(self, p_station: np.ndarray) -> np.ndarray:
        """lhtwin.geometry's model: measured_angles with each station's calibration."""
        if self.cal is None:
            return ideal_angles(p_station)
        return measured_angles(p_station, self.cal)

    # ------------------------------------------------------------------ C(P)
    def predict(self, position, rotation) -> np.ndarray:
        """C(P): (..., P, S, 2) angles [photodiode, station, rotor]."""
        return self.angle_model(self.station_points(self.world_points(position, rotation)))

    def predict_with_jacobian(self, position, rotation) -> tuple[np.ndarray, np.ndarray]:
        """(C (..., P, S, 2), J (..., P, S, 2, 6)): J = dC / d[position, phi_world]."""
        r = _as_matrix(rotation)
        q = self.pd @ np.swapaxes(r, -1, -2)                       # (..., P, 3) lever arms
        ps = self.station_points(np.asarray(position, float)[..., None, :] + q)  # (..., P, S, 3)
        c, a = measured_angles_and_jacobian(ps, self._rotor_cal)   # a: d angle / d p_station
        # d p_station / d p_world = R_s^T  ->  gradient in world: g = a R_s^T
        g = a @ self._st_rot_t                                     # (..., P, S, 2, 3)
        # d p_world / d phi = -[q]x  ->  g (-[q]x) = q x g
        qb = q[..., :, None, None, :]
        jr = np.stack([qb[..., 1] * g[..., 2] - qb[..., 2] * g[..., 1],
                       qb[..., 2] * g[..., 0] - qb[..., 0] * g[..., 2],
                       qb[..., 0] * g[..., 1] - qb[..., 1] * g[..., 0]], axis=-1)
        return c, np.concatenate([g, jr], axis=-1)

    def measurement_from_pose(self, position, rotation, noise_sigma: float = 0.0,
                              rng: np.random.Generator | None = None) -> np.ndarray:
        """Synthetic angles (P, S, 2) from the model itself (tests, benchmarks)."""
        c = self.predict(position, rotation)
        if noise_sigma > 0:
            rng = rng or np.random.default_rng()
            c = c + rng.normal(0.0, noise_sigma, c.shape)
        return c
