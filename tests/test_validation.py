"""lhtwin validate: suites, thresholds, baselines, JUnit/JSON, the figure registry and its doc,
and the same figures serially and on a real local Dask cluster."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from junitparser import Failure, JUnitXml

from experiments import validation as V
from experiments import validation_output as O
from experiments.validate import run_validation
from experiments import validation_suite as S
from experiments import validation_figures as reg
from lighthouse.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
REC = ROOT.parent / "shared" / "data" / "libsurvive-lh1" / "hmd.rec.gz"

TINY = f"""
[suite]
name = "tiny"
[tolerance]
relative = 0.02
absolute = 1e-6

[[case]]
name = "jig_a"
scene = "{ROOT / 'scenes' / 'jig.toml'}"
jig_pose = "a"
seconds = 0.6
seed = 1
[case.max]
"node.rotation.rmse_deg" = 4
angles_wrong = 0
[case.min]
ok_fraction = 0.9

[[case]]
name = "jig_b_sync_drop"
scene = "{ROOT / 'scenes' / 'jig.toml'}"
jig_pose = "b"
seconds = 0.6
seed = 2
[case.faults]
sync_drop_p = 0.3
lost_bursts = [3, 5, 20]
[case.max]
"*.X.mae_mm" = 100
"""


def write(tmp_path, text, name="suite.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    suite = V.load_suite(write(d, TINY))
    return suite, V.run_suite(suite)


def deterministic(figs: dict) -> dict:
    return {k: v for k, v in figs.items() if reg.figure_of(k).deterministic}


def test_tiny_suite_passes_and_reports_every_figure(tiny):
    suite, res = tiny
    assert res.passed, res.failures()
    doc = O.result_json(res)
    assert set(doc["cases"]) == {"jig_a", "jig_b_sync_drop"}
    for c in doc["cases"].values():
        assert c["passed"] is True and c["failed"] == [] and c["error"] is None
        for k in c["figures"]:
            reg.figure_of(k)                     # every reported figure is a registered one
    f = doc["cases"]["jig_a"]["figures"]
    assert f["decoder.pulses_in"] > 0 and f["angles_decoded"] > 0 and f["node.ok"] > 0
    assert 0.9 < f["angles_fraction"] <= 1.0 and f["angles_wrong"] == 0
    assert f["node.X.mae_mm"] is not None and f["estimate_realtime_factor"] > 0
    # the record edit happened: bursts of records lost, the decoder saw fewer pulses
    g = doc["cases"]["jig_b_sync_drop"]["figures"]
    assert g["decoder.pulses_in"] < g["sweeps_simulated"] * 3


def test_impossible_threshold_fails_with_named_case(tmp_path):
    """A copy of the suite with one threshold made impossible exits non-zero, and its JUnit
    names that case as failed (the interface contract)."""
    bad = TINY.replace('"*.X.mae_mm" = 100', '"*.X.mae_mm" = 0')
    suite = write(tmp_path, bad)
    junit, js = tmp_path / "v.xml", tmp_path / "v.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "lhtwin.cli", "validate", str(suite), "--workers",
                        "0", "--junit", str(junit), "--json", str(js)], env=env,
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert "FAILED jig_b_sync_drop: node.X.mae_mm = " in r.stdout
    assert "above the threshold max 0" in r.stdout
    xml = JUnitXml.fromfile(str(junit))
    failed = {tc.name for ts in xml for tc in ts if any(isinstance(x, Failure) for x in tc.result)}
    assert failed == {"jig_b_sync_drop.max"}
    cases = {tc.name for ts in xml for tc in ts}
    assert {"jig_a.max", "jig_a.min", "jig_b_sync_drop.max"} <= cases
    doc = json.loads(js.read_text())
    assert doc["cases"]["jig_a"]["passed"] is True
    c = doc["cases"]["jig_b_sync_drop"]
    assert c["passed"] is False and c["failed"][0]["figure"] == "node.X.mae_mm"
    assert c["failed"][0]["limit"] == 0 and c["failed"][0]["value"] > 0


def test_baseline_holds_and_catches_a_worse_estimator(tmp_path, tiny):
    suite, res = tiny
    base = O.baseline_json(res)
    assert set(base["cases"]["jig_a"]["figures"]) == set(res.results[0]["figures"])
    # the same suite again: identical figures (deterministic for a fixed seed), baseline passes
    again = V.run_suite(suite, baseline={k: c["figures"] for k, c in base["cases"].items()})
    assert again.passed, again.failures()
    for a, b in zip(res.results, again.results):
        assert deterministic(a["figures"]) == deterministic(b["figures"])
    # the paper's likelihood without the calibration correction: worse, caught by the baseline
    worse = V.load_suite(write(tmp_path, TINY.replace('seed = 1\n', 'seed = 1\n[case.estimator]\n'
                                                     'calibrated = false\n', 1)))
    r = V.run_suite(worse, baseline={k: c["figures"] for k, c in base["cases"].items()})
    fails = r.verdicts["jig_a"]["failed"]
    assert not r.verdicts["jig_a"]["passed"] and r.verdicts["jig_b_sync_drop"]["passed"]
    # (worse poses, or none ok at all where the estimator's consistency test rejects them)
    assert any(f["group"] == "baseline" and "mae_mm" in f["figure"] for f in fails)
    assert any(("worse than the baseline" in f["message"] or "has no value, the baseline has"
                in f["message"]) for f in fails)


def test_baseline_direction_and_tolerance():
    fig = reg.figure_of("node.X.mae_mm")
    assert V.worsening(fig, 11.0, 10.0) == 1.0 and V.worsening(fig, 9.0, 10.0) == -1.0
    hi = reg.figure_of("ok_fraction")
    assert V.worsening(hi, 0.9, 1.0) == pytest.approx(0.1)
    z = reg.figure_of("node.X.bias_mm")
    assert V.worsening(z, -3.0, 2.0) == 1.0
    assert S.Tolerance(0.1, 0.5).allowed(-10.0) == pytest.approx(1.5)


def test_write_baseline_refuses_to_overwrite_the_one_it_reads(tmp_path):
    suite = write(tmp_path, TINY)
    (tmp_path / "b.json").write_text('{"format": "lhtwin-validation-baseline", "cases": {}}')
    with pytest.raises(InputError, match="baseline being compared"):
        run_validation(suite, baseline=tmp_path / "b.json", write_baseline=tmp_path / "b.json",
                         workers=0, quiet=True)
    assert (tmp_path / "b.json").read_text().startswith('{"format"')


def test_serial_and_dask_cluster_give_the_same_figures(tiny, tmp_path):
    """The tiny suite on a real local cluster of 2 worker processes, reached through its
    scheduler address as `lhtwin validate --scheduler` does: the same figures as serially."""
    import logging
    from distributed import LocalCluster
    suite, res = tiny
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.ERROR) as lc:
        code = run_validation(suite.path, scheduler=lc.scheduler_address,
                                json_path=tmp_path / "v.json", quiet=True)
    assert code == 0
    par = json.loads((tmp_path / "v.json").read_text())["cases"]
    for r in res.results:
        assert deterministic(par[r["name"]]["figures"]) == deterministic(r["figures"])


@pytest.mark.parametrize("edit, field", [
    (('"node.rotation.rmse_deg" = 4', '"node.rotation.rmse_dg" = 4'), "case[0].max.node.rotation.rmse_dg"),
    (('"node.rotation.rmse_deg" = 4', '"knee.rotation.rmse_deg" = 4'), "case[0].max.knee.rotation.rmse_deg"),
    (("angles_wrong = 0", '"libsurvive.matched_fraction" = 1'), "case[0].max.libsurvive.matched_fraction"),
    (("seed = 1\n", "seed = 1\nsecnds = 2\n"), "case[0].secnds"),
    (("sync_drop_p = 0.3", "sync_drop = 0.3"), "case[1].faults.sync_drop"),
    (("sync_drop_p = 0.3", "sync_drop_p = 1.3"), "case[1].faults.sync_drop_p"),
    (("seed = 1\n", "seed = 1\n[case.noise]\nsweep_sigma = 1\n"), "case[0].noise.sweep_sigma"),
    (("seed = 1\n", "seed = 1\n[case.estimator]\nstage = \"ekf\"\n"), "case[0].estimator.stage"),
    (("relative = 0.02", "relativ = 0.02"), "tolerance.relativ"),
    (("seed = 1\n", "seed = 1\n[case.estimator]\nstage = \"track\"\nsolver = \"lm\"\n"),
     "case[0].estimator.solver"),
])
def test_unknown_names_are_errors(tmp_path, edit, field):
    path = write(tmp_path, TINY.replace(*edit, 1))
    with pytest.raises(InputError) as e:
        V.load_suite(path)
    assert e.value.path == str(path) and e.value.field == field


def test_registry_names_every_score_figure(tmp_path):
    """Every numeric per-node leaf of `lhtwin score`'s JSON is a registered figure, and every
    registered score figure is one of them (a new score key cannot be dropped silently)."""
    from evaluation.score import Uncertainty, score
    from estimator.nodes import estimate_nodes, masks_of
    from experiments.common import capture_and_decode
    from lighthouse import config
    from lighthouse.pipeline import group_measurements
    scene = config.load_scene(ROOT / "scenes" / "jig.toml")
    cap, dec, truth, sim, _ = capture_and_decode(scene, 0.3, 0, tmp_path, "s", jig_pose="a")
    groups = group_measurements(dec.angles, cap.rig, cap.stations)
    poses = estimate_nodes(groups, cap.rig, cap.stations)
    sc = score(poses, truth, Uncertainty(cap.rig, cap.stations, 65e-6, masks_of(groups)))
    leaves = {}
    V._flatten("", sc["nodes"]["node"], leaves)
    pipeline = {f.name for f in reg._pipeline_node_figures()}
    assert set(leaves) == set(reg.NODE_FIGURES) - pipeline
    assert set(V.score_figures(sc)) == {f"node.{k}" for k in leaves}


def test_doc_lists_every_figure():
    text = (ROOT / "docs" / "validation.md").read_text()
    assert V.__doc__ and reg.doc_section(text) == reg.markdown()
    for name in reg.CASE_FIGURES:
        assert f"`{name}`" in text
    for name in reg.NODE_FIGURES:
        assert f"`NODE.{name}`" in text


def test_default_suite_loads_and_covers_the_brief():
    suite = V.load_suite(ROOT / "validation" / "default.toml")
    names = [c.name for c in suite.cases]
    kinds = {c.kind for c in suite.cases}
    assert {"jig_a", "jig_b", "jig_c"} <= set(names) and kinds == {reg.TWIN, reg.LIBSURVIVE}
    motions = {Path(c.motion).stem for c in suite.cases if c.motion}
    assert motions == {p.stem for p in (ROOT / "scenes" / "motions").glob("*.toml")}
    assert sum(c.name.startswith("fault_") for c in suite.cases) >= 12
    assert all(c.max or c.min for c in suite.cases)


@pytest.mark.skipif(not REC.is_file(), reason="real capture not present")
def test_libsurvive_case(tmp_path):
    text = f"""
[[case]]
name = "real"
kind = "libsurvive"
recording = "{os.path.relpath(REC, tmp_path)}"
[case.min]
"libsurvive.matched_fraction" = 1.0
[case.max]
"libsurvive.decoded_conflicting" = 0
"""
    res = V.run_suite(V.load_suite(write(tmp_path, text)))
    assert res.passed, res.failures()
    f = res.results[0]["figures"]
    assert f["libsurvive.reference"] > 20000 and f["decoder.pulses_in"] > 40000


def test_report_and_junit_of_a_case_that_did_not_run(tmp_path, tiny, monkeypatch):
    """A case that raises fails (JUnit error, JSON error text) without stopping the suite; the
    report has a table row and a figure for every case that ran."""
    suite, res = tiny

    def broken(case, work):
        if case.name == "jig_a":
            raise RuntimeError("the twin fell over")
        return real(case, work)
    real = V._run_twin
    monkeypatch.setattr(V, "_run_twin", broken)
    r = V.run_suite(suite)
    assert not r.verdicts["jig_a"]["passed"] and r.verdicts["jig_b_sync_drop"]["passed"]
    assert "the twin fell over" in r.verdicts["jig_a"]["failed"][0]["message"]
    O.write_junit(r, tmp_path / "j.xml")
    xml = JUnitXml.fromfile(str(tmp_path / "j.xml"))
    by_name = {tc.name: tc for ts in xml for tc in ts}
    assert by_name["jig_a.run"].result[0].message.startswith("jig_a: the case did not run")
    md = O.write_report(res, tmp_path / "rep")
    text = md.read_text()
    assert "| jig_a | yes |" in text and "| jig_b_sync_drop | yes |" in text
    assert (tmp_path / "rep" / "jig_a.png").stat().st_size > 10_000


@pytest.mark.skipif(not REC.is_file(), reason="real capture not present")
def test_pose_figures_need_poses(tmp_path):
    path = write(tmp_path, f"""
[[case]]
name = "real"
kind = "libsurvive"
recording = "{REC}"
[case.max]
"libsurvive.pose_position_diff_median_mm" = 5
""")
    with pytest.raises(InputError) as e:
        V.load_suite(path)
    assert e.value.field == "case[0].max.libsurvive.pose_position_diff_median_mm"
    assert "poses = true" in e.value.message


def test_confident_wrong_definition():
    """ok and more than 10 deg, or more than 5 of its own sigmas (any of p, phi), from the
    truth: wrong; the same error with a covariance that owns up to it: not; not ok: never."""
    import numpy as np
    from scipy.spatial.transform import Rotation
    from lighthouse.formats import PoseTable, TruthTrack
    from lighthouse.geometry import rotation_to_quat_wxyz
    truth = TruthTrack({"n": (np.array([0.0, 10.0]), np.zeros((2, 3)),
                              np.tile([1.0, 0, 0, 0], (2, 1)))})
    q_off = rotation_to_quat_wxyz(Rotation.from_euler("z", 20, degrees=True))
    small = np.diag([1e-8] * 6)            # sigma 0.1 mm / 0.006 deg
    broad = np.diag([1.0] * 6)
    pos = np.array([[0, 0, 0], [0.001, 0, 0], [0.001, 0, 0], [0, 0, 0]], float)
    quat = np.array([q_off, [1, 0, 0, 0], [1, 0, 0, 0], q_off], float)
    poses = PoseTable(cycle=np.arange(4), t_s=np.array([1.0, 2, 3, 4]),
                      node=np.array(["n"] * 4, dtype=object),
                      status=np.array(["ok", "ok", "ok", "underdetermined"], dtype=object),
                      position=pos, quat_wxyz=quat, n_angles=np.full(4, 12),
                      cov=np.stack([broad, small, broad, broad]))
    ok = poses.status == "ok"
    assert V._confident_wrong(poses, truth, ok) == 2          # 20 deg off; 10 sigma off
    assert V._confident_wrong(poses, truth, ok & (np.arange(4) == 2)) == 0
