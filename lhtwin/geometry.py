"""Frames, rotations and the base station's angle model, shared by the twin and the estimator.

Conventions (docs/design.md): world z up; quaternions w-first in files, MuJoCo and USD;
station frame x forward, y left, z up; rotor 0 (horizontal) measures atan2(y, x), rotor 1
(vertical) atan2(z, x).  The conversions between w-first and scipy's x-first quaternions
live here and nowhere else.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

# One rotor turn takes 1/60 s; each slot is half a turn (lighthouse-v1.md, "Timing").
ROTOR_HZ = 60.0
ROTOR_PERIOD_S = 1.0 / ROTOR_HZ
SLOT_S = ROTOR_PERIOD_S / 2.0
# Flash spacing of the stations in one slot: 20,000 ticks at 48 MHz (libsurvive).
FLASH_SPACING_S = 20000 / 48e6
EULER_ORDER = "xyz"  # extrinsic X, then Y, then Z: R = Rz(gamma) Ry(beta) Rx(alpha)


def quat_wxyz_to_rotation(q) -> Rotation:
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def rotation_to_quat_wxyz(r: Rotation) -> np.ndarray:
    """w-first, with w >= 0 so that equal rotations compare equal."""
    q = r.as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


def euler_to_rotation(alpha, beta, gamma) -> Rotation:
    return Rotation.from_euler(EULER_ORDER, np.stack([alpha, beta, gamma], axis=-1))


def rotation_to_euler(r: Rotation) -> np.ndarray:
    """(alpha, beta, gamma) in radians, the paper's orientation."""
    return r.as_euler(EULER_ORDER)


def look_at_rotation(position, target, up=(0.0, 0.0, 1.0)) -> Rotation:
    """Station orientation whose x axis (boresight) points at target, z as close to up."""
    x = np.asarray(target, float) - np.asarray(position, float)
    x /= np.linalg.norm(x)
    y = np.cross(np.asarray(up, float), x)
    if np.linalg.norm(y) < 1e-9:
        raise ValueError("look_at: boresight is parallel to up")
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return Rotation.from_matrix(np.stack([x, y, z], axis=1))


@dataclass
class Calibration:
    """Factory corrections of one station, index [0] horizontal rotor, [1] vertical (OOTX v6).

    Radians.  Sources: lighthouse-v1.md "Base-station calibration model"; the formula is the
    Crazyflie's (lighthouse_calibration.c) in the station frame of docs/design.md.
    """

    phase: np.ndarray = field(default_factory=lambda: np.zeros(2))
    tilt: np.ndarray = field(default_factory=lambda: np.zeros(2))
    curve: np.ndarray = field(default_factory=lambda: np.zeros(2))
    gibphase: np.ndarray = field(default_factory=lambda: np.zeros(2))
    gibmag: np.ndarray = field(default_factory=lambda: np.zeros(2))

    FIELDS = ("phase", "tilt", "curve", "gibphase", "gibmag")

    def is_zero(self) -> bool:
        return all(not np.any(getattr(self, f)) for f in self.FIELDS)

    def to_dict(self) -> dict:
        return {f: [float(v) for v in getattr(self, f)] for f in self.FIELDS}


def ideal_angles(p_station: np.ndarray) -> np.ndarray:
    """(..., 3) points in the station frame -> (..., 2) ideal [azimuth, elevation]."""
    x, y, z = p_station[..., 0], p_station[..., 1], p_station[..., 2]
    return np.stack([np.arctan2(y, x), np.arctan2(z, x)], axis=-1)


def _rotor_angle(x, y, z, k: int, cal: Calibration):
    """Measured angle of one rotor for the point (x, y, z) in that rotor's frame.

    measured = ax - (asin(z tan(tilt) / r) + phase - gibmag sin(ax + gibphase) + curve ay^2),
    ax = atan2(y, x), ay = atan2(z, x), r = sqrt(x^2 + y^2)  (lighthouse-v1.md, Crazyflie form).
    """
    ax = np.arctan2(y, x)
    ay = np.arctan2(z, x)
    r = np.hypot(x, y)
    tilt_term = np.arcsin(np.clip(z * np.tan(cal.tilt[k]) / r, -1.0, 1.0))
    return ax - (tilt_term + cal.phase[k] - cal.gibmag[k] * np.sin(ax + cal.gibphase[k])
                 + cal.curve[k] * ay * ay)


def measured_angles(p_station: np.ndarray, cal: Calibration | None) -> np.ndarray:
    """(..., 3) points in the station frame -> (..., 2) angles as the station's sweeps give them.

    The vertical rotor applies the same formula to (x, z, -y) (Crazyflie).
    """
    if cal is None or cal.is_zero():
        return ideal_angles(p_station)
    x, y, z = p_station[..., 0], p_station[..., 1], p_station[..., 2]
    return np.stack([_rotor_angle(x, y, z, 0, cal), _rotor_angle(x, z, -y, 1, cal)], axis=-1)


@dataclass
class StationPose:
    position: np.ndarray  # (3,) world
    rotation: Rotation    # world_from_station

    def to_station(self, p_world: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> station frame."""
        m = self.rotation.as_matrix()
        return (np.asarray(p_world) - self.position) @ m

    def to_dict(self) -> dict:
        return {"position": [float(v) for v in self.position],
                "quat_wxyz": [float(v) for v in rotation_to_quat_wxyz(self.rotation)]}
