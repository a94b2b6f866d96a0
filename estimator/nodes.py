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

from .api import DEFAULT_PRIOR, DEFAULT_SOLVER, estimate
from .batch import estimate_columns, flag_jumps_columns
from .consistency import DeclaredErrors
from .measurement import Measurement, PoseBatch
from .model import MeasurementModel
from .prior import Prior



def stations_with_ootx(stations: list[Station], ootx: dict | None,
                       decoded_index: dict | None = None) -> tuple[list[Station], dict]:
    """Each station's calibration from the OOTX frame the decoder decoded for its index
    (lighthouse.pipeline.decode_capture(...).ootx) when there is a valid one, else the station
    file's.  decoded_index: {station name: the index its angles were decoded at} (the angles'
    sidecar `stations`), default each station's own index: the angles bind to a station by
    name.  Returns (stations, {name: "ootx" | "station file"})."""
    out, used = [], {}
    for s in stations:
        o = (ootx or {}).get((decoded_index or {}).get(s.name, s.index))
        if o:
            cal = Calibration(**{f: np.array(o[f], float) for f in Calibration.FIELDS})
            out.append(replace(s, calibration=cal, ootx=dict(s.ootx)))
            used[s.name] = "ootx"
        else:
            out.append(replace(s, calibration=copy.deepcopy(s.calibration), ootx=dict(s.ootx)))
            used[s.name] = "station file"
    return out, used


def station_identity(stations: list[Station], ootx: dict | None,
                     decoded_index: dict | None = None) -> tuple[dict, list[str]]:
    """What the decoded OOTX ids say about the station file.  For each station, the id the
    decoder decoded at the index its angles came from (decoded_index, as stations_with_ootx)
    against the id its station file entry declares (`[stations.ootx] id`; 0 = not declared).
    Returns ({name: status} for each station whose id contradicts the file, the poses seeing it
    cannot be ok; notes, e.g. an entry whose index is not the one its angles were decoded at).
    A station file whose poses alone are exchanged, ids left with their indices, agrees with
    every id: that is not visible here (docs/estimator.md)."""
    decoded_index = decoded_index or {}
    declared = {s.name: int(s.ootx.get("id") or 0) for s in stations}
    bad, notes = {}, []
    for s in stations:
        idx = decoded_index.get(s.name, s.index)
        o = (ootx or {}).get(idx)
        if idx != s.index:
            notes.append(f"station {s.name} is index {s.index} in the station file but its "
                         f"angles were decoded at index {idx}: they are taken as station "
                         f"{s.name}'s (by name), with index {idx}'s OOTX")
        if not o or o.get("id") is None or not declared[s.name]:
            continue
        got = int(o["id"])
        if got == declared[s.name]:
            continue
        owner = [n for n, d in declared.items() if d == got and n != s.name]
        if owner:
            bad[s.name] = (f"inconsistent: station {s.name}'s OOTX id 0x{got:08x} is station "
                           f"{owner[0]}'s in the station file (stations swapped?)")
        else:
            bad[s.name] = (f"inconsistent: station {s.name}'s OOTX id 0x{got:08x} is not the "
                           f"station file's 0x{declared[s.name]:08x}")
    return bad, notes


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
                   checks: bool = True, intracycle: bool = True,
                   station_conflicts: dict | None = None) -> PoseTable:
    """Every node's measurements -> one pose row each (status says why one is missing).

    solver "lm" with batch=True (the default) estimates each node's measurements together
    (estimator.batch.estimate_batch; stream: warm starts from the node's neighbouring poses,
    checked, and the jump test along the stream); otherwise one estimate() per measurement,
    warm-started from the node's last good pose.  sigma_rad, when given, overrides sigma_deg
    (the likelihood's width).  prior: unless given, node_prior(node, prior_cone_deg).
    angle_noise_sigma_rad: the angle noise the consistency test and covariance assume (with
    the stations' and rig's declared uncertainty); default the typical 65 urad.  checks=False:
    the bare fits, no tests against the declared errors and no jump test (experiments only).
    intracycle: each angle at its own time (estimator/intracycle.py: a constant-velocity pose
    per cycle where the node moves within it), when the measurements carry the angle times.
    station_conflicts: {station name: status} (station_identity): every pose with an angle
    from such a station gets that status.
    The batched LM runs compiled (estimator/lm_core.c) where it is built (lm.choose_backend),
    else in numpy; the two agree within the solver's tolerance."""
    from . import lm

    with lm.using(lm.choose_backend()):
        return _estimate_nodes(groups, rig, stations, prior, solver, sigma_deg, calibrated,
                               progress, warm_start, batch, sigma_rad, prior_cone_deg,
                               angle_noise_sigma_rad, stream, checks, intracycle,
                               station_conflicts or {})


def _estimate_nodes(groups, rig, stations, given, solver, sigma_deg, calibrated, progress,
                    warm_start, batch, sigma_rad, prior_cone_deg, angle_noise_sigma_rad, stream,
                    checks, intracycle, conflicts) -> PoseTable:
    bad_cols = [k for k, st in enumerate(stations) if st.name in conflicts]
    sigma = float(sigma_rad) if sigma_rad is not None else float(np.radians(sigma_deg))
    parts = []
    for node_name, g in groups.items():
        node = rig.node(node_name)
        model = MeasurementModel(node, stations, calibrated=calibrated)
        errors = DeclaredErrors.of(model, angle_noise_sigma_rad)
        prior = given if given is not None else node_prior(node, prior_cone_deg)
        if solver == "lm" and batch:
            poses = estimate_columns(g.angles, model, node=node_name, cycles=g.cycle,
                                     times=g.t_s, sigma=sigma, prior=prior, progress=progress,
                                     errors=errors, stream=stream and warm_start, checks=checks)
        else:
            previous, ests = None, []
            for i in range(len(g.cycle)):
                m = Measurement(node=node_name, cycle=int(g.cycle[i]), t_s=float(g.t_s[i]),
                                angles=g.angles[i])
                est = estimate(m, model, solver=solver, sigma=sigma, prior=prior,
                               x0=previous if warm_start else None, errors=errors,
                               checks=checks)
                if est.status == "ok":
                    previous = est
                ests.append(est)
                if progress is not None:
                    progress(1)
            poses = PoseBatch.of(ests, node_name, solver)
        # the estimator's cycles and times are the measurements' (estimate keeps them)
        poses.cycle, poses.t_s = np.asarray(g.cycle, np.int64), np.asarray(g.t_s, float)
        if intracycle and g.angle_t is not None:   # the hook: motion within each cycle
            from .intracycle import correct_cycles
            poses = correct_cycles(model, g.angles, g.angle_t, g.t_s, poses, sigma, prior,
                                   errors if checks else None)
        if solver == "lm" and batch and stream and checks:   # after the motion correction
            flag_jumps_columns(poses)
        # the station file contradicts the data: a pose with angles from such a station gets
        # the first such station's status
        for k in reversed(bad_cols):
            poses.status[np.isfinite(g.angles[:, :, k]).any(axis=(1, 2))] = \
                conflicts[stations[k].name]
        parts.append(poses)
    return PoseTable(
        cycle=_cat([p.cycle for p in parts], (), np.int64),
        t_s=_cat([p.t_s for p in parts], (), float),
        node=_cat([np.full(len(p), p.node, dtype=object) for p in parts], (), object),
        status=_cat([p.status for p in parts], (), object),
        position=_cat([p.position for p in parts], (3,), float),
        quat_wxyz=_cat([p.quat_wxyz for p in parts], (4,), float),
        n_angles=_cat([p.n_angles for p in parts], (), int),
        cov=_cat([p.covariance for p in parts], (6, 6), float),
        rms_residual_rad=_cat([p.rms_residual_rad for p in parts], (), float))


def _cat(arrays, shape, dtype) -> np.ndarray:
    return np.concatenate(arrays).astype(dtype) if arrays else np.zeros((0,) + shape, dtype)


def masks_of(groups: dict[str, NodeMeasurements]) -> dict:
    """node -> cycle -> (P, S, 2) bool: which angles each measurement had (for the CRLB)."""
    return {name: {int(c): ~np.isnan(g.angles[i]) for i, c in enumerate(g.cycle)}
            for name, g in groups.items()}
