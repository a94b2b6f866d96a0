"""The seed paper's multi-node experiment (section V.B, figures 11 and 12) on the twin.

A person with five nodes (chest, both thighs and shanks) stands at rest, then raises the
right leg; for each pose 30 measurements of all five nodes come from one capture stream:
the twin's pulses -> board bytes -> capture file -> the C decoder -> per-node measurements ->
the same MAP estimator the single-node experiment uses (estimator.nodes.estimate_nodes).
Each node's errors against the twin's truth are scored per DoF (evaluation.score.dof_stats), and
the mean estimated poses are kept for the figures (visualisation/figures.py).
"""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from estimator import Prior, nodes
from estimator.nodes import DEFAULT_SOLVER
from evaluation.score import dof_stats, pose_errors, truth_at
from lighthouse import config
from lighthouse.formats import PoseTable, write_json, write_poses
from lighthouse.geometry import quat_wxyz_to_rotation, rotation_to_quat_wxyz
from lighthouse.pipeline import NodeMeasurements, group_measurements
from twin.motion import resolve_motion
from visualisation.animation import animation_from_sim

from . import common
from .station_calibration import (
    CALIBRATION_SECONDS, SCENES, calibrate_room, stations_used, with_stations
)

CYCLE_HZ = 30.0
WARMUP_CYCLES = 2
# Where each of the paper's two poses is held (s into the motion file): rest is still
# throughout; right_leg_raise reaches the raised pose at 2.2 s and holds it until 5 s.
HOLD_START_S = {"rest": 1.0, "right_leg_raise": 2.5}
# The estimator's DEFAULT_PRIOR (upright cone 60 deg) is the jig's: a board facing up.  The body
# boards face forward (tilt of their z axis from world up: 90 deg at rest, 15..143 deg over the
# shipped motions, the shank in late swing facing 53 deg down), so under the 60 deg cone and the
# paper's 2.5 deg likelihood a resting node is pulled 30 deg towards up (measured).  The body
# prior only rules out boards facing nearly straight down; it is zero at every true pose.
BODY_PRIOR = Prior.upright(cone_deg=150.0, width_deg=5.0)


def estimate_nodes(groups: dict[str, NodeMeasurements], rig, stations, *,
                   solver: str = DEFAULT_SOLVER, sigma_deg: float = 2.5,
                   prior: Prior = BODY_PRIOR, warm_start: bool = True, progress=None) -> PoseTable:
    """estimator.nodes.estimate_nodes with the body's prior (boards face any way but down)."""
    return nodes.estimate_nodes(groups, rig, stations, solver=solver, sigma_deg=sigma_deg,
                                 prior=prior, warm_start=warm_start, progress=progress)


def rotation_errors(poses: PoseTable, truth, node: str) -> np.ndarray:
    """(n, 4) for the node's ok estimates: the error rotation R_est R_true^T as a rotation
    vector in the *true node frame* (about the board's own x, y, z axes; rad) and its angle.
    Well defined where the paper's Euler angles are not (the boards' beta = 90 deg at rest)."""
    sel = (poses.node == node) & (poses.status == "ok")
    if not sel.any():
        return np.zeros((0, 4))
    _, r_true = truth_at(truth.nodes[node], poses.t_s[sel])
    r_est = quat_wxyz_to_rotation(poses.quat_wxyz[sel])
    v = (r_true.inv() * r_est).as_rotvec()          # node frame: R_est = R_true exp([v]x)
    return np.concatenate([v, np.linalg.norm(v, axis=1, keepdims=True)], axis=1)


def rotation_stats(rot_err: np.ndarray) -> dict:
    out = {}
    for k, name in enumerate(("about_x", "about_y", "about_z", "angle")):
        e = np.degrees(rot_err[:, k])
        n = len(e)
        out[name] = {"mae_deg": float(np.mean(np.abs(e))) if n else None,
                     "std_deg": float(np.std(e, ddof=1)) if n > 1 else None,
                     "rmse_deg": float(np.sqrt(np.mean(e * e))) if n else None}
    return out



def plain(obj):
    """numpy scalars/arrays -> JSON-able Python values (NaN -> None)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return None if not np.isfinite(obj) else float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def with_motion(scene: config.Scene, motion_path) -> config.Scene:
    return replace(scene, motion=Path(motion_path).resolve())


def mean_pose(position: np.ndarray, quat_wxyz: np.ndarray):
    """Mean position and the chordal-L2 mean rotation (as a w-first quaternion)."""
    if len(position) == 0:
        return np.full(3, np.nan), np.full(4, np.nan)
    r = quat_wxyz_to_rotation(quat_wxyz).mean()
    return position.mean(axis=0), rotation_to_quat_wxyz(r)


def run_motion(scene: config.Scene, motion: str, measurements: int, seed: int, out: Path, *,
               solver: str, sigma_deg: float = 2.5, start_s: float | None = None,
               ideal: bool = False, prior: Prior = BODY_PRIOR, progress=None,
               rrd=None, usd=None, station_poses=None) -> dict:
    motion_path = resolve_motion(motion)
    name = Path(motion_path).stem
    sc = with_motion(scene, motion_path)
    t_start = HOLD_START_S.get(name, 0.0) if start_s is None else float(start_s)
    seconds = (measurements + WARMUP_CYCLES + 2) / CYCLE_HZ
    cap, dec, truth, sim, _ = common.capture_and_decode(sc, seconds, seed, out, name,
                                              start_time_s=t_start, ideal=ideal)
    groups = group_measurements(dec.angles, cap.rig, cap.stations, source=name)
    # The same cycles for every node: the stream's cycles after the warm-up.
    cycles = np.unique(np.concatenate([g.cycle for g in groups.values()]))
    keep_cycles = cycles[WARMUP_CYCLES:WARMUP_CYCLES + measurements]
    taken = {}
    for n, g in groups.items():
        sel = np.isin(g.cycle, keep_cycles)
        taken[n] = NodeMeasurements(n, g.cycle[sel], g.t_s[sel], g.angles[sel])
    stations = with_stations(cap.stations, station_poses)
    poses = estimate_nodes(taken, cap.rig, stations, solver=solver, sigma_deg=sigma_deg,
                           prior=prior, progress=progress)
    write_poses(out / f"{name}.poses.csv", poses)
    if rrd or usd:
        write_views(sim, sc, poses, rrd=rrd, usd=usd)
    nodes = {}
    for n in [nd.name for nd in cap.rig.nodes]:
        err, sel = pose_errors(poses, truth, n)
        rows = poses.node == n
        p_mean, q_mean = mean_pose(poses.position[sel], poses.quat_wxyz[sel])
        t_ok = poses.t_s[sel]
        if len(t_ok):
            p_true, r_true = truth_at(truth.nodes[n], t_ok)
            pt_mean, qt_mean = mean_pose(p_true, rotation_to_quat_wxyz(r_true))
        else:
            pt_mean, qt_mean = mean_pose(np.zeros((0, 3)), np.zeros((0, 4)))
        statuses = {}
        for s in poses.status[rows]:
            key = s.split(":")[0]
            statuses[key] = statuses.get(key, 0) + 1
        nodes[n] = {
            "measurements": int(rows.sum()), "ok": int(sel.sum()), "statuses": statuses,
            "position_error_mm": {"mean_norm": float(np.linalg.norm(err[:, :3], axis=1).mean()
                                                     * 1e3) if len(err) else None},
            "stats": dof_stats(err),
            "rotation_error": rotation_stats(rotation_errors(poses, truth, n)),
            "mean_estimate": {"position_m": p_mean, "quat_wxyz": q_mean},
            "mean_truth": {"position_m": pt_mean, "quat_wxyz": qt_mean},
        }
    t_all = poses.t_s[poses.status == "ok"]
    return {"motion": name, "motion_path": str(motion_path), "start_time_s": t_start,
            "seconds": seconds, "mean_time_s": float(np.mean(t_all)) if len(t_all) else None,
            "cycles": [int(keep_cycles[0]), int(keep_cycles[-1])] if len(keep_cycles) else [],
            "decoder": dec.stats, "nodes": nodes}


def write_views(sim, scene, poses, *, rrd=None, usd=None) -> None:
    """The run as a rerun recording and a USD stage: body, stations, rays, true and
    estimated nodes (visualisation/animation.py)."""

    anim = animation_from_sim(sim, scene, estimates=poses)
    if rrd:
        from visualisation.rrd import write_rrd
        write_rrd(anim, rrd)
    if usd:
        from visualisation.usd import write_usd
        write_usd(anim, usd)


def per_motion(path, motion: str):
    """out/run.rrd -> out/run_<motion>.rrd (one file per motion of the experiment)."""
    if path is None:
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f"{path.stem}_{motion}{path.suffix}")


def run_multinode(scene_path, out_dir, measurements: int = 30, seed: int = 0,
                  solver: str = DEFAULT_SOLVER, motions=("rest", "right_leg_raise"),
                  ideal: bool = False, sigma_deg: float = 2.5, quiet: bool = True,
                  rrd=None, usd=None, calibrate_stations: bool = False,
                  calibration_scene=None, calibration_seconds: float = CALIBRATION_SECONDS) -> dict:
    """The paper's V.B on the twin: per motion, `measurements` cycles of all five nodes.
    Writes multinode.json (and the capture, truth, angles and poses files) in out_dir.
    calibrate_stations: first the calibration procedure (calibration_scene, default
    scenes/calibration_room.toml) in the same room, then the motions with the calibrated
    stations instead of the survey (calibration.json)."""
    scene = config.load_scene(scene_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = {"scene": str(scene.path), "measurements": measurements, "seed": seed,
              "solver": solver, "prior": BODY_PRIOR.describe(), "likelihood_sigma_deg": sigma_deg, "ideal": ideal,
              "angle_noise_sigma_rad": scene.noise.sweep_angle_sigma_rad, "motions": {}}
    station_poses, cal_report = None, None
    if calibrate_stations:          # the same room: the stations' errors from the same seed
        station_poses, cal_report = calibrate_room(
            scene, calibration_scene or SCENES / "calibration_room.toml", out, seed=seed + 999,
            seconds=calibration_seconds,
            station_seed=seed, ideal=ideal)
    result["stations"] = stations_used(cal_report, str(out / "calibrated_stations.json"))
    for motion in motions:          # one room: the same seed, so the same station errors
        r = run_motion(scene, motion, measurements, seed, out, solver=solver,
                       sigma_deg=sigma_deg, ideal=ideal, rrd=per_motion(rrd, motion),
                       usd=per_motion(usd, motion), station_poses=station_poses)
        result["motions"][r["motion"]] = r
    result = plain(result)
    write_json(out / "multinode.json", result)
    if not quiet:
        print(summary(result))
    return result


def summary(result: dict) -> str:
    lines = []
    for m, r in result["motions"].items():
        lines.append(f"{m} ({r['cycles']}, solver {result['solver']}):")
        lines.append(f"  {'node':8s} {'ok':>6s} " + " ".join(
            f"{d:>13s}" for d in ("X mm", "Y mm", "Z mm", "alpha deg", "beta deg", "gamma deg",
                                   "rot.err deg")))
        for n, d in r["nodes"].items():
            cells = []
            for k, dof in enumerate(("X", "Y", "Z", "alpha", "beta", "gamma")):
                u = "mm" if k < 3 else "deg"
                s = d["stats"][dof]
                mae, std = s.get(f"mae_{u}"), s.get(f"std_{u}")
                cells.append(f"{mae:6.2f}+-{std:5.2f}" if mae is not None and std is not None
                             else f"{'-':>13s}")
            ra = d["rotation_error"]["angle"]
            cells.append(f"{ra['mae_deg']:6.2f}+-{ra['std_deg']:5.2f}"
                         if ra["mae_deg"] is not None and ra["std_deg"] is not None else "-")
            lines.append(f"  {n:8s} {d['ok']:>3d}/{d['measurements']:<2d} " + " ".join(cells))
    return "\n".join(lines)


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default=str(Path(__file__).resolve().parents[1]
                                                    / "scenes" / "humanoid_2stations.toml"))
    ap.add_argument("--out", default="out/multinode")
    ap.add_argument("--measurements", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solver", default=DEFAULT_SOLVER, choices=["nelder-mead", "lm"])
    ap.add_argument("--ideal", action="store_true")
    ap.add_argument("--figures", action="store_true", help="also draw figures 11 and 12")
    a = ap.parse_args(argv)
    res = run_multinode(a.scene, a.out, a.measurements, a.seed, a.solver, ideal=a.ideal,
                        quiet=False)
    if a.figures:
        from visualisation.figures import multinode_figures
        for p in multinode_figures(res, a.out):
            print(f"written: {p}")
    print(f"written: {Path(a.out) / 'multinode.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
