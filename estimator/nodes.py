"""The estimate stage of the pipeline, as `lhtwin estimate` runs it: every node's
measurements of a capture into one pose table, with each station's calibration taken from the
OOTX the decoder decoded."""
from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np

from lighthouse.config import Rig, Station
from lighthouse.formats import PoseTable
from lighthouse.geometry import Calibration
from lighthouse.pipeline import NodeMeasurements

from .api import DEFAULT_PRIOR, DEFAULT_SOLVER, estimate, estimate_batch
from .batch import flag_jumps
from .consistency import DeclaredErrors
from .measurement import Measurement
from .model import MeasurementModel
from .prior import Prior



def stations_with_ootx(stations: list[Station], ootx: dict | None) -> tuple[list[Station], dict]:
    """Each station's calibration from the OOTX frame the decoder decoded for its index
    (lighthouse.pipeline.decode_capture(...).ootx) when there is a valid one, else the station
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


def node_prior(node, cone_deg: float | None = None) -> Prior:
    """The upright prior for a node: cone_deg if given (--prior-cone-deg), else the rig's
    prior_cone_deg for the node, else the estimator's default (api.DEFAULT_PRIOR_CONE_DEG)."""
    cone = cone_deg if cone_deg is not None else node.prior_cone_deg
    if cone is None:
        return DEFAULT_PRIOR
    return Prior.upright(cone_deg=float(cone), width_deg=DEFAULT_PRIOR.upright_width_deg)


def estimate_nodes(groups: dict[str, NodeMeasurements], rig: Rig, stations: list[Station], *,
                   solver: str = DEFAULT_SOLVER, sigma_deg: float = 2.5, calibrated: bool = True,
                   progress=None, warm_start: bool = True, batch: bool = True,
                   sigma_rad: float | None = None, prior=None, prior_cone_deg=None,
                   angle_noise_sigma_rad: float | None = None, stream: bool = True,
                   checks: bool = True) -> PoseTable:
    """Every node's measurements -> one pose row each (status says why one is missing).

    solver "lm" with batch=True (the default) estimates each node's measurements together
    (estimator.batch.estimate_batch; stream: warm starts from the node's neighbouring poses,
    checked, and the jump test along the stream); otherwise one estimate() per measurement,
    warm-started from the node's last good pose.  sigma_rad, when given, overrides sigma_deg
    (the likelihood's width).  prior: unless given, node_prior(node, prior_cone_deg).
    angle_noise_sigma_rad: the angle noise the consistency test and covariance assume (with
    the stations' and rig's declared uncertainty); default the typical 65 urad.  checks=False:
    the bare fits, no tests against the declared errors and no jump test (experiments only).
    The batched LM runs compiled (estimator.lm_kernel) when the job pays for loading it
    (lm.choose_backend), else in numpy; the two agree within the solver's tolerance."""
    from . import lm

    n_present = sum(int(np.isfinite(g.angles).sum()) for g in groups.values())
    with lm.using(lm.choose_backend(n_present)):
        return _estimate_nodes(groups, rig, stations, prior, solver, sigma_deg, calibrated,
                               progress, warm_start, batch, sigma_rad, prior_cone_deg,
                               angle_noise_sigma_rad, stream, checks)


def _estimate_nodes(groups, rig, stations, given, solver, sigma_deg, calibrated, progress,
                    warm_start, batch, sigma_rad, prior_cone_deg, angle_noise_sigma_rad, stream,
                    checks) -> PoseTable:

    sigma = float(sigma_rad) if sigma_rad is not None else float(np.radians(sigma_deg))
    rows = []
    for node_name, g in groups.items():
        node = rig.node(node_name)
        model = MeasurementModel(node, stations, calibrated=calibrated)
        errors = DeclaredErrors.of(model, angle_noise_sigma_rad)
        prior = given if given is not None else node_prior(node, prior_cone_deg)
        if solver == "lm" and batch:
            ests = estimate_batch(g.angles, model, node=node_name, cycles=g.cycle, times=g.t_s,
                                  sigma=sigma, prior=prior, progress=progress, errors=errors,
                                  stream=stream and warm_start, checks=checks)
            if stream and checks:
                flag_jumps(ests)
            rows.extend((g.cycle[i], g.t_s[i], node_name, e) for i, e in enumerate(ests))
            continue
        previous = None
        for i in range(len(g.cycle)):
            m = Measurement(node=node_name, cycle=int(g.cycle[i]), t_s=float(g.t_s[i]),
                            angles=g.angles[i])
            est = estimate(m, model, solver=solver, sigma=sigma, prior=prior,
                           x0=previous if warm_start else None, errors=errors, checks=checks)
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
        cov=cov,
        rms_residual_rad=np.array([r[3].rms_residual_rad for r in rows], dtype=float))


def masks_of(groups: dict[str, NodeMeasurements]) -> dict:
    """node -> cycle -> (P, S, 2) bool: which angles each measurement had (for the CRLB)."""
    return {name: {int(c): ~np.isnan(g.angles[i]) for i, c in enumerate(g.cycle)}
            for name, g in groups.items()}
