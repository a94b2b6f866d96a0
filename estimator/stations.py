"""Station self-calibration: every station's pose and the rig's pose at every sample, jointly,
from a calibration capture (a bundle adjustment; docs/station-calibration.md).

The rig is one rigid object of known geometry (all photodiodes of all its nodes in one frame:
a single node, or nodes on the same body), so its geometry fixes the scale.  The unknowns are
the pose of each station and the rig's pose at every sample (one sample per decoder cycle);
each angle is predicted at its own time, the rig pose interpolated between the two samples
around it (so a rig carried at walking pace is not smeared over the 33 ms of a cycle).  The
angle model is lighthouse.geometry's (measured_angles_and_jacobian with each station's
calibration): the same function the twin and the MAP estimator use.

The solve is Levenberg-Marquardt on the sparse normal equations (scipy.sparse, SuperLU), with
one sample's rig pose held fixed; the result is then expressed in the gauge frame:

    origin: the rig's position at its first rest (the origin mark);
    x axis: towards its position at its second rest (the x mark);
    floor:  the plane of its positions at the first three rests (the y mark third).
Positions, not the rig's axes: the rig rests on each mark the same way round, so the offset of
its photodiodes from its feet (its construction error) is the same at every rest and cancels.
Each rest is one pose in the solve (the rig does not move).

The rig as built (built_body): its declared construction tolerance conditioned on the
distances the user measured on it after assembly (the caliper readings that set the scale).

Uncertainty: the Laplace covariance of the station poses (the angle noise as the residuals
show it) plus the rig's construction tolerance, as the readings leave it, propagated through
the solution (d stations / d photodiode positions), both carried into the gauge frame.  Directions of a station's pose
that the capture cannot pin down are reported, not hidden.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
from scipy.linalg import cho_factor, cho_solve, cho_solve_banded, cholesky_banded
from scipy.spatial.transform import Rotation

from lighthouse.config import Node, Photodiode, Rig, Station
from lighthouse.errors import InputError
from lighthouse.formats import AngleTable
from lighthouse.geometry import (
    Calibration, StationPose, measured_angles_and_jacobian, rotation_to_quat_wxyz,
    rotor_calibration, wrap_angle
)

from .api import estimate, estimate_batch
from .initial import triangulation_starts
from .measurement import Measurement
from .model import MeasurementModel, stacked_calibration
from .prior import Prior

MIN_SAMPLE_ANGLES = 8            # a sample's rig pose needs this many angles (6 unknowns)
MAX_INTERP_GAP_S = 0.1           # interpolate the rig pose only between samples this close
REST_MOVE_M = 0.002              # the rig rests while no photodiode moves more than this ...
REST_WINDOW_S = 0.5              # ... over this long
REST_MARGIN_S = 0.2              # and this much is left off each end of a rest
MIN_REST_S = 1.0                 # a rest lasts at least this long
MIN_REST_BASELINE_M = 0.3        # the second rest this far from the first, the third from
                                 # the line through them
OUTLIER_SIGMAS = 6.0             # angles this many robust sigmas off are dropped (reflections)
STATIC_SHARE = 0.9               # a capture whose first rest is this share of it: one pose
UNOBSERVED_POSITION_M = 0.05     # a station direction with a sigma above these is reported
UNOBSERVED_ANGLE_DEG = 1.0       # as not observed by the capture


# ---------------------------------------------------------------- the capture as observations
@dataclass
class Observations:
    """Every angle of a calibration capture, with the sample (cycle) it belongs to."""
    points: np.ndarray          # (P, 3) photodiodes in the rig frame
    pd_names: list[str]         # "<node>/<photodiode>"
    stations: list[Station]     # the capture's stations (names, indices, calibration)
    cycle: np.ndarray           # (K,) decoder cycle of each sample
    tau: np.ndarray             # (K,) sample time: mean time of its angles, s
    k: np.ndarray               # (M,) sample of each angle
    pd: np.ndarray              # (M,) photodiode
    st: np.ndarray              # (M,) station (index into stations)
    rotor: np.ndarray           # (M,) 0 horizontal, 1 vertical
    t: np.ndarray               # (M,) time of the angle, s
    angle: np.ndarray           # (M,) rad
    dropped: dict = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        return len(self.tau)

    def dense(self) -> np.ndarray:
        """(K, P, S, 2) angle matrices, NaN where missing (the MAP estimator's layout)."""
        m = np.full((self.n_samples, len(self.points), len(self.stations), 2), np.nan)
        m[self.k, self.pd, self.st, self.rotor] = self.angle
        return m

    def subset(self, keep: np.ndarray, reason: str) -> "Observations":
        n = int((~keep).sum())
        d = dict(self.dropped)
        if n:
            d[reason] = d.get(reason, 0) + n
        return replace(self, k=self.k[keep], pd=self.pd[keep], st=self.st[keep],
                       rotor=self.rotor[keep], t=self.t[keep], angle=self.angle[keep], dropped=d)


def rigid_body(rig: Rig, source="rig") -> Node:
    """The rig as one rigid node: every photodiode of every node, in the one frame they share.

    Raises InputError unless the nodes share a frame (one node, or all on the same body)."""
    bodies = {n.body or n.name for n in rig.nodes}
    if len(rig.nodes) > 1 and (len(bodies) > 1 or any(n.body is None for n in rig.nodes)):
        raise InputError(source, "nodes.body", "a calibration rig is one rigid object: its nodes "
                         f"must share one body (have {sorted(bodies)})")
    pds = [Photodiode(f"{n.name}/{p.name}", p.channel, p.position, p.normal)
           for n in rig.nodes for p in n.photodiodes]
    return Node(rig.nodes[0].body or rig.nodes[0].name, pds, rig.nodes[0].body)


def observations(table: AngleTable, rig: Rig, stations: list[Station],
                 source="angles") -> Observations:
    """Angle rows -> Observations; samples with fewer than MIN_SAMPLE_ANGLES angles are
    dropped (counted in .dropped).  Raises InputError on photodiodes or stations the rig and
    station list do not know."""
    body = rigid_body(rig, source)
    names = [p.name for p in body.photodiodes]
    pd_of = {n: i for i, n in enumerate(names)}
    st_of = {s.name: i for i, s in enumerate(stations)}
    bad = sorted(set(table.photodiode) - set(pd_of))
    if bad:
        raise InputError(source, "photodiode", f"unknown photodiode(s) {bad[:5]}")
    bad = sorted(set(table.station) - set(st_of))
    if bad:
        raise InputError(source, "station", f"unknown station(s) {bad}; have {sorted(st_of)}")
    if len(table) == 0:
        raise InputError(source, None, "no angles")
    cycles, k = np.unique(table.cycle, return_inverse=True)
    counts = np.bincount(k, minlength=len(cycles))
    tau = np.bincount(k, weights=table.t_s, minlength=len(cycles)) / np.maximum(counts, 1)
    obs = Observations(body.positions, names, list(stations), cycles, tau, k,
                       np.array([pd_of[p] for p in table.photodiode], int),
                       np.array([st_of[s] for s in table.station], int),
                       np.asarray(table.rotor, int), np.asarray(table.t_s, float),
                       np.asarray(table.angle, float))
    return keep_samples(obs, counts >= MIN_SAMPLE_ANGLES, "angles of sparse samples")


def keep_samples(obs: Observations, keep_sample: np.ndarray, reason: str) -> Observations:
    """Only the samples keep_sample marks (renumbered); their angles' drops counted."""
    o = obs.subset(keep_sample[obs.k], reason)
    new = np.cumsum(keep_sample) - 1
    return replace(o, cycle=obs.cycle[keep_sample], tau=obs.tau[keep_sample], k=new[o.k])


# ---------------------------------------------------------------- the model of one capture
class BundleModel:
    """The predicted angles of Observations and their Jacobian for given station and rig
    poses.  Poses: positions (S, 3) / (K, 3) and world_from_body rotations (S|K, 3, 3);
    increments [position (3), phi (3)] with phi a world-frame rotation, R' = exp([phi]x) R."""

    def __init__(self, obs: Observations, pose_of: np.ndarray | None = None):
        """pose_of: (K,) the rig pose each sample takes (samples of one rest share one pose);
        default one pose per sample."""
        self.obs = obs
        self.pose_of = np.arange(obs.n_samples) if pose_of is None else np.asarray(pose_of, int)
        self.S, self.K = len(obs.stations), int(self.pose_of.max()) + 1
        cal = stacked_calibration(obs.stations)
        # each angle's own station calibration, arranged for both rotors at once
        self.rotor_cal = None if cal is None else rotor_calibration(
            Calibration(**{f: np.asarray(getattr(cal, f))[:, obs.st] for f in Calibration.FIELDS}))
        self._segments()

    def _segments(self) -> None:
        """Each angle's pair of samples (a, b) and weight w: pose(t) = (1-w) pose_a + w pose_b."""
        o = self.obs
        k, tau, K = o.k, o.tau, o.n_samples
        nxt = np.minimum(k + 1, K - 1)
        prv = np.maximum(k - 1, 0)
        after = o.t >= tau[k]
        a = np.where(after, k, prv)
        b = np.where(after, nxt, k)
        gap = tau[b] - tau[a]
        ok = (a != b) & (gap > 0) & (gap <= MAX_INTERP_GAP_S)
        w = np.where(ok, (o.t - tau[a]) / np.where(ok, gap, 1.0), 0.0)
        self.a = self.pose_of[np.where(ok, a, k)]
        self.b = self.pose_of[np.where(ok, b, k)]
        self.w = np.where(self.a == self.b, 0.0, w)

    def predict(self, st_pos, st_rot, rig_pos, rig_rot, jacobian: bool = True):
        """Residuals predicted - measured (M,), and with jacobian the sparse (M, 6S + 6K)."""
        o = self.obs
        a, b, w = self.a, self.b, self.w
        r_t = self.rig_rotation_at(rig_rot)
        u = np.einsum("mij,mj->mi", r_t, o.points[o.pd])            # lever arm, world
        x = (1.0 - w)[:, None] * rig_pos[a] + w[:, None] * rig_pos[b] + u
        rs = st_rot[o.st]
        d = x - st_pos[o.st]
        p_st = np.einsum("mji,mj->mi", rs, d)                          # R_s^T (x - t_s)
        ang, jac = measured_angles_and_jacobian(p_st, self.rotor_cal)
        m = np.arange(len(o.angle))
        res = wrap_angle(ang[m, o.rotor] - o.angle)
        if not jacobian:
            return res
        g = np.einsum("mij,mj->mi", rs, jac[m, o.rotor])              # d angle / d x (world)
        gu = np.cross(u, g)
        blocks = [-g, np.cross(g, d),                                   # station s
                  (1.0 - w)[:, None] * g, (1.0 - w)[:, None] * gu,      # sample a
                  w[:, None] * g, w[:, None] * gu]                      # sample b
        base = [6 * o.st, 6 * o.st + 3, 6 * (self.S + a), 6 * (self.S + a) + 3,
                6 * (self.S + b), 6 * (self.S + b) + 3]
        vals = np.concatenate(blocks, axis=1)                           # (M, 18), row-major
        cols = (np.stack(base, axis=1)[:, :, None] + np.arange(3)).reshape(len(m), 18)
        n = 6 * (self.S + self.K)
        jac = sp.csr_matrix((vals.reshape(-1), cols.reshape(-1), np.arange(0, 18 * len(m) + 1, 18)),
                            shape=(len(m), n))
        return res, jac

    def rig_rotation_at(self, rig_rot) -> np.ndarray:
        """(M, 3, 3) the rig's rotation at each angle's time: R_a turned by the fraction w of
        the way to R_b (one relative rotation per pair of neighbouring poses)."""
        a, b, w = self.a, self.b, self.w
        rel = np.zeros((self.K, 3))
        if self.K > 1:
            rel[:-1] = Rotation.from_matrix(rig_rot[1:] @ np.swapaxes(rig_rot[:-1], -1, -2)
                                            ).as_rotvec()
        step = np.where((b == a + 1)[:, None], rel[a], 0.0)
        return Rotation.from_rotvec(w[:, None] * step).as_matrix() @ rig_rot[a]


def _apply(pos, rot, delta):
    """Poses (n, 3), (n, 3, 3) moved by increments (n, 6)."""
    return pos + delta[:, :3], Rotation.from_rotvec(delta[:, 3:]).as_matrix() @ rot


# ---------------------------------------------------------------- solution
@dataclass
class BundleSolution:
    st_pos: np.ndarray
    st_rot: np.ndarray
    rig_pos: np.ndarray
    rig_rot: np.ndarray
    fixed_sample: int
    iterations: int
    cost: float
    converged: bool


class NormalSolver:
    """Solves H x = rhs for the bundle's normal matrix H (free columns: the 6S station columns
    first, then the rig's): the rig block is block-tridiagonal (each angle ties the two
    samples around it), so it is factorised as a band (scipy.linalg.cholesky_banded) and the
    stations are solved on its Schur complement (6S x 6S)."""

    def __init__(self, h: sp.spmatrix, n_station_cols: int):
        h = sp.csc_matrix(h)
        m = n_station_cols
        self.m = m
        a = h[m:, m:].tocsc()
        self.b = h[m:, :m].toarray()
        c = h[:m, :m].toarray() if m else np.eye(1)
        u = 11                                           # 6x6 blocks, neighbours only
        n = a.shape[0]
        ab = np.zeros((u + 1, n))
        for d in range(u + 1):
            diag = a.diagonal(d)
            ab[u - d, d:] = diag
        self.u = u
        self.chol = cholesky_banded(ab)                  # raises LinAlgError if not SPD
        self.ainv_b = cho_solve_banded((self.chol, False), self.b) if m else self.b
        self.schur = cho_factor(c - self.b.T @ self.ainv_b) if m else None

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        rhs = np.asarray(rhs, float)
        rs, rr = rhs[:self.m], rhs[self.m:]
        y = cho_solve_banded((self.chol, False), rr)
        if not self.m:
            return y
        xs = cho_solve(self.schur, rs - self.b.T @ y)
        return np.concatenate([xs, y - self.ainv_b @ xs])


def solve_bundle(model: BundleModel, st_pos, st_rot, rig_pos, rig_rot, fixed_sample: int, *,
                 max_iter: int = 100, fixed_stations=()) -> BundleSolution:
    """Levenberg-Marquardt (Marquardt's diagonal scaling) on the sparse normal equations, the
    rig pose of fixed_sample held (the gauge); stopping when the cost stalls."""
    S, K = model.S, model.K
    free = _free_columns(S, K, fixed_sample, fixed_stations)
    n_st_cols = 6 * (S - len(fixed_stations))
    st_pos, st_rot, rig_pos, rig_rot = (np.array(v, float) for v in (st_pos, st_rot, rig_pos,
                                                                      rig_rot))
    r, j = model.predict(st_pos, st_rot, rig_pos, rig_rot)
    cost = 0.5 * float(r @ r)
    lam, it, converged = 1e-4, 0, False
    while it < max_iter:
        it += 1
        jf = j[:, free]
        h = (jf.T @ jf).tocsc()
        gvec = jf.T @ r
        diag = h.diagonal()
        step_taken = False
        while lam < 1e12:
            try:
                lu = NormalSolver(h + sp.diags(lam * np.maximum(diag, 1e-12)), n_st_cols)
            except np.linalg.LinAlgError:   # not positive definite: more damping
                lam *= 10.0
                continue
            dx = np.zeros(6 * (S + K))
            dx[free] = -lu.solve(gvec)
            inc = dx.reshape(-1, 6)
            sp_new, sr_new = _apply(st_pos, st_rot, inc[:S])
            rp_new, rr_new = _apply(rig_pos, rig_rot, inc[S:])
            r_new = model.predict(sp_new, sr_new, rp_new, rr_new, jacobian=False)
            c_new = 0.5 * float(r_new @ r_new)
            if c_new < cost:
                rel_drop = (cost - c_new) / max(cost, 1e-300)
                st_pos, st_rot, rig_pos, rig_rot = sp_new, sr_new, rp_new, rr_new
                cost = c_new
                lam = max(lam / 5.0, 1e-9)
                step_taken = True
                break
            lam *= 5.0
        if not step_taken:
            converged = True            # no step lowers the cost: at the minimum
            break
        r, j = model.predict(st_pos, st_rot, rig_pos, rig_rot)
        if rel_drop < 1e-10:
            converged = True
            break
    return BundleSolution(st_pos, st_rot, rig_pos, rig_rot, fixed_sample, it, cost, converged)


def _free_columns(S, K, fixed_sample, fixed_stations=()) -> np.ndarray:
    """fixed_sample None: no rig pose held (the stations fix the frame)."""
    free = np.ones(6 * (S + K), bool)
    if fixed_sample is not None:
        free[6 * (S + fixed_sample): 6 * (S + fixed_sample) + 6] = False
    for s in fixed_stations:
        free[6 * s: 6 * s + 6] = False
    return np.flatnonzero(free)


# ---------------------------------------------------------------- a start without a survey
def _single_station_pose(node: Node, station: Station, angles: np.ndarray):
    """The rig's pose in one station's frame from that station's angles alone (P, 2), by the
    MAP estimator with the station at the origin; None if it finds none."""

    st = replace(station, pose=StationPose(np.zeros(3), Rotation.identity()))
    model = MeasurementModel(node, [st])
    e = estimate(Measurement(node.name, 0, 0.0, angles[:, None, :]), model, solver="lm",
                 sigma=1e-3, prior=Prior.none(), covariance=False)
    if not np.all(np.isfinite(e.position)) or e.position[0] <= 0:
        return None
    return e.position, Rotation.from_quat(e.quat_wxyz[[1, 2, 3, 0]]).as_matrix()


def _rig_poses(node: Node, stations: list[Station], dense: np.ndarray):
    """Each sample's rig pose from the stations: the MAP estimator, batched, for the samples
    the stations triangulate; the others (one station sees the rig) one at a time, warm
    started from the nearest pose found.  (K, 3), (K, 3, 3) and which are set."""

    model = MeasurementModel(node, stations)
    K = len(dense)
    pos, rot, ok = np.zeros((K, 3)), np.tile(np.eye(3), (K, 1, 1)), np.zeros(K, bool)
    if K == 0:
        return pos, rot, ok
    start, _, _ = triangulation_starts(model, dense)
    idx = np.flatnonzero(start)
    ests = estimate_batch(dense[idx], model, sigma=1e-3, prior=Prior.none(), covariance=False)
    for i, e in zip(idx, ests):
        if _usable(e):
            pos[i], rot[i], ok[i] = e.position, Rotation.from_quat(
                np.asarray(e.quat_wxyz)[[1, 2, 3, 0]]).as_matrix(), True
    # the rest (one station sees the rig): the estimator from the nearest pose, in order

    seen = (~np.isnan(dense)).reshape(K, -1).sum(axis=1) >= MIN_SAMPLE_ANGLES
    last = None
    for i in np.flatnonzero(~ok & seen):
        good = np.flatnonzero(ok)
        if good.size:
            j = good[np.argmin(np.abs(good - i))]
            last = (pos[j], rot[j])
        e = estimate(Measurement(node.name, int(i), 0.0, dense[i]), model, solver="lm",
                     sigma=1e-3, prior=Prior.none(), x0=last, covariance=False)
        if _usable(e):                  # an ambiguous single-station pose is left out
            pos[i] = e.position
            rot[i] = Rotation.from_quat(np.asarray(e.quat_wxyz)[[1, 2, 3, 0]]).as_matrix()
            ok[i] = True
    return pos, rot, ok


def _usable(e) -> bool:
    """A start pose: the estimator's ok, or "uncertain" (the fit is fine; the stations'
    declared survey errors leave it loose, which the joint estimate is there to fix)."""
    return (e.status.split(":")[0] in ("ok", "uncertain")
            and bool(np.all(np.isfinite(e.position))))


def initial_stations(obs: Observations, node: Node) -> tuple[list[Station], dict]:
    """Station poses from no survey: the rig's frame at the sample most stations see defines
    the frame; each station is placed from the rig's pose in its own frame (single-station
    pose), chained through samples where a placed and an unplaced station both see the rig.
    Returns (stations, placed: name -> sample used); unplaceable stations are left out."""
    dense = obs.dense()
    counts = (~np.isnan(dense)).sum(axis=(1, 3))            # (K, S)
    seen = counts >= MIN_SAMPLE_ANGLES
    placed: dict[int, StationPose] = {}
    used: dict[str, int] = {}
    order = np.lexsort((np.arange(len(counts)), -counts.min(axis=1), -seen.sum(axis=1)))
    k0 = int(order[0])
    for s in np.flatnonzero(seen[k0]):
        got = _single_station_pose(node, obs.stations[s], dense[k0, :, s])
        if got is not None:
            p, r = got                                      # rig in station frame
            placed[int(s)] = StationPose(-r.T @ p, Rotation.from_matrix(r.T))
            used[obs.stations[s].name] = int(obs.cycle[k0])
    progress = True
    while progress and len(placed) < len(obs.stations):
        progress = False
        known = sorted(placed)
        for s in range(len(obs.stations)):
            if s in placed:
                continue
            both = seen[:, s] & (counts[:, known] >= MIN_SAMPLE_ANGLES).any(axis=1)
            if not both.any():
                continue
            k = int(np.flatnonzero(both)[np.argmax(counts[both, s])])
            sts = [replace(obs.stations[i], pose=placed[i]) for i in known]
            rp, rr, ok = _rig_poses(node, sts, dense[k:k + 1][:, :, known])
            got = _single_station_pose(node, obs.stations[s], dense[k, :, s])
            if not ok[0] or got is None:
                continue
            p, r = got
            r_ws = rr[0] @ r.T
            placed[s] = StationPose(rp[0] - r_ws @ p, Rotation.from_matrix(r_ws))
            used[obs.stations[s].name] = int(obs.cycle[k])
            progress = True
    return [replace(obs.stations[s], pose=placed[s]) for s in sorted(placed)], used


# ---------------------------------------------------------------- rests and the gauge
def find_rests(tau, rig_pos, rig_rot, points) -> list[tuple[int, int]]:
    """Runs of samples [i, j) over which the rig rests for at least MIN_REST_S: no photodiode
    moves more than REST_MOVE_M over REST_WINDOW_S (the rig's photodiodes, not its frame:
    a narrow rig's roll is noisy, its photodiodes are not).  REST_MARGIN_S is left off each
    end, where a motion starts or stops slowly."""
    if len(tau) < 2:
        return []
    from scipy.ndimage import median_filter

    x = rig_pos[:, None, :] + np.einsum("kij,pj->kpi", rig_rot, points)     # (K, P, 3)
    lag = np.searchsorted(tau, tau - REST_WINDOW_S)                          # a window back
    # the median over 7 samples: one noisy sample (a few angles missing) breaks no rest
    move = median_filter(np.linalg.norm(x - x[lag], axis=-1).max(axis=1), size=7,
                         mode="nearest")
    still = (tau - tau[lag] >= 0.5 * REST_WINDOW_S) & (move < REST_MOVE_M)
    runs, i = [], 0
    while i < len(still):
        if not still[i]:
            i += 1
            continue
        j = i
        while j < len(still) and still[j]:
            j += 1
        lo = np.searchsorted(tau, tau[lag[i]] + REST_MARGIN_S)
        hi = np.searchsorted(tau, tau[j - 1] - REST_MARGIN_S, side="right")
        if hi > lo and tau[hi - 1] - tau[lo] >= MIN_REST_S:
            runs.append((int(lo), int(hi)))
        i = j
    return runs


def gauge_frame(rest1_pos, rest1_rot, rest2_pos=None, rest3_pos=None):
    """(origin, F, how): the gauge frame's origin and axes (columns x, y, z) in the solve's
    frame, and how its axes were set.

    origin: the rig's position at the first rest.  x: towards its position at the second rest.
    z (the floor's normal): perpendicular to the plane of the three rests' positions, on the
    side of the rig's z axis.  With fewer rests the rig's own axes at the first rest stand in
    (x, then z): weaker, since they carry the rig's construction error and, for a narrow rig,
    the noise of its roll."""
    p1, r1 = np.asarray(rest1_pos, float), np.asarray(rest1_rot, float)
    z, x = r1[:, 2], r1[:, 0]
    how = "x axis and floor: the rig's axes at the first rest"
    if rest2_pos is not None:
        x = np.asarray(rest2_pos, float) - p1
        how = "x axis: towards the second rest; floor: the rig's z axis at the first rest"
        if rest3_pos is not None:
            n = np.cross(x, np.asarray(rest3_pos, float) - p1)
            z = np.sign(n @ z) * n / np.linalg.norm(n)
            how = "x axis: towards the second rest; floor: the plane of the three rests"
    x = x - z * (x @ z)
    x = x / np.linalg.norm(x)
    return p1, np.stack([x, np.cross(z, x), z], axis=1), how


def to_gauge(origin, frame, pos, rot):
    """Positions (n, 3) and rotations (n, 3, 3) into the gauge frame."""
    return (np.asarray(pos) - origin) @ frame, frame.T @ np.asarray(rot)


@dataclass
class Gauge:
    rests: list                  # samples [i, j) of the first, second and third rest used
    floor_from: str
    description: str

    @property
    def rest1(self):
        return self.rests[0] if self.rests else None


def _middle(run) -> int:
    return (run[0] + run[1] - 1) // 2


def choose_gauge(obs: Observations, rig_pos, rig_rot, points) -> Gauge:
    """The first rest; the next rest MIN_REST_BASELINE_M or more from it (the x mark); the
    next rest as far from the line through those two (the y mark)."""
    rests = find_rests(obs.tau, rig_pos, rig_rot, points)
    span = lambda r: f"{obs.tau[r[0]]:.2f}-{obs.tau[r[1] - 1]:.2f} s"
    if not rests:
        return Gauge([], "the rig's axes at its first sample",
                     "no rest found: origin and axes from the rig at its first sample")
    used = [rests[0]]
    p1 = rig_pos[_middle(rests[0])]
    for r in rests[1:]:
        p = rig_pos[_middle(r)]
        if len(used) == 1 and np.linalg.norm(p - p1) >= MIN_REST_BASELINE_M:
            used.append(r)
        elif len(used) == 2:
            x = rig_pos[_middle(used[1])] - p1
            off = np.linalg.norm(np.cross(x / np.linalg.norm(x), p - p1))
            if off >= MIN_REST_BASELINE_M:
                used.append(r)
                break
    _, _, how = gauge_frame(p1, rig_rot[_middle(rests[0])],
                            *[rig_pos[_middle(r)] for r in used[1:]])
    where = "; ".join(f"rest {i + 1} {span(r)}" for i, r in enumerate(used))
    return Gauge(used, how, f"origin: the rig at its first rest; {how} ({where})")


def rest_poses(n_samples: int, gauge: Gauge) -> np.ndarray:
    """pose_of for BundleModel: the samples of each rest share one pose."""
    pose_of = np.arange(n_samples)
    for r in gauge.rests:
        pose_of[r[0]:r[1]] = r[0]
    _, pose_of = np.unique(pose_of, return_inverse=True)
    return pose_of


# ---------------------------------------------------------------- uncertainty
def _covariances(model: BundleModel, sol: BundleSolution, sigma: float, sigma_q: np.ndarray,
                 extra_rows: np.ndarray):
    """Covariance of [stations (6S), the extra parameter rows] from the angle noise sigma and
    the photodiode-position covariance sigma_q (3P, 3P): (noise part, construction part)."""
    S, K = model.S, model.K
    free = _free_columns(S, K, sol.fixed_sample)
    pos_in_free = -np.ones(6 * (S + K), int)
    pos_in_free[free] = np.arange(len(free))
    rows = np.concatenate([np.arange(6 * S), extra_rows])
    idx = pos_in_free[rows]
    _, j = model.predict(sol.st_pos, sol.st_rot, sol.rig_pos, sol.rig_rot)
    jf = j[:, free]
    h = (jf.T @ jf).tocsc()
    lu = NormalSolver(h + sp.identity(h.shape[0], format="csc") * 1e-12 * h.diagonal().max(),
                      6 * S)
    e = np.zeros((len(free), len(rows)))
    sel = idx >= 0
    e[idx[sel], np.flatnonzero(sel)] = 1.0
    cov_noise = sigma ** 2 * lu.solve(e)[idx.clip(0)] * sel[:, None] * sel[None, :]
    cov_rig = np.zeros_like(cov_noise)
    if sigma_q is not None and np.any(sigma_q):
        bq = _point_jacobian(model, sol)                    # (M, 3P)
        y = lu.solve((jf.T @ bq).toarray())                 # -d x / d q
        yz = y[idx.clip(0)] * sel[:, None]
        cov_rig = yz @ sigma_q @ yz.T
    return cov_noise, cov_rig


def _point_jacobian(model: BundleModel, sol: BundleSolution) -> sp.csr_matrix:
    """d residual / d photodiode positions in the rig frame: (M, 3P)."""
    o = model.obs
    a, b, w = model.a, model.b, model.w
    r_t = model.rig_rotation_at(sol.rig_rot)
    rs = sol.st_rot[o.st]
    u = np.einsum("mij,mj->mi", r_t, o.points[o.pd])
    x = (1.0 - w)[:, None] * sol.rig_pos[a] + w[:, None] * sol.rig_pos[b] + u
    p_st = np.einsum("mji,mj->mi", rs, x - sol.st_pos[o.st])
    _, jac = measured_angles_and_jacobian(p_st, model.rotor_cal)
    m = np.arange(len(o.angle))
    g = np.einsum("mij,mj->mi", rs, jac[m, o.rotor])
    gq = np.einsum("mi,mij->mj", g, r_t)                    # d angle / d q (rig frame)
    cols = 3 * o.pd[:, None] + np.arange(3)[None, :]
    return sp.csr_matrix((gq.reshape(-1), (np.repeat(m, 3), cols.reshape(-1))),
                         shape=(len(m), 3 * len(o.points)))


def construction_covariance(rig: Rig, node: Node) -> np.ndarray:
    """(3P, 3P) covariance of the photodiode positions from the rig's declared tolerance:
    independent per photodiode (config.Node.photodiode_position_sigma_m), plus each node's mount
    (config.Rig.construction)
    (its photodiodes shifted together, and turned together about their centroid: a board
    tilted on a bar moves its photodiodes little, but a station that sees only that board
    takes its tilt for the whole rig's)."""
    c = rig.construction or {}
    s_pd = np.repeat([n.photodiode_position_sigma_m for n in rig.nodes],
                     [len(n.photodiodes) for n in rig.nodes])
    s_mount = float(c.get("node_mount_position_sigma_m", 0.0))
    s_turn = np.radians(float(c.get("node_mount_angle_sigma_deg", 0.0)))
    cov = np.diag(np.repeat(s_pd ** 2, 3))
    owner = np.array([p.name.split("/")[0] for p in node.photodiodes])
    pts = node.positions
    for name in np.unique(owner):
        idx = np.flatnonzero(owner == name)
        cols = (3 * idx[:, None] + np.arange(3)).reshape(-1)
        # d p_i = shift + turn x (p_i - centroid): the Jacobian over [shift, turn]
        d = pts[idx] - pts[idx].mean(axis=0)
        a = np.zeros((3 * len(idx), 6))
        for k, v in enumerate(d):
            a[3 * k:3 * k + 3, :3] = np.eye(3)
            a[3 * k:3 * k + 3, 3:] = -np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]],
                                                [-v[1], v[0], 0]])
        cov[np.ix_(cols, cols)] += a @ np.diag([s_mount ** 2] * 3 + [s_turn ** 2] * 3) @ a.T
    return cov


def built_body(rig: Rig, source="rig") -> tuple[Node, np.ndarray, list]:
    """The rig as built: (its rigid body with the photodiode positions the measurements after
    assembly give, their (3P, 3P) covariance, the measurements with what they changed).

    The declared construction tolerance (construction_covariance) is the prior; each distance
    measured between two photodiodes (rig.construction["distances"], "node/photodiode" names)
    is a reading of |q_b - q_a| with the measurement's sigma.  The positions are the Gaussian
    posterior's mean (an iterated Kalman update: the distance is not linear in them), the
    covariance its covariance: along each measured line the tolerance shrinks to the
    measurement's, elsewhere it stays.  Without measurements: the nominal positions and the
    declared tolerance.  A distance declared without its reading (planned, not taken) changes
    nothing and is reported as not measured.  Raises InputError as rigid_body does."""
    node = rigid_body(rig, source)
    cov = construction_covariance(rig, node)
    declared = (rig.construction or {}).get("distances") or []
    dists = [d for d in declared if d["distance_m"] is not None]
    planned = [{"between": d["between"], "distance_m": None, "sigma_m": d["sigma_m"],
                "note": "not measured: the scale rests on the construction tolerance"}
               for d in declared if d["distance_m"] is None]
    if not dists:
        return node, cov, planned
    at = {p.name: i for i, p in enumerate(node.photodiodes)}
    pairs = np.array([[at[d["between"][0]], at[d["between"][1]]] for d in dists])
    z = np.array([d["distance_m"] for d in dists])
    r = np.diag([d["sigma_m"] ** 2 for d in dists])
    q0 = node.positions.reshape(-1)
    q = q0.copy()
    for _ in range(5):
        pts = q.reshape(-1, 3)
        v = pts[pairs[:, 1]] - pts[pairs[:, 0]]
        h = np.linalg.norm(v, axis=1)
        u = v / h[:, None]
        jac = np.zeros((len(dists), q.size))
        for i, (a, b) in enumerate(pairs):
            jac[i, 3 * b:3 * b + 3], jac[i, 3 * a:3 * a + 3] = u[i], -u[i]
        gain = cov @ jac.T @ np.linalg.pinv(jac @ cov @ jac.T + r, hermitian=True)
        q_new = q0 + gain @ (z - h - jac @ (q0 - q))
        done = np.abs(q_new - q).max() < 1e-12
        q = q_new
        if done:
            break
    post = cov - gain @ jac @ cov
    pts = q.reshape(-1, 3)
    built = replace(node, photodiodes=[replace(p, position=pts[i])
                                       for i, p in enumerate(node.photodiodes)])
    nominal = node.positions
    report = [{"between": d["between"], "distance_m": d["distance_m"], "sigma_m": d["sigma_m"],
               "nominal_m": float(np.linalg.norm(nominal[b] - nominal[a])),
               "built_m": float(np.linalg.norm(pts[b] - pts[a])),
               "prior_sigma_m": float(np.sqrt(max(jac[i] @ cov @ jac[i], 0.0))),
               "posterior_sigma_m": float(np.sqrt(max(jac[i] @ post @ jac[i], 0.0)))}
              for i, (d, (a, b)) in enumerate(zip(dists, pairs))]
    return built, 0.5 * (post + post.T), report + planned


def _gauge_jacobian(sol, fixed: int, others: list, S: int):
    """Numerical d (stations in the gauge frame, as increments) / d [stations (6S), the other
    rests' positions (3 each)] in the solve's frame; the first rest is the fixed pose."""
    def stations_in_gauge(st_pos, st_rot, rest_pos):
        o, f, _ = gauge_frame(sol.rig_pos[fixed], sol.rig_rot[fixed], *rest_pos)
        return to_gauge(o, f, st_pos, st_rot)

    rest_pos = [sol.rig_pos[k] for k in others]
    p0, r0 = stations_in_gauge(sol.st_pos, sol.st_rot, rest_pos)
    n = 6 * S + 3 * len(others)
    g = np.zeros((6 * S, n))
    h = 1e-7
    for c in range(n):
        d = np.zeros(n)
        d[c] = h
        sp_, sr_ = _apply(sol.st_pos, sol.st_rot, d[:6 * S].reshape(S, 6))
        moved = [p + d[6 * S + 3 * i: 6 * S + 3 * i + 3] for i, p in enumerate(rest_pos)]
        p1, r1 = stations_in_gauge(sp_, sr_, moved)
        drot = Rotation.from_matrix(r1 @ np.swapaxes(r0, -1, -2)).as_rotvec()
        g[:, c] = np.concatenate([(p1 - p0) / h, drot / h], axis=1).reshape(-1)
    return g


# ---------------------------------------------------------------- the whole calibration
@dataclass
class StationCalibration:
    stations: list[Station]              # calibrated, in the gauge frame
    covariance: dict                     # name -> (6, 6) [position m, rotation rad (world)]
    covariance_noise: dict               # the angle-noise part alone
    residual_rms_rad: float
    gauge: Gauge
    rig_times: np.ndarray                # (K,) sample times
    rig_pos: np.ndarray                  # (K, 3) gauge frame (a rest's samples: its one pose)
    rig_rot: np.ndarray                  # (K, 3, 3)
    unobserved: list                     # what the capture could not pin down
    not_calibrated: list                 # stations with no pose at all
    iterations: int
    converged: bool
    n_angles: int
    dropped: dict
    initial: str
    status: str
    rig_measurements: list = field(default_factory=list)   # built_body's, what each changed

    def sigmas(self, name: str) -> tuple[float, float]:
        """(position_sigma_m, orientation_sigma_deg): the rms lengths of the position and
        rotation errors the covariance expects, sqrt(trace) of each 3x3 block."""
        c = self.covariance[name]
        return (float(np.sqrt(np.trace(c[:3, :3]))),
                float(np.degrees(np.sqrt(np.trace(c[3:, 3:])))))

    def axis_sigmas(self, name: str) -> tuple[float, float]:
        """(m, deg): 1 sigma per axis along the worst axis (sqrt of the largest eigenvalue of
        each 3x3 block), what a station file's position_sigma_m / orientation_sigma_deg mean
        (lighthouse.config.Station, the estimator's consistency test: per axis, isotropic)."""
        c = np.asarray(self.covariance[name])
        return (float(np.sqrt(max(np.linalg.eigvalsh(c[:3, :3]).max(), 0.0))),
                float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(c[3:, 3:]).max(), 0.0)))))

    def report(self) -> dict:
        st = {}
        for s in self.stations:
            ps, os_ = self.sigmas(s.name)
            st[s.name] = {"position_m": [float(v) for v in s.pose.position],
                          "quat_wxyz": [float(v) for v in rotation_to_quat_wxyz(s.pose.rotation)],
                          "position_sigma_m": ps, "orientation_sigma_deg": os_,
                          "axis_sigma": dict(zip(("position_m", "orientation_deg"),
                                                 self.axis_sigmas(s.name))),
                          "covariance": np.asarray(self.covariance[s.name]).tolist(),
                          "covariance_angle_noise_only":
                              np.asarray(self.covariance_noise[s.name]).tolist()}
        return {"status": self.status, "stations": st, "residual_rms_rad": self.residual_rms_rad,
                "angles_used": self.n_angles, "samples": int(len(self.rig_times)),
                "dropped": self.dropped, "iterations": self.iterations,
                "converged": self.converged, "initial": self.initial,
                "gauge": {"description": self.gauge.description,
                          "floor_from": self.gauge.floor_from,
                          "rests_s": [_span(self.rig_times, r) for r in self.gauge.rests]},
                "unobserved": self.unobserved, "not_calibrated": self.not_calibrated,
                "rig_measurements": self.rig_measurements,
                "covariance_frame": "6x6 over [x, y, z (m), phi_x, phi_y, phi_z (rad)], phi a "
                                    "world-frame rotation of the station, gauge frame",
                "sigma_meaning": "position_sigma_m, orientation_sigma_deg: the rms length of "
                                 "the position and rotation errors (sqrt of each 3x3 block's "
                                 "trace), to compare with position_error_m and "
                                 "orientation_error_deg; axis_sigma: 1 sigma along the worst "
                                 "axis, what the station file's keys of the same names hold"}


def _span(times, run):
    return None if run is None else [float(times[run[0]]), float(times[run[1] - 1])]


def calibrate_stations(table: AngleTable, rig: Rig, stations: list[Station], *,
                       initial: list[Station] | None = None, source="angles",
                       progress=None) -> StationCalibration:
    """The joint estimate of every station's pose and the rig's pose at every sample.

    stations: the capture's stations (names, indices, calibration; their poses are not used);
    initial: surveyed station poses to start from (None: from no survey, initial_stations).
    Raises InputError on angles the rig or stations do not name, or a capture from which no
    station can be placed."""
    obs = observations(table, rig, stations, source)
    node, cov_q, measured = built_body(rig, source)
    obs = replace(obs, points=node.positions)
    if initial is not None:
        by_name = {s.name: s for s in initial}
        start = [replace(s, pose=by_name[s.name].pose) for s in obs.stations if s.name in by_name]
        init_text = "survey (--stations)"
    else:
        start, used = initial_stations(obs, node)
        init_text = "no survey: single-station poses of the rig at cycles " + ", ".join(
            f"{k}: {v}" for k, v in used.items())
    if not start:
        raise InputError(source, None, "no station could be placed: no sample where a station "
                         f"sees {MIN_SAMPLE_ANGLES} or more angles of the rig")
    names = [s.name for s in start]
    missing = [s.name for s in obs.stations if s.name not in names]
    # keep only the placed stations' angles
    keep_st = np.isin(np.array([s.name for s in obs.stations])[obs.st], names)
    o2 = obs.subset(keep_st, "angles of stations not placed")
    st_index = {s.name: i for i, s in enumerate(start)}
    remap = np.array([st_index.get(s.name, -1) for s in obs.stations])
    obs = replace(o2, st=remap[o2.st], stations=[replace(s, pose=s.pose) for s in start])
    # the rig at every sample from the start stations
    rp, rr, ok = _rig_poses(node, obs.stations, obs.dense())
    obs = keep_samples(obs, ok, "angles of samples without a start pose")
    rp, rr = rp[ok], rr[ok]
    if progress:
        progress(1)
    st_pos = np.array([s.pose.position for s in obs.stations])
    st_rot = np.array([s.pose.rotation.as_matrix() for s in obs.stations])
    model = BundleModel(obs)
    sol = solve_bundle(model, st_pos, st_rot, rp, rr, 0)
    # outliers (reflections, a mis-assigned sweep): drop and solve again, counted
    for _ in range(3):
        r = model.predict(sol.st_pos, sol.st_rot, sol.rig_pos, sol.rig_rot, jacobian=False)
        mad = 1.4826 * np.median(np.abs(r - np.median(r)))
        bad = np.abs(r) > OUTLIER_SIGMAS * max(mad, 1e-6)
        if not bad.any():
            break
        obs = obs.subset(~bad, f"outliers (> {OUTLIER_SIGMAS:g} robust sigmas)")
        # a sample left with too few angles would float: drop it (counted) with its pose
        enough = np.bincount(obs.k, minlength=obs.n_samples) >= MIN_SAMPLE_ANGLES
        obs = keep_samples(obs, enough, "angles of samples the outliers left sparse")
        model = BundleModel(obs)
        sol = solve_bundle(model, sol.st_pos, sol.st_rot, sol.rig_pos[enough],
                           sol.rig_rot[enough], 0)
    if progress:
        progress(1)
    # the rests: each one pose, the first held fixed (the gauge)
    gauge = choose_gauge(obs, sol.rig_pos, sol.rig_rot, obs.points)
    pose_of = rest_poses(obs.n_samples, gauge)
    first = pose_of[gauge.rest1[0]] if gauge.rest1 else 0
    others = [int(pose_of[r[0]]) for r in gauge.rests[1:]]
    if gauge.rest1 is not None:
        rig_p = np.zeros((pose_of.max() + 1, 3))
        np.add.at(rig_p, pose_of, sol.rig_pos)
        rig_p /= np.bincount(pose_of)[:, None]
        rig_r = sol.rig_rot[np.unique(pose_of, return_index=True)[1]]
        model = BundleModel(obs, pose_of)
        sol = solve_bundle(model, sol.st_pos, sol.st_rot, rig_p, rig_r, first)
    if progress:
        progress(1)
    r = model.predict(sol.st_pos, sol.st_rot, sol.rig_pos, sol.rig_rot, jacobian=False)
    S, K = model.S, model.K
    dof = max(len(r) - 6 * (S + K - 1), 1)
    sigma = float(np.sqrt((r @ r) / dof))
    extra = np.array([6 * (S + k) + i for k in others for i in range(3)], int)
    cov_n, cov_r = _covariances(model, sol, sigma, cov_q, extra)
    g = _gauge_jacobian(sol, first, others, S)
    cov_n, cov_all = g @ cov_n @ g.T, g @ (cov_n + cov_r) @ g.T
    origin, frame, _ = gauge_frame(sol.rig_pos[first], sol.rig_rot[first],
                                   *[sol.rig_pos[k] for k in others])
    gp, gr = to_gauge(origin, frame, sol.st_pos, sol.st_rot)
    rig_p, rig_r = to_gauge(origin, frame, sol.rig_pos[pose_of], sol.rig_rot[pose_of])
    out_st, cov, cov_noise, unobs = [], {}, {}, []
    for s, st in enumerate(obs.stations):
        blk = slice(6 * s, 6 * s + 6)
        cov[st.name], cov_noise[st.name] = cov_all[blk, blk], cov_n[blk, blk]
        out_st.append(_with_sigmas(replace(st, pose=StationPose(gp[s], Rotation.from_matrix(gr[s]))),
                                   cov_all[blk, blk]))
        unobs.extend(_unobserved(st.name, cov_all[blk, blk]))
    status = "ok"
    still = 0 if gauge.rest1 is None else gauge.rest1[1] - gauge.rest1[0]
    if still >= STATIC_SHARE * obs.n_samples:
        unobs.append({"station": "all", "what": "range and scale: the rig rests for "
                      f"{still} of {obs.n_samples} samples, so each station's distance comes "
                      "from the rig's apparent size alone and model errors the residuals do "
                      "not show are not in the covariance", "sigma": None, "unit": None})
    if unobs or missing:
        status = "underdetermined: " + "; ".join(
            [f"{u['station']}: {u['what']}" for u in unobs]
            + [f"{m}: not placed (no sample it sees well enough)" for m in missing])
    elif not sol.converged:
        status = f"not converged after {sol.iterations} iterations"
    if progress:
        progress(1)
    return StationCalibration(out_st, cov, cov_noise, float(np.sqrt(np.mean(r * r))), gauge,
                              obs.tau, rig_p, rig_r, unobs, missing, sol.iterations,
                              sol.converged, len(r), obs.dropped, init_text, status, measured)


def _with_sigmas(st: Station, cov: np.ndarray) -> Station:
    """The station with its pose's 1-sigma per axis (worst axis) in the Station fields the
    estimator's consistency test reads, where lighthouse.config.Station has them."""
    have = {f.name for f in dataclasses.fields(st)}
    sig = {"position_sigma_m": float(np.sqrt(max(np.linalg.eigvalsh(cov[:3, :3]).max(), 0.0))),
           "orientation_sigma_deg": float(np.degrees(np.sqrt(max(
               np.linalg.eigvalsh(cov[3:, 3:]).max(), 0.0))))}
    return replace(st, **{k: v for k, v in sig.items() if k in have})


def _unobserved(name: str, cov: np.ndarray) -> list:
    """Directions of one station's pose whose sigma exceeds the thresholds."""
    out = []
    for block, unit, thr, what in ((slice(0, 3), 1.0, UNOBSERVED_POSITION_M, "position"),
                                   (slice(3, 6), np.degrees(1.0), UNOBSERVED_ANGLE_DEG,
                                    "orientation")):
        w, v = np.linalg.eigh(cov[block, block])
        for val, vec in zip(w, v.T):
            s = float(np.sqrt(max(val, 0.0)) * unit)
            if s > thr or not np.isfinite(s):
                axis = [round(float(x), 3) for x in vec]
                out.append({"station": name, "what": f"{what} along {axis}",
                            "sigma": s, "unit": "m" if what == "position" else "deg"})
    return out
