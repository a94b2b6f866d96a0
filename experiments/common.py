"""Pieces every experiment shares: estimating all nodes of a capture into a pose table."""
from __future__ import annotations

import numpy as np

from lhtwin.config import Rig, Station
from lhtwin.formats import PoseTable
from lhtwin.pipeline import NodeMeasurements


def estimate_nodes(groups: dict[str, NodeMeasurements], rig: Rig, stations: list[Station], *,
                   solver: str = "nelder-mead", sigma_deg: float = 2.5, calibrated: bool = True,
                   progress=None, warm_start: bool = True) -> PoseTable:
    """Every node's measurements -> one pose row each (status says why one is missing)."""
    from estimator import Measurement, MeasurementModel, estimate

    rows = []
    for node_name, g in groups.items():
        model = MeasurementModel(rig.node(node_name), stations, calibrated=calibrated)
        previous = None
        for i in range(len(g.cycle)):
            m = Measurement(node=node_name, cycle=int(g.cycle[i]), t_s=float(g.t_s[i]),
                            angles=g.angles[i])
            est = estimate(m, model, solver=solver, sigma=np.radians(sigma_deg),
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
