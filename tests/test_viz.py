"""Viewer files of a twin run: rerun recording (.rrd) and USD stage, and animation_from_sim."""
from pathlib import Path

import numpy as np
import pytest

import twin
from visualisation.animation import NodeTrack, animation_from_sim, write_outputs
from lhtwin.cli import main
from lighthouse.config import load_scene
from twin.motion import load_motion

ROOT = Path(__file__).resolve().parent.parent
SC2 = ROOT / "scenes" / "humanoid_2stations.toml"
GAIT = ROOT / "scenes" / "motions" / "gait_in_place.toml"

pytest.importorskip("rerun")
pxr = pytest.importorskip("pxr")


@pytest.fixture(scope="module")
def run():
    scene, motion = load_scene(SC2), load_motion(GAIT)
    sim = twin.simulate(scene, 10.0, seed=0, motion=motion)
    return scene, motion, sim


@pytest.fixture(scope="module")
def anim(run):
    scene, motion, sim = run
    a = animation_from_sim(sim, scene, motion)
    # estimates: the truth 2 mm off in x at every 4th sample, missing elsewhere
    est = {}
    for name, tr in a.nodes_true.items():
        pos = tr.position + [0.002, 0, 0]
        pos[np.arange(len(pos)) % 4 != 0] = np.nan
        est[name] = NodeTrack(tr.t_s, pos, tr.quat_wxyz)
    a.nodes_est = est
    return a


def test_animation_from_sim(run, anim):
    scene, motion, sim = run
    assert anim.body_pos.shape == (601, anim.model.nbody, 3)        # 60 Hz, 0..10 s
    assert anim.t_s[0] == 0.0 and anim.t_s[-1] == pytest.approx(10.0)
    # the node bodies' poses agree with the twin's node truth
    import mujoco
    bid = mujoco.mj_name2id(anim.model, mujoco.mjtObj.mjOBJ_BODY, "node_chest")
    k = np.searchsorted(sim.node_truth.times, 5.0)
    np.testing.assert_allclose(anim.body_pos[300, bid], sim.node_truth.positions[k, 0], atol=1e-9)
    # rays: one per sweep pulse, each from its slot
    n_sweeps = int((np.asarray(sim.pulse_truth)["kind"] == 1).sum())
    assert sum(len(p) for _, _, p in anim.rays) == n_sweeps
    t, dpos, _ = anim.errors("chest")
    assert len(t) > 100 and np.allclose(dpos, 2.0, atol=1e-6)


def test_rrd_is_a_valid_recording(anim, tmp_path):
    from visualisation.rrd import read_rrd_summary

    path = tmp_path / "run.rrd"
    write_outputs(anim, rrd=path)
    assert path.stat().st_size < 3e6
    ent = read_rrd_summary(path)                       # rerun's own reader
    for e in ("/world/bodies/pelvis", "/world/nodes_true/chest", "/world/nodes_est/chest",
              "/world/rays/A", "/world/rays/B", "/errors/chest/position_mm"):
        lo, hi = ent[e]
        assert lo == pytest.approx(0.0, abs=0.02) and hi == pytest.approx(10.0, abs=0.02), e
    assert "/world/stations/A" in ent and ent["/world/stations/A"] is None      # static
    assert any(e.startswith("/world/bodies/thigh_r/") for e in ent)              # geoms


def test_usd_stage(anim, tmp_path):
    from pxr import Usd, UsdGeom

    path = tmp_path / "run.usdc"
    write_outputs(anim, usd=path)
    assert path.stat().st_size < 1.5e6                 # 10 s humanoid, 60 Hz
    st = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(st) == UsdGeom.Tokens.z
    rate = st.GetTimeCodesPerSecond()
    assert rate == pytest.approx(60.0)
    assert st.GetEndTimeCode() / rate == pytest.approx(10.0, abs=0.02)
    for p in ("/World/Bodies/pelvis", "/World/Bodies/thorax", "/World/Bodies/shank_r",
              "/World/Stations/A", "/World/Stations/B", "/World/NodesTrue/chest",
              "/World/NodesEst/shank_l"):
        assert st.GetPrimAtPath(p).IsValid(), p
    pelvis = UsdGeom.Xformable(st.GetPrimAtPath("/World/Bodies/pelvis"))
    op = pelvis.GetOrderedXformOps()[0]
    times = op.GetTimeSamples()
    assert len(times) == 601 and times[0] == 0 and times[-1] / rate == pytest.approx(10.0)
    # the world pose at t = 5 s is the animation's
    m = pelvis.ComputeLocalToWorldTransform(300.0)
    import mujoco
    b = mujoco.mj_name2id(anim.model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    np.testing.assert_allclose(np.array(m.ExtractTranslation()), anim.body_pos[300, b], atol=1e-5)
    # shapes below the bodies; stations static
    assert any(c.GetTypeName() == "Capsule" for c in Usd.PrimRange(st.GetPrimAtPath(
        "/World/Bodies/thigh_r")))
    sta = UsdGeom.Xformable(st.GetPrimAtPath("/World/Stations/A"))
    assert all(not o.GetTimeSamples() for o in sta.GetOrderedXformOps())


def test_jig_run_and_simulate_command(tmp_path):
    scene = load_scene(ROOT / "scenes" / "jig.toml")
    sim = twin.simulate(scene, 0.5, jig_pose="b")
    a = animation_from_sim(sim, scene)
    assert len(a.t_s) == 1 and a.rays                       # static scene, one body sample
    write_outputs(a, tmp_path / "jig.rrd", tmp_path / "jig.usda")
    assert (tmp_path / "jig.usda").read_text().startswith("#usda")

    out = tmp_path / "g.lhc"
    assert main(["simulate", str(SC2), "--motion", "gait_in_place", "--seconds", "1",
                 "-o", str(out), "--rrd", str(tmp_path / "g.rrd"),
                 "--usd", str(tmp_path / "g.usda")]) == 0
    assert (tmp_path / "g.rrd").stat().st_size > 1000
    from pxr import Usd
    assert Usd.Stage.Open(str(tmp_path / "g.usda")).GetPrimAtPath("/World/NodesTrue/chest")
