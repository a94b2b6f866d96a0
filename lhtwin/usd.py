"""Write an Animation as a USD stage (.usda text or .usdc binary) with usd-core.

/World/Bodies/<body>: an Xform per body with time-sampled translate and orient, its geoms as
child primitives (Cube, Sphere, Capsule, Cylinder) with static local transforms; so a frame
costs a few numbers per body, not a tessellated mesh.  /World/Stations/<name>,
/World/NodesTrue/<node> and /World/NodesEst/<node> likewise.  Time codes are slot-rate
samples: timeCodesPerSecond is the sample rate of the animation.  Z up, metres.
"""
from __future__ import annotations

import re

import numpy as np

from .animation import Animation
from .rrd import BOX, CAPSULE, CYLINDER, ELLIPSOID, PLANE, SPHERE


def _name(text: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_]", "_", text)
    return s if s and not s[0].isdigit() else f"_{s}"


def _set_static_pose(xf, pos, quat_wxyz):
    from pxr import Gf, UsdGeom

    api = UsdGeom.Xformable(xf)
    api.AddTranslateOp().Set(Gf.Vec3d(*map(float, pos)))
    w, x, y, z = map(float, quat_wxyz)
    api.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(w, x, y, z))


def _animate(xf, times_code, pos, quat_wxyz):
    from pxr import Gf, UsdGeom

    api = UsdGeom.Xformable(xf)
    t_op = api.AddTranslateOp()
    r_op = api.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
    for tc, p, q in zip(times_code, pos, quat_wxyz):
        if not np.all(np.isfinite(p)):
            continue
        t_op.Set(Gf.Vec3d(*map(float, p)), float(tc))
        r_op.Set(Gf.Quatd(*map(float, q)), float(tc))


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


def write_usd(anim: Animation, path) -> None:
    import mujoco
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    rate = round(1.0 / float(np.median(np.diff(anim.t_s))), 6) if len(anim.t_s) > 1 else 30.0
    codes = np.round((anim.t_s - anim.t_s[0]) * rate)
    stage.SetTimeCodesPerSecond(rate)
    stage.SetStartTimeCode(float(codes[0]) if len(codes) else 0.0)
    stage.SetEndTimeCode(float(codes[-1]) if len(codes) else 0.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    m = anim.model
    UsdGeom.Scope.Define(stage, "/World/Bodies")
    body_paths = {}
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
        xf = UsdGeom.Xform.Define(stage, f"/World/Stations/{_name(st.name)}")
        q = st.pose.rotation.as_quat()
        _set_static_pose(xf, st.pose.position, [q[3], q[0], q[1], q[2]])
        _geom_prim(stage, f"/World/Stations/{_name(st.name)}/housing", BOX,
                   np.array([0.04, 0.04, 0.04]), np.array([0.15, 0.15, 0.15, 1]))
    half = np.array(anim.node_size) / 2
    for scope, tracks, rgba in (("NodesTrue", anim.nodes_true, (0.1, 0.6, 0.1, 1)),
                                ("NodesEst", anim.nodes_est, (0.9, 0.45, 0.1, 1))):
        UsdGeom.Scope.Define(stage, f"/World/{scope}")
        for node, tr in tracks.items():
            p = f"/World/{scope}/{_name(node)}"
            xf = UsdGeom.Xform.Define(stage, p)
            _animate(xf, np.round((tr.t_s - anim.t_s[0]) * rate), tr.position, tr.quat_wxyz)
            _geom_prim(stage, f"{p}/board", BOX, half, np.array(rgba))
    stage.GetRootLayer().Save()
