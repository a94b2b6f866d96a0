"""One row of the measurement model: the angle of one photodiode, station and rotor, and its
Jacobian row, for the per-sweep filter (estimator/sweep_filter.py).

The same formula as MeasurementModel._fused (lighthouse.geometry.measured_angles with each
rotor's calibration; the tilt term's argument clipped to [-1, 1]), evaluated for a single
(photodiode, station, rotor), so that a scalar update costs one row, not the whole (P, S, 2)
model.
tests/test_tracking.py holds it equal to MeasurementModel.predict_with_jacobian.

Rotor column k = 2 station + rotor (the fused model's order): A[k] is the rotation from the
world to that rotor's (a, b, c) frame, centre[k] the station position.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .model import MeasurementModel


@njit(cache=True, inline="always", error_model="numpy")
def rotor_angle(x0, x1, x2, k, A, t, cph, ctan, ccurve, cgm, cgp):
    """MeasurementModel._fused for one world point and rotor column k: the angle f and its
    gradient in the world (gw0, gw1, gw2).  The formula of rotor_angle in estimator/lm_core.c
    (the batched LM's C kernel), here in numba for the filter's compiled loop."""
    d0, d1, d2 = x0 - t[k, 0], x1 - t[k, 1], x2 - t[k, 2]
    a = A[k, 0, 0] * d0 + A[k, 0, 1] * d1 + A[k, 0, 2] * d2
    b = A[k, 1, 0] * d0 + A[k, 1, 1] * d1 + A[k, 1, 2] * d2
    c = A[k, 2, 0] * d0 + A[k, 2, 1] * d1 + A[k, 2, 2] * d2
    ax = math.atan2(b, a)
    ay = math.atan2(c, a)
    iab = 1.0 / (a * a + b * b)
    iac = 1.0 / (a * a + c * c)
    inv_r = math.sqrt(iab)
    ut = c * inv_r * ctan[k]
    if ut > 1.0:
        ut = 1.0
    elif ut < -1.0:
        ut = -1.0
    tilt = math.asin(ut)
    phase_g = ax + cgp[k]
    f = (ax - tilt) + cgm[k] * math.sin(phase_g) - (cph[k] + ccurve[k] * ay * ay)
    one_m = 1.0 - ut * ut
    dasin = 1.0 / math.sqrt(one_m) if one_m > 0.0 else 0.0
    k1 = (1.0 + cgm[k] * math.cos(phase_g)) * iab
    k2 = -2.0 * ccurve[k] * ay * iac
    k3 = dasin * ctan[k] * inv_r
    k4 = k3 * c * iab
    g0 = k4 * a - k1 * b - k2 * c
    g1 = k1 * a + k4 * b
    g2 = k2 * a - k3
    gw0 = g0 * A[k, 0, 0] + g1 * A[k, 1, 0] + g2 * A[k, 2, 0]
    gw1 = g0 * A[k, 0, 1] + g1 * A[k, 1, 1] + g2 * A[k, 2, 1]
    gw2 = g0 * A[k, 0, 2] + g1 * A[k, 1, 2] + g2 * A[k, 2, 2]
    return f, gw0, gw1, gw2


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


@njit(cache=True, error_model="numpy")
def row_angle_jacobian(pd, A, centre, tan_tilt, phase, curve, gibmag, gibphase,
                       p, R, i, k, H):
    """Angle of photodiode i on rotor column k at pose (p[:3], R); H (6,) <- d angle /
    d[p, phi]."""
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

