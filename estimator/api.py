"""The estimator's entry points: estimate() for one measurement, estimate_many() along a track.

Pipeline for one measurement (docs/estimator.md):
1. fewer than 6 angles -> "underdetermined" (6 unknowns);
2. start: x0 if given (warm start), else triangulation + Kabsch (unique when it works), else
   multi-start exploration with LM, whose distinct minima are compared: several with nearly
   equal posterior -> "ambiguous"; several under the likelihood alone but one under the prior
   -> ok, and the note says the prior resolved it;
3. the chosen solver (the paper's Nelder-Mead, or LM) from the best start;
4. the scaled data Jacobian at the solution rank-deficient -> "rank-deficient";
5. Laplace covariance at the optimum.
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

from .initial import multi_starts, triangulation_start
from .lm import solve_lm
from .measurement import Measurement, PoseEstimate
from .model import MeasurementModel
from .nelder_mead import solve_nelder_mead
from .objective import Objective
from .prior import Prior
from .rotations import euler_to_matrix, log_so3, matrix_to_euler, matrix_to_quat, quat_to_matrix
from .uncertainty import to_euler_covariance

SIGMA_PAPER = np.radians(2.5)      # the paper's likelihood width (eq. 4)
DEFAULT_SOLVER = "lm"              # the paper's Nelder-Mead ("nelder-mead") stays the baseline
DEFAULT_PRIOR_CONE_DEG = 60.0      # a board lying face up, as on the jig (rig: prior_cone_deg)
DEFAULT_PRIOR = Prior.upright(cone_deg=DEFAULT_PRIOR_CONE_DEG, width_deg=5.0)
# Rank test: smallest / largest singular value of the data Jacobian with the position columns
# in units of the array's size (so both blocks are "radians of angle per radian of pose").
# Genuine unobservability gives ratios at rounding level (< 1e-9); the weakest well-posed
# geometries of the jig and one-station cases give > 1e-3 (docs/estimator.md, measured).
RANK_RTOL = 1e-6
# Competing minima: fit the angles with an rms residual within AMBIGUITY_RMS_RAD (in quadrature)
# of the best one (~8x the realistic 65 urad noise: a wrong minimum fits visibly worse than noise;
# the paper's 2.5 deg is far too broad to tell minima apart: a node 1e6 m away fits the
# angles within 0.02 nats), are physically plausible, and the prior gives them < 1 nat.
AMBIGUITY_RMS_RAD = 5e-4
AMBIGUITY_NATS = 1.0
# An inconsistent fit on which the prior still pulls (the pose outside its cone): the prior,
# not the data, is what is wrong with it, and the status says so.
PRIOR_ACTIVE_NATS = 1e-6
MAX_RANGE_M = 30.0                 # farther from a station that saw it: implausible
DISTINCT_POSITION_M = 0.01         # minima closer than this and ...
DISTINCT_ANGLE_RAD = np.radians(2.0)   # ... this are the same minimum
RESTART_RMS_RAD = 0.02             # a warm start that ends with worse residuals is redone cold
EXPLORE_MAX_ITER = 60              # LM iterations per exploration start


def _pose_from_x0(x0):
    if isinstance(x0, PoseEstimate):
        return (np.asarray(x0.position, float),
                quat_to_matrix(x0.quat_wxyz))
    if isinstance(x0, tuple) and len(x0) == 2:
        p, r = x0
        r = r.as_matrix() if hasattr(r, "as_matrix") else np.asarray(r, float).reshape(3, 3)
        return np.asarray(p, float), r
    x = np.asarray(x0, float).reshape(-1)
    if x.size != 6:
        raise ValueError("x0: a PoseEstimate, (position, rotation) or (X, Y, Z, alpha, beta, gamma)")
    return x[:3].copy(), euler_to_matrix(*x[3:])


def _run(obj: Objective, solver: str, p, R):
    if solver == "lm":
        return solve_lm(obj, p, R)
    if solver in ("nelder-mead", "nm"):
        return solve_nelder_mead(obj, np.concatenate([p, matrix_to_euler(R)]))
    raise ValueError(f"unknown solver {solver!r} (nelder-mead or lm)")


def _distinct(a, b) -> bool:
    return (np.linalg.norm(a.position - b.position) > DISTINCT_POSITION_M
            or np.linalg.norm(log_so3(a.rotation @ b.rotation.T)) > DISTINCT_ANGLE_RAD)


def _cluster(results):
    """Distinct minima, lowest cost first."""
    out = []
    for r in sorted(results, key=lambda r: r.nll):
        if all(_distinct(r, o) for o in out):
            out.append(r)
    return out


def plausible(model: MeasurementModel, obj: Objective, p, R) -> bool:
    """Physically possible: every photodiode that measured a station is in front of it
    (station-frame x > 0), within MAX_RANGE_M, and faces it (normal towards the station).
    A photodiode facing away cannot receive the sweep; this rejects most mirror solutions."""
    pw = model.world_points(p, R)                     # (P, 3)
    ps = model.station_points(pw)                     # (P, S, 3)
    seen = obj.mask.any(axis=2)                       # (P, S)
    to_station = model.st_pos[None, :, :] - pw[:, None, :]
    dist = np.linalg.norm(to_station, axis=2)
    normals = model.node.normals @ R.T                # (P, 3) world
    facing = np.einsum("pi,psi->ps", normals, to_station) > 0
    good = (ps[..., 0] > 0) & (dist < MAX_RANGE_M) & facing
    return bool(np.all(good[seen]))


def explore(model: MeasurementModel, angles, sigma, prior: Prior):
    """Multi-start LM on the likelihood alone; distinct, physically plausible minima.

    Returns (candidates, n_like, n_post, complete): candidates sorted best first, dicts with
    the SolveResult, its rms residual and its prior nll; n_like = how many fit the angles
    nearly as well as the best (extra rms < AMBIGUITY_RMS_RAD); n_post = how many of those the
    prior also accepts (prior nll < AMBIGUITY_NATS); complete False where the grid's second
    stage was left out because the first proved the ambiguity (ambiguity_proven: the counts
    are then lower bounds)."""
    like = Objective(model, angles, sigma, Prior.none())
    starts = multi_starts(model, angles)
    results = [solve_lm(like, s.position, s.rotation, max_iter=EXPLORE_MAX_ITER)
               if s.stage == 1 else None for s in starts]

    def candidates():
        minima = _cluster([r for r in results if r is not None])

        def cand(m, ok):
            return {"result": m, "position": m.position, "rotation": m.rotation, "plausible": ok,
                    "rms": like.rms_residual(m.position, m.rotation),
                    "prior_nll": prior.nll(m.position, m.rotation)}
        cands = [cand(m, True) for m in minima if plausible(model, like, m.position, m.rotation)]
        return cands or [cand(minima[0], False)]  # nothing plausible: the raw best, reported

    cands = candidates()
    late = any(r is None for r in results)
    complete = not (late and ambiguity_proven(cands))
    if late and complete:                 # the grid's second stage, in the starts' order
        results = [r if r is not None else solve_lm(like, s.position, s.rotation,
                                                    max_iter=EXPLORE_MAX_ITER)
                   for s, r in zip(starts, results)]
        cands = candidates()
    return rank_candidates(cands) + (complete,)


def rank_candidates(cands):
    """(candidates ordered: the accepted by rms, then the others by rms; n_like, n_post)."""
    best_rms = min(c["rms"] for c in cands)
    fit = [c for c in cands if c["rms"] ** 2 - best_rms ** 2 < AMBIGUITY_RMS_RAD ** 2]
    accepted = [c for c in fit if c["prior_nll"] < AMBIGUITY_NATS]
    ordered = sorted(accepted, key=lambda c: c["rms"]) + \
        sorted([c for c in cands if not any(c is a for a in accepted)], key=lambda c: c["rms"])
    return ordered, len(fit), len(accepted)


def ambiguity_proven(cands) -> bool:
    """Whether explore's candidates prove the measurement ambiguous whatever more starts would
    find: two or more distinct plausible minima inside the prior, each within
    AMBIGUITY_RMS_RAD of a perfect fit.  A better minimum found later leaves each within the
    band of it (rms^2 - best^2 <= rms^2), so they stay accepted and the count can only grow
    (unless a new minimum lay within DISTINCT_POSITION_M / DISTINCT_ANGLE_RAD of two of them
    at once and merged them: minima that far apart are not seen)."""
    return sum(1 for c in cands if c["plausible"] and c["rms"] < AMBIGUITY_RMS_RAD
               and c["prior_nll"] < AMBIGUITY_NATS) >= 2


IMPLAUSIBLE = ("implausible: a photodiode that saw a station is behind it, beyond "
               f"{MAX_RANGE_M:g} m or facing away (a mirrored setup: stations, rotors or "
               "photodiodes swapped?)")


def rig_degeneracy(model: MeasurementModel) -> str:
    """'' for a node whose photodiodes span a plane or more, else the status for every pose:
    all at one point or on one line leaves the orientation undetermined whatever is measured."""
    c = model.pd - model.pd.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] <= 1e-9 or s[1] <= 1e-6 * s[0]:
        where = "at one point" if s[0] <= 1e-9 else "on one line"
        return (f"rank-deficient: the rig puts node {model.node.name}'s photodiodes {where}")
    return ""


def rank_status(sv: np.ndarray, n: int) -> str:
    """'' when the scaled data Jacobian has full rank, else the status.  All singular values
    zero (every photodiode at one point, nothing observed) is rank-deficient too."""
    if sv[-1] <= RANK_RTOL * sv[0]:
        ratio = sv[-1] / sv[0] if sv[0] > 0 else 0.0
        return (f"rank-deficient: singular value ratio {ratio:.1e} <= {RANK_RTOL:g} "
                f"({n} angles)")
    return ""


def prior_status(prior: Prior, R) -> str:
    tilt = np.degrees(prior.tilt(np.asarray(R)))
    return (f"rejected by the prior ({prior.describe()}): the fit tilts {tilt:.0f} deg from "
            f"upright (--prior-cone-deg or the rig's prior_cone_deg)")


def ambiguity_status(n_like: int, n_post: int, prior: Prior, best: dict,
                     complete: bool = True) -> str:
    """The status explore's counts give: '' (ok), 'note: ...' (ok, with a note) or why not.
    complete False: the counts are lower bounds (explore stopped once they proved it)."""
    if n_post > 1:
        return (f"ambiguous: {n_post}{'' if complete else ' or more'} plausible minima fit the "
                f"angles equally well (rms within {AMBIGUITY_RMS_RAD:g} rad; prior: "
                f"{prior.describe()})")
    if n_post == 0:
        if best.get("plausible", True) is False:
            return ("no plausible minimum: every fit puts a photodiode behind, beyond "
                    f"{MAX_RANGE_M:g} m of or facing away from a station that saw it")
        return prior_status(prior, best["rotation"])
    if n_like > 1:
        return (f"note: ambiguity among {n_like} plausible minima of the likelihood resolved "
                f"by the prior ({prior.describe()})")
    return ""


def scaled_singular_values(model: MeasurementModel, obj: Objective, p, R) -> np.ndarray:
    _, j = model.predict_with_jacobian(p, R)
    j = j.reshape(-1, 6)[obj.flat_mask].copy()
    j[:, :3] *= model.array_scale_m
    return np.linalg.svd(j, compute_uv=False)


def scaled_singular_values_of(model: MeasurementModel, mask, p, R) -> np.ndarray:
    """scaled_singular_values for N poses at once, from the Jacobian itself: the SVD of the
    data Jacobian at the angles where mask (N, P, S, 2 or N, P S 2) is true (missing angles
    zero rows, which change no singular value), position columns times model.array_scale_m."""
    from .lm import predict_with_jacobian_batch
    mask = np.asarray(mask, bool).reshape(len(p), -1)
    _, j = predict_with_jacobian_batch(model, p, R, mask)
    j = j.reshape(mask.shape + (6,)) * mask[..., None]
    j[..., :3] *= model.array_scale_m
    return np.linalg.svd(j, compute_uv=False)


# Singular values from the normal matrix are good to ~sqrt(eps) of the largest: a ratio below
# this is recomputed from the Jacobian itself (100x the rank test's threshold, far above it).
RANK_EXACT_BELOW = 1e-4


def scaled_singular_values_batch(model: MeasurementModel, H: np.ndarray, sigma: float,
                                 exact=None, backend: str | None = None) -> np.ndarray:
    """scaled_singular_values for N poses from their whitened data normal matrices H (N, 6, 6)
    (lm.data_normal_batch at likelihood width sigma): the square roots of the eigenvalues of
    D J^T J D (D: position columns times model.array_scale_m), descending.  Where the smallest
    is within RANK_EXACT_BELOW of the largest, exact = (mask, p, R) of the N fits gives them
    from the Jacobian (scaled_singular_values_of: the rank test's ratio then to rounding, not
    to sqrt(eps)).  The eigenvalues
    in C (lm_scaled_singular_values, Jacobi) unless the backend (default lm.BATCH_BACKEND) is
    "numpy" (eigvalsh), the reference it is tested equal to (tests/test_lm_core.py)."""
    from . import lm
    d = np.r_[np.full(3, model.array_scale_m), np.ones(3)] * sigma
    if lm.runs_compiled(backend) and len(H):
        from . import lm_core
        sv = lm_core.scaled_singular_values(H, d)
    else:
        lam = np.linalg.eigvalsh(H * d[:, None] * d[None, :])
        sv = np.sqrt(np.clip(lam[:, ::-1], 0.0, None))
    near = np.flatnonzero(~(sv[:, -1] > RANK_EXACT_BELOW * sv[:, 0]))
    if near.size and exact is not None:
        mask, p, R = exact
        sv[near] = scaled_singular_values_of(model, np.asarray(mask)[near], np.asarray(p)[near],
                                             np.asarray(R)[near])
    return sv


def _fill(est: PoseEstimate, obj: Objective, res, model: MeasurementModel):
    est.position = np.asarray(res.position, float)
    est.quat_wxyz = matrix_to_quat(res.rotation)
    est.euler = matrix_to_euler(res.rotation)
    est.nll = obj.nll(res.position, res.rotation)
    est.iterations, est.fevals = res.iterations, res.fevals
    est.rms_residual_rad = obj.rms_residual(res.position, res.rotation)


def _mirror_ambiguous(model, angles, res, rms, prior, sigma) -> bool:
    """batch.mirror_ambiguous for one fit (a warm start cannot see a one-station mirror)."""
    from .batch import mirror_ambiguous

    return bool(mirror_ambiguous(model, angles[None], np.asarray(res.position, float)[None],
                                 np.asarray(res.rotation, float)[None], [rms], prior, sigma)[0])


def estimate(measurement: Measurement, model: MeasurementModel, *, solver: str = DEFAULT_SOLVER,
             sigma: float = SIGMA_PAPER, prior: Prior | None = DEFAULT_PRIOR, x0=None,
             covariance: bool = True, errors=None, checks: bool = True) -> PoseEstimate:
    """One measurement's pose (the module docstring's pipeline): the reference the batched
    path (batch.estimate_batch) is tested equal to.  errors: consistency.DeclaredErrors for
    the residual test and the covariance (default: the model's files, typical angle noise);
    checks=False: no tests against them (batch.estimate_batch)."""
    from .consistency import (DeclaredErrors, consistency, inconsistent_status,
                              rotation_sd_deg, uncertain_status)

    prior = prior if prior is not None else Prior.none()
    errors = errors if errors is not None else DeclaredErrors.of(model)
    if measurement.stations is not None and tuple(measurement.stations) != model.station_names:
        raise ValueError(f"measurement stations {measurement.stations} != model's "
                         f"{model.station_names}")
    angles = measurement.angles
    if angles.shape != model.shape:
        raise ValueError(f"angles {angles.shape} do not match the model {model.shape}")
    n = measurement.n_angles
    est = PoseEstimate(measurement.node, measurement.cycle, measurement.t_s, "ok", n_angles=n,
                       solver=solver)
    degenerate = rig_degeneracy(model)
    if degenerate:
        est.status = degenerate
        return est
    if n < 6:
        est.status = f"underdetermined: {n} angles, need 6"
        return est
    obj = Objective(model, angles, sigma, prior)

    res = None
    if x0 is not None:
        p, R = _pose_from_x0(x0)
        res = _run(obj, solver, p, R)
        rms = obj.rms_residual(res.position, res.rotation)
        if rms > RESTART_RMS_RAD:
            res = None                      # lost the track: start cold
        elif _mirror_ambiguous(model, angles, res, rms, prior, sigma):
            res = None                      # a one-station fit with a mirror: explored cold
        else:
            est.note = "warm start"
    if res is None:
        start = triangulation_start(model, angles)
        if start is not None:
            res = _run(obj, solver, start.position, start.rotation)
        else:
            cands, n_like, n_post, complete = explore(model, angles, sigma, prior)
            best = cands[0]["result"]
            st = ambiguity_status(n_like, n_post, prior, cands[0], complete)
            if st.startswith("note:"):
                est.note = st[5:].strip()
            elif st:
                est.status = st
            est.alternatives = [
                {"position": c["result"].position, "quat_wxyz": matrix_to_quat(c["result"].rotation),
                 "rms_residual_rad": c["rms"], "prior_nll": c["prior_nll"]}
                for c in cands[1:] if c["rms"] ** 2 - cands[0]["rms"] ** 2 < AMBIGUITY_RMS_RAD ** 2]
            res = _run(obj, solver, best.position, best.rotation)
    _fill(est, obj, res, model)

    sv = scaled_singular_values(model, obj, res.position, res.rotation)
    est.singular_values = sv
    # a rank-deficient fit has a continuum of minima: that, not "ambiguous", is the reason
    if est.status == "ok" or est.status.startswith("ambiguous"):
        est.status = rank_status(sv, n) or est.status
    _, jac = obj.residuals_and_jacobian(res.position, res.rotation)
    jp = jac[obj.n:]
    expected, cons, cov = consistency(
        model, errors, res.position[None], res.rotation[None], obj.mask[None],
        [est.rms_residual_rad], prior_hessian=(jp.T @ jp)[None] if len(jp) else None)
    est.expected_rms_rad = float(expected[0])
    if est.status == "ok" and checks and not cons[0]:
        blamed = prior.nll(res.position, res.rotation) > PRIOR_ACTIVE_NATS
        if not blamed and prior.active:   # would the data alone fit well?  Then the prior
            like = Objective(model, angles, sigma, Prior.none())          # rejected the pose
            start = triangulation_start(model, angles)
            free = solve_lm(like, *((start.position, start.rotation) if start is not None
                                    else (res.position, res.rotation)))
            _, c_free, _ = consistency(model, errors, free.position[None], free.rotation[None],
                                       obj.mask[None], [like.rms_residual(free.position,
                                                                          free.rotation)])
            blamed = bool(c_free[0]) and prior.nll(free.position, free.rotation) > \
                PRIOR_ACTIVE_NATS
        est.status = (prior_status(prior, res.rotation) if blamed else
                      inconsistent_status(est.rms_residual_rad, est.expected_rms_rad))
    if est.status == "ok" and checks and not plausible(model, obj, res.position, res.rotation):
        est.status = IMPLAUSIBLE
    if est.status == "ok" and checks:
        est.status = uncertain_status(rotation_sd_deg(cov[0])) or "ok"
    if covariance:
        est.covariance = cov[0]
        est.euler_covariance = to_euler_covariance(est.covariance, res.rotation)
    return est


def estimate_many(measurements: Iterable[Measurement], model: MeasurementModel | dict, *,
                  warm_start: bool = True, **kw) -> list[PoseEstimate]:
    """Estimate a sequence; each node's last good pose warm-starts its next one.

    `model` may be a dict node name -> MeasurementModel for several nodes."""
    last: dict[str, PoseEstimate] = {}
    out = []
    for m in measurements:
        mdl = model[m.node] if isinstance(model, dict) else model
        prev = last.get(m.node) if warm_start else None
        e = estimate(m, mdl, x0=prev, **kw)
        if e.ok:
            last[m.node] = e
        out.append(e)
    return out




from .batch import estimate_batch  # noqa: E402,F401  (the batched pipeline; imports from here)
