"""Never confidently wrong, per motion: how many `ok` poses are far from the truth.

`python3 -m experiments.wrong_poses [SECONDS] [--rig RIG] [--json FILE]` simulates each body motion of
scenes/motions/ on the two-station humanoid with the default error sources, decodes it with
the firmware's decoder and estimates it as `lhtwin estimate` does (angle noise from the
capture, station and rig uncertainty as declared), then counts the ok poses more than
WRONG_DEG degrees or WRONG_SIGMAS of their own standard deviations (any of the 6 DoF of the
pose covariance) from the truth.  Target (issue 9): at most 0.1% of ok poses per motion.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from estimator.nodes import estimate_nodes, stations_with_ootx
from estimator.rotations import log_so3
from evaluation.score import truth_at
from experiments.common import capture_and_decode
from experiments.multinode import with_motion
from lighthouse import config
from lighthouse.formats import PoseTable, TruthTrack
from lighthouse.geometry import quat_wxyz_to_rotation
from lighthouse.pipeline import group_measurements

WRONG_DEG = 10.0
WRONG_SIGMAS = 5.0
SCENE = Path(__file__).resolve().parents[1] / "scenes" / "humanoid_2stations.toml"
MOTIONS = ("rest", "right_leg_raise", "gait_in_place", "turn_360", "sit_to_stand", "arm_raises")


def wrong_poses(poses: PoseTable, truth: TruthTrack) -> dict:
    """Per node and in total: ok poses, and how many are wrong (> WRONG_DEG or > WRONG_SIGMAS
    sigma in any DoF of [position, world rotation vector])."""

    out, tot_ok, tot_bad = {}, 0, 0
    for node in sorted(set(poses.node)):
        sel = np.flatnonzero((poses.node == node) & (poses.status == "ok"))
        if node not in truth.nodes or not len(sel):
            continue
        p_true, r_true = truth_at(truth.nodes[node], poses.t_s[sel])
        R_true = r_true.as_matrix().reshape(-1, 3, 3)
        R = quat_wxyz_to_rotation(poses.quat_wxyz[sel]).as_matrix().reshape(-1, 3, 3)
        e = np.array([np.concatenate([p_true[k] - poses.position[i],
                                      log_so3(R_true[k] @ R[k].T)])
                      for k, i in enumerate(sel)])
        deg = np.degrees(np.linalg.norm(e[:, 3:], axis=1))
        bad = deg > WRONG_DEG
        if poses.cov is not None:
            sd = np.sqrt(np.clip(np.einsum("nii->ni", poses.cov[sel]), 0, None))
            bad |= (np.abs(e) > WRONG_SIGMAS * sd).any(axis=1)
        out[node] = {"ok": int(len(sel)), "wrong": int(bad.sum()),
                     "max_deg": float(deg.max()),
                     "worst_cycles": [int(c) for c in poses.cycle[sel][bad][:5]]}
        tot_ok += len(sel)
        tot_bad += int(bad.sum())
    return {"ok": tot_ok, "wrong": tot_bad,
            "wrong_fraction": tot_bad / tot_ok if tot_ok else None, "nodes": out}


def check_motion(motion: str, seconds: float = 10.0, seed: int = 0, out_dir=None,
                 rig=None) -> dict:
    """One motion on the two-station humanoid; rig: a rig file carried instead of the scene's
    (e.g. scenes/rigs/humanoid_5decks.toml, four-photodiode decks at the same body sites)."""
    scene = with_motion(config.load_scene(SCENE), SCENE.parent / "motions" / f"{motion}.toml")
    if rig is not None:
        scene = replace(scene, rig=config.load_rig(rig))
    with tempfile.TemporaryDirectory() as d:
        cap, dec, truth, sim, _ = capture_and_decode(scene, seconds, seed, out_dir or d, motion)
    stations, _ = stations_with_ootx(cap.stations, dec.ootx)
    groups = group_measurements(dec.angles, cap.rig, stations)
    poses = estimate_nodes(groups, cap.rig, stations,
                           angle_noise_sigma_rad=scene.noise.sweep_angle_sigma_rad)
    res = wrong_poses(poses, truth)
    statuses = {}
    for s in poses.status:
        key = str(s).split(":")[0]
        statuses[key] = statuses.get(key, 0) + 1
    return {"motion": motion, "poses": int(len(poses)), "statuses": statuses, **res}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seconds", nargs="?", type=float, default=10.0)
    ap.add_argument("--motions", nargs="*", default=list(MOTIONS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rig", help="a rig file carried instead of the scene's (same body sites)")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    results = []
    for m in a.motions:
        r = check_motion(m, a.seconds, a.seed, rig=a.rig)
        results.append(r)
        frac = r["wrong_fraction"]
        print(f"{m:16s} {r['ok']:5d} ok of {r['poses']:5d}; wrong {r['wrong']:3d} "
              f"({(frac or 0) * 100:.2f}%); statuses {r['statuses']}")
        for node, v in r["nodes"].items():
            if v["wrong"]:
                print(f"    {node}: {v['wrong']} of {v['ok']} wrong, max {v['max_deg']:.1f} deg,"
                      f" cycles {v['worst_cycles']}")
        sys.stdout.flush()
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
