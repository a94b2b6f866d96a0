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
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from lighthouse.errors import InputError
from lighthouse.formats import PoseTable, TruthTrack, sidecar
from lighthouse.geometry import quat_wxyz_to_rotation, rotation_to_euler, wrap_angle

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
    return np.concatenate([d_pos, wrap_angle(e_est - e_true)], axis=1), sel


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
    from estimator import MeasurementModel
    from estimator.uncertainty import euler_jacobian, fisher_information, pose_error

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


def rotation_error_stats(poses: PoseTable, truth: TruthTrack, node: str) -> dict:
    """The angle of R_est R_true^T (deg): an orientation error that, unlike the Euler angles,
    means the same at every pose (at beta = +-90 deg alpha and gamma are not separable)."""
    sel = (poses.node == node) & (poses.status == "ok")
    if not sel.any():
        return {"mae_deg": None, "rmse_deg": None, "max_deg": None}
    _, r_true = truth_at(truth.nodes[node], poses.t_s[sel])
    ang = np.degrees((quat_wxyz_to_rotation(poses.quat_wxyz[sel]) * r_true.inv()).magnitude())
    return {"mae_deg": float(ang.mean()), "rmse_deg": float(np.sqrt(np.mean(ang * ang))),
            "max_deg": float(ang.max())}


def score(poses: PoseTable, truth: TruthTrack, uncertainty: Uncertainty | None = None) -> dict:
    unc = uncertainty if uncertainty is not None else Uncertainty(reason="not requested")
    result = {"nodes": {}}
    for node in sorted(set(poses.node)):
        err, sel = pose_errors(poses, truth, node)
        total = int(np.sum(poses.node == node))
        stats = dof_stats(err)
        cs = crlb_stats(poses, truth, node, err, sel, unc) if sel.any() else \
            {"per_dof": {d: {"rmse_over_crlb": None, "std_over_crlb": None} for d in DOFS},
             "nees_mean": None, "crlb_estimates": 0, "note": "no ok estimates"}
        for dof in DOFS:
            stats[dof].update(cs["per_dof"][dof])
        result["nodes"][node] = {"estimates": total, "ok": int(sel.sum()),
                                 "failed": total - int(sel.sum()), **stats,
                                 "rotation": rotation_error_stats(poses, truth, node),
                                 "nees_mean": cs["nees_mean"],
                                 "crlb_estimates": cs["crlb_estimates"],
                                 **({"crlb_note": cs["note"]} if cs.get("note") else {})}
    result["uncertainty"] = {"available": unc.available,
                             "angle_noise_sigma_rad": unc.sigma_rad,
                             "source": unc.source, **unc.details,
                             **({} if unc.available else {"reason": unc.why_not()})}
    return result


# ---------------------------------------------------------------- the poses' sidecar
def poses_meta_path(poses_path) -> Path:
    """out/run.poses.csv -> out/run.poses.meta.json"""
    return sidecar(poses_path, ".meta.json")


def write_poses_meta(poses_path, *, rig, stations, angles_path=None, angle_noise_sigma_rad=None,
                     likelihood_sigma_rad=None, solver=None, calibrated=True,
                     calibration_source=None, prior=None, extra=None) -> None:
    """What `lhtwin score` needs for the CRLB, beside the poses: the rig and the stations the
    estimator used (with the calibration it used), the angles file (which angles each
    measurement had), the true angle noise when known (the twin's), the likelihood sigma of
    the covariance columns."""
    import os
    from lighthouse.config import stations_to_dict
    from lighthouse.formats import write_json
    path = poses_meta_path(poses_path)
    ang = None
    if angles_path is not None:
        ang = os.path.relpath(os.path.abspath(angles_path), os.path.abspath(path.parent))
    write_json(path, {"format": "lhtwin-poses-meta", "rig": rig.to_dict(),
                      **stations_to_dict(stations), "angles": ang,
                      "angle_noise_sigma_rad": angle_noise_sigma_rad,
                      "likelihood_sigma_rad": likelihood_sigma_rad, "solver": solver,
                      "calibration_correction": bool(calibrated),
                      "calibration_source": calibration_source or {},
                      "prior": prior, **(extra or {})})


def load_uncertainty(poses_path, truth_path, *, rig_path=None, stations_path=None,
                     sigma_rad=None, angles_path=None) -> Uncertainty:
    """The CRLB's inputs for `lhtwin score`, first found wins, each item on its own:
    the options (--rig, --stations, --sigma-rad, --angles); the poses' sidecar
    (<poses stem>.meta.json, written by lhtwin estimate); the truth's sidecar
    (<capture stem>.stations_true.json, written by lhtwin simulate: true rig, stations and
    the twin's angle noise).  Nothing found: ratios null, and the reason says what is missing."""
    from lighthouse import config
    from lighthouse.formats import read_angles
    from lighthouse.pipeline import group_measurements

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
        docs.append((meta, config.read_document(meta)))
    tp = Path(truth_path)
    if tp.name.endswith(".truth.csv"):
        st_true = tp.with_name(tp.name[: -len(".truth.csv")] + ".stations_true.json")
        if st_true.is_file():
            docs.append((st_true, config.read_document(st_true)))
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
