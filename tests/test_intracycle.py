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
