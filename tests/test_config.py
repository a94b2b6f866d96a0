"""Scene, rig and station files: the loader accepts the shipped scenes and names file and
field for every kind of bad input."""
from pathlib import Path

import numpy as np
import pytest

from lighthouse import config
from lighthouse.errors import InputError
from lighthouse.geometry import ideal_angles, measured_angles, Calibration

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def test_jig_scene_loads():
    s = config.load_scene(SCENES / "jig.toml")
    assert [st.name for st in s.stations] == ["A", "B"]
    assert [st.index for st in s.stations] == [0, 1]
    node = s.rig.node("node")
    assert len(node.photodiodes) == 3 and list(node.channels) == [0, 1, 2]
    sides = sorted(np.linalg.norm(node.positions[i] - node.positions[j])
                   for i, j in ((0, 1), (1, 2), (0, 2)))
    assert sides[1] - sides[0] > 1e-3 and sides[2] - sides[1] > 1e-3  # not equilateral
    assert set(s.jig.poses) == {"a", "b", "c"}
    for p in s.jig.poses.values():  # the jig's steps
        xyz = s.jig.pose_xyz(p)
        assert np.isclose(xyz[2], 0.80)
    # every station looks at the jig: its centre is near the boresight
    for st in s.stations:
        az_el = ideal_angles(st.pose.to_station(np.array([0.3, 0.35, 0.8])))
        assert np.all(np.abs(az_el) < 1e-9)


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def scene_with(tmp_path, stations_text=None, rig_text=None, extra=""):
    base = SCENES
    st = write(tmp_path, "st.toml", stations_text) if stations_text else base / "stations/jig_2stations.toml"
    rig = write(tmp_path, "rig.toml", rig_text) if rig_text else base / "rigs/hardware_stack.toml"
    return write(tmp_path, "scene.toml", f'[scene]\nmjcf = "{base / "jig.xml"}"\n'
                 f'rig = "{rig}"\nstations = "{st}"\n{extra}')


@pytest.mark.parametrize("text, field", [
    ("[scene\n", None),                                   # malformed TOML
    ("[other]\n", "scene"),                               # missing table
])
def test_bad_scene_files(tmp_path, text, field):
    p = write(tmp_path, "s.toml", text)
    with pytest.raises(InputError) as e:
        config.load_scene(p)
    assert str(p) in str(e.value)
    if field:
        assert e.value.field == field


def test_missing_scene_file(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        config.load_scene(tmp_path / "nope.toml")


def test_station_errors_name_the_field(tmp_path):
    bad = '[[stations]]\nname = "A"\nposition = [0, 0]\nlook_at = [1, 0, 0]\n'
    with pytest.raises(InputError) as e:
        config.load_scene(scene_with(tmp_path, stations_text=bad))
    assert e.value.field == "stations[0].position" and "3 numbers" in e.value.message
    bad = '[[stations]]\nname = "A"\nposition = [0, 0, 1]\nquat_wxyz = [2, 0, 0, 0]\n'
    with pytest.raises(InputError, match="unit quaternion"):
        config.load_scene(scene_with(tmp_path, stations_text=bad))
    dup = ('[[stations]]\nname = "A"\nposition = [0, 0, 1]\nlook_at = [1, 0, 1]\n'
           '[[stations]]\nname = "A"\nposition = [1, 0, 1]\nlook_at = [0, 0, 1]\n')
    with pytest.raises(InputError, match="unique"):
        config.load_scene(scene_with(tmp_path, stations_text=dup))


def test_rig_errors(tmp_path):
    two = ('[[nodes]]\nname = "n"\n[[nodes.photodiodes]]\nname = "a"\nchannel = 0\n'
           'position = [0, 0, 0]\nnormal = [0, 0, 1]\n[[nodes.photodiodes]]\nname = "b"\n'
           'channel = 1\nposition = [0.01, 0, 0]\nnormal = [0, 0, 1]\n')
    with pytest.raises(InputError, match="3 or more photodiodes"):
        config.load_scene(scene_with(tmp_path, rig_text=two))
    clash = two + ('[[nodes.photodiodes]]\nname = "c"\nchannel = 1\nposition = [0, 0.01, 0]\n'
                   'normal = [0, 0, 1]\n')
    with pytest.raises(InputError, match="channel 1 already used"):
        config.load_scene(scene_with(tmp_path, rig_text=clash))


def test_unknown_noise_key(tmp_path):
    with pytest.raises(InputError) as e:
        config.load_scene(scene_with(tmp_path, extra="[noise]\nsweep_sigma = 1.0\n"))
    assert e.value.field == "noise.sweep_sigma"


def test_dict_round_trip():
    s = config.load_scene(SCENES / "jig.toml")
    rig = config.parse_rig(s.rig.to_dict(), "meta")
    assert np.allclose(rig.node("node").positions, s.rig.node("node").positions)
    st = config.parse_stations(config.stations_to_dict(s.stations), "meta")
    for a, b in zip(st, s.stations):
        assert np.allclose(a.pose.rotation.as_matrix(), b.pose.rotation.as_matrix())
        assert np.allclose(a.calibration.phase, b.calibration.phase)
        assert a.ootx == b.ootx


def test_calibration_model_reduces_to_ideal():
    p = np.array([[2.0, 0.3, -0.4], [1.5, -0.8, 0.6]])
    assert np.allclose(measured_angles(p, Calibration()), ideal_angles(p))
    cal = Calibration(phase=np.array([0.01, 0.02]))
    assert np.allclose(measured_angles(p, cal), ideal_angles(p) - [0.01, 0.02])


@pytest.mark.parametrize("n", [2, 4])
def test_humanoid_scenes_load(n):
    import mujoco

    s = config.load_scene(SCENES / f"humanoid_{n}stations.toml")
    assert len(s.stations) == n and [st.index for st in s.stations] == list(range(n))
    assert [nd.name for nd in s.rig.nodes] == ["chest", "thigh_r", "shank_r", "thigh_l", "shank_l"]
    assert sorted(p.channel for nd in s.rig.nodes for p in nd.photodiodes) == list(range(15))
    model = mujoco.MjModel.from_xml_path(str(s.mjcf))
    for nd in s.rig.nodes:  # every node rides on a body of the model
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, nd.body) >= 0


def test_node_prior_cone_round_trips(tmp_path):
    s = config.load_scene(SCENES / "humanoid_2stations.toml")
    assert all(n.prior_cone_deg == 150.0 for n in s.rig.nodes)
    rig = config.parse_rig(s.rig.to_dict(), "meta")
    assert rig.node("chest").prior_cone_deg == 150.0
    assert config.load_scene(SCENES / "jig.toml").rig.node("node").prior_cone_deg is None
    bad = s.rig.to_dict()
    bad["nodes"][0]["prior_cone_deg"] = 400
    with pytest.raises(InputError, match="prior_cone_deg"):
        config.parse_rig(bad, "meta")


def test_unknown_keys_in_rig_and_station_files_are_errors(tmp_path):
    from lighthouse.errors import InputError
    rig = tmp_path / "r.toml"
    rig.write_text('[[nodes]]\nname = "n"\nprior_cone = 30\n' + "".join(
        f'[[nodes.photodiodes]]\nname = "p{i}"\nchannel = {i}\nposition = [{i}, 0, 0]\n'
        'normal = [0, 0, 1]\n' for i in range(3)))
    with pytest.raises(InputError, match=r"nodes\[0\]\.prior_cone: unknown key"):
        config.load_rig(rig)
    st = tmp_path / "s.toml"
    st.write_text('[[stations]]\nname = "A"\nposition = [0, 0, 2]\nlook_at = [1, 0, 0]\n'
                  '[stations.calibration]\ncurv = [0.001, 0]\n')
    with pytest.raises(InputError, match=r"calibration\.curv: unknown key"):
        config.load_stations(st)


def test_curve_sign_convention_of_a_station_file(tmp_path):
    from lighthouse.errors import InputError
    from lighthouse.geometry import CURVE_SIGN, measured_angles
    body = ('[[stations]]\nname = "A"\nposition = [0, 0, 2]\nlook_at = [1, 0, 0]\n'
            '[stations.calibration]\ncurve = [0.004, -0.002]\n')
    for sign in (1, -1):
        p = tmp_path / f"s{sign}.toml"
        p.write_text(body + f"curve_sign = {sign}\n")
        st = config.load_stations(p)[0]
        # the model then applies the file's own convention: + sign curve ay^2
        pt = np.array([[2.0, 0.3, 0.8]])
        ay = np.arctan2(0.8, 2.0)
        got = measured_angles(pt, st.calibration)[0, 0] - np.arctan2(0.3, 2.0)
        assert got == pytest.approx(sign * 0.004 * ay * ay, rel=1e-9)
    p = tmp_path / "bad.toml"
    p.write_text(body + "curve_sign = 2\n")
    with pytest.raises(InputError, match="curve_sign"):
        config.load_stations(p)
    assert CURVE_SIGN == 1.0


def test_a_byte_order_mark_before_a_document_is_ignored(tmp_path):
    """Editors on Windows save UTF-8 with a BOM; TOML and JSON alike read as without it."""
    from lighthouse.config import read_document

    (tmp_path / "a.json").write_bytes(b"\xef\xbb\xbf" + b'{"x": 1}')
    (tmp_path / "a.toml").write_bytes(b"\xef\xbb\xbfx = 1\n")
    assert read_document(tmp_path / "a.json") == {"x": 1}
    assert read_document(tmp_path / "a.toml") == {"x": 1}
