"""The stages between files: capture -> angles (C decoder), angles -> per-node measurements.

Each function is arrays in, arrays out; the command line (lhtwin/cli.py) and the experiments
call the same ones, so a test of a stage is a test of what users run.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import firmware as fw
from . import limits
from .config import Rig, Station
from .errors import InputError
from .formats import AngleTable, PoseTable
from .geometry import pose_in_frame
from .rotations import quat_to_matrix, skew

if TYPE_CHECKING:   # decode_capture's argument; a module `lhtwin estimate` does without
    from .capture import Capture


@dataclass
class Decoded:
    angles: AngleTable
    frames: int
    stats: dict
    ootx: dict


def unwrap_ticks(ticks: np.ndarray, t0: int, bits: int) -> np.ndarray:
    """Wrapping counter values (in stream order) -> ticks since t0, continuous."""
    ticks = np.asarray(ticks, dtype=np.int64)
    mod = 1 << bits
    if ticks.size == 0:
        return ticks
    steps = np.diff(ticks, prepend=t0) % mod
    steps = np.where(steps >= mod // 2, steps - mod, steps)  # small backwards steps stay small
    return np.cumsum(steps)


def frames_to_angles(frames: "fw.Frames", rig: Rig, stations: list[Station], *, tick_hz: int,
                     counter_bits: int, t0_ticks: int) -> AngleTable:
    """Decoder frames -> one row per present angle, named by the rig and the station file."""
    by_channel = rig.by_channel()
    station_names = {s.index: s.name for s in stations}
    n, n_ch, n_st, _ = frames.valid.shape
    # Every angle's time: unwrap the frames' reference ticks in order, then offset each hit.
    ref = unwrap_ticks(frames.t_ref, t0_ticks, counter_bits)
    mod = 1 << counter_bits
    rel = (frames.t_hit.astype(np.int64) - frames.t_ref.astype(np.int64)[:, None, None, None]) % mod
    rel = np.where(rel >= mod // 2, rel - mod, rel)
    t = (ref[:, None, None, None] + rel) / tick_hz
    f, c, s, a = np.nonzero(frames.valid)
    keep = np.array([ch in by_channel and st in station_names for ch, st in zip(c, s)], dtype=bool)
    f, c, s, a = f[keep], c[keep], s[keep], a[keep]
    pd_names = np.array([f"{by_channel[ch][0].name}/{by_channel[ch][0].photodiodes[by_channel[ch][1]].name}"
                         for ch in c], dtype=object)
    return AngleTable(frames.cycle[f].astype(np.int64), t[f, c, s, a],
                      np.array([station_names[x] for x in s], dtype=object), a.astype(int),
                      pd_names, frames.angle[f, c, s, a].astype(float))


def decode_capture(cap: Capture, progress=None) -> Decoded:
    """Run the firmware's decoder (through the binding) over a capture's pulse records."""
    stations = cap.stations
    n_stations = max(1, 1 + max(s.index for s in stations))
    if n_stations > limits.MAX_STATIONS:
        raise InputError(cap.path, "META.stations.index", f"flash position {n_stations - 1}: "
                         f"the decoder separates {limits.MAX_STATIONS} stations (0..."
                         f"{limits.MAX_STATIONS - 1}, LH_MAX_STATIONS)")
    dec = fw.Decoder(tick_hz=cap.tick_hz, counter_bits=cap.counter_bits,
                     n_channels=max(cap.rig.n_channels, 1), n_stations=n_stations)
    parts = []
    chunk = 20000
    for i in range(0, len(cap.pulses), chunk):
        parts.append(dec.feed(cap.pulses[i:i + chunk]))
        if progress is not None:
            progress(min(chunk, len(cap.pulses) - i))
    parts.append(dec.flush())
    frames = parts[0]
    for more in parts[1:]:
        frames = frames + more
    t0 = cap.meta.get("t0_ticks")
    if t0 is None:  # a live recording: time from its first pulse
        t0 = int(cap.pulses["rise"][0]) if len(cap.pulses) else 0
    angles = frames_to_angles(frames, cap.rig, stations, tick_hz=cap.tick_hz,
                              counter_bits=cap.counter_bits, t0_ticks=int(t0))
    return Decoded(angles, len(frames.cycle), dec.stats, dec.ootx)


def angles_meta(cap, dec, capture_path) -> dict:
    """The angles' .meta.json sidecar, as `lhtwin decode` writes it: rig, stations, the
    capture it came from, the angle noise and the decoded OOTX per station index."""
    return {"rig": cap.meta["rig"], "stations": cap.meta["stations"], "capture": str(capture_path),
            "angle_noise_sigma_rad": cap.meta.get("angle_noise_sigma_rad"),
            "ootx": {str(k): {f: v for f, v in o.items() if f != "payload"}
                     for k, o in dec.ootx.items() if o}}


@dataclass
class NodeMeasurements:
    """All measurements of one node: angles (m, n_pd, n_st, 2) with NaN where missing."""

    node: str
    cycle: np.ndarray
    t_s: np.ndarray        # (m,) the cycle's mean angle time
    angles: np.ndarray
    angle_t: np.ndarray | None = None   # (m, n_pd, n_st, 2) each angle's own time, NaN = missing


def group_measurements(table: AngleTable, rig: Rig, stations: list[Station],
                       source: str = "angles") -> dict[str, NodeMeasurements]:
    """Angle rows -> per node and cycle the paper's measurement matrix M (NaN = missing)."""
    st_col = {s.name: i for i, s in enumerate(stations)}
    pd_index = {f"{n.name}/{p.name}": (n.name, i) for n in rig.nodes for i, p in enumerate(n.photodiodes)}
    unknown_st = sorted(set(table.station) - set(st_col))
    if unknown_st:
        raise InputError(source, "station", f"unknown station(s) {unknown_st}; "
                         f"the station file has {sorted(st_col)}")
    unknown_pd = sorted(set(table.photodiode) - set(pd_index))
    if unknown_pd:
        raise InputError(source, "photodiode", f"unknown photodiode(s) {unknown_pd[:5]}; "
                         "the rig names them <node>/<photodiode>")
    out = {}
    node_of = np.array([pd_index[p][0] for p in table.photodiode], dtype=object)
    pd_of = np.array([pd_index[p][1] for p in table.photodiode], dtype=int)
    st_of = np.array([st_col[s] for s in table.station], dtype=int)
    for node in rig.nodes:
        rows = np.nonzero(node_of == node.name)[0]
        cycles, inv = np.unique(table.cycle[rows], return_inverse=True)
        m = np.full((len(cycles), len(node.photodiodes), len(stations), 2), np.nan)
        m[inv, pd_of[rows], st_of[rows], table.rotor[rows]] = table.angle[rows]
        ta = np.full(m.shape, np.nan)
        ta[inv, pd_of[rows], st_of[rows], table.rotor[rows]] = table.t_s[rows]
        t = np.zeros(len(cycles))
        np.add.at(t, inv, table.t_s[rows])
        t /= np.maximum(np.bincount(inv, minlength=len(cycles)), 1)
        out[node.name] = NodeMeasurements(node.name, cycles, t, m, ta)
    return out


def poses_in_frame(poses, rig: Rig, frame: str, source="--frame"):
    """A pose table of node frames -> the same poses of each node's body frame `frame`
    (config.Node.frames, e.g. an imported headset's "head"), covariance carried along
    ([x, y, z, rx, ry, rz], world-frame rotation vector: the frame's origin moves with the
    rotation by -[R t]x).  Raises InputError when a node has no such frame."""
    from dataclasses import replace

    out = replace(poses, position=poses.position.copy(), quat_wxyz=poses.quat_wxyz.copy(),
                  cov=None if poses.cov is None else poses.cov.copy())
    for node in sorted(set(poses.node)):
        nd = rig.node(node)
        if frame not in nd.frames:
            raise InputError(source, "frame", f"node {node!r} has no frame {frame!r} "
                             f"(it has: {sorted(nd.frames) or 'none'})")
        rows = np.nonzero((poses.node == node) & (poses.status == "ok"))[0]
        if not len(rows):
            continue
        p, q = pose_in_frame(poses.position[rows], poses.quat_wxyz[rows], nd.frames[frame])
        out.position[rows], out.quat_wxyz[rows] = p, q
        if out.cov is not None:
            lever = quat_to_matrix(poses.quat_wxyz[rows]) @ np.asarray(nd.frames[frame]["position"],
                                                                        float)
            j = np.tile(np.eye(6), (len(rows), 1, 1))
            j[:, :3, 3:] = -skew(lever)
            out.cov[rows] = j @ poses.cov[rows] @ j.transpose(0, 2, 1)
    assert isinstance(out, PoseTable)
    return out
