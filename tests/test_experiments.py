"""Solver selection, the batched paths and the experiments' outputs (paper_table.json keys,
efficiency, sigma sweep), with few trials."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from estimator import Measurement, MeasurementModel, estimate  # noqa: E402
from estimator.api import estimate_batch  # noqa: E402
from estimator.bench import jig_truth  # noqa: E402
from estimator.initial import triangulation_start, triangulation_starts  # noqa: E402
from lhtwin.cli import build_parser  # noqa: E402
from lighthouse.geometry import quat_wxyz_to_rotation  # noqa: E402
from evaluation.score import DOFS  # noqa: E402

MODEL, POSES, NOISE = jig_truth()
JIG = ROOT / "scenes" / "jig.toml"


def noisy(n_per_pose=20, seed=2):
    rng = np.random.default_rng(seed)
    return np.stack([MODEL.measurement_from_pose(p, R, NOISE, rng)
                     for _ in range(n_per_pose) for _, p, R in POSES])


def test_fused_model_equals_the_generic_one():
    for model in (MODEL, MeasurementModel(MODEL.node, MODEL.stations, calibrated=False)):
        ps = np.stack([p for _, p, _ in POSES])
        rs = np.stack([r for _, _, r in POSES])
        c, j = model.predict_with_jacobian(ps, rs)
        c0, j0 = model.predict_with_jacobian_generic(ps, rs)
        np.testing.assert_allclose(c, c0, atol=1e-15)
        np.testing.assert_allclose(j, j0, atol=1e-13)
        np.testing.assert_allclose(model.predict(ps, rs), model.predict_generic(ps, rs), atol=1e-15)


def test_batched_starts_and_estimates_equal_the_single_ones():
    a = noisy()
    a[3, 0, 0, 0] = np.nan           # one angle missing
    a[4, 1, 1, :] = np.nan           # a station lost by one photodiode
    a[5, :, 1, :] = np.nan           # one station only: multi-start, done one at a time
    ok, p0, r0 = triangulation_starts(MODEL, a)
    for i in range(len(a)):
        s = triangulation_start(MODEL, a[i])
        assert (s is not None) == ok[i]
        if s is not None:
            assert np.abs(s.position - p0[i]).max() < 1e-9
    eb = estimate_batch(a, MODEL)
    for i in range(len(a)):
        es = estimate(Measurement("node", i, 0.0, a[i]), MODEL, solver="lm")
        assert eb[i].status == es.status
        assert np.abs(eb[i].position - es.position).max() < 1e-12
        # the batch's covariance from the solver's last evaluated Jacobian, one unevaluated
        # step (lm.GN_LAMBDA, its cost within COST_RTOL) before the pose: measured at most
        # 1.5e-5 relative, 6e-12 absolute (entries up to ~1e-6)
        np.testing.assert_allclose(eb[i].covariance, es.covariance, rtol=1e-5,
                                   atol=1e-4 * np.abs(es.covariance).max())
    assert eb[0].note == "batched" and eb[5].note != "batched"


def test_nelder_mead_and_lm_reach_the_same_optimum_through_estimate_nodes(tmp_path):
    from estimator.nodes import estimate_nodes
    from lighthouse.config import load_scene
    from lighthouse.pipeline import NodeMeasurements
    sc = load_scene(JIG)
    a = noisy(2)
    g = {"node": NodeMeasurements("node", np.arange(len(a)), np.arange(len(a)) / 30.0, a)}
    lm = estimate_nodes(g, sc.rig, sc.stations, solver="lm")
    nm = estimate_nodes(g, sc.rig, sc.stations, solver="nelder-mead")
    assert (lm.status == "ok").all() and (nm.status == "ok").all()
    assert np.abs(lm.position - nm.position).max() < 1e-6
    ra, rb = quat_wxyz_to_rotation(lm.quat_wxyz), quat_wxyz_to_rotation(nm.quat_wxyz)
    assert (ra * rb.inv()).magnitude().max() < 1e-6


def test_lm_is_the_default_and_nelder_mead_stays():
    p = build_parser()
    assert p.parse_args(["estimate", "a.csv", "-o", "p.csv"]).solver == "lm"
    assert p.parse_args(["paper", "--out", "x"]).solver == "lm"
    assert p.parse_args(["paper", "--out", "x", "--solver", "nelder-mead"]).solver == "nelder-mead"
    r = subprocess.run([sys.executable, "-m", "lhtwin.cli", "paper", "--help"], cwd=ROOT,
                       capture_output=True, text=True)
    assert "nelder-mead" in r.stdout and "baseline" in r.stdout
    assert "--no-calibration-correction" in r.stdout


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    from experiments.paper import run_paper
    out = tmp_path_factory.mktemp("paper")
    run_paper(JIG, measurements=40, out_dir=out, quiet=True)
    return out


def test_paper_table_keys(paper_run):
    table = json.loads((paper_run / "paper_table.json").read_text())
    assert set(table) == {"a", "b", "c"}
    for pose, row in table.items():
        assert set(row) == set(DOFS) | {"nees_mean"}
        for k, dof in enumerate(DOFS):
            u = "mm" if k < 3 else "deg"
            assert set(row[dof]) == {f"mae_{u}", f"std_{u}", "rmse_over_crlb", "std_over_crlb"}
            assert all(isinstance(v, float) for v in row[dof].values())
        assert row["nees_mean"] > 6        # every error source on: biased, so far above 6
    details = json.loads((paper_run / "paper_details.json").read_text())
    assert details["solver"] == "lm" and details["angle_noise_sigma_rad"] == 65e-6
    assert details["likelihood_sigma_deg"] == 2.5


def test_paper_files_score_on_their_own(paper_run):
    from lighthouse.formats import read_poses, read_truth
    from evaluation.score import load_uncertainty, score
    table = json.loads((paper_run / "paper_table.json").read_text())
    poses = paper_run / "pose_b.poses.csv"
    truth = paper_run / "pose_b.truth.csv"
    r = score(read_poses(poses), read_truth(truth), load_uncertainty(poses, truth))
    node = r["nodes"]["node"]
    for dof in DOFS:
        assert node[dof]["std_over_crlb"] == pytest.approx(table["b"][dof]["std_over_crlb"],
                                                           rel=1e-6)
    assert node["nees_mean"] == pytest.approx(table["b"]["nees_mean"], rel=1e-3)


def test_efficiency_small(tmp_path):
    from experiments.efficiency import run_efficiency
    r = run_efficiency(JIG, trials=150, out_dir=tmp_path, quiet=True)
    for key in ("rmse_over_crlb_noise_only", "std_over_crlb_default"):
        # 150 trials: the ratio of a sample sd has a relative sd of ~6 %
        assert 0.85 < r[key]["mean"] < 1.12, r[key]
        assert r[key]["max"] < 1.3, r[key]
    for v in r["rmse_over_crlb_noise_only"]["nees_mean"].values():
        assert 4.5 < v < 7.5


def test_sigma_sweep_small(tmp_path):
    from experiments.sigma_sweep import run_sigma_sweep
    sig = (65e-6, np.radians(2.5))
    r = run_sigma_sweep(JIG, measurements=30, out_dir=tmp_path, sigmas=sig, quiet=True)
    a = r["cases"]["a"]["rows"]
    # tilt 0: inside the cone, neither sigma nor the prior moves the pose
    for row in a[1:]:
        for d in DOFS:
            assert row["mae"][d] == pytest.approx(a[0]["mae"][d], rel=1e-6, abs=1e-9)
    # the Laplace covariance scales with sigma (no active prior)
    assert a[0]["laplace_over_crlb"] == pytest.approx(1.0, rel=0.02)
    assert a[1]["laplace_over_crlb"] == pytest.approx(np.radians(2.5) / 65e-6, rel=0.02)
    t = {(x["prior"], x["sigma_rad"]): x for x in r["cases"]["b_tilt65"]["rows"]}
    # outside the cone the prior pulls the tilt towards the cone the more, the broader sigma
    assert t[(True, sig[1])]["mae"]["alpha"] > 3.0 > 1.0 > t[(True, sig[0])]["mae"]["alpha"]
    assert t[(False, sig[1])]["mae"]["alpha"] == pytest.approx(t[(False, sig[0])]["mae"]["alpha"],
                                                               rel=1e-6)
