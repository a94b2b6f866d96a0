"""The humanoid model (scenes/humanoid.xml) and its motions (scenes/motions/*.toml)."""

import mujoco
import numpy as np
import pytest

from lighthouse.errors import InputError
from lighthouse.geometry import quat_wxyz_to_rotation
from twin.motion import HUMANOID_XML, MOTIONS_DIR, body_poses, load_model, load_motion

NODES = ("chest", "thigh_r", "shank_r", "thigh_l", "shank_l")
MOTIONS = sorted(MOTIONS_DIR.glob("*.toml"))
BODY_GROUP = np.array([0, 1, 0, 0, 0, 0], dtype=np.uint8)


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(HUMANOID_XML))


def pose(model, motion_name, t):
    data = mujoco.MjData(model)
    data.qpos[:] = load_motion(MOTIONS_DIR / f"{motion_name}.toml").qpos(model, [t])[0]
    mujoco.mj_forward(model, data)
    return data


def geom_z_extent(model, data, gid):
    """Lowest and highest world z of one geom."""
    c, r, s = data.geom_xpos[gid], data.geom_xmat[gid].reshape(3, 3)[2], model.geom_size[gid]
    kind = model.geom_type[gid]
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        h = np.abs(r) @ s
    elif kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        h = np.linalg.norm(r * s)
    elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
        h = abs(r[2]) * s[1] + s[0]
    else:
        h = s[0]
    return c[2] - h, c[2] + h


def body_geoms(model):
    return [g for g in range(model.ngeom) if model.geom_group[g] == 1 and model.geom_bodyid[g] > 0]


def test_model_loads_and_forward_passes(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert np.isfinite(data.xpos).all()
    assert model.geom("floor").group == 0
    assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE


def test_node_bodies_exist_with_boards_facing_outward(model):
    data = pose(model, "rest", 0.0)
    for name in NODES:
        body = model.body(f"node_{name}")
        board = model.geom(f"node_{name}")
        assert board.bodyid == body.id and board.group == 2
        assert np.allclose(2 * model.geom_size[board.id], [0.05, 0.05, 0.003])
        # at rest every node faces forward (+x): its z axis is the outward normal
        assert np.allclose(data.xmat[body.id].reshape(3, 3)[:, 2], [1, 0, 0], atol=1e-9)
        assert model.site(f"node_{name}").bodyid == body.id


def test_every_joint_but_the_root_has_a_range(model):
    for j in range(1, model.njnt):
        assert model.jnt_limited[j], model.joint(j).name
        assert model.jnt_range[j, 1] > model.jnt_range[j, 0] or model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL


def test_rest_height_and_feet_on_floor(model):
    data = pose(model, "rest", 0.0)
    extents = np.array([geom_z_extent(model, data, g) for g in body_geoms(model)])
    height = extents[:, 1].max()
    assert 1.70 <= height <= 1.80
    assert abs(extents[:, 0].min()) < 0.005  # soles on the floor


@pytest.mark.parametrize("path", MOTIONS, ids=[p.stem for p in MOTIONS])
def test_motion_plays_within_joint_ranges(path):
    motion = load_motion(path)
    model = load_model(HUMANOID_XML, motion)
    qpos = motion.qpos(model, motion.sample_times(120.0))
    assert qpos.shape == (len(motion.sample_times(120.0)), model.nq)
    assert np.isfinite(qpos).all()
    for j in range(model.njnt):
        adr, kind = model.jnt_qposadr[j], model.jnt_type[j]
        lo, hi = model.jnt_range[j]
        if kind == mujoco.mjtJoint.mjJNT_HINGE:
            assert np.all((qpos[:, adr] >= lo - 1e-9) & (qpos[:, adr] <= hi + 1e-9)), model.joint(j).name
        elif kind == mujoco.mjtJoint.mjJNT_BALL:
            q = qpos[:, adr:adr + 4]
            assert np.allclose(np.linalg.norm(q, axis=1), 1)
            angle = 2 * np.arccos(np.clip(np.abs(q[:, 0]), 0, 1))
            assert np.all(angle <= hi + 1e-9)
        else:
            assert np.allclose(np.linalg.norm(qpos[:, adr + 3:adr + 7], axis=1), 1)
    data = mujoco.MjData(model)
    for row in qpos[::60]:
        data.qpos[:] = row
        mujoco.mj_forward(model, data)
    assert not any(w.number for w in data.warning)  # e.g. a singular mass matrix


@pytest.mark.parametrize("path", MOTIONS, ids=[p.stem for p in MOTIONS])
def test_motion_keeps_the_body_above_the_floor(path):
    motion = load_motion(path)
    model = load_model(HUMANOID_XML, motion)
    data = mujoco.MjData(model)
    geoms = [g for g in body_geoms(model) if not model.geom(g).name.startswith("prop_")]
    lowest = []
    for row in motion.qpos(model, motion.sample_times(30.0)):
        data.qpos[:] = row
        mujoco.mj_kinematics(model, data)
        lowest.append(min(geom_z_extent(model, data, g)[0] for g in geoms))
    assert min(lowest) > -0.015  # interpolation between grounded keyframes sinks < 1.5 cm
    assert np.median(lowest) < 0.02  # and a foot is on the floor most of the time


def root_heading_deg(model, qpos):
    forward = quat_wxyz_to_rotation(qpos[:, 3:7]).apply([1, 0, 0])
    return np.degrees(np.unwrap(np.arctan2(forward[:, 1], forward[:, 0])))


def test_turn_360_turns_the_heading_a_full_circle(model):
    motion = load_motion(MOTIONS_DIR / "turn_360.toml")
    heading = root_heading_deg(model, motion.qpos(model, motion.sample_times(120.0)))
    assert heading[-1] - heading[0] == pytest.approx(360, abs=1)
    assert np.all(np.diff(heading) >= -1e-6)


def test_walk_across_moves_the_pelvis_more_than_2_m(model):
    motion = load_motion(MOTIONS_DIR / "walk_across.toml")
    pos, _ = body_poses(model, mujoco.MjData(model), motion.qpos(model, [0.0, motion.duration_s]), ["pelvis"])
    assert np.linalg.norm(pos[1, 0, :2] - pos[0, 0, :2]) > 2.0


def test_gait_in_place_loops_smoothly(model):
    motion = load_motion(MOTIONS_DIR / "gait_in_place.toml")
    p, eps = motion.period_s, 1e-6
    q = motion.qpos(model, [p - eps, p, p + eps, 3 * p])
    assert np.allclose(q[0], q[1], atol=1e-4) and np.allclose(q[1], q[2], atol=1e-4)
    assert np.allclose(q[1], q[3])


def test_right_leg_raise_lifts_the_right_knee(model):
    data = pose(model, "right_leg_raise", 3.5)
    knee_r = data.xpos[model.body("shank_r").id]
    knee_l = data.xpos[model.body("shank_l").id]
    assert knee_r[2] - knee_l[2] > 0.2


def test_the_torso_occludes_a_ray_through_the_body(model):
    data = pose(model, "rest", 0.0)
    chest = data.xpos[model.body("node_chest").id]
    start = chest + np.array([3.0, 0, 0])
    behind = chest - np.array([0.4, 0, 0])
    geomid = np.array([-1], dtype=np.int32)
    dist = mujoco.mj_ray(model, data, start, behind - start, BODY_GROUP, 1, -1, geomid)
    direction = (behind - start) / np.linalg.norm(behind - start)
    assert 0 < dist < 1
    assert model.geom_bodyid[geomid[0]] == model.body("thorax").id
    hit = start + dist * (behind - start)
    assert np.dot(hit - chest, direction) == pytest.approx(0.0015, abs=1e-6)  # under the board


def test_sit_to_stand_chair_is_an_occluding_prop():
    motion = load_motion(MOTIONS_DIR / "sit_to_stand.toml")
    model = load_model(HUMANOID_XML, motion)
    seat = model.geom("prop_seat")
    assert seat.group == 1
    data = mujoco.MjData(model)
    data.qpos[:] = motion.qpos(model, [0.0])[0]
    mujoco.mj_forward(model, data)
    thigh_low = geom_z_extent(model, data, model.geom("thigh_r").id)[0]
    seat_top = geom_z_extent(model, data, seat.id)[1]
    assert thigh_low == pytest.approx(seat_top, abs=0.005)


def test_body_poses_match_mujoco_for_nodes(model):
    motion = load_motion(MOTIONS_DIR / "walk_across.toml")
    data = mujoco.MjData(model)
    rows = motion.qpos(model, [0.0, 1.0, 2.0])
    ids = [model.body(f"node_{n}").id for n in NODES]
    pos, quat = body_poses(model, data, rows, ids)
    assert pos.shape == (3, 5, 3) and quat.shape == (3, 5, 4)
    data.qpos[:] = rows[2]
    mujoco.mj_forward(model, data)
    assert np.allclose(pos[2], data.xpos[ids]) and np.allclose(quat[2], data.xquat[ids])


def test_playback_of_60_s_at_120_hz(model):
    """A whole minute at the twin's rate plays back to finite poses inside the room (its speed
    is `lhtwin bench twin`'s to measure, not a test's)."""
    motion = load_motion(MOTIONS_DIR / "gait_in_place.toml")
    times = np.arange(60 * 120) / 120.0
    ids = [model.body(f"node_{n}").id for n in NODES]
    qpos = motion.qpos(model, times)
    pos, quat = body_poses(model, mujoco.MjData(model), qpos, ids)
    assert pos.shape == (len(times), len(NODES), 3) and quat.shape == (len(times), len(NODES), 4)
    assert np.isfinite(pos).all() and np.all(np.abs(pos) < 5.0)
    assert np.allclose(np.linalg.norm(quat, axis=-1), 1.0)


def write(tmp_path, text):
    path = tmp_path / "m.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, field", [
    ("duration_s = 1\n", "keyframe"),
    ("[[keyframe]]\ntime_s = 0\n", "duration_s"),
    ("duration_s = 1\nspeed = 2\n[[keyframe]]\ntime_s = 0\n", "speed"),
    ("duration_s = 1\n[[keyframe]]\ntime_s = 0.5\n[[keyframe]]\ntime_s = 0.2\n", "keyframe.time_s"),
    ("duration_s = 1\n[[keyframe]]\ntime_s = 0\nroot_pos_m = [0, 1]\n", "keyframe[0].root_pos_m"),
    ("duration_s = 1\nloop = true\n[[keyframe]]\ntime_s = 0\n", "period_s"),
    ("duration_s = 1\n[[keyframe]]\ntime_s = 0\n[keyframe.joints_deg]\nknee_r = \"a\"\n",
     "keyframe[0].joints_deg.knee_r"),
    ("duration_s = 1\n[[keyframe]\n", None),
])
def test_bad_motion_files_name_the_field(tmp_path, text, field):
    path = write(tmp_path, text)
    with pytest.raises(InputError) as err:
        load_motion(path)
    assert err.value.field == field and err.value.path == str(path)
    assert str(err.value).startswith(str(path))


@pytest.mark.parametrize("joints, field", [
    ("knee_r = 170", "keyframe[0].joints_deg.knee_r"),
    ("knee = 10", "joints_deg.knee"),
    ("neck = 10", "joints_deg.neck"),
    ("neck = [80, 0, 0]", "keyframe[0].joints_deg.neck"),
])
def test_joints_are_checked_against_the_model(tmp_path, model, joints, field):
    motion = load_motion(write(tmp_path, f"duration_s = 1\n[[keyframe]]\ntime_s = 0\n[keyframe.joints_deg]\n{joints}\n"))
    with pytest.raises(InputError) as err:
        motion.qpos(model, [0.0])
    assert err.value.field == field


def test_ball_joint_takes_extrinsic_euler_degrees(tmp_path, model):
    motion = load_motion(write(tmp_path, "duration_s = 1\n[[keyframe]]\ntime_s = 0\n[keyframe.joints_deg]\n"
                                         "neck = [0, 30, 0]\nknee_r = 45\n"))
    q = motion.qpos(model, [0.0])[0]
    adr = model.jnt_qposadr[model.joint("neck").id]
    s, c = np.sin(np.radians(15)), np.cos(np.radians(15))
    assert np.allclose(q[adr:adr + 4], [c, 0, s, 0])
    assert q[model.jnt_qposadr[model.joint("knee_r").id]] == pytest.approx(np.radians(45))
