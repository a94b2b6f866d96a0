"""What a run shows: body motion, stations, true and estimated node poses, visible sweeps.

One plain container that the twin and the experiments fill and that the rerun (.rrd) and
USD writers read, so that both viewers show the same run.  Quaternions are w-first.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
    # visible sweeps: per slot time, the station index and the photodiode points it hit
    rays: list[tuple[float, int, np.ndarray]] = field(default_factory=list)
    node_size: tuple[float, float, float] = (0.05, 0.05, 0.003)

    def errors(self, node: str):
        """(t, position error in mm, orientation error in deg) of a node's estimates."""
        from scipy.spatial.transform import Slerp

        from .geometry import quat_wxyz_to_rotation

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
