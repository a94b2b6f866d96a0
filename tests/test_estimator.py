"""Estimator: model, Jacobian, Nelder-Mead baseline, LM, determinability (estimator/)."""
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from lighthouse.geometry import (measured_angles, measured_angles_and_jacobian,  # noqa: E402
                             measured_angles_jacobian, rotor_calibration)
from estimator import (DEFAULT_PRIOR, Measurement, MeasurementModel, Prior,  # noqa: E402
                       estimate, estimate_many)
from estimator.bench import jig_truth  # noqa: E402
from estimator.lm import BatchObjective, solve_lm, solve_lm_batch  # noqa: E402
from estimator.objective import Objective  # noqa: E402
from estimator.rotations import (euler_rate_matrix, euler_to_matrix, exp_so3,  # noqa: E402
                                 log_so3, matrix_to_euler, wrap_angle)

MODEL, POSES, NOISE = jig_truth()


def pose_errors(est, p, R):
    """(position error m, rotation error rad)."""
    r_est = euler_to_matrix(*est.euler)
    return np.linalg.norm(est.position - p), np.linalg.norm(log_so3(r_est @ R.T))


def meas(angles):
    return Measurement("node", 0, 0.0, angles)


# ------------------------------------------------------------------------- model
def test_model_matches_geometry_per_station():
    _, p, R = POSES[1]
    pw = MODEL.world_points(p, R)
    ref = np.stack([measured_angles(s.pose.to_station(pw), s.calibration)
                    for s in MODEL.stations], axis=1)
    np.testing.assert_allclose(MODEL.predict(p, R), ref, atol=1e-15)
    c, _ = MODEL.predict_with_jacobian(p, R)
    np.testing.assert_allclose(c, ref, atol=1e-15)


def test_uncalibrated_model_is_ideal():
    ideal = MeasurementModel(MODEL.node, MODEL.stations, calibrated=False)
    _, p, R = POSES[0]
    ps = ideal.station_points(ideal.world_points(p, R))
    expect = np.stack([np.arctan2(ps[..., 1], ps[..., 0]), np.arctan2(ps[..., 2], ps[..., 0])], -1)
    np.testing.assert_allclose(ideal.predict(p, R), expect, atol=1e-15)
    assert np.abs(ideal.predict(p, R) - MODEL.predict(p, R)).max() > 1e-3  # calibration matters


def test_model_batched():
    ps = np.stack([p for _, p, _ in POSES])
    rs = np.stack([r for _, _, r in POSES])
    c, j = MODEL.predict_with_jacobian(ps, rs)
    for i, (_, p, r) in enumerate(POSES):
        np.testing.assert_allclose(c[i], MODEL.predict(p, r), atol=1e-15)
        np.testing.assert_allclose(j[i], MODEL.predict_with_jacobian(p, r)[1], atol=1e-15)


def test_angle_jacobian_vs_finite_differences():
    rng = np.random.default_rng(3)
    pts = rng.normal([2.5, 0.3, -0.8], 0.5, (20, 3))
    for s in MODEL.stations:
        cal = s.calibration
        j = measured_angles_jacobian(pts, cal)
        _, j2 = measured_angles_and_jacobian(pts, rotor_calibration(cal))
        np.testing.assert_allclose(j2, j, atol=1e-14)
        h = 1e-6
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            fd = (measured_angles(pts + d, cal) - measured_angles(pts - d, cal)) / (2 * h)
            np.testing.assert_allclose(j[..., k], fd, atol=1e-8)


@pytest.mark.parametrize("calibrated", [True, False])
def test_pose_jacobian_vs_finite_differences(calibrated):
    model = MeasurementModel(MODEL.node, MODEL.stations, calibrated=calibrated)
    R = Rotation.from_euler("xyz", [0.3, -0.2, 1.1]).as_matrix()
    p = np.array([0.2, 0.5, 0.9])
    _, j = model.predict_with_jacobian(p, R)
    h = 1e-6
    for i in range(6):
        d = np.zeros(6)
        d[i] = h
        fd = (model.predict(p + d[:3], exp_so3(d[3:]) @ R)
              - model.predict(p - d[:3], exp_so3(-d[3:]) @ R)) / (2 * h)
        np.testing.assert_allclose(j[..., i], fd, atol=1e-9)


def test_rotation_helpers():
    e = np.array([0.3, -0.4, 2.0])
    R = euler_to_matrix(*e)
    np.testing.assert_allclose(R, Rotation.from_euler("xyz", e).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(matrix_to_euler(R), e, atol=1e-12)
    # euler_rate_matrix: phi = E de
    de = np.array([1e-7, -2e-7, 3e-7])
    phi = log_so3(euler_to_matrix(*(e + de)) @ R.T)
    np.testing.assert_allclose(phi, euler_rate_matrix(e) @ de, atol=1e-13)
    # and its closed-form inverse, over Euler angles short of gimbal lock
    from estimator.rotations import euler_rate_matrix_inverse
    es = np.random.default_rng(3).uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], (200, 3))
    np.testing.assert_allclose(euler_rate_matrix_inverse(es),
                               np.linalg.inv(euler_rate_matrix(es)), rtol=1e-10, atol=1e-12)
    a = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 0.1]))
    np.testing.assert_allclose(a, [np.pi, np.pi, np.pi, 0.1], atol=1e-12)


# ------------------------------------------------------------------------- the paper's baseline
@pytest.mark.parametrize("k", range(3))
def test_nelder_mead_noise_free_recovers_jig_poses(k):
    name, p, R = POSES[k]
    est = estimate(meas(MODEL.predict(p, R)), MODEL, solver="nelder-mead")
    dp, da = pose_errors(est, p, R)
    assert est.status == "ok", est.status
    assert dp < 1e-4 and np.degrees(da) < 0.01, (name, dp, np.degrees(da))
    assert est.solver == "nelder-mead" and est.fevals > 0 and est.n_angles == 12
    assert est.covariance.shape == (6, 6) and est.euler_covariance.shape == (6, 6)


@pytest.mark.parametrize("pair", [((0, 0, 0), (0, 0, 1)), ((0, 1, 0), (0, 1, 1)),
                                  ((0, 0, 0), (1, 1, 1)), ((2, 0, 1), (2, 1, 0)),
                                  ((1, 0, 0), (1, 1, 0))])
def test_two_angles_missing(pair):
    for k, (name, p, R) in enumerate(POSES):
        m = meas(MODEL.predict(p, R)).without(*pair)
        solver = "nelder-mead" if k == 0 else "lm"   # NM once per pair keeps the suite fast
        est = estimate(m, MODEL, solver=solver)
        dp, da = pose_errors(est, p, R)
        assert est.status == "ok" and est.n_angles == 10, (name, pair, est.status)
        assert dp < 1e-4 and np.degrees(da) < 0.01, (name, pair, dp, np.degrees(da))


def test_too_few_angles_underdetermined():
    _, p, R = POSES[0]
    a = MODEL.predict(p, R)
    a[:, 1] = np.nan
    a[0, 0, 0] = np.nan
    est = estimate(meas(a), MODEL, solver="lm")
    assert est.status == "underdetermined: 5 angles, need 6"
    assert np.all(np.isnan(est.position))


@pytest.mark.parametrize("case", ["pd1 both + pd2 ray", "two photodiodes only"])
def test_rank_deficient_reported(case):
    _, p, R = POSES[1]
    full = MODEL.predict(p, R)
    a = full.copy()
    if case == "pd1 both + pd2 ray":       # 6 angles, rotation about pd1-pd2 unobservable
        a[1:] = np.nan
        a[1, 0] = full[1, 0]
    else:
        a[2] = np.nan
    est = estimate(meas(a), MODEL, solver="lm")
    assert est.status.startswith("rank-deficient"), est.status


def test_single_station_ambiguity_reported_or_resolved():
    for name, p, R in POSES:
        for s in (0, 1):
            a = MODEL.predict(p, R)
            a[:, 1 - s] = np.nan
            # without a prior: the mirror solution fits as well -> reported, never picked silently
            e0 = estimate(meas(a), MODEL, solver="lm", prior=Prior.none())
            assert e0.status.startswith("ambiguous"), (name, s, e0.status)
            assert e0.alternatives
            # with the upright prior: resolved at the jig (measured), and said so
            e1 = estimate(meas(a), MODEL, solver="lm", prior=DEFAULT_PRIOR)
            assert e1.ok and "resolved by the prior" in e1.note, (name, s, e1.status)
            dp, da = pose_errors(e1, p, R)
            assert dp < 1e-4 and np.degrees(da) < 0.01


# ------------------------------------------------------------------------- LM
def test_lm_and_nelder_mead_agree_on_noisy_data():
    rng = np.random.default_rng(7)
    for name, p, R in POSES:
        m = meas(MODEL.measurement_from_pose(p, R, NOISE, rng))
        a = estimate(m, MODEL, solver="nelder-mead")
        b = estimate(m, MODEL, solver="lm")
        assert a.ok and b.ok
        ra, rb = euler_to_matrix(*a.euler), euler_to_matrix(*b.euler)
        assert np.linalg.norm(a.position - b.position) < 1e-6
        assert np.linalg.norm(log_so3(ra @ rb.T)) < 1e-6
        assert abs(a.nll - b.nll) < 1e-9


def test_lm_warm_start_and_batch():
    rng = np.random.default_rng(11)
    _, p, R = POSES[2]
    angles = np.stack([MODEL.measurement_from_pose(p, R, NOISE, rng) for _ in range(20)])
    obj0 = Objective(MODEL, angles[0], np.radians(2.5), DEFAULT_PRIOR)
    single = [solve_lm(Objective(MODEL, a, np.radians(2.5), DEFAULT_PRIOR), p, R) for a in angles]
    pb, rb, cost, iters, conv = solve_lm_batch(
        BatchObjective(MODEL, angles, np.radians(2.5), DEFAULT_PRIOR),
        np.tile(p, (20, 1)), np.tile(R, (20, 1, 1)))
    assert conv.all()
    for i, s in enumerate(single):
        assert np.linalg.norm(pb[i] - s.position) < 1e-9
        assert np.linalg.norm(log_so3(rb[i] @ s.rotation.T)) < 1e-9
    assert obj0.nll(single[0].position, single[0].rotation) == pytest.approx(cost[0], abs=1e-12)
    # along a track
    ms = [Measurement("node", i, i / 30, a) for i, a in enumerate(angles)]
    track = estimate_many(ms, MODEL, solver="lm")
    assert all(e.ok for e in track)
    assert all(e.note == "warm start" for e in track[1:])
    assert max(e.iterations for e in track[1:]) <= 6


def test_station_order_checked():
    _, p, R = POSES[0]
    m = Measurement("node", 0, 0.0, MODEL.predict(p, R), stations=("B", "A"))
    with pytest.raises(ValueError):
        estimate(m, MODEL)


# ------------------------------------------------------------------------- staged grid
def _grid_measurement():
    """A chest node's cycle of 6 single angles (no photodiode with both angles of a station):
    only the orientation grid starts it, and it has several exact solutions."""
    from lighthouse import config
    root = Path(__file__).resolve().parents[1] / "scenes"
    rig = config.load_rig(root / "rigs" / "humanoid_5nodes.toml")
    stations = config.load_stations(root / "stations" / "room_2stations.toml")
    model = MeasurementModel(rig.node("chest"), stations)
    R0 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    a = model.measurement_from_pose(np.array([-0.3, -0.4, 1.5]), R0, 0.0,
                                    np.random.default_rng(0))
    sel = np.full(a.shape, np.nan)
    for i in [(0, 0, 0), (0, 1, 1), (1, 0, 1), (1, 1, 0), (2, 0, 0), (2, 1, 1)]:
        sel[i] = a[i]
    return model, sel


@pytest.mark.parametrize("proven", [True, False])
def test_the_grid_second_stage_is_left_out_only_where_the_ambiguity_is_proven(
        proven, monkeypatch):
    # without a prior the first stage finds two exact plausible solutions: settled, 'N or
    # more'; with the upright prior none is inside it (measured: 4.6-21 nats): nothing is
    # proven and the whole grid is searched, as in one stage
    from estimator import api, initial
    from estimator.batch import explore_batch
    model, angles = _grid_measurement()
    sigma = np.radians(2.5)
    prior = Prior.none() if proven else DEFAULT_PRIOR
    staged = api.explore(model, angles, sigma, prior)
    batched = explore_batch(model, angles[None], prior, sigma)[0]
    monkeypatch.setattr(initial, "GRID_FIRST_STAGE", 24)          # one stage: every start
    full = api.explore(model, angles, sigma, prior)
    assert full[3] is True
    assert staged[1:] == batched[1:]                               # counts and completeness
    def near(c, cands, tol):
        return min(np.linalg.norm(c["position"] - f["position"]) for f in cands) < tol
    assert all(near(c, batched[0], 1e-6) for c in staged[0])     # exact ties in either order
    status = api.ambiguity_status(*staged[1:3], prior, staged[0][0], staged[3])
    if proven:
        assert staged[3] is False and api.ambiguity_proven(staged[0])
        assert " or more plausible minima" in status and 2 <= staged[2] <= full[2]
        # every minimum the first stage kept is one the full search keeps
        assert all(near(c, full[0], 0.01) for c in staged[0][:staged[2]])
    else:
        assert staged[3] is True and staged[1:3] == full[1:3]
        assert not api.ambiguity_proven(staged[0])
        assert len(staged[0]) == len(full[0]) and all(near(c, full[0], 1e-9) for c in staged[0])


def test_a_node_with_no_determinable_cycle_is_reported_not_a_crash():
    # a node seen by too few photodiodes throughout (occluded for the whole recording): every
    # cycle underdetermined, on the batched stream path and the one-by-one path alike
    from lighthouse.config import Rig
    from lighthouse.pipeline import NodeMeasurements
    from estimator.nodes import estimate_nodes
    model = MODEL
    n = 6
    a = np.full((n,) + model.shape, np.nan)
    a[:, 0, 0, :] = 0.1
    angle_t = np.where(np.isnan(a), np.nan, 0.0) + np.arange(n)[:, None, None, None] * 0.03
    groups = {model.node.name: NodeMeasurements(model.node.name, np.arange(n),
                                                np.arange(n) * 0.03, a, angle_t)}
    rig = Rig([model.node])
    for batch in (True, False):
        t = estimate_nodes(groups, rig, model.stations, batch=batch)
        assert len(t) == n and all(s == "underdetermined: 2 angles, need 6" for s in t.status)
        assert np.isnan(t.position).all() and np.isnan(t.rms_residual_rad).all()
