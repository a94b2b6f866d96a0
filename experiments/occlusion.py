"""Occlusion study: which stations reach which node, and when a node's pose is determinable.

`lhtwin occlusion SCENE MOTION` (docs/occlusion.md).  The twin's visibility query
(twin/visibility.py: the same stage, optics and sweeps as twin.simulate, without pulses) gives
per slot the photodiodes the sweeping station's fan reached.  Definitions:

- **seen** (node n, station s, one slot in which s sweeps, either rotor): the sweep reached
  at least one of n's photodiodes.  seen_fraction = seen slots / slots in which s sweeps.
- **blind interval** (n, s): a run of consecutive sweeps of s that did not reach n, from the
  start of the first such slot to the start of s's next sweep that did (or the end of the
  run); longest_blind_s is the longest (0 when every sweep was seen).
- **pose determinable** (n, one cycle of the layout = 2 S slots, S stations in the slot
  pattern): the angles n received in the cycle, one per (photodiode, station, rotor) reached,
  determine its pose: at least 6 of them, and the estimator's rank test passes at the true
  pose (estimator.MeasurementModel.predict_with_jacobian on the believed rig and stations,
  the capture's, position columns scaled by the array size, smallest / largest singular
  value >= estimator.api.RANK_RTOL: estimator.api.scaled_singular_values, batched).
  pose_determinable_fraction = determinable cycles / complete cycles in the run.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from estimator import MeasurementModel
from estimator.api import RANK_RTOL
from lighthouse import config
from lighthouse.formats import write_json
from lighthouse.geometry import SLOT_S, quat_wxyz_to_rotation
from twin.motion import load_motion, resolve_motion
from twin.visibility import sweep_visibility
from visualisation.animation import animation_from_visibility
from visualisation.png import save_figure


@dataclass
class NodeStation:
    t: np.ndarray             # (m,) start of each slot in which the station sweeps
    seen: np.ndarray          # (m,) bool
    seen_fraction: float
    longest_blind_s: float


@dataclass
class NodeResult:
    stations: dict[str, NodeStation]
    cycle_t: np.ndarray       # (c,) start of each complete cycle
    n_angles: np.ndarray      # (c,) angles received in the cycle
    determinable: np.ndarray  # (c,) bool
    sv_ratio: np.ndarray      # (c,) smallest / largest scaled singular value (0: < 6 angles)
    pose_determinable_fraction: float


@dataclass
class OcclusionResult:
    scene: str
    motion: str
    seconds: float
    n_stations: int
    cycle_s: float
    nodes: dict[str, NodeResult]
    visibility: object        # twin.visibility.Visibility

    def summary(self) -> dict:
        """The JSON document: {"nodes": {node: {"pose_determinable_fraction", "stations":
        {station: {"seen_fraction", "longest_blind_s"}}}}}."""
        return {"nodes": {n: {"pose_determinable_fraction": r.pose_determinable_fraction,
                              "stations": {s: {"seen_fraction": v.seen_fraction,
                                               "longest_blind_s": v.longest_blind_s}
                                           for s, v in r.stations.items()}}
                          for n, r in self.nodes.items()}}


def longest_blind(t: np.ndarray, seen: np.ndarray, t_end: float) -> float:
    """Longest run of unseen sweeps: first unseen slot start -> next seen slot start (or t_end)."""
    if not len(t):
        return 0.0
    best = 0.0
    start = None
    for i in np.flatnonzero(np.r_[True, seen[1:] != seen[:-1]]):   # run starts
        if not seen[i]:
            start = t[i]
        elif start is not None:
            best, start = max(best, t[i] - start), None
    if start is not None:
        best = max(best, t_end - start)
    return float(best)


def determinability(vis, node_index: int, model, columns: np.ndarray):
    """Per complete cycle of node `node_index`: (cycle starts, n_angles, determinable,
    sv ratio).  model: the estimator's MeasurementModel of the node; columns[s] = the
    model's column of station index s (-1: not in the model)."""
    S2 = 2 * vis.n_stations
    cyc = vis.cycle
    first = cyc[0] if len(cyc) else 0
    ci = cyc - first
    n_c = int(ci.max()) + 1 if len(ci) else 0
    full = np.bincount(ci, minlength=n_c) == S2
    pd = np.flatnonzero(vis.pd_node == node_index)
    local = vis.pd_in_node[pd]
    mask = np.zeros((n_c, model.n_pd, model.n_st, 2), bool)
    col = columns[vis.sweeper]
    i, j = np.nonzero(vis.reached[:, pd])
    keep = col[i] >= 0
    i, j = i[keep], j[keep]
    mask[ci[i], local[j], col[i], vis.rotor[i]] = True
    # true pose at each cycle's middle (node_truth sampled at slot boundaries)
    nt = vis.node_truth
    t_cycle = (first + np.arange(n_c)) * S2 * SLOT_S
    t_mid = t_cycle + S2 * SLOT_S / 2
    if len(nt.times) > 1:
        k = np.clip(np.searchsorted(nt.times, t_mid), 0, len(nt.times) - 1)
    else:
        k = np.zeros(n_c, int)
    pos = nt.positions[k, node_index]
    rot = quat_wxyz_to_rotation(nt.quats[k, node_index]).as_matrix()
    _, jac = model.predict_with_jacobian(pos, rot)                      # (c, P, S, 2, 6)
    n_ang, ok, ratio = rank_test(model, jac, mask)
    return t_cycle[full], n_ang[full], ok[full], ratio[full]


def rank_test(model, jac: np.ndarray, mask: np.ndarray):
    """The estimator's determinability test, batched: jac (c, P, S, 2, 6) the model's
    Jacobians at the true poses, mask (c, P, S, 2) the angles present -> (n_angles (c,),
    determinable (c,), smallest / largest scaled singular value (c,), 0 below 6 angles)."""

    n_c = len(mask)
    j = (jac * mask[..., None]).reshape(n_c, -1, 6)                     # absent rows: zero
    j[:, :, :3] *= model.array_scale_m
    sv = np.linalg.svd(j, compute_uv=False) if n_c else np.zeros((0, 6))
    n_ang = mask.reshape(n_c, -1).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(sv[:, 0] > 0, sv[:, -1] / sv[:, 0], 0.0)
    ratio = np.where(n_ang >= 6, ratio, 0.0)
    return n_ang, (n_ang >= 6) & (ratio >= RANK_RTOL), ratio


def occlusion_study(scene: config.Scene, motion, seconds: float | None = None, seed: int = 0,
                    ideal: bool = False, start_time_s: float = 0.0) -> OcclusionResult:
    """motion: a twin.motion.Motion (seconds default: its duration)."""

    seconds = float(seconds if seconds is not None else motion.duration_s)
    vis = sweep_visibility(scene, seconds, seed=seed, ideal=ideal, motion=motion,
                           start_time_s=start_time_s)
    t_end = start_time_s + seconds
    stations = sorted(vis.stations_believed, key=lambda s: s.index)
    columns = np.full(vis.n_stations, -1, int)
    for c, s in enumerate(stations):
        columns[s.index] = c
    node_seen = vis.node_reached()                                      # (n, k)
    nodes = {}
    for j, node in enumerate(vis.rig_true.nodes):
        per = {}
        for st in stations:
            rows = vis.sweeper == st.index
            t, seen = vis.t_start[rows], node_seen[rows, j]
            per[st.name] = NodeStation(t, seen, float(seen.mean()) if len(seen) else 0.0,
                                       longest_blind(t, seen, t_end) if len(t) else seconds)
        model = MeasurementModel(vis.rig_believed.node(node.name), stations)
        t_c, n_ang, ok, ratio = determinability(vis, j, model, columns)
        nodes[node.name] = NodeResult(per, t_c, n_ang, ok, ratio,
                                      float(ok.mean()) if len(ok) else 0.0)
    return OcclusionResult(str(scene.path), str(getattr(motion, "name", motion)), seconds,
                           vis.n_stations, 2 * vis.n_stations * SLOT_S, nodes, vis)


# ------------------------------------------------------------------ report
def format_table(res: OcclusionResult) -> str:
    st_names = list(next(iter(res.nodes.values())).stations) if res.nodes else []
    head = (f"occlusion: {Path(res.scene).name}, motion {res.motion}, {res.seconds:g} s, "
            f"{res.n_stations} stations ({2 * res.n_stations}-slot cycle, "
            f"{1 / res.cycle_s:.0f} Hz)")
    cols = "".join(f" | {s:>13}" for s in st_names)
    lines = [head, f"{'node':<8} | {'determinable':>12}{cols}",
             f"{'':<8} | {'of cycles':>12}" + "".join(f" | {'seen  blind s':>13}" for _ in st_names)]
    lines.append("-" * len(lines[1]))
    for n, r in res.nodes.items():
        cells = "".join(f" | {v.seen_fraction:5.1%} {v.longest_blind_s:6.2f}"
                        for v in r.stations.values())
        lines.append(f"{n:<8} | {r.pose_determinable_fraction:12.1%}{cells}")
    return "\n".join(lines)


def _runs(t: np.ndarray, value: np.ndarray, t_end: float, t_begin: float | None = None):
    """Piecewise-constant runs (start, width, value) of a value held from t[i] to t[i+1];
    t_begin: the first run starts there (a station's first sweep may come up to a cycle
    after the run's start: drawn with that first sweep's state)."""
    if not len(t):
        return []
    edges = np.flatnonzero(np.r_[True, value[1:] != value[:-1]])
    starts = t[edges].astype(float)
    if t_begin is not None:
        starts[0] = min(starts[0], t_begin)
    stops = np.r_[starts[1:], t_end]
    return [(float(a), float(b - a), value[e]) for a, b, e in zip(starts, stops, edges)]


def plot_timeline(res: OcclusionResult, path) -> None:
    """Per node: one row per station (green: its last sweep reached the node, red: blind),
    and the determinable band per cycle (green: determinable, orange: >= 6 angles but
    rank-deficient, grey: < 6 angles)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    t0 = res.visibility.start_time_s
    t_end = t0 + res.seconds
    nodes = list(res.nodes.items())
    st_names = list(nodes[0][1].stations) if nodes else []
    rows = len(st_names) + 1
    fig, axes = plt.subplots(len(nodes), 1, figsize=(11, 0.42 * rows * len(nodes) + 1.4),
                             sharex=True, squeeze=False)
    green, red, orange, grey = "#3a9d4a", "#d9534f", "#f0ad4e", "#9e9e9e"
    for ax, (name, r) in zip(axes[:, 0], nodes):
        labels = []
        for k, s in enumerate(st_names):
            v = r.stations[s]
            y = rows - 1 - k
            for x0, w, val in _runs(v.t, v.seen, t_end, t0):
                ax.broken_barh([(x0, w)], (y - 0.4, 0.8), color=green if val else red, lw=0)
            labels.append(f"{s}  {v.seen_fraction:.0%}")
        state = np.where(r.determinable, 2, np.where(r.n_angles >= 6, 1, 0))
        for x0, w, val in _runs(r.cycle_t, state, t_end, t0):
            ax.broken_barh([(x0, w)], (-0.4, 0.8), color=(grey, orange, green)[val], lw=0)
        labels.append(f"pose  {r.pose_determinable_fraction:.0%}")
        ax.set_yticks(range(rows - 1, -1, -1), labels, fontsize=8)
        ax.set_ylim(-0.6, rows - 0.4)
        ax.set_ylabel(name, rotation=0, ha="right", va="center", fontsize=10, labelpad=40)
        ax.set_xlim(res.visibility.start_time_s, t_end)
        ax.tick_params(axis="y", length=0)
        for sp in ("top", "right", "left"):
            ax.spines[sp].set_visible(False)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"{Path(res.scene).stem}, {res.motion}: station sweeps reaching each node "
                 f"and pose determinability per {2 * res.n_stations}-slot cycle", fontsize=10)
    fig.legend(handles=[Patch(color=green, label="seen / determinable"),
                        Patch(color=red, label="blind (station's sweeps miss the node)"),
                        Patch(color=orange, label=">= 6 angles, rank-deficient"),
                        Patch(color=grey, label="< 6 angles")],
               loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    save_figure(fig, path)


def occlusion_animation(res: OcclusionResult, scene, motion):
    """The study's run as an Animation, with per node and station 0/1 'seen' series and the
    per-cycle determinability (series/occlusion/...)."""

    anim = animation_from_visibility(res.visibility, scene, motion)
    for n, r in res.nodes.items():
        for s, v in r.stations.items():
            anim.series[f"occlusion/{n}/seen_{s}"] = (v.t, v.seen.astype(float))
        anim.series[f"occlusion/{n}/determinable"] = (r.cycle_t, r.determinable.astype(float))
        anim.series[f"occlusion/{n}/n_angles"] = (r.cycle_t, r.n_angles.astype(float))
    return anim


def run_occlusion(scene_path, motion_arg, *, seconds=None, seed: int = 0, ideal: bool = False,
                  json_path=None, plot_path=None, rrd_path=None, usd_path=None,
                  quiet: bool = False, stations_path=None) -> OcclusionResult:
    """stations_path: another station file in place of the scene's, to compare where to
    mount the stations without writing a scene for each layout."""
    from dataclasses import replace

    scene = config.load_scene(scene_path)
    if stations_path is not None:
        scene = replace(scene, stations=config.load_stations(stations_path))
    motion = load_motion(resolve_motion(motion_arg))
    res = occlusion_study(scene, motion, seconds, seed=seed, ideal=ideal)
    if not quiet:
        print(format_table(res))
    written = []
    if json_path:
        write_json(json_path, res.summary())
        written.append(str(json_path))
    if plot_path:
        plot_timeline(res, plot_path)
        written.append(str(plot_path))
    if rrd_path or usd_path:
        from visualisation.animation import write_outputs
        written += write_outputs(occlusion_animation(res, scene, motion), rrd_path, usd_path)
    if written and not quiet:
        print("written: " + ", ".join(written))
    return res


if __name__ == "__main__":
    run_occlusion(sys.argv[1], sys.argv[2])
