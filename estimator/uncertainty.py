"""Covariances: the Laplace approximation at the optimum and the Cramer-Rao lower bound.

Parameterisation everywhere: [x, y, z, phi_x, phi_y, phi_z], phi a world-frame rotation
vector with R_true = exp([phi]x) R (m, rad).  `to_euler_covariance` propagates to the paper's
(X, Y, Z, alpha, beta, gamma) through the Euler-rate matrix (rotations.euler_rate_matrix).
"""
from __future__ import annotations

import numpy as np

from .model import MeasurementModel
from .objective import Objective
from .rotations import euler_rate_matrix_inverse, log_so3, matrix_to_euler


def data_jacobian(model: MeasurementModel, position, rotation, mask=None) -> np.ndarray:
    """(m, 6) d C / d[position, phi] over the present angles (all if mask is None)."""
    _, j = model.predict_with_jacobian(position, rotation)
    j = j.reshape(-1, 6)
    return j if mask is None else j[np.asarray(mask).reshape(-1)]


def _masked_jacobians(model: MeasurementModel, positions, rotations, masks=None) -> np.ndarray:
    """(n, m, 6) for n poses: rows of absent angles zeroed (they add nothing to J^T J)."""
    p = np.asarray(positions, float).reshape(-1, 3)
    r = np.asarray(rotations, float).reshape(-1, 3, 3)
    _, j = model.predict_with_jacobian(p, r)
    j = j.reshape(len(p), -1, 6)
    if masks is not None:
        j = j * np.asarray(masks, bool).reshape(len(p), -1)[..., None]
    return j


def laplace_covariance(obj: Objective, position, rotation) -> np.ndarray:
    """inv(J^T Sigma^-1 J + prior Hessian) at the optimum (Gauss-Newton Hessian)."""
    _, j = obj.residuals_and_jacobian(position, rotation)   # whitened, prior rows included
    return np.linalg.pinv(j.T @ j)


def fisher_information(model: MeasurementModel, position, rotation, sigma_true: float,
                       mask=None) -> np.ndarray:
    """J^T J / sigma^2 over the present angles: (6, 6) for one pose, (n, 6, 6) for n poses
    (position (n, 3), rotation (n, 3, 3), mask (n, P, S, 2) or None)."""
    single = np.ndim(position) == 1
    j = _masked_jacobians(model, position, rotation,
                          None if mask is None else np.asarray(mask)[None] if single else mask)
    f = np.swapaxes(j, -1, -2) @ j / sigma_true ** 2
    return f[0] if single else f


def crlb(model: MeasurementModel, position, rotation, sigma_true: float, mask=None) -> np.ndarray:
    """Cramer-Rao lower bound (6x6, or (n, 6, 6) for n poses) at true poses for angle noise
    sigma_true (rad, 1 sigma)."""
    return np.linalg.inv(fisher_information(model, position, rotation, sigma_true, mask))


def euler_jacobian(rotation: np.ndarray) -> np.ndarray:
    """6x6 d[X, Y, Z, alpha, beta, gamma] / d[x, y, z, phi]; (n, 6, 6) for (n, 3, 3)."""
    rotation = np.asarray(rotation, float)
    t = np.zeros(rotation.shape[:-2] + (6, 6))
    t[..., :3, :3] = np.eye(3)
    t[..., 3:, 3:] = euler_rate_matrix_inverse(matrix_to_euler(rotation))
    return t


def to_euler_covariance(cov: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    t = euler_jacobian(rotation)
    return t @ cov @ np.swapaxes(t, -1, -2)


def per_dof_sigma(cov: np.ndarray, rotation: np.ndarray | None = None) -> dict:
    """1-sigma per degree of freedom; in (X, Y, Z, alpha, beta, gamma) if rotation is given."""
    c = to_euler_covariance(cov, rotation) if rotation is not None else cov
    s = np.sqrt(np.clip(np.diag(c), 0, None))
    names = ("X", "Y", "Z", "alpha", "beta", "gamma") if rotation is not None else \
        ("x", "y", "z", "phi_x", "phi_y", "phi_z")
    return dict(zip(names, map(float, s)))


def pose_error(position, rotation, true_position, true_rotation) -> np.ndarray:
    """e = [p - p_true, log(R R_true^T)] in the covariance's parameterisation."""
    return np.concatenate([np.asarray(position) - np.asarray(true_position),
                           log_so3(np.asarray(rotation) @ np.asarray(true_rotation).T)])


def nees(error: np.ndarray, cov: np.ndarray) -> float:
    """Normalised estimation error squared e^T P^-1 e (chi-square with 6 dof if consistent)."""
    e = np.asarray(error, float)
    return float(e @ np.linalg.solve(cov, e))


__all__ = ["laplace_covariance", "crlb", "fisher_information", "euler_jacobian",
           "to_euler_covariance", "per_dof_sigma", "pose_error", "nees", "data_jacobian"]
