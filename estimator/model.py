"""The measurement model C(P): a node pose -> the angles its photodiodes would measure.

It is lighthouse.geometry.measured_angles (the same function the twin uses), evaluated for every
photodiode and station at once, plus its analytic Jacobian.  Pose = node position in the world
and R = world_from_node; the Jacobian is with respect to [position (3), phi (3)], phi a
world-frame rotation increment, R' = exp([phi]x) R.
"""
from __future__ import annotations

import numpy as np

from lighthouse.config import Node, Station
from lighthouse.geometry import (CURVE_SIGN, Calibration, ideal_angles, measured_angles,
                             measured_angles_and_jacobian, rotor_calibration)


def _as_matrix(rotation) -> np.ndarray:
    """A 3x3 array, or a scipy Rotation's matrix (duck-typed: scipy is not imported here)."""
    if hasattr(rotation, "as_matrix"):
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
        self.st_rot = np.array([s.pose.matrix for s in self.stations])            # (S,3,3)
        self.cal = stacked_calibration(self.stations) if calibrated else None
        self._rotor_cal = rotor_calibration(self.cal) if self.cal is not None else None
        self._st_rot_t = np.ascontiguousarray(self.st_rot.transpose(0, 2, 1))
        # world -> all station frames in one product: p_s = p_w @ _m - _off, reshaped (.., S, 3)
        self._m = np.concatenate(list(self.st_rot), axis=1)                   # (3, 3S)
        self._off = np.einsum("si,sij->sj", self.st_pos, self.st_rot).reshape(-1)  # (3S,)
        centred = self.pd - self.pd.mean(axis=0)
        self.array_scale_m = float(np.sqrt((centred ** 2).sum(axis=1).mean()))
        self._fused_constants()

    def _fused_constants(self) -> None:
        """Per-station constants of the fused evaluation (fused_predict*).

        Column k = 2 s + rotor of K = 2 S columns: station s, rotor 0 or 1.  Each column has
        the rotation A_k from the world to that rotor's (a, b, c) frame (rotor 0: the station
        frame (x, y, z); rotor 1: (x, z, -y), lighthouse.geometry.measured_angles) and the
        rotor's calibration.  One product u = p_world @ G - off gives, for every photodiode,
        the blocks [b | c | a | a] (K columns each), so that one arctan2 yields [ax | ay]
        and one sum of squares [a^2 + b^2 | a^2 + c^2].
        """
        S = self.n_st
        K = 2 * S
        flip = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
        A = np.empty((K, 3, 3))
        for s in range(S):
            rt = self.st_rot[s].T                     # station_from_world
            A[2 * s], A[2 * s + 1] = rt, flip @ rt
        t = np.repeat(self.st_pos, 2, axis=0)         # (K, 3) rotor centres
        rows = [1, 2, 0, 0]                           # b, c, a, a
        self._K = K
        self._G = np.ascontiguousarray(np.concatenate([A[:, j, :].T for j in rows], axis=1))
        self._goff = np.concatenate([np.einsum("ki,ki->k", A[:, j, :], t) for j in rows])
        self._A = A
        cal = self.cal
        z = np.zeros(K)
        if cal is None:
            ph = ti = cv = gp = gm = z
        else:   # Calibration fields (2, S) [rotor][station] -> column order 2 s + rotor
            ph, ti, cv, gp, gm = (np.asarray(getattr(cal, f), float).T.reshape(-1)
                                  for f in ("phase", "tilt", "curve", "gibphase", "gibmag"))
        # f = ... - (phase + _c_curve ay^2): the curve enters with lighthouse.geometry's sign
        self._c_phase, self._c_tan, self._c_curve = ph.copy(), np.tan(ti), -CURVE_SIGN * cv
        self._c_m2curve = -2.0 * self._c_curve
        self._c_gibmag = gm.copy()
        self._c_gibphase = gp.copy()
        # d p_world / d[p, phi] = [I, -[q]x]: B(q) = I36 + q @ E, reshaped (.., 3, 6)
        e = np.zeros((3, 18))
        for i in range(3):
            sk = np.zeros((3, 3))
            v = np.zeros(3)
            v[i] = 1.0
            sk[0, 1], sk[0, 2], sk[1, 2] = -v[2], v[1], -v[0]
            sk[1, 0], sk[2, 0], sk[2, 1] = v[2], -v[1], v[0]
            blk = np.zeros((3, 6))
            blk[:, 3:] = -sk
            e[i] = blk.reshape(-1)
        self._E = e
        self._B0 = np.hstack([np.eye(3), np.zeros((3, 3))]).reshape(-1)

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
        """lighthouse.geometry's model: measured_angles with each station's calibration."""
        if self.cal is None:
            return ideal_angles(p_station)
        return measured_angles(p_station, self.cal)

    # ------------------------------------------------------------------ C(P), fused
    def _fused(self, position, rotation, jacobian: bool):
        """lighthouse.geometry.measured_angles for all photodiodes, stations and rotors in a few
        dozen numpy calls (the cost of one evaluation is the number of calls, not the
        arithmetic); with jacobian, also d C / d[position, phi_world].  Same formula as
        geometry._rotor_angle, the tilt term's argument clipped to [-1, 1] as there (it leaves
        that range within |tilt| of the rotor axis; the slope is 0 where clipped)."""
        r = _as_matrix(rotation)
        p = np.asarray(position, float)
        K = self._K
        q = self.pd @ np.swapaxes(r, -1, -2)                       # (..., P, 3) lever arms
        u = (p[..., None, :] + q) @ self._G - self._goff           # (..., P, 4K)
        ang = np.arctan2(u[..., :2 * K], u[..., 2 * K:])           # [ax | ay]
        sq = u * u
        den = 1.0 / (sq[..., :2 * K] + sq[..., 2 * K:])            # [1/ab2 | 1/ac2]
        ax, ay = ang[..., :K], ang[..., K:]
        b, c, a = u[..., :K], u[..., K:2 * K], u[..., 2 * K:3 * K]
        iab, iac = den[..., :K], den[..., K:]
        inv_r = np.sqrt(iab)
        ut = np.clip(c * inv_r * self._c_tan, -1.0, 1.0)
        tilt = np.arcsin(ut)
        phase_g = ax + self._c_gibphase
        f = (ax - tilt) + self._c_gibmag * np.sin(phase_g) - (self._c_phase
                                                              + self._c_curve * ay * ay)
        shape = f.shape[:-1] + (self.n_st, 2)
        if not jacobian:
            return f.reshape(shape)
        one_m = 1.0 - ut * ut
        dasin = np.where(one_m > 0.0, 1.0 / np.sqrt(np.maximum(one_m, 1e-300)), 0.0)
        k1 = (1.0 + self._c_gibmag * np.cos(phase_g)) * iab        # f_ax / (a^2 + b^2)
        k2 = self._c_m2curve * ay * iac                            # f_ay / (a^2 + c^2)
        k3 = dasin * self._c_tan * inv_r
        k4 = k3 * c * iab
        g = np.empty(f.shape + (3,))
        g[..., 0] = k4 * a - k1 * b - k2 * c
        g[..., 1] = k1 * a + k4 * b
        g[..., 2] = k2 * a - k3
        gw = (g[..., None, :] @ self._A)[..., 0, :]                # (..., P, K, 3) world
        bq = (q @ self._E + self._B0).reshape(q.shape + (6,))      # (..., P, 3, 6)
        j = gw @ bq                                                # (..., P, K, 6)
        return f.reshape(shape), j.reshape(shape + (6,))

    def predict(self, position, rotation) -> np.ndarray:
        """C(P): (..., P, S, 2) angles [photodiode, station, rotor]."""
        return self._fused(position, rotation, False)

    def predict_with_jacobian(self, position, rotation) -> tuple[np.ndarray, np.ndarray]:
        """(C (..., P, S, 2), J (..., P, S, 2, 6)): J = dC / d[position, phi_world]."""
        return self._fused(position, rotation, True)

    # ------------------------------------------------------------------ C(P), reference
    # The per-function evaluation the fused one is tested against (tests/test_estimator.py).
    def predict_generic(self, position, rotation) -> np.ndarray:
        return self.angle_model(self.station_points(self.world_points(position, rotation)))

    def predict_with_jacobian_generic(self, position, rotation):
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
