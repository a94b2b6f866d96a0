"""Scoring against a real reference (motion capture): position-only truth in its own world
frame and on its own clock, with gaps (evaluation/score.py)."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evaluation.score import align_clocks, rigid_transform, score
from lighthouse.formats import PoseTable, read_truth

ROOT = Path(__file__).resolve().parents[1]


def trajectory(t):
    """A node walking a loop (m), 1.2 m/s-ish, never on a line."""
    return np.stack([np.cos(t), 0.6 * np.sin(2 * t), 1.0 + 0.2 * np.sin(3 * t)], axis=1)


def make(tmp_path, offset=0.37, gap=(4.0, 4.5), noise=0.001, seed=1):
    rng = np.random.default_rng(seed)
    t_est = np.arange(0, 10, 1 / 30)
    p_est = trajectory(t_est) + rng.normal(0, noise, (len(t_est), 3))
    status = np.array(["ok"] * len(t_est), object)
    status[::10] = "underdetermined: 4 angles, need 6"
    poses = PoseTable(np.arange(len(t_est)), t_est, np.array(["n"] * len(t_est), object), status,
                      np.where((status == "ok")[:, None], p_est, np.nan),
                      np.tile([1.0, 0, 0, 0], (len(t_est), 1)), np.full(len(t_est), 12))
    # the mocap: its own world (rotated, shifted), its own clock (truth = ours + offset),
    # 100 Hz, starts late and has a gap; no orientation
    r_w = Rotation.from_rotvec([0.1, -0.2, 1.3])
    t_w = np.array([2.0, -1.0, 0.5])
    t_mc = np.arange(1.0, 9.0, 0.01) + offset
    t_mc = t_mc[(t_mc < gap[0] + offset) | (t_mc > gap[1] + offset)]
    p_mc = r_w.apply(trajectory(t_mc - offset)) + t_w
    path = tmp_path / "mocap.truth.csv"
    with path.open("w") as f:
        f.write("t_s,node,x_m,y_m,z_m,qw,qx,qy,qz\n")
        for t, p in zip(t_mc, p_mc):
            f.write(f"{t:.6f},n,{p[0]:.6f},{p[1]:.6f},{p[2]:.6f},,,,\n")
    return poses, path, r_w, t_w


def test_rigid_transform_recovers_a_known_one():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    r = Rotation.from_rotvec([0.3, 2.0, -0.5])
    r_fit, t_fit = rigid_transform(src, r.apply(src) + [1, 2, 3])
    assert (r_fit * r.inv()).magnitude() < 1e-9 and np.allclose(t_fit, [1, 2, 3])


def test_position_only_truth_registered_aligned_and_gaps_respected(tmp_path):
    poses, path, r_w, t_w = make(tmp_path)
    truth = read_truth(path)
    assert np.isnan(truth.nodes["n"][2]).all()
    off = align_clocks(poses, truth)
    assert off == pytest.approx(0.37, abs=2e-3)
    r = score(poses, truth, align=True)
    assert r["registration"]["applied"]
    reg = Rotation.from_quat(np.roll(r["registration"]["quat_wxyz"], -1))
    assert np.degrees((reg * r_w.inv()).magnitude()) < 0.2
    n = r["nodes"]["n"]
    # 1 mm per-axis noise: Euclidean ~1.6 mm mean; jitter ~ sqrt(2) * 1.7 mm
    assert 1.0 < n["euclidean_mm"]["mean"] < 2.2 and n["euclidean_mm"]["max"] < 6
    assert 1.5 < n["jitter_mm"] < 3.5
    assert n["ok_fraction"] == pytest.approx(0.9)
    # never extrapolated past the truth's ends (it covers 1..9 s of 0..10 s) nor across its
    # 0.5 s gap: those estimates are counted, not scored
    ok = poses.status == "ok"
    t = poses.t_s
    assert n["unscored"]["outside_truth"] == int((ok & ((t < 1.0 - 1e-3) | (t > 8.99 + 1e-3))).sum())
    # (the gap's edges are the samples either side of it, 10 ms beyond 4.0 and 4.5 s)
    assert int((ok & (t > 4.0) & (t < 4.5)).sum()) <= n["unscored"]["in_truth_gap"] \
        <= int((ok & (t > 3.99) & (t < 4.51)).sum())
    assert n["alpha"]["mae_deg"] is None and n["rotation"]["mae_deg"] is None
    # without --align the 0.37 s offset shows as a large error
    r0 = score(poses, truth)
    assert r0["nodes"]["n"]["euclidean_mm"]["median"] > 50


def test_cli_score_position_only(tmp_path):
    from lighthouse.formats import write_poses
    poses, path, _, _ = make(tmp_path)
    write_poses(tmp_path / "P.csv", poses)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    run = subprocess.run([sys.executable, "-m", "lhtwin.cli", "score", tmp_path / "P.csv",
                          "--truth", path, "--align", "--max-gap-s", "0.05", "--json",
                          tmp_path / "s.json"], env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "clocks aligned" in run.stdout and "registered" in run.stdout
    assert "jitter" in run.stdout


def test_marker_offset_fitted_when_the_node_turns(tmp_path):
    """A marker cluster 4 cm from the node origin: fitted, and the error drops to the noise."""
    rng = np.random.default_rng(4)
    t = np.arange(0, 6, 1 / 30)
    p = trajectory(t)
    rots = Rotation.from_rotvec(np.stack([0.4 * np.sin(t), 0.3 * np.cos(1.3 * t), t], axis=1))
    lever = np.array([0.03, -0.02, 0.02])
    poses = PoseTable(np.arange(len(t)), t, np.array(["n"] * len(t), object),
                      np.array(["ok"] * len(t), object), p + rng.normal(0, 5e-4, p.shape),
                      np.roll(rots.as_quat(), 1, axis=1), np.full(len(t), 12))
    r_w, t_w = Rotation.from_rotvec([0, 0, 0.7]), np.array([1.0, 0.0, -0.3])
    marker = r_w.apply(p + rots.apply(lever)) + t_w
    path = tmp_path / "m.truth.csv"
    with path.open("w") as f:
        f.write("t_s,node,x_m,y_m,z_m\n")
        for ti, m in zip(t, marker):
            f.write(f"{ti:.6f},n,{m[0]:.6f},{m[1]:.6f},{m[2]:.6f}\n")
    truth = read_truth(path)
    plain = score(poses, truth)["nodes"]["n"]["euclidean_mm"]["median"]
    r = score(poses, truth, marker_offset="fit")
    got = np.array(r["marker_offset"]["node_frame_m"]["n"])
    assert np.linalg.norm(got - lever) < 1e-3
    assert r["nodes"]["n"]["euclidean_mm"]["median"] < 1.5 < plain
    # a node that does not turn: the offset cannot be told from the translation, and is not
    still = PoseTable(poses.cycle, t, poses.node, poses.status, poses.position,
                      np.tile([1.0, 0, 0, 0], (len(t), 1)), poses.n_angles)
    r2 = score(still, truth, marker_offset="fit")
    assert r2["marker_offset"]["node_frame_m"]["n"] is None and "note" in r2["marker_offset"]
