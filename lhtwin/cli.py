"""lhtwin: the command line of the Lighthouse V1 digital twin.

Every subcommand is a thin layer over a library function; bad input ends in one line naming
the file and what is wrong, and exit status 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lighthouse.errors import InputError
from lighthouse.formats import sidecar

DEFAULT_SCENE = Path(__file__).resolve().parent.parent / "scenes" / "jig.toml"


def _progress(total, desc, unit="it"):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, disable=None, leave=False, file=sys.stderr)


def _outfile(path) -> Path:
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(path, None, f"cannot create the output folder: {e}") from None
    return path


# ---------------------------------------------------------------- simulate
def cmd_simulate(a) -> int:
    from lighthouse import config
    import twin
    from twin.run import write_run

    scene = config.load_scene(a.scene)
    pose = a.pose
    if scene.jig is not None and pose is None:
        pose = next(iter(scene.jig.poses))
    if pose is not None and (scene.jig is None or pose not in scene.jig.poses):
        known = sorted(scene.jig.poses) if scene.jig else []
        raise InputError(a.scene, "jig.poses", f"no jig pose {pose!r} (known: {known})")
    out = _outfile(a.output)
    motion = None
    if getattr(a, "motion", None):
        from twin.motion import load_motion, resolve_motion
        motion = load_motion(resolve_motion(a.motion))
    sim = twin.simulate(scene, a.seconds, seed=a.seed, ideal=a.ideal, jig_pose=pose,
                        motion=motion)
    files = write_run(sim, scene, out, seed=a.seed, ideal=a.ideal, jig_pose=pose,
                      motion=getattr(a, "motion", None))
    print(f"{out}: {len(sim.pulses)} pulse records, {files.n_bytes} bytes, {a.seconds:g} s "
          f"({'ideal' if a.ideal else 'with noise and errors'}); truth in "
          f"{files.truth.name}, {files.pulses.name}")
    from visualisation.animation import animation_from_sim
    _write_viz(a, lambda: animation_from_sim(sim, scene, motion))
    return 0


def _write_viz(a, make_animation) -> None:
    """--rrd / --usd: build the Animation only when one is asked for."""
    rrd, usd = getattr(a, "rrd", None), getattr(a, "usd", None)
    if not (rrd or usd):
        return
    from visualisation.animation import write_outputs
    written = write_outputs(make_animation(), rrd and _outfile(rrd), usd and _outfile(usd))
    print("viewer files: " + ", ".join(written))


# ---------------------------------------------------------------- occlusion
def cmd_occlusion(a) -> int:
    from experiments.occlusion import run_occlusion

    run_occlusion(a.scene, a.motion, seconds=a.seconds, seed=a.seed, ideal=a.ideal,
                  json_path=a.json and _outfile(a.json), plot_path=a.plot and _outfile(a.plot),
                  rrd_path=a.rrd and _outfile(a.rrd), usd_path=a.usd and _outfile(a.usd),
                  stations_path=a.stations)
    return 0


# ---------------------------------------------------------------- decode
def cmd_decode(a) -> int:
    from lighthouse.capture import read_capture
    from lighthouse.formats import write_angles, write_json
    from lighthouse.libsurvive import is_recording
    from lighthouse.pipeline import decode_capture

    if is_recording(a.capture):
        return _decode_recording(a)
    if a.device:
        raise InputError(a.capture, "--device", "only a libsurvive recording has devices")
    cap = read_capture(a.capture)
    with _progress(len(cap.pulses), "decode", "pulse") as bar:
        dec = decode_capture(cap, progress=bar.update)
    out = _outfile(a.output)
    write_angles(out, dec.angles)
    write_json(sidecar(out, ".meta.json"), {
        "rig": cap.meta["rig"], "stations": cap.meta["stations"], "capture": str(a.capture),
        "angle_noise_sigma_rad": cap.meta.get("angle_noise_sigma_rad"),
        # the decoded OOTX per station index: lhtwin estimate takes the calibration from it
        "ootx": {str(k): {f: v for f, v in o.items() if f != "payload"}
                 for k, o in dec.ootx.items() if o}})
    s = dec.stats
    dropped = {k: v for k, v in s.items() if v and k not in ("pulses_in", "angles_out",
                                                             "frames_out", "sync_copies",
                                                             "flashes", "locks", "ootx_frames_ok")}
    print(f"{out}: {len(dec.angles)} angles in {dec.frames} frames from {s.get('pulses_in', 0)} "
          f"pulses; not turned into angles: {dropped or 'none'}")
    names = {st.index: st.name for st in cap.stations}
    for k, o in sorted(dec.ootx.items()):
        who = f"station {names.get(k, k)}"
        if not o:
            print(f"{who}: no OOTX frame decoded (a frame takes ~3.5 s of flashes)")
            continue
        cal = ", ".join(f"{f} [{o[f][0]:+.6f}, {o[f][1]:+.6f}]"
                        for f in ("phase", "tilt", "curve", "gibphase", "gibmag"))
        print(f"{who}: OOTX id {o['id_hex']}, {cal}")
    rs = cap.reader_stats
    lost = {k: v for k, v in rs.items() if v and k != "frames_ok"}
    if lost:
        print(f"{a.capture}: wire: {lost}")
    if cap.truncated_bytes:
        print(f"error: {a.capture}: truncated: the last {cap.truncated_bytes} bytes are an "
              "incomplete frame (every complete frame was decoded)", file=sys.stderr)
        return 0 if a.allow_truncated else 3
    return 0


def _decode_recording(a) -> int:
    """lhtwin decode REC --device NAME: one device of a libsurvive recording."""
    from lighthouse.formats import write_angles, write_json
    from lighthouse.libsurvive import angles_meta, decode_device, read_recordings

    recs = read_recordings(a.capture, [a.device] if a.device else None)
    if len(recs) > 1 and not a.device:
        raise InputError(a.capture, "--device", f"devices with pulses: {sorted(recs)}: name one")
    rec = next(iter(recs.values()))
    d = decode_device(rec, a.stations_json)
    out = _outfile(a.output)
    write_angles(out, d.angles)
    write_json(sidecar(out, ".meta.json"), angles_meta(d, a.capture))
    st = ", ".join(f"{k}: pose {v['pose'] or 'missing'}" for k, v in d.station_info.items())
    print(f"{out}: {len(d.angles)} angles of {rec.device} from {len(rec.pulses)} pulses; "
          f"stations {st}")
    if d.note:
        print(f"warning: {d.note}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------- import-libsurvive
def cmd_import_libsurvive(a) -> int:
    from lighthouse.libsurvive import import_recording

    res = import_recording(a.recording, _outfile(Path(a.output) / "x").parent,
                           devices=a.device or None, stations_json=a.stations)
    for dev, r in res.items():
        if "skipped" in r:
            print(f"{dev}: skipped: {r['skipped']}")
            continue
        st = ", ".join(f"{k} ({v['id'] or 'no OOTX'}): pose {v['pose'] or 'missing'}, "
                       f"calibration {v['calibration']}" for k, v in r["station_sources"].items())
        print(f"{dev}: {r['n_angles']} angles from {r['n_pulses']} pulses -> {r['angles']}; "
              f"stations {st}; libsurvive poses {r['n_truth']} -> {r['truth'] or 'none'}")
        for n in r["notes"]:
            print(f"{dev}: note: {n}")
    return 0


# ---------------------------------------------------------------- estimate
def load_rig_and_stations(angles_path, rig_path, stations_path):
    from lighthouse import config

    meta_path = sidecar(Path(angles_path), ".meta.json")
    meta = None
    if rig_path is None or stations_path is None:
        if not meta_path.is_file():
            raise InputError(angles_path, None, f"no rig and stations: give --rig and --stations "
                             f"or keep {meta_path.name} beside it")
        meta = config.read_document(meta_path)
    rig = config.load_rig(rig_path) if rig_path else config.parse_rig(meta["rig"], meta_path)
    if stations_path is None and not meta.get("stations"):
        raise InputError(meta_path, "stations", meta.get("stations_note") or
                         "missing: give --stations")
    stations = (config.load_stations(stations_path) if stations_path
                else config.parse_stations({"stations": meta["stations"]}, meta_path))
    return rig, stations


def cmd_estimate(a) -> int:
    from lighthouse.formats import read_angles, write_poses
    from lighthouse.pipeline import group_measurements
    from estimator.nodes import (describe_calibration, estimate_nodes, node_prior,
                                 station_identity, stations_with_ootx)
    from lighthouse.config import read_document
    from evaluation.score import write_poses_meta

    table = read_angles(a.angles)
    rig, stations = load_rig_and_stations(a.angles, a.rig, a.stations)
    meta_path = sidecar(Path(a.angles), ".meta.json")
    meta = read_document(meta_path) if meta_path.is_file() else {}
    # calibration: the decoded OOTX (decode's sidecar) where present, else the station file's
    ootx = {int(k): v for k, v in (meta.get("ootx") or {}).items()}
    # the index each station's angles were decoded at (the decoder named them), and what the
    # decoded OOTX ids say about the station file
    decoded_index = {d["name"]: int(d["index"]) for d in (meta.get("stations") or [])
                     if isinstance(d, dict) and "name" in d and "index" in d}
    conflicts, notes = station_identity(stations, ootx, decoded_index)
    stations, cal_used = stations_with_ootx(stations, ootx, decoded_index)
    groups = group_measurements(table, rig, stations, source=a.angles)
    total = sum(len(g.cycle) for g in groups.values())
    with _progress(total, f"estimate ({a.solver})", "pose") as bar:
        poses = estimate_nodes(groups, rig, stations, solver=a.solver, sigma_deg=a.sigma_deg,
                               calibrated=not a.no_calibration, progress=bar.update,
                               prior_cone_deg=a.prior_cone_deg,
                               angle_noise_sigma_rad=meta.get("angle_noise_sigma_rad"),
                               station_conflicts=conflicts)
    if a.frame:
        from lighthouse.pipeline import poses_in_frame
        poses = poses_in_frame(poses, rig, a.frame)
    out = _outfile(a.output)
    write_poses(out, poses)
    import numpy as np
    write_poses_meta(out, rig=rig, stations=stations, angles_path=a.angles,
                     angle_noise_sigma_rad=meta.get("angle_noise_sigma_rad"),
                     likelihood_sigma_rad=float(np.radians(a.sigma_deg)), solver=a.solver,
                     calibrated=not a.no_calibration, calibration_source=cal_used,
                     prior={n.name: node_prior(n, a.prior_cone_deg).describe() for n in rig.nodes},
                     extra={"frame": a.frame or "node"})
    ok = int((poses.status == "ok").sum())
    print(f"{out}: {ok} of {len(poses)} poses determined ({a.solver}, sigma {a.sigma_deg} deg; "
          f"{describe_calibration(cal_used, not a.no_calibration)})")
    for n in notes:
        print(f"{out}: note: {n}")
    for name, st in conflicts.items():
        print(f"{out}: station {name}: {st.split(': ', 1)[1]}: none of its poses is ok")
    return 0


# ---------------------------------------------------------------- score
def cmd_score(a) -> int:
    from lighthouse.formats import read_poses, read_truth, write_json
    from evaluation.score import load_uncertainty, score
    from evaluation.report import format_score

    poses, truth = read_poses(a.poses), read_truth(a.truth)
    unc = load_uncertainty(a.poses, a.truth, rig_path=a.rig, stations_path=a.stations,
                           sigma_rad=a.sigma_rad, angles_path=a.angles)
    try:
        result = score(poses, truth, unc, max_gap_s=a.max_gap_s, register=a.register,
                       align=a.align, align_search_s=a.align_search_s,
                       marker_offset=_marker_offset(a.marker_offset))
    except InputError as e:
        raise InputError(a.truth, e.field, e.message) from None
    print(format_score(result))
    if a.json:
        write_json(_outfile(a.json), result)
    return 0


def _marker_offset(text):
    if text is None or text == "fit":
        return text
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3:
        raise InputError("--marker-offset", None, f"expected fit or X,Y,Z (m), got {text!r}")
    return v


# ---------------------------------------------------------------- paper
def cmd_paper(a) -> int:
    from experiments.paper import run_paper

    run_paper(a.scene, measurements=a.measurements, ideal=a.ideal, seed=a.seed, out_dir=a.out,
              solver=a.solver, noise_only=a.noise_only,
              calibrated=not a.no_calibration_correction, sigma_deg=a.sigma_deg)
    return 0


SOLVER_HELP = ("lm (default): Levenberg-Marquardt, ~100x faster one at a time and >1000x "
               "batched, same optimum; nelder-mead: the paper's baseline")


def cmd_calibration(a) -> int:
    from experiments.calibration import run_calibration

    run_calibration(a.scene, measurements=a.measurements, seed=a.seed, out_dir=a.out,
                    solver=a.solver, all_errors=a.all_errors, real_capture=a.real_capture)
    return 0


def cmd_clock(a) -> int:
    from experiments.clock import run_clock

    run_clock(a.scene, ppms=a.ppm, seconds=a.seconds, seed=a.seed, out_dir=a.out)
    return 0


def cmd_sigma_sweep(a) -> int:
    from experiments.sigma_sweep import run_sigma_sweep

    run_sigma_sweep(a.scene, measurements=a.measurements, seed=a.seed, out_dir=a.out)
    return 0


def cmd_efficiency(a) -> int:
    from experiments.efficiency import run_efficiency

    run_efficiency(a.scene, trials=a.trials, seed=a.seed, out_dir=a.out)
    return 0


# ---------------------------------------------------------------- bench
def cmd_bench(a) -> int:
    from experiments import bench

    result = bench.run(a.what, a)
    print(json.dumps(result, indent=2))
    if a.json:
        from lighthouse.formats import write_json
        write_json(_outfile(a.json), result)
    return 0


# ---------------------------------------------------------------- compare-libsurvive
def cmd_compare_libsurvive(a) -> int:
    from lighthouse.formats import write_json
    from lighthouse.libsurvive import format_comparison
    from evaluation.libsurvive import compare_recording, format_poses

    with _progress(None, "estimate", "pose") as bar:
        result = compare_recording(a.recording, a.device, poses=a.poses,
                                   stations_json=a.stations, progress=bar.update)
    per = result["devices"] if a.device == "all" else {a.device: result}
    for name, r in per.items():
        print(format_comparison(r))
        if "poses" in r:
            print(format_poses(name, r["poses"]))
    if a.json:
        write_json(_outfile(a.json), result)
    return 0


# ---------------------------------------------------------------- multinode / tracking
def cmd_multinode(a) -> int:
    from experiments.multinode import run_multinode

    res = run_multinode(a.scene, a.out, a.measurements, a.seed, a.solver, ideal=a.ideal,
                        quiet=False, rrd=a.rrd, usd=a.usd)
    if not a.no_figures:
        from visualisation.figures import multinode_figures
        for p in multinode_figures(res, a.out):
            print(f"written: {p}")
    print(f"written: {Path(a.out) / 'multinode.json'}")
    return 0


def cmd_tracking(a) -> int:
    from experiments.tracking import run_tracking

    for motion in a.motion:
        r = run_tracking(a.scene, motion, a.seconds, a.seed, a.out, noise=a.noise, quiet=False)
        print(f"written: {r.get('figure')}")
    return 0


# ---------------------------------------------------------------- record / stream
def cmd_record(a) -> int:
    from lighthouse import config
    from lighthouse.capture import make_meta
    from lighthouse.live import record, serial_chunks, udp_chunks
    from lighthouse import firmware as fw

    if a.scene:
        scene = config.load_scene(a.scene)
        rig, stations = scene.rig, scene.stations
    else:
        rig = config.load_rig(a.rig)
        stations = config.load_stations(a.stations)
    info = fw.board_info()
    meta = make_meta("serial:" + a.serial if a.serial else "udp:" + a.udp, rig, stations,
                     tick_hz=a.tick_hz or info["tick_hz"],
                     counter_bits=a.counter_bits or info["counter_bits"], t0_ticks=None)
    import time
    deadline = time.monotonic() + a.seconds if a.seconds else None
    stop = (lambda: time.monotonic() > deadline) if deadline else (lambda: False)
    baud = a.baud or fw.UART_BAUD
    chunks = (serial_chunks(a.serial, baud, stop) if a.serial else udp_chunks(a.udp, stop))
    out = _outfile(a.output)
    stats, reader = record(chunks, out, meta, max_frames=a.frames)
    print(f"{out}: {stats.frames} frames, {stats.pulses} pulse records; dropped on the wire: "
          + (", ".join(f"{k} {v}" for k, v in reader.items() if v and k != "frames_ok") or "none"))
    return 0


def cmd_stream(a) -> int:
    from lighthouse.live import capture_frames, open_writer, stream

    from lighthouse.firmware import UART_BAUD

    frames = capture_frames(a.capture)
    write, close = open_writer(serial_port=a.serial, baud=a.baud or UART_BAUD, udp=a.udp,
                               pty=a.pty)
    try:
        while True:
            stream(frames, write, speed=a.speed)
            if not a.loop:
                break
    except KeyboardInterrupt:
        pass
    finally:
        close()
    print(f"{a.capture}: streamed {len(frames)} frames", file=sys.stderr)
    return 0


class _Parser(argparse.ArgumentParser):
    """--solver defaults to the estimator's one default (estimator.api.DEFAULT_SOLVER), looked
    up only when a command that takes it is parsed (so `--help` does not load numpy)."""

    def parse_args(self, args=None, namespace=None):
        a = super().parse_args(args, namespace)
        if getattr(a, "solver", "") is None:
            from estimator.api import DEFAULT_SOLVER
            a.solver = DEFAULT_SOLVER
        return a


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="lhtwin", description=(
        "Digital twin of Lighthouse V1 body tracking: simulate a scene into board-format "
        "captures, decode them with the firmware's decoder, estimate node poses, score them."))
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    s = sub.add_parser("simulate", help="run the twin: scene -> capture (board bytes) + truth")
    s.add_argument("scene", help="scene file (TOML), e.g. scenes/jig.toml")
    s.add_argument("-o", "--output", required=True, help="capture file to write (.lhc)")
    s.add_argument("--seconds", type=float, default=2.0)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--ideal", action="store_true", help="turn every noise and error source off")
    s.add_argument("--pose", help="jig pose to set (default: the scene's first)")
    s.add_argument("--motion", help="motion file or name in scenes/motions to play "
                   "(default: the scene's)")
    s.add_argument("--rrd", help="also write a rerun recording (.rrd) of the run")
    s.add_argument("--usd", help="also write a USD stage (.usda / .usdc) of the run")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("occlusion", help="which stations reach which node over a motion, and "
                       "when each node's pose is determinable (docs/occlusion.md)")
    s.add_argument("scene", help="scene file (TOML), e.g. scenes/humanoid_2stations.toml")
    s.add_argument("motion", help="motion file, or a name in scenes/motions (gait_in_place)")
    s.add_argument("--seconds", type=float, help="simulated seconds (default: the motion's)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--ideal", action="store_true", help="turn every noise and error source off")
    s.add_argument("--json", help="write the per node and station figures as JSON")
    s.add_argument("--plot", help="write the timeline plot (PNG)")
    s.add_argument("--rrd", help="write a rerun recording (.rrd)")
    s.add_argument("--usd", help="write a USD stage (.usda / .usdc)")
    s.add_argument("--stations", help="a station file in place of the scene's: compare "
                   "where to mount the stations (e.g. scenes/stations/room_4stations.toml)")
    s.set_defaults(func=cmd_occlusion)

    s = sub.add_parser("decode", help="capture (or libsurvive recording) -> angles, through "
                       "the firmware's C decoder")
    s.add_argument("capture", help="capture (.lhc) or libsurvive recording (.rec / .rec.gz)")
    s.add_argument("-o", "--output", required=True, help="angles file to write (.csv)")
    s.add_argument("--device", help="recording: the device to decode (default: the only one)")
    s.add_argument("--stations-json", help="recording: libsurvive's config sidecar "
                   "(lighthouses.json) for the station poses")
    s.add_argument("--allow-truncated", action="store_true",
                   help="exit 0 on a capture whose last frame was cut off")
    s.set_defaults(func=cmd_decode)

    s = sub.add_parser("import-libsurvive", help="libsurvive recording -> per device the open "
                       "format: angles (our decoder), rig, stations, OOTX, libsurvive's poses")
    s.add_argument("recording", help="libsurvive .rec or .rec.gz")
    s.add_argument("-o", "--output", required=True, help="folder to write into")
    s.add_argument("--device", action="append", help="device to import (repeatable; default: "
                   "every device with pulses)")
    s.add_argument("--stations", help="libsurvive's config sidecar (lighthouses.json): station "
                   "poses, in place of the recording's LH_POSE lines")
    s.set_defaults(func=cmd_import_libsurvive)

    s = sub.add_parser("estimate", help="angles -> node poses (MAP estimate)")
    s.add_argument("angles")
    s.add_argument("-o", "--output", required=True, help="poses file to write (.csv)")
    s.add_argument("--rig", help="rig file (default: the angles' .meta.json sidecar)")
    s.add_argument("--stations", help="station file (default: the angles' .meta.json sidecar)")
    s.add_argument("--solver", choices=["lm", "nelder-mead"], default=None,
                   help=SOLVER_HELP)
    s.add_argument("--sigma-deg", type=float, default=2.5,
                   help="likelihood width per angle, degrees (paper: 2.5)")
    s.add_argument("--no-calibration", action="store_true",
                   help="ignore the stations' calibration in the measurement model")
    s.add_argument("--frame", help="write the poses of this body frame of each node (the rig's "
                   "frames, e.g. an imported headset's head or imu) instead of the node frame")
    s.add_argument("--prior-cone-deg", type=float, default=None,
                   help="upright prior: half-angle (deg) of the cone around world up the node's "
                        "z axis stays in, for every node (default: the rig's prior_cone_deg per "
                        "node, else 60); 180 switches it off")
    s.set_defaults(func=cmd_estimate)

    s = sub.add_parser("score", help="poses vs ground truth (the twin's, or a real reference: "
                       "position-only motion capture): MAE and standard deviation per DoF, "
                       "Euclidean error, jitter")
    s.add_argument("poses")
    s.add_argument("--truth", required=True, help="truth poses (CSV, t_s,node,x_m,...,qz)")
    s.add_argument("--json", help="also write the result as JSON")
    s.add_argument("--rig", help="rig file for the CRLB (default: the poses' .meta.json, else "
                   "the truth's .stations_true.json)")
    s.add_argument("--stations", help="station file for the CRLB (default: as --rig)")
    s.add_argument("--sigma-rad", type=float, help="true angle noise, rad 1 sigma, for the CRLB "
                   "(default: the sidecars'; the twin's is 65e-6)")
    s.add_argument("--angles", help="the angles file the poses came from (which angles each "
                   "measurement had; default: the poses' .meta.json)")
    s.add_argument("--max-gap-s", type=float, default=0.1,
                   help="never interpolate the truth across a gap longer than this (s; "
                   "default 0.1); estimates there are counted as unscored")
    s.add_argument("--register", choices=["auto", "yes", "no"], default="auto",
                   help="fit the rigid transform between the two world frames (Arun/Umeyama); "
                   "auto: when the truth has positions only (motion-capture markers)")
    s.add_argument("--align", action="store_true",
                   help="also find the offset between the poses' clock and the truth's")
    s.add_argument("--marker-offset", metavar="fit|X,Y,Z",
                   help="where the truth's point (a marker cluster) sits in the node frame, m; "
                   "fit: fitted with the registration (needs the node to turn)")
    s.add_argument("--align-search-s", type=float, default=2.0,
                   help="--align: search the offset within +- this (s; default 2)")
    s.set_defaults(func=cmd_score)

    s = sub.add_parser("paper", help="the paper's single-node experiment: Tables I and II")
    s.add_argument("--scene", default=str(DEFAULT_SCENE))
    s.add_argument("--measurements", type=int, default=200)
    s.add_argument("--ideal", action="store_true")
    s.add_argument("--noise-only", action="store_true",
                   help="every error source off except the angle noise")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--solver", choices=["lm", "nelder-mead"], default=None, help=SOLVER_HELP)
    s.add_argument("--no-calibration-correction", action="store_true",
                   help="the estimator ignores the stations' calibration (ideal atan2 model) "
                   "while the twin still applies it: the error the correction removes")
    s.add_argument("--sigma-deg", type=float, default=2.5,
                   help="likelihood width per angle, degrees (paper: 2.5)")
    s.add_argument("--out", required=True, help="folder for captures, angles, poses, tables")
    s.set_defaults(func=cmd_paper)

    s = sub.add_parser("calibration", help="the paper experiment with the stations' calibration "
                       "errors on, estimated without and with the OOTX correction")
    s.add_argument("--scene", default=str(DEFAULT_SCENE))
    s.add_argument("--measurements", type=int, default=200)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--solver", choices=["lm", "nelder-mead"], default=None, help=SOLVER_HELP)
    s.add_argument("--all-errors", action="store_true",
                   help="keep every error source on (default: angle noise + calibration only)")
    s.add_argument("--real-capture", action="store_true",
                   help="also check the model's signs on the real capture "
                   "(../shared/data/libsurvive-lh1; ~30 s)")
    s.add_argument("--out", required=True, help="folder for the two runs and calibration.json")
    s.set_defaults(func=cmd_calibration)

    s = sub.add_parser("clock", help="angle error against the receiver's crystal error (ppm), "
                       "the decoder's clock correction off and on, and the rate it measures")
    s.add_argument("--scene", default=str(DEFAULT_SCENE))
    s.add_argument("--ppm", type=float, nargs="+", default=[0.0, 20.0, 50.0, 100.0])
    s.add_argument("--seconds", type=float, default=1.0)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", help="folder for clock.json")
    s.set_defaults(func=cmd_clock)

    s = sub.add_parser("sigma-sweep", help="the likelihood's sigma against accuracy and the "
                       "covariance scale, with and without the upright prior")
    s.add_argument("--scene", default=str(DEFAULT_SCENE))
    s.add_argument("--measurements", type=int, default=200)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True, help="folder for sigma_sweep.json")
    s.set_defaults(func=cmd_sigma_sweep)

    s = sub.add_parser("efficiency", help="RMSE/CRLB (angle noise only) and std/CRLB (default "
                       "errors) on the jig poses at realistic noise")
    s.add_argument("--scene", default=str(DEFAULT_SCENE))
    s.add_argument("--trials", type=int, default=1000, help="measurements per jig pose")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True, help="folder for the runs and efficiency.json")
    s.set_defaults(func=cmd_efficiency)

    s = sub.add_parser("bench", help="benchmarks (ratios against a baseline in the same run)")
    s.add_argument("what", choices=["pipeline", "solvers", "twin", "estimate"])
    s.add_argument("scene", nargs="?", help="twin: scene file (TOML)")
    s.add_argument("motion", nargs="?", help="twin: motion file or name in scenes/motions")
    s.add_argument("--json", help="write the figures as JSON")
    s.add_argument("--seconds", type=float, default=None,
                   help="simulated seconds (pipeline: 5, twin and estimate: 20 by default)")
    s.set_defaults(func=cmd_bench)

    s = sub.add_parser("compare-libsurvive",
                       help="real pulses from a libsurvive recording through the decoder")
    s.add_argument("recording", help="libsurvive .rec or .rec.gz")
    s.add_argument("--device", default="all", help="a device name, or all (default)")
    s.add_argument("--poses", action="store_true", help="also estimate the device's poses "
                   "(stations from the recording) and compare them with libsurvive's POSE lines")
    s.add_argument("--stations", help="libsurvive's config sidecar (lighthouses.json): station "
                   "poses in place of the recording's LH_POSE lines")
    s.add_argument("--json", help="write the comparison as JSON")
    s.set_defaults(func=cmd_compare_libsurvive)
    humanoid = str(DEFAULT_SCENE.parent / "humanoid_2stations.toml")
    s = sub.add_parser("multinode", help="the paper's multi-node experiment (V.B): five nodes "
                       "on a person, rest and right-leg raise, figures 11 and 12")
    s.add_argument("scene", nargs="?", default=humanoid)
    s.add_argument("--out", required=True)
    s.add_argument("--measurements", type=int, default=30)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--solver", choices=["nelder-mead", "lm"], default=None,
                   help="lm (default) or the paper's Nelder-Mead; both reach the same optimum")
    s.add_argument("--ideal", action="store_true")
    s.add_argument("--no-figures", action="store_true")
    s.add_argument("--rrd", help="rerun recording, one per motion: FILE -> FILE_<motion>.rrd")
    s.add_argument("--usd", help="USD stage, one per motion: FILE -> FILE_<motion>.usda/.usdc")
    s.set_defaults(func=cmd_multinode)

    s = sub.add_parser("tracking", help="the per-sweep EKF against frame-by-frame MAP "
                       "through occlusion, per motion")
    s.add_argument("motion", nargs="+", help="motion names (scenes/motions) or files")
    s.add_argument("--scene", default=humanoid)
    s.add_argument("--seconds", type=float)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--noise", choices=["default", "noise_only", "ideal"], default="default")
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_tracking)

    s = sub.add_parser("record", help="record a live board stream (serial or UDP) into a capture")
    src = s.add_mutually_exclusive_group(required=True)
    src.add_argument("--serial", metavar="PORT", help="serial port, e.g. /dev/ttyUSB0")
    src.add_argument("--udp", metavar="HOST:PORT", help="listen for UDP datagrams")
    s.add_argument("--baud", type=int, help="serial rate (default: the board's, LH_UART_BAUD "
                   "in firmware/include/lh_wire.h: 2000000)")
    s.add_argument("-o", "--output", required=True, help="capture file to write (.lhc)")
    s.add_argument("--scene", help="scene whose rig and stations go into the capture "
                   "(default: the jig's hardware stack, scenes/jig.toml)")
    s.add_argument("--rig", help="rig file (with --stations, instead of --scene)")
    s.add_argument("--stations", help="station file (with --rig)")
    s.add_argument("--tick-hz", type=int, help="the board's timer rate (default: lh_wire.h)")
    s.add_argument("--counter-bits", type=int, help="the board's counter width (default: lh_wire.h)")
    s.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C)")
    s.add_argument("--frames", type=int, help="stop after this many frames")
    s.set_defaults(func=cmd_record)

    s = sub.add_parser("stream", help="play a capture's frames into a serial port, a pty or UDP, "
                       "as a board would")
    s.add_argument("capture")
    dst = s.add_mutually_exclusive_group(required=True)
    dst.add_argument("--serial", metavar="PORT")
    dst.add_argument("--udp", metavar="HOST:PORT")
    dst.add_argument("--pty", action="store_true", help="open a pseudo-terminal and print its name")
    s.add_argument("--baud", type=int, help="serial rate (default: the board's, LH_UART_BAUD "
                   "in firmware/include/lh_wire.h: 2000000)")
    s.add_argument("--speed", type=float, default=1.0, help="1 = real time, 0 = as fast as possible")
    s.add_argument("--loop", action="store_true")
    s.set_defaults(func=cmd_stream)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "record" and not args.scene and not (args.rig and args.stations):
        if args.rig or args.stations:
            build_parser().error("record: give --rig and --stations together, or --scene")
        args.scene = str(DEFAULT_SCENE)
    try:
        return args.func(args)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:   # `lhtwin ... | head`: the reader left, nothing went wrong
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
