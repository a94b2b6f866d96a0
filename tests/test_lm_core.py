"""The compiled batched LM (estimator/lm_core.c through estimator.lm_core) equals the numpy
reference (lm.solve_lm_batch backend="numpy", MeasurementModel.predict_with_jacobian) within
the solver's tolerance: poses, costs, iterations, convergence and rms, with angles missing,
with each prior term active, on one-station fits, on a 32-photodiode node seen by 4 stations,
near the rotor axes, and end to end on a simulated gait and the real headset (same status on
every pose, positions within 1e-8 m).  A missing library falls back to numpy with a warning."""
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from estimator import lm, lm_core  # noqa: E402
from estimator.bench import jig_truth  # noqa: E402
from estimator.lm import BatchObjective, solve_lm_batch  # noqa: E402
from estimator.rotations import exp_so3  # noqa: E402
from estimator.model import MeasurementModel  # noqa: E402
from estimator.nodes import estimate_nodes  # noqa: E402
from estimator.prior import Prior  # noqa: E402
from lighthouse.config import Node, Photodiode, Station  # noqa: E402
from lighthouse.geometry import (Calibration, StationPose, euler_to_rotation,  # noqa: E402
                                 look_at_rotation)

# built by `pip install -e .` (setup.py): a missing library is a broken install, not a skip
lm_core.load()



def _problem(model, poses, rng, n=120, tilt_deg=0.0, missing=0.1):
    ang, p0, r0 = [], [], []
    tilt = euler_to_rotation(np.radians(tilt_deg), 0.0, 0.0).as_matrix()
    for _ in range(n):
        _, p, R = poses[rng.integers(len(poses))]
        R = tilt @ (R.as_matrix() if hasattr(R, "as_matrix") else np.asarray(R))
        a = model.measurement_from_pose(p, R, 65e-6, rng)
        a[rng.random(a.shape) < missing] = np.nan
        ang.append(a)
        p0.append(p + rng.normal(0, 0.01, 3))
        r0.append(exp_so3(rng.normal(0, 0.05, 3)) @ R)
    return np.array(ang), np.array(p0), np.array(r0)


def _compare(model, ang, p0, r0, prior, sigma=np.radians(2.5)):
    b = BatchObjective(model, ang, sigma, prior)
    c = solve_lm_batch(b, p0, r0, backend="compiled", with_rms=True)
    ref = solve_lm_batch(b, p0, r0, backend="numpy", with_rms=True)
    # the solver's tolerance: a stop on COST_RTOL leaves a flat valley's pose to ~1e-8 here
    # (the NM / LM agreement bound is 1e-6 m and 1e-6 rad)
    assert np.abs(c[0] - ref[0]).max() < 1e-6
    assert np.abs(c[1] - ref[1]).max() < 1e-6
    np.testing.assert_allclose(c[2], ref[2], rtol=1e-6, atol=1e-12)
    same = c[3] == ref[3]                # rounding moves some stops by a step or two
    assert same.mean() > 0.5 and np.abs(c[3] - ref[3]).max() <= 3, (c[3] - ref[3])
    assert (c[4] == ref[4]).all()
    np.testing.assert_allclose(c[5], ref[5], rtol=1e-6, atol=1e-12)
    # orthonormal rotations
    eye = np.einsum("nji,njk->nik", c[1], c[1])
    assert np.abs(eye - np.eye(3)).max() < 1e-12
    return c


@pytest.mark.parametrize("prior", [Prior.none(), Prior.upright(60.0),
                                   Prior(upright_cone_deg=20.0, position_mean=(0.1, 0.0, 1.0),
                                         position_sigma_m=0.5)])
def test_kernel_equals_numpy_on_the_jig(prior):
    model, poses, _ = jig_truth()
    rng = np.random.default_rng(3)
    # tilted 40 deg: outside a 20 deg cone, so the upright term is active in the last case;
    # there at the physical noise (at 2.5 deg the prior against the data is a flat valley
    # both paths crawl along to MAX_ITER)
    ang, p0, r0 = _problem(model, poses, rng, tilt_deg=40.0)
    c = _compare(model, ang, p0, r0, prior,
                 sigma=65e-6 if prior.position_sigma_m else np.radians(2.5))
    assert c[4].all()


def test_kernel_equals_numpy_one_station_and_physical_sigma():
    model, poses, _ = jig_truth()
    one = MeasurementModel(model.node, model.stations[:1])
    rng = np.random.default_rng(4)
    ang, p0, r0 = _problem(one, poses, rng, n=60, missing=0.0)
    _compare(one, ang, p0, r0, Prior.upright(60.0), sigma=65e-6)


def _big_model(n_pd=32, n_st=4, tilt=None):
    """A headset-sized node (n_pd photodiodes on a 10 cm shell) and n_st calibrated stations
    around it: more of both than any fixed-size buffer for the jig would hold.  tilt: both
    rotors' tilt (rad), else random."""
    rng = np.random.default_rng(7)
    d = rng.normal(size=(n_pd, 3))
    pos = 0.1 * d / np.linalg.norm(d, axis=1, keepdims=True)
    node = Node("big", [Photodiode(f"p{i}", i, pos[i], pos[i] / 0.1) for i in range(n_pd)])
    sts = []
    for k in range(n_st):
        az = 2 * np.pi * k / n_st
        c = np.array([3.0 * np.cos(az), 3.0 * np.sin(az), 2.5])
        cal = Calibration(*(rng.normal(0, s, 2) for s in (0.02, 0.01, 0.005, 1.0, 0.004)))
        if tilt is not None:
            cal.tilt = np.array([tilt, -tilt])
        sts.append(Station(f"s{k}", k, StationPose(c, look_at_rotation(c, [0, 0, 1.0])), cal))
    return MeasurementModel(node, sts)


def test_any_photodiode_and_station_count():
    model = _big_model()
    rng = np.random.default_rng(8)
    poses = [("p", np.array([0.1 * k, -0.05 * k, 1.0 + 0.02 * k]),
              euler_to_rotation(*np.radians([10.0 * k, 5.0, 20.0 * k])).as_matrix())
             for k in range(5)]
    ang, p0, r0 = _problem(model, poses, rng, n=40, missing=0.5)
    c = _compare(model, ang, p0, r0, Prior.upright(60.0), sigma=65e-6)
    assert c[4].all()
    mask = ~np.isnan(ang)
    cc, jc = lm.predict_with_jacobian_batch(model, p0, r0, mask, backend="compiled")
    cr, jr = model.predict_with_jacobian(p0, r0)
    np.testing.assert_allclose(cc[mask], cr[mask], atol=1e-13)
    np.testing.assert_allclose(jc[mask], jr[mask], atol=1e-11)


def test_compiled_model_rows_and_jacobian_equal_the_fused_model():
    model, poses, _ = jig_truth()
    rng = np.random.default_rng(5)
    ang, p, R = _problem(model, poses, rng, n=40, missing=0.2)
    mask = ~np.isnan(ang)
    c, j = lm.predict_with_jacobian_batch(model, p, R, mask, backend="compiled")
    cr, jr = model.predict_with_jacobian(p, R)
    np.testing.assert_allclose(c[mask], cr[mask], atol=1e-13)
    np.testing.assert_allclose(j[mask], jr[mask], atol=1e-11)
    assert (c[~mask] == 0).all() and (j[~mask] == 0).all()
    n, i_pd, i_st, i_rot = np.nonzero(mask)
    rows = lm.predict_rows(model, p[n], R[n], i_pd, i_st, i_rot, backend="compiled")
    ref = lm.predict_rows(model, p[n], R[n], i_pd, i_st, i_rot, backend="numpy")
    np.testing.assert_allclose(rows, ref, atol=1e-13)
    np.testing.assert_allclose(rows, cr[mask], atol=1e-13)


def test_data_normal_matrices_equal_the_numpy_reference():
    # 32 photodiodes x 4 stations, half the angles missing, a prior that must be left out
    model = _big_model()
    rng = np.random.default_rng(11)
    poses = [("p", np.array([0.1 * k, 0.05, 1.0]),
              euler_to_rotation(*np.radians([15.0 * k, 80.0, 0.0])).as_matrix()) for k in range(4)]
    ang, p0, r0 = _problem(model, poses, rng, n=30, missing=0.5)
    b = BatchObjective(model, ang, 65e-6, Prior.upright(10.0))
    cost, rms, H = lm.data_normal_batch(b, p0, r0, backend="compiled")
    ref = lm.data_normal_batch(b, p0, r0, backend="numpy")
    np.testing.assert_allclose(cost, ref[0], rtol=1e-9)
    np.testing.assert_allclose(rms, ref[1], rtol=1e-9)
    np.testing.assert_allclose(H, ref[2], rtol=1e-9, atol=1e-9 * np.abs(ref[2]).max())
    # the data rows of the full residuals: what the final checks read before
    r, jac = b.residuals_and_jacobian(p0, r0)
    md = b.mask.shape[1]
    np.testing.assert_allclose(cost, 0.5 * (r[:, :md] ** 2).sum(axis=1), rtol=1e-9)
    np.testing.assert_allclose(H, jac[:, :md].transpose(0, 2, 1) @ jac[:, :md], rtol=1e-9,
                               atol=1e-9 * np.abs(H).max())
    assert (jac.shape[1] > md) and (r[:, md:] ** 2).sum() > 0     # the prior was active


def test_the_solver_gives_the_data_normal_matrices_at_its_solution():
    # what the final checks read, from the solver's last Jacobian: the data rows at the last
    # evaluated pose, which is the solution or, where the last step was taken unevaluated
    # (lm.GN_LAMBDA), the pose one step before it (cost within COST_RTOL of it: measured
    # 2.5e-6 relative in the data rows, the rms 1.2e-6), compiled and numpy alike
    model, poses, _ = jig_truth()
    rng = np.random.default_rng(14)
    ang, p0, r0 = _problem(model, poses, rng, n=60, missing=0.2)
    b = BatchObjective(model, ang, 65e-6, Prior.upright(60.0))
    for backend in ("compiled", "numpy"):
        p, R, cost, _, conv, rms, d_cost, d_H = solve_lm_batch(b, p0, r0, backend=backend,
                                                               with_normal=True)
        ref = lm.data_normal_batch(b, p, R, backend=backend)
        assert (np.abs(d_cost - ref[0]) <= 10 * lm.COST_RTOL * cost + 1e-12).all()
        np.testing.assert_allclose(rms, ref[1], rtol=1e-5)
        np.testing.assert_allclose(d_H, ref[2], rtol=1e-5, atol=1e-5 * np.abs(ref[2]).max())
        # the prior's rows left out (numpy's cost is before its final polar step: 1e-11 here)
        assert conv.all() and (d_cost <= cost * (1 + 1e-10) + 1e-12).all()
    empty = solve_lm_batch(b, p0[:0], r0[:0], with_normal=True)
    assert len(empty) == 8 and empty[7].shape == (0, 6, 6)


def test_singular_values_from_normal_matrices_equal_the_svd():
    from estimator.api import (RANK_RTOL, rank_status, scaled_singular_values_batch,
                               scaled_singular_values_of)
    model, poses, _ = jig_truth()
    rng = np.random.default_rng(12)
    ang, p, R = _problem(model, poses, rng, n=40, missing=0.3)
    # two measurements with one photodiode seen alone: rank-deficient, and one whose rank the
    # normal matrix alone could not tell
    ang[0, 1:] = np.nan
    ang[1, 1:, 1] = np.nan
    ang[1, 2:] = np.nan
    sigma = 65e-6
    b = BatchObjective(model, ang, sigma, Prior.none())
    _, _, H = lm.data_normal_batch(b, p, R)

    exact = (b.mask, p, R)
    sv = scaled_singular_values_batch(model, H, sigma, exact)
    ref = scaled_singular_values_of(model, b.mask, p, R)
    from estimator.api import scaled_singular_values          # one fit, present rows only
    from estimator.objective import Objective
    for k in range(len(p)):
        one = scaled_singular_values(model, Objective(model, ang[k], sigma), p[k], R[k])
        full = np.r_[one, np.zeros(6 - len(one))]       # fewer than 6 angles: zeros beyond
        assert (np.abs(ref[k] - full) <= 1e-9 * one[0]).all()
    numpy_sv = scaled_singular_values_batch(model, H, sigma, exact, backend="numpy")
    assert (np.abs(sv - numpy_sv) <= 1e-9 * numpy_sv[:, :1]).all()
    assert (np.abs(sv - ref) <= 1e-6 * ref + 1e-7 * ref[:, :1]).all()
    for k in range(len(p)):
        assert rank_status(sv[k], 0) == rank_status(ref[k], 0)
    assert rank_status(sv[0], 3) and sv[0, -1] <= RANK_RTOL * sv[0, 0]
    assert not rank_status(sv[5], 30)


def test_compiled_plausibility_equals_numpy():
    # poses in front of and behind the stations, near and beyond range, turned so that some
    # photodiodes face away: each rule decides some poses, and both paths decide them alike
    from estimator.batch import MAX_RANGE_M, plausible_batch, plausible_batch_numpy
    model = _big_model(n_pd=8, n_st=3)
    rng = np.random.default_rng(13)
    n = 600
    st = rng.integers(0, model.n_st, n)                   # each pose seen by one station
    depth = rng.uniform(-2.0, 1.5 * MAX_RANGE_M, n)
    p = model.st_pos[st] + model.st_rot[st][:, :, 0] * depth[:, None] + rng.normal(0, 0.3, (n, 3))
    R = exp_so3(rng.normal(0, 2.0, (n, 3)))
    ang = np.full((n,) + model.shape, np.nan)
    for k in range(n):
        ang[k, rng.choice(model.n_pd, 2, replace=False), st[k], 0] = 0.1
    p[:5] = np.nan                                       # a failed fit: never plausible
    got = plausible_batch(model, ang, p, R, backend="compiled")
    ref = plausible_batch_numpy(model, ang, p, R)
    assert (got == ref).all()
    assert 0.05 < ref.mean() < 0.95 and not ref[:5].any()
    pw = model.world_points(p, R)
    dist = np.linalg.norm(model.st_pos[None, None] - pw[:, :, None], axis=3)
    assert (dist > MAX_RANGE_M).any()


def test_rows_out_of_range_are_refused():
    model, poses, _ = jig_truth()
    p, R = poses[0][1][None], np.asarray(poses[0][2])[None]
    for i_pd, i_st in ((model.n_pd, 0), (-1, 0), (0, model.n_st)):
        with pytest.raises(IndexError):
            lm.predict_rows(model, p, R, [i_pd], [i_st], [0], backend="compiled")


def test_compiled_model_near_each_rotor_axis_clips_like_numpy():
    # photodiode 0 within 0.1 deg of each rotor axis, inside the 0.5 deg tilt: the tilt term's
    # argument c / sqrt(a^2 + b^2) tan(tilt) leaves [-1, 1] there and is clipped
    model = _big_model(n_pd=4, n_st=2, tilt=np.radians(0.5))
    clipped = 0
    for s, st in enumerate(model.stations):
        rs = st.pose.rotation.as_matrix()
        # rotor 0 turns about the station's z axis, rotor 1 about its y axis
        for rotor, axis in ((0, rs[:, 2]), (1, rs[:, 1])):
            side = np.cross(axis, rs[:, 0])
            for off_deg in (0.01, 0.05, 0.1):
                for sign in (1.0, -1.0):
                    d = sign * axis + np.radians(off_deg) * side / np.linalg.norm(side)
                    x = st.pose.position + 2.0 * d / np.linalg.norm(d)
                    p, R = (x - model.pd[0])[None], np.eye(3)[None]
                    k = 2 * s + rotor
                    a, b, c = model._A[k] @ (x - st.pose.position)
                    clipped += abs(c / np.hypot(a, b) * model._c_tan[k]) > 1.0
                    mask = np.ones((1,) + model.shape, bool)
                    cc, jc = lm.predict_with_jacobian_batch(model, p, R, mask, backend="compiled")
                    cr, jr = model.predict_with_jacobian(p, R)
                    assert np.isfinite(cc).all() and np.isfinite(jc).all()
                    np.testing.assert_allclose(cc, cr, atol=1e-12)
                    np.testing.assert_allclose(jc, jr, rtol=1e-9, atol=1e-9 * np.abs(jr).max())
    assert clipped == 2 * 2 * 3 * 2


def _same_poses(groups, rig, stations, noise):
    with lm.using("compiled"):
        c = estimate_nodes(groups, rig, stations, angle_noise_sigma_rad=noise)
    with lm.using("numpy"):
        ref = estimate_nodes(groups, rig, stations, angle_noise_sigma_rad=noise)
    assert len(c) == len(ref) > 0
    assert (c.status == ref.status).all()
    ok = c.status == "ok"
    assert ok.mean() > 0.5
    # the solver's tolerance end to end: a multi-start that stops on COST_RTOL a step earlier
    # or later in one path (rounding decides accept / reject near the minimum) hands the
    # polish a start 1e-9 m away that both paths accept as is (measured 8e-12 to 3.1e-9 m on
    # the headset)
    assert np.abs(c.position[ok] - ref.position[ok]).max() < 1e-8
    np.testing.assert_allclose(c.rms_residual_rad[ok], ref.rms_residual_rad[ok], rtol=1e-6)
    return c


def test_gait_estimates_equal_the_numpy_reference(gait_2s):
    groups, rig, stations, noise = gait_2s
    _same_poses(groups, rig, stations, noise)


def test_real_headset_estimates_equal_the_numpy_reference(real_headset):
    rig, stations, groups, _, _ = real_headset
    _same_poses(groups, rig, stations, None)


def test_missing_library_falls_back_to_numpy_with_one_warning(monkeypatch, capsys):
    def missing():
        raise lm_core.LibraryMissing("the batched LM library estimator/_lmcore*.so is missing")

    monkeypatch.setattr(lm_core, "_find_library", missing)
    monkeypatch.setattr(lm_core, "_LIB", None)
    monkeypatch.setattr(lm, "_KERNEL", None)
    assert not lm.compiled_available()
    assert lm.choose_backend() == "numpy"
    assert not lm.compiled_available()            # warned once
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("warning: ") and "_lmcore" in err, err
    model, poses, _ = jig_truth()
    rng = np.random.default_rng(6)
    ang, p0, r0 = _problem(model, poses, rng, n=5, missing=0.0)
    out = solve_lm_batch(BatchObjective(model, ang, 65e-6, Prior.none()), p0, r0)
    assert out[4].all()


def test_a_stale_library_falls_back_to_numpy_and_says_rebuild(monkeypatch, capsys):
    """A library built before the binding changed (a pull without a rebuild): the numpy path
    with one warning naming the cause, not a traceback."""
    monkeypatch.setattr(lm_core, "_VERSION", lm_core._VERSION + 1)
    monkeypatch.setattr(lm_core, "_LIB", None)
    monkeypatch.setattr(lm, "_KERNEL", None)
    assert not lm.compiled_available()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "stale build" in err and "pip install -e ." in err, err


def test_model_still_pickles_after_a_compiled_call():
    # models travel to Dask workers: the kernel's view of one (a struct of pointers) must not
    # ride along
    import pickle
    model, poses, _ = jig_truth()
    p, R = np.array([poses[0][1]]), np.array([poses[0][2]])
    mask = np.ones((1,) + model.shape, bool)
    c, _ = lm.predict_with_jacobian_batch(model, p, R, mask, backend="compiled")
    copy = pickle.loads(pickle.dumps(model))
    c2, _ = lm.predict_with_jacobian_batch(copy, p, R, mask, backend="compiled")
    assert (c == c2).all()
