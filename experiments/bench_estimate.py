"""`lhtwin bench estimate [--json FILE]`: the estimator at body scale and on a real headset.

In one process, CPU time (time.process_time), estimation only (decode excluded):
- gait: the 20 s two-station gait (`simulate scenes/humanoid_2stations.toml --motion
  gait_in_place --seconds 20`, then the firmware's decoder), estimated as `lhtwin estimate`
  does (estimator.nodes.estimate_nodes, LM, batched, warm starts on the stream);
- hmd: the real HTC headset stream of ../shared/data/libsurvive-lh1, imported as `lhtwin
  import-libsurvive` does (the firmware decoder's angles, libsurvive's station poses, the
  decoded OOTX calibration), the same way;
- nelder_mead_us_per_pose: the paper's Nelder-Mead (one estimate() per measurement, warm
  started as estimate_nodes(solver="nelder-mead") does) on every NM_EVERY-th gait cycle of
  each node, in the same run; speedup_vs_nelder_mead = that / gait us_per_pose;
- track_us_per_angle: `lhtwin track`'s per-sweep filter (estimator.track.track_angles) on
  the headset's first TRACK_SECONDS of angles (the least of TRACK_RUNS runs).
realtime_factor = seconds of data / CPU seconds of estimation; us_per_pose and it from the
least of LM_RUNS runs of the same estimate (us_per_pose_first_run: the first run's).
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from estimator import lm
from estimator.nodes import estimate_nodes, stations_with_ootx
from estimator.sweep_filter import compile_kernels
from estimator.track import track_angles
from experiments.common import capture_and_decode
from experiments.multinode import with_motion
from lighthouse import config
from lighthouse.formats import read_angles
from lighthouse.libsurvive import import_recording
from lighthouse.pipeline import NodeMeasurements, group_measurements

ROOT = Path(__file__).resolve().parents[1]
GAIT_SCENE = ROOT / "scenes" / "humanoid_2stations.toml"
REAL_DIR = ROOT.parent / "shared" / "data" / "libsurvive-lh1"
NM_EVERY = 40
TRACK_SECONDS = 3.0
TRACK_RUNS = 3
# the estimate's CPU time: the least of LM_RUNS runs (another job's burst on a shared machine
# can add half to one run); the first run is reported beside it (us_per_pose_first_run)
LM_RUNS = 3
HMD_DEVICE = "HMD"


def headset(out_dir, data_dir=REAL_DIR):
    """(rig, stations, {node: NodeMeasurements}, seconds, angle table) of the real headset,
    through the project's one converter (lighthouse.libsurvive.import_recording: the firmware decoder's
    angles, the recording's station poses and the decoded OOTX), read back as `lhtwin
    estimate` reads the imported files.  Raises InputError (recording missing or bad)."""

    files = import_recording(Path(data_dir) / "hmd.rec.gz", out_dir, devices=[HMD_DEVICE])
    paths = files[HMD_DEVICE]
    meta = config.read_document(paths["meta"])
    rig = config.parse_rig(meta["rig"], paths["meta"])
    stations = config.parse_stations({"stations": meta["stations"]}, paths["meta"])
    stations, _ = stations_with_ootx(stations, {int(k): v for k, v in meta["ootx"].items()})
    table = read_angles(paths["angles"])
    seconds = float(table.t_s.max() - table.t_s.min())
    return rig, stations, group_measurements(table, rig, stations), seconds, table


def _cpu(f):
    t = time.process_time()
    r = f()
    return r, time.process_time() - t


def _nm_baseline(groups, rig, stations, noise):
    """Nelder-Mead us per pose on every NM_EVERY-th measurement of each node."""

    sub = {k: NodeMeasurements(g.node, g.cycle[::NM_EVERY], g.t_s[::NM_EVERY],
                               g.angles[::NM_EVERY]) for k, g in groups.items()}
    poses, t = _cpu(lambda: estimate_nodes(sub, rig, stations, solver="nelder-mead",
                                           angle_noise_sigma_rad=noise))
    return t / max(len(poses), 1) * 1e6, len(poses)


def _run(groups, rig, stations, seconds, noise):
    """The compiled LM (estimator/lm_core.c) and, in the same run, the numpy reference
    (us_per_pose_numpy, numpy_ok_fraction, max_position_difference_m over poses ok in both).
    The C library is loaded before the clock starts (a start-up cost, ~1 ms, measured by the
    command line's time, not here)."""

    def run(backend):
        old, lm.BATCH_BACKEND = lm.BATCH_BACKEND, backend
        try:
            return _cpu(lambda: estimate_nodes(groups, rig, stations,
                                               angle_noise_sigma_rad=noise))
        finally:
            lm.BATCH_BACKEND = old

    if lm.compiled_available():
        lm.warm_up()
    runs = [run("compiled") for _ in range(LM_RUNS)]
    poses, t = runs[0][0], min(r[1] for r in runs)
    ref, t_ref = run("numpy")
    n = len(poses)
    both = (poses.status == "ok") & (ref.status == "ok")
    dp = np.linalg.norm(poses.position[both] - ref.position[both], axis=1)
    return poses, {"poses": int(n), "ok_fraction": float((poses.status == "ok").mean()),
                   "us_per_pose": t / n * 1e6, "realtime_factor": seconds / t,
                   "us_per_pose_first_run": runs[0][1] / n * 1e6,
                   "runs": LM_RUNS,
                   "cpu_s": t, "seconds": seconds,
                   "backend": "compiled" if lm.compiled_available() else "numpy",
                   "us_per_pose_numpy": t_ref / n * 1e6,
                   "numpy_ok_fraction": float((ref.status == "ok").mean()),
                   "same_status_fraction": float((poses.status == ref.status).mean()),
                   "max_position_difference_m": float(dp.max()) if dp.size else None}


def _track_us_per_angle(rig, stations, table) -> float | None:
    """`lhtwin track`'s CPU time per angle (estimator.track.track_angles, the compiled
    per-sweep filter, its kernels loaded first) on the headset's first TRACK_SECONDS, the
    least of TRACK_RUNS runs."""
    from dataclasses import replace

    sel = table.t_s < table.t_s.min() + TRACK_SECONDS
    part = replace(table, **{f: getattr(table, f)[sel] for f in
                             ("cycle", "t_s", "station", "rotor", "photodiode", "angle")})
    compile_kernels()
    # the least of TRACK_RUNS runs: one run is ~25 ms, which another job's burst can double
    dt = min(_cpu(lambda: track_angles(part, rig, stations))[1] for _ in range(TRACK_RUNS))
    return dt / max(int(sel.sum()), 1) * 1e6


def bench_estimate(seconds: float = 20.0, seed: int = 0, data_dir=REAL_DIR) -> dict:
    scene = with_motion(config.load_scene(GAIT_SCENE),
                        GAIT_SCENE.parent / "motions" / "gait_in_place.toml")
    with tempfile.TemporaryDirectory() as d:
        cap, dec, _, _, _ = capture_and_decode(scene, seconds, seed, d, "gait")
    g_stations, _ = stations_with_ootx(cap.stations, dec.ootx)
    g_groups = group_measurements(dec.angles, cap.rig, g_stations)
    noise = scene.noise.sweep_angle_sigma_rad
    _, gait = _run(g_groups, cap.rig, g_stations, seconds, noise)
    nm_us, nm_n = _nm_baseline(g_groups, cap.rig, g_stations, noise)

    with tempfile.TemporaryDirectory() as d:
        h_rig, h_stations, h_groups, h_seconds, h_table = headset(d, data_dir)
    _, hmd = _run(h_groups, h_rig, h_stations, h_seconds, None)
    track = _track_us_per_angle(h_rig, h_stations, h_table)
    return {"gait": gait, "hmd": hmd, "track_us_per_angle": track,
            "nelder_mead_us_per_pose": nm_us, "nelder_mead_poses": nm_n,
            "speedup_vs_nelder_mead": nm_us / gait["us_per_pose"]}


def format_bench(r: dict) -> str:
    lines = []
    for k in ("gait", "hmd"):
        v = r[k]
        lines.append(f"{k:5s} {v['poses']:5d} poses, ok {v['ok_fraction'] * 100:.1f}%, "
                     f"{v['us_per_pose']:.0f} us/pose, {v['realtime_factor']:.1f}x real time "
                     f"({v['cpu_s']:.3f} s CPU for {v['seconds']:.1f} s, least of "
                     f"{v['runs']} runs, first {v['us_per_pose_first_run']:.0f} us/pose; "
                     f"{v['backend']}; numpy {v['us_per_pose_numpy']:.0f} us/pose)")
    tr = r["track_us_per_angle"]
    lines.append(f"filter {tr:.0f} us/angle" if tr is not None else "filter: not available")
    lines.append(f"Nelder-Mead {r['nelder_mead_us_per_pose']:.0f} us/pose on "
                 f"{r['nelder_mead_poses']} gait poses: LM "
                 f"{r['speedup_vs_nelder_mead']:.0f}x faster")
    return "\n".join(lines)
