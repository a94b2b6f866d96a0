"""One row of the measurement model: the angle of one photodiode, station and rotor, and its
Jacobian row, for the per-sweep filter (estimator/sweep_filter.py).

The same formula as MeasurementModel._fused (lighthouse.geometry.measured_angles with each
rotor's calibration), evaluated for a single (photodiode, station, rotor) with the LM
kernel's compiled rotor angle (estimator/lm_kernel.py rotor_angle), so that a scalar update
costs one row, not the whole (P, S, 2) model.
tests/test_tracking.py holds it equal to MeasurementModel.predict_with_jacobian.

Rotor column k = 2 station + rotor (the fused model's order): A[k] is the rotation from the
world to that rotor's (a, b, c) frame, centre[k] the station position.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .lm_kernel import rotor_angle
from .model import MeasurementModel


@dataclass
class RowConstants:
    """What the row evaluation needs from a MeasurementModel (contiguous float64 arrays)."""
    pd: np.ndarray        # (P, 3) photodiode positions, node frame
    A: np.ndarray         # (K, 3, 3) world -> rotor frame
    centre: np.ndarray    # (K, 3) rotor centre (station position), world
    tan_tilt: np.ndarray  # (K,)
    phase: np.ndarray
    curve: np.ndarray     # the fused model's signed curve coefficient
    gibmag: np.ndarray
    gibphase: np.ndarray

    @classmethod
    def of(cls, model: MeasurementModel) -> "RowConstants":
        c = np.ascontiguousarray
        return cls(c(model.pd, float), c(model._A, float),
                   c(np.repeat(model.st_pos, 2, axis=0), float), c(model._c_tan, float),
                   c(model._c_phase, float), c(model._c_curve, float),
                   c(model._c_gibmag, float), c(model._c_gibphase, float))

    def args(self) -> tuple:
        return (self.pd, self.A, self.centre, self.tan_tilt, self.phase, self.curve,
                self.gibmag, self.gibphase)


@njit(cache=True, fastmath=False)
def row_angle_jacobian(pd, A, centre, tan_tilt, phase, curve, gibmag, gibphase,
                       p, R, i, k, H):
    """Angle of photodiode i on rotor column k at pose (p, R); H (6,) <- d angle / d[p, phi]."""
    q0 = R[0, 0] * pd[i, 0] + R[0, 1] * pd[i, 1] + R[0, 2] * pd[i, 2]    # lever arm R pd
    q1 = R[1, 0] * pd[i, 0] + R[1, 1] * pd[i, 1] + R[1, 2] * pd[i, 2]
    q2 = R[2, 0] * pd[i, 0] + R[2, 1] * pd[i, 1] + R[2, 2] * pd[i, 2]
    f, H[0], H[1], H[2] = rotor_angle(p[0] + q0, p[1] + q1, p[2] + q2, k, A, centre, phase,
                                      tan_tilt, curve, gibmag, gibphase)
    H[3] = q1 * H[2] - q2 * H[1]           # d / d phi: q x g
    H[4] = q2 * H[0] - q0 * H[2]
    H[5] = q0 * H[1] - q1 * H[0]
    return f


def predict_row(model_or_constants, position, rotation, photodiode: int, station: int,
                rotor: int) -> tuple[float, np.ndarray]:
    """(angle, d angle / d[position, phi]) of one photodiode, station and rotor."""
    rc = (model_or_constants if isinstance(model_or_constants, RowConstants)
          else RowConstants.of(model_or_constants))
    H = np.empty(6)
    f = row_angle_jacobian(*rc.args(), np.asarray(position, float),
                           np.ascontiguousarray(rotation, float), int(photodiode),
                           2 * int(station) + int(rotor), H)
    return float(f), H

