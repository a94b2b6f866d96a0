"""estimate() for many measurements of one node at once: the fast path `lhtwin estimate` runs.

The single-measurement pipeline (api.estimate, docs/estimator.md), vectorised:
1. every measurement with 3 or more triangulated photodiodes: its triangulation start
   (initial.triangulation_starts) and one batched LM (lm.solve_lm_batch);
2. on a stream (stream=True), each remaining measurement warm-started from the nearest good
   pose of the same node at most WARM_MAX_GAP_S away, in rounds (a pose accepted in one round
   warm-starts its neighbours in the next).  A warm result is kept only if it converged, its
   residual is consistent with the declared errors (consistency.py), it is physically
   plausible and inside the prior, and, seen by one station alone, its mirror pose through
   that station's line of sight is no minimum as good (mirror_ambiguous); otherwise
3. the multi-start exploration (api.explore, all measurements' starts in one batched LM),
   with the same clustering and ambiguity rules, and the final solve from the best minimum;
4. rank test, residual consistency test and covariance on stacked matrices.
The reference is api.estimate(solver="lm") one measurement at a time: the batch equals it
(tests/test_batch.py); on a stream the warm start reaches the same minimum within the
solver's tolerance whenever it is accepted (same test).
"""
from __future__ import annotations

import numpy as np

from .api import (AMBIGUITY_NATS, AMBIGUITY_RMS_RAD, DEFAULT_PRIOR, DISTINCT_ANGLE_RAD,
                  DISTINCT_POSITION_M, EXPLORE_MAX_ITER, IMPLAUSIBLE, MAX_RANGE_M,
                  PRIOR_ACTIVE_NATS, RANK_RTOL, SIGMA_PAPER, rank_candidates, ambiguity_proven,
                  ambiguity_status, prior_status, rank_status, rig_degeneracy,
                  scaled_singular_values_batch)
from .consistency import (MAX_ROTATION_SD_DEG, DeclaredErrors, consistency, consistent,
                          inconsistent_status, uncertain_status)
from .initial import multi_starts, p3p_starts, triangulation_starts
from .lm import BatchObjective, solve_lm_batch
from .measurement import PoseBatch, PoseEstimate, any_photodiode, seen
from .model import MeasurementModel
from .prior import Prior
from .rotations import exp_so3, matrix_to_euler, matrix_to_quat
from .uncertainty import to_euler_covariance

# The fastest a tracked body point moves (a running foot or a swung hand, ~5 m/s at peak) with
# margin: a pose farther from both its neighbours than this speed allows is a jump.
MAX_SPEED_M_S = 8.0
JUMP_SLACK_M = 0.02        # plus this, and 5 of the poses' own position sigmas
JUMP_WINDOW_S = 0.25       # neighbours farther apart in time say nothing
WARM_MAX_GAP_S = 0.2       # a pose this far away in time still starts its neighbour's solve
WARM_ROUNDS = 12
WARM_ANCHOR_EVERY = 32     # a run with no solved neighbour: explore 1 in 32, warm-start the rest
# A warm start finds one minimum and cannot see others: only for measurements this many angles
# beyond the 6 unknowns (an exactly determined one-station fit has up to 4 exact solutions).
WARM_MIN_REDUNDANCY = 2


def _solve(model, angles, p0, r0, sigma, prior, max_iter=None, normal=False):
    """solve_lm_batch with the rms (and, normal, the data rows' cost and normal matrix)."""
    bobj = BatchObjective(model, angles, sigma, prior)
    kw = {} if max_iter is None else {"max_iter": max_iter}
    return solve_lm_batch(bobj, p0, r0, with_rms=True, with_normal=normal, **kw)


def plausible_batch(model: MeasurementModel, angles, p, R, backend: str | None = None):
    """api.plausible for N poses at once: (N,) bool.  Compiled (estimator/lm_core.c
    lm_plausible_batch) unless the backend (default lm.BATCH_BACKEND) is "numpy",
    plausible_batch_numpy, the reference it is tested equal to (tests/test_lm_core.py)."""
    from . import lm, lm_core
    if lm.runs_compiled(backend) and len(p):
        return lm_core.plausible_batch(model, p, R, seen(angles), MAX_RANGE_M)
    return plausible_batch_numpy(model, angles, p, R)


def plausible_batch_numpy(model: MeasurementModel, angles, p, R) -> np.ndarray:
    """plausible_batch in numpy."""
    pw = model.world_points(p, R)                                   # (N, P, 3)
    ps = model.station_points(pw)                                   # (N, P, S, 3)
    seen_ = seen(angles)                                            # (N, P, S)
    to_station = model.st_pos[None, None] - pw[:, :, None, :]
    dist = np.linalg.norm(to_station, axis=3)
    normals = model.node.normals @ np.swapaxes(R, 1, 2)             # (N, P, 3)
    facing = np.einsum("npi,npsi->nps", normals, to_station) > 0
    good = (ps[..., 0] > 0) & (dist < MAX_RANGE_M) & facing
    return np.all(good | ~seen_, axis=(1, 2))


def _prior_nll(prior: Prior, p, R) -> np.ndarray:
    if not prior.active:
        return np.zeros(len(p))
    rp, _ = prior.residuals_batch(p, R)
    return 0.5 * (rp * rp).sum(axis=1)


def _distinct(pa, Ra, pb, Rb) -> np.ndarray:
    """True where poses a and b (broadcast) are distinct minima (api._distinct)."""
    return _apart(np.linalg.norm(pa - pb, axis=-1),
                  np.einsum("...ij,...ij->...", Ra, Rb))             # trace(R_a R_b^T)


def _apart(dp, tr) -> np.ndarray:
    """_distinct from the positions' distance and trace(R_a R_b^T)."""
    ang = np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
    return (dp > DISTINCT_POSITION_M) | (ang > DISTINCT_ANGLE_RAD)


def _ranked_minima(owner, bounds, cost, p, R):
    """Each measurement's exploration results by cost (ties in start order), and which of
    them are distinct minima: ([indices (k,)], [(k, k) bool]) per measurement, owner sorted
    and bounds its searchsorted bounds.  Measurements with the same number of starts are
    compared in one broadcast."""
    count = np.diff(bounds)
    order = np.lexsort((cost, owner))                     # by owner, then cost (stable)
    ranked = np.split(order, bounds[1:-1])
    dists = [None] * len(count)
    for k in np.unique(count):
        who = np.flatnonzero(count == k)
        if k == 0:
            continue
        ix = np.stack([ranked[i] for i in who])           # (m, k)
        pk, rk = p[ix], R[ix].reshape(len(who), k, 9)
        d = _apart(np.linalg.norm(pk[:, :, None] - pk[:, None], axis=-1),
                   rk @ np.swapaxes(rk, 1, 2))            # trace(R_a R_b^T), all pairs
        for j, i in enumerate(who):
            dists[i] = d[j]
    return ranked, dists


def mirror_ambiguous(model: MeasurementModel, angles: np.ndarray, p, R, rms, prior: Prior,
                     sigma: float) -> np.ndarray:
    """(N,) True where a fit (p, R) to angles from one station alone has a second minimum
    that fits as well: the pose mirrored through the station's line of sight.

    A flat or small array seen by one station has two poses that explain its rays (the plane's
    normal reflected about the line of sight: Oberkampf, DeMenthon & Davis 1996, "Iterative
    pose estimation using coplanar feature points"; Schweighofer & Pinz 2006, "Robust pose
    estimation from a planar target").  A warm start lands in one of them and cannot see the
    other; this starts LM from the mirrored pose (about the seen photodiodes' centroid, their
    mean normal reflected) and reports whether it ends in a distinct, plausible minimum inside
    the prior whose rms is within AMBIGUITY_RMS_RAD of the fit's, as explore would count it.
    Fits with angles from two or more stations are never mirror-ambiguous here."""
    n = len(p)
    out = np.zeros(n, bool)
    by_pd = seen(angles)                                             # (N, P, S)
    per_station = any_photodiode(by_pd)                              # (N, S)
    one = np.flatnonzero(per_station.sum(axis=1) == 1)
    if not one.size:
        return out
    s = per_station[one].argmax(axis=1)
    w = by_pd[one].any(axis=2).astype(float)                        # (n, P) photodiodes seen
    c_body = (w @ model.pd) / w.sum(axis=1, keepdims=True)
    n_body = w @ model.node.normals
    c = p[one] + (R[one] @ c_body[..., None])[..., 0]
    v = model.st_pos[s] - c
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    nw = (R[one] @ n_body[..., None])[..., 0]
    size = np.linalg.norm(nw, axis=1)
    ok = size > 1e-9                                  # photodiodes with no common facing
    nw = nw / np.where(ok, size, 1.0)[:, None]
    axis = np.cross(nw, v)
    sin = np.linalg.norm(axis, axis=1)
    turn = 2.0 * np.arctan2(sin, np.einsum("ni,ni->n", nw, v))
    phi = axis / np.where(sin > 1e-12, sin, 1.0)[:, None] * turn[:, None]
    Rf = exp_so3(phi) @ R[one]
    pf = c - (Rf @ c_body[..., None])[..., 0]
    pm, rm, _, _, cv, rms_m = _solve(model, angles[one], pf, Rf, sigma, Prior.none(),
                                     EXPLORE_MAX_ITER)
    distinct = _distinct(pm, rm, p[one], R[one])
    fits = rms_m ** 2 - np.asarray(rms, float)[one] ** 2 < AMBIGUITY_RMS_RAD ** 2
    out[one] = ok & cv & distinct & fits & plausible_batch(model, angles[one], pm, rm) & \
        (_prior_nll(prior, pm, rm) < AMBIGUITY_NATS)
    return out


def explore_batch(model: MeasurementModel, angles: np.ndarray, prior: Prior, sigma: float):
    """api.explore for F measurements: every start of every measurement in one batched LM
    (the grid's second stage in a second one, for the measurements whose first stage proved
    nothing).  Returns, per measurement, (candidates, n_like, n_post, complete) as
    api.explore does, candidates as dicts with position, rotation, rms and prior_nll."""
    # initial.multi_starts for every measurement: the P3P solutions batched, the rest one by one
    o3, p3, r3 = p3p_starts(model, angles)
    owners, ps, rs, stages = [o3], [p3], [r3], [np.ones(len(o3), int)]
    for i in np.setdiff1d(np.arange(len(angles)), o3):
        st = multi_starts(model, angles[i], p3p=False)
        owners.append(np.full(len(st), i))
        ps.append(np.array([x.position for x in st]).reshape(-1, 3))
        rs.append(np.array([x.rotation for x in st]).reshape(-1, 3, 3))
        stages.append(np.array([x.stage for x in st], int))
    owner = np.concatenate(owners).astype(int)
    order = np.argsort(owner, kind="stable")
    owner, p0, r0 = owner[order], np.concatenate(ps)[order], np.concatenate(rs)[order]
    stage = np.concatenate(stages)[order]
    n_f = len(angles)
    p, R = p0.copy(), r0.copy()
    cost, rms = np.full(len(owner), np.nan), np.full(len(owner), np.nan)

    def solve(k):
        p[k], R[k], cost[k], _, _, rms[k] = _solve(model, angles[owner[k]], p0[k], r0[k], sigma,
                                                   Prior.none(), EXPLORE_MAX_ITER)

    first = stage == 1
    solve(np.flatnonzero(first))
    out = _explore_results(model, angles, prior, owner, first, p, R, cost, rms, n_f)
    late = np.bincount(owner[~first], minlength=n_f) > 0
    more = np.flatnonzero(late & ~np.array([ambiguity_proven(c) for c, *_ in out], bool))
    if more.size:                               # the second stage, where it may decide
        k = np.flatnonzero(~first & np.isin(owner, more))
        solve(k)
        again = np.isin(owner, more)
        redo = _explore_results(model, angles, prior, owner, again, p, R, cost, rms, n_f)
        for i in more:
            out[i] = redo[i]
    stopped = late.copy()
    stopped[more] = False                       # the first stage proved these ambiguous
    return [(c, n_like, n_post, not stopped[i]) for i, (c, n_like, n_post) in enumerate(out)]


def _explore_results(model, angles, prior, owner, use, p, R, cost, rms, n_f):
    """explore_batch's candidates per measurement from the solved starts `use` (owner
    sorted): (ordered candidates, n_like, n_post) as api.explore's."""
    k = np.flatnonzero(use)
    owner, p, R, cost, rms = owner[k], p[k], R[k], cost[k], rms[k]
    ok_phys = plausible_batch(model, angles[owner], p, R)
    pnll = _prior_nll(prior, p, R)
    out = [None] * n_f
    bounds = np.searchsorted(owner, np.arange(n_f + 1))
    ranked, dists = _ranked_minima(owner, bounds, cost, p, R)
    for i in range(n_f):
        order, dist = ranked[i], dists[i]
        if order.size == 0:
            continue
        keep = []
        for a in range(len(order)):
            if all(dist[a, b] for b in keep):
                keep.append(a)
        minima = order[keep]
        cands = [k for k in minima if ok_phys[k]] or [minima[0]]
        c = [{"position": p[k], "rotation": R[k], "rms": float(rms[k]),
              "prior_nll": float(pnll[k]), "plausible": bool(ok_phys[k])} for k in cands]
        out[i] = rank_candidates(c)
    return out


def _nearest_seed(t, seeds_t, seeds_i):
    """Index into seeds of the nearest one in time per t (or -1 beyond WARM_MAX_GAP_S)."""
    if not len(seeds_t):
        return np.full(len(t), -1)
    order = np.argsort(seeds_t)
    st = seeds_t[order]
    k = np.clip(np.searchsorted(st, t), 1, len(st)) - 1
    k2 = np.minimum(k + 1, len(st) - 1)
    pick = np.where(np.abs(st[k2] - t) < np.abs(st[k] - t), k2, k)
    gap = np.abs(st[pick] - t)
    return np.where(gap <= WARM_MAX_GAP_S, seeds_i[order[pick]], -1)


def estimate_columns(angles: np.ndarray, model: MeasurementModel, *, node: str | None = None,
                     cycles=None, times=None, sigma: float = SIGMA_PAPER,
                     prior: Prior | None = DEFAULT_PRIOR, covariance: bool = True,
                     errors: DeclaredErrors | None = None, stream: bool = False,
                     laplace: bool = False, checks: bool = True,
                     progress=None) -> PoseBatch:
    """estimate(..., solver="lm") for N measurements of one node, (N, P, S, 2) angles, as
    columns (measurement.PoseBatch; estimate_batch gives them as PoseEstimate objects).

    errors: the declared errors for the consistency test and the covariance (default: the
    model's station and rig files with the typical angle noise, DeclaredErrors.of).  The
    covariance is the pose error those errors give (consistency.consistency), not the Laplace
    width of the likelihood (laplace=True reports that instead: inv(J^T J) of the whitened
    posterior, what the likelihood's sigma makes of it; experiments/sigma_sweep.py).
    checks=False leaves out the tests against the declared errors (consistency, plausibility,
    orientation uncertainty): the bare fit, for experiments that measure how wrong a model
    they know to be wrong is (experiments/calibration.py without the correction).
    stream: the measurements are one node's stream in time order
    (times given): warm starts from neighbours (module docstring)."""
    prior = prior if prior is not None else Prior.none()
    errors = errors if errors is not None else DeclaredErrors.of(model)
    angles = np.asarray(angles, float)
    n = len(angles)
    node = node or model.node.name
    cycles = np.arange(n) if cycles is None else np.asarray(cycles)
    times = np.zeros(n) if times is None else np.asarray(times, float)
    present = ~np.isnan(angles)
    n_angles = present.reshape(n, -1).sum(axis=1) if n else np.zeros(0, int)
    P = np.full((n, 3), np.nan)
    Rm = np.tile(np.eye(3), (max(n, 0), 1, 1))
    have = np.zeros(n, bool)                  # a solution to report
    # the data rows at each solution, from its solve: rms, cost and normal matrix
    f_rms, f_cost, f_H = np.full(n, np.nan), np.full(n, np.nan), np.zeros((n, 6, 6))
    status = np.array(["ok"] * n, dtype=object)
    notes = [""] * n
    alts: list[list] = [[] for _ in range(n)]
    iters = np.zeros(n, int)
    conv = np.zeros(n, bool)
    enough = n_angles >= 6
    for i in np.flatnonzero(~enough):
        status[i] = f"underdetermined: {int(n_angles[i])} angles, need 6"
    degenerate = rig_degeneracy(model) if n else ""
    if n == 0 or degenerate:
        status[:] = degenerate
        return _columns(node, cycles, times, status, n_angles, have, P, Rm, iters, notes, alts)

    # 1. triangulation starts, where 3 photodiodes have 3 planes or more
    ok_start, p0, r0 = np.zeros(n, bool), np.zeros((n, 3)), np.tile(np.eye(3), (n, 1, 1))
    planes = present.reshape(n, model.n_pd, -1).astype(float) @ np.ones(2 * model.n_st)
    can = np.flatnonzero(((planes >= 3) @ np.ones(model.n_pd) >= 3) & enough)
    if can.size:
        ok_start[can], p0[can], r0[can] = triangulation_starts(model, angles[can])
    tri = np.flatnonzero(ok_start & enough)
    if tri.size:
        p, R, _, it, cv, rms_, dc, dh = _solve(model, angles[tri], p0[tri], r0[tri], sigma,
                                               prior, normal=True)
        P[tri], Rm[tri], iters[tri], conv[tri], have[tri] = p, R, it, cv, True
        f_rms[tri], f_cost[tri], f_H[tri] = rms_, dc, dh
    rest = np.flatnonzero(enough & ~(ok_start & conv))

    def explore_into(idx):
        """3. the multi-start exploration for measurements idx, and the final solve."""
        if not idx.size:
            return
        found = explore_batch(model, angles[idx], prior, sigma)
        best_p = np.array([f[0][0]["position"] for f in found])
        best_r = np.array([f[0][0]["rotation"] for f in found])
        listed = []                                      # (measurement, candidate)
        for k, i in enumerate(idx):
            cands, n_like, n_post, complete = found[k]
            st = ambiguity_status(n_like, n_post, prior, cands[0], complete)
            if st.startswith("note:"):
                notes[i] = st[5:].strip()
            elif st:
                status[i] = st
            listed += [(i, c) for c in cands[1:]
                       if c["rms"] ** 2 - cands[0]["rms"] ** 2 < AMBIGUITY_RMS_RAD ** 2]
        if listed:
            q = matrix_to_quat(np.array([c["rotation"] for _, c in listed]))
            for (i, c), qi in zip(listed, q.reshape(-1, 4)):
                alts[i].append({"position": c["position"], "quat_wxyz": qi,
                                "rms_residual_rad": c["rms"], "prior_nll": c["prior_nll"]})
        p, R, _, it, cv, rms_, dc, dh = _solve(model, angles[idx], best_p, best_r, sigma,
                                               prior, normal=True)
        P[idx], Rm[idx], iters[idx], conv[idx], have[idx] = p, R, it, cv, True
        f_rms[idx], f_cost[idx], f_H[idx] = rms_, dc, dh

    # 2. warm starts on a stream: from the solved neighbours, in rounds; where a run of
    # measurements has no solved neighbour, every WARM_ANCHOR_EVERY-th is explored first
    checked = np.zeros(n, bool)               # a warm pose's checks, done at its final pose
    c_expected, c_rot_sd, c_cov = np.zeros(n), np.zeros(n), np.zeros((n, 6, 6))
    if stream and rest.size:
        waiting = np.zeros(n, bool)            # to warm-start; cold: to explore
        waiting[rest] = True
        cold = waiting & (n_angles < 6 + WARM_MIN_REDUNDANCY)
        waiting &= ~cold
        for _ in range(WARM_ROUNDS):
            todo = np.flatnonzero(waiting)
            good = have & conv & (status == "ok")
            seeds = np.flatnonzero(good)
            src = _nearest_seed(times[todo], times[seeds], seeds)
            if not (src >= 0).any():
                if not todo.size:
                    break
                anchors = todo[::WARM_ANCHOR_EVERY]
                explore_into(anchors)
                waiting[anchors] = False
                continue
            use, src = todo[src >= 0], src[src >= 0]
            p, R, _, it, cv, rms, dc, dh = _solve(model, angles[use], P[src], Rm[src], sigma,
                                                  prior, normal=True)
            expected_w, cons, cov_w, rot_sd = consistency(model, errors, p, R, present[use],
                                                          rms, with_rotation_sd=True,
                                                          normal=(dh, sigma))
            acc = cv & cons & plausible_batch(model, angles[use], p, R) & \
                (_prior_nll(prior, p, R) < AMBIGUITY_NATS) & \
                (rot_sd <= MAX_ROTATION_SD_DEG)
            # a one-station fit with a mirror minimum: explored, where the ambiguity is counted
            mirror = np.zeros(len(use), bool)
            mirror[acc] = mirror_ambiguous(model, angles[use[acc]], p[acc], R[acc], rms[acc],
                                           prior, sigma)
            acc &= ~mirror
            cold[use[mirror]], waiting[use[mirror]] = True, False
            idx = use[acc]
            P[idx], Rm[idx], iters[idx], conv[idx], have[idx] = p[acc], R[acc], it[acc], True, True
            f_rms[idx], f_cost[idx], f_H[idx] = rms[acc], dc[acc], dh[acc]
            checked[idx] = True        # the final checks' consistency and plausibility, here
            c_expected[idx], c_cov[idx], c_rot_sd[idx] = expected_w[acc], cov_w[acc], rot_sd[acc]
            for i in idx:
                notes[i] = "warm start"
            waiting[idx] = False
            if not acc.any():
                break
        rest = np.flatnonzero(waiting | cold)

    explore_into(rest)

    # 4. rank, consistency, covariance
    sel = np.flatnonzero(have)
    ps, rs = P[sel], Rm[sel]
    bobj = BatchObjective(model, angles[sel], sigma, prior)
    cost, rms, H = f_cost[sel], f_rms[sel], f_H[sel]      # the data rows at each solution
    rp, jp = prior.residuals_batch(ps, rs)
    pnll = 0.5 * (rp * rp).sum(axis=1)
    cost = cost + pnll
    hp = jp.transpose(0, 2, 1) @ jp                                  # whitened prior
    sv = scaled_singular_values_batch(model, H, sigma, (bobj.mask, ps, rs))
    # consistency at each pose; a warm start's was found at this same pose in its round
    # (without the prior's information, which is none where the prior's rows are 0)
    known = checked[sel] & ~(hp != 0).any(axis=(1, 2))
    k = np.flatnonzero(~known)
    expected, cov, rot_sd = c_expected[sel], c_cov[sel], c_rot_sd[sel]
    if k.size:
        expected[k], _, cov[k], rot_sd[k] = consistency(
            model, errors, ps[k], rs[k], present[sel][k], rms[k],
            prior_hessian=hp[k] if jp.shape[1] else None, with_rotation_sd=True,
            normal=(H[k], sigma))
    cons = consistent(rms, expected)
    # an inconsistent fit that the data alone would fit well: the prior rejected the pose
    blamed = np.zeros(len(sel), bool)
    ask = np.flatnonzero(~cons) if prior.active else np.zeros(0, int)
    if ask.size:
        ii = sel[ask]
        s0 = np.where((ok_start[ii])[:, None], p0[ii], P[ii])
        r0s = np.where((ok_start[ii])[:, None, None], r0[ii], Rm[ii])
        pf, rf, _, _, _, rmsf = _solve(model, angles[ii], s0, r0s, sigma, Prior.none())
        _, consf, _ = consistency(model, errors, pf, rf, present[ii], rmsf)
        blamed[ask] = consf & (_prior_nll(prior, pf, rf) > PRIOR_ACTIVE_NATS)
    phys = checked[sel].copy()                   # a warm pose was plausible to be accepted
    phys[k] = plausible_batch(model, angles[sel[k]], P[sel[k]], Rm[sel[k]])
    quats = matrix_to_quat(Rm[sel])
    eulers = matrix_to_euler(Rm[sel])
    rep = np.linalg.pinv(H + hp) if laplace else cov
    ecov = to_euler_covariance(rep, Rm[sel]) if covariance else None
    rank_bad = ~(sv[:, -1] > RANK_RTOL * sv[:, 0])     # rank_status's test, all at once
    unsure = ~(rot_sd <= MAX_ROTATION_SD_DEG)           # uncertain_status's
    for k, i in enumerate(sel):
        st = status[i]
        if rank_bad[k] and (st == "ok" or st.startswith("ambiguous")):   # as api.estimate
            st = rank_status(sv[k], int(n_angles[i])) or st
        if st == "ok" and checks and not cons[k]:
            st = (prior_status(prior, Rm[i]) if pnll[k] > PRIOR_ACTIVE_NATS or blamed[k] else
                  inconsistent_status(float(rms[k]), float(expected[k])))
        if st == "ok" and checks and not phys[k]:
            st = IMPLAUSIBLE
        if st == "ok" and not conv[i]:
            st = "not converged"
        if st == "ok" and checks and unsure[k]:
            st = uncertain_status(rot_sd[k]) or st
        status[i] = st
        notes[i] = notes[i] or "batched"
    out = _columns(node, cycles, times, status, n_angles, have, P, Rm, iters, notes, alts)
    out.quat_wxyz[sel], out.euler[sel] = quats, eulers
    out.nll[sel], out.rms_residual_rad[sel], out.expected_rms_rad[sel] = cost, rms, expected
    out.singular_values[sel] = sv
    if covariance:
        out.covariance[sel], out.euler_covariance[sel] = rep, ecov
    if progress is not None:
        progress(n)
    return out


def _columns(node, cycles, times, status, n_angles, have, P, Rm, iters, notes, alts):
    """A PoseBatch of the solved rows' poses (have), everything else NaN."""
    n = len(status)
    nan = lambda *shape: np.full((n,) + shape, np.nan)   # noqa: E731
    pos, rot = nan(3), nan(3, 3)
    pos[have], rot[have] = P[have], Rm[have]
    return PoseBatch(node, np.asarray(cycles, np.int64), np.asarray(times, float), status, pos,
                     rot, nan(4), nan(3), nan(), np.asarray(n_angles, int),
                     np.where(have, iters, 0), nan(), nan(), nan(6, 6), nan(6, 6), nan(6),
                     [x if h else "" for x, h in zip(notes, have)], alts)


def estimate_batch(angles: np.ndarray, model: MeasurementModel, **kw) -> list[PoseEstimate]:
    """estimate_columns as PoseEstimate objects, one per measurement (the keywords are
    estimate_columns')."""
    return estimate_columns(angles, model, **kw).estimates()


def flag_jumps(ests: list[PoseEstimate], max_speed_m_s: float = MAX_SPEED_M_S) -> int:
    """flag_jumps_columns for a list of PoseEstimate objects (their status changed in place)."""
    poses = PoseBatch.of(ests, ests[0].node if ests else "")
    n = flag_jumps_columns(poses, max_speed_m_s)
    for e, st in zip(ests, poses.status):
        e.status = st
    return n


def flag_jumps_columns(poses: PoseBatch, max_speed_m_s: float = MAX_SPEED_M_S) -> int:
    """One node's stream (time order): an ok pose farther from each of its ok neighbours
    (previous and next within JUMP_WINDOW_S) than max_speed_m_s allows is marked `jump`
    (poses.status changed in place).  A pose with no ok neighbour in the window is left
    alone.  Returns how many were marked."""
    return _jumps(poses.status, poses.t_s, poses.position, poses.covariance, max_speed_m_s)


def _jumps(status, t_all, pos, cov_all, max_speed_m_s) -> int:
    idx = np.flatnonzero(status == "ok")
    if len(idx) < 2:
        return 0
    t, p = t_all[idx], pos[idx]
    cov = np.nan_to_num(cov_all[idx][:, :3, :3], nan=0.0)        # none given: no slack
    sd = np.sqrt(np.clip(np.einsum("nii->n", cov), 0.0, None))
    d = np.linalg.norm(np.diff(p, axis=0), axis=1)                  # pose k to k + 1
    dt = np.diff(t)
    far = d > max_speed_m_s * dt + JUMP_SLACK_M + 5 * (sd[:-1] + sd[1:])
    near = dt <= JUMP_WINDOW_S                                      # a neighbour that counts
    n = len(idx)
    has_prev = np.r_[False, near]
    has_next = np.r_[near, False]
    far_prev = np.r_[False, far & near]
    far_next = np.r_[far & near, False]
    bad = (has_prev | has_next) & (far_prev | ~has_prev) & (far_next | ~has_next)
    for k in np.flatnonzero(bad):
        cand = [(d[k - 1], dt[k - 1])] if k > 0 and has_prev[k] else []
        cand += [(d[k], dt[k])] if k < n - 1 and has_next[k] else []
        dk, tk = min(cand)
        status[idx[k]] = (f"jump: {dk:.2f} m from its neighbours {tk * 1e3:.0f} ms away "
                          f"(more than {max_speed_m_s:g} m/s)")
    return int(bad.sum())


__all__ = ["flag_jumps", "flag_jumps_columns", "estimate_batch", "estimate_columns",
           "explore_batch", "mirror_ambiguous", "plausible_batch", "RANK_RTOL"]
