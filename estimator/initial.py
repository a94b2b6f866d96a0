"""A start from the angles alone: sweep planes -> photodiode points -> rigid fit.

Each angle puts its photodiode on a plane through the station's rotor centre: azimuth theta
(atan2(y, x) = theta in the station frame) on the plane with normal (-sin theta, cos theta, 0),
elevation phi (atan2(z, x) = phi) on the plane with normal (-sin phi, 0, cos phi).  A photodiode
on 3 or more independent planes is triangulated by linear least squares.  The planes use the
ideal model; the calibration (a few mrad) is then undone once by re-triangulating with the
angles corrected by (ideal - measured) at the first points.  With 3 or more non-collinear
triangulated photodiodes, a Kabsch fit (rotations.align_vectors) gives the rig's pose, which is
unique.  Otherwise `multi_starts` lays out starts for the solver to explore.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from lighthouse.geometry import ideal_angles
from .model import MeasurementModel
from .rotations import align_vectors, exp_so3, octahedral_group

# A photodiode counts as triangulated when its planes' normals span 3D with the smallest
# singular value at least this fraction of the largest (~1 degree of independence).
PLANE_RANK_RTOL = 0.02
# Triangulated photodiodes are collinear (the rotation about their line undetermined) when the
# body points' second singular value is below this fraction of the largest.
COLLINEAR_RTOL = 1e-3


@dataclass
class Start:
    position: np.ndarray
    rotation: np.ndarray       # 3x3
    method: str                # "triangulation" | "multi-start"
    points: np.ndarray         # (P, 3) triangulated world points, NaN where not
    n_triangulated: int
    stage: int = 1             # 2: a grid start tried only if the first stage decides nothing


def _planes(model: MeasurementModel, angles: np.ndarray):
    """World-frame unit normals (P, S, 2, 3) and offsets (P, S, 2): n . p = d."""
    az, el = angles[..., 0], angles[..., 1]
    n_s = np.zeros(angles.shape + (3,))
    n_s[..., 0, 0], n_s[..., 0, 1] = -np.sin(az), np.cos(az)
    n_s[..., 1, 0], n_s[..., 1, 2] = -np.sin(el), np.cos(el)
    n_w = np.einsum("sij,pskj->pski", model.st_rot, n_s)   # R_s n_s
    d = np.einsum("pski,si->psk", n_w, model.st_pos)
    return n_w, d


def triangulate(model: MeasurementModel, angles: np.ndarray) -> np.ndarray:
    """(P, 3) world points from the ideal sweep planes, NaN where fewer than 3 independent."""
    n_w, d = _planes(model, np.nan_to_num(angles))
    present = ~np.isnan(angles)                               # (P, S, 2)
    out = np.full((model.n_pd, 3), np.nan)
    for i in range(model.n_pd):   # a handful of photodiodes: 3x3 solves, cheap
        a = n_w[i][present[i]]
        if len(a) < 3:
            continue
        s = np.linalg.svd(a, compute_uv=False)
        if s[2] < PLANE_RANK_RTOL * s[0]:
            continue
        out[i] = np.linalg.lstsq(a, d[i][present[i]], rcond=None)[0]
    return out


def triangulate_calibrated(model: MeasurementModel, angles: np.ndarray) -> np.ndarray:
    pts = triangulate(model, angles)
    if model.cal is None:
        return pts
    ok = ~np.isnan(pts[:, 0])
    if not ok.any():
        return pts
    ps = model.station_points(pts[ok])
    corrected = angles.copy()
    corrected[ok] += ideal_angles(ps) - model.angle_model(ps)
    pts2 = triangulate(model, corrected)
    return np.where(np.isnan(pts2), pts, pts2)


def rigid_fit(body: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position, R) with world ~ position + R body (Kabsch via align_vectors)."""
    cb, cw = body.mean(axis=0), world.mean(axis=0)
    R = align_vectors(world - cw, body - cb)
    return cw - R @ cb, R


def triangulation_start(model: MeasurementModel, angles: np.ndarray) -> Start | None:
    pts = triangulate_calibrated(model, angles)
    ok = ~np.isnan(pts[:, 0])
    n = int(ok.sum())
    if n < 3:
        return None
    body = model.pd[ok]
    s = np.linalg.svd(body - body.mean(axis=0), compute_uv=False)
    if s[1] <= COLLINEAR_RTOL * s[0]:  # collinear (or coincident): rotation undetermined
        return None
    p, R = rigid_fit(body, pts[ok])
    return Start(p, R, "triangulation", pts, n)


# The grid is searched in two stages: its first GRID_FIRST_STAGE orientations at each centre
# guess, then the rest unless the first stage has proved the measurement ambiguous
# (api.ambiguity_proven: more starts could only add minima).  Measured on the 20 s gait and
# the real headset: the first 8 find both exact solutions of every such 6-angle cycle.
GRID_FIRST_STAGE = 8


@lru_cache(maxsize=1)
def _rotation_grid() -> np.ndarray:
    """(24, 3, 3) orientations: 6 directions of the node z axis x 4 turns about it (the cube
    group), rotated by a fixed oblique offset so that no start sits on a symmetry of the
    scene.  Computed once (read-only)."""
    grid = exp_so3(np.array([0.3, -0.2, 0.25])) @ octahedral_group()
    grid.setflags(write=False)
    return grid


def _centre_guess(model: MeasurementModel, angles: np.ndarray, pts: np.ndarray) -> list[np.ndarray]:
    """Candidate world positions of the array centre."""
    ok = ~np.isnan(pts[:, 0])
    if ok.any():
        return [pts[ok].mean(axis=0)]
    present = ~np.isnan(angles)
    # planes from two or more stations: every sweep plane passes within the array's size of
    # its centre, so their least-squares point is its place (one station's planes all meet
    # at its rotor and leave the depth open: the rays below)
    if present.any(axis=(0, 2)).sum() >= 2:
        n_w, d = _planes(model, np.nan_to_num(angles))
        a, b = n_w[present], d[present]
        sv = np.linalg.svd(a, compute_uv=False)
        if len(a) >= 3 and sv[2] > PLANE_RANK_RTOL * sv[0]:
            return [np.linalg.lstsq(a, b, rcond=None)[0]]
    full = present.all(axis=2)                  # (P, S): both angles of that station
    counts = full.sum(axis=0)
    s = int(np.argmax(counts))
    if counts[s] == 0:
        s = int(np.argmax(present.sum(axis=(0, 2))))
        return [model.st_pos[s] + model.st_rot[s][:, 0] * d for d in (1.5, 3.0)]
    a = angles[full[:, s], s]                   # (k, 2) azimuth, elevation
    # ray directions in the station frame: (1, tan az, tan el) normalised
    v = np.stack([np.ones(len(a)), np.tan(a[:, 0]), np.tan(a[:, 1])], axis=1)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    centre_dir = model.st_rot[s] @ (v.mean(axis=0) / np.linalg.norm(v.mean(axis=0)))
    dists = []
    idx = np.flatnonzero(full[:, s])
    for i in range(len(idx)):
        for j in range(i + 1, len(idx)):
            ang = np.arccos(np.clip(v[i] @ v[j], -1, 1))
            if ang > 1e-6:
                dists.append(np.linalg.norm(model.pd[idx[i]] - model.pd[idx[j]]) / ang)
    d_max = min(dists) if dists else 2.0
    return [model.st_pos[s] + centre_dir * d for d in (0.8 * d_max, 0.5 * d_max)]


def _axis_starts(model: MeasurementModel, pts: np.ndarray, ok: np.ndarray) -> list[np.ndarray]:
    """Two photodiodes triangulated: their body vector along its world vector, 12 turns about it."""
    i, j = np.flatnonzero(ok)[:2]
    b = model.pd[j] - model.pd[i]
    w = pts[j] - pts[i]
    base = align_vectors(w[None], b[None])
    axis = w / np.linalg.norm(w)
    out = []
    for k in range(12):
        R = exp_so3(axis * (k * np.pi / 6)) @ base
        out.append(pts[i] - R @ model.pd[i])
        out[-1] = (out[-1], R)
    return out


def multi_starts(model: MeasurementModel, angles: np.ndarray, p3p: bool = True) -> list[Start]:
    """Starts for the exploration: the one-station P3P solutions (p3p_starts) when a station
    sees 3 photodiodes with both angles, else 12 turns about two triangulated photodiodes'
    axis, else the 24-orientation grid at one or two centre guesses (in two stages, `stage`:
    GRID_FIRST_STAGE).  p3p=False: the caller
    has found no P3P solution already."""
    owner, pp, rr = p3p_starts(model, angles[None]) if p3p else ((), (), ())
    if len(owner):
        return [Start(p, R, "p3p", np.full((model.n_pd, 3), np.nan), 0) for p, R in zip(pp, rr)]
    pts = triangulate_calibrated(model, angles)
    ok = ~np.isnan(pts[:, 0])
    n = int(ok.sum())
    if n == 2:
        return [Start(p, R, "multi-start", pts, n) for p, R in _axis_starts(model, pts, ok)]
    grid = _rotation_grid()
    offsets = grid @ model.pd.mean(axis=0)                      # (24, 3) R centroid
    return [Start(c - o, R, "multi-start", pts, n, 1 if k < GRID_FIRST_STAGE else 2)
            for c in _centre_guess(model, angles, pts)
            for k, (o, R) in enumerate(zip(offsets, grid))]


# ---------------------------------------------------------------------------- many at once
def _triangulate_batch(model: MeasurementModel, angles: np.ndarray) -> np.ndarray:
    """triangulate() for (N, P, S, 2) angles at once (normal equations instead of lstsq; the
    same rank test on the planes' normals): (N, P, 3), NaN where not triangulated."""
    n_w, d = _planes_batch(model, np.nan_to_num(angles))
    w = (~np.isnan(angles)).astype(float)[..., None]             # (N, P, S, 2, 1)
    a = (n_w * w).reshape(angles.shape[:2] + (-1, 3))             # (N, P, 2S, 3)
    dd = (d * w[..., 0]).reshape(angles.shape[:2] + (-1,))
    ata = np.swapaxes(a, -1, -2) @ a                              # (N, P, 3, 3)
    atd = (np.swapaxes(a, -1, -2) @ dd[..., None])[..., 0]
    ev = np.linalg.eigvalsh(ata)                                  # ascending: s^2 of a
    count = w[..., 0].reshape(angles.shape[:2] + (-1,)).sum(axis=-1)
    good = (count >= 3) & (ev[..., 0] >= (PLANE_RANK_RTOL ** 2) * ev[..., 2]) & (ev[..., 2] > 0)
    safe = np.where(good[..., None, None], ata, np.eye(3))
    x = np.linalg.solve(safe, np.where(good[..., None], atd, 0.0)[..., None])[..., 0]
    return np.where(good[..., None], x, np.nan)


def _planes_batch(model: MeasurementModel, angles: np.ndarray):
    az, el = angles[..., 0], angles[..., 1]
    n_s = np.zeros(angles.shape + (3,))
    n_s[..., 0, 0], n_s[..., 0, 1] = -np.sin(az), np.cos(az)
    n_s[..., 1, 0], n_s[..., 1, 2] = -np.sin(el), np.cos(el)
    n_w = np.einsum("sij,npskj->npski", model.st_rot, n_s)
    d = np.einsum("npski,si->npsk", n_w, model.st_pos)
    return n_w, d


def triangulation_starts(model: MeasurementModel, angles: np.ndarray, backend: str | None = None):
    """triangulation_start() for (N, P, S, 2) angles at once.  Returns (ok (N,), position
    (N, 3), rotation (N, 3, 3)); ok False where fewer than 3 non-collinear photodiodes were
    triangulated (the caller falls back to the single-measurement path and its multi-start;
    the pose there is no start).  Starts agree with triangulation_start to rounding (the
    solver then removes any difference).  Compiled (estimator/lm_core.c
    lm_triangulation_starts, one call) unless the backend (default lm.BATCH_BACKEND) is
    "numpy", triangulation_starts_numpy, the reference it is tested equal to
    (tests/test_triangulation_core.py)."""
    from . import lm
    if lm.runs_compiled(backend) and len(angles):
        from . import lm_core
        return lm_core.triangulation_starts(model, angles, PLANE_RANK_RTOL, COLLINEAR_RTOL)
    return triangulation_starts_numpy(model, angles)


def triangulation_starts_numpy(model: MeasurementModel, angles: np.ndarray):
    """triangulation_starts in numpy (Kabsch by SVD with the det sign correction)."""
    angles = np.asarray(angles, float)
    pts = _triangulate_batch(model, angles)
    if model.cal is not None:
        okp = ~np.isnan(pts[..., 0])
        ps = model.station_points(np.nan_to_num(pts))             # (N, P, S, 3)
        corr = ideal_angles(ps) - model.angle_model(ps)
        corrected = np.where(okp[..., None, None], angles + corr, angles)
        pts2 = _triangulate_batch(model, corrected)
        pts = np.where(np.isnan(pts2), pts, pts2)
    okp = ~np.isnan(pts[..., 0])                                  # (N, P)
    wgt = okp.astype(float)
    cnt = wgt.sum(axis=1)
    body = model.pd[None]                                         # (1, P, 3)
    cb = (wgt[..., None] * body).sum(axis=1) / np.maximum(cnt, 1)[:, None]
    cw = (wgt[..., None] * np.nan_to_num(pts)).sum(axis=1) / np.maximum(cnt, 1)[:, None]
    bc = (body - cb[:, None]) * wgt[..., None]
    wc = (np.nan_to_num(pts) - cw[:, None]) * wgt[..., None]
    sb = np.linalg.svd(bc, compute_uv=False)                      # collinearity of the body
    ok = (cnt >= 3) & (sb[:, 1] > COLLINEAR_RTOL * sb[:, 0])
    h = np.swapaxes(bc, 1, 2) @ wc                                # sum b w^T
    u, _, vt = np.linalg.svd(h)
    det = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
    dm = np.ones((len(h), 3))
    dm[:, 2] = det
    R = np.swapaxes(vt, 1, 2) @ (dm[..., None] * np.swapaxes(u, 1, 2))
    p = cw - (R @ cb[..., None])[..., 0]
    return ok, p, R


# ---------------------------------------------------------------------------- one station
P3P_GRID = 400     # depth samples of the first photodiode per measurement
# The last sample sits on the boundary s_max = d / sin where a discriminant is 0 by
# construction: a discriminant within P3P_DISC_RTOL d^2 of 0 (its rounding) is 0, real with
# root 0, so that rounding neither decides whether the root where two branches meet is found
# nor moves it by the square root of a rounding error (~1e-8 d).
P3P_DISC_RTOL = 1e-12


def _pick_three(body: np.ndarray, full: np.ndarray) -> np.ndarray:
    """(N, 3) photodiode indices among the full ones spanning the largest body triangle
    (first full one, the one farthest from it, then the largest area); -1 if fewer than 3, or
    if that triangle's area |e01 x e02| is at most COLLINEAR_RTOL |e01|^2 (collinear or
    coincident photodiodes: the rotation about their line undetermined)."""
    N, P = full.shape
    out = np.full((N, 3), -1)
    big = 1e9
    i0 = np.argmax(full, axis=1)
    d1 = np.where(full, np.linalg.norm(body[None] - body[i0][:, None], axis=2), -big)
    i1 = np.argmax(d1, axis=1)
    area = np.linalg.norm(np.cross(body[None] - body[i0][:, None],
                                   body[None] - body[i1][:, None]), axis=2)
    area = np.where(full, area, -big)
    area[np.arange(N), i0] = area[np.arange(N), i1] = -big
    i2 = np.argmax(area, axis=1)
    rows = np.arange(N)
    ok = (full.sum(axis=1) >= 3) & (area[rows, i2] > COLLINEAR_RTOL * d1[rows, i1] ** 2)
    out[ok] = np.stack([i0, i1, i2], axis=1)[ok]
    return out


def p3p_starts(model: MeasurementModel, angles: np.ndarray, backend: str | None = None):
    """Starts from one station alone for (N, P, S, 2) angles: the station seeing most
    photodiodes with both angles gives 3 rays; the poses that put 3 photodiodes on them at
    their body distances (the P3P problem, up to 4 solutions) are found by scanning the first
    photodiode's depth (the other two follow from a quadratic each, 4 branches) for sign
    changes of the third distance's error.  Returns (owner (M,), position (M, 3), rotation
    (M, 3, 3)): every solution of every measurement that has 3 such photodiodes (not
    collinear), owner ascending, each measurement's by branch, then depth.  Compiled
    (estimator/lm_core.c lm_p3p_starts, one call) unless the backend (default
    lm.BATCH_BACKEND) is "numpy", p3p_starts_numpy, the reference it is tested equal to
    (tests/test_p3p_core.py)."""
    from . import lm
    if lm.runs_compiled(backend) and len(angles):
        from . import lm_core
        return lm_core.p3p_starts(model, angles, _p3p_grid(), COLLINEAR_RTOL, P3P_DISC_RTOL)
    return p3p_starts_numpy(model, angles)


def _p3p_grid() -> np.ndarray:
    """The first photodiode's depth samples as fractions of its largest possible depth."""
    return np.linspace(1e-4, 1.0, P3P_GRID)


def p3p_starts_numpy(model: MeasurementModel, angles: np.ndarray):
    """p3p_starts in numpy (the 3 depths of every grid sample and branch as arrays, Kabsch by
    SVD with the det sign correction)."""
    angles = np.asarray(angles, float)
    N = len(angles)
    full = (~np.isnan(angles)).all(axis=3)                    # (N, P, S)
    s = np.argmax(full.sum(axis=1), axis=1)                   # (N,)
    fs = full[np.arange(N), :, s]                             # (N, P)
    idx = _pick_three(model.pd, fs)
    has = idx[:, 0] >= 0
    if model.n_pd < 3 or not has.any():
        return np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3))
    n_ix = np.flatnonzero(has)
    s, idx = s[has], idx[has]
    # world unit rays from station s through each photodiode, ideal model: atan2(y, x) =
    # azimuth and atan2(z, x) = elevation give the station-frame direction (1, tan az, tan el)
    a = angles[n_ix, :, s, :]                                   # (F, P, 2) station s's angles
    v = np.stack([np.ones(a.shape[:-1]), np.tan(a[..., 0]), np.tan(a[..., 1])], axis=-1)
    v /= np.sqrt(np.einsum("fpi,fpi->fp", v, v))[..., None]
    rays = v @ np.swapaxes(model.st_rot[s], 1, 2)                # (F, P, 3) world rays
    u = np.take_along_axis(rays, idx[..., None], axis=1)        # (F, 3, 3)
    b = model.pd[idx]                                          # (F, 3, 3)
    d = lambda i, j: np.linalg.norm(b[:, i] - b[:, j], axis=1)  # noqa: E731
    d12, d13, d23 = d(0, 1), d(0, 2), d(1, 2)
    c12 = np.einsum("fi,fi->f", u[:, 0], u[:, 1])
    c13 = np.einsum("fi,fi->f", u[:, 0], u[:, 2])
    # 1 - cos of the angle between rays 2 and 3 as |u2 - u3|^2 / 2: 1 - u2.u3 would lose to
    # cancellation the digits the near-tangent roots of the scan depend on
    e23 = u[:, 1] - u[:, 2]
    q23 = 0.5 * (e23[:, 0] * e23[:, 0] + e23[:, 1] * e23[:, 1] + e23[:, 2] * e23[:, 2])[:, None]
    sin12 = np.sqrt(np.maximum(1 - c12 ** 2, 1e-30))
    sin13 = np.sqrt(np.maximum(1 - c13 ** 2, 1e-30))
    s_max = np.minimum(np.minimum(d12 / sin12, d13 / sin13), 100.0)
    t = _p3p_grid()
    s1 = s_max[:, None] * t[None]                               # (F, G)
    disc2 = d12[:, None] ** 2 - (s1 * sin12[:, None]) ** 2
    disc3 = d13[:, None] ** 2 - (s1 * sin13[:, None]) ** 2
    tol2, tol3 = P3P_DISC_RTOL * d12[:, None] ** 2, P3P_DISC_RTOL * d13[:, None] ** 2
    r2 = np.sqrt(np.where(disc2 > tol2, disc2, 0.0))
    r3 = np.sqrt(np.where(disc3 > tol3, disc3, 0.0))
    valid = (disc2 >= -tol2) & (disc3 >= -tol3)
    owners, ps, rs = [], [], []
    for sg2 in (1.0, -1.0):
        for sg3 in (1.0, -1.0):
            s2 = s1 * c12[:, None] + sg2 * r2
            s3 = s1 * c13[:, None] + sg3 * r3
            # |s2 u2 - s3 u3| - d23 (unit rays: the law of cosines)
            ds = s2 - s3
            f = np.sqrt(np.maximum(ds * ds + 2.0 * s2 * s3 * q23, 0.0)) - d23[:, None]
            ok = valid & (s2 > 0) & (s3 > 0)
            cross = ok[:, :-1] & ok[:, 1:] & (np.sign(f[:, :-1]) != np.sign(f[:, 1:]))
            fi, gi = np.nonzero(cross)
            if not len(fi):
                continue
            w = f[fi, gi] / (f[fi, gi] - f[fi, gi + 1])           # linear interpolation
            depth = np.stack([s1[fi, gi] + w * (s1[fi, gi + 1] - s1[fi, gi]),
                              s2[fi, gi] + w * (s2[fi, gi + 1] - s2[fi, gi]),
                              s3[fi, gi] + w * (s3[fi, gi + 1] - s3[fi, gi])], axis=1)
            pts = model.st_pos[s[fi]][:, None] + depth[..., None] * u[fi]   # (M, 3, 3)
            p, R = _kabsch_batch(b[fi], pts)
            owners.append(n_ix[fi])
            ps.append(p)
            rs.append(R)
    if not owners:
        return np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3, 3))
    owner = np.concatenate(owners)
    order = np.argsort(owner, kind="stable")
    return owner[order], np.concatenate(ps)[order], np.concatenate(rs)[order]


def _kabsch_batch(body: np.ndarray, world: np.ndarray):
    """(position, R) with world ~ position + R body for (M, k, 3) point sets."""
    cb, cw = body.mean(axis=1), world.mean(axis=1)
    h = np.swapaxes(body - cb[:, None], 1, 2) @ (world - cw[:, None])
    u, _, vt = np.linalg.svd(h)
    det = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
    dm = np.ones((len(h), 3))
    dm[:, 2] = det
    R = np.swapaxes(vt, 1, 2) @ (dm[..., None] * np.swapaxes(u, 1, 2))
    return cw - (R @ cb[..., None])[..., 0], R
