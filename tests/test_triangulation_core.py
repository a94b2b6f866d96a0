"""The compiled triangulation start (estimator/lm_core.c lm_triangulation_starts through
estimator.lm_core) equals its numpy reference (initial.triangulation_starts_numpy): the same
ok flag on every measurement, positions and rotations within 1e-9, with angles and whole
photodiodes or stations missing, 1, 2 and 4 stations, with and without the calibration, on
3-photodiode nodes (the Kabsch fit's det sign correction) and collinear photodiodes; and end
to end through estimate_nodes."""
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from conftest import compiled_and_reference  # noqa: E402
from estimator import batch, initial, lm_core  # noqa: E402
from estimator.bench import jig_truth  # noqa: E402
from estimator.initial import triangulation_starts, triangulation_starts_numpy  # noqa: E402
from estimator.model import MeasurementModel  # noqa: E402
from estimator.nodes import estimate_nodes  # noqa: E402
from estimator.rotations import exp_so3  # noqa: E402
from estimator.tracking import stream_table, synthetic_stream  # noqa: E402
from lighthouse import config  # noqa: E402
from lighthouse.config import Node, Photodiode  # noqa: E402
from lighthouse.pipeline import group_measurements  # noqa: E402

lm_core.load()      # built by `pip install -e .`: a missing library is a broken install
P0 = np.array([0.11, -0.8, 1.25])


def _shell(flip=(1.0, 1.0, 1.0)):
    """6 photodiodes off the octahedron's vertices on a 4-5 cm shell: not coplanar (flip:
    their mirror image)."""
    d = np.array([[1, 0, 0.1], [-1, 0.1, 0], [0, 1, -0.1], [0.1, -1, 0], [0, 0.1, 1],
                  [-0.1, 0, -1]]) * np.array([0.04, 0.045, 0.05]) * np.asarray(flip)
    return Node("shell", [Photodiode(f"p{i}", i, x, x / np.linalg.norm(x))
                          for i, x in enumerate(d)])


def _node(name):
    if name == "shell":
        return _shell()
    rig = config.load_rig(ROOT / "scenes" / "rigs" / "humanoid_5nodes.toml")
    return rig.node(name)


def _stations(name):
    return config.load_stations(ROOT / "scenes" / "stations" / f"{name}.toml")


def _angles(model, rng, n=300, missing=0.15):
    """n noisy measurements about P0 in random orientations; some with a photodiode or a
    station lost whole, one with no angle."""
    out = []
    for _ in range(n):
        p = P0 + rng.normal(0, 0.4, 3)
        R = exp_so3(rng.normal(0, 1.5, 3))
        out.append(model.measurement_from_pose(p, R, 1e-3, rng))
    a = np.array(out)
    a[rng.random(a.shape) < missing] = np.nan
    a[:20, rng.integers(model.n_pd)] = np.nan
    a[20:40, :, rng.integers(model.n_st)] = np.nan
    a[40] = np.nan
    return a


def _compare(model, a):
    (ok, p, R), ref = compiled_and_reference(triangulation_starts, triangulation_starts_numpy,
                                             model, a)
    np.testing.assert_array_equal(ok, ref[0])
    if ok.any():
        assert np.abs(p[ok] - ref[1][ok]).max() < 1e-9
        assert np.abs(R[ok] - ref[2][ok]).max() < 1e-9
        np.testing.assert_allclose(np.linalg.det(R[ok]), 1.0, atol=1e-12)
    assert (p[~ok] == 0).all() and (R[~ok] == np.eye(3)).all()
    return ok


@pytest.mark.parametrize("node,stations,calibrated", [
    ("chest", "room_2stations", True), ("chest", "room_2stations", False),
    ("chest", "room_4stations", True), ("shank_l", "room_4stations", True),
    ("shell", "room_4stations", True), ("shell", "room_2stations", False)])
def test_compiled_starts_equal_the_numpy_reference(node, stations, calibrated):
    model = MeasurementModel(_node(node), _stations(stations), calibrated=calibrated)
    a = _angles(model, np.random.default_rng(model.n_pd + model.n_st))
    ok = _compare(model, a)
    assert 0.3 < ok.mean() < 1.0 and not ok[40]


def test_one_station_triangulates_nothing():
    # 2 planes per photodiode: no point, no start, in both paths
    model = MeasurementModel(_node("chest"), _stations("room_2stations")[:1])
    ok = _compare(model, _angles(model, np.random.default_rng(3), n=50))
    assert not ok.any()


def test_three_photodiodes_and_a_mirrored_rig():
    """The jig's 3-photodiode node (3 points: coplanar, the fit's third singular value 0); and
    the chest node's angles simulated with its photodiodes mirrored, so that the best
    orthogonal fit is a reflection and numpy's Kabsch corrects its det sign on every one."""
    model, poses, _ = jig_truth()
    rng = np.random.default_rng(8)
    a = np.array([model.measurement_from_pose(poses[i % len(poses)][1],
                                              poses[i % len(poses)][2], 1e-4, rng)
                  for i in range(200)])
    assert _compare(model, a).all()
    sts = _stations("room_4stations")
    a = _angles(MeasurementModel(_shell((1.0, 1.0, -1.0)), sts), np.random.default_rng(9),
                n=100, missing=0.0)
    model = MeasurementModel(_shell(), sts)
    ok = _compare(model, a)
    pts = initial._triangulate_batch(model, a)
    full = ~np.isnan(pts).any(axis=(1, 2))
    assert full.sum() > 50 and ok[full].all()
    b = model.pd - model.pd.mean(axis=0)
    w = pts[full] - pts[full].mean(axis=1)[:, None]
    u, _, vt = np.linalg.svd(np.swapaxes(np.broadcast_to(b, w.shape), 1, 2) @ w)
    assert (np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)) < 0).all()


def test_collinear_photodiodes_give_no_start():
    pd = [Photodiode(f"p{i}", i, np.array([0.02 * i, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
          for i in range(4)]
    model = MeasurementModel(Node("line", pd), _stations("room_2stations"))
    ok = _compare(model, _angles(model, np.random.default_rng(4), n=50, missing=0.0))
    assert not ok.any()


def test_moving_node_estimates_equal_with_the_numpy_starts(monkeypatch):
    rig = config.Rig([_node("chest")])
    stations = _stations("room_2stations")
    model = MeasurementModel(rig.node("chest"), stations)
    R0 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    pose = lambda t: (P0 + np.array([0.3, 1.0, 0.1]) * t,  # noqa: E731
                      exp_so3(np.radians([0.0, 40.0, 60.0]) * t) @ R0)
    s = synthetic_stream(model, pose, 0.0, 0.5, 65e-6, np.random.default_rng(2))
    groups = group_measurements(stream_table(s, rig.node("chest"), stations), rig, stations)
    c = estimate_nodes(groups, rig, stations, sigma_rad=1e-3)
    monkeypatch.setattr(batch, "triangulation_starts", triangulation_starts_numpy)
    ref = estimate_nodes(groups, rig, stations, sigma_rad=1e-3)
    assert len(c) == len(ref) > 10
    np.testing.assert_array_equal(c.status, ref.status)
    assert (c.status == "ok").mean() > 0.9
    assert np.abs(c.position - ref.position).max() < 1e-9
