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
from scipy.spatial.transform import Rotation

from lighthouse.geometry import quat_wxyz_to_rotation, rotation_to_quat_wxyz
from .initial import multi_starts, triangulation_start
from .lm import solve_lm
from .measurement import Measurement, PoseEstimate
from .model import MeasurementModel
from .nelder_mead import solve_nelder_mead
from .objective import Objective
from .prior import Prior
from .rotations import euler_to_matrix, log_so3, matrix_to_euler
from .uncertainty import laplace_covariance, to_euler_covariance

SIGMA_PAPER = np.radians(2.5)      # the paper's likelihood width (eq. 4)
DEFAULT_PRIOR = Prior.upright(cone_deg=60.0, width_deg=5.0)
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
MAX_RANGE_M = 30.0                 # farther from a station that saw it: implausible
DISTINCT_POSITION_M = 0.01         # minima closer than this and ...
DISTINCT_ANGLE_RAD = np.radians(2.0)   # ... this are the same minimum
RESTART_RMS_RAD = 0.02             # a warm start that ends with worse residuals is redone cold


def _pose_from_x0(x0):
    if isinstance(x0, PoseEstimate):
        return (np.asarray(x0.position, float),
                quat_wxyz_to_rotation(x0.quat_wxyz).as_matrix())
    if isinstance(x0, tuple) and len(x0) == 2:
        p, r = x0
        r = r.as_matrix() if isinstance(r, Rotation) else np.asarray(r, float).reshape(3, 3)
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

    Returns (candidates, n_like, n_post): candidates sorted best first, dicts with the
    SolveResult, its rms residual and its prior nll; n_like = how many fit the angles nearly
    as well as the best (extra rms < AMBIGUITY_RMS_RAD); n_post = how many of those the prior
    also accepts (prior nll < AMBIGUITY_NATS)."""
    like = Objective(model, angles, sigma, Prior.none())
    minima = _cluster([solve_lm(like, s.position, s.rotation, max_iter=60)
                       for s in multi_starts(model, angles)])
    cands = [{"result": m, "rms": like.rms_residual(m.position, m.rotation),
              "prior_nll": prior.nll(m.position, m.rotation)}
             for m in minima if plausible(model, like, m.position, m.rotation)]
    if not cands:  # nothing plausible: keep the raw best so that the caller can report it
        cands = [{"result": minima[0], "rms": like.rms_residual(minima[0].position,
                                                                 minima[0].rotation),
                  "prior_nll": prior.nll(minima[0].position, minima[0].rotation)}]
    best_rms = min(c["rms"] for c in cands)
    fit = [c for c in cands if c["rms"] ** 2 - best_rms ** 2 < AMBIGUITY_RMS_RAD ** 2]
    accepted = [c for c in fit if c["prior_nll"] < AMBIGUITY_NATS]
    ordered = sorted(accepted, key=lambda c: c["rms"]) + \
        sorted([c for c in cands if not any(c is a for a in accepted)], key=lambda c: c["rms"])
    return ordered, len(fit), len(accepted)


def scaled_singular_values(model: MeasurementModel, obj: Objective, p, R) -> np.ndarray:
    _, j = model.predict_with_jacobian(p, R)
    j = j.reshape(-1, 6)[obj.flat_mask].copy()
    j[:, :3] *= model.array_scale_m
    return np.linalg.svd(j, compute_uv=False)


def _fill(est: PoseEstimate, obj: Objective, res, model: MeasurementModel):
    est.position = np.asarray(res.position, float)
    est.quat_wxyz = rotation_to_quat_wxyz(Rotation.from_matrix(res.rotation))
    est.euler = matrix_to_euler(res.rotation)
    est.nll = obj.nll(res.position, res.rotation)
    est.iterations, est.fevals = res.iterations, res.fevals
    est.rms_residual_rad = obj.rms_residual(res.position, res.rotation)


def estimate(measurement: Measurement, model: MeasurementModel, *, solver: str = "nelder-mead",
             sigma: float = SIGMA_PAPER, prior: Prior | None = DEFAULT_PRIOR, x0=None,
             covariance: bool = True) -> PoseEstimate:
    prior = prior if prior is not None else Prior.none()
    if measurement.stations is not None and tuple(measurement.stations) != model.station_names:
        raise ValueError(f"measurement stations {measurement.stations} != model's "
                         f"{model.station_names}")
    angles = measurement.angles
    if angles.shape != model.shape:
        raise ValueError(f"angles {angles.shape} do not match the model {model.shape}")
    n = measurement.n_angles
    est = PoseEstimate(measurement.node, measurement.cycle, measurement.t_s, "ok", n_angles=n,
                       solver=solver)
    if n < 6:
        est.status = f"underdetermined: {n} angles, need 6"
        return est
    obj = Objective(model, angles, sigma, prior)

    res = None
    if x0 is not None:
        p, R = _pose_from_x0(x0)
        res = _run(obj, solver, p, R)
        if obj.rms_residual(res.position, res.rotation) > RESTART_RMS_RAD:
            res = None                      # lost the track: start cold
        else:
            est.note = "warm start"
    if res is None:
        start = triangulation_start(model, angles)
        if start is not None:
            res = _run(obj, solver, start.position, start.rotation)
        else:
            cands, n_like, n_post = explore(model, angles, sigma, prior)
            best = cands[0]["result"]
            if n_post > 1:
                est.status = (f"ambiguous: {n_post} plausible minima fit the angles equally "
                              f"well (rms within {AMBIGUITY_RMS_RAD:g} rad; prior: "
                              f"{prior.describe()})")
            elif n_post == 0:
                est.status = "no plausible minimum"
            elif n_like > 1:
                est.note = (f"ambiguity among {n_like} plausible minima of the likelihood "
                            f"resolved by the prior ({prior.describe()})")
            est.alternatives = [
                {"position": c["result"].position, "quat_wxyz": rotation_to_quat_wxyz(
                    Rotation.from_matrix(c["result"].rotation)), "rms_residual_rad": c["rms"],
                 "prior_nll": c["prior_nll"]}
                for c in cands[1:] if c["rms"] ** 2 - cands[0]["rms"] ** 2 < AMBIGUITY_RMS_RAD ** 2]
            res = _run(obj, solver, best.position, best.rotation)
    _fill(est, obj, res, model)

    sv = scaled_singular_values(model, obj, res.position, res.rotation)
    est.singular_values = sv
    if sv[-1] < RANK_RTOL * sv[0]:
        est.status = (f"rank-deficient: singular value ratio {sv[-1] / sv[0]:.1e} "
                      f"< {RANK_RTOL:g} ({n} angles)")
    if covariance:
        est.covariance = laplace_covariance(obj, res.position, res.rotation)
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


def estimate_batch(angles: np.ndarray, model: MeasurementModel, *, node: str | None = None,
                   cycles=None, times=None, sigma: float = SIGMA_PAPER,
                   prior: Prior | None = DEFAULT_PRIOR, covariance: bool = True,
                   progress=None) -> list[PoseEstimate]:
    """estimate(..., solver="lm") for N measurements of one node at once: (N, P, S, 2) angles.

    The same pipeline, vectorised: triangulation starts (initial.triangulation_starts), one
    batched LM (lm.solve_lm_batch, the single solver's algorithm and stopping rules), the rank
    test and the Laplace covariance on stacked matrices.  A measurement the batch cannot take
    as is (no triangulation start, so the multi-start exploration and its ambiguity checks are
    needed; or not converged) goes through estimate() one at a time.  The result equals
    estimate(solver="lm", x0=None) to rounding (tests/test_experiments.py)."""
    from .initial import triangulation_starts
    from .lm import BatchObjective, solve_lm_batch

    prior = prior if prior is not None else Prior.none()
    angles = np.asarray(angles, float)
    n = len(angles)
    node = node or model.node.name
    cycles = np.arange(n) if cycles is None else np.asarray(cycles)
    times = np.zeros(n) if times is None else np.asarray(times, float)
    out: list[PoseEstimate | None] = [None] * n
    present = ~np.isnan(angles)
    n_angles = present.reshape(n, -1).sum(axis=1) if n else np.zeros(0, int)
    ok_start, p0, r0 = (triangulation_starts(model, angles) if n else
                        (np.zeros(0, bool), np.zeros((0, 3)), np.zeros((0, 3, 3))))
    batch = np.flatnonzero(ok_start & (n_angles >= 6))
    if batch.size:
        bobj = BatchObjective(model, angles[batch], sigma, prior)
        pb, rb, cost, iters, conv = solve_lm_batch(bobj, p0[batch], r0[batch])
        r, jac = bobj.residuals_and_jacobian(pb, rb)
        m_data = bobj.mask.shape[1]
        rd = r[:, :m_data] * sigma
        rms = np.sqrt((rd * rd).sum(axis=1) / np.maximum(bobj.mask.sum(axis=1), 1))
        jd = jac[:, :m_data].copy() * (-sigma)          # data Jacobian d C / d[p, phi]
        jd[..., :3] *= model.array_scale_m
        sv = np.linalg.svd(jd, compute_uv=False)
        cov = np.linalg.pinv(jac.transpose(0, 2, 1) @ jac) if covariance else None
        quats = rotation_to_quat_wxyz(Rotation.from_matrix(rb))
        for k, i in enumerate(batch):
            if not conv[k]:
                continue                                # one at a time below
            est = PoseEstimate(node, int(cycles[i]), float(times[i]), "ok",
                               n_angles=int(n_angles[i]), solver="lm", note="batched")
            est.position, est.quat_wxyz = pb[k].copy(), quats[k]
            est.euler = matrix_to_euler(rb[k])
            est.nll = float(cost[k])
            est.iterations, est.fevals = int(iters[k]), int(iters[k]) + 1
            est.rms_residual_rad = float(rms[k])
            est.singular_values = sv[k]
            if sv[k][-1] < RANK_RTOL * sv[k][0]:
                est.status = (f"rank-deficient: singular value ratio {sv[k][-1] / sv[k][0]:.1e} "
                              f"< {RANK_RTOL:g} ({int(n_angles[i])} angles)")
            if covariance:
                est.covariance = cov[k]
                est.euler_covariance = to_euler_covariance(cov[k], rb[k])
            out[i] = est
    done = sum(e is not None for e in out)
    if progress is not None and done:
        progress(done)
    for i in range(n):
        if out[i] is None:
            out[i] = estimate(Measurement(node, int(cycles[i]), float(times[i]), angles[i]),
                              model, solver="lm", sigma=sigma, prior=prior, covariance=covariance)
            if progress is not None:
                progress(1)
    return out
