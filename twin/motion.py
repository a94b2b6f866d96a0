"""Kinematic motions of the humanoid: keyframe files (scenes/motions/*.toml) and playback.

A motion is a list of keyframes, each holding the root (pelvis) position and orientation
and joint angles in degrees by MJCF joint name. Playback interpolates every channel with a
monotone cubic (PCHIP: C1, and never beyond its neighbouring keyframes, so a motion whose
keyframes respect the joint ranges stays within them). The root orientation is
interpolated as the angles (roll, pitch, heading), so a heading going 0 -> 360 deg turns
the body a full circle. The format is documented in scenes/motions/README.md.

    motion = load_motion("scenes/motions/gait_in_place.toml")
    model = load_model("scenes/humanoid.xml", motion)      # adds the motion's props
    qpos = motion.qpos(model, motion.sample_times(120.0))   # (n, nq)
    pos, quat = body_poses(model, mujoco.MjData(model), qpos, node_body_ids)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from lighthouse.config import Fields, read_document
from lighthouse.errors import InputError
from lighthouse.geometry import EULER_ORDER, rotation_to_quat_wxyz
from lighthouse.limits import RUN_SECONDS_MAX

from .mjcf import compile_mjcf

SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"
HUMANOID_XML = SCENES_DIR / "humanoid.xml"
MOTIONS_DIR = SCENES_DIR / "motions"


def resolve_motion(arg) -> Path:
    """A motion file, or the name of one in scenes/motions (gait_in_place, turn_360, ...)."""
    p = Path(arg)
    for cand in (p, MOTIONS_DIR / p, MOTIONS_DIR / f"{p}.toml"):
        if cand.is_file():
            return cand
    known = sorted(q.stem for q in MOTIONS_DIR.glob("*.toml"))
    raise InputError(arg, None, f"no such motion file (or name in scenes/motions: {known})")

_TOP_KEYS = {"description", "duration_s", "loop", "period_s", "root_velocity_mps", "keyframe", "prop"}
_KEYFRAME_KEYS = {"time_s", "root_pos_m", "heading_deg", "pitch_deg", "roll_deg", "joints_deg"}
_PROP_KEYS = {"name", "type", "pos_m", "size_m", "euler_deg", "rgba"}
_PROP_TYPES = {"box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
               "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
               "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID}
PROP_GEOM_GROUP = 1  # props occlude like the body does
_POSITIVE = 1e-9    # durations and periods must be > 0


@dataclass(frozen=True, eq=False)  # holds arrays: compare by identity
class Prop:
    """A static scene object a motion needs (a chair): one geom, world frame, half-sizes."""
    name: str
    type: str
    pos: np.ndarray
    size: np.ndarray
    euler_deg: np.ndarray  # extrinsic x, y, z (the project's pose convention)
    rgba: np.ndarray


@dataclass(frozen=True, eq=False)  # holds arrays: compare by identity
class Motion:
    path: Path
    description: str
    duration_s: float
    loop: bool
    period_s: float | None
    root_velocity: np.ndarray           # (3,) m/s, world frame, added as velocity * min(t, duration_s)
    times: np.ndarray                   # (K,) keyframe times, s
    root_pos: np.ndarray                # (K, 3) m; NaN rows: the model's standing root position
    root_euler_deg: np.ndarray          # (K, 3) roll, pitch, heading
    joints_deg: dict[str, np.ndarray]   # name -> (K,) for a hinge or (K, 3) for a ball joint
    props: tuple[Prop, ...] = field(default=())

    @property
    def name(self) -> str:
        return self.path.stem

    def sample_times(self, rate_hz: float) -> np.ndarray:
        """Sample times 0, 1/rate, ... up to (not including) duration_s."""
        return np.arange(int(round(self.duration_s * rate_hz))) / rate_hz

    def check(self, model: mujoco.MjModel) -> None:
        """Raises InputError unless every joint exists, has the right arity and stays in range."""
        for name, deg in self.joints_deg.items():
            where = f"joints_deg.{name}"
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                raise InputError(self.path, where, f"no joint named {name!r} in the model")
            jtype = model.jnt_type[jid]
            lo, hi = np.degrees(model.jnt_range[jid])
            limited = bool(model.jnt_limited[jid])
            if jtype == mujoco.mjtJoint.mjJNT_HINGE:
                if deg.ndim != 1:
                    raise InputError(self.path, where, "a hinge joint takes one angle")
                bad = np.flatnonzero((deg < lo - 1e-9) | (deg > hi + 1e-9)) if limited else []
                if len(bad):
                    raise InputError(self.path, f"keyframe[{bad[0]}].{where}",
                                     f"{deg[bad[0]]:g} deg is outside the range [{lo:g}, {hi:g}]")
            elif jtype == mujoco.mjtJoint.mjJNT_BALL:
                if deg.ndim != 2:
                    raise InputError(self.path, where, "a ball joint takes three angles [x, y, z]")
                swing = np.degrees(Rotation.from_euler(EULER_ORDER, deg, degrees=True).magnitude())
                bad = np.flatnonzero(swing > hi + 1e-9) if limited else []
                if len(bad):
                    raise InputError(self.path, f"keyframe[{bad[0]}].{where}",
                                     f"rotates {swing[bad[0]]:.1f} deg, beyond the range {hi:g}")
            else:
                raise InputError(self.path, where, "only hinge and ball joints can be keyframed")

    def qpos(self, model: mujoco.MjModel, times) -> np.ndarray:
        """The model's qpos at each time, shape (n, nq)."""
        self.check(model)
        t = np.asarray(times, dtype=float).reshape(-1)
        root_adr = _root_qpos_adr(model, self.path)
        root_pos = np.where(np.isnan(self.root_pos), model.qpos0[root_adr:root_adr + 3], self.root_pos)

        names = list(self.joints_deg)
        channels = [root_pos, self.root_euler_deg] + [self.joints_deg[n].reshape(len(self.times), -1) for n in names]
        values = self._interpolate(np.hstack(channels), t)  # (n, C)

        qpos = np.tile(model.qpos0, (len(t), 1))
        # the drift stops at duration_s: a longer run goes on in place where the motion ended
        # (a looped walk does not leave the room)
        qpos[:, root_adr:root_adr + 3] = values[:, 0:3] + np.outer(np.minimum(t, self.duration_s),
                                                                    self.root_velocity)
        qpos[:, root_adr + 3:root_adr + 7] = euler_deg_to_quat_wxyz(values[:, 3:6])

        col = 6
        hinge_cols, hinge_adrs = [], []
        for n in names:
            jid = model.joint(n).id
            adr = model.jnt_qposadr[jid]
            if model.jnt_type[jid] == mujoco.mjtJoint.mjJNT_HINGE:
                hinge_cols.append(col)
                hinge_adrs.append(adr)
                col += 1
            else:
                qpos[:, adr:adr + 4] = euler_deg_to_quat_wxyz(values[:, col:col + 3])
                col += 3
        qpos[:, hinge_adrs] = np.radians(values[:, hinge_cols])
        return qpos

    def _interpolate(self, values: np.ndarray, t: np.ndarray) -> np.ndarray:
        if len(self.times) == 1:
            return np.repeat(values, len(t), axis=0)
        if self.loop:
            p = self.period_s
            knots = np.concatenate([self.times - p, self.times, self.times + p])
            spline = PchipInterpolator(knots, np.vstack([values, values, values]), axis=0)
            return spline(np.mod(t, p))
        spline = PchipInterpolator(self.times, values, axis=0)
        return spline(np.clip(t, self.times[0], self.times[-1]))


def euler_deg_to_quat_wxyz(euler_deg: np.ndarray) -> np.ndarray:
    """(n, 3) extrinsic x, y, z angles in degrees -> (n, 4) w-first unit quaternions."""
    euler = np.asarray(euler_deg, dtype=float).reshape(-1, 3)
    return rotation_to_quat_wxyz(Rotation.from_euler(EULER_ORDER, euler, degrees=True))


def body_poses(model: mujoco.MjModel, data: mujoco.MjData, qpos_rows, body_ids):
    """World positions (n, k, 3) and w-first quaternions (n, k, 4) of the given bodies
    (ids or names) for each qpos row, by forward kinematics (mj_kinematics)."""
    rows = np.atleast_2d(np.asarray(qpos_rows, dtype=float))
    ids = np.array([model.body(b).id if isinstance(b, str) else int(b) for b in body_ids], dtype=int)
    pos = np.empty((len(rows), len(ids), 3))
    quat = np.empty((len(rows), len(ids), 4))
    for i, row in enumerate(rows):
        data.qpos[:] = row
        mujoco.mj_kinematics(model, data)
        pos[i] = data.xpos[ids]
        quat[i] = data.xquat[ids]
    return pos, quat


def load_model(xml_path: str | Path = HUMANOID_XML, motion: Motion | None = None) -> mujoco.MjModel:
    """The MJCF model with the motion's props (if any) added to the world body.

    Raises InputError for an MJCF that does not compile (twin.mjcf)."""
    if motion is None or not motion.props:
        return compile_mjcf(xml_path)

    def add_props(spec):
        for prop in motion.props:
            geom = spec.worldbody.add_geom()
            geom.name = f"prop_{prop.name}"
            geom.type = _PROP_TYPES[prop.type]
            geom.size = np.pad(prop.size, (0, 3 - len(prop.size)))
            geom.pos = prop.pos
            geom.quat = euler_deg_to_quat_wxyz(prop.euler_deg[None])[0]
            geom.rgba = prop.rgba
            geom.group = PROP_GEOM_GROUP
            geom.contype = geom.conaffinity = 0
    return compile_mjcf(xml_path, add_props)


def load_motion(path: str | Path) -> Motion:
    """Reads and validates a motion file (lighthouse.config's field checks); raises
    InputError naming the bad field."""
    path = Path(path)
    f = Fields(read_document(path), path, "").only(_TOP_KEYS)
    duration = f.number("duration_s", min=_POSITIVE, max=RUN_SECONDS_MAX)  # limits.py
    loop = f.boolean("loop", False)
    period = None
    if loop:
        period = f.number("period_s", min=_POSITIVE)
    elif f.has("period_s"):
        raise f.error("period_s", "only a looping motion (loop = true) has a period")
    velocity = f.vector("root_velocity_mps", 3, [0.0, 0.0, 0.0])
    description = f.get("description", "")
    if not isinstance(description, str):
        raise f.error("description", "must be a string")

    if not isinstance(f.get("keyframe"), list) or not f.get("keyframe"):
        raise f.error("keyframe", "at least one [[keyframe]] table is required")
    frames = f.tables("keyframe")
    times = np.empty(len(frames))
    root_pos = np.full((len(frames), 3), np.nan)
    euler = np.zeros((len(frames), 3))
    joint_values: dict[str, list] = {}
    for i, frame in enumerate(frames):
        frame.only(_KEYFRAME_KEYS)
        times[i] = frame.number("time_s")
        if frame.has("root_pos_m"):
            root_pos[i] = frame.vector("root_pos_m", 3)
        for k, key in enumerate(("roll_deg", "pitch_deg", "heading_deg")):
            euler[i, k] = frame.number(key, 0.0)
        joints = frame.table("joints_deg", {})
        for name, value in joints.t.items():
            value = joints.vector(name, 3) if isinstance(value, list) else joints.number(name)
            joint_values.setdefault(name, [None] * len(frames))[i] = value

    if times[0] < 0 or np.any(np.diff(times) <= 0):
        raise InputError(path, "keyframe.time_s", "times must be >= 0 and strictly increasing")
    if loop and times[-1] >= period:
        raise InputError(path, "keyframe.time_s", f"a looping motion's keyframes lie in [0, period_s = {period:g})")
    if not loop and times[-1] > duration:
        raise InputError(path, "keyframe.time_s", f"the last keyframe is after duration_s = {duration:g}")
    if np.isnan(root_pos).any(axis=1).any() and not np.isnan(root_pos).all():
        missing = int(np.flatnonzero(np.isnan(root_pos[:, 0]))[0])
        raise InputError(path, f"keyframe[{missing}].root_pos_m",
                         "give root_pos_m in every keyframe or in none (then the model's standing position)")

    joints_deg = {}
    for name, per_frame in joint_values.items():
        shapes = {np.shape(v) for v in per_frame if v is not None}
        if len(shapes) > 1:
            raise InputError(path, f"joints_deg.{name}", "mixes single angles and [x, y, z] triples")
        zero = np.zeros(shapes.pop())
        joints_deg[name] = np.array([zero if v is None else v for v in per_frame], dtype=float)

    if f.has("prop") and not isinstance(f.get("prop"), list):
        raise f.error("prop", "must be an array of tables ([[prop]])")
    props = tuple(_prop(p) for p in f.tables("prop")) if f.get("prop") else ()
    return Motion(path=path, description=description, duration_s=duration, loop=loop, period_s=period,
                  root_velocity=velocity, times=times, root_pos=root_pos, root_euler_deg=euler,
                  joints_deg=joints_deg, props=props)


def _root_qpos_adr(model: mujoco.MjModel, path: Path) -> int:
    free = np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
    if len(free) != 1:
        raise InputError(path, None, f"the model needs exactly one free (root) joint, it has {len(free)}")
    return int(model.jnt_qposadr[free[0]])


def _prop(p: Fields) -> Prop:
    p.only(_PROP_KEYS)
    name = p.string("name")
    kind = p.get("type", "box")
    if kind not in _PROP_TYPES:
        raise p.error("type", f"must be one of {sorted(_PROP_TYPES)}")
    size = p.require("size_m")
    if not isinstance(size, list) or not 1 <= len(size) <= 3:
        raise p.error("size_m", "must be a list of 1 to 3 half-sizes in metres")
    size = p.vector("size_m", len(size))
    if np.any(size <= 0):
        raise p.error("size_m", "half-sizes must be positive")
    return Prop(name=name, type=kind, pos=p.vector("pos_m", 3), size=size,
                euler_deg=p.vector("euler_deg", 3, [0, 0, 0]),
                rgba=p.vector("rgba", 4, [0.45, 0.3, 0.2, 1.0]))
