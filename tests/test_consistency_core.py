"""The compiled consistency test (estimator/lm_core.c lm_consistency_batch through
estimator.lm_core.consistency_batch) equals its numpy reference (consistency.consistency_numpy):
expected rms residual and covariance, with and without the prior's Hessian, photodiode sigma
0 or not, rotor offsets (calibrated=False models) or none, angles missing, 1 to 4 stations, a
32-photodiode node; singular information handled as numpy's pinv(hermitian=True) does; and end
to end through estimate_nodes on a simulated gait and the real headset (same status on every
pose, covariances within 1e-8 relative: numpy's rounding at condition 1e8)."""
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from estimator import lm, lm_core  # noqa: E402
from estimator.bench import jig_truth  # noqa: E402
from estimator.consistency import (DeclaredErrors, consistency, consistency_numpy,  # noqa: E402
                                   rotation_sd_deg)
from estimator.rotations import exp_so3  # noqa: E402
from estimator.model import MeasurementModel  # noqa: E402
from estimator.nodes import estimate_nodes  # noqa: E402
from lighthouse.config import Node, Photodiode, Station  # noqa: E402
from lighthouse.geometry import Calibration, StationPose, look_at_rotation  # noqa: E402

lm_core.load()      # built by `pip install -e .`: a missing library is a broken install

EPS = np.finfo(float).eps


def _model(n_pd, n_st, calibrated=True, at_one_point=None):
    """n_pd photodiodes on a 10 cm shell (or all at the point at_one_point, node frame) seen
    by n_st calibrated stations around it."""
    rng = np.random.default_rng(11 + n_pd + n_st)
    d = rng.normal(size=(n_pd, 3))
    pos = 0.1 * d / np.linalg.norm(d, axis=1, keepdims=True)
    normals = pos / 0.1
    if at_one_point is not None:
        pos = np.tile(np.asarray(at_one_point, float), (n_pd, 1))
    node = Node("n", [Photodiode(f"p{i}", i, pos[i], normals[i]) for i in range(n_pd)])
    sts = []
    for k in range(n_st):
        az = 2 * np.pi * k / max(n_st, 1) + 0.3
        c = np.array([3.0 * np.cos(az), 3.0 * np.sin(az), 2.5])
        cal = Calibration(*(rng.normal(0, s, 2) for s in (0.02, 0.01, 0.005, 1.0, 0.004)))
        sts.append(Station(f"s{k}", k, StationPose(c, look_at_rotation(c, [0, 0, 1.0])), cal))
    return MeasurementModel(node, sts, calibrated=calibrated)


def _poses(model, n, rng):
    p = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.3, (n, 3))
    R = exp_so3(rng.normal(0, 0.6, (n, 3)))
    return p, R


def _errors(model, pd_sigma=2e-4):
    e = DeclaredErrors.of(model, 65e-6)
    S = model.n_st
    return dataclasses.replace(e, station_position_sigma_m=tuple(3e-3 + 1e-3 * np.arange(S)),
                               station_orientation_sigma_rad=tuple(np.radians(0.1 + 0.05 *
                                                                              np.arange(S))),
                               photodiode_position_sigma_m=pd_sigma)


def _information(model, p, R, mask, errors):
    _, j = lm.predict_with_jacobian_batch(model, p, R, mask, backend="numpy")
    jr = (j * mask[..., None]).reshape(len(p), -1, 6)
    return np.swapaxes(jr, 1, 2) @ jr / errors.angle_sigma_rad ** 2


def _assert_equal(model, errors, p, R, mask, prior_hessian=None):
    """compiled == numpy reference, within the rounding the information's conditioning
    allows (an inverse moves by cond * eps under any reordering of its sums)."""
    n = len(p)
    e_ref, c_ref = consistency_numpy(model, errors, p, R, mask, prior_hessian, backend="numpy")
    e, ok, c, rsd = consistency(model, errors, p, R, mask, np.full(n, 1e-4), prior_hessian,
                                with_rotation_sd=True, backend="compiled")
    A = _information(model, p, R, mask, errors)
    if prior_hessian is not None:
        A = A + prior_hessian
    full = np.linalg.matrix_rank(A, hermitian=True) == 6
    cond = np.where(full, np.linalg.cond(A), np.inf)
    tol = np.maximum(1e-9, 100 * EPS * cond)
    well = tol < 1e-6                       # where the comparison says something
    assert well.mean() > 0.5, cond
    scale = np.abs(c_ref).max(axis=(1, 2))
    rel = np.abs(c - c_ref).max(axis=(1, 2)) / scale
    assert (rel[well] <= tol[well]).all(), (rel[well] / tol[well]).max()
    # the expected rms: exp2 = sa2 tr(M M^T) + |M E|^2 rounds to ~eps (sa2 n + |E|^2), which
    # its square root magnifies where it is ~0 (a fit with no redundancy)
    np.testing.assert_allclose(e[well], e_ref[well], rtol=tol[well].max(),
                               atol=1e-6 * errors.angle_sigma_rad)
    # the expected rms is the consistency test's threshold: the same verdict
    _, ok_ref, _ = consistency(model, errors, p, R, mask, np.full(n, 1e-4), prior_hessian,
                               backend="numpy")
    assert (ok[well] == ok_ref[well]).all()
    np.testing.assert_allclose(rsd[well], rotation_sd_deg(c_ref[well]), rtol=tol[well].max())
    return e, c


@pytest.mark.parametrize("n_st", [1, 2, 3, 4])
@pytest.mark.parametrize("prior", [False, True])
def test_compiled_equals_numpy_any_station_count_with_and_without_prior(n_st, prior):
    model = _model(8, n_st)
    rng = np.random.default_rng(n_st + 10 * prior)
    p, R = _poses(model, 60, rng)
    mask = rng.random((60,) + model.shape) > 0.25
    ph = None
    if prior:                                        # a whitened prior J^T J, rank 1 to 4
        jp = rng.normal(0, 30.0, (60, 4, 6)) * (rng.random((60, 4, 1)) > 0.3)
        ph = np.swapaxes(jp, 1, 2) @ jp
    _assert_equal(model, _errors(model), p, R, mask, ph)


@pytest.mark.parametrize("pd_sigma", [0.0, 5e-4])
@pytest.mark.parametrize("calibrated", [True, False])
def test_compiled_equals_numpy_photodiode_sigma_and_rotor_offsets(pd_sigma, calibrated):
    model = _model(5, 2, calibrated=calibrated)
    errors = _errors(model, pd_sigma)
    assert bool(any(errors.rotor_offset_rad)) == (not calibrated)   # calibrated=False: declared
    rng = np.random.default_rng(3)
    p, R = _poses(model, 80, rng)
    mask = rng.random((80,) + model.shape) > 0.15
    _assert_equal(model, errors, p, R, mask)


@pytest.mark.parametrize("prior", [False, True])
def test_noise_only_errors_from_the_normal_matrices_equal_the_full_test(prior):
    # the angle noise the only declared error (a real headset's station file): expected rms,
    # covariance, orientation sd and verdict from the solver's normal matrices, compiled and
    # numpy, as the full test gives them; with a declared station error they are ignored
    from estimator.lm import BatchObjective, data_normal_batch
    model = _model(8, 2)
    noise = DeclaredErrors.of(model, 65e-6)
    assert noise.noise_only and not _errors(model).noise_only
    rng = np.random.default_rng(21 + prior)
    p, R = _poses(model, 60, rng)
    mask = rng.random((60,) + model.shape) > 0.25
    angles = np.where(mask, 0.1, np.nan)
    sigma = np.radians(2.5)
    _, _, H = data_normal_batch(BatchObjective(model, angles, sigma), p, R)
    ph = None
    if prior:
        jp = rng.normal(0, 30.0, (60, 4, 6)) * (rng.random((60, 4, 1)) > 0.3)
        ph = np.swapaxes(jp, 1, 2) @ jp
    e0 = consistency(model, noise, p, R, mask, np.zeros(60), ph, backend="numpy")[0]
    rms = e0 * rng.uniform(2.0, 6.0, 60)                  # both verdicts, around K = 4
    ref = consistency(model, noise, p, R, mask, rms, ph, with_rotation_sd=True, backend="numpy")
    A = _information(model, p, R, mask, noise) + (0 if ph is None else ph)
    well = np.linalg.cond(A) < 1e6
    assert well.mean() > 0.5
    for backend in ("compiled", "numpy"):
        got = consistency(model, noise, p, R, mask, rms, ph, with_rotation_sd=True,
                          backend=backend, normal=(H, sigma))
        np.testing.assert_allclose(got[0][well], ref[0][well], rtol=1e-9)
        assert (got[1][well] == ref[1][well]).all() and 0 < ref[1].sum() < 60
        rel = np.abs(got[2] - ref[2]).max(axis=(1, 2)) / np.abs(ref[2]).max(axis=(1, 2))
        assert (rel[well] < 1e-8).all()
        np.testing.assert_allclose(got[3][well], ref[3][well], rtol=1e-8)
    declared = _errors(model)
    full = consistency(model, declared, p, R, mask, rms, ph, backend="compiled")
    skipped = consistency(model, declared, p, R, mask, rms, ph, backend="compiled",
                          normal=(H, sigma))
    for a, b in zip(full, skipped):
        np.testing.assert_array_equal(a, b)


def test_compiled_equals_numpy_on_the_jig_and_a_32_photodiode_node():
    model, poses, _ = jig_truth()
    rng = np.random.default_rng(5)
    p = np.array([poses[i % len(poses)][1] for i in range(100)]) + rng.normal(0, .01, (100, 3))
    R = np.array([np.asarray(poses[i % len(poses)][2]) for i in range(100)])
    mask = rng.random((100,) + model.shape) > 0.1
    _assert_equal(model, _errors(model), p, R, mask)
    big = _model(32, 4, calibrated=False)
    p, R = _poses(big, 30, rng)
    mask = rng.random((30,) + big.shape) > 0.5
    _assert_equal(big, _errors(big), p, R, mask)
    # one pose alone (the single-measurement estimate's call) and the mask as (P, S, 2)[None]
    e1, c1 = consistency_numpy(big, _errors(big), p[:1], R[:1], mask[0][None], backend="numpy")
    e2, _, c2 = consistency(big, _errors(big), p[:1], R[:1], mask[0][None], [0.0])
    np.testing.assert_allclose(e2, e1, rtol=1e-9)
    np.testing.assert_allclose(c2, c1, rtol=1e-7, atol=1e-9 * np.abs(c1).max())


def test_singular_information_as_numpy_pinv():
    # photodiodes all at the node's origin: the orientation columns are exactly 0, the
    # information has rank 3, and pinv inverts the position block alone
    model = _model(4, 2, at_one_point=(0.0, 0.0, 0.0))
    rng = np.random.default_rng(9)
    p, R = _poses(model, 20, rng)
    mask = np.ones((20,) + model.shape, bool)
    errors = _errors(model, 0.0)
    e_ref, c_ref = consistency_numpy(model, errors, p, R, mask, backend="numpy")
    e, _, c = consistency(model, errors, p, R, mask, np.zeros(20), backend="compiled")
    assert (c[:, 3:, :] == 0).all() and (c[:, :, 3:] == 0).all()
    assert np.abs(c_ref[:, 3:, :]).max() < 1e-12 * np.abs(c_ref).max()
    np.testing.assert_allclose(c[:, :3, :3], c_ref[:, :3, :3], rtol=1e-9)
    np.testing.assert_allclose(e, e_ref, rtol=1e-9)
    # and a prior 1e-11 as strong as the data in three mixed directions: condition ~1e11,
    # past the Cholesky path; pinv inverts those directions (above its 1e-15 cut) and so must
    # the eigen-decomposition (agreement eps * condition)
    G = _information(model, p, R, mask, errors)
    q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    weak = q[:, 3:] @ q[:, 3:].T * 1e-11 * np.linalg.eigvalsh(G)[:, -1:, None]
    e_ref, c_ref = consistency_numpy(model, errors, p, R, mask, weak, backend="numpy")
    e, _, c = consistency(model, errors, p, R, mask, np.zeros(20), weak, backend="compiled")
    cond = np.linalg.cond(G + weak)
    assert (cond > 1e10).all() and (cond < 1e13).all(), cond
    np.testing.assert_allclose(c, c_ref, rtol=1e-3, atol=1e-4 * np.abs(c_ref).max())
    # at one point off the origin: rank 3 to rounding, the rest below pinv's cut in both
    model = _model(4, 2, at_one_point=(0.03, -0.02, 0.01))
    e_ref, c_ref = consistency_numpy(model, errors, p, R, mask, backend="numpy")
    e, _, c = consistency(model, errors, p, R, mask, np.zeros(20), backend="compiled")
    np.testing.assert_allclose(c, c_ref, rtol=1e-6, atol=1e-8 * np.abs(c_ref).max())
    np.testing.assert_allclose(e, e_ref, rtol=1e-6)
    # no angle at all: no information, pinv(0) = 0; and a prior alone
    none = np.zeros_like(mask)
    e, ok, c = consistency(model, errors, p, R, none, np.zeros(20), backend="compiled")
    assert (c == 0).all() and (e == 0).all() and ok.all()
    ph = np.tile(np.diag([1e4, 1e4, 1e4, 0.0, 0.0, 0.0]), (20, 1, 1))
    e, _, c = consistency(model, errors, p, R, none, np.zeros(20), ph, backend="compiled")
    e_ref, c_ref = consistency_numpy(model, errors, p, R, none, ph, backend="numpy")
    np.testing.assert_array_equal(c, c_ref)


def test_a_pose_not_finite_is_not_ok_in_either():
    model = _model(6, 2)
    rng = np.random.default_rng(2)
    p, R = _poses(model, 3, rng)
    p[1] = np.nan
    mask = np.ones((3,) + model.shape, bool)
    errors = _errors(model)
    for backend in ("compiled", "numpy"):
        with np.errstate(invalid="ignore"):
            try:
                e, ok, c, rsd = consistency(model, errors, p, R, mask, np.full(3, 1e-4),
                                            with_rotation_sd=True, backend=backend)
            except np.linalg.LinAlgError:      # numpy's eigh may refuse a NaN outright
                assert backend == "numpy"
                continue
        assert not ok[1] and ok[[0, 2]].all()
        assert not rsd[1] <= 2.0 and np.isfinite(rsd[[0, 2]]).all()


@pytest.mark.parametrize("backend", ["compiled", "numpy"])
def test_empty_batch(backend):
    model = _model(4, 2)
    errors = _errors(model)
    e, ok, c = consistency(model, errors, np.zeros((0, 3)), np.zeros((0, 3, 3)),
                           np.zeros((0,) + model.shape, bool), np.zeros(0), backend=backend)
    assert e.shape == (0,) and ok.shape == (0,) and c.shape == (0, 6, 6)


def _numpy_consistency(monkeypatch):
    """Everything compiled except the consistency test, which runs its numpy reference."""
    def reference(model, errors, position, rotation, mask, prior_hessian=None,
                  rotation_sd=False):
        e, c = consistency_numpy(model, errors, position, rotation, mask, prior_hessian,
                                 backend="compiled")
        return (e, c, np.radians(rotation_sd_deg(c))) if rotation_sd else (e, c)
    monkeypatch.setattr(lm_core, "consistency_batch", reference)


def _same_estimates(monkeypatch, groups, rig, stations, noise):
    c = estimate_nodes(groups, rig, stations, angle_noise_sigma_rad=noise)
    with monkeypatch.context() as m:
        _numpy_consistency(m)
        ref = estimate_nodes(groups, rig, stations, angle_noise_sigma_rad=noise)
    assert len(c) == len(ref) > 0
    assert (c.status == ref.status).all()
    ok = c.status == "ok"
    assert ok.mean() > 0.5
    assert np.array_equal(c.position[ok], ref.position[ok])
    have = np.isfinite(ref.cov).all(axis=(1, 2))
    assert have[ok].all()
    scale = np.abs(ref.cov[have]).max(axis=(1, 2))
    rel = np.abs(c.cov[have] - ref.cov[have]).max(axis=(1, 2)) / scale
    # numpy's own rounding at the information's conditioning: on the headset's worst pose
    # (condition 1.3e8) numpy is 3.5e-9 from a 40-digit evaluation, the kernel 6.3e-11
    assert rel.max() < 1e-8, rel.max()
    assert np.median(rel) < 1e-11
    return rel


def test_gait_estimates_equal_with_the_numpy_consistency(monkeypatch, gait_2s):
    groups, rig, stations, noise = gait_2s
    _same_estimates(monkeypatch, groups, rig, stations, noise)


def test_real_headset_estimates_equal_with_the_numpy_consistency(monkeypatch, real_headset):
    rig, stations, groups, _, _ = real_headset
    _same_estimates(monkeypatch, groups, rig, stations, None)



def test_without_the_library_the_numpy_reference_runs(monkeypatch):
    model = _model(6, 2)
    rng = np.random.default_rng(4)
    p, R = _poses(model, 10, rng)
    mask = np.ones((10,) + model.shape, bool)
    errors = _errors(model)

    def missing(*a, **k):
        raise AssertionError("the compiled consistency ran without its library")

    monkeypatch.setattr(lm, "compiled_available", lambda: False)
    monkeypatch.setattr(lm_core, "consistency_batch", missing)
    e, ok, c = consistency(model, errors, p, R, mask, np.full(10, 1e-4))
    e_ref, c_ref = consistency_numpy(model, errors, p, R, mask)
    np.testing.assert_array_equal(c, c_ref)
    np.testing.assert_array_equal(e, e_ref)
