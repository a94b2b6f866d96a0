"""Estimator uncertainty: Laplace covariance, CRLB, NEES on a Monte Carlo at realistic noise."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from estimator import DEFAULT_PRIOR, Measurement, Prior, estimate  # noqa: E402
from estimator.bench import bench_solvers, jig_truth  # noqa: E402
from estimator.consistency import DeclaredErrors  # noqa: E402
from estimator.lm import BatchObjective, solve_lm_batch  # noqa: E402
from estimator.rotations import log_so3, matrix_to_euler  # noqa: E402
from estimator.uncertainty import (crlb, nees, per_dof_sigma, pose_error,  # noqa: E402
                                   to_euler_covariance)

MODEL, POSES, NOISE = jig_truth()
N_TRIALS = 300


def monte_carlo(k, seed=5):
    _, p, R = POSES[k]
    rng = np.random.default_rng(seed)
    angles = np.stack([MODEL.measurement_from_pose(p, R, NOISE, rng) for _ in range(N_TRIALS)])
    pb, rb, _, _, conv = solve_lm_batch(BatchObjective(MODEL, angles, NOISE, Prior.none()),
                                        np.tile(p, (N_TRIALS, 1)), np.tile(R, (N_TRIALS, 1, 1)))
    assert conv.all()
    errors = np.array([pose_error(pb[i], rb[i], p, R) for i in range(N_TRIALS)])
    return p, R, angles, pb, rb, errors


def test_lm_covariance_matches_crlb_monte_carlo():
    for k in range(len(POSES)):
        p, R, angles, pb, rb, e = monte_carlo(k)
        bound = crlb(MODEL, p, R, NOISE)
        sample = np.cov(e.T)
        # per dof: the sample variance of 300 trials has a relative sd of sqrt(2/299) = 8 %
        ratio = np.diag(sample) / np.diag(bound)
        assert np.all(np.abs(ratio - 1) < 0.3), ratio
        # the whole matrix: whitened sample covariance ~ identity
        w = np.linalg.cholesky(np.linalg.inv(bound))
        white = w.T @ sample @ w
        assert np.abs(white - np.eye(6)).max() < 0.35, white
        # NEES ~ chi2(6): mean 6, sd of the mean sqrt(12 / 300) = 0.2
        q = np.array([nees(ei, bound) for ei in e])
        assert abs(q.mean() - 6) < 0.8, q.mean()
        # the LM's own Laplace covariance (at sigma = the true noise) ~ the CRLB
        est = estimate(Measurement("node", 0, 0.0, angles[0]), MODEL, solver="lm", sigma=NOISE,
                       prior=Prior.none())
        rel = np.abs(np.diag(est.covariance) / np.diag(bound) - 1)
        assert rel.max() < 0.01, rel


def test_euler_propagation_and_paper_sigma_scaling():
    p, R, angles, pb, rb, e = monte_carlo(1, seed=9)
    bound = crlb(MODEL, p, R, NOISE)
    eb = to_euler_covariance(bound, R)
    euler = np.array([matrix_to_euler(r) for r in rb])
    de = np.concatenate([pb - p, euler - matrix_to_euler(R)], axis=1)
    ratio = np.var(de, axis=0, ddof=1) / np.diag(eb)
    assert np.all(np.abs(ratio - 1) < 0.3), ratio
    s = per_dof_sigma(bound, R)
    assert set(s) == {"X", "Y", "Z", "alpha", "beta", "gamma"}
    assert 1e-5 < s["X"] < 1e-2
    # the covariance is the precision the declared errors give (here the angle noise alone),
    # whatever the likelihood's width: with the paper's 2.5 deg it is still the CRLB
    est = estimate(Measurement("node", 0, 0.0, angles[0]), MODEL, solver="lm",
                   prior=DEFAULT_PRIOR, errors=DeclaredErrors.of(MODEL, NOISE))
    np.testing.assert_allclose(np.diag(est.covariance), np.diag(bound), rtol=0.02)


def test_nees_helper():
    cov = np.diag([1.0, 4.0, 9.0, 1.0, 1.0, 1.0])
    assert nees(np.array([1.0, 2.0, 3.0, 0, 0, 0]), cov) == 3.0
    r = log_so3(np.eye(3))
    assert np.allclose(r, 0)


def test_bench_solvers_small():
    b = bench_solvers(n=6, batch=300)
    assert b["max_position_diff_m"] < 1e-6 and b["max_angle_diff_rad"] < 1e-6
    assert b["lm_mode"] == "batched"   # the ratios are the benchmark's to report, not a test's
    assert b["single_max_position_diff_m"] < 1e-6 and b["single_max_angle_diff_rad"] < 1e-6
    for key in ("nelder_mead_solves_per_s", "lm_solves_per_s", "speedup"):
        assert b[key] > 0
