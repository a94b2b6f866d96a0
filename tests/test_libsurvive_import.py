"""A libsurvive recording, any device, into the open format and on to poses (issue 11)."""
import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lighthouse import libsurvive as ls
from lighthouse.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data" / "libsurvive-lh1"
REC = DATA / "hmd.rec.gz"
pytestmark = pytest.mark.skipif(not REC.exists(), reason="real capture not available")


def _run(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "lhtwin.cli", *map(str, args)], env=env,
                          capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def remapped(tmp_path_factory):
    """The headset's own data as a device with a channel map: every raw channel moved
    (C lines), the map in CONFIG, libsurvive's A lines (model indices) unchanged."""
    perm = np.random.default_rng(7).permutation(32)     # new raw channel of model index
    out = []
    with gzip.open(REC, "rt") as f:
        for line in f:
            p = line.split(None, 3)
            if len(p) > 3 and p[2] == "C":
                s, rest = p[3].split(None, 1)
                line = f"{p[0]} {p[1]} C {perm[int(s)]} {rest}"
            elif len(p) > 3 and p[2] == "CONFIG":
                cfg = json.loads(p[3])
                cm = [0] * 32
                for model in range(32):
                    cm[perm[model]] = model
                cfg["lighthouse_config"]["channelMap"] = cm
                line = f"{p[0]} {p[1]} CONFIG {json.dumps(cfg)}\n"
            out.append(line)
    path = tmp_path_factory.mktemp("remap") / "remapped.rec"
    path.write_text("".join(out))
    return path, perm


def test_channel_map_is_honoured(remapped):
    path, perm = remapped
    r = ls.compare_libsurvive(path, "HMD")
    # measured: 22315 of 22315, as on the identity map; differences as there (6-decimal print
    # + float32; one tick on 13 angles after the 32-bit wrap)
    assert r["matched_fraction"] >= 0.995
    assert r["max_abs_diff_rad"] <= 1e-5 and r["median_abs_diff_rad"] <= 1e-6
    assert r["n_decoded_conflicting"] == 0
    assert r["channel_map"] != "identity"
    # the differences, all explained (measured: 22302 within the A lines' 6-decimal print plus
    # float32 on both sides, 41 of them beyond 5.3e-7 rad and 157 beyond 5e-7: the tail a
    # by-hand match within 5.3e-7 misses; 13 at exactly one tick after the 32-bit wrap;
    # none unexplained)
    b = r["diff_breakdown"]
    assert b["unexplained"] == 0 and b["one_tick"] <= 20
    assert b["within_print_rounding"] + b["one_tick"] == r["n_matched"]
    rig, _ = ls.device_rig(ls.read_recording(path, "HMD"))
    by_name = {p.name: p.channel for p in rig.nodes[0].photodiodes}
    assert all(by_name[f"s{m}"] == perm[m] for m in range(32))


def test_import_writes_what_estimate_needs(tmp_path):
    res = ls.import_recording(REC, tmp_path)
    r = res["HMD"]
    assert r["n_angles"] > 22000 and r["notes"] == []
    meta = json.loads(r["meta"].read_text())
    assert {s["name"] for s in meta["stations"]} == {"LH0", "LH1"}
    assert meta["ootx"]["0"]["id_hex"] == "f77e21f3"    # flash position 0 is libsurvive's lh 1
    node = meta["rig"]["nodes"][0]
    assert len(node["photodiodes"]) == 32 and node["prior_cone_deg"] > 90
    head = node["frames"]["head"]             # [qx, qy, qz, qw, x, y, z] in CONFIG
    assert head["quat_wxyz"] == pytest.approx([0, 0, -1, 0])
    assert head["position"][2] == pytest.approx(-0.02163, abs=1e-5)
    lines = r["truth"].read_text().splitlines()
    assert lines[0].startswith("t_s,node,") and len(lines) - 1 == r["n_truth"] > 4000
    # the angles' time base is the recording's host clock: libsurvive's poses start at 6.3 s
    t = np.array([float(x.split(",")[0]) for x in lines[1:]])
    assert 6.0 < t[0] < 6.6 and np.all(np.diff(t) > 0)
    # lhtwin estimate runs with no further options (a short subset of the cycles)
    angles = r["angles"].read_text().splitlines()
    cyc = np.array([int(x.split(",", 1)[0]) for x in angles[1:]])
    keep = [angles[0]] + [a for a, c in zip(angles[1:], cyc) if 250 <= c < 262]
    sub = tmp_path / "sub.angles.csv"
    sub.write_text("\n".join(keep) + "\n")
    (tmp_path / "sub.angles.meta.json").write_text(r["meta"].read_text())
    run = _run("estimate", sub, "-o", tmp_path / "P.csv")
    assert run.returncode == 0, run.stderr
    assert "12 of 12 poses determined" in run.stdout


def test_stations_missing_say_so(tmp_path):
    # a recording without LH_POSE lines: angles and OOTX ids, and a clear message
    src = tmp_path / "nolh.rec"
    with gzip.open(REC, "rt") as f:
        src.write_text("".join(l for l in f if " LH_POSE " not in l))
    r = ls.import_recording(src, tmp_path / "out")["HMD"]
    assert r["stations"] is None
    assert "station poses missing" in r["notes"][0] and "f77e21f3" in r["notes"][0]
    run = _run("estimate", r["angles"], "-o", tmp_path / "P.csv")
    assert run.returncode == 2 and "station poses missing" in run.stderr
    # the sidecar gives them
    r2 = ls.import_recording(src, tmp_path / "out2", stations_json=DATA / "lighthouses.json")
    assert r2["HMD"]["stations"] is not None


def test_one_home_for_station_rules():
    from scipy.spatial.transform import Rotation
    assert [ls.lh_to_station(ls.station_to_lh(s)) for s in (0, 1)] == [0, 1]
    # libsurvive's station looks along -z: our boresight x is its -z, our z its y
    r = ls.station_rotation_from_libsurvive([1, 0, 0, 0]).as_matrix()
    assert r[:, 0] == pytest.approx([0, 0, -1]) and r[:, 2] == pytest.approx([0, 1, 0])
    assert isinstance(ls.station_rotation_from_libsurvive([1, 0, 0, 0]), Rotation)


def test_decode_accepts_a_recording(tmp_path):
    run = _run("decode", REC, "--device", "HMD", "-o", tmp_path / "a.csv")
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "a.meta.json").is_file()
    bad = _run("decode", REC, "--device", "WM9", "-o", tmp_path / "b.csv")
    assert bad.returncode == 2 and "WM9" in bad.stderr and "HMD" in bad.stderr


def test_bad_config_names_the_field(tmp_path):
    rec = ls.read_recording(REC, "HMD")
    rec.config = json.loads(json.dumps(rec.config))
    rec.config["lighthouse_config"]["channelMap"][3] = 0     # two raw inputs on model 0
    with pytest.raises(InputError, match="channelMap"):
        ls.device_rig(rec)
    rec.config["lighthouse_config"]["channelMap"][3] = 3
    rec.config["trackref_from_head"] = [0, 0, 2, 0, 0, 0, 0]
    with pytest.raises(InputError, match="trackref_from_head"):
        ls.device_rig(rec)


def test_pose_comparison_on_a_subset():
    from evaluation.libsurvive import compare_device_poses
    rec = ls.read_recording(REC, "HMD")
    d = ls.decode_device(rec)
    r = compare_device_poses(rec, d, cycles=slice(250, 270))
    # measured on these 20 cycles: every libsurvive pose in their span has one of ours within
    # a cycle; 3 mm / 0.8 deg through CONFIG's head transform (the full run: docs/formats.md)
    assert r["body_transform"]["source"] == "CONFIG trackref_from_head"
    assert r["coverage"] > 0.95 and r["matched"] > 100
    assert r["median_position_diff_mm"] < 6 and r["median_orientation_diff_deg"] < 1.5


def test_compare_all_devices_json(tmp_path):
    run = _run("compare-libsurvive", REC, "--device", "all", "--json", tmp_path / "c.json")
    assert run.returncode == 0, run.stderr
    doc = json.loads((tmp_path / "c.json").read_text())
    assert list(doc["devices"]) == ["HMD"]
    assert doc["devices"]["HMD"]["matched_fraction"] >= 0.995


def test_compare_poses_keys_on_a_subset():
    from evaluation.libsurvive import compare_recording
    r = compare_recording(REC, "all", poses=True, cycles=slice(300, 312))
    p = r["devices"]["HMD"]["poses"]
    for k in ("matched", "coverage", "median_position_diff_mm", "p95_position_diff_mm",
              "median_orientation_diff_deg", "p95_orientation_diff_deg", "body_transform"):
        assert p[k] is not None, k
    # the head transform from CONFIG, and what a fitted one would leave: a constant offset
    # between the two solvers (measured 0.8 deg, 3 mm), not pose-to-pose scatter
    assert p["with_fitted_transform"]["median_orientation_diff_deg"] < \
        p["median_orientation_diff_deg"]


def test_poses_in_a_body_frame():
    from dataclasses import replace
    from lighthouse.formats import PoseTable
    from lighthouse.pipeline import poses_in_frame
    from scipy.spatial.transform import Rotation
    rig, _ = ls.device_rig(ls.read_recording(REC, "HMD"))
    r = Rotation.from_rotvec([0.3, -0.2, 1.0])
    q = np.roll(r.as_quat(), 1)
    cov = np.diag([1e-6, 2e-6, 3e-6, 1e-4, 2e-4, 3e-4])[None]
    poses = PoseTable(np.array([0]), np.array([0.0]), np.array(["HMD"], object),
                      np.array(["ok"], object), np.array([[1.0, 2.0, 3.0]]), q[None],
                      np.array([40]), cov)
    h = poses_in_frame(poses, rig, "head")
    # the head's origin is 21.6 mm along the node's -z
    assert h.position[0] == pytest.approx([1, 2, 3] + r.apply([0, 0, -0.02163]), abs=1e-6)
    # the covariance of the moved origin: a small rotation dphi moves it by dphi x (R t),
    # so dp' = dp + dphi x l = dp - [l]x dphi (checked against finite rotations)
    lever = r.apply(rig.nodes[0].frames["head"]["position"])
    dphi = np.array([1e-5, -2e-5, 0.5e-5])
    moved = poses_in_frame(replace(poses, quat_wxyz=np.roll(
        (Rotation.from_rotvec(dphi) * r).as_quat(), 1)[None]), rig, "head").position[0]
    j = h.cov[0]   # the Jacobian's action: compare the position block with the linear map
    lx = np.array([[0, -lever[2], lever[1]], [lever[2], 0, -lever[0]], [-lever[1], lever[0], 0]])
    assert moved - h.position[0] == pytest.approx(-lx @ dphi, rel=1e-3)
    want = cov[0][:3, :3] + lx @ cov[0][3:, 3:] @ lx.T
    assert j[:3, :3] == pytest.approx(want, rel=1e-9, abs=1e-15)
    assert j[3:, 3:] == pytest.approx(cov[0][3:, 3:])
    with pytest.raises(InputError, match="no frame 'chin'"):
        poses_in_frame(poses, rig, "chin")


def test_every_device_with_pulses(tmp_path):
    """A second device with pulses but no CONFIG: import takes the headset and skips it with
    the reason; compare --device all covers both (the second has no angles to compare with)."""
    lines = gzip.open(REC, "rt").read().splitlines(keepends=True)
    extra = [l.replace(" HMD C ", " WM0 C ", 1) for l in lines[:20000] if " HMD C " in l]
    src = tmp_path / "two.rec"
    src.write_text("".join(lines + extra))
    res = ls.import_recording(src, tmp_path / "out")
    assert res["HMD"]["n_angles"] > 20000
    assert "no CONFIG" in res["WM0"]["skipped"]
    with pytest.raises(InputError, match="CONFIG"):
        ls.import_recording(src, tmp_path / "out2", devices=["WM0"])
    run = _run("compare-libsurvive", src, "--json", tmp_path / "c.json")
    assert run.returncode == 0, run.stderr
    doc = json.loads((tmp_path / "c.json").read_text())
    assert set(doc["devices"]) == {"HMD", "WM0"}
    assert doc["devices"]["WM0"]["matched_fraction"] is None
    assert "no libsurvive angles" in run.stdout
