"""What the likelihood's sigma does (docs/experiments.md): accuracy and covariance scale.

The paper's posterior (eq. 1-4) weighs the angles with Sigma = sigma^2 I.  Without an active
prior, sigma is a constant factor on the cost: the MAP pose does not move, only the Laplace
covariance scales with sigma^2.  With the upright prior it matters where the prior is active:
it is exactly zero inside its 60 deg cone (the jig poses a-c, tilt 0), and outside it the
MAP trades the prior against the data, whose weight is 1 / sigma^2: the broader the
likelihood, the further the pose is pulled towards the cone.

The same decoded measurements (twin, angle noise only, 65 urad) are re-estimated for every
sigma with and without the prior (batched LM): the jig poses a-c, plus pose b tilted by
alpha = 65 deg (5 deg outside the cone; the stations still see it).  Reported per case:
MAE per DoF, and the covariance scale: the Laplace sigma per DoF over the CRLB sigma
(= sigma / true noise when no prior is active) and the NEES with the Laplace covariance.
"""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from estimator import DEFAULT_PRIOR, MeasurementModel, Prior
from estimator.api import estimate_batch
from estimator.nodes import masks_of, stations_with_ootx
from estimator.rotations import log_so3
from evaluation.report import LABELS, UNITS
from evaluation.score import DOFS, Uncertainty, crlb_stats, dof_stats, pose_errors
from lighthouse import config
from lighthouse.formats import PoseTable, TruthTrack, read_truth, write_json
from lighthouse.geometry import euler_to_rotation, rotation_to_quat_wxyz
from lighthouse.pipeline import NodeMeasurements

from .paper import PRIOR_TEXT, scene_noise, simulate_and_decode

SIGMAS_RAD = (65e-6, 4e-4, np.radians(0.1), np.radians(0.5), np.radians(2.5), np.radians(10.0))
TILT_DEG = 65.0


def _pose_table(ests, g) -> PoseTable:
    n = len(ests)
    return PoseTable(np.asarray(g.cycle, np.int64), np.asarray(g.t_s, float),
                     np.array([e.node for e in ests], dtype=object),
                     np.array([e.status for e in ests], dtype=object),
                     np.array([e.position for e in ests]).reshape(n, 3),
                     np.array([e.quat_wxyz for e in ests]).reshape(n, 4),
                     np.array([e.n_angles for e in ests], int),
                     np.array([e.covariance if e.covariance is not None else np.full((6, 6), np.nan)
                               for e in ests]).reshape(n, 6, 6))


def synthetic_measurements(scene, pose: str, n: int, noise: float, seed: int):
    """n measurements of the jig node at a jig pose from the model itself, and its truth."""

    jig = scene.jig
    node = jig.node
    model = MeasurementModel(scene.rig.node(node), scene.stations)
    rot = euler_to_rotation(*np.radians([jig.alpha_deg, jig.beta_deg, jig.poses[pose].gamma_deg]))
    p = jig.pose_xyz(jig.poses[pose])
    rng = np.random.default_rng(seed)
    angles = np.stack([model.measurement_from_pose(p, rot.as_matrix(), noise, rng)
                       for _ in range(n)])
    t = np.arange(n) / 30.0
    truth = TruthTrack({node: (np.array([0.0]), p[None], rotation_to_quat_wxyz(rot)[None])})
    return NodeMeasurements(node, np.arange(n), t, angles), truth


def run_sigma_sweep(scene_path, *, measurements: int = 200, seed: int = 0, out_dir,
                    sigmas=SIGMAS_RAD, quiet: bool = False) -> dict:

    base = scene_noise(config.load_scene(scene_path), False, True)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    noise = base.noise.sweep_angle_sigma_rad
    cases = [(p, base, p) for p in base.jig.poses]
    tilted = replace(base, jig=replace(base.jig, alpha_deg=TILT_DEG))
    cases.append((f"b_tilt{TILT_DEG:g}", tilted, "b"))
    result = {"angle_noise_sigma_rad": noise, "noise": "angle noise only (+ sync jitter)",
              "prior": PRIOR_TEXT, "measurements": measurements, "cases": {}}
    for i, (name, scene, pose) in enumerate(cases):
        cdir = out / name
        cdir.mkdir(exist_ok=True)
        if scene is base:
            cap, dec, g, truth_path = simulate_and_decode(scene, pose, measurements,
                                                          seed + 1000 * i, cdir, ideal=False)
            stations, _ = stations_with_ootx(cap.stations, dec.ootx)
            rig, truth = cap.rig, read_truth(truth_path)
            source = "twin + decoder"
        else:
            # The twin's jig cannot hold the node tilted (its jig geometry hides the photodiodes
            # from both stations), so this case takes the model's own angles + 65 urad noise.
            rig, stations = scene.rig, scene.stations
            g, truth = synthetic_measurements(scene, pose, measurements, noise, seed + 1000 * i)
            source = "measurement model + Gaussian noise (synthetic)"
        model = MeasurementModel(rig.node(g.node), stations)
        unc = Uncertainty(rig, stations, noise, masks_of({g.node: g}))
        rows = []
        for use_prior in (True, False):
            prior = DEFAULT_PRIOR if use_prior else Prior.none()
            for sig in sigmas:
                ests = estimate_batch(g.angles, model, node=g.node, cycles=g.cycle, times=g.t_s,
                                      sigma=sig, prior=prior, laplace=True)
                pt = _pose_table(ests, g)
                err, sel = pose_errors(pt, truth, g.node)
                st = dof_stats(err)
                cs = crlb_stats(pt, truth, g.node, err, sel, unc)
                ok = [e for e in ests if e.ok]
                # covariance scale: Laplace sigma / CRLB sigma per DoF, and NEES with Laplace
                lap = np.sqrt(np.array([np.diag(e.euler_covariance) for e in ok]).mean(axis=0))
                crlb = np.array([cs["per_dof"][d][f"crlb_{'mm' if k < 3 else 'deg'}"]
                                 for k, d in enumerate(DOFS)])
                crlb = crlb / np.array([1e3] * 3 + [np.degrees(1.0)] * 3)
                p_true, r_true = truth.nodes[g.node][1][0], None
                from lighthouse.geometry import quat_wxyz_to_rotation
                r_true = quat_wxyz_to_rotation(truth.nodes[g.node][2][0]).as_matrix()
                q = [float(np.concatenate([e.position - p_true, log_so3(
                    quat_wxyz_to_rotation(e.quat_wxyz).as_matrix() @ r_true.T)]) @ np.linalg.solve(
                    e.covariance, np.concatenate([e.position - p_true, log_so3(
                        quat_wxyz_to_rotation(e.quat_wxyz).as_matrix() @ r_true.T)]))) for e in ok]
                rows.append({"prior": use_prior, "sigma_rad": float(sig),
                             "sigma_deg": float(np.degrees(sig)), "ok": len(ok),
                             "mae": {d: st[d][f"mae_{UNITS[k]}"] for k, d in enumerate(DOFS)},
                             "laplace_over_crlb": float(np.mean(lap / crlb)),
                             "nees_laplace_mean": float(np.mean(q)) if q else None,
                             "prior_active_fraction": float(np.mean(
                                 [DEFAULT_PRIOR.nll(e.position, quat_wxyz_to_rotation(e.quat_wxyz)
                                            .as_matrix()) > 0 for e in ok])) if ok else None})
        result["cases"][name] = {"tilt_deg": scene.jig.alpha_deg, "angles": source, "rows": rows}
        if not quiet:
            print(format_case(name, scene.jig.alpha_deg, rows))
            sys.stdout.flush()
    write_json(out / "sigma_sweep.json", result)
    if not quiet:
        print(f"angle noise {noise:g} rad (1 sigma) in the twin; the likelihood sigma varies; "
              f"prior {PRIOR_TEXT} or none\nwritten: {out / 'sigma_sweep.json'}")
    return result


def format_case(name: str, tilt: float, rows: list) -> str:
    lines = [f"case {name} (tilt {tilt:g} deg; {DEFAULT_PRIOR.describe()})",
             f"{'prior':6}{'sigma':>11}" + "".join(f"{l + ' mae':>12}" for l in LABELS)
             + f"{'laplace/crlb':>14}{'nees(lap)':>11}{'outside cone':>13}"]
    for r in rows:
        s = r["sigma_rad"]
        st = f"{s * 1e6:.0f}urad" if s < 1e-3 else f"{np.degrees(s):g}deg"
        cells = "".join(f"{r['mae'][d]:10.3f}{UNITS[k][:2]:>2}" for k, d in enumerate(DOFS))
        nees = r["nees_laplace_mean"]
        lines.append(f"{'yes' if r['prior'] else 'no':6}{st:>11}{cells}"
                     f"{r['laplace_over_crlb']:14.3g}{(nees if nees is not None else float('nan')):11.3g}"
                     f"{r['prior_active_fraction']:13.2f}")
    return "\n".join(lines)
