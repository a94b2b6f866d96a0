"""Benchmark: the paper's Nelder-Mead against LM on the same measurements, in one process.

Synthetic data: the jig scene's node at its poses (scenes/jig.toml), angles from the model
(lighthouse.geometry.measured_angles with the stations' calibration) plus Gaussian noise of the
scene's sweep_angle_sigma_rad (65 urad).  Both solvers start from the same triangulation
start (computed once, not timed) and minimise the same posterior (sigma = 2.5 deg, default
prior).  Timed: the solver calls only; then, separately, the whole estimate() call.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from lighthouse.config import load_scene
from lighthouse.geometry import euler_to_rotation
from .api import DEFAULT_PRIOR, SIGMA_PAPER, estimate
from .initial import triangulation_start
from .lm import BatchObjective, solve_lm, solve_lm_batch
from .measurement import Measurement
from .model import MeasurementModel
from .nelder_mead import solve_nelder_mead
from .objective import Objective
from .rotations import log_so3, matrix_to_euler

JIG_SCENE = Path(__file__).resolve().parents[1] / "scenes" / "jig.toml"


def jig_truth(scene_path=JIG_SCENE):
    """(model, [(name, position, R)]) for the jig scene's node and poses."""
    sc = load_scene(scene_path)
    jig = sc.jig
    model = MeasurementModel(sc.rig.node(jig.node), sc.stations)
    poses = []
    for name, jp in jig.poses.items():
        r = euler_to_rotation(np.radians(jig.alpha_deg), np.radians(jig.beta_deg),
                              np.radians(jp.gamma_deg)).as_matrix()
        poses.append((name, jig.pose_xyz(jp), r))
    return model, poses, sc.noise.sweep_angle_sigma_rad


def _timeit(fn, min_time=0.2):
    n, t = 0, 0.0
    t0 = time.perf_counter()
    while t < min_time:
        out = fn()
        n += 1
        t = time.perf_counter() - t0
    return t / n, out


def bench_solvers(n: int = 30, seed: int = 0, scene_path=JIG_SCENE, batch: int = 3000,
                  sigma: float = SIGMA_PAPER, prior=DEFAULT_PRIOR) -> dict:
    model, poses, noise = jig_truth(scene_path)
    rng = np.random.default_rng(seed)
    data = []
    for k in range(n):
        _, p, r = poses[k % len(poses)]
        a = model.measurement_from_pose(p, r, noise, rng)
        st = triangulation_start(model, a)
        data.append((a, st.position, st.rotation))
    objs = [Objective(model, a, sigma, prior) for a, _, _ in data]
    x0s = [np.concatenate([p, matrix_to_euler(r)]) for _, p, r in data]

    t0 = time.perf_counter()
    nm = [solve_nelder_mead(o, x) for o, x in zip(objs, x0s)]
    t_nm = (time.perf_counter() - t0) / n
    t_lm, lm = _timeit(lambda: [solve_lm(o, p, r) for o, (_, p, r) in zip(objs, data)])
    t_lm /= n

    # the batched solver on one measurement per call: why solve_lm stays a scalar loop
    ones = [(BatchObjective(model, a[None], sigma, prior), p[None], r[None]) for a, p, r in data]
    t_one, _ = _timeit(lambda: [solve_lm_batch(b, p, r) for b, p, r in ones])
    t_one /= n

    dp = max(np.linalg.norm(a.position - b.position) for a, b in zip(nm, lm))
    da = max(np.linalg.norm(log_so3(a.rotation @ b.rotation.T)) for a, b in zip(nm, lm))

    # many measurements at once: the data repeated up to `batch` measurements
    reps = int(np.ceil(batch / n))
    ang = np.stack([a for a, _, _ in data] * reps)[:batch]
    p0 = np.stack([p for _, p, _ in data] * reps)[:batch]
    r0 = np.stack([r for _, _, r in data] * reps)[:batch]
    bobj = BatchObjective(model, ang, sigma, prior)
    t_b, (pb, rb, *_rest) = _timeit(lambda: solve_lm_batch(bobj, p0, r0), 0.3)
    t_b /= batch
    db_p = max(np.linalg.norm(pb[i] - lm[i % n].position) for i in range(n))
    db_a = max(np.linalg.norm(log_so3(rb[i] @ lm[i % n].rotation.T)) for i in range(n))
    dbn_p = max(np.linalg.norm(pb[i] - nm[i % n].position) for i in range(n))
    dbn_a = max(np.linalg.norm(log_so3(rb[i] @ nm[i % n].rotation.T)) for i in range(n))

    # whole estimate() calls (start, solve, rank test, covariance)
    meas = [Measurement(model.node.name, i, 0.0, a) for i, (a, _, _) in enumerate(data)]
    t0 = time.perf_counter()
    for m in meas[: max(3, n // 5)]:
        estimate(m, model, solver="nelder-mead", sigma=sigma, prior=prior)
    t_est_nm = (time.perf_counter() - t0) / max(3, n // 5)
    t_est_lm, _ = _timeit(lambda: [estimate(m, model, solver="lm", sigma=sigma, prior=prior)
                                   for m in meas])
    t_est_lm /= n

    return {
        "n": n,
        "nelder_mead_solves_per_s": 1.0 / t_nm,
        # lm_solves_per_s / speedup: one solve_lm call per measurement (the single path);
        # the batched solver (solve_lm_batch, `batch` measurements per call) is lm_batch_*
        # lm_*: the LM solver as `lhtwin estimate` runs it on a capture (estimate_batch ->
        # solve_lm_batch, `batch` measurements per call); lm_single_*: one solve_lm call per
        # measurement.  Both solve the same measurements as Nelder-Mead, one at a time.
        "lm_mode": "batched",
        "lm_solves_per_s": 1.0 / t_b,
        "speedup": t_nm / t_b,
        "batch_size": int(batch),
        "max_position_diff_m": float(dbn_p),
        "max_angle_diff_rad": float(dbn_a),
        "lm_single_solves_per_s": 1.0 / t_lm,
        "single_speedup": t_nm / t_lm,
        "lm_batch_of_one_solves_per_s": 1.0 / t_one,
        "single_max_position_diff_m": float(dp),
        "single_max_angle_diff_rad": float(da),
        "batch_vs_lm_max_position_diff_m": float(db_p),
        "batch_vs_lm_max_angle_diff_rad": float(db_a),
        "nelder_mead_mean_fevals": float(np.mean([r.fevals for r in nm])),
        "lm_mean_iterations": float(np.mean([r.iterations for r in lm])),
        "estimate_nelder_mead_per_s": 1.0 / t_est_nm,
        "estimate_lm_per_s": 1.0 / t_est_lm,
    }


if __name__ == "__main__":
    for k, v in bench_solvers().items():
        print(f"{k:40s} {v:.4g}" if not isinstance(v, str) else f"{k:40s} {v}")
