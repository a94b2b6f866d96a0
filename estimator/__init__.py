"""estimator: node poses from Lighthouse angles (the paper's MAP estimate, and a fast LM).

Entry points: estimate(), estimate_many(), MeasurementModel, Measurement, PoseEstimate, Prior.
See docs/estimator.md.
"""
from .api import DEFAULT_PRIOR, SIGMA_PAPER, estimate, estimate_many
from .measurement import Measurement, PoseEstimate
from .model import MeasurementModel
from .prior import Prior


def bench_solvers(*args, **kw) -> dict:
    """Nelder-Mead vs LM on the jig scene (estimator/bench.py)."""
    from .bench import bench_solvers as _bench
    return _bench(*args, **kw)

__all__ = ["estimate", "estimate_many", "Measurement", "PoseEstimate", "MeasurementModel",
           "Prior", "DEFAULT_PRIOR", "SIGMA_PAPER", "bench_solvers"]
