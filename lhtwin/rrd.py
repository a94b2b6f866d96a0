"""Write an Animation as a rerun recording (.rrd), opened with `rerun FILE`.

Entities: world/bodies/<body> (time-varying transforms, geoms as static shapes below),
world/stations/<name>, world/nodes_true/<node> and world/nodes_est/<node> (boxes),
world/rays/<station> (the visible sweeps as line segments), errors/<node>/... (time series).
Rerun takes x-first quaternions: the conversion is the one in lhtwin.geometry.
"""
from __future__ import annotations

import numpy as np

from .animation import Animation

# MuJoCo geom type codes (mjtGeom)
PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX = 0, 2, 3, 4, 5, 6


def xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    return np.asarray(q_wxyz)[..., [1, 2, 3, 0]]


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


def write_rrd(anim: Animation, path, app_id: str = "lhtwin") -> None:
    import mujoco
    import rerun as rr

    rec = rr.RecordingStream(app_id)
    rec.save(str(path))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    m = anim.model
    for g in range(m.ngeom):
        gtype = int(m.geom_type[g])
        if gtype == PLANE:
            continue
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) or f"body{m.geom_bodyid[g]}"
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
        shape = _geom_shape(rr, gtype, m.geom_size[g], (m.geom_rgba[g] * 255).astype(np.uint8))
        if shape is None:
            continue
        entity = f"world/bodies/{body}/{name}"
        rec.log(entity, rr.Transform3D(translation=m.geom_pos[g], quaternion=xyzw(m.geom_quat[g])),
                static=True)
        rec.log(entity, shape, static=True)
    times = rr.TimeColumn("time", duration=anim.t_s)
    for b in range(1, m.nbody):
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"
        rec.send_columns(f"world/bodies/{body}", indexes=[times],
                         columns=rr.Transform3D.columns(translation=anim.body_pos[:, b],
                                                        quaternion=xyzw(anim.body_quat[:, b])))
    for st in anim.stations:
        q = st.pose.rotation.as_quat()
        rec.log(f"world/stations/{st.name}", rr.Transform3D(translation=st.pose.position, quaternion=q),
                static=True)
        rec.log(f"world/stations/{st.name}/housing",
                rr.Boxes3D(half_sizes=[[0.04, 0.04, 0.04]], colors=[[40, 40, 40]],
                           labels=[st.name]), static=True)
        rec.log(f"world/stations/{st.name}/axes", rr.TransformAxes3D(0.3) if hasattr(rr, "TransformAxes3D")
                else rr.Arrows3D(vectors=np.eye(3) * 0.3), static=True)
    half = np.array(anim.node_size) / 2
    for kind, tracks, color in (("nodes_true", anim.nodes_true, [30, 160, 30]),
                                ("nodes_est", anim.nodes_est, [230, 120, 20])):
        for node, tr in tracks.items():
            ok = np.all(np.isfinite(tr.position), axis=1)
            if not ok.any():
                continue
            rec.log(f"world/{kind}/{node}/board", rr.Boxes3D(half_sizes=[half], colors=[color],
                                                             labels=[node]), static=True)
            rec.send_columns(f"world/{kind}/{node}", indexes=[rr.TimeColumn("time", duration=tr.t_s[ok])],
                             columns=rr.Transform3D.columns(translation=tr.position[ok],
                                                            quaternion=xyzw(tr.quat_wxyz[ok])))
    for t, station, points in anim.rays:
        rec.set_time("time", duration=t)
        origin = anim.stations[station].pose.position
        rec.log(f"world/rays/{anim.stations[station].name}",
                rr.LineStrips3D([[origin, p] for p in points], radii=[0.002],
                                colors=[[250, 40, 40, 120]]))
    for node in anim.nodes_est:
        if node not in anim.nodes_true:
            continue
        t, dpos, dang = anim.errors(node)
        if len(t):
            col = [rr.TimeColumn("time", duration=t)]
            rec.send_columns(f"errors/{node}/position_mm", indexes=col,
                             columns=rr.Scalars.columns(scalars=dpos))
            rec.send_columns(f"errors/{node}/orientation_deg", indexes=col,
                             columns=rr.Scalars.columns(scalars=dang))
    rec.flush()
    rec.disconnect() if hasattr(rec, "disconnect") else None
