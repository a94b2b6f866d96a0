"""Station self-calibration (estimator/stations.py): the model is the estimator's, the solver
is tested against scipy's, and a short twin capture gives back the true stations in the
documented gauge."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from estimator.model import MeasurementModel
from estimator.nodes import stations_with_ootx
from estimator.stations import (BundleModel, NormalSolver, calibrate_stations, observations,
                                rigid_body, solve_bundle)
from experiments.common import capture_and_decode
from experiments.station_calibration import SCENES
from lighthouse import config
from lighthouse.formats import AngleTable

ROOT = Path(__file__).resolve().parents[1]
SECONDS = 17.0          # the three rests and 3 s of carrying


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal")
    scene = config.load_scene(SCENES / "calibration_jig.toml")
    cap, dec, truth, sim, _ = capture_and_decode(scene, SECONDS, 3, out, "cal")
    stations, _ = stations_with_ootx(cap.stations, dec.ootx)
    return {"out": out, "cap": cap, "dec": dec, "truth": truth, "sim": sim,
            "stations": stations}


@pytest.fixture(scope="module")
def calibrated(capture):
    c = capture
    return calibrate_stations(c["dec"].angles, c["cap"].rig, c["stations"])


def _synthetic(n=6, seed=1, near=False):
    """Observations of the bar at n static poses from two stations, from the model itself
    (near: poses a few mm and tenths of a degree apart, as neighbouring samples are)."""
    rng = np.random.default_rng(seed)
    rig = config.load_rig(SCENES / "rigs" / "calibration_bar.toml")
    stations = config.load_stations(SCENES / "stations" / "jig_2stations.toml")
    node = rigid_body(rig)
    pos = np.column_stack([rng.uniform(-0.3, 0.8, n), rng.uniform(-0.2, 0.9, n),
                           rng.uniform(0.3, 1.2, n)])
    eul = np.column_stack([rng.uniform(5, 30, n), rng.uniform(-10, 10, n), rng.uniform(-40, 40, n)])
    if near:
        pos = pos[0] + np.cumsum(rng.normal(0, 0.005, (n, 3)), axis=0)
        eul = eul[0] + np.cumsum(rng.normal(0, 0.3, (n, 3)), axis=0)
    rot = Rotation.from_euler("xyz", eul, degrees=True)
    model = MeasurementModel(node, stations)
    ang = model.predict(pos, rot.as_matrix())                  # (n, P, S, 2)
    k, p, s, r = np.nonzero(np.isfinite(ang))
    names = np.array([pd.name for pd in node.photodiodes], dtype=object)
    table = AngleTable(k.astype(np.int64), k / 30.0 + 0.0, np.array([stations[i].name for i in s],
                       dtype=object), r, names[p], ang[k, p, s, r])
    return table, rig, stations, pos, rot.as_matrix(), ang


def test_bundle_model_is_the_estimators_model():
    table, rig, stations, pos, rot, ang = _synthetic()
    obs = observations(table, rig, stations)
    model = BundleModel(obs)
    st_pos = np.array([s.pose.position for s in stations])
    st_rot = np.array([s.pose.rotation.as_matrix() for s in stations])
    res = model.predict(st_pos, st_rot, pos, rot, jacobian=False)
    assert np.max(np.abs(res)) < 1e-12                 # the angles came from MeasurementModel


def test_bundle_jacobian_matches_finite_differences():
    table, rig, stations, pos, rot, _ = _synthetic(n=3, near=True)
    obs = observations(table, rig, stations)
    # put the angles at different times within their cycles so that interpolation is used
    obs = replace(obs, t=obs.t + np.linspace(-0.012, 0.012, len(obs.t)))
    model = BundleModel(obs)
    st_pos = np.array([s.pose.position for s in stations])
    st_rot = np.array([s.pose.rotation.as_matrix() for s in stations])
    _, jac = model.predict(st_pos, st_rot, pos, rot)
    jac = jac.toarray()
    h = 1e-7
    S = len(stations)
    for col in range(jac.shape[1]):
        d = np.zeros(jac.shape[1])
        d[col] = h
        inc = d.reshape(-1, 6)
        sp_ = st_pos + inc[:S, :3]
        sr_ = Rotation.from_rotvec(inc[:S, 3:]).as_matrix() @ st_rot
        rp_ = pos + inc[S:, :3]
        rr_ = Rotation.from_rotvec(inc[S:, 3:]).as_matrix() @ rot
        num = (model.predict(sp_, sr_, rp_, rr_, jacobian=False)
               - model.predict(st_pos, st_rot, pos, rot, jacobian=False)) / h
        # the interpolated rig rotation's derivative is first order in the turn between the
        # samples (here tenths of a degree): a small relative error
        scale = np.abs(jac[:, col]).max()
        tol = 1e-6 if (col % 6) < 3 or col < 6 * S else 5e-3        # position/station: exact
        assert np.abs(num - jac[:, col]).max() <= tol * scale + 1e-9, col


def test_normal_solver_equals_a_dense_solve():
    rng = np.random.default_rng(0)
    S, K = 2, 7
    n = 6 * (S + K)
    j = sp.random(400, n, density=0.05, random_state=1).toarray()
    # the bundle's structure: stations dense, rig poses tied to their neighbours only
    mask = np.zeros((400, n), bool)
    mask[:, :6 * S] = True
    for r in range(400):
        k = r % (K - 1)
        mask[r, 6 * S + 6 * k: 6 * S + 6 * k + 12] = True
    j = np.where(mask, rng.normal(size=(400, n)), 0.0)
    h = j.T @ j
    rhs = rng.normal(size=(n, 3))
    x = NormalSolver(sp.csc_matrix(h), 6 * S).solve(rhs)
    assert np.allclose(x, np.linalg.solve(h, rhs))


def test_solver_reaches_scipys_least_squares_optimum():
    """solve_bundle (LM on the banded normal equations) against scipy.optimize.least_squares
    (trf, the same sparse Jacobian), from the same perturbed start, noisy angles."""
    table, rig, stations, pos, rot, _ = _synthetic(n=5, seed=4)
    rng = np.random.default_rng(2)
    table = replace(table, angle=table.angle + rng.normal(0, 1e-4, len(table)))
    obs = observations(table, rig, stations)
    model = BundleModel(obs)
    S, K = model.S, model.K
    st_pos = np.array([s.pose.position for s in stations]) + rng.normal(0, 0.01, (S, 3))
    st_rot = np.array([s.pose.rotation.as_matrix() for s in stations])
    sol = solve_bundle(model, st_pos, st_rot, pos, rot, 0)
    free = np.ones(6 * (S + K), bool)
    free[6 * S: 6 * S + 6] = False

    def unpack(x):
        d = np.zeros(6 * (S + K))
        d[free] = x
        d = d.reshape(-1, 6)
        return (st_pos + d[:S, :3], Rotation.from_rotvec(d[:S, 3:]).as_matrix() @ st_rot,
                pos + d[S:, :3], Rotation.from_rotvec(d[S:, 3:]).as_matrix() @ rot)

    ref = least_squares(lambda x: model.predict(*unpack(x), jacobian=False),
                        np.zeros(int(free.sum())), method="trf", x_scale="jac",
                        xtol=1e-14, ftol=1e-14, gtol=1e-14)
    ref_st_pos = unpack(ref.x)[0]
    assert sol.cost <= 0.5 * float(ref.fun @ ref.fun) * (1 + 1e-6)
    assert np.allclose(sol.st_pos, ref_st_pos, atol=1e-6)


def test_short_twin_capture_gives_the_true_stations_in_the_gauge(capture, calibrated):
    c, cal = capture, calibrated
    assert cal.status == "ok", cal.status
    assert len(cal.gauge.rests) == 3
    assert cal.gauge.floor_from == ("x axis: towards the second rest; floor: the plane of the "
                                    "three rests")
    # the gauge: the rig at its first rest is the origin, at its second on the x axis, at its
    # third in the floor (z = 0); the rests are where the motion put them (origin, x, y mark)
    k1, k2, k3 = (r[0] for r in cal.gauge.rests)
    assert np.linalg.norm(cal.rig_pos[k1]) < 1e-9
    assert abs(cal.rig_pos[k2][1]) < 1e-9 and abs(cal.rig_pos[k2][2]) < 1e-9
    assert cal.rig_pos[k2][0] == pytest.approx(1.0, abs=2e-3)
    assert abs(cal.rig_pos[k3][2]) < 1e-9 and cal.rig_pos[k3][1] == pytest.approx(1.0, abs=2e-3)
    assert [cal.rig_times[r[0]] < t < cal.rig_times[r[1] - 1] for r, t in
            zip(cal.gauge.rests, (1.5, 7.0, 12.5))] == [True] * 3
    # the twin's world is that frame (the bar was put on the origin mark, along x, then y)
    # up to the bar's construction: compare in the gauge of the true rig poses
    from evaluation.stations import station_errors
    errs = station_errors(cal, c["sim"].stations_true, c["truth"], "left")
    for name, e in errs["stations"].items():
        assert e["position_error_m"] < 0.004, (name, e)
        assert e["orientation_error_deg"] < 0.02, (name, e)
        assert e["position_error_m"] < 3 * e["position_sigma_m"], (name, e)
        assert e["orientation_error_deg"] < 3 * e["orientation_sigma_deg"], (name, e)
    assert cal.residual_rms_rad < 1.5 * 65e-6


def test_survey_start_and_no_survey_reach_the_same_stations(capture, calibrated):
    c, a = capture, calibrated
    b = calibrate_stations(c["dec"].angles, c["cap"].rig, c["stations"], initial=c["stations"])
    assert a.initial.startswith("no survey") and b.initial.startswith("survey")
    for sa, sb in zip(a.stations, b.stations):
        assert np.linalg.norm(sa.pose.position - sb.pose.position) < 1e-6


def test_a_station_the_capture_barely_sees_is_reported_not_calibrated(capture):
    c = capture
    t = c["dec"].angles
    # B sees one photodiode in a handful of cycles: nothing to place it from
    keep = (t.station != "B") | ((t.cycle % 50 == 0) & (t.photodiode == "left/pd1"))
    table = AngleTable(t.cycle[keep], t.t_s[keep], t.station[keep], t.rotor[keep],
                       t.photodiode[keep], t.angle[keep])
    cal = calibrate_stations(table, c["cap"].rig, c["stations"])
    assert cal.status != "ok"
    assert "B" in cal.status


def test_cli_writes_stations_and_the_truth_report(capture, tmp_path):
    c = capture
    angles = c["out"] / "cal.angles.csv"
    out = tmp_path / "stations.toml"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "lhtwin.cli", "calibrate-stations", str(angles),
                        "-o", str(out)], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    loaded = config.load_stations(out)
    assert [s.name for s in loaded] == ["A", "B"]
    report = json.loads((tmp_path / "stations.calibration.json").read_text())
    assert set(report) >= {"stations", "residual_rms_rad"}
    for s in report["stations"].values():
        assert set(s) >= {"position_error_m", "orientation_error_deg", "position_sigma_m",
                          "orientation_sigma_deg"}
    doc = config.read_document(out)
    assert all("position_sigma_m" in s and "orientation_sigma_deg" in s for s in doc["stations"])
    # bad input: one line, exit 2
    bad = tmp_path / "bad.angles.csv"
    bad.write_text("cycle,t_s,station,rotor,photodiode,angle_rad\n1,0.0,A,0,nope/pd1,0.1\n")
    p = subprocess.run([sys.executable, "-m", "lhtwin.cli", "calibrate-stations", str(bad),
                        "--rig", str(SCENES / "rigs" / "calibration_bar.toml"), "-o",
                        str(tmp_path / "x.json")], capture_output=True, text=True, env=env)
    assert p.returncode == 2 and "error:" in p.stderr and "Traceback" not in p.stderr


def test_multinode_with_calibrated_stations_says_which_it_used(tmp_path):
    from experiments.multinode import run_multinode

    res = run_multinode(ROOT / "scenes" / "humanoid_2stations.toml", tmp_path, measurements=3,
                        motions=("rest",), calibrate_stations=True, calibration_seconds=SECONDS)
    assert res["stations"]["source"].startswith("calibrated")
    report = json.loads((tmp_path / "calibration.json").read_text())
    assert report["status"] == "ok"
    for name, s in report["stations"].items():
        assert s["position_error_m"] < 0.005 and s["orientation_error_deg"] < 0.05, (name, s)
    for name, n in res["motions"]["rest"]["nodes"].items():
        assert n["ok"] == 3
        assert n["position_error_mm"]["mean_norm"] < 5.0, name


# ---------------------------------------------------------------- the bar as built (measured)
def _bar_with(distances):
    rig = config.load_rig(SCENES / "rigs" / "calibration_bar.toml")
    return replace(rig, construction={**rig.construction, "distances": distances})


def test_measured_spacing_sets_the_bar_as_built_within_its_posterior_sigma():
    """built_body conditions the declared tolerance on the caliper readings: over builds drawn
    from the tolerance and readings drawn with the caliper's error, the posterior spacing's
    error is as large as its posterior sigma says (chi-square), far below the prior's."""
    from estimator.stations import built_body, construction_covariance

    rig = config.load_rig(SCENES / "rigs" / "calibration_bar.toml")
    dists = rig.construction["distances"]
    assert [d["between"] for d in dists] == [["left/pd1", "right/pd1"], ["left/pd2", "right/pd2"],
                                            ["left/pd3", "right/pd3"]]
    node = rigid_body(rig)
    at = {p.name: i for i, p in enumerate(node.photodiodes)}
    prior = construction_covariance(rig, node)
    chol = np.linalg.cholesky(prior + 1e-20 * np.eye(len(prior)))
    rng = np.random.default_rng(5)
    # the bar's scale as the data would see it: the length of the photodiodes' spread
    c = node.positions - node.positions.mean(axis=0)
    g = c.reshape(-1) / (c.reshape(-1) @ c.reshape(-1))
    z2, err_prior, err_post = [], [], []
    for _ in range(300):
        true = node.positions + (chol @ rng.standard_normal(len(prior))).reshape(-1, 3)
        readings = [{**d, "distance_m": float(np.linalg.norm(true[at[d["between"][1]]]
                                                              - true[at[d["between"][0]]])
                                              + rng.normal(0, d["sigma_m"]))} for d in dists]
        built, cov, rep = built_body(_bar_with(readings))
        e = (built.positions - true).reshape(-1)
        z2.append((g @ e) ** 2 / (g @ cov @ g))
        err_post.append(g @ e)
        err_prior.append(g @ (node.positions - true).reshape(-1))
        assert [r["distance_m"] for r in rep] == [r["distance_m"] for r in readings]
    assert 0.75 < np.mean(z2) < 1.3                  # chi-square(1) mean over 300 draws
    assert np.std(err_post) < 0.3 * np.std(err_prior)
    # a reading with no error makes that distance exact, whatever the prior said
    exact = [{**dists[0], "distance_m": 1.0004, "sigma_m": 0.0}]
    built, cov, rep = built_body(_bar_with(exact))
    p = built.positions
    assert np.linalg.norm(p[at["right/pd1"]] - p[at["left/pd1"]]) == pytest.approx(1.0004,
                                                                                    abs=1e-9)
    assert rep[0]["posterior_sigma_m"] < 1e-7 < 1e-4 < rep[0]["prior_sigma_m"]
    # no readings: the design and its tolerance
    built, cov, rep = built_body(replace(rig, construction={
        k: v for k, v in rig.construction.items() if k != "distances"}))
    assert rep == [] and np.array_equal(built.positions, node.positions)
    assert np.array_equal(cov, prior)
    # the shipped bar plans its readings without taking them: the same, and each one is
    # reported as not measured (never the design passed off as a reading)
    assert all(d["distance_m"] is None for d in dists)
    built, cov, rep = built_body(rig)
    assert np.array_equal(built.positions, node.positions) and np.array_equal(cov, prior)
    assert [r["between"] for r in rep] == [d["between"] for d in dists]
    assert all(r["distance_m"] is None and "not measured" in r["note"] for r in rep)


def test_rig_distances_are_checked_and_the_twin_reads_them_off_the_built_bar(capture,
                                                                           calibrated):
    from lighthouse.errors import InputError

    doc = config.read_document(SCENES / "rigs" / "calibration_bar.toml")
    for pair, word in ((["left/pd1", "left/pd9"], "two different photodiodes"),
                       (["left/pd1", "left/pd1"], "two different photodiodes")):
        bad = json.loads(json.dumps(doc))
        bad["construction"]["distances"][0]["between"] = pair
        with pytest.raises(InputError, match=word):
            config.parse_rig(bad, "bar.toml")
    mm = json.loads(json.dumps(doc))
    assert "distance_m" not in mm["construction"]["distances"][1]    # planned, not taken
    mm["construction"]["distances"][1]["distance_m"] = 1000.3
    with pytest.raises(InputError, match="5% off the design"):
        config.parse_rig(mm, "bar.toml")
    apart = json.loads(json.dumps(doc))
    apart["nodes"][1]["body"] = "elsewhere"
    with pytest.raises(InputError, match="do not share a body"):
        config.parse_rig(apart, "bar.toml")
    # the capture's META: the readings of the bar the twin built, with the caliper's error
    c = capture
    true = {f"{n.name}/{p.name}": p.position for n in c["sim"].rig_true.nodes
            for p in n.photodiodes}
    read = c["cap"].rig.construction["distances"]
    assert len(read) == 3
    for d in read:
        assert d["sigma_m"] == 1e-4
        off = d["distance_m"] - np.linalg.norm(true[d["between"][1]] - true[d["between"][0]])
        assert 0 < abs(off) < 5e-4
    # and the report says what they changed
    rep = calibrated.report()["rig_measurements"]
    assert [r["distance_m"] for r in rep] == [d["distance_m"] for d in read]
    assert all(r["posterior_sigma_m"] < r["prior_sigma_m"] for r in rep)


def test_paper_with_calibrated_stations_calibrates_one_node_on_the_jig(tmp_path):
    """paper --calibrate-stations: one node for every pose and placement (its errors drawn
    once), its photodiodes calibrated on the jig's origin peg (closer to the twin's true ones
    than the design is), then the poses within the issue's targets."""
    from experiments.paper import CALIBRATION_TURNS_DEG, run_paper

    table = run_paper(ROOT / "scenes" / "jig.toml", measurements=20, out_dir=tmp_path,
                      calibrate_stations=True, calibration_seconds=SECONDS, quiet=True)
    details = json.loads((tmp_path / "paper_details.json").read_text())
    nc = details["node_calibration"]
    assert nc["status"] == "ok" and len(nc["placements"]) == len(CALIBRATION_TURNS_DEG)
    assert details["stations"]["source"].startswith("calibrated")
    rigs = {p.name: json.loads(p.read_text())["rig"]
            for p in tmp_path.glob("pose_*.stations_true.json")}
    assert len(rigs) == 3 + len(CALIBRATION_TURNS_DEG)
    assert all(r == rigs["pose_a.stations_true.json"] for r in rigs.values())
    # the estimates used the calibrated photodiodes; they are the built node's, up to where
    # the node's origin sits (the design's centroid is kept)
    used = json.loads((tmp_path / "pose_a.poses.meta.json").read_text())["rig"]["nodes"][0]
    got = np.array([p["position"] for p in used["photodiodes"]])
    assert np.allclose(got, [nc["positions_m"][p["name"]] for p in used["photodiodes"]])
    true = np.array([p["position"] for p in rigs["pose_a.stations_true.json"]["nodes"][0]
                     ["photodiodes"]])
    design = config.load_rig(ROOT / "scenes" / "rigs" / "hardware_stack.toml").nodes[0].positions
    rms = lambda a: np.sqrt(np.mean(np.sum((a - a.mean(axis=0) - (true - true.mean(axis=0)))
                                           ** 2, axis=1)))
    assert rms(got) < 0.15e-3 and rms(got) < 0.5 * rms(design), (rms(got), rms(design))
    assert 0.0 < nc["turn_sigma_deg_per_axis"] < 0.5
    for pose, row in table.items():
        for dof in ("X", "Y", "Z"):
            assert row[dof]["mae_mm"] <= 5.0, (pose, dof, row[dof])
        for dof in ("alpha", "beta", "gamma"):
            assert row[dof]["mae_deg"] <= 0.8, (pose, dof, row[dof])
