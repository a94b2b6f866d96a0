"""Small rotation helpers in plain numpy (fast for the solvers' inner loops).

Convention (docs/design.md): the paper's (alpha, beta, gamma) are extrinsic x-y-z angles,
R = Rz(gamma) Ry(beta) Rx(alpha), identical to scipy's Rotation.from_euler("xyz").
The estimator's rotation increment is a world-frame rotation vector phi: R' = exp([phi]x) R.
"""
from __future__ import annotations

import numpy as np

from lighthouse.geometry import wrap_angle  # noqa: F401  (defined once, there; used across estimator/)


def skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector phi (Rodrigues)."""
    th2 = float(phi @ phi)
    k = skew(phi)
    if th2 < 1e-16:
        return np.eye(3) + k + 0.5 * (k @ k)
    th = np.sqrt(th2)
    return np.eye(3) + (np.sin(th) / th) * k + ((1.0 - np.cos(th)) / th2) * (k @ k)


def log_so3(r: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (angle in [0, pi])."""
    c = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(c)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if th < 1e-7:
        return 0.5 * w
    if np.pi - th < 1e-4:  # near pi: from the symmetric part
        b = (r + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(b)))
        axis = b[:, i] / np.sqrt(b[i, i])
        if axis @ w < 0:
            axis = -axis
        return th * axis
    return th / (2.0 * np.sin(th)) * w


def euler_to_matrix(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """R = Rz(gamma) Ry(beta) Rx(alpha)  (= Rotation.from_euler("xyz", [a, b, g]))."""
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

