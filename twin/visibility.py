"""Which photodiodes each sweep reaches, per slot, without building pulses.

The same world, stage, optics and fan-crossing solution as twin.simulate (same seed, same
true stations and rig: the random streams are per error source, twin/world.py), stopped
before timing noise and pulse records: a photodiode is *reached* by the slot's sweep when
the fan crosses it with the laser on (station.fov_phase_deg), it is inside its acceptance
cone, in front of the station, the ray from the station is not blocked (all at the sample
nearer the crossing, as the twin does) and the station is present and not blocked
(Faults.present / Faults.active).  These are exactly the photodiodes that get a sweep pulse in
twin.simulate's pulse truth (tests/test_occlusion.py checks it), so an occlusion study can ask
the question for minutes of motion at the cost of the ray casts alone.

    vis = sweep_visibility(scene, seconds, seed=0, motion=motion)
    vis.reached        # (n, P) bool: slot i's sweep reached photodiode p (rig order)
    vis.node_reached() # (n, k) bool: ... at least one photodiode of node j
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lhtwin.config import Noise, Rig, Scene, Station
from lhtwin.geometry import SLOT_S

from . import faults as F
from .optics import station_geometry, visible
from .schedule import make_schedule
from .simulate import NodeTruth, _stage_inputs
from .stage import Stage
from .sweep import crossings
from .world import believed_stations, rngs, true_rig, true_stations


@dataclass
class Visibility:
    n_stations: int            # S: stations in the slot pattern (cycle = 2 S slots)
    slot: np.ndarray           # (n,) global slot number g (slot starts at g * SLOT_S)
    t_start: np.ndarray        # (n,) slot start (station 0's flash), s
    sweeper: np.ndarray        # (n,) sweeping station index
    rotor: np.ndarray          # (n,) sweeping rotor
    reached: np.ndarray        # (n, P) bool: the slot's sweep reached the photodiode
    t_cross: np.ndarray        # (n, P) fan-crossing time (NaN: the station is absent)
    angle: np.ndarray          # (n, P) true measured angle at the crossing, rad
    pd_cross: np.ndarray       # (n, P, 3) photodiode position at the crossing, world
    pd_node: np.ndarray        # (P,) node index of each photodiode (rig order)
    pd_in_node: np.ndarray     # (P,) index within its node
    node_truth: NodeTruth      # node poses at the slot boundaries (n + 1 samples)
    stations_true: list[Station]
    stations_believed: list[Station]
    rig_true: Rig
    rig_believed: Rig
    start_time_s: float
    seconds: float

    @property
    def node_names(self) -> list[str]:
        return [n.name for n in self.rig_true.nodes]

    @property
    def cycle(self) -> np.ndarray:
        """(n,) cycle number of each slot: g // (2 S)."""
        return self.slot // (2 * self.n_stations)

    def node_reached(self) -> np.ndarray:
        """(n, k) bool: the slot's sweep reached at least one photodiode of node j."""
        k = len(self.rig_true.nodes)
        out = np.zeros((len(self.slot), k), bool)
        for j in range(k):
            out[:, j] = self.reached[:, self.pd_node == j].any(axis=1)
        return out


def sweep_visibility(scene: Scene, seconds: float, seed: int = 0, ideal: bool = False,
                     jig_pose: str | None = None, faults: F.Faults | None = None,
                     start_time_s: float = 0.0, motion=None) -> Visibility:
    """The arguments mean what they mean to twin.simulate (same seed: same true world)."""
    noise = Noise.ideal() if ideal else scene.noise
    faults = faults or F.Faults()
    rng = rngs(seed)
    st_believed = believed_stations(scene.stations, noise)
    st_true = true_stations(scene.stations, noise, rng["stations"])
    rig_true = true_rig(scene.rig, noise, rng["rig"])
    poser, model = _stage_inputs(scene, noise, jig_pose, motion, rng["jig"])
    stage = Stage(model, rig_true, poser)

    by_index = {s.index: s for s in st_true}
    S = max(by_index) + 1
    sched = make_schedule(S, start_time_s, seconds, None)
    n = len(sched)
    idx = sorted(by_index)
    row = {s: k for k, s in enumerate(idx)}
    st_pos = np.array([by_index[s].pose.position for s in idx])
    st_rot = np.array([by_index[s].pose.rotation.as_matrix() for s in idx])
    t_samples = np.append(sched.t_start, sched.t_start[-1] + SLOT_S) if n else \
        np.array([start_time_s])
    smp = stage.sample(t_samples, st_pos)
    _, cos_inc, x_st = station_geometry(smp.pd_world, smp.pd_normal, st_pos, st_rot)
    vis = visible(cos_inc, x_st, smp.occluded, scene.optics)        # (m, S', P)
    P = smp.pd_world.shape[1]

    sweepers = {s: by_index[s] for s in idx if faults.present(s)}
    pd0 = smp.pd_world[:1] if smp.static else smp.pd_world[:-1]
    pd1 = smp.pd_world[:1] if smp.static else smp.pd_world[1:]
    cr = crossings(sched, sweepers, pd0, pd1)
    ok = np.isfinite(cr.t)
    row_of = np.array([row.get(s, 0) for s in range(S)])
    fov_of = np.array([by_index[s].fov_phase_deg if s in by_index else (0.0, 0.0)
                       for s in range(S)])
    sw_row = row_of[sched.sweeper]
    near = np.zeros((n, P), int) if smp.static else \
        np.arange(n)[:, None] + (np.nan_to_num(cr.u) > 0.5)
    ok &= vis[near, sw_row[:, None], np.arange(P)[None, :]]
    phase = np.degrees(cr.angle + np.pi / 2)
    fov = fov_of[sched.sweeper]
    with np.errstate(invalid="ignore"):
        ok &= (phase >= fov[:, :1]) & (phase <= fov[:, 1:])
    for s in sweepers:
        rows = sched.sweeper == s
        ok[rows] &= faults.active(s, cr.t[rows])

    pd_node = np.concatenate([[i] * len(nd.photodiodes) for i, nd in enumerate(rig_true.nodes)])
    pd_in_node = np.concatenate([np.arange(len(nd.photodiodes)) for nd in rig_true.nodes])
    nt_times = smp.times if not smp.static else np.array([start_time_s])
    node_truth = NodeTruth(nt_times, stage.node_names, smp.node_pos, smp.node_quat)
    return Visibility(S, sched.slot, sched.t_start, sched.sweeper, sched.rotor, ok, cr.t,
                      cr.angle, cr.pd_world, pd_node.astype(int), pd_in_node.astype(int),
                      node_truth, st_true, st_believed, rig_true, scene.rig, start_time_s,
                      seconds)
