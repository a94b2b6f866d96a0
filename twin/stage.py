"""The MuJoCo scene: node poses over time and occlusion rays from stations to photodiodes.

A Stage owns one MjModel/MjData and a *poser* that puts the model in its state at a time:
- JigPoser: one static pose of the jig's mocap node body (the paper's V.A jig);
- MotionPoser: any object with qpos(model, times) -> (n, nq) (twin/motion.py's Motion),
  e.g. a humanoid playing a motion; the stage runs mj_kinematics per sample;
- StaticPoser: the model as loaded.
The node frame is its MuJoCo body's frame.  Geom groups (scenes/*.xml): 0 floor,
1 structure and bodies, 2 node boards; rays test groups 0..2, any higher group is visual only.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from lighthouse.config import Rig
from lighthouse.geometry import rotation_to_quat_wxyz

from .mjcf import compile_mjcf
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
            compile_mjcf(mjcf)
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
        """Node poses, photodiodes and occlusion from every station at each time.

        Two passes over the times (docs/twin.md "Speed"): kinematics, then everything that
        needs no MuJoCo state vectorised over all times at once, then kinematics again with
        only the ray casts in the loop (mj_kinematics is a few microseconds; the per-sample
        numpy work it saves is several times that)."""
        times = np.asarray(times, float)
        eval_times = times[:1] if self.static else times
        node_pos, node_quat, node_mat = self._kinematics_pass(eval_times)
        R = node_mat[:, self.pd_node]                                   # (n, P, 3, 3)
        pd_world = node_pos[:, self.pd_node] + np.matmul(R, self.pd_local[None, :, :, None])[..., 0]
        pd_normal = np.matmul(R, self.pd_nlocal[None, :, :, None])[..., 0]
        occluded = self._ray_pass(eval_times, np.asarray(station_positions, float), pd_world)
        return Samples(times if not self.static else times[:1], node_pos, node_quat, pd_world,
                       pd_normal, occluded, self.static)

    def _kinematics_pass(self, eval_times):
        """Node body poses at every time: (n, k, 3), (n, k, 4) w-first, (n, k, 3, 3)."""
        m, d = self.model, self.data
        n, k = len(eval_times), len(self.body_ids)
        node_pos, node_quat, node_mat = np.zeros((n, k, 3)), np.zeros((n, k, 4)), np.zeros((n, k, 9))
        ids = self.body_ids
        for i in self.poser.apply(m, d, eval_times):
            node_pos[i], node_quat[i], node_mat[i] = d.xpos[ids], d.xquat[ids], d.xmat[ids]
        return node_pos, node_quat, node_mat.reshape(n, k, 3, 3)

    def _ray_pass(self, eval_times, origins, pd_world):
        """(n, S, P): a geom of the occluder groups lies on the segment from station s to
        photodiode p, short of it by stop_short_m.  The directions are computed for every
        time at once; the loop only sets the state and casts (one mj_multiRay per station)."""
        m, d = self.model, self.data
        n, P, S = len(eval_times), pd_world.shape[1], len(origins)
        vec = pd_world[:, None, :, :] - origins[None, :, None, :]      # (n, S, P, 3)
        length = np.sqrt(np.einsum("nspi,nspi->nsp", vec, vec))
        unit = np.ascontiguousarray(vec / length[..., None]).reshape(n, S, P * 3)
        cutoff = float(length.max() + 1.0) if length.size else 1.0
        gid, dist = np.zeros((n, S, P), np.int32), np.zeros((n, S, P))
        orig = [np.ascontiguousarray(o) for o in origins]
        group, ray = self.geomgroup, mujoco.mj_multiRay
        for i in self.poser.apply(m, d, eval_times):
            ui, gi, di = unit[i], gid[i], dist[i]
            for s in range(S):
                ray(m, d, orig[s], ui[s], group, 1, -1, gi[s], di[s], None, P, cutoff)
        return (gid >= 0) & (dist >= 0) & (dist < length - self.stop_short_m)
