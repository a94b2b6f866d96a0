"""The twin end to end: scene -> true world -> slots -> optics -> pulse records and truth.

Everything is vectorised over slots x photodiodes (loops only over stations and rotors, and
over sample times for a moving scene's kinematics and rays).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lighthouse.config import Noise, Rig, Scene, Station
from lighthouse.geometry import SLOT_S, measured_angles, quat_wxyz_to_rotation

from . import faults as F
from .board import board as board_constants
from .ootx import station_bits
from .optics import amplitude, station_geometry, sweep_width_s, sync_delay_s, visible
from .pulses import (
    K_AMBIENT, K_NOISE, K_REFLECTION, K_SWEEP, K_SYNC, KINDS, build_records, empty_events
)
from .schedule import make_schedule, sync_nominal_s
from .stage import JigPoser, MotionPoser, Stage, StaticPoser
from .sweep import angle_noise_s, crossings
from .truthfile import attach_names
from .world import (
    believed_rig, believed_stations, jig_pose, rngs, true_jig_pose, true_rig, true_stations
)


@dataclass
class NodeTruth:
    times: np.ndarray      # (n,) s
    names: list[str]
    positions: np.ndarray  # (n, k, 3) world
    quats: np.ndarray      # (n, k, 4) w-first


@dataclass
class SimResult:
    pulses: np.ndarray          # board pulse records (twin.board.PULSE_DTYPE), capture order
    pulse_truth: np.ndarray     # twin.pulses.TRUTH_DTYPE, one row per record, same order
    node_truth: NodeTruth
    stations_true: list[Station]
    stations_believed: list[Station]
    rig_true: Rig
    rig_believed: Rig
    tick_hz: int
    counter_bits: int
    seconds: float
    start_time_s: float = 0.0
    counter_start: int = 0      # counter value at t = 0 s (capture META t0_ticks)
    fault_log: dict = field(default_factory=dict)

    @property
    def t0_ticks(self) -> int:
        """Counter value at t = 0 s (capture META)."""
        return self.counter_start

    def kinds(self) -> np.ndarray:
        return np.array(KINDS, dtype=object)[self.pulse_truth["kind"]]


def _stage_inputs(scene: Scene, noise: Noise, jig_pose_name, motion, rng):
    """(poser, model or MJCF path) for the scene: a motion, else the jig, else static."""
    if motion is None and scene.motion is not None:
        from . import motion as motion_mod  # twin/motion.py: humanoid playback
        motion = motion_mod.load_motion(scene.motion)
        return MotionPoser(motion), motion_mod.load_model(scene.mjcf, motion)
    if motion is not None:
        if getattr(motion, "props", None):          # a twin.motion.Motion with scene props
            from . import motion as motion_mod
            return MotionPoser(motion), motion_mod.load_model(scene.mjcf, motion)
        return MotionPoser(motion), scene.mjcf
    if scene.jig is not None:
        true = true_jig_pose(jig_pose(scene, jig_pose_name), noise, rng)
        node = scene.rig.node(scene.jig.node)
        return JigPoser(node.body or node.name, true), scene.mjcf
    return StaticPoser(), scene.mjcf


@dataclass
class TrueWorld:
    """What one seed makes of a scene: the true and the believed stations and rig, and the
    MuJoCo stage that carries the true rig (twin/world.py draws every error per source)."""
    noise: Noise
    stations_true: list[Station]
    stations_believed: list[Station]
    rig_true: Rig
    rig_believed: Rig           # the rig file's, with its declared measurements read off rig_true
    stage: Stage
    by_index: dict              # station index -> true Station
    n_stations: int             # S: flash positions in the slot pattern
    idx: list                   # present station indices: rows of the geometry arrays
    row: dict                   # station index -> row
    st_pos: np.ndarray          # (S', 3)
    st_rot: np.ndarray          # (S', 3, 3)


def true_world(scene: Scene, seed: int, ideal: bool, jig_pose_name, motion,
               station_seed: int | None = None, rig_seed: int | None = None):
    """(TrueWorld, the run's random streams) for a scene and seed.  station_seed: the seed of
    the stations' errors alone (default: seed), so that runs with different seeds can share
    one room (a calibration capture and the experiment after it); rig_seed likewise for the
    rig's construction errors and their measurement (one node built once, measured at several
    poses)."""
    noise = Noise.ideal() if ideal else scene.noise
    rng = rngs(seed)
    st_rng = rng["stations"] if station_seed is None else rngs(station_seed)["stations"]
    st_true = true_stations(scene.stations, noise, st_rng)
    rig_rng = rng if rig_seed is None else rngs(rig_seed)
    rig_true = true_rig(scene.rig, noise, rig_rng["rig"])
    poser, model = _stage_inputs(scene, noise, jig_pose_name, motion, rng["jig"])
    by_index = {s.index: s for s in st_true}
    idx = sorted(by_index)
    world = TrueWorld(noise, st_true, believed_stations(scene.stations, noise), rig_true,
                      believed_rig(scene.rig, noise, rig_true, rig_rng["measure"]),
                      Stage(model, rig_true, poser), by_index, max(by_index) + 1, idx,
                      {s: k for k, s in enumerate(idx)},
                      np.array([by_index[s].pose.position for s in idx]),
                      np.array([by_index[s].pose.rotation.as_matrix() for s in idx]))
    return world, rng


@dataclass
class SweepReach:
    smp: object                 # the stage sampled at the slot boundaries
    dist: np.ndarray            # (m, S', P) station-photodiode distance
    cos_inc: np.ndarray         # (m, S', P) cosine of the incidence angle
    vis: np.ndarray             # (m, S', P) in the cone, in front, ray not blocked
    cross: object               # the fans' crossings (twin/sweep.py)
    reached: np.ndarray         # (n, P) the slot's sweep reaches the photodiode with the laser on
    sweeper_row: np.ndarray     # (n,) geometry row of each slot's sweeping station
    n_pd: int


def sweep_reach(w: TrueWorld, sched, faults: F.Faults, optics, start_time_s: float) -> SweepReach:
    """Sample the stage at the slot boundaries, then which photodiode each slot's fan crosses
    while it is visible, in the station's laser-on phase, and the station present."""
    n = len(sched)
    t_samples = np.append(sched.t_start, sched.t_start[-1] + SLOT_S) if n else \
        np.array([start_time_s])
    smp = w.stage.sample(t_samples, w.st_pos)
    dist, cos_inc, x_st = station_geometry(smp.pd_world, smp.pd_normal, w.st_pos, w.st_rot)
    vis = visible(cos_inc, x_st, smp.occluded, optics)       # (m, S', P)
    P = smp.pd_world.shape[1]
    sweepers = {s: w.by_index[s] for s in w.idx if faults.present(s)}
    pd0 = smp.pd_world[:1] if smp.static else smp.pd_world[:-1]
    pd1 = smp.pd_world[:1] if smp.static else smp.pd_world[1:]
    cr = crossings(sched, sweepers, pd0, pd1)
    ok = np.isfinite(cr.t)
    S = w.n_stations
    row_of = np.array([w.row.get(s, 0) for s in range(S)])
    fov_of = np.array([w.by_index[s].fov_phase_deg if s in w.by_index else (0.0, 0.0)
                       for s in range(S)])
    sw_row = row_of[sched.sweeper]
    near = np.zeros((n, P), int) if smp.static else \
        np.arange(n)[:, None] + (np.nan_to_num(cr.u) > 0.5)   # the sample nearer the crossing
    vis_sw = vis[near, sw_row[:, None], np.arange(P)[None, :]]
    phase = np.degrees(cr.angle + np.pi / 2)
    fov = fov_of[sched.sweeper]
    with np.errstate(invalid="ignore"):
        in_fov = (phase >= fov[:, :1]) & (phase <= fov[:, 1:])
    ok &= vis_sw & in_fov
    for s in sweepers:
        rows = sched.sweeper == s
        ok[rows] &= faults.active(s, cr.t[rows])
    return SweepReach(smp, dist, cos_inc, vis, cr, ok, sw_row, P)


def simulate(scene: Scene, seconds: float, seed: int = 0, ideal: bool = False,
             jig_pose: str | None = None, faults: F.Faults | None = None,
             start_time_s: float = 0.0, motion=None, station_seed: int | None = None,
             rig_seed: int | None = None) -> SimResult:
    """Simulate `seconds` of the scene from start_time_s.  ideal: every noise and error
    source off (config.Noise.ideal()).  motion: an object with qpos(model, times) to play on
    the scene's model (default: the scene's motion file, else its jig pose, else static).
    station_seed, rig_seed: draw the stations' / the rig's errors from this seed (default:
    seed; true_world)."""
    bd = board_constants()
    optics = scene.optics
    faults = faults or F.Faults()
    w, rng = true_world(scene, seed, ideal, jig_pose, motion, station_seed, rig_seed)
    noise, st_true, st_believed, rig_true, stage = w.noise, w.stations_true, \
        w.stations_believed, w.rig_true, w.stage
    by_index, S, idx, row, st_pos = w.by_index, w.n_stations, w.idx, w.row, w.st_pos
    rig_believed = w.rig_believed

    # ---- slots and flashes
    bits = [station_bits(by_index[i].ootx, by_index[i].calibration) if i in by_index else None
            for i in range(S)]
    sched = make_schedule(S, start_time_s, seconds, bits)
    n = len(sched)

    # ---- the scene at the slot boundaries (once for a static scene), and the sweeps' reach
    g = sweep_reach(w, sched, faults, optics, start_time_s)
    smp, vis, cr, ok, sw_row, P = g.smp, g.vis, g.cross, g.reached, g.sweeper_row, g.n_pd
    amp = amplitude(g.dist, g.cos_inc)
    at_start = np.zeros(n, int) if smp.static else np.arange(n)

    pd_channel = np.concatenate([nd.channels for nd in rig_true.nodes])
    pd_node = np.concatenate([[i] * len(nd.photodiodes) for i, nd in enumerate(rig_true.nodes)])
    pd_in_node = np.concatenate([np.arange(len(nd.photodiodes)) for nd in rig_true.nodes])
    t_rng, f_rng = rng["timing"], rng["faults"]
    log = {"sync_copies_dropped": 0, "partial_flashes": 0, "reflections": 0, "noise": 0,
           "ambient": 0, "reordered": 0, "merged": 0, "saturated": 0}
    parts = []

    # ---- sync copies: every flash of every present station on every photodiode that sees it
    for s in idx:
        k = row[s]
        t_fl = sched.t_flash[:, s]
        on = faults.active(s, t_fl)
        mask = vis[at_start, k, :] & on[:, None]                  # (n, P)
        delay = sync_delay_s(amp[at_start, k, :], mask, optics)   # (n, P)
        j, p = np.nonzero(mask)
        if faults.sync_drop_p > 0 and len(j):
            keep = f_rng.random(len(j)) >= faults.sync_drop_p
            dropped = np.zeros(n, bool)
            dropped[j[~keep]] = True
            log["sync_copies_dropped"] += int((~keep).sum())
            j, p = j[keep], p[keep]
            partial = dropped[j]
            log["partial_flashes"] += int(len(np.unique(j[partial])))
        else:
            partial = np.zeros(len(j), bool)
        ev = empty_events(len(j))
        code = sched.code[j, s]
        ev["kind"], ev["station"], ev["rotor"], ev["code"] = K_SYNC, s, sched.rotor[j], code
        ev["t_true"] = t_fl[j]
        ev["t_rise"] = t_fl[j] + delay[j, p] + t_rng.normal(0, noise.sync_jitter_s, len(j))
        ev["t_fall"] = (t_fl[j] + sync_nominal_s(code) - optics.sync_width_short_s
                        + t_rng.normal(0, noise.sync_jitter_s, len(j)))
        ev["fault"][partial] |= F.F_PARTIAL_SYNC
        _label(ev, p, pd_channel, pd_node, pd_in_node)
        parts.append(ev)

    # ---- sweeps: the sweeping station's fan over every photodiode it reaches
    j, p = np.nonzero(ok)
    t_c = cr.t[j, p]
    d_c = np.linalg.norm(cr.pd_world[j, p] - st_pos[sw_row[j]], axis=-1)
    width = sweep_width_s(d_c, optics)
    t_meas = t_c + t_rng.normal(0.0, angle_noise_s(noise.sweep_angle_sigma_rad), len(j))
    ev = empty_events(len(j))
    ev["kind"], ev["station"], ev["rotor"], ev["t_true"] = K_SWEEP, sched.sweeper[j], \
        sched.rotor[j], t_c
    ev["t_rise"], ev["t_fall"] = t_meas - width / 2, t_meas + width / 2
    _label(ev, p, pd_channel, pd_node, pd_in_node)
    parts.append(ev)

    # ---- faults that add pulses
    if faults.reflection_p > 0 and len(ev):
        hit = f_rng.random(len(ev)) < faults.reflection_p
        rf = ev[hit].copy()
        lag = f_rng.uniform(*faults.reflection_delay_s, len(rf))
        w = (rf["t_fall"] - rf["t_rise"]) * faults.reflection_width_factor
        centre = (rf["t_rise"] + rf["t_fall"]) / 2 + lag
        rf["kind"], rf["fault"] = K_REFLECTION, F.F_REFLECTION
        rf["t_rise"], rf["t_fall"] = centre - w / 2, centre + w / 2
        log["reflections"] = len(rf)
        parts.append(rf)
    t_end = start_time_s + seconds
    for kind, rate, widths, key in ((K_NOISE, faults.noise_rate_hz, faults.noise_width_s, "noise"),
                                    (K_AMBIENT, faults.ambient_rate_hz, faults.ambient_width_s,
                                     "ambient")):
        rise, w, p = F.poisson_pulses(rate, widths, np.arange(P), start_time_s, t_end, f_rng)
        if len(rise):
            ev = empty_events(len(rise))
            ev["kind"], ev["fault"], ev["t_true"] = kind, F.F_INJECTED, rise
            ev["t_rise"], ev["t_fall"] = rise, rise + w
            _label(ev, p, pd_channel, pd_node, pd_in_node)
            log[key] = len(ev)
            parts.append(ev)

    events = np.concatenate(parts) if parts else empty_events(0)
    # the capture runs from start_time_s for `seconds`: edges outside it are not recorded
    events = events[(events["t_rise"] >= start_time_s) & (events["t_fall"] < t_end)]
    rec, truth = build_records(events, bd, faults.counter_start, faults.shuffle_window, f_rng,
                               clock_ppm=noise.receiver_clock_ppm)
    truth = attach_names(truth, rig_true)
    for key, bit in (("reordered", F.F_REORDERED), ("merged", F.F_MERGED),
                     ("saturated", F.F_SATURATED)):
        log[key] = int(np.count_nonzero(truth["fault"] & bit))

    nt_times = smp.times if not smp.static else np.array([start_time_s])
    node_truth = NodeTruth(nt_times, stage.node_names, smp.node_pos, smp.node_quat)
    return SimResult(rec, truth, node_truth, st_true, st_believed, rig_true,
                     rig_believed,
                     bd.tick_hz, bd.counter_bits, seconds, start_time_s, faults.counter_start, log)


def _label(ev, p, pd_channel, pd_node, pd_in_node):
    ev["channel"], ev["node"], ev["photodiode"] = pd_channel[p], pd_node[p], pd_in_node[p]


def expected_angles(stations: list[Station], rig: Rig, positions: np.ndarray,
                    quats: np.ndarray) -> np.ndarray:
    """Analytic angles (S, P, 2) [azimuth, elevation] each station measures of each
    photodiode (rig order), with the station's calibration, for node poses (k, 3) and
    w-first quats (k, 4) (e.g. SimResult.node_truth at one time, with stations_true and
    rig_true)."""
    pts = []
    for i, nd in enumerate(rig.nodes):
        R = quat_wxyz_to_rotation(quats[i]).as_matrix()
        pts.append(positions[i] + nd.positions @ R.T)
    pts = np.concatenate(pts)
    return np.stack([measured_angles(s.pose.to_station(pts), s.calibration) for s in stations])
