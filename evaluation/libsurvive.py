"""Our poses of a libsurvive recording's device against libsurvive's own (`POSE` lines), in
the frame libsurvive reports (`lhtwin compare-libsurvive --poses`, docs/formats.md).

The device's angles come from the firmware decoder (lighthouse.libsurvive.decode_device), the
poses from the estimate stage exactly as `lhtwin estimate` runs it (estimator.nodes), the
stations from the recording.  Each libsurvive pose time is matched with our nearest ok pose
within one cycle; our pose is carried into libsurvive's reported body frame by the transform
CONFIG gives (`trackref_from_head`), or, where CONFIG has none, by the constant transform
fitted to the matched pairs (the JSON says which).
"""
from __future__ import annotations

import numpy as np

from estimator.nodes import estimate_nodes, stations_with_ootx
from lighthouse.errors import InputError
from lighthouse.geometry import pose_in_frame, quat_wxyz_to_rotation, rotation_to_quat_wxyz
from lighthouse.libsurvive import (
    LIBSURVIVE_POSE_FRAME, DeviceImport, compare_libsurvive, decode_device, libsurvive_poses,
    read_recordings, time_base
)
from lighthouse.pipeline import group_measurements

# One cycle of the decoder with two stations: a slot group of 4 sweeps (2 rotors x 2
# stations) at 120 slots/s; with another station count, the poses' own cycle spacing.
CYCLE_S = 4.0 / 120.0


def cycle_seconds(poses) -> float:
    """The cycle's length from the poses: the median time per cycle number between
    consecutive rows of one node (CYCLE_S with fewer than two)."""
    if len(poses) < 2:
        return CYCLE_S
    o = np.argsort(poses.cycle, kind="stable")
    dc, dt = np.diff(poses.cycle[o]), np.diff(poses.t_s[o])
    ok = dc > 0
    return float(np.median(dt[ok] / dc[ok])) if ok.any() else CYCLE_S


def nearest_within(t_ref: np.ndarray, t: np.ndarray, tol: float):
    """For each t_ref, the index of the nearest t within tol (-1: none).  t sorted."""
    if len(t) == 0:
        return np.full(len(t_ref), -1)
    j = np.clip(np.searchsorted(t, t_ref), 1, max(len(t) - 1, 1))
    j0 = np.clip(j - 1, 0, len(t) - 1)
    j = np.where(np.abs(t[j0] - t_ref) <= np.abs(t[np.minimum(j, len(t) - 1)] - t_ref), j0,
                 np.minimum(j, len(t) - 1))
    return np.where(np.abs(t[j] - t_ref) <= tol, j, -1)


def _rows(poses, mask):
    from dataclasses import replace
    return replace(poses, **{f: getattr(poses, f)[mask] for f in
                             ("cycle", "t_s", "node", "status", "position", "quat_wxyz",
                              "n_angles")}, cov=None)


def fit_body_transform(p_ours, q_ours, p_ref, q_ref) -> dict:
    """The constant node_from_body transform T with ref = ours * T, least squares: rotation the
    chordal mean of R_ours^-1 R_ref, translation the mean of R_ours^-1 (p_ref - p_ours)."""
    r_o = quat_wxyz_to_rotation(q_ours)
    rel = (r_o.inv() * quat_wxyz_to_rotation(q_ref)).mean()
    t = np.mean(r_o.inv().apply(p_ref - p_ours), axis=0)
    return {"position": [float(v) for v in t], "quat_wxyz": [float(v) for v in
                                                             rotation_to_quat_wxyz(rel)]}


def compare_poses(rec, d: DeviceImport, poses, cycle_s: float | None = None,
                  span: tuple[float, float] | None = None) -> dict:
    """Our PoseTable of the device against libsurvive's POSE lines: the `poses` object of
    compare-libsurvive's JSON (docs/formats.md).  span: only libsurvive's poses in this time
    span count (ours estimated on a subset of the cycles)."""
    tb, ticks = time_base(rec)
    t_ref, p_ref, q_ref = libsurvive_poses(rec, tb, ticks)
    if span is not None:
        m = (t_ref >= span[0]) & (t_ref <= span[1])
        t_ref, p_ref, q_ref = t_ref[m], p_ref[m], q_ref[m]
    node = d.rig.nodes[0]
    ok = (poses.status == "ok") & (poses.node == node.name)
    order = np.argsort(poses.t_s[ok], kind="stable")
    t_o, p_o, q_o = poses.t_s[ok][order], poses.position[ok][order], poses.quat_wxyz[ok][order]
    if cycle_s is None:
        cycle_s = cycle_seconds(_rows(poses, poses.node == node.name))
    j = nearest_within(t_ref, t_o, cycle_s)
    hit = j >= 0
    n_ref = int(len(t_ref))
    out = {"matched": int(hit.sum()), "libsurvive_poses": n_ref,
           "ours_ok": int(ok.sum()), "ours_total": int((poses.node == node.name).sum()),
           "coverage": float(hit.mean()) if n_ref else None, "match_window_s": cycle_s}
    if LIBSURVIVE_POSE_FRAME in node.frames:
        frame = node.frames[LIBSURVIVE_POSE_FRAME]
        body = {"source": f"CONFIG trackref_from_{LIBSURVIVE_POSE_FRAME}",
                "frame": LIBSURVIVE_POSE_FRAME,
                "position": [float(v) for v in frame["position"]],
                "quat_wxyz": [float(v) for v in frame["quat_wxyz"]]}
    elif hit.any():
        body = {"source": "fitted", "frame": None,
                **fit_body_transform(p_o[j[hit]], q_o[j[hit]], p_ref[hit], q_ref[hit])}
    else:
        body = {"source": "none (no matched poses)", "frame": None}
    out["body_transform"] = body
    keys = ("median_position_diff_mm", "p95_position_diff_mm", "median_orientation_diff_deg",
            "p95_orientation_diff_deg")
    if not hit.any():
        return {**out, **{k: None for k in keys}}
    p_b, q_b = pose_in_frame(p_o[j[hit]], q_o[j[hit]], body)
    dp = np.linalg.norm(p_b - p_ref[hit], axis=1) * 1e3
    dr = np.degrees((quat_wxyz_to_rotation(q_b) * quat_wxyz_to_rotation(q_ref[hit]).inv())
                    .magnitude())
    out.update({"median_position_diff_mm": float(np.median(dp)),
                "p95_position_diff_mm": float(np.percentile(dp, 95)),
                "median_orientation_diff_deg": float(np.median(dr)),
                "p95_orientation_diff_deg": float(np.percentile(dr, 95)),
                "median_time_diff_ms": float(np.median(np.abs(t_o[j[hit]] - t_ref[hit])) * 1e3)})
    if body["source"] != "fitted":
        # what a constant transform fitted to the pairs leaves: tells a constant offset
        # between the two solvers' body frames from pose-to-pose disagreement
        fit = fit_body_transform(p_o[j[hit]], q_o[j[hit]], p_ref[hit], q_ref[hit])
        p_f, q_f = pose_in_frame(p_o[j[hit]], q_o[j[hit]], fit)
        dpf = np.linalg.norm(p_f - p_ref[hit], axis=1) * 1e3
        drf = np.degrees((quat_wxyz_to_rotation(q_f) * quat_wxyz_to_rotation(q_ref[hit]).inv())
                         .magnitude())
        off = quat_wxyz_to_rotation(body["quat_wxyz"]).inv() * quat_wxyz_to_rotation(fit["quat_wxyz"])
        out["with_fitted_transform"] = {
            **fit, "median_position_diff_mm": float(np.median(dpf)),
            "median_orientation_diff_deg": float(np.median(drf)),
            "offset_from_config_mm": float(np.linalg.norm(np.subtract(fit["position"],
                                                                      body["position"])) * 1e3),
            "offset_from_config_deg": float(np.degrees(off.magnitude()))}
    return out


def estimate_device(d: DeviceImport, *, cycles: slice | None = None, progress=None,
                    solver: str = "lm"):
    """The device's poses as `lhtwin estimate` makes them from the imported angles (calibration
    from the decoded OOTX).  cycles: a subset of the angle table's cycles (tests)."""
    from dataclasses import replace as dc_replace
    if d.stations is None:
        return None
    table = d.angles
    if cycles is not None:
        keep = np.unique(table.cycle)[cycles]
        m = np.isin(table.cycle, keep)
        table = dc_replace(table, **{f: getattr(table, f)[m] for f in
                                     ("cycle", "t_s", "station", "rotor", "photodiode", "angle")})
    stations, _ = stations_with_ootx(d.stations, {k: v for k, v in d.ootx.items() if v})
    groups = group_measurements(table, d.rig, stations, source=d.device)
    return estimate_nodes(groups, d.rig, stations, solver=solver, progress=progress)


def compare_device_poses(rec, d: DeviceImport, *, cycles: slice | None = None,
                         progress=None) -> dict:
    """Estimate and compare one device (compare-libsurvive --poses)."""
    if d.stations is None:
        return {"matched": 0, "coverage": None, "body_transform": None,
                "median_position_diff_mm": None, "p95_position_diff_mm": None,
                "median_orientation_diff_deg": None, "p95_orientation_diff_deg": None,
                "note": d.note}
    if not len(rec.poses):
        return {"matched": 0, "coverage": None, "body_transform": None,
                "median_position_diff_mm": None, "p95_position_diff_mm": None,
                "median_orientation_diff_deg": None, "p95_orientation_diff_deg": None,
                "note": "the recording has no POSE lines for this device"}
    poses = estimate_device(d, cycles=cycles, progress=progress)
    span = None if cycles is None or not len(poses) else (float(poses.t_s.min()),
                                                           float(poses.t_s.max()))
    return {**compare_poses(rec, d, poses, span=span),
            **({"cycles_estimated": int(len(np.unique(poses.cycle)))} if cycles is not None else {})}


def compare_recording(rec_path, device: str = "all", *, poses: bool = False,
                      stations_json=None, progress=None, cycles: slice | None = None) -> dict:
    """`lhtwin compare-libsurvive`: per device, our decoder's angles against libsurvive's
    (lighthouse.libsurvive.compare_libsurvive) and, with poses=True, our poses against its
    POSE lines ("poses": compare_poses).  device "all": every device with pulses, the result
    {"devices": {name: ...}}; a name: that device's object.  Raises InputError as
    lighthouse.libsurvive.read_recordings."""
    recs = read_recordings(rec_path, None if device == "all" else [device])
    out = {}
    for name, rec in recs.items():
        r = compare_libsurvive(rec_path, name, rec=rec)
        if poses:
            try:
                d = decode_device(rec, stations_json)
            except InputError as e:
                if device != "all":
                    raise
                r["poses"] = {"matched": 0, "coverage": None, "body_transform": None,
                              "note": f"not estimated: {e}"}
            else:
                r["poses"] = compare_device_poses(rec, d, cycles=cycles, progress=progress)
        out[name] = r
    return out[device] if device != "all" else {"devices": out}


def format_poses(name: str, p: dict) -> str:
    """The pose comparison as one or two lines for the terminal."""
    if p.get("median_position_diff_mm") is None:
        return f"{name}: poses not compared: {p.get('note', 'no matched poses')}"
    b = p["body_transform"]
    return (f"{name}: poses: {p['matched']} of libsurvive's {p['libsurvive_poses']} pose times "
            f"matched by an ok pose of ours within a cycle (coverage {p['coverage']:.3f}); "
            f"position difference median {p['median_position_diff_mm']:.2f} mm, p95 "
            f"{p['p95_position_diff_mm']:.2f} mm; orientation median "
            f"{p['median_orientation_diff_deg']:.3f} deg, p95 {p['p95_orientation_diff_deg']:.3f} "
            f"deg (body transform: {b['source']})")
