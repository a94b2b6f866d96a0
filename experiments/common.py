"""Pieces every experiment shares: estimating all nodes of a capture into a pose table, the
stations' calibration from the decoded OOTX, and the uncertainty inputs of the scoring."""
from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np

from lhtwin.config import Rig, Station
from lhtwin.formats import PoseTable
from lhtwin.geometry import Calibration
from lhtwin.pipeline import NodeMeasurements

DEFAULT_SOLVER = "lm"       # Nelder-Mead ("nelder-mead") stays available: the paper's baseline


def capture_and_decode(scene, seconds: float, seed: int, out, stem: str, *,
                       ideal: bool = False, jig_pose: str | None = None,
                       start_time_s: float = 0.0, extra: dict | None = None):
    """Twin -> capture file -> read back -> C decoder, as `lhtwin simulate` and `decode` do.

    Writes <stem>.lhc, .truth.csv, .stations_true.json and .angles.csv in out; returns
    (capture, decoded, truth track, sim, truth path)."""
    from pathlib import Path

    import twin
    from lhtwin.capture import make_meta, read_capture, write_capture
    from lhtwin.formats import read_truth, write_angles, write_json, write_truth
    from lhtwin.pipeline import decode_capture

    out = Path(out)
    sim = twin.simulate(scene, seconds, seed=seed, ideal=ideal, jig_pose=jig_pose,
                        start_time_s=start_time_s)
    sigma = 0.0 if ideal else scene.noise.sweep_angle_sigma_rad
    cap_path = out / f"{stem}.lhc"
    meta = make_meta("twin", sim.rig_believed, sim.stations_believed, tick_hz=sim.tick_hz,
                     counter_bits=sim.counter_bits, t0_ticks=sim.t0_ticks,
                     extra={"scene": str(scene.path), "seed": seed, "angle_noise_sigma_rad": sigma,
                            **({"jig_pose": jig_pose} if jig_pose else {}),
                            **({"motion": str(scene.motion)} if scene.motion else {}),
                            **(extra or {})})
    write_capture(cap_path, meta, sim.pulses)
    t = sim.node_truth
    truth_path = out / f"{stem}.truth.csv"
    write_truth(truth_path, t.times, t.names, t.positions, t.quats)
    write_json(out / f"{stem}.stations_true.json",
               {"stations": [s.to_dict() for s in sim.stations_true],
                "rig": sim.rig_true.to_dict(), "angle_noise_sigma_rad": sigma})
    cap = read_capture(cap_path)
    dec = decode_capture(cap)
    write_angles(out / f"{stem}.angles.csv", dec.angles)
    return cap, dec, read_truth(truth_path), sim, truth_path


def stations_with_ootx(stations: list[Station], ootx: dict | None) -> tuple[list[Station], dict]:
    """Each station's calibration from the OOTX frame the decoder decoded for its index
    (lhtwin.pipeline.decode_capture(...).ootx) when there is a valid one, else the station
    file's.  Returns (stations, {name: "ootx" | "station file"})."""
    out, used = [], {}
    for s in stations:
        o = (ootx or {}).get(s.index)
        if o:
            cal = Calibration(**{f: np.array(o[f], float) for f in Calibration.FIELDS})
            out.append(replace(s, calibration=cal, ootx=dict(s.ootx)))
            used[s.name] = "ootx"
        else:
            out.append(replace(s, calibration=copy.deepcopy(s.calibration), ootx=dict(s.ootx)))
            used[s.name] = "station file"
    return out, used


def describe_calibration(used: dict, calibrated: bool) -> str:
    if not calibrated:
        return "calibration correction off (ideal atan2 model)"
    return "calibration from " + ", ".join(f"{k}: {v}" for k, v in used.items())


def estimate_nodes(groups: dict[str, NodeMeasurements], rig: Rig, stations: list[Station], *,
                   solver: str = DEFAULT_SOLVER, sigma_deg: float = 2.5, calibrated: bool = True,
                   progress=None, warm_start: bool = True, batch: bool = True,
                   sigma_rad: float | None = None, prior=None) -> PoseTable:
    """Every node's measurements -> one pose row each (status says why one is missing).

    solver "lm" with batch=True (the default) estimates each node's measurements together
    (estimator.api.estimate_batch: every measurement from its own triangulation start, one
    batched LM); otherwise one estimate() per measurement, warm-started from the node's last
    good pose.  Both reach the same optimum (tests/test_experiments.py).  sigma_rad, when
    given, overrides sigma_deg (the likelihood's width).  prior: unless given, each node's
    upright cone from the rig (config.Node.prior_cone_deg), else the estimator's default."""
    from estimator import Measurement, MeasurementModel, Prior, estimate
    from estimator.api import DEFAULT_PRIOR, estimate_batch

    given = prior

    sigma = float(sigma_rad) if sigma_rad is not None else float(np.radians(sigma_deg))
    rows = []
    for node_name, g in groups.items():
        node = rig.node(node_name)
        model = MeasurementModel(node, stations, calibrated=calibrated)
        prior = given if given is not None else (
            DEFAULT_PRIOR if node.prior_cone_deg is None else
            Prior.upright(cone_deg=node.prior_cone_deg, width_deg=DEFAULT_PRIOR.upright_width_deg))
        if solver == "lm" and batch:
            ests = estimate_batch(g.angles, model, node=node_name, cycles=g.cycle, times=g.t_s,
                                  sigma=sigma, prior=prior, progress=progress)
            rows.extend((g.cycle[i], g.t_s[i], node_name, e) for i, e in enumerate(ests))
            continue
        previous = None
        for i in range(len(g.cycle)):
            m = Measurement(node=node_name, cycle=int(g.cycle[i]), t_s=float(g.t_s[i]),
                            angles=g.angles[i])
            est = estimate(m, model, solver=solver, sigma=sigma, prior=prior,
                           x0=previous if warm_start else None)
            if est.status == "ok":
                previous = est
            rows.append((g.cycle[i], g.t_s[i], node_name, est))
            if progress is not None:
                progress(1)
    n = len(rows)
    cov = np.full((n, 6, 6), np.nan)
    for i, r in enumerate(rows):
        if r[3].covariance is not None:
            cov[i] = r[3].covariance
    return PoseTable(
        cycle=np.array([r[0] for r in rows], dtype=np.int64),
        t_s=np.array([r[1] for r in rows], dtype=float),
        node=np.array([r[2] for r in rows], dtype=object),
        status=np.array([r[3].status for r in rows], dtype=object),
        position=np.array([r[3].position for r in rows], dtype=float).reshape(n, 3),
        quat_wxyz=np.array([r[3].quat_wxyz for r in rows], dtype=float).reshape(n, 4),
        n_angles=np.array([r[3].n_angles for r in rows], dtype=int),
        cov=cov)


def masks_of(groups: dict[str, NodeMeasurements]) -> dict:
    """node -> cycle -> (P, S, 2) bool: which angles each measurement had (for the CRLB)."""
    return {name: {int(c): ~np.isnan(g.angles[i]) for i, c in enumerate(g.cycle)}
            for name, g in groups.items()}
