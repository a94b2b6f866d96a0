"""lhtwin: the command line of the Lighthouse V1 digital twin.

Every subcommand is a thin layer over a library function; bad input ends in one line naming
the file and what is wrong, and exit status 2.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from lighthouse import limits
from lighthouse.errors import InputError
from lighthouse.files import check_folder, check_output, is_special
from lighthouse.formats import sidecar

DEFAULT_SCENE = Path(__file__).resolve().parent.parent / "scenes" / "jig.toml"
#: Exit codes (docs/errors.md).
EXIT_BAD_INPUT, EXIT_ENVIRONMENT, EXIT_TRUNCATED, EXIT_BUG = 2, 1, 3, 4


class _NoBar:
    """The progress bar where none is shown: stderr not a terminal (tqdm's own rule with
    disable=None), so tqdm is not even imported (start-up time)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n=1) -> None:
        pass


def _progress(total, desc, unit="it"):
    if not sys.stderr.isatty():
        return _NoBar()
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit=unit, disable=None, leave=False, file=sys.stderr)


def _outfile(path, *inputs, option="-o", force=False, capture=False) -> Path:
    """An output file, checked before any work (lighthouse.files.check_output)."""
    return check_output(path, inputs=inputs, force=force, protect_existing=capture,
                        option=option)


def _outdir(path, option="--out") -> Path:
    return check_folder(path, option)


def _one_line(text: str) -> str:
    """A message on one line whatever it quotes: control and line-separator characters of a
    file name or a cell (\\n, \\x1e, \\u2028 ...) escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _warn(text: str) -> None:
    print(f"warning: {_one_line(text)}", file=sys.stderr)


# ---- option types: ranges from lighthouse/limits.py, checked where the value enters -------
def _real(lo: float, hi: float, *, lo_open: bool = False, unit: str = ""):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not math.isfinite(v) or v > hi or v < lo or (lo_open and v == lo):
            raise argparse.ArgumentTypeError(
                f"{text} is outside {'(' if lo_open else '['}{lo:g}, {hi:g}]{unit}")
        return v
    return parse


def _count(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{v} is outside [{lo}, {hi}]")
        return v
    return parse


SECONDS = _real(0.0, limits.RUN_SECONDS_MAX, lo_open=True, unit=" s")
RECORD_SECONDS = _real(0.0, limits.TIME_MAX_S, lo_open=True, unit=" s")
SEED = _count(0, limits.SEED_MAX)
COUNT = _count(1, limits.COUNT_MAX)
SIGMA_DEG = _real(limits.SIGMA_DEG_MIN, limits.SIGMA_DEG_MAX, unit=" deg")
SIGMA_RAD = _real(0.0, limits.ANGLE_SIGMA_MAX_RAD, lo_open=True, unit=" rad")
SPEED = _real(0.0, limits.SPEED_MAX)
BAUD = _count(limits.BAUD_MIN, limits.BAUD_MAX)
TICK_HZ = _count(limits.TICK_HZ_MIN, limits.TICK_HZ_MAX)
COUNTER_BITS = _count(limits.COUNTER_BITS_MIN, limits.COUNTER_BITS_MAX)
GAP_S = _real(0.0, limits.TIME_MAX_S, lo_open=True, unit=" s")
PPM = _real(-limits.CLOCK_PPM_MAX, limits.CLOCK_PPM_MAX, unit=" ppm")
WORKERS = _count(0, 256)                           # Dask workers; 0: in this process
CONE_DEG = _real(1.0, 180.0, unit=" deg")          # as a rig's prior_cone_deg
PSD = _real(0.0, 1e9, lo_open=True)                # process noise densities


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (usage stays in --help), exit 2."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, _one_line(f"error: {self.prog}: {message} (see {self.prog} "
                                            "--help)") + "\n")


# ---------------------------------------------------------------- simulate
def cmd_simulate(a) -> int:
    from lighthouse import config
    import twin
    from twin.run import write_run

    out = _outfile(a.output, a.scene, a.motion, force=a.force, capture=True)
    for side in (".truth.csv", ".pulses.csv", ".stations_true.json"):
        _outfile(sidecar(out, side), a.scene, a.motion)
    scene = config.load_scene(a.scene)
    pose = a.pose
    if scene.jig is not None and pose is None:
        pose = next(iter(scene.jig.poses))
    if pose is not None and (scene.jig is None or pose not in scene.jig.poses):
        known = sorted(scene.jig.poses) if scene.jig else []
        raise InputError(a.scene, "jig.poses", f"no jig pose {pose!r} (known: {known})")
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
    written = write_outputs(make_animation(), rrd and _outfile(rrd, option="--rrd"),
                            usd and _outfile(usd, option="--usd"))
    print("viewer files: " + ", ".join(written))


# ---------------------------------------------------------------- occlusion
def cmd_occlusion(a) -> int:
    from experiments.occlusion import run_occlusion

    ins = (a.scene, a.motion, a.stations)
    out = {k: getattr(a, k) and _outfile(getattr(a, k), *ins, option=f"--{k}")
           for k in ("json", "plot", "rrd", "usd")}
    run_occlusion(a.scene, a.motion, seconds=a.seconds, seed=a.seed, ideal=a.ideal,
                  json_path=out["json"], plot_path=out["plot"], rrd_path=out["rrd"],
                  usd_path=out["usd"], stations_path=a.stations)
    return 0


# ---------------------------------------------------------------- place
def cmd_place(a) -> int:
    from experiments.placement.report import run_place

    with _progress(a.budget, "layouts", "layout") as bar:
        run_place(a.problem, a.out, workers=a.workers, scheduler=a.scheduler, seed=a.seed,
                  budget=a.budget, optimiser=a.optimiser, force=a.force, progress=bar.update)
    return 0


# ---------------------------------------------------------------- decode
def cmd_decode(a) -> int:
    from lighthouse import config
    from lighthouse.capture import read_capture
    from lighthouse.formats import write_angles, write_json
    from lighthouse.libsurvive import is_recording
    from lighthouse.pipeline import decode_capture

    if is_recording(a.capture):
        return _decode_recording(a)
    if a.device:
        raise InputError(a.capture, "--device", "only a libsurvive recording has devices")
    out = _outfile(a.output, a.capture, a.rig, a.stations)
    meta_out = sidecar(out, ".meta.json")
    if not is_special(out):
        _outfile(meta_out, a.capture, a.rig, a.stations)
    cap = read_capture(a.capture, rig=a.rig and config.load_rig(a.rig),
                       stations=a.stations and config.load_stations(a.stations))
    for w in cap.warnings:
        _warn(w)
    if not len(cap.pulses):
        _warn(f"{a.capture}: no pulse records: nothing to decode")
    with _progress(len(cap.pulses), "decode", "pulse") as bar:
        dec = decode_capture(cap, progress=bar.update)
    write_angles(out, dec.angles)
    if not is_special(out):   # -o /dev/null: no sidecar beside a device
        from lighthouse.pipeline import angles_meta
        # the decoded OOTX per station index in it: lhtwin estimate takes the calibration from it
        write_json(meta_out, angles_meta(cap, dec, a.capture))
    s = dec.stats
    dropped = {k: v for k, v in s.items() if v and k not in ("pulses_in", "angles_out",
                                                             "frames_out", "sync_copies",
                                                             "flashes", "locks", "ootx_frames_ok")}
    print(f"{out}: {len(dec.angles)} angles in {dec.frames} frames from {s.get('pulses_in', 0)} "
          f"pulses; not turned into angles: {dropped or 'none'}")
    by_index = {st.index: st for st in cap.stations}
    for k, o in sorted(dec.ootx.items()):
        st = by_index.get(k)
        who = f"station {st.name if st else k}"
        if not o:
            print(f"{who}: no OOTX frame decoded (a frame takes ~3.5 s of flashes)")
            continue
        cal = ", ".join(f"{f} [{o[f][0]:+.6f}, {o[f][1]:+.6f}]"
                        for f in ("phase", "tilt", "curve", "gibphase", "gibmag"))
        print(f"{who}: OOTX id {o['id_hex']}, {cal}")
        known = st.ootx.get("id") if st else None
        if known and known != o["id"]:
            _warn(f"{a.stations or a.capture}: station {st.name}: ootx.id is {known:08x} but the "
                  f"station at flash position {k} sends {o['id_hex']}: another station, or the "
                  "stations' order swapped (estimate takes the decoded calibration)")
    rs = cap.reader_stats
    lost = {k: v for k, v in rs.items() if v and k != "frames_ok"}
    if lost:
        print(f"{a.capture}: wire: {lost}")
    if cap.truncated_bytes:
        what = (f"{a.capture}: truncated: the last {cap.truncated_bytes} bytes are an incomplete "
                "frame (every complete frame was decoded)")
        if a.allow_truncated:
            _warn(what)
            return 0
        print(_one_line(f"error: {what}; pass --allow-truncated to accept it"), file=sys.stderr)
        return EXIT_TRUNCATED
    return 0


def _decode_recording(a) -> int:
    """lhtwin decode REC --device NAME: one device of a libsurvive recording."""
    from lighthouse.formats import write_angles, write_json
    from lighthouse.libsurvive import angles_meta, decode_device, read_recordings

    if a.rig or a.stations:
        raise InputError(a.capture, "--rig", "a libsurvive recording names its own channels "
                         "and stations (--stations-json for the station poses)")
    recs = read_recordings(a.capture, [a.device] if a.device else None)
    if len(recs) > 1 and not a.device:
        raise InputError(a.capture, "--device", f"devices with pulses: {sorted(recs)}: name one")
    rec = next(iter(recs.values()))
    out = _outfile(a.output, a.capture, a.stations_json)
    d = decode_device(rec, a.stations_json)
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
    """The rig and stations for an angles file: the files given, else its .meta.json's.

    Raises InputError for neither, or a sidecar without them."""
    from lighthouse import config

    meta_path = sidecar(Path(angles_path), ".meta.json")
    meta = None
    if rig_path is None or stations_path is None:
        if not meta_path.is_file():
            raise InputError(angles_path, None, f"no rig and stations: give --rig and --stations "
                             f"or keep {meta_path.name} beside it")
        meta = config.read_sidecar(meta_path)
        if rig_path is None and "rig" not in meta:
            raise InputError(meta_path, "rig", "missing: give --rig")
    rig = config.load_rig(rig_path) if rig_path else config.parse_rig(meta["rig"], meta_path)
    if stations_path is None and not meta.get("stations"):
        raise InputError(meta_path, "stations", meta.get("stations_note") or
                         "missing: give --stations")
    stations = (config.load_stations(stations_path) if stations_path
                else config.parse_stations({"stations": meta["stations"]}, meta_path))
    return rig, stations


class _AngleRun:
    """What `estimate` and `track` share: the angle file with its rig and stations (each
    station's calibration from the decoded OOTX where present, else the station file's), its
    sidecar, and an output path checked against every input before any work."""

    def __init__(self, a):
        from estimator.nodes import station_identity, stations_with_ootx
        from lighthouse.config import read_sidecar
        from lighthouse.formats import read_angles

        self.a = a
        self.meta_path = sidecar(Path(a.angles), ".meta.json")
        inputs = (a.angles, a.rig, a.stations, self.meta_path)
        self.out = _outfile(a.output, *inputs)
        if not is_special(self.out):
            _outfile(sidecar(self.out, ".meta.json"), *inputs)
        self.table = read_angles(a.angles)
        if not len(self.table):
            _warn(f"{a.angles}: no angles: every pose will be undetermined")
        self.rig, stations = load_rig_and_stations(a.angles, a.rig, a.stations)
        self.meta = read_sidecar(self.meta_path) if self.meta_path.is_file() else {}
        ootx = {int(k): v for k, v in (self.meta.get("ootx") or {}).items()}
        # the index each station's angles were decoded at (the decoder named them), and what
        # the decoded OOTX ids say about the station file (estimator.nodes.station_identity)
        decoded_index = {d["name"]: int(d["index"]) for d in (self.meta.get("stations") or [])
                         if isinstance(d, dict) and "name" in d and "index" in d}
        self.conflicts, self.notes = station_identity(stations, ootx, decoded_index)
        self.stations, self.calibration_source = stations_with_ootx(stations, ootx,
                                                                    decoded_index)

    def report_identity(self) -> None:
        for n in self.notes:
            print(f"{self.out}: note: {n}")
        for name, st in self.conflicts.items():
            print(f"{self.out}: station {name}: {st.split(': ', 1)[1]}: no pose using it is ok")

    def calibration_text(self) -> str:
        from estimator.nodes import describe_calibration
        return describe_calibration(self.calibration_source, not self.a.no_calibration)

    def write(self, poses, *, solver: str, likelihood_sigma_rad, extra: dict | None = None):
        """The poses (in the --frame asked for) and, beside a regular file, their sidecar."""
        from estimator.nodes import node_prior
        from lighthouse.formats import write_poses, write_poses_meta

        a = self.a
        if a.frame:
            from lighthouse.pipeline import poses_in_frame
            poses = poses_in_frame(poses, self.rig, a.frame)
        write_poses(self.out, poses)
        if not is_special(self.out):   # -o /dev/null: no sidecar beside a device
            write_poses_meta(self.out, rig=self.rig, stations=self.stations, angles_path=a.angles,
                             angle_noise_sigma_rad=self.meta.get("angle_noise_sigma_rad"),
                             likelihood_sigma_rad=likelihood_sigma_rad, solver=solver,
                             calibrated=not a.no_calibration,
                             calibration_source=self.calibration_source,
                             prior={n.name: node_prior(n, a.prior_cone_deg).describe()
                                    for n in self.rig.nodes},
                             extra={"frame": a.frame or "node", **(extra or {})})
        return poses


def cmd_estimate(a) -> int:
    import math

    from estimator.nodes import estimate_nodes
    from lighthouse.pipeline import group_measurements

    run = _AngleRun(a)
    groups = group_measurements(run.table, run.rig, run.stations, source=a.angles)
    total = sum(len(g.cycle) for g in groups.values())
    with _progress(total, f"estimate ({a.solver})", "pose") as bar:
        poses = estimate_nodes(groups, run.rig, run.stations, solver=a.solver,
                               sigma_deg=a.sigma_deg, calibrated=not a.no_calibration,
                               progress=bar.update, prior_cone_deg=a.prior_cone_deg,
                               angle_noise_sigma_rad=run.meta.get("angle_noise_sigma_rad"),
                               station_conflicts=run.conflicts)
    poses = run.write(poses, solver=a.solver, likelihood_sigma_rad=math.radians(a.sigma_deg))
    ok = int((poses.status == "ok").sum())
    print(f"{run.out}: {ok} of {len(poses)} poses determined ({a.solver}, sigma {a.sigma_deg} "
          f"deg; {run.calibration_text()})")
    run.report_identity()
    return 0


# ---------------------------------------------------------------- calibrate-stations
def cmd_calibrate_stations(a) -> int:
    from lighthouse import config
    from lighthouse.formats import read_angles
    from estimator.nodes import stations_with_ootx
    from experiments.station_calibration import calibrate_and_report

    meta_path = sidecar(Path(a.angles), ".meta.json")
    inputs = (a.angles, a.rig, a.stations, meta_path)
    out = _outfile(a.output, *inputs)
    report_path = a.json and _outfile(a.json, *inputs, option="--json")
    table = read_angles(a.angles)
    meta = config.read_sidecar(meta_path) if meta_path.is_file() else {}
    # the stations' names and calibration: the angles' sidecar, else the survey's file
    rig, stations = load_rig_and_stations(a.angles, a.rig, None if meta else a.stations)
    ootx = {int(k): v for k, v in (meta.get("ootx") or {}).items()}
    stations, _ = stations_with_ootx(stations, ootx)
    initial = config.load_stations(a.stations) if a.stations else None
    _, report = calibrate_and_report(table, rig, stations, out, initial=initial,
                                     report_path=report_path,
                                     capture_path=meta.get("capture"), source=a.angles)
    return 0 if report["status"] == "ok" else 3


# ---------------------------------------------------------------- track
def cmd_track(a) -> int:
    from estimator.track import track_angles
    from estimator.tracking import TrackerConfig

    run = _AngleRun(a)
    meta = run.meta
    if a.sigma_rad == "auto":
        sigma, why = None, "estimated from the innovations (--sigma-rad auto)"
    elif a.sigma_rad is not None:
        try:
            sigma, why = float(a.sigma_rad), "--sigma-rad"
        except ValueError:
            raise InputError("--sigma-rad", None, f"a number or auto, got {a.sigma_rad!r}") from None
        if not 0 < sigma <= limits.ANGLE_SIGMA_MAX_RAD:
            raise InputError("--sigma-rad", None, f"must be in (0, {limits.ANGLE_SIGMA_MAX_RAD:g}] "
                             f"rad, got {a.sigma_rad}")
    elif meta.get("angle_noise_sigma_rad"):
        sigma, why = float(meta["angle_noise_sigma_rad"]), f"{run.meta_path.name}"
    else:
        sigma, why = None, "estimated from the innovations (the angles do not state it)"
    cfg = TrackerConfig()
    if a.accel_psd is not None or a.angular_accel_psd is not None:
        cfg = TrackerConfig(accel_psd=a.accel_psd or cfg.accel_psd,
                            angular_accel_psd=a.angular_accel_psd or cfg.angular_accel_psd)
    with _progress(len(run.table), "track", "angle") as bar:
        out = track_angles(run.table, run.rig, run.stations, sigma_rad=sigma, config=cfg,
                           process_noise="given" if (a.accel_psd or a.angular_accel_psd) else "auto",
                           prior_cone_deg=a.prior_cone_deg, calibrated=not a.no_calibration,
                           source=a.angles, progress=bar.update)
    if run.conflicts:   # the filter's state mixes every station's angles: none can be trusted
        out.poses.status[:] = next(iter(run.conflicts.values()))
    poses = run.write(out.poses, solver="per-sweep EKF", likelihood_sigma_rad=None,
                      extra={"tracker": {"angle_noise_sigma_rad": out.sigma_rad,
                                         "angle_noise_source": why, "nodes": out.stats}})
    ok = int((poses.status == "ok").sum())
    noise = ", ".join(f"{k} {v * 1e6:.0f} urad" for k, v in out.sigma_rad.items())
    print(f"{run.out}: {ok} of {len(poses)} sweep poses ok (angle noise {noise}: {why}; "
          f"{run.calibration_text()})")
    run.report_identity()
    for name, st in out.stats.items():
        print(f"  {name}: {st['accepted']} of {st['angles']} angles used, {st['gated_out']} "
              f"gated out, {st['not_processed']} not filtered (before the start or while "
              f"lost); {st['reinitialisations']} re-initialisations; process noise "
              f"{st['accel_psd']:g} m^2/s^3, {st['angular_accel_psd']:g} rad^2/s^3")
    return 0


# ---------------------------------------------------------------- score
def cmd_score(a) -> int:
    from lighthouse.formats import read_poses, read_truth, write_json
    from evaluation.score import load_uncertainty, score
    from evaluation.report import format_score

    json_out = a.json and _outfile(a.json, a.poses, a.truth, a.rig, a.stations, a.angles,
                                   option="--json")
    poses, truth = read_poses(a.poses), read_truth(a.truth)
    if not len(poses):
        raise InputError(a.poses, None, "no poses to score (a header only)")
    unc = load_uncertainty(a.poses, a.truth, rig_path=a.rig, stations_path=a.stations,
                           sigma_rad=a.sigma_rad, angles_path=a.angles)
    try:
        result = score(poses, truth, unc, max_gap_s=a.max_gap_s, register=a.register,
                       align=a.align, align_search_s=a.align_search_s,
                       marker_offset=_marker_offset(a.marker_offset))
    except InputError as e:
        raise InputError(a.truth, e.field, e.message) from None
    print(format_score(result))
    if json_out:
        write_json(json_out, result)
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

    _outdir(a.out)
    run_paper(a.scene, measurements=a.measurements, ideal=a.ideal, seed=a.seed, out_dir=a.out,
              solver=a.solver, noise_only=a.noise_only,
              calibrated=not a.no_calibration_correction, sigma_deg=a.sigma_deg,
              calibrate_stations=a.calibrate_stations, calibration_scene=a.calibration_scene)
    return 0


SOLVER_HELP = ("lm (default): Levenberg-Marquardt, ~100x faster one at a time and >1000x "
               "batched, same optimum; nelder-mead: the paper's baseline")


def cmd_calibration(a) -> int:
    from experiments.calibration import run_calibration

    _outdir(a.out)
    run_calibration(a.scene, measurements=a.measurements, seed=a.seed, out_dir=a.out,
                    solver=a.solver, all_errors=a.all_errors, real_capture=a.real_capture)
    return 0


def cmd_clock(a) -> int:
    from experiments.clock import run_clock

    if a.out:
        _outdir(a.out)
    run_clock(a.scene, ppms=a.ppm, seconds=a.seconds, seed=a.seed, out_dir=a.out)
    return 0


def cmd_sigma_sweep(a) -> int:
    from experiments.sigma_sweep import run_sigma_sweep

    _outdir(a.out)
    run_sigma_sweep(a.scene, measurements=a.measurements, seed=a.seed, out_dir=a.out)
    return 0


def cmd_efficiency(a) -> int:
    from experiments.efficiency import run_efficiency

    _outdir(a.out)
    run_efficiency(a.scene, trials=a.trials, seed=a.seed, out_dir=a.out)
    return 0


# ---------------------------------------------------------------- bench
def cmd_bench(a) -> int:
    from experiments import bench

    json_out = a.json and _outfile(a.json, a.scene, a.motion, option="--json")
    result = bench.run(a.what, a)
    print(json.dumps(result, indent=2))
    if json_out:
        from lighthouse.formats import write_json
        write_json(json_out, result)
    return 0


# ---------------------------------------------------------------- compare-libsurvive
def cmd_compare_libsurvive(a) -> int:
    from lighthouse.formats import write_json
    from lighthouse.libsurvive import format_comparison
    from evaluation.libsurvive import compare_recording, format_poses

    json_out = a.json and _outfile(a.json, a.recording, a.stations, option="--json")
    with _progress(None, "estimate", "pose") as bar:
        result = compare_recording(a.recording, a.device, poses=a.poses,
                                   stations_json=a.stations, progress=bar.update)
    per = result["devices"] if a.device == "all" else {a.device: result}
    for name, r in per.items():
        print(format_comparison(r))
        if "poses" in r:
            print(format_poses(name, r["poses"]))
    if json_out:
        write_json(json_out, result)
    return 0


# ---------------------------------------------------------------- multinode / tracking
def cmd_multinode(a) -> int:
    from experiments.multinode import run_multinode

    _outdir(a.out)
    res = run_multinode(a.scene, a.out, a.measurements, a.seed, a.solver, ideal=a.ideal,
                        quiet=False, rrd=a.rrd, usd=a.usd, calibrate_stations=a.calibrate_stations,
                        calibration_scene=a.calibration_scene)
    if not a.no_figures:
        from visualisation.figures import multinode_figures
        for p in multinode_figures(res, a.out):
            print(f"written: {p}")
    print(f"written: {Path(a.out) / 'multinode.json'}")
    return 0


def cmd_tracking(a) -> int:
    from experiments.tracking import run_tracking

    _outdir(a.out)
    for motion in a.motion:
        r = run_tracking(a.scene, motion, a.seconds, a.seed, a.out, noise=a.noise, quiet=False)
        print(f"written: {r.get('figure')}")
    return 0


# ---------------------------------------------------------------- validate
def cmd_validate(a) -> int:
    from experiments.validate import run_validation

    return run_validation(a.suite, junit=a.junit, json_path=a.json, baseline=a.baseline,
                          write_baseline=a.write_baseline, workers=a.workers,
                          scheduler=a.scheduler, report=a.report)


# ---------------------------------------------------------------- record / stream
def cmd_record(a) -> int:
    from lighthouse import config
    from lighthouse.capture import make_meta
    from lighthouse.live import record, serial_chunks, udp_chunks
    from lighthouse import firmware as fw

    out = _outfile(a.output, a.scene, a.rig, a.stations, force=a.force, capture=True)
    if a.scene:
        scene = config.load_scene(a.scene)
        rig, stations = scene.rig, scene.stations
    else:
        rig = config.load_rig(a.rig)
        stations = config.load_stations(a.stations)
    info = fw.board_info()
    limits.check_board(a.tick_hz or info["tick_hz"], a.counter_bits or info["counter_bits"],
                       lambda f, m: InputError(None, "--" + f.replace("_", "-"), m))
    meta = make_meta("serial:" + a.serial if a.serial else "udp:" + a.udp, rig, stations,
                     tick_hz=a.tick_hz or info["tick_hz"],
                     counter_bits=a.counter_bits or info["counter_bits"], t0_ticks=None)
    import time
    deadline = time.monotonic() + a.seconds if a.seconds else None
    stop = (lambda: time.monotonic() > deadline) if deadline else (lambda: False)
    baud = a.baud or fw.UART_BAUD
    chunks = (serial_chunks(a.serial, baud, stop) if a.serial else udp_chunks(a.udp, stop))
    stats, wire = record(chunks, out, meta, max_frames=a.frames, force=a.force)
    print(f"{out}: {stats.frames} frames, {stats.pulses} pulse records; dropped on the wire: "
          + (", ".join(f"{k} {v}" for k, v in wire.items() if v and k != "frames_ok") or "none"))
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


class _MainParser(_Parser):
    """--solver defaults to the estimator's one default (estimator.api.DEFAULT_SOLVER), looked
    up only when a command that takes it is parsed (so `--help` does not load numpy)."""

    def parse_args(self, args=None, namespace=None):
        a = super().parse_args(args, namespace)
        if getattr(a, "solver", "") is None:
            from estimator.api import DEFAULT_SOLVER
            a.solver = DEFAULT_SOLVER
        return a


def _angle_run_args(s) -> None:
    """The options `estimate` and `track` share (_AngleRun)."""
    s.add_argument("angles")
    s.add_argument("-o", "--output", required=True, help="poses file to write (.csv)")
    s.add_argument("--rig", help="rig file (default: the angles' .meta.json sidecar)")
    s.add_argument("--stations", help="station file (default: the angles' .meta.json sidecar)")
    s.add_argument("--no-calibration", action="store_true",
                   help="ignore the stations' calibration in the measurement model")
    s.add_argument("--frame", help="write the poses of this body frame of each node (the rig's "
                   "frames, e.g. an imported headset's head or imu) instead of the node frame")
    s.add_argument("--prior-cone-deg", type=CONE_DEG, default=None,
                   help="upright prior: half-angle (deg) of the cone around world up the node's "
                        "z axis stays in, for every node (default: the rig's prior_cone_deg per "
                        "node, else 60); 180 switches it off")


def _calibrate_stations_args(s, default_scene: str) -> None:
    """--calibrate-stations on the experiments that can run with calibrated stations."""
    s.add_argument("--calibrate-stations", action="store_true",
                   help="first calibrate the stations in the same room (a simulated 60 s "
                   "calibration capture) and use them instead of the survey (calibration.json)")
    s.add_argument("--calibration-scene", help="the calibration procedure's scene (default: "
                   f"{default_scene})")


def build_parser() -> argparse.ArgumentParser:
    p = _MainParser(prog="lhtwin", description=(
        "Digital twin of Lighthouse V1 body tracking: simulate a scene into board-format "
        "captures, decode them with the firmware's decoder, estimate node poses, score them."))
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=_Parser)

    s = sub.add_parser("simulate", help="run the twin: scene -> capture (board bytes) + truth")
    s.add_argument("scene", help="scene file (TOML), e.g. scenes/jig.toml")
    s.add_argument("-o", "--output", required=True, help="capture file to write (.lhc)")
    s.add_argument("--seconds", type=SECONDS, default=2.0)
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--ideal", action="store_true", help="turn every noise and error source off")
    s.add_argument("--pose", help="jig pose to set (default: the scene's first)")
    s.add_argument("--motion", help="motion file or name in scenes/motions to play "
                   "(default: the scene's)")
    s.add_argument("--rrd", help="also write a rerun recording (.rrd) of the run")
    s.add_argument("--usd", help="also write a USD stage (.usda / .usdc) of the run")
    s.add_argument("--force", action="store_true", help="overwrite an existing capture")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("occlusion", help="which stations reach which node over a motion, and "
                       "when each node's pose is determinable (docs/occlusion.md)")
    s.add_argument("scene", help="scene file (TOML), e.g. scenes/humanoid_2stations.toml")
    s.add_argument("motion", help="motion file, or a name in scenes/motions (gait_in_place)")
    s.add_argument("--seconds", type=SECONDS, help="simulated seconds (default: the motion's)")
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--ideal", action="store_true", help="turn every noise and error source off")
    s.add_argument("--json", help="write the per node and station figures as JSON")
    s.add_argument("--plot", help="write the timeline plot (PNG)")
    s.add_argument("--rrd", help="write a rerun recording (.rrd)")
    s.add_argument("--usd", help="write a USD stage (.usda / .usdc)")
    s.add_argument("--stations", help="a station file in place of the scene's: compare "
                   "where to mount the stations (e.g. scenes/stations/room_4stations.toml)")
    s.set_defaults(func=cmd_occlusion)

    s = sub.add_parser("place", help="where to mount the stations: search layouts for coverage "
                       "and CRLB precision on the moving body (docs/placement.md)")
    s.add_argument("problem", help="placement problem (TOML), e.g. scenes/placement/room_2stations.toml")
    s.add_argument("--out", required=True, help="output folder")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--workers", type=WORKERS, help="local Dask cluster of N worker processes "
                   "(default: the machine's cores; 0: in this process)")
    g.add_argument("--scheduler", help="a running Dask scheduler's address (tcp://host:8786)")
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--budget", type=COUNT, default=2000, help="layouts to evaluate (whole "
                   "generations; default 2000)")
    s.add_argument("--optimiser", choices=("cmaes", "de"), help="default: the problem's")
    s.add_argument("--force", action="store_true", help="overwrite existing output files")
    s.set_defaults(func=cmd_place)

    s = sub.add_parser("decode", help="capture (or libsurvive recording) -> angles, through "
                       "the firmware's C decoder")
    s.add_argument("capture", help="capture (.lhc) or libsurvive recording (.rec / .rec.gz)")
    s.add_argument("-o", "--output", required=True, help="angles file to write (.csv)")
    s.add_argument("--device", help="recording: the device to decode (default: the only one)")
    s.add_argument("--stations-json", help="recording: libsurvive's config sidecar "
                   "(lighthouses.json) for the station poses")
    s.add_argument("--allow-truncated", action="store_true",
                   help="exit 0 (with a warning) on a capture whose last frame was cut off")
    s.add_argument("--rig", help="rig file in place of the capture's META (also decodes a "
                   "capture whose every copy of META is damaged)")
    s.add_argument("--stations", help="station file in place of the capture's META (with --rig)")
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
    _angle_run_args(s)
    s.add_argument("--solver", choices=["lm", "nelder-mead"], default=None,
                   help=SOLVER_HELP)
    s.add_argument("--sigma-deg", type=SIGMA_DEG, default=2.5,
                   help="likelihood width per angle, degrees (paper: 2.5)")
    s.set_defaults(func=cmd_estimate)

    s = sub.add_parser("calibrate-stations", help="angles of a calibration capture -> every "
                       "station's pose (bundle adjustment; docs/station-calibration.md)",
                       description="Every station's pose and the rig's pose at every sample "
                       "from a calibration capture; the frame: origin at the rig's first rest, "
                       "x towards its second, floor through its first three. Exit status 3 "
                       "when the result is not ok (underdetermined, not converged: the report "
                       "says why).")
    s.add_argument("angles", help="angles of the calibration capture (lhtwin decode)")
    s.add_argument("-o", "--output", required=True,
                   help="station file to write (.json or .toml), with each station's sigmas")
    s.add_argument("--rig", help="the calibration rig (default: the angles' .meta.json)")
    s.add_argument("--stations", help="surveyed stations to start from (default: no survey)")
    s.add_argument("--json", help="write the report (default: <output stem>.calibration.json "
                   "when the capture came from the twin, with the errors against its truth)")
    s.set_defaults(func=cmd_calibrate_stations)


    s = sub.add_parser("track", help="angles -> node poses after every sweep (per-sweep EKF)")
    _angle_run_args(s)
    s.add_argument("--sigma-rad", help="angle noise, rad 1 sigma, or 'auto' (default: the "
                   "angles' .meta.json angle_noise_sigma_rad, else estimated from the "
                   "innovations)")
    s.add_argument("--accel-psd", type=PSD, help="process noise, m^2/s^3 (default: chosen "
                   "from the innovations)")
    s.add_argument("--angular-accel-psd", type=PSD, help="process noise, rad^2/s^3 "
                   "(default: chosen from the innovations)")
    s.set_defaults(func=cmd_track)

    s = sub.add_parser("score", help="poses vs ground truth (the twin's, or a real reference: "
                       "position-only motion capture): MAE and standard deviation per DoF, "
                       "Euclidean error, jitter")
    s.add_argument("poses")
    s.add_argument("--truth", required=True, help="truth poses (CSV, t_s,node,x_m,...,qz)")
    s.add_argument("--json", help="also write the result as JSON")
    s.add_argument("--rig", help="rig file for the CRLB (default: the poses' .meta.json, else "
                   "the truth's .stations_true.json)")
    s.add_argument("--stations", help="station file for the CRLB (default: as --rig)")
    s.add_argument("--sigma-rad", type=SIGMA_RAD, help="true angle noise, rad 1 sigma, for the CRLB "
                   "(default: the sidecars'; the twin's is 65e-6)")
    s.add_argument("--angles", help="the angles file the poses came from (which angles each "
                   "measurement had; default: the poses' .meta.json)")
    s.add_argument("--max-gap-s", type=GAP_S, default=0.1,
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
    s.add_argument("--align-search-s", type=SECONDS, default=2.0,
                   help="--align: search the offset within +- this (s; default 2)")
    s.set_defaults(func=cmd_score)

    s = sub.add_parser("paper", help="the paper's single-node experiment: Tables I and II")
    s.add_argument("--scene", default=str(DEFAULT_SCENE))
    s.add_argument("--measurements", type=COUNT, default=200)
    s.add_argument("--ideal", action="store_true")
    s.add_argument("--noise-only", action="store_true",
                   help="every error source off except the angle noise")
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--solver", choices=["lm", "nelder-mead"], default=None, help=SOLVER_HELP)
    s.add_argument("--no-calibration-correction", action="store_true",
                   help="the estimator ignores the stations' calibration (ideal atan2 model) "
                   "while the twin still applies it: the error the correction removes")
    s.add_argument("--sigma-deg", type=SIGMA_DEG, default=2.5,
                   help="likelihood width per angle, degrees (paper: 2.5)")
    s.add_argument("--out", required=True, help="folder for captures, angles, poses, tables")
    _calibrate_stations_args(s, "scenes/calibration_jig.toml")
    s.set_defaults(func=cmd_paper)

    s = sub.add_parser("calibration", help="the paper experiment with the stations' calibration "
                       "errors on, estimated without and with the OOTX correction")
    s.add_argument("--scene", default=str(DEFAULT_SCENE))
    s.add_argument("--measurements", type=COUNT, default=200)
    s.add_argument("--seed", type=SEED, default=0)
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
    s.add_argument("--ppm", type=PPM, nargs="+", default=[0.0, 20.0, 50.0, 100.0])
    s.add_argument("--seconds", type=SECONDS, default=1.0)
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--out", help="folder for clock.json")
    s.set_defaults(func=cmd_clock)

    s = sub.add_parser("sigma-sweep", help="the likelihood's sigma against accuracy and the "
                       "covariance scale, with and without the upright prior")
    s.add_argument("--scene", default=str(DEFAULT_SCENE))
    s.add_argument("--measurements", type=COUNT, default=200)
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--out", required=True, help="folder for sigma_sweep.json")
    s.set_defaults(func=cmd_sigma_sweep)

    s = sub.add_parser("efficiency", help="RMSE/CRLB (angle noise only) and std/CRLB (default "
                       "errors) on the jig poses at realistic noise")
    s.add_argument("--scene", default=str(DEFAULT_SCENE))
    s.add_argument("--trials", type=COUNT, default=1000, help="measurements per jig pose")
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--out", required=True, help="folder for the runs and efficiency.json")
    s.set_defaults(func=cmd_efficiency)

    s = sub.add_parser("bench", help="benchmarks (ratios against a baseline in the same run)")
    s.add_argument("what", choices=["pipeline", "solvers", "twin", "estimate", "placement",
                                    "place-optimisers", "calibrate-stations"])
    s.add_argument("scene", nargs="?", help="twin: scene file (TOML); placement, place-optimisers: "
                   "a placement problem (default scenes/placement/room_2stations.toml)")
    s.add_argument("motion", nargs="?", help="twin: motion file or name in scenes/motions")
    s.add_argument("--json", help="write the figures as JSON")
    s.add_argument("--seconds", type=SECONDS, default=None,
                   help="simulated seconds (pipeline: 5, twin and estimate: 20, placement: 10 s "
                   "of gait by default)")
    s.add_argument("--population", type=COUNT, help="placement: layouts per generation "
                   "(default: the problem's)")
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
    s.add_argument("--measurements", type=COUNT, default=30)
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--solver", choices=["nelder-mead", "lm"], default=None,
                   help="lm (default) or the paper's Nelder-Mead; both reach the same optimum")
    s.add_argument("--ideal", action="store_true")
    s.add_argument("--no-figures", action="store_true")
    s.add_argument("--rrd", help="rerun recording, one per motion: FILE -> FILE_<motion>.rrd")
    s.add_argument("--usd", help="USD stage, one per motion: FILE -> FILE_<motion>.usda/.usdc")
    _calibrate_stations_args(s, "scenes/calibration_room.toml")
    s.set_defaults(func=cmd_multinode)

    s = sub.add_parser("tracking", help="the per-sweep EKF against frame-by-frame MAP "
                       "through occlusion, per motion")
    s.add_argument("motion", nargs="+", help="motion names (scenes/motions) or files")
    s.add_argument("--scene", default=humanoid)
    s.add_argument("--seconds", type=SECONDS)
    s.add_argument("--seed", type=SEED, default=0)
    s.add_argument("--noise", choices=["default", "noise_only", "ideal"], default="default")
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_tracking)

    s = sub.add_parser("validate", help="run a validation suite (docs/validation.md): each case "
                       "the whole chain against its thresholds and the baseline; exit 1 on a "
                       "failure")
    s.add_argument("suite", help="suite file (TOML), e.g. validation/default.toml")
    s.add_argument("--junit", help="write a JUnit XML file (one testcase per case and group)")
    s.add_argument("--json", help="write every figure of every case as JSON")
    s.add_argument("--baseline", help="fail figures worse than this baseline by more than the "
                   "suite's tolerance")
    s.add_argument("--write-baseline", help="store every figure of every case as a baseline")
    w = s.add_mutually_exclusive_group()
    w.add_argument("--workers", type=int, help="local Dask workers (default: the machine's "
                   "cores; 0: in this process)")
    w.add_argument("--scheduler", help="a Dask scheduler address (tcp://host:8786)")
    s.add_argument("--report", help="write report.md with one PNG per case into this folder")
    s.set_defaults(func=cmd_validate)

    s = sub.add_parser("record", help="record a live board stream (serial or UDP) into a capture")
    src = s.add_mutually_exclusive_group(required=True)
    src.add_argument("--serial", metavar="PORT", help="serial port, e.g. /dev/ttyUSB0")
    src.add_argument("--udp", metavar="HOST:PORT", help="listen for UDP datagrams")
    s.add_argument("--baud", type=BAUD, help="serial rate (default: the board's, LH_UART_BAUD "
                   "in firmware/include/lh_wire.h: 2000000)")
    s.add_argument("-o", "--output", required=True, help="capture file to write (.lhc)")
    s.add_argument("--scene", help="scene whose rig and stations go into the capture "
                   "(default: the jig's hardware stack, scenes/jig.toml)")
    s.add_argument("--rig", help="rig file (with --stations, instead of --scene)")
    s.add_argument("--stations", help="station file (with --rig)")
    s.add_argument("--tick-hz", type=TICK_HZ, help="the board's timer rate (default: lh_wire.h)")
    s.add_argument("--counter-bits", type=COUNTER_BITS, help="the board's counter width (default: lh_wire.h)")
    s.add_argument("--seconds", type=RECORD_SECONDS, help="stop after this long (default: Ctrl-C)")
    s.add_argument("--frames", type=COUNT, help="stop after this many frames")
    s.add_argument("--force", action="store_true", help="overwrite an existing capture")
    s.set_defaults(func=cmd_record)

    s = sub.add_parser("stream", help="play a capture's frames into a serial port, a pty or UDP, "
                       "as a board would")
    s.add_argument("capture")
    dst = s.add_mutually_exclusive_group(required=True)
    dst.add_argument("--serial", metavar="PORT")
    dst.add_argument("--udp", metavar="HOST:PORT")
    dst.add_argument("--pty", action="store_true", help="open a pseudo-terminal and print its name")
    s.add_argument("--baud", type=BAUD, help="serial rate (default: the board's, LH_UART_BAUD "
                   "in firmware/include/lh_wire.h: 2000000)")
    s.add_argument("--speed", type=SPEED, default=1.0, help="1 = real time, 0 = as fast as possible")
    s.add_argument("--loop", action="store_true")
    s.set_defaults(func=cmd_stream)
    return p


def main(argv=None) -> int:
    """Run one command.  Every bad input or environment problem ends in one line on stderr
    and a non-zero exit (docs/errors.md): 2 bad input, 1 environment (disk, folder, port),
    3 truncated capture, 4 a bug (LHTWIN_DEBUG=1 shows its traceback)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "record" and not args.scene and not (args.rig and args.stations):
        if args.rig or args.stations:
            parser.error("record: give --rig and --stations together, or --scene")
        args.scene = str(DEFAULT_SCENE)
    if args.command == "decode" and bool(args.rig) != bool(args.stations):
        parser.error("decode: give --rig and --stations together")
    try:
        return args.func(args)
    except InputError as e:   # EnvironmentProblem too: it says which, by its exit code
        print(f"error: {_one_line(str(e))}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:   # `lhtwin ... | head`: the reader left, nothing went wrong
        sys.stderr.close()
        return 0
    except MemoryError:
        print("error: out of memory: shorten the run (--seconds) or the motion", file=sys.stderr)
        return EXIT_ENVIRONMENT
    except OSError as e:      # the disk is full, a folder is read-only, a device went away
        where = e.filename or "lhtwin"
        print(_one_line(f"error: {where}: {e.strerror or e} (check the path, its permissions "
                        "and the free space)"), file=sys.stderr)
        return EXIT_ENVIRONMENT
    except Exception as e:    # a bug: say so in one line; the traceback on request
        if os.environ.get("LHTWIN_DEBUG"):
            raise
        text = _one_line(" ".join(str(e).split())[:200])
        print(f"error: internal error in lhtwin {args.command}: {type(e).__name__}: {text} "
              "(a bug: rerun with LHTWIN_DEBUG=1 for the traceback and report it)",
              file=sys.stderr)
        return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
