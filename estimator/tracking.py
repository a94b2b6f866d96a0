"""Tracking a node through occlusion: an error-state EKF updated one sweep angle at a time.

State (nominal): position p, world-frame rotation R (world_from_node), velocity v and
world-frame angular velocity w.  Error state (12): dx = [dp, dphi, dv, dw], dphi a world-frame
rotation vector with R_true = exp([dphi]x) R (the estimator's convention, so the first 6x6
block of the covariance is directly comparable with PoseEstimate.covariance).

Station error states (docs/tracking.md): each station whose file declares a survey uncertainty
(position_sigma_m, orientation_sigma_deg) adds 6 constant states b = [e, dtheta], its pose error
in the world frame (true station position s + e, rotation exp([dtheta]x) R_s; the
parametrisation of estimator.consistency.error_jacobians), zero mean with that prior, no process
noise.  The nominal station correction (e, R_b) is applied to the model: an angle of that
station is the surveyed model's angle of the node seen at p' = s + R_b^T (p - s - e),
R' = R_b^T R.  A (re)initialisation restarts them at their prior, with the MAP pose's linearised
cross-covariance (pose error = -J+ J_s b).  Their common rigid motion, which no angle can tell
(it is a motion of the whole room), is not updated (_gauge).  Stations without a declared
uncertainty get none: the filter is then the 12-state one.  The rig's photodiode placement
tolerance enters each angle as white variance |g|^2 sd^2 (an approximation: it is constant per
photodiode) or, with photodiode_errors="states", as 3 constant states per photodiode (node
frame, their rigid mode not updated either); without the calibration the rotor offsets as
white variance sd^2.

Process model: constant velocity and constant angular velocity, driven by white acceleration
noise (PSD accel_psd, m^2/s^3) and white angular acceleration noise (angular_accel_psd,
rad^2/s^3): p' = p + v dt, R' = exp([w dt]x) R.

Measurement: each decoded sweep angle is one scalar update at its own time t_s (as the
Crazyflie's lighthouse EKF does), h = MeasurementModel's angle of that photodiode, station and
rotor, H its row of predict_with_jacobian.  Innovations are wrapped to (-pi, pi] and gated by
their Mahalanobis distance nu^2 / S > gate_chi2: rejected and counted.

Initialisation and re-initialisation (the rule, docs/tracking.md):
* the first cycle whose angles give an "ok" MAP estimate (estimator.estimate, LM) with an rms
  residual below map_max_rms_rad initialises the filter at the cycle's mean angle time, with
  zero velocity of broad uncertainty;
* a filter is "lost" when its 1-sigma position uncertainty exceeds lost_position_sigma_m or
  its orientation uncertainty lost_angle_sigma_deg (a long blind interval), or when
  reinit_rejections consecutive angles failed the gate (the innovation is huge: the
  prediction has left the truth).  While lost, the first cycle that gives an ok MAP estimate
  from at least init_min_angles angles re-initialises the filter from it ("reinitialised");
  other cycles are not used (update_when_lost=True uses them for gated scalar updates, which
  is riskier: the linearisation point may be far off).

Status of each output sample: "uninitialised" (no pose yet), "initialised" / "reinitialised"
(a MAP (re)initialisation since the previous sample), "tracking" (an accepted update within
coast_after_s), "coasting" (predicting only, uncertainty still below the lost thresholds),
"lost" (predicting, uncertainty or rejections beyond them: the pose is not to be used).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from lighthouse.formats import AngleTable
from lighthouse.geometry import quat_wxyz_to_rotation, rotation_to_quat_wxyz
from .api import DEFAULT_PRIOR, estimate
from .consistency import CONSISTENCY_K, DeclaredErrors, consistency, error_jacobians
from .measurement import Measurement
from .model import MeasurementModel
from .rotations import exp_so3, skew, wrap_angle

USABLE = ("tracking", "coasting", "initialised", "reinitialised")   # statuses with a pose


@dataclass
class TrackerConfig:
    sigma_rad: float = 65e-6             # angle noise, 1 sigma (Yates 2015 / Crazyflie scale)
    accel_psd: float = 10.0              # m^2/s^3, white acceleration noise (per axis)
    angular_accel_psd: float = 300.0     # rad^2/s^3, white angular acceleration noise
    gate_chi2: float = 16.0              # scalar Mahalanobis gate (4 sigma)
    coast_after_s: float = 0.1           # no accepted update for longer -> coasting
    lost_position_sigma_m: float = 0.05  # 1 sigma (largest axis) beyond -> lost
    lost_angle_sigma_deg: float = 10.0
    reinit_rejections: int = 6           # consecutive gated-out angles -> lost
    init_velocity_sigma: float = 1.0     # m/s, at a (re)initialisation
    init_omega_sigma: float = 5.0        # rad/s
    init_position_floor_m: float = 0.003  # added (1 sigma) to the MAP's Laplace covariance:
    init_angle_floor_deg: float = 0.5     # motion within a cycle, model mismatch
    map_solver: str = "lm"
    map_max_rms_rad: float = 0.005       # a MAP start must fit the angles this well ...
    init_min_angles: int = 10            # ... and come from this many angles: fewer (one
                                         # station, or 2 photodiodes on one) leave discrete
                                         # ambiguities that the MAP may resolve wrongly
    update_when_lost: bool = False       # scalar updates while lost (else only a MAP re-init)
    map_prior: object = field(default_factory=lambda: DEFAULT_PRIOR)
    error_states: bool = True            # the declared station survey errors as states, the
                                         # photodiode placement as photodiode_errors says (else
                                         # both ignored: the angle noise must cover them)
    photodiode_errors: str = "white"     # "white": white variance per angle; "states": 3
                                         # states per photodiode (docs/tracking.md)


@dataclass(frozen=True)
class FilterErrors:
    """What the station and rig files declare, as the filter uses it (the module docstring):
    the error states after the 12 motion states, [station blocks (6 each) | photodiode blocks
    (3 each)], and the white variance of what has no state."""
    slot: np.ndarray          # (S,) the station's error-state block 0, 1, ... or -1 (none)
    prior_sd: np.ndarray      # (nb, 6) 1 sigma of each block [position m x3, orientation rad x3]
    photodiode_sd: float      # m per axis, each photodiode's placement (0: no such states)
    n_pd: int                 # photodiodes with a block (all of the node's, or 0)
    photodiode_white_var: float  # m^2 per axis: the placement as white variance (no blocks)
    rotor_var: np.ndarray     # (2 S,) rad^2 per rotor column: the offsets left out, white
    gauge: np.ndarray         # (n_e, n_e) the projector of the error states' gain (_gauge)

    @property
    def n_blocks(self) -> int:
        return len(self.prior_sd)

    @property
    def pd_offset(self) -> int:
        """The first photodiode state."""
        return 12 + 6 * self.n_blocks

    @property
    def n_states(self) -> int:
        return self.pd_offset + 3 * self.n_pd

    @staticmethod
    def of(model: MeasurementModel, config: "TrackerConfig") -> "FilterErrors":
        if not config.error_states:
            return FilterErrors(np.full(model.n_st, -1, np.int64), np.zeros((0, 6)), 0.0, 0,
                                0.0, np.zeros(2 * model.n_st), np.zeros((0, 0)))
        d = DeclaredErrors.of(model)
        sp = np.asarray(d.station_position_sigma_m, float)
        so = np.asarray(d.station_orientation_sigma_rad, float)
        has = (sp > 0) | (so > 0)
        slot = np.where(has, np.cumsum(has) - 1, -1).astype(np.int64)
        prior = np.column_stack([np.repeat(sp[has, None], 3, 1), np.repeat(so[has, None], 3, 1)])
        rotor = (np.asarray(d.rotor_offset_rad, float) ** 2 if d.rotor_offset_rad
                 else np.zeros(2 * model.n_st))
        pd_sd = float(d.photodiode_position_sigma_m)
        if config.photodiode_errors not in ("white", "states"):
            raise ValueError(f"photodiode_errors {config.photodiode_errors!r}: white or states")
        states = config.photodiode_errors == "states"
        n_pd = model.n_pd if pd_sd > 0 and states else 0
        prior = prior.reshape(-1, 6)
        gauge = _gauge(model.st_pos[has], prior, model.pd if n_pd else np.zeros((0, 3)),
                       pd_sd, bool(has.all()))
        return FilterErrors(slot, prior, pd_sd, n_pd, 0.0 if states else pd_sd ** 2, rotor,
                            gauge)

    @property
    def prior_variance(self) -> np.ndarray:
        """(n_states - 12,) the error states' prior variances."""
        return np.concatenate([self.prior_sd.reshape(-1) ** 2,
                               np.full(3 * self.n_pd, self.photodiode_sd ** 2)])

    def map_errors(self, model: MeasurementModel, sigma_rad: float) -> DeclaredErrors | None:
        """The DeclaredErrors of a MAP start's covariance: the model's at the filter's angle
        noise (so that it scales as sigma_rad^2, as a cached start's is rescaled), without the
        sources that have states (their part is the start's cross-covariance); None: the
        model's (the 12-state filter's start, as it always was)."""
        if self.n_states == 12:
            return None
        from dataclasses import replace as _replace
        d = DeclaredErrors.of(model, sigma_rad)
        keep = self.slot < 0
        return _replace(d, station_position_sigma_m=tuple(
            np.where(keep, d.station_position_sigma_m, 0.0).tolist()),
            station_orientation_sigma_rad=tuple(
            np.where(keep, d.station_orientation_sigma_rad, 0.0).tolist()),
            photodiode_position_sigma_m=0.0 if self.n_pd else d.photodiode_position_sigma_m)

    def start_gain(self, model: MeasurementModel, position, rotation, angles) -> np.ndarray:
        """(6, n_states - 12) d(pose error) / d(error states) of a fit to `angles` (P, S, 2)
        at its pose, linearised (the least-squares fit's, the prior left out): -J+ J_e, J_e
        the angles' sensitivity to each station's pose (its own angles) and each photodiode's
        position (its own angles; estimator.consistency.error_jacobians)."""
        mask = np.isfinite(np.asarray(angles, float))[None]
        j, js, jb, _ = error_jacobians(model, np.asarray(position, float)[None],
                                       np.asarray(rotation, float)[None], mask)
        J = j[0].reshape(-1, 6)
        Je = np.zeros(j[0].shape[:3] + (self.n_states - 12,))        # (P, S, 2, n_e)
        for k in np.flatnonzero(self.slot >= 0):
            o = 6 * self.slot[k]
            Je[:, k, :, o:o + 6] = js[0, :, k]
        for i in range(self.n_pd):
            o = self.pd_offset - 12 + 3 * i
            Je[i, :, :, o:o + 3] = jb[0, i]
        return -np.linalg.pinv(J) @ Je.reshape(len(J), -1)


def _rigid_modes(points: np.ndarray) -> np.ndarray:
    """(3 n, 6): the first-order change of n points (and their frames) under a rigid motion
    [translation t, rotation w]: t + w x point."""
    G = np.zeros((3 * len(points), 6))
    for i, q in enumerate(points):
        G[3 * i:3 * i + 3, :3] = np.eye(3)
        G[3 * i:3 * i + 3, 3:] = -skew(q)
    return G


def _without(G: np.ndarray, var: np.ndarray) -> np.ndarray:
    """I - G (G^T W G)^+ G^T W, W = diag(1 / var): the projector that removes from a change
    its prior-weighted least-squares component along the columns of G."""
    W = 1.0 / var
    return np.eye(len(var)) - G @ np.linalg.pinv(G.T @ (G * W[:, None])) @ (G.T * W)


def _gauge(st_pos, prior_sd, pd, pd_sd: float, every_station: bool) -> np.ndarray:
    """The projector the error states' Kalman gain goes through (docs/tracking.md): what no
    angle can tell is left at its prior (a Schmidt "consider" part), the rest estimated.
    * Stations: moving every station and the node by one rigid motion changes no angle, so
      when every station has states (and declares both sigmas) the gain's component along
      the stations' common rigid motion (e_k = t + W x s_k, dtheta_k = W) is removed.
    * Photodiodes: moving every photodiode by one rigid motion of the node frame is a change
      of the node's pose: the gain's component along it is removed.
    An EKF that updates those directions gains information the angles do not hold (its
    linearisation point moves) and drifts along them, confident (measured, docs/tracking.md)."""
    blocks = []
    if len(prior_sd):
        var = (prior_sd ** 2).reshape(-1)
        if every_station and np.all(var > 0):
            G = np.zeros((6 * len(st_pos), 6))
            for k, s in enumerate(st_pos):
                G[6 * k:6 * k + 3] = _rigid_modes(s[None])
                G[6 * k + 3:6 * k + 6, 3:] = np.eye(3)
            blocks.append(_without(G, var))
        else:
            blocks.append(np.eye(len(var)))
    if len(pd):
        blocks.append(_without(_rigid_modes(pd), np.full(3 * len(pd), pd_sd ** 2)))
    n = sum(len(b) for b in blocks)
    out = np.zeros((n, n))
    o = 0
    for b in blocks:
        out[o:o + len(b), o:o + len(b)] = b
        o += len(b)
    return out


def initial_covariance(config: "TrackerConfig", errors: FilterErrors, pose_cov=None,
                       gain=None) -> np.ndarray:
    """A (re)initialisation's covariance over [p, phi, v, w, error states]: the pose's the
    MAP's (pose_cov) plus the floors, the velocities broad; the error states at their prior
    Sigma_e and, with the start's gain X (FilterErrors.start_gain), the pose's part from them:
    P_pp += X Sigma_e X^T, P_pe = X Sigma_e."""
    c = config
    P = np.zeros((errors.n_states, errors.n_states))
    P[:6, :6] = np.diag([c.init_position_floor_m ** 2] * 3
                        + [np.radians(c.init_angle_floor_deg) ** 2] * 3) + (
        np.asarray(pose_cov, float) if pose_cov is not None else 0.0)
    P[6:9, 6:9] = np.eye(3) * c.init_velocity_sigma ** 2
    P[9:12, 9:12] = np.eye(3) * c.init_omega_sigma ** 2
    if errors.n_states > 12:
        se = errors.prior_variance
        P[12:, 12:] = np.diag(se)
        if gain is not None:
            P[:6, :6] += (gain * se) @ gain.T
            P[:6, 12:] = gain * se
            P[12:, :6] = P[:6, 12:].T
    return P


@dataclass
class AngleStream:
    """One node's decoded angles in time order; indices in the MeasurementModel's order."""
    node: str
    t: np.ndarray          # (n,) s
    cycle: np.ndarray      # (n,) int
    pd: np.ndarray         # (n,) photodiode index in the node
    st: np.ndarray         # (n,) station index in the model's station list
    rotor: np.ndarray      # (n,) 0 azimuth, 1 elevation
    angle: np.ndarray      # (n,) rad

    def __post_init__(self):
        o = np.argsort(self.t, kind="stable")
        for f in ("t", "cycle", "pd", "st", "rotor", "angle"):
            setattr(self, f, np.asarray(getattr(self, f))[o])

    def __len__(self):
        return len(self.t)

    def blocks(self):
        """(start, stop) index ranges of consecutive angles of one cycle."""
        if len(self.t) == 0:
            return []
        cut = np.flatnonzero(np.diff(self.cycle) != 0) + 1
        edges = np.concatenate([[0], cut, [len(self.t)]])
        return list(zip(edges[:-1], edges[1:]))

    def matrix(self, i0: int, i1: int, n_pd: int, n_st: int) -> np.ndarray:
        """The paper's M (n_pd, n_st, 2) of the angles i0:i1 (NaN = missing)."""
        m = np.full((n_pd, n_st, 2), np.nan)
        m[self.pd[i0:i1], self.st[i0:i1], self.rotor[i0:i1]] = self.angle[i0:i1]
        return m


def node_streams(table, rig, stations) -> dict[str, AngleStream]:
    """An AngleTable (lhtwin decode output) -> one AngleStream per node of the rig."""
    st_col = {s.name: i for i, s in enumerate(stations)}
    flat = [(k, i, f"{n.name}/{p.name}") for k, n in enumerate(rig.nodes)
            for i, p in enumerate(n.photodiodes)]
    code = {name: c for c, (_, _, name) in enumerate(flat)}
    c = np.fromiter((code[p] for p in table.photodiode), int, len(table.photodiode))
    node_of = np.array([f[0] for f in flat], int)[c]       # node index of each row
    pd_of = np.array([f[1] for f in flat], int)[c]
    st_of = np.fromiter((st_col[s] for s in table.station), int, len(table.station))
    out = {}
    for k, n in enumerate(rig.nodes):
        r = np.flatnonzero(node_of == k)
        out[n.name] = AngleStream(n.name, np.asarray(table.t_s, float)[r],
                                  np.asarray(table.cycle, np.int64)[r], pd_of[r], st_of[r],
                                  np.asarray(table.rotor, int)[r],
                                  np.asarray(table.angle, float)[r])
    return out


def stream_table(stream: AngleStream, node, stations) -> AngleTable:
    """One node's AngleStream as angle-file rows (AngleTable; names from the node and the
    model's station list): synthetic streams through the file-level stages."""
    return AngleTable(np.asarray(stream.cycle, np.int64), np.asarray(stream.t, float),
                      np.array([stations[i].name for i in stream.st], dtype=object),
                      np.asarray(stream.rotor, int),
                      np.array([f"{node.name}/{node.photodiodes[i].name}" for i in stream.pd],
                               dtype=object), np.asarray(stream.angle, float))


class PoseTracker:
    """The EKF of one node (see the module docstring)."""

    def __init__(self, model: MeasurementModel, config: TrackerConfig | None = None):
        self.model = model
        self.cfg = config or TrackerConfig()
        self.errors = FilterErrors.of(model, self.cfg)
        nb = self.errors.n_blocks
        self.initialised = False
        self.t = np.nan
        self.p = np.zeros(3)
        self.R = np.eye(3)
        self.v = np.zeros(3)
        self.w = np.zeros(3)
        self.e = np.zeros((nb, 3))              # each station's nominal position correction
        self.Rb = np.tile(np.eye(3), (nb, 1, 1))  # ... and rotation correction
        self.dpd = np.zeros((self.errors.n_pd, 3))  # each photodiode's, node frame
        self.P = np.eye(self.errors.n_states)
        self.last_update_t = -np.inf
        self.consecutive_rejections = 0
        self.fresh = False
        self.n_accepted = 0
        self.n_rejected = 0
        self.n_reinit = 0
        self.events: list[dict] = []

    # ------------------------------------------------------------------ state
    def initialise(self, t: float, position, rotation, pose_cov=None, velocity=None,
                   omega=None, station_gain=None) -> None:
        """Start at a pose (initial_covariance: pose_cov the MAP's, station_gain its
        FilterErrors.start_gain); the error states restart at their prior."""
        self.t = float(t)
        self.p = np.asarray(position, float).copy()
        self.R = np.asarray(rotation, float).copy()
        self.v = np.zeros(3) if velocity is None else np.asarray(velocity, float).copy()
        self.w = np.zeros(3) if omega is None else np.asarray(omega, float).copy()
        self.e[:] = 0.0
        self.Rb[:] = np.eye(3)
        self.dpd[:] = 0.0
        self.P = initial_covariance(self.cfg, self.errors, pose_cov, station_gain)
        self.initialised = True
        self.last_update_t = self.t
        self.consecutive_rejections = 0
        self.fresh = True          # no accepted angle since the (re)initialisation yet

    def _transition(self, dt: float):
        c = self.cfg
        n = self.errors.n_states              # the error states: constant (F = I, Q = 0)
        F = np.eye(n)
        F[0:3, 6:9] = np.eye(3) * dt
        F[3:6, 3:6] = exp_so3(self.w * dt)
        F[3:6, 9:12] = np.eye(3) * dt
        Q = np.zeros((n, n))
        for a, b, q in ((0, 6, c.accel_psd), (3, 9, c.angular_accel_psd)):
            i3 = np.eye(3) * q
            Q[a:a + 3, a:a + 3] = i3 * dt ** 3 / 3.0
            Q[a:a + 3, b:b + 3] = Q[b:b + 3, a:a + 3] = i3 * dt ** 2 / 2.0
            Q[b:b + 3, b:b + 3] = i3 * dt
        return F, Q

    def predicted(self, t: float):
        """(p, R, v, w, P) at time t without changing the filter (t >= self.t)."""
        dt = float(t) - self.t
        if dt <= 0:
            return self.p.copy(), self.R.copy(), self.v.copy(), self.w.copy(), self.P.copy()
        F, Q = self._transition(dt)
        return (self.p + self.v * dt, exp_so3(self.w * dt) @ self.R, self.v.copy(),
                self.w.copy(), F @ self.P @ F.T + Q)

    def predict(self, t: float) -> None:
        dt = float(t) - self.t
        if dt <= 0:          # angles of one sweep can share a tick: nothing to do
            return
        self.p, self.R, self.v, self.w, self.P = self.predicted(t)
        self.t = float(t)

    def pose_sigmas(self, P=None) -> tuple[float, float]:
        """(largest 1-sigma position axis, m; largest 1-sigma rotation axis, rad)."""
        P = self.P if P is None else P
        return (float(np.sqrt(max(np.linalg.eigvalsh(P[:3, :3]).max(), 0.0))),
                float(np.sqrt(max(np.linalg.eigvalsh(P[3:6, 3:6]).max(), 0.0))))

    def is_lost(self, P=None) -> bool:
        """Beyond the lost thresholds, or reinit_rejections angles gated out in a row.  The
        uncertainty test waits for the first accepted angle after a (re)initialisation: the
        start's velocity uncertainty alone can pass the thresholds before the first update
        (at 4 stations a cycle is 67 ms: 5 rad/s x 33 ms > 10 deg)."""
        if self.fresh:
            return self.consecutive_rejections >= self.cfg.reinit_rejections
        sp, sa = self.pose_sigmas(P)
        return (sp > self.cfg.lost_position_sigma_m
                or sa > np.radians(self.cfg.lost_angle_sigma_deg)
                or self.consecutive_rejections >= self.cfg.reinit_rejections)

    # ------------------------------------------------------------------ update
    def measurement_row(self, pd: int, st: int, rotor: int) -> tuple[float, np.ndarray]:
        """(predicted angle, H (n_states,)) of one photodiode, station and rotor: the full
        model at the pose under the nominal corrections (the module docstring): a photodiode
        correction d moves the pose the model sees to p + R d, a station correction (e, R_b)
        to s + R_b^T (p - s - e), R_b^T R."""
        er = self.errors
        H = np.zeros(er.n_states)
        b = er.slot[st]
        rd = self.R @ self.dpd[pd] if er.n_pd else np.zeros(3)
        p = self.p + rd if er.n_pd else self.p
        if b < 0:
            c, j = self.model.predict_with_jacobian(p, self.R)
            H[:6] = j[pd, st, rotor]                         # d angle / d [p, phi]
        else:
            s, Rb, e = self.model.st_pos[st], self.Rb[b], self.e[b]
            c, j = self.model.predict_with_jacobian(s + Rb.T @ (p - s - e), Rb.T @ self.R)
            g = Rb @ j[pd, st, rotor, :3]                    # d angle / d world point
            H[:3], H[3:6] = g, Rb @ j[pd, st, rotor, 3:]
            v = p + self.R @ self.model.pd[pd] - s - e       # the station's lever, world
            H[12 + 6 * b:15 + 6 * b] = -g                    # d / d station position
            H[15 + 6 * b:18 + 6 * b] = np.cross(g, v)        # d / d station rotation
        if er.n_pd:
            H[3:6] += np.cross(rd, H[:3])                    # the lever is R (pd + d)
            o = er.pd_offset + 3 * pd
            H[o:o + 3] = self.R.T @ H[:3]                    # d / d photodiode position
        return float(c[pd, st, rotor]), H

    def update_angle(self, t: float, pd: int, st: int, rotor: int, angle: float):
        """Predict to t, then one scalar update.  Returns (accepted, d2 = nu^2 / S)."""
        self.predict(t)
        h, H = self.measurement_row(pd, st, rotor)
        nu = float(wrap_angle(angle - h))
        PH = self.P @ H
        er = self.errors         # the white model variance (photodiode placement, rotor offsets)
        r = self.cfg.sigma_rad ** 2 + (er.photodiode_white_var * float(H[:3] @ H[:3])
                                       + float(er.rotor_var[2 * st + rotor]))
        S = float(H @ PH) + r
        d2 = nu * nu / S
        if not np.isfinite(d2) or d2 > self.cfg.gate_chi2:
            self.n_rejected += 1
            self.consecutive_rejections += 1
            return False, d2
        K = PH / S
        K[12:] = self.errors.gauge @ K[12:]    # the error states' gain without its gauge part
        dx = K * nu
        self.p = self.p + dx[0:3]
        self.R = exp_so3(dx[3:6]) @ self.R
        self.v = self.v + dx[6:9]
        self.w = self.w + dx[9:12]
        for b in range(self.errors.n_blocks):
            self.e[b] += dx[12 + 6 * b:15 + 6 * b]
            self.Rb[b] = exp_so3(dx[15 + 6 * b:18 + 6 * b]) @ self.Rb[b]
        o = self.errors.pd_offset
        self.dpd += dx[o:].reshape(-1, 3)
        # Joseph form: (I - K H) P (I - K H)^T + K r K^T
        A = np.eye(len(H)) - np.outer(K, H)
        self.P = A @ self.P @ A.T + np.outer(K, K) * r
        self.P = 0.5 * (self.P + self.P.T)
        self.n_accepted += 1
        self.consecutive_rejections = 0
        self.fresh = False
        self.last_update_t = self.t
        return True, d2

    # ------------------------------------------------------------------ MAP start
    def map_estimate(self, angles: np.ndarray, t: float, cycle: int = 0):
        """map_start warm-started from the filter's prediction when there is one."""
        x0 = None
        if self.initialised:
            p, R, *_ = self.predicted(t)
            x0 = (p, R)
        return map_start(self.model, self.cfg, angles, t, cycle, x0)


def map_start(model: MeasurementModel, cfg: TrackerConfig, angles: np.ndarray, t: float,
              cycle: int = 0, x0=None):
    """estimator.estimate on one cycle's angles, or None if not ok, from fewer than
    init_min_angles angles, or fitting worse than map_max_rms_rad (with error states: than
    that or CONSISTENCY_K times the rms the declared errors give, whichever is larger): a
    filter's (re)start."""
    m = Measurement(model.node.name, int(cycle), float(t), angles)
    if m.n_angles < max(6, cfg.init_min_angles):
        return None
    # the bare fit: a start's own test is map_max_rms_rad (the declared-error test of
    # estimator.consistency would reject a cycle smeared by the motion, 67 ms at 4 stations;
    # the filter's NIS test judges what follows)
    # (its covariance leaves out the stations with error states: initial_covariance adds them)
    errs = FilterErrors.of(model, cfg)
    est = estimate(m, model, solver=cfg.map_solver, sigma=cfg.sigma_rad, prior=cfg.map_prior,
                   x0=x0, checks=False, errors=errs.map_errors(model, cfg.sigma_rad))
    if not est.ok:
        return None
    limit = cfg.map_max_rms_rad
    if errs.n_states > 12 and not est.rms_residual_rad < limit:
        # survey errors of 1 cm / 0.5 deg leave a MAP fit mrad of residual: what they
        # declare is what a start may have (a setup mistake leaves tens of mrad)
        R = quat_wxyz_to_rotation(est.quat_wxyz).as_matrix()
        expected, _, _ = consistency(model, DeclaredErrors.of(model, cfg.sigma_rad),
                                     est.position[None], R[None],
                                     np.isfinite(np.asarray(angles, float))[None],
                                     [est.rms_residual_rad])
        limit = max(limit, CONSISTENCY_K * float(expected[0]))
    if not est.rms_residual_rad < limit:
        return None
    return est


@dataclass
class TrackResult:
    node: str
    t: np.ndarray                 # (m,) output times
    status: np.ndarray            # (m,) object
    position: np.ndarray          # (m, 3)
    quat_wxyz: np.ndarray         # (m, 4)
    velocity: np.ndarray          # (m, 3)
    omega: np.ndarray             # (m, 3)
    covariance: np.ndarray        # (m, 12, 12) over [p, phi, v, w] (what the error states
                                  # do to the pose included)
    stats: dict
    events: list

    @property
    def pose_covariance(self) -> np.ndarray:
        return self.covariance[:, :6, :6]

    @property
    def usable(self) -> np.ndarray:
        return np.isin(self.status, USABLE)

    def rotations(self) -> Rotation:
        q = np.nan_to_num(self.quat_wxyz, nan=0.0)
        q[np.all(q == 0, axis=1), 0] = 1.0
        return quat_wxyz_to_rotation(q)


def track_node(model: MeasurementModel, stream: AngleStream, output_times,
               config: TrackerConfig | None = None) -> TrackResult:
    """Run one node's filter over its angles; sample the state at output_times.

    Angles are processed in time order, cycle by cycle (a cycle's angles are also what a MAP
    (re)initialisation uses).  A sample at time t is the filter predicted to t from every angle
    before t; its status is described in the module docstring."""
    trk = PoseTracker(model, config)
    cfg = trk.cfg
    out_t = np.asarray(output_times, float)
    m = len(out_t)
    status = np.full(m, "uninitialised", dtype=object)
    pos = np.full((m, 3), np.nan)
    quat = np.full((m, 4), np.nan)
    vel = np.full((m, 3), np.nan)
    omg = np.full((m, 3), np.nan)
    cov = np.full((m, 12, 12), np.nan)
    k = 0                          # next output sample
    fresh = {"flag": None}         # an (re)initialisation not reported yet

    def emit_until(t_limit: float):
        nonlocal k
        while k < m and out_t[k] < t_limit:
            if trk.initialised and out_t[k] >= trk.t:
                p, R, v, w, P = trk.predicted(out_t[k])
                pos[k], vel[k], omg[k], cov[k] = p, v, w, P[:12, :12]
                quat[k] = rotation_to_quat_wxyz(Rotation.from_matrix(R))
                if fresh["flag"]:
                    status[k] = fresh["flag"]
                    fresh["flag"] = None
                elif trk.is_lost(P):
                    status[k] = "lost"
                elif out_t[k] - trk.last_update_t <= cfg.coast_after_s:
                    status[k] = "tracking"
                else:
                    status[k] = "coasting"
            elif trk.initialised:      # a sample inside a (re)initialising cycle: before t0
                status[k] = "lost" if fresh["flag"] == "reinitialised" else "uninitialised"
            k += 1

    def try_map(i0, i1, why):
        t_mid = float(np.mean(stream.t[i0:i1]))
        angles = stream.matrix(i0, i1, model.n_pd, model.n_st)
        est = trk.map_estimate(angles, t_mid, int(stream.cycle[i0]))
        if est is None:
            return False
        first = not trk.initialised
        R = quat_wxyz_to_rotation(est.quat_wxyz).as_matrix()
        gain = (trk.errors.start_gain(model, est.position, R, angles) if trk.errors.n_states > 12
                else None)
        trk.initialise(t_mid, est.position, R, est.covariance, station_gain=gain)
        if not first:
            trk.n_reinit += 1
        fresh["flag"] = "initialised" if first else "reinitialised"
        trk.events.append({"t_s": t_mid, "cycle": int(stream.cycle[i0]),
                           "event": fresh["flag"], "why": why})
        return True

    for i0, i1 in stream.blocks():
        emit_until(stream.t[i0])
        if not trk.initialised:
            emit_until(float(np.mean(stream.t[i0:i1])))
            try_map(i0, i1, "first determinable cycle")
            continue
        if trk.is_lost(trk.predicted(stream.t[i0])[4]):
            why = ("innovations gated out" if trk.consecutive_rejections >= cfg.reinit_rejections
                   else "uncertainty beyond the lost thresholds")
            emit_until(float(np.mean(stream.t[i0:i1])))
            if try_map(i0, i1, why) or not cfg.update_when_lost:
                continue
        for i in range(i0, i1):
            emit_until(stream.t[i])
            trk.update_angle(stream.t[i], stream.pd[i], stream.st[i], stream.rotor[i],
                             stream.angle[i])
    emit_until(np.inf)
    stats = {"angles": int(len(stream)), "accepted": trk.n_accepted,
             "rejected": trk.n_rejected, "reinitialisations": trk.n_reinit,
             "statuses": {s: int(np.sum(status == s)) for s in sorted(set(status))}}
    return TrackResult(stream.node, out_t, status, pos, quat, vel, omg, cov, stats, trk.events)




def synthetic_stream(model: MeasurementModel, pose_at, t0: float, t1: float,
                     noise_sigma: float = 0.0, rng: np.random.Generator | None = None,
                     blind=None) -> AngleStream:
    """Angles from the model itself on the Lighthouse V1 slot schedule (tests, tuning).

    pose_at(t) -> (position, R).  Slot k (120 per second) belongs to station (k // 2) % S,
    rotor k % 2; each photodiode's angle is taken at its crossing time, rotor phase 0 a quarter
    turn before angle 0 (docs/design.md), one cycle = 2 S slots.  blind: list of (t_a, t_b)
    intervals without any angle (occlusion)."""
    rng = rng or np.random.default_rng()
    S = model.n_st
    slot = 1.0 / 120.0
    rows = []
    for k in range(int(np.ceil(t0 / slot)), int(np.floor(t1 / slot))):
        ts = k * slot
        st, rotor, cyc = (k // 2) % S, k % 2, k // (2 * S)
        p, R = pose_at(ts + slot / 2)
        a = model.predict(p, R)[:, st, rotor]
        for i in range(model.n_pd):        # one refinement: the angle at its own time
            t = ts + (a[i] + np.pi / 2) / (2 * np.pi) * (2 * slot)
            p, R = pose_at(t)
            ang = model.predict(p, R)[i, st, rotor]
            if blind and any(ta <= t < tb for ta, tb in blind):
                continue
            rows.append((t, cyc, i, st, rotor, ang + rng.normal(0.0, noise_sigma)
                         if noise_sigma > 0 else ang))
    r = np.array(rows, dtype=float).reshape(-1, 6)
    return AngleStream(model.node.name, r[:, 0], r[:, 1].astype(np.int64), r[:, 2].astype(int),
                       r[:, 3].astype(int), r[:, 4].astype(int), r[:, 5])


__all__ = ["TrackerConfig", "FilterErrors", "initial_covariance", "AngleStream", "node_streams", "PoseTracker", "TrackResult",
           "track_node", "synthetic_stream", "stream_table", "map_start", "USABLE"]
