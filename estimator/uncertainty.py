"""Covariances: the Laplace approximation at the optimum and the Cramer-Rao lower bound.

Parameterisation everywhere: [x, y, z, phi_x, phi_y, phi_z], phi a world-frame rotation
vector with R_true = exp([phi]x) R (m, rad).  `to_euler_covariance` propagates to the paper's
(X, Y, Z, alpha, beta, gamma) through the Euler-rate matrix (rotations.euler_rate_matrix).
"""
from __future__ import annotations

import numpy as np

from .model import MeasurementModel
from .objective import Objective
from .rotations import euler_rate_matrix, log_so3, matrix_to_euler


def data_jacobian(model: MeasurementModel, position, rotation, mask=None) -> np.ndarray:
    """(n, 6) d C / d[position, phi] over the present angles (all if mask is None)."""
    _, j = model.predict_with_jacobian(position, rotation)
    j = j.reshape(-1, 6)
    return j if mask is None else j[np.asarray(mask).reshape(-1)]


def laplace_covariance(obj: Objective, position, rotation) -> np.ndarray:
    """inv(J^T Sigma^-1 J + prior Hessian) at the optimum (Gauss-Newton Hessian)."""
    _, j = obj.residuals_and_jacobian(position, rotation)   # whitened, prior rows included
    return np.linalg.pinv(j.T @ j)


def fisher_information(model: MeasurementModel, position, rotation, sigma_true: float,
                       mask=None) -> np.ndarray:
    j = data_jacobian(model, position, rotation, mask)
    return j.T @ j / sigma_true ** 2


def crlb(model: MeasurementModel, position, rotation, sigma_true: float, mask=None) -> np.ndarray:
    """Cramer-Rao lower bound (6x6) at a true pose for angle noise sigma_true (rad, 1 sigma)."""
    return np.linalg.inv(fisher_information(model, position, rotation, sigma_true, mask))


def euler_jacobian(rotation: np.ndarray) -> np.ndarray:
    """6x6 d[X, Y, Z, alpha, beta, gamma] / d[x, y, z, phi]."""
    e = matrix_to_euler(rotation)
    t = np.eye(6)
    t[3:, 3:] = np.linalg.inv(euler_rate_matrix(e))
    return t


def to_euler_covariance(cov: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    t = euler_jacobian(rotation)
    return t @ cov @ t.T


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
