"""The command line as a user meets it: the stages chained through files, and bad input
answered with one line naming the file, and a non-zero exit, never a traceback."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
JIG = ROOT / "scenes" / "jig.toml"


def lhtwin(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "lhtwin.cli", *map(str, args)], cwd=cwd or ROOT,
                          capture_output=True, text=True, timeout=300)


def one_line_error(r, *needles):
    assert r.returncode != 0
    assert "Traceback" not in r.stderr, r.stderr
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert str(n) in lines[0], lines[0]


def test_help_lists_subcommands():
    r = lhtwin("--help")
    assert r.returncode == 0
    for sub in ("simulate", "decode", "estimate", "score", "paper", "bench"):
        assert sub in r.stdout


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    cap = d / "run.lhc"
    r = lhtwin("simulate", JIG, "-o", cap, "--seconds", "0.5", "--seed", "3", "--pose", "b", "--ideal")
    assert r.returncode == 0, r.stderr
    return d, cap


def test_pipeline_through_files(run):
    d, cap = run
    for suffix in (".truth.csv", ".pulses.csv", ".stations_true.json"):
        assert (d / ("run" + suffix)).is_file()
    r = lhtwin("decode", cap, "-o", d / "run.angles.csv")
    assert r.returncode == 0, r.stderr
    assert (d / "run.angles.meta.json").is_file()
    r = lhtwin("estimate", d / "run.angles.csv", "-o", d / "run.poses.csv", "--solver", "lm")
    assert r.returncode == 0, r.stderr
    r = lhtwin("score", d / "run.poses.csv", "--truth", d / "run.truth.csv", "--json", d / "s.json")
    assert r.returncode == 0, r.stderr
    node = json.loads((d / "s.json").read_text())["nodes"]["node"]
    assert node["ok"] >= 12 and node["failed"] <= 1
    # ideal run: the pose comes back to a few hundredths of a millimetre
    for dof in ("X", "Y", "Z"):
        assert node[dof]["mae_mm"] < 0.1
    for dof in ("alpha", "beta", "gamma"):
        assert node[dof]["mae_deg"] < 0.05


def test_missing_scene():
    one_line_error(lhtwin("simulate", "nope.toml", "-o", "/tmp/x.lhc"), "nope.toml", "not found")


def test_malformed_scene(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[scene\nmjcf = 1\n")
    one_line_error(lhtwin("simulate", p, "-o", tmp_path / "x.lhc"), "bad.toml", "malformed")


def test_unknown_jig_pose():
    one_line_error(lhtwin("simulate", JIG, "-o", "/tmp/x.lhc", "--pose", "z"), "jig.toml", "'z'")


def test_truncated_capture(run, tmp_path):
    _, cap = run
    data = cap.read_bytes()
    cut = tmp_path / "cut.lhc"
    cut.write_bytes(data[: len(data) - 37])
    r = lhtwin("decode", cut, "-o", tmp_path / "a.csv")
    one_line_error(r, "cut.lhc", "truncated")
    assert (tmp_path / "a.csv").is_file()  # every complete frame was still decoded
    assert lhtwin("decode", cut, "-o", tmp_path / "b.csv", "--allow-truncated").returncode == 0


def test_not_a_capture(tmp_path):
    p = tmp_path / "junk.lhc"
    p.write_bytes(bytes(range(1, 200)) * 3)
    one_line_error(lhtwin("decode", p, "-o", tmp_path / "a.csv"), "junk.lhc", "META")
    empty = tmp_path / "empty.lhc"
    empty.write_bytes(b"")
    one_line_error(lhtwin("decode", empty, "-o", tmp_path / "a.csv"), "empty.lhc", "empty")


def test_unknown_station_and_photodiode(run, tmp_path):
    d, cap = run
    r = lhtwin("decode", cap, "-o", tmp_path / "a.csv")
    assert r.returncode == 0
    text = (tmp_path / "a.csv").read_text()
    meta = (tmp_path / "a.meta.json").read_text()
    (tmp_path / "s.csv").write_text(text.replace(",B,", ",Q,"))
    (tmp_path / "s.meta.json").write_text(meta)
    one_line_error(lhtwin("estimate", tmp_path / "s.csv", "-o", tmp_path / "p.csv"),
                   "s.csv", "unknown station", "Q")
    (tmp_path / "p.csv").write_text(text.replace("node/pd2", "node/pd9"))
    (tmp_path / "p.meta.json").write_text(meta)
    one_line_error(lhtwin("estimate", tmp_path / "p.csv", "-o", tmp_path / "q.csv"),
                   "p.csv", "unknown photodiode", "pd9")


def test_estimate_without_rig(run, tmp_path):
    d, cap = run
    lhtwin("decode", cap, "-o", tmp_path / "a.csv")
    (tmp_path / "a.meta.json").unlink()
    one_line_error(lhtwin("estimate", tmp_path / "a.csv", "-o", tmp_path / "p.csv"),
                   "a.csv", "--rig")
    # given by options instead, it runs
    r = lhtwin("estimate", tmp_path / "a.csv", "-o", tmp_path / "p.csv", "--solver", "lm",
               "--rig", ROOT / "scenes/rigs/hardware_stack.toml",
               "--stations", ROOT / "scenes/stations/jig_2stations.toml")
    assert r.returncode == 0, r.stderr


def test_score_bad_truth(run, tmp_path):
    d, cap = run
    lhtwin("decode", cap, "-o", tmp_path / "a.csv")
    lhtwin("estimate", tmp_path / "a.csv", "-o", tmp_path / "p.csv", "--solver", "lm")
    bad = tmp_path / "t.csv"
    bad.write_text("t_s,node,x_m,y_m,z_m,qw,qx,qy,qz\n0,other,0,0,0,1,0,0,0\n")
    one_line_error(lhtwin("score", tmp_path / "p.csv", "--truth", bad), "t.csv", "node")


def test_multinode_command_writes_views(tmp_path):
    r = lhtwin("multinode", "--out", tmp_path, "--measurements", "3", "--solver", "lm",
               "--rrd", tmp_path / "v.rrd", "--usd", tmp_path / "v.usda", "--no-figures")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "multinode.json").read_text())
    assert set(res["motions"]) == {"rest", "right_leg_raise"}
    for motion in ("rest", "right_leg_raise"):
        assert (tmp_path / f"v_{motion}.rrd").stat().st_size > 1000
        from pxr import Usd
        stage = Usd.Stage.Open(str(tmp_path / f"v_{motion}.usda"))
        assert stage.GetPrimAtPath("/World/Bodies/pelvis")
        assert stage.GetPrimAtPath("/World/NodesEst/chest")


def test_bench_pipeline_json(tmp_path):
    r = lhtwin("bench", "pipeline", "--seconds", "1", "--json", tmp_path / "b.json")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "b.json").read_text())
    # correctness of the figures' shape, not a speed threshold: speed is for the benchmark
    assert doc["realtime_factor"] > 0 and doc["nelder_mead_solves_per_s"] > 0
    assert doc["solves"] >= 25 and doc["simulated_s"] == 1.0
    assert abs(sum(doc["stage_share"].values()) - 1.0) < 1e-9
