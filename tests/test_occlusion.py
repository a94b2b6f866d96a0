"""The occlusion study: the twin's visibility query, the definitions, the command line."""
import json
from pathlib import Path

import numpy as np
import pytest

import twin
from lhtwin.cli import main
from lighthouse.config import load_scene
from lighthouse.geometry import SLOT_S, quat_wxyz_to_rotation
from twin.motion import load_motion
from twin.visibility import sweep_visibility
from experiments.occlusion import determinability, longest_blind, occlusion_study

ROOT = Path(__file__).resolve().parent.parent
SC2, SC4 = ROOT / "scenes" / "humanoid_2stations.toml", ROOT / "scenes" / "humanoid_4stations.toml"
MOTIONS = ROOT / "scenes" / "motions"


@pytest.fixture(scope="module")
def turn():
    return load_motion(MOTIONS / "turn_360.toml")


@pytest.mark.parametrize("scene_path", [SC2, SC4])
def test_visibility_is_exactly_the_twins_sweep_pulses(scene_path, turn):
    scene = load_scene(scene_path)
    vis = sweep_visibility(scene, 2.5, seed=4, motion=turn)
    sim = twin.simulate(scene, 2.5, seed=4, motion=turn)
    tr = np.asarray(sim.pulse_truth)
    sw = tr[tr["kind"] == twin.KINDS.index("sweep")]
    offsets = np.cumsum([0] + [len(n.photodiodes) for n in sim.rig_true.nodes])[:-1]
    got = set(zip(np.floor(sw["t_true"] / SLOT_S + 1e-9).astype(int) - vis.slot[0],
                  offsets[sw["node"]] + sw["photodiode"]))
    i, p = np.nonzero(vis.reached)
    assert len(got) > 500 and got == set(zip(i, p))
    # the sweepers of those slots are the pulses' stations
    assert np.array_equal(np.sort(vis.sweeper[i]), np.sort(sw["station"]))


def test_longest_blind():
    t = np.arange(10) * 0.1
    assert longest_blind(t, np.ones(10, bool), 1.0) == 0.0
    seen = np.array([1, 0, 0, 1, 1, 0, 1, 1, 1, 0], bool)
    assert longest_blind(t, seen, 1.0) == pytest.approx(0.2)       # 0.1 -> 0.3
    assert longest_blind(t, ~np.ones(10, bool), 1.0) == pytest.approx(1.0)
    assert longest_blind(t[:3], np.array([1, 0, 0], bool), 1.0) == pytest.approx(0.9)


def test_determinability_is_the_estimators_rank_test(turn):
    """The batched test gives the estimator's singular values and verdict cycle by cycle."""
    from estimator import MeasurementModel
    from estimator.api import RANK_RTOL, scaled_singular_values
    from estimator.objective import Objective

    scene = load_scene(SC2)
    vis = sweep_visibility(scene, 2.0, seed=1, motion=turn)
    stations = sorted(vis.stations_believed, key=lambda s: s.index)
    columns = np.array([s.index for s in stations])
    j = 2                                                   # shank_r
    model = MeasurementModel(vis.rig_believed.nodes[j], stations)
    t_c, n_ang, ok, ratio = determinability(vis, j, model, columns)
    assert len(t_c) == 60 and 0 < ok.sum() < len(ok)        # blind part of the turn
    pd = np.flatnonzero(vis.pd_node == j)
    checked = 0
    for c in range(0, len(t_c), 3):
        rows = np.flatnonzero((vis.t_start >= t_c[c] - 1e-9) & (vis.t_start < t_c[c] + 4 * SLOT_S - 1e-9))
        k = np.searchsorted(vis.node_truth.times, t_c[c] + 2 * SLOT_S)
        p = vis.node_truth.positions[k, j]
        R = quat_wxyz_to_rotation(vis.node_truth.quats[k, j]).as_matrix()
        pred = model.predict(p, R)
        angles = np.full(model.shape, np.nan)
        for r in rows:
            for q in np.flatnonzero(vis.reached[r, pd]):
                angles[vis.pd_in_node[pd[q]], vis.sweeper[r], vis.rotor[r]] = \
                    pred[vis.pd_in_node[pd[q]], vis.sweeper[r], vis.rotor[r]]
        n = int(np.isfinite(angles).sum())
        assert n == n_ang[c]
        if n < 6:
            assert not ok[c]
            continue
        sv = scaled_singular_values(model, Objective(model, angles, 0.01), p, R)
        assert ratio[c] == pytest.approx(sv[-1] / sv[0], rel=1e-6, abs=1e-12)
        assert ok[c] == (sv[-1] >= RANK_RTOL * sv[0])
        checked += 1
    assert checked >= 5


def test_rest_facing_the_front_stations():
    """At rest every node faces +x: the front pair sees all, the rear pair of the 4-station
    room never does, and every pose is determinable."""
    res = occlusion_study(load_scene(SC4), load_motion(MOTIONS / "rest.toml"), seconds=1.0)
    s = res.summary()
    assert set(s) == {"nodes"}
    assert list(s["nodes"]) == ["chest", "thigh_r", "shank_r", "thigh_l", "shank_l"]
    for node, r in s["nodes"].items():
        assert set(r) == {"pose_determinable_fraction", "stations"}
        assert r["pose_determinable_fraction"] == 1.0
        assert list(r["stations"]) == ["A", "B", "C", "D"]
        for st in ("A", "B"):
            assert r["stations"][st] == {"seen_fraction": 1.0, "longest_blind_s": 0.0}
        for st in ("C", "D"):
            assert r["stations"][st]["seen_fraction"] == 0.0
            assert r["stations"][st]["longest_blind_s"] > 0.9
    assert res.cycle_s == pytest.approx(8 * SLOT_S)


def test_occlusion_command(tmp_path, capsys):
    js, png = tmp_path / "o.json", tmp_path / "o.png"
    assert main(["occlusion", str(SC2), "turn_360", "--seconds", "3", "--json", str(js),
                 "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "chest" in out and "determinable" in out
    doc = json.loads(js.read_text())
    chest = doc["nodes"]["chest"]
    assert 0.0 < chest["pose_determinable_fraction"] < 1.0       # faces away midway
    assert 0.0 < chest["stations"]["A"]["seen_fraction"] < 1.0
    assert chest["stations"]["A"]["longest_blind_s"] > 0.5
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert main(["occlusion", str(SC2), "no_such_motion"]) == 2


def test_bench_twin_command(tmp_path, capsys):
    js = tmp_path / "b.json"
    assert main(["bench", "twin", str(SC2), "gait_in_place", "--seconds", "1",
                 "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert doc["realtime_factor"] > 0   # how fast is the benchmark's figure, not a test's
    assert set(doc["stage_s"]) == {"setup", "kinematics", "ray_casts", "optics",
                                   "sweep_solving", "pulse_building"}
    assert "ray_casts" in capsys.readouterr().out


def test_stations_option_compares_layouts_without_a_new_scene():
    from experiments.occlusion import run_occlusion

    root = Path(__file__).resolve().parent.parent / "scenes"
    a = run_occlusion(root / "humanoid_2stations.toml", "turn_360", seconds=1.0, quiet=True,
                      stations_path=root / "stations" / "room_4stations.toml").summary()
    b = run_occlusion(root / "humanoid_4stations.toml", "turn_360", seconds=1.0,
                      quiet=True).summary()
    assert a == b and set(a["nodes"]["chest"]["stations"]) == {"A", "B", "C", "D"}
