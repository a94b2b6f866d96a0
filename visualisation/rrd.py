"""Write an Animation as a rerun recording (.rrd), opened with `rerun FILE`.

Entities (timeline "time", a duration from the run's t = 0):
- world/bodies/<body>: time-varying world transform; its geoms below as static shapes;
- world/stations/<name>: static transform, a housing box and the station's axes (x boresight);
- world/nodes_true/<node>, world/nodes_est/<node>: a node-board box, time-varying transform;
- world/rays/<station>: the sweeps that reached a photodiode, one segment per photodiode from
  the rotor to the photodiode at the crossing; empty in every other slot, so a station's rays
  show during its own sweeps only;
- errors/<node>/position_mm, errors/<node>/orientation_deg: estimated vs true (time series);
- series/<name>: any other scalar series of the Animation (e.g. the occlusion study's).
Everything time-varying goes in with send_columns (one call per entity).  Rerun takes x-first
quaternions: xyzw() is the only reordering here.
"""
from __future__ import annotations

import numpy as np

from .animation import Animation
from lighthouse.files import atomic_path
from lighthouse.geometry import quat_wxyz_to_xyzw

# MuJoCo geom type codes (mjtGeom)
PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX = 0, 2, 3, 4, 5, 6
RAY_COLORS = ([230, 40, 40, 160], [40, 90, 230, 160], [240, 170, 20, 160], [150, 40, 200, 160])


xyzw = quat_wxyz_to_xyzw   # rerun takes x-first quaternions


def _geom_shape(rr, gtype: int, size: np.ndarray, color):
    if gtype == BOX:
        return rr.Boxes3D(half_sizes=[size], colors=[color], fill_mode="solid")
    if gtype == SPHERE:
        return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[color], fill_mode="solid")
    if gtype == ELLIPSOID:
        return rr.Ellipsoids3D(half_sizes=[size[:3]], colors=[color], fill_mode="solid")
    if gtype == CAPSULE:  # rerun's capsule runs from its origin along +z
        return rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]],
                             translations=[[0, 0, -size[1]]], colors=[color])
    if gtype == CYLINDER:
        return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=[color])
    return None


def _name(m, kind, i, prefix):
    import mujoco
    return mujoco.mj_id2name(m, kind, int(i)) or f"{prefix}{int(i)}"


def _time(t):
    import rerun as rr
    return rr.TimeColumn("time", duration=np.asarray(t, float))


def _log_bodies(rec, rr, anim: Animation):
    import mujoco

    m = anim.model
    for g in range(m.ngeom):
        gtype = int(m.geom_type[g])
        if gtype == PLANE:
            continue
        body = _name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g], "body")
        shape = _geom_shape(rr, gtype, m.geom_size[g], (m.geom_rgba[g] * 255).astype(np.uint8))
        if shape is None:
            continue
        entity = f"world/bodies/{body}/{_name(m, mujoco.mjtObj.mjOBJ_GEOM, g, 'geom')}"
        rec.log(entity, rr.Transform3D(translation=m.geom_pos[g],
                                       quaternion=xyzw(m.geom_quat[g])), static=True)
        rec.log(entity, shape, static=True)
    for b in range(1, m.nbody):
        entity = f"world/bodies/{_name(m, mujoco.mjtObj.mjOBJ_BODY, b, 'body')}"
        pos, quat = anim.body_pos[:, b], anim.body_quat[:, b]
        if len(pos) == 1 or (np.ptp(pos, axis=0).max() == 0 and np.ptp(quat, axis=0).max() == 0):
            rec.log(entity, rr.Transform3D(translation=pos[0], quaternion=xyzw(quat[0])),
                    static=True)
        else:
            rec.send_columns(entity, indexes=[_time(anim.t_s)],
                             columns=rr.Transform3D.columns(translation=pos,
                                                            quaternion=xyzw(quat)))


def _log_stations(rec, rr, anim: Animation):
    for st in anim.stations:
        e = f"world/stations/{st.name}"
        rec.log(e, rr.Transform3D(translation=st.pose.position,
                                  quaternion=st.pose.rotation.as_quat()), static=True)
        rec.log(f"{e}/housing", rr.Boxes3D(half_sizes=[[0.04, 0.04, 0.04]],
                                           colors=[[40, 40, 40]], labels=[st.name]),
                static=True)
        rec.log(f"{e}/axes", rr.Arrows3D(vectors=np.eye(3) * 0.3,
                                         colors=[[220, 0, 0], [0, 180, 0], [0, 0, 220]]),
                static=True)


def _log_nodes(rec, rr, anim: Animation):
    half = np.array(anim.node_size) / 2
    for kind, tracks, color in (("nodes_true", anim.nodes_true, [30, 160, 30]),
                                ("nodes_est", anim.nodes_est, [230, 120, 20])):
        for node, tr in tracks.items():
            ok = np.all(np.isfinite(tr.position), axis=1)
            if not ok.any():
                continue
            e = f"world/{kind}/{node}"
            rec.log(f"{e}/board", rr.Boxes3D(half_sizes=[half], colors=[color], labels=[node]),
                    static=True)
            rec.send_columns(e, indexes=[_time(tr.t_s[ok])],
                             columns=rr.Transform3D.columns(translation=tr.position[ok],
                                                            quaternion=xyzw(tr.quat_wxyz[ok])))


def _log_rays(rec, rr, anim: Animation):
    """One LineStrips3D row per slot and station: that slot's segments, or none."""
    if not anim.rays:
        return
    slot_t = np.asarray(anim.slot_times if anim.slot_times is not None
                        else sorted({t for t, _, _ in anim.rays}), float)
    for k, st in enumerate(anim.stations):
        mine = [(t, pts) for t, s, pts in anim.rays if s == k]
        if not mine:
            continue
        at = {int(round(t / 1e-6)): pts for t, pts in mine}
        strips, lengths = [], []
        for t in slot_t:
            pts = at.get(int(round(t / 1e-6)))
            n = 0 if pts is None else len(pts)
            if n:
                seg = np.empty((n, 2, 3))
                seg[:, 0] = st.pose.position
                seg[:, 1] = pts
                strips.extend(seg)
            lengths.append(n)
        rec.send_columns(f"world/rays/{st.name}", indexes=[_time(slot_t)],
                         columns=rr.LineStrips3D.columns(strips=strips).partition(lengths))
        rec.log(f"world/rays/{st.name}", rr.LineStrips3D.from_fields(
            radii=[0.002], colors=[RAY_COLORS[k % len(RAY_COLORS)]]), static=True)


def _log_series(rec, rr, anim: Animation):
    for node in anim.nodes_est:
        if node not in anim.nodes_true:
            continue
        t, dpos, dang = anim.errors(node)
        if len(t):
            rec.send_columns(f"errors/{node}/position_mm", indexes=[_time(t)],
                             columns=rr.Scalars.columns(scalars=dpos))
            rec.send_columns(f"errors/{node}/orientation_deg", indexes=[_time(t)],
                             columns=rr.Scalars.columns(scalars=dang))
    for name, (t, v) in anim.series.items():
        if len(t):
            rec.send_columns(f"series/{name}", indexes=[_time(t)],
                             columns=rr.Scalars.columns(scalars=np.asarray(v, float)))


def write_rrd(anim: Animation, path, app_id: str = "lhtwin") -> None:
    with atomic_path(path) as tmp:   # a viewer never opens half a recording
        _write_rrd(anim, tmp, app_id)


def _write_rrd(anim: Animation, path, app_id: str) -> None:
    import rerun as rr

    rec = rr.RecordingStream(app_id)
    rec.save(str(path))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _log_bodies(rec, rr, anim)
    _log_stations(rec, rr, anim)
    _log_nodes(rec, rr, anim)
    _log_rays(rec, rr, anim)
    _log_series(rec, rr, anim)
    rec.flush()
    if hasattr(rec, "disconnect"):
        rec.disconnect()


def read_rrd_summary(path) -> dict:
    """{entity path: (first time s, last time s) or None if static}, read back with rerun's
    chunk reader (rerun.chunk.RrdReader), e.g. to check a recording in tests."""
    from rerun.chunk import RrdReader

    out: dict[str, tuple[float, float] | None] = {}
    for chunk in RrdReader(str(path)).store().stream():
        e = str(chunk.entity_path)
        if chunk.is_static:
            out.setdefault(e, None)
            continue
        rb = chunk.to_record_batch()
        if "time" not in rb.schema.names:
            out.setdefault(e, None)
            continue
        col = rb.column("time")
        ns = col.cast("int64").to_numpy(zero_copy_only=False) if col.null_count == 0 else \
            col.drop_null().cast("int64").to_numpy(zero_copy_only=False)
        if not len(ns):
            continue
        lo, hi = float(ns.min()) * 1e-9, float(ns.max()) * 1e-9
        prev = out.get(e)
        out[e] = (lo, hi) if prev is None else (min(prev[0], lo), max(prev[1], hi))
    return out
