"""The compiled batched LM (estimator.lm_kernel) equals the numpy reference (lm.solve_lm_batch
backend="numpy") within the solver's tolerance: poses, costs, iterations, convergence and rms,
with angles missing, with each prior term active, and on one-station fits."""
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from estimator import lm  # noqa: E402
from estimator.bench import jig_truth  # noqa: E402
from estimator.lm import BatchObjective, _exp_so3_batch, solve_lm_batch  # noqa: E402
from estimator.model import MeasurementModel  # noqa: E402
from estimator.prior import Prior  # noqa: E402
from lighthouse.geometry import euler_to_rotation  # noqa: E402

pytestmark = pytest.mark.skipif(not lm.compiled_available(), reason="numba not importable")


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
        r0.append(_exp_so3_batch(rng.normal(0, 0.05, (1, 3)))[0] @ R)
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


def test_compiled_model_rows_and_jacobian_equal_the_fused_model():
    model, poses, _ = jig_truth()
    rng = np.random.default_rng(5)
    ang, p, R = _problem(model, poses, rng, n=40, missing=0.2)
    mask = ~np.isnan(ang)
    c, j = lm.predict_with_jacobian_batch(model, p, R, mask, backend="compiled")
    cr, jr = model.predict_with_jacobian(p, R)
    np.testing.assert_allclose(c[mask], cr[mask], atol=1e-13)
    np.testing.assert_allclose(j[mask], jr[mask], atol=1e-11)
    assert (c[~mask] == 0).all()
    n, i_pd, i_st, i_rot = np.nonzero(mask)
    rows = lm.predict_rows(model, p[n], R[n], i_pd, i_st, i_rot, backend="compiled")
    ref = lm.predict_rows(model, p[n], R[n], i_pd, i_st, i_rot, backend="numpy")
    np.testing.assert_allclose(rows, ref, atol=1e-13)
    np.testing.assert_allclose(rows, cr[mask], atol=1e-13)
