"""Motion within a cycle (estimator/intracycle.py): a node crossing the room at 2.5 m/s."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from estimator import MeasurementModel  # noqa: E402
from estimator.intracycle import neighbour_velocities  # noqa: E402
from estimator.nodes import estimate_nodes  # noqa: E402
from estimator.rotations import exp_so3  # noqa: E402
from estimator.tracking import stream_table, synthetic_stream  # noqa: E402
from lighthouse import config  # noqa: E402
from lighthouse.pipeline import group_measurements  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
R0 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # board z -> world +x
P0 = np.array([0.11, -0.8, 1.25])
V = np.array([0.3, 2.5, 0.2])                   # 2.5 m/s across the stations' view
W = np.radians([0.0, 40.0, 60.0])


def pose_at(t):
    return P0 + V * t, exp_so3(W * t) @ R0


@pytest.fixture(scope="module")
def setup():
    rig = config.load_rig(ROOT / "scenes" / "rigs" / "humanoid_5nodes.toml")
    rig = config.Rig([rig.node("chest")])
    stations = config.load_stations(ROOT / "scenes" / "stations" / "room_2stations.toml")
    model = MeasurementModel(rig.node("chest"), stations)
    s = synthetic_stream(model, pose_at, 0.0, 0.6, 65e-6, np.random.default_rng(2))
    table = stream_table(s, rig.node("chest"), stations)
    return rig, stations, group_measurements(table, rig, stations)


def errors_mm(poses):
    ok = poses.status == "ok"
    truth = np.array([pose_at(t)[0] for t in poses.t_s[ok]])
    return np.linalg.norm(poses.position[ok] - truth, axis=1) * 1e3


def test_constant_velocity_cycles_remove_the_smear(setup):
    rig, stations, groups = setup
    off = estimate_nodes(groups, rig, stations, sigma_rad=1e-3, intracycle=False)
    on = estimate_nodes(groups, rig, stations, sigma_rad=1e-3)
    # treated as one instant, the smear is a residual the declared noise cannot explain: no
    # pose is ok (estimator.consistency); each angle at its own time, every one is
    assert not (off.status == "ok").any()
    assert (on.status == "ok").all()
    truth = np.array([pose_at(t)[0] for t in off.t_s])
    e_off = np.linalg.norm(off.position - truth, axis=1) * 1e3
    e_on = errors_mm(on)
    # a cycle's angles span 33 ms = 83 mm of travel: treated as one instant the pose is off
    # by ~40 mm (measured 38.6-42.3); each angle at its own time: 0.05-0.32 mm
    assert np.median(e_off) > 25.0
    assert np.median(e_on) < 0.5 and e_on.max() < 1.0
    # and the fit: the smear is a residual the constant-velocity pose explains
    assert np.nanmedian(on.rms_residual_rad) < 0.2 * np.nanmedian(off.rms_residual_rad)


def test_a_still_node_is_left_as_it_was(setup):
    rig, stations, _ = setup
    model = MeasurementModel(rig.node("chest"), stations)
    s = synthetic_stream(model, lambda t: (P0, R0), 0.0, 0.3, 65e-6, np.random.default_rng(5))
    g = group_measurements(stream_table(s, rig.node("chest"), stations), rig, stations)
    off = estimate_nodes(g, rig, stations, sigma_rad=1e-3, intracycle=False)
    on = estimate_nodes(g, rig, stations, sigma_rad=1e-3)
    np.testing.assert_array_equal(on.position, off.position)


def test_neighbour_velocities_central_one_sided_and_gaps():
    t = np.array([0.0, 1 / 30, 2 / 30, 3 / 30, 0.5])
    p = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0], [0.0, 0, 0]])
    R = np.stack([exp_so3(np.array([0.0, 0.0, 3.0 * x])) for x in t])
    ok = np.array([True, True, False, True, True])
    v, w, has = neighbour_velocities(t, p, R, ok)
    assert list(has) == [True, True, False, True, False]   # the last is 0.4 s from the others
    np.testing.assert_allclose(v[[0, 1, 3]], [[3.0, 0, 0]] * 3, atol=1e-12)
    np.testing.assert_allclose(w[[0, 1, 3]], [[0, 0, 3.0]] * 3, atol=1e-9)


def test_an_exactly_determined_cycle_is_left_as_it_was():
    """The jig's 3-photodiode node still before one station: 6 angles a cycle, fitted exactly
    whatever the shifts, so "fitted better" would compare rounding; the noise's apparent
    velocities (the depth's sd is centimetres) once made the C kernel and numpy disagree by
    8 mm there.  Never corrected, and both backends agree."""
    from estimator import lm
    from estimator.bench import jig_truth

    model, poses, noise = jig_truth()
    _, p, R = poses[0]
    stations = model.stations[:1]
    one = MeasurementModel(model.node, stations)
    rig = config.Rig([model.node])
    s = synthetic_stream(one, lambda t: (p, R), 0.0, 1.0, noise, np.random.default_rng(4))
    g = group_measurements(stream_table(s, model.node, stations), rig, stations)
    runs = {}
    for be in ("numpy", "compiled"):
        with lm.using(be):
            runs[be] = (estimate_nodes(g, rig, stations), estimate_nodes(g, rig, stations,
                                                                          intracycle=False))
    for on, off in runs.values():
        np.testing.assert_array_equal(on.position, off.position)
    ok = (runs["numpy"][0].status == "ok") & (runs["compiled"][0].status == "ok")
    assert ok.sum() > 20
    np.testing.assert_allclose(runs["numpy"][0].position[ok], runs["compiled"][0].position[ok],
                               atol=1e-8)


def _shift_problem(model, rng, n=60, missing=0.3):
    """n cycles about P0 / R0 with random velocities (rows 0-4 still, 5-9 spinning at
    100-400 rad/s, one cycle with no angle) and angle times within +-20 ms of t_ref."""
    shape = (n, model.n_pd, model.n_st, 2)
    p = P0 + rng.normal(0, 0.3, (n, 3))
    R = exp_so3(rng.normal(0, 1.0, (n, 3))) @ R0
    v = rng.normal(0, 2.0, (n, 3))
    w = rng.normal(0, 10.0, (n, 3))
    v[:5], w[:5] = 0.0, 0.0
    w[5:10] *= 10.0 + 30.0 * rng.random((5, 1))
    t_ref = np.arange(n) / 30.0
    angle_t = t_ref[:, None, None, None] + rng.uniform(-0.02, 0.02, shape)
    angle_t[rng.random(shape) < missing] = np.nan
    angle_t[11] = np.nan
    return angle_t, t_ref, p, R, v, w


@pytest.mark.parametrize("stations", ["room_2stations", "room_4stations", "one"])
def test_compiled_angle_shifts_equal_the_numpy_reference(stations):
    from estimator import lm
    from estimator.intracycle import angle_shifts, angle_shifts_numpy

    rig = config.load_rig(ROOT / "scenes" / "rigs" / "humanoid_5nodes.toml")
    name = "room_2stations" if stations == "one" else stations
    sts = config.load_stations(ROOT / "scenes" / "stations" / f"{name}.toml")
    model = MeasurementModel(rig.node("chest"), sts[:1] if stations == "one" else sts)
    problem = _shift_problem(model, np.random.default_rng(len(model.stations)))
    assert lm.compiled_available()
    c = angle_shifts(model, *problem)
    ref = angle_shifts_numpy(model, *problem)
    with lm.using("numpy"):
        np.testing.assert_array_equal(angle_shifts(model, *problem), ref)
    np.testing.assert_array_equal(np.isnan(c), np.isnan(problem[0]))
    assert np.isnan(c[11]).all()
    present = ~np.isnan(c)
    # a spinning cycle's photodiodes swing through whole turns (shifts up to the chest
    # node's angular size, ~0.05 rad at 2-3 m), a still one's shifts are exactly 0
    assert np.abs(c[5:10][present[5:10]]).max() > 5e-3
    assert (c[:5][present[:5]] == 0.0).all() and (ref[:5][present[:5]] == 0.0).all()
    np.testing.assert_allclose(c[present], ref[present], rtol=0, atol=1e-12)


def test_angle_shifts_out_of_range_are_refused():
    from estimator import lm_core
    rig = config.load_rig(ROOT / "scenes" / "rigs" / "humanoid_5nodes.toml")
    sts = config.load_stations(ROOT / "scenes" / "stations" / "room_2stations.toml")
    model = MeasurementModel(rig.node("chest"), sts)
    p, R, z = P0[None], R0[None], np.zeros((1, 3))
    for cycle, pd, col in ((1, 0, 0), (-1, 0, 0), (0, model.n_pd, 0), (0, 0, 4)):
        with pytest.raises(IndexError):
            lm_core.angle_shifts(model, p, R, z, z, [cycle], [0.01], [pd], [col])


def test_moving_node_estimates_equal_with_the_numpy_shifts(setup, monkeypatch):
    """End to end on the node crossing the room: the compiled shifts change no status and
    no position beyond rounding."""
    from estimator import intracycle
    rig, stations, groups = setup
    c = estimate_nodes(groups, rig, stations, sigma_rad=1e-3)
    monkeypatch.setattr(intracycle, "angle_shifts", intracycle.angle_shifts_numpy)
    ref = estimate_nodes(groups, rig, stations, sigma_rad=1e-3)
    assert len(c) == len(ref) > 10
    np.testing.assert_array_equal(c.status, ref.status)
    ok = c.status == "ok"
    assert ok.all()
    assert np.abs(c.position - ref.position).max() < 1e-9
