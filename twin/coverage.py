"""Which photodiodes many candidate station layouts reach on a moving body, cheaply.

The placement search (experiments/placement) asks twin.visibility's question for thousands
of layouts: the body's motion does not depend on the layout, so it is sampled once
(`body_samples`: photodiode world positions and normals, node poses, the MuJoCo state per
sample), and per candidate only the optics and the occlusion rays are evaluated
(`LayoutCaster.reach`).  The rules are twin/optics.py's and twin/simulate.py's sweep_reach:
a photodiode is reached by rotor r of station s at a sample when it is inside its acceptance
cone, in front of the station, the fan's angle lies in the station's laser-on phase
(fov_phase_deg) and the segment from the station to the photodiode, stopped
RAY_STOP_SHORT_M short of it, meets no occluder geom.  Differences to a twin run, by design:
one body state per sample for both rotors (the twin uses the state nearer each slot's own
crossing), the layout's nominal poses (no drawn station or photodiode errors).

The rays are cast from the photodiode towards every candidate station (one mj_multiRay per
sample and photodiode for the whole batch of layouts), which is the same segment as the
twin's station-to-photodiode ray; the rare ray whose first hit lies within the stop-short
distance of its photodiode is recast from that distance, as the twin's segment starts there.
Every ray's answer is independent of the others in the batch, and all floating-point work on
a layout is done with that layout's arrays alone, so a layout's result does not depend on
the batch it came in (a seeded search is the same serially and on N workers).
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from lighthouse.config import Optics, Rig, Station
from lighthouse.geometry import measured_angles, quat_wxyz_to_rotation

from .stage import OCCLUDER_GROUPS, RAY_STOP_SHORT_M, MotionPoser, Stage


@dataclass
class BodySamples:
    """The body at the sample times of one motion (rig order for photodiodes)."""
    motion: str
    times: np.ndarray          # (n,) s
    qpos: np.ndarray           # (n, nq) MuJoCo state at each sample
    node_pos: np.ndarray       # (n, k, 3)
    node_quat: np.ndarray      # (n, k, 4) w-first
    node_rot: np.ndarray       # (n, k, 3, 3) world_from_node
    pd_world: np.ndarray       # (n, P, 3)
    pd_normal: np.ndarray      # (n, P, 3)
    pd_node: np.ndarray        # (P,) node index of each photodiode


def body_samples(model: mujoco.MjModel, rig: Rig, motion, times) -> BodySamples:
    """Kinematics of `motion` (a twin.motion.Motion) on `model` carrying `rig` at `times`."""
    times = np.asarray(times, float)
    stage = Stage(model, rig, MotionPoser(motion))
    smp = stage.sample(times, np.zeros((0, 3)))
    node_rot = quat_wxyz_to_rotation(smp.node_quat.reshape(-1, 4)).as_matrix()
    qpos = np.asarray(motion.qpos(model, times), float)
    return BodySamples(str(getattr(motion, "name", motion)), times, qpos, smp.node_pos,
                       smp.node_quat, node_rot.reshape(smp.node_quat.shape[:2] + (3, 3)),
                       smp.pd_world, smp.pd_normal,
                       stage.pd_node.astype(int))


class LayoutCaster:
    """Occlusion rays of one MuJoCo model for batches of layouts over BodySamples."""

    def __init__(self, model: mujoco.MjModel, optics: Optics,
                 occluder_groups=OCCLUDER_GROUPS, stop_short_m: float = RAY_STOP_SHORT_M):
        self.model = model
        self.data = mujoco.MjData(model)
        self.optics = optics
        self.stop = float(stop_short_m)
        self.group = np.array([1 if g in occluder_groups else 0 for g in range(6)], np.uint8)
        self.cos_cone = float(np.cos(np.radians(optics.acceptance_half_angle_deg)))

    def candidates(self, smp: BodySamples, stations: list[Station]):
        """For one layout: (unit (n, S, P, 3) photodiode -> station, length (n, S, P),
        optics (n, S, 2, P) bool: cone, front and laser-on phase per rotor)."""
        st_pos = np.array([s.pose.position for s in stations], float)          # (S, 3)
        st_rot = np.array([s.pose.rotation.as_matrix() for s in stations])    # (S, 3, 3)
        v = st_pos[None, :, None, :] - smp.pd_world[:, None, :, :]             # (n, S, P, 3)
        length = np.sqrt(np.einsum("nspi,nspi->nsp", v, v))
        unit = v / length[..., None]
        cos_inc = np.einsum("nspi,npi->nsp", unit, smp.pd_normal)
        front = -np.einsum("nspi,si->nsp", v, st_rot[:, :, 0]) > 0.0
        ok = (cos_inc >= self.cos_cone) & front
        out = np.zeros(ok.shape[:2] + (2,) + ok.shape[2:], bool)
        for s, st in enumerate(stations):
            ang = measured_angles(st.pose.to_station(smp.pd_world), st.calibration)  # (n, P, 2)
            phase = np.degrees(ang + np.pi / 2)
            lo, hi = st.fov_phase_deg
            out[:, s] = ok[:, s, None, :] & np.moveaxis((phase >= lo) & (phase <= hi), -1, 1)
        return unit, length, out

    def reach(self, smp: BodySamples, layouts: list[list[Station]]) -> list[np.ndarray]:
        """Per layout, (n, S, 2, P) bool: rotor r of station s reaches photodiode p."""
        cands = [self.candidates(smp, st) for st in layouts]
        n, P = smp.pd_world.shape[:2]
        L, S = len(cands), len(layouts[0]) if layouts else 0
        # every ray needed, grouped by (sample, photodiode): one mj_multiRay per group
        need = np.stack([c[2].any(axis=2) for c in cands], axis=0)        # (L, n, S, P)
        i, p, l, s = np.nonzero(need.transpose(1, 3, 0, 2))               # sorted by (i, p)
        r = len(i)
        dirs = np.empty((r, 3))
        seg = np.empty(r)
        for k, c in enumerate(cands):                                      # gather per layout
            sel = l == k
            dirs[sel] = c[0][i[sel], s[sel], p[sel]]
            seg[sel] = c[1][i[sel], s[sel], p[sel]]
        gid, dist = np.full(r, -1, np.int32), np.full(r, -1.0)
        group_start = np.flatnonzero(np.r_[True, (i[1:] != i[:-1]) | (p[1:] != p[:-1])]) \
            if r else np.zeros(0, int)
        group_end = np.r_[group_start[1:], r]
        m, d, grp = self.model, self.data, self.group
        cutoff = float(seg.max() + 1.0) if r else 1.0
        flat = dirs.reshape(-1)
        current = -1
        for a, b in zip(group_start, group_end):
            if i[a] != current:
                current = i[a]
                d.qpos[:] = smp.qpos[current]
                mujoco.mj_kinematics(m, d)
            org = smp.pd_world[current, p[a]]
            mujoco.mj_multiRay(m, d, org, flat[3 * a:3 * b], grp, 1, -1, gid[a:b], dist[a:b],
                               None, int(b - a), cutoff)
        hit = (gid >= 0) & (dist >= 0) & (dist < seg)
        # a first hit inside the stop-short distance does not count: look beyond it
        for k in np.flatnonzero(hit & (dist < self.stop)):
            if i[k] != current:
                current = i[k]
                d.qpos[:] = smp.qpos[current]
                mujoco.mj_kinematics(m, d)
            o = smp.pd_world[i[k], p[k]] + self.stop * dirs[k]
            g1 = np.zeros(1, np.int32)
            dk = mujoco.mj_ray(m, d, o, dirs[k].copy(), grp, 1, -1, g1)
            hit[k] = g1[0] >= 0 and 0 <= dk < seg[k] - self.stop
        blocked = np.zeros((L, n, S, P), bool)
        blocked[l[hit], i[hit], s[hit], p[hit]] = True
        return [c[2] & ~blocked[k][:, :, None, :] for k, c in enumerate(cands)]
