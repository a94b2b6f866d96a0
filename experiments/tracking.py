"""Tracking through occlusion: the per-sweep EKF (estimator/tracking.py) against frame-by-frame
MAP, on the humanoid's gait and 360-degree turn.

One capture stream per run: the twin plays the motion -> board bytes -> capture file -> the C
decoder -> angles.  From the same angles: (a) frame-by-frame MAP (LM, one pose per node and
cycle, the estimator of experiments/multinode.py), (b) one EKF per node, one scalar update per
sweep angle at its own time.  Both are scored against the twin's truth on a 30 Hz grid:
RMSE of position (mm) and orientation (deg), availability (fraction of the grid with a pose,
and with a pose better than 10 mm / 5 deg), and, where the node is blind (fewer than 6 angles
in the cycle), how the coasting filter's error grows and whether its covariance covers it
(NEES).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from estimator import MeasurementModel
from estimator.tracking import TrackerConfig, node_streams, track_node
from evaluation.score import truth_at
from lighthouse import config
from lighthouse.formats import write_json
from lighthouse.geometry import quat_wxyz_to_rotation
from lighthouse.pipeline import group_measurements
from twin.motion import load_motion, resolve_motion

from .common import capture_and_decode
from .multinode import BODY_PRIOR, estimate_nodes, plain, with_motion
from .paper import scene_noise

CYCLE_S = 1.0 / 30.0
WARMUP_S = 2 * CYCLE_S
CHI2_6_95 = 12.592       # chi-square, 6 dof, 95 %
CHI2_3_9973 = 14.156     # chi-square, 3 dof, 99.73 % ("3 sigma" for a 3-vector)


# Process noise per segment (tuned on gait_in_place and turn_360 with angle noise only,
# docs/tracking.md): the chest moves gently (but the keyframed gait has 30-40 m/s^2 bumps at
# heel strike), thighs and shanks swing (shank up to 2.4 m/s, 53 m/s^2).
SEGMENT_PROCESS_NOISE = {"chest": (3.0, 30.0), "thigh": (10.0, 100.0), "shank": (10.0, 100.0)}


def tracker_config(noise_mode: str, node: str = "", **kw) -> TrackerConfig:
    """The filter's settings per error model and node.  With only angle noise the measurement
    sigma is the physical 65 urad.  With the default error sources the believed station poses
    are off by ~1 cm / 0.5 deg, so the angles of one cycle are inconsistent with any single
    pose by ~4 mrad rms (measured: MAP rms residuals 3.4-4.6 mrad on gait); an EKF told 65 urad
    gates a quarter of the angles out and its NEES is ~400, so there the sigma is inflated to
    2 mrad and the lost thresholds widened (a bias is not white noise: see docs/tracking.md),
    and the declared errors are not given states (error_states=False: the inflated noise is
    this experiment's treatment of them; `lhtwin track` gives them states)."""
    qa, qw = SEGMENT_PROCESS_NOISE.get(node.split("_")[0], (10.0, 100.0))
    base = dict(map_prior=BODY_PRIOR, accel_psd=qa, angular_accel_psd=qw)
    if noise_mode == "default":
        base.update(sigma_rad=2e-3, gate_chi2=25.0, lost_angle_sigma_deg=30.0,
                    lost_position_sigma_m=0.1, error_states=False)
    base.update(kw)
    return TrackerConfig(**base)


def _truth(truth, node, t):
    p, r = truth_at(truth.nodes[node], np.asarray(t, float))
    return p, r


def _errors(p_est, q_est, p_true, r_true):
    """(n, 6) [p_est - p_true, log(R_est R_true^T)] (world frame, the covariance's order)."""
    r_est = quat_wxyz_to_rotation(q_est)
    rot = (r_est * r_true.inv()).as_rotvec()
    return np.concatenate([p_est - p_true, rot], axis=1)


def _nees(e: np.ndarray, cov: np.ndarray) -> np.ndarray:
    return np.array([float(x @ np.linalg.solve(c, x)) for x, c in zip(e, cov)])


def _summary(err_p_mm, err_r_deg, avail, good, n_grid):
    return {"rmse_position_mm": float(np.sqrt(np.mean(err_p_mm ** 2))) if len(err_p_mm) else None,
            "rmse_orientation_deg": float(np.sqrt(np.mean(err_r_deg ** 2)))
            if len(err_r_deg) else None,
            "median_position_mm": float(np.median(err_p_mm)) if len(err_p_mm) else None,
            "max_position_mm": float(np.max(err_p_mm)) if len(err_p_mm) else None,
            "availability": float(avail) / n_grid, "availability_good": float(good) / n_grid}


def blind_intervals(blind: np.ndarray, t: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in blind: (first index, last index + 1)."""
    out, i = [], 0
    while i < len(blind):
        if blind[i]:
            j = i
            while j < len(blind) and blind[j]:
                j += 1
            out.append((i, j))
            i = j
        else:
            i += 1
    return out


def score_node(node, grid, trk, poses, stream, truth, pos_mm=10.0, ang_deg=5.0) -> dict:
    n_grid = len(grid)
    p_true, r_true = _truth(truth, node, grid)
    # ---- filter, on the grid
    use = trk.usable
    e = _errors(trk.position[use], trk.quat_wxyz[use], p_true[use], r_true[use]) \
        if use.any() else np.zeros((0, 6))
    f_ep = np.linalg.norm(e[:, :3], axis=1) * 1e3
    f_er = np.degrees(np.linalg.norm(e[:, 3:], axis=1))
    f_good = (f_ep < pos_mm) & (f_er < ang_deg)
    nees = _nees(e, trk.pose_covariance[use]) if use.any() else np.zeros(0)
    filt = _summary(f_ep, f_er, use.sum(), f_good.sum(), n_grid)
    filt.update({"nees_mean": float(np.mean(nees)) if len(nees) else None,
                 "nees_median": float(np.median(nees)) if len(nees) else None,
                 "nees_fraction_below_chi2_95": float(np.mean(nees < CHI2_6_95))
                 if len(nees) else None, "statuses": trk.stats["statuses"],
                 "angles": trk.stats["angles"], "rejected": trk.stats["rejected"],
                 "reinitialisations": trk.stats["reinitialisations"], "events": trk.events})
    # ---- MAP, at its own times; availability on the grid (an ok pose within half a cycle)
    sel = (poses.node == node) & (poses.status == "ok")
    t_map = poses.t_s[sel]
    pm, rm = _truth(truth, node, t_map)
    em = _errors(poses.position[sel], poses.quat_wxyz[sel], pm, rm) if sel.any() \
        else np.zeros((0, 6))
    m_ep = np.linalg.norm(em[:, :3], axis=1) * 1e3
    m_er = np.degrees(np.linalg.norm(em[:, 3:], axis=1))
    m_good_est = (m_ep < pos_mm) & (m_er < ang_deg)
    near = np.full(n_grid, -1)
    if len(t_map):
        j = np.clip(np.searchsorted(t_map, grid), 1, len(t_map) - 1) if len(t_map) > 1 \
            else np.zeros(n_grid, int)
        for k in range(n_grid):
            cands = [c for c in {int(j[k]) - 1, int(j[k])} if 0 <= c < len(t_map)]
            c = min(cands, key=lambda c: abs(t_map[c] - grid[k]))
            if abs(t_map[c] - grid[k]) <= 0.5 * CYCLE_S:
                near[k] = c
    m_avail = near >= 0
    m_good = np.zeros(n_grid, bool)
    m_good[m_avail] = m_good_est[near[m_avail]]
    mapr = _summary(m_ep, m_er, m_avail.sum(), m_good.sum(), n_grid)
    statuses = {}
    for s in poses.status[poses.node == node]:
        statuses[s.split(":")[0]] = statuses.get(s.split(":")[0], 0) + 1
    mapr["statuses"] = statuses
    # ---- blind: fewer than 6 of the node's angles within half a cycle of the grid time
    counts = np.searchsorted(stream.t, grid + 0.5 * CYCLE_S) - \
        np.searchsorted(stream.t, grid - 0.5 * CYCLE_S)
    blind = counts < 6
    runs = blind_intervals(blind, grid)
    blind_info = {"fraction": float(blind.mean()), "intervals": []}
    # every sample with a state (also "lost": the point is how the prediction degrades)
    have = np.isfinite(trk.position).all(axis=1)
    e_full = np.full((n_grid, 6), np.nan)
    if have.any():
        e_full[have] = _errors(trk.position[have], trk.quat_wxyz[have], p_true[have],
                               r_true[have])
    nees_full = np.full(n_grid, np.nan)
    nees_full[have] = _nees(e_full[have], trk.pose_covariance[have])
    for i, j in runs:
        if j - i < 3:               # ignore single dropped cycles
            continue
        idx = np.arange(i, j)
        ok = use[idx]
        ep = np.linalg.norm(e_full[idx, :3], axis=1) * 1e3
        er = np.degrees(np.linalg.norm(e_full[idx, 3:], axis=1))
        sig_p = np.sqrt(np.clip([np.linalg.eigvalsh(c[:3, :3]).max() if np.isfinite(c).all()
                                 else np.nan for c in trk.pose_covariance[idx]], 0, None)) * 1e3
        pos_nees = np.array([float(x[:3] @ np.linalg.solve(c[:3, :3], x[:3]))
                             if np.isfinite(x).all() else np.nan
                             for x, c in zip(e_full[idx], trk.pose_covariance[idx])])
        fin = np.isfinite(pos_nees)
        last = np.flatnonzero(ok)
        coast = {"usable_s": float(len(last) * CYCLE_S) if len(last) else 0.0,
                 "position_error_mm_at_last_usable": _f(ep[last[-1]]) if len(last) else None,
                 "orientation_error_deg_at_last_usable": _f(er[last[-1]]) if len(last) else None}
        blind_info["intervals"].append({**coast,
            "t_start_s": float(grid[i]), "t_end_s": float(grid[j - 1]),
            "duration_s": float(grid[j - 1] - grid[i] + CYCLE_S),
            "filter_usable_fraction": float(ok.mean()),
            "filter_statuses": {s: int(np.sum(trk.status[idx] == s))
                                for s in sorted(set(trk.status[idx]))},
            "map_available_fraction": float(m_avail[idx].mean()),
            "position_error_mm": {"start": _f(ep[0]), "end": _f(ep[-1]), "max": _f(np.nanmax(ep))
                                  if np.isfinite(ep).any() else None},
            "orientation_error_deg": {"start": _f(er[0]), "end": _f(er[-1]),
                                      "max": _f(np.nanmax(er)) if np.isfinite(er).any() else None},
            "position_sigma_mm_largest_axis": {"start": _f(sig_p[0]), "end": _f(sig_p[-1])},
            "nees_mean": _f(np.nanmean(nees_full[idx])) if np.isfinite(nees_full[idx]).any()
            else None,
            "position_within_3sigma_fraction": float(np.mean(pos_nees[fin] < CHI2_3_9973))
            if fin.any() else None,
        })
    series = {"t": grid, "blind": blind, "filter_pos_mm": np.where(use, 0, np.nan),
              "map_t": t_map, "map_pos_mm": m_ep, "map_rot_deg": m_er}
    ep_full = np.full(n_grid, np.nan)
    er_full = np.full(n_grid, np.nan)
    ep_full[use], er_full[use] = f_ep, f_er
    series.update(filter_pos_all_mm=np.linalg.norm(e_full[:, :3], axis=1) * 1e3,
                  filter_rot_all_deg=np.degrees(np.linalg.norm(e_full[:, 3:], axis=1)),
                  filter_pos_mm=ep_full, filter_rot_deg=er_full, filter_status=trk.status,
                  filter_sigma_mm=np.sqrt(np.clip([np.trace(c[:3, :3]) if np.isfinite(c).all()
                                                   else np.nan for c in trk.pose_covariance],
                                                  0, None)) * 1e3)
    return {"filter": filt, "map": mapr, "blind": blind_info}, series


def _f(x):
    return None if x is None or not np.isfinite(x) else float(x)


def run_tracking(scene_path, motion_path, seconds=None, seed: int = 0, out_dir="out/tracking", *,
                 noise: str = "default", tracker: TrackerConfig | None = None,
                 map_solver: str = "lm", sigma_deg: float = 2.5, figure: bool = True,
                 quiet: bool = True) -> dict:
    """One motion on one scene: EKF vs frame-by-frame MAP.  noise: "default" (every error
    source of the scene), "noise_only" (angle noise and sync jitter only: the model is right,
    so NEES is meaningful) or "ideal".  Writes <motion>_<noise>.json/.png in out_dir."""

    motion_path = resolve_motion(motion_path)
    scene = config.load_scene(scene_path)
    scene = scene_noise(with_motion(scene, motion_path), noise == "ideal", noise == "noise_only")
    motion = load_motion(motion_path)
    seconds = float(motion.duration_s if seconds is None else seconds)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{motion_path.stem}_{Path(scene_path).stem}_{noise}"
    cap, dec, truth, sim, _ = capture_and_decode(scene, seconds, seed, out, stem)
    rig, stations = cap.rig, cap.stations
    groups = group_measurements(dec.angles, rig, stations, source=stem)
    poses = estimate_nodes(groups, rig, stations, solver=map_solver, sigma_deg=sigma_deg,
                           prior=BODY_PRIOR)
    streams = node_streams(dec.angles, rig, stations)
    cfgs = {nd.name: (tracker[nd.name] if isinstance(tracker, dict) else tracker)
            or tracker_config(noise, nd.name) for nd in rig.nodes}
    grid = np.arange(WARMUP_S, seconds - 0.5 * CYCLE_S, CYCLE_S) + 0.5 * CYCLE_S
    result = {"scene": str(scene.path), "motion": motion_path.stem, "seconds": seconds,
              "seed": seed, "noise": noise, "map": {"solver": map_solver,
                                                    "likelihood_sigma_deg": sigma_deg,
                                                    "prior": BODY_PRIOR.describe()},
              "tracker": {n: {k: (v.describe() if hasattr(v, "describe") else v)
                              for k, v in vars(c).items()} for n, c in cfgs.items()},
              "thresholds": {"position_mm": 10.0, "orientation_deg": 5.0},
              "decoder": dec.stats, "nodes": {}}
    series = {}
    for nd in rig.nodes:
        model = MeasurementModel(nd, stations)
        trk = track_node(model, streams[nd.name], grid, cfgs[nd.name])
        result["nodes"][nd.name], series[nd.name] = score_node(
            nd.name, grid, trk, poses, streams[nd.name], truth)
    result = plain(result)
    write_json(out / f"{stem}.json", result)
    if figure:
        from visualisation.figures import tracking_figure
        result["figure"] = str(tracking_figure(series, out / f"{stem}.png",
                                               title=f"{motion_path.stem}, "
                                               f"{Path(scene_path).stem}, {noise}"))
        write_json(out / f"{stem}.json", result)
    if not quiet:
        print(summary(result))
    return result


def summary(result: dict) -> str:
    lines = [f"{result['motion']} ({result['noise']}), {result['seconds']:g} s:",
             f"  {'node':8s} | {'filter: RMSE mm/deg':>20s} {'avail':>6s} {'good':>6s} "
             f"{'NEES':>7s} | {'MAP: RMSE mm/deg':>18s} {'avail':>6s} {'good':>6s} | blind"]
    for n, d in result["nodes"].items():
        f, m = d["filter"], d["map"]

        def num(x, fmt):
            return format(x, fmt) if x is not None else "-"
        bl = d["blind"]["intervals"]
        longest = max(bl, key=lambda b: b["duration_s"]) if bl else None
        btxt = (f"{longest['duration_s']:.2f} s, coast {longest['usable_s']:.2f} s "
                f"({num(longest['position_error_mm_at_last_usable'], '.0f')} mm), err end {num(longest['position_error_mm']['end'], '.0f')}"
                f" mm / max {num(longest['position_error_mm']['max'], '.0f')} mm, "
                f"3sig {num(longest['position_within_3sigma_fraction'], '.2f')}") if longest else "-"
        lines.append(
            f"  {n:8s} | {num(f['rmse_position_mm'], '8.1f')} /{num(f['rmse_orientation_deg'], '6.2f')}"
            f"     {f['availability']:6.2f} {f['availability_good']:6.2f} "
            f"{num(f['nees_mean'], '7.1f')} | {num(m['rmse_position_mm'], '8.1f')} /"
            f"{num(m['rmse_orientation_deg'], '6.2f')}   {m['availability']:6.2f} "
            f"{m['availability_good']:6.2f} | {btxt}")
    return "\n".join(lines)


def main(argv=None) -> int:
    import argparse
    root = Path(__file__).resolve().parents[1]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("motion", nargs="*", default=["gait_in_place", "turn_360"])
    ap.add_argument("--scene", default=str(root / "scenes" / "humanoid_2stations.toml"))
    ap.add_argument("--seconds", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", default="default", choices=["default", "noise_only", "ideal"])
    ap.add_argument("--out", default="out/tracking")
    a = ap.parse_args(argv)
    for m in a.motion:
        r = run_tracking(a.scene, m, a.seconds, a.seed, a.out, noise=a.noise, quiet=False)
        print(f"written: {r.get('figure')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
