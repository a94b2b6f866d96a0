"""The pose prior P(P) of the paper's eq. 2, as whitened residuals (so LM takes it as is).

-log P(P) = 0.5 * sum(r_prior^2) + const, with
- an *upright cone*: r = max(0, tilt - cone) / width, tilt = angle between the node's z axis
  and world up.  Zero inside the cone, so it does not bias any pose inside; grows
  quadratically (in nats) outside.  It is what the paper means by "the array will always be
  oriented in an upright orientation", and it can pick between mirror solutions.
- optionally a broad Gaussian on the position, r = (p - mean) / sigma.
Everything off: Prior.none().
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Prior:
    upright_cone_deg: float | None = None   # half-angle of the cone around world up; None = off
    upright_width_deg: float = 5.0          # 1 "sigma" of the penalty beyond the cone edge
    position_mean: tuple[float, float, float] | None = None
    position_sigma_m: float | None = None   # None = no position prior

    @staticmethod
    def none() -> "Prior":
        return Prior()

    @staticmethod
    def upright(cone_deg: float, width_deg: float = 5.0) -> "Prior":
        return Prior(upright_cone_deg=cone_deg, upright_width_deg=width_deg)

    @property
    def active(self) -> bool:
        return self.upright_cone_deg is not None or self.position_sigma_m is not None

    @property
    def n_residuals(self) -> int:
        return (1 if self.upright_cone_deg is not None else 0) + \
            (3 if self.position_sigma_m is not None else 0)

    def describe(self) -> str:
        parts = []
        if self.upright_cone_deg is not None:
            parts.append(f"upright cone {self.upright_cone_deg:g} deg")
        if self.position_sigma_m is not None:
            parts.append(f"position N({list(self.position_mean)}, {self.position_sigma_m:g} m)")
        return ", ".join(parts) or "none"

    def tilt(self, rotation: np.ndarray) -> float:
        return float(np.arccos(np.clip(rotation[2, 2], -1.0, 1.0)))

    def residuals(self, position: np.ndarray, rotation: np.ndarray,
                  jacobian: bool = False):
        """r (k,) and, if asked, dr/d[position, phi_world] (k, 6): residuals_batch of one."""
        r, j = self.residuals_batch(np.asarray(position, float)[None],
                                    np.asarray(rotation, float)[None])
        return (r[0], j[0]) if jacobian else r[0]

    def nll(self, position, rotation) -> float:
        if not self.active:
            return 0.0
        r = self.residuals(position, rotation)
        return 0.5 * float(r @ r)

    def residuals_batch(self, position: np.ndarray, rotation: np.ndarray):
        """Batched residuals: position (N, 3), rotation (N, 3, 3) -> r (N, k), J (N, k, 6)."""
        n_batch = position.shape[0]
        rs, js = [], []
        if self.upright_cone_deg is not None:
            cone, width = np.radians(self.upright_cone_deg), np.radians(self.upright_width_deg)
            n = rotation[:, :, 2]
            excess = np.arccos(np.clip(n[:, 2], -1.0, 1.0)) - cone
            out = excess > 0
            rs.append(np.where(out, excess, 0.0)[:, None] / width)
            s = np.maximum(np.hypot(n[:, 0], n[:, 1]), 1e-12)
            j = np.zeros((n_batch, 1, 6))
            j[:, 0, 3] = np.where(out, -n[:, 1] / s, 0.0) / width
            j[:, 0, 4] = np.where(out, n[:, 0] / s, 0.0) / width
            js.append(j)
        if self.position_sigma_m is not None:
            mean = np.zeros(3) if self.position_mean is None else np.asarray(self.position_mean)
            rs.append((position - mean) / self.position_sigma_m)
            j = np.zeros((n_batch, 3, 6))
            j[:, :, :3] = np.eye(3) / self.position_sigma_m
            js.append(j)
        if not rs:
            return np.zeros((n_batch, 0)), np.zeros((n_batch, 0, 6))
        return np.concatenate(rs, axis=1), np.concatenate(js, axis=1)
