"""The seed paper's single-node experiment (section V.A, Tables I and II) on the twin.

For each jig pose: the twin simulates the hardware stack on the jig, its pulses are framed
into board bytes and written as a capture, the capture is read back and decoded by the C
decoder, and every measurement (one 4-slot cycle) is estimated; the estimates are scored
against the twin's truth.  Nothing is short-cut: the files in --out are the ones the
lhtwin simulate / decode / estimate / score commands would write (the poses' .meta.json
sidecar included, so `lhtwin score out/pose_a.poses.csv --truth out/pose_a.truth.csv`
reproduces the table's row with its CRLB ratios).

Calibration: the estimator's measurement model takes each station's calibration from the
OOTX frame the decoder decoded (the station file's where none was decoded), and says which.
calibrated=False estimates with the ideal atan2 model while the twin still applies the
calibration (experiments/calibration.py shows the difference).

Scoring (evaluation.score): MAE and std per DoF, and against the CRLB at the true pose for the
twin's angle noise (scene.noise.sweep_angle_sigma_rad) over the angles each measurement had:
rmse_over_crlb, std_over_crlb, nees_mean.
"""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from lighthouse import config
from lighthouse.formats import read_truth, write_json, write_poses, write_poses_meta
from lighthouse.pipeline import group_measurements
from evaluation.score import DOFS, Uncertainty, crlb_stats, dof_stats, pose_errors

from estimator.api import DEFAULT_PRIOR
from estimator.nodes import (DEFAULT_SOLVER, describe_calibration, estimate_nodes, masks_of,
                             stations_with_ootx)
from evaluation.report import paper_tables

from .common import capture_and_decode
from .station_calibration import (CALIBRATION_SECONDS, SCENES, calibrate_room, stations_used,
                                  with_stations)

CYCLE_HZ = 30.0          # one measurement per 4-slot cycle
WARMUP_CYCLES = 2        # the decoder's lock, and a first cycle that may start mid-way
PRIOR_TEXT = (f"{DEFAULT_PRIOR.describe()}, width {DEFAULT_PRIOR.upright_width_deg:g} deg")


def scene_noise(scene: config.Scene, ideal: bool, noise_only: bool,
                calibration_errors: bool = False) -> config.Scene:
    """ideal: every error source off.  noise_only: every error source off except the angle
    noise (sweep_angle_sigma_rad, plus the sync timing jitter, the other noise on the angles);
    calibration_errors adds the stations' calibration errors back (the calibration experiment).
    Otherwise the scene's own error sources."""
    if ideal:
        return replace(scene, noise=config.Noise.ideal())
    if noise_only:
        return replace(scene, noise=replace(config.Noise.ideal(),
                                            sweep_angle_sigma_rad=scene.noise.sweep_angle_sigma_rad,
                                            sync_jitter_s=scene.noise.sync_jitter_s,
                                            calibration=calibration_errors))
    return scene


def describe_noise(noise: config.Noise) -> str:
    on = [k for k, v in vars(noise).items() if k != "sweep_angle_sigma_rad" and v]
    return (f"angle noise {noise.sweep_angle_sigma_rad:g} rad (1 sigma); other error sources: "
            + (", ".join(on) if on else "none"))


def simulate_and_decode(scene: config.Scene, pose: str, measurements: int, seed: int, out: Path,
                        *, ideal: bool, station_seed: int | None = None,
                        rig_seed: int | None = None):
    """Twin -> capture file -> C decoder for one jig pose.  Returns (capture, decoded, group of
    the jig node's measurements after the warm-up, truth path)."""
    seconds = (measurements + WARMUP_CYCLES + 2) / CYCLE_HZ
    cap, dec, _, _, truth_path = capture_and_decode(scene, seconds, seed, out, f"pose_{pose}",
                                                    ideal=ideal, jig_pose=pose,
                                                    station_seed=station_seed,
                                                    rig_seed=rig_seed)
    groups = group_measurements(dec.angles, cap.rig, cap.stations, source=cap.path)
    node = scene.jig.node
    g = groups[node]
    take = slice(WARMUP_CYCLES, WARMUP_CYCLES + measurements)
    g = type(g)(g.node, g.cycle[take], g.t_s[take], g.angles[take])
    if len(g.cycle) < measurements:
        print(f"warning: pose {pose}: only {len(g.cycle)} of {measurements} measurements decoded",
              file=sys.stderr)
    return cap, dec, g, truth_path


def run_pose(scene: config.Scene, pose: str, measurements: int, seed: int, out: Path, *,
             solver: str, ideal: bool, sigma_deg: float = 2.5, calibrated: bool = True,
             progress=None, station_seed: int | None = None, station_poses=None,
             rig_seed: int | None = None, rig: config.Rig | None = None) -> dict:
    """One jig pose.  station_seed: the room's seed (one room for every pose); rig_seed: the
    node's (one node for every pose); station_poses: calibrated stations whose poses replace
    the survey's; rig: the node's geometry to estimate with (default the capture's)."""
    cap, dec, g, truth_path = simulate_and_decode(scene, pose, measurements, seed, out,
                                                  ideal=ideal, station_seed=station_seed,
                                                  rig_seed=rig_seed)
    node = g.node
    rig = rig or cap.rig
    stations, cal_used = stations_with_ootx(cap.stations, dec.ootx)
    stations = with_stations(stations, station_poses)
    # without the calibration correction the model is wrong on purpose: measure its error
    # on the bare fits (the estimator's checks would, rightly, reject most of them)
    poses = estimate_nodes({node: g}, rig, stations, solver=solver, sigma_deg=sigma_deg,
                           calibrated=calibrated, progress=progress, checks=calibrated)
    poses_path = out / f"pose_{pose}.poses.csv"
    write_poses(poses_path, poses)
    sigma_true = 0.0 if ideal else scene.noise.sweep_angle_sigma_rad
    write_poses_meta(poses_path, rig=rig, stations=stations,
                     angles_path=out / f"pose_{pose}.angles.csv",
                     angle_noise_sigma_rad=sigma_true,
                     likelihood_sigma_rad=float(np.radians(sigma_deg)), solver=solver,
                     calibrated=calibrated, calibration_source=cal_used, prior=PRIOR_TEXT)
    truth = read_truth(truth_path)
    err, sel = pose_errors(poses, truth, node)
    unc = Uncertainty(rig, stations, sigma_true, masks_of({node: g}), calibrated,
                      source="the twin's angle noise; the estimator's rig and stations")
    cs = crlb_stats(poses, truth, node, err, sel, unc) if sel.any() else None
    stats = dof_stats(err)
    if cs is not None:
        for dof in DOFS:
            stats[dof].update(cs["per_dof"][dof])
    return {"stats": stats, "ok": int(sel.sum()), "estimates": len(poses),
            "decoder": dec.stats, "errors": err, "poses": poses,
            "nees_mean": cs["nees_mean"] if cs else None,
            "crlb_note": (cs or {}).get("note", "no ok estimates" if cs is None else ""),
            "calibration_source": cal_used, "group": g, "stations": stations, "rig": rig,
            "truth_path": truth_path}


# The node's geometry calibrated on the jig (--calibrate-stations): the node placed on the
# jig's origin peg and turned through these gamma, before the poses are measured.
CALIBRATION_TURNS_DEG = (0.0, 90.0, 180.0, 270.0)


def calibrate_node(scene: config.Scene, measurements: int, seed: int, out: Path, *,
                   ideal: bool, station_seed: int, rig_seed: int,
                   station_poses) -> tuple[config.Rig, dict]:
    """The node's photodiode geometry from data, on the jig: the node (one build, rig_seed)
    rests on the jig's origin peg at each of CALIBRATION_TURNS_DEG; each photodiode's world
    position is triangulated from its mean angles with the calibrated stations
    (estimator.initial.triangulate_calibrated) and put in the node frame by the jig's nominal
    pose; the mean over the placements is the node's geometry.  The angles see the
    triangle's shape; the jig supplies what no photodiode data can, the turn of the
    photodiodes on the board (0.2 mm of placement on a 35 mm triangle is up to a degree), to
    its angle tolerance over the placements.  The photodiodes' centroid stays the design's
    (the jig's 2 mm peg tolerance would move it more than their placement does).  Returns the
    rig with the node's calibrated photodiodes and the report (node_calibration.json)."""
    from estimator.initial import rigid_fit, triangulate_calibrated
    from estimator.model import MeasurementModel
    from scipy.spatial.transform import Rotation
    from twin.world import jig_pose

    jig = scene.jig
    names = {f"peg0_{g:g}": config.JigPose(f"peg0_{g:g}", 0, 0, g) for g in CALIBRATION_TURNS_DEG}
    sc = replace(scene, jig=replace(jig, poses={**jig.poses, **names}))
    local, per, rig = [], {}, None
    for i, name in enumerate(names):
        cap, dec, g, _ = simulate_and_decode(sc, name, measurements, seed + 1000 * i, out,
                                             ideal=ideal, station_seed=station_seed,
                                             rig_seed=rig_seed)
        rig = cap.rig
        stations, _ = stations_with_ootx(cap.stations, dec.ootx)
        model = MeasurementModel(rig.node(g.node), with_stations(stations, station_poses))
        with np.errstate(invalid="ignore"):                 # NaN where never seen
            mean_angles = np.nanmean(g.angles, axis=0)     # (P, S, 2): the node rests
        x = triangulate_calibrated(model, mean_angles)
        jp = jig_pose(sc, name)
        local.append(jp.rotation.inv().apply(np.nan_to_num(x) - jp.position)
                     + np.where(np.isnan(x), np.nan, 0.0))
        per[name] = {"gamma_deg": names[name].gamma_deg, "measurements": len(g.cycle),
                     "photodiodes_triangulated": int((~np.isnan(x[:, 0])).sum())}
    node = rig.node(jig.node)
    nom = node.positions
    local = np.array(local)                                 # (placements, P, 3)
    seen = (~np.isnan(local[..., 0])).sum(axis=0)
    if seen.min() < 2:
        report = {"node": node.name, "placements": per, "status": "not calibrated: a "
                  "photodiode triangulated at fewer than two placements; the design is used"}
        write_json(out / "node_calibration.json", report)
        return rig, report
    with np.errstate(invalid="ignore"):
        mean = np.nanmean(local, axis=0)
    built = mean - mean.mean(axis=0) + nom.mean(axis=0)
    _, turn = rigid_fit(nom, built)
    turn = Rotation.from_matrix(turn)
    turns = [Rotation.from_matrix(rigid_fit(nom[ok], q[ok])[1])
             for q in local for ok in [~np.isnan(q[:, 0])] if ok.sum() >= 3]
    spread = np.degrees(np.std([(turn.inv() * t).as_rotvec() for t in turns], axis=0, ddof=1)
                        / np.sqrt(len(turns))) if len(turns) > 1 else np.zeros(3)
    sigma = float(np.hypot(scene.noise.jig_angle_sigma_deg / np.sqrt(len(turns) or 1),
                           float(np.max(spread))))
    shape = built - nom.mean(axis=0) - turn.apply(nom - nom.mean(axis=0))
    calibrated = replace(node, photodiodes=[replace(p, position=built[k],
                                                    normal=turn.apply(p.normal))
                                            for k, p in enumerate(node.photodiodes)])
    report = {"node": node.name, "status": "ok", "placements": per,
              "positions_m": {p.name: built[k].tolist() for k, p in enumerate(node.photodiodes)},
              "change_from_design_mm": {p.name: (1e3 * (built[k] - nom[k])).tolist()
                                        for k, p in enumerate(node.photodiodes)},
              "turn_rotvec_deg": np.degrees(turn.as_rotvec()).tolist(),
              "turn_deg": float(np.degrees(turn.magnitude())),
              "turn_sigma_deg_per_axis": sigma,
              "shape_change_rms_mm": float(1e3 * np.sqrt(np.mean(np.sum(shape ** 2, axis=1)))),
              "method": "the node on the jig's origin peg turned through gamma "
                        f"{list(CALIBRATION_TURNS_DEG)} deg; each photodiode triangulated from "
                        "its mean angles with the calibrated stations, in the node frame by the "
                        "jig's nominal pose, averaged; centroid kept at the design's. The turn's "
                        "uncertainty: the jig's declared angle tolerance over the placements "
                        "and their spread"}
    write_json(out / "node_calibration.json", report)
    return replace(rig, nodes=[calibrated if n.name == node.name else n for n in rig.nodes]), \
        report


TABLE_KEYS = ("mae", "std", "rmse_over_crlb", "std_over_crlb")


def table_row(r: dict) -> dict:
    """One pose of paper_table.json: per DoF mae/std (mm or deg) and the CRLB ratios, and
    nees_mean beside the DoFs."""
    row = {dof: {k: v for k, v in s.items() if k.startswith(TABLE_KEYS)}
           for dof, s in r["stats"].items()}
    row["nees_mean"] = r["nees_mean"]
    return row


def run_paper(scene_path, *, measurements: int = 200, ideal: bool = False, seed: int = 0,
              out_dir, solver: str = DEFAULT_SOLVER, noise_only: bool = False,
              calibrated: bool = True, quiet: bool = False, sigma_deg: float = 2.5,
              calibration_errors: bool | None = None, label: str | None = None,
              calibrate_stations: bool = False, calibration_scene=None,
              calibration_seconds: float = CALIBRATION_SECONDS) -> dict:
    """Tables I and II (+ CRLB ratios) for every jig pose.  calibration_errors (with
    noise_only) keeps the stations' calibration errors on; calibrated=False estimates without
    the calibration correction.  calibrate_stations: first the calibration procedure
    (calibration_scene, default scenes/calibration_jig.toml) in the same room, then the
    node's geometry calibrated on the jig (calibrate_node: one node for every pose,
    node_calibration.json), then every pose in that room with the calibrated stations instead
    of the survey (calibration.json) and the calibrated node."""
    from tqdm import tqdm

    scene = config.load_scene(scene_path)
    scene = scene_noise(scene, ideal, noise_only, bool(calibration_errors))
    if scene.jig is None:
        raise config.InputError(scene_path, "jig", "the paper experiment needs a scene with a jig")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table, details = {}, {}
    poses = list(scene.jig.poses)
    station_poses, cal_report, room, node_seed, rig, node_cal = None, None, None, None, None, None
    if calibrate_stations:
        # one room and one node for every pose (pose a's, as without calibration)
        room, node_seed = seed, seed
        station_poses, cal_report = calibrate_room(
            scene, calibration_scene or SCENES / "calibration_jig.toml", out, seed=seed + 999,
            seconds=calibration_seconds,
            station_seed=room, ideal=ideal)
        rig, node_cal = calibrate_node(scene, measurements, seed + 7000, out, ideal=ideal,
                                       station_seed=room, rig_seed=node_seed,
                                       station_poses=station_poses)
    with tqdm(total=measurements * len(poses), desc=f"paper ({solver})", unit="pose",
              disable=None, leave=False, file=sys.stderr) as bar:
        for i, pose in enumerate(poses):
            r = run_pose(scene, pose, measurements, seed + 1000 * i, out, solver=solver,
                         ideal=ideal, calibrated=calibrated, sigma_deg=sigma_deg,
                         progress=bar.update, station_seed=room, station_poses=station_poses,
                         rig_seed=node_seed, rig=rig)
            table[pose] = table_row(r)
            details[pose] = {"ok": r["ok"], "estimates": r["estimates"], "stats": r["stats"],
                             "nees_mean": r["nees_mean"], "crlb_note": r["crlb_note"],
                             "calibration_source": r["calibration_source"],
                             "decoder": r["decoder"]}
    mode = label or ("ideal" if ideal else ("angle noise only" if noise_only and not
                                            calibration_errors else
                                            "angle noise + calibration errors" if noise_only
                                            else "default error sources"))
    cal_text = describe_calibration(next(iter(details.values()))["calibration_source"],
                                    calibrated) if details else ""
    write_json(out / "paper_table.json", table)
    write_json(out / "paper_details.json", {
        "scene": str(scene.path), "measurements": measurements, "seed": seed, "ideal": ideal,
        "noise_only": noise_only, "mode": mode, "solver": solver,
        "likelihood_sigma_deg": sigma_deg, "prior": PRIOR_TEXT,
        "angle_noise_sigma_rad": 0.0 if ideal else scene.noise.sweep_angle_sigma_rad,
        "noise": describe_noise(scene.noise), "calibration_correction": calibrated,
        "calibration": cal_text,
        "stations": stations_used(cal_report, str(out / "calibrated_stations.json")),
        **({"node_calibration": node_cal} if node_cal else {}),
        "crlb_sigma_rad": 0.0 if ideal else
        scene.noise.sweep_angle_sigma_rad, "poses": details})
    if not quiet:
        print(paper_tables(table))
        print(f"{mode}: {describe_noise(scene.noise)}; likelihood sigma {sigma_deg:g} deg, "
              f"prior {PRIOR_TEXT}; solver {solver}; {cal_text}; "
              + ", ".join(f"{p}: {d['ok']}/{d['estimates']} ok" for p, d in details.items()))
        notes = {p: d["crlb_note"] for p, d in details.items() if d["crlb_note"]}
        if notes:
            print(f"CRLB: {notes}")
        if cal_report is not None:
            print("stations: calibrated (" + ", ".join(
                f"{n}: {s['position_error_m'] * 1e3:.2f} mm, {s['orientation_error_deg']:.3f} deg "
                "from the truth" for n, s in cal_report["stations"].items()) + "; calibration.json)")
            print(f"node geometry on the jig: photodiodes turned {node_cal['turn_deg']:.3f} deg "
                  f"(+- {node_cal['turn_sigma_deg_per_axis']:.2f} deg per axis), shape changed "
                  f"{node_cal['shape_change_rms_mm']:.3f} mm rms; node_calibration.json"
                  if node_cal["status"] == "ok" else f"node geometry: {node_cal['status']}")
        print(f"written: {out / 'paper_table.json'}")
    return table
