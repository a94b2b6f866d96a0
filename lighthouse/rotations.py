"""Rotations as plain numpy arrays: 3x3 matrices, w-first unit quaternions, rotation vectors,
the paper's Euler angles.  Every function takes a stack (..., ) of them.

Why hand-written: the team prefers scipy's Rotation, but importing scipy.spatial costs about
0.33 s of CPU, and `lhtwin estimate` on the real headset has 0.70 s in all (libsurvive's time
for the same stream, issue 9), start-up included.  So the base and the estimator keep rotations
as arrays and convert here; scipy's Rotation stays the reference each function is tested equal
to (tests/test_rotations.py), and the floors that want the object build it from these arrays
(lighthouse.geometry.quat_wxyz_to_rotation, StationPose.rotation).

Conventions (docs/design.md): R is world_from_body; quaternions are w-first with w >= 0 (so
that equal rotations compare equal); the paper's (alpha, beta, gamma) are extrinsic x-y-z
angles, R = Rz(gamma) Ry(beta) Rx(alpha) (= scipy's Rotation.from_euler("xyz")); the
estimator's rotation increment is a world-frame rotation vector phi: R' = exp([phi]x) R.
"""
from __future__ import annotations

import functools
import itertools
import math

import numpy as np


def wrap_angle(a):
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a), 2.0 * np.pi)


# ---------------------------------------------------------------- quaternions
def quat_to_matrix(q) -> np.ndarray:
    """(..., 4) w-first quaternions (normalised here) -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    rows = [[1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)],
            [2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)],
            [2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quat(r) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) w-first unit quaternions, w >= 0.

    Shepperd's method: the symmetric 4x4 matrix 4 q q^T is known from R (diagonal from the
    trace and R's diagonal, the rest from sums and differences of R's off-diagonal pairs); its
    row with the largest diagonal entry 4 q_i^2 is the best-conditioned multiple of q."""
    r = np.asarray(r, float)
    d = np.einsum("...ii->...i", r)
    m = np.empty(r.shape[:-2] + (4, 4))
    m[..., 0, 0] = 1.0 + d[..., 0] + d[..., 1] + d[..., 2]
    m[..., 1, 1] = 1.0 + d[..., 0] - d[..., 1] - d[..., 2]
    m[..., 2, 2] = 1.0 - d[..., 0] + d[..., 1] - d[..., 2]
    m[..., 3, 3] = 1.0 - d[..., 0] - d[..., 1] + d[..., 2]
    for i, j, v in ((0, 1, r[..., 2, 1] - r[..., 1, 2]), (0, 2, r[..., 0, 2] - r[..., 2, 0]),
                    (0, 3, r[..., 1, 0] - r[..., 0, 1]), (1, 2, r[..., 0, 1] + r[..., 1, 0]),
                    (1, 3, r[..., 0, 2] + r[..., 2, 0]), (2, 3, r[..., 1, 2] + r[..., 2, 1])):
        m[..., i, j] = m[..., j, i] = v
    best = np.argmax(np.einsum("...ii->...i", m), axis=-1)
    q = np.take_along_axis(m, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


# ---------------------------------------------------------------- rotation vectors
def skew(v) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices: skew(v) @ u = v x u."""
    v = np.asarray(v, float)
    k = np.zeros(v.shape + (3,))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return k


def exp_so3(phi) -> np.ndarray:
    """Rotation matrices of rotation vectors (Rodrigues): (..., 3) -> (..., 3, 3),
    R = I + (sin th / th) K + ((1 - cos th) / th^2) K^2, K = skew(phi), K^2 = phi phi^T - th^2 I.
    One vector in scalar math (the filters' inner loops: 2-3x faster than the array path)."""
    phi = np.asarray(phi, float)
    if phi.shape == (3,):
        x, y, z = phi.tolist()
        th2 = x * x + y * y + z * z
        if th2 < 1e-16:
            a, b = 1.0, 0.5
        else:
            th = math.sqrt(th2)
            a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
        return np.array([[1.0 + b * (x * x - th2), b * x * y - a * z, b * x * z + a * y],
                         [b * x * y + a * z, 1.0 + b * (y * y - th2), b * y * z - a * x],
                         [b * x * z - a * y, b * y * z + a * x, 1.0 + b * (z * z - th2)]])
    th2 = np.einsum("...i,...i->...", phi, phi)[..., None, None]
    small = th2 < 1e-16                 # below: the series I + K + K^2 / 2 is exact in doubles
    th = np.sqrt(np.where(small, 1.0, th2))
    a = np.where(small, 1.0, np.sin(th) / th)
    b = np.where(small, 0.5, (1.0 - np.cos(th)) / (th * th))
    k2 = phi[..., :, None] * phi[..., None, :]
    k2[..., [0, 1, 2], [0, 1, 2]] -= th2[..., 0]
    return a * skew(phi) + b * k2 + np.eye(3)


def log_so3(r) -> np.ndarray:
    """Rotation vectors (angle in [0, pi]) of rotation matrices: (..., 3, 3) -> (..., 3).

    The angle from atan2(sin, cos) (accurate at every angle, where arccos of the trace loses
    half the digits near 0) along R's antisymmetric part, 2 sin(th) axis; near pi, where that
    part vanishes, the axis from the symmetric part, c I + (1 - c) axis axis^T.  One matrix
    away from pi in scalar math (the solvers' and scores' loops)."""
    r = np.asarray(r, float)
    if r.shape == (3, 3):
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r.tolist()
        c = (r00 + r11 + r22 - 1.0) / 2.0
        if c >= -0.999:
            wx, wy, wz = r21 - r12, r02 - r20, r10 - r01
            s2 = math.sqrt(wx * wx + wy * wy + wz * wz)
            f = 0.5 if s2 < 1e-12 else math.atan2(s2 / 2.0, c) / s2
            return np.array([f * wx, f * wy, f * wz])
    w = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                  r[..., 1, 0] - r[..., 0, 1]], axis=-1)
    s2 = np.linalg.norm(w, axis=-1, keepdims=True)                       # 2 sin(th)
    c = (np.einsum("...ii->...", r)[..., None] - 1.0) / 2.0
    th = np.arctan2(s2 / 2.0, c)
    tiny = s2 < 1e-12                   # th / sin th = 1 + th^2 / 6: 1 in doubles below
    out = w * np.where(tiny, 0.5, th / np.where(tiny, 1.0, s2))
    near_pi = c[..., 0] < -0.999        # within ~2.6 degrees of pi
    if np.any(near_pi):
        rn, cn, wn, thn = r[near_pi], c[near_pi], w[near_pi], th[near_pi]
        aat = ((rn + np.swapaxes(rn, -1, -2)) / 2.0 - cn[..., None] * np.eye(3)) / (1.0 - cn[..., None])
        i = np.argmax(np.einsum("...ii->...i", aat), axis=-1)
        axis = np.take_along_axis(aat, i[..., None, None], axis=-1)[..., 0]
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        axis *= np.where(np.einsum("...i,...i->...", axis, wn) < 0.0, -1.0, 1.0)[..., None]
        out[near_pi] = thn * axis
    return out


# ---------------------------------------------------------------- Euler angles (the paper's)
def euler_to_matrix(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """R = Rz(gamma) Ry(beta) Rx(alpha)  (= Rotation.from_euler("xyz", [a, b, g])); one
    rotation (3, 3): the Nelder-Mead objective's inner loop."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    cb, sb = np.cos(beta), np.sin(beta)
    cg, sg = np.cos(gamma), np.sin(gamma)
    return np.array([
        [cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa],
        [sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa],
        [-sb, cb * sa, cb * ca],
    ])


def matrix_to_euler(r: np.ndarray) -> np.ndarray:
    """Inverse of euler_to_matrix, beta in [-pi/2, pi/2]; (..., 3, 3) -> (..., 3)."""
    r = np.asarray(r, float)
    beta = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    alpha = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    gamma = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([alpha, beta, gamma], axis=-1)


def euler_rate_matrix(euler: np.ndarray) -> np.ndarray:
    """E with phi = E d(alpha, beta, gamma): world-frame rotation per Euler-angle change.

    Columns: the world directions of the x axis after Ry Rz, of Rz's y axis, and world z.
    Singular at beta = +-90 degrees (gimbal lock of this Euler order).  (..., 3) -> (..., 3, 3).
    """
    euler = np.asarray(euler, float)
    b, g = euler[..., 1], euler[..., 2]
    e = np.zeros(euler.shape[:-1] + (3, 3))
    e[..., 0, 0], e[..., 0, 1] = np.cos(g) * np.cos(b), -np.sin(g)
    e[..., 1, 0], e[..., 1, 1] = np.sin(g) * np.cos(b), np.cos(g)
    e[..., 2, 0], e[..., 2, 2] = -np.sin(b), 1.0
    return e


def euler_rate_matrix_inverse(euler: np.ndarray) -> np.ndarray:
    """E^-1 of euler_rate_matrix in closed form, d(alpha, beta, gamma) = E^-1 phi:
    [[cg / cb, sg / cb, 0], [-sg, cg, 0], [cg tb, sg tb, 1]] (solving phi = E de row by
    row).  Infinite at beta = +-90 degrees.  (..., 3) -> (..., 3, 3)."""
    euler = np.asarray(euler, float)
    b, g = euler[..., 1], euler[..., 2]
    cg, sg, cb, tb = np.cos(g), np.sin(g), np.cos(b), np.tan(b)
    e = np.zeros(euler.shape[:-1] + (3, 3))
    e[..., 0, 0], e[..., 0, 1] = cg / cb, sg / cb
    e[..., 1, 0], e[..., 1, 1] = -sg, cg
    e[..., 2, 0], e[..., 2, 1], e[..., 2, 2] = cg * tb, sg * tb, 1.0
    return e


# ---------------------------------------------------------------- fits and groups
def align_vectors(a, b) -> np.ndarray:
    """The rotation R (3, 3) that best maps the vectors b (N, 3) onto a (N, 3): a_i ~ R b_i
    (scipy's Rotation.align_vectors, unweighted).  N >= 2: Kabsch (the SVD of sum a_i b_i^T,
    a reflection turned into the nearest rotation); N = 1: the smallest rotation taking the
    direction of b onto that of a (about b x a; by pi about an axis normal to a when they are
    opposite)."""
    a = np.atleast_2d(np.asarray(a, float))
    b = np.atleast_2d(np.asarray(b, float))
    if a.shape != b.shape or a.shape[-1] != 3:
        raise ValueError(f"align_vectors: a {a.shape} and b {b.shape}, want the same (N, 3)")
    if len(a) > 1:
        u, _, vh = np.linalg.svd(a.T @ b)
        if np.linalg.det(u @ vh) < 0:
            u[:, -1] = -u[:, -1]
        return u @ vh
    na, nb = np.linalg.norm(a[0]), np.linalg.norm(b[0])
    if na == 0 or nb == 0:
        raise ValueError("align_vectors: cannot align a zero-length vector")
    ua, ub = a[0] / na, b[0] / nb
    axis = np.cross(ub, ua)
    s = np.linalg.norm(axis)
    theta = np.arctan2(s, ua @ ub)
    if s == 0.0:
        if theta == 0.0:
            return np.eye(3)
        axis = np.cross(np.eye(3)[np.argmin(np.abs(ua))], ua)   # opposite: any normal axis
        s = np.linalg.norm(axis)
    return exp_so3(axis * (theta / s))


@functools.lru_cache(maxsize=1)
def octahedral_group() -> np.ndarray:
    """The 24 rotations of the cube (scipy's Rotation.create_group("O")), (24, 3, 3), read-only:
    the signed permutation matrices of determinant +1."""
    out = [np.diag(signs)[list(perm)] for perm in itertools.permutations(range(3))
           for signs in itertools.product((1.0, -1.0), repeat=3)]
    group = np.array([m for m in out if np.linalg.det(m) > 0])
    group.flags.writeable = False
    return group
