"""The `lhtwin track` stage: an angle stream -> every node's pose after every sweep, from the
per-sweep filter (estimator/sweep_filter.py, the algorithm of estimator/tracking.py).

track_angles() runs one filter per node; when the angle noise is not given it is estimated
from the filter's own innovations (estimate_angle_noise); each pose row gets a status that is
"ok" only when the filter is converged and its recent innovations are consistent with the
noise it assumes (a NIS test).  docs/tracking.md describes the statuses.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from lighthouse.config import Rig, Station
from lighthouse.errors import InputError
from lighthouse.formats import AngleTable, PoseTable
from lighthouse.geometry import rotation_to_quat_wxyz
from .api import DEFAULT_PRIOR, IMPLAUSIBLE
from .consistency import DEFAULT_ANGLE_SIGMA_RAD, MAX_ROTATION_SD_DEG, uncertain_status
from .model import MeasurementModel
from .prior import Prior
from .sweep_filter import StreamRun, filter_stream
from .tracking import AngleStream, FilterErrors, TrackerConfig, map_start, node_streams

NOISE_START_RAD = 1e-3          # first guess of the angle noise when none is given
NOISE_FLOOR_RAD = 1e-6
NOISE_MAX_PASSES = 5
NOISE_RTOL = 0.05               # stop when the estimate changes by less than this
NOISE_CLIP_CHI2 = 25.0          # innovations beyond 5 sigma count as 5 sigma in the estimate
# The process noise, when not given: the config's (accel_psd, angular_accel_psd) times the
# scale of largest innovation likelihood among these (each with its own estimated angle noise)
PROCESS_SCALES = (1e-3, 1e-2, 1e-1, 1.0)
SAMPLE_ANGLES = 6000            # the noise estimates use each node's first this many angles
UNDERSTATED = 2.0               # a given angle noise this much below the estimate: not ok


@dataclass
class StatusRules:
    """When a filtered pose is "ok" (docs/tracking.md)."""
    settle_s: float = 0.1                     # after a (re)initialisation: "converging"
    converged_position_sigma_m: float = 0.02  # largest 1-sigma axis, else "converging"
    converged_angle_sigma_deg: float = 5.0
    nis_window_s: float = 0.1                 # innovations tested: the last 3 cycles
    nis_alpha: float = 1e-3                   # NIS sum beyond chi2(n) 1 - alpha: inconsistent
    max_gated_fraction: float = 0.2           # more of the window gated out: inconsistent


@dataclass
class TrackOutput:
    poses: PoseTable
    sigma_rad: dict                 # node -> the angle noise used
    sigma_source: str               # "given" or "estimated from the innovations"
    stats: dict = field(default_factory=dict)   # node -> counts


def _check_names(table: AngleTable, rig: Rig, stations: list[Station], source) -> None:
    st = {s.name for s in stations}
    pds = {f"{n.name}/{p.name}" for n in rig.nodes for p in n.photodiodes}
    bad_st = sorted(set(table.station) - st)
    if bad_st:
        raise InputError(source, "station", f"unknown station(s) {bad_st}; the station file "
                         f"has {sorted(st)}")
    bad_pd = sorted(set(table.photodiode) - pds)
    if bad_pd:
        raise InputError(source, "photodiode", f"unknown photodiode(s) {bad_pd[:5]}; the rig "
                         "names them <node>/<photodiode>")


def _matched_sigma(run: StreamRun) -> float:
    """One covariance-matching step (estimate_angle_noise) from a run at run.sigma_rad."""
    used = run.accepted >= 0
    r2 = run.sigma_rad ** 2
    s = run.hph[used] + r2
    nu2 = np.minimum(run.nu[used] ** 2, NOISE_CLIP_CHI2 * s)
    return float(np.sqrt(max(np.mean(nu2 * (r2 / s) ** 2 + run.hph[used] * r2 / s),
                             NOISE_FLOOR_RAD ** 2)))


def map_sigma(model: MeasurementModel, stream, config: TrackerConfig,
                map_cache: dict | None = None) -> float:
    """A first angle noise: the rms residual of the first MAP start (the cycle the filter
    starts from), times sqrt(n / (n - 6)) for the 6 fitted pose parameters; NOISE_START_RAD
    if no cycle gives one.  The MAP starts go into map_cache (filter_stream's).
    With error states (tracking.FilterErrors) the typical DEFAULT_ANGLE_SIGMA_RAD instead: a
    MAP fit's residual is then mostly what the survey errors leave (mrad), and the matched
    noise has a second fixed point there (at such a noise the filter learns the errors too
    slowly to whiten its innovations; measured, tests/test_tracking.py)."""
    if FilterErrors.of(model, config).n_states > 12:
        return DEFAULT_ANGLE_SIGMA_RAD
    cache = {} if map_cache is None else map_cache
    cfg = replace(config, sigma_rad=NOISE_START_RAD)
    for i0, i1 in stream.blocks():
        key = (i0, True)                     # filter_stream's key of a cold start
        if key not in cache:
            cache[key] = (map_start(model, cfg, stream.matrix(i0, i1, model.n_pd, model.n_st),
                                    float(np.mean(stream.t[i0:i1])), int(stream.cycle[i0])),
                          cfg.sigma_rad)
        est = cache[key][0]
        if est is not None:
            n = est.n_angles
            return max(float(est.rms_residual_rad) * np.sqrt(n / max(n - 6, 1)),
                       NOISE_FLOOR_RAD)
    return NOISE_START_RAD


def estimate_angle_noise(model: MeasurementModel, stream, config: TrackerConfig,
                         sigma0: float | None = None, map_cache: dict | None = None
                         ) -> tuple[float, StreamRun, int]:
    """The angle noise (rad, 1 sigma) at which the filter is consistent with its own
    residuals: covariance matching on the updated residuals r = nu sigma^2 / S, whose
    expectation is E[r^2] = sigma^2 - H P+ H^T, so sigma^2 = mean(r^2 + H P+ H^T) with
    H P+ H^T = H P H^T sigma^2 / S (Sage-Husa; unlike the innovation form
    E[nu^2] - H P H^T it stays positive when the process noise dominates H P H^T).
    Innovations count at most 5 sigma of their predicted spread (a few outliers do not set
    the noise; gated-out ones do count, so that a too small start grows).  The fixed point
    sigma = F(sigma), each evaluation a refiltering, is found by the secant method on
    log F(sigma) - log sigma (plain iteration crawls where H P H^T dominates), to 5 %, from
    sigma0 (default: map_sigma, the first MAP start's residual).  map_cache: as
    sweep_filter.filter_stream's, for the MAP starts shared by the passes.
    Returns (sigma, the run at that sigma, passes)."""
    cache = {} if map_cache is None else map_cache
    if sigma0 is None:
        sigma0 = map_sigma(model, stream, config, cache)

    def g(x):
        run = filter_stream(model, stream, replace(config, sigma_rad=float(np.exp(x))), cache,
                            warm_cache=True)
        if (run.accepted >= 0).sum() < 10:
            return 0.0, run
        return float(np.log(_matched_sigma(run))) - x, run

    x0 = float(np.log(sigma0))
    g0, run = g(x0)
    passes = 1
    if g0 == 0.0:
        return float(np.exp(x0)), run, passes
    x1 = x0 + float(np.clip(g0, -np.log(10), np.log(10)))
    while passes < NOISE_MAX_PASSES:
        g1, run = g(x1)
        passes += 1
        if abs(g1) < NOISE_RTOL or g1 == g0:
            break
        step = -g1 * (x1 - x0) / (g1 - g0)
        x0, g0 = x1, g1
        x1 = x1 + float(np.clip(step, -np.log(10), np.log(10)))
    return float(np.exp(x1)), run, passes


def _sample(stream, n: int):
    """The stream's first n angles, rounded up to a whole cycle."""
    if len(stream) <= n:
        return stream
    cut = int(np.searchsorted(stream.cycle, stream.cycle[n - 1], side="right"))
    return AngleStream(stream.node, stream.t[:cut], stream.cycle[:cut], stream.pd[:cut],
                       stream.st[:cut], stream.rotor[:cut], stream.angle[:cut])


def innovation_loglik(run: StreamRun, gate_chi2: float) -> float:
    """Mean log density of the processed innovations (Gaussian, nu^2 / S capped at the gate:
    an outlier costs what a gated-out angle costs)."""
    used = run.accepted >= 0
    if not used.any():
        return -np.inf
    S = run.hph[used] + run.sigma_rad ** 2
    return float(np.mean(-0.5 * (np.log(2 * np.pi * S) + np.minimum(run.d2[used], gate_chi2))))


def select_noise(model: MeasurementModel, stream, config: TrackerConfig,
                 sigma_rad: float | None, scales=PROCESS_SCALES, map_cache: dict | None = None):
    """(config with the chosen process noise and angle noise, {scale: (loglik, sigma)}, the
    filter's run over the sample at that config):
    the process-noise scale of largest innovation likelihood on the stream's first
    SAMPLE_ANGLES angles, each scale with the angle noise estimated at it (or sigma_rad).
    The scales are tried from the largest down, until the likelihood falls (it has one
    peak over the scales): the small scales, where a moving node is lost and re-started
    every cycle, are the expensive ones."""
    sample = _sample(stream, SAMPLE_ANGLES)
    cache = {} if map_cache is None else map_cache
    trials, runs = {}, {}
    sigma0 = map_sigma(model, sample, config, cache) if sigma_rad is None else None
    for sc in sorted(scales, reverse=True):
        if len(trials) >= 2 and trials[min(trials)][0] < max(v[0] for v in trials.values()):
            break
        c = replace(config, accel_psd=config.accel_psd * sc,
                    angular_accel_psd=config.angular_accel_psd * sc)
        if sigma_rad is None:
            sg, run, _ = estimate_angle_noise(model, sample, c, sigma0, map_cache=cache)
        else:
            sg, run = float(sigma_rad), filter_stream(
                model, sample, replace(c, sigma_rad=float(sigma_rad)), cache, warm_cache=True)
        trials[sc] = (innovation_loglik(run, c.gate_chi2), sg)
        runs[sc] = run
    best = max(trials, key=lambda k: trials[k][0])
    return replace(config, accel_psd=config.accel_psd * best,
                   angular_accel_psd=config.angular_accel_psd * best,
                   sigma_rad=trials[best][1]), trials, runs[best]


def _max_sigma(P: np.ndarray, below: float = 0.0) -> np.ndarray:
    """(m,) largest 1-sigma axis of a stack of 3x3 covariances (NaN stays NaN).  Where the
    trace (which bounds the largest eigenvalue) puts it below `below`, sqrt(trace) instead:
    a value for comparisons with `below` or more, not to be shown."""
    out = np.full(len(P), np.nan)
    good = np.isfinite(P).all(axis=(1, 2))
    tr = np.trace(P, axis1=1, axis2=2)
    small = good & (tr < below * below * (1.0 - 1e-9))
    out[small] = np.sqrt(np.maximum(tr[small], 0.0))
    need = good & ~small
    if need.any():
        out[need] = np.sqrt(np.maximum(np.linalg.eigvalsh(P[need]).max(axis=1), 0.0))
    return out


def _plausible(run: StreamRun, has: np.ndarray) -> np.ndarray:
    """Per sweep: its pose is physically possible for the angles it accepted (the frame-by-
    frame estimate's test, estimator.batch.plausible_batch: each photodiode in front of the
    station, in range, facing it).  A filter that locked onto a wrong pose (a mislabelled
    photodiode) fits the angles it keeps and gates the others out; facing away, it cannot
    have received them.  True where there is no state."""
    from .batch import plausible_batch
    out = np.ones(run.n_sweeps, bool)
    acc = run.accepted == 1
    if not has.any() or not acc.any():
        return out
    model, s = run.model, run.stream
    k = np.flatnonzero(has)
    at = np.full(run.n_sweeps, -1)
    at[k] = np.arange(len(k))
    mask = np.full((len(k), model.n_pd, model.n_st, 2), np.nan)
    a = acc & (at[run.sweep_of] >= 0)
    mask[at[run.sweep_of[a]], s.pd[a], s.st[a], s.rotor[a]] = 1.0
    out[k] = plausible_batch(model, mask, run.x[k, :3], run.R[k])
    return out


def sweep_status(run: StreamRun, rules: StatusRules, config: TrackerConfig):
    """Per sweep: (status, rms of the window's accepted innovations)."""
    m = run.n_sweeps
    status = np.full(m, "ok", dtype=object)
    t_angle = run.stream.t
    ends = np.r_[run.sweep_start[1:], len(t_angle)] if m else np.zeros(0, int)
    acc = run.accepted == 1
    c_proc = np.r_[0, np.cumsum(run.accepted >= 0)]
    c_acc = np.r_[0, np.cumsum(acc)]
    c_d2 = np.r_[0, np.cumsum(np.where(acc, run.d2, 0.0))]
    c_nu2 = np.r_[0, np.cumsum(np.where(acc, run.nu ** 2, 0.0))]
    has = ~np.isnan(run.x[:, 0])
    # the window: the last nis_window_s of angles up to the sweep's end, since the (re)start
    lo = np.searchsorted(t_angle, np.fmax(run.t - rules.nis_window_s, run.init_t),
                         side="right")
    lo = np.where(has, np.minimum(lo, ends), ends)
    n_proc = c_proc[ends] - c_proc[lo]
    n_acc = c_acc[ends] - c_acc[lo]
    nis = c_d2[ends] - c_d2[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(n_acc > 0, np.sqrt((c_nu2[ends] - c_nu2[lo]) / np.maximum(n_acc, 1)),
                       np.nan)
    dof, at = np.unique(np.maximum(n_acc, 1), return_inverse=True)
    bound = chi2.ppf(1 - rules.nis_alpha, dof)[at]
    # sigmas only compared with (or shown beyond) the converged and lost limits.  The lost
    # test (the kernel's) reads the pose's covariance; the converged test the filter's own
    # part of it, the declared errors' set aside (run.P_own; without error states
    # the two are one)
    own = run.P_own is not None
    C_own = run.P_own if own else run.P[:, :6, :6]
    sp = _max_sigma(run.P[:, :3, :3], min(rules.converged_position_sigma_m,
                                          config.lost_position_sigma_m))
    sa = np.degrees(_max_sigma(run.P[:, 3:6, 3:6], np.radians(min(
        rules.converged_angle_sigma_deg, config.lost_angle_sigma_deg))))
    if own:
        sp_c = _max_sigma(C_own[:, :3, :3], rules.converged_position_sigma_m)
        sa_c = np.degrees(_max_sigma(C_own[:, 3:6, 3:6],
                                     np.radians(rules.converged_angle_sigma_deg)))
    else:
        sp_c, sa_c = sp, sa
    # with error states: the orientation the declared errors leave known (the frame-by-frame
    # estimate's test; without them the converged test bounds it)
    sa_u = (np.degrees(_max_sigma(run.P[:, 3:6, 3:6], np.radians(MAX_ROTATION_SD_DEG)))
            if own else np.zeros(m))
    survey = " (the declared station and rig errors' part set aside)" if own else ""
    plausible = _plausible(run, has)
    since_update = run.t - run.last_update_t
    since_init = run.t - run.init_t
    first = int(np.argmax(has)) if has.any() else m
    # the rules in order: a sweep gets the first that applies (strings only for those);
    # (applies, text, whether the text shows the sigmas)
    with np.errstate(invalid="ignore"):
        rules_in_order = (
            (~has, lambda k: ("lost: " + run.why[k] + "; no MAP re-initialisation from this "
                              "cycle" if k > first else
                              f"uninitialised: no cycle with {config.init_min_angles}+ angles "
                              "gave a MAP pose to start from yet"), False),
            (run.map_init, lambda k: "initialising: the MAP pose of this cycle starts the "
                                     "filter", False),
            ((sp > config.lost_position_sigma_m) | (sa > config.lost_angle_sigma_deg),
             lambda k: (f"lost: 1-sigma {sp[k] * 1e3:.1f} mm / {sa[k]:.1f} deg beyond "
                        f"{config.lost_position_sigma_m * 1e3:g} mm / "
                        f"{config.lost_angle_sigma_deg:g} deg"), True),
            (since_update > config.coast_after_s,
             lambda k: f"coasting: no accepted angle for {since_update[k]:.3f} s", False),
            (since_init < rules.settle_s,
             lambda k: (f"converging: {since_init[k]:.3f} s since the (re)initialisation, "
                        f"need {rules.settle_s:g} s"), False),
            ((sp_c > rules.converged_position_sigma_m)
             | (sa_c > rules.converged_angle_sigma_deg),
             lambda k: (f"converging: 1-sigma {sp_c[k] * 1e3:.1f} mm / {sa_c[k]:.1f} deg"
                        f"{survey}, need {rules.converged_position_sigma_m * 1e3:g} mm / "
                        f"{rules.converged_angle_sigma_deg:g} deg"), True),
            ((n_proc > 0) & ((n_proc - n_acc) > rules.max_gated_fraction * n_proc),
             lambda k: (f"inconsistent: {n_proc[k] - n_acc[k]} of {n_proc[k]} angles in the "
                        f"last {rules.nis_window_s:g} s gated out (angle noise "
                        f"{run.sigma_rad:.3g} rad)"), False),
            ((n_acc > 0) & (nis > bound),
             lambda k: (f"inconsistent: NIS {nis[k]:.1f} over {n_acc[k]} angles, expected < "
                        f"{bound[k]:.1f}; rms innovation {rms[k]:.3g} rad, angle noise "
                        f"{run.sigma_rad:.3g} rad"), False),
            (~plausible, lambda k: IMPLAUSIBLE, False),
            (sa_u > MAX_ROTATION_SD_DEG, lambda k: uncertain_status(sa_u[k]), False))
    rule = np.full(m, -1)                    # the rule each sweep gets (-1: none, ok)
    for r, (applies, _, _) in enumerate(rules_in_order):
        rule[applies & (rule < 0)] = r
    shown = np.isin(rule, [r for r, x in enumerate(rules_in_order) if x[2]])
    if shown.any():                          # their exact sigmas (not the trace's bound)
        sp[shown] = _max_sigma(run.P[shown, :3, :3])
        sa[shown] = np.degrees(_max_sigma(run.P[shown, 3:6, 3:6]))
        if own:
            sp_c[shown] = _max_sigma(C_own[shown, :3, :3])
            sa_c[shown] = np.degrees(_max_sigma(C_own[shown, 3:6, 3:6]))
    if own and (rule == len(rules_in_order) - 1).any():
        u = rule == len(rules_in_order) - 1
        sa_u[u] = np.degrees(_max_sigma(run.P[u, 3:6, 3:6]))
    for r, (_, text, _) in enumerate(rules_in_order):
        for k in np.flatnonzero(rule == r):
            status[k] = text(k)
    return status, rms


def node_prior(node, prior_cone_deg: float | None) -> Prior:
    """The MAP start's prior: --prior-cone-deg, else the rig's prior_cone_deg, else the
    estimator's default upright cone (as estimator.nodes.estimate_nodes)."""
    cone = prior_cone_deg if prior_cone_deg is not None else node.prior_cone_deg
    if cone is None:
        return DEFAULT_PRIOR
    return Prior.upright(cone_deg=cone, width_deg=DEFAULT_PRIOR.upright_width_deg)


def track_angles(table: AngleTable, rig: Rig, stations: list[Station], *,
                 sigma_rad: float | None = None, config: TrackerConfig | None = None,
                 process_noise: str = "auto", prior_cone_deg: float | None = None,
                 calibrated: bool = True, rules: StatusRules | None = None, source="angles",
                 progress=None) -> TrackOutput:
    """Every node's filtered pose after each of its sweeps (rows in time order).

    sigma_rad: the angle noise (1 sigma); None estimates it per node from the filter's
    residuals (estimate_angle_noise).  Given, it is still estimated: a given noise under
    half the estimate makes every row of the node after its start "inconsistent" (the filter
    would be confident on a precision the angles do not have).  process_noise "auto": the config's accel_psd and
    angular_accel_psd scaled by the factor of PROCESS_SCALES the innovations favour
    (select_noise); "given": as in config.  config: the filter's other settings.
    Raises InputError (naming `source`) for stations or photodiodes the files do not know."""
    if process_noise not in ("auto", "given"):
        raise ValueError(f"process_noise {process_noise!r}: auto or given")
    _check_names(table, rig, stations, source)
    cfg0 = config or TrackerConfig()
    rules = rules or StatusRules()
    streams = node_streams(table, rig, stations)
    cols = {k: [] for k in ("cycle", "t", "node", "status", "x", "q", "n", "cov", "rms", "ts")}
    sig, stats = {}, {}
    for node in rig.nodes:
        s = streams[node.name]
        if len(s) == 0:
            continue
        model = MeasurementModel(node, stations, calibrated=calibrated)
        cfg = replace(cfg0, map_prior=node_prior(node, prior_cone_deg))
        trials, cache = None, {}      # cold MAP starts, shared by all the runs over s
        if process_noise == "auto":
            est, trials, sample_run = select_noise(model, s, cfg, None, map_cache=cache)
        else:
            sg, sample_run, _ = estimate_angle_noise(model, _sample(s, SAMPLE_ANGLES), cfg,
                                                     map_cache=cache)
            est = replace(cfg, sigma_rad=sg)
        cfg = est if sigma_rad is None else replace(est, sigma_rad=float(sigma_rad))
        # the sample's run at this config is this run's beginning (used when it is exact)
        run = filter_stream(model, s, cfg, cache, prefix=sample_run)
        sg = cfg.sigma_rad
        sig[node.name] = sg
        status, rms = sweep_status(run, rules, cfg)
        if sg * UNDERSTATED < est.sigma_rad:     # confident on noise the data do not show
            status[~np.array([x.startswith("uninitialised") for x in status], bool)] = (
                f"inconsistent: the innovations give an angle noise of {est.sigma_rad:.3g} rad, "
                f"{sg:.3g} rad stated (--sigma-rad auto uses the estimate)")
        m = run.n_sweeps
        ends = np.r_[run.sweep_start[1:], len(s)]
        n_acc = np.add.reduceat((run.accepted == 1).astype(int), run.sweep_start) if m else []
        t_sweep = np.add.reduceat(s.t, run.sweep_start) / (ends - run.sweep_start)
        good = ~np.isnan(run.x[:, 0])
        quat = np.full((m, 4), np.nan)
        if good.any():
            quat[good] = rotation_to_quat_wxyz(Rotation.from_matrix(run.R[good]))
        cols["cycle"].append(s.cycle[run.sweep_start])
        cols["t"].append(np.where(good, run.t, t_sweep))
        cols["node"].append(np.full(m, node.name, dtype=object))
        cols["status"].append(status)
        cols["x"].append(run.x[:, :3])
        cols["q"].append(quat)
        cols["n"].append(np.where(run.map_init, ends - run.sweep_start, n_acc))
        cols["cov"].append(run.P[:, :6, :6])
        cols["rms"].append(rms)
        cols["ts"].append(t_sweep)
        stats[node.name] = {"angles": int(len(s)), "accepted": int((run.accepted == 1).sum()),
                            "gated_out": int((run.accepted == 0).sum()),
                            "not_processed": int((run.accepted < 0).sum()),
                            "sweeps": int(m), "ok_sweeps": int((status == "ok").sum()),
                            "reinitialisations": sum(e["event"] == "reinitialised"
                                                     for e in run.events),
                            "sigma_rad": sg, "sigma_estimated_rad": est.sigma_rad,
                            "accel_psd": cfg.accel_psd,
                            "angular_accel_psd": cfg.angular_accel_psd,
                            "process_noise_trials": trials and {
                                f"{k:g}": {"loglik": v[0], "sigma_rad": v[1]}
                                for k, v in trials.items()}}
        if progress is not None:
            progress(len(s))
    if not cols["t"]:
        poses = PoseTable(np.zeros(0, np.int64), np.zeros(0), np.zeros(0, object),
                          np.zeros(0, object), np.zeros((0, 3)), np.zeros((0, 4)),
                          np.zeros(0, int), np.zeros((0, 6, 6)), np.zeros(0), np.zeros(0))
    else:
        cat = {k: np.concatenate(v) for k, v in cols.items()}
        o = np.argsort(cat["ts"], kind="stable")
        poses = PoseTable(cat["cycle"][o].astype(np.int64), cat["t"][o], cat["node"][o],
                          cat["status"][o], cat["x"][o], cat["q"][o], cat["n"][o].astype(int),
                          cat["cov"][o], cat["rms"][o], cat["ts"][o])
    return TrackOutput(poses, sig, "given" if sigma_rad is not None
                       else "estimated from the innovations", stats)
