"""The per-sweep EKF compiled: estimator/tracking.py's PoseTracker (the reference it is tested
equal to, tests/test_tracking.py) with one-row measurement updates (estimator/sweep_row.py).

filter_stream() runs one node's filter over its angles: the compiled loop predicts and updates
angle by angle and stops only where PoseTracker's loop needs Python, at a cycle that starts
with the filter lost (a MAP re-initialisation, estimator.estimate); it records every angle's
innovation and, after each sweep (the angles of one cycle, station and rotor), the state.
The state is PoseTracker's: the 12 motion states, 6 per station with declared survey errors
and, with photodiode_errors="states", 3 per photodiode (tracking.FilterErrors; none: the
12-state filter, the same operations as without them).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from lighthouse.geometry import quat_wxyz_to_rotation
from .model import MeasurementModel
from .sweep_row import RowConstants, row_angle_jacobian
from .tracking import AngleStream, FilterErrors, TrackerConfig, initial_covariance, map_start

# config vector layout (the kernel takes plain arrays)
_SIGMA, _QA, _QW, _GATE, _LOST_P, _LOST_A, _REINIT, _PD_VAR = range(8)
# scalar state layout
_T, _LAST, _CONSEC, _NACC, _NREJ, _FRESH = range(6)


@njit(cache=True, inline="always", error_model="numpy")
def _exp_so3(x, y, z, out):
    """out = exp([phi]x), phi = (x, y, z) (Rodrigues): lighthouse.rotations.exp_so3's scalar
    path written again because a numba kernel cannot call Python (the filter is tested equal
    to tracking.PoseTracker, which uses that one)."""
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        a, b = 1.0, 0.5
    else:
        th = np.sqrt(th2)
        a, b = np.sin(th) / th, (1.0 - np.cos(th)) / th2
    # I + a K + b K^2, K = [phi]x, K^2 = phi phi^T - th2 I
    out[0, 0] = 1.0 + b * (x * x - th2)
    out[1, 1] = 1.0 + b * (y * y - th2)
    out[2, 2] = 1.0 + b * (z * z - th2)
    out[0, 1] = -a * z + b * x * y
    out[1, 0] = a * z + b * x * y
    out[0, 2] = a * y + b * x * z
    out[2, 0] = -a * y + b * x * z
    out[1, 2] = -a * x + b * y * z
    out[2, 1] = a * x + b * y * z


@njit(cache=True, inline="always", error_model="numpy")
def _rotate_left(E, R):
    """R <- E R (3x3, in place)."""
    for c in range(3):
        r0, r1, r2 = R[0, c], R[1, c], R[2, c]
        for r in range(3):
            R[r, c] = E[r, 0] * r0 + E[r, 1] * r1 + E[r, 2] * r2


@njit(cache=True, error_model="numpy")
def _predicted_cov(P, w0, w1, w2, dt, qa, qw, E, FP):
    """P <- F P F^T + Q of PoseTracker._transition (P symmetric), written out by blocks: F = I
    except F[p, v] = F[phi, w] = dt I and F[phi, phi] = E = exp([w dt]x) (the error
    states, from 12 on, are constant: their block stays, their columns get F on the left
    only).  FP (6, n): the rows of F P that differ from P.  Within the motion block the lower
    triangle is computed, the upper mirrored."""
    n = P.shape[0]
    _exp_so3(w0 * dt, w1 * dt, w2 * dt, E)
    for i in range(3):
        e0, e1, e2 = E[i, 0], E[i, 1], E[i, 2]
        for j in range(n):
            FP[i, j] = P[i, j] + dt * P[6 + i, j]
        for j in range(n):
            FP[3 + i, j] = e0 * P[3, j] + e1 * P[4, j] + e2 * P[5, j] + dt * P[9 + i, j]
    # (F P) F^T, i >= j: F on the columns.  Rows 6-11 of F P are P's (changed in place:
    # their columns 6-11 stay), rows 0-5 are FP's
    for i in range(6, 12):
        r3, r4, r5 = P[i, 3], P[i, 4], P[i, 5]
        for j in range(3):
            P[i, j] = P[i, j] + dt * P[i, 6 + j]
        for j in range(3):
            P[i, 3 + j] = r3 * E[j, 0] + r4 * E[j, 1] + r5 * E[j, 2] + dt * P[i, 9 + j]
    for i in range(6):
        for j in range(min(i + 1, 3)):
            P[i, j] = FP[i, j] + dt * FP[i, 6 + j]
        for j in range(3, i + 1):
            P[i, j] = (FP[i, 3] * E[j - 3, 0] + FP[i, 4] * E[j - 3, 1]
                       + FP[i, 5] * E[j - 3, 2] + dt * FP[i, 6 + j])
    d3, d2 = dt ** 3 / 3.0, dt ** 2 / 2.0
    for i in range(3):
        P[i, i] += qa * d3
        P[6 + i, i] += qa * d2
        P[6 + i, 6 + i] += qa * dt
        P[3 + i, 3 + i] += qw * d3
        P[9 + i, 3 + i] += qw * d2
        P[9 + i, 9 + i] += qw * dt
    for i in range(12):
        for j in range(min(i, 6)):
            P[j, i] = P[i, j]
    for j in range(12, n):                   # pose x error states: F P (rows 6-11 stay)
        for i in range(6):
            P[i, j] = FP[i, j]
            P[j, i] = FP[i, j]


@njit(cache=True, error_model="numpy")
def _max_sigma_beyond(P, o, limit):
    """sqrt(largest eigenvalue of the symmetric 3x3 block P[o:o+3, o:o+3]) > limit.  The
    eigenvalue lies between the largest diagonal element and the trace (P is positive
    semi-definite): only a block near the limit needs the eigenvalues."""
    d0, d1, d2 = P[o, o], P[o + 1, o + 1], P[o + 2, o + 2]
    lim2 = limit * limit
    if max(d0, d1, d2) > lim2 * (1.0 + 1e-6):
        return True
    if d0 + d1 + d2 < lim2 * (1.0 - 1e-6):
        return False
    return np.sqrt(max(np.linalg.eigvalsh(P[o:o + 3, o:o + 3].copy()).max(), 0.0)) > limit


@njit(cache=True, error_model="numpy")
def _is_lost(P, consec, fresh, cfg):
    """PoseTracker.is_lost."""
    if fresh:
        return consec >= cfg[_REINIT]
    return (_max_sigma_beyond(P, 0, cfg[_LOST_P]) or _max_sigma_beyond(P, 3, cfg[_LOST_A])
            or consec >= cfg[_REINIT])


@njit(cache=True, error_model="numpy")
def _pose_given_stations(P, C):
    """C (6, 6) <- P_pp - P_pe P_ee^-1 P_ep: the pose's uncertainty were the error states
    known, the filter's own (what its angles leave; the station survey's and the rig's part
    is the same for any estimator and stays in P_pp).  Error states of zero variance (a
    station declaring only a position or only an orientation sigma) are left out."""
    ns = P.shape[0]
    idx = np.empty(ns - 12, np.int64)
    q = 0
    for j in range(12, ns):
        if P[j, j] > 0.0:
            idx[q] = j
            q += 1
    Pee = np.empty((q, q))
    Pep = np.empty((q, 6))
    for a in range(q):
        for b in range(q):
            Pee[a, b] = P[idx[a], idx[b]]
        for c in range(6):
            Pep[a, c] = P[idx[a], c]
    G = np.linalg.solve(Pee, Pep) if q else Pep                   # (q, 6)
    for r in range(6):
        for c in range(6):
            acc = P[r, c]
            for a in range(q):
                acc -= Pep[a, r] * G[a, c]
            C[r, c] = acc


@njit(cache=True, error_model="numpy")
def _station_row(pd, A, centre, tan_tilt, phase, curve, gibmag, gibphase, x, R, i, k,
                 e, Rb, H, Hb, pq, Rq):
    """PoseTracker.measurement_row for a station with error states (nominal correction e,
    Rb): the row at the pose the surveyed station sees, H (6,) <- d angle / d[p, phi],
    Hb (6,) <- d angle / d[station position, rotation].  pq (3,), Rq (3, 3): scratch."""
    c0, c1, c2 = centre[k, 0], centre[k, 1], centre[k, 2]
    d0, d1, d2 = x[0] - c0 - e[0], x[1] - c1 - e[1], x[2] - c2 - e[2]
    pq[0] = c0 + Rb[0, 0] * d0 + Rb[1, 0] * d1 + Rb[2, 0] * d2     # s + Rb^T (p - s - e)
    pq[1] = c1 + Rb[0, 1] * d0 + Rb[1, 1] * d1 + Rb[2, 1] * d2
    pq[2] = c2 + Rb[0, 2] * d0 + Rb[1, 2] * d1 + Rb[2, 2] * d2
    for r in range(3):                                             # Rb^T R
        for c in range(3):
            Rq[r, c] = Rb[0, r] * R[0, c] + Rb[1, r] * R[1, c] + Rb[2, r] * R[2, c]
    f = row_angle_jacobian(pd, A, centre, tan_tilt, phase, curve, gibmag, gibphase,
                           pq, Rq, i, k, H)
    for o in (0, 3):                                               # back to the world: Rb H
        h0, h1, h2 = H[o], H[o + 1], H[o + 2]
        for r in range(3):
            H[o + r] = Rb[r, 0] * h0 + Rb[r, 1] * h1 + Rb[r, 2] * h2
    v0, v1, v2 = d0, d1, d2                                        # lever x - s - e, world
    for c in range(3):
        v0 += R[0, c] * pd[i, c]
        v1 += R[1, c] * pd[i, c]
        v2 += R[2, c] * pd[i, c]
    Hb[0], Hb[1], Hb[2] = -H[0], -H[1], -H[2]
    Hb[3] = H[1] * v2 - H[2] * v1                                  # g x v
    Hb[4] = H[2] * v0 - H[0] * v2
    Hb[5] = H[0] * v1 - H[1] * v0
    return f


@njit(cache=True, error_model="numpy")
def _run(pd, A, centre, tan_tilt, phase, curve, gibmag, gibphase,
         t, ipd, col, angle, cycle_start, sweep_end, sweep_of,
         i0, check_first, cfg, slot, rotor_var, gauge, x, R, P, s, eb, Rb, dpd,
         d2_out, nu_out, hph_out, acc_out, sw_x, sw_R, sw_P, sw_s, sw_C):
    """Predict + one-row update per angle from i0 on; returns the index of the first cycle
    start (not i0 unless check_first) where the filter is lost, or len(t).  The error states
    (tracking.FilterErrors) after the 12 motion states: slot (S,) each station's block or -1,
    eb (nb, 3), Rb (nb, 3, 3) their nominal corrections; dpd (P or 0, 3) the photodiodes'
    (node frame), their blocks last; gauge (n_e, n_e): the projector their gain goes through
    (FilterErrors.gauge); rotor_var (2 S,) and cfg[_PD_VAR]: the white model variance.  sw_C
    (m, 6, 6) with error states: after each sweep, the pose covariance given them
    (_pose_given_stations)."""
    n = len(t)
    ns = P.shape[0]
    nb = len(eb)
    npd = len(dpd)
    od0 = 12 + 6 * nb                # the first photodiode state
    H = np.empty(6)
    Hb = np.empty(6)
    Hd = np.empty(3)
    pe = np.empty(3)                 # the pose's position the model sees: p + R dpd
    pq = np.empty(3)
    Rq = np.empty((3, 3))
    E = np.empty((3, 3))
    FP = np.empty((6, ns))
    Pn = np.empty((ns, ns))      # the prediction at a cycle start (the lost test's)
    PH = np.empty(ns)
    K = np.empty(ns)
    sig2 = cfg[_SIGMA] ** 2
    stop = n
    for i in range(i0, n):
        dt = t[i] - s[_T]
        predicted = False
        if cycle_start[i] and (i != i0 or check_first):
            if dt > 0:
                Pn[:, :] = P
                _predicted_cov(Pn, x[6], x[7], x[8], dt, cfg[_QA], cfg[_QW], E, FP)
                predicted = True
                lost = _is_lost(Pn, s[_CONSEC], s[_FRESH] > 0, cfg)
            else:
                lost = _is_lost(P, s[_CONSEC], s[_FRESH] > 0, cfg)
            if lost:
                stop = i
                break
        if dt > 0:                                   # predict
            if predicted:
                P[:, :] = Pn
            else:
                _predicted_cov(P, x[6], x[7], x[8], dt, cfg[_QA], cfg[_QW], E, FP)
            for j in range(3):
                x[j] += x[3 + j] * dt
            _rotate_left(E, R)                       # E = exp([w dt]x) from _predicted_cov
            s[_T] = t[i]
        kc = col[i]
        b = slot[kc // 2]
        ip = ipd[i]
        xp = x
        if npd:                                      # the photodiode's correction
            for j in range(3):
                pe[j] = x[j] + R[j, 0] * dpd[ip, 0] + R[j, 1] * dpd[ip, 1] + R[j, 2] * dpd[ip, 2]
            xp = pe
        if b < 0:
            h = row_angle_jacobian(pd, A, centre, tan_tilt, phase, curve, gibmag, gibphase,
                                   xp, R, ip, kc, H)
        else:
            h = _station_row(pd, A, centre, tan_tilt, phase, curve, gibmag, gibphase,
                             xp, R, ip, kc, eb[b], Rb[b], H, Hb, pq, Rq)
        od = od0 + 3 * ip
        if npd:
            r0, r1, r2 = pe[0] - x[0], pe[1] - x[1], pe[2] - x[2]     # R dpd: the lever's part
            H[3] += r1 * H[2] - r2 * H[1]
            H[4] += r2 * H[0] - r0 * H[2]
            H[5] += r0 * H[1] - r1 * H[0]
            for j in range(3):                                         # R^T g
                Hd[j] = R[0, j] * H[0] + R[1, j] * H[1] + R[2, j] * H[2]
        nu = np.pi - np.mod(np.pi - (angle[i] - h), 2.0 * np.pi)
        hph = 0.0
        o = 12 + 6 * b
        for r in range(ns):                  # P h^T, h = [H, 0, (Hb at o), (Hd at od)]
            acc = 0.0
            for j in range(6):
                acc += P[r, j] * H[j]
            if b >= 0:
                for j in range(6):
                    acc += P[r, o + j] * Hb[j]
            if npd:
                for j in range(3):
                    acc += P[r, od + j] * Hd[j]
            PH[r] = acc
        for j in range(6):
            hph += H[j] * PH[j]
        if b >= 0:
            for j in range(6):
                hph += Hb[j] * PH[o + j]
        if npd:
            for j in range(3):
                hph += Hd[j] * PH[od + j]
        # the white model variance (photodiode placement, rotor offsets), counted in hph
        hph += cfg[_PD_VAR] * (H[0] * H[0] + H[1] * H[1] + H[2] * H[2]) + rotor_var[kc]
        S = hph + sig2
        d2 = nu * nu / S
        d2_out[i], nu_out[i], hph_out[i] = d2, nu, hph
        if not np.isfinite(d2) or d2 > cfg[_GATE]:
            acc_out[i] = 0
            s[_NREJ] += 1
            s[_CONSEC] += 1
        else:
            acc_out[i] = 1
            for r in range(ns):
                K[r] = PH[r] / S
            if ns > 12:                  # the error states' gain without its gauge part
                for r in range(ns - 12):
                    acc = 0.0
                    for j in range(ns - 12):
                        acc += gauge[r, j] * PH[12 + j]
                    K[12 + r] = acc / S
            for j in range(3):
                x[j] += K[j] * nu
                x[3 + j] += K[6 + j] * nu
                x[6 + j] += K[9 + j] * nu
            _exp_so3(K[3] * nu, K[4] * nu, K[5] * nu, E)
            _rotate_left(E, R)
            for q in range(nb):                      # every station's correction
                o = 12 + 6 * q
                for j in range(3):
                    eb[q, j] += K[o + j] * nu
                _exp_so3(K[o + 3] * nu, K[o + 4] * nu, K[o + 5] * nu, E)
                _rotate_left(E, Rb[q])
            for q in range(npd):                     # every photodiode's
                for j in range(3):
                    dpd[q, j] += K[od0 + 3 * q + j] * nu
            # Joseph form (I - K h) P (I - K h)^T + K r K^T with P h^T = PH, S = hph + r:
            # = P - K PH^T - PH K^T + S K K^T  (symmetric by construction)
            for r in range(ns):
                for c in range(r, ns):
                    v = P[r, c] - K[r] * PH[c] - PH[r] * K[c] + S * K[r] * K[c]
                    P[r, c] = v
                    P[c, r] = v
            s[_NACC] += 1
            s[_CONSEC] = 0
            s[_FRESH] = 0
            s[_LAST] = s[_T]
        if sweep_end[i]:
            k = sweep_of[i]
            sw_x[k] = x
            sw_R[k] = R
            sw_P[k] = P[:12, :12]
            sw_s[k] = s
            if ns > 12:
                _pose_given_stations(P, sw_C[k])
    return stop


@dataclass
class StreamRun:
    """One node's filter over its angles (filter_stream)."""
    stream: AngleStream
    sweep_of: np.ndarray     # (n,) sweep index of each angle
    sweep_start: np.ndarray  # (m,) first angle of each sweep
    d2: np.ndarray           # (n,) nu^2 / S (NaN: not processed)
    nu: np.ndarray           # (n,) innovation, rad
    hph: np.ndarray          # (n,) H P H^T plus the white model variance, rad^2
    accepted: np.ndarray     # (n,) 1 accepted, 0 gated out, -1 not processed
    x: np.ndarray            # (m, 9) [p, v, w] after the sweep (NaN: no state)
    R: np.ndarray            # (m, 3, 3)
    P: np.ndarray            # (m, 12, 12) the motion block (the pose's includes what the
                             # station errors do to it)
    P_own: np.ndarray | None  # (m, 6, 6) the pose's given the error states (None: the
                              # filter has none, it is P[:, :6, :6])
    t: np.ndarray            # (m,) the state's time
    last_update_t: np.ndarray
    init_t: np.ndarray       # (m,) time of the (re)initialisation the state descends from
    map_init: np.ndarray     # (m,) bool: the sweep's cycle (re)initialised the filter
    why: np.ndarray          # (m,) object: why the filter was lost, for sweeps not filtered
    events: list
    sigma_rad: float
    model: MeasurementModel = None
    config: TrackerConfig = None
    final: tuple = None      # the filter after the last angle: (x, R, P, s, t_init or None,
                             # eb, Rb, dpd): P over every state, the nominal corrections
    warm_hits: int = 0       # re-initialisations taken from the cache (warm_cache)

    @property
    def n_sweeps(self) -> int:
        return len(self.sweep_start)


def sweeps_of(stream: AngleStream) -> tuple[np.ndarray, np.ndarray]:
    """(sweep index per angle, first angle of each sweep): consecutive angles of one cycle,
    station and rotor."""
    n = len(stream)
    if n == 0:
        return np.zeros(0, int), np.zeros(0, int)
    new = np.ones(n, bool)
    new[1:] = ((np.diff(stream.cycle) != 0) | (np.diff(stream.st) != 0)
               | (np.diff(stream.rotor) != 0))
    return np.cumsum(new) - 1, np.flatnonzero(new)


@dataclass
class _Layout:
    """A stream's indexing, the kernel's arrays: the same for every run over the stream."""
    sweep_of: np.ndarray
    sweep_start: np.ndarray
    sweep_end: np.ndarray    # (n,) bool: the last angle of a sweep
    cycle_start: np.ndarray  # (n,) bool: the first angle of a cycle
    starts: np.ndarray       # (b,) first angle of each cycle
    stops: np.ndarray        # (b,) one past its last
    t: np.ndarray
    ipd: np.ndarray
    col: np.ndarray          # rotor column 2 station + rotor
    ang: np.ndarray


def _layout(stream: AngleStream, cache: dict | None) -> _Layout:
    """The stream's _Layout, kept in the runs' shared cache (keyed by the stream's length:
    the streams sharing a cache are prefixes of one stream)."""
    key = ("layout", len(stream))
    if cache is not None and key in cache:
        return cache[key]
    n = len(stream)
    sweep_of, sweep_start = sweeps_of(stream)
    sweep_end = np.zeros(n, bool)
    if n:
        sweep_end[np.r_[sweep_start[1:] - 1, n - 1]] = True
    blocks = stream.blocks()
    starts = np.array([b[0] for b in blocks], np.int64)
    stops = np.array([b[1] for b in blocks], np.int64)
    cycle_start = np.zeros(n, bool)
    cycle_start[starts] = True
    lay = _Layout(sweep_of, sweep_start, sweep_end, cycle_start, starts, stops,
                  np.ascontiguousarray(stream.t, float),
                  np.ascontiguousarray(stream.pd, np.int64),
                  np.ascontiguousarray(2 * stream.st + stream.rotor, np.int64),
                  np.ascontiguousarray(stream.angle, float))
    if cache is not None:
        cache[key] = lay
    return lay


def _cfg_vector(c: TrackerConfig, errors: FilterErrors) -> np.ndarray:
    return np.array([c.sigma_rad, c.accel_psd, c.angular_accel_psd, c.gate_chi2,
                     c.lost_position_sigma_m, np.radians(c.lost_angle_sigma_deg),
                     c.reinit_rejections, errors.photodiode_white_var], float)


def _rotation_of(est, cache: dict | None) -> np.ndarray:
    """A MAP start's rotation matrix (kept in the runs' cache with the start)."""
    key = ("rotation", id(est))
    if cache is not None and key in cache and cache[key][0] is est:
        return cache[key][1]
    R = quat_wxyz_to_rotation(est.quat_wxyz).as_matrix()
    if cache is not None:
        cache[key] = (est, R)
    return R


def _gain_of(est, model, errors: FilterErrors, angles, R, cache: dict | None):
    """A MAP start's FilterErrors.start_gain (kept in the runs' cache with the start), None
    without error states."""
    if errors.n_states == 12:
        return None
    key = ("gain", id(est))
    if cache is not None and key in cache and cache[key][0] is est:
        return cache[key][1]
    X = errors.start_gain(model, est.position, R, angles)
    if cache is not None:
        cache[key] = (est, X)
    return X


def _prefix_length(prefix: StreamRun | None, model, cfg, stream: AngleStream) -> int:
    """How many of stream's angles `prefix` filtered exactly as this run would (0: none)."""
    if (prefix is None or prefix.final is None or prefix.warm_hits or prefix.model is not model
            or prefix.config != cfg):
        return 0
    k, n = len(prefix.stream), len(stream)
    if k == 0 or k > n or (k < n and stream.cycle[k] == stream.cycle[k - 1]):
        return 0
    same = all(np.array_equal(getattr(prefix.stream, f), getattr(stream, f)[:k])
               for f in ("t", "cycle", "pd", "st", "rotor", "angle"))
    return k if same else 0


def filter_stream(model: MeasurementModel, stream: AngleStream,
                  config: TrackerConfig | None = None, map_cache: dict | None = None,
                  warm_cache: bool = False, prefix: StreamRun | None = None) -> StreamRun:
    """PoseTracker's algorithm (tracking.track_node) over one node's angles, compiled.

    map_cache: a dict shared by runs over the same stream (or its first cycles) at different
    sigma_rad (the noise estimate's passes): a cold MAP start (the multi-start search, the
    expensive part) is computed once per cycle and its covariance rescaled to the run's
    sigma; the stream's indexing is kept there too.  warm_cache: also a re-initialisation
    warm-started from the prediction is taken from the cache when that cycle re-initialised
    before (whatever the prediction was: an approximation for the noise estimate's passes,
    not for the run that gives the poses).  prefix: a run of the same model and config over
    this stream's first cycles (the noise estimate's on its sample): the run goes on from
    its end instead of filtering those angles again (the same result, the filter being
    causal); ignored if it is not such a run or took a warm start from the cache."""
    cfg = config or TrackerConfig()
    n = len(stream)
    lay = _layout(stream, map_cache)
    sweep_of, sweep_start, starts, stops = lay.sweep_of, lay.sweep_start, lay.starts, lay.stops
    m = len(sweep_start)
    rc = RowConstants.of(model)
    t = lay.t
    errs = FilterErrors.of(model, cfg)
    cv = _cfg_vector(cfg, errs)
    slot, rotor_var = errs.slot, np.ascontiguousarray(errs.rotor_var, float)
    gauge = np.ascontiguousarray(errs.gauge, float)
    x, R, P, s = np.zeros(9), np.eye(3), np.eye(errs.n_states), np.zeros(6)
    eb, Rb = np.zeros((errs.n_blocks, 3)), np.tile(np.eye(3), (errs.n_blocks, 1, 1))
    dpd = np.zeros((errs.n_pd, 3))
    err_states = errs.n_states > 12
    d2, nu, hph = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    acc = np.full(n, -1, np.int8)
    # per sweep; the state arrays are NaN where sw_s is (no state), set at the end
    sw_x, sw_R, sw_P = np.empty((m, 9)), np.empty((m, 3, 3)), np.empty((m, 12, 12))
    sw_s = np.full((m, 6), np.nan)
    sw_C = np.empty((m if err_states else 0, 6, 6))
    init_t = np.full(m, np.nan)
    map_init = np.zeros(m, bool)
    lost_why = np.full(m, "", dtype=object)
    events = []
    initialised = False
    t_init = np.nan
    warm_hits = 0
    bi = 0

    k = _prefix_length(prefix, model, cfg, stream)
    if k:
        mk = prefix.n_sweeps
        d2[:k], nu[:k], hph[:k], acc[:k] = prefix.d2, prefix.nu, prefix.hph, prefix.accepted
        sw_x[:mk], sw_R[:mk], sw_P[:mk] = prefix.x, prefix.R, prefix.P
        if err_states:
            sw_C[:mk] = prefix.P_own
        sw_s[:mk, _T], sw_s[:mk, _LAST] = prefix.t, prefix.last_update_t
        init_t[:mk], map_init[:mk], lost_why[:mk] = (prefix.init_t, prefix.map_init,
                                                     prefix.why)
        events = list(prefix.events)
        fx, fR, fP, fs, ft, feb, fRb, fdpd = prefix.final
        x[:], R[:], P[:], s[:], eb[:], Rb[:], dpd[:] = fx, fR, fP, fs, feb, fRb, fdpd
        initialised, t_init = ft is not None, (np.nan if ft is None else ft)
        bi = int(np.searchsorted(starts, k))

    def try_map(i0, i1, why):
        nonlocal initialised, t_init, warm_hits
        key = (i0, not initialised)
        if not initialised and map_cache is not None and map_cache.get(key, (1,))[0] is None:
            return False                     # a cold start known to fail (most early cycles)
        t_mid = float(np.mean(t[i0:i1]))
        x0 = None
        if initialised:                      # warm start: the prediction at t_mid
            dt = t_mid - s[_T]
            w = x[6:9]
            from .rotations import exp_so3
            x0 = (x[0:3] + x[3:6] * max(dt, 0.0),
                  (exp_so3(w * dt) @ R) if dt > 0 else R.copy())
        if map_cache is not None and key in map_cache and (x0 is None or warm_cache):
            est, sig0 = map_cache[key]
            warm_hits += x0 is not None
            scale = (cfg.sigma_rad / sig0) ** 2
        else:
            est = map_start(model, cfg, stream.matrix(i0, i1, model.n_pd, model.n_st), t_mid,
                            int(stream.cycle[i0]), x0)
            scale = 1.0
            if map_cache is not None and (x0 is None or warm_cache):
                map_cache[key] = (est, cfg.sigma_rad)
        if est is None:
            return False
        first = not initialised
        x[:] = 0.0
        x[0:3] = est.position
        R[:, :] = _rotation_of(est, map_cache)
        eb[:], Rb[:], dpd[:] = 0.0, np.eye(3), 0.0   # the error states restart at their prior
        P[:, :] = initial_covariance(
            cfg, errs, None if est.covariance is None else est.covariance * scale,
            _gain_of(est, model, errs, stream.matrix(i0, i1, model.n_pd, model.n_st), R,
                     map_cache))
        s[_T] = s[_LAST] = t_mid
        s[_CONSEC] = 0
        s[_FRESH] = 1
        initialised, t_init = True, t_mid
        ev = "initialised" if first else "reinitialised"
        events.append({"t_s": t_mid, "cycle": int(stream.cycle[i0]), "event": ev, "why": why})
        ks = slice(sweep_of[i0], sweep_of[i1 - 1] + 1)   # the cycle's sweeps: the MAP start
        sw_x[ks], sw_R[ks], sw_P[ks], sw_s[ks] = x, R, P[:12, :12], s
        if err_states:
            _pose_given_stations(P, sw_C[sweep_of[i0]])
            sw_C[ks] = sw_C[sweep_of[i0]]
        init_t[ks], map_init[ks] = t_mid, True
        return True

    def run_kernel(i0, check):
        """The compiled loop from angle i0 to where it stops; the sweeps it wrote get init_t."""
        stop = _run(*rc.args(), t, lay.ipd, lay.col, lay.ang, lay.cycle_start, lay.sweep_end,
                    sweep_of, i0, check, cv, slot, rotor_var, gauge, x, R, P, s, eb, Rb, dpd,
                    d2, nu, hph,
                    acc, sw_x, sw_R, sw_P, sw_s, sw_C)
        if stop > i0:
            init_t[sweep_of[i0]:sweep_of[stop - 1] + 1] = t_init
        return stop

    while bi < len(starts):
        i0, i1 = starts[bi], stops[bi]
        if not initialised:
            try_map(i0, i1, "first determinable cycle")
            bi += 1
            continue
        stop = run_kernel(i0, True)
        if stop >= n:
            break
        bi = int(np.searchsorted(starts, stop))
        i0, i1 = stop, stops[bi]
        why = ("innovations gated out" if s[_CONSEC] >= cfg.reinit_rejections
               else "uncertainty beyond the lost thresholds")
        if try_map(i0, i1, why):
            bi += 1
            continue
        lost_why[sweep_of[i0]:sweep_of[i1 - 1] + 1] = why
        if not cfg.update_when_lost:
            bi += 1
            continue
        stop = run_kernel(i0, False)
        if stop >= n:
            break
        bi = int(np.searchsorted(starts, stop))
    none = np.isnan(sw_s[:, _T])
    sw_x[none], sw_R[none], sw_P[none] = np.nan, np.nan, np.nan
    if err_states:
        sw_C[none] = np.nan
    return StreamRun(stream, sweep_of, sweep_start, d2, nu, hph, acc, sw_x, sw_R, sw_P,
                     sw_C if err_states else None,
                     sw_s[:, _T], sw_s[:, _LAST], init_t, map_init, lost_why, events,
                     cfg.sigma_rad, model, cfg,
                     (x, R, P, s, t_init if initialised else None, eb, Rb, dpd), warm_hits)


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the filter's kernels on a tiny synthetic stream,
    so that a benchmark of filter_stream / track.track_angles times the filter, not the
    compiler (the first compile takes ~10 s CPU, later processes load the cache)."""
    from lighthouse.config import Node, Photodiode, Station
    from lighthouse.geometry import StationPose, look_at_rotation
    from .tracking import synthetic_stream
    pos = np.array([[0.05, 0, 0], [-0.05, 0.04, 0], [0, -0.05, 0.01], [0.02, 0.03, 0.02]])
    node = Node("n", [Photodiode(f"p{i}", i, pos[i], np.array([0.0, 0.0, 1.0]))
                      for i in range(len(pos))])
    st = [Station(f"s{k}", k, StationPose(np.array(c, float),
                                          look_at_rotation(np.array(c, float), [0, 0, 0])))
          for k, c in enumerate(([1.0, -2.0, 3.0], [-1.0, -2.0, 3.0]))]
    model = MeasurementModel(node, st)
    s = synthetic_stream(model, lambda t: (np.zeros(3), np.eye(3)), 0.0, 0.1, 1e-4,
                         np.random.default_rng(0))
    run = filter_stream(model, s, TrackerConfig(map_prior=None))
    if not (run.accepted == 1).any():          # the kernel ran, or this would not be a warm-up
        raise RuntimeError("compile_kernels: the synthetic stream was not filtered")
