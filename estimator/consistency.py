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

from . import lm
from .lm import predict_with_jacobian_batch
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
    # per station and rotor (2 s + rotor): an offset the model leaves out, 1 sigma (rad); the
    # size of the calibration when the estimate ignores it (MeasurementModel calibrated=False)
    rotor_offset_rad: tuple = ()

    @property
    def noise_only(self) -> bool:
        """No source but the angle noise: no station, photodiode or rotor uncertainty."""
        return (not any(self.station_position_sigma_m) and
                not any(self.station_orientation_sigma_rad) and
                not self.photodiode_position_sigma_m and not any(self.rotor_offset_rad))

    @staticmethod
    def of(model: MeasurementModel, angle_sigma_rad: float | None = None) -> "DeclaredErrors":
        """What the model's station and rig files declare, with the angle noise (default: the
        typical 65 urad when the angle file does not state it)."""
        a = DEFAULT_ANGLE_SIGMA_RAD if angle_sigma_rad is None else float(angle_sigma_rad)
        offsets = ()
        if not model.calibrated:     # the calibration left out: its size, per rotor
            offsets = tuple(float(np.sqrt(sum(float(np.asarray(getattr(s.calibration, f))[k]) ** 2
                                              for f in ("phase", "tilt", "curve", "gibmag"))))
                            for s in model.stations for k in (0, 1))
        return DeclaredErrors(
            max(a, TICK_ANGLE_SD_RAD),
            tuple(float(s.position_sigma_m) for s in model.stations),
            tuple(float(np.radians(s.orientation_sigma_deg)) for s in model.stations),
            float(model.node.photodiode_position_sigma_m), offsets)


def error_jacobians(model: MeasurementModel, position, rotation, mask, backend=None):
    """For N fits, per photodiode p, station s and rotor: the data Jacobian J (N, P, S, 2, 6)
    (zero where an angle is missing), its sensitivity to the pose error of the angle's own
    station Js (N, P, S, 2, 6) [position 3, orientation 3] (an angle does not depend on the
    other stations) and to the photodiode's own position Jb (N, P, S, 2, 3); and the mask as
    (N, P, S, 2) floats.  backend: the model's (lm.predict_with_jacobian_batch)."""
    position = np.asarray(position, float)
    rotation = np.asarray(rotation, float)
    N, P, S = len(position), model.n_pd, model.n_st
    w = np.asarray(mask, float).reshape(N, P, S, 2)
    _, j = predict_with_jacobian_batch(model, position, rotation, mask,
                                       backend)              # (N, P, S, 2, 6)
    j = j * w[..., None]
    g = j[..., :3]                                                    # d angle / d point (world)
    x = model.world_points(position, rotation)                        # (N, P, 3)
    v = x[:, :, None, :] - model.st_pos[None, None]                   # (N, P, S, 3)
    # station moved by e (world): the point moves by -e in its frame; station rotated by dphi
    # (world): the point in its frame is R_s^T exp(-dphi)(x - s), which moves the angle by
    # (g x v) . dphi
    js = np.concatenate([-g, np.cross(g, v[:, :, :, None, :])], axis=-1)
    jb = g @ rotation[:, None, None]                                  # d / d body position
    return j, js, jb, w


def consistency(model: MeasurementModel, errors: DeclaredErrors, position, rotation, mask,
                rms_residual, prior_hessian=None, *, with_rotation_sd: bool = False,
                backend: str | None = None, normal=None):
    """(expected rms residual (N,), consistent (N,) bool, covariance (N, 6, 6)) for N fits
    at (position (N, 3), rotation (N, 3, 3)) with the angles where mask (N, P, S, 2) is
    true, rms_residual (N,) their fits' rms; with_rotation_sd, also rotation_sd_deg of the
    covariances (N,).  The covariance and expected rms as consistency_numpy computes them:
    in C (estimator/lm_core.c, one pass per fit) unless the backend (default
    lm.BATCH_BACKEND) is "numpy" or the kernel is not built; numpy is the reference it is
    tested equal to (tests/test_consistency_core.py).  normal: (H (N, 6, 6), sigma), the
    fits' data normal matrices whitened at the likelihood width sigma (the solver's,
    lm.solve_lm_batch with_normal): where the declared errors are the angle noise alone
    (DeclaredErrors.noise_only) everything follows from them (consistency_from_normal) and
    no angle is evaluated again."""
    rot_sd = None
    if normal is not None and errors.noise_only:
        n_present = np.asarray(mask).reshape(len(normal[0]), -1).sum(axis=1)
        expected, cov, rot_sd = consistency_from_normal(errors, normal[0], normal[1],
                                                        n_present, prior_hessian, backend)
        ok = consistent(rms_residual, expected)
        return (expected, ok, cov, rot_sd) if with_rotation_sd else (expected, ok, cov)
    if lm.runs_compiled(backend):
        from . import lm_core
        out = lm_core.consistency_batch(model, errors, position, rotation, mask, prior_hessian,
                                        rotation_sd=with_rotation_sd)
        expected, cov = out[:2]
        if with_rotation_sd:
            rot_sd = np.degrees(out[2])
            bad = np.isnan(rot_sd)    # a covariance not finite: the reference's reading of it
            if bad.any():
                rot_sd[bad] = rotation_sd_deg(cov[bad])
    else:
        expected, cov = consistency_numpy(model, errors, position, rotation, mask,
                                          prior_hessian, backend=backend)
    ok = consistent(rms_residual, expected)
    if not with_rotation_sd:
        return expected, ok, cov
    return expected, ok, cov, rotation_sd_deg(cov) if rot_sd is None else rot_sd


def consistency_from_normal(errors: DeclaredErrors, H, sigma: float, n_present,
                            prior_hessian=None, backend: str | None = None):
    """(expected rms residual (N,), covariance (N, 6, 6), rotation_sd_deg (N,)) of
    consistency() where the declared errors are the angle noise alone, from the data normal
    matrices H whitened at sigma (G = J^T J / sa2 = H sigma^2 / sa2) and the angle counts:
    with no source columns consistency_numpy's sums are tr(M M^T) = n - 2 tr(A^-1 G)
    + tr((A^-1 G)^2) and covariance A^-1 G A^-1.  In C (lm_consistency_from_normal) unless
    the backend (default lm.BATCH_BACKEND) is "numpy", this function's numpy lines, the
    reference (tests/test_consistency_core.py)."""
    sa2 = errors.angle_sigma_rad ** 2
    H = np.asarray(H, float)
    if lm.runs_compiled(backend) and len(H):
        from . import lm_core
        expected, cov, rot = lm_core.consistency_from_normal(H, sigma ** 2, prior_hessian,
                                                             n_present, sa2, rotation_sd=True)
        rot_sd = np.degrees(rot)
        bad = np.isnan(rot_sd)
        if bad.any():
            rot_sd[bad] = rotation_sd_deg(cov[bad])
        return expected, cov, rot_sd
    n = np.asarray(n_present, float)
    Ai, AG, trmm = _noise_part(H * (sigma ** 2 / sa2), prior_hessian, n)
    expected = np.sqrt(np.maximum(sa2 * trmm, 0.0) / np.maximum(n, 1))
    cov = AG @ Ai
    return expected, cov, rotation_sd_deg(cov)


def _noise_part(G, prior_hessian, n_present):
    """Of consistency_numpy's sums, the angle noise's: (A^-1, A^-1 G, tr(M M^T) = n -
    2 tr(A^-1 G) + tr((A^-1 G)^2)), A = G + prior_hessian, G = J^T J / sa2 (N, 6, 6)."""
    A = G if prior_hessian is None else G + prior_hessian
    Ai = np.linalg.pinv(A, hermitian=True)          # A is symmetric: eigh, not an SVD
    AG = Ai @ G
    return Ai, AG, n_present - 2 * np.einsum("nii->n", AG) + np.einsum("nij,nji->n", AG, AG)


def consistent(rms_residual, expected) -> np.ndarray:
    """The test itself: rms residual within CONSISTENCY_K of the expected rms (and of the
    decoder's rounding, TICK_ANGLE_SD_RAD, below which any residual is consistent)."""
    return np.asarray(rms_residual, float) <= CONSISTENCY_K * np.maximum(expected,
                                                                         TICK_ANGLE_SD_RAD)


def consistency_numpy(model: MeasurementModel, errors: DeclaredErrors, position, rotation,
                      mask, prior_hessian=None, backend: str | None = None):
    """(expected rms residual (N,), covariance (N, 6, 6)) of consistency(), in numpy: the
    reference of the C kernel (backend: the model's, lm.predict_with_jacobian_batch).

    covariance: the pose error the declared errors give, J+ C J+^T, with the prior's
    information (prior_hessian (N, 6, 6), whitened prior J^T J) where given.  Everything in
    6x6 products: with G = J^T J / sa2, A = G + prior, X = A^-1 J^T E / sa2 (E: the error
    sources' columns, each of unit variance),
      tr(M M^T) = n - 2 tr(A^-1 G) + tr(A^-1 G A^-1 G),   |M E|^2 = |E|^2 - 2 tr(X^T J^T E)
      + sa2 tr(X^T G X),   covariance = A^-1 G A^-1 + X X^T   (M = I - J J+).
    The sources: each station's pose (6 columns, its own angles only), each photodiode's
    position (3, its own angles only), each station rotor's offset (1)."""
    j, js, jb, w = error_jacobians(model, position, rotation, mask, backend)
    N, P, S = j.shape[:3]
    sa2 = errors.angle_sigma_rad ** 2
    sp = np.asarray(errors.station_position_sigma_m, float)
    so = np.asarray(errors.station_orientation_sigma_rad, float)
    scale = np.concatenate([np.repeat(sp[:, None], 3, 1), np.repeat(so[:, None], 3, 1)],
                           axis=1)                                    # (S, 6)
    es = js * scale[:, None, :]                                       # (N, P, S, 2, 6)
    jt = np.swapaxes(j, -1, -2)                                       # (N, P, S, 6, 2)
    jr = j.reshape(N, P * S * 2, 6)
    G = np.swapaxes(jr, 1, 2) @ jr / sa2
    Ai, AG, trmm = _noise_part(G, prior_hessian, w.sum(axis=(1, 2, 3)))
    # station columns: sum over photodiodes of each (6, 2) @ (2, 6) block, station by station
    blocks = [(jt @ es).sum(axis=1)]                                  # (N, S, 6, 6)
    blocks[0] = np.moveaxis(blocks[0], 1, 2).reshape(N, 6, S * 6)
    e2 = (es * es).sum(axis=(1, 2, 3, 4))
    spd = errors.photodiode_position_sigma_m
    if spd > 0:                                       # each photodiode's own 3 columns
        eb = (jb * spd).reshape(N, P, S * 2, 3)
        jtb = np.swapaxes(j.reshape(N, P, S * 2, 6), -1, -2) @ eb    # (N, P, 6, 3)
        blocks.append(np.moveaxis(jtb, 1, 2).reshape(N, 6, P * 3))
        e2 = e2 + (eb * eb).sum(axis=(1, 2, 3))
    if any(errors.rotor_offset_rad):                  # one column per station and rotor
        off = np.asarray(errors.rotor_offset_rad, float).reshape(S, 2)
        blocks.append((jt * off[:, None, :]).sum(axis=1).transpose(0, 2, 1, 3).reshape(N, 6, 2 * S))
        e2 = e2 + (w * off * off).sum(axis=(1, 2, 3))
    jte = blocks[0] if len(blocks) == 1 else np.concatenate(blocks, axis=2)
    X = Ai @ jte / sa2                                                # (N, 6, q)
    n_present = w.sum(axis=(1, 2, 3))
    me2 = e2 - 2 * np.einsum("niq,niq->n", X, jte) + sa2 * np.einsum("niq,niq->n", X, G @ X)
    exp2 = np.maximum(sa2 * trmm + me2, 0.0)
    cov = AG @ Ai + X @ np.swapaxes(X, 1, 2)
    return np.sqrt(exp2 / np.maximum(n_present, 1)), cov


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
