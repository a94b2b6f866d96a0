"""Is a fit as good as the declared errors allow?  The residual test and the real uncertainty.

The errors a pose estimate is told about (`DeclaredErrors`): the angle noise (the angle file's
`angle_noise_sigma_rad`), each station's survey uncertainty (station file
`position_sigma_m`, `orientation_sigma_deg`) and the photodiodes' placement tolerance (rig
file `photodiode_position_sigma_m`); docs/estimator.md.  Linearised at the fit (J the data
Jacobian d angle / d[p, phi], n angles):

  angle errors   e = noise + J_s e_s (each station's pose error, common to its angles)
                       + J_b e_b (each photodiode's position error, common to its angles)
  residual       r = (I - J J+) e           (what the fit cannot absorb)
  pose error     J+ e                        (J+ = (J^T W J)^-1 J^T W, W = 1 / noise variance)

so E[r^T r] and the pose covariance follow from the declared variances.  A fit whose rms
residual is more than CONSISTENCY_K times the expected rms cannot come from those errors: the
setup is wrong (stations or labels swapped, angles in degrees, a rig in mm, channels permuted)
or the minimum is.  With the station errors common to many angles the residual is not
chi-square with n - 6 degrees of freedom; K = 4 keeps a correct pose (a 4-sigma survey error
along the worst direction is a 1e-4 event) and still rejects each of those mistakes
(tests/test_consistency.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import MeasurementModel

CONSISTENCY_K = 4.0
# An ok pose is one whose orientation is known: its 1-sigma orientation uncertainty (largest
# axis of the covariance's rotation block) at most this, so that an error of 10 degrees is a
# 5-sigma event.  A 4 cm array 3 m from stations surveyed to 0.5 deg is not (sd ~20 deg).
MAX_ROTATION_SD_DEG = 2.0
# One decoder tick at 48 MHz over a 60 Hz rotor turn is 2 pi 60 / 48e6 = 7.9 urad; uniform
# rounding of a pulse time to it has sd 7.9 / sqrt(12) = 2.3 urad: the floor of any angle noise.
TICK_ANGLE_SD_RAD = 2.0 * np.pi * 60.0 / 48e6 / np.sqrt(12.0)
DEFAULT_ANGLE_SIGMA_RAD = 65e-6   # Yates 2015 repeatability (lighthouse.config.Noise default)


@dataclass(frozen=True)
class DeclaredErrors:
    angle_sigma_rad: float
    station_position_sigma_m: tuple      # per station of the model
    station_orientation_sigma_rad: tuple
    photodiode_position_sigma_m: float

    @staticmethod
    def of(model: MeasurementModel, angle_sigma_rad: float | None = None) -> "DeclaredErrors":
        """What the model's station and rig files declare, with the angle noise (default: the
        typical 65 urad when the angle file does not state it)."""
        a = DEFAULT_ANGLE_SIGMA_RAD if angle_sigma_rad is None else float(angle_sigma_rad)
        return DeclaredErrors(
            float(np.hypot(a, TICK_ANGLE_SD_RAD)),
            tuple(float(s.position_sigma_m) for s in model.stations),
            tuple(float(np.radians(s.orientation_sigma_deg)) for s in model.stations),
            float(model.node.photodiode_position_sigma_m))


def error_jacobians(model: MeasurementModel, position, rotation, mask):
    """For N fits: the data Jacobian J (N, n, 6) over all P*S*2 angle slots (zero rows where
    an angle is missing), and the sensitivities of the angles to the declared errors:
    stations (N, n, S, 6) [position 3, orientation 3] and photodiodes (N, n, P, 3)."""
    position = np.asarray(position, float)
    rotation = np.asarray(rotation, float)
    N, P, S = len(position), model.n_pd, model.n_st
    w = np.asarray(mask, float).reshape(N, P, S, 2)
    _, j = model.predict_with_jacobian(position, rotation)          # (N, P, S, 2, 6)
    j = j * w[..., None]
    g = j[..., :3]                                                    # d angle / d point (world)
    x = model.world_points(position, rotation)                        # (N, P, 3)
    v = x[:, :, None, :] - model.st_pos[None, None]                   # (N, P, S, 3)
    js = np.zeros((N, P, S, 2, S, 6))
    idx = np.arange(S)
    js[:, :, idx, :, idx, :3] = np.moveaxis(-g, 2, 0)
    # station rotated by dphi (world): point in its frame R_s^T exp(-dphi)(x - s) -> g x v
    js[:, :, idx, :, idx, 3:] = np.moveaxis(np.cross(g, v[:, :, :, None, :]), 2, 0)
    jb = np.zeros((N, P, S, 2, P, 3))
    ip = np.arange(P)
    jb[:, ip, :, :, ip, :] = np.moveaxis(g @ rotation[:, None, None], 1, 0)   # d / d body pos
    n = P * S * 2
    return j.reshape(N, n, 6), js.reshape(N, n, S, 6), jb.reshape(N, n, P, 3), \
        w.reshape(N, n)


def consistency(model: MeasurementModel, errors: DeclaredErrors, position, rotation, mask,
                rms_residual, prior_hessian=None):
    """(expected rms residual (N,), consistent (N,) bool, covariance (N, 6, 6)) for N fits.

    covariance: the pose error the declared errors give, J+ C J+^T, plus nothing from the prior
    unless prior_hessian (N, 6, 6) is given (whitened prior J^T J: it bounds what the data
    leave free).  A fit with no redundancy (n <= 6 angles) has expected rms 0 and counts as
    consistent only if its residual is at rounding level."""
    j, js, jb, w = error_jacobians(model, position, rotation, mask)
    N, n = w.shape
    sa2 = errors.angle_sigma_rad ** 2
    sp = np.asarray(errors.station_position_sigma_m, float)
    so = np.asarray(errors.station_orientation_sigma_rad, float)
    # error sources as columns of E, each with unit variance: C = sa2 I + E E^T
    es = js * np.concatenate([np.repeat(sp[:, None], 3, 1), np.repeat(so[:, None], 3, 1)],
                             axis=1)[None, None]
    e = np.concatenate([es.reshape(N, n, -1),
                        (jb * errors.photodiode_position_sigma_m).reshape(N, n, -1)], axis=2)
    info = j.transpose(0, 2, 1) @ j / sa2
    if prior_hessian is not None:
        info = info + prior_hessian
    cov_inv = np.linalg.pinv(info)                                    # (N, 6, 6)
    jplus = cov_inv @ j.transpose(0, 2, 1) / sa2                       # (N, 6, n)
    pe = jplus @ e                                                    # pose error per source
    cov = cov_inv @ (j.transpose(0, 2, 1) @ j / sa2) @ cov_inv + pe @ pe.transpose(0, 2, 1)
    # residual maker M = I - J J+ on the present rows; E[r^T r] = sa2 tr(M M^T) + |M E|^2
    m = np.eye(n)[None] * w[:, :, None] - j @ jplus
    me = m @ e
    exp2 = sa2 * np.einsum("nij,nij->n", m, m) + np.einsum("nij,nij->n", me, me)
    cnt = np.maximum(w.sum(axis=1), 1)
    expected = np.sqrt(exp2 / cnt)
    floor = TICK_ANGLE_SD_RAD   # a residual at the decoder's rounding is consistent anyhow
    ok = np.asarray(rms_residual, float) <= CONSISTENCY_K * np.maximum(expected, floor)
    return expected, ok, cov


def inconsistent_status(rms: float, expected: float) -> str:
    return (f"inconsistent: rms residual {rms * 1e3:.3g} mrad, expected "
            f"{expected * 1e3:.3g} mrad (angle noise, station and rig uncertainty)")


def rotation_sd_deg(cov: np.ndarray) -> np.ndarray:
    """Largest 1-sigma orientation uncertainty (deg) of (..., 6, 6) covariances."""
    c = np.asarray(cov, float)[..., 3:, 3:]
    c = np.nan_to_num(0.5 * (c + np.swapaxes(c, -1, -2)), nan=1e6)
    return np.degrees(np.sqrt(np.clip(np.linalg.eigvalsh(c)[..., -1], 0.0, None)))


def uncertain_status(sd: float) -> str:
    """'' when the orientation sd (rotation_sd_deg) is at most MAX_ROTATION_SD_DEG, else the
    status."""
    sd = float(sd)
    if not np.isfinite(sd) or sd > MAX_ROTATION_SD_DEG:
        return (f"uncertain: orientation sd {sd:.3g} deg > {MAX_ROTATION_SD_DEG:g} deg "
                f"(the declared errors leave it undetermined)")
    return ""
