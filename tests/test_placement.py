"""lhtwin place (experiments/placement, twin/coverage.py): the problem file's checks, the batch
objective against the twin's occlusion study and the scorer's CRLB, the search's
reproducibility serially and on a real local Dask cluster, and the command's output folder."""
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lighthouse import config
from lighthouse.config import Noise
from lighthouse.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
PLACEMENT = ROOT / "scenes" / "placement"


def _small_problem(tmp_path, extra="", stations=2, motions=(("gait_in_place", 2.0),), hz=2.0):
    scene = ROOT / "scenes" / f"humanoid_{4 if stations > 2 else 2}stations.toml"
    text = f"""[problem]
scene = "{scene}"
stations = {stations}
sample_hz = {hz}
""" + "".join(f"""
[[motions]]
motion = "{m}"
seconds = {s}
""" for m, s in motions) + """
[room]
min_m = [-3.5, -2.0, 0.0]
max_m = [3.5, 2.0, 3.0]

[[room.keep_out]]
min_m = [-1.0, -1.0, 0.0]
max_m = [1.0, 1.0, 3.0]

[volume]
min_m = [-1.0, -1.0, 0.0]
max_m = [1.0, 1.0, 1.8]

[search]
population = 6
""" + extra
    p = tmp_path / "problem.toml"
    p.write_text(text)
    return p


# ---------------------------------------------------------------- the problem file
def test_example_problems_load():
    from experiments.placement.problem import load_problem
    two = load_problem(PLACEMENT / "room_2stations.toml")
    four = load_problem(PLACEMENT / "room_4stations.toml")
    assert (two.n_stations, four.n_stations) == (2, 4)
    for p in (two, four):
        assert [m.path.stem for m in p.motions] == ["gait_in_place", "turn_360"]
        assert len(p.walls) == 4 and p.mount.kind == "wall"


@pytest.mark.parametrize("extra, field", [
    ("[mount]\nkind = \"ceiling\"\n", "mount.kind"),
    ("[mount]\nheight_m = [2.5, 1.0]\n", "mount.height_m"),
    ("[weights]\nspeed = 1.0\n", "weights.speed"),
    ("[mount]\ntilt = [1, 2]\n", "mount.tilt"),
    ("[weights]\nposition_ref_mm = 0\n", "weights.position_ref_mm"),
])
def test_bad_fields_name_file_and_field(tmp_path, extra, field):
    from experiments.placement.problem import load_problem
    p = _small_problem(tmp_path, extra)
    with pytest.raises(InputError) as e:
        load_problem(p)
    assert e.value.field == field and e.value.path == str(p)


def test_unknown_motion_and_top_key(tmp_path):
    from experiments.placement.problem import load_problem
    p = _small_problem(tmp_path, motions=(("no_such_motion", 1.0),))
    with pytest.raises(InputError) as e:
        load_problem(p)
    assert e.value.field == "motions[0].motion"
    p.write_text(p.read_text().replace("[problem]", "colour = 1\n[problem]"))
    with pytest.raises(InputError) as e:
        load_problem(p)
    assert e.value.field == "colour"


def test_more_stations_than_the_scene_has(tmp_path):
    from experiments.placement.objective import Evaluator
    from experiments.placement.problem import load_problem
    p = load_problem(_small_problem(tmp_path))
    with pytest.raises(InputError) as e:
        Evaluator(replace(p, n_stations=3))
    assert e.value.field == "problem.stations"


def test_guideline_opposite_corners_facing_the_centre():
    from experiments.placement.layout import decode, encode, guideline, yaw_tilt_deg
    from experiments.placement.problem import load_problem
    for name, n in (("room_2stations.toml", 2), ("room_4stations.toml", 4)):
        p = load_problem(PLACEMENT / name)
        tpl = config.load_scene(p.scene).stations[:n]
        g = guideline(p, tpl)
        xy = np.array([s.pose.position[:2] for s in g])
        assert np.allclose(np.abs(xy), [3.4, 1.9])                  # corners, 0.1 m in
        assert len({(np.sign(a), np.sign(b)) for a, b in xy}) == n
        if n == 2:
            assert np.allclose(xy[0], -xy[1])                        # a diagonal pair
        for s in g:
            yaw, tilt = yaw_tilt_deg(s)
            c = p.volume.centre[:2] - s.pose.position[:2]
            assert abs(yaw - np.degrees(np.arctan2(c[1], c[0]))) < 1e-6
            assert 30 - 1e-9 <= tilt <= 45 + 1e-9 and s.pose.position[2] == 2.0
        # the search starts where the guideline is
        back, depth = decode(p, encode(p, g), tpl)
        assert depth == 0
        assert np.allclose([s.pose.position for s in back], [s.pose.position for s in g],
                           atol=1e-9)


# ---------------------------------------------------------------- the objective
class Frozen:
    """A motion held at one instant: every slot of a twin run sees the same body."""

    def __init__(self, motion, t):
        self.motion, self.t, self.props = motion, t, ()
        self.name = f"{motion.name}@{t}"

    def qpos(self, model, times):
        q = self.motion.qpos(model, [self.t])
        return np.repeat(q, len(np.asarray(times).reshape(-1)), axis=0)


def _ideal_scene(n=2):
    s = config.load_scene(ROOT / "scenes" / f"humanoid_{n}stations.toml")
    return replace(s, noise=Noise.ideal())


@pytest.mark.parametrize("motion_name, t", [("gait_in_place", 0.3), ("turn_360", 2.4),
                                             ("turn_360", 3.1)])
def test_reach_and_determinability_equal_the_twins(tmp_path, motion_name, t):
    """On a held pose the twin's per-slot reach (twin.visibility) and occlusion study's
    per-cycle determinability equal the batch objective's, for the scene's layout and the
    guideline."""
    from experiments.occlusion import occlusion_study
    from experiments.placement.layout import guideline
    from experiments.placement.objective import Evaluator
    from experiments.placement.problem import load_problem
    from twin.motion import load_motion, resolve_motion
    from twin.visibility import sweep_visibility

    problem = load_problem(_small_problem(tmp_path, hz=4.0))
    scene = _ideal_scene()
    frozen = Frozen(load_motion(resolve_motion(motion_name)), t)
    ev = Evaluator(problem, scene=scene, motions=[(frozen, 0.25)])
    reached = 0
    for layout in (scene.stations, guideline(problem, scene.stations)):
        sc = replace(scene, stations=list(layout))
        smp, caster = ev.motions[0][2], ev.motions[0][3]
        mine = caster.reach(smp, [ev.believed(layout)])[0][0]         # (S, 2, P)
        vis = sweep_visibility(sc, 0.2, ideal=True, motion=frozen)
        twin = vis.reached
        reached += int(twin.sum())
        np.testing.assert_array_equal(twin, mine[vis.sweeper, vis.rotor])
        per = ev.node_samples([layout])[0]
        res = occlusion_study(sc, frozen, 0.2, ideal=True)
        for node, r in res.nodes.items():
            assert len(r.determinable) and (r.determinable == per[(frozen.name, node)]
                                            .determinable[0]).all(), node
    assert reached > 0


def test_moving_body_close_to_the_occlusion_study(tmp_path):
    """On moving gait the objective samples the body at 10 Hz, the twin every slot:
    the determinable fractions agree to within a few percent per node."""
    from experiments.occlusion import occlusion_study
    from experiments.placement.objective import Evaluator
    from experiments.placement.problem import load_problem
    from twin.motion import load_motion, resolve_motion

    problem = load_problem(_small_problem(tmp_path, hz=10.0))
    scene = _ideal_scene()
    gait = load_motion(resolve_motion("gait_in_place"))
    ev = Evaluator(problem, scene=scene, motions=[(gait, 4.4)])
    m = ev.evaluate_stations([scene.stations])[0]
    res = occlusion_study(scene, gait, 4.4, ideal=True)
    for node, r in res.nodes.items():
        assert abs(m["nodes"][node]["determinable_fraction"] - r.pose_determinable_fraction) \
            < 0.06, node


def test_crlb_equals_the_estimators_and_the_scorers(tmp_path):
    from estimator import MeasurementModel
    from estimator.uncertainty import crlb
    from evaluation.score import Uncertainty, crlb_stats
    from experiments.placement.objective import Evaluator
    from experiments.placement.problem import load_problem
    from lighthouse.formats import PoseTable, TruthTrack

    problem = load_problem(_small_problem(tmp_path, hz=10.0))
    ev = Evaluator(problem)
    stations = ev.believed(ev.templates)
    per = ev.node_samples([stations])[0]
    name, _, smp, _ = ev.motions[0]
    checked = 0
    for j, node in enumerate(ev.rig.nodes):
        ns = per[(name, node.name)]
        rows = np.flatnonzero(ns.determinable)
        if not len(rows):
            continue
        model = MeasurementModel(node, stations)
        for i in rows[:3]:
            c = crlb(model, smp.node_pos[i, j], smp.node_rot[i, j], ev.sigma_rad, ns.mask[i])
            assert np.isclose(ns.position_mm[i], 1e3 * np.sqrt(np.trace(c[:3, :3])), rtol=1e-9)
            assert np.isclose(ns.orientation_deg[i], np.degrees(np.sqrt(np.trace(c[3:, 3:]))),
                              rtol=1e-9)
        # what `lhtwin score` reports (per-DoF CRLB, rms over estimates) for perfect estimates
        k = len(rows)
        poses = PoseTable(rows.astype(int), smp.times[rows], np.array([node.name] * k),
                          np.array(["ok"] * k), smp.node_pos[rows, j], smp.node_quat[rows, j],
                          ns.mask[rows].reshape(k, -1).sum(axis=1))
        truth = TruthTrack({node.name: (smp.times, smp.node_pos[:, j], smp.node_quat[:, j])})
        unc = Uncertainty(ev.rig, stations, ev.sigma_rad,
                          masks={node.name: {int(i): ns.mask[i] for i in rows}})
        st = crlb_stats(poses, truth, node.name, np.zeros((k, 6)), np.ones(k, bool), unc)
        rms = np.sqrt(sum(st["per_dof"][d]["crlb_mm"] ** 2 for d in ("X", "Y", "Z")))
        assert np.isclose(rms, np.sqrt(np.mean(ns.position_mm[rows] ** 2)), rtol=1e-6)
        checked += 1
    assert checked >= 3


def test_a_layouts_score_does_not_depend_on_its_batch(tmp_path):
    from experiments.placement.layout import encode, guideline
    from experiments.placement.objective import Evaluator
    from experiments.placement.problem import load_problem

    problem = load_problem(_small_problem(tmp_path, hz=4.0))
    ev = Evaluator(problem)
    x0 = encode(problem, guideline(problem, ev.templates))
    X = np.clip(x0 + 0.25 * np.random.default_rng(1).normal(size=(7, len(x0))), 0, 1)
    together = ev.evaluate_params(X)
    alone = [ev.evaluate_params(x[None])[0] for x in X]
    split = ev.evaluate_params(X[:3]) + ev.evaluate_params(X[3:])
    assert together == alone == split
    assert any("infeasible_depth_m" in m for m in together) or all("nodes" in m for m in together)


# ---------------------------------------------------------------- the search, on Dask
def test_search_same_serially_on_one_worker_and_on_two(tmp_path):
    from experiments.fanout import cluster
    from experiments.placement.problem import load_problem
    from experiments.placement.search import run_search

    problem = load_problem(_small_problem(tmp_path, hz=2.0))
    with cluster(workers=0) as none:
        serial = run_search(problem, client=none, seed=3, budget=18)
    with cluster(workers=2) as client:
        par = run_search(problem, client=client, seed=3, budget=18)
    from distributed import LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as lc, \
            cluster(scheduler=lc.scheduler_address) as client:     # --scheduler ADDRESS
        one = run_search(problem, client=client, seed=3, budget=18)
    assert serial.evaluated == 16             # DE: whole generations of 2 x 8 parameters
    assert serial.scores == par.scores == one.scores
    assert np.array_equal(serial.best_x, par.best_x)
    assert max(serial.scores) == serial.best["score"]
    with cluster(workers=2) as client:      # the other optimiser, the same way
        cma_par = run_search(problem, client=client, seed=3, budget=18, optimiser="cmaes")
    cma_serial = run_search(problem, seed=3, budget=18, optimiser="cmaes")
    assert cma_serial.evaluated == 18 and cma_serial.scores == cma_par.scores


# ---------------------------------------------------------------- the command
def test_place_command_writes_the_folder_and_refuses_to_overwrite(tmp_path):
    prob = _small_problem(tmp_path, hz=2.0, motions=(("gait_in_place", 1.0),))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "lhtwin.cli", "place", str(prob), "--out", str(out),
           "--workers", "0", "--budget", "16", "--seed", "1"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "placement.json").read_text())
    assert set(doc) == {"baseline", "best", "layouts_evaluated", "layouts_per_minute", "workers"}
    keys = {"score", "determinable_fraction", "median_position_crlb_mm", "p95_position_crlb_mm",
            "median_orientation_crlb_deg", "longest_blind_s", "stations"}
    assert set(doc["baseline"]) == keys and set(doc["best"]) == keys
    assert doc["layouts_evaluated"] == 16 and doc["workers"] == 1
    assert doc["best"]["score"] >= doc["baseline"]["score"]
    st = config.load_stations(out / "stations.toml")
    assert [s.pose.position.tolist() for s in st] == [s["position"] for s in doc["best"]["stations"]]
    for f in ("precision_map.png", "progress.png", "best_gait_in_place.rrd", "twin_check.json",
              "baseline_stations.toml"):
        assert (out / f).stat().st_size > 0
    before = (out / "placement.json").read_bytes()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert r.returncode == 2 and "--force" in r.stderr
    assert (out / "placement.json").read_bytes() == before
    # the station file is one `lhtwin occlusion --stations` takes
    r = subprocess.run([sys.executable, "-m", "lhtwin.cli", "occlusion",
                        str(ROOT / "scenes" / "humanoid_2stations.toml"), "gait_in_place",
                        "--seconds", "0.5", "--stations", str(out / "stations.toml"),
                        "--json", str(tmp_path / "j.json")], capture_output=True, text=True,
                       env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
