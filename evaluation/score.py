"""Scoring estimated poses against the twin's ground truth, in the paper's terms.

Accuracy is the mean absolute error (Table I), precision the standard deviation of the error
(Table II), each per degree of freedom (X, Y, Z in mm; alpha, beta, gamma in degrees, the
Euler convention of docs/design.md).  The truth is interpolated at each estimate's time.

Against the Cramer-Rao lower bound (when the rig, the stations and the true angle noise are
known, `Uncertainty`): for every ok estimate, the CRLB at the *true* pose over the angles
present in that measurement, in the paper's Euler parameterisation, gives a per-DoF sigma_k;
each error is normalised by it, z = e_k / sigma_k, and
  rmse_over_crlb = sqrt(mean z^2)   (1 for an unbiased efficient estimator),
  std_over_crlb  = std(z)           (the precision alone: a constant bias drops out),
  nees_mean      = mean of e^T P^-1 e, e = [p - p_true, log(R R_true^T)], P the estimate's
                   Laplace covariance at the true noise sigma (data term; the upright prior's
                   Hessian is zero inside its cone), expected 6 (chi-square, 6 dof).
Normalising each error by its own bound keeps the ratio meaningful on a moving node whose
geometry (and bound) changes; for a static pose it equals RMSE / CRLB-sigma.

Against a real reference (motion capture): the truth may carry positions only (markers have
no orientation; the quaternion cells empty or absent), in its own world frame and on its own
clock.  score() then finds the rigid transform between the two world frames (Arun/Umeyama,
no scale: rigid_transform) and, when asked, the offset between the clocks (align_clocks).
The truth is interpolated only inside its span and never across a gap longer than max_gap_s
(a truth of one sample per node is a static pose, valid at all times); estimates elsewhere
are counted as unscored.  Per node: the Euclidean position error's mean / median / max,
the jitter (rms of the consecutive differences of the position error of the scored
estimates in time order: the estimate's frame-to-frame noise, the motion cancelled), and the
fraction of cycles with an ok pose.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from estimator import MeasurementModel
from estimator.uncertainty import euler_jacobian, fisher_information, pose_error
from lighthouse import config
from lighthouse.errors import InputError
from lighthouse.formats import PoseTable, TruthTrack, poses_meta_path, read_angles, write_json
from lighthouse.geometry import (
    quat_wxyz_to_rotation, rotation_to_euler, rotation_to_quat_wxyz, wrap_angle
)
from lighthouse.pipeline import group_measurements

POSITION_DOFS = ("X", "Y", "Z")
ANGLE_DOFS = ("alpha", "beta", "gamma")
DOFS = POSITION_DOFS + ANGLE_DOFS


def truth_at(track: tuple[np.ndarray, np.ndarray, np.ndarray], t: np.ndarray):
    """(times, positions, quats) of one node -> position (n,3) and Rotation at times t."""
    times, pos, quat = track
    tq = np.clip(t, times[0], times[-1])
    p = np.stack([np.interp(tq, times, pos[:, k]) for k in range(3)], axis=1)
    rots = quat_wxyz_to_rotation(quat)
    if len(times) == 1:
        return p, Rotation.concatenate([rots[0]] * len(t)) if len(t) else rots[:0]
    return p, Slerp(times, rots)(tq)


DEFAULT_MAX_GAP_S = 0.1   # a longer truth gap is not interpolated (a marker occluded)


def has_orientation(track) -> bool:
    return not np.isnan(track[2]).any()


def truth_valid(track, t: np.ndarray, max_gap_s: float = DEFAULT_MAX_GAP_S) -> np.ndarray:
    """Where the truth may be interpolated at times t: inside its span and between two
    samples at most max_gap_s apart (one sample: a static pose, valid everywhere)."""
    times = track[0]
    t = np.asarray(t, float)
    if len(times) == 1:
        return np.ones(len(t), bool)
    j = np.clip(np.searchsorted(times, t), 1, len(times) - 1)
    gap = times[j] - times[j - 1]
    exact = (times[j] == t) | (times[j - 1] == t)
    return (t >= times[0]) & (t <= times[-1]) & ((gap <= max_gap_s) | exact)


def truth_positions(track, t: np.ndarray) -> np.ndarray:
    times, pos, _ = track
    return np.stack([np.interp(t, times, pos[:, k]) for k in range(3)], axis=1)


def rigid_transform(src: np.ndarray, dst: np.ndarray):
    """The rotation R and translation t minimising sum |R src_i + t - dst_i|^2 (Arun 1987 /
    Umeyama 1991 without scale): (Rotation, (3,)).  Needs 3 or more points not on a line."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    h = (src - cs).T @ (dst - cd)
    u, sv, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return Rotation.from_matrix(r), cd - r @ cs


def _pairs(poses: PoseTable, truth: TruthTrack, offset: float, max_gap_s: float,
           with_nodes: bool = False):
    """Pooled over nodes: our ok positions and the truth's at t + offset where valid (and,
    with_nodes, each pair's node name and our quaternion)."""
    src, dst, names, quats = [], [], [], []
    for node, track in truth.nodes.items():
        sel = (poses.node == node) & (poses.status == "ok")
        t = poses.t_s[sel] + offset
        v = truth_valid(track, t, max_gap_s)
        src.append(poses.position[sel][v])
        dst.append(truth_positions(track, t[v]))
        names.append(np.full(int(v.sum()), node, dtype=object))
        quats.append(poses.quat_wxyz[sel][v])
    cat = (lambda parts, k: np.concatenate(parts) if parts else np.zeros((0, k)))
    if with_nodes:
        return cat(src, 3), cat(dst, 3), np.concatenate(names) if names else np.zeros(0, object), \
            cat(quats, 4)
    return cat(src, 3), cat(dst, 3)


def fit_marker_offsets(src, dst, names, quats):
    """Registration with a marker offset per node: dst = R_w (src + R_est l_node) + t_w, the
    markers' point l_node fixed in each node frame (a motion-capture marker cluster is not at
    the node's origin).  Least squares over (R_w, t_w, every l) from Arun/Umeyama at l = 0.
    Returns (R_w, t_w, {node: l or None}); None where the node turned too little for its
    offset to be told from the translation (its offset is then held at 0)."""
    from scipy.optimize import least_squares
    r_est = quat_wxyz_to_rotation(quats)
    nodes = list(np.unique(names))
    free = []
    for n in nodes:
        m = r_est[names == n].as_matrix()
        # l shows only through how R_est varies: the spread of R_est about its mean, per axis
        spread = np.linalg.svd((m - m.mean(axis=0)).reshape(-1, 3), compute_uv=False)
        if len(m) >= 3 and spread.min() > 0.05 * np.sqrt(len(m)):
            free.append(n)
    col = np.array([free.index(n) if n in free else -1 for n in names])
    r0, t0 = rigid_transform(src, dst)

    def residuals(x):
        lev = np.vstack([x[6:].reshape(-1, 3), np.zeros((1, 3))])[col]   # -1: held at 0
        return (Rotation.from_rotvec(x[:3]).apply(src + r_est.apply(lev)) + x[3:6] - dst).ravel()
    sol = least_squares(residuals, np.concatenate([r0.as_rotvec(), t0, np.zeros(3 * len(free))]),
                        x_scale="jac")
    lev = sol.x[6:].reshape(-1, 3)
    return (Rotation.from_rotvec(sol.x[:3]), sol.x[3:6],
            {n: (lev[free.index(n)] if n in free else None) for n in nodes})


def _rms_after(poses, truth, offset, max_gap_s, register, min_pairs):
    src, dst = _pairs(poses, truth, offset, max_gap_s)
    if len(src) < min_pairs:
        return np.inf
    if register:
        r, t = rigid_transform(src, dst)
        src = r.apply(src) + t
    return float(np.sqrt(np.mean(np.sum((src - dst) ** 2, axis=1))))


def align_clocks(poses: PoseTable, truth: TruthTrack, *, search_s: float = 2.0,
                 max_gap_s: float = DEFAULT_MAX_GAP_S, register: bool = True) -> float:
    """The offset (s) to add to the poses' times to put them on the truth's clock: the one
    leaving the smallest rms position error (after the rigid transform when register), on a
    grid of half the sampling interval over +-search_s, refined between its neighbours.
    Needs half of the ok estimates inside the truth at that offset."""
    from scipy.optimize import minimize_scalar
    n_ok = int(np.sum(poses.status == "ok"))
    if n_ok < 3:
        raise InputError(None, "--align", f"{n_ok} ok poses: too few to align the clocks")
    dts = [np.median(np.diff(tr[0])) for tr in truth.nodes.values() if len(tr[0]) > 1]
    t_ok = np.sort(poses.t_s[poses.status == "ok"])
    dts.append(np.median(np.diff(t_ok)) if len(t_ok) > 1 else 0.01)
    step = max(min(dts) / 2.0, 1e-4)
    grid = np.arange(-search_s, search_s + step / 2, step)
    cost = np.array([_rms_after(poses, truth, g, max_gap_s, register, max(3, n_ok // 2))
                     for g in grid])
    if not np.isfinite(cost).any():
        raise InputError(None, "--align", f"no offset within +-{search_s:g} s puts half of the "
                         "poses inside the truth")
    k = int(np.argmin(cost))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    if hi > lo:
        res = minimize_scalar(lambda g: _rms_after(poses, truth, g, max_gap_s, register,
                                                   max(3, n_ok // 2)),
                              bounds=(lo, hi), method="bounded", options={"xatol": 1e-5})
        if res.success and res.fun <= cost[k]:
            return float(res.x)
    return float(grid[k])


def pose_errors(poses: PoseTable, truth: TruthTrack, node: str, mask=None):
    """Errors of one node's ok estimates (those in mask, when given): (n, 6) [dx, dy, dz (m),
    dalpha, dbeta, dgamma (rad)]; the angles NaN against position-only truth."""
    sel = (poses.node == node) & (poses.status == "ok")
    if mask is not None:
        sel &= mask
    if node not in truth.nodes:
        raise InputError(None, "node", f"no truth for node {node!r} (truth has {sorted(truth.nodes)})")
    if not sel.any():
        return np.zeros((0, 6)), sel
    if not has_orientation(truth.nodes[node]):
        d_pos = poses.position[sel] - truth_positions(truth.nodes[node], poses.t_s[sel])
        return np.concatenate([d_pos, np.full((len(d_pos), 3), np.nan)], axis=1), sel
    p_true, r_true = truth_at(truth.nodes[node], poses.t_s[sel])
    d_pos = poses.position[sel] - p_true
    e_est = rotation_to_euler(quat_wxyz_to_rotation(poses.quat_wxyz[sel]))
    e_true = rotation_to_euler(r_true)
    return np.concatenate([d_pos, wrap_angle(e_est - e_true)], axis=1), sel


def dof_stats(err: np.ndarray) -> dict:
    """err (n, 6) -> {"X": {"mae_mm", "std_mm", "rmse_mm"}, ..., "gamma": {"mae_deg", ...}}."""
    out = {}
    for k, dof in enumerate(DOFS):
        scale, unit = (1e3, "mm") if k < 3 else (np.degrees(1.0), "deg")
        e = err[:, k] * scale
        e = e[np.isfinite(e)]
        n = len(e)
        out[dof] = {f"mae_{unit}": float(np.mean(np.abs(e))) if n else None,
                    f"std_{unit}": float(np.std(e, ddof=1)) if n > 1 else None,
                    f"rmse_{unit}": float(np.sqrt(np.mean(e * e))) if n else None,
                    f"bias_{unit}": float(np.mean(e)) if n else None}
    return out


@dataclass
class Uncertainty:
    """What the CRLB needs: the rig and stations the estimator used, the true angle noise
    (rad, 1 sigma), and which angles each measurement had (node -> cycle -> (P, S, 2) bool;
    without it, a measurement counts as complete when its n_angles says so, else it is left
    out of the ratios).  `reason` says why the ratios are null when something is missing."""

    rig: object | None = None
    stations: list | None = None
    sigma_rad: float | None = None
    masks: dict | None = None
    calibrated: bool = True
    source: str = ""
    reason: str = ""
    cov_sigma_rad: float | None = None     # likelihood sigma of the poses' covariance columns
    details: dict = field(default_factory=dict)

    @property
    def available(self) -> bool:
        return (self.rig is not None and self.stations is not None and self.sigma_rad is not None
                and self.sigma_rad > 0)

    def why_not(self) -> str:
        if self.reason:
            return self.reason
        if self.rig is None or self.stations is None:
            return "no rig and stations (give --rig/--stations, or keep the poses' .meta.json)"
        if self.sigma_rad is None:
            return "the true angle noise is unknown (give --sigma-rad)"
        if self.sigma_rad <= 0:
            return "noise-free angles (sigma 0): the CRLB is 0"
        return ""


def crlb_stats(poses: PoseTable, truth: TruthTrack, node: str, err: np.ndarray, sel: np.ndarray,
               unc: Uncertainty) -> dict:
    """Per DoF rmse_over_crlb, std_over_crlb and crlb sigma (mm / deg), and nees_mean, for one
    node's ok estimates (err, sel from pose_errors)."""

    empty = {"per_dof": {d: {"rmse_over_crlb": None, "std_over_crlb": None} for d in DOFS},
             "nees_mean": None, "crlb_estimates": 0}
    if not unc.available:
        return {**empty, "note": unc.why_not()}
    try:
        model = MeasurementModel(unc.rig.node(node), unc.stations, calibrated=unc.calibrated)
    except (KeyError, ValueError) as e:
        return {**empty, "note": f"no model for node {node!r}: {e}"}
    rows = np.flatnonzero(sel)
    shape = model.shape
    full = int(np.prod(shape))
    node_masks = (unc.masks or {}).get(node)
    masks, use = [], []
    for i in rows:
        m = node_masks.get(int(poses.cycle[i])) if node_masks is not None else None
        if m is None and int(poses.n_angles[i]) == full:
            m = np.ones(shape, bool)
        if m is not None and int(m.sum()) >= 6:
            masks.append(np.asarray(m, bool).reshape(-1))
            use.append(True)
        else:
            use.append(False)
    use = np.array(use, bool)
    if not use.any():
        return {**empty, "note": "which angles each measurement had is unknown (n_angles below "
                "the full set and no angles file): give --angles or keep the poses' .meta.json"}
    rows, e = rows[use], err[use]
    w = np.array(masks, bool)                                      # (n, m)
    p_true, r_true = truth_at(truth.nodes[node], poses.t_s[rows])
    R_true = r_true.as_matrix().reshape(-1, 3, 3)
    sig = unc.sigma_rad
    bound = np.linalg.inv(fisher_information(model, p_true, R_true, sig, w))   # (n, 6, 6)
    t = euler_jacobian(R_true)
    eb = t @ bound @ t.transpose(0, 2, 1)
    s = np.sqrt(np.clip(np.einsum("nii->ni", eb), 0, None))      # (n, 6) per-DoF sigma
    z = e / s
    per = {}
    for k, dof in enumerate(DOFS):
        scale, unit = (1e3, "mm") if k < 3 else (np.degrees(1.0), "deg")
        per[dof] = {"rmse_over_crlb": float(np.sqrt(np.mean(z[:, k] ** 2))),
                    "std_over_crlb": float(np.std(z[:, k], ddof=1)) if len(z) > 1 else None,
                    f"crlb_{unit}": float(np.sqrt(np.mean(s[:, k] ** 2)) * scale)}
    # NEES with the estimate's covariance at the true noise: J at the estimate, same angles
    p_est = poses.position[rows]
    R_est = quat_wxyz_to_rotation(poses.quat_wxyz[rows]).as_matrix().reshape(-1, 3, 3)
    info = fisher_information(model, p_est, R_est, sig, w)
    ev = np.array([pose_error(p_est[i], R_est[i], p_true[i], R_true[i])
                   for i in range(len(rows))])
    q = np.einsum("ni,nij,nj->n", ev, info, ev)
    return {"per_dof": per, "nees_mean": float(np.mean(q)), "crlb_estimates": int(len(rows)),
            "note": "" if use.all() else f"{int((~use).sum())} estimates left out: which angles "
                    "they had is unknown"}


def rotation_error_stats(poses: PoseTable, truth: TruthTrack, node: str, mask=None) -> dict:
    """The angle of R_est R_true^T (deg): an orientation error that, unlike the Euler angles,
    means the same at every pose (at beta = +-90 deg alpha and gamma are not separable)."""
    sel = (poses.node == node) & (poses.status == "ok")
    if mask is not None:
        sel &= mask
    if not sel.any() or not has_orientation(truth.nodes[node]):
        return {"mae_deg": None, "rmse_deg": None, "max_deg": None}
    _, r_true = truth_at(truth.nodes[node], poses.t_s[sel])
    ang = np.degrees((quat_wxyz_to_rotation(poses.quat_wxyz[sel]) * r_true.inv()).magnitude())
    return {"mae_deg": float(ang.mean()), "rmse_deg": float(np.sqrt(np.mean(ang * ang))),
            "max_deg": float(ang.max())}


def position_stats(err: np.ndarray, t: np.ndarray) -> dict:
    """Euclidean position error (mm) mean / median / max, and the jitter (module docstring)."""
    if not len(err):
        return {"euclidean_mm": {"mean": None, "median": None, "max": None}, "jitter_mm": None}
    d = np.linalg.norm(err[:, :3], axis=1) * 1e3
    e = err[np.argsort(t, kind="stable"), :3] * 1e3
    jit = float(np.sqrt(np.mean(np.sum(np.diff(e, axis=0) ** 2, axis=1)))) if len(e) > 1 else None
    return {"euclidean_mm": {"mean": float(d.mean()), "median": float(np.median(d)),
                             "max": float(d.max())}, "jitter_mm": jit}


def score(poses: PoseTable, truth: TruthTrack, uncertainty: Uncertainty | None = None, *,
          max_gap_s: float = DEFAULT_MAX_GAP_S, register: str = "auto", align: bool = False,
          align_search_s: float = 2.0, marker_offset=None) -> dict:
    """Score poses against truth (module docstring).  register: "auto" (the rigid transform
    between the world frames is fitted when the truth has no orientation), "yes", "no".
    align: also find the clocks' offset.  marker_offset: where the truth's point sits in each
    node frame: None (its origin), a 3-vector (m, every node), or "fit" (fitted with the
    registration: fit_marker_offsets).  Raises InputError (a node without truth, too few
    poses to register or align)."""
    unc = uncertainty if uncertainty is not None else Uncertainty(reason="not requested")
    for node in sorted(set(poses.node)):
        if node not in truth.nodes:
            raise InputError(None, "node", f"no truth for node {node!r} (truth has "
                             f"{sorted(truth.nodes)})")
    position_only = not all(has_orientation(truth.nodes[n]) for n in set(poses.node))
    do_register = register == "yes" or (register == "auto" and position_only)
    result = {"nodes": {}}
    offset = 0.0
    if align:
        offset = align_clocks(poses, truth, search_s=align_search_s, max_gap_s=max_gap_s,
                              register=do_register)
        poses = replace(poses, t_s=poses.t_s + offset)
    result["time_offset_s"] = offset if align else None
    offsets = None
    if marker_offset is not None and not isinstance(marker_offset, str):
        offsets = {n: np.asarray(marker_offset, float) for n in set(poses.node)}
        result["marker_offset"] = {"source": "given",
                                   "node_frame_m": [float(v) for v in offsets[next(iter(offsets))]]}
    elif marker_offset == "fit" and not do_register:
        raise InputError(None, "--marker-offset", "fit needs the registration (--register)")
    if do_register:
        src, dst, names, quats = _pairs(poses, truth, 0.0, max_gap_s, with_nodes=True)
        if len(src) < 3:
            raise InputError(None, "truth", f"{len(src)} ok poses inside the truth: too few to "
                             "fit the transform between the world frames")
        if marker_offset == "fit":
            r_w, t_w, fitted = fit_marker_offsets(src, dst, names, quats)
            offsets = {n: (np.zeros(3) if v is None else v) for n, v in fitted.items()}
            result["marker_offset"] = {"source": "fit", "node_frame_m": {
                n: None if v is None else [float(x) for x in v] for n, v in fitted.items()},
                **({"note": "null: the node turned too little to tell its marker offset from "
                    "the translation (scored at the node origin)"}
                   if any(v is None for v in fitted.values()) else {})}
        if offsets is not None:
            src = src + quat_wxyz_to_rotation(quats).apply(
                np.array([offsets.get(n, np.zeros(3)) for n in names]).reshape(-1, 3))
        if marker_offset != "fit":
            r_w, t_w = rigid_transform(src, dst)
        rms = float(np.sqrt(np.mean(np.sum((r_w.apply(src) + t_w - dst) ** 2, axis=1))) * 1e3)
        q = poses.quat_wxyz.copy()
        ok = np.all(np.isfinite(q), axis=1)
        pos = poses.position.copy()
        if offsets is not None:
            lever = np.array([offsets.get(n, np.zeros(3)) for n in poses.node[ok]]).reshape(-1, 3)
            pos[ok] = pos[ok] + quat_wxyz_to_rotation(q[ok]).apply(lever)
        q[ok] = rotation_to_quat_wxyz(r_w * quat_wxyz_to_rotation(q[ok]))
        poses = replace(poses, position=r_w.apply(pos) + t_w, quat_wxyz=q)
        result["registration"] = {"applied": True, "pairs": int(len(src)),
                                  "quat_wxyz": [float(v) for v in rotation_to_quat_wxyz(r_w)],
                                  "translation_m": [float(v) for v in t_w], "rms_mm": rms}
    else:
        result["registration"] = {"applied": False}
        if offsets is not None:
            q = poses.quat_wxyz
            ok = np.all(np.isfinite(q), axis=1)
            pos = poses.position.copy()
            lever = np.array([offsets[n] for n in poses.node[ok]]).reshape(-1, 3)
            pos[ok] = pos[ok] + quat_wxyz_to_rotation(q[ok]).apply(lever)
            poses = replace(poses, position=pos)
    result["max_gap_s"] = max_gap_s
    result["truth_orientation"] = not position_only
    if position_only:
        unc = Uncertainty(reason="position-only truth: the CRLB needs the true orientation")
    for node in sorted(set(poses.node)):
        track = truth.nodes[node]
        valid = truth_valid(track, poses.t_s, max_gap_s)
        err, sel = pose_errors(poses, truth, node, valid)
        total = int(np.sum(poses.node == node))
        ok = (poses.node == node) & (poses.status == "ok")
        inside = truth_valid(track, poses.t_s, np.inf)
        if ok.any() and not (ok & inside).any() and len(track[0]) > 1:
            raise InputError(None, "t_s", f"none of the {int(ok.sum())} poses of node {node!r} "
                             f"lies in the truth's time span [{track[0][0]:.3f}, "
                             f"{track[0][-1]:.3f}] s: truth and poses of different runs?")
        stats = dof_stats(err)
        cs = crlb_stats(poses, truth, node, err, sel, unc) if sel.any() else \
            {"per_dof": {d: {"rmse_over_crlb": None, "std_over_crlb": None} for d in DOFS},
             "nees_mean": None, "crlb_estimates": 0, "note": "no ok estimates"}
        for dof in DOFS:
            stats[dof].update(cs["per_dof"][dof])
        result["nodes"][node] = {"estimates": total, "ok": int(ok.sum()),
                                 "failed": total - int(ok.sum()),
                                 "ok_fraction": float(ok.sum() / total) if total else None,
                                 "scored": int(sel.sum()),
                                 "unscored": {"outside_truth": int((ok & ~inside).sum()),
                                              "in_truth_gap": int((ok & inside & ~valid).sum())},
                                 **position_stats(err, poses.t_s[sel]), **stats,
                                 "rotation": rotation_error_stats(poses, truth, node, valid),
                                 "nees_mean": cs["nees_mean"],
                                 "crlb_estimates": cs["crlb_estimates"],
                                 **({"crlb_note": cs["note"]} if cs.get("note") else {})}
    result["uncertainty"] = {"available": unc.available,
                             "angle_noise_sigma_rad": unc.sigma_rad,
                             "source": unc.source, **unc.details,
                             **({} if unc.available else {"reason": unc.why_not()})}
    return result


def load_uncertainty(poses_path, truth_path, *, rig_path=None, stations_path=None,
                     sigma_rad=None, angles_path=None) -> Uncertainty:
    """The CRLB's inputs for `lhtwin score`, first found wins, each item on its own:
    the options (--rig, --stations, --sigma-rad, --angles); the poses' sidecar
    (<poses stem>.meta.json, written by lhtwin estimate); the truth's sidecar
    (<capture stem>.stations_true.json, written by lhtwin simulate: true rig, stations and
    the twin's angle noise).  Nothing found: ratios null, and the reason says what is missing."""

    rig = stations = sigma = angles = None
    calibrated = True
    src = {}
    if rig_path:
        rig, src["rig"] = config.load_rig(rig_path), str(rig_path)
    if stations_path:
        stations, src["stations"] = config.load_stations(stations_path), str(stations_path)
    if sigma_rad is not None:
        sigma, src["angle_noise_sigma_rad"] = float(sigma_rad), "--sigma-rad"
    if angles_path:
        angles, src["angles"] = Path(angles_path), str(angles_path)
    docs = []
    meta = poses_meta_path(poses_path)
    if meta.is_file():
        docs.append((meta, config.read_sidecar(meta)))
    tp = Path(truth_path)
    if tp.name.endswith(".truth.csv"):
        st_true = tp.with_name(tp.name[: -len(".truth.csv")] + ".stations_true.json")
        if st_true.is_file():
            docs.append((st_true, config.read_sidecar(st_true)))
    for path, doc in docs:
        if rig is None and isinstance(doc.get("rig"), dict):
            rig, src["rig"] = config.parse_rig(doc["rig"], path), str(path)
        if stations is None and doc.get("stations"):
            stations = config.parse_stations({"stations": doc["stations"]}, path)
            src["stations"] = str(path)
            if "calibration_correction" in doc:
                calibrated = bool(doc["calibration_correction"])
        if sigma is None and doc.get("angle_noise_sigma_rad") is not None:
            sigma, src["angle_noise_sigma_rad"] = float(doc["angle_noise_sigma_rad"]), str(path)
        if angles is None and doc.get("angles"):
            angles, src["angles"] = (Path(path).parent / doc["angles"]), str(path)
    unc = Uncertainty(rig, stations, sigma, None, calibrated,
                      source="; ".join(f"{k} from {v}" for k, v in src.items()))
    unc.details = {"inputs": src, "calibration_correction": calibrated}
    if unc.available and angles is not None:
        if angles.is_file():
            groups = group_measurements(read_angles(angles), rig, stations, source=str(angles))
            unc.masks = {name: {int(c): ~np.isnan(g.angles[i]) for i, c in enumerate(g.cycle)}
                         for name, g in groups.items()}
        else:
            unc.details["angles_missing"] = str(angles)
    return unc
