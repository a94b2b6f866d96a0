"""Scoring estimated poses against the twin's ground truth, in the paper's terms.

Accuracy is the mean absolute error (Table I), precision the standard deviation of the error
(Table II), each per degree of freedom (X, Y, Z in mm; alpha, beta, gamma in degrees, the
Euler convention of docs/design.md).  The truth is interpolated at each estimate's time.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .errors import InputError
from .formats import PoseTable, TruthTrack
from .geometry import quat_wxyz_to_rotation, rotation_to_euler

POSITION_DOFS = ("X", "Y", "Z")
ANGLE_DOFS = ("alpha", "beta", "gamma")
DOFS = POSITION_DOFS + ANGLE_DOFS


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def truth_at(track: tuple[np.ndarray, np.ndarray, np.ndarray], t: np.ndarray):
    """(times, positions, quats) of one node -> position (n,3) and Rotation at times t."""
    times, pos, quat = track
    tq = np.clip(t, times[0], times[-1])
    p = np.stack([np.interp(tq, times, pos[:, k]) for k in range(3)], axis=1)
    rots = quat_wxyz_to_rotation(quat)
    if len(times) == 1:
        return p, Rotation.concatenate([rots[0]] * len(t)) if len(t) else rots[:0]
    return p, Slerp(times, rots)(tq)


def pose_errors(poses: PoseTable, truth: TruthTrack, node: str):
    """Errors of one node's ok estimates: (n, 6) [dx, dy, dz (m), dalpha, dbeta, dgamma (rad)]."""
    sel = (poses.node == node) & (poses.status == "ok")
    if node not in truth.nodes:
        raise InputError(None, "node", f"no truth for node {node!r} (truth has {sorted(truth.nodes)})")
    p_true, r_true = truth_at(truth.nodes[node], poses.t_s[sel])
    if not sel.any():
        return np.zeros((0, 6)), sel
    d_pos = poses.position[sel] - p_true
    e_est = rotation_to_euler(quat_wxyz_to_rotation(poses.quat_wxyz[sel]))
    e_true = rotation_to_euler(r_true)
    return np.concatenate([d_pos, wrap(e_est - e_true)], axis=1), sel


def dof_stats(err: np.ndarray) -> dict:
    """err (n, 6) -> {"X": {"mae_mm", "std_mm", "rmse_mm"}, ..., "gamma": {"mae_deg", ...}}."""
    out = {}
    for k, dof in enumerate(DOFS):
        scale, unit = (1e3, "mm") if k < 3 else (np.degrees(1.0), "deg")
        e = err[:, k] * scale
        n = len(e)
        out[dof] = {f"mae_{unit}": float(np.mean(np.abs(e))) if n else None,
                    f"std_{unit}": float(np.std(e, ddof=1)) if n > 1 else None,
                    f"rmse_{unit}": float(np.sqrt(np.mean(e * e))) if n else None,
                    f"bias_{unit}": float(np.mean(e)) if n else None}
    return out


def score(poses: PoseTable, truth: TruthTrack) -> dict:
    result = {"nodes": {}}
    for node in sorted(set(poses.node)):
        err, sel = pose_errors(poses, truth, node)
        total = int(np.sum(poses.node == node))
        result["nodes"][node] = {"estimates": total, "ok": int(sel.sum()),
                                 "failed": total - int(sel.sum()), **dof_stats(err)}
    return result
