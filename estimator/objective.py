"""The negative log posterior of the paper's eq. 1-4, shared by every solver.

nll(P) = 0.5 * sum over present angles of wrap(M - C(P))^2 / sigma^2  +  0.5 * |r_prior(P)|^2

i.e. Sigma = sigma^2 I with sigma the angle noise (docs/estimator.md explains the reading of
the paper's "Sigma = sigma I"); the normalising constants are dropped.
"""
from __future__ import annotations

import numpy as np

from .model import MeasurementModel
from .prior import Prior
from .rotations import wrap_angle


class Objective:
    """One measurement's posterior, ready for the solvers (mask and flat arrays cached)."""

    def __init__(self, model: MeasurementModel, angles: np.ndarray, sigma: float,
                 prior: Prior | None = None):
        angles = np.asarray(angles, float)
        if angles.shape != model.shape:
            raise ValueError(f"angles shape {angles.shape} does not match the model {model.shape}")
        self.model = model
        self.sigma = float(sigma)
        self.prior = prior if prior is not None else Prior.none()
        self.mask = ~np.isnan(angles)
        self.flat_mask = self.mask.reshape(-1)
        self.m = angles.reshape(-1)[self.flat_mask]          # (n,)
        self.n = int(self.flat_mask.sum())
        self._idx = np.flatnonzero(self.flat_mask)
        self._all = self.n == self.flat_mask.size            # nothing missing: no selection
        self._inv_sigma = 1.0 / self.sigma
        self._neg_inv_sigma = -1.0 / self.sigma

    def data_residuals(self, position, rotation) -> np.ndarray:
        """Whitened residuals wrap(M - C) / sigma over the present angles."""
        c = self.model.predict(position, rotation).reshape(-1)[self.flat_mask]
        return wrap_angle(self.m - c) / self.sigma

    def residuals_and_jacobian(self, position, rotation):
        """Whitened residuals (data then prior) and their Jacobian d r / d[position, phi]."""
        c, j = self.model.predict_with_jacobian(position, rotation)
        c, j = c.reshape(-1), j.reshape(-1, 6)
        if not self._all:
            c, j = c[self._idx], j[self._idx]
        d = self.m - c
        r = (np.pi - np.mod(np.pi - d, 2.0 * np.pi)) * self._inv_sigma   # wrap_angle
        jac = j * self._neg_inv_sigma
        if self.prior.active:
            rp, jp = self.prior.residuals(position, rotation, jacobian=True)
            r = np.concatenate([r, rp])
            jac = np.vstack([jac, jp])
        return r, jac

    def nll(self, position, rotation) -> float:
        r = self.data_residuals(position, rotation)
        return 0.5 * float(r @ r) + self.prior.nll(position, rotation)

    def rms_residual(self, position, rotation) -> float:
        r = self.data_residuals(position, rotation) * self.sigma
        return float(np.sqrt(np.mean(r * r))) if self.n else np.nan
