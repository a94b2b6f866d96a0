"""What a run shows: body motion, stations, true and estimated node poses, visible sweeps.

One plain container that the twin and the experiments fill and that the rerun (.rrd) and
USD writers read, so that both viewers show the same run.  Quaternions are w-first.

Builders:
- animation_from_sim(sim, scene, motion=None, estimates=None): a twin.SimResult; the rays are
  the sweep pulses of its pulse truth (each from its station to the photodiode at the true
  fan crossing);
- animation_from_visibility(vis, scene, motion=None): a twin.visibility.Visibility (no
  pulses: the occlusion study), rays where a sweep reached a photodiode;
- body poses per sample come from the scene's MuJoCo model put in the twin's state (the
  motion's qpos, or the jig node at its true pose) by twin.stage's posers, at `rate_hz`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lighthouse.geometry import SLOT_S

DEFAULT_RATE_HZ = 60.0   # body samples for viewing (the twin samples at 120 Hz)


@dataclass
class NodeTrack:
    t_s: np.ndarray        # (n,)
    position: np.ndarray   # (n, 3), NaN rows where no pose
    quat_wxyz: np.ndarray  # (n, 4)


@dataclass
class Animation:
    model: object                   # mujoco.MjModel: geoms to draw
    t_s: np.ndarray                 # (n,) times of the body samples
    body_pos: np.ndarray            # (n, nbody, 3) world
    body_quat: np.ndarray           # (n, nbody, 4) world, w-first
    stations: list                  # config.Station (true poses)
    nodes_true: dict[str, NodeTrack] = field(default_factory=dict)
    nodes_est: dict[str, NodeTrack] = field(default_factory=dict)
    # visible sweeps: per slot time, the station's position in `stations` and the
    # photodiode points its fan reached
    rays: list[tuple[float, int, np.ndarray]] = field(default_factory=list)
    node_size: tuple[float, float, float] = (0.05, 0.05, 0.003)
    # every slot start of the run (the rays of a station are cleared in the slots where it
    # reaches nothing); None: the ray times
    slot_times: np.ndarray | None = None
    # extra scalar time series, name -> (t (m,), values (m,)), e.g. occlusion/<node>/<station>
    series: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def errors(self, node: str):
        """(t, position error in mm, orientation error in deg) of a node's estimates."""
        from scipy.spatial.transform import Slerp

        from lighthouse.geometry import quat_wxyz_to_rotation

        est, tru = self.nodes_est[node], self.nodes_true[node]
        ok = np.all(np.isfinite(est.position), axis=1)
        t = est.t_s[ok]
        tq = np.clip(t, tru.t_s[0], tru.t_s[-1])
        p_true = np.stack([np.interp(tq, tru.t_s, tru.position[:, k]) for k in range(3)], 1)
        dpos = np.linalg.norm(est.position[ok] - p_true, axis=1) * 1e3
        if len(tru.t_s) > 1:
            r_true = Slerp(tru.t_s, quat_wxyz_to_rotation(tru.quat_wxyz))(tq)
        else:
            r_true = quat_wxyz_to_rotation(np.repeat(tru.quat_wxyz, len(t), axis=0))
        dang = np.degrees((quat_wxyz_to_rotation(est.quat_wxyz[ok]) * r_true.inv()).magnitude())
        return t, dpos, dang


# ------------------------------------------------------------------ body poses
def _resolve_motion(scene, motion):
    if motion is None and scene.motion is not None:
        from twin.motion import load_motion
        motion = load_motion(scene.motion)
    return motion


def body_trajectory(scene, times: np.ndarray, motion=None, node_truth=None):
    """(model, times, pos (n, nbody, 3), quat (n, nbody, 4)) of every MuJoCo body.

    A motion (given, else the scene's) is played at `times`; a jig scene puts the jig node's
    mocap body at node_truth's (true) pose; anything else is static (one sample)."""
    import mujoco

    from twin.mjcf import compile_mjcf
    from twin.stage import JigPoser, MotionPoser, StaticPoser
    from twin.world import Pose

    from lighthouse.geometry import quat_wxyz_to_rotation

    motion = _resolve_motion(scene, motion)
    if motion is not None:
        from twin.motion import Motion, load_model
        model = load_model(scene.mjcf, motion) if isinstance(motion, Motion) else \
            compile_mjcf(scene.mjcf)   # the twin's choice (simulate.py)
        poser = MotionPoser(motion)
    else:
        model = compile_mjcf(scene.mjcf)
        poser = StaticPoser()
        if scene.jig is not None and node_truth is not None:
            node = scene.rig.node(scene.jig.node)
            k = list(node_truth.names).index(node.name)
            pose = Pose(np.asarray(node_truth.positions[0, k], float),
                        quat_wxyz_to_rotation(node_truth.quats[0, k]))
            poser = JigPoser(node.body or node.name, pose)
    times = np.asarray(times, float)
    if poser.static:
        times = times[:1]
    data = mujoco.MjData(model)
    pos = np.zeros((len(times), model.nbody, 3))
    quat = np.zeros((len(times), model.nbody, 4))
    for i in poser.apply(model, data, times):
        pos[i], quat[i] = data.xpos, data.xquat
    return model, times, pos, quat


def _viewing_times(t0: float, t1: float, rate_hz: float) -> np.ndarray:
    n = max(1, int(np.floor((t1 - t0) * rate_hz + 1e-9)) + 1)
    return t0 + np.arange(n) / rate_hz


def _tracks_from_truth(node_truth) -> dict[str, NodeTrack]:
    return {name: NodeTrack(np.asarray(node_truth.times, float),
                            np.asarray(node_truth.positions[:, k], float),
                            np.asarray(node_truth.quats[:, k], float))
            for k, name in enumerate(node_truth.names)}


def tracks_from_poses(poses) -> dict[str, NodeTrack]:
    """A PoseTable (lighthouse.formats) -> estimated tracks; rows not "ok" become NaN."""
    out = {}
    for node in dict.fromkeys(poses.node):
        sel = poses.node == node
        pos = np.asarray(poses.position[sel], float).copy()
        pos[poses.status[sel] != "ok"] = np.nan
        out[str(node)] = NodeTrack(np.asarray(poses.t_s[sel], float), pos,
                                   np.asarray(poses.quat_wxyz[sel], float))
    return out


def _pd_world(node_truth, rig) -> np.ndarray:
    """(n, P, 3) every photodiode (rig order) at the node-truth samples."""
    from lighthouse.geometry import quat_wxyz_to_rotation

    n, k = node_truth.positions.shape[:2]
    R = quat_wxyz_to_rotation(node_truth.quats.reshape(-1, 4)).as_matrix().reshape(n, k, 3, 3)
    pts = []
    for j, nd in enumerate(rig.nodes):
        pts.append(node_truth.positions[:, j, None, :] + np.einsum("nij,pj->npi", R[:, j],
                                                                  nd.positions))
    return np.concatenate(pts, axis=1)


def _group_rays(t_slot: np.ndarray, st_pos_in_list: np.ndarray, points: np.ndarray):
    """Rays grouped per (slot, station): [(t, station, (m, 3) points)], time order."""
    if not len(t_slot):
        return []
    key = np.round(t_slot / SLOT_S).astype(np.int64) * 8 + st_pos_in_list
    order = np.argsort(key, kind="stable")
    key, t_slot, st_pos_in_list, points = key[order], t_slot[order], st_pos_in_list[order], \
        points[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], len(key)]
    return [(float(t_slot[a]), int(st_pos_in_list[a]), points[a:b]) for a, b in zip(starts, ends)]


def _slot_times(t0: float, seconds: float) -> np.ndarray:
    g0 = int(np.ceil(t0 / SLOT_S - 1e-9))
    g1 = int(np.ceil((t0 + seconds) / SLOT_S - 1e-9))
    return np.arange(g0, max(g0, g1)) * SLOT_S


def animation_from_sim(sim, scene, motion=None, *, estimates=None, rate_hz: float = DEFAULT_RATE_HZ,
                       rays: bool = True) -> Animation:
    """An Animation of a twin run: the body at rate_hz (the twin's stage kinematics), the
    true stations, the true node poses (every twin sample), the rays of the sweep pulses
    in the pulse truth, and the estimated poses if given (a PoseTable, or a dict
    node -> NodeTrack).  motion: the one the run played (default: the scene's)."""
    nt = sim.node_truth
    t0, t1 = sim.start_time_s, sim.start_time_s + sim.seconds
    model, times, pos, quat = body_trajectory(scene, _viewing_times(t0, t1, rate_hz), motion, nt)
    stations = sorted(sim.stations_true, key=lambda s: s.index)
    anim = Animation(model, times, pos, quat, stations, nodes_true=_tracks_from_truth(nt),
                     slot_times=_slot_times(t0, sim.seconds))
    if estimates is not None:
        anim.nodes_est = estimates if isinstance(estimates, dict) else tracks_from_poses(estimates)
    if rays:
        tr = np.asarray(sim.pulse_truth)
        sw = tr[tr["kind"] == 1]                                   # twin.pulses.K_SWEEP
        offsets = np.cumsum([0] + [len(n.photodiodes) for n in sim.rig_true.nodes])[:-1]
        p = offsets[sw["node"]] + sw["photodiode"]
        pd = _pd_world(nt, sim.rig_true)                           # (m, P, 3)
        t = sw["t_true"]
        if len(nt.times) > 1:   # the twin's own interpolation between slot samples
            i = np.clip(np.searchsorted(nt.times, t, side="right") - 1, 0, len(nt.times) - 2)
            u = np.clip((t - nt.times[i]) / (nt.times[i + 1] - nt.times[i]), 0.0, 1.0)[:, None]
            points = pd[i, p] + u * (pd[i + 1, p] - pd[i, p])
        else:
            points = pd[np.zeros(len(t), int), p]
        where = {s.index: k for k, s in enumerate(stations)}
        st = np.array([where[int(s)] for s in sw["station"]], int)
        t_slot = np.floor(t / SLOT_S + 1e-9) * SLOT_S
        anim.rays = _group_rays(t_slot, st, points)
    return anim


def animation_from_visibility(vis, scene, motion=None, *, rate_hz: float = DEFAULT_RATE_HZ,
                              rays: bool = True) -> Animation:
    """An Animation of a twin.visibility.Visibility (the occlusion study): body, stations,
    true node poses, and the rays of the sweeps that reached a photodiode."""
    nt = vis.node_truth
    t0, t1 = vis.start_time_s, vis.start_time_s + vis.seconds
    model, times, pos, quat = body_trajectory(scene, _viewing_times(t0, t1, rate_hz), motion, nt)
    stations = sorted(vis.stations_true, key=lambda s: s.index)
    anim = Animation(model, times, pos, quat, stations, nodes_true=_tracks_from_truth(nt),
                     slot_times=np.asarray(vis.t_start, float))
    if rays:
        i, p = np.nonzero(vis.reached)
        where = {s.index: k for k, s in enumerate(stations)}
        st = np.array([where[int(s)] for s in vis.sweeper[i]], int)
        anim.rays = _group_rays(vis.t_start[i], st, vis.pd_cross[i, p])
    return anim


def write_outputs(anim: Animation, rrd=None, usd=None) -> list[str]:
    """Write the recording and/or the stage; returns the paths written."""
    out = []
    if rrd:
        from .rrd import write_rrd
        write_rrd(anim, rrd)
        out.append(str(rrd))
    if usd:
        from .usd import write_usd
        write_usd(anim, usd)
        out.append(str(usd))
    return out
