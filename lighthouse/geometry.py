"""Frames, rotations and the base station's angle model, shared by the twin and the estimator.

Conventions (docs/design.md): world z up; quaternions w-first in files, MuJoCo and USD;
station frame x forward, y left, z up; rotor 0 (horizontal) measures atan2(y, x), rotor 1
(vertical) atan2(z, x).  Rotations are 3x3 arrays here (lighthouse/rotations.py converts
them); the scipy Rotation objects other floors compose with are built here, importing scipy
only then (it is a third of a second of start-up: lighthouse/rotations.py), and the
conversions between w-first and scipy's x-first quaternions live here and nowhere else.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .rotations import matrix_to_quat, quat_to_matrix, wrap_angle  # noqa: F401  (wrap_angle: here too)

# One rotor turn takes 1/60 s; each slot is half a turn (lighthouse-v1.md, "Timing").
ROTOR_HZ = 60.0
ROTOR_PERIOD_S = 1.0 / ROTOR_HZ
SLOT_S = ROTOR_PERIOD_S / 2.0
# Flash spacing of the stations in one slot: 20,000 ticks at 48 MHz (libsurvive).
FLASH_SPACING_S = 20000 / 48e6
EULER_ORDER = "xyz"  # extrinsic X, then Y, then Z: R = Rz(gamma) Ry(beta) Rx(alpha)


def quat_wxyz_to_xyzw(q) -> np.ndarray:
    """w-first -> x-first (scipy, rerun)."""
    return np.asarray(q, dtype=float)[..., [1, 2, 3, 0]]


def quat_wxyz_to_rotation(q) -> "Rotation":
    """w-first quaternion(s) -> a scipy Rotation (for the floors that compose with it)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_quat(quat_wxyz_to_xyzw(q))


def rotation_to_quat_wxyz(r: "Rotation") -> np.ndarray:
    """w-first, with w >= 0 so that equal rotations compare equal."""
    q = r.as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


def euler_to_rotation(alpha, beta, gamma) -> "Rotation":
    from scipy.spatial.transform import Rotation
    return Rotation.from_euler(EULER_ORDER, np.stack([alpha, beta, gamma], axis=-1))


def rotation_to_euler(r: "Rotation") -> np.ndarray:
    """(alpha, beta, gamma) in radians, the paper's orientation.

    At beta = +-90 deg (a board standing upright, as on the body) alpha and gamma are not
    separable: scipy then sets gamma to 0 and warns; the warning is silenced here because
    reports that meet it also give the rotation error about the board's own axes."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        return r.as_euler(EULER_ORDER)


def look_at_rotation(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Station orientation (3x3 world_from_station) whose x axis (boresight) points at target,
    z as close to up."""
    x = np.asarray(target, float) - np.asarray(position, float)
    x /= np.linalg.norm(x)
    y = np.cross(np.asarray(up, float), x)
    if np.linalg.norm(y) < 1e-9:
        raise ValueError("look_at: boresight is parallel to up")
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1)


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


# The sign of the curve term: the project's convention, measured = ... + CURVE_SIGN curve ay^2
# (ay: the *other* rotor's angle, atan2(z, x) for the horizontal rotor, atan2(-y, x) for the
# vertical).  The two published models have this same form and multiply the same angle once
# libsurvive's station frame (-z forward, y up) is mapped onto ours (LIBSURVIVE_TO_STATION):
# libsurvive (src/survive_reproject.c) adds the curve term, the Crazyflie
# (lighthouse_calibration.c) subtracts it; every other term agrees.  Valve never published the
# stations' model: Bitcraze's maintainers call both formulas approximations (crazyflie-firmware
# issue #1423), and both read the same OOTX numbers unchanged.  The evidence each way is
# circular: on the real headset capture at libsurvive's solved station poses (solved with "+")
# the median rms residual is 0.191 mrad with "+", 0.225 with none, 0.271 with "-"; with one
# station's pose refitted jointly with the headset's (lhtwin calibration --real-capture,
# experiments/calibration.curve_sign_with_a_free_station) it is 0.101 / 0.102 / 0.104 mrad:
# the capture cannot tell the signs apart (a near-static headset spans a few degrees of ay,
# over which curve ay^2 is a station offset and tilt).  The Crazyflie dataset's "-" preference
# comes from station poses its own "-" model solved.  "+" stays (libsurvive's, whose station
# poses the real capture carries); a station file whose values follow the Crazyflie's
# convention says so with `curve_sign = -1` in its calibration table (config.py).
CURVE_SIGN = 1.0


def _rotor_angle(x, y, z, k: int, cal: Calibration):
    """Measured angle of one rotor for the point (x, y, z) in that rotor's frame.

    measured = ax - (asin(z tan(tilt) / r) + phase - gibmag sin(ax + gibphase))
               + CURVE_SIGN curve ay^2,
    ax = atan2(y, x), ay = atan2(z, x), r = sqrt(x^2 + y^2)  (lighthouse-v1.md, Crazyflie form;
    the curve sign from the real capture, above).
    """
    ax = np.arctan2(y, x)
    ay = np.arctan2(z, x)
    r = np.hypot(x, y)
    tilt_term = np.arcsin(np.clip(z * np.tan(cal.tilt[k]) / r, -1.0, 1.0))
    return (ax - (tilt_term + cal.phase[k] - cal.gibmag[k] * np.sin(ax + cal.gibphase[k]))
            + CURVE_SIGN * cal.curve[k] * ay * ay)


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
    """A station's pose: position (3,) in the world and matrix (3, 3) world_from_station (a
    scipy Rotation given for it is converted); `rotation` is the same as a scipy Rotation."""
    position: np.ndarray  # (3,) world
    matrix: np.ndarray    # (3, 3) world_from_station

    def __post_init__(self):
        m = self.matrix
        self.matrix = np.array(m.as_matrix() if hasattr(m, "as_matrix") else m,
                               float).reshape(3, 3)

    @property
    def rotation(self) -> "Rotation":
        from scipy.spatial.transform import Rotation
        return Rotation.from_matrix(self.matrix)

    @property
    def quat_wxyz(self) -> np.ndarray:
        return matrix_to_quat(self.matrix)

    def to_station(self, p_world: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> station frame."""
        return (np.asarray(p_world) - self.position) @ self.matrix

    def to_dict(self) -> dict:
        return {"position": [float(v) for v in self.position],
                "quat_wxyz": [float(v) for v in self.quat_wxyz]}


# ---------------------------------------------------------------- derivatives of the angle model
def _rotor_angle_gradient(x, y, z, k: int, cal: Calibration):
    """d(_rotor_angle)/d(x, y, z) -> three arrays shaped like x (analytic; estimator/model.py).

    f = ax - asin(u) - phase + gibmag sin(ax + gibphase) + CURVE_SIGN curve ay^2,
    u = z tan(tilt) / r.
    Where the tilt term is clipped (|u| >= 1, never on a physical station) its slope is 0.
    """
    rxy2 = x * x + y * y
    rxz2 = x * x + z * z
    ax = np.arctan2(y, x)
    ay = np.arctan2(z, x)
    t = np.tan(cal.tilt[k])
    r = np.sqrt(rxy2)
    u = z * t / r
    inside = np.abs(u) < 1.0
    dasin = np.where(inside, 1.0 / np.sqrt(np.where(inside, 1.0 - u * u, 1.0)), 0.0)
    f_ax = 1.0 + cal.gibmag[k] * np.cos(ax + cal.gibphase[k])
    f_ay = 2.0 * CURVE_SIGN * cal.curve[k] * ay
    r3 = r * rxy2
    gx = f_ax * (-y / rxy2) + f_ay * (-z / rxz2) - dasin * (-z * t * x / r3)
    gy = f_ax * (x / rxy2) - dasin * (-z * t * y / r3)
    gz = f_ay * (x / rxz2) - dasin * (t / r)
    return gx, gy, gz


def measured_angles_jacobian(p_station: np.ndarray, cal: Calibration | None) -> np.ndarray:
    """(..., 3) station-frame points -> (..., 2, 3): d measured_angles / d p_station.

    Row 0 the horizontal rotor's angle, row 1 the vertical's; same model and same broadcasting
    as measured_angles (a Calibration whose fields are (2, S) arrays serves S stations at once).
    """
    x, y, z = p_station[..., 0], p_station[..., 1], p_station[..., 2]
    if cal is None or cal.is_zero():
        rxy2 = x * x + y * y
        rxz2 = x * x + z * z
        zero = np.zeros_like(x)
        row0 = np.stack([-y / rxy2, x / rxy2, zero], axis=-1)
        row1 = np.stack([-z / rxz2, zero, x / rxz2], axis=-1)
        return np.stack([row0, row1], axis=-2)
    row0 = np.stack(_rotor_angle_gradient(x, y, z, 0, cal), axis=-1)
    # vertical rotor: f(x, z, -y), so d/dx = f_a, d/dy = -f_c, d/dz = f_b
    ga, gb, gc = _rotor_angle_gradient(x, z, -y, 1, cal)
    row1 = np.stack([ga, -gc, gb], axis=-1)
    return np.stack([row0, row1], axis=-2)


def rotor_calibration(cal: Calibration) -> Calibration:
    """The same corrections arranged for measured_angles_and_jacobian: fields (2, ...) become
    (1, ..., 2), so that field[0] broadcasts over both rotors at once (rotor axis last)."""
    return Calibration(**{f: np.moveaxis(np.asarray(getattr(cal, f), float), 0, -1)[None]
                          for f in Calibration.FIELDS})


def measured_angles_and_jacobian(p_station: np.ndarray, rotor_cal: Calibration | None):
    """measured_angles and measured_angles_jacobian in one pass, both rotors in one array op.

    rotor_cal from rotor_calibration(cal) (None: the ideal model).  Returns (..., 2) angles and
    (..., 2, 3) derivatives; equal to the two functions above (tests/test_estimator.py).
    """
    if rotor_cal is None:
        return ideal_angles(p_station), measured_angles_jacobian(p_station, None)
    x, y, z = p_station[..., 0], p_station[..., 1], p_station[..., 2]
    # rotor 0 sees (x, y, z), rotor 1 the same formula on (x, z, -y)
    a = np.stack([x, x], axis=-1)
    b = np.stack([y, z], axis=-1)
    c = np.stack([z, -y], axis=-1)
    angles = _rotor_angle(a, b, c, 0, rotor_cal)
    ga, gb, gc = _rotor_angle_gradient(a, b, c, 0, rotor_cal)
    gy = np.stack([gb[..., 0], -gc[..., 1]], axis=-1)
    gz = np.stack([gc[..., 0], gb[..., 1]], axis=-1)
    return angles, np.stack([ga, gy, gz], axis=-1)


# ---------------------------------------------------------------- body frames of a node
def pose_in_frame(position, quat_wxyz, frame: dict, inverse: bool = False):
    """Poses of a node frame -> poses of one of its named body frames (config.Node.frames:
    {"position", "quat_wxyz"}, the frame in the node frame), or back with inverse=True.
    position (n, 3), quat_wxyz (n, 4) w-first -> the same shapes (w >= 0)."""
    p = np.asarray(position, float).reshape(-1, 3)
    r = quat_to_matrix(np.asarray(quat_wxyz, float).reshape(-1, 4))
    t = np.asarray(frame["position"], float)
    rf = quat_to_matrix(frame["quat_wxyz"])
    if not inverse:   # world_from_frame = world_from_node * node_from_frame
        return p + r @ t, matrix_to_quat(r @ rf)
    r_node = r @ rf.T   # world_from_node = world_from_frame * frame_from_node
    return p - r_node @ t, matrix_to_quat(r_node)
