"""Scoring against the CRLB: rmse/std over the bound per DoF and NEES (evaluation/score.py), from
memory and through `lhtwin score` with and without the sidecars."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from estimator import Prior  # noqa: E402
from estimator.api import estimate_batch  # noqa: E402
from estimator.bench import jig_truth  # noqa: E402
from lighthouse.formats import PoseTable, TruthTrack  # noqa: E402
from lighthouse.geometry import rotation_to_quat_wxyz  # noqa: E402
from lighthouse.config import load_scene  # noqa: E402
from evaluation.score import DOFS, Uncertainty, score  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

MODEL, POSES, NOISE = jig_truth()
SCENE = load_scene(ROOT / "scenes" / "jig.toml")


def synthetic_run(k=1, n=300, seed=3, drop=None):
    _, p, R = POSES[k]
    rng = np.random.default_rng(seed)
    a = np.stack([MODEL.measurement_from_pose(p, R, NOISE, rng) for _ in range(n)])
    if drop is not None:
        a[:, drop[0], drop[1], drop[2]] = np.nan
    ests = estimate_batch(a, MODEL, sigma=NOISE, prior=Prior.none())
    poses = PoseTable(np.arange(n), np.arange(n) / 30.0, np.array(["node"] * n, object),
                      np.array([e.status for e in ests], object),
                      np.array([e.position for e in ests]), np.array([e.quat_wxyz for e in ests]),
                      np.array([e.n_angles for e in ests]))
    truth = TruthTrack({"node": (np.array([0.0]), p[None],
                                 rotation_to_quat_wxyz(Rotation.from_matrix(R))[None])})
    masks = {"node": {i: ~np.isnan(a[i]) for i in range(n)}}
    return poses, truth, masks


def test_ratios_near_one_and_nees_near_six():
    poses, truth, masks = synthetic_run()
    r = score(poses, truth, Uncertainty(SCENE.rig, SCENE.stations, NOISE, masks))
    node = r["nodes"]["node"]
    for dof in DOFS:
        # 300 trials: the ratio of a sample sd has a relative sd of ~4 %
        assert 0.85 < node[dof]["rmse_over_crlb"] < 1.15, (dof, node[dof])
        assert 0.85 < node[dof]["std_over_crlb"] < 1.15, (dof, node[dof])
    assert abs(node["nees_mean"] - 6) < 0.8, node["nees_mean"]
    assert r["uncertainty"]["available"]


def test_missing_angles_use_the_masks():
    poses, truth, masks = synthetic_run(k=0, n=200, drop=(1, 0, 1))
    r = score(poses, truth, Uncertainty(SCENE.rig, SCENE.stations, NOISE, masks))
    full = score(poses, truth, Uncertainty(SCENE.rig, SCENE.stations, NOISE, None))
    node = r["nodes"]["node"]
    assert all(0.8 < node[d]["rmse_over_crlb"] < 1.2 for d in DOFS)
    # without the masks the incomplete measurements cannot be scored against the bound
    assert full["nodes"]["node"]["X"]["rmse_over_crlb"] is None
    assert "angles" in full["nodes"]["node"]["crlb_note"]


def test_ratios_null_with_a_reason():
    poses, truth, _ = synthetic_run(n=20)
    r = score(poses, truth)
    assert r["nodes"]["node"]["X"]["rmse_over_crlb"] is None
    assert r["nodes"]["node"]["nees_mean"] is None
    assert not r["uncertainty"]["available"] and r["uncertainty"]["reason"]
    r = score(poses, truth, Uncertainty(SCENE.rig, SCENE.stations, 0.0))
    assert "noise-free" in r["uncertainty"]["reason"]
    # the existing keys are unchanged
    assert {"mae_mm", "std_mm"} <= set(r["nodes"]["node"]["X"])


def lhtwin(*args):
    return subprocess.run([sys.executable, "-m", "lhtwin.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def noisy_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("score")
    cap = d / "run.lhc"
    assert lhtwin("simulate", ROOT / "scenes" / "jig.toml", "-o", cap, "--seconds", "6",
                  "--seed", "4", "--pose", "a").returncode == 0
    r = lhtwin("decode", cap, "-o", d / "run.angles.csv")
    assert r.returncode == 0, r.stderr
    r = lhtwin("estimate", d / "run.angles.csv", "-o", d / "run.poses.csv")
    assert r.returncode == 0, r.stderr
    assert "ootx" in r.stdout            # the calibration came from the decoded OOTX
    return d


def test_cli_score_json_from_sidecars(noisy_run):
    d = noisy_run
    r = lhtwin("score", d / "run.poses.csv", "--truth", d / "run.truth.csv", "--json", d / "s.json")
    assert r.returncode == 0, r.stderr
    res = json.loads((d / "s.json").read_text())
    node = res["nodes"]["node"]
    for dof in DOFS:
        assert node[dof]["rmse_over_crlb"] is not None and node[dof]["std_over_crlb"] is not None
        # (not ~1 here: the last cycle of the capture lacks an azimuth, and the station and
        # rig errors of this run bias that weaker geometry differently)
        assert node[dof]["std_over_crlb"] > 0
    assert node["nees_mean"] > 0
    assert res["uncertainty"]["angle_noise_sigma_rad"] == pytest.approx(65e-6)
    assert "rmse/crlb" in r.stdout


def test_cli_score_without_sidecars_and_with_options(noisy_run, tmp_path):
    d = noisy_run
    shutil.copy(d / "run.poses.csv", tmp_path / "p.csv")
    shutil.copy(d / "run.truth.csv", tmp_path / "t.csv")
    r = lhtwin("score", tmp_path / "p.csv", "--truth", tmp_path / "t.csv", "--json",
               tmp_path / "s.json")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "s.json").read_text())
    assert res["nodes"]["node"]["X"]["rmse_over_crlb"] is None
    assert "rig" in res["uncertainty"]["reason"]
    r = lhtwin("score", tmp_path / "p.csv", "--truth", tmp_path / "t.csv", "--json",
               tmp_path / "s2.json", "--rig", ROOT / "scenes" / "rigs" / "hardware_stack.toml",
               "--stations", ROOT / "scenes" / "stations" / "jig_2stations.toml",
               "--sigma-rad", "65e-6")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "s2.json").read_text())
    assert res["nodes"]["node"]["Y"]["std_over_crlb"] is not None
