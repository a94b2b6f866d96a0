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

from lighthouse.config import Rig, Scene, Station

from . import faults as F
from .schedule import make_schedule
from .simulate import NodeTruth, sweep_reach, true_world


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
    faults = faults or F.Faults()
    w, _ = true_world(scene, seed, ideal, jig_pose, motion)
    S = w.n_stations
    sched = make_schedule(S, start_time_s, seconds, None)
    g = sweep_reach(w, sched, faults, scene.optics, start_time_s)
    smp, cr, ok, rig_true, stage = g.smp, g.cross, g.reached, w.rig_true, w.stage

    pd_node = np.concatenate([[i] * len(nd.photodiodes) for i, nd in enumerate(rig_true.nodes)])
    pd_in_node = np.concatenate([np.arange(len(nd.photodiodes)) for nd in rig_true.nodes])
    nt_times = smp.times if not smp.static else np.array([start_time_s])
    node_truth = NodeTruth(nt_times, stage.node_names, smp.node_pos, smp.node_quat)
    return Visibility(S, sched.slot, sched.t_start, sched.sweeper, sched.rotor, ok, cr.t,
                      cr.angle, cr.pd_world, pd_node.astype(int), pd_in_node.astype(int),
                      node_truth, w.stations_true, w.stations_believed, rig_true,
                      w.rig_believed,
                      start_time_s,
                      seconds)
