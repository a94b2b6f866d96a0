"""`lhtwin bench estimate [--json FILE]`: the estimator at body scale and on a real headset.

In one process, CPU time (time.process_time), estimation only (decode excluded):
- gait: the 20 s two-station gait (`simulate scenes/humanoid_2stations.toml --motion
  gait_in_place --seconds 20`, then the firmware's decoder), estimated as `lhtwin estimate`
  does (estimator.nodes.estimate_nodes, LM, batched, warm starts on the stream);
- hmd: the real HTC headset stream of ../shared/data/libsurvive-lh1 (libsurvive's angles,
  the stations at libsurvive's solved poses with their OOTX calibration), the same way;
- nelder_mead_us_per_pose: the paper's Nelder-Mead (one estimate() per measurement, warm
  started as estimate_nodes(solver="nelder-mead") does) on every NM_EVERY-th gait cycle of
  each node, in the same run; speedup_vs_nelder_mead = that / gait us_per_pose;
- track_us_per_angle: the per-sweep filter (estimator.tracking.track_node) on the headset's
  first TRACK_SECONDS of angles.
realtime_factor = seconds of data / CPU seconds of estimation.
"""
from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from lighthouse import config
from lighthouse.pipeline import NodeMeasurements

ROOT = Path(__file__).resolve().parents[1]
GAIT_SCENE = ROOT / "scenes" / "humanoid_2stations.toml"
REAL_DIR = ROOT.parent / "shared" / "data" / "libsurvive-lh1"
NM_EVERY = 40
TRACK_SECONDS = 3.0
# libsurvive's solved station poses, as declared for the consistency test: its own
# reprojection on this capture leaves ~0.2 mrad (docs/experiments.md, sign check), i.e. about
# 0.01 deg of orientation and 1 mm at 2-3 m; declared with margin.
HMD_STATION_POSITION_SIGMA_M = 0.002
HMD_STATION_ORIENTATION_SIGMA_DEG = 0.02
HMD_CYCLE_HZ = 30.0      # two stations, 4 sweeps of 1/120 s each: one pose per 1/30 s


def headset(data_dir=REAL_DIR):
    """(rig, stations, {"hmd": NodeMeasurements}, seconds, angle rows) of the real headset.

    A local reader of the recording (A lines: libsurvive's angles) until the libsurvive
    import (lighthouse.libsurvive) lands on main: stations from lighthouses.json in the
    estimator's frame (experiments.calibration.LIBSURVIVE_TO_STATION), photodiodes from the
    recording's CONFIG, cycles of 1/HMD_CYCLE_HZ."""
    import gzip

    from scipy.spatial.transform import Rotation

    from lighthouse.config import Node, Photodiode, Rig, Station
    from lighthouse.geometry import Calibration, StationPose
    from lighthouse.errors import InputError
    from .calibration import LIBSURVIVE_TO_STATION

    data_dir = Path(data_dir)
    rec = data_dir / "hmd.rec.gz"
    if not rec.is_file():
        raise InputError(rec, None, "file not found (the real headset recording)")
    cfg, rows = None, []
    with gzip.open(rec, "rt") as f:
        for line in f:
            parts = line.split()
            if len(parts) > 2 and parts[2] == "CONFIG" and parts[1] == "HMD":
                cfg = json.loads(line.split(None, 3)[3])
            elif len(parts) > 8 and parts[2] == "A" and parts[1] == "HMD":
                rows.append((float(parts[0]), int(parts[3]), int(parts[4]) & 1,
                             float(parts[7]), int(parts[8])))
    a = np.array(rows)
    lc = cfg["lighthouse_config"]
    pts, nrm = np.array(lc["modelPoints"], float), np.array(lc["modelNormals"], float)
    node = Node("hmd", [Photodiode(f"p{i}", i, pts[i], nrm[i] / np.linalg.norm(nrm[i]))
                        for i in range(len(pts))], prior_cone_deg=180.0)
    lh = json.loads((data_dir / "lighthouses.json").read_text())
    m = np.array(LIBSURVIVE_TO_STATION)
    stations = []
    for k in (0, 1):
        d = lh[f"lighthouse{k}"]
        pose = np.array(d["pose"], float)
        r = Rotation.from_quat(pose[[4, 5, 6, 3]]).as_matrix() @ m.T
        cal = Calibration(*(np.array(d[n], float) for n in
                            ("fcalphase", "fcaltilt", "fcalcurve", "fcalgibpha", "fcalgibmag")))
        stations.append(Station(f"L{k}", k, StationPose(pose[:3], Rotation.from_matrix(r)), cal,
                                position_sigma_m=HMD_STATION_POSITION_SIGMA_M,
                                orientation_sigma_deg=HMD_STATION_ORIENTATION_SIGMA_DEG))
    t = a[:, 0] - a[0, 0]
    cyc = np.floor(t * HMD_CYCLE_HZ).astype(int)
    ucyc, ci = np.unique(cyc, return_inverse=True)
    ang = np.full((len(ucyc), len(pts), 2, 2), np.nan)
    ang[ci, a[:, 1].astype(int), a[:, 4].astype(int), a[:, 2].astype(int)] = a[:, 3]
    tc = np.bincount(ci, weights=t) / np.bincount(ci)
    seconds = float(t[-1] - t[0])
    table = {"cycle": cyc, "t_s": t, "station": np.where(a[:, 4] > 0, "L1", "L0"),
             "rotor": a[:, 2].astype(int), "pd": a[:, 1].astype(int), "angle": a[:, 3]}
    return Rig([node], str(rec)), stations, {"hmd": NodeMeasurements("hmd", ucyc, tc, ang)}, \
        seconds, table


def write_headset_angles(out_dir, data_dir=REAL_DIR) -> Path:
    """The headset's angles as an open-format angles file with its .meta.json sidecar (rig,
    stations), so that `lhtwin estimate` can be run on it from the command line."""
    from lighthouse.formats import AngleTable, write_angles

    rig, stations, _, _, tb = headset(data_dir)
    out = Path(out_dir) / "hmd.angles.csv"
    write_angles(out, AngleTable(tb["cycle"].astype(np.int64), tb["t_s"],
                                 tb["station"].astype(object), tb["rotor"],
                                 np.array([f"hmd/p{i}" for i in tb["pd"]], dtype=object),
                                 tb["angle"]))
    doc = {"rig": rig.to_dict(), **config.stations_to_dict(stations)}
    out.with_name("hmd.angles.meta.json").write_text(json.dumps(doc, indent=1))
    return out


def _cpu(f):
    t = time.process_time()
    r = f()
    return r, time.process_time() - t


def _nm_baseline(groups, rig, stations, noise):
    """Nelder-Mead us per pose on every NM_EVERY-th measurement of each node."""
    from estimator.nodes import estimate_nodes

    sub = {k: NodeMeasurements(g.node, g.cycle[::NM_EVERY], g.t_s[::NM_EVERY],
                               g.angles[::NM_EVERY]) for k, g in groups.items()}
    poses, t = _cpu(lambda: estimate_nodes(sub, rig, stations, solver="nelder-mead",
                                           angle_noise_sigma_rad=noise))
    return t / max(len(poses), 1) * 1e6, len(poses)


def _run(groups, rig, stations, seconds, noise):
    from estimator.nodes import estimate_nodes

    poses, t = _cpu(lambda: estimate_nodes(groups, rig, stations,
                                           angle_noise_sigma_rad=noise))
    n = len(poses)
    return poses, {"poses": int(n), "ok_fraction": float((poses.status == "ok").mean()),
                   "us_per_pose": t / n * 1e6, "realtime_factor": seconds / t,
                   "cpu_s": t, "seconds": seconds}


def _track_us_per_angle(rig, stations, groups) -> float | None:
    """The per-sweep filter's CPU time per angle on the headset's first TRACK_SECONDS."""
    try:
        from estimator import tracking
    except ImportError:
        return None
    from estimator.model import MeasurementModel

    g = groups["hmd"]
    model = MeasurementModel(rig.node("hmd"), stations)
    sel = g.t_s < g.t_s[0] + TRACK_SECONDS
    idx = np.argwhere(~np.isnan(g.angles[sel]))                 # (k, 4): cycle, pd, st, rotor
    c = idx[:, 0]
    t = g.t_s[sel][c] + (idx[:, 2] * 2 + idx[:, 3]) / (4 * HMD_CYCLE_HZ)   # sweep order
    stream = tracking.AngleStream("hmd", t, g.cycle[sel][c], idx[:, 1], idx[:, 2], idx[:, 3],
                                  g.angles[sel][tuple(idx.T)])
    _, dt = _cpu(lambda: tracking.track_node(model, stream, g.t_s[sel]))
    return dt / max(len(stream), 1) * 1e6


def bench_estimate(seconds: float = 20.0, seed: int = 0, data_dir=REAL_DIR) -> dict:
    from experiments.common import capture_and_decode
    from experiments.multinode import with_motion
    from estimator.nodes import stations_with_ootx
    from lighthouse.pipeline import group_measurements

    scene = with_motion(config.load_scene(GAIT_SCENE),
                        GAIT_SCENE.parent / "motions" / "gait_in_place.toml")
    with tempfile.TemporaryDirectory() as d:
        cap, dec, _, _, _ = capture_and_decode(scene, seconds, seed, d, "gait")
    g_stations, _ = stations_with_ootx(cap.stations, dec.ootx)
    g_groups = group_measurements(dec.angles, cap.rig, g_stations)
    noise = scene.noise.sweep_angle_sigma_rad
    _, gait = _run(g_groups, cap.rig, g_stations, seconds, noise)
    nm_us, nm_n = _nm_baseline(g_groups, cap.rig, g_stations, noise)

    h_rig, h_stations, h_groups, h_seconds, _ = headset(data_dir)
    _, hmd = _run(h_groups, h_rig, h_stations, h_seconds, None)
    track = _track_us_per_angle(h_rig, h_stations, h_groups)
    return {"gait": gait, "hmd": hmd, "track_us_per_angle": track,
            "nelder_mead_us_per_pose": nm_us, "nelder_mead_poses": nm_n,
            "speedup_vs_nelder_mead": nm_us / gait["us_per_pose"]}


def format_bench(r: dict) -> str:
    lines = []
    for k in ("gait", "hmd"):
        v = r[k]
        lines.append(f"{k:5s} {v['poses']:5d} poses, ok {v['ok_fraction'] * 100:.1f}%, "
                     f"{v['us_per_pose']:.0f} us/pose, {v['realtime_factor']:.1f}x real time "
                     f"({v['cpu_s']:.3f} s CPU for {v['seconds']:.1f} s)")
    tr = r["track_us_per_angle"]
    lines.append(f"filter {tr:.0f} us/angle" if tr is not None else "filter: not available")
    lines.append(f"Nelder-Mead {r['nelder_mead_us_per_pose']:.0f} us/pose on "
                 f"{r['nelder_mead_poses']} gait poses: LM "
                 f"{r['speedup_vs_nelder_mead']:.0f}x faster")
    return "\n".join(lines)
