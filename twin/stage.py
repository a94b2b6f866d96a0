"""The MuJoCo scene: node poses over time and occlusion rays from stations to photodiodes.

A Stage owns one MjModel/MjData and a *poser* that puts the model in its state at a time:
- JigPoser: one static pose of the jig's mocap node body (the paper's V.A jig);
- MotionPoser: any object with qpos(model, times) -> (n, nq) (twin/motion.py's Motion),
  e.g. a humanoid playing a motion; the stage runs mj_kinematics per sample;
- StaticPoser: the model as loaded.
The node frame is its MuJoCo body's frame.  Geom groups (scenes/*.xml): 0 floor,
1 structure and bodies, 2 node boards, 3 station housings (visual only): rays test 0..2.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from lhtwin.config import Rig
from lhtwin.geometry import rotation_to_quat_wxyz

from .world import Pose

OCCLUDER_GROUPS = (0, 1, 2)
# A ray stops this far short of its photodiode, so the photodiode's own board never counts
# as an occluder; nothing else is excluded.  5 mm covers a photodiode up to 1 mm inside its
# board's box (humanoid.xml's node boxes are centred on the node frame, 1.5 mm half-thick,
# the photodiodes 0.5 mm above it: the ray runs up to 1 mm / cos 65 deg = 2.4 mm in the box).
RAY_STOP_SHORT_M = 5e-3


class StaticPoser:
    static = True

    def apply(self, model, data, times):  # -> iterator over times, state set for each
        mujoco.mj_kinematics(model, data)
        yield 0


class JigPoser:
    """Puts the jig node's mocap body at one pose for the whole run."""
    static = True

    def __init__(self, body: str, pose: Pose):
        self.body, self.pose = body, pose

    def apply(self, model, data, times):
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.body)
        if bid < 0 or model.body_mocapid[bid] < 0:
            raise ValueError(f"jig node body {self.body!r} is not a mocap body of the model")
        k = model.body_mocapid[bid]
        data.mocap_pos[k] = self.pose.position
        data.mocap_quat[k] = rotation_to_quat_wxyz(self.pose.rotation)
        mujoco.mj_kinematics(model, data)
        yield 0


class MotionPoser:
    """Plays a motion: motion.qpos(model, times) gives the generalised coordinates."""
    static = False

    def __init__(self, motion):
        self.motion = motion

    def apply(self, model, data, times):
        qpos = np.asarray(self.motion.qpos(model, np.asarray(times, float)), dtype=float)
        if qpos.shape != (len(times), model.nq):
            raise ValueError(f"motion.qpos gave {qpos.shape}, expected {(len(times), model.nq)}")
        for i in range(len(times)):
            data.qpos[:] = qpos[i]
            mujoco.mj_kinematics(model, data)
            yield i


@dataclass
class Samples:
    """The scene at sample times (for a static stage: one sample, valid at every time)."""
    times: np.ndarray       # (n,)
    node_pos: np.ndarray    # (n, k, 3) world position of each node frame
    node_quat: np.ndarray   # (n, k, 4) w-first
    pd_world: np.ndarray    # (n, P, 3) every photodiode, rig order (nodes, then photodiodes)
    pd_normal: np.ndarray   # (n, P, 3) world unit normals
    occluded: np.ndarray    # (n, S, P) bool: the ray from station s to photodiode p is blocked
    static: bool


class Stage:
    def __init__(self, mjcf: str | Path | mujoco.MjModel, rig: Rig, poser=None,
                 occluder_groups=OCCLUDER_GROUPS, stop_short_m: float = RAY_STOP_SHORT_M):
        self.stop_short_m = stop_short_m
        self.model = mjcf if isinstance(mjcf, mujoco.MjModel) else \
            mujoco.MjModel.from_xml_path(str(mjcf))
        self.data = mujoco.MjData(self.model)
        self.rig = rig
        self.poser = poser or StaticPoser()
        self.geomgroup = np.array([1 if g in occluder_groups else 0 for g in range(6)], np.uint8)
        self.body_ids = []
        for n in rig.nodes:
            name = n.body or n.name
            bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
            if bid < 0:
                raise ValueError(f"node {n.name!r}: no body {name!r} in the MuJoCo model")
            self.body_ids.append(bid)
        self.node_names = [n.name for n in rig.nodes]
        # photodiodes flattened in rig order
        self.pd_node = np.concatenate([[i] * len(n.photodiodes) for i, n in enumerate(rig.nodes)])
        self.pd_local = np.concatenate([n.positions for n in rig.nodes])
        self.pd_nlocal = np.concatenate([n.normals for n in rig.nodes])

    @property
    def static(self) -> bool:
        return self.poser.static

    def sample(self, times: np.ndarray, station_positions: np.ndarray) -> Samples:
        """Node poses, photodiodes and occlusion from every station at each time."""
        m, d = self.model, self.data
        times = np.asarray(times, float)
        eval_times = times[:1] if self.static else times
        n, k, P, S = len(eval_times), len(self.body_ids), len(self.pd_local), len(station_positions)
        node_pos, node_quat = np.zeros((n, k, 3)), np.zeros((n, k, 4))
        pd_world, pd_normal = np.zeros((n, P, 3)), np.zeros((n, P, 3))
        occluded = np.zeros((n, S, P), bool)
        gid, dist = np.zeros((S, P), np.int32), np.zeros((S, P))
        origins = [np.ascontiguousarray(o, dtype=float) for o in station_positions]
        for i in self.poser.apply(m, d, eval_times):
            xpos = d.xpos[self.body_ids]
            xmat = d.xmat[self.body_ids].reshape(k, 3, 3)
            node_pos[i], node_quat[i] = xpos, d.xquat[self.body_ids]
            R = xmat[self.pd_node]
            pd_world[i] = xpos[self.pd_node] + np.einsum("pij,pj->pi", R, self.pd_local)
            pd_normal[i] = np.einsum("pij,pj->pi", R, self.pd_nlocal)
            occluded[i] = self._blocked(origins, pd_world[i], gid, dist)
        return Samples(times if not self.static else times[:1], node_pos, node_quat, pd_world,
                       pd_normal, occluded, self.static)

    def _blocked(self, origins, targets, gid, dist) -> np.ndarray:
        """(S, P): a geom lies on the segment from station s to photodiode p (short of it)."""
        vec = targets[None, :, :] - np.array(origins)[:, None, :]
        length = np.sqrt(np.einsum("spi,spi->sp", vec, vec))
        unit = vec / length[..., None]
        cutoff = float(length.max() + 1.0)
        P = targets.shape[0]
        for s, o in enumerate(origins):
            mujoco.mj_multiRay(self.model, self.data, o, unit[s].ravel(), self.geomgroup, 1, -1,
                               gid[s], dist[s], None, P, cutoff)
        return (gid >= 0) & (dist >= 0) & (dist < length - self.stop_short_m)
