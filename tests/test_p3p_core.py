"""The compiled one-station start (estimator/lm_core.c lm_p3p_starts through estimator.lm_core)
equals its numpy reference (initial.p3p_starts_numpy): the same owners and number of
solutions per measurement, in the same order, positions and rotations within 1e-9, on the
jig's 3-photodiode node, the paper's 5 cm board, the 4-photodiode flat deck (a rectangle:
equal triangles, numpy.argmax's first-of-equals), a 32-photodiode node, with and without the
calibration, angles and stations missing; no solution in either with fewer than 3 full
photodiodes or collinear ones; and end to end through estimate_nodes on a two-station gait
and the real headset (every cycle one station's P3P)."""
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from conftest import compiled_and_reference  # noqa: E402
from estimator import batch, initial, lm_core  # noqa: E402
from estimator.bench import jig_truth  # noqa: E402
from estimator.initial import p3p_starts, p3p_starts_numpy  # noqa: E402
from estimator.model import MeasurementModel  # noqa: E402
from estimator.nodes import estimate_nodes  # noqa: E402
from estimator.rotations import exp_so3  # noqa: E402
from lighthouse import config  # noqa: E402
from lighthouse.config import Node, Photodiode  # noqa: E402

lm_core.load()      # built by `pip install -e .`: a missing library is a broken install


def _stations(name="room_2stations"):
    return config.load_stations(ROOT / "scenes" / "stations" / f"{name}.toml")


def _big_node(n_pd=32):
    """A headset-sized node: n_pd photodiodes on a 10 cm shell."""
    d = np.random.default_rng(7).normal(size=(n_pd, 3))
    pos = 0.1 * d / np.linalg.norm(d, axis=1, keepdims=True)
    return Node("big", [Photodiode(f"p{i}", i, pos[i], pos[i] / 0.1) for i in range(n_pd)])


def _node(name):
    if name == "jig":
        return jig_truth()[0].node
    if name == "board":            # scenes/arrays/pd3_board5cm.toml
        return config.load_rig(ROOT / "scenes" / "rigs" / "humanoid_5nodes.toml").nodes[0]
    if name == "deck":             # scenes/arrays/deck4_crazyflie.toml
        return config.load_rig(ROOT / "scenes" / "rigs" / "humanoid_5decks.toml").nodes[0]
    return _big_node()


def _poses(rng, n):
    p = np.array([0.1, -0.5, 1.2]) + rng.normal(0, 0.4, (n, 3))
    return p, np.array([exp_so3(rng.normal(0, 1.5, 3)) for _ in range(n)])


def _angles(model, rng, n=200, sigma=1e-4, missing=0.1):
    """n measurements in random poses; a share of single angles missing, the second station
    (if any) lost on the first third, one measurement with no angle."""
    p, R = _poses(rng, n)
    a = np.array([model.measurement_from_pose(p[i], R[i], sigma, rng) for i in range(n)])
    a[rng.random(a.shape) < missing] = np.nan
    if model.n_st > 1:
        a[: n // 3, :, 1] = np.nan
    a[n // 2] = np.nan
    return a, p, R


def _compare(model, a):
    (owner, p, R), ref = compiled_and_reference(p3p_starts, p3p_starts_numpy, model, a)
    np.testing.assert_array_equal(owner, ref[0])            # owners, counts and their order
    assert owner.dtype.kind == "i" and p.shape == (len(owner), 3) and R.shape == (len(owner), 3, 3)
    if len(owner):
        assert np.abs(p - ref[1]).max() < 1e-9
        assert np.abs(R - ref[2]).max() < 1e-9
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    return owner, p, R


@pytest.mark.parametrize("node", ["jig", "board", "deck", "big"])
@pytest.mark.parametrize("calibrated", [True, False])
def test_compiled_starts_equal_the_numpy_reference(node, calibrated):
    model = MeasurementModel(_node(node), _stations(), calibrated=calibrated)
    a, p_true, R_true = _angles(model, np.random.default_rng(model.n_pd + 10 * calibrated),
                                sigma=1e-5)
    owner, p, R = _compare(model, a)
    assert (np.diff(owner) >= 0).all() and 0 < len(owner) <= 8 * len(a)
    assert len(np.unique(owner)) > 0.5 * len(a) and len(a) // 2 not in owner
    if not calibrated:
        # the truth is among each measurement's solutions (within the scan's interpolation
        # and the noise; the rays are the ideal model's, so with the calibration's 20-60 mrad
        # phases the starts are tens of cm off and only the solver reaches the truth)
        near = [np.linalg.norm(p[owner == i] - p_true[i], axis=1).min() < 0.05
                for i in np.unique(owner)]
        assert np.mean(near) > 0.8


def test_more_solutions_than_the_first_call_has_room_for():
    model = MeasurementModel(_node("board"), _stations())
    a, _, _ = _angles(model, np.random.default_rng(5), n=40)
    ref = p3p_starts_numpy(model, a)
    got = lm_core.p3p_starts(model, a, initial._p3p_grid(), initial.COLLINEAR_RTOL,
                             initial.P3P_DISC_RTOL, capacity=1)
    assert len(ref[0]) > 1
    np.testing.assert_array_equal(got[0], ref[0])
    assert np.abs(got[1] - ref[1]).max() < 1e-9 and np.abs(got[2] - ref[2]).max() < 1e-9


def test_fewer_than_three_full_photodiodes_give_nothing():
    model = MeasurementModel(_node("big"), _stations())
    a, _, _ = _angles(model, np.random.default_rng(6), n=60, missing=0.0)
    a[:, 2:, :, 1] = np.nan         # both stations: only 2 photodiodes with both angles
    a[:30, 2:, 0, 0] = np.nan
    owner, _, _ = _compare(model, a)
    assert len(owner) == 0
    empty = p3p_starts(model, a[:0])
    assert [x.shape for x in empty] == [(0,), (0, 3), (0, 3, 3)]


@pytest.mark.parametrize("bend", [0.0, 1e-6])
def test_collinear_photodiodes_give_nothing(bend):
    """4 photodiodes on a line (or within 1e-6 m of it over 6 cm): the rotation about the line
    is undetermined, no start from either path."""
    pd = [Photodiode(f"p{i}", i, np.array([0.02 * i, bend * (i == 2), 0.0]),
                     np.array([0.0, 0.0, 1.0])) for i in range(4)]
    model = MeasurementModel(Node("line", pd), _stations())
    a, _, _ = _angles(model, np.random.default_rng(4), n=50, missing=0.0)
    owner, _, _ = _compare(model, a)
    assert len(owner) == 0


def test_one_station_and_four_stations():
    for sts in (_stations()[:1], _stations("room_4stations")):
        model = MeasurementModel(_node("deck"), sts)
        a, _, _ = _angles(model, np.random.default_rng(len(sts)), n=100)
        owner, _, _ = _compare(model, a)
        assert len(owner) > 50


def _same_estimates(monkeypatch, groups, rig, stations, noise, tol=1e-9):
    c = estimate_nodes(groups, rig, stations, angle_noise_sigma_rad=noise)
    monkeypatch.setattr(batch, "p3p_starts", p3p_starts_numpy)
    monkeypatch.setattr(initial, "p3p_starts", p3p_starts_numpy)    # multi_starts' one
    ref = estimate_nodes(groups, rig, stations, angle_noise_sigma_rad=noise)
    """The same status on every pose; every pose but the ambiguous ones within 1e-9 m.  An
    ambiguous pose's position is one of its equally fitting minima, which one decided by
    rms differences below the solver's tolerance: starts 1e-11 apart may report the other
    (measured: 3 of 268 poses of the 2 s gait, 2 to 11 mm apart; its status says so).  tol:
    the rest's, the LM's stopping tolerance (COST_RTOL) where starts differ by rounding."""
    assert len(c) == len(ref) > 10
    np.testing.assert_array_equal(c.status, ref.status)
    assert (c.status == "ok").mean() > 0.5
    has = ~np.isnan(c.position[:, 0])
    np.testing.assert_array_equal(has, ~np.isnan(ref.position[:, 0]))
    sure = has & ~np.char.startswith(c.status.astype(str), "ambiguous")
    assert sure.sum() > 0.5 * len(c)
    assert np.abs(c.position[sure] - ref.position[sure]).max() < tol


def test_gait_estimates_equal_with_the_numpy_p3p(monkeypatch, gait_2s):
    groups, rig, stations, noise = gait_2s
    _same_estimates(monkeypatch, groups, rig, stations, noise)


def test_real_headset_estimates_equal_with_the_numpy_p3p(monkeypatch, real_headset):
    rig, stations, groups, _, _ = real_headset
    # measured: 3.1e-9 m on one pose (the solver's tolerance), 0 on most
    _same_estimates(monkeypatch, groups, rig, stations, None, tol=1e-8)


def test_angles_not_finite_or_at_the_ray_limit():
    """An infinite or huge angle, or an azimuth of 90 degrees (the ray (1, tan, tan) at
    infinity): the same in both paths (no solution from the measurement that uses it)."""
    model = MeasurementModel(_node("board"), _stations())
    a, _, _ = _angles(model, np.random.default_rng(2), n=20, missing=0.0)
    a[0, 0, 0, 0] = np.inf
    a[1, 2, 1, 1] = -np.inf
    a[2, 1, 0, 0] = 1e300
    a[3, :, 0, 0] = np.pi / 2
    with np.errstate(all="ignore"):
        owner, _, _ = _compare(model, a)
    assert 0 not in owner and 3 not in owner and len(np.unique(owner)) > 10
