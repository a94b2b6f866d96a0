"""Write an Animation as a USD stage (.usda text or .usdc binary) with usd-core.

/World/Bodies/<body>: an Xform per body with time-sampled translate and orient (world pose;
a body that never moves gets one static value), its geoms as child primitives (Cube, Sphere,
Capsule, Cylinder) with static local transforms: a frame costs seven numbers per body, not a
tessellated mesh.  /World/Stations/<name> (static), /World/NodesTrue/<node> and
/World/NodesEst/<node> (time-sampled; an estimate missing at a sample is simply not sampled
there, and its `visibility` is time-sampled "invisible").  Time codes: timeCodesPerSecond is
the body sample rate; code 0 is the first body sample.  Z up, metres.  Written with pxr
(usd-core); nothing here goes through MuJoCo's own exporter.
"""
from __future__ import annotations

import re

import numpy as np

from lighthouse.files import atomic_path

from .animation import Animation
from .rrd import BOX, CAPSULE, CYLINDER, ELLIPSOID, PLANE, SPHERE


def _name(text: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_]", "_", text)
    return s if s and not s[0].isdigit() else f"_{s}"


def _ops(xf):
    from pxr import UsdGeom

    api = UsdGeom.Xformable(xf)
    return (api.AddTranslateOp(UsdGeom.XformOp.PrecisionFloat),
            api.AddOrientOp(UsdGeom.XformOp.PrecisionFloat))


def _set_static_pose(xf, pos, quat_wxyz):
    from pxr import Gf

    t_op, r_op = _ops(xf)
    t_op.Set(Gf.Vec3f(*map(float, pos)))
    r_op.Set(Gf.Quatf(*map(float, quat_wxyz)))


def _animate(xf, codes, pos, quat_wxyz):
    """Time samples where the pose is finite; one static value if it never changes."""
    from pxr import Gf

    ok = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(quat_wxyz), axis=1)
    codes, pos, quat_wxyz = np.asarray(codes)[ok], pos[ok], quat_wxyz[ok]
    if not len(codes):
        return False
    if len(codes) == 1 or (np.ptp(pos, axis=0).max() == 0 and np.ptp(quat_wxyz, axis=0).max() == 0):
        _set_static_pose(xf, pos[0], quat_wxyz[0])
        return True
    t_op, r_op = _ops(xf)
    p32, q32 = pos.astype(np.float32).tolist(), quat_wxyz.astype(np.float32).tolist()
    for tc, p, q in zip(codes.tolist(), p32, q32):
        t_op.Set(Gf.Vec3f(*p), tc)
        r_op.Set(Gf.Quatf(*q), tc)
    return True


def _geom_prim(stage, path, gtype, size, rgba):
    from pxr import Gf, UsdGeom

    if gtype == BOX:
        prim = UsdGeom.Cube.Define(stage, path)
        prim.CreateSizeAttr(2.0)
        UsdGeom.Xformable(prim).AddScaleOp().Set(Gf.Vec3f(*map(float, size[:3])))
    elif gtype in (SPHERE, ELLIPSOID):
        prim = UsdGeom.Sphere.Define(stage, path)
        prim.CreateRadiusAttr(1.0)
        radii = [size[0]] * 3 if gtype == SPHERE else size[:3]
        UsdGeom.Xformable(prim).AddScaleOp().Set(Gf.Vec3f(*map(float, radii)))
    elif gtype == CAPSULE:
        prim = UsdGeom.Capsule.Define(stage, path)
        prim.CreateRadiusAttr(float(size[0]))
        prim.CreateHeightAttr(float(2 * size[1]))
        prim.CreateAxisAttr("Z")
    elif gtype == CYLINDER:
        prim = UsdGeom.Cylinder.Define(stage, path)
        prim.CreateRadiusAttr(float(size[0]))
        prim.CreateHeightAttr(float(2 * size[1]))
        prim.CreateAxisAttr("Z")
    else:
        return None
    prim.CreateDisplayColorAttr([Gf.Vec3f(*map(float, rgba[:3]))])
    return prim


def _codes(t, t0, rate):
    return np.round((np.asarray(t, float) - t0) * rate)


def write_usd(anim: Animation, path) -> None:
    with atomic_path(path) as tmp:
        tmp.unlink()   # USD creates the layer file itself
        _write_usd(anim, tmp)


def _write_usd(anim: Animation, path) -> None:
    import mujoco
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    t0 = float(anim.t_s[0]) if len(anim.t_s) else 0.0
    rate = round(1.0 / float(np.median(np.diff(anim.t_s))), 6) if len(anim.t_s) > 1 else 60.0
    end_t = max([float(anim.t_s[-1])] + [float(tr.t_s[-1]) for tr in
                                         list(anim.nodes_true.values()) +
                                         list(anim.nodes_est.values()) if len(tr.t_s)])
    stage.SetTimeCodesPerSecond(rate)
    stage.SetFramesPerSecond(rate)
    stage.SetStartTimeCode(0.0)
    stage.SetEndTimeCode(float(_codes(end_t, t0, rate)))
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    m = anim.model
    UsdGeom.Scope.Define(stage, "/World/Bodies")
    body_paths = {}
    codes = _codes(anim.t_s, t0, rate)
    for b in range(1, m.nbody):
        name = _name(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}")
        body_paths[b] = f"/World/Bodies/{name}"
        xf = UsdGeom.Xform.Define(stage, body_paths[b])
        _animate(xf, codes, anim.body_pos[:, b], anim.body_quat[:, b])
    for g in range(m.ngeom):
        gtype, b = int(m.geom_type[g]), int(m.geom_bodyid[g])
        if gtype == PLANE or b == 0:
            continue
        gname = _name(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}")
        holder = UsdGeom.Xform.Define(stage, f"{body_paths[b]}/{gname}")
        _set_static_pose(holder, m.geom_pos[g], m.geom_quat[g])
        _geom_prim(stage, f"{body_paths[b]}/{gname}/shape", gtype, m.geom_size[g], m.geom_rgba[g])
    UsdGeom.Scope.Define(stage, "/World/Stations")
    for st in anim.stations:
        p = f"/World/Stations/{_name(st.name)}"
        xf = UsdGeom.Xform.Define(stage, p)
        q = st.pose.rotation.as_quat()      # x-first (scipy) -> w-first
        _set_static_pose(xf, st.pose.position, [q[3], q[0], q[1], q[2]])
        _geom_prim(stage, f"{p}/housing", BOX, np.array([0.04, 0.04, 0.04]),
                   np.array([0.15, 0.15, 0.15, 1]))
        # the boresight (station x) as a thin bar, so the stage shows where a station looks
        bore = UsdGeom.Xform.Define(stage, f"{p}/boresight")
        _set_static_pose(bore, [0.15, 0, 0], [1, 0, 0, 0])
        _geom_prim(stage, f"{p}/boresight/shape", BOX, np.array([0.15, 0.005, 0.005]),
                   np.array([0.8, 0.1, 0.1, 1]))
    half = np.array(anim.node_size) / 2
    for scope, tracks, rgba in (("NodesTrue", anim.nodes_true, (0.1, 0.6, 0.1, 1)),
                                ("NodesEst", anim.nodes_est, (0.9, 0.45, 0.1, 1))):
        UsdGeom.Scope.Define(stage, f"/World/{scope}")
        for node, tr in tracks.items():
            p = f"/World/{scope}/{_name(node)}"
            xf = UsdGeom.Xform.Define(stage, p)
            c = _codes(tr.t_s, t0, rate)
            _animate(xf, c, tr.position, tr.quat_wxyz)
            ok = np.all(np.isfinite(tr.position), axis=1)
            if scope == "NodesEst" and not ok.all():
                vis = UsdGeom.Imageable(xf).CreateVisibilityAttr()
                change = np.flatnonzero(np.r_[True, ok[1:] != ok[:-1]])
                for i in change:   # held between samples: only the changes are needed
                    vis.Set(UsdGeom.Tokens.inherited if ok[i] else UsdGeom.Tokens.invisible,
                            float(c[i]))
            _geom_prim(stage, f"{p}/board", BOX, half, np.array(rgba))
    stage.GetRootLayer().Save()
