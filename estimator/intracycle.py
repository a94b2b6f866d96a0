"""Motion within a cycle: the frame-by-frame estimate with each angle at its own time.

A cycle's angles span its four sweeps (33 ms at 2 stations: 4 slots of 8.33 ms), in which a
shank swinging at 2-3 m/s moves 60-100 mm; solving them as one instant smears the pose.  Here
each cycle's pose is a constant-velocity pose about the cycle's reference time t_ref (the mean
angle time, the pose row's t_s): pose(t) = (p + v (t - t_ref), exp([w (t - t_ref)]x) R), with
the velocity v and angular velocity w from the neighbouring cycles' poses (central
difference).  Each angle is moved to t_ref by the model's own change between the two poses,
delta = C_row(pose(t_angle)) - C_row(pose(t_ref)) (MeasurementModel at one pose per angle),
and the cycle is solved again (batched LM, estimator/lm.py); twice, the second time with the
velocities of the corrected poses (where they move the angles by more than RESOLVE_M).

A cycle is corrected only where it helps: its neighbours within MAX_GAP_S give a plausible
velocity (below MAX_SPEED_MPS / MAX_RATE_RAD_S), the motion moves its photodiodes by more than
MIN_SHIFT_M within the cycle, and the corrected angles are fitted better (rms residual) than
the raw ones, which a cycle of exactly 6 angles cannot show (it fits any shift exactly);
otherwise the first estimate stands.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .consistency import DeclaredErrors, consistency, inconsistent_status
from .batch import plausible_batch
from . import lm, lm_core
from .lm import BatchObjective, data_normal_batch, predict_rows, solve_lm_batch
from .measurement import PoseBatch
from .model import MeasurementModel
from .prior import Prior
from .rotations import exp_so3, log_so3, matrix_to_euler, matrix_to_quat

INCONSISTENT = "inconsistent"   # the status prefix of estimator.consistency.inconsistent_status

MIN_SHIFT_M = 0.5e-3        # photodiodes move less than this within the cycle: left as is
MAX_GAP_S = 0.1             # a neighbour farther away in time gives no velocity
MAX_SPEED_MPS = 10.0        # beyond: a wrong minimum among the neighbours, not motion
MAX_RATE_RAD_S = 40.0
ITERATIONS = 2
EXPLAINED_FRACTION = 0.5  # an inconsistent cycle is ok after correction only if its shifts are this large
RESOLVE_M = 0.1e-3          # the second pass re-solves a cycle whose shift changed by more


def neighbour_velocities(t: np.ndarray, p: np.ndarray, R: np.ndarray, ok: np.ndarray,
                         max_gap_s: float = MAX_GAP_S):
    """(v (N, 3), w (N, 3) world frame, has (N,)) of each ok cycle from the ok cycles before
    and after it within max_gap_s: central difference of both, else one-sided."""
    n = len(t)
    v, w = np.zeros((n, 3)), np.zeros((n, 3))
    has = np.zeros(n, bool)
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        return v, w, has
    a = np.r_[idx[0], idx[:-1]]                 # the previous ok cycle (itself for the first)
    b = np.r_[idx[1:], idx[-1]]
    a = np.where(t[idx] - t[a] <= max_gap_s, a, idx)
    b = np.where(t[b] - t[idx] <= max_gap_s, b, idx)
    two = a != b
    i, a, b = idx[two], a[two], b[two]
    dt = (t[b] - t[a])[:, None]
    v[i] = (p[b] - p[a]) / dt
    w[i] = log_so3(R[b] @ np.swapaxes(R[a], -1, -2)) / dt
    has[i] = ((np.linalg.norm(v[i], axis=1) < MAX_SPEED_MPS)
              & (np.linalg.norm(w[i], axis=1) < MAX_RATE_RAD_S))
    return v, w, has


def angle_shifts(model: MeasurementModel, angle_t: np.ndarray, t_ref: np.ndarray, p, R, v, w,
                 backend: str | None = None):
    """delta (N, P, S, 2): each present angle's change from the pose at t_ref to the
    constant-velocity pose at its own time (NaN where missing).  Compiled (estimator/lm_core.c
    lm_angle_shifts: one call for every angle) unless the backend (default lm.BATCH_BACKEND) is
    "numpy", angle_shifts_numpy, the reference it is tested equal to
    (tests/test_intracycle.py)."""
    if not lm.runs_compiled(backend):
        return angle_shifts_numpy(model, angle_t, t_ref, p, R, v, w)
    present = ~np.isnan(angle_t)
    c, i_pd, i_st, i_rot = np.nonzero(present)
    delta = np.full(angle_t.shape, np.nan)
    if c.size:
        delta[present] = lm_core.angle_shifts(model, p, R, v, w, c, angle_t[present] - t_ref[c],
                                              i_pd, 2 * i_st + i_rot)
    return delta


def angle_shifts_numpy(model: MeasurementModel, angle_t: np.ndarray, t_ref: np.ndarray, p, R,
                       v, w, chunk: int = 4096):
    """angle_shifts in numpy: the model evaluated at one pose per angle
    (MeasurementModel.predict with the angle's row taken)."""
    present = ~np.isnan(angle_t)
    c, i_pd, i_st, i_rot = np.nonzero(present)
    dt = angle_t[present] - t_ref[c]
    at_ref = model.predict(p, R)[c, i_pd, i_st, i_rot]           # one evaluation per cycle
    out = np.empty(len(c))
    for a in range(0, len(c), chunk):
        k = slice(a, a + chunk)
        pos_t = p[c[k]] + v[c[k]] * dt[k, None]
        rot_t = exp_so3(w[c[k]] * dt[k, None]) @ R[c[k]]
        out[k] = predict_rows(model, pos_t, rot_t, i_pd[k], i_st[k], i_rot[k],
                              backend="numpy") - at_ref[k]
    delta = np.full(angle_t.shape, np.nan)
    delta[present] = out
    return delta


def correct_cycles(model: MeasurementModel, angles: np.ndarray, angle_t: np.ndarray,
                   t_ref: np.ndarray, poses: PoseBatch, sigma: float,
                   prior: Prior | None, errors: DeclaredErrors | None = None) -> PoseBatch:
    """The cycles' poses with the motion within each cycle taken out (module docstring).

    angles, angle_t: (N, P, S, 2) one node's measurements and each angle's time; t_ref (N,)
    the cycles' reference times; poses: the frame-by-frame ones (the starting poses).
    Returns the poses with new rows where the correction helped (note says so), the others
    as given (poses itself is not changed).
    The velocities come from every fitted cycle, ok or found inconsistent: the smear itself
    makes a fast node's fits inconsistent.  errors: a corrected cycle that was inconsistent is
    tested again against them (estimator.consistency) and is ok when it now passes."""
    n = len(poses)
    status0 = poses.status.astype(str)
    ok = (status0 == "ok") | (np.char.startswith(status0, INCONSISTENT) & poses.solved)
    if ok.sum() < 2:
        return poses
    prior = prior if prior is not None else Prior.none()
    p0 = np.zeros((n, 3))
    R0 = np.tile(np.eye(3), (n, 1, 1))
    p0[ok], R0[ok] = poses.position[ok], poses.rotation[ok]
    dt_max = np.nanmax(np.abs(angle_t - t_ref[:, None, None, None]).reshape(n, -1), axis=1,
                       initial=0.0)
    rms0 = poses.rms_residual_rad
    # "fitted better" needs angles beyond the 6 unknowns: an exactly determined cycle fits
    # every shift exactly, its rms is rounding, and comparing it would be a coin toss
    redundant = (~np.isnan(angles)).reshape(n, -1).sum(axis=1) > 6
    p, R = p0.copy(), R0.copy()
    done = np.zeros(n, bool)
    vu, wu = np.zeros((n, 3)), np.zeros((n, 3))       # the velocities a corrected pose used
    tried = np.zeros(n, bool)
    vt, wt = np.zeros((n, 3)), np.zeros((n, 3))       # those a cycle was last solved with
    for _ in range(ITERATIONS):
        v, w, has = neighbour_velocities(t_ref, p, R, ok)
        shift = dt_max * (np.linalg.norm(v, axis=1)
                          + np.linalg.norm(w, axis=1) * model.array_scale_m)
        # a cycle whose velocity barely changed since it was solved keeps its result,
        # corrected or not
        moved = dt_max * (np.linalg.norm(v - vt, axis=1)
                          + np.linalg.norm(w - wt, axis=1) * model.array_scale_m)
        sel = np.flatnonzero(has & redundant & (shift > MIN_SHIFT_M) &
                             (~tried | (moved > RESOLVE_M)))
        if sel.size == 0:
            break
        tried[sel], vt[sel], wt[sel] = True, v[sel], w[sel]
        delta = angle_shifts(model, angle_t[sel], t_ref[sel], p[sel], R[sel], v[sel], w[sel])
        corrected = angles[sel] - delta
        bobj = BatchObjective(model, corrected, sigma, prior)
        pb, rb, _, _, conv, rms_b = solve_lm_batch(bobj, p[sel], R[sel], with_rms=True)
        better = conv & (rms_b < rms0[sel])
        keep = sel[better]
        p[keep], R[keep], vu[keep], wu[keep] = pb[better], rb[better], v[keep], w[keep]
        done[keep] = True
        lost = sel[~better]            # no longer corrected: back to the first pose
        p[lost], R[lost], done[lost] = p0[lost], R0[lost], False
        vu[lost], wu[lost] = 0.0, 0.0
    v, w = vu, wu
    idx = np.flatnonzero(done)
    if idx.size == 0:
        return poses
    delta = angle_shifts(model, angle_t[idx], t_ref[idx], p[idx], R[idx], v[idx], w[idx])
    bobj = BatchObjective(model, angles[idx] - delta, sigma, prior)
    cost, rms, H = data_normal_batch(bobj, p[idx], R[idx])
    rp, _ = bobj.prior.residuals_batch(p[idx], R[idx])
    cost = cost + 0.5 * (rp * rp).sum(axis=1)
    status = poses.status[idx].copy()
    retest = np.flatnonzero(np.char.startswith(status.astype(str), INCONSISTENT))
    if errors is not None and retest.size:     # the inconsistent ones, tested again
        j = idx[retest]
        expected, cons, _ = consistency(model, errors, p[j], R[j], ~np.isnan(angles[j]),
                                        rms[retest], normal=(H[retest], sigma))
        cons &= plausible_batch(model, angles[j], p[j], R[j])
        # promoted only when the motion explains the misfit: the shifts are of the size of the
        # residual they removed (a wrong setup's misfit is not a smear: neighbours' junk
        # velocities can lower it by chance, never account for it)
        shift_rms = np.sqrt(np.nanmean(delta[retest].reshape(len(j), -1) ** 2, axis=1))
        cons &= shift_rms >= EXPLAINED_FRACTION * rms0[j]
        status[retest] = ["ok" if c else inconsistent_status(float(r), float(e))
                          for c, r, e in zip(cons, rms[retest], expected)]
    speed = np.linalg.norm(v[idx], axis=1)
    rate = np.degrees(np.linalg.norm(w[idx], axis=1))
    out = replace(poses, status=poses.status.copy(), position=poses.position.copy(),
                  rotation=poses.rotation.copy(), quat_wxyz=poses.quat_wxyz.copy(),
                  euler=poses.euler.copy(), nll=poses.nll.copy(),
                  rms_residual_rad=poses.rms_residual_rad.copy(), note=list(poses.note))
    out.status[idx], out.position[idx], out.rotation[idx] = status, p[idx], R[idx]
    out.quat_wxyz[idx], out.euler[idx] = matrix_to_quat(R[idx]), matrix_to_euler(R[idx])
    out.nll[idx], out.rms_residual_rad[idx] = cost, rms
    # the covariance stays the frame-by-frame one: the declared errors'
    # (estimator.consistency), at a pose a few millimetres away
    for k, i in enumerate(idx):
        out.note[i] = (out.note[i] + "; " if out.note[i] else "") + (
            f"motion within the cycle corrected (v {speed[k]:.2f} m/s, w {rate[k]:.0f} deg/s; "
            f"rms {rms0[i]:.3g} -> {rms[k]:.3g} rad)")
    return out
