"""Calibrated stations against the twin's truth (estimator/stations.py's result).

The comparison is in the calibration's own gauge: the same convention (estimator.stations.
gauge_frame) applied to the rig's TRUE poses at the rests the calibration found, so what is
left is the calibration's error, not where the user happened to put the rig.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from estimator.stations import StationCalibration, gauge_frame, to_gauge
from lighthouse.config import Station
from lighthouse.errors import InputError
from lighthouse.formats import TruthTrack

from .score import truth_at


def true_gauge(cal: StationCalibration, truth: TruthTrack, node: str):
    """(origin, frame) of the gauge convention applied to the rig's true poses."""
    if node not in truth.nodes:
        raise InputError(None, "node", f"no truth for the rig's node {node!r}")
    rests = cal.gauge.rests or [(0, 1)]
    t = np.array([cal.rig_times[(r[0] + r[1] - 1) // 2] for r in rests])
    p, r = truth_at(truth.nodes[node], t)
    o, f, _ = gauge_frame(p[0], r[0].as_matrix(), *p[1:])
    return o, f


def station_errors(cal: StationCalibration, stations_true: list[Station], truth: TruthTrack,
                   node: str) -> dict:
    """{"stations": {name: {position_error_m, orientation_error_deg, position_sigma_m,
    orientation_sigma_deg, position_error_gauge_m (x, y, z), nsigma_position,
    nsigma_orientation}}, "residual_rms_rad", "alignment"}."""
    o, f = true_gauge(cal, truth, node)
    by_name = {s.name: s for s in stations_true}
    out = {}
    for s in cal.stations:
        t = by_name.get(s.name)
        if t is None:
            continue
        tp, tr = to_gauge(o, f, t.pose.position[None], t.pose.rotation.as_matrix()[None])
        d = s.pose.position - tp[0]
        ang = float(np.degrees((Rotation.from_matrix(tr[0]).inv() * s.pose.rotation).magnitude()))
        ps, os_ = cal.sigmas(s.name)
        out[s.name] = {"position_error_m": float(np.linalg.norm(d)), "orientation_error_deg": ang,
                       "position_sigma_m": ps, "orientation_sigma_deg": os_,
                       "position_error_gauge_m": [float(v) for v in d],
                       "nsigma_position": float(np.linalg.norm(d) / ps) if ps > 0 else None,
                       "nsigma_orientation": ang / os_ if os_ > 0 else None}
    return {"stations": out, "residual_rms_rad": cal.residual_rms_rad,
            "alignment": "gauge convention on the rig's true poses at the same rests ("
                         + cal.gauge.description + ")"}
